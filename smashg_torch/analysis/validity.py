"""Is it a hand? Validity metrics for real clips and synthesised hand trajectories.

Error against a real clip says how close a synthesis is; these say whether what it draws
could be a hand at all, for any trajectory of keypoints ``(T, 21, 3)`` in metres:

- **palm rigidity** (``palm_mm``): the wrist and the four finger knuckles form a rigid
  palm, so their 10 pairwise distances should stay what they are in the real hand: the mean
  over frames and pairs of |distance - reference|, in mm, the reference being the median
  distance in the real clip (a synthesis: the clip it started from; a real clip: itself, so
  that its figure is the data's own jitter).
- **bone-length change** (``bone_mm``, ``bone_max_mm``): the same for the 20 bone lengths,
  mean and largest.
- **joint limits** (``limit_deg``, ``limit_frames``): the hand mesh fitted by the batched IK
  (:func:`smashg_torch.hand_model.ik.fit_keypoints`) with a soft joint-limit penalty, so that it
  follows the keypoints: how far its angles lie outside the anatomical limits -- the
  mean violation in degrees, the share of frames beyond them by more than
  :data:`LIMIT_TOL_DEG`, and ``ik_mm``, how far the fitted hand stays from the keypoints.
- **consistency** (``consistency``): for a model's standardised states ``z``, the largest
  difference (standardised units) between ``z`` and ``encode(decode(z))``: a state that
  describes a hand comes back unchanged; one whose palm has folded, whose index knuckle has
  crossed the wrist or whose Euler angles left their range does not.

:func:`compare` puts a synthesis's figures beside the real clips' (ratio: 1 = as valid as the
data, which carries the pose estimator's jitter; a synthesis cannot be expected to beat it).
"""
from __future__ import annotations

from itertools import combinations

import numpy as np

from ..errors import SmashgError
from ..layout import BONES, INDEX_MCP, MIDDLE_MCP, PINKY_MCP, RING_MCP, WRIST

#: the rigid part of the hand: the wrist and the four finger knuckles
PALM_KEYPOINTS = (WRIST, INDEX_MCP, MIDDLE_MCP, RING_MCP, PINKY_MCP)
PALM_PAIRS = tuple(combinations(PALM_KEYPOINTS, 2))
#: an IK angle this far outside its anatomical limit (degrees) counts as a violation
LIMIT_TOL_DEG = 10.0
#: the IK's joint-limit penalty while measuring (its default, 100, holds every fit inside the
#: limits; at 1 a fit follows the keypoints past them, so a violation shows: on the built-in
#: real clips the median frame is 2.6 deg outside, 9% of frames more than 10 deg)
LIMIT_WEIGHT = 1.0
METRICS = ("palm_mm", "bone_mm", "bone_max_mm", "limit_deg", "limit_frames", "ik_mm", "consistency")


