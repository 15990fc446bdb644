"""The checkpoint store: where ``<checkpoints>/<gesture>/<model>/`` checkpoints are, in one place.

Every reader and writer of checkpoint folders goes through here: ``train`` writes to
:func:`folder`; ``rollout``, ``compare`` and ``sequence`` (through ``synthesis.setup``), and
``export`` find one with :func:`find`; ``live`` loads a whole set with :func:`load_all`. Each
checks the names (labels and model names become folder names) and that the folder stays inside
the checkpoint folder, falls back to the shipped checkpoints where the default folder holds none
of the user's own (:mod:`.shipped`), and names the ``train`` command to run when there is none.
"""
from __future__ import annotations

import os
from pathlib import Path

from ..errors import SmashgError
from ..labels import matching_labels
from ..paths import check_name, resolve_inside
from .base import BUILTIN_MODELS, MODEL_REGISTRY, load_model
from .shipped import SHIPPED_DIR, fallback_folder, is_user_dir, say, shipped_gestures


def folder(checkpoints: str | os.PathLike, gesture: str, model: str) -> Path:
    """``<checkpoints>/<gesture>/<model>``, both names checked, and checked to stay inside ``checkpoints``."""
    check_name(gesture, "gesture label", "checkpoint folder", SmashgError)
    check_name(model, "model name", "checkpoint folder", SmashgError)
    path = Path(checkpoints) / gesture / model
    resolve_inside(path, checkpoints, f"checkpoint folder for {gesture!r}", SmashgError)
    return path


def is_checkpoint(path: Path) -> bool:
    """A checkpoint folder: its ``model.json`` and ``model.npz`` are there."""
    return (path / "model.json").is_file() and (path / "model.npz").is_file()


def trained(checkpoints: str | os.PathLike, model: str) -> list[str]:
    """The gesture labels with a ``model`` checkpoint in ``checkpoints``, sorted ("all" included)."""
    root = Path(checkpoints)
    return sorted(p.name for p in root.iterdir() if is_checkpoint(p / model)) if root.is_dir() else []


def find(checkpoints: str | os.PathLike, gesture: str, model: str, missing=None, need_arrays: bool = True) -> Path:
    """The checkpoint folder of ``gesture`` (spelt as its folder is, exactly, else an unambiguous
    friendly spelling), checked; the shipped one where the default folder holds none of the
    user's own; else a clear error: ``missing(label, path)`` when given (the caller's wording),
    or one naming the train command. ``need_arrays=False``: a folder with its ``model.json``
    counts, so that loading it says what is wrong with the rest."""
    root = Path(checkpoints)
    hits = matching_labels(gesture, trained(root, model))
    if len(hits) > 1:
        raise SmashgError(f"gesture {gesture!r} is ambiguous: it matches {', '.join(hits)} in {root}; give the exact label")
    label = hits[0] if hits else str(gesture).strip()
    path = folder(root, label, model)
    if is_checkpoint(path) or (not need_arrays and (path / "model.json").is_file()):
        return path
    shipped = fallback_folder(root, label, model)
    if shipped is not None:  # the default folder holds none of the user's own: the shipped one
        say(model, [label])
        return shipped
    if missing is not None:
        raise SmashgError(missing(label, path))
    known = sorted(set(BUILTIN_MODELS) | set(MODEL_REGISTRY))
    hint = "" if model in known else f" (models: {', '.join(known)})"
    raise SmashgError(f"no {model} model for gesture {label!r}{hint}: {path}/model.json not found; "
                      f"train one first: python -m smashg_torch.train gesture={label} model={model}")


def load_all(checkpoints: str | os.PathLike, model: str, least: int = 2) -> dict:
    """Every ``<checkpoints>/<gesture>/<model>/`` checkpoint but the pooled "all", loaded, by
    gesture (at least ``least`` of them); the shipped set where the default folder holds none of
    the user's own."""
    root = Path(checkpoints)
    if is_user_dir(root) and not trained(root, model) and len(shipped_gestures(model)) >= least:
        gestures = shipped_gestures(model)
        say(model, gestures)
        return {g: load_model(SHIPPED_DIR / g / model) for g in gestures}
    if not root.is_dir():
        raise SmashgError(f"{root}: no such folder of checkpoints (train models first: python -m smashg_torch.train model={model})")
    found = [g for g in trained(root, model) if g != "all"]
    if len(found) < least:
        raise SmashgError(f"{root}: {len(found)} {model} model(s) found, need one per gesture (at least {least}); "
                          f"train them first: python -m smashg_torch.train model={model}")
    return {g: load_model(folder(root, g, model)) for g in found}
