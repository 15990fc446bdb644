"""Rendering hand meshes and keypoint skeletons to frames and videos (offscreen, CPU).

In: hand keypoints ``(T, 21, 3)`` (fitted on the way) or fitted poses (:mod:`smashg_torch.hand_model.poses`),
or meshes already posed. Out: an H.264 mp4, a GIF and/or PNG frames, written all-or-nothing.

- :class:`MeshRenderer`: pyrender offscreen (EGL, else OSMesa) or a matplotlib fallback;
- :func:`fit_camera` / :class:`Camera`: one OpenCV-convention camera per sequence;
- :func:`render_skeleton`, :func:`side_by_side`: keypoints drawn through the same camera;
- :class:`VideoOutputs`: H.264 mp4 / GIF / PNG frames written all-or-nothing;
- :func:`render_clip_video`, :func:`render_poses_video`, :func:`render_sequence`: the pipeline;
- :func:`plan_render`, :func:`run_render` (:mod:`.job`): one input path rendered as the command asks.
"""
from .camera import Camera, fit_camera
from ..errors import RenderError
from .job import DEFAULT_FPS, RenderJob, parse_size, plan_render, run_render
from .mesh import BACKENDS, MeshRenderer
from .pipeline import RenderResult, fit_clip, render_clip_video, render_poses_video, render_sequence
from .skeleton import put_label, render_skeleton, side_by_side
from .video import VideoOutputs, check_outputs, mp4_codec

__all__ = [
    "BACKENDS", "DEFAULT_FPS", "Camera", "MeshRenderer", "RenderError", "RenderJob", "RenderResult", "VideoOutputs",
    "check_outputs", "fit_camera", "fit_clip", "mp4_codec", "parse_size", "plan_render", "put_label", "render_clip_video",
    "render_poses_video", "render_sequence", "render_skeleton", "run_render", "side_by_side",
]
