"""Render fitted hand meshes (or keypoint clips, fitted first) to a video.

    python -m smashg_torch.render POSES.npz --out hand.mp4 --side-by-side
    python -m smashg_torch.render data/builtin --clip ok_000 --out ok.mp4 --gif --frames ok_frames
    python -m smashg_torch.render runs/rollout/ok_krr_rk4_d1.0 --clip ok_syn_000 --out syn.mp4

INPUT is one of

- a POSES.npz written by ``python -m smashg_torch.ik``: its mesh is rendered as it is;
- a clip .npz in the dataset format (hand keypoints), a dataset folder with ``--clip NAME``,
  or an output folder of ``python -m smashg_torch.rollout`` (its ``trajectories/``) with
  ``--clip NAME``: the keypoints are first fitted with
  :func:`smashg_torch.hand_model.ik.fit_keypoints`.

(:func:`smashg_torch.hand_model.inputs.read_input` tells which; the work is
:mod:`smashg_torch.rendering.job`.)

Outputs: ``--out`` an H.264 mp4 (through imageio-ffmpeg; OpenCV's mp4v without it),
``--gif`` a GIF (next to the mp4 unless a path is given), ``--frames DIR`` one PNG per
frame. Every output is written under a temporary name and renamed at the end: a failure
leaves none of them. ``--side-by-side`` shows the input keypoints (drawn through the same
camera) beside the mesh; ``--size`` is the size of one panel.

Backends (``--backend``): ``egl`` and ``osmesa`` render with pyrender offscreen; ``matplotlib``
needs no OpenGL (faces depth-sorted, no z-buffer); ``auto`` (default) takes the first that
works in that order and says which.
"""
from __future__ import annotations

import argparse
import sys

from .cli import ArgumentParser, user_errors
from .rendering.job import plan_render, run_render
from .rendering.mesh import BACKENDS
from .rendering.video import mp4_codec


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m smashg_torch.render", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", help="POSES.npz, a clip .npz, a dataset folder or a rollout output folder")
    p.add_argument("--clip", help="clip name inside a dataset / rollout folder")
    p.add_argument("--out", help="the mp4 to write")
    p.add_argument("--gif", nargs="?", const=True, default=None, metavar="PATH",
                   help="also write a GIF (default: the mp4's name with .gif)")
    p.add_argument("--frames", metavar="DIR", help="also write one PNG per frame into DIR")
    p.add_argument("--size", default="640x480", help="size of one panel, WxH (even numbers; default 640x480)")
    p.add_argument("--side-by-side", action="store_true", help="input keypoints | fitted mesh")
    p.add_argument("--backend", default="auto", help=f"one of {', '.join(BACKENDS)} (default auto)")
    p.add_argument("--fps", type=float, help="frame rate of the outputs (default: the clip's, else 15)")
    p.add_argument("--hand", default="builtin", choices=("builtin", "mano"), help="hand model to fit clips with")
    p.add_argument("--mano-dir", help="folder with MANO_RIGHT.pkl / MANO_LEFT.pkl (for --hand mano)")
    p.add_argument("--max-frames", type=int, help="render only the first N frames")
    return p


@user_errors
def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    job = plan_render(out=args.out, gif=args.gif, frames=args.frames, size=args.size, backend=args.backend, fps=args.fps,
                      side_by_side=args.side_by_side, hand=args.hand, mano_dir=args.mano_dir, max_frames=args.max_frames)
    from .hand_model.inputs import read_input  # loads torch: only once the options are known to be good

    result = run_render(job, read_input(args.input, args.clip))
    for kind_out, path in result.outputs.items():
        what = {"mp4": f"mp4 ({mp4_codec()})", "gif": "GIF", "frames": "PNG frames"}[kind_out]
        print(f"wrote {path}: {what}, {result.n_frames} frames at {result.fps:g} fps")
    print(f"backend {result.backend}, {result.frame_size[0]}x{result.frame_size[1]}, {result.render_fps:.1f} frames/s rendered"
          + (f"; fit {result.fit_seconds:.1f} s" if result.fit_seconds else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
