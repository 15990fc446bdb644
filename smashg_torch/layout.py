"""The one canonical hand layout used everywhere inside smashg-torch.

21 keypoints: the wrist, then each finger from base to tip, in the order
thumb, index, middle, ring, pinky (this is also MediaPipe's order)::

    0 wrist
    1 thumb_cmc   2 thumb_mcp   3 thumb_ip    4 thumb_tip
    5 index_mcp   6 index_pip   7 index_dip   8 index_tip
    9 middle_mcp 10 middle_pip 11 middle_dip 12 middle_tip
   13 ring_mcp   14 ring_pip   15 ring_dip   16 ring_tip
   17 pinky_mcp  18 pinky_pip  19 pinky_dip  20 pinky_tip

Every other layout (Zimmermann & Brox, MANO's 16 joints + 5 tips) is converted
to and from this one here, at the edge, and nowhere else.
"""
from __future__ import annotations

import numpy as np

NUM_KEYPOINTS = 21
FINGERS = ("thumb", "index", "middle", "ring", "pinky")
_FINGER_JOINTS = {
    "thumb": ("cmc", "mcp", "ip", "tip"),
    "index": ("mcp", "pip", "dip", "tip"),
    "middle": ("mcp", "pip", "dip", "tip"),
    "ring": ("mcp", "pip", "dip", "tip"),
    "pinky": ("mcp", "pip", "dip", "tip"),
}
JOINT_NAMES: tuple[str, ...] = ("wrist",) + tuple(
    f"{finger}_{joint}" for finger in FINGERS for joint in _FINGER_JOINTS[finger]
)

WRIST = 0
#: keypoint indices of each finger, base to tip
FINGER_KEYPOINTS: dict[str, tuple[int, int, int, int]] = {
    finger: tuple(range(1 + 4 * i, 5 + 4 * i)) for i, finger in enumerate(FINGERS)
}
THUMB_TIP, INDEX_TIP, MIDDLE_TIP, RING_TIP, PINKY_TIP = 4, 8, 12, 16, 20
INDEX_MCP, MIDDLE_MCP, RING_MCP, PINKY_MCP = 5, 9, 13, 17
FINGERTIPS = (THUMB_TIP, INDEX_TIP, MIDDLE_TIP, RING_TIP, PINKY_TIP)

#: parent of each keypoint (-1 for the wrist); every finger base hangs off the wrist
PARENTS: tuple[int, ...] = (-1,) + tuple(
    WRIST if k % 4 == 1 else k - 1 for k in range(1, NUM_KEYPOINTS)
)
#: the 20 bones as (parent, child) pairs, ordered by child; bone i ends at keypoint i + 1
BONES: tuple[tuple[int, int], ...] = tuple((PARENTS[c], c) for c in range(1, NUM_KEYPOINTS))
NUM_BONES = len(BONES)
BONE_NAMES: tuple[str, ...] = tuple(f"{JOINT_NAMES[p]}->{JOINT_NAMES[c]}" for p, c in BONES)

# --- Zimmermann & Brox (hand3d): 0 wrist, then per finger tip to base -----------------
#: gather index: zimmermann = canonical[ZB_FROM_CANONICAL] (canonical index of each Zimmermann keypoint)
ZB_FROM_CANONICAL = np.array(
    [0] + [k for finger in FINGERS for k in reversed(FINGER_KEYPOINTS[finger])]
)
CANONICAL_FROM_ZB = np.argsort(ZB_FROM_CANONICAL)

# --- MANO: 16 joints (0 wrist; 1-3 index; 4-6 middle; 7-9 pinky; 10-12 ring; 13-15 thumb)
# followed by 5 fingertip vertices in thumb, index, middle, ring, pinky order (16-20).
#: gather index: canonical = mano21[CANONICAL_FROM_MANO21] (mano21 = 16 joints then 5 tips)
CANONICAL_FROM_MANO21 = np.array(
    [0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20]
)
MANO21_FROM_CANONICAL = np.argsort(CANONICAL_FROM_MANO21)
#: MANO fingertip vertex ids (thumb, index, middle, ring, pinky)
MANO_TIP_VERTICES = (744, 320, 443, 554, 671)


def _check_keypoints(points, n: int, name: str) -> None:
    if points.ndim < 2 or points.shape[-2] != n or points.shape[-1] not in (2, 3):
        raise ValueError(f"{name}: expected (..., {n}, 2|3) keypoints, got shape {tuple(points.shape)}")


def from_zimmermann(points):
    """(..., 21, C) in Zimmermann & Brox order -> (..., 21, C) canonical. numpy or torch."""
    _check_keypoints(points, NUM_KEYPOINTS, "from_zimmermann")
    return points[..., _index(points, CANONICAL_FROM_ZB), :]


def to_zimmermann(points):
    """(..., 21, C) canonical -> (..., 21, C) Zimmermann & Brox order."""
    _check_keypoints(points, NUM_KEYPOINTS, "to_zimmermann")
    return points[..., _index(points, ZB_FROM_CANONICAL), :]


def from_mano(joints, tips=None):
    """MANO joints (..., 16, C) plus fingertips (..., 5, C), or (..., 21, C) already stacked,
    -> (..., 21, C) canonical."""
    if tips is not None:
        joints = _concat(joints, tips)
    _check_keypoints(joints, 21, "from_mano")
    return joints[..., _index(joints, CANONICAL_FROM_MANO21), :]


def to_mano(points):
    """(..., 21, C) canonical -> (joints (..., 16, C), tips (..., 5, C)) in MANO order."""
    _check_keypoints(points, NUM_KEYPOINTS, "to_mano")
    stacked = points[..., _index(points, MANO21_FROM_CANONICAL), :]
    return stacked[..., :16, :], stacked[..., 16:, :]


def _index(like, idx: np.ndarray):
    if isinstance(like, np.ndarray):
        return idx
    import torch

    return torch.as_tensor(idx, device=like.device)


def _concat(a, b):
    if isinstance(a, np.ndarray):
        return np.concatenate([a, b], axis=-2)
    import torch

    return torch.cat([a, b], dim=-2)
