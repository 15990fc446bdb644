"""The bridge between clips and the dynamics layer: clip -> state trajectory (T, D) and back.

Hand clips become feature trajectories (:mod:`smashg_torch.features`); generic state clips
are used as they are (feature extraction off). Invalid (masked) frames become NaN rows.
"""
from __future__ import annotations

import numpy as np

from .data.dataset import Clip, Dataset
from .errors import SmashgError
from .features import FeatureSpec, decode, encode


def clip_states(clip: Clip, spec: FeatureSpec | None) -> np.ndarray:
    """(T, D) float64 states of ``clip``; NaN rows where the frame is masked.

    ``spec`` is the feature transform for hand clips; it must be None for state clips.
    """
    if clip.kind == "state":
        out = np.asarray(clip.states, dtype=np.float64).copy()
        out[~clip.mask] = np.nan
        return out
    if spec is None:
        raise SmashgError(f"{clip.name}: a hand clip needs a feature spec")
    out = np.full((len(clip), spec.dim), np.nan)
    try:
        out[clip.mask] = encode(clip.keypoints[clip.mask], spec)
    except ValueError as exc:
        raise SmashgError(f"{clip.name}: {exc}") from None
    return out


def dataset_states(dataset: Dataset, spec: FeatureSpec | None) -> list[np.ndarray]:
    return [clip_states(c, spec if dataset.kind == "hand" else None) for c in dataset.clips]


def states_to_keypoints(states: np.ndarray, spec: FeatureSpec, root: np.ndarray | None = None) -> np.ndarray:
    """(..., D) feature states -> (..., 21, 3) keypoints (wrist at ``root`` or the origin)."""
    return decode(states, spec, root=root)


def split_holdout(dataset: Dataset, holdout: int) -> tuple[list[int], list[int]]:
    """Indices of (train, held-out) clips: the last ``holdout`` clips of each label, by name.

    Every label keeps at least one training clip.
    """
    if holdout < 0:
        raise SmashgError(f"holdout must be >= 0, got {holdout}")
    train, test = [], []
    for label in dataset.labels:
        idx = sorted((i for i, c in enumerate(dataset.clips) if c.label == label), key=lambda i: dataset.clips[i].name)
        if not idx:
            continue
        if holdout >= len(idx):
            raise SmashgError(f"label {label!r} has {len(idx)} clips; cannot hold out {holdout} and still train")
        cut = len(idx) - holdout
        train += idx[:cut]
        test += idx[cut:]
    return sorted(train), sorted(test)
