"""End-to-end demo on the built-in data: make data, train, synthesise, plot, evaluate.

    python -m smashg_torch.demo [--out runs/demo] [--data data/builtin]

Writes to OUT: checkpoints/, synthesis/ (trajectories in the dataset format), the study's
figures (fig3_vector_fields.png, fig4_synthesis_<gesture>.png, fig5_speeds_<gesture>.png,
end_poses.png), metrics.json and summary.md.

Every argument is checked before any work (limits: --holdout 0..1000, --n-synth 1..1000,
--steps 1..10000, --seed 0..2**32-1, --sigma finite >= 0, --alpha and --gamma finite > 0,
--out a folder that can be made): a bad one is one ``error:`` line, exit 2, nothing written.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from .cli import ArgumentParser, check_writable, fail, user_errors
from .errors import SmashgError

# the pipeline (torch, scikit-learn, matplotlib) is imported after parsing: --help answers at once


def parse_args(argv=None):
    p = ArgumentParser(prog="python -m smashg_torch.demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    p.add_argument("--data", default="data/builtin", help="dataset folder; the built-in data is made there if absent (default: data/builtin)")
    p.add_argument("--holdout", type=int, default=2, help="clips per gesture held out for the metrics (default: 2)")
    p.add_argument("--n-synth", type=int, default=5, help="synthesised trajectories per gesture (default: 5)")
    p.add_argument("--steps", type=int, default=30, help="synthesis steps (default: 30)")
    p.add_argument("--sigma", type=float, default=0.1, help="start noise, standardised units (default: 0.1)")
    p.add_argument("--alpha", type=float, default=0.1, help="kernel ridge alpha (default: 0.1)")
    p.add_argument("--gamma", type=float, default=0.01, help="RBF gamma (default: 0.01)")
    p.add_argument("--seed", type=int, default=0, help="seed for data generation and synthesis noise (default: 0)")
    p.add_argument("--render", default="all",
                   help="render one real and one synthesised clip per gesture to video: 'all' (default), 'none', "
                        "or a comma-separated list of gestures")
    p.add_argument("--no-default-model", dest="default_model", action="store_false",
                   help="skip the default model's stage (eflow trained beside kernel ridge on the same split, ~15 s)")
    p.add_argument("--render-backend", default="auto", choices=("auto", "egl", "osmesa", "matplotlib"),
                   help="renderer (default: auto, the first of egl, osmesa, matplotlib that works)")
    args = p.parse_args(argv)
    check_args(args)
    return args


MAX_HOLDOUT = 1000
MAX_N_SYNTH = 1000
MAX_STEPS = 10000
MAX_SEED = 2**32 - 1


def check_args(args) -> None:
    """Every argument is checked here, before any work or folder: a bad one is one ``error:``
    line and exit 2 (see :data:`MAX_STEPS` and the other limits)."""
    def whole(name, value, lo, hi):
        if not lo <= value <= hi:
            fail(f"--{name} must be in {lo}..{hi}, got {value}")

    whole("holdout", args.holdout, 0, MAX_HOLDOUT)
    whole("n-synth", args.n_synth, 1, MAX_N_SYNTH)
    whole("steps", args.steps, 1, MAX_STEPS)
    whole("seed", args.seed, 0, MAX_SEED)
    if not (math.isfinite(args.sigma) and args.sigma >= 0):
        fail(f"--sigma must be a finite number >= 0, got {args.sigma}")
    for name in ("alpha", "gamma"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            fail(f"--{name} must be a finite number > 0, got {value}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        fail(f"--out {out}: exists and is not a folder")
    try:
        check_writable(out, "--out")
        data = Path(args.data)
        if data.exists() and not data.is_dir():
            raise SmashgError(f"--data {data}: exists and is not a folder")
        if not data.exists():
            check_writable(data, "--data")
    except SmashgError as exc:
        fail(str(exc))


@user_errors
def run(args) -> dict:
    """The demo (:func:`smashg_torch.pipeline.run_demo`) with the checked ``args``; prints where it
    wrote and the table of held-out errors, returns the metrics."""
    from .pipeline import metrics_table, run_demo

    metrics, figures = run_demo(**vars(args))
    print(f"\nwrote {Path(args.out)}/summary.md, metrics.json and {len(figures)} figures")
    print(metrics_table(metrics))
    d = metrics.get("default_model")
    if d:
        f, k = d[d["model"]], d["krr"]
        print(f"default model {d['model']}: {100 * f['recognition']:.0f}% of {f['clips']} held-out clips recognised "
              f"(krr {100 * k['recognition']:.0f}%); 3x-length rollouts settled {100 * f['settled_3x']:.0f}% "
              f"(krr {100 * k['settled_3x']:.0f}%); far starts settled {100 * f['far_starts_settled']:.0f}% "
              f"(krr {100 * k['far_starts_settled']:.0f}%)")
    return metrics


def main(argv=None):
    run(parse_args(argv))


if __name__ == "__main__":
    main()
