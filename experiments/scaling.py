#!/usr/bin/env python
"""How each cost grows with its work: one table per stage, time against the size of the work,
with the exponent of a power law fitted through the points (time ~ size^k; k = 1 is linear),
and a log-log plot of all of them.

    python experiments/scaling.py                       # the default sizes (a few minutes on 2 cores)
    python experiments/scaling.py --quick               # smaller sizes, for a look
    python experiments/scaling.py --plot docs/scaling.png

Stages and their work (each timed once, after one warm-up call, on this machine's CPU):

- IK: the batched fit of the built-in hand to 100, 1k and 10k frames (a built-in clip's frames,
  tiled, with 2 mm of noise), whole;
- rollout: 10^2 .. 10^5 starts x 30 Euler steps of kernel ridge trained on the built-in OK clips;
- training: kernel ridge, random Fourier features, the Gaussian process (exact up to its
  max_exact pairs, sparse past it) and the default model (eflow) on 10^2 .. 10^4 transition pairs
  of smooth 12-D trajectories (eflow and the exact models stop where one fit would take minutes);
- pose: the shipped estimator (full model, tracking) over 10, 30 and 100 frames of the test photo
  moved about, the cost of ``extract`` per video length;
- viewer: the mesh payload's bytes against frames (exact, from the format).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def timed(fn, repeat: int = 1) -> float:
    fn()  # warm-up: imports, caches, thread pools
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t0) / repeat


def exponent(sizes, values) -> float:
    s, v = np.log(np.asarray(sizes, float)), np.log(np.maximum(np.asarray(values, float), 1e-12))
    return float(np.polyfit(s, v, 1)[0]) if len(s) >= 2 else float("nan")


def ik_rows(sizes):
    import torch

    from smashg_torch.data.synthetic import write_builtin_dataset
    from smashg_torch.data import load_dataset
    from smashg_torch.hand_model import load_hand_model
    from smashg_torch.hand_model.ik import fit_keypoints

    torch.set_num_threads(1)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        write_builtin_dataset(Path(tmp) / "d", n_clips=1, seed=0)
        clip = load_dataset(Path(tmp) / "d").clips[0]
    hand = load_hand_model("builtin")
    rng = np.random.default_rng(0)
    rows = []
    for n in sizes:
        reps = int(np.ceil(n / len(clip)))
        kp = np.tile(clip.keypoints, (reps, 1, 1))[:n] + rng.normal(0, 0.002, (n, 21, 3))
        rows.append((n, timed(lambda: fit_keypoints(kp, None, hand=hand, progress=False, log=lambda m: None))))
    return rows


def rollout_rows(sizes):
    from smashg_torch.data.builtin import open_dataset
    from smashg_torch.dynamics.fitting import fit_models
    from smashg_torch.features import FeatureSpec
    from smashg_torch.synthesis import rollout

    ds = open_dataset(str(ROOT / "data" / "builtin"), generate=True)
    model = fit_models(ds, ["ok"], "krr", spec=FeatureSpec())["ok"]
    rng = np.random.default_rng(0)
    rows = []
    for n in sizes:
        z0 = rng.normal(0, 1, (n, model.dim))
        rows.append((n, timed(lambda: rollout(model, z0, steps=30, delta=1.0))))
    return rows


def smooth_trajectories(pairs: int, dim: int = 12, length: int = 40, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out, total = [], 0
    while total < pairs:
        start, end = rng.normal(0, 1, dim), rng.normal(0, 1, dim)
        s = (1 - np.cos(np.linspace(0, np.pi, length)))[:, None] / 2
        out.append(start + (end - start) * s + rng.normal(0, 0.02, (length, dim)))
        total += length - 1
    return out


def training_rows(name: str, sizes, params=None):
    from smashg_torch.dynamics import TrainData, model_class

    rows = []
    for n in sizes:
        data = TrainData.from_trajectories(smooth_trajectories(n), trainer={"max_epochs": 30, "seed": 0})
        rows.append((len(data.X), timed(lambda: model_class(name)(**(params or {})).fit(data))))
    return rows


def pose_rows(sizes):
    import cv2

    from smashg_torch.pose import MediaPipeHands

    photo = cv2.imread(str(ROOT / "tests" / "fixtures" / "handSrc.jpg"))
    h, w = photo.shape[:2]
    frames = [cv2.warpAffine(photo, np.float32([[1, 0, 20 * np.sin(k / 5)], [0, 1, 10 * np.cos(k / 7)]]), (w, h))
              for k in range(max(sizes))]
    est = MediaPipeHands("full", tracking=True, num_threads=1)  # loaded once, as extract does
    rows = []
    for n in sizes:
        def run():
            for f in frames[:n]:
                est.estimate(f)
        rows.append((n, timed(run)))
    return rows


def viewer_rows(sizes):
    from smashg_torch.hand_model import load_hand_model
    from smashg_torch.viewer import frame_bytes
    from smashg_torch.viewer.payload import MESH_HEADER

    V = int(load_hand_model("builtin").v_template.shape[0])
    return [(n, MESH_HEADER.size + n * frame_bytes(V) + (-n % 4)) for n in sizes]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="smaller sizes (about a minute)")
    p.add_argument("--plot", default=None, help="write the log-log plot here (PNG)")
    args = p.parse_args(argv)
    q = args.quick
    stages = [
        ("IK, batched", "frames", "s", lambda: ik_rows([100, 1000] if q else [100, 1000, 10_000])),
        ("rollout, krr, 30 Euler steps", "starts", "s", lambda: rollout_rows([100, 1000, 10_000] if q else [100, 1000, 10_000, 100_000])),
        ("training krr", "pairs", "s", lambda: training_rows("krr", [100, 1000] if q else [100, 1000, 4000])),
        ("training rff", "pairs", "s", lambda: training_rows("rff", [100, 1000] if q else [100, 1000, 10_000])),
        ("training gp (exact, then sparse)", "pairs", "s", lambda: training_rows("gp", [100, 300] if q else [100, 1000, 4000])),
        ("training eflow (default)", "pairs", "s", lambda: training_rows("eflow", [100, 300] if q else [100, 300, 1000])),
        ("pose, full model, tracking", "frames", "s", lambda: pose_rows([10, 30] if q else [10, 30, 100])),
        ("viewer mesh payload", "frames", "bytes", lambda: viewer_rows([100, 1000, 10_000])),
    ]
    results = []
    for name, unit, measure, run in stages:
        rows = run()
        k = exponent(*zip(*rows))
        results.append((name, unit, measure, rows, k))
        print(f"\n{name} (time ~ {unit}^k, k = {k:.2f})\n")
        print(f"| {unit} | {measure} | {measure} per {unit[:-1]} |")
        print("|---:|---:|---:|")
        for n, v in rows:
            per = v / n
            print(f"| {n} | {v:.4g} | {per:.3g} |" if measure == "s" else f"| {n} | {v:.0f} | {per:.1f} |", flush=True)
    print("\n| stage | work | exponent k |")
    print("|---|---|---:|")
    for name, unit, measure, rows, k in results:
        print(f"| {name} | {rows[0][0]}..{rows[-1][0]} {unit} | {k:.2f} |")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7.5, 5), layout="constrained")
        for name, unit, measure, rows, k in results:
            if measure != "s":
                continue
            n, v = zip(*rows)
            ax.loglog(n, v, "o-", label=f"{name} (k = {k:.2f})")
        ax.set_xlabel("size of the work (frames, starts or pairs)")
        ax.set_ylabel("seconds")
        ax.set_title("How each cost grows with its work (2 CPU cores, one run)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.savefig(args.plot, dpi=110)
        print(f"\nwrote {args.plot}")


if __name__ == "__main__":
    main()
