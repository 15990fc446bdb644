#!/usr/bin/env python
"""Frames per second of the ONNX hand pipeline (full / lite, tracking / detection) on one
synthetic video, and of MediaPipe 0.10.21 itself on the same frames when a side virtual
environment has it.

    python experiments/bench_pose.py --frames 60
    python experiments/bench_pose.py --frames 200 --device cuda
    python experiments/bench_pose.py --mediapipe-python /tmp/mpvenv/bin/python   # the default

The video: tests/fixtures/handSrc.jpg moved about (``moving_photo_frames`` of tests/support/videos.py:
rotation, scale, shift), 640x480. Detection mode runs the palm detector and the landmark network
on every frame; tracking mode crops each frame from the previous frame's landmarks. MediaPipe
pins numpy<2 and cannot share the project's environment: it runs in a subprocess of the side
environment's Python on the same frames (written to a temporary .npy), with
``mediapipe.solutions.hands`` (``static_image_mode`` True = detection, False = tracking).
Its "lite" graph also swaps in ``palm_detection_lite``, which this package does not ship.

Columns: ``ms/frame`` median over the frames after 3 warm-up frames; ``frames/s`` = frames /
total time; ``hands`` = frames with a hand; ``px vs mediapipe`` = mean distance (pixels) of the
21 image landmarks to MediaPipe's in the same model and mode, over frames where both found one.
Figures depend on the machine and on what else runs on it.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.append(str(ROOT / "tests"))  # for support.videos, the tests' synthetic video

from smashg_torch.errors import SmashgError  # noqa: E402
from smashg_torch.pose import MediaPipeHands  # noqa: E402
from smashg_torch.pose.estimator import providers_for  # noqa: E402
from support.videos import moving_photo_frames  # noqa: E402

PHOTO = ROOT / "tests" / "fixtures" / "handSrc.jpg"
WARMUP = 3

MEDIAPIPE_SCRIPT = r"""
import json, sys, time
import numpy as np
import mediapipe as mp
frames = np.load(sys.argv[1])
out = {"version": mp.__version__, "runs": []}
for complexity, name in ((1, "full"), (0, "lite")):
    for static, mode in ((False, "tracking"), (True, "detection")):
        hands = mp.solutions.hands.Hands(static_image_mode=static, max_num_hands=1, model_complexity=complexity,
                                         min_detection_confidence=0.5, min_tracking_confidence=0.5)
        for f in frames[:%(warmup)d]:
            hands.process(f[..., ::-1].copy())
        hands.close()
        hands = mp.solutions.hands.Hands(static_image_mode=static, max_num_hands=1, model_complexity=complexity,
                                         min_detection_confidence=0.5, min_tracking_confidence=0.5)
        times, landmarks = [], []
        t_all = time.perf_counter()
        for f in frames:
            rgb = f[..., ::-1].copy()
            t0 = time.perf_counter()
            res = hands.process(rgb)
            times.append(time.perf_counter() - t0)
            if res.multi_hand_landmarks:
                h, w = f.shape[:2]
                landmarks.append([[p.x * w, p.y * h] for p in res.multi_hand_landmarks[0].landmark])
            else:
                landmarks.append(None)
        total = time.perf_counter() - t_all
        hands.close()
        out["runs"].append({"model": name, "mode": mode, "times": times, "total": total, "landmarks": landmarks})
print(json.dumps(out))
"""


def time_ours(frames, variant: str, tracking: bool, providers, threads) -> dict:
    est = MediaPipeHands(variant, tracking=tracking, providers=providers, num_threads=threads)
    for f in frames[:WARMUP]:
        est.estimate(f)
    est.reset()
    times, landmarks = [], []
    t_all = time.perf_counter()
    for f in frames:
        t0 = time.perf_counter()
        hand = est.estimate(f)
        times.append(time.perf_counter() - t0)
        landmarks.append(None if hand is None else hand.image_landmarks[:, :2])
    return {"times": times, "total": time.perf_counter() - t_all, "landmarks": landmarks, "providers": est.providers}


def run_mediapipe(python: str, frames, timeout: float) -> dict | None:
    if not Path(python).exists():
        print(f"(mediapipe skipped: {python} not found)", file=sys.stderr)
        return None
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "frames.npy"
        np.save(path, np.stack(frames))
        script = Path(tmp) / "mp_bench.py"
        script.write_text(MEDIAPIPE_SCRIPT % {"warmup": WARMUP})
        try:
            r = subprocess.run([python, str(script), str(path)], capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            print("(mediapipe skipped: timed out)", file=sys.stderr)
            return None
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["?"])[-1]
        print(f"(mediapipe skipped: {last})", file=sys.stderr)
        return None
    return json.loads(r.stdout.strip().splitlines()[-1])


def px_diff(a, b) -> float:
    d = [np.linalg.norm(np.asarray(x) - np.asarray(y), axis=1).mean() for x, y in zip(a, b) if x is not None and y is not None]
    return float(np.mean(d)) if d else float("nan")


def row(backend, model, mode, run, ref=None) -> str:
    ms = 1000 * float(np.median(run["times"]))
    fps = len(run["times"]) / run["total"]
    found = sum(x is not None for x in run["landmarks"])
    diff = "-" if ref is None else f"{px_diff(run['landmarks'], ref['landmarks']):.2f}"
    return f"| {backend} | {model} | {mode} | {ms:.1f} | {fps:.1f} | {found}/{len(run['times'])} | {diff} |"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.add_argument("--threads", type=int, default=None, help="onnxruntime intra-op threads (default: onnxruntime's)")
    p.add_argument("--mediapipe-python", default="/tmp/mpvenv/bin/python", help="Python of a venv with mediapipe 0.10.21")
    p.add_argument("--no-mediapipe", action="store_true")
    p.add_argument("--timeout", type=float, default=600)
    args = p.parse_args(argv)

    photo = cv2.imread(str(PHOTO))
    frames = moving_photo_frames(photo, args.frames)
    providers = providers_for(args.device)
    ours = {}
    for variant in ("full", "lite"):
        for tracking in (True, False):
            ours[(variant, "tracking" if tracking else "detection")] = time_ours(frames, variant, tracking, providers, args.threads)
    mp_out = None if args.no_mediapipe else run_mediapipe(args.mediapipe_python, frames, args.timeout)
    mp_runs = {(r["model"], r["mode"]): r for r in mp_out["runs"]} if mp_out else {}

    provider_names = ", ".join(next(iter(ours.values()))["providers"])
    print(f"{args.frames} frames 640x480 (handSrc.jpg moved about); ours on onnxruntime [{provider_names}], "
          f"threads={args.threads or 'default'}" + (f"; mediapipe {mp_out['version']} (CPU)" if mp_out else "") + "\n")
    print("| backend | model | mode | ms/frame (median) | frames/s | hands | px vs mediapipe |")
    print("|---|---|---|---|---|---|---|")
    for (variant, mode), run in ours.items():
        print(row("smashg onnx", variant, mode, run, mp_runs.get((variant, mode))))
    for (variant, mode), run in mp_runs.items():
        print(row(f"mediapipe {mp_out['version']}", variant, mode, run))


if __name__ == "__main__":
    try:
        main()
    except SmashgError as exc:
        raise SystemExit(f"error: {exc}") from None
