"""Fit a hand model's pose to 3-D keypoints: all frames of a clip in one batched optimisation.

    python -m smashg_torch.ik CLIP.npz --out POSES.npz
    python -m smashg_torch.ik data/mine --clip ok_003 --out POSES.npz --hand mano --mano-dir ~/mano
    python -m smashg_torch.ik CLIP.npz --out POSES.npz --device cuda --iters 100

INPUT is a clip .npz, or a dataset folder (or a rollout output folder) with ``--clip NAME``
(:func:`smashg_torch.hand_model.inputs.read_input`). The solver (closed-form palm alignment,
an analytic swing start, batched Levenberg-Marquardt with joint limits, temporal smoothness and
one shape for the clip) is :mod:`smashg_torch.hand_model.ik`; ``--frame-by-frame`` runs it on
one frame at a time, as the study did (same poses on clean data, some 20-40 times slower).
Frames with ``mask`` False, NaN values or degenerate knuckles are left out, reported (one
``warning:`` line each kind) and interpolated from their neighbours.

Output, ``POSES.npz`` (written atomically; :mod:`smashg_torch.hand_model.poses`):
``global_orient`` (T, 3), ``hand_pose`` (T, 45), ``betas`` (10,), ``scale`` (T,), ``transl``
(T, 3), ``residual`` (T,), ``mask`` (T,), ``target_keypoints`` (T, 21, 3) and ``meta`` (JSON).
A bad input (missing file, bad MANO file, unknown hand model, no valid frame, ``--iters``
outside 0..1000, ``--out`` a folder or under a file) prints one ``error:`` line, exits with
status 2 and writes nothing.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .cli import ArgumentParser, user_errors
from .options import HAND_MODELS, MAX_ITERS, IKSettings

# the IK (torch: seconds to import) is imported once the command line has been read


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m smashg_torch.ik", description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", type=Path, help="a clip .npz, or a dataset folder (with --clip)")
    p.add_argument("--out", type=Path, required=True, help="POSES.npz to write (exactly this path; no suffix is added)")
    p.add_argument("--clip", help="clip name inside a dataset folder")
    p.add_argument("--hand", default="builtin", help=f"hand model: {' | '.join(HAND_MODELS)} (default builtin)")
    p.add_argument("--mano-dir", type=Path, help="folder with your MANO_LEFT.pkl / MANO_RIGHT.pkl (for --hand mano)")
    p.add_argument("--side", choices=("left", "right"), help="hand side (default: the clip's handedness, else left)")
    p.add_argument("--device", default="cpu", help="cpu | cuda (default cpu)")
    p.add_argument("--iters", type=int, default=IKSettings.iters, help=f"Levenberg-Marquardt steps, 0..{MAX_ITERS} (default {IKSettings.iters})")
    p.add_argument("--frame-by-frame", action="store_true", help="solve each frame on its own (slow; for comparison)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None, help="progress bar (default: when stderr is a terminal)")
    return p


@user_errors
def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from .hand_model.ik import fit_input_file

    poses = fit_input_file(args.input, args.out, clip_name=args.clip, hand=args.hand, mano_dir=args.mano_dir, side=args.side,
                           device=args.device, iters=args.iters, batched=not args.frame_by_frame, progress=args.progress,
                           log=lambda m: print(f"warning: {m}", file=sys.stderr))
    meta = json.loads(poses["meta"])
    print(f"{args.out}: {meta['frames']} frames ({meta['fitted_frames']} fitted) with the {args.hand} {meta['side']} hand, "
          f"mean keypoint error {1000 * meta['mean_residual_m']:.1f} mm, {meta['seconds']:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
