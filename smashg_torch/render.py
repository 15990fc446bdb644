"""Render fitted hand meshes (or keypoint clips, fitted first) to a video.

    python -m smashg_torch.render POSES.npz --out hand.mp4 --side-by-side
    python -m smashg_torch.render data/builtin --clip ok_000 --out ok.mp4 --gif --frames ok_frames
    python -m smashg_torch.render runs/rollout/ok_krr_rk4_d1.0 --clip ok_syn_000 --out syn.mp4

INPUT is one of

- a POSES.npz written by ``python -m smashg_torch.ik``: its mesh is rendered as it is;
- a clip .npz in the dataset format (hand keypoints), a dataset folder with ``--clip NAME``,
  or an output folder of ``python -m smashg_torch.rollout`` (its ``trajectories/``) with
  ``--clip NAME``: the keypoints are first fitted with ``smashg_torch.ik.fit_keypoints``.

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
import json
import re
import sys
import time
from pathlib import Path

import numpy as np

from .cli import ArgumentParser, check_writable, user_errors
from .data.dataset import MANIFEST, load_clip, load_dataset
from .rendering.errors import RenderError
from .rendering.mesh import BACKENDS, MeshRenderer
from .rendering.pipeline import fit_clip, poses_mesh, render_sequence
from .rendering.video import check_outputs, mp4_codec

DEFAULT_FPS = 15.0


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480); both even (H.264) and within 16..4096."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text or "")
    if not m:
        raise RenderError(f"--size must look like 640x480, got {text!r}")
    width, height = int(m.group(1)), int(m.group(2))
    if not (16 <= width <= 4096 and 16 <= height <= 4096):
        raise RenderError(f"--size {width}x{height} out of range (16..4096 each)")
    if width % 2 or height % 2:
        raise RenderError(f"--size {width}x{height}: width and height must be even (H.264)")
    return width, height


def _meta(value) -> dict:
    if isinstance(value, dict):
        return value
    try:
        return json.loads(str(value))
    except (TypeError, ValueError):
        return {}


def load_input(path, clip_name: str | None = None):
    """-> ("poses", POSES dict, fps or None, name) or ("clip", Clip, fps, name)."""
    path = Path(path)
    if not path.exists():
        raise RenderError(f"{path}: not found")
    if path.is_dir():
        root = path
        if not (root / MANIFEST).exists() and (root / "trajectories" / MANIFEST).exists():
            root = root / "trajectories"  # an output folder of smashg_torch.rollout
        if not (root / MANIFEST).exists():
            raise RenderError(f"{path}: a folder but not a dataset (no {MANIFEST}) nor a rollout output")
        dataset = load_dataset(root)
        names = [c.name for c in dataset.clips]
        if clip_name is None:
            raise RenderError(f"{path}: is a dataset folder; pick a clip with --clip NAME (e.g. {', '.join(names[:4])})")
        found = [c for c in dataset.clips if c.name == clip_name]
        if not found:
            raise RenderError(f"{path}: no clip named {clip_name!r} (e.g. {', '.join(names[:4])})")
        clip = found[0]
    else:
        if clip_name is not None:
            raise RenderError("--clip picks a clip of a dataset folder; INPUT is a file")
        try:
            with np.load(path, allow_pickle=False) as z:
                keys = set(z.files)
        except Exception as exc:
            raise RenderError(f"{path}: not a readable .npz ({type(exc).__name__}: {exc})") from None
        if {"global_orient", "hand_pose"} <= keys:
            try:
                from .ik import load_poses
            except ImportError as exc:
                raise RenderError(f"reading POSES needs smashg_torch.ik ({exc})") from None
            poses = load_poses(path)
            fps = _meta(poses.get("meta")).get("fps")
            return "poses", poses, (float(fps) if fps else None), path.stem
        clip = load_clip(path)
    if clip.kind != "hand":
        raise RenderError(f"{clip.name}: holds states, not hand keypoints; nothing to render")
    return "clip", clip, float(clip.fps), clip.name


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
    size = parse_size(args.size)
    if args.backend not in BACKENDS:
        raise RenderError(f"unknown backend {args.backend!r}; choose one of {', '.join(BACKENDS)}")
    if args.fps is not None and not (np.isfinite(args.fps) and 0 < args.fps <= 240):
        raise RenderError(f"--fps must be in (0, 240], got {args.fps}")
    if args.max_frames is not None and args.max_frames < 1:
        raise RenderError(f"--max-frames must be at least 1, got {args.max_frames}")
    if args.hand == "mano" and not args.mano_dir:
        raise RenderError("--hand mano needs --mano-dir DIR (MANO cannot ship with smashg-torch)")
    if args.mano_dir and not Path(args.mano_dir).exists():
        raise RenderError(f"--mano-dir {args.mano_dir}: not found")
    if args.gif is True:
        if not args.out:
            raise RenderError("--gif without a path needs --out (the GIF goes next to the mp4)")
        gif = str(Path(args.out).with_suffix(".gif"))
    else:
        gif = args.gif
    if not (args.out or gif or args.frames):
        raise RenderError("nothing to write: give --out, --gif PATH or --frames DIR")
    check_outputs(args.out, gif, args.frames)
    for option, path in (("--out", args.out), ("--gif", gif), ("--frames", args.frames)):
        if path is not None:
            check_writable(path, option, error=RenderError)

    kind, data, fps, name = load_input(args.input, args.clip)
    fps = args.fps or fps or DEFAULT_FPS
    renderer = MeshRenderer(size, args.backend)  # fails here (before any fitting) if the backend is missing
    try:
        for note in renderer.notes[:-1]:
            print(f"note: {note}", file=sys.stderr)
        fit_s = 0.0
        if kind == "poses":
            poses = data
            if args.max_frames is not None:
                poses = {k: (v[: args.max_frames] if k not in ("meta", "betas") else v) for k, v in poses.items()}
            keypoints = np.asarray(poses["target_keypoints"], dtype=np.float64)
            mask = fitted = np.asarray(poses["mask"], dtype=bool)
        else:
            keypoints, mask = data.keypoints, data.mask
            if args.max_frames is not None:
                keypoints, mask = keypoints[: args.max_frames], mask[: args.max_frames]
            side = data.handedness if data.handedness in ("left", "right") else "left"
            print(f"fitting the {args.hand} {side} hand to {len(keypoints)} frames of {name} ...", file=sys.stderr)
            t0 = time.perf_counter()
            poses = fit_clip(keypoints, mask, hand=args.hand, mano_dir=args.mano_dir, side=side, progress=None,
                             source=str(args.input), log=lambda m: print(f"warning: {m}", file=sys.stderr))
            fit_s = time.perf_counter() - t0
            fitted = poses["mask"]
        vertices, faces, _ = poses_mesh(poses, mano_dir=args.mano_dir)
        result = render_sequence(vertices, faces, keypoints if args.side_by_side else None, mask, fitted=fitted,
                                 mp4=args.out, gif=gif, frames_dir=args.frames, fps=fps, renderer=renderer,
                                 title=name, progress=True)
    finally:
        renderer.close()
    for kind_out, path in result.outputs.items():
        what = {"mp4": f"mp4 ({mp4_codec()})", "gif": "GIF", "frames": "PNG frames"}[kind_out]
        print(f"wrote {path}: {what}, {result.n_frames} frames at {fps:g} fps")
    print(f"backend {result.backend}, {result.frame_size[0]}x{result.frame_size[1]}, {result.render_fps:.1f} frames/s rendered"
          + (f"; fit {fit_s:.1f} s" if fit_s else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
