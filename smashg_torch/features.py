"""Rotation-invariant hand features (the study's feature transform) and their exact inverse.

Recipe for one frame of canonical keypoints ``k`` (21, 3):

1. translate the wrist to the origin;
2. palm frame from u = unit(index_mcp - wrist) and v = unit(pinky_mcp - wrist):
   ``r1 = u``, ``r2 = unit(u x v)``, ``r3 = r1 x r2``; ``R = [r1; r2; r3]`` (rows) takes
   world vectors into the palm frame, ``O = R^T`` is the palm's orientation in the world;
3. orientation features: ``O`` as Euler angles (3) or as its first two columns (6-D,
   no gimbal lock), optionally followed by the root (wrist) position (3);
4. finger features: the 20 bone displacement vectors ``R (k[child] - k[parent])`` in the
   order of :data:`smashg_torch.layout.BONES` (60 values).

Convention: in the palm frame the index knuckle lies on +x, the pinky knuckle in the x-z
plane, and +y is the normal ``u x v``. For a LEFT hand +y points out of the BACK of the hand
(the palm faces -y) and +z points roughly toward the thumb side; for a right hand the palm
faces +y.

Orientation is stored relative to :data:`REFERENCE_ORIENTATION`, a left hand held up with the
palm to the camera (camera frame: x right, y down, z forward): ``O_rel = O C^T`` is the rotation
(in camera axes) that takes the reference hand to this one. The reference puts the
wrist->index-knuckle line straight up, but in an upright hand that line leans toward the thumb,
so the study's starting fist is not at zero: on the built-in data its first frames have roll
-27 to -8 deg (mean -19; the generator's unturned fist is at -17), tilt -7 to +19 and yaw
-17 to +21 deg (both means within 4 deg of zero). Euler angles are
``O_rel = Ry(yaw) Rx(tilt) Rz(roll)``: roll about the camera's optical axis (turning the hand in
the image, as thumbs-up does), yaw about the vertical (turning the palm away, as call-me does),
and the middle angle, the one limited to +-90 deg, is the forward/back tilt that gestures use
least. The round trip is exact except within ~1e-6 rad of tilt = +-90 deg, where the 6-D
option (first two columns of ``O_rel``) should be used.

All functions take numpy arrays or torch tensors with any leading batch shape and return
the same type; torch inputs keep their autograd graph.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from .data.dataset import Clip, Dataset
from .errors import SmashgError
from .layout import BONES, INDEX_MCP, NUM_BONES, NUM_KEYPOINTS, PINKY_MCP, WRIST

ROTATIONS = ("euler", "6d")

#: wrist->knuckle distances (m) below this count as zero: the palm frame is then undefined
MIN_PALM_LENGTH = 1e-9

#: palm orientation O (columns r1, r2, r3 in camera axes) of a left hand held up, palm to the
#: camera: index knuckle up (-y), back-of-hand normal away from the camera (+z), r3 to the thumb (-x)
REFERENCE_ORIENTATION = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

# ANCESTRY[j, b] = 1 where bone b lies on the path from the wrist to keypoint j, so that
# keypoints = root + ANCESTRY @ bones.
_ANCESTRY = np.zeros((NUM_KEYPOINTS, NUM_BONES))
for _b, (_p, _c) in enumerate(BONES):
    _ANCESTRY[_c] = _ANCESTRY[_p]
    _ANCESTRY[_c, _b] = 1.0
_PARENT_IDX = np.array([p for p, _ in BONES])
_CHILD_IDX = np.array([c for _, c in BONES])


@dataclass(frozen=True)
class FeatureSpec:
    """Which features to compute. ``dim``: 63 (euler), 66 (6d); +3 with the root position."""

    rotation: str = "euler"
    include_root: bool = False

    def __post_init__(self):
        if self.rotation not in ROTATIONS:
            raise ValueError(f"unknown rotation {self.rotation!r}; choose one of {', '.join(ROTATIONS)}")

    @property
    def rot_dim(self) -> int:
        return 3 if self.rotation == "euler" else 6

    @property
    def dim(self) -> int:
        return self.rot_dim + 3 * self.include_root + 3 * NUM_BONES

    def names(self) -> list[str]:
        """One short name per feature column, for plots and tables."""
        rot = ["roll", "tilt", "yaw"] if self.rotation == "euler" else [f"O{i}{j}" for j in range(2) for i in range(3)]
        root = ["root_x", "root_y", "root_z"] if self.include_root else []
        from .layout import JOINT_NAMES

        bones = [f"{JOINT_NAMES[c]}.{a}" for _, c in BONES for a in "xyz"]
        return rot + root + bones

    def to_dict(self) -> dict:
        return asdict(self)


def _to_torch(x):
    if isinstance(x, torch.Tensor):
        return x, False
    return torch.from_numpy(np.array(x, dtype=np.float64)), True


def _back(x: torch.Tensor, was_numpy: bool):
    return x.detach().numpy() if was_numpy else x


def _unit(x: torch.Tensor) -> torch.Tensor:
    return x / torch.linalg.vector_norm(x, dim=-1, keepdim=True)


def palm_frame(keypoints):
    """Palm rotation ``R`` (..., 3, 3), rows r1, r2, r3, taking world vectors into the palm frame.

    keypoints: (..., 21, 3), all finite. Raises ValueError naming the frame(s) where a keypoint
    is NaN or infinite, where the index or pinky knuckle lies on the wrist (within
    :data:`MIN_PALM_LENGTH`), or where the wrist and the two knuckles are (nearly) collinear,
    since the frame is then undefined; no NaN comes out without an error.
    """
    k, was_numpy = _to_torch(keypoints)
    _check_keypoints(k)
    _check_finite(k)
    a = k[..., INDEX_MCP, :] - k[..., WRIST, :]
    b = k[..., PINKY_MCP, :] - k[..., WRIST, :]
    # a knuckle on the wrist would make u or v 0/0 = NaN (which no check below would catch)
    short = []
    for name, d in (("wrist->index-knuckle", a), ("wrist->pinky-knuckle", b)):
        zero = torch.linalg.vector_norm(d, dim=-1) < MIN_PALM_LENGTH
        if bool(zero.any()):
            short.append(f"zero-length {name} at {_frames(zero)}")
    if short:
        raise ValueError(f"degenerate palm: {'; '.join(short)} (a knuckle within {MIN_PALM_LENGTH:g} m of the wrist)")
    u, v = _unit(a), _unit(b)
    n = torch.linalg.cross(u, v, dim=-1)
    norm = torch.linalg.vector_norm(n, dim=-1, keepdim=True)
    if bool((norm < 1e-6).any()):
        raise ValueError(f"degenerate palm at {_frames(norm[..., 0] < 1e-6)}: wrist, index and pinky knuckles are collinear")
    r2 = n / norm
    r3 = torch.linalg.cross(u, r2, dim=-1)
    return _back(torch.stack([u, r2, r3], dim=-2), was_numpy)


def bone_vectors(keypoints):
    """(..., 21, 3) -> (..., 20, 3): child minus parent for each bone of ``layout.BONES``."""
    k, was_numpy = _to_torch(keypoints)
    _check_keypoints(k)
    return _back(k[..., _CHILD_IDX, :] - k[..., _PARENT_IDX, :], was_numpy)


def keypoints_from_bones(bones, root=None):
    """(..., 20, 3) bone vectors (+ optional root (..., 3)) -> (..., 21, 3) keypoints."""
    b, was_numpy = _to_torch(bones)
    anc = torch.as_tensor(_ANCESTRY, dtype=b.dtype, device=b.device)
    k = torch.einsum("jb,...bc->...jc", anc, b)  # j keypoint, b bone, c xyz
    if root is not None:
        r, _ = _to_torch(root)
        k = k + r.to(k)[..., None, :]
    return _back(k, was_numpy)


def matrix_to_euler(M):
    """(..., 3, 3) rotation -> (..., 3) angles (roll, tilt, yaw) with ``M = Ry(yaw) Rx(tilt) Rz(roll)``."""
    roll = torch.atan2(M[..., 1, 0], M[..., 1, 1])
    tilt = torch.atan2(-M[..., 1, 2], torch.sqrt(M[..., 1, 0] ** 2 + M[..., 1, 1] ** 2))
    yaw = torch.atan2(M[..., 0, 2], M[..., 2, 2])
    return torch.stack([roll, tilt, yaw], dim=-1)


def euler_to_matrix(angles):
    """(..., 3) angles (roll, tilt, yaw) -> (..., 3, 3) rotation ``Ry(yaw) Rx(tilt) Rz(roll)``."""
    cc, sc = torch.cos(angles[..., 0]), torch.sin(angles[..., 0])
    cb, sb = torch.cos(angles[..., 1]), torch.sin(angles[..., 1])
    ca, sa = torch.cos(angles[..., 2]), torch.sin(angles[..., 2])
    rows = [
        [ca * cc + sa * sb * sc, -ca * sc + sa * sb * cc, sa * cb],
        [cb * sc, cb * cc, -sb],
        [-sa * cc + ca * sb * sc, sa * sc + ca * sb * cc, ca * cb],
    ]
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def matrix_to_6d(O):
    """(..., 3, 3) -> (..., 6): the first two columns, column-major."""
    return torch.cat([O[..., :, 0], O[..., :, 1]], dim=-1)


def sixd_to_matrix(x):
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt, so any 6 numbers (not parallel) give a rotation."""
    a = _unit(x[..., 0:3])
    b = x[..., 3:6]
    b = _unit(b - (a * b).sum(-1, keepdim=True) * a)
    c = torch.linalg.cross(a, b, dim=-1)
    return torch.stack([a, b, c], dim=-1)


