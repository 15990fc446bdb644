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
use more than one worker). Figures depend on the machine and on what else runs on it.
"""
from __future__ import annotations

import argparse
import os
import select
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from smashg_torch.errors import SmashgError  # noqa: E402
from smashg_torch.extract import moving_photo_frames, providers_for  # noqa: E402
from smashg_torch.pose import MediaPipeHands  # noqa: E402
from smashg_torch.pose.remote import RemoteHands  # noqa: E402

PHOTO = ROOT / "tests" / "fixtures" / "handSrc.jpg"


def start_server(args) -> tuple[subprocess.Popen, str]:
    cmd = [sys.executable, "-m", "smashg_torch.serve", "--port", "0", "--model", args.model, "--workers", str(args.workers),
           "--device", args.device, "--quiet", "--max-in-flight", str(max(args.window, 1)), "--max-clients", "256"]
    if args.threads:
        cmd += ["--threads", str(args.threads)]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    ready, _, _ = select.select([proc.stdout], [], [], 120)
    line = proc.stdout.readline() if ready else ""
    if not line.startswith("listening on "):
        proc.kill()
        raise SystemExit(f"the server did not start: {line or proc.stderr.read()}")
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


def run_clients(address: str, frames, n_clients: int, window: int, args) -> dict:
    latencies: list[float] = []
    lock = threading.Lock()
    errors = []
    barrier = threading.Barrier(n_clients + 1)

    def client():
        try:
            with RemoteHands(address, tracking=args.mode == "tracking", encoding=args.encoding, max_in_flight=window,
                             timeout=300) as c:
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
    barrier.wait()
    t_all = time.perf_counter()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t_all
    if errors:
        raise errors[0]
    return {"frames": len(frames) * n_clients, "wall": wall, "latency": latencies}


def fmt(name, clients, window, r) -> str:
    lat = np.asarray(r["latency"]) * 1000
    return (f"| {name} | {clients} | {window} | {r['frames']} | {r['frames'] / r['wall']:.1f} | "
            f"{np.median(lat):.1f} | {np.percentile(lat, 95):.1f} |")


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
    args = p.parse_args(argv)
    clients = [int(c) for c in args.clients.split(",") if c]

    frames = moving_photo_frames(cv2.imread(str(PHOTO)), args.frames)
    rows = [fmt("local", 1, 1, local_row(frames, args))]
    proc, address = start_server(args)
    try:
        rows.append(fmt("server", 1, 1, run_clients(address, frames, 1, 1, args)))
        for n in clients:
            rows.append(fmt("server", n, args.window, run_clients(address, frames, n, args.window, args)))
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
    print(f"model {args.model}, {args.mode} mode, {args.device}, server workers {args.workers} x {local_threads(args)} "
          f"onnxruntime threads (local: {local_threads(args)}), {args.encoding} frames 640x480, {os.cpu_count()} CPU cores\n")
    print("| backend | clients | in flight / client | frames | frames/s | latency median ms | latency p95 ms |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    try:
        main()
    except SmashgError as exc:
        raise SystemExit(f"error: {exc}") from None
