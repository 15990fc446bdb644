"""The pose server behind ``python -m smashg_torch.serve``: :class:`PoseServer` (asyncio, a pool of
estimator threads), :class:`ServerThread` (one in a background thread) and :func:`serve_until_signal`
(one in this thread until SIGINT/SIGTERM). An option ``--x-y`` below is the keyword ``x_y`` of
:class:`PoseServer`; the command's ``--help`` shows this text from "Wire format" on.

Wire format (version 1), in short -- the full description is in :mod:`smashg_torch.pose.wire`:
every message is a 16-byte header ``magic "SMHP" | version u8 | type u8 | flags u16 | id u32 |
length u32`` (big-endian) and ``length`` payload bytes. Requests: ``1 AUTH`` (token),
``2 ESTIMATE`` (one JPEG/PNG image; flag 1 TRACK, 2 RESET), ``3 HEALTH``. Answers carry the
request's id: ``129 OK``, ``130 RESULT`` (JSON landmarks), ``131 HEALTH`` (JSON), ``255 ERROR``
(JSON ``{"error", "code"}``; flag 1: the connection is closed after it). Nothing is pickled;
frames are length-prefixed, so no payload byte can be mistaken for a delimiter.

Behaviour:

- one asyncio event loop reads and writes all connections; images are decoded and the
  estimator runs in a pool of ``--workers`` threads, each with its own onnxruntime sessions
  (onnxruntime and OpenCV release the GIL), so the loop stays responsive;
- several clients at once (at most ``--max-clients``, at most ``--max-per-ip`` from one address);
  each may pipeline up to ``--max-in-flight`` requests, answered as they finish (match by id);
  TRACK frames of one connection are processed in the order sent, with that connection's tracked
  hand;
- when the server (or an address) is full, a newcomer replaces a connection that has not sent a
  valid request (with a token: not authenticated) for ``--evict-after`` seconds, oldest first,
  else one that has been idle (nothing being read or processed) that long; only when there is
  none is the newcomer refused with ``busy``. So idle or unauthenticated sockets cannot lock good
  clients out; HEALTH keeps nobody's slot;
- limits: a message larger than ``--max-bytes`` is refused (``too_large``) before its payload
  is read (AUTH and HEALTH: 4096 bytes); image payloads queued or being read count against one
  budget of ``--max-queued-bytes`` for all connections (a quarter of it per connection, one
  message always), an ESTIMATE beyond it is read, dropped and answered ``busy`` (the connection
  stays); an image's size is read from its header (a bounded walk: at most 1024 JPEG segments)
  and refused (``bad_image``) below 8 pixels a side or above ``--max-pixels`` before it is
  decoded; a JPEG with more than 64 scans is refused the same way;
- decoding: a frame is decoded in a worker when it costs at most 2**24 pixel-passes (width x
  height, times its scans for a progressive JPEG: every 4096x4096 baseline frame); a costlier
  one is decoded in a child process, one at a time, off the workers, and the child is killed
  after ``--decode-timeout`` seconds (``bad_image``) or as soon as its client has gone;
- deadlines: a new connection must complete its first request (with a token: its AUTH) within
  ``--hello-timeout`` seconds of connecting; a whole message, header and payload, must arrive
  within ``--read-timeout`` seconds of its first byte; a client that leaves its answers unread
  for ``--write-timeout`` seconds is dropped; a connection silent for ``--idle-timeout`` seconds
  is closed;
- a bad client (garbage, a wrong magic or version, an oversize length, a wrong token) gets an
  ERROR and is disconnected; one that sends half a message or disconnects mid-message is
  dropped; the queued work of a connection that goes away is cancelled (a decode in the child
  process is stopped; a frame already on a worker finishes); an undecodable image gets an ERROR for that request only; every other
  connection is served as before;
- one client is an address group (:func:`address_group`): all of 127.0.0.0/8 is one, an IPv6
  address counts as its /64; only real requests (AUTH, HEALTH, ESTIMATE) count as activity, an
  unknown message type is answered ``bad_request`` and keeps no slot alive;
- ``--token-file`` (or the environment variable ``SMASHG_POSE_TOKEN``, or ``--token``, which
  other local users can read in ``ps``): clients must send it in an AUTH message first
  (compared in constant time); HEALTH is answered without it. A wrong token is answered after
  half a second, doubled with every failure from the same address group in the last minute (at
  most 8 s), and the connection is closed. The token is
  not encryption: across untrusted networks, tunnel the port (ssh -L, a VPN or a TLS proxy).
"""
from __future__ import annotations

import asyncio
import hmac
import json
import logging
import os
import queue
import signal
import struct
import threading
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..errors import ConfigError
from .crop import rect_from_landmarks
from .decoder import IN_THREAD_WORK, DecodeCancelled, DecodeTimeout, IsolatedDecoder, decode_work
from .result import HandRect, HandResult
from .wire import (AUTH, DEFAULT_MAX_BYTES, DEFAULT_PORT, ERROR, ESTIMATE, FLAG_CLOSE, FLAG_RESET, FLAG_TRACK, HEADER_SIZE,
                   HEALTH, HEALTH_REPLY, MAGIC, OK, RESULT, VERSION, pack, unpack_header)

