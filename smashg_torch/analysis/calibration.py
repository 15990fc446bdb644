"""Is a model's posterior honest? Its one-step bands against real frames, and the spread of
trajectories sampled from it against the real clips' spread.

In: a :class:`~smashg_torch.dynamics.GestureModel` with a posterior (the
``step_variance`` hook, e.g. the GP) and real clips. Out: JSON-able numbers.

- :func:`band_coverage` (calibration): for every valid pair of consecutive frames of the clips,
  the next frame ``z[t+1]`` against the model's band ``z[t] + f(z[t]) +- k s(z[t])`` (standardised
  units; ``s^2`` the predictive variance of the step). ``coverage`` is the share of the values
  (frame x free feature) inside the band -- for an honest Gaussian posterior
  ``erf(k / sqrt 2)``, 95.45% at ``k = 2`` (:func:`nominal`); ``joint`` is the share of frames
  whose whole standardised residual lies inside the ellipsoid of the same probability
  (``sum u^2 <= chi2_D quantile``), and ``rms`` the root mean square of ``u = residual / s``
  (1 for an honest model; above 1 the bands are too narrow, below too wide).
- :func:`heldout_calibration`: that, on held-out clips: fold j of every gesture is held out
  (clip j by sorted name -> fold ``j mod folds``, as :mod:`.crossval` assigns them), one model
  per gesture fitted on the rest, per gesture and overall.
- :func:`spread_comparison`: per gesture, trajectories sampled from the posterior
  (:func:`~smashg_torch.synthesis.posterior.sample_rollout`) from each real clip's first valid
  frame, as many steps as the clip has, against the real clips (and the mean field's
  rollouts from the same starts): the spread of the end poses (mean distance of the last
  frames to their mean, mean per-joint mm for hands) and of the durations (standard deviation
  of the frames from the first frame until the trajectory first comes within
  :data:`DURATION_FRACTION` of its start-to-end distance of its own last frame).
"""
from __future__ import annotations

import math

import numpy as np

from ..data.dataset import Clip, Dataset
from ..dynamics import GestureModel
from ..errors import SmashgError
from ..features import FeatureSpec, clip_states
from .evaluation import _Frames

#: the band's half-width in standard deviations
BAND_K = 2.0
#: a trajectory's duration: frames until it first comes within this share of its start-to-end
#: distance of its own last frame
DURATION_FRACTION = 0.25


def nominal(k: float = BAND_K) -> float:
    """The share of a Gaussian within ``k`` standard deviations (0.9545 at k = 2)."""
    return math.erf(k / math.sqrt(2.0))


def _states(model: GestureModel, clip: Clip) -> np.ndarray:
    spec = FeatureSpec(**model.feature_spec) if model.feature_spec else None
    return model.standardizer.transform(clip_states(clip, spec))


def standardised_residuals(model: GestureModel, clips: list[Clip], observation_noise: bool = True) -> np.ndarray:
    """(P, D_free) ``u = (z[t+1] - z[t] - f(z[t])) / s(z[t])`` over every valid pair of the
    clips, on the standardiser's free features."""
    from ..synthesis.posterior import check_posterior, transition_std

    check_posterior(model)
    free = model.standardizer.free
    out = []
    for clip in clips:
        z = _states(model, clip)
        ok = np.isfinite(z).all(axis=1)
        pair = ok[:-1] & ok[1:]
        if not pair.any():
            continue
        x, y = z[:-1][pair], z[1:][pair]
        s = transition_std(model, x, observation_noise)[:, free]
        out.append((y - x - model.f(x))[:, free] / s)
    if not out:
        raise SmashgError("no valid pair of consecutive frames to calibrate on")
    return np.concatenate(out)


def coverage_of(u: np.ndarray, k: float = BAND_K) -> dict:
    """The band numbers (see the module docstring) of standardised residuals ``u`` (P, D)."""
    from scipy.stats import chi2

    u = np.asarray(u, dtype=np.float64)
    inside = np.abs(u) <= k
    q = chi2.ppf(nominal(k), u.shape[1])
    return {"pairs": int(u.shape[0]), "values": int(u.size), "k": float(k), "nominal": nominal(k),
            "coverage": float(inside.mean()), "joint": float(((u * u).sum(axis=1) <= q).mean()),
            "all_inside": float(inside.all(axis=1).mean()), "rms": float(np.sqrt((u * u).mean()))}


def band_coverage(model: GestureModel, clips: list[Clip], k: float = BAND_K) -> dict:
    """The one-step band's coverage of ``clips``' frames under ``model`` (module docstring)."""
    return coverage_of(standardised_residuals(model, clips), k)


