"""Held-out metrics: one-step error, rollout error (per frame, final pose, DTW), recognition.

Hand errors are mean per-joint distances in millimetres between wrist-centred keypoints
(the features carry no root position); generic states use the Euclidean distance in raw units.
"""
from __future__ import annotations

import numpy as np

from ..data.dataset import Clip
from ..dynamics import GestureModel
from ..errors import SmashgError
from ..features import FeatureSpec
from ..features import states_to_keypoints
from ..dynamics.second_order import model_clip_states, model_order, model_positions
from ..synthesis import Synthesis, first_valid, rollout


def dtw_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Dynamic time warping between sequences (Ta, K) and (Tb, K) -- or (Ta, J, 3) and
    (Tb, J, 3), where the frame distance is then the mean per-joint distance -- as the mean
    frame distance along the cheapest monotone alignment path."""
    dist = np.linalg.norm(a[:, None] - b[None, :], axis=-1)
    cost = dist.mean(axis=-1) if dist.ndim == 3 else dist
    Ta, Tb = cost.shape
    acc = np.full((Ta + 1, Tb + 1), np.inf)
    steps = np.zeros((Ta + 1, Tb + 1))
    acc[0, 0] = 0.0
    for i in range(1, Ta + 1):
        for j in range(1, Tb + 1):
            prev = min(((i - 1, j - 1), (i - 1, j), (i, j - 1)), key=lambda p: acc[p])
            acc[i, j] = acc[prev] + cost[i - 1, j - 1]
            steps[i, j] = steps[prev] + 1
    return float(acc[Ta, Tb] / steps[Ta, Tb])


class _Frames:
    """Turns standardised states into comparable frames: wrist-centred keypoints in mm, or raw states."""

    def __init__(self, model: GestureModel):
        self.model = model
        self.spec = FeatureSpec(**model.feature_spec) if model.feature_spec else None

    def __call__(self, z: np.ndarray) -> np.ndarray:
        raw = model_positions(self.model, self.model.standardizer.inverse(z))  # a second-order state's positions
        if self.spec is None:
            return raw
        k = states_to_keypoints(raw, self.spec)
        k = k - k[..., :1, :]
        return 1000.0 * k

    def error(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Per-frame error between frames ``a`` and ``b`` of the same shape."""
        if self.spec is None:
            return np.linalg.norm(a - b, axis=-1)
        return np.linalg.norm(a - b, axis=-1).mean(axis=-1)


def first_frame_rollout(model: GestureModel, clip: Clip) -> tuple[int, np.ndarray]:
    """``(t0, z)``: the clip's first valid frame ``t0`` and the study's map rolled out from it,
    as many steps as the clip has after it -- ``z`` (T - t0, D) standardised, ``z[0]`` the
    true frame -- the rollout that :func:`clip_metrics` scores."""
    z = standardised_states(model, clip)
    t0 = first_valid(z)
    traj = rollout(model, z[t0][None], steps=len(z) - 1 - t0)[0] if len(z) - 1 > t0 else z[t0][None]
    return t0, traj


def rollout_clip(model: GestureModel, clip: Clip, t0: int, traj: np.ndarray, model_name: str = "",
                 provenance: dict | None = None) -> Clip:
    """The rollout ``traj`` of :func:`first_frame_rollout` as a clip of the dataset format, as
    :meth:`Synthesis.to_dataset` makes them (keypoints with the held-out clip's wrist at ``t0``,
    ``features`` and ``states_std``; or ``states``), named and labelled as ``clip``; frames that
    are not finite (a diverged rollout) are masked invalid. ``provenance`` is added to its own."""
    spec = FeatureSpec(**model.feature_spec) if model.feature_spec else None
    with np.errstate(all="ignore"):
        raw = model_positions(model, model.standardizer.inverse(traj))  # positions (order 2: without the velocities)
        keypoints = None
        if spec is not None:
            root = None if spec.include_root else np.broadcast_to(clip.keypoints[t0, 0], raw.shape[:1] + (3,))
            keypoints = states_to_keypoints(raw, spec, root=root)[None]
    syn = Synthesis(traj[None], raw[None], keypoints, [clip.name], clip.label, delta=1.0, sigma=0.0, seed=0, solver="map")
    out = syn.to_dataset(fps=clip.fps, model_name=model_name).clips[0]
    out.name = clip.name
    if spec is not None:
        out.handedness = clip.handedness
    ok = np.isfinite(out.data.reshape(len(out), -1)).all(axis=1) & np.isfinite(raw).all(axis=1)
    out.mask = ok & out.mask
    out.provenance.update({"source": "evaluate", "held_out_clip": clip.name, "start_frame": int(t0),
                           "steps": int(len(traj) - 1), **dict(provenance or {})})
    return out