#: the server's log keeps the command's name (what operators filter on)
log = logging.getLogger("smashg_torch.serve")


class LogRateLimit(logging.Filter):
    """Let through at most ``burst`` records of the same message template per ``window``
    seconds; the rest are counted and summarised in one line when the next window opens
    ("... (N more like this in the last W s)"), so that a flood of bad clients cannot fill the
    disk or hide the server's other messages. Records without a repeated template pass."""

    def __init__(self, burst: int = 20, window: float = 10.0, clock=time.monotonic):
        super().__init__()
        self.burst, self.window, self.clock = int(burst), float(window), clock
        self._seen: dict[tuple[int, str], list] = {}  # template -> [window start, passed, suppressed]
        self._lock = threading.Lock()

    def filter(self, record: logging.LogRecord) -> bool:
        key = (record.levelno, str(record.msg))
        now = self.clock()
        with self._lock:
            state = self._seen.get(key)
            if state is None or now - state[0] >= self.window:
                suppressed = state[2] if state is not None else 0
                self._seen[key] = [now, 1, 0]
                if len(self._seen) > 1000:  # templates are few; never let the table grow without bound
                    for k in [k for k, v in self._seen.items() if now - v[0] >= self.window]:
                        del self._seen[k]
                if suppressed:
                    record.msg = f"{record.msg} ({suppressed} more like this in the last {self.window:g} s, not shown)"
                return True
            if state[1] < self.burst:
                state[1] += 1
                return True
            state[2] += 1
            return False


log.addFilter(LogRateLimit())


DEFAULT_MAX_PIXELS = 4096 * 4096
#: the smallest image side accepted (the estimator needs a few pixels)
MIN_SIDE = 8
#: the largest AUTH or HEALTH payload (a token)
MAX_CONTROL_BYTES = 4096
#: a wrong token is answered after WRONG_TOKEN_DELAY seconds, doubled for every other failure
#: from the same addresses in the last WRONG_TOKEN_WINDOW seconds, at most WRONG_TOKEN_MAX_DELAY
WRONG_TOKEN_DELAY, WRONG_TOKEN_MAX_DELAY, WRONG_TOKEN_WINDOW = 0.5, 8.0, 60.0


def address_group(ip: str) -> str:
    """The addresses counted as one client for the per-address cap and the wrong-token delay:
    all of 127.0.0.0/8 (and ::1) is one, an IPv6 address counts as its /64 (one host holds a
    whole /64), an IPv4-mapped IPv6 address as its IPv4 address; anything unparsable as itself."""
    import ipaddress

    try:
        addr = ipaddress.ip_address(ip.strip("[]").split("%")[0])
    except ValueError:
        return ip
    if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None:
        addr = addr.ipv4_mapped
    if addr.is_loopback:
        return "loopback"
    if isinstance(addr, ipaddress.IPv6Address):
        return str(ipaddress.ip_network(f"{addr}/64", strict=False))
    return str(addr)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SOI = b"\xff\xd8"
#: segments image_dimensions walks before it gives up on a JPEG (real files have a few dozen)
MAX_JPEG_SEGMENTS = 1024
#: start-of-scan markers a JPEG may hold (a progressive file has about 10; each scan is a decode
#: pass over the whole image, so a file repeating its last scan 1000 times took 40 s)
MAX_JPEG_SCANS = 64


class BadImage(ValueError):
    """A frame that is not a decodable JPEG/PNG within the limits."""


