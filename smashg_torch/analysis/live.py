"""Recognising a gesture as it unfolds, frame by frame: a sliding window over the gesture models.

In: one trained model per gesture and hand keypoints arriving one frame at a time (from a
stream: :mod:`smashg_torch.pose.stream`). Out: per frame, every model's score over the sliding
window, the best gesture with a confidence, the onset of the motion, and -- once it is sure --
the decision and when it came; :func:`run_live` puts a pose backend and the stream in front.

The recogniser (:class:`LiveRecogniser`):

- the **onset** is the first frame whose hand is more than ``onset_mm`` away from its resting
  pose (mean per-joint distance, millimetres, of the wrist-centred keypoints to the mean of
  the last ``rest`` resting frames -- a distance from a reference, not a frame-to-frame
  speed, which the estimator's jitter swamps); before it the hand is resting (every gesture
  starts from the same fist) and nothing is scored;
- the **scores** are the batch recogniser's (:func:`smashg_torch.analysis.recognition.one_step_score`:
  each gesture model's mean squared one-step residual, standardised units) over the last
  ``window`` frames from the resting frames before the onset on;
- the **confidence** is how sure the best model beats the second best on these pairs: the
  one-sided normal probability of the paired residual differences' mean, ``Phi(mean(d) /
  (sd(d) / sqrt(n)))`` with ``d = r_second - r_best`` per pair (0.5: a tie; near 1: the same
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

from ..data.dataset import Clip
from ..dynamics import GestureModel
from ..errors import SmashgError
from .evaluation import standardised_states


@dataclass
class LiveSettings:
    window: int = 12  # model frames in the sliding window
    min_frames: int = 8  # frames after the onset before a decision may come
    confidence: float = 0.9  # least confidence for a decision
    hold: int = 2  # frames in a row with the same confident best
    onset_mm: float = 15.0  # distance from the resting pose (mm) that starts a gesture
    rest: int = 3  # resting frames kept as the reference pose (and scored before the onset)
    rest_frames: int = 6  # still frames after a decision before the next gesture
    model_fps: float = 15.0

    def check(self) -> "LiveSettings":
        for name in ("window", "min_frames", "hold", "rest", "rest_frames"):
            if int(getattr(self, name)) < 1:
                raise SmashgError(f"live setting {name} must be at least 1, got {getattr(self, name)}")
        if self.window < 3:
            raise SmashgError(f"the sliding window needs at least 3 frames, got {self.window}")
        if not 0.5 <= self.confidence < 1.0:
            raise SmashgError(f"confidence threshold must be in [0.5, 1), got {self.confidence}")
        if not (self.onset_mm > 0 and self.model_fps > 0):
            raise SmashgError("onset_mm and model_fps must be positive")
        return self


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
    return 1000.0 * (kp - kp[..., :1, :])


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
        self.decisions: list[tuple[str, int, int]] = []  # (gesture, onset, decision frame)
        self.reset()

    def reset(self) -> None:
        """Forget the current gesture (the decisions made so far are kept)."""
        self._frames: list[np.ndarray] = []  # keypoints from the resting frames on (NaN: no hand)
        self._rest: list[np.ndarray] = []  # the latest resting hands
        self.onset: int | None = None
        self.decided: str | None = None
        self.decision_frame: int | None = None
        self._streak: tuple[str | None, int] = (None, 0)
        self._still = 0
        self._settled: np.ndarray | None = None

    def _window_clip(self) -> Clip:
        kp = np.stack(self._frames[-self.settings.window:])
        mask = np.isfinite(kp).all(axis=(1, 2))
        return Clip("live", "live", mask, keypoints=kp, fps=self.settings.model_fps)

    def update(self, frame: int, keypoints: np.ndarray | None) -> LiveUpdate:
        s = self.settings
        hand = keypoints is not None and bool(np.isfinite(keypoints).all())
        kp = np.asarray(keypoints, dtype=np.float64) if hand else np.full((21, 3), np.nan)
        moved = float("nan")
        if self.onset is None:
            if hand and self._rest:
                ref = np.mean([_centred_mm(r) for r in self._rest], axis=0)
                moved = float(np.linalg.norm(_centred_mm(kp) - ref, axis=-1).mean())
            if moved > s.onset_mm:
                self.onset = frame
                self._frames = list(self._rest) + [kp]
            elif hand:
                self._rest = (self._rest + [kp])[-s.rest:]
            if self.onset is None:
                return LiveUpdate(frame, hand, moved, None, None, 0.0)
        else:
            self._frames.append(kp)
            if len(self._frames) > 4 * s.window:
                del self._frames[: -s.window]
        clip = self._window_clip()
        best, conf, scores, new = None, 0.5, {}, False
        if int((clip.mask[:-1] & clip.mask[1:]).sum()) >= 1:
            res = {g: pair_residuals(m, clip) for g, m in self.models.items()}
            scores = {g: float(np.nanmean(r)) for g, r in res.items()}
            order = sorted(scores, key=scores.get)
            best = order[0]
            conf = confidence(res[best], res[order[1]]) if len(order) > 1 else 1.0
        if self.decided is None:
            name, count = self._streak
            sure = best is not None and conf >= s.confidence
            count = (count + 1 if best == name else 1) if sure else 0
            self._streak = (best, count)
            if sure and count >= s.hold and len(self._frames) - len(self._rest) >= s.min_frames:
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
                self._rest = [kp]
                return update
        return LiveUpdate(frame, hand, moved, self.onset, best, conf, scores, self.decided, self.decision_frame, new)


# --- models ---------------------------------------------------------------------------------
def load_gesture_models(folder, model: str = "krr") -> dict[str, GestureModel]:
    """Every ``<folder>/<gesture>/<model>/`` checkpoint, by gesture (a clear error if none)."""
    from ..dynamics.base import load_model

    root = Path(folder)
    if not root.is_dir():
        raise SmashgError(f"{root}: no such folder of checkpoints (train models first: python -m smashg_torch.train model={model})")
    found = sorted(p for p in root.iterdir() if (p / model / "model.json").is_file() and p.name != "all")
    if len(found) < 2:
        raise SmashgError(f"{root}: {len(found)} {model} model(s) found, need one per gesture (at least 2); "
                          f"train them first: python -m smashg_torch.train model={model}")
    return {p.name: load_model(p / model) for p in found}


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
