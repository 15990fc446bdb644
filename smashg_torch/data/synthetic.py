"""Synthetic left-hand gesture clips: a kinematic hand, six gestures, human-like variation.

Every clip starts from a fist held with the palm to the camera and moves, with a per-clip
timing profile, into the terminal pose of its gesture (:data:`GESTURE_NAMES`), then holds it.
The output looks like what a monocular 3-D pose estimator gives for a webcam at 15 fps:
keypoints ``(T, 21, 3)`` in metres, camera frame, with jitter and a few dropped frames.

Frames
------
Camera frame (OpenCV): x right, y down, z forward, away from the camera.

Hand frame: the camera frame of a hand held in its canonical orientation, wrist at the
origin, palm facing the camera, fingers up. For a LEFT hand this gives the unit vectors

- ``U = -y``  finger direction (wrist -> middle knuckle),
- ``R = -x``  radial (thumb) side,
- ``P = -z``  palm normal, out of the palm (toward the camera); ``P = U x R``.

Joint angles
------------
A pose is 21 joint angles in radians (:data:`ANGLE_NAMES`, limits :data:`ANGLE_LIMITS`):

- thumb: ``cmc_abd`` (palmar abduction, out of the palm plane toward P), ``cmc_rad`` (angle
  of the metacarpal in the palm plane, from U toward R), ``rot`` (rotation of the flexion
  plane about the metacarpal, 0 = bending across the palm toward the ulnar side, positive =
  toward the front of the palm), ``mcp`` and ``ip`` flexion;
- index, middle, ring, pinky: ``mcp`` flexion, ``abd`` (abduction in the palm plane, positive
  toward the thumb), ``pip`` and ``dip`` flexion.

Fingers are planar chains: base direction ``f = cos(a) U + sin(a) R`` (``a`` = rest splay +
abduction) and bone ``k`` points along ``cos(Θk) f + sin(Θk) P``, ``Θk`` the cumulative flexion.
The thumb chain bends the same way in its own plane, spanned by the metacarpal and a bend
direction perpendicular to it.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .. import GESTURES
from ..layout import FINGER_KEYPOINTS, NUM_KEYPOINTS
from .dataset import Clip, Dataset, save_dataset

GESTURE_NAMES = GESTURES
GENERATOR = "smashg_torch.data.synthetic"
GENERATOR_VERSION = 1

# hand-frame unit vectors, in camera coordinates (see the module docstring)
U = np.array([0.0, -1.0, 0.0])
R = np.array([-1.0, 0.0, 0.0])
P = np.array([0.0, 0.0, -1.0])

LONG_FINGERS = ("index", "middle", "ring", "pinky")
THUMB_DOFS = ("cmc_abd", "cmc_rad", "rot", "mcp", "ip")
FINGER_DOFS = ("mcp", "abd", "pip", "dip")
ANGLE_NAMES: tuple[str, ...] = tuple(f"thumb_{d}" for d in THUMB_DOFS) + tuple(
    f"{f}_{d}" for f in LONG_FINGERS for d in FINGER_DOFS
)
NUM_ANGLES = len(ANGLE_NAMES)
_ANGLE_INDEX = {name: i for i, name in enumerate(ANGLE_NAMES)}

_THUMB_LIMITS_DEG = {"cmc_abd": (0, 70), "cmc_rad": (-20, 80), "rot": (-40, 70), "mcp": (0, 60), "ip": (-10, 80)}
_FINGER_LIMITS_DEG = {"mcp": (0, 90), "abd": (-15, 15), "pip": (0, 110), "dip": (0, 80)}
#: (21, 2) lower and upper limit of each angle, radians
ANGLE_LIMITS = np.deg2rad(
    np.array(
        [_THUMB_LIMITS_DEG[d] for d in THUMB_DOFS] + [_FINGER_LIMITS_DEG[d] for _ in LONG_FINGERS for d in FINGER_DOFS],
        dtype=float,
    )
)

#: which angles belong to which finger (used for per-finger timing lags and amplitudes)
FINGER_ANGLES: dict[str, np.ndarray] = {"thumb": np.arange(5)} | {
    f: np.arange(5 + 4 * i, 9 + 4 * i) for i, f in enumerate(LONG_FINGERS)
}


def _idx(finger: str, dof: str) -> int:
    return _ANGLE_INDEX[f"{finger}_{dof}"]


# ----------------------------------------------------------------------------------------
# hand shape
# ----------------------------------------------------------------------------------------

# Adult reference hand, millimetres in the hand frame as (R, U, P). The knuckles follow the
# quoted wrist->MCP lengths (index 80, middle 80, ring 75, pinky 70) with a ~54 mm spread;
# index and pinky sit a few mm toward the palm side because the palm is cupped (metacarpal arch).
_MCP_RUP_MM = np.array([[24.0, 76.2, 3.0], [5.0, 79.8, 0.0], [-13.0, 73.8, 2.0], [-30.0, 63.2, 5.0]])
_PHALANX_MM = np.array([[40.0, 23.0, 20.0], [45.0, 28.0, 22.0], [42.0, 27.0, 22.0], [33.0, 19.0, 19.0]])
_SPLAY_DEG = np.array([7.0, 0.0, -6.0, -12.0])  # rest direction of each finger, + toward the thumb
_THUMB_CMC_RUP_MM = np.array([20.0, 20.0, 8.0])
_THUMB_MM = np.array([45.0, 32.0, 28.0])  # metacarpal, proximal, distal (to the tip)


def _rup_to_xyz(rup: np.ndarray) -> np.ndarray:
    return rup[..., 0:1] * R + rup[..., 1:2] * U + rup[..., 2:3] * P


@dataclass
class HandShape:
    """Bone lengths and knuckle positions of one hand, metres, in the hand frame.

    ``mcp`` ``(4, 3)`` knuckle positions (index..pinky); ``phalanges`` ``(4, 3)`` proximal,
    middle, distal lengths; ``splay`` ``(4,)`` rest finger directions (rad, + toward the thumb);
    ``thumb_cmc`` ``(3,)`` position of the thumb CMC; ``thumb`` ``(3,)`` metacarpal, proximal and
    distal lengths; ``scale`` the overall size factor relative to the reference adult hand.
    """

    mcp: np.ndarray
    phalanges: np.ndarray
    splay: np.ndarray
    thumb_cmc: np.ndarray
    thumb: np.ndarray
    scale: float = 1.0

    @classmethod
    def default(cls) -> "HandShape":
        """The reference adult hand (scale 1)."""
        return cls(
            mcp=_rup_to_xyz(_MCP_RUP_MM) / 1000.0,
            phalanges=_PHALANX_MM / 1000.0,
            splay=np.deg2rad(_SPLAY_DEG),
            thumb_cmc=_rup_to_xyz(_THUMB_CMC_RUP_MM) / 1000.0,
            thumb=_THUMB_MM / 1000.0,
        )

    @classmethod
    def sample(cls, rng: np.random.Generator, scale_sd: float = 0.07) -> "HandShape":
        """A random hand: overall size ~ N(1, scale_sd) (clipped to +-3 sd), each bone a further
        ~3 % and each knuckle ~1.5 mm off, since proportions differ between people too."""
        ref = cls.default()
        scale = float(np.clip(rng.normal(1.0, scale_sd), 1 - 3 * scale_sd, 1 + 3 * scale_sd))
        return cls(
            mcp=scale * (ref.mcp + rng.normal(0.0, 0.0015, ref.mcp.shape)),
            phalanges=scale * ref.phalanges * rng.normal(1.0, 0.03, ref.phalanges.shape),
            splay=ref.splay + np.deg2rad(rng.normal(0.0, 1.5, 4)),
            thumb_cmc=scale * (ref.thumb_cmc + rng.normal(0.0, 0.0015, 3)),
            thumb=scale * ref.thumb * rng.normal(1.0, 0.03, 3),
            scale=scale,
        )

    def bone_lengths(self) -> np.ndarray:
        """``(20,)`` length of each bone of :data:`smashg_torch.layout.BONES`."""
        thumb = np.concatenate([[np.linalg.norm(self.thumb_cmc)], self.thumb])
        fingers = [np.concatenate([[np.linalg.norm(self.mcp[i])], self.phalanges[i]]) for i in range(4)]
        return np.concatenate([thumb] + fingers)

    def key(self) -> bytes:
        """Bytes identifying this shape (for caching the solved poses)."""
        return b"".join(np.ascontiguousarray(a, dtype=float).tobytes() for a in (self.mcp, self.phalanges, self.splay, self.thumb_cmc, self.thumb))

    def palm_centre(self) -> np.ndarray:
        """``(3,)`` mean of the wrist and the four knuckles: the pivot of whole-hand rotations."""
        return self.mcp.sum(axis=0) / 5.0


# ----------------------------------------------------------------------------------------
# pose and forward kinematics
# ----------------------------------------------------------------------------------------


@dataclass
class HandPose:
    """Joint angles of a hand, ``angles`` ``(..., 21)`` radians in :data:`ANGLE_NAMES` order.

    Any leading shape is allowed: ``(21,)`` for one pose, ``(T, 21)`` for a trajectory.
    """

    angles: np.ndarray

    def __post_init__(self):
        self.angles = np.asarray(self.angles, dtype=float)
        if self.angles.shape[-1:] != (NUM_ANGLES,):
            raise ValueError(f"HandPose: expected (..., {NUM_ANGLES}) angles, got shape {self.angles.shape}")

    @classmethod
    def from_dict(cls, angles: dict[str, np.ndarray]) -> "HandPose":
        """From ``{name: (...,) array}`` keyed by :data:`ANGLE_NAMES`; missing angles are 0."""
        unknown = set(angles) - set(ANGLE_NAMES)
        if unknown:
            raise ValueError(f"unknown joint angle(s) {sorted(unknown)}; known: {', '.join(ANGLE_NAMES)}")
        batch = np.broadcast_shapes(*(np.shape(v) for v in angles.values())) if angles else ()
        out = np.zeros(batch + (NUM_ANGLES,))
        for name, value in angles.items():
            out[..., _ANGLE_INDEX[name]] = value
        return cls(out)

    def as_dict(self) -> dict[str, np.ndarray]:
        return {name: self.angles[..., i] for i, name in enumerate(ANGLE_NAMES)}

    def clamped(self) -> "HandPose":
        """The pose with every angle clipped to the human limits :data:`ANGLE_LIMITS`."""
        return HandPose(np.clip(self.angles, ANGLE_LIMITS[:, 0], ANGLE_LIMITS[:, 1]))

    def __getitem__(self, name: str) -> np.ndarray:
        return self.angles[..., _ANGLE_INDEX[name]]


def _as_pose(angles) -> HandPose:
    if isinstance(angles, HandPose):
        return angles
    if isinstance(angles, dict):
        return HandPose.from_dict(angles)
    return HandPose(angles)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def pose_keypoints(angles: dict[str, np.ndarray] | HandPose, shape: HandShape) -> np.ndarray:
    """Forward kinematics: joint angles ``(..., 21)`` (or a dict of ``(...,)``) -> keypoints
    ``(..., 21, 3)`` in the hand frame, metres, wrist at the origin. Angles are first clamped
    to :data:`ANGLE_LIMITS`."""
    a = _as_pose(angles).clamped().angles
    batch = a.shape[:-1]
    out = np.zeros(batch + (NUM_KEYPOINTS, 3))

    # long fingers: planar chains hanging off fixed knuckles
    fa = a[..., 5:].reshape(batch + (4, 4))  # (..., finger, [mcp, abd, pip, dip])
    spread = shape.splay + fa[..., 1]
    base = np.cos(spread)[..., None] * U + np.sin(spread)[..., None] * R  # (..., 4, 3)
    theta = np.cumsum(fa[..., [0, 2, 3]], axis=-1)  # (..., 4, 3) cumulative flexion
    dirs = np.cos(theta)[..., None] * base[..., None, :] + np.sin(theta)[..., None] * P  # (..., 4, 3, 3)
    joints = shape.mcp[:, None, :] + np.cumsum(dirs * shape.phalanges[..., None], axis=-2)
    for i, finger in enumerate(LONG_FINGERS):
        k = FINGER_KEYPOINTS[finger]
        out[..., k[0], :] = shape.mcp[i]
        out[..., k[1] : k[3] + 1, :] = joints[..., i, :, :]

    # thumb: metacarpal direction from the two CMC angles, then a planar chain in the plane of
    # the metacarpal and a bend direction perpendicular to it
    abd, rad, rot, mcp, ip = (a[..., i] for i in range(5))
    in_plane = np.cos(rad)[..., None] * U + np.sin(rad)[..., None] * R
    meta = np.cos(abd)[..., None] * in_plane + np.sin(abd)[..., None] * P
    ulnar = np.sin(rad)[..., None] * U - np.cos(rad)[..., None] * R  # in the palm plane, away from the thumb
    front = -np.sin(abd)[..., None] * in_plane + np.cos(abd)[..., None] * P  # toward P, perpendicular to meta
    bend = np.cos(rot)[..., None] * ulnar + np.sin(rot)[..., None] * front
    theta = np.stack([np.zeros_like(mcp), mcp, mcp + ip], axis=-1)
    dirs = np.cos(theta)[..., None] * meta[..., None, :] + np.sin(theta)[..., None] * bend[..., None, :]
    k = FINGER_KEYPOINTS["thumb"]
    out[..., k[0], :] = shape.thumb_cmc
    out[..., k[1] : k[3] + 1, :] = shape.thumb_cmc + np.cumsum(dirs * shape.thumb[:, None], axis=-2)
    return out


def palm_normal(keypoints: np.ndarray) -> np.ndarray:
    """``(..., 21, 3)`` left-hand keypoints -> ``(..., 3)`` unit normal pointing out of the palm."""
    wrist, index, pinky = keypoints[..., 0, :], keypoints[..., 5, :], keypoints[..., 17, :]
    return _unit(np.cross(pinky - wrist, index - wrist))


# ----------------------------------------------------------------------------------------
# named poses
# ----------------------------------------------------------------------------------------


def _pose_deg(thumb=(0, 0, 0, 0, 0), **fingers) -> HandPose:
    """A pose from degrees: ``thumb`` = 5 thumb angles, ``index=(mcp, abd, pip, dip)`` etc."""
    a = np.zeros(NUM_ANGLES)
    a[:5] = thumb
    for i, f in enumerate(LONG_FINGERS):
        a[5 + 4 * i : 9 + 4 * i] = fingers.get(f, (0, 0, 0, 0))
    return HandPose(np.deg2rad(a))


# Curled fingers converge (abduction against the rest splay) as they do in a real fist.
_CURLED = {"index": (88, -5, 102, 62), "middle": (90, 0, 104, 60), "ring": (90, 4, 102, 60), "pinky": (88, 8, 98, 58)}
_EXTENDED = {"index": (3, 2, 3, 2), "middle": (3, 0, 3, 2), "ring": (3, -2, 3, 2), "pinky": (3, -4, 3, 2)}
# guesses for the goal-defined thumbs; the solver settles them per hand shape
_FIST_THUMB_GUESS = (45, 25, 10, 30, 25)
_OK_THUMB_GUESS = (50, 25, 10, 20, 15)
# straight thumb held out to the side, near perpendicular to the fingers ("hitchhiker" thumb)
_THUMB_OUT = (10, 75, 0, 0, -5)

_SOLVE_CACHE: dict[tuple, HandPose] = {}


def _cached(kind: str, shape: HandShape, make) -> HandPose:
    key = (kind, shape.key())
    if key not in _SOLVE_CACHE:
        if len(_SOLVE_CACHE) > 512:  # a dataset samples a fresh shape per clip: keep the cache bounded
            _SOLVE_CACHE.clear()
        _SOLVE_CACHE[key] = make()
    return HandPose(_SOLVE_CACHE[key].angles.copy())


def _solve(pose: HandPose, shape: HandShape, free: np.ndarray, goal, reg, prior: np.ndarray | None = None) -> HandPose:
    """Adjust the angles ``free`` of ``pose`` (within limits) so that ``goal(keypoints)``
    (metres) is small, with a weak pull of ``reg`` m/rad (scalar or one per free angle)
    toward ``prior`` (default: the start)."""
    start = pose.clamped().angles.copy()
    prior = start[free] if prior is None else prior
    lo, hi = ANGLE_LIMITS[free, 0], ANGLE_LIMITS[free, 1]

    def residual(x):
        a = start.copy()
        a[free] = x
        return np.concatenate([goal(pose_keypoints(HandPose(a), shape)), reg * (x - prior)])

    x0 = np.clip(start[free], lo + 1e-6, hi - 1e-6)
    from scipy.optimize import least_squares  # here, not at the top: the hand model imports this module (1.4 s)

    sol = least_squares(residual, x0, bounds=(lo, hi), method="trf", x_scale=1.0, xtol=1e-8, ftol=1e-8, max_nfev=200)
    start[free] = sol.x
    return HandPose(start)


def _front_of_middle_phalanx(kp: np.ndarray, finger: str, offset: float) -> np.ndarray:
    """Point ``offset`` in front (toward P) of the midpoint of ``finger``'s middle phalanx."""
    k = FINGER_KEYPOINTS[finger]
    return 0.5 * (kp[k[1]] + kp[k[2]]) + offset * P


