"""Train gesture dynamics models (Hydra).

    python -m smashg_torch.train gesture=ok
    python -m smashg_torch.train gesture=all model.params.gamma=0.02     (one model per label)
    python -m smashg_torch.train gesture=all pooled=true model=rff        (and one on every clip)
    python -m smashg_torch.train data.path=my_dataset data.generate=false
    python -m smashg_torch.train --help     (Hydra's help: every option and its default)

Writes ``<checkpoint_dir>/<gesture>/<model>/`` (model.npz, model.json, config.yaml) and
prints the held-out one-step error of each model.
"""
from __future__ import annotations

import sys
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

from .cli import fail, user_errors
from .config import precheck
from .data.builtin import open_dataset
from .errors import ConfigError
from .evaluation import clip_metrics
from .features import FeatureSpec
from .fileio import atomic_write
from .states import split_holdout
from .labels import ALL, resolve_gestures
from .paths import checkpoint_folder
from .training import fit_models


def _standardizer(cfg: DictConfig) -> dict | None:
    st = cfg.get("standardizer")
    return OmegaConf.to_container(st, resolve=True) if st is not None else None


def run(cfg: DictConfig) -> dict:
    """Train as ``cfg`` says; returns {gesture: checkpoint folder}."""
    dataset = open_dataset(cfg.data.path, cfg.data.generate, cfg.data.n_clips, cfg.data.seed)
    pooled = cfg.get("pooled", False)
    if not isinstance(pooled, bool):
        raise ConfigError(f"pooled must be true or false, got {pooled!r}")
    gestures = resolve_gestures(dataset, cfg.gesture, pooled=pooled)
    try:
        spec = FeatureSpec(**cfg.features)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"features: {exc}") from None
    train_idx, test_idx = split_holdout(dataset, cfg.data.holdout)
    params = OmegaConf.to_container(cfg.model.params, resolve=True)
    trainer = OmegaConf.to_container(cfg.trainer, resolve=True)
    if not trainer.get("log_dir"):
        trainer["log_dir"] = str(Path(cfg.checkpoint_dir) / "{gesture}" / cfg.model.name / "logs")
    # every checkpoint folder is checked (safe names, inside checkpoint_dir) before anything is trained or written
    folders = {g: checkpoint_folder(cfg.checkpoint_dir, g, cfg.model.name) for g in gestures}
    models = fit_models(dataset, gestures, cfg.model.name, params, spec, train_idx,
                        progress=lambda g: print(f"  trained {cfg.model.name} for {g}", flush=True), trainer=trainer,
                        standardizer=_standardizer(cfg))
    out = {}
    print(f"\n{'gesture':<12} {'pairs':>6} {'held-out one-step error':>24}")
    for g, model in models.items():
        folder = folders[g]
        held = [dataset.clips[i] for i in test_idx if g == ALL or dataset.clips[i].label == g]
        model.info["holdout"] = [c.name for c in held]
        # the folder (model.npz, model.json, config.yaml) is staged and swapped in whole
        model.save(folder, files={"config.yaml": OmegaConf.to_yaml(cfg, resolve=True)})
        out[g] = folder
        unit = "mm" if model.feature_spec else "units"
        err = f"{np.mean([clip_metrics(model, c)['one_step'] for c in held]):.2f} {unit}" if held else "n/a (holdout=0)"
        print(f"{g:<12} {model.info['pairs']:>6} {err:>24}   -> {folder}")
    return out


@hydra.main(version_base="1.3", config_path="../configs", config_name="train")
def _hydra_main(cfg: DictConfig) -> None:
    user_errors(run)(cfg)


def main(argv: list[str] | None = None) -> None:
    precheck("train", sys.argv[1:] if argv is None else list(argv))
    _hydra_main()


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:
        fail("interrupted", 130)
    sys.exit(0)
