"""The POSES file: a hand model's pose fitted to every frame of a clip (what the IK writes).

``POSES.npz`` holds ``global_orient`` (T, 3) and ``hand_pose`` (T, 45) axis-angle (the model's
convention; MANO with ``flat_hand_mean``), ``betas`` (10,), ``scale`` (T,), ``transl`` (T, 3)
metres, ``residual`` (T,) metres (NaN where not fitted), ``mask`` (T,) the frames that were
fitted, ``target_keypoints`` (T, 21, 3) and ``meta`` (a JSON string: ``format``
``"smashg-poses"``, ``version``, hand model, side, mano_dir, source, settings, the frames left
out). :func:`is_poses` recognises one among other .npz files by that format marker.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from ..errors import DatasetError
from ..fileio import atomic_write, read_npz
from . import HandModel, load_hand_model

FORMAT_NAME = "smashg-poses"
FORMAT_VERSION = 1
POSE_ARRAYS = ("global_orient", "hand_pose", "betas", "scale", "transl", "residual", "mask", "target_keypoints")


def parse_meta(value) -> dict:
    """A POSES (or clip) ``meta`` array, string or dict -> dict; ``{}`` if it is not a JSON object."""
    if isinstance(value, dict):
        return value
    try:
        meta = json.loads(str(value))
    except (TypeError, ValueError):
        return {}
    return meta if isinstance(meta, dict) else {}


def is_poses(arrays: dict) -> bool:
    """True if the arrays of an .npz file are a POSES file: its meta names the format (files
    without the marker count when they hold the pose arrays ``global_orient`` and ``hand_pose``)."""
    if parse_meta(arrays.get("meta")).get("format") == FORMAT_NAME:
        return True
    return {"global_orient", "hand_pose"} <= set(arrays)


def save_poses(path, poses: dict) -> Path:
    """Write the POSES arrays and ``meta`` to exactly ``path`` (an .npz archive, whatever the
    name ends with) atomically: under a temporary name beside it, then renamed."""
    arrays = {k: np.asarray(poses[k]) for k in POSE_ARRAYS}
    arrays["meta"] = np.array(poses["meta"] if isinstance(poses["meta"], str) else json.dumps(poses["meta"]))

    def write(tmp):
        # through an open file: np.savez given a name without ".npz" would add the suffix and
        # write another file, leaving ``tmp`` empty
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    return atomic_write(path, write)


def poses_from_arrays(arrays: dict, path) -> dict:
    """The arrays of a POSES file (already read from ``path``) -> POSES dict, ``meta`` a dict."""
    poses = dict(arrays)
    missing = [k for k in POSE_ARRAYS + ("meta",) if k not in poses]
    if missing:
        raise DatasetError(f"{path}: missing array(s) {', '.join(missing)}")
    try:
        poses["meta"] = json.loads(str(poses["meta"]))
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: 'meta' is not valid JSON ({exc})") from None
    return poses


def load_poses(path) -> dict:
    """Read a POSES.npz -> dict of numpy arrays; ``meta`` becomes a dict."""
    path = Path(path)
    return poses_from_arrays(read_npz(path, "poses"), path)


def model_for_poses(poses: dict, device="cpu", mano_dir=None) -> HandModel:
    """The hand model that ``poses`` were fitted with (from its meta); ``mano_dir`` overrides the stored folder."""
    meta = poses["meta"] if isinstance(poses["meta"], dict) else json.loads(str(poses["meta"]))
    name = meta.get("hand_model", "builtin")
    options = {}
    if name == "mano":
        model_meta = meta.get("model", {})
        options = {"flat_hand_mean": model_meta.get("flat_hand_mean", True), "fix_shapedirs": model_meta.get("fix_shapedirs", True)}
    return load_hand_model(name, mano_dir=mano_dir or meta.get("mano_dir"), side=meta.get("side", "left"), device=device, **options)


def poses_to_mesh(poses: dict, device="cpu", hand: HandModel | None = None, chunk: int = 256):
    """POSES dict (from :func:`load_poses` or :func:`~smashg_torch.hand_model.ik.fit_keypoints`)
    -> ``vertices`` (T, V, 3) float32 numpy, ``faces`` (F, 3) int64, ``keypoints`` (T, 21, 3)
    float32, metres."""
    model = hand or model_for_poses(poses, device)
    T = len(poses["scale"])
    verts, kps = [], []
    with torch.no_grad():
        for a in range(0, T, chunk):
            sl = slice(a, a + chunk)
            n = len(poses["scale"][sl])
            v, k = model(poses["global_orient"][sl], poses["hand_pose"][sl], np.tile(poses["betas"], (n, 1)),
                         poses["scale"][sl], poses["transl"][sl])
            verts.append(v.float().cpu().numpy())
            kps.append(k.float().cpu().numpy())
    return np.concatenate(verts), model.faces, np.concatenate(kps)