def encode(keypoints, spec: FeatureSpec = FeatureSpec()):
    """Keypoints (..., 21, 3) -> features (..., spec.dim). See the module docstring.

    Raises ValueError as :func:`palm_frame` does (non-finite keypoints, a knuckle on the wrist,
    a collinear palm); pass only valid frames (dropped frames are NaN rows by convention)."""
    k, was_numpy = _to_torch(keypoints)
    _check_keypoints(k)
    R = palm_frame(k)
    C = torch.as_tensor(REFERENCE_ORIENTATION, dtype=k.dtype, device=k.device)
    O_rel = R.transpose(-1, -2) @ C.T
    rot = matrix_to_euler(O_rel) if spec.rotation == "euler" else matrix_to_6d(O_rel)
    bones = torch.einsum("...ij,...bj->...bi", R, bone_vectors(k))  # into the palm frame
    parts = [rot]
    if spec.include_root:
        parts.append(k[..., WRIST, :])
    parts.append(bones.reshape(*bones.shape[:-2], 3 * NUM_BONES))
    return _back(torch.cat(parts, dim=-1), was_numpy)


def decode(features, spec: FeatureSpec = FeatureSpec(), root=None):
    """Features (..., spec.dim) -> keypoints (..., 21, 3), the exact inverse of :func:`encode`.

    The wrist goes to the encoded root when ``spec.include_root``, else to ``root`` if given,
    else to the origin.
    """
    f, was_numpy = _to_torch(features)
    if f.shape[-1] != spec.dim:
        raise ValueError(f"decode: expected {spec.dim} features for {spec}, got shape {tuple(f.shape)}")
    r = spec.rot_dim
    O_rel = euler_to_matrix(f[..., :r]) if spec.rotation == "euler" else sixd_to_matrix(f[..., :r])
    O = O_rel @ torch.as_tensor(REFERENCE_ORIENTATION, dtype=f.dtype, device=f.device)
    if spec.include_root:
        root, r = f[..., r : r + 3], r + 3
    bones = f[..., r:].reshape(*f.shape[:-1], NUM_BONES, 3)
    bones_world = torch.einsum("...ij,...bj->...bi", O, bones)
    return _back(keypoints_from_bones(bones_world, root), was_numpy)