def _valid(kp: np.ndarray) -> np.ndarray:
    kp = np.asarray(kp, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[1:] != (21, 3):
        raise ValueError(f"expected keypoints of shape (T, 21, 3), got {kp.shape}")
    return kp[np.isfinite(kp).all(axis=(1, 2))]


def palm_distances(kp: np.ndarray) -> np.ndarray:
    """(..., 21, 3) -> (..., 10) distances between the palm keypoints."""
    a = np.array([p for p, _ in PALM_PAIRS])
    b = np.array([q for _, q in PALM_PAIRS])
    return np.linalg.norm(kp[..., a, :] - kp[..., b, :], axis=-1)


def bone_lengths(kp: np.ndarray) -> np.ndarray:
    """(..., 21, 3) -> (..., 20) bone lengths."""
    p = np.array([p for p, _ in BONES])
    c = np.array([c for _, c in BONES])
    return np.linalg.norm(kp[..., c, :] - kp[..., p, :], axis=-1)


def _reference(kp: np.ndarray, ref: np.ndarray | None, fn) -> np.ndarray:
    """The per-pair (or per-bone) reference: the median over the frames of ``ref`` (the real
    clip a synthesis started from), or of ``kp`` itself."""
    base = kp if ref is None else _valid(ref)
    return np.median(fn(base), axis=0)


def palm_rigidity(kp: np.ndarray, ref: np.ndarray | None = None) -> float:
    """Mean over frames and the 10 palm distances of |distance - reference| (mm); the
    reference is the median distance in ``ref`` (default: ``kp`` itself)."""
    kp = _valid(kp)
    if not len(kp):
        return float("nan")
    d = palm_distances(kp)
    return float(1000.0 * np.abs(d - _reference(kp, ref, palm_distances)).mean())


def bone_change(kp: np.ndarray, ref: np.ndarray | None = None) -> tuple[float, float]:
    """(mean, largest) over frames and bones of |bone length - reference length| (mm); the
    reference is the median length in ``ref`` (default: ``kp`` itself)."""
    kp = _valid(kp)
    if not len(kp):
        return float("nan"), float("nan")
    dev = np.abs(bone_lengths(kp) - _reference(kp, ref, bone_lengths))
    return float(1000.0 * dev.mean()), float(1000.0 * dev.max())


def joint_limits(kp: np.ndarray, hand="builtin") -> tuple[float, float, float]:
    """Fit the hand model to the trajectory with a soft joint-limit penalty
    (:data:`LIMIT_WEIGHT`); (mean violation of the anatomical limits by the fitted angles
    over the frames in degrees, share of frames beyond them by more than
    :data:`LIMIT_TOL_DEG`, mean distance of the fitted keypoints from the targets in mm)."""
    import warnings

    from ..hand_model.ik import IKSettings, fit_keypoints

    kp = _valid(kp)
    nan = float("nan")
    if not len(kp):
        return nan, nan, nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            poses = fit_keypoints(kp, hand=hand, log=lambda m: None, settings=IKSettings(limit_weight=LIMIT_WEIGHT))
        except SmashgError:  # no frame with a defined palm: nothing to fit
            return nan, nan, nan
    clipped = np.asarray(poses["clipped_deg"], dtype=np.float64)
    clipped = clipped[np.isfinite(clipped)]
    if not len(clipped):
        return nan, nan, nan
    return float(clipped.mean()), float((clipped > LIMIT_TOL_DEG).mean()), float(1000.0 * np.nanmean(poses["residual"]))


def consistency(model, z: np.ndarray) -> float:
    """Largest |transform(encode(decode(inverse(z)))) - z| over valid frames and the free
    features, in standardised units (0 for generic state models)."""
    from ..features import FeatureSpec, decode, encode

    if not model.feature_spec:
        return 0.0
    spec = FeatureSpec(**model.feature_spec)
    z = np.asarray(z, dtype=np.float64).reshape(-1, model.dim)
    z = z[np.isfinite(z).all(axis=1)]
    if not len(z):
        return float("nan")
    std = model.standardizer
    if getattr(model, "order", 1) == 2:  # a second-order state: its position half
        from ..dynamics import Standardizer

        d = model.dim // 2
        z, std = z[:, :d], Standardizer(std.mean[:d], std.scale[:d], std.fixed[:d])
    with np.errstate(all="ignore"):
        try:
            back = std.transform(encode(decode(std.inverse(z), spec), spec))
        except ValueError:  # a degenerate palm: as inconsistent as it gets
            return float("inf")
    d = np.abs(back - std.pin(z))[:, std.free]
    return float(np.nanmax(d)) if np.isfinite(d).any() else float("inf")


def trajectory_validity(kp: np.ndarray, model=None, z: np.ndarray | None = None, ik: bool = True, hand="builtin",
                        ref: np.ndarray | None = None) -> dict:
    """Every metric of the module docstring for one trajectory ``(T, 21, 3)`` (metres);
    ``ref``: the real clip (T', 21, 3) whose palm and bones it should keep (a synthesis's
    start clip; default: the trajectory itself); ``consistency`` needs the model and its
    standardised states ``z`` (T, D)."""
    bone, bone_max = bone_change(kp, ref)
    out = {"palm_mm": palm_rigidity(kp, ref), "bone_mm": bone, "bone_max_mm": bone_max}
    if ik:
        out["limit_deg"], out["limit_frames"], out["ik_mm"] = joint_limits(kp, hand)
    if model is not None and z is not None:
        out["consistency"] = consistency(model, z)
    return out


def summarise(rows: list[dict]) -> dict:
    """Mean of each metric over trajectories (``consistency``, ``bone_max_mm``: the largest)."""
    out = {}
    for key in METRICS:
        vals = np.array([r[key] for r in rows if key in r and r[key] is not None], dtype=np.float64)
        if not len(vals):
            continue
        out[key] = float(vals.max() if key in ("consistency", "bone_max_mm") else vals.mean())
    out["n"] = len(rows)
    return out


def validity_of(trajectories, models=None, zs=None, ik: bool = True, hand="builtin", refs=None) -> dict:
    """:func:`summarise` of :func:`trajectory_validity` over a list of (T, 21, 3) arrays
    (``models``: one for all or a list; ``zs``, ``refs``: lists or None)."""
    rows = []
    for i, kp in enumerate(trajectories):
        model = models[i] if isinstance(models, (list, tuple)) else models
        z = None if zs is None else zs[i]
        rows.append(trajectory_validity(kp, model, z, ik, hand, None if refs is None else refs[i]))
    return summarise(rows)


def compare(synth: dict, real: dict) -> dict:
    """``{metric: {"synth", "real", "ratio"}}``: ratio = synth / real (1 = as valid as the data)."""
    out = {}
    for key in METRICS:
        if key in synth and key in real:
            r = real[key]
            ratio = synth[key] / r if r and np.isfinite(r) and r > 0 else None
            out[key] = {"synth": synth[key], "real": r, "ratio": ratio}
    return out


def markdown_table(rows: dict[str, dict]) -> str:
    """``{name: summary}`` (e.g. "real clips", "synthesis") -> a markdown table of the metrics."""
    head = ("| trajectories | n | palm rigidity (mm) | bone-length change (mm) | largest bone change (mm) "
            "| IK limit violation (deg) | frames over limits | IK residual (mm) | encode(decode(z)) |")
    lines = [head, "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def fmt(v, pct=False):
        if v is None or (isinstance(v, float) and not np.isfinite(v)):
            return "n/a" if v is None else str(v)
        return f"{100 * v:.0f}%" if pct else (f"{v:.2g}" if v < 0.01 else f"{v:.2f}")

    for name, s in rows.items():
        lines.append(f"| {name} | {s.get('n', '')} | {fmt(s.get('palm_mm'))} | {fmt(s.get('bone_mm'))} | "
                     f"{fmt(s.get('bone_max_mm'))} | {fmt(s.get('limit_deg'))} | {fmt(s.get('limit_frames'), True)} | "
                     f"{fmt(s.get('ik_mm'))} | "
                     f"{fmt(s.get('consistency'))} |")
    return "\n".join(lines)


def real_clips_validity(clips, ik: bool = True, hand="builtin") -> dict:
    """:func:`validity_of` real hand clips (each against itself: the data's own jitter)."""
    return validity_of([c.keypoints[c.mask] for c in clips], ik=ik, hand=hand)


def synthesis_validity(syn, model, start_clips, ik: bool = True, hand="builtin") -> dict:
    """:func:`validity_of` a :class:`~smashg_torch.synthesis.Synthesis` of hands, each
    trajectory against the real clip it started from."""
    by_name = {c.name: c.keypoints[c.mask] for c in start_clips}
    refs = [by_name.get(s) for s in syn.starts]
    return validity_of(list(syn.keypoints), model, list(syn.z), ik=ik, hand=hand, refs=refs)