def clip_metrics(model: GestureModel, clip: Clip, rollout_from: tuple[int, np.ndarray] | None = None) -> dict[str, float]:
    """One-step and full-rollout errors of ``model`` on one clip (typically held out).

    ``rollout_from``: the ``(t0, z)`` of :func:`first_frame_rollout`, if already computed.

    - ``one_step``: mean error of ``z + f(z)`` against the next frame over valid pairs, and
      ``one_step_static`` the same for predicting no motion (a floor to beat);
    - ``one_step_rmse_std``: the same in standardised feature units (RMS over features);
    - ``rollout``: from the clip's own first valid frame, as many steps as the clip has, the
      mean error at matching times over valid frames; ``final``: at the last valid frame;
      ``dtw``: mean per-frame error after dynamic time warping;
    - for clips with the generator's ``keypoints_clean``: ``one_step_clean``, the one-step
      prediction against the noise-free next frame, and ``noise_floor``, the measured next
      frame against it.

    A second-order state at ``t`` already holds frame ``t + 1`` (its velocity is the forward
    difference), so for such a model every one-step figure scores the first frame the state does
    not hold: ``x + v`` of the predicted next state against frame ``t + 2`` (``one_step_static``:
    frame ``t + 1`` against it). The rollout figures are the same for both orders.
    """
    frames = _Frames(model)
    z = standardised_states(model, clip)
    ok = np.isfinite(z).all(axis=1)
    pair = ok[:-1] & ok[1:]
    x, y = z[:-1][pair], z[1:][pair]
    pred = model.step(x)
    fy = frames(y)
    fpred, fx, after = frames(pred), frames(x), np.flatnonzero(pair) + 1  # after: the frame scored
    if model_order(model) == 2:
        fpred, fx, fy, after = frames(_ahead(model, pred)), fy, frames(_ahead(model, y)), after + 1
    t0, traj = rollout_from if rollout_from is not None else first_frame_rollout(model, clip)
    valid = np.flatnonzero(ok[t0:])
    truth, sim = frames(z[t0:][valid]), frames(traj[valid])
    per_frame = frames.error(sim, truth)
    out = {
        "one_step": float(frames.error(fpred, fy).mean()),
        "one_step_static": float(frames.error(fx, fy).mean()),
        "one_step_rmse_std": float(np.sqrt(((pred - y) ** 2).mean())),
        "rollout": float(per_frame.mean()),
        "final": float(per_frame[-1]),
        "dtw": dtw_distance(sim, truth),
    }
    clean = clip.extra.get("keypoints_clean")
    if frames.spec is not None and clean is not None:
        # synthetic clips know the noise-free truth: how far are the prediction, and the
        # measured next frame itself (the noise floor), from it?
        clean = 1000.0 * (clean - clean[:, :1])
        out["one_step_clean"] = float(frames.error(fpred, clean[after]).mean())
        out["noise_floor"] = float(frames.error(fy, clean[after]).mean())
    return out


def _ahead(model: GestureModel, z: np.ndarray) -> np.ndarray:
    """Second-order standardised states ``(x, v)`` -> the same with ``x + v`` (the next frame) as positions."""
    raw = model.standardizer.inverse(z)
    d = raw.shape[-1] // 2
    raw[..., :d] = raw[..., :d] + raw[..., d:]
    return model.standardizer.transform(raw)


