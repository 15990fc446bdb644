"""Compare ODE solvers and step sizes on a trained gesture model against a tight reference.

    python -m smashg_torch.compare --gesture ok --model krr
    python -m smashg_torch.compare --gesture ok --model gp --deltas 0.5,1,2 --solvers euler,rk4 --horizon 30

For every step size delta and fixed-step solver, the same starts (first frames of the
gesture's training clips plus noise, as in ``smashg_torch.rollout``) are integrated over the
same time span ``[0, horizon]`` (horizon / delta steps, so all runs end at the same time; each
delta must divide the horizon) and compared with an adaptive dopri5 reference (rtol 1e-9,
atol 1e-11) evaluated at the same times. Time is in frames of the training data (Euler with
delta 1 is the study's map). All integration is done in float64. Metrics per (solver, delta),
in standardised units (each feature scaled to unit variance over the training frames):

- ``jitter``: mean over starts, interior times and features of the squared second difference
  divided by delta^2, i.e. of the finite-difference acceleration ``(z[k+1] - 2 z[k] +
  z[k-1]) / delta^2`` squared -- per unit time^2, so runs at different deltas compare;
  ``ref_jitter`` is the same for the reference sampled on the same grid (what a perfect solver
  would score); jitter well above it is solver-made zig-zag;
- ``deviation``: RMS over starts, times ``t = delta .. horizon`` and features of the
  difference from the reference at the same times; ``deviation_final``: the same at
  ``t = horizon`` only;
- ``diverged``: some value is not finite, or some ``|z|`` exceeds the bound ``bound_factor``
  (default 3) times the largest ``|z|`` of the model's training frames; ``diverged_at``: the
  first time that happens (NaN if never); ``max_abs_z``: the largest ``|z|`` reached;
- ``t_terminal``: per start, the first grid time at which the trajectory's RMS distance (over
  features) from the reference's final state is within ``terminal_tol`` (default 0.25);
  the mean over the starts that get there (``reached`` counts them; NaN if none does);
  ``ref_t_terminal`` is the same for the reference on the same grid.

Writes to OUT (default ``runs/compare/<gesture>_<model>``), atomically: ``compare.csv``,
``compare.md`` (the table, which is also printed), ``compare.json`` (configuration,
reference summary and rows) and per solver ``speeds_<solver>.png`` (one start at every delta
with the reference: PCA plane and the feature that varies most over time).
"""
from __future__ import annotations

import argparse

from .analysis.solver_comparison import (BOUND_FACTOR, DEFAULT_DELTAS, DEFAULT_SOLVERS, REF_ATOL, REF_RTOL, TERMINAL_TOL,
                                         ComparisonSettings, compare_checkpoint, reference_line)
from .cli import ArgumentParser, user_errors
from .dynamics import SOLVERS
from .fileio import command_line
from .synthesis.setup import MAX_DURATION, MAX_N, MAX_SEED, MAX_STEPS, MAX_VALUES, MIN_TOL, add_setup_args


def parse_args(argv=None):
    p = ArgumentParser(prog="python -m smashg_torch.compare", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=(f"Limits (checked before any work): horizon <= {MAX_DURATION:g}, horizon / delta <= {MAX_STEPS} steps "
                               f"per run (raise with --max-steps), n <= {MAX_N}, seed in 0 .. {MAX_SEED}, ref-rtol and ref-atol >= "
                               f"{MIN_TOL:g}, every run's n x (steps + 1) x D together <= {MAX_VALUES:g} numbers."))
    add_setup_args(p)
    p.add_argument("--deltas", default=",".join(f"{d:g}" for d in DEFAULT_DELTAS),
                   help="comma-separated step sizes; each must divide the horizon (default: %(default)s)")
    p.add_argument("--solvers", default=",".join(DEFAULT_SOLVERS), help=f"comma-separated solvers from {', '.join(SOLVERS)} (default: %(default)s)")
    p.add_argument("--horizon", type=float, default=30.0, help="time span of every run, in frames of the training data (default: 30)")
    p.add_argument("--ref-rtol", type=float, default=REF_RTOL, help="relative tolerance of the dopri5 reference (default: 1e-9)")
    p.add_argument("--ref-atol", type=float, default=REF_ATOL, help="absolute tolerance of the dopri5 reference (default: 1e-11)")
    p.add_argument("--bound-factor", type=float, default=BOUND_FACTOR,
                   help="a run diverges when some |z| exceeds this times the largest |z| of the training frames (default: 3)")
    p.add_argument("--terminal-tol", type=float, default=TERMINAL_TOL,
                   help="RMS distance (standardised units) from the reference's final state that counts as reaching it (default: 0.25)")
    p.add_argument("--plot-start", type=int, default=0, help="which start the per-solver plots show (default: 0)")
    return p.parse_args(argv)


@user_errors
def main(argv=None):
    args = parse_args(argv)
    result = compare_checkpoint(ComparisonSettings(**vars(args)), command_line("compare", argv))
    print(reference_line(result.comparison))
    print(result.table)
    print(f"\nwrote {result.out}/compare.csv, compare.md, compare.json and {len(result.config['solvers'])} plots")


if __name__ == "__main__":
    main()
