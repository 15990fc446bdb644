"""Temporal filters against landmark jitter.

:class:`OneEuroFilter` is the 1-euro filter of Casiez, Roussel and Vogel (CHI 2012): an
exponential low-pass filter whose cut-off frequency rises with the signal's speed, so that a
hand held still is smoothed hard (little jitter) while a fast movement is followed with little
lag. Per sample, with time step ``dt`` and ``alpha(fc) = 1 / (1 + 1 / (2 pi fc dt))``::

    dx     = (x - x_prev_filtered) / dt                      # raw speed
    dx_hat = dx_hat_prev + alpha(d_cutoff) (dx - dx_hat_prev) # smoothed speed
    fc     = min_cutoff + beta |dx_hat|                       # adaptive cut-off (Hz)
    x_hat  = x_hat_prev + alpha(fc) (x - x_hat_prev)

Tuning: lower ``min_cutoff`` for less jitter at rest (more lag), raise ``beta`` for less lag
in fast moves. ``beta`` is in units of 1 / (signal unit): a filter for metres needs a beta
about ``pixels per metre`` times larger than one for pixels (:func:`filter_keypoints` scales it).

The filter works on arrays of any shape (every element filtered independently) and accepts
irregular time stamps. A constant signal passes unchanged.
"""
from __future__ import annotations

import math

import numpy as np

#: defaults for world landmarks in metres at video rates (hand articulation, jitter of a few mm)
DEFAULT_MIN_CUTOFF = 1.0
DEFAULT_BETA = 50.0
DEFAULT_D_CUTOFF = 1.0


def smoothing_factor(cutoff, dt: float):
    """alpha of an exponential filter with cut-off ``cutoff`` (Hz) at time step ``dt`` (s)."""
    tau = 1.0 / (2.0 * math.pi * np.asarray(cutoff, dtype=np.float64))
    return 1.0 / (1.0 + tau / dt)


class OneEuroFilter:
    """The 1-euro filter on arrays of a fixed shape.

    min_cutoff: minimum cut-off frequency in Hz (> 0); beta: speed coefficient (>= 0), in
    1 / (signal unit); d_cutoff: cut-off of the speed estimate in Hz (> 0).

    ``f(x, t)`` filters one sample taken at time ``t`` seconds (strictly increasing); ``f(x)``
    with ``freq`` given uses ``1 / freq`` steps. :meth:`reset` forgets the history (call it at
    a gap in the signal).
    """

    def __init__(self, min_cutoff: float = DEFAULT_MIN_CUTOFF, beta: float = DEFAULT_BETA,
                 d_cutoff: float = DEFAULT_D_CUTOFF, freq: float | None = None):
        if not (min_cutoff > 0 and d_cutoff > 0 and beta >= 0):
            raise ValueError(f"one-euro filter: need min_cutoff > 0, d_cutoff > 0, beta >= 0; got "
                             f"{min_cutoff}, {d_cutoff}, {beta}")
        if freq is not None and not freq > 0:
            raise ValueError(f"one-euro filter: freq must be positive, got {freq}")
        self.min_cutoff, self.beta, self.d_cutoff, self.freq = float(min_cutoff), float(beta), float(d_cutoff), freq
        self.reset()

    def reset(self) -> None:
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None
        self._t: float | None = None

    def __call__(self, x, t: float | None = None) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if t is None:
            if self.freq is None:
                raise ValueError("one-euro filter: give the time stamp t or construct the filter with freq")
            t = (self._t + 1.0 / self.freq) if self._t is not None else 0.0
        if self._x is None:
            self._x, self._dx, self._t = x.copy(), np.zeros_like(x), float(t)
            return x.copy()
        if x.shape != self._x.shape:
            raise ValueError(f"one-euro filter: sample shape {x.shape} differs from {self._x.shape}")
        dt = float(t) - self._t
        if not dt > 0:
            raise ValueError(f"one-euro filter: time stamps must increase (got {t} after {self._t})")
        dx = (x - self._x) / dt
        self._dx = self._dx + smoothing_factor(self.d_cutoff, dt) * (dx - self._dx)
        cutoff = self.min_cutoff + self.beta * np.abs(self._dx)
        self._x = self._x + smoothing_factor(cutoff, dt) * (x - self._x)
        self._t = float(t)
        return self._x.copy()

    def filter_sequence(self, xs, times=None) -> np.ndarray:
        """Filter a whole sequence ``xs`` (T, ...) from a fresh state; ``times`` (T,) seconds,
        default ``k / freq``."""
        xs = np.asarray(xs, dtype=np.float64)
        if times is None:
            if self.freq is None:
                raise ValueError("one-euro filter: give times or construct the filter with freq")
            times = np.arange(len(xs)) / self.freq
        self.reset()
        return np.stack([self(x, t) for x, t in zip(xs, times)]) if len(xs) else xs.copy()


