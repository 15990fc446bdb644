"""Recognising a gesture as it unfolds, frame by frame: a sliding window over the gesture models.

In: one trained model per gesture and hand keypoints arriving one frame at a time (from a
stream: :mod:`smashg_torch.pose.stream`). Out: per frame, every model's score over the sliding
window, the best gesture with a confidence, the onset of the motion, and -- once it is sure --
the decision and when it came; :func:`run_live` puts a pose backend and the stream in front.

The recogniser (:class:`LiveRecogniser`):

- the **onset** is the first of ``confirm`` frames in a row whose hand is more than
  ``onset_mm`` away from its resting pose: the mean per-joint distance, millimetres, of the
  keypoints to a fixed *reference* pose, both centred on their centroid (where the hand is
  does not count, only its pose and orientation) -- a distance from a reference, not a
  frame-to-frame speed, so a smooth or a slow gesture reaches it as surely as a quick one, and
  the estimator's jitter (a frame at a time) does not. Before it the hand is resting (every
  gesture starts from the same fist) and nothing is scored. The reference is the mean of the
  first ``rest`` resting frames after a hand appears (after ``rest_frames`` frames without
  one) or after re-arming, and is then held fixed; it is moved only when the hand has stayed
  still at another place for ``settle`` frames (the two halves of those frames' means less
  than ``still_mm`` apart, net of the jitter within them), to the mean of the later half --
  so a resting hand that drifts or is put down elsewhere is not a gesture. A gesture moving
  faster than about ``still_mm / (settle / 2)`` mm a frame at its peak (0.3 by default; the
  built-in clips' slowest peak is 1.8) is never taken for such a drift;
- the **scores** are the batch recogniser's over the last ``window`` - 1 scored starts from the
  resting frames before the onset on: when every model has a likelihood (eflow, the default),
  each model's mean ``-log p(z[t+h] | z[t])`` (:func:`smashg_torch.analysis.recognition.likelihood_terms`,
  ``h`` the model's horizon; the window then holds ``window + h - 1`` frames), the models'
  covariances shared as the batch recogniser shares them
  (:func:`smashg_torch.analysis.recognition.shared_likelihoods`); otherwise its mean squared one-step residual, standardised units
  (:func:`smashg_torch.analysis.recognition.one_step_score`);
- the **confidence** is how sure the best model beats the second best on these pairs: the
  one-sided normal probability of the paired residual differences' mean, ``Phi(mean(d) /
  (sd(d) / sqrt(n)))`` with ``d = r_second - r_best`` per pair (per start) (0.5: a tie; near 1: the same
  winner on pair after pair);
- the **decision** comes at the first frame where the same gesture has been the best, with
  confidence at least ``confidence``, for ``hold`` frames in a row, at least ``min_frames``
  frames after the onset. After a decision, ``rest_frames`` still frames re-arm it for the
  next gesture.

The defaults were chosen by a small sweep (hold 2/4/6, min_frames 3/8, confidence 0.9/0.97,
onset_mm 10/15/20/30) over the keypoints recovered from the built-in training clips' rendered
videos, leave-one-clip-out per gesture (the held-out clips of ``experiments/video_roundtrip.py``
not used): 86-92% of first decisions right, at about 0.62 of the clip; with onset_mm 15 the
onset comes a median 1 frame before the generator's true start of the motion (20: on it, but
too late for the noisier built-in keypoints).

Frames come at the source's rate; the models were trained at the data's rate (``model_fps``):
a frame is used when at least ``round(source_fps / model_fps)`` source frames have passed since
the last one used. When frames are dropped the recogniser sees longer steps than the models
were trained on (the models have no notion of time): real-time use needs an estimator that
keeps up with the models' rate (the shipped one takes about 10 ms a frame on one CPU thread).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import DEFAULT_MODEL
from ..data.dataset import Clip
from ..dynamics import GestureModel
from ..errors import SmashgError
from .evaluation import standardised_states
from .live_settings import LiveSettings  # noqa: F401  (the settings of the live command, importable without torch)


@dataclass
class LiveUpdate:
    """What the recogniser says after one frame."""

    frame: int  # the source frame index
    hand: bool  # keypoints were given for this frame
    moved_mm: float  # distance from the resting pose (NaN without a hand or a reference)
    onset: int | None  # source frame index of the current gesture's onset
    best: str | None
    confidence: float
    scores: dict[str, float] = field(default_factory=dict)
    decided: str | None = None  # the current gesture's decision (once made)
    decision_frame: int | None = None
    new_decision: bool = False  # the decision was made at this frame


def _centred_mm(kp: np.ndarray) -> np.ndarray:
    """The keypoints less their centroid, mm: the hand's pose, wherever it is. (Less the wrist
    alone, every joint would carry the wrist's jitter: on a still hand with the generator's
    largest jitter, 552 of 9000 frames are then 15 mm from a 3-frame reference; centred, none.)"""
    return 1000.0 * (kp - kp.mean(axis=-2, keepdims=True))


def _distance_mm(a: np.ndarray, b: np.ndarray) -> float:
    """Mean per-joint distance of two centred poses (mm)."""
    return float(np.linalg.norm(a - b, axis=-1).mean())


def drift_mm(poses: np.ndarray) -> float:
    """How far a hand moved over ``poses`` (n, 21, 3) centred mm: the mean per-joint
    distance between the means of the first and the last half, net of the jitter (the
    distance's expected square less the halves' within-variance, so a still noisy hand gives
    about 0 however noisy; a clean hand moving v mm a frame gives about v * n / 2)."""
    h = len(poses) // 2
    a, b = poses[:h], poses[-h:]
    d2 = ((b.mean(axis=0) - a.mean(axis=0)) ** 2).sum(axis=-1)
    var = 0.5 * (a.var(axis=0, ddof=1) + b.var(axis=0, ddof=1)).sum(axis=-1)
    return float(np.sqrt(np.maximum(d2 - 2.0 * var / h, 0.0)).mean())


def pair_residuals(model: GestureModel, clip: Clip) -> np.ndarray:
    """(T-1,) mean squared one-step residual of every pair of ``clip`` (NaN where a frame is
    missing): the terms whose mean is :func:`~smashg_torch.analysis.recognition.one_step_score`."""
    z = standardised_states(model, clip)
    ok = np.isfinite(z).all(axis=1)
    pair = ok[:-1] & ok[1:]
    out = np.full(len(z) - 1, np.nan)
    if pair.any():
        out[pair] = ((model.step(z[:-1][pair]) - z[1:][pair]) ** 2).mean(axis=1)
    return out


def pair_terms(model: GestureModel, clip: Clip, method: str) -> np.ndarray:
    """(T-1,) per-start terms of ``clip`` under ``model``, lower = explained better (NaN where
    missing): ``one_step`` the squared one-step residuals (:func:`pair_residuals`),
    ``likelihood`` ``-log p(z[t+h] | z[t])`` (:func:`~smashg_torch.analysis.recognition.likelihood_terms`)."""
    if method == "likelihood":
        from .recognition import likelihood_terms

        return -likelihood_terms(model, clip)
    return pair_residuals(model, clip)


def confidence(best: np.ndarray, second: np.ndarray) -> float:
    """One-sided normal probability that the best model's residuals are below the second's."""
    d = np.asarray(second) - np.asarray(best)
    d = d[np.isfinite(d)]
    if len(d) < 2:
        return 0.5
    se = d.std(ddof=1) / math.sqrt(len(d))
    if se <= 0:
        return 1.0 if d.mean() > 0 else 0.5
    return 0.5 * (1.0 + math.erf(d.mean() / se / math.sqrt(2.0)))


class LiveRecogniser:
    """Feed it :meth:`update` once per frame (keypoints (21, 3) in metres, or None)."""

    def __init__(self, models: dict[str, GestureModel], settings: LiveSettings | None = None):
        if not models:
            raise SmashgError("no gesture models to recognise with")
        if any(m.feature_spec is None for m in models.values()):
            raise SmashgError("live recognition needs hand models (trained on keypoints), not state models")
        self.models = dict(models)
        self.settings = (settings or LiveSettings()).check()
        from .recognition import has_likelihood, likelihood_horizon, shared_likelihoods

        #: how the window is scored: by likelihood when every model has one (as ``evaluate``'s auto)
        self.method = "likelihood" if all(has_likelihood(m) for m in self.models.values()) else "one_step"
        if self.method == "likelihood":  # the covariances shared as the batch recogniser shares them
            self.models = shared_likelihoods(self.models)
        #: frames in the sliding window: ``window`` - 1 scored starts at every model's horizon
        #: (``window`` frames for one-step scores, ``window + h - 1`` for a likelihood h frames ahead)
        self.frames_in_window = self.settings.window + (
            max(likelihood_horizon(m) for m in self.models.values()) - 1 if self.method == "likelihood" else 0)
        self.decisions: list[tuple[str, int, int]] = []  # (gesture, onset, decision frame)
        self.reset()

    def reset(self) -> None:
        """Forget the current gesture (the decisions made so far are kept)."""
        self._frames: list[np.ndarray] = []  # keypoints from the resting frames on (NaN: no hand)
        self._since = 0  # frames from the onset on
        self.onset: int | None = None
        self.decided: str | None = None
        self.decision_frame: int | None = None
        self._streak: tuple[str | None, int] = (None, 0)
        self._still = 0
        self._settled: np.ndarray | None = None
        self._forget_rest()

    def _forget_rest(self) -> None:
        self.reference: np.ndarray | None = None  # the resting pose (21, 3), centred mm
        self._ref_count = 0  # resting frames averaged into it (it is fixed from `rest` on)
        self._rest: list[np.ndarray] = []  # the latest resting hands (scored before the onset)
        self._calm: list[np.ndarray] = []  # the latest `settle` resting poses (centred mm)
        self._beyond: list[tuple[int, np.ndarray]] = []  # frames since the first one beyond onset_mm
        self._missing = 0

    def _resting(self, frame: int, hand: bool, kp: np.ndarray) -> float:
        """Before the onset: the hand's distance from the reference (NaN without one); sets
        ``onset`` when ``confirm`` hand frames in a row are beyond ``onset_mm``."""
        s = self.settings
        if not hand:
            self._missing += 1
            if self._missing >= s.rest_frames:  # the hand has gone: the next one has its own resting pose
                self._forget_rest()
            elif self._beyond:
                self._beyond.append((frame, kp))
            return float("nan")
        self._missing = 0
        pose = _centred_mm(kp)
        moved = _distance_mm(pose, self.reference) if self.reference is not None else float("nan")
        if moved > s.onset_mm:
            self._beyond.append((frame, kp))
            if sum(np.isfinite(k).all() for _, k in self._beyond) >= s.confirm:
                self.onset = self._beyond[0][0]
                self._frames = list(self._rest) + [k for _, k in self._beyond]
                self._since = len(self._beyond)
                self._beyond = []
            return moved
        self._beyond = []
        self._rest = (self._rest + [kp])[-s.rest:]
        if self._ref_count < s.rest:  # the reference is being established
            self._ref_count += 1
            self.reference = pose if self.reference is None else self.reference + (pose - self.reference) / self._ref_count
        self._calm = (self._calm + [pose])[-s.settle:]
        if len(self._calm) == s.settle and drift_mm(np.stack(self._calm)) <= s.still_mm:
            # still for `settle` frames: that is where the hand rests now
            self.reference = np.mean(self._calm[-(s.settle // 2):], axis=0)
            self._ref_count = s.rest
            self._calm = []
        return moved

    def _window_clip(self) -> Clip:
        kp = np.stack(self._frames[-self.frames_in_window:])
        mask = np.isfinite(kp).all(axis=(1, 2))
        return Clip("live", "live", mask, keypoints=kp, fps=self.settings.model_fps)

    def update(self, frame: int, keypoints: np.ndarray | None) -> LiveUpdate:
        s = self.settings
        hand = keypoints is not None and bool(np.isfinite(keypoints).all())
        kp = np.asarray(keypoints, dtype=np.float64) if hand else np.full((21, 3), np.nan)
        moved = float("nan")
        if self.onset is None:
            moved = self._resting(frame, hand, kp)
            if self.onset is None:
                return LiveUpdate(frame, hand, moved, None, None, 0.0)
        else:
            self._frames.append(kp)
            self._since += 1
            if len(self._frames) > 4 * self.frames_in_window:
                del self._frames[: -self.frames_in_window]
        clip = self._window_clip()
        best, conf, scores, new = None, 0.5, {}, False
        if int((clip.mask[:-1] & clip.mask[1:]).sum()) >= 1:
            res = {g: pair_terms(m, clip, self.method) for g, m in self.models.items()}
            if all(np.isfinite(r).any() for r in res.values()):
                scores = {g: float(np.nanmean(r)) for g, r in res.items()}
                order = sorted(scores, key=scores.get)
                best = order[0]
                conf = confidence(res[best], res[order[1]]) if len(order) > 1 else 1.0
        if self.decided is None:
            name, count = self._streak
            sure = best is not None and conf >= s.confidence
            count = (count + 1 if best == name else 1) if sure else 0
            self._streak = (best, count)
            if sure and count >= s.hold and self._since >= s.min_frames:
                self.decided, self.decision_frame, new = best, frame, True
                self.decisions.append((best, self.onset, frame))
        elif hand:  # decided: the next gesture may start once the hand has settled
            if self._settled is not None:
                moved = float(np.linalg.norm(_centred_mm(kp) - _centred_mm(self._settled), axis=-1).mean())
            self._still = self._still + 1 if (self._settled is not None and moved <= s.onset_mm) else 0
            if self._still == 0:
                self._settled = kp
            if self._still >= s.rest_frames:
                update = LiveUpdate(frame, hand, moved, self.onset, best, conf, scores, self.decided, self.decision_frame)
                self.reset()
                self._resting(frame, True, kp)  # the first frame of the new resting pose
                return update
        return LiveUpdate(frame, hand, moved, self.onset, best, conf, scores, self.decided, self.decision_frame, new)


# --- models ---------------------------------------------------------------------------------
def load_gesture_models(folder, model: str = DEFAULT_MODEL) -> dict[str, GestureModel]:
    """Every ``<folder>/<gesture>/<model>/`` checkpoint, by gesture (a clear error if fewer than
    two: :func:`smashg_torch.dynamics.store.load_all`)."""
    from ..dynamics.store import load_all

    return load_all(folder, model)


# --- the live loop --------------------------------------------------------------------------
@dataclass
class LiveReport:
    updates: list[LiveUpdate]
    decisions: list[tuple[str, int, int]]  # (gesture, onset frame, decision frame)
    frames_read: int
    frames_dropped: int
    max_buffered: int
    buffer_size: int
    latency_ms: list[float]  # per processed frame: capture to recognised
    estimate_ms: list[float]  # per processed frame: the pose backend alone
    source_frames: int | None = None

    @property
    def processed(self) -> int:
        return len(self.updates)


def hand_keypoints(result, mirrored_input: bool = False, mirror: bool = True, vote: list | None = None) -> np.ndarray | None:
    """The world keypoints of a :class:`~smashg_torch.pose.result.HandResult` in the left-hand
    convention the models use (a right hand mirrored), the hand decided by a running,
    presence-weighted vote kept in ``vote`` ([weight sum, weighted score sum])."""
    from ..pose.result import HandResult, mirror_landmarks, physical_handedness

    if result is None:
        return None
    if vote is not None:
        w = max(float(result.presence), 1e-6)
        vote[0] += w
        vote[1] += w * float(result.handedness)
        score = vote[1] / vote[0]
    else:
        score = float(result.handedness)
    probe = HandResult(np.zeros((21, 3)), np.zeros((21, 3)), 1.0, score, (1, 1))
    right = physical_handedness(probe, mirrored_input=mirrored_input) == "right"
    return mirror_landmarks(result.world_landmarks) if (mirror and right) else np.array(result.world_landmarks)


def run_live(source, estimator, models: dict[str, GestureModel], settings: LiveSettings | None = None, *,
             realtime: bool = False, buffer: int = 2, mirrored_input: bool = False, fps: float | None = None,
             max_frames: int | None = None, log=None, adapter=None) -> LiveReport:
    """Stream ``source`` (a video file or a camera index) through ``estimator`` (a pose backend)
    and a :class:`LiveRecogniser`; ``log(update, latency_ms, estimate_ms)`` is called per frame.
    ``adapter``: a :class:`~smashg_torch.pose.adapter.SkeletonAdapter` each frame's keypoints
    go through before the recogniser (models trained on another skeleton's keypoints)."""
    from ..pose.stream import open_source, read_stream

    recogniser = LiveRecogniser(models, settings)
    src = open_source(source, fps=fps)
    every = max(1, int(round(src.fps / recogniser.settings.model_fps)))
    if hasattr(estimator, "reset"):
        estimator.reset()
    updates, latency, est_ms, vote = [], [], [], [0.0, 0.0]
    reader = read_stream(src, realtime=realtime, maxsize=buffer)
    next_index = 0
    try:
        for frame in reader:
            if frame.index < next_index:  # faster than the models' rate: skip (dropped frames may have done it)
                continue
            next_index = frame.index + every
            t0 = time.monotonic()
            result = estimator.estimate(frame.image)
            t1 = time.monotonic()
            kp = hand_keypoints(result, mirrored_input, vote=vote)
            if kp is not None and adapter is not None:
                kp = adapter.apply(kp)
            update = recogniser.update(frame.index, kp)
            done = time.monotonic()
            updates.append(update)
            latency.append(1000.0 * (done - frame.time))
            est_ms.append(1000.0 * (t1 - t0))
            if log is not None:
                log(update, latency[-1], est_ms[-1])
            if max_frames is not None and len(updates) >= max_frames:
                break
    finally:
        reader.close()
    return LiveReport(updates, list(recogniser.decisions), reader.read, reader.dropped, reader.max_buffered, reader.maxsize,
                      latency, est_ms, src.total)


def update_line(u: LiveUpdate, latency_ms: float, estimate_ms: float) -> str:
    """One printed line per frame."""
    head = f"frame {u.frame:5d}  latency {latency_ms:6.1f} ms (pose {estimate_ms:5.1f})  "
    if not u.hand:
        body = "no hand"
    elif u.onset is None:
        body = "resting"
    elif u.best is None:
        body = f"moving since frame {u.onset}"
    else:
        body = f"onset {u.onset}  best {u.best} (confidence {u.confidence:.2f})"
    if u.new_decision:
        body += f"  -> DECIDED {u.decided}"
    elif u.decided:
        body += f"  [{u.decided}]"
    return head + body
