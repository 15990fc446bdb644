#!/usr/bin/env python
"""Frames per second and latency of the pose server over loopback, with 1 and 8 clients,
against the local backend on the same frames.

    python experiments/bench_server.py --frames 40
    python experiments/bench_server.py --frames 200 --clients 1,8 --workers 4 --device cuda

The server (``python -m smashg_torch.serve``) runs as a subprocess on an ephemeral port of
127.0.0.1, so that its threads do not share this process's GIL with the clients. Each client is
a thread with its own :class:`~smashg_torch.pose.remote.RemoteHands` connection sending the
same ``--frames`` frames (tests/fixtures/handSrc.jpg moved about, 640x480, JPEG quality 95 or
PNG) with ``--window`` frames in flight (window 1: one round trip at a time).

Rows: ``local`` runs ``MediaPipeHands`` in this process one frame after the other with the
onnxruntime threads of one server worker (the baseline: latency = time per frame); ``server`` rows: ``frames/s`` = all clients' frames / wall
time; latency = submit -> answer per frame (median, 95th percentile), which includes the
client's image encoding, queueing behind the frames in flight, and the server's decoding.
``--mode tracking`` sends TRACK frames (processed in order per connection, so one client cannot
use more than one worker). The ``under attack`` row (skip it with ``--no-attack``) repeats the
last server row while hostile clients, all from 127.0.0.1 like the good ones, hammer the server:
garbage bytes, a 4 GB length header, half-sent frames, a slow sender, a small PNG of
20000x20000 pixels, 200 idle connections, a client that sends and never reads, and pipelined
8 MB payloads of JPEG marker bytes; a good client refused as ``busy`` reconnects. ``server RSS``
is the server process's peak resident memory during the row. Figures depend on the machine and
on what else runs on it.
"""
from __future__ import annotations

import argparse
import os
import select
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.append(str(ROOT / "tests"))  # for support.videos, the tests' synthetic video

from smashg_torch.errors import SmashgError  # noqa: E402
from smashg_torch.pose import MediaPipeHands  # noqa: E402
from smashg_torch.pose.estimator import providers_for  # noqa: E402
from smashg_torch.pose.remote import RemoteError, RemoteHands, parse_address  # noqa: E402
from smashg_torch.pose.wire import ESTIMATE, HEALTH, MAGIC, pack  # noqa: E402
from support.videos import moving_photo_frames  # noqa: E402

PHOTO = ROOT / "tests" / "fixtures" / "handSrc.jpg"


def start_server(args) -> tuple[subprocess.Popen, str]:
    cmd = [sys.executable, "-m", "smashg_torch.serve", "--port", "0", "--model", args.model, "--workers", str(args.workers),
           "--device", args.device, "--quiet", "--max-in-flight", str(max(args.window, 1)), "--max-clients", "256"]
    if args.threads:
        cmd += ["--threads", str(args.threads)]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # the server's log goes to a file: a pipe nobody reads would fill up under attack (every refused
    # client is a warning) and block the server's event loop on a write
    log_file = tempfile.TemporaryFile("w+")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log_file, text=True, env=env)
    ready, _, _ = select.select([proc.stdout], [], [], 120)
    line = proc.stdout.readline() if ready else ""
    if not line.startswith("listening on "):
        proc.kill()
        log_file.seek(0)
        raise SystemExit(f"the server did not start: {line or log_file.read()}")
    return proc, line.split()[2]


