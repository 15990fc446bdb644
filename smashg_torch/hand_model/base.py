"""The hand model module: buffers plus calls to the pure functions in :mod:`.lbs`."""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..errors import ConfigError
from ..layout import CANONICAL_FROM_MANO21
from .anatomy import LIMITS_DEG, MANO_PARENTS, NUM_JOINTS, anatomical_frames
from .lbs import batch_rodrigues, blend_shapes, forward_kinematics, lbs, pose_features, skin

NUM_BETAS = 10


class HandModelError(ConfigError):
    """A hand model is unknown, missing or malformed."""


class HandModel(nn.Module):
    """A skinned hand with MANO's 16-joint tree and 5 fingertip vertices.

    Buffers: ``v_template`` ``(V, 3)``, ``shapedirs`` ``(V, 3, L)``, ``posedirs``
    ``(135, 3 V)`` (or absent), ``J_regressor`` ``(16, V)``, ``lbs_weights`` ``(V, 16)``,
    ``tip_ids`` ``(5,)`` (thumb, index, middle, ring, pinky), ``joint_frames`` ``(16, 3, 3)``
    and ``limits`` ``(16, 3, 2)`` radians (:mod:`.anatomy`). ``faces`` ``(F, 3)`` int64 numpy.

    Output: ``scale * X + transl`` where ``X`` is the skinned model with the global orientation
    applied about the rest wrist joint (as MANO does). Keypoints are in the canonical 21-point
    layout (:mod:`smashg_torch.layout`).
    """

    def __init__(self, name: str, side: str, v_template, shapedirs, posedirs, J_regressor, lbs_weights, faces,
                 tip_ids, hands_components=None, hands_mean=None, use_pca: bool = False, num_pca_comps: int = 6,
                 flat_hand_mean: bool = True, dtype=torch.float32):
        super().__init__()
        if side not in ("left", "right"):
            raise HandModelError(f"side must be 'left' or 'right', got {side!r}")
        self.name, self.side = name, side
        self.faces = np.asarray(faces, dtype=np.int64)
        self.parents = list(MANO_PARENTS)
        f = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64), dtype=dtype)  # noqa: E731
        self.register_buffer("v_template", f(v_template))
        self.register_buffer("shapedirs", f(shapedirs))
        self.register_buffer("posedirs", None if posedirs is None else f(posedirs))
        self.register_buffer("J_regressor", f(J_regressor))
        self.register_buffer("lbs_weights", f(lbs_weights))
        self.register_buffer("tip_ids", torch.as_tensor(np.asarray(tip_ids, dtype=np.int64)))
        self.use_pca, self.flat_hand_mean = bool(use_pca), bool(flat_hand_mean)
        if hands_components is not None:
            self.register_buffer("hands_components", f(hands_components))
            self.register_buffer("hands_mean", f(hands_mean))
        else:
            self.hands_components = self.hands_mean = None
            if use_pca:
                raise HandModelError(f"hand model {name!r} has no PCA pose components")
        if use_pca and not 1 <= num_pca_comps <= self.hands_components.shape[0]:
            raise HandModelError(f"num_pca_comps must be in 1..{self.hands_components.shape[0]}, got {num_pca_comps}")
        self.num_pca_comps = int(num_pca_comps)
        with torch.no_grad():
            rest = self._rest_points21(torch.zeros(1, self.num_betas, dtype=dtype))[0].double().numpy()
        self.register_buffer("joint_frames", torch.as_tensor(anatomical_frames(rest, side), dtype=dtype))
        self.register_buffer("limits", torch.as_tensor(np.deg2rad(LIMITS_DEG), dtype=dtype))

    # --- sizes -----------------------------------------------------------------------------
    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[0])

    @property
    def num_betas(self) -> int:
        return int(self.shapedirs.shape[-1])

    @property
    def num_joints(self) -> int:
        return NUM_JOINTS

    @property
    def dtype(self) -> torch.dtype:
        return self.v_template.dtype

    @property
    def device(self) -> torch.device:
        return self.v_template.device

    def extra_repr(self) -> str:
        return f"name={self.name!r}, side={self.side!r}, vertices={self.num_vertices}, faces={len(self.faces)}, betas={self.num_betas}"

    # --- inputs ----------------------------------------------------------------------------
    def _t(self, x, B: int | None = None, width: int | None = None, name: str = "") -> torch.Tensor:
        t = torch.as_tensor(x, dtype=self.dtype, device=self.device)
        if width is not None and (t.ndim != 2 or t.shape[1] != width or (B is not None and t.shape[0] not in (1, B))):
            raise ValueError(f"{self.name}: {name} must have shape (B, {width}), got {tuple(t.shape)}")
        return t

    def full_hand_pose(self, hand_pose) -> torch.Tensor:
        """``(B, 45)`` axis-angle, or ``(B, num_pca_comps)`` PCA coefficients when ``use_pca``,
        -> the ``(B, 45)`` absolute finger pose (adds ``hands_mean`` unless ``flat_hand_mean``)."""
        hand_pose = torch.as_tensor(hand_pose, dtype=self.dtype, device=self.device)
        if self.use_pca:
            if hand_pose.ndim != 2 or hand_pose.shape[1] != self.num_pca_comps:
                raise ValueError(f"{self.name}: PCA hand_pose must be (B, {self.num_pca_comps}), got {tuple(hand_pose.shape)}")
            hand_pose = hand_pose @ self.hands_components[: self.num_pca_comps]  # (B, n) @ (n, 45); rows are components
        elif hand_pose.ndim != 2 or hand_pose.shape[1] != 3 * (NUM_JOINTS - 1):
            raise ValueError(f"{self.name}: hand_pose must be (B, 45), got {tuple(hand_pose.shape)}")
        if not self.flat_hand_mean and self.hands_mean is not None:
            hand_pose = hand_pose + self.hands_mean
        return hand_pose

    def _betas(self, betas, B: int) -> torch.Tensor:
        if betas is None:
            return torch.zeros(B, self.num_betas, dtype=self.dtype, device=self.device)
        betas = torch.as_tensor(betas, dtype=self.dtype, device=self.device)
        if betas.ndim == 1:
            betas = betas[None]
        if betas.shape[1] > self.num_betas:
            raise ValueError(f"{self.name}: betas has {betas.shape[1]} coefficients, the model {self.num_betas}")
        if betas.shape[1] < self.num_betas:
            betas = torch.nn.functional.pad(betas, (0, self.num_betas - betas.shape[1]))
        return betas.expand(B, -1)

    # --- forward ---------------------------------------------------------------------------
    def forward(self, global_orient, hand_pose, betas=None, scale=None, transl=None):
        """global_orient ``(B, 3)``, hand_pose ``(B, 45)`` (or PCA ``(B, n)``), betas ``(B, L)``
        or None, scale ``(B,)`` or None, transl ``(B, 3)`` or None -> ``vertices`` ``(B, V, 3)``,
        ``keypoints`` ``(B, 21, 3)`` (canonical layout), metres."""
        global_orient = self._t(global_orient)
        B = global_orient.shape[0]
        global_orient = self._t(global_orient, B, 3, "global_orient")
        pose = torch.cat([global_orient, self.full_hand_pose(hand_pose).expand(B, -1)], dim=1)
        b = self._betas(betas, B)
        vertices, joints = lbs(b, pose, self.v_template, self.shapedirs, self.posedirs, self.J_regressor,
                               self.parents, self.lbs_weights)
        keypoints = torch.cat([joints, vertices[:, self.tip_ids]], dim=1)[:, CANONICAL_FROM_MANO21]
        return self._place(vertices, scale, transl), self._place(keypoints, scale, transl)

    def _place(self, x: torch.Tensor, scale, transl) -> torch.Tensor:
        if scale is not None:
            x = x * torch.as_tensor(scale, dtype=self.dtype, device=self.device).reshape(-1, 1, 1)
        if transl is not None:
            x = x + self._t(transl, x.shape[0], 3, "transl")[:, None, :]
        return x

    def rest_joints(self, betas) -> torch.Tensor:
        """``(B, L)`` -> rest joints ``(B, 16, 3)`` (the regressor applied to the shaped template)."""
        J_template = self.J_regressor @ self.v_template
        J_dirs = torch.einsum("jv,vkl->jkl", self.J_regressor, self.shapedirs)
        return J_template + blend_shapes(betas, J_dirs)

    def posed_keypoints(self, rot_mats: torch.Tensor, betas: torch.Tensor | None = None, return_rotations: bool = False):
        """The IK's fast path: rotation matrices ``(B, 16, 3, 3)`` (global orientation first) ->
        keypoints ``(B, 21, 3)`` (canonical, unit scale, no translation); skins the 5 tip vertices
        only. ``betas`` ``(1, L)`` (shared) or ``(B, L)``. With ``return_rotations`` also the
        joints' global rotations ``(B, 16, 3, 3)``."""
        B = rot_mats.shape[0]
        b = self._betas(betas, 1 if betas is None or np.shape(betas)[0] == 1 else B)
        J = self.rest_joints(b).expand(B, -1, -1)
        tips = (self.v_template[self.tip_ids] + blend_shapes(b, self.shapedirs[self.tip_ids])).expand(B, -1, -1)
        if self.posedirs is not None:
            cols = (3 * self.tip_ids[:, None] + torch.arange(3, device=self.device)).reshape(-1)
            tips = tips + (pose_features(rot_mats) @ self.posedirs[:, cols]).reshape(B, -1, 3)
        posed, rotations, translations = forward_kinematics(rot_mats, J, self.parents)
        tips = skin(tips, self.lbs_weights[self.tip_ids], rotations, translations)
        keypoints = torch.cat([posed, tips], dim=1)[:, CANONICAL_FROM_MANO21]
        return (keypoints, rotations) if return_rotations else keypoints

    def _rest_points21(self, betas: torch.Tensor) -> torch.Tensor:
        """Rest keypoints ``(B, 21, 3)`` in MANO-21 order (16 joints, then the tips)."""
        J = self.rest_joints(betas)
        tips = self.v_template[self.tip_ids] + blend_shapes(betas, self.shapedirs[self.tip_ids])
        return torch.cat([J, tips], dim=1)

    def rest_keypoints(self, betas=None) -> torch.Tensor:
        """Rest-pose keypoints ``(B, 21, 3)`` in the canonical layout (``B = 1`` for no betas)."""
        rows = 1 if betas is None or np.ndim(betas) < 2 else np.shape(betas)[0]
        return self._rest_points21(self._betas(betas, rows))[:, CANONICAL_FROM_MANO21]

    def rot_mats(self, global_orient, hand_pose) -> torch.Tensor:
        """``(B, 3)``, ``(B, 45)`` -> ``(B, 16, 3, 3)`` local rotations."""
        pose = torch.cat([self._t(global_orient), self.full_hand_pose(hand_pose)], dim=1)
        return batch_rodrigues(pose.reshape(pose.shape[0], -1, 3))

    def describe(self) -> dict:
        """What it takes to rebuild this model (stored in POSES.npz meta)."""
        return {"hand_model": self.name, "side": self.side, "flat_hand_mean": self.flat_hand_mean}

