"""The remote pose backend: :class:`RemoteHands`, a client of ``python -m smashg_torch.serve`` (:mod:`.server`).

    from smashg_torch.pose import create_backend
    hands = create_backend("remote", server="127.0.0.1:3333", tracking=True)
    hand = hands.estimate(frame_bgr)                 # HandResult or None, like MediaPipeHands
    for hand in hands.estimate_many(frames):          # many frames in flight, results in order
        ...
    hands.health()                                    # {"status": "ok", ...}

The wire format (a header and a payload per message; JPEG/PNG in, JSON out) is described in
:mod:`smashg_torch.pose.wire`.
"""
from __future__ import annotations

import json
import socket
import struct
import threading
from collections import deque
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Iterable, Iterator

import cv2
import numpy as np

from ..errors import ConfigError, SmashgError
from .backend import register_backend
from .result import HandRect, HandResult
from .wire import (AUTH, DEFAULT_PORT, ERROR, ESTIMATE, FLAG_CLOSE, FLAG_RESET, FLAG_TRACK, HEADER_SIZE, HEALTH, HEALTH_REPLY, MAGIC,
                   MAX_ID, OK, RESULT, VERSION, pack, unpack_header)

#: the client refuses server messages larger than this
MAX_RESPONSE_BYTES = 4 * 1024 * 1024


class RemoteError(SmashgError):
    """The pose server cannot be reached, refused a request or broke the protocol."""


def parse_address(server: str, default_port: int = DEFAULT_PORT) -> tuple[str, int]:
    """``"HOST:PORT"`` (or ``"[v6]:PORT"``, or ``HOST``) -> (host, port)."""
    if not isinstance(server, str) or not server.strip():
        raise ConfigError(f"server address must be HOST:PORT, got {server!r}")
    server = server.strip()
    if server.startswith("["):
        host, _, rest = server[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    elif server.count(":") == 1:
        host, port = server.split(":")
    else:
        host, port = server, ""
    try:
        port_number = int(port) if port else default_port
    except ValueError:
        raise ConfigError(f"server address must be HOST:PORT, got {server!r}") from None
    if not host or not 0 < port_number < 65536:
        raise ConfigError(f"server address must be HOST:PORT with a port in 1..65535, got {server!r}")
    return host, port_number


def _landmarks(value) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (21, 3) or not np.isfinite(a).all():
        raise ValueError(f"landmarks must be 21 finite (x, y, z), got shape {a.shape}")
    return a


def hand_from_json(d: dict | None) -> HandResult | None:
    """The hand of a server's answer (None: no hand); anything malformed is a RemoteError."""
    if d is None:
        return None
    if not isinstance(d, dict):
        raise RemoteError(f"malformed hand in the server's answer: expected an object, got {type(d).__name__}")
    try:
        rect = d.get("rect")
        return HandResult(
            image_landmarks=_landmarks(d["image_landmarks"]),
            world_landmarks=_landmarks(d["world_landmarks"]),
            presence=float(d["presence"]),
            handedness=float(d["handedness"]),
            image_size=(int(d["image_size"][0]), int(d["image_size"][1])),
            rect=None if rect is None else HandRect(tuple(rect["center"]), tuple(rect["size"]), float(rect["rotation"])),
            tracked=bool(d.get("tracked", False)),
        )
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, OverflowError) as exc:
        raise RemoteError(f"malformed hand in the server's answer: {exc}") from None


