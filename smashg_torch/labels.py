"""Gesture labels on the command line: the dataset's own spelling, or a friendly one.

A label is matched exactly first (``CShape``, ``BendedLine``, ``thumbs_up``); failing that,
by :func:`normalize_label` -- case, hyphens, apostrophes and spaces ignored, so ``OK``,
``thumbs-up``, ``call-me`` and ``let's-drink`` select ``ok``, ``thumbs_up``, ``call_me`` and
``lets_drink`` -- but only when exactly one of the dataset's labels matches. Whatever is
selected keeps the dataset's spelling: checkpoints go to ``checkpoints/<label>/<model>/``.
``all`` (any case) stands for every gesture; the model trained on the clips of every gesture
(the "pooled" model) is saved under the same name, ``checkpoints/all/<model>/``.
"""
from __future__ import annotations

from typing import Iterable

from .errors import SmashgError

ALL = "all"


def normalize_label(name: str) -> str:
    """The comparison key of a label: 'thumbs-up', "let's-drink", 'OK' -> thumbs_up, lets_drink, ok.

    Only for comparing spellings; a label itself is never rewritten."""
    return str(name).strip().lower().replace("'", "").replace("-", "_").replace(" ", "_")


def is_all(name: str) -> bool:
    return str(name).strip().lower() == ALL


def matching_labels(name: str, labels: Iterable[str]) -> list[str]:
    """The labels ``name`` selects: ``[name]`` if it is one of them exactly, else every label
    with the same :func:`normalize_label` key (none, one, or several when ambiguous)."""
    labels = list(labels)
    text = str(name).strip()
    if text in labels:
        return [text]
    key = normalize_label(text)
    return [label for label in labels if normalize_label(label) == key]


def resolve_label(name: str, labels: Iterable[str], where: str = "this dataset", allow_all: bool = True) -> str:
    """The label of ``labels`` that ``name`` selects (see the module docstring), or :data:`ALL`
    if ``allow_all`` and ``name`` is 'all'; an unknown or ambiguous name is one clear error
    listing the labels of ``where``."""
    labels = list(labels)
    if allow_all and is_all(name):
        return ALL
    hits = matching_labels(name, labels)
    if len(hits) == 1:
        return hits[0]
    choices = ", ".join(labels) + (" (or 'all')" if allow_all else "")
    if hits:
        raise SmashgError(f"gesture {name!r} is ambiguous: it matches {', '.join(hits)}; give the exact label "
                          f"({where} has: {choices})")
    raise SmashgError(f"unknown gesture {name!r}; {where} has: {choices}")


def resolve_gestures(dataset, gesture: str, pooled: bool = True) -> list[str]:
    """What ``train gesture=...`` fits: 'all' -> every label (plus :data:`ALL`, the pooled
    model of every clip, if ``pooled``); a label -> [that label]; else a clear error."""
    g = resolve_label(gesture, dataset.labels)
    if g == ALL:
        clash = [label for label in dataset.labels if is_all(label)]
        if clash and pooled:
            raise SmashgError(f"the dataset has a label {clash[0]!r}, which clashes with the pooled model's name "
                              f"{ALL!r}; rename the label or train with pooled=false")
        return list(dataset.labels) + ([ALL] if pooled else [])
    if not dataset.by_label(g):
        raise SmashgError(f"the dataset has no clip of gesture {g!r}")
    return [g]
