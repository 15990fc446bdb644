"""Frames as a live stream: a video file or a camera, read by a thread into a bounded buffer.

In: ``--source`` (a video file, or a camera index such as ``0``). Out: :class:`Frame` objects
(index in the source, capture time, BGR image), the freshest first-come, with the frames that
were dropped counted.

- :func:`open_source` opens the source through ``cv2.VideoCapture`` (a camera index -> that
  camera; anything else -> a video file) and raises :class:`StreamError` (one line) when it
  cannot be opened or read;
- :class:`FrameReader` reads it on a background thread into a buffer of at most ``maxsize``
  frames. With ``drop=True`` (a camera, always; a file with real-time pacing) a new frame that
  finds the buffer full pushes out the oldest one, which is counted in
  :attr:`FrameReader.dropped`: when the consumer (the pose estimator) falls behind, frames are
  dropped, never queued without bound. With ``drop=False`` (a file, every frame) the reader
  waits for room instead, so every frame is processed. ``pace=True`` makes a file play at its
  frame rate (as a camera would deliver it).
"""
from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from ..errors import SmashgError

DEFAULT_FPS = 30.0


class StreamError(SmashgError):
    """The frame source cannot be opened or read."""


@dataclass
class Frame:
    index: int  # frame number in the source (0-based)
    time: float  # seconds: the capture time (time.monotonic()) when the reader got it
    image: np.ndarray  # (H, W, 3) uint8 BGR


class FrameSource:
    """An opened ``cv2.VideoCapture`` (or any object with ``read() -> (ok, frame)`` and
    ``release()``): :meth:`frames` yields ``(index, BGR frame)`` until the source ends."""

    def __init__(self, capture, name: str, is_camera: bool, fps: float | None = None, total: int | None = None):
        self.capture, self.name, self.is_camera = capture, name, is_camera
        self.fps = float(fps) if fps and math.isfinite(fps) and fps > 0 else DEFAULT_FPS
        self.total = total
        self._first = None

    def frames(self) -> Iterator[tuple[int, np.ndarray]]:
        index = 0
        try:
            if self._first is not None:
                yield 0, self._first
                self._first, index = None, 1
            while True:
                ok, frame = self.capture.read()
                if not ok or frame is None:
                    return
                yield index, frame
                index += 1
        finally:
            self.release()

    def release(self) -> None:
        if self.capture is not None:
            self.capture.release()
            self.capture = None


def parse_source(source) -> int | Path:
    """A camera index (a non-negative integer, given as int or digits) or a file path."""
    if isinstance(source, int) or (isinstance(source, str) and source.strip().isdigit()):
        index = int(source)
        if index < 0:
            raise StreamError(f"camera index must be >= 0, got {index}")
        return index
    text = str(source).strip()
    if not text:
        raise StreamError("--source is empty: give a video file or a camera index (0, 1, ...)")
    return Path(text)


def _quietly(factory, *args):
    """``factory(*args)`` with OpenCV's own warnings (failed camera probes) silenced: the
    failure is reported once, by :func:`open_source`."""
    logging = getattr(getattr(cv2, "utils", None), "logging", None)
    if logging is None:
        return factory(*args)
    level = logging.getLogLevel()
    logging.setLogLevel(logging.LOG_LEVEL_SILENT)
    try:
        return factory(*args)
    finally:
        logging.setLogLevel(level)


def open_source(source, fps: float | None = None, capture_factory=cv2.VideoCapture) -> FrameSource:
    """Open ``source`` (see :func:`parse_source`); raises :class:`StreamError` when it cannot
    be opened, or (a file) its first frame cannot be read. ``fps`` overrides the frame rate."""
    where = parse_source(source)
    if isinstance(where, int):
        cap = _quietly(capture_factory, where)
        if not cap.isOpened():
            cap.release()
            raise StreamError(f"camera {where}: cannot open it (no camera with that index, no permission, or in use)")
        rate = fps or float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        return FrameSource(cap, f"camera {where}", True, rate)
    if not where.exists():
        raise StreamError(f"{where}: no such file (give a video file or a camera index such as 0)")
    if where.is_dir():
        raise StreamError(f"{where}: is a folder (give a video file or a camera index)")
    cap = capture_factory(str(where))
    ok, first = cap.read() if cap.isOpened() else (False, None)
    if not ok or first is None:
        cap.release()
        raise StreamError(f"{where}: cannot read it as a video (not a video, or a codec OpenCV lacks)")
    rate = fps or float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    src = FrameSource(cap, str(where), False, rate, n if n > 0 else None)
    src._first = first
    return src