def fist_pose(shape: HandShape) -> HandPose:
    """``(21,)`` fist: four fingers curled, the thumb lying across the front of the index and
    middle fingers' middle phalanges (solved per hand shape)."""

    def make():
        pose = _pose_deg(_FIST_THUMB_GUESS, **_CURLED)
        kp = pose_keypoints(pose, shape)
        # joint centres: half a finger plus half a thumb thickness in front of the phalanx
        gap = 0.017 * shape.scale
        ip_goal = _front_of_middle_phalanx(kp, "index", gap)
        tip_goal = _front_of_middle_phalanx(kp, "middle", gap) + 0.3 * (kp[14] - kp[10])
        return _solve(pose, shape, FINGER_ANGLES["thumb"], lambda q: np.concatenate([0.7 * (q[3] - ip_goal), q[4] - tip_goal]), reg=0.004)

    return _cached("fist", shape, make)


def _scissors_pose(shape: HandShape) -> HandPose:
    def make():
        fist = fist_pose(shape)
        pose = _pose_deg(np.rad2deg(fist.angles[:5]), index=(3, 13, 3, 2), middle=(3, -12, 3, 2), ring=_CURLED["ring"], pinky=_CURLED["pinky"])
        kp = pose_keypoints(pose, shape)
        gap = 0.017 * shape.scale
        tip_goal = _front_of_middle_phalanx(kp, "ring", gap) + 0.35 * (kp[18] - kp[14])
        ip_goal = 0.5 * (kp[14] + kp[13]) + gap * P + 0.4 * (kp[13] - kp[17])
        return _solve(pose, shape, FINGER_ANGLES["thumb"], lambda q: np.concatenate([q[4] - tip_goal, 0.5 * (q[3] - ip_goal)]), reg=0.004)

    return _cached("scissors", shape, make)


