"""Rendering hand meshes and keypoint skeletons to frames and videos (offscreen, CPU).

- :class:`MeshRenderer`: pyrender offscreen (EGL, else OSMesa) or a matplotlib fallback;
- :func:`fit_camera` / :class:`Camera`: one OpenCV-convention camera per sequence;
- :func:`render_skeleton`, :func:`side_by_side`: keypoints drawn through the same camera;
- :class:`VideoOutputs`: H.264 mp4 / GIF / PNG frames written all-or-nothing;
- :func:`render_clip_video`, :func:`render_poses_video`, :func:`render_sequence`: the pipeline.
"""
from .camera import Camera, fit_camera
from .errors import RenderError
from .mesh import BACKENDS, MeshRenderer
from .pipeline import RenderResult, fit_clip, render_clip_video, render_poses_video, render_sequence
from .skeleton import put_label, render_skeleton, side_by_side
from .video import VideoOutputs, check_outputs, mp4_codec

__all__ = [
    "BACKENDS", "Camera", "MeshRenderer", "RenderError", "RenderResult", "VideoOutputs", "check_outputs",
    "fit_camera", "fit_clip", "mp4_codec", "put_label", "render_clip_video", "render_poses_video",
    "render_sequence", "render_skeleton", "side_by_side",
]
