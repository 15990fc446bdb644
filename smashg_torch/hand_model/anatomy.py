"""Anatomical joint axes and limits, for any hand model with MANO's 16-joint tree.

Each joint ``j`` gets an orthonormal frame ``F_j`` (rows: twist, spread, bend axes, in rest
coordinates), built from the model's rest keypoints, and its axis-angle rotation ``ω_j`` is
read as three anatomical angles ``a_j = F_j ω_j`` (``ω_j = F_jᵀ a_j``):

- twist: rotation about the bone (rest direction from the joint to its child);
- bend: flexion. For the fingers and the thumb CMC a positive bend moves the bone toward the
  palm side (out of the palm, toward the palm normal); for the thumb MCP and IP a positive bend
  curls the thumb across the palm, toward the fingers;
- spread: the remaining axis. Positive spreads a finger toward the thumb; for the thumb CMC a
  positive spread moves the metacarpal in the palm plane toward the fingers.

For a right hand every axis is the mirror image (``-M a`` for the reflection ``M``; the twist axis
then points from the child to the joint), so equal angles give mirror-image poses and the same
limits apply to both sides.

These angles are the components of the axis-angle vector, not Euler angles; for the small
twists and moderate spreads of a hand they are within a few degrees of them.

Limits (degrees, twist / spread / bend), after those used by the study and FACTS.md, widened
where the built-in gestures need it: finger MCP 0 / ±15 / 0..90; PIP 0 / 0 / 0..110;
DIP 0 / 0 / 0..90; thumb CMC ±45 / -15..45 / 0..45; thumb MCP 0 / ±10 / 0..90; thumb IP
0 / 0 / -10..90. An axis whose range is a single value (the zeros) is not a degree of freedom.
"""
from __future__ import annotations

import numpy as np
import torch

from ..layout import CANONICAL_FROM_MANO21

NUM_JOINTS = 16
#: parent of each MANO joint (0 wrist; 1-3 index; 4-6 middle; 7-9 pinky; 10-12 ring; 13-15 thumb)
MANO_PARENTS = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14)
#: child of each non-root joint in the 21-point MANO order (16 joints, then tips thumb, index, middle, ring, pinky)
MANO_CHILD = {1: 2, 2: 3, 3: 17, 4: 5, 5: 6, 6: 18, 7: 8, 8: 9, 9: 20, 10: 11, 11: 12, 12: 19, 13: 14, 14: 15, 15: 16}
MANO_JOINT_NAMES = (
    "wrist", "index_mcp", "index_pip", "index_dip", "middle_mcp", "middle_pip", "middle_dip",
    "pinky_mcp", "pinky_pip", "pinky_dip", "ring_mcp", "ring_pip", "ring_dip",
    "thumb_cmc", "thumb_mcp", "thumb_ip",
)
AXES = ("twist", "spread", "bend")
_MCP, _PIP, _DIP = (1, 4, 7, 10), (2, 5, 8, 11), (3, 6, 9, 12)
_THUMB_CMC, _THUMB_MCP, _THUMB_IP = 13, 14, 15

#: default limits (16, 3, 2) in degrees, (twist, spread, bend) x (low, high); the root is free
LIMITS_DEG = np.zeros((NUM_JOINTS, 3, 2))
LIMITS_DEG[0] = [[-180, 180]] * 3
for _j in _MCP:
    LIMITS_DEG[_j] = [[0, 0], [-15, 15], [0, 90]]
for _j in _PIP:
    LIMITS_DEG[_j] = [[0, 0], [0, 0], [0, 110]]
for _j in _DIP:
    LIMITS_DEG[_j] = [[0, 0], [0, 0], [0, 90]]
LIMITS_DEG[_THUMB_CMC] = [[-45, 45], [-15, 45], [0, 45]]
LIMITS_DEG[_THUMB_MCP] = [[0, 0], [-10, 10], [0, 90]]
LIMITS_DEG[_THUMB_IP] = [[0, 0], [0, 0], [-10, 90]]


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(n < 1e-9):
        raise ValueError("anatomical_frames: a rest bone has zero length")
    return v / n


