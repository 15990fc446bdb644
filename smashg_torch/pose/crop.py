"""Rotated square hand crops: from a palm detection, from landmarks, and the crop <-> image maps.

All in image pixels (see :class:`~smashg_torch.pose.result.HandRect`). The crop of size
``(out_w, out_h)`` maps the rect's corners onto the output's corners (MediaPipe's
convention): crop point (0, 0) is the rect's top-left corner, (out_w, out_h) its bottom-right.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from .result import HandRect

# MediaPipe's hand graph settings (palm_detection_detection_to_roi, hand_landmark_landmarks_to_roi)
PALM_SCALE, PALM_SHIFT_Y = 2.6, -0.5
LANDMARK_SCALE, LANDMARK_SHIFT_Y = 2.0, -0.1
#: landmarks whose hull sets the tracking crop: wrist, thumb CMC/MCP/IP, and the base and
#: second joint of each finger (fingertips are left out so a bent finger does not shrink it)
TRACKING_KEYPOINTS = (0, 1, 2, 3, 5, 6, 9, 10, 13, 14, 17, 18)


def normalize_angle(a: float) -> float:
    """The angle ``a`` in radians, wrapped to [-pi, pi)."""
    return a - 2 * math.pi * math.floor((a + math.pi) / (2 * math.pi))


def upright_rotation(start, end) -> float:
    """Rotation (radians) of a crop in which the direction start -> end points up (pixels)."""
    return normalize_angle(math.pi / 2 - math.atan2(-(end[1] - start[1]), end[0] - start[0]))


def transform_rect(rect: HandRect, scale: float, shift_y: float, shift_x: float = 0.0) -> HandRect:
    """Shift the rect along its own axes by (shift_x, shift_y) of its size, make it square on
    its longer side, then scale it."""
    (cx, cy), (w, h), r = rect.center, rect.size, rect.rotation
    c, s = math.cos(r), math.sin(r)
    cx += w * shift_x * c - h * shift_y * s
    cy += w * shift_x * s + h * shift_y * c
    side = max(w, h) * scale
    return HandRect((cx, cy), (side, side), r)


def rect_from_palm(box_center, box_size, wrist, middle_mcp) -> HandRect:
    """Hand crop from a palm detection (all pixels): the palm box rotated so wrist -> middle
    finger base points up, shifted half a box towards the fingers, squared, scaled 2.6x."""
    rect = HandRect(tuple(map(float, box_center)), tuple(map(float, box_size)), upright_rotation(wrist, middle_mcp))
    return transform_rect(rect, PALM_SCALE, PALM_SHIFT_Y)


def rect_from_landmarks(landmarks_px: np.ndarray) -> HandRect:
    """Hand crop for the next frame from this frame's landmarks (21, 2|3) in pixels.

    Rotation from the wrist to the mean of the index/ring bases averaged with the middle
    base; the rotated bounding box of :data:`TRACKING_KEYPOINTS`, squared, scaled 2x and
    shifted 0.1 towards the fingers.
    """
    pts = np.asarray(landmarks_px, dtype=np.float64)[:, :2]
    wrist = pts[0]
    towards = ((pts[5] + pts[13]) / 2 + pts[9]) / 2
    r = upright_rotation(wrist, towards)
    sub = pts[list(TRACKING_KEYPOINTS)]
    mid = (sub.min(axis=0) + sub.max(axis=0)) / 2
    c, s = math.cos(r), math.sin(r)
    to_crop = np.array([[c, s], [-s, c]])  # rotation by -r
    local = (sub - mid) @ to_crop.T
    lo, hi = local.min(axis=0), local.max(axis=0)
    center = mid + to_crop.T @ ((lo + hi) / 2)
    rect = HandRect((float(center[0]), float(center[1])), (float(hi[0] - lo[0]), float(hi[1] - lo[1])), r)
    return transform_rect(rect, LANDMARK_SCALE, LANDMARK_SHIFT_Y)


def crop_matrix(rect: HandRect, out_size: tuple[int, int]) -> np.ndarray:
    """(2, 3) affine map image pixels -> crop pixels, for ``cv2.warpAffine``."""
    (cx, cy), (w, h), r = rect.center, rect.size, rect.rotation
    out_w, out_h = out_size
    c, s = math.cos(r), math.sin(r)
    # crop = diag(out/size) @ R(-r) @ (p - center) + out/2
    a = np.array([[c * out_w / w, s * out_w / w], [-s * out_h / h, c * out_h / h]])
    t = np.array([out_w / 2, out_h / 2]) - a @ np.array([cx, cy])
    return np.hstack([a, t[:, None]])


def image_to_crop(points: np.ndarray, rect: HandRect, out_size: tuple[int, int]) -> np.ndarray:
    """(..., 2) image pixels -> crop pixels."""
    m = crop_matrix(rect, out_size)
    p = np.asarray(points, dtype=np.float64)
    return p @ m[:, :2].T + m[:, 2]


def crop_to_image(points: np.ndarray, rect: HandRect, out_size: tuple[int, int]) -> np.ndarray:
    """(..., 2) crop pixels -> image pixels (the inverse of :func:`image_to_crop`)."""
    (cx, cy), (w, h), r = rect.center, rect.size, rect.rotation
    out_w, out_h = out_size
    p = np.asarray(points, dtype=np.float64)
    local = np.stack([(p[..., 0] / out_w - 0.5) * w, (p[..., 1] / out_h - 0.5) * h], axis=-1)
    c, s = math.cos(r), math.sin(r)
    return local @ np.array([[c, -s], [s, c]]).T + np.array([cx, cy])


def crop_image(image: np.ndarray, rect: HandRect, out_size: tuple[int, int], border: int = cv2.BORDER_REPLICATE) -> np.ndarray:
    """The rect cut out of ``image`` (H, W, C) and resampled bilinearly to (out_h, out_w, C).

    Outside the image the crop repeats the edge pixels (``BORDER_REPLICATE``, as MediaPipe's
    landmark stage does; zero padding visibly degrades the landmarks of hands at the border).
    """
    return cv2.warpAffine(image, crop_matrix(rect, out_size), tuple(out_size), flags=cv2.INTER_LINEAR, borderMode=border)
