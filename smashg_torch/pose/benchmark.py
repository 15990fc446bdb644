"""Time the ONNX hand pipeline: ms/frame for full vs lite, detection vs tracking mode.

    python -m smashg_torch.pose.benchmark tests/fixtures/handSrc.jpg --frames 50

Detection mode runs palm detection + landmarks on every frame; tracking mode crops from the
previous frame's landmarks (landmark network only, after the first frame). The same photo is
used for every frame, so tracking never falls back to detection. Figures depend on the
machine and on what else runs on it.
"""
from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from .estimator import MediaPipeHands


def time_per_frame(estimator: MediaPipeHands, frame: np.ndarray, frames: int, warmup: int = 3) -> tuple[float, float]:
    """(median, mean) milliseconds per :meth:`MediaPipeHands.estimate` call."""
    for _ in range(warmup):
        estimator.estimate(frame)
    times = []
    for _ in range(frames):
        t0 = time.perf_counter()
        estimator.estimate(frame)
        times.append((time.perf_counter() - t0) * 1000)
    return float(np.median(times)), float(np.mean(times))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("image")
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--threads", type=int, default=None, help="onnxruntime intra-op threads")
    parser.add_argument("--providers", nargs="*", default=None, help="e.g. CUDAExecutionProvider CPUExecutionProvider")
    args = parser.parse_args(argv)
    frame = cv2.imread(args.image)
    if frame is None:
        raise SystemExit(f"cannot read {args.image}")
    print(f"{args.image} {frame.shape[1]}x{frame.shape[0]}, {args.frames} frames")
    for variant in ("full", "lite"):
        for tracking in (False, True):
            est = MediaPipeHands(variant, tracking=tracking, providers=args.providers, num_threads=args.threads)
            median, mean = time_per_frame(est, frame, args.frames)
            mode = "tracking " if tracking else "detection"
            print(f"{variant:4s} {mode}: {median:6.1f} ms/frame median, {mean:6.1f} mean  ({', '.join(est.providers)})")
    est = MediaPipeHands("full", providers=args.providers, num_threads=args.threads)
    rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
    times = []
    for i in range(args.frames + 3):
        t0 = time.perf_counter()
        est.detect_palms(rgb)
        if i >= 3:
            times.append((time.perf_counter() - t0) * 1000)
    print(f"palm detector alone: {np.median(times):6.1f} ms/frame median")


if __name__ == "__main__":
    main()