def _check_keypoints(k: torch.Tensor) -> None:
    if k.ndim < 2 or tuple(k.shape[-2:]) != (NUM_KEYPOINTS, 3):
        raise ValueError(f"expected keypoints of shape (..., 21, 3), got {tuple(k.shape)}")


def _check_finite(k: torch.Tensor) -> None:
    """Reject NaN/inf keypoints: they would give NaN features silently. Dropped (masked) frames
    are NaN rows by convention; callers encode only the valid frames (see ``states.clip_states``)."""
    bad = ~torch.isfinite(k).flatten(-2).all(dim=-1)
    if bool(bad.any()):
        raise ValueError(f"non-finite keypoints at {_frames(bad)}; encode only the valid frames")


def _frames(bad: torch.Tensor, limit: int = 8) -> str:
    """'frame [1, 3]' for a (...,) bool mask over the batch: indices (tuples past 1-D), at most ``limit``."""
    if bad.ndim == 0:
        return "the (single) frame"
    idx = torch.nonzero(bad).tolist()
    shown = [i[0] if len(i) == 1 else tuple(i) for i in idx[:limit]]
    more = f" and {len(idx) - limit} more" if len(idx) > limit else ""
    return f"frame{'s' if len(idx) > 1 else ''} {shown}{more}"


