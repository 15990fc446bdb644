"""From keypoints or fitted poses to a video: fit (inverse kinematics), render, write.

- :func:`render_sequence`: meshes (and the input keypoints) already at hand -> outputs;
- :func:`render_poses_video`: a POSES dict (:mod:`smashg_torch.hand_model.poses`) -> outputs;
- :func:`render_clip_video`: keypoints ``(T, 21, 3)`` + mask -> fit -> outputs (what the demo
  calls for one real and one synthesised clip per gesture).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..layout import NUM_KEYPOINTS
from ..errors import RenderError
from .mesh import MeshRenderer, check_size
from .skeleton import put_label, render_skeleton, side_by_side
from .video import VideoOutputs, check_outputs

PANEL_LABELS = ("input keypoints", "fitted mesh")


@dataclass
class RenderResult:
    outputs: dict[str, Path]
    n_frames: int
    backend: str
    size: tuple[int, int]
    render_seconds: float
    frame_size: tuple[int, int] = (0, 0)
    fit_seconds: float = 0.0
    fps: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def render_fps(self) -> float:
        """Frames rendered, composed and encoded per second (fitting excluded)."""
        return self.n_frames / max(self.render_seconds, 1e-9)


def _check_sequence(vertices, faces, keypoints, mask):
    if vertices is None and keypoints is None:
        raise RenderError("nothing to render: neither meshes nor keypoints")
    n = None
    if vertices is not None:
        vertices = np.asarray(vertices, dtype=np.float64)
        if vertices.ndim != 3 or vertices.shape[2] != 3:
            raise RenderError(f"vertices must have shape (T, V, 3), got {vertices.shape}")
        if faces is None:
            raise RenderError("vertices given without faces")
        n = len(vertices)
    if keypoints is not None:
        keypoints = np.asarray(keypoints, dtype=np.float64)
        if keypoints.ndim != 3 or keypoints.shape[1:] != (NUM_KEYPOINTS, 3):
            raise RenderError(f"keypoints must have shape (T, 21, 3), got {keypoints.shape}")
        if n is not None and len(keypoints) != n:
            raise RenderError(f"{len(keypoints)} keypoint frames but {n} mesh frames")
        n = len(keypoints)
    if n == 0:
        raise RenderError("the sequence has no frames")
    mask = np.ones(n, bool) if mask is None else np.asarray(mask, dtype=bool)
    if mask.shape != (n,):
        raise RenderError(f"mask must have shape ({n},), got {mask.shape}")
    if not mask.any():
        raise RenderError("the sequence has no valid frame")
    return vertices, keypoints, mask, n


def render_sequence(vertices=None, faces=None, keypoints=None, mask=None, *, fitted=None, mp4=None, gif=None,
                    frames_dir=None, fps: float = 15.0, size=(640, 480), side_by_side_view: bool = True,
                    backend: str = "auto", renderer: MeshRenderer | None = None, title: str | None = None,
                    progress: bool = False, max_frames: int | None = None) -> RenderResult:
    """Render meshes ``vertices`` (T, V, 3) with ``faces`` (F, 3), and/or the input
    ``keypoints`` (T, 21, 3) (``mask`` (T,) True where they are valid), into the outputs.

    With ``side_by_side_view`` (and both given) each frame is the input skeleton next to the
    mesh; otherwise the mesh alone (or the skeleton alone if there is no mesh). Frames whose
    mesh is not finite and whose ``mask`` is False are drawn empty ('no fit'); a non-finite
    mesh on a valid frame is an error. ``fitted`` (T,) marks the frames whose mesh is a fit;
    the others (poses interpolated by the fit) are labelled 'interpolated'. Nothing is
    written unless every frame renders.
    """
    vertices, keypoints, mask, n = _check_sequence(vertices, faces, keypoints, mask)
    size = check_size(size)
    check_outputs(mp4, gif, frames_dir)
    if max_frames is not None:
        n = min(n, int(max_frames))
    fitted = None if fitted is None else np.asarray(fitted, dtype=bool)
    if fitted is not None and fitted.shape != mask.shape:
        raise RenderError(f"fitted must have shape {mask.shape}, got {fitted.shape}")
    points = []
    if vertices is not None:
        good = np.isfinite(vertices[:n]).all(axis=(1, 2))
        points.append(vertices[:n][good & mask[:n]] if (good & mask[:n]).any() else vertices[:n][good])
    if keypoints is not None:
        points.append(keypoints[:n][mask[:n]])
    points = np.concatenate([p.reshape(-1, 3) for p in points])

    own = renderer is None
    renderer = renderer or MeshRenderer(size, backend)
    size = renderer.size
    try:
        camera = renderer.set_view(points)
        panels = vertices is not None and keypoints is not None and side_by_side_view
        frames = range(n)
        if progress:
            from tqdm.auto import tqdm

            frames = tqdm(frames, desc=f"rendering ({renderer.backend})", unit="frame", leave=False)
        t0 = time.perf_counter()
        with VideoOutputs(mp4, gif, frames_dir, fps=fps) as out:
            for t in frames:
                mesh_frame = None
                if vertices is not None:
                    v = vertices[t]
                    if np.isfinite(v).all():
                        mesh_frame = renderer.render(v, faces)
                        if fitted is not None and not fitted[t]:
                            mesh_frame = put_label(mesh_frame, "interpolated", where="top-right")
                    elif mask[t]:
                        raise RenderError(f"frame {t}: mesh vertices contain NaN or infinite values")
                    else:
                        mesh_frame = put_label(renderer.render(None), "no fit", where="centre")
                skel_frame = None
                if keypoints is not None and (panels or vertices is None):
                    kp = keypoints[t] if mask[t] and np.isfinite(keypoints[t]).all() else None
                    skel_frame = render_skeleton(kp, camera)
                if panels:
                    frame = side_by_side(skel_frame, mesh_frame, labels=PANEL_LABELS)
                else:
                    frame = mesh_frame if mesh_frame is not None else skel_frame
                    frame = np.array(frame, copy=True)
                put_label(frame, f"{title + '  ' if title else ''}{t + 1}/{n}", where="bottom-left")
                out.write(frame)
        seconds = time.perf_counter() - t0
        return RenderResult(out.outputs, n, renderer.backend, size, seconds, frame_size=out.size, fps=fps,
                            notes=list(renderer.notes))
    finally:
        if own:
            renderer.close()


def poses_mesh(poses: dict, device: str = "cpu", hand=None, mano_dir=None):
    """(vertices (T, V, 3), faces (F, 3), keypoints (T, 21, 3)) of a POSES dict, as numpy.
    ``hand``: the model to pose (default: the one named in the poses' meta, its MANO files
    looked for in ``mano_dir`` if given, else where the fit found them)."""
    from ..hand_model import poses as poses_file  # torch, only when there is a mesh to make

    if hand is None and mano_dir is not None:
        hand = poses_file.model_for_poses(poses, device, mano_dir=mano_dir)
    vertices, faces, keypoints = poses_file.poses_to_mesh(poses, device, hand=hand)
    return tuple(np.asarray(x.detach().cpu().numpy() if hasattr(x, "detach") else x) for x in (vertices, faces, keypoints))


def render_poses_video(poses: dict, mp4=None, *, input_keypoints=None, mask=None, mano_dir=None, **kwargs) -> RenderResult:
    """Render the mesh of fitted ``poses`` (a POSES dict); the input skeleton shown beside it
    is ``poses['target_keypoints']`` unless ``input_keypoints`` is given. Frames the fit left
    out (``poses['mask']`` False; their pose is interpolated) are labelled 'interpolated'."""
    vertices, faces, _ = poses_mesh(poses, mano_dir=mano_dir)
    fitted = np.asarray(poses["mask"], dtype=bool) if "mask" in poses else None
    if input_keypoints is None and "target_keypoints" in poses:
        input_keypoints = np.asarray(poses["target_keypoints"], dtype=np.float64)
    if mask is None:
        mask = fitted
    return render_sequence(vertices, faces, input_keypoints, mask, fitted=fitted, mp4=mp4, **kwargs)


def fit_clip(keypoints, mask, hand="builtin", mano_dir=None, side: str = "left", **fit_kwargs) -> dict:
    """Fit the hand model (a name, ``builtin`` | ``mano``, or a loaded ``HandModel``) to
    keypoints ``(T, 21, 3)`` with ``mask`` ``(T,)`` -> POSES dict (:func:`smashg_torch.hand_model.ik.fit_keypoints`)."""
    keypoints = np.asarray(keypoints, dtype=np.float64)
    if keypoints.ndim != 3 or keypoints.shape[1:] != (NUM_KEYPOINTS, 3):
        raise RenderError(f"keypoints must have shape (T, 21, 3), got {keypoints.shape}")
    from ..hand_model import ik  # torch, only when there is something to fit

    return ik.fit_keypoints(keypoints, np.asarray(mask, dtype=bool), hand=hand, mano_dir=mano_dir, side=side, **fit_kwargs)


def render_clip_video(keypoints, mask, out_path=None, *, gif=None, frames_dir=None, fps: float = 15.0,
                      size=(640, 480), side_by_side_view: bool = True, backend: str = "auto",
                      hand="builtin", mano_dir=None, side: str = "left", title: str | None = None, progress: bool = False,
                      renderer: MeshRenderer | None = None, max_frames: int | None = None,
                      fit_kwargs: dict | None = None) -> RenderResult:
    """Fit the hand model to ``keypoints`` (T, 21, 3) (``mask`` (T,) valid frames) and
    render the fit to ``out_path`` (.mp4) and/or ``gif`` / ``frames_dir``; the input skeleton
    beside the mesh when ``side_by_side_view``. Returns the outputs and the timings.

    ``hand``: ``builtin`` | ``mano`` (with ``mano_dir``) or a loaded ``HandModel``; ``side``:
    ``left`` | ``right`` (a clip's handedness). Pass one ``renderer`` (a :class:`MeshRenderer`)
    and one loaded ``hand`` to render many clips without creating a GL context or loading the
    model for each. ``fit_kwargs`` go to :func:`smashg_torch.hand_model.ik.fit_keypoints` (``iters``, ``log``, ...).
    """
    check_outputs(out_path, gif, frames_dir)
    size = check_size(size)
    keypoints = np.asarray(keypoints, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if max_frames is not None:
        keypoints, mask = keypoints[:max_frames], mask[:max_frames]
    t0 = time.perf_counter()
    poses = fit_clip(keypoints, mask, hand, mano_dir, side, **(fit_kwargs or {}))
    vertices, faces, _ = poses_mesh(poses, hand=hand if not isinstance(hand, str) else None, mano_dir=mano_dir)
    fit_seconds = time.perf_counter() - t0
    result = render_sequence(vertices, faces, keypoints, mask, fitted=poses["mask"], mp4=out_path, gif=gif, frames_dir=frames_dir,
                             fps=fps, size=size, side_by_side_view=side_by_side_view, backend=backend,
                             renderer=renderer, title=title, progress=progress)
    result.fit_seconds = fit_seconds
    return result