def _ok_pose(shape: HandShape) -> HandPose:
    def make():
        pose = _pose_deg(_OK_THUMB_GUESS, index=(45, 0, 68, 42), middle=(8, 2, 6, 3), ring=(10, -4, 8, 4), pinky=(12, -10, 10, 5))
        free = np.concatenate([FINGER_ANGLES["thumb"], [_idx("index", "mcp"), _idx("index", "pip"), _idx("index", "dip")]])
        # the thumb does most of the reaching; the index keeps its round curl unless it must give
        reg = np.array([0.005] * 5 + [0.05] * 3)
        # pads touch, so the tip keypoints (at the ends of the pads) stay a few mm apart
        contact = 0.006 * shape.scale
        return _solve(pose, shape, free, lambda q: np.atleast_1d(np.linalg.norm(q[4] - q[8]) - contact), reg=reg)

    return _cached("ok", shape, make)


def gesture_target(gesture: str, shape: HandShape) -> HandPose:
    """``(21,)`` terminal hand pose (joint angles) of ``gesture`` for ``shape``. The whole-hand
    rotation of the gesture is separate: :data:`GESTURE_ROTATIONS`."""
    if gesture == "paper":
        return _pose_deg((15, 48, 0, 5, 5), **_EXTENDED)
    if gesture == "scissors":
        return _scissors_pose(shape)
    if gesture == "thumbs_up":
        return _pose_deg(_THUMB_OUT, **_CURLED)
    if gesture == "ok":
        return _ok_pose(shape)
    if gesture == "call_me":
        return _pose_deg(_THUMB_OUT, index=_CURLED["index"], middle=_CURLED["middle"], ring=_CURLED["ring"], pinky=(3, -15, 3, 2))
    if gesture == "lets_drink":
        return _pose_deg(_THUMB_OUT, index=_CURLED["index"], middle=_CURLED["middle"], ring=_CURLED["ring"], pinky=(3, -15, 3, 2))
    raise ValueError(f"unknown gesture {gesture!r}; known: {', '.join(GESTURE_NAMES)}")