def image_dimensions(data: bytes) -> tuple[str, int, int]:
    """(format, width, height) read from a PNG or JPEG header without decoding the image.

    Raises ValueError for anything else (or a truncated header). The JPEG walk follows
    libjpeg's reading of markers where it matters: ``FF 00`` (a stuffed zero) is not a segment
    -- libjpeg skips it and reads on, so a walk that took it for one could be steered to a decoy
    frame header -- and is refused; so is a file with more than :data:`MAX_JPEG_SCANS`
    start-of-scan markers (counted over the whole file: inside entropy-coded data ``FF`` is
    always followed by ``00`` or a restart marker, so ``FF DA`` is a real marker or lies in a
    header segment, and the count is an upper bound)."""
    if data[:8] == PNG_SIGNATURE:
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise ValueError("truncated PNG header")
        width, height = struct.unpack(">II", data[16:24])
        return "png", int(width), int(height)
    if data[:2] == JPEG_SOI:
        scans = data.count(b"\xff\xda")
        if scans > MAX_JPEG_SCANS:
            raise ValueError(f"malformed JPEG ({scans} scans, at most {MAX_JPEG_SCANS})")
        # Real JPEGs have a few dozen segments before the frame header; the walk is bounded so that
        # a payload made of millions of tiny segments or fill bytes costs microseconds, not seconds.
        view = memoryview(data)
        n, i = len(data), 2
        for _ in range(MAX_JPEG_SEGMENTS):
            if i + 4 > n:
                break
            if view[i] != 0xFF:
                raise ValueError("malformed JPEG (expected a marker)")
            marker = view[i + 1]
            if marker == 0xFF:  # fill bytes: skip the whole run at once
                run = np.frombuffer(view[i:i + 65536], np.uint8) != 0xFF
                if not run.any():
                    raise ValueError("malformed JPEG (a run of fill bytes)")
                i += int(run.argmax()) - 1
                continue
            if marker == 0x00:  # a stuffed zero: libjpeg skips it, it is no segment
                raise ValueError("malformed JPEG (FF 00 outside entropy-coded data)")
            if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
                i += 2
                continue
            seg_len = (view[i + 2] << 8) | view[i + 3]
            if seg_len < 2:
                raise ValueError("malformed JPEG segment length")
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                if i + 9 > n:
                    break
                height, width = struct.unpack(">HH", view[i + 5:i + 9])
                return "jpeg", int(width), int(height)
            if marker == 0xDA:  # start of scan before any frame header
                break
            i += 2 + seg_len
        else:
            raise ValueError(f"malformed JPEG (no frame header within {MAX_JPEG_SEGMENTS} segments)")
        raise ValueError("JPEG without a frame header")
    raise ValueError("not a JPEG or PNG image")


def check_frame_size(payload: bytes, max_pixels: int = DEFAULT_MAX_PIXELS) -> tuple[str, int, int]:
    """(format, width, height) of a JPEG/PNG frame from its header alone; BadImage for anything
    else, or outside the limits (sides of at least :data:`MIN_SIDE`, at most ``max_pixels``)."""
    try:
        fmt, width, height = image_dimensions(payload)
    except ValueError as exc:
        raise BadImage(str(exc)) from None
    if width < MIN_SIDE or height < MIN_SIDE or width * height > max_pixels:
        raise BadImage(f"{fmt} image of {width}x{height} pixels is outside the limits (sides of at least {MIN_SIDE}, "
                       f"at most {max_pixels} pixels)")
    return fmt, width, height


def checked_frame(image: np.ndarray | None, fmt: str, width: int, height: int) -> np.ndarray:
    """The decoded ``image``, or BadImage when it did not decode to the size of its header."""
    if image is None:
        raise BadImage(f"cannot decode the {fmt} image")
    if image.shape[1] != width or image.shape[0] != height:
        raise BadImage(f"the {fmt} image decodes to {image.shape[1]}x{image.shape[0]}, not the {width}x{height} of its header")
    return image


def hand_to_json(hand: HandResult | None) -> dict | None:
    """The ``hand`` of a RESULT answer (see :mod:`.wire`; the client reads it with :func:`.remote.hand_from_json`)."""
    if hand is None:
        return None
    d = {
        "image_landmarks": hand.image_landmarks.tolist(),
        "world_landmarks": hand.world_landmarks.tolist(),
        "presence": float(hand.presence),
        "handedness": float(hand.handedness),
        "image_size": [int(hand.image_size[0]), int(hand.image_size[1])],
        "tracked": bool(hand.tracked),
        "rect": None,
    }
    if hand.rect is not None:
        d["rect"] = {"center": [float(v) for v in hand.rect.center], "size": [float(v) for v in hand.rect.size],
                     "rotation": float(hand.rect.rotation)}
    return d


@dataclass
class TrackState:
    """The hand one connection tracks: the crop for its next TRACK frame."""

    rect: HandRect | None = None


@dataclass(eq=False)
class _Connection:
    reader: asyncio.StreamReader
    writer: asyncio.StreamWriter
    slots: asyncio.Semaphore
    peer: str
    write_lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    track_lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    track: TrackState = field(default_factory=TrackState)
    tasks: set = field(default_factory=set)
    authenticated: bool = False
    write_timeout: float = 10.0
    ip: str = ""
    #: has completed a valid request (with a token: has authenticated)
    proven: bool = False
    #: in the middle of reading a message
    reading: bool = False
    connected_at: float = field(default_factory=time.monotonic)
    last_active: float = field(default_factory=time.monotonic)
    #: payload bytes of this connection counted in the server's budget
    queued_bytes: int = 0
    handler: asyncio.Task | None = None
    gone: bool = False

    def abort(self, code: str | None = None, message: str = "") -> None:
        """Drop the connection now: cancel its queued work, close the socket without waiting for
        the client. With ``code``, a closing ERROR frame naming why is handed to the socket first
        (best effort, never awaited), so a client that is still reading learns the reason."""
        if code is not None and not self.gone and not self.writer.is_closing():
            payload = json.dumps({"error": message, "code": code}).encode("utf-8")
            try:
                self.writer.transport.write(pack(ERROR, 0, payload, FLAG_CLOSE))
            except (ConnectionError, OSError, RuntimeError):
                pass
        self.gone = True
        for task in list(self.tasks):
            task.cancel()
        self.writer.transport.abort()

    async def send(self, msg_type: int, request_id: int, body: dict | bytes, flags: int = 0) -> None:
        if self.gone or self.writer.is_closing():
            return
        payload = body if isinstance(body, bytes) else json.dumps(body).encode("utf-8")
        async with self.write_lock:
            self.writer.write(pack(msg_type, request_id, payload, flags))
            try:
                await asyncio.wait_for(self.writer.drain(), self.write_timeout)
            except asyncio.TimeoutError:  # the client does not read its answers
                log.warning("%s: answers not read within %g s; dropped", self.peer, self.write_timeout)
                self.abort()
                raise ConnectionError("write timeout") from None
            except (ConnectionError, OSError):
                self.abort()
                raise

    async def error(self, request_id: int, code: str, message: str, close: bool = False) -> None:
        try:
            await self.send(ERROR, request_id, {"error": message, "code": code}, FLAG_CLOSE if close else 0)
        except (ConnectionError, OSError):
            pass


