"""Synthesise one continuous trajectory that performs several gestures in turn.

    python -m smashg_torch.sequence --gestures scissors,paper,thumbs_up --model krr --solver rk4 --delta 1 --out DIR
    python -m smashg_torch.sequence --gestures ok,paper,ok --return-steps 0 --window 6 --no-video

Loads ``<checkpoints>/<gesture>/<model>/`` for every gesture of the dataset (``python -m
smashg_torch.train gesture=all``; the gestures of the sequence must be there, the others are
used by the recogniser). The first gesture starts as ``rollout`` starts it (a training clip's
first frame plus N(0, sigma^2) noise); each runs for ``--steps`` frames; then a return phase
of ``--return-steps`` frames pulls the hand back toward the next gesture's start (the mean
first frame of its training clips: the shared fist of the built-in data) at a speed that
covers the way back in about three quarters of the return (or ``--return-speed``), and the
next gesture's field takes over. Every hand-over blends the two fields with a cosine ramp
over ``--window`` frames, so nothing jumps; the whole schedule is one time-dependent field integrated by ``--solver``.
``--return-steps 0``: the next gesture's field takes over directly from the current state.

Writes to OUT (default ``runs/sequence/<g1+g2+...>_<model>_<solver>_d<delta>``):

- ``trajectories/``: the sequences in the dataset format, one clip per sequence (label
  ``g1+g2+...``), with per-frame ``segment`` (gesture index, -1 during returns) and
  ``segment_label`` arrays, ``states_std`` and ``features``; the phases and the switch frames
  in each clip's provenance;
- ``sequence.mp4`` and ``sequence_strip.png`` (not with ``--no-video``): the first sequence,
  the built-in hand mesh fitted by IK beside the keypoints, and a strip of its key frames;
- ``sequence.json``: the settings, the phases and the measurements: the largest
  frame-to-frame step at the switches against the largest inside single-gesture rollouts,
  each segment's gesture as the recogniser (one-step error) sees it, hand validity.
"""
from __future__ import annotations

import argparse

from . import DEFAULT_MODEL
from .cli import ArgumentParser, user_errors
from .options import DEFAULT_CHECKPOINTS, DEFAULT_DATA, MAX_STEPS, SOLVERS

# the synthesis code (torch: seconds to import) is imported once the command line has been read


def parse_args(argv=None):
    p = ArgumentParser(prog="python -m smashg_torch.sequence", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--gestures", required=True, help="comma-separated gesture labels, performed in this order (repeats allowed)")
    p.add_argument("--model", default=DEFAULT_MODEL, help=f"registered model name: eflow, krr, rff, gp, node, ... (default: {DEFAULT_MODEL})")
    p.add_argument("--n", type=int, default=1, help="number of sequences, each from its own noisy start (default: 1)")
    p.add_argument("--sigma", type=float, default=0.1, help="start noise, standardised units (default: 0.1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the start noise and start clips (default: 0)")
    p.add_argument("--checkpoints", default=DEFAULT_CHECKPOINTS, help="checkpoint folder: CHECKPOINTS/<gesture>/<model>/ (default: checkpoints)")
    p.add_argument("--data", default=DEFAULT_DATA, help=f"dataset the starts come from (default: {DEFAULT_DATA}, the shipped camera data)")
    p.add_argument("--out", default=None, help="output folder (default: see above)")
    p.add_argument("--solver", default="rk4", help=f"ODE solver: {', '.join(SOLVERS)} (default: rk4)")
    p.add_argument("--delta", type=float, default=1.0, help="time between output frames, in frames of the training data (default: 1)")
    p.add_argument("--steps", type=int, default=30, help="frames per gesture (default: 30)")
    p.add_argument("--return-steps", type=int, default=30, help="frames of each return toward the next gesture's start; 0: none (default: 30)")
    p.add_argument("--window", type=int, default=4, help="frames over which two fields are blended at each switch (default: 4)")
    p.add_argument("--return-speed", type=float, default=None,
                   help="speed of the return, standardised units per frame of the training data (default: the way back in 3/4 of --return-steps)")
    p.add_argument("--rtol", type=float, default=1e-7, help="relative tolerance of dopri5 (default: 1e-7)")
    p.add_argument("--atol", type=float, default=1e-9, help="absolute tolerance of dopri5 (default: 1e-9)")
    p.add_argument("--max-steps", type=int, default=MAX_STEPS, help=f"refuse longer sequences (default: {MAX_STEPS})")
    p.add_argument("--no-video", action="store_true", help="write no sequence.mp4 and strip")
    p.add_argument("--no-validity", action="store_true", help="skip the hand-validity check")
    return p.parse_args(argv)


@user_errors
def main(argv=None):
    args = parse_args(argv)
    from .fileio import command_line
    from .synthesis.sequence import SequenceSettings, run_sequence

    run = run_sequence(SequenceSettings(**vars(args)), command_line("sequence", argv))
    c, s = run.config, run.config["summary"]
    print(f"wrote {c['n']} sequence(s) of {c['frames']} frames ({' -> '.join(c['gestures'])}, switches at frames "
          f"{', '.join(map(str, c['switches'])) or 'none'}) to {run.out}/trajectories"
          + (", sequence.mp4, sequence_strip.png" if c["files"]["video"] else "") + " and sequence.json")
    print(f"largest step at a switch {s['switch_step_max'] or 0:.1f}, inside single rollouts {s['single_rollout_step_max']:.1f} "
          f"({s['step_unit']}); segments recognised as their gesture: {s['segments_recognised']:.0%}")
    if s.get("validity"):
        from .synthesis.run import validity_line

        print(validity_line(s["validity"]))


if __name__ == "__main__":
    main()
