"""A skeleton adapter: the pose estimator's keypoints mapped onto the dataset's skeleton.

MediaPipe's hand skeleton is not the built-in one: on rendered videos of built-in clips its
keypoints are 12 mm off the truth after a similarity alignment, with the thumb and the index
knuckle displaced the same way in every frame, so gesture models trained on the built-in
keypoints recognise none of the recovered clips (``experiments/video_roundtrip.py``). The
adapter learns that systematic difference from pairs of frames -- the keypoints the estimator
recovered from a rendered video and the truth keypoints of the same frame -- and undoes it.

It works in the estimated hand's own palm frame (:func:`smashg_torch.features.palm_frame`):
each frame's keypoints ``k`` (21, 3) become wrist-centred palm-frame coordinates
``x = R (k - k[wrist])`` (63 values); the truth of the same frame, in the SAME (estimated)
palm frame, ``y = R (truth - truth[wrist])``, is the target, so the map also corrects how the
estimated palm is turned; the adapted keypoints are ``k[wrist] + R^T y_hat``. The map is
affine, ``y_hat = x W[:63] + W[63]`` (:attr:`SkeletonAdapter.weights`, (64, 63)), fitted by
closed-form least squares with a ridge penalty ``ridge * N * mean(x^2) * |W[:63] - I|^2``
pulling it toward the identity (the bias is not penalised). Forms (``form``):

- ``offset``: identity plus a constant offset per coordinate (63 parameters);
- ``joint-affine``: each joint's 3 coordinates an affine function of that joint's own
  (12 per joint): per-joint scale, shear and offset;
- ``linear``: all 63 coordinates an affine function of all 63 (4032 parameters).

Fit only on training clips' videos; the held-out clips never enter the fit. Saved as ``.npz``
(no pickle): ``format``, ``version``, ``form``, ``ridge``, ``frames``, ``weights``.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SmashgError
from ..layout import NUM_KEYPOINTS, WRIST

FORMS = ("offset", "joint-affine", "linear")
FORMAT = "smashg-skeleton-adapter"
VERSION = 1
_D = 3 * NUM_KEYPOINTS


def _check(name: str, k) -> np.ndarray:
    k = np.asarray(k, dtype=np.float64)
    if k.ndim < 2 or k.shape[-2:] != (NUM_KEYPOINTS, 3):
        raise SmashgError(f"{name}: expected keypoints of shape (..., 21, 3), got {k.shape}")
    return k


def _frames(k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wrist-centred palm-frame coordinates (N, 63) of finite frames ``k`` (N, 21, 3), and the
    palm rotations (N, 3, 3)."""
    from ..features import palm_frame

    try:
        R = palm_frame(k)
    except ValueError as exc:
        raise SmashgError(f"skeleton adapter: {exc}") from None
    local = np.einsum("nij,nkj->nki", R, k - k[:, WRIST : WRIST + 1])
    return local.reshape(len(k), _D), R


@dataclass(frozen=True)
class SkeletonAdapter:
    """An affine map of wrist-centred palm-frame coordinates (see the module docstring)."""

    weights: np.ndarray  # (64, 63): rows 0..62 the linear part, row 63 the bias
    form: str = "linear"
    ridge: float = 0.0
    frames: int = 0  # frame pairs it was fitted on

    def __post_init__(self):
        w = np.asarray(self.weights, dtype=np.float64)
        if w.shape != (_D + 1, _D) or not np.isfinite(w).all():
            raise SmashgError(f"skeleton adapter: weights must be finite, shape {(_D + 1, _D)}, got {w.shape}")
        if self.form not in FORMS:
            raise SmashgError(f"skeleton adapter: unknown form {self.form!r}; choose one of {', '.join(FORMS)}")
        object.__setattr__(self, "weights", w)

    @classmethod
    def identity(cls) -> "SkeletonAdapter":
        return cls(np.vstack([np.eye(_D), np.zeros((1, _D))]), "offset")

    def apply(self, keypoints) -> np.ndarray:
        """Keypoints (..., 21, 3) in the estimator's skeleton -> the dataset's; frames with a
        NaN pass through as they are (NaN)."""
        k = _check("keypoints", keypoints)
        flat = k.reshape(-1, NUM_KEYPOINTS, 3)
        out = flat.copy()
        ok = np.isfinite(flat).all(axis=(1, 2))
        if ok.any():
            x, R = _frames(flat[ok])
            y = (x @ self.weights[:_D] + self.weights[_D]).reshape(-1, NUM_KEYPOINTS, 3)
            out[ok] = flat[ok][:, WRIST : WRIST + 1] + np.einsum("nji,nkj->nki", R, y)
        return out.reshape(k.shape)

    def save(self, path) -> Path:
        from ..fileio import atomic_write

        path = Path(path)
        if path.suffix != ".npz":
            raise SmashgError(f"{path}: a skeleton adapter is saved as .npz")

        def write(tmp):
            with open(tmp, "wb") as f:
                np.savez(f, format=np.array(FORMAT), version=np.array(VERSION), form=np.array(self.form),
                         ridge=np.array(self.ridge), frames=np.array(self.frames), weights=self.weights)

        return atomic_write(path, write)


