"""The built-in open hand model: a skinned triangle mesh generated in code (no licence needed).

A LEFT hand in the camera convention of :mod:`smashg_torch.data.synthetic` (x right, y down,
z forward): at rest the fingers point up (-y), the palm faces the camera (-z) and the thumb
points out toward -x, 60 degrees from the fingers in the palm plane and 5 degrees out of it.
The wrist joint is at the origin. Joint positions come from a
:class:`~smashg_torch.data.synthetic.HandShape` (the generator's reference adult hand by
default), so the model's bones are the generator's bones.

Geometry: a lofted palm (a rounded-rectangle section growing from the wrist to the knuckle
line, with a short forearm stub), and one tapered tube per finger and thumb (elliptical
sections, slightly thicker at the knuckles, a rounded cap whose apex is the tip keypoint).
The parts overlap instead of being stitched, which a z-buffered renderer does not show.
About 1100 vertices.

Skinning: every tube vertex follows the bone it lies on, blended smoothly (smoothstep over
about one radius) into the neighbouring bone around each joint; the palm and forearm follow
the wrist. Joints are regressed as the centre of a ring of vertices around each joint, so
they move with the shape blend shapes. Shape coefficients (betas, 10, the last 5 unused):
0 finger length, 1 thumb length, 2 palm length, 3 palm width, 4 thickness, each +1 = +5 %
(+8 % for thickness).
"""
from __future__ import annotations

import numpy as np
import torch

from ..data.synthetic import LONG_FINGERS, P, R, U, HandShape
from .base import NUM_BETAS, HandModel

THUMB_REST_IN_PLANE_DEG = 60.0  # from the finger direction toward the thumb side, in the palm plane
THUMB_REST_OUT_DEG = 5.0  # out of the palm plane, toward the palm side

# half-widths (m) of the section at the base joint, the two middle joints and the tip
_RADII = {
    "index": (0.0100, 0.0090, 0.0080, 0.0070),
    "middle": (0.0105, 0.0093, 0.0082, 0.0072),
    "ring": (0.0098, 0.0088, 0.0078, 0.0068),
    "pinky": (0.0086, 0.0077, 0.0069, 0.0061),
    "thumb": (0.0135, 0.0108, 0.0100, 0.0086),
}
_DEPTH_RATIO = {"thumb": 0.9}  # section depth / width; fingers 0.85
_RING = 12  # vertices per tube section
_PALM_RING = 24
# MANO joint ids of each chain (base, middle, last) and the tip's place among the 5 tips
_CHAIN = {"index": (1, 2, 3), "middle": (4, 5, 6), "pinky": (7, 8, 9), "ring": (10, 11, 12), "thumb": (13, 14, 15)}
_TIP_ORDER = ("thumb", "index", "middle", "ring", "pinky")
_SHAPE_STEP = {"finger_length": 0.05, "thumb_length": 0.05, "palm_length": 0.05, "palm_width": 0.05, "thickness": 0.08}
SHAPE_NAMES = tuple(_SHAPE_STEP)


def _unit(v):
    return v / np.linalg.norm(v)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class _Mesh:
    """Accumulates parts: vertices, faces, per-vertex skinning weights, regressor rings."""

    def __init__(self):
        self.v, self.f, self.w = [], [], []
        self.n = 0
        self.rings: dict[int, np.ndarray] = {}  # joint -> vertex ids whose mean is the joint
        self.tips: dict[str, int] = {}

    def add(self, verts, faces, weights) -> int:
        start = self.n
        faces = np.asarray(faces) + start
        # orient the closed part outward: positive signed volume
        v = np.asarray(verts)
        vol = np.einsum("ij,ij->i", v[faces[:, 0] - start], np.cross(v[faces[:, 1] - start], v[faces[:, 2] - start])).sum()
        if vol < 0:
            faces = faces[:, [0, 2, 1]]
        self.v.append(v)
        self.f.append(faces)
        self.w.append(np.asarray(weights))
        self.n += len(v)
        return start