def palm_normal_mano21(points21: np.ndarray, side: str) -> np.ndarray:
    """Unit normal out of the palm from rest keypoints ``(21, 3)`` in MANO-21 order."""
    wrist, index, pinky = points21[0], points21[1], points21[7]
    handed = 1.0 if side == "left" else -1.0
    return _unit(handed * np.cross(pinky - wrist, index - wrist))


def anatomical_frames(points21: np.ndarray, side: str) -> np.ndarray:
    """Rest keypoints ``(21, 3)`` in MANO-21 order (16 joints then 5 tips) -> frames ``(16, 3, 3)``,
    rows (twist, spread, bend) of each joint (the root's is the identity). See the module docstring."""
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    handed = 1.0 if side == "left" else -1.0
    P = palm_normal_mano21(points21, side)
    frames = np.tile(np.eye(3), (NUM_JOINTS, 1, 1))
    for j, c in MANO_CHILD.items():
        t = _unit(points21[c] - points21[j])
        if j in (_THUMB_MCP, _THUMB_IP):
            # curl across the palm: rotation about the palm normal, toward the fingers
            b = -handed * _unit(P - (P @ t) * t)
            s = handed * np.cross(b, t)
        else:
            b = _unit(np.cross(t, P))  # rotating t about b moves it toward P
            s = handed * np.cross(b, t)
            if j == _THUMB_CMC:
                s = -s
        frames[j] = np.stack([handed * t, s, b])  # mirrored axes, so equal angles give mirror-image poses
    return frames


def rest_keypoints_mano21(joints: np.ndarray, tips: np.ndarray) -> np.ndarray:
    """Stack ``(16, 3)`` joints and ``(5, 3)`` tips into MANO-21 order."""
    return np.concatenate([joints, tips], axis=0)


def angles_to_pose(angles: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
    """Anatomical angles ``(B, J, 3)`` -> axis-angle ``(B, J, 3)`` (``ω_j = F_jᵀ a_j``)."""
    return torch.einsum("jak,bja->bjk", frames, angles)


def pose_to_angles(pose: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
    """Axis-angle ``(B, J, 3)`` -> anatomical angles ``(B, J, 3)`` (``a_j = F_j ω_j``)."""
    return torch.einsum("jak,bjk->bja", frames, pose)


def limit_violation(angles, limits_rad) -> np.ndarray | torch.Tensor:
    """How far each angle lies outside its limits: ``(..., J, 3)`` angles, ``(J, 3, 2)`` limits
    -> ``(..., J, 3)`` non-negative (0 inside). numpy or torch, same units as the inputs."""
    lo, hi = limits_rad[..., 0], limits_rad[..., 1]
    if isinstance(angles, torch.Tensor):
        return torch.relu(lo - angles) + torch.relu(angles - hi)
    return np.maximum(lo - angles, 0.0) + np.maximum(angles - hi, 0.0)


def sample_angles(limits_rad: np.ndarray, n: int, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
    """``n`` random poses as anatomical angles ``(n, J, 3)``, uniform within ``limits_rad``
    ``(J, 3, 2)`` shrunk by ``margin`` (rad) on each side; the root's angles are 0."""
    lo, hi = limits_rad[..., 0] + margin, limits_rad[..., 1] - margin
    hi = np.maximum(hi, lo)
    a = lo + (hi - lo) * rng.random((n,) + lo.shape)
    fixed = limits_rad[..., 1] <= limits_rad[..., 0]
    a[:, fixed] = limits_rad[..., 0][fixed]
    a[:, 0] = 0.0
    return a


__all__ = [
    "AXES",
    "CANONICAL_FROM_MANO21",
    "LIMITS_DEG",
    "MANO_CHILD",
    "MANO_JOINT_NAMES",
    "MANO_PARENTS",
    "NUM_JOINTS",
    "anatomical_frames",
    "angles_to_pose",
    "limit_violation",
    "palm_normal_mano21",
    "pose_to_angles",
    "sample_angles",
]