class PoseServer:
    """The server (see the module docstring). ``await start()``, then ``await serve_forever()``
    or ``await close()``; :class:`ServerThread` runs one in a background thread."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *, model: str = "full", token: str | None = None,
                 max_bytes: int = DEFAULT_MAX_BYTES, max_pixels: int = DEFAULT_MAX_PIXELS, workers: int = 2,
                 threads: int | None = None, device: str = "cpu", read_timeout: float = 10.0, idle_timeout: float = 300.0,
                 max_in_flight: int = 16, max_clients: int = 64, max_per_ip: int = 32, hello_timeout: float = 5.0,
                 write_timeout: float = 10.0, evict_after: float = 1.0, max_queued_bytes: int = 64 * 1024 * 1024,
                 decode_timeout: float = 5.0):
        for name, value in (("max-bytes", max_bytes), ("max-pixels", max_pixels), ("workers", workers),
                            ("max-in-flight", max_in_flight), ("max-clients", max_clients), ("max-per-ip", max_per_ip),
                            ("max-queued-bytes", max_queued_bytes)):
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"--{name} must be a positive integer, got {value!r}")
        if threads is not None and (not isinstance(threads, int) or isinstance(threads, bool) or not 1 <= threads <= 1024):
            raise ConfigError(f"--threads must be an integer in 1..1024, got {threads!r}")
        if max_queued_bytes < max_bytes:
            raise ConfigError(f"--max-queued-bytes ({max_queued_bytes}) must be at least --max-bytes ({max_bytes})")
        for name, value in (("read-timeout", read_timeout), ("idle-timeout", idle_timeout), ("hello-timeout", hello_timeout),
                            ("write-timeout", write_timeout), ("evict-after", evict_after), ("decode-timeout", decode_timeout)):
            if not value > 0:
                raise ConfigError(f"--{name} must be positive, got {value!r}")
        if model not in ("full", "lite"):
            raise ConfigError(f"--model must be full or lite, got {model!r}")
        if token is not None and not token:
            raise ConfigError("--token must not be empty")
        if not 0 <= port < 65536:
            raise ConfigError(f"--port must be in 0..65535, got {port}")
        self.host, self.port = host, port
        self.model, self.device = model, device
        self.token = token.encode("utf-8") if token is not None else None
        self._auth_failures: dict[str, list[float]] = {}
        self.max_bytes, self.max_pixels = max_bytes, max_pixels
        self.workers = workers
        self.threads = threads if threads is not None else max(1, (os.cpu_count() or 1) // workers)
        self.read_timeout, self.idle_timeout = read_timeout, idle_timeout
        self.max_in_flight, self.max_clients = max_in_flight, max_clients
        self.max_per_ip, self.hello_timeout, self.write_timeout = max_per_ip, hello_timeout, write_timeout
        self.evict_after, self.max_queued_bytes = evict_after, max_queued_bytes
        self.decode_timeout = decode_timeout
        #: frames that cost more than IN_THREAD_WORK to decode go to one child process, one at a
        #: time, killed at decode_timeout or when their client leaves (see .decoder)
        self._isolated = IsolatedDecoder()
        self._isolated_pool = None
        #: one connection may hold at most this many queued payload bytes (a quarter of the budget; one
        #: message of up to max_bytes is always allowed while the budget has room)
        self.max_queued_per_connection = max(max_bytes, max_queued_bytes // 4)
        self._queued_bytes = 0
        self.address: tuple[str, int] | None = None
        self.stats = {"served": 0, "errors": 0, "connections": 0, "peak_in_flight": 0, "evicted": 0, "refused": 0,
                      "peak_queued_bytes": 0}
        self._connections: set[_Connection] = set()
        self._server: asyncio.base_events.Server | None = None
        self._pool = None
        self._estimators: queue.Queue = queue.Queue()
        self._started = time.monotonic()
        self._in_flight = 0

    # --- life cycle ----------------------------------------------------------------------------
    def load_models(self) -> None:
        """Build one estimator per worker (raises PoseModelError/ConfigError on a bad setup)."""
        from .estimator import MediaPipeHands, providers_for

        providers = providers_for(self.device)
        while self._estimators.qsize() < self.workers:
            self._estimators.put(MediaPipeHands(self.model, tracking=False, providers=providers, num_threads=self.threads))

    async def start(self) -> tuple[str, int]:
        from concurrent.futures import ThreadPoolExecutor

        loop = asyncio.get_running_loop()
        if self._estimators.qsize() < self.workers:
            await loop.run_in_executor(None, self.load_models)
        self._pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="pose-worker")
        self._isolated_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pose-decoder")
        try:
            self._server = await asyncio.start_server(self._handle, self.host, self.port)
        except OSError as exc:
            self._pool.shutdown(wait=False)
            raise ConfigError(f"cannot listen on {self.host}:{self.port}: {exc.strerror or exc}") from None
        self.address = self._server.sockets[0].getsockname()[:2]
        self._started = time.monotonic()
        return self.address

    async def serve_forever(self) -> None:
        await self._server.serve_forever()

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for conn in list(self._connections):
            for task in list(conn.tasks):
                task.cancel()
            conn.writer.close()
        if self._server is not None:
            try:
                await asyncio.wait_for(self._server.wait_closed(), 5)
            except asyncio.TimeoutError:
                pass
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        if self._isolated_pool is not None:
            self._isolated_pool.shutdown(wait=False, cancel_futures=True)
        self._isolated.close()

    def health(self) -> dict:
        return {
            "status": "ok", "version": VERSION, "model": self.model, "device": self.device, "workers": self.workers,
            "clients": len(self._connections), "in_flight": self._in_flight, "served": self.stats["served"],
            "errors": self.stats["errors"], "connections": self.stats["connections"], "peak_in_flight": self.stats["peak_in_flight"],
            "uptime_s": round(time.monotonic() - self._started, 3), "max_bytes": self.max_bytes, "auth": self.token is not None,
            "queued_bytes": self._queued_bytes, "evicted": self.stats["evicted"], "refused": self.stats["refused"],
            "decodes_stopped": self._isolated.killed,
        }

    def _wrong_token_delay(self, group: str) -> float:
        """Seconds to wait before answering a wrong token from the address ``group``: doubling
        from :data:`WRONG_TOKEN_DELAY` with each failure from it in the last
        :data:`WRONG_TOKEN_WINDOW` seconds, at most :data:`WRONG_TOKEN_MAX_DELAY`. With at most
        ``--max-per-ip`` connections from a group, guessing runs at a few tokens a second at most."""
        now = time.monotonic()
        recent = [t for t in self._auth_failures.get(group, []) if now - t < WRONG_TOKEN_WINDOW]
        recent.append(now)
        self._auth_failures[group] = recent[-64:]
        if len(self._auth_failures) > 4096:  # forget the oldest groups
            for key in sorted(self._auth_failures, key=lambda k: self._auth_failures[k][-1])[:1024]:
                del self._auth_failures[key]
        return min(WRONG_TOKEN_DELAY * 2 ** (len(recent) - 1), WRONG_TOKEN_MAX_DELAY)

    # --- connections ------------------------------------------------------------------------------
    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername")
        peer = f"{peer[0]}:{peer[1]}" if isinstance(peer, tuple) else str(peer)
        ip = address_group(peer.rpartition(":")[0] or peer)
        conn = _Connection(reader, writer, asyncio.Semaphore(self.max_in_flight), peer, authenticated=self.token is None,
                           write_timeout=self.write_timeout, ip=ip, handler=asyncio.current_task())
        self.stats["connections"] += 1
        same_ip = [c for c in self._connections if c.ip == ip]
        full = None
        if len(same_ip) >= self.max_per_ip:
            full, candidates = f"too many connections from {ip} (limit {self.max_per_ip})", same_ip
        elif len(self._connections) >= self.max_clients:
            full, candidates = f"too many clients (limit {self.max_clients})", list(self._connections)
        if full is not None:
            victim = self._evictable(candidates)
            if victim is None:
                self.stats["refused"] += 1
                log.warning("%s: refused (%s)", peer, full)
                await conn.error(0, "busy", full, close=True)
                await self._close_writer(writer)
                return
            self.stats["evicted"] += 1
            log.warning("%s: evicted (%s) to make room for %s", victim.peer, "idle" if victim.proven else "unauthenticated", peer)
            self._connections.discard(victim)
            victim.abort("evicted", f"dropped to make room for a new client ({full}): this connection was "
                                    + ("idle" if victim.proven else "without a valid request or AUTH") + f" for {self.evict_after:g} s or more")
        self._connections.add(conn)
        log.info("%s: connected", peer)
        try:
            await self._serve(conn)
        except (ConnectionError, OSError) as exc:
            log.info("%s: connection lost (%s)", peer, exc)
        except Exception:  # a bug here must not take the server down
            log.exception("%s: internal error", peer)
            await conn.error(0, "internal", "internal server error", close=True)
        finally:
            self._connections.discard(conn)
            conn.gone = True
            for task in list(conn.tasks):
                task.cancel()
            await self._close_writer(writer)
            log.info("%s: closed", peer)

    def _evictable(self, candidates: list[_Connection]) -> _Connection | None:
        """The connection to drop for a newcomer: one that has not proven itself (no valid request, or
        no AUTH) for ``evict_after`` seconds, oldest first; else one idle (nothing being read or
        processed) for ``evict_after`` seconds, longest idle first; else None."""
        now = time.monotonic()
        unproven = [c for c in candidates if not c.proven and now - c.connected_at >= self.evict_after]
        if unproven:
            return min(unproven, key=lambda c: c.connected_at)
        idle = [c for c in candidates if not c.reading and not c.tasks and now - c.last_active >= self.evict_after]
        return min(idle, key=lambda c: c.last_active) if idle else None

    def _reserve(self, conn: _Connection, n: int) -> bool:
        if self._queued_bytes + n > self.max_queued_bytes or (conn.queued_bytes and conn.queued_bytes + n > self.max_queued_per_connection):
            return False
        self._queued_bytes += n
        conn.queued_bytes += n
        self.stats["peak_queued_bytes"] = max(self.stats["peak_queued_bytes"], self._queued_bytes)
        return True

    def _release(self, conn: _Connection, n: int) -> None:
        self._queued_bytes -= n
        conn.queued_bytes -= n

    @staticmethod
    async def _close_writer(writer: asyncio.StreamWriter) -> None:
        writer.close()
        try:
            await asyncio.wait_for(writer.wait_closed(), 2)
        except (ConnectionError, OSError, asyncio.TimeoutError):
            pass

    async def _protocol_error(self, conn: _Connection, request_id: int, code: str, message: str) -> None:
        self.stats["errors"] += 1
        log.warning("%s: %s (%s); disconnecting", conn.peer, message, code)
        await conn.error(request_id, code, message, close=True)

    async def _acquire_slot(self, conn: _Connection) -> bool:
        """Wait for one of the connection's pipelining slots; False when the client went away
        meanwhile (its queued work is then cancelled by the caller)."""
        while True:
            try:
                await asyncio.wait_for(conn.slots.acquire(), 0.25)
                return True
            except asyncio.TimeoutError:
                if conn.gone or conn.reader.at_eof() or conn.writer.is_closing():
                    return False

    @staticmethod
    async def _discard(reader: asyncio.StreamReader, n: int) -> None:
        """Read and drop n bytes without buffering them (the caller bounds the time)."""
        while n:
            chunk = await reader.read(min(n, 65536))
            if not chunk:
                raise asyncio.IncompleteReadError(b"", n)
            n -= len(chunk)

    async def _serve(self, conn: _Connection) -> None:
        reader = conn.reader
        while True:
            if not await self._acquire_slot(conn):
                if conn.tasks:
                    log.info("%s: gone with %d requests queued; cancelled", conn.peer, len(conn.tasks))
                return
            released = False
            reserved = 0
            try:
                # a new connection must complete its first request (with a token: its AUTH) within
                # hello_timeout of connecting; HEALTH does not extend that
                first_deadline = None if conn.proven else conn.connected_at + self.hello_timeout
                wait = self.idle_timeout if first_deadline is None else min(self.idle_timeout, first_deadline - time.monotonic())
                try:
                    first = await asyncio.wait_for(reader.readexactly(1), max(wait, 0.001))
                except asyncio.TimeoutError:
                    if first_deadline is not None and wait < self.idle_timeout:
                        what = "no AUTH" if self.token is not None else "no request"
                        await self._protocol_error(conn, 0, "timeout", f"{what} within {self.hello_timeout:g} s of connecting")
                    else:
                        await self._protocol_error(conn, 0, "timeout", f"idle for {self.idle_timeout:g} s")
                    return
                except asyncio.IncompleteReadError:
                    return  # the client closed the connection between messages
                conn.reading = True
                # one deadline for the whole message, header and payload
                deadline = time.monotonic() + self.read_timeout
                if first_deadline is not None:
                    deadline = min(deadline, max(first_deadline, time.monotonic() + 0.5))
                try:
                    header = first + await asyncio.wait_for(reader.readexactly(HEADER_SIZE - 1), deadline - time.monotonic())
                    magic, version, msg_type, flags, request_id, length = unpack_header(header)
                    if magic != MAGIC:
                        await self._protocol_error(conn, 0, "bad_magic", "not a smashg pose message (bad magic)")
                        return
                    if version != VERSION:
                        await self._protocol_error(conn, request_id, "bad_version",
                                                   f"protocol version {version} not supported (server speaks {VERSION})")
                        return
                    if length > self.max_bytes:
                        await self._protocol_error(conn, request_id, "too_large",
                                                   f"message of {length} bytes exceeds the limit of {self.max_bytes}")
                        return
                    if msg_type in (AUTH, HEALTH) and length > MAX_CONTROL_BYTES:
                        await self._protocol_error(conn, request_id, "too_large",
                                                   f"an AUTH or HEALTH message of {length} bytes (limit {MAX_CONTROL_BYTES})")
                        return
                    if not conn.authenticated and msg_type not in (AUTH, HEALTH):
                        await asyncio.wait_for(self._discard(reader, length), deadline - time.monotonic())
                        await self._protocol_error(conn, request_id, "unauthorized", "this server needs a token: send AUTH first")
                        return
                    if msg_type == ESTIMATE and length:
                        if not self._reserve(conn, length):
                            await asyncio.wait_for(self._discard(reader, length), deadline - time.monotonic())
                            self.stats["errors"] += 1
                            await conn.error(request_id, "busy", "the server's queue is full; retry later")
                            continue
                        reserved = length
                    elif msg_type not in (AUTH, HEALTH, ESTIMATE) and length:
                        await asyncio.wait_for(self._discard(reader, length), deadline - time.monotonic())
                        length = 0
                    payload = (await asyncio.wait_for(reader.readexactly(length), deadline - time.monotonic())
                               if length else b"")
                except asyncio.TimeoutError:
                    await self._protocol_error(conn, 0, "timeout", f"message not completed within {self.read_timeout:g} s")
                    return
                except asyncio.IncompleteReadError as exc:
                    self.stats["errors"] += 1
                    log.warning("%s: disconnected mid-message (%d bytes of it read); dropped", conn.peer, len(exc.partial) + 1)
                    return
                finally:
                    conn.reading = False
                last_active, conn.last_active = conn.last_active, time.monotonic()

                if msg_type == HEALTH:
                    if self.token is None:
                        conn.proven = True
                    await conn.send(HEALTH_REPLY, request_id, self.health())
                elif msg_type == AUTH:
                    if self.token is None or hmac.compare_digest(payload, self.token):
                        conn.authenticated = conn.proven = True
                        await conn.send(OK, request_id, {"ok": True})
                    else:  # slowed, more with every recent failure from the same addresses
                        await asyncio.sleep(self._wrong_token_delay(conn.ip))
                        await self._protocol_error(conn, request_id, "unauthorized", "wrong token")
                        return
                elif msg_type == ESTIMATE:
                    conn.proven = True
                    task = asyncio.create_task(self._estimate(conn, request_id, flags, payload, reserved))
                    conn.tasks.add(task)
                    task.add_done_callback(conn.tasks.discard)
                    released = True  # the task releases the slot and the reserved bytes
                else:  # not a request: it neither proves the connection nor keeps it active
                    conn.last_active = last_active
                    self.stats["errors"] += 1
                    await conn.error(request_id, "bad_request", f"unknown message type {msg_type}")
            finally:
                if not released:
                    conn.slots.release()
                    if reserved:
                        self._release(conn, reserved)

    async def _estimate(self, conn: _Connection, request_id: int, flags: int, payload: bytes, reserved: int = 0) -> None:
        loop = asyncio.get_running_loop()
        self._in_flight += 1
        self.stats["peak_in_flight"] = max(self.stats["peak_in_flight"], self._in_flight)
        try:
            frame, header = payload, self.check_size(payload)  # the header is walked once, here
            scans = payload.count(b"\xff\xda") if header[0] == "jpeg" else 1
            if decode_work(*header, scans) > IN_THREAD_WORK:  # off the workers, with a deadline
                frame = await loop.run_in_executor(self._isolated_pool, self.decode_isolated, payload, conn, header)
            del payload
            if flags & (FLAG_TRACK | FLAG_RESET):
                async with conn.track_lock:  # FIFO: TRACK frames run in the order they arrived
                    if conn.gone:
                        return
                    if flags & FLAG_RESET:
                        conn.track.rect = None
                    state = conn.track if flags & FLAG_TRACK else None
                    body = await loop.run_in_executor(self._pool, self._work, frame, state, conn, header)
            else:
                body = await loop.run_in_executor(self._pool, self._work, frame, None, conn, header)
            del frame
            if body is None:
                return  # the client went away before its frame was worked on
            self.stats["served"] += 1
            await conn.send(RESULT, request_id, body)
        except BadImage as exc:
            self.stats["errors"] += 1
            log.info("%s: request %d: %s", conn.peer, request_id, exc)
            await conn.error(request_id, "bad_image", str(exc))
        except DecodeCancelled:
            pass  # the client is gone
        except asyncio.CancelledError:
            raise
        except (ConnectionError, OSError):
            pass  # the client is gone
        except Exception as exc:
            self.stats["errors"] += 1
            log.exception("%s: request %d failed", conn.peer, request_id)
            await conn.error(request_id, "internal", f"internal server error: {type(exc).__name__}")
        finally:
            self._in_flight -= 1
            conn.last_active = time.monotonic()
            if reserved:
                self._release(conn, reserved)
            conn.slots.release()

    # --- in the worker threads ------------------------------------------------------------------------
    def check_size(self, payload: bytes) -> tuple[str, int, int]:
        """(format, width, height) from the header; BadImage outside the limits."""
        return check_frame_size(payload, self.max_pixels)

    def _checked(self, image: np.ndarray | None, fmt: str, width: int, height: int) -> np.ndarray:
        return checked_frame(image, fmt, width, height)

    def decode(self, payload: bytes, header: tuple[str, int, int] | None = None) -> np.ndarray:
        """The decoded frame (``header``: :meth:`check_size`'s answer, when already known)."""
        fmt, width, height = header or self.check_size(payload)
        return self._checked(cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_COLOR), fmt, width, height)

    def decode_isolated(self, payload: bytes, conn: "_Connection | None" = None,
                        header: tuple[str, int, int] | None = None) -> np.ndarray:
        """:meth:`decode` in the child process: BadImage past ``decode_timeout`` seconds,
        DecodeCancelled as soon as ``conn`` is gone."""
        fmt, width, height = header or self.check_size(payload)
        try:
            image = self._isolated.decode(payload, self.decode_timeout, cancelled=lambda: conn is not None and conn.gone)
        except DecodeTimeout:
            raise BadImage(f"the {fmt} image of {width}x{height} pixels took more than {self.decode_timeout:g} s to decode "
                           f"(--decode-timeout); stopped") from None
        return self._checked(image, fmt, width, height)

    def _work(self, frame: bytes | np.ndarray, state: TrackState | None, conn: "_Connection | None" = None,
              header: tuple[str, int, int] | None = None) -> bytes | None:
        """The RESULT body for one frame (its bytes, or the image decoded already), or None when
        ``conn`` has gone by the time a worker takes it up."""
        from .estimator import ImageInputError

        t0 = time.perf_counter()
        if conn is not None and conn.gone:
            return None
        image = frame if isinstance(frame, np.ndarray) else self.decode(frame, header)
        del frame
        if conn is not None and conn.gone:
            return None
        estimator = self._estimators.get()
        try:
            hand = None
            if state is not None and state.rect is not None:
                rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
                tracked = estimator.landmarks_in_rect(rgb, state.rect, tracked=True)
                if tracked.presence >= estimator.min_presence:
                    hand = tracked
            if hand is None:
                hand = estimator.estimate(image)
            if state is not None:
                state.rect = rect_from_landmarks(hand.image_landmarks) if hand is not None else None
        except ImageInputError as exc:
            raise BadImage(str(exc)) from None
        finally:
            self._estimators.put(estimator)
        ms = (time.perf_counter() - t0) * 1000
        return json.dumps({"hand": hand_to_json(hand), "ms": round(ms, 3)}).encode("utf-8")