def _ring_faces(n_rings: int, ring: int, offset: int = 0) -> list[tuple[int, int, int]]:
    faces = []
    for i in range(n_rings - 1):
        for k in range(ring):
            a, b = offset + i * ring + k, offset + i * ring + (k + 1) % ring
            c, d = a + ring, b + ring
            faces += [(a, b, d), (a, d, c)]
    return faces


def _fan(centre: int, ring_ids, top: bool = False) -> list[tuple[int, int, int]]:
    """Close a ring with a fan, wound to match :func:`_ring_faces` (the first ring, or the last if ``top``)."""
    n = len(ring_ids)
    if top:
        return [(centre, ring_ids[k], ring_ids[(k + 1) % n]) for k in range(n)]
    return [(centre, ring_ids[(k + 1) % n], ring_ids[k]) for k in range(n)]


def _tube(mesh: _Mesh, origin, t, P_axis, lengths, radii, joints, depth_ratio: float, name: str):
    """One finger: a straight tapered tube from inside the palm to a rounded tip.

    origin: base joint position; t: unit direction; lengths (3,) bone lengths (the last ends at
    the tip); radii (4,) at the base joint, the two middle joints and the tip; joints (3,) MANO
    ids of the chain (their parent is the wrist, 0)."""
    side = _unit(np.cross(P_axis, t))
    depth = np.cross(t, side)
    L = np.cumsum(lengths)  # joint positions along the tube: 0, L0, L0+L1, tip L2
    knots = np.array([0.0, L[0], L[1], L[2]])
    r_tip = radii[3]
    s_end = L[2] - r_tip  # where the cap starts
    stations = [-0.8 * radii[0], -0.35 * radii[0], 0.0]
    stations += list(np.linspace(0.0, L[0], 5)[1:])  # proximal: 3 inside + the middle joint
    stations += list(np.linspace(L[0], L[1], 4)[1:])
    stations += list(np.linspace(L[1], s_end, 3)[1:])
    stations = np.array(stations)

    def radius(s):
        r = np.interp(s, knots, radii)
        # knuckle bulge: up to +6 % at a joint, fading over about one radius
        bump = sum(np.exp(-(((s - k) / (0.9 * r)) ** 2)) for k in knots[:3])
        return r * (0.97 + 0.09 * np.minimum(bump, 1.0))

    phi = 2 * np.pi * np.arange(_RING) / _RING
    rings, s_of = [], []
    for s in stations:
        r = radius(s)
        rings.append(origin + s * t + r * (np.cos(phi)[:, None] * side + depth_ratio * np.sin(phi)[:, None] * depth))
        s_of += [s] * _RING
    # rounded cap: two rings, then the apex = the tip keypoint
    for alpha in (np.deg2rad(40), np.deg2rad(70)):
        r = r_tip * np.cos(alpha)
        s = s_end + r_tip * np.sin(alpha)
        rings.append(origin + s * t + r * (np.cos(phi)[:, None] * side + depth_ratio * np.sin(phi)[:, None] * depth))
        s_of += [s] * _RING
    verts = np.concatenate(rings + [(origin - 0.8 * radii[0] * t)[None], (origin + L[2] * t)[None]])
    s_of = np.array(s_of + [stations[0], L[2]])
    n_rings = len(rings)
    base_c, apex = n_rings * _RING, n_rings * _RING + 1
    faces = _ring_faces(n_rings, _RING)
    faces += _fan(base_c, list(range(_RING)))
    faces += _fan(apex, list(range((n_rings - 1) * _RING, n_rings * _RING)), top=True)

    # skinning: chain (wrist, j0, j1, j2) with boundaries at the joints, blended over ~1 radius
    weights = np.zeros((len(verts), 16))
    chain = (0,) + tuple(joints)
    ramps = [_smoothstep((s_of - b) / (radius(b) * 1.0) + 0.5) for b in knots[:3]]
    weights[:, chain[0]] = 1.0 - ramps[0]
    for i in range(1, 3):
        weights[:, chain[i]] = ramps[i - 1] - ramps[i]
    weights[:, chain[3]] = ramps[2]
    start = mesh.add(verts, faces, weights)
    for i, j in enumerate(joints):
        k = [0.0, L[0], L[1]][i]
        ring_index = int(np.flatnonzero(np.isclose(stations, k))[-1 if i == 0 else 0])
        mesh.rings[j] = start + ring_index * _RING + np.arange(_RING)
    mesh.tips[name] = start + apex


