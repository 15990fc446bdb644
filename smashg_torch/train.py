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

import os
import sys
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

from .cli import fail, user_errors
from .config import compose, precheck
from .data.builtin import open_dataset
from .errors import ConfigError, SmashgError
from .analysis.evaluation import clip_metrics
from .features import FeatureSpec
from .fileio import atomic_write
from .features import split_holdout
from .labels import ALL, resolve_gestures
from .paths import checkpoint_folder
from .dynamics.fitting import fit_models


def _standardizer(cfg: DictConfig) -> dict | None:
    st = cfg.get("standardizer")
    return OmegaConf.to_container(st, resolve=True) if st is not None else None


def check_output_folder(path, what: str) -> Path:
    """Refuse an output folder that is an existing file, lies under a file, or whose nearest
    existing parent cannot be written to, before anything is read, trained or written."""
    if path is None or str(path).strip() == "":
        raise ConfigError(f"{what} must be a folder path, got {path!r}")
    path = Path(str(path))
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{what}={path}: is an existing file, not a folder")
    parent = path if path.exists() else path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise ConfigError(f"{what}={path}: cannot be made, {parent} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{what}={path}: cannot be written ({parent} is not writable)")
    return path


def _check_model_params(name: str, params: dict) -> None:
    """Bad hyperparameters (unknown, out of range) fail before the data is opened."""
    from .dynamics import model_class
    from .paths import check_name

    check_name(name, "model name", "checkpoint folder", SmashgError)  # before it is looked up as a model
    try:
        model_class(name)(**(params or {}))
    except TypeError as exc:
        raise ConfigError(f"model {name!r}: bad parameters ({exc})") from None


def preflight(cfg: DictConfig) -> None:
    """The checks that need no data: the checkpoint folder, the trainer settings, the model's
    parameters (run before the dataset is opened, and by :func:`main` before Hydra makes its run folder)."""
    from .dynamics.lightning import trainer_settings

    check_output_folder(cfg.checkpoint_dir, "checkpoint_dir")
    trainer_settings(OmegaConf.to_container(cfg.trainer, resolve=True))
    _check_model_params(cfg.model.name, OmegaConf.to_container(cfg.model.params, resolve=True))


def run(cfg: DictConfig) -> dict:
    """Train as ``cfg`` says; returns {gesture: checkpoint folder}."""
    preflight(cfg)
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
    argv = sys.argv[1:] if argv is None else list(argv)
    precheck("train", argv)
    if not any(a.startswith("-") for a in argv):
        # bad settings are one line before Hydra writes its run folder (runs/train/...)
        user_errors(lambda: preflight(compose("train", [a for a in argv if not a.lstrip("+~").startswith("hydra")])))()
    _hydra_main()


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:
        fail("interrupted", 130)
    sys.exit(0)
