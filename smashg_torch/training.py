"""Fit one dynamics model per gesture (plus one for all gestures) on a dataset."""
from __future__ import annotations

from typing import Iterable

import numpy as np

from .data.dataset import Dataset
from .dynamics import GestureModel, Standardizer, TrainData, model_class
from .errors import ConfigError, SmashgError
from .features import FeatureSpec
from .states import dataset_states

ALL = "all"


def resolve_gestures(dataset: Dataset, gesture: str) -> list[str]:
    """``"all"`` -> every label plus ``"all"``; a label -> [label]; else a clear error."""
    g = normalize_label(gesture)
    if g == ALL:
        return list(dataset.labels) + [ALL]
    if g not in dataset.labels:
        raise SmashgError(f"unknown gesture {gesture!r}; this dataset has: {', '.join(dataset.labels)} (or 'all')")
    if not dataset.by_label(g):
        raise SmashgError(f"the dataset has no clip of gesture {g!r}")
    return [g]


def normalize_label(name: str) -> str:
    """Accept 'thumbs-up', "let's-drink", 'OK' for thumbs_up, lets_drink, ok."""
    return str(name).strip().lower().replace("'", "").replace("-", "_").replace(" ", "_")


def fit_models(
    dataset: Dataset,
    gestures: Iterable[str],
    model_name: str = "krr",
    model_params: dict | None = None,
    spec: FeatureSpec | None = FeatureSpec(),
    train_idx: list[int] | None = None,
    progress=None,
    trainer: dict | None = None,
) -> dict[str, GestureModel]:
    """Fit a model per gesture on the training clips ``train_idx`` (default: all).

    One :class:`Standardizer` is fitted on the training frames of every gesture and shared by
    all models, so their fields live in one space (needed to compare them, e.g. to recognise
    a gesture by the model that explains it best).
    """
    cls = model_class(model_name)
    spec = spec if dataset.kind == "hand" else None
    states = dataset_states(dataset, spec)
    train_idx = list(range(len(dataset.clips))) if train_idx is None else list(train_idx)
    frames = np.concatenate([states[i] for i in train_idx])
    std = Standardizer.fit(frames[np.isfinite(frames).all(axis=1)])
    models = {}
    for g in gestures:
        idx = [i for i in train_idx if g == ALL or dataset.clips[i].label == g]
        if not idx:
            raise SmashgError(f"no training clip of gesture {g!r}")
        settings = dict(trainer or {})
        if settings.get("log_dir"):  # "{gesture}" in the folder name is filled in per model
            settings["log_dir"] = str(settings["log_dir"]).replace("{gesture}", g)
        data = TrainData.from_trajectories([std.transform(states[i]) for i in idx], trainer=settings)
        try:
            dyn = cls(**(model_params or {}))
        except TypeError as exc:
            raise ConfigError(f"model {model_name!r}: bad parameters ({exc})") from None
        dyn.fit(data)
        info = {
            "train_clips": [dataset.clips[i].name for i in idx],
            "pairs": int(len(data.X)),
            "dataset": str(dataset.root) if dataset.root else None,
            "labels": list(dataset.labels),
        }
        models[g] = GestureModel(dyn, std, g, spec.to_dict() if spec else None, info)
        if progress is not None:
            progress(g)
    return models