def _palm(mesh: _Mesh, knuckles: np.ndarray, radii: dict, width_scale: float, thick_scale: float, length_scale: float):
    """Lofted palm and forearm stub. knuckles (4, 3) index..pinky. Sections are rounded
    rectangles in the (R, P) plane; the top one follows the knuckle line."""
    # knuckle coordinates in the hand frame: r toward the thumb, u up the fingers, p toward the palm side
    kr, ku, kp = knuckles @ R, knuckles @ U, knuckles @ P
    rad = np.array([radii[f][0] for f in LONG_FINGERS])
    r_edge = (kr[0] + 0.95 * rad[0], kr[3] - 0.95 * rad[3])  # radial (index) and ulnar (pinky) edges
    top_r = np.concatenate([[r_edge[0]], kr, [r_edge[1]]])
    top_u = np.concatenate([[ku[0] - 0.6 * rad[0]], ku, [ku[3] - 0.6 * rad[3]]])
    top_p = np.concatenate([[kp[0]], kp, [kp[3]]])
    order = np.argsort(top_r)
    top_r, top_u, top_p = top_r[order], top_u[order], top_p[order]

    half_width_top = 0.5 * (r_edge[0] - r_edge[1])
    centre_top = 0.5 * (r_edge[0] + r_edge[1])
    # (v, half width, half depth, centre r): v < 0 is the forearm below the wrist
    forearm = 0.032 * length_scale
    sections = [
        (-1.0, 0.026, 0.019, 0.0),
        (-0.45, 0.027, 0.018, 0.0),
        (0.0, 0.028 * width_scale, 0.018, 0.0),
        (0.18, 0.034 * width_scale, 0.0165, 0.0035 * width_scale),
        (0.4, 0.038 * width_scale, 0.0150, 0.0050 * width_scale),
        (0.62, 0.9 * half_width_top + 0.1 * 0.038 * width_scale, 0.0138, 0.6 * centre_top + 0.002),
        (0.82, half_width_top, 0.0128, centre_top),
        (0.94, half_width_top, 0.0122, centre_top),
        (1.0, half_width_top * 0.97, 0.0110, centre_top),
    ]
    phi = 2 * np.pi * np.arange(_PALM_RING) / _PALM_RING
    c, s = np.cos(phi), np.sin(phi)
    ex = 0.6  # superellipse exponent on |cos|, |sin| < 1: a rounded rectangle
    fr, fp = np.sign(c) * np.abs(c) ** ex, np.sign(s) * np.abs(s) ** ex
    rings = []
    for v, hw, hd, cr in sections:
        r = cr + hw * fr
        p = np.full_like(r, 0.0) + hd * thick_scale * fp
        if v < 0:
            u = np.full_like(r, v * forearm)
        else:
            u = v * np.interp(r, top_r, top_u)
            p = p + v * np.interp(r, top_r, top_p)
        rings.append(r[:, None] * R + u[:, None] * U + p[:, None] * P)
    n_rings = len(rings)
    verts = np.concatenate(rings)
    bottom_c = verts[:_PALM_RING].mean(0)
    top_c = verts[-_PALM_RING:].mean(0)
    verts = np.concatenate([verts, bottom_c[None], top_c[None]])
    faces = _ring_faces(n_rings, _PALM_RING)
    faces += _fan(n_rings * _PALM_RING, list(range(_PALM_RING)))
    faces += _fan(n_rings * _PALM_RING + 1, list(range((n_rings - 1) * _PALM_RING, n_rings * _PALM_RING)), top=True)
    weights = np.zeros((len(verts), 16))
    weights[:, 0] = 1.0
    start = mesh.add(verts, faces, weights)
    wrist_ring = [i for i, sec in enumerate(sections) if sec[0] == 0.0][0]
    mesh.rings[0] = start + wrist_ring * _PALM_RING + np.arange(_PALM_RING)