# ---------------------------------------------------------------------------------------
# Multi-step errors (cross-validation)


def standardised_states(model: GestureModel, clip: Clip) -> np.ndarray:
    """(T, D) states of ``clip`` in ``model``'s standardised space (NaN rows where masked; for a
    second-order model the positions and velocities, NaN where the velocity is undefined)."""
    return model.standardizer.transform(model_clip_states(model, clip))


def horizon_errors(model: GestureModel, clip: Clip, k: int = 5) -> np.ndarray:
    """(k,) mean error ``h`` steps ahead, for h = 1..k: from every frame ``t`` with frames
    ``t .. t+k`` all valid, ``h`` steps of the model from the true ``z[t]`` against ``z[t+h]``
    (in the units of :func:`clip_metrics`). NaN when the clip has no such window."""
    if int(k) < 1:
        raise SmashgError(f"k must be >= 1, got {k}")
    k = int(k)
    frames = _Frames(model)
    z = standardised_states(model, clip)
    ok = np.isfinite(z).all(axis=1)
    if len(z) <= k:
        return np.full(k, np.nan)
    starts = np.flatnonzero(np.lib.stride_tricks.sliding_window_view(ok, k + 1).all(axis=1))
    if not len(starts):
        return np.full(k, np.nan)
    sim = rollout(model, z[starts], steps=k)[:, 1:]  # (S, k, D), all starts in one batch
    truth = z[starts[:, None] + np.arange(1, k + 1)]
    with np.errstate(invalid="ignore", over="ignore"):
        err = frames.error(frames(sim), frames(truth))  # (S, k)
    err[np.isnan(err)] = np.inf  # the truth is finite: NaN means the model's rollout blew up
    return err.mean(axis=0)


def k_step_error(model: GestureModel, clip: Clip, k: int = 5) -> float:
    """Mean error ``k`` steps ahead from every valid start (see :func:`horizon_errors`)."""
    return float(horizon_errors(model, clip, k)[-1])


#: how many times a clip's length the long rollout of :func:`settling` runs
SETTLE_FACTOR = 3


def settling(model: GestureModel, clip: Clip, end_z: np.ndarray, factor: int = SETTLE_FACTOR) -> dict[str, float]:
    """Does the rollout settle at the gesture's end? From the clip's first valid frame, roll
    out ``factor`` times as many steps as the clip has, and compare (in the error's units):

    - ``end_long``: the long rollout's last frame against the mean of the real end poses
      ``end_z`` (M, D) (standardised last valid frames of the training clips);
    - ``end_spread``: the real end poses' own mean distance to that mean (what "within the
      end poses' spread" means);
    - ``drift``: the long rollout's last frame against its frame at the clip's own length
      (0 for a rollout that has come to rest).
    """
    frames = _Frames(model)
    z = standardised_states(model, clip)
    t0 = first_valid(z)
    n = max(len(z) - 1 - t0, 1)
    with np.errstate(all="ignore"):
        traj = rollout(model, z[t0][None], steps=factor * n)[0]
        ends = frames(np.asarray(end_z))
        centre = ends.mean(axis=0, keepdims=True)
        last, at_length = frames(traj[-1:]), frames(traj[n : n + 1])
        return {"end_long": float(frames.error(last, centre)[0]),
                "end_spread": float(frames.error(ends, np.broadcast_to(centre, ends.shape)).mean()),
                "drift": float(frames.error(last, at_length)[0])}


def end_states(model: GestureModel, clips: list[Clip]) -> np.ndarray:
    """(M, D) standardised last valid frames of ``clips`` (the real end poses)."""
    out = []
    for c in clips:
        z = standardised_states(model, c)
        ok = np.flatnonzero(np.isfinite(z).all(axis=1))
        out.append(z[ok[-1]])
    return np.stack(out)
