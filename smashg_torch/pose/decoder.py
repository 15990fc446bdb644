"""Decoding that can be stopped: :class:`IsolatedDecoder` decodes a JPEG/PNG in a child process
and kills it at a deadline, or as soon as the caller says the work is no longer wanted.

Why a process: OpenCV's ``imdecode`` cannot be interrupted, and its cost is not bounded by an
image's size alone. A progressive JPEG is decoded once per scan, so a file of 4096x4096 pixels
that repeats its last scan costs seconds (here: 10 scans 0.4 s, 63 scans 3 s) while one
baseline frame of the same size costs a tenth of that. The pose server decodes ordinary frames
in its worker threads (:func:`decode_work` at most :data:`IN_THREAD_WORK`) and sends the rest to
one :class:`IsolatedDecoder`, so that such a file ties up neither a worker nor, past
``--decode-timeout``, anything at all.

The child and the parent exchange raw bytes over a pipe (``send_bytes``/``recv_bytes``): the
image in, ``height width channels`` (three big-endian u32) and the pixels out; nothing is
pickled.
"""
from __future__ import annotations

import multiprocessing as mp
import struct
import threading
import time

import numpy as np

#: pixels x scans decoded in the calling thread; more goes to the child process. A 4096x4096
#: baseline JPEG (one scan, 2**24) stays in the thread; a progressive 1920x1080 (10 scans) does not.
IN_THREAD_WORK = 1 << 24
#: seconds the child may take to start (import OpenCV) before the decoder gives up
START_TIMEOUT = 60.0


def decode_work(fmt: str, width: int, height: int, scans: int) -> int:
    """The decode passes an image costs, in pixels: one pass for a PNG or a baseline JPEG, one
    per scan for a JPEG with several."""
    return int(width) * int(height) * (max(1, int(scans)) if fmt == "jpeg" else 1)


class DecodeTimeout(Exception):
    """The child did not finish within the deadline (it has been killed)."""


class DecodeCancelled(Exception):
    """The caller withdrew the work (its client went away); the child has been killed."""


def _child_loop(conn) -> None:  # runs in the child process
    import cv2

    cv2.setNumThreads(1)
    conn.send_bytes(b"ready")
    while True:
        try:
            data = conn.recv_bytes()
        except (EOFError, OSError):
            return
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        del data
        if image is None:
            conn.send_bytes(b"")
        else:
            conn.send_bytes(struct.pack(">III", *image.shape) + image.tobytes())


class IsolatedDecoder:
    """One child process that decodes one image at a time (callers queue on a lock). Started on
    first use and again after it was killed; :meth:`close` ends it."""

    def __init__(self):
        self._proc = None
        self._conn = None
        self._lock = threading.Lock()
        self.killed = 0  # how many times a decode was stopped by killing the child

    def _start(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=_child_loop, args=(child,), name="smashg-decoder", daemon=True)
        proc.start()
        child.close()
        if not parent.poll(START_TIMEOUT) or parent.recv_bytes() != b"ready":
            proc.kill()
            raise RuntimeError("the decoder process did not start")
        self._proc, self._conn = proc, parent

    def _kill(self) -> None:
        if self._proc is not None:
            self._proc.kill()
            self._proc.join(5)
            self._conn.close()
        self._proc = self._conn = None

    def decode(self, data: bytes, timeout: float, cancelled=lambda: False, poll: float = 0.01) -> np.ndarray | None:
        """The decoded BGR image, or None when OpenCV cannot decode ``data``. Raises
        :class:`DecodeTimeout` after ``timeout`` seconds of decoding (not counting the child's
        start) and :class:`DecodeCancelled` when ``cancelled()`` turns true; either kills the child."""
        with self._lock:
            if cancelled():
                raise DecodeCancelled()
            if self._proc is None or not self._proc.is_alive():
                self._kill()
                self._start()
            deadline = time.monotonic() + timeout
            try:
                self._conn.send_bytes(data)
                while not self._conn.poll(poll):
                    if cancelled():
                        self.killed += 1
                        self._kill()
                        raise DecodeCancelled()
                    if time.monotonic() > deadline:
                        self.killed += 1
                        self._kill()
                        raise DecodeTimeout()
                out = self._conn.recv_bytes()
            except (EOFError, OSError, BrokenPipeError):
                self._kill()
                return None  # the child died on this input (OpenCV aborted): undecodable
        if not out:
            return None
        h, w, c = struct.unpack(">III", out[:12])
        return np.frombuffer(out, np.uint8, offset=12).reshape(h, w, c).copy()

    def close(self) -> None:
        with self._lock:
            self._kill()