def thumb_rest_direction() -> np.ndarray:
    """Unit rest direction of the thumb (the same for all three thumb bones)."""
    a, b = np.deg2rad(THUMB_REST_IN_PLANE_DEG), np.deg2rad(THUMB_REST_OUT_DEG)
    return np.cos(b) * (np.cos(a) * U + np.sin(a) * R) + np.sin(b) * P


def build_mesh(shape: HandShape | None = None, params=None) -> dict[str, np.ndarray]:
    """Generate the rest mesh for ``shape`` and shape parameters ``params`` ``(5,)`` (see the
    module docstring). Returns ``vertices`` ``(V, 3)``, ``faces`` ``(F, 3)``, ``weights``
    ``(V, 16)``, ``J_regressor`` ``(16, V)``, ``tip_ids`` ``(5,)``, ``joints`` ``(16, 3)``."""
    shape = shape or HandShape.default()
    p = np.zeros(len(_SHAPE_STEP)) if params is None else np.asarray(params, dtype=float)
    step = np.array(list(_SHAPE_STEP.values()))
    finger_l, thumb_l, palm_l, palm_w, thick = 1.0 + p * step
    # knuckles: scale the up (U) and radial (R) coordinates about the wrist
    def stretch(x):
        return (x @ R) * palm_w * R + (x @ U) * palm_l * U + (x @ P) * P

    mcp = np.array([stretch(m) for m in shape.mcp])
    cmc = stretch(shape.thumb_cmc)
    radii = {f: tuple(thick * r for r in rr) for f, rr in _RADII.items()}
    mesh = _Mesh()
    _palm(mesh, mcp, radii, palm_w, thick, palm_l)
    for i, finger in enumerate(LONG_FINGERS):
        t = np.cos(shape.splay[i]) * U + np.sin(shape.splay[i]) * R
        _tube(mesh, mcp[i], t, P, finger_l * shape.phalanges[i], radii[finger], _CHAIN[finger], _DEPTH_RATIO.get(finger, 0.85), finger)
    _tube(mesh, cmc, thumb_rest_direction(), P, thumb_l * shape.thumb, radii["thumb"], _CHAIN["thumb"], _DEPTH_RATIO["thumb"], "thumb")

    vertices = np.concatenate(mesh.v)
    J_regressor = np.zeros((16, len(vertices)))
    for j, ids in mesh.rings.items():
        J_regressor[j, ids] = 1.0 / len(ids)
    return {
        "vertices": vertices,
        "faces": np.concatenate(mesh.f).astype(np.int64),
        "weights": np.concatenate(mesh.w),
        "J_regressor": J_regressor,
        "tip_ids": np.array([mesh.tips[f] for f in _TIP_ORDER]),
        "joints": J_regressor @ vertices,
    }


class BuiltinHand(HandModel):
    """The built-in hand (see the module docstring); ``shape`` sets its bones (default: the
    generator's reference adult hand), ``side='right'`` mirrors it (x -> -x)."""

    def __init__(self, shape: HandShape | None = None, side: str = "left", dtype=torch.float32):
        rest = build_mesh(shape)
        n_shape = len(_SHAPE_STEP)
        shapedirs = np.zeros(rest["vertices"].shape + (NUM_BETAS,))
        for k in range(n_shape):
            e = np.zeros(n_shape)
            e[k] = 1.0
            shapedirs[..., k] = build_mesh(shape, e)["vertices"] - rest["vertices"]
        v, faces = rest["vertices"], rest["faces"]
        if side == "right":
            flip = np.array([-1.0, 1.0, 1.0])
            v, shapedirs, faces = v * flip, shapedirs * flip[:, None], faces[:, [0, 2, 1]]
        super().__init__("builtin", side, v, shapedirs, None, rest["J_regressor"], rest["weights"], faces,
                         rest["tip_ids"], dtype=dtype)