# --- clips <-> state trajectories: the bridge to the dynamics layer ------------------------------
# Hand clips become feature trajectories; generic state clips are used as they are (feature
# extraction off). Invalid (masked) frames become NaN rows.
def clip_states(clip: Clip, spec: FeatureSpec | None) -> np.ndarray:
    """(T, D) float64 states of ``clip``; NaN rows where the frame is masked.

    ``spec`` is the feature transform for hand clips; it must be None for state clips.
    """
    if clip.kind == "state":
        out = np.asarray(clip.states, dtype=np.float64).copy()
        out[~clip.mask] = np.nan
        return out
    if spec is None:
        raise SmashgError(f"{clip.name}: a hand clip needs a feature spec")
    out = np.full((len(clip), spec.dim), np.nan)
    try:
        out[clip.mask] = encode(clip.keypoints[clip.mask], spec)
    except ValueError as exc:
        raise SmashgError(f"{clip.name}: {exc}") from None
    return out


def dataset_states(dataset: Dataset, spec: FeatureSpec | None) -> list[np.ndarray]:
    return [clip_states(c, spec if dataset.kind == "hand" else None) for c in dataset.clips]


def states_to_keypoints(states: np.ndarray, spec: FeatureSpec, root: np.ndarray | None = None) -> np.ndarray:
    """(..., D) feature states -> (..., 21, 3) keypoints (wrist at ``root`` or the origin)."""
    return decode(states, spec, root=root)


def split_holdout(dataset: Dataset, holdout: int) -> tuple[list[int], list[int]]:
    """Indices of (train, held-out) clips: the last ``holdout`` clips of each label, by name.

    Every label keeps at least one training clip.
    """
    if holdout < 0:
        raise SmashgError(f"holdout must be >= 0, got {holdout}")
    train, test = [], []
    for label in dataset.labels:
        idx = sorted((i for i, c in enumerate(dataset.clips) if c.label == label), key=lambda i: dataset.clips[i].name)
        if not idx:
            continue
        if holdout >= len(idx):
            raise SmashgError(f"label {label!r} has {len(idx)} clips; cannot hold out {holdout} and still train")
        cut = len(idx) - holdout
        train += idx[:cut]
        test += idx[cut:]
    return sorted(train), sorted(test)