def heldout_calibration(dataset: Dataset, model_name: str = "gp", params: dict | None = None, folds: int = 3,
                        k: float = BAND_K, spec: FeatureSpec | None = FeatureSpec(), trainer: dict | None = None,
                        progress=None) -> dict:
    """Band coverage of held-out clips, per gesture and overall (module docstring). Each fold
    fits its own standardiser and models on the other folds' clips (``fit_models``)."""
    from ..dynamics.fitting import fit_models
    from .crossval import assign_folds

    fold_of, n = assign_folds(dataset, folds)
    u: dict[str, list[np.ndarray]] = {g: [] for g in dataset.labels}
    for f in range(n):
        train = [i for i, x in enumerate(fold_of) if x != f]
        models = fit_models(dataset, dataset.labels, model_name, params, spec, train_idx=train,
                            trainer=dict({"progress": False}, **(trainer or {})))
        for g in dataset.labels:
            held = [c for c, x in zip(dataset.clips, fold_of) if x == f and c.label == g]
            if held:
                u[g].append(standardised_residuals(models[g], held))
        if progress is not None:
            progress(f)
    per = {g: coverage_of(np.concatenate(v), k) for g, v in u.items() if v}
    return {"folds": n, "model": model_name, "per_gesture": per,
            "overall": coverage_of(np.concatenate([np.concatenate(v) for v in u.values() if v]), k)}


def durations(frames: np.ndarray, fraction: float = DURATION_FRACTION, error=None) -> np.ndarray:
    """(N,) frames from the first until each trajectory of ``frames`` (N, T, ...) first comes
    within ``fraction`` of its start-to-end distance of its own last frame. ``error(a, b)``: the
    per-frame distance (default: Euclidean over the last axis)."""
    error = error or (lambda a, b: np.linalg.norm(a - b, axis=-1))
    out = []
    for tr in frames:
        d = error(tr, np.broadcast_to(tr[-1], tr.shape))
        close = np.flatnonzero(d <= fraction * d[0])
        out.append(int(close[0]) if len(close) else len(tr) - 1)
    return np.asarray(out, dtype=np.float64)


def end_spread(ends: np.ndarray, error=None) -> float:
    """Mean distance of the end poses (N, ...) to their mean."""
    error = error or (lambda a, b: np.linalg.norm(a - b, axis=-1))
    centre = ends.mean(axis=0, keepdims=True)
    return float(error(ends, np.broadcast_to(centre, ends.shape)).mean())


def _trajectory_stats(frames: _Frames, trajs: list[np.ndarray]) -> dict:
    f = [frames(t) for t in trajs]
    ends = np.stack([x[-1] for x in f])
    dur = np.concatenate([durations(x[None], error=frames.error) for x in f])
    return {"n": len(trajs), "end_spread": end_spread(ends, frames.error), "duration_mean": float(dur.mean()),
            "duration_sd": float(dur.std(ddof=1)) if len(dur) > 1 else 0.0}


def spread_comparison(model: GestureModel, clips: list[Clip], samples: int = 4, seed: int = 0, solver: str = "map",
                      scale: float = 1.0, sampler=None) -> dict:
    """Real clips against ``samples`` posterior samples per clip and the mean field, per the
    module docstring: ``real``, ``sampled``, ``mean`` (each ``n``, ``end_spread``,
    ``duration_mean``, ``duration_sd``) and the ratios sampled / real. ``sampler(model, z0,
    steps, rng)``: another way to sample (N, steps + 1, D) trajectories (default:
    :func:`~smashg_torch.synthesis.posterior.sample_rollout` with ``solver`` and ``scale``)."""
    from ..synthesis import first_valid, rollout
    from ..synthesis.posterior import sample_rollout

    frames = _Frames(model)
    rng = np.random.default_rng(seed)
    real, sampled, mean = [], [], []
    for clip in clips:
        z = _states(model, clip)
        ok = np.flatnonzero(np.isfinite(z).all(axis=1))
        t0 = first_valid(z)
        real.append(z[ok])
        steps = int(ok[-1] - t0)
        if steps < 1:
            continue
        with np.errstate(all="ignore"):
            mean.append(rollout(model, z[t0][None], steps)[0])
            z0 = np.repeat(z[t0][None], samples, 0)
            sampled.extend(sample_rollout(model, z0, steps, 1.0, rng, solver, scale) if sampler is None
                           else sampler(model, z0, steps, rng))
    out = {"real": _trajectory_stats(frames, real), "sampled": _trajectory_stats(frames, sampled),
           "mean": _trajectory_stats(frames, mean), "samples_per_clip": samples, "scale": scale,
           "duration_fraction": DURATION_FRACTION}
    for key in ("end_spread", "duration_sd"):
        r = out["real"][key]
        out[f"{key}_ratio"] = out["sampled"][key] / r if r > 0 else float("inf")
    return out