#: whole-hand rotation at the end of each gesture, degrees: roll about the camera z axis
#: (positive turns the thumb side up), then yaw about the camera's vertical y axis. A single
#: nominal value ``(a, a)`` varies per clip by up to +-10 degrees; a range is sampled uniformly.
GESTURE_ROTATIONS: dict[str, dict[str, tuple[float, float]]] = {
    "paper": {"roll": (0.0, 0.0), "yaw": (0.0, 0.0)},
    "scissors": {"roll": (0.0, 0.0), "yaw": (0.0, 0.0)},
    "thumbs_up": {"roll": (88.0, 88.0), "yaw": (0.0, 0.0)},
    "ok": {"roll": (0.0, 0.0), "yaw": (0.0, 0.0)},
    "call_me": {"roll": (85.0, 85.0), "yaw": (120.0, 160.0)},
    "lets_drink": {"roll": (-80.0, -80.0), "yaw": (0.0, 0.0)},
}


# ----------------------------------------------------------------------------------------
# clips
# ----------------------------------------------------------------------------------------


def _smooth_curve(rng: np.random.Generator, t: np.ndarray, peak: float, dims: int = 3) -> np.ndarray:
    """``(T, dims)`` slow random wander starting at 0, with largest excursion about ``peak``:
    a few sinusoids of 0.1-0.7 Hz, the frequencies of a hand drifting while gesturing."""
    n = 3
    freq = rng.uniform(0.1, 0.7, (n, dims))
    phase = rng.uniform(0.0, 2 * np.pi, (n, dims))
    weight = rng.normal(size=(n, dims))
    x = (weight * np.sin(2 * np.pi * freq * t[:, None, None] + phase)).sum(axis=1)
    x -= x[0]
    top = np.abs(x).max()
    return x * (peak / top) if top > 0 else x


