"""Keypoint skeletons drawn with OpenCV through the mesh's camera, and frame composition."""
from __future__ import annotations

import cv2
import numpy as np

from ..layout import BONES, FINGER_KEYPOINTS, FINGERS, NUM_KEYPOINTS
from .camera import Camera
from ..errors import RenderError
from .mesh import BACKGROUND

#: RGB colour of each finger's bones and keypoints (the wrist and palm are grey)
FINGER_COLORS = {
    "thumb": (214, 56, 56),
    "index": (232, 150, 24),
    "middle": (52, 160, 64),
    "ring": (38, 112, 214),
    "pinky": (148, 66, 196),
}
PALM_COLOR = (110, 110, 110)
TEXT_COLOR = (60, 60, 60)

_KEYPOINT_COLOR = [PALM_COLOR] * NUM_KEYPOINTS
for _finger in FINGERS:
    for _k in FINGER_KEYPOINTS[_finger]:
        _KEYPOINT_COLOR[_k] = FINGER_COLORS[_finger]


def bone_colors() -> list[list[int]]:
    """RGB of each bone of :data:`~smashg_torch.layout.BONES`, as the videos draw it (the colour of
    its finger; the palm's grey), for the browser viewer."""
    return [list(_KEYPOINT_COLOR[c]) for _, c in BONES]


def keypoint_colors() -> list[list[int]]:
    """RGB of each of the 21 keypoints, as the videos draw them (the wrist grey)."""
    return [list(c) for c in _KEYPOINT_COLOR]


def background(size: tuple[int, int]) -> np.ndarray:
    width, height = size
    frame = np.empty((height, width, 3), np.uint8)
    frame[:] = np.round(np.asarray(BACKGROUND) * 255).astype(np.uint8)
    return frame


def render_skeleton(keypoints: np.ndarray | None, camera: Camera, image: np.ndarray | None = None,
                    thickness: int | None = None, color=None) -> np.ndarray:
    """(21, 3) keypoints -> (H, W, 3) uint8 RGB with the 20 bones and 21 keypoints projected
    through ``camera`` (drawn on a copy of ``image`` if given). ``None`` keypoints give the
    background with a 'no keypoints' note. ``color`` (RGB) overrides the per-finger colours."""
    frame = background(camera.size) if image is None else np.array(image, dtype=np.uint8, copy=True)
    if keypoints is None:
        put_label(frame, "no keypoints", where="centre")
        return frame
    kp = np.asarray(keypoints, dtype=float)
    if kp.shape != (NUM_KEYPOINTS, 3):
        raise RenderError(f"keypoints must have shape (21, 3), got {kp.shape}")
    if not np.isfinite(kp).all():
        raise RenderError("keypoints contain NaN or infinite values")
    uv, depth = camera.project(kp)
    if (depth <= 0).any():
        raise RenderError("keypoints behind the camera")
    if thickness is None:
        thickness = max(2, round(min(camera.size) / 160))
    shift = 4  # sub-pixel precision for OpenCV drawing
    pts = np.round(np.clip(uv, -1e4, 1e4) * (1 << shift)).astype(np.int64)
    radius = (thickness + 2) << shift
    # draw bones far to near, then the keypoints far to near
    for p, c in sorted(BONES, key=lambda b: -(depth[b[0]] + depth[b[1]])):
        col = color or _KEYPOINT_COLOR[c]
        cv2.line(frame, tuple(map(int, pts[p])), tuple(map(int, pts[c])), col, thickness, cv2.LINE_AA, shift)
    for k in np.argsort(-depth):
        col = color or _KEYPOINT_COLOR[k]
        cv2.circle(frame, tuple(map(int, pts[k])), radius, col, -1, cv2.LINE_AA, shift)
        cv2.circle(frame, tuple(map(int, pts[k])), radius, (255, 255, 255), 1, cv2.LINE_AA, shift)
    return frame


def put_label(frame: np.ndarray, text: str, where: str = "top-left") -> np.ndarray:
    """Write ``text`` on ``frame`` in place (``top-left``, ``top-right``, ``bottom-left`` or ``centre``)."""
    height, width = frame.shape[:2]
    scale = max(0.4, min(width, height) / 900)
    thick = 1 if scale < 0.8 else 2
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    margin = max(6, int(10 * scale))
    if where == "centre":
        org = ((width - tw) // 2, (height + th) // 2)
    elif where == "top-right":
        org = (width - margin - tw, margin + th)
    elif where == "bottom-left":
        org = (margin, height - margin - base)
    else:
        org = (margin, margin + th)
    cv2.putText(frame, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, TEXT_COLOR, thick, cv2.LINE_AA)
    return frame


def side_by_side(*panels: np.ndarray, labels=None, gap: int = 4) -> np.ndarray:
    """Panels of equal height, left to right, ``gap`` white pixels between, each labelled."""
    if not panels:
        raise RenderError("side_by_side needs at least one panel")
    height = panels[0].shape[0]
    if any(p.shape[0] != height for p in panels):
        raise RenderError("side_by_side: panels must have the same height")
    parts = []
    for i, panel in enumerate(panels):
        panel = np.array(panel, dtype=np.uint8, copy=True)
        if labels is not None and labels[i]:
            put_label(panel, labels[i])
        if i:
            parts.append(np.full((height, gap, 3), 255, np.uint8))
        parts.append(panel)
    return np.concatenate(parts, axis=1)
