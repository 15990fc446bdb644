"""Scale-out on Ray against the plain runs, on this machine (the extra 'ray'), as ratios of one run.

    python experiments/bench_ray.py                       (6 videos of 48 frames; LASA: 4 shapes, eflow, 2 folds)
    python experiments/bench_ray.py --videos 12 --frames 96 --shapes CShape,GShape

Every run is the command a user types, in a subprocess, timed from start to end (Ray's start
included; the line "Ray start" is a local Ray started and stopped with nothing to do):

- ``extract`` of ``--videos`` synthetic videos (the real test photo moved about,
  ``tests/support/videos.py``; ``<gesture>/<clip>.mp4``): plain, then ``--ray local`` with 1
  and with 2 workers; the datasets are checked equal (keypoints to 1e-5);
- ``experiments/lasa_benchmark.py --models eflow --folds 2`` on ``--shapes``: serial, then
  ``--ray local`` (every (shape, model) a task); the summaries are checked equal.

Prints one markdown table (seconds, and each Ray run's speed-up over its plain run) and a
projection of extracting 100 hours of 30 fps video on K workers from the per-frame cost of the
plain run here (an estimate: it assumes the work divides evenly and ignores I/O).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))


def parse_args(argv=None):
    from smashg_torch.cli import ArgumentParser

    p = ArgumentParser(prog="python experiments/bench_ray.py", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--videos", type=int, default=6, help="videos to extract (default: 6)")
    p.add_argument("--frames", type=int, default=48, help="frames per video (default: 48)")
    p.add_argument("--shapes", default="CShape,GShape,JShape,LShape", help="LASA development shapes (default: 4)")
    p.add_argument("--no-lasa", action="store_true", help="time the extraction only")
    p.add_argument("--backend", default="mediapipe", help="pose backend (default: mediapipe)")
    return p.parse_args(argv)


def timed(args: list[str]) -> float:
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"error: {' '.join(args)} failed:\n{done.stderr[-2000:]}")
    return time.perf_counter() - t0


def main(argv=None) -> int:
    args = parse_args(argv)
    import cv2
    import numpy as np
    from support.videos import moving_photo_frames, write_video

    from smashg_torch.data import load_dataset

    rows = []
    with tempfile.TemporaryDirectory(prefix="smashg-bench-ray-") as tmp:
        tmp = Path(tmp)
        photo = cv2.imread(str(ROOT / "tests" / "fixtures" / "handSrc.jpg"))
        frames = moving_photo_frames(photo, args.frames)
        for k in range(args.videos):
            folder = tmp / "videos" / ("ok" if k % 2 == 0 else "paper")
            folder.mkdir(parents=True, exist_ok=True)
            write_video(folder / f"v{k:03d}.mp4", frames if k % 3 else [cv2.flip(f, 1) for f in frames])
        n_frames = args.videos * args.frames
        start = timed(["-c", "from smashg_torch.scale import connect\nwith connect('local'): pass"])
        rows.append(("Ray start (local, nothing to do)", "-", start, None))
        base = ["-m", "smashg_torch.extract", str(tmp / "videos"), "--backend", args.backend]
        plain = timed(base + ["--out", str(tmp / "plain")])
        rows.append((f"extract, {args.videos} videos x {args.frames} frames: plain", "1 process", plain, None))
        for workers in (1, 2):
            t = timed(base + ["--out", str(tmp / f"ray{workers}"), "--ray", "local", "--workers", str(workers)])
            rows.append((f"extract --ray local --workers {workers}", f"{workers} actor(s)", t, plain / t))
            a, b = load_dataset(tmp / "plain"), load_dataset(tmp / f"ray{workers}")
            assert [c.name for c in a.clips] == [c.name for c in b.clips]
            assert all(np.allclose(x.keypoints, y.keypoints, atol=1e-5) for x, y in zip(a.clips, b.clips))
        lasa = None if args.no_lasa else ["experiments/lasa_benchmark.py", "--models", "eflow", "--folds", "2", "--shapes", args.shapes,
                "--no-figure", "--no-progress"]
        if lasa is None:
            return report(rows, plain, n_frames)
        serial = timed(lasa + ["--out", str(tmp / "lasa_serial")])
        n_shapes = len(args.shapes.split(","))
        rows.append((f"LASA, {n_shapes} shapes x (krr, eflow), 2 folds: serial", "1 process", serial, None))
        ray_t = timed(lasa + ["--out", str(tmp / "lasa_ray"), "--ray", "local"])
        rows.append(("LASA --ray local", "2 CPUs", ray_t, serial / ray_t))
        sa, sb = (json.loads((tmp / d / "results.json").read_text())["summary"] for d in ("lasa_serial", "lasa_ray"))
        for s in (sa, sb):
            for v in s.values():
                v.pop("fit_seconds_per_model", None)
        assert sa == sb, "the Ray run's LASA summary differs from the serial one"
    return report(rows, plain, n_frames)


def report(rows, plain: float, n_frames: int) -> int:
    print("| run | workers | seconds | speed-up over the plain run |\n|---|---|---:|---:|")
    for name, workers, t, ratio in rows:
        print(f"| {name} | {workers} | {t:.1f} | {'' if ratio is None else f'{ratio:.2f}x'} |")
    per_frame = plain / n_frames  # one worker's cost a frame, the plain run's start-up included (so an overestimate)
    hours = 100 * 3600 * 30 * per_frame / 3600
    print(f"\nPer frame on one worker (the plain run over its frames, start-up included): {1000 * per_frame:.1f} ms. "
          f"Projection, 100 h of 30 fps video (10.8 M frames): {hours:,.0f} worker-hours; on K workers about "
          + ", ".join(f"K={k}: {hours / k:,.1f} h" for k in (8, 32, 128)) + " (an estimate: even division, no start-up or I/O).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
