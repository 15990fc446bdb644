"""A pinhole camera (OpenCV convention) fitted once to a whole sequence, shared by every panel.

Coordinates are the data's: metres, OpenCV camera frame (x right, y down, z forward). The
camera keeps that orientation; only its centre and intrinsics are chosen:

- data in front of the real camera (every point at least ``min_depth`` away in z): the
  camera stays at the origin, i.e. the recording webcam's viewpoint, and the intrinsics zoom
  onto the region the sequence covers;
- otherwise (wrist-centred or synthesised keypoints around z = 0): a virtual camera is put
  in front of the points' bounding box, looking along +z.

Either way the camera is fixed over the sequence, so the hand does not jump between frames.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import RenderError


@dataclass
class Camera:
    """Pinhole camera with the data frame's axes, centred at ``position``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    znear: float = 0.01
    zfar: float = 10.0

    @property
    def size(self) -> tuple[int, int]:
        return self.width, self.height

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) data-frame points -> (..., 3) camera-frame points."""
        return np.asarray(points, dtype=float) - self.position

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) points -> pixel coordinates (..., 2) (x right, y down) and depth (...)."""
        p = self.to_camera(points)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * p[..., 0] / z + self.cx
            v = self.fy * p[..., 1] / z + self.cy
        return np.stack([u, v], axis=-1), z

    def pose_opengl(self) -> np.ndarray:
        """4x4 camera-to-world pose in OpenGL's convention (camera looks down its -z, y up)."""
        pose = np.diag([1.0, -1.0, -1.0, 1.0])
        pose[:3, 3] = self.position
        return pose


def fit_camera(points: np.ndarray, size: tuple[int, int], fill: float = 0.8, min_depth: float = 0.1) -> Camera:
    """A camera that sees every finite point of ``points`` (any shape ``(..., 3)``, e.g. a
    whole sequence of vertices and keypoints), the union of their bounds filling ``fill`` of
    the image."""
    width, height = (int(s) for s in size)
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        raise RenderError("cannot place the camera: no finite points in the sequence")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    extent = float(np.max(hi - lo))
    extent = max(extent, 1e-3)
    if lo[2] >= min_depth:
        position = np.zeros(3)
    else:  # virtual camera in front of the bounding box
        distance = max(0.4, 2.5 * extent)
        centre = 0.5 * (lo + hi)
        position = np.array([centre[0], centre[1], lo[2] - distance])
    cam = pts - position
    u, v = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
    du, dv = max(float(np.ptp(u)), 1e-6), max(float(np.ptp(v)), 1e-6)
    f = fill * min(width / du, height / dv)
    f = float(np.clip(f, 0.3 * width, 100.0 * width))
    cx = width / 2 - f * 0.5 * (u.min() + u.max())
    cy = height / 2 - f * 0.5 * (v.min() + v.max())
    zmin, zmax = float(cam[:, 2].min()), float(cam[:, 2].max())
    return Camera(width, height, f, f, float(cx), float(cy), position,
                  znear=max(1e-3, 0.5 * zmin), zfar=2.0 * zmax + 1.0)