def _rotation_amount(rng: np.random.Generator, spec: tuple[float, float]) -> float:
    """Degrees: a fixed nominal ``(a, a)`` varies by up to +-10 (people turn their hand by
    different amounts); a range ``(a, b)`` already spans the variation and is sampled as is."""
    lo, hi = spec
    if lo == hi:
        return lo + rng.uniform(-10.0, 10.0) if lo else 0.0
    return float(rng.uniform(lo, hi))


def _profile(u: np.ndarray, a: float, b: float) -> np.ndarray:
    """Monotone 0 -> 1 progress: the regularized incomplete beta function (a beta CDF)."""
    from scipy.special import betainc

    return betainc(a, b, np.clip(u, 0.0, 1.0))


def make_clip(gesture: str, rng: np.random.Generator, index: int = 0, fps: float = 15.0) -> Clip:
    """One clip of ``gesture``: a fist, the motion, the held final pose.

    ``keypoints`` ``(T, 21, 3)`` camera frame, metres, with estimator-like noise and NaN on
    dropped frames (``mask`` False); ``extra["keypoints_clean"]`` ``(T, 21, 3)`` the same motion
    without noise or drops; ``extra["joint_angles"]`` ``(T, 21)`` the true angles (radians,
    :data:`ANGLE_NAMES`). Everything is drawn from ``rng``.
    """
    if gesture not in GESTURE_NAMES:
        raise ValueError(f"unknown gesture {gesture!r}; known: {', '.join(GESTURE_NAMES)}")
    shape = HandShape.sample(rng)

    # --- timing: hold the fist, move along a per-clip profile, hold the final pose
    hold_start, hold_end = (int(h) for h in rng.integers(2, 6, size=2))
    motion_s = float(rng.uniform(1.0, 3.0))
    # the motion spans n_motion frames strictly between the last fist frame and the first hold frame
    n_motion = max(int(round(motion_s * fps)) - 1, 1)
    n = hold_start + n_motion + hold_end
    k = np.arange(n)
    u = (k - hold_start + 1) / (n_motion + 1)
    t = k / fps
    shape_a, shape_b = rng.uniform(1.6, 3.5, size=2)
    channels = ("thumb",) + LONG_FINGERS + ("roll", "yaw")
    lag = dict(zip(channels, rng.uniform(0.0, 0.15, len(channels))))
    span = 1.0 - max(lag.values())  # every channel finishes by u = 1
    progress = {c: _profile((u - lag[c]) / span, shape_a, shape_b) for c in channels}

    # --- joint angles: from a (slightly individual) fist toward the (scaled) target
    fist = fist_pose(shape)
    target = gesture_target(gesture, shape)
    fist_var = fist.angles.copy()
    fist_var[5:] += np.deg2rad(rng.normal(0.0, 2.5, 16))
    solved = {"ok": ("thumb", "index"), "scissors": ("thumb",)}.get(gesture, ())
    amplitude = {}
    angles = np.empty((n, NUM_ANGLES))
    for finger, idx in FINGER_ANGLES.items():
        if finger in solved:  # a contact goal is exact, not an amount, so it is not scaled
            start, amp = fist.angles[idx], 1.0
        else:
            start, amp = fist_var[idx], float(rng.uniform(0.85, 1.05))
        amplitude[finger] = amp
        angles[:, idx] = start + (amp * progress[finger])[:, None] * (target.angles[idx] - start)
    pose = HandPose(angles).clamped()
    hand = pose_keypoints(pose, shape)

    # --- whole-hand rotation (gesture + a little wander), placement in front of the camera
    rot_spec = GESTURE_ROTATIONS[gesture]
    roll = np.deg2rad(_rotation_amount(rng, rot_spec["roll"]))
    yaw = np.deg2rad(_rotation_amount(rng, rot_spec["yaw"]))
    tilt = Rotation.from_rotvec(np.deg2rad(rng.normal(0.0, 3.0, 3)))
    drift_deg = float(rng.uniform(1.0, 4.0))
    drift_rot = Rotation.from_rotvec(_smooth_curve(rng, t, np.deg2rad(drift_deg)))
    gesture_rot = Rotation.from_rotvec(np.outer(yaw * progress["yaw"], [0, 1, 0])) * Rotation.from_rotvec(
        np.outer(roll * progress["roll"], [0, 0, 1])
    )
    rotation = drift_rot * gesture_rot * tilt
    centre = shape.palm_centre()
    place = np.array([rng.normal(0.0, 0.03), rng.normal(0.0, 0.03), rng.uniform(0.4, 0.6)])
    drift_m = float(rng.uniform(0.003, 0.015))
    shift = place + _smooth_curve(rng, t, drift_m)
    mats = rotation.as_matrix()  # (T, 3, 3)
    # the palm centre lands at `place` (plus drift); the hand turns about it
    clean = np.einsum("tij,tkj->tki", mats, hand - centre) + shift[:, None, :]

    # --- pose-estimator noise: per-keypoint jitter (worse in depth) and dropped frames
    sd_xy, sd_z = float(rng.uniform(0.002, 0.003)), float(rng.uniform(0.004, 0.006))
    noisy = clean + rng.normal(size=clean.shape) * np.array([sd_xy, sd_xy, sd_z])
    drop_rate = 0.03
    mask = rng.random(n) >= drop_rate
    mask[[0, -1]] = True
    noisy[~mask] = np.nan

    provenance = {
        "generator": GENERATOR,
        "generator_version": GENERATOR_VERSION,
        "gesture": gesture,
        "index": int(index),
        "rng": type(rng.bit_generator).__name__,
        "hand_scale": shape.scale,
        "frames": n,
        "hold_start_frames": hold_start,
        "hold_end_frames": hold_end,
        "motion_frames": n_motion,
        "motion_s": (n_motion + 1) / fps,
        "duration_s": n / fps,
        "timing_beta": [float(shape_a), float(shape_b)],
        "lags": {c: float(v) for c, v in lag.items()},
        "amplitude": amplitude,
        "roll_deg": float(np.rad2deg(roll)),
        "yaw_deg": float(np.rad2deg(yaw)),
        "drift_m": drift_m,
        "drift_deg": drift_deg,
        "distance_m": float(place[2]),
        "noise_sd_xy_m": sd_xy,
        "noise_sd_z_m": sd_z,
        "drop_rate": drop_rate,
        "dropped_frames": int((~mask).sum()),
        "frame": "camera (OpenCV: x right, y down, z forward), metres",
    }
    return Clip(
        name=f"{gesture}_{index:03d}",
        label=gesture,
        mask=mask,
        keypoints=noisy,
        fps=float(fps),
        handedness="left",
        provenance=provenance,
        extra={"keypoints_clean": clean, "joint_angles": pose.angles},
    )