def filter_segments(xs, valid, times, *, min_cutoff=DEFAULT_MIN_CUTOFF, beta=DEFAULT_BETA,
                    d_cutoff=DEFAULT_D_CUTOFF) -> np.ndarray:
    """Filter ``xs`` (T, ...) run by run of consecutive ``valid`` (T,) frames, restarting after
    every invalid one; invalid frames are returned unchanged."""
    xs = np.asarray(xs, dtype=np.float64)
    out = xs.copy()
    valid = np.asarray(valid, dtype=bool)
    times = np.asarray(times, dtype=np.float64)
    f = OneEuroFilter(min_cutoff, beta, d_cutoff)
    for start, stop in runs(valid):
        out[start:stop] = f.filter_sequence(xs[start:stop], times[start:stop])
    return out


def runs(flags) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` of the runs of True in a 1-D bool array (stop exclusive)."""
    flags = np.asarray(flags, dtype=bool)
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def filter_keypoints(world, image, valid, times, *, min_cutoff=DEFAULT_MIN_CUTOFF, beta=DEFAULT_BETA,
                     d_cutoff=DEFAULT_D_CUTOFF):
    """1-euro filter world (T, 21, 3) metres and image (T, 21, 3) pixel landmarks alike.

    ``beta`` is for metres; the image landmarks get ``beta`` divided by the clip's median
    pixels-per-metre (hand size in the image over hand size in the world), so both are
    smoothed with the same cut-off for the same movement. Returns (world, image)."""
    world = np.asarray(world, dtype=np.float64)
    image = np.asarray(image, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    scale = pixels_per_metre(world[valid], image[valid])
    w = filter_segments(world, valid, times, min_cutoff=min_cutoff, beta=beta, d_cutoff=d_cutoff)
    i = filter_segments(image, valid, times, min_cutoff=min_cutoff, beta=beta / scale, d_cutoff=d_cutoff)
    return w, i


def pixels_per_metre(world, image) -> float:
    """Median over frames of (image hand extent in px) / (world hand extent in m); 1 if unknown."""
    world, image = np.asarray(world, dtype=np.float64), np.asarray(image, dtype=np.float64)
    if world.size == 0:
        return 1.0
    size_w = np.linalg.norm(world[:, :, :2] - world[:, :, :2].mean(axis=1, keepdims=True), axis=2).mean(axis=1)
    size_i = np.linalg.norm(image[:, :, :2] - image[:, :, :2].mean(axis=1, keepdims=True), axis=2).mean(axis=1)
    ok = (size_w > 1e-6) & np.isfinite(size_w) & np.isfinite(size_i)
    return float(np.median(size_i[ok] / size_w[ok])) if ok.any() else 1.0


def jitter(xs, valid=None) -> float:
    """RMS of the second difference along time of ``xs`` (T, ...) over runs of valid frames:
    a simple jitter measure (0 for a constant or linearly moving signal)."""
    xs = np.asarray(xs, dtype=np.float64)
    valid = np.ones(len(xs), bool) if valid is None else np.asarray(valid, dtype=bool)
    acc = [np.diff(xs[a:b], n=2, axis=0) for a, b in runs(valid) if b - a >= 3]
    if not acc:
        return float("nan")
    acc = np.concatenate([a.reshape(len(a), -1) for a in acc])
    return float(np.sqrt(np.mean(acc ** 2)))
