"""Skinned hand models with MANO's 16-joint tree and 5 fingertip vertices, and the fit of them to keypoints.

In: hand keypoints ``(T, 21, 3)`` (a clip, a dataset folder's clip, a rollout's trajectory:
:mod:`.inputs` reads any of them), a model name and, for MANO, the user's model files.
Out: fitted poses (the POSES arrays and file, :mod:`.poses`), meshes and keypoints posed by a model.

- ``builtin`` (default): an open hand mesh generated in code (:mod:`.builtin`), a LEFT hand in
  the camera convention of the synthetic generator; no licence needed.
- ``mano``: the user's licensed MANO_LEFT.pkl / MANO_RIGHT.pkl (:mod:`.mano`), read without chumpy.

Both are :class:`HandModel` modules: ``model(global_orient (B, 3), hand_pose (B, 45), betas (B, 10),
scale (B,), transl (B, 3)) -> (vertices (B, V, 3), keypoints (B, 21, 3))``, metres, keypoints in
the canonical layout of :mod:`smashg_torch.layout`. The geometry lives in pure functions
(:mod:`.lbs`); joint axes and limits in :mod:`.anatomy`; the batched inverse kinematics in
:mod:`.ik` (imported on demand: ``from smashg_torch.hand_model.ik import fit_keypoints``).
"""
from __future__ import annotations

import torch

from .anatomy import LIMITS_DEG, anatomical_frames, angles_to_pose, limit_violation, pose_to_angles
from .base import NUM_BETAS, HandModel, HandModelError
from .lbs import batch_rodrigues, blend_shapes, forward_kinematics, lbs, skin, vertices2joints

from ..options import HAND_MODELS  # noqa: E402,F401  (defined with the command-line options)


def load_hand_model(name: str = "builtin", mano_dir=None, side: str = "left", device="cpu", dtype=torch.float32,
                    **options) -> HandModel:
    """A hand model by name on ``device``.

    ``name``: ``builtin`` | ``mano``; ``mano_dir``: folder with MANO_LEFT.pkl / MANO_RIGHT.pkl
    (or one .pkl), needed for ``mano``; ``side``: ``left`` | ``right``. ``options`` go to the
    model: ``shape`` (a :class:`~smashg_torch.data.synthetic.HandShape`) for builtin;
    ``use_pca``, ``num_pca_comps``, ``flat_hand_mean``, ``fix_shapedirs``, ``cache_dir`` for mano.
    Raises :class:`HandModelError` (a user error) for an unknown name or a missing/bad file.
    """
    if side not in ("left", "right"):
        raise HandModelError(f"side must be 'left' or 'right', got {side!r}")
    if name == "builtin":
        from .builtin import BuiltinHand

        unknown = set(options) - {"shape"}
        if unknown:
            raise HandModelError(f"builtin hand model: unknown option(s) {sorted(unknown)}")
        model = BuiltinHand(side=side, dtype=dtype, **options)
    elif name == "mano":
        from .mano import MANO

        model = MANO(mano_dir, side=side, dtype=dtype, **options)
    else:
        raise HandModelError(f"unknown hand model {name!r}; known: {', '.join(HAND_MODELS)}")
    try:
        return model.to(device)
    except (RuntimeError, AssertionError) as exc:
        raise HandModelError(f"cannot use device {device!r}: {exc}") from None


__all__ = [
    "HAND_MODELS",
    "LIMITS_DEG",
    "NUM_BETAS",
    "HandModel",
    "HandModelError",
    "anatomical_frames",
    "angles_to_pose",
    "batch_rodrigues",
    "blend_shapes",
    "forward_kinematics",
    "lbs",
    "limit_violation",
    "load_hand_model",
    "pose_to_angles",
    "skin",
    "vertices2joints",
]