def encode_image(frame_bgr: np.ndarray, encoding: str = "jpeg", jpeg_quality: int = 95) -> bytes:
    """A BGR frame as JPEG or PNG bytes."""
    if not isinstance(frame_bgr, np.ndarray) or frame_bgr.dtype != np.uint8 or frame_bgr.ndim not in (2, 3):
        raise ConfigError("remote backend: expected a uint8 image (H, W, 3) BGR")
    if encoding == "jpeg":
        ok, buf = cv2.imencode(".jpg", frame_bgr, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    elif encoding == "png":
        ok, buf = cv2.imencode(".png", frame_bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        raise ConfigError(f"remote backend: encoding must be jpeg or png, got {encoding!r}")
    if not ok:
        raise ConfigError("remote backend: cannot encode the frame")
    return buf.tobytes()


class RemoteHands:
    """A :class:`~smashg_torch.pose.backend.PoseBackend` that asks a pose server.

    server: ``"HOST:PORT"``; token: the server's shared token, if it has one; tracking: send
    frames with the TRACK flag (the server tracks the hand across this connection's frames, in
    order); encoding: ``"jpeg"`` (quality ``jpeg_quality``, small) or ``"png"`` (lossless: the
    same landmarks as running the model locally); timeout: seconds to wait for one answer;
    max_in_flight: frames sent ahead of their answers.

    Thread-safe: :meth:`submit` may be called from several threads; one reader thread matches
    the answers to the requests by id.
    """

    def __init__(self, server: str = f"127.0.0.1:{DEFAULT_PORT}", *, token: str | None = None, tracking: bool = False,
                 encoding: str = "jpeg", jpeg_quality: int = 95, timeout: float = 60.0, connect_timeout: float = 10.0,
                 max_in_flight: int = 16):
        if encoding not in ("jpeg", "png"):
            raise ConfigError(f"remote backend: encoding must be jpeg or png, got {encoding!r}")
        if max_in_flight < 1:
            raise ConfigError(f"remote backend: max_in_flight must be at least 1, got {max_in_flight}")
        self.address = parse_address(server)
        self.server = server
        self.tracking = tracking
        self.encoding, self.jpeg_quality = encoding, jpeg_quality
        self.timeout = timeout
        self.max_in_flight = max_in_flight
        self._pending: dict[int, Future] = {}
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._slots = threading.BoundedSemaphore(max_in_flight)
        self._next_id = 1
        self._reset_next = False
        self._closed = False
        self._error: Exception | None = None
        host, port = self.address
        try:
            self._sock = socket.create_connection((host, port), timeout=connect_timeout)
        except OSError as exc:
            raise RemoteError(f"cannot connect to the pose server at {host}:{port}: {exc.strerror or exc}") from None
        self._sock.settimeout(None)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._reader = threading.Thread(target=self._read_loop, name=f"RemoteHands-{host}:{port}", daemon=True)
        self._reader.start()
        # the first request right away: the server drops a connection that sends none within its
        # hello timeout, and a refusal (busy) is raised here rather than by the first frame
        try:
            if token is not None:
                self._wait(self._request(AUTH, token.encode("utf-8")))
            else:
                self._wait(self._request(HEALTH))
        except BaseException:
            self.close()
            raise

    # --- requests ---------------------------------------------------------------------------
    def _request(self, msg_type: int, payload: bytes = b"", flags: int = 0) -> Future:
        if self._closed:
            raise RemoteError(f"connection to {self.server} is closed" + (f": {self._error}" if self._error else ""))
        if not self._slots.acquire(timeout=self.timeout):
            raise RemoteError(f"{self.server}: no answer to {self.max_in_flight} requests within {self.timeout:g} s")
        future: Future = Future()
        with self._lock:
            if self._closed:  # closed while waiting for a slot
                self._slots.release()
                raise RemoteError(f"connection to {self.server} is closed" + (f": {self._error}" if self._error else ""))
            request_id = self._next_id
            self._next_id = self._next_id % MAX_ID + 1
            self._pending[request_id] = future
        try:
            with self._send_lock:
                self._sock.sendall(pack(msg_type, request_id, payload, flags))
        except OSError as exc:
            self._fail_all(RemoteError(f"lost the connection to {self.server}: {exc}"))
        return future

    def submit_encoded(self, image_bytes: bytes, track: bool | None = None) -> Future:
        """Send one JPEG/PNG image; the future gives a HandResult or None."""
        track = self.tracking if track is None else track
        flags = FLAG_TRACK if track else 0
        if self._reset_next:
            flags |= FLAG_RESET
            self._reset_next = False
        return self._request(ESTIMATE, image_bytes, flags)

    def submit(self, frame_bgr: np.ndarray, track: bool | None = None) -> Future:
        """Send one BGR frame (encoded as ``encoding``); the future gives a HandResult or None."""
        return self.submit_encoded(encode_image(frame_bgr, self.encoding, self.jpeg_quality), track)

    def _wait(self, future: Future):
        try:
            return future.result(self.timeout)
        except FutureTimeout:
            raise RemoteError(f"{self.server}: no answer within {self.timeout:g} s") from None

    def estimate(self, frame_bgr: np.ndarray) -> HandResult | None:
        """The hand in one frame, or None (one round trip)."""
        return self._wait(self.submit(frame_bgr))

    def estimate_many(self, frames: Iterable[np.ndarray], window: int | None = None) -> Iterator[HandResult | None]:
        """Results for ``frames`` in order, keeping up to ``window`` (default ``max_in_flight``)
        frames in flight."""
        window = min(window or self.max_in_flight, self.max_in_flight)
        queue: deque[Future] = deque()
        for frame in frames:
            queue.append(self.submit(frame))
            if len(queue) >= window:
                yield self._wait(queue.popleft())
        while queue:
            yield self._wait(queue.popleft())

    def health(self) -> dict:
        """The server's health record (see the module docstring)."""
        return self._wait(self._request(HEALTH))

    def reset(self) -> None:
        """Forget the tracked hand: the next frame is sent with the RESET flag."""
        self._reset_next = True

    # --- answers ------------------------------------------------------------------------------
    def _recv_exactly(self, n: int) -> bytes:
        chunks, got = [], 0
        while got < n:
            chunk = self._sock.recv(min(n - got, 1 << 20))
            if not chunk:
                raise ConnectionError("the server closed the connection")
            chunks.append(chunk)
            got += len(chunk)
        return b"".join(chunks)

    def _read_loop(self) -> None:
        try:
            while True:
                magic, version, msg_type, flags, request_id, length = unpack_header(self._recv_exactly(HEADER_SIZE))
                if magic != MAGIC or version != VERSION:
                    raise RemoteError(f"{self.server} is not a smashg pose server (bad header)")
                if length > MAX_RESPONSE_BYTES:
                    raise RemoteError(f"{self.server} sent a {length}-byte message (limit {MAX_RESPONSE_BYTES})")
                payload = self._recv_exactly(length)
                try:
                    body = json.loads(payload.decode("utf-8")) if payload else {}
                except (UnicodeDecodeError, ValueError, RecursionError):
                    body = None
                with self._lock:
                    future = self._pending.pop(request_id, None)
                if not isinstance(body, dict):  # an error for that request, at once; the connection goes on
                    if future is not None:
                        self._slots.release()
                        future.set_exception(RemoteError(f"{self.server} sent a malformed answer (not a JSON object)"))
                    continue
                if msg_type == ERROR:
                    error = RemoteError(f"pose server {self.server}: {body.get('error', 'error')} ({body.get('code', '?')})")
                    if future is not None:
                        self._slots.release()
                        future.set_exception(error)
                    if flags & FLAG_CLOSE or future is None:
                        raise error
                    continue
                if future is None:
                    continue  # an answer to nothing we asked: ignore it
                self._slots.release()
                if msg_type == RESULT:
                    try:
                        future.set_result(hand_from_json(body.get("hand")))
                    except RemoteError as exc:
                        future.set_exception(exc)
                elif msg_type in (OK, HEALTH_REPLY):
                    future.set_result(body)
                else:
                    future.set_exception(RemoteError(f"{self.server}: unexpected message type {msg_type}"))
        except RemoteError as exc:
            self._fail_all(exc)
        except (OSError, ConnectionError, struct.error) as exc:
            self._fail_all(RemoteError(f"lost the connection to {self.server}: {exc}"))

    def _fail_all(self, error: Exception) -> None:
        with self._lock:
            if not self._closed:
                self._error = error
            self._closed = True
            pending, self._pending = self._pending, {}
        for future in pending.values():
            self._slots.release()
            if not future.done():
                future.set_exception(error)
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass

    def close(self) -> None:
        """Close the connection (pending requests fail)."""
        if not self._closed:
            self._fail_all(RemoteError("closed by the client"))
        self._sock.close()
        if self._reader is not threading.current_thread():
            self._reader.join(timeout=5)

    def __enter__(self) -> "RemoteHands":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


register_backend("remote")(RemoteHands)
