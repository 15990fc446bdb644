"""Linear blend skinning as a handful of pure functions on tensors.

Conventions (shared by every hand model here):

- a pose is one axis-angle vector per joint, ``(B, J, 3)`` or flattened ``(B, 3 J)``; joint ``j``'s
  rotation is relative to its parent and its axes are those of the rest pose (all rest
  orientations are the identity), so ``G_j = G_parent(j) R_j``;
- rotations act on column vectors: ``x' = R x``;
- ``parents`` ``(J,)`` lists each joint's parent, ``-1`` for the root (joint 0), and every joint
  comes after its parent.

The recipe of :func:`lbs`: (1) add the shape blend shapes to the template, (2) regress the rest
joints from the shaped vertices, (3) add the pose blend shapes, (4) chain the rigid transforms
down the kinematic tree, (5) skin every vertex with its blend of joint transforms.
"""
from __future__ import annotations

import torch

_SMALL_ANGLE = 1e-4


def _skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrix ``[v]_x``."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([torch.stack([o, -z, y], -1), torch.stack([z, o, -x], -1), torch.stack([-y, x, o], -1)], -2)


def batch_rodrigues(rot_vecs: torch.Tensor) -> torch.Tensor:
    """Axis-angle ``(N, 3)`` (any leading shape) -> rotation matrices ``(N, 3, 3)``.

    ``R = I + a(θ) K + b(θ) K²`` with ``K = [r]_x`` and ``a = sin θ / θ``, ``b = (1 - cos θ) / θ²``;
    near θ = 0 the Taylor series is used, so the value and its gradient are exact and finite at
    the rest pose (where every IK starts).
    """
    if rot_vecs.shape[-1] != 3:
        raise ValueError(f"batch_rodrigues: expected (..., 3) axis-angle vectors, got shape {tuple(rot_vecs.shape)}")
    theta2 = (rot_vecs * rot_vecs).sum(-1)
    small = theta2 < _SMALL_ANGLE**2
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    safe = safe2.sqrt()
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(safe) / safe)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(safe)) / safe2)
    K = _skew(rot_vecs)
    eye = torch.eye(3, dtype=rot_vecs.dtype, device=rot_vecs.device).expand(K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def left_jacobian(rot_vecs: torch.Tensor) -> torch.Tensor:
    """Left Jacobian of SO(3), ``(..., 3)`` -> ``(..., 3, 3)``: ``exp(ω + dω) ≈ exp(J_l(ω) dω) exp(ω)``,
    ``J_l = I + (1 - cos θ)/θ² K + (θ - sin θ)/θ³ K²`` (series near θ = 0)."""
    theta2 = (rot_vecs * rot_vecs).sum(-1)
    small = theta2 < _SMALL_ANGLE**2
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    safe = safe2.sqrt()
    a = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(safe)) / safe2)
    b = torch.where(small, 1.0 / 6.0 - theta2 / 120.0, (safe - torch.sin(safe)) / (safe2 * safe))
    K = _skew(rot_vecs)
    eye = torch.eye(3, dtype=rot_vecs.dtype, device=rot_vecs.device).expand(K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def blend_shapes(betas: torch.Tensor, shape_disps: torch.Tensor) -> torch.Tensor:
    """Shape offsets: ``betas`` ``(B, L)``, ``shape_disps`` ``(V, 3, L)`` -> ``(B, V, 3)``."""
    return torch.einsum("bl,vkl->bvk", betas, shape_disps)  # b batch, l coefficient, v vertex, k xyz


def vertices2joints(J_regressor: torch.Tensor, vertices: torch.Tensor) -> torch.Tensor:
    """Joints as fixed blends of vertices: ``J_regressor`` ``(J, V)``, ``vertices`` ``(B, V, 3)`` -> ``(B, J, 3)``."""
    return torch.einsum("jv,bvk->bjk", J_regressor, vertices)


def tree_levels(parents) -> list[list[int]]:
    """Joints grouped by depth in the tree (root first), so one level is one batched step."""
    parents = [int(p) for p in parents]
    depth = []
    for j, p in enumerate(parents):
        if j == 0:
            if p != -1:
                raise ValueError(f"parents: joint 0 must be the root (parent -1), got {p}")
            depth.append(0)
        elif not 0 <= p < j:
            raise ValueError(f"parents: joint {j} has parent {p}; every joint must follow its parent")
        else:
            depth.append(depth[p] + 1)
    return [[j for j, d in enumerate(depth) if d == level] for level in range(max(depth) + 1)]


def forward_kinematics(rot_mats: torch.Tensor, joints: torch.Tensor, parents) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Chain local rotations down the tree.

    rot_mats ``(B, J, 3, 3)`` local rotations; joints ``(B, J, 3)`` rest joint positions;
    parents ``(J,)``. Returns ``posed_joints`` ``(B, J, 3)``, and the skinning transform of each
    joint as ``rotations`` ``(B, J, 3, 3)`` (the global rotation ``G_j``) and ``translations``
    ``(B, J, 3)``, such that a rest point ``x`` rigidly attached to joint ``j`` goes to
    ``G_j x + translations_j`` (= ``G_j (x - J_j) + posed_j``).
    """
    B, J = rot_mats.shape[:2]
    if rot_mats.shape[-2:] != (3, 3) or joints.shape != (B, J, 3) or len(parents) != J:
        raise ValueError(f"forward_kinematics: rot_mats (B, J, 3, 3), joints (B, J, 3), parents (J,); got "
                         f"{tuple(rot_mats.shape)}, {tuple(joints.shape)}, {len(parents)}")
    levels = tree_levels(parents)
    G_parts, p_parts, order = [rot_mats[:, :1]], [joints[:, :1]], [0]
    slot = {0: 0}  # joint -> position in the concatenation built so far
    G_all, p_all = G_parts[0], p_parts[0]
    for level in levels[1:]:
        idx = torch.as_tensor(level, device=joints.device)
        par = [int(parents[j]) for j in level]
        par_slot = torch.as_tensor([slot[p] for p in par], device=joints.device)
        G_par = G_all.index_select(1, par_slot)  # (B, n, 3, 3)
        offset = joints.index_select(1, idx) - joints.index_select(1, torch.as_tensor(par, device=joints.device))
        G = G_par @ rot_mats.index_select(1, idx)
        p = p_all.index_select(1, par_slot) + (G_par @ offset[..., None])[..., 0]
        for j in level:
            slot[j] = len(order)
            order.append(j)
        G_all, p_all = torch.cat([G_all, G], 1), torch.cat([p_all, p], 1)
    back = torch.as_tensor([slot[j] for j in range(J)], device=joints.device)
    G_all, posed = G_all.index_select(1, back), p_all.index_select(1, back)
    translations = posed - (G_all @ joints[..., None])[..., 0]
    return posed, G_all, translations


def skin(vertices: torch.Tensor, weights: torch.Tensor, rotations: torch.Tensor, translations: torch.Tensor) -> torch.Tensor:
    """Blend the joint transforms per vertex and apply them.

    vertices ``(B, V, 3)`` rest (shaped and pose-corrected) vertices; weights ``(V, J)``, rows
    summing to 1; rotations ``(B, J, 3, 3)`` and translations ``(B, J, 3)`` from
    :func:`forward_kinematics`. Returns ``(B, V, 3)``.
    """
    A = torch.einsum("vj,bjkl->bvkl", weights, rotations)  # blended (not orthonormal) 3x3 per vertex
    t = torch.einsum("vj,bjk->bvk", weights, translations)
    return (A @ vertices[..., None])[..., 0] + t


def pose_features(rot_mats: torch.Tensor) -> torch.Tensor:
    """Pose blend-shape input: ``(B, J, 3, 3)`` -> ``(B, 9 (J - 1))``, ``R_j - I`` of the non-root joints, row-major."""
    eye = torch.eye(3, dtype=rot_mats.dtype, device=rot_mats.device)
    return (rot_mats[:, 1:] - eye).reshape(rot_mats.shape[0], -1)


def lbs(betas: torch.Tensor, pose: torch.Tensor, v_template: torch.Tensor, shapedirs: torch.Tensor,
        posedirs: torch.Tensor | None, J_regressor: torch.Tensor, parents, lbs_weights: torch.Tensor,
        pose2rot: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Shape, pose and skin a template mesh.

    betas ``(B, L)`` shape coefficients; pose ``(B, 3 J)`` axis-angle (or ``(B, J, 3, 3)``
    rotation matrices when ``pose2rot`` is False); v_template ``(V, 3)``; shapedirs ``(V, 3, L)``;
    posedirs ``(9 (J - 1), 3 V)`` or None (no pose blend shapes); J_regressor ``(J, V)``;
    parents ``(J,)``; lbs_weights ``(V, J)``.

    Returns ``vertices`` ``(B, V, 3)`` and ``joints`` ``(B, J, 3)`` (posed joint positions).
    """
    B = betas.shape[0]
    # 1. shape blend shapes
    v_shaped = v_template + blend_shapes(betas, shapedirs)
    # 2. rest joints from the shaped mesh
    J = vertices2joints(J_regressor, v_shaped)
    # 3. pose blend shapes
    rot_mats = batch_rodrigues(pose.reshape(B, -1, 3)) if pose2rot else pose
    if rot_mats.shape[1] != J.shape[1]:
        raise ValueError(f"lbs: pose has {rot_mats.shape[1]} joints, the regressor gives {J.shape[1]}")
    v_posed = v_shaped
    if posedirs is not None:
        v_posed = v_shaped + (pose_features(rot_mats) @ posedirs).reshape(B, -1, 3)
    # 4. rigid transforms down the tree
    posed_joints, rotations, translations = forward_kinematics(rot_mats, J, parents)
    # 5. skin
    return skin(v_posed, lbs_weights, rotations, translations), posed_joints
