"""Recognising a gesture by how well each gesture's model explains a clip, and the confusion figure.

In: one trained model per gesture and a clip. Out: the recognised gesture and every model's
score -- lowest mean squared one-step residual (:func:`recognise`), or highest mean
log-likelihood ``log p(z[t+h] | z[t])`` for models that have one (:func:`recognise_by`; ``h``
is the model's own horizon, 5 frames for eflow; the models' covariances partly shared) --, confusion matrices of
(true, recognised) pairs, and their heat map (:func:`plot_confusion`, matplotlib, PNG).
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from ..data.dataset import Clip
from ..dynamics import GestureModel
from ..errors import SmashgError
from ..fileio import atomic_write
from .evaluation import standardised_states


def one_step_score(model: GestureModel, clip: Clip) -> float:
    """Mean squared one-step residual in standardised units (lower = explained better)."""
    z = standardised_states(model, clip)
    ok = np.isfinite(z).all(axis=1)
    pair = ok[:-1] & ok[1:]
    return float(((model.step(z[:-1][pair]) - z[1:][pair]) ** 2).mean())


def recognise(models: dict[str, GestureModel], clip: Clip) -> tuple[str, dict[str, float]]:
    """The gesture whose model has the lowest one-step score on ``clip``, and all scores."""
    scores = {g: one_step_score(m, clip) for g, m in models.items()}
    return min(scores, key=scores.get), scores



def has_likelihood(model) -> bool:
    """Whether a model (a GestureModel, a dynamics model or its class) offers
    ``log_likelihood(X, Y) -> (N,)``."""
    dyn = getattr(model, "dynamics", model)
    return callable(getattr(dyn, "log_likelihood", None))


def likelihood_horizon(model) -> int:
    """The frames ``h`` between the states a model's likelihood relates (``p(z[t+h] | z[t])``;
    1 for a model that does not say)."""
    return int(getattr(getattr(model, "dynamics", model), "likelihood_horizon", 1))


def likelihood_terms(model: GestureModel, clip: Clip) -> np.ndarray:
    """(T-1,) ``log p(z[t+h] | z[t])`` under the model for every start ``t`` (``h`` =
    :func:`likelihood_horizon`; NaN where either frame is missing or ``t + h`` is past the
    clip), in the (shared) standardised space: the terms whose mean is
    :func:`log_likelihood_score`."""
    if not has_likelihood(model):
        raise SmashgError(f"model {model.dynamics.name!r} has no log-likelihood; use recognition by one-step error")
    z = standardised_states(model, clip)
    h = likelihood_horizon(model)
    out = np.full(max(len(z) - 1, 0), np.nan)
    if len(z) <= h:
        return out
    ok = np.isfinite(z).all(axis=1)
    pair = ok[:-h] & ok[h:]
    X, Y = z[:-h][pair], z[h:][pair]
    if getattr(model, "order", 1) == 2 and getattr(model, "velocity_target", "rate") == "next":
        from ..dynamics.second_order import next_velocity_pairs

        Y = next_velocity_pairs(X, Y)  # the targets the model was fitted on (dynamics.second_order)
    if len(X):
        out[np.flatnonzero(pair)] = np.asarray(model.dynamics.log_likelihood(X, Y), dtype=np.float64)
    return out


def log_likelihood_score(model: GestureModel, clip: Clip) -> float:
    """Mean log-likelihood ``log p(z[t+h] | z[t])`` under the model over the clip's valid
    starts (see :func:`likelihood_terms`; higher = explained better; NaN without one)."""
    terms = likelihood_terms(model, clip)
    terms = terms[np.isfinite(terms)]
    return float(terms.mean()) if len(terms) else float("nan")


RECOGNITION_METHODS = ("one_step", "likelihood")

#: recognition by likelihood pulls each model's residual covariance this far towards the mean of
#: the competing models' (:func:`shared_likelihoods`); chosen with eflow's horizon
#: (``LIK_HORIZON_DEFAULT``) by ``experiments/tune_recognition.py`` on the built-in camera data,
#: and nested there: 96% (52/54) of the outer clips (docs/tuning.md)
SHARE_DEFAULT = 0.25


def shared_likelihoods(models: dict[str, GestureModel], share: float = SHARE_DEFAULT) -> dict[str, GestureModel]:
    """The gesture models with each likelihood's covariance pulled towards the mean of all of
    theirs: ``(1 - share) C_g + share mean_g C_g`` (``share`` in 0..1; 0: each its own).

    Why: a gesture whose model explains its own clips loosely (a broad covariance) otherwise
    wins on any clip that its true model explains less well than its training clips, whatever
    gesture it is: on the built-in camera data every one of eflow's misses went to the broadest
    model. With a shared part, the scores differ more by how far each prediction is from the
    clip than by how broad each model is. Models are returned unchanged unless every one has a
    likelihood covariance (eflow), the same horizon and the same standardised space (one
    shared standardiser, the default of ``train`` and ``evaluate``)."""
    share = float(share)
    if not 0.0 <= share <= 1.0:
        raise SmashgError(f"share must be in 0..1 (how far each covariance is pulled to the mean), got {share}")
    if share == 0.0 or len(models) < 2:
        return dict(models)
    dyns = [m.dynamics for m in models.values()]
    covs = [d.likelihood_covariance() if callable(getattr(d, "likelihood_covariance", None)) else None for d in dyns]
    if any(c is None for c in covs) or len({c.shape for c in covs}) != 1 or len({likelihood_horizon(d) for d in dyns}) != 1:
        return dict(models)
    first = next(iter(models.values())).standardizer
    if not all(np.array_equal(m.standardizer.mean, first.mean) and np.array_equal(m.standardizer.scale, first.scale)
               for m in models.values()):
        return dict(models)
    mean = np.mean(covs, axis=0)
    return {g: dataclasses.replace(m, dynamics=m.dynamics.with_likelihood_covariance((1.0 - share) * c + share * mean))
            for (g, m), c in zip(models.items(), covs)}


def recognise_by(models: dict[str, GestureModel], clip: Clip, method: str = "one_step",
                 share: float = SHARE_DEFAULT) -> tuple[str, dict[str, float]]:
    """The gesture whose model explains ``clip`` best, and every model's score:
    ``one_step`` -- lowest mean squared one-step residual (as :func:`recognise`);
    ``likelihood`` -- highest mean log-likelihood (models with ``log_likelihood`` only), their
    covariances shared by ``share`` (:func:`shared_likelihoods`)."""
    if method == "one_step":
        return recognise(models, clip)
    if method != "likelihood":
        raise SmashgError(f"unknown recognition method {method!r}; choose one of {', '.join(RECOGNITION_METHODS)}")
    scores = {g: log_likelihood_score(m, clip) for g, m in shared_likelihoods(models, share).items()}
    finite = {g: s for g, s in scores.items() if np.isfinite(s)}
    return (max(finite, key=finite.get) if finite else next(iter(scores))), scores


def confusion_matrix(pairs, labels: list[str]) -> np.ndarray:
    """(L, L) counts from ``(true, predicted)`` pairs: row = true label, column = predicted."""
    index = {g: i for i, g in enumerate(labels)}
    out = np.zeros((len(labels), len(labels)), dtype=int)
    for true, pred in pairs:
        out[index[true], index[pred]] += 1
    return out


def plot_confusion(matrix, labels: list[str], path: str | os.PathLike, title: str = "") -> Path:
    """Counts ``matrix[true, predicted]`` as a heat map, each cell annotated with its count
    (and the row's share of it); rows are the true gestures. Written atomically to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = np.asarray(matrix, dtype=float)
    rows = m.sum(axis=1, keepdims=True)
    share = np.divide(m, rows, out=np.zeros_like(m), where=rows > 0)
    n = len(labels)
    fig, ax = plt.subplots(figsize=(1.1 * n + 2.4, 1.0 * n + 1.6))
    im = ax.imshow(share, cmap="Blues", vmin=0.0, vmax=1.0)
    for i in range(n):
        for j in range(n):
            if m[i, j] or i == j:
                ax.text(j, i, f"{int(m[i, j])}\n{share[i, j]:.0%}", ha="center", va="center", fontsize=8,
                        color="white" if share[i, j] > 0.6 else "black")
    ax.set_xticks(range(n), labels, rotation=40, ha="right")
    ax.set_yticks(range(n), [f"{g} ({int(r)})" for g, r in zip(labels, rows[:, 0])])
    ax.set_xlabel("recognised as")
    ax.set_ylabel("true gesture (clips)")
    acc = np.trace(m) / m.sum() if m.sum() else float("nan")
    ax.set_title(f"{title}: accuracy {acc:.0%}" if title else f"accuracy {acc:.0%}")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="share of the row")
    path = atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png"))
    plt.close(fig)
    return path
