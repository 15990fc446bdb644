"""Roll a trained gesture model out with an ODE solver: new trajectories at any speed.

    python -m smashg_torch.rollout --gesture ok --model krr --solver rk4 --delta 0.5 --steps 30 --n 5
    python -m smashg_torch.rollout --gesture ok,paper --clips ok_003,paper_007 --sigma 0 --no-plot
    python -m smashg_torch.rollout --gesture all --starts my_poses.npz
    python -m smashg_torch.rollout --mix ok:0.5,paper:0.5 --solver rk4   (the weighted sum of two gestures' fields)

Loads ``<checkpoints>/<gesture>/<model>/`` (made by ``python -m smashg_torch.train``), starts
from the first valid frame of the gesture's training clips (the names recorded in the
checkpoint; the dataset's clips of that gesture if none of them is found) -- or of the
clips named by ``--clips``, or from the states in ``--starts FILE.npz`` -- plus N(0, sigma^2)
noise in standardised units, and integrates ``dz/dt = f(z)`` with torchdiffeq on the grid
``t = k * delta`` (k = 0 .. steps), all starts in one batch. Time is measured in frames of
the training data, so ``--solver euler --delta 1`` is exactly the study's map
``z <- z + f(z)``; a smaller delta samples the motion more finely (slower when played back
at the data's frame rate), a larger one coarser (faster).

``--starts FILE.npz``: one array (or one named ``keypoints`` or ``states``), either raw
states ``(N, D)`` -- for a hand model its ``D`` hand features, unstandardised, as the
dataset's clips give them -- or hand keypoints ``(N, 21, 3)`` in metres (hand models only).
Without ``--n``, there is one trajectory per start (5 from the training clips); with it,
start i is start ``i mod (number of starts)``.

``--gesture`` takes a label (``CShape``, ``thumbs_up``; a friendly spelling such as
``thumbs-up`` or ``OK`` if it matches one label only), a comma-separated list of them, or
``all``: every label of the dataset, plus the pooled model (``<checkpoints>/all/<model>/``) if
one was trained (``train gesture=all pooled=true``). One gesture writes the layout below
into OUT; several write it into ``OUT/<label>/`` each (``OUT/all/`` for the pooled model),
with a ``rollout.json`` in OUT listing them.

Writes to OUT (default ``runs/rollout/<gesture>_<model>_<solver>_d<delta>``, the gestures
joined by ``+`` or ``all``):

- ``trajectories/``: the rollouts in the dataset format (hand models: keypoints, plus the
  ``features`` and standardised ``states_std`` per frame; state models: ``states``, plus
  ``states_std``), one clip per start, its settings in each clip's provenance;
- ``rollout.png`` (not with ``--no-plot``): the trajectories in the plane of the first two principal components of
  the dataset's frames, and the features that vary most in the training clips over time
  (a trajectory is drawn up to where some ``|z|`` first exceeds 3 x the largest ``|z|`` of
  the training frames, and marked x there);
- ``rollout.json``: the full configuration used and a short summary.

OUT is built in a temporary folder and renamed into place, so a failure leaves nothing
half-written; an existing OUT is replaced only if it is an earlier output of this command.
"""
from __future__ import annotations

import argparse

from .cli import ArgumentParser, user_errors
from .options import (MAX_DELTA, MAX_DURATION, MAX_N, MAX_SEED, MAX_STEPS, MAX_VALUES, MIN_TOL, SOLVERS, add_mix_args,
                      add_sample_args, add_setup_args)

# the synthesis code (torch: seconds to import) is imported once the command line has been read,
# so that --help answers at once

LIMITS_HELP = (f"Limits (checked before any work): steps <= {MAX_STEPS} (raise with --max-steps), n <= {MAX_N}, "
               f"seed in 0 .. {MAX_SEED}, delta <= {MAX_DELTA:g}, delta x steps <= {MAX_DURATION:g}, "
               f"rtol and atol >= {MIN_TOL:g}, n x (steps + 1) x D <= {MAX_VALUES:g} numbers of output.")


def parse_args(argv=None):
    p = ArgumentParser(prog="python -m smashg_torch.rollout", description=__doc__, epilog=LIMITS_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_setup_args(p, "a gesture label of the dataset (e.g. ok, thumbs_up, CShape; thumbs-up or OK where unambiguous), "
                      "a comma-separated list of them, or 'all': every label, plus the pooled model if one was trained; "
                      "several gestures go to OUT/<label>/ each; or give --mix instead", gesture_required=False)
    add_mix_args(p)
    p.add_argument("--clips", default=None,
                   help="comma-separated clip names of the dataset (--data) to start from, instead of the model's training clips")
    p.add_argument("--starts", default=None, metavar="FILE.npz",
                   help="start from the states in FILE.npz: raw states (N, D) or hand keypoints (N, 21, 3)")
    p.add_argument("--no-plot", action="store_true", help="write no rollout.png")
    add_sample_args(p)
    p.add_argument("--noise", default="free", choices=("free", "span"),
                   help="start noise (size --sigma, standardised units): free = N(0, sigma^2) on every feature the "
                        "standardiser leaves free; span = along the directions the gesture's frames vary in (default: free)")
    p.add_argument("--project", default="none", choices=("none", "bones"),
                   help="bones: every output hand keeps the start clip's bone lengths, the dynamics give the directions (default: none)")
    p.add_argument("--no-validity", action="store_true",
                   help="skip the hand-validity check (palm rigidity, bone lengths, IK joint limits, encode/decode consistency)")
    p.set_defaults(n=None)
    p.add_argument("--solver", default="euler", help=f"ODE solver: {', '.join(SOLVERS)} (default: euler)")
    p.add_argument("--delta", type=float, default=1.0, help="time between output frames, in frames of the training data (default: 1)")
    p.add_argument("--steps", type=int, default=30, help="number of steps; each trajectory has steps + 1 frames (default: 30)")
    p.add_argument("--rtol", type=float, default=1e-7, help="relative tolerance of dopri5 (ignored by fixed-step solvers; default: 1e-7)")
    p.add_argument("--atol", type=float, default=1e-9, help="absolute tolerance of dopri5 (ignored by fixed-step solvers; default: 1e-9)")
    return p.parse_args(argv)


@user_errors
def main(argv=None):
    args = parse_args(argv)
    from .fileio import command_line
    from .synthesis.run import RolloutSettings, run_rollouts, validity_line

    result = run_rollouts(RolloutSettings(**vars(args)), command_line("rollout", argv))
    for r in result.runs:
        files = "rollout.png and rollout.json" if r.config["files"]["plot"] else "rollout.json"
        print(f"wrote {r.config['n']} trajectories of {args.steps + 1} frames (t = 0 .. {r.config['duration']:g}) to "
              f"{r.folder}/trajectories, {files}" + (f" ({r.gesture})" if result.several else ""))
        if r.config.get("validity"):
            print(validity_line(r.config["validity"]))


if __name__ == "__main__":
    main()
