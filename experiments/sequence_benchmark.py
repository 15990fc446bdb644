"""Gesture sequences and mixing on the built-in data: the measurements of issue 11, parts 1 and 2.

    python experiments/sequence_benchmark.py --checkpoints runs/s11/ckpt [--n 20] [--figures docs]

Needs one model per gesture (``python -m smashg_torch.train gesture=all checkpoint_dir=CKPT``).
Synthesises ``--n`` random sequences of three gestures (no gesture twice in a row; seeded),
and prints, per sequence and overall: the largest frame-to-frame step (largest keypoint
displacement, mm) at a switch against the largest inside single-gesture rollouts of the
gestures the switch joins (same solver, delta, steps), the share of segments the recogniser
(one-step error over every gesture's model) assigns to their gesture, and the hand validity
of the sequences beside the real start clips'. With ``--figures DIR``: DIR/sequence_strip.png
(scissors, paper, thumbs_up) and DIR/mixing_ok_paper.png (end poses for w = 0 .. 1).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from smashg_torch.data.builtin import open_dataset
from smashg_torch.synthesis.mixing import mix_end_poses, plot_mix_end_poses
from smashg_torch.synthesis.sequence import (
    plot_strip,
    sequence_checks,
    synthesize_sequence,
)
from smashg_torch.synthesis.setup import load_setup


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoints", default="checkpoints")
    p.add_argument("--data", default="data/builtin")
    p.add_argument("--model", default="krr")
    p.add_argument("--n", type=int, default=20)
    p.add_argument("--solver", default="rk4")
    p.add_argument("--delta", type=float, default=1.0)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--return-steps", type=int, default=30)
    p.add_argument("--window", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--figures", default=None)
    p.add_argument("--no-validity", action="store_true")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    ds = open_dataset(Path(a.data), generate=True)
    setups = {g: load_setup(g, a.model, a.checkpoints, a.data, dataset=ds) for g in ds.labels}
    models = {g: s.model for g, s in setups.items()}
    starts = {g: s.starts for g, s in setups.items()}
    rng = np.random.default_rng(a.seed)
    print(f"{a.n} random sequences of three, {a.model}, {a.solver}, delta {a.delta:g}, {a.steps} frames per gesture, "
          f"{a.return_steps} per return, blend {a.window}")
    print("| # | sequence | largest step at a switch (mm) | limit: single rollouts of the joined gestures (mm) | segments recognised |")
    print("|---:|---|---:|---:|---:|")
    worst_ratio, hits, all_switch, all_single, valid = 0.0, [], [], [], []
    for i in range(a.n):
        gs = [str(rng.choice(ds.labels))]
        while len(gs) < 3:
            g = str(rng.choice(ds.labels))
            if g != gs[-1]:
                gs.append(g)
        seq = synthesize_sequence(models, gs, starts, n=1, seed=i, steps=a.steps, return_steps=a.return_steps, window=a.window,
                                  delta=a.delta, solver=a.solver)
        c = sequence_checks(models, seq, starts, validity=not a.no_validity)
        sw, lim = np.asarray(c["switch_steps"])[0], np.asarray(c["switch_limits"])
        k = int(np.argmax(sw / lim))
        worst_ratio = max(worst_ratio, float((sw / lim).max()))
        all_switch.append(float(sw.max()))
        all_single.append(c["single_rollout_step_max"])
        hits += [r["gesture"] == r["recognised"] for r in c["segments"]]
        if "validity" in c:
            valid.append(c["validity"])
        print(f"| {i} | {' -> '.join(gs)} | {sw[k]:.1f} | {lim[k]:.1f} | "
              f"{sum(r['gesture'] == r['recognised'] for r in c['segments'])}/3 |")
    print()
    print(f"largest step at any switch: {max(all_switch):.1f} mm; largest inside the single rollouts: {max(all_single):.1f} mm; "
          f"largest ratio switch / its limit: {worst_ratio:.2f} ({'no larger' if worst_ratio <= 1 else 'LARGER'})")
    print(f"segments recognised as their gesture: {np.mean(hits):.1%} of {len(hits)}")
    if valid:
        keys = [("palm_mm", "palm rigidity (mm)"), ("bone_mm", "bone-length change (mm)"), ("limit_deg", "IK joint limits (deg)"),
                ("limit_frames", "frames over limits"), ("consistency", "encode/decode")]
        print("\n| hand validity | " + " | ".join(t for _, t in keys) + " |")
        print("|---|" + "---:|" * len(keys))
        from smashg_torch.analysis import validity as V
        from smashg_torch.synthesis import synthesize

        single = []
        for g in ds.labels:  # the same gestures rolled out alone, as `rollout --solver rk4` reports them
            syn = synthesize(models[g], starts[g], n=5, sigma=0.1, steps=a.steps, delta=a.delta, seed=a.seed, solver=a.solver)
            single.append({"synthesis": V.synthesis_validity(syn, models[g], starts[g])})
        for name, part, rows in (("sequences (mean over sequences)", "synthesis", valid), ("single rollouts (mean over gestures)",
                                 "synthesis", single), ("real start clips", "real", valid)):
            vals = [np.mean([v[part][key] for v in rows if key in v[part]]) if any(key in v[part] for v in rows) else float("nan")
                    for key, _ in keys]
            print(f"| {name} | " + " | ".join(f"{x:.3g}" for x in vals) + " |")
    if a.figures:
        out = Path(a.figures)
        seq = synthesize_sequence(models, ["scissors", "paper", "thumbs_up"], starts, n=1, seed=0, steps=a.steps,
                                  return_steps=a.return_steps, window=a.window, delta=a.delta, solver=a.solver)
        print("wrote", plot_strip(seq, out / "sequence_strip.png"))
        weights = (0.0, 0.25, 0.5, 0.75, 1.0)
        kp, _ = mix_end_poses(models, "ok", "paper", starts["ok"], weights, steps=40, solver=a.solver)
        print("wrote", plot_mix_end_poses(kp, weights, "ok", "paper", out / "mixing_ok_paper.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