def generate_dataset(n_clips: int = 9, seed: int = 0, gestures=GESTURES, fps: float = 15.0) -> Dataset:
    """``n_clips`` clips of each gesture, named like ``ok_000``; identical for the same ``seed``.

    Each clip has its own random stream, keyed by (seed, gesture, clip index), so a clip does
    not change when other gestures or more clips are asked for.
    """
    gestures = list(gestures)
    for g in gestures:
        if g not in GESTURE_NAMES:
            raise ValueError(f"unknown gesture {g!r}; known: {', '.join(GESTURE_NAMES)}")
    clips = []
    for g in gestures:
        for i in range(n_clips):
            key = [int(seed), GESTURE_NAMES.index(g), i]
            clip = make_clip(g, np.random.default_rng(np.random.SeedSequence(key)), index=i, fps=fps)
            clip.provenance.update(seed=int(seed), seed_sequence=key)
            clips.append(clip)
    description = (
        f"synthetic left-hand gestures ({GENERATOR} v{GENERATOR_VERSION}), seed {seed}, "
        f"{n_clips} clips per gesture, {fps:g} fps"
    )
    return Dataset(clips=clips, labels=gestures, description=description)


def write_builtin_dataset(root, n_clips: int = 9, seed: int = 0, overwrite: bool = False) -> Path:
    """Generate the built-in dataset and save it to folder ``root``; returns the path."""
    return save_dataset(generate_dataset(n_clips=n_clips, seed=seed), root, overwrite=overwrite)


__all__ = [
    "ANGLE_LIMITS",
    "ANGLE_NAMES",
    "GESTURE_NAMES",
    "GESTURE_ROTATIONS",
    "HandPose",
    "HandShape",
    "fist_pose",
    "generate_dataset",
    "gesture_target",
    "make_clip",
    "palm_normal",
    "pose_keypoints",
    "write_builtin_dataset",
]
