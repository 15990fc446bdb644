"""One render of an input path to videos, as ``python -m smashg_torch.render`` asks for it.

:func:`plan_render` checks every option before anything is read, fitted or written and returns a
:class:`RenderJob`; :func:`run_render` reads the input (:func:`smashg_torch.hand_model.inputs.read_input`:
a POSES file is rendered as it is, a clip is fitted first), renders and writes the outputs, and
returns the :class:`~.pipeline.RenderResult`.
"""
from __future__ import annotations

import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cli import check_writable
from ..errors import RenderError
from .mesh import BACKENDS, MeshRenderer
from .pipeline import RenderResult, fit_clip, poses_mesh, render_sequence
from .video import check_outputs

DEFAULT_FPS = 15.0  # the outputs' frame rate when neither the options nor the input give one
MAX_FPS = 240.0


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


@dataclass
class RenderJob:
    """Checked options of one render (see :func:`plan_render`)."""

    size: tuple[int, int]
    mp4: str | None
    gif: str | None
    frames_dir: str | None
    backend: str = "auto"
    fps: float | None = None
    side_by_side: bool = False
    hand: str = "builtin"
    mano_dir: str | None = None
    max_frames: int | None = None


def plan_render(*, out=None, gif=None, frames=None, size: str = "640x480", backend: str = "auto", fps=None,
                side_by_side: bool = False, hand: str = "builtin", mano_dir=None, max_frames=None) -> RenderJob:
    """Check the options (``gif=True``: the mp4's name with .gif) -> :class:`RenderJob`; a bad one
    raises :class:`RenderError` naming its command-line option."""
    panel = parse_size(size)
    if backend not in BACKENDS:
        raise RenderError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if fps is not None and not (np.isfinite(fps) and 0 < fps <= MAX_FPS):
        raise RenderError(f"--fps must be in (0, {MAX_FPS:g}], got {fps}")
    if max_frames is not None and max_frames < 1:
        raise RenderError(f"--max-frames must be at least 1, got {max_frames}")
    if hand == "mano" and not mano_dir:
        raise RenderError("--hand mano needs --mano-dir DIR (MANO cannot ship with smashg-torch)")
    if mano_dir and not Path(mano_dir).exists():
        raise RenderError(f"--mano-dir {mano_dir}: not found")
    if gif is True:
        if not out:
            raise RenderError("--gif without a path needs --out (the GIF goes next to the mp4)")
        gif = str(Path(out).with_suffix(".gif"))
    if not (out or gif or frames):
        raise RenderError("nothing to write: give --out, --gif PATH or --frames DIR")
    check_outputs(out, gif, frames)
    for option, path in (("--out", out), ("--gif", gif), ("--frames", frames)):
        if path is not None:
            check_writable(path, option, error=RenderError)
    return RenderJob(panel, out, gif, frames, backend, fps, side_by_side, hand, mano_dir, max_frames)


def run_render(job: RenderJob, inp, say=lambda line: print(line, file=sys.stderr)) -> RenderResult:
    """Render ``inp`` (an :class:`~smashg_torch.hand_model.inputs.Input`) as ``job`` says.
    ``say`` gets the lines for the user on the way (the renderer's notes, that a clip is being
    fitted, the fit's warnings). The result's ``fps`` is the outputs' frame rate, ``fit_seconds``
    the time the fit took (0 for POSES)."""
    fps = job.fps or inp.fps or DEFAULT_FPS
    renderer = MeshRenderer(job.size, job.backend)  # fails here (before any fitting) if the backend is missing
    try:
        for note in renderer.notes[:-1]:
            say(f"note: {note}")
        fit_s = 0.0
        if inp.kind == "poses":
            poses = inp.poses
            if job.max_frames is not None:
                poses = {k: (v[: job.max_frames] if k not in ("meta", "betas") else v) for k, v in poses.items()}
            keypoints = np.asarray(poses["target_keypoints"], dtype=np.float64)
            mask = fitted = np.asarray(poses["mask"], dtype=bool)
        else:
            clip = inp.clip
            keypoints, mask = clip.keypoints[: job.max_frames], clip.mask[: job.max_frames]
            side = clip.handedness if clip.handedness in ("left", "right") else "left"
            say(f"fitting the {job.hand} {side} hand to {len(keypoints)} frames of {inp.name} ...")
            t0 = time.perf_counter()
            poses = fit_clip(keypoints, mask, hand=job.hand, mano_dir=job.mano_dir, side=side, progress=None,
                             source=inp.source, log=lambda m: say(f"warning: {m}"))
            fit_s = time.perf_counter() - t0
            fitted = poses["mask"]
        vertices, faces, _ = poses_mesh(poses, mano_dir=job.mano_dir)
        result = render_sequence(vertices, faces, keypoints if job.side_by_side else None, mask, fitted=fitted,
                                 mp4=job.mp4, gif=job.gif, frames_dir=job.frames_dir, fps=fps, renderer=renderer,
                                 title=inp.name, progress=True)
    finally:
        renderer.close()
    result.fit_seconds = fit_s
    return result
