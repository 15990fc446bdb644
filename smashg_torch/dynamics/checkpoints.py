"""Train the checkpoints a ``train`` config asks for and save them as one run.

In: a composed ``configs/train.yaml`` (the dataset, the gesture or ``all``, the model and its
parameters, the trainer, features and standardiser settings, ``checkpoint_dir``). Out: one
folder per gesture, ``<checkpoint_dir>/<gesture>/<model>/`` (model.npz, model.json,
config.yaml), every model of the run recording the same run id and its held-out clips.

Everything that needs no data (:func:`preflight`) is checked before the dataset is opened,
and every checkpoint folder (safe names, inside ``checkpoint_dir``) before anything is trained.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
from omegaconf import DictConfig, OmegaConf

from ..cli import check_output_folder
from ..errors import ConfigError, SmashgError
from ..labels import ALL, resolve_gestures


def standardizer_config(cfg: DictConfig) -> dict | None:
    """The config's ``standardizer`` settings as a dict (None when it has none)."""
    st = cfg.get("standardizer")
    return OmegaConf.to_container(st, resolve=True) if st is not None else None


def features_config(cfg: DictConfig):
    """The config's ``features`` as a :class:`~smashg_torch.features.FeatureSpec` (a bad setting is a ConfigError)."""
    from ..features import FeatureSpec

    try:
        return FeatureSpec(**cfg.features)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"features: {exc}") from None


def state_config(cfg: DictConfig) -> dict:
    """The config's ``state`` as the keyword arguments of ``fit_models``: ``order`` (1 when the
    config has no ``state``) and ``velocity_target`` (auto); a bad value is a ConfigError."""
    from .second_order import VELOCITY_TARGETS, check_order

    state = cfg.get("state") or {}
    unknown = set(state) - {"order", "velocity_target"}
    if unknown:
        raise ConfigError(f"unknown state setting(s) {', '.join(sorted(unknown))}; known: order, velocity_target")
    target = state.get("velocity_target", "auto")
    if target not in VELOCITY_TARGETS + ("auto",):
        raise ConfigError(f"state.velocity_target must be one of auto, {', '.join(VELOCITY_TARGETS)}, got {target!r}")
    return {"order": check_order(state.get("order", 1)), "velocity_target": target}


def check_model_params(name: str, params: dict | None) -> None:
    """Bad hyperparameters (unknown, out of range) and an unsafe model name fail before the data is opened."""
    from ..paths import check_name
    from .fitting import new_dynamics

    check_name(name, "model name", "checkpoint folder", SmashgError)  # before it is looked up as a model
    new_dynamics(name, params)


def preflight(cfg: DictConfig) -> None:
    """The checks that need no data: the checkpoint folder, the trainer settings, the model's
    parameters (run before the dataset is opened, and by the train command before Hydra makes
    its run folder)."""
    from .lightning import trainer_settings

    check_output_folder(cfg.checkpoint_dir, "checkpoint_dir")
    state_config(cfg)
    trainer_settings(OmegaConf.to_container(cfg.trainer, resolve=True))
    check_model_params(cfg.model.name, OmegaConf.to_container(cfg.model.params, resolve=True))


def train_gestures(cfg: DictConfig, progress: Callable[[str], None] | None = None,
                   saved: Callable[[dict], None] | None = None) -> dict[str, Path]:
    """Train as ``cfg`` says; returns {gesture: checkpoint folder}.

    ``progress(gesture)`` is called as each model is fitted, ``saved(row)`` as each checkpoint
    folder is swapped in, with ``row`` = {gesture, pairs, error (the mean held-out one-step
    error, None without held-out clips), unit ("mm" for hand features, else "units"), folder}.
    """
    from ..analysis.evaluation import clip_metrics
    from ..data.builtin import open_dataset
    from ..features import split_holdout
    from .store import folder as checkpoint_folder
    from ..options import resolve_jobs
    from .fitting import fit_models

    preflight(cfg)
    resolve_jobs(cfg.get("jobs", 1), 1)  # a bad jobs value is one line before any work
    if cfg.get("ray") is not None:  # a bad ray value, or Ray missing: one line before any work
        from ..scale import check_address, require_ray

        check_address(cfg.ray)
        require_ray()
    dataset = open_dataset(cfg.data.path, cfg.data.generate, cfg.data.n_clips, cfg.data.seed)
    pooled = cfg.get("pooled", False)
    if not isinstance(pooled, bool):
        raise ConfigError(f"pooled must be true or false, got {pooled!r}")
    gestures = resolve_gestures(dataset, cfg.gesture, pooled=pooled)
    spec = features_config(cfg)
    train_idx, test_idx = split_holdout(dataset, cfg.data.holdout)
    params = OmegaConf.to_container(cfg.model.params, resolve=True)
    trainer = OmegaConf.to_container(cfg.trainer, resolve=True)
    if not trainer.get("log_dir"):
        trainer["log_dir"] = str(Path(cfg.checkpoint_dir) / "{gesture}" / cfg.model.name / "logs")
    # every checkpoint folder is checked (safe names, inside checkpoint_dir) before anything is trained or written
    folders = {g: checkpoint_folder(cfg.checkpoint_dir, g, cfg.model.name) for g in gestures}
    models = fit_models(dataset, gestures, cfg.model.name, params, spec, train_idx, progress=progress, trainer=trainer,
                        standardizer=standardizer_config(cfg), ray=cfg.get("ray"),
                        workers=resolve_jobs(cfg.get("jobs", 1), len(gestures)), **state_config(cfg))
    out = {}
    for g, model in models.items():
        folder = folders[g]
        held = [dataset.clips[i] for i in test_idx if g == ALL or dataset.clips[i].label == g]
        model.info["holdout"] = [c.name for c in held]
        # the folder (model.npz, model.json, config.yaml) is staged and swapped in whole
        model.save(folder, files={"config.yaml": OmegaConf.to_yaml(cfg, resolve=True)})
        out[g] = folder
        if saved is not None:
            error = float(np.mean([clip_metrics(model, c)["one_step"] for c in held])) if held else None
            saved({"gesture": g, "pairs": model.info["pairs"], "error": error,
                   "unit": "mm" if model.feature_spec else "units", "folder": folder})
    return out
