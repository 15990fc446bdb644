"""One reader that decides what an input path is, for the commands that take hand keypoints or
fitted poses (``ik``, ``render``): :func:`read_input`.

- a dataset folder (with its ``dataset.json``) and a clip name: that clip;
- an output folder of ``python -m smashg_torch.rollout`` (a dataset in its ``trajectories/``)
  and a clip name: that clip;
- an .npz file whose ``meta`` names the POSES format (:mod:`.poses`): the fitted poses;
- any other .npz file: a clip file (:func:`smashg_torch.data.dataset.load_clip`).

Clips must hold hand keypoints, not states. Every problem is a :class:`DatasetError` naming the
path (a user error).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from ..data.dataset import MANIFEST, Clip, load_clip, load_dataset
from ..errors import DatasetError
from ..fileio import read_npz
from .poses import is_poses, parse_meta, poses_from_arrays

ROLLOUT_DATASET = "trajectories"  # where a rollout output folder keeps its dataset


@dataclass
class Input:
    """What :func:`read_input` found: ``kind`` ``"clip"`` (``clip`` set) or ``"poses"``
    (``poses`` set, ``meta`` a dict); ``name`` the clip's name or the POSES file's stem;
    ``source`` the file read; ``fps`` the clip's frame rate, the one in the poses' meta, or None."""

    kind: str
    name: str
    source: str
    fps: float | None = None
    clip: Clip | None = None
    poses: dict | None = None


def short_list(items) -> str:
    """Up to 12 items, comma-separated, then how many there are in all."""
    items = list(items)
    if len(items) > 12:
        return ", ".join(map(str, items[:12])) + f", ... ({len(items)} in all)"
    return ", ".join(map(str, items))


def read_input(path, clip_name: str | None = None, *, poses: bool = True) -> Input:
    """Read ``path`` (see the module docstring); ``clip_name`` picks the clip of a folder.
    ``poses=False``: only keypoints will do, a POSES file is refused."""
    path = Path(path)
    what = "clip or POSES" if poses else "clip"
    if not path.exists():
        raise DatasetError(f"{path}: {what} file not found")
    if path.is_dir():
        return _read_folder(path, clip_name)
    if clip_name is not None:
        raise DatasetError(f"--clip is only for a dataset folder (or a rollout output); {path} is a file")
    arrays = read_npz(path, what)
    if is_poses(arrays):
        if not poses:
            raise DatasetError(f"{path}: is a POSES file (fitted poses), not a clip of keypoints")
        fps = parse_meta(arrays.get("meta")).get("fps")
        return Input("poses", path.stem, str(path), float(fps) if fps else None, poses=poses_from_arrays(arrays, path))
    return _hand_clip(load_clip(path), str(path))


def _read_folder(path: Path, clip_name: str | None) -> Input:
    root = path
    if not (root / MANIFEST).exists() and (root / ROLLOUT_DATASET / MANIFEST).exists():
        root = root / ROLLOUT_DATASET
    if not (root / MANIFEST).exists():
        raise DatasetError(f"{path}: a folder but not a dataset (no {MANIFEST}) nor a rollout output")
    dataset = load_dataset(root)
    names = [c.name for c in dataset.clips]
    if clip_name is None:
        raise DatasetError(f"{path}: a dataset folder needs --clip NAME (one of {short_list(names)})")
    if clip_name not in names:
        raise DatasetError(f"{path}: no clip named {clip_name!r} (clips: {short_list(names)})")
    i = names.index(clip_name)
    entries = json.loads((root / MANIFEST).read_text())["clips"]  # valid: load_dataset read the clips in this order
    return _hand_clip(dataset.clips[i], str(root / entries[i]["file"]))


def _hand_clip(clip: Clip, source: str) -> Input:
    if clip.kind != "hand":
        raise DatasetError(f"{clip.name}: holds states, not hand keypoints; nothing to fit or render")
    return Input("clip", clip.name, source, float(clip.fps), clip=clip)