class FrameReader:
    """Reads ``frames`` ((index, image) pairs, e.g. :meth:`FrameSource.frames`) on a thread into
    a buffer of at most ``maxsize`` frames; iterate over it to get :class:`Frame` objects.

    ``drop``: a full buffer drops its oldest frame for the new one (counted in :attr:`dropped`);
    otherwise the reader waits. ``pace_fps``: deliver at most this many frames per second (a
    file played in real time); None reads as fast as the source gives them.
    Statistics: :attr:`read` frames read, :attr:`dropped`, :attr:`max_buffered` (never above ``maxsize``).
    """

    def __init__(self, frames, maxsize: int = 2, drop: bool = True, pace_fps: float | None = None, clock=time.monotonic):
        if int(maxsize) < 1:
            raise StreamError(f"the frame buffer needs room for at least 1 frame, got {maxsize}")
        self.maxsize, self.drop, self.pace_fps, self.clock = int(maxsize), bool(drop), pace_fps, clock
        self.read = self.dropped = self.max_buffered = 0
        self.error: BaseException | None = None
        self._buffer: collections.deque[Frame] = collections.deque()
        self._cond = threading.Condition()
        self._done = False
        self._stop = threading.Event()
        self._frames = frames
        self._thread = threading.Thread(target=self._run, name="frame-reader", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        start = self.clock()
        try:
            for k, (index, image) in enumerate(self._frames):
                if self._stop.is_set():
                    break
                if self.pace_fps:
                    wait = start + k / self.pace_fps - self.clock()
                    if wait > 0 and self._stop.wait(wait):
                        break
                frame = Frame(int(index), self.clock(), image)
                with self._cond:
                    while not self.drop and len(self._buffer) >= self.maxsize and not self._stop.is_set():
                        self._cond.wait(0.1)
                    if self._stop.is_set():
                        break
                    if len(self._buffer) >= self.maxsize:
                        self._buffer.popleft()
                        self.dropped += 1
                    self._buffer.append(frame)
                    self.read += 1
                    self.max_buffered = max(self.max_buffered, len(self._buffer))
                    self._cond.notify_all()
        except BaseException as exc:  # re-raised in the consumer's thread
            self.error = exc
        finally:
            close = getattr(self._frames, "close", None)
            if close is not None:
                try:
                    close()
                except Exception:
                    pass
            with self._cond:
                self._done = True
                self._cond.notify_all()

    def get(self, timeout: float | None = None) -> Frame | None:
        """The oldest buffered frame; None when the source has ended (or ``timeout`` passed)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._buffer:
                if self._done:
                    if self.error is not None:
                        err, self.error = self.error, None
                        raise err
                    return None
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._cond.wait(left)
            frame = self._buffer.popleft()
            self._cond.notify_all()
            return frame

    def __iter__(self) -> Iterator[Frame]:
        while True:
            frame = self.get()
            if frame is None:
                return
            yield frame

    def close(self) -> None:
        """Stop reading (the source is released by its generator); safe to call twice."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_stream(source: FrameSource, realtime: bool | None = None, maxsize: int = 2) -> FrameReader:
    """A :class:`FrameReader` over ``source``: a camera always drops (it does not wait); a file
    with ``realtime`` (default: False) plays at its frame rate and drops frames the consumer has
    no time for, without it every frame is delivered."""
    realtime = source.is_camera or bool(realtime)
    pace = source.fps if (realtime and not source.is_camera) else None
    return FrameReader(source.frames(), maxsize=maxsize, drop=realtime, pace_fps=pace)
