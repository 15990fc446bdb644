"""Compare ODE solvers and step sizes on a trained gesture model against a tight reference.

    python -m smashg_torch.compare --gesture ok --model krr
    python -m smashg_torch.compare --gesture ok --model gp --deltas 0.5,1,2 --solvers euler,rk4 --horizon 30

For every step size delta and fixed-step solver, the same starts (first frames of the
gesture's training clips plus noise, as in ``smashg_torch.rollout``) are integrated over the
same time span and compared with a tight dopri5 reference; the metrics are below.

Writes to OUT (default ``runs/compare/<gesture>_<model>``), atomically: ``compare.csv``,
``compare.md`` (the table, which is also printed), ``compare.json`` (configuration,
reference summary and rows) and per solver ``speeds_<solver>.png`` (one start at every delta
with the reference: PCA plane and the feature that varies most over time).
"""
from __future__ import annotations

import argparse

from .cli import ArgumentParser, user_errors
from .options import (BOUND_FACTOR, DEFAULT_DELTAS, DEFAULT_SOLVERS, MAX_DURATION, MAX_N, MAX_SEED, MAX_STEPS, MAX_VALUES,
                      MIN_TOL, REF_ATOL, REF_RTOL, SOLVERS, TERMINAL_TOL, add_setup_args, module_doc)

# the comparison code (torch: seconds to import) is imported once the command line has been read,
# so that --help answers at once


def parse_args(argv=None):
    lib = module_doc("smashg_torch.analysis.solver_comparison")
    metrics = lib[lib.index("Metrics per"):lib.index(":func:`compare_checkpoint`")].rstrip()  # defined once, in the library
    p = ArgumentParser(prog="python -m smashg_torch.compare", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=metrics + "\n\n" + (f"Limits (checked before any work): horizon <= {MAX_DURATION:g}, horizon / delta <= {MAX_STEPS} steps "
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
    from .analysis.solver_comparison import ComparisonSettings, compare_checkpoint, reference_line
    from .fileio import command_line

    result = compare_checkpoint(ComparisonSettings(**vars(args)), command_line("compare", argv))
    print(reference_line(result.comparison))
    print(result.table)
    print(f"\nwrote {result.out}/compare.csv, compare.md, compare.json and {len(result.config['solvers'])} plots")


if __name__ == "__main__":
    main()