def local_threads(args) -> int:
    """The onnxruntime threads of one server worker (the local baseline uses the same)."""
    return args.threads or max(1, (os.cpu_count() or 1) // args.workers)


def local_row(frames, args) -> dict:
    est = MediaPipeHands(args.model, tracking=args.mode == "tracking", providers=providers_for(args.device),
                         num_threads=local_threads(args))
    for f in frames[:3]:
        est.estimate(f)
    est.reset()
    times = []
    t_all = time.perf_counter()
    for f in frames:
        t0 = time.perf_counter()
        est.estimate(f)
        times.append(time.perf_counter() - t0)
    return {"frames": len(frames), "wall": time.perf_counter() - t_all, "latency": times}


def connect(address: str, args, window: int) -> RemoteHands:
    """A client; a refusal (busy: the server or this address is full) is retried for up to 30 s."""
    deadline = time.monotonic() + 30
    while True:
        c = None
        try:
            c = RemoteHands(address, tracking=args.mode == "tracking", encoding=args.encoding, max_in_flight=window,
                            timeout=300)
            c.health()  # a refusal comes as the answer to the first request
            return c
        except RemoteError:
            if c is not None:
                c.close()
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def server_rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def png_bomb(side: int = 20000) -> bytes:
    """A small PNG (1-bit gray) that decodes to side x side pixels."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    z = zlib.compressobj(9)
    row = b"\0" * (1 + (side + 7) // 8)
    idat = b"".join(z.compress(row) for _ in range(side)) + z.flush()
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", side, side, 1, 0, 0, 0, 0)) + chunk(b"IDAT", idat)
            + chunk(b"IEND", b""))


class Attack:
    """Hostile clients in threads, each looping until stop() (see the module docstring)."""

    def __init__(self, address: str):
        self.addr = parse_address(address)
        self.stop_event = threading.Event()
        self.photo = PHOTO.read_bytes()
        self.bomb = png_bomb()
        self.markers = (b"\xff\xd8" + b"\xff\xfe\x00\x02" * (2 * 1024 * 1024))[:8 * 1024 * 1024]
        self.threads = [threading.Thread(target=self._loop, args=(a,), daemon=True) for a in (
            self.garbage, self.huge_header, self.half_frame, self.slow_sender, self.bomb_png, self.no_read, self.marker_payloads,
            self.idle)]

    def _sock(self, timeout: float, rcvbuf: int | None = None) -> socket.socket:
        s = socket.socket()
        if rcvbuf:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        s.settimeout(timeout)
        s.connect(self.addr)
        return s

    @staticmethod
    def _drain(s: socket.socket) -> None:
        try:
            while s.recv(65536):
                pass
        except OSError:
            pass

    def _loop(self, attack) -> None:
        while not self.stop_event.is_set():
            try:
                attack()
            except OSError:
                time.sleep(0.05)

    def garbage(self):
        with self._sock(2) as s:
            s.sendall(b"GET / HTTP/1.1\r\n\r\n" + os.urandom(256))
            self._drain(s)

    def huge_header(self):
        with self._sock(2) as s:
            s.sendall(struct.pack(">4sBBHII", MAGIC, 1, ESTIMATE, 0, 1, 2 ** 32 - 1))
            self._drain(s)

    def half_frame(self):
        with self._sock(15) as s:
            s.sendall(pack(ESTIMATE, 1, self.photo)[:5000])
            self._drain(s)

    def slow_sender(self):
        with self._sock(5) as s:
            frame = pack(ESTIMATE, 1, self.photo)
            for k in range(0, len(frame), 64):
                if self.stop_event.is_set():
                    break
                s.sendall(frame[k:k + 64])
                time.sleep(0.1)

    def bomb_png(self):
        with self._sock(5) as s:
            s.sendall(pack(ESTIMATE, 1, self.bomb))
            s.recv(65536)

    def no_read(self):
        with self._sock(1, rcvbuf=4096) as s:
            s.sendall(b"".join(pack(ESTIMATE, i, self.photo) for i in range(1, 17)))
            while not self.stop_event.is_set():
                s.sendall(pack(HEALTH, 99) * 64)

    def marker_payloads(self):
        with self._sock(10) as s:
            for i in range(8):
                s.sendall(pack(ESTIMATE, i + 1, self.markers))
            time.sleep(0.5)

    def idle(self):
        held = []
        try:
            while len(held) < 200 and not self.stop_event.is_set():
                try:
                    held.append(self._sock(1))
                except OSError:
                    time.sleep(0.01)
            self.stop_event.wait(2)
        finally:
            for s in held:
                s.close()

    def __enter__(self) -> "Attack":
        for t in self.threads:
            t.start()
        time.sleep(2)  # under way before the good clients start
        return self

    def __exit__(self, *exc) -> None:
        self.stop_event.set()
        for t in self.threads:
            t.join(20)


def with_rss(pid: int, fn):
    """fn()'s result with the server's peak resident memory (MB) while it ran."""
    peak, stop = [server_rss_mb(pid)], threading.Event()

    def watch():
        while not stop.is_set():
            peak[0] = max(peak[0], server_rss_mb(pid))
            time.sleep(0.05)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    try:
        r = fn()
    finally:
        stop.set()
        t.join()
    r["rss"] = peak[0]
    return r


def run_clients(address: str, frames, n_clients: int, window: int, args) -> dict:
    latencies: list[float] = []
    lock = threading.Lock()
    errors = []
    barrier = threading.Barrier(n_clients + 1)

    def client():
        try:
            with connect(address, args, window) as c:
                c.estimate(frames[0])  # warm the connection
                c.reset()
                barrier.wait()
                pending = []
                for f in frames:
                    t0 = time.perf_counter()
                    fut = c.submit(f)
                    fut.add_done_callback(lambda _f, t0=t0: pending.append(time.perf_counter() - t0))
                    if window == 1:
                        fut.result(300)
                while len(pending) < len(frames):
                    time.sleep(0.001)
                with lock:
                    latencies.extend(pending)
        except BaseException as exc:
            errors.append(exc)
            try:
                barrier.abort()
            except threading.BrokenBarrierError:
                pass

    threads = [threading.Thread(target=client) for _ in range(n_clients)]
    for t in threads:
        t.start()
    try:
        barrier.wait()
    except threading.BrokenBarrierError:
        for t in threads:
            t.join()
        raise errors[0] if errors else RuntimeError("a client failed") from None
    t_all = time.perf_counter()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t_all
    if errors:
        raise errors[0]
    return {"frames": len(frames) * n_clients, "wall": wall, "latency": latencies}


def fmt(name, clients, window, r) -> str:
    lat = np.asarray(r["latency"]) * 1000
    rss = f"{r['rss']:.0f}" if "rss" in r else "-"
    return (f"| {name} | {clients} | {window} | {r['frames']} | {r['frames'] / r['wall']:.1f} | "
            f"{np.median(lat):.1f} | {np.percentile(lat, 95):.1f} | {rss} |")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=40, help="frames per client (default: 40)")
    p.add_argument("--clients", default="1,8", help="comma-separated client counts (default: 1,8)")
    p.add_argument("--window", type=int, default=8, help="frames in flight per client (default: 8)")
    p.add_argument("--workers", type=int, default=2, help="server worker threads (default: 2)")
    p.add_argument("--threads", type=int, default=None, help="onnxruntime threads per worker (default: the server's)")
    p.add_argument("--model", default="full", choices=("full", "lite"))
    p.add_argument("--mode", default="detection", choices=("detection", "tracking"))
    p.add_argument("--encoding", default="jpeg", choices=("jpeg", "png"))
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.add_argument("--no-attack", action="store_true", help="skip the 'under attack' row")
    args = p.parse_args(argv)
    clients = [int(c) for c in args.clients.split(",") if c]

    frames = moving_photo_frames(cv2.imread(str(PHOTO)), args.frames)
    rows = [fmt("local", 1, 1, local_row(frames, args))]
    proc, address = start_server(args)
    try:
        rows.append(fmt("server", 1, 1, with_rss(proc.pid, lambda: run_clients(address, frames, 1, 1, args))))
        for n in clients:
            rows.append(fmt("server", n, args.window,
                            with_rss(proc.pid, lambda: run_clients(address, frames, n, args.window, args))))
        if not args.no_attack:
            n = clients[-1] if clients else 1
            with Attack(address):
                r = with_rss(proc.pid, lambda: run_clients(address, frames, n, args.window, args))
            rows.append(fmt("server under attack", n, args.window, r))
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
    print(f"model {args.model}, {args.mode} mode, {args.device}, server workers {args.workers} x {local_threads(args)} "
          f"onnxruntime threads (local: {local_threads(args)}), {args.encoding} frames 640x480, {os.cpu_count()} CPU cores\n")
    print("| backend | clients | in flight / client | frames | frames/s | latency median ms | latency p95 ms | server RSS MB |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    try:
        main()
    except SmashgError as exc:
        raise SystemExit(f"error: {exc}") from None