def load_adapter(path: str | os.PathLike) -> SkeletonAdapter:
    """Read a :meth:`SkeletonAdapter.save` file (no pickle); a missing or wrong file raises
    :class:`SmashgError` naming it."""
    from ..fileio import read_npz

    z = read_npz(path, "skeleton adapter", error=SmashgError)
    if str(z.get("format", "")) != FORMAT or "weights" not in z:
        raise SmashgError(f"{path}: not a skeleton adapter file (format {FORMAT!r})")
    if int(z.get("version", -1)) != VERSION:
        raise SmashgError(f"{path}: skeleton adapter version {int(z.get('version', -1))}, this code reads {VERSION}")
    try:
        return SkeletonAdapter(z["weights"], str(z["form"]), float(z["ridge"]), int(z["frames"]))
    except (KeyError, ValueError, TypeError) as exc:
        raise SmashgError(f"{path}: malformed skeleton adapter ({exc})") from None


def paired_frames(pred, truth) -> tuple[np.ndarray, np.ndarray]:
    """The frames where both ``pred`` and ``truth`` (N, 21, 3) are finite: (x, y) (M, 63), the
    estimated keypoints and the truth in the estimated hand's wrist-centred palm frame."""
    p, t = _check("pred", pred), _check("truth", truth)
    if p.shape != t.shape:
        raise SmashgError(f"skeleton adapter: pred {p.shape} and truth {t.shape} differ in shape")
    p, t = p.reshape(-1, NUM_KEYPOINTS, 3), t.reshape(-1, NUM_KEYPOINTS, 3)
    ok = np.isfinite(p).all(axis=(1, 2)) & np.isfinite(t).all(axis=(1, 2))
    if not ok.any():
        raise SmashgError("skeleton adapter: no frame where both the estimate and the truth are finite")
    x, R = _frames(p[ok])
    y = np.einsum("nij,nkj->nki", R, t[ok] - t[ok][:, WRIST : WRIST + 1]).reshape(-1, _D)
    return x, y


def _solve(A: np.ndarray, D: np.ndarray, lam: float) -> np.ndarray:
    """argmin |A W - D|^2 + lam |W[:-1]|^2 (the last column of A is the constant 1)."""
    P = np.eye(A.shape[1])
    P[-1, -1] = 0.0
    G = A.T @ A + lam * P
    return np.linalg.lstsq(G, A.T @ D, rcond=None)[0]


def fit_adapter(pred, truth, form: str = "joint-affine", ridge: float = 1e-3) -> SkeletonAdapter:
    """Fit a :class:`SkeletonAdapter` on frame pairs: ``pred`` (N, 21, 3) the estimator's
    keypoints, ``truth`` (N, 21, 3) the same frames' truth (both metres, the same camera axes;
    frames with a NaN in either are left out)."""
    if form not in FORMS:
        raise SmashgError(f"skeleton adapter: unknown form {form!r}; choose one of {', '.join(FORMS)}")
    if not (np.isfinite(ridge) and ridge >= 0):
        raise SmashgError(f"skeleton adapter: ridge must be >= 0, got {ridge}")
    x, y = paired_frames(pred, truth)
    n = len(x)
    W = np.vstack([np.eye(_D), np.zeros((1, _D))])
    d = y - x  # fit the departure from the identity
    lam = ridge * n * float(np.mean(x ** 2))
    if form == "offset":
        W[_D] = d.mean(axis=0)
    elif form == "linear":
        if n < 2:
            raise SmashgError(f"skeleton adapter: {n} frame pair(s) is too few for the linear form")
        W += _solve(np.hstack([x, np.ones((n, 1))]), d, lam)
    else:
        for j in range(NUM_KEYPOINTS):
            c = slice(3 * j, 3 * j + 3)
            if j == WRIST:  # the wrist is the origin on both sides
                continue
            Wj = _solve(np.hstack([x[:, c], np.ones((n, 1))]), d[:, c], lam)
            W[c, c] += Wj[:3]
            W[_D, c] = Wj[3]
    return SkeletonAdapter(W, form, float(ridge), n)