class ServerThread:
    """A :class:`PoseServer` on its own event loop in a background thread (tests, benchmarks)::

        with ServerThread(port=0, workers=2) as srv:
            hands = RemoteHands(srv.server)
    """

    def __init__(self, **kwargs):
        kwargs.setdefault("port", 0)
        self.pose_server = PoseServer(**kwargs)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="pose-server", daemon=True)

    @property
    def address(self) -> tuple[str, int]:
        return self.pose_server.address

    @property
    def server(self) -> str:
        host, port = self.address
        return f"{host}:{port}"

    def _run(self) -> None:
        async def main():
            self._loop = asyncio.get_running_loop()
            self._stop = asyncio.Event()
            try:
                await self.pose_server.start()
            except BaseException as exc:
                self._error = exc
                self._ready.set()
                return
            self._ready.set()
            try:
                await self._stop.wait()
            finally:
                await self.pose_server.close()

        asyncio.run(main())

    def start(self, timeout: float = 60.0) -> "ServerThread":
        self._thread.start()
        if not self._ready.wait(timeout):
            raise RuntimeError("the pose server did not start in time")
        if self._error is not None:
            raise self._error
        return self

    def stop(self, timeout: float = 10.0) -> None:
        if self._loop is not None and self._stop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout)

    def __enter__(self) -> "ServerThread":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def serve_until_signal(server: PoseServer, on_listening=None) -> None:
    """Run ``server`` in this thread until SIGINT or SIGTERM: start it, call
    ``on_listening(host, port)`` once it listens, wait for the signal, close it."""

    async def main():
        host, port = await server.start()
        if on_listening is not None:
            on_listening(host, port)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, stop.set)
            except (NotImplementedError, RuntimeError):
                pass
        try:
            await stop.wait()
        finally:
            await server.close()
            log.info("stopped")

    asyncio.run(main())
