"""On-disk dataset format for labeled clips (hand keypoints or generic state trajectories).

A dataset is a folder::

    DIR/dataset.json          manifest (format, version, kind, labels, dim, clips)
    DIR/<label>/<name>.npz    one clip per file, arrays only (loaded with allow_pickle=False)

Labels and clip names become folder and file names, so they are checked
(:func:`smashg_torch.paths.check_name`: letters, digits, ``_ - . +``, no leading ``.``,
at most 128 characters), and every file the manifest names must lie inside DIR
(after following symlinks).

Each clip ``.npz`` holds

- ``keypoints`` ``(T, 21, 3)`` float, metres, canonical layout (:mod:`smashg_torch.layout`)
  -- for ``kind = "hand"`` -- or ``states`` ``(T, D)`` float -- for ``kind = "state"``;
- ``mask`` ``(T,)`` bool, True where the frame is valid (invalid frames may hold NaN);
- ``meta``: a JSON string with ``name``, ``label``, ``fps``, ``handedness``
  (``left`` | ``right`` | ``unknown``) and ``provenance`` (free-form dict);
- optional extra arrays with a leading ``T`` axis (``features``, ``image_keypoints``, ...).

See docs/dataset-format.md for the full description.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import DatasetError
from ..fileio import atomic_write, load_json, read_npz, staged_folder
from ..layout import NUM_KEYPOINTS
from ..paths import check_name, resolve_inside

#: the most frames a clip may hold (the longest rollout the synthesis limits allow: 100,000 steps);
#: checked when a clip is saved and when it is read (its arrays, 50 MB of keypoints at most, are
#: bounded before they are decompressed by fileio.NPZ_MAX_BYTES)
MAX_CLIP_FRAMES = 100_001
FORMAT_NAME = "smashg-dataset"
FORMAT_VERSION = 1
HANDEDNESS = ("left", "right", "unknown")
MANIFEST = "dataset.json"


@dataclass
class Clip:
    """One labeled trajectory.

    Exactly one of ``keypoints`` ``(T, 21, 3)`` and ``states`` ``(T, D)`` is set.
    ``mask`` ``(T,)`` marks valid frames. ``extra`` holds further per-frame arrays.
    """

    name: str
    label: str
    mask: np.ndarray
    keypoints: np.ndarray | None = None
    states: np.ndarray | None = None
    fps: float = 15.0
    handedness: str = "left"
    provenance: dict = field(default_factory=dict)
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def kind(self) -> str:
        return "hand" if self.keypoints is not None else "state"

    @property
    def data(self) -> np.ndarray:
        """The clip's main array: keypoints ``(T, 21, 3)`` or states ``(T, D)``."""
        return self.keypoints if self.keypoints is not None else self.states

    def __len__(self) -> int:
        return int(self.mask.shape[0])

    def validate(self, where: str = "") -> None:
        """Raise :class:`DatasetError` naming ``where`` if the clip is malformed."""
        where = where or self.name
        if (self.keypoints is None) == (self.states is None):
            raise DatasetError(f"{where}: a clip needs exactly one of 'keypoints' or 'states'")
        data = np.asarray(self.data)
        if self.keypoints is not None and (data.ndim != 3 or data.shape[1:] != (NUM_KEYPOINTS, 3)):
            raise DatasetError(f"{where}: keypoints must have shape (T, 21, 3), got {data.shape}")
        if self.states is not None and (data.ndim != 2 or data.shape[1] < 1):
            raise DatasetError(f"{where}: states must have shape (T, D), got {data.shape}")
        if not np.issubdtype(data.dtype, np.floating):
            raise DatasetError(f"{where}: {self.kind} data must be floating point, got {data.dtype}")
        if data.shape[0] > MAX_CLIP_FRAMES:
            raise DatasetError(f"{where}: {data.shape[0]} frames, more than a clip may hold ({MAX_CLIP_FRAMES}); split it")
        mask = np.asarray(self.mask)
        if mask.shape != (data.shape[0],) or mask.dtype != bool:
            raise DatasetError(f"{where}: mask must be bool of shape ({data.shape[0]},), got {mask.dtype} {mask.shape}")
        if data.shape[0] == 0 or not mask.any():
            raise DatasetError(f"{where}: clip is empty (no valid frames)")
        bad = ~np.isfinite(data[mask]).reshape(int(mask.sum()), -1).all(axis=1)
        if bad.any():
            frame = int(np.flatnonzero(mask)[np.flatnonzero(bad)[0]])
            raise DatasetError(f"{where}: NaN or infinite value in valid frame {frame}")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise DatasetError(f"{where}: fps must be positive, got {self.fps}")
        if self.handedness not in HANDEDNESS:
            raise DatasetError(f"{where}: handedness must be one of {HANDEDNESS}, got {self.handedness!r}")
        for key, arr in self.extra.items():
            if np.asarray(arr).shape[:1] != (data.shape[0],):
                raise DatasetError(f"{where}: extra array '{key}' must have {data.shape[0]} frames, got shape {np.shape(arr)}")


@dataclass
class Dataset:
    """A set of labeled clips of one kind (all hand keypoints, or all states of one D)."""

    clips: list[Clip]
    labels: list[str]
    description: str = ""
    root: Path | None = None

    @property
    def kind(self) -> str:
        return self.clips[0].kind if self.clips else "hand"

    @property
    def dim(self) -> int | None:
        """State dimension D for a ``state`` dataset, None for hands."""
        return None if self.kind == "hand" or not self.clips else int(self.clips[0].states.shape[1])

    def by_label(self, label: str) -> list[Clip]:
        return [c for c in self.clips if c.label == label]

    def validate(self) -> None:
        where = str(self.root or "dataset")
        if not self.clips:
            raise DatasetError(f"{where}: has no clips")
        for label in self.labels:
            check_name(label, "label", where)
        for c in self.clips:
            check_name(c.name, "clip name", where)
            check_name(c.label, "label", f"{where}: clip {c.name}")
        kinds = {c.kind for c in self.clips}
        if len(kinds) > 1:
            raise DatasetError(f"{self.root or 'dataset'}: mixes hand and state clips")
        dims = {c.data.shape[1:] for c in self.clips}
        if len(dims) > 1:
            raise DatasetError(f"{self.root or 'dataset'}: clips have different per-frame shapes {sorted(dims)}")
        for c in self.clips:
            if c.label not in self.labels:
                raise DatasetError(f"{c.name}: unknown label {c.label!r} (dataset labels: {', '.join(self.labels)})")


def _clip_arrays(clip: Clip) -> dict[str, np.ndarray]:
    meta = {
        "name": clip.name,
        "label": clip.label,
        "fps": float(clip.fps),
        "handedness": clip.handedness,
        "provenance": clip.provenance,
    }
    arrays = {"mask": np.asarray(clip.mask, dtype=bool), "meta": np.array(json.dumps(meta))}
    arrays["keypoints" if clip.kind == "hand" else "states"] = np.asarray(clip.data)
    for key, arr in clip.extra.items():
        if key in arrays:
            raise DatasetError(f"{clip.name}: extra array name '{key}' is reserved")
        arrays[key] = np.asarray(arr)
    return arrays


def save_clip(clip: Clip, path: str | os.PathLike) -> Path:
    """Write one clip to ``path`` (.npz) atomically."""
    clip.validate()
    arrays = _clip_arrays(clip)
    path = atomic_write(path, lambda tmp: np.savez_compressed(tmp, **arrays))
    return path


def load_clip(path: str | os.PathLike, labels: Iterable[str] | None = None) -> Clip:
    """Read and validate one clip file; ``labels`` (if given) are the allowed labels."""
    path = Path(path)
    arrays = read_npz(path, "clip")
    if "meta" not in arrays or "mask" not in arrays:
        raise DatasetError(f"{path}: clip must contain 'meta' and 'mask' arrays, found {sorted(arrays)}")
    meta = load_json(str(arrays.pop("meta")), f"{path}: 'meta'")
    if not isinstance(meta, dict):
        raise DatasetError(f"{path}: 'meta' must be a JSON object, got {type(meta).__name__}")
    for key in ("label", "fps"):
        if key not in meta:
            raise DatasetError(f"{path}: meta is missing '{key}'")
    fps = meta["fps"]
    if isinstance(fps, bool) or not isinstance(fps, (int, float)):
        raise DatasetError(f"{path}: meta 'fps' must be a number, got {fps!r}")
    if not isinstance(meta.get("provenance", {}), dict):
        raise DatasetError(f"{path}: meta 'provenance' must be a JSON object")
    clip = Clip(
        name=meta.get("name", path.stem),
        label=str(meta["label"]),
        mask=arrays.pop("mask"),
        keypoints=arrays.pop("keypoints", None),
        states=arrays.pop("states", None),
        fps=float(fps),
        handedness=meta.get("handedness", "unknown"),
        provenance=meta.get("provenance", {}),
        extra=arrays,
    )
    if clip.keypoints is not None:
        clip.keypoints = clip.keypoints.astype(np.float64, copy=False) if np.issubdtype(clip.keypoints.dtype, np.floating) else clip.keypoints
    clip.validate(str(path))
    if labels is not None and clip.label not in set(labels):
        raise DatasetError(f"{path}: unknown label {clip.label!r} (dataset labels: {', '.join(labels)})")
    return clip


def save_dataset(dataset: Dataset, root: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write ``dataset`` to folder ``root``: built in a temporary folder, then renamed into place."""
    dataset.validate()
    root = Path(root)
    if root.exists() and not overwrite:
        raise DatasetError(f"{root}: already exists (pass overwrite=True to replace it)")
    # staged whole: an existing dataset is renamed aside before the new one is renamed in,
    # and only then removed, so an interrupt leaves either the old dataset or the new one
    with staged_folder(root) as tmp:
        entries = []
        for clip in dataset.clips:
            rel = Path(clip.label) / f"{clip.name}.npz"
            resolve_inside(tmp / rel, tmp, f"clip {clip.name!r}")  # names are checked above; belt and braces
            save_clip(clip, tmp / rel)
            entries.append({"file": rel.as_posix(), "label": clip.label, "frames": len(clip)})
        manifest = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "kind": dataset.kind,
            "labels": list(dataset.labels),
            "dim": dataset.dim,
            "description": dataset.description,
            "clips": entries,
        }
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1))
    dataset.root = root
    return root


def load_dataset(root: str | os.PathLike) -> Dataset:
    """Read and validate a dataset folder (see the module docstring for the layout)."""
    root = Path(root)
    manifest_path = root / MANIFEST
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    if not manifest_path.is_file():
        raise DatasetError(f"{root}: no {MANIFEST} (not a smashg dataset folder)")
    try:
        raw = manifest_path.read_bytes()
    except OSError as exc:
        raise DatasetError(f"{manifest_path}: cannot be read ({exc.strerror or exc})") from None
    manifest = load_json(raw, str(manifest_path))
    if not isinstance(manifest, dict):
        raise DatasetError(f"{manifest_path}: must hold a JSON object, got a JSON {type(manifest).__name__}")
    if manifest.get("format") != FORMAT_NAME:
        raise DatasetError(f"{manifest_path}: 'format' must be {FORMAT_NAME!r}")
    if manifest.get("version") != FORMAT_VERSION:
        raise DatasetError(f"{manifest_path}: unsupported version {manifest.get('version')!r} (this smashg reads {FORMAT_VERSION})")
    labels = manifest.get("labels")
    if not isinstance(labels, list) or not labels or not all(isinstance(x, str) for x in labels):
        raise DatasetError(f"{manifest_path}: 'labels' must be a non-empty list of strings")
    for label in labels:
        check_name(label, "label", str(manifest_path))
    entries = manifest.get("clips")
    if not isinstance(entries, list) or not entries:
        raise DatasetError(f"{manifest_path}: 'clips' must be a non-empty list")
    clips = []
    for entry in entries:
        if not isinstance(entry, dict) or "file" not in entry:
            raise DatasetError(f"{manifest_path}: every entry of 'clips' needs a 'file'")
        file = entry["file"]
        if not isinstance(file, str) or not file or Path(file).is_absolute() or ".." in Path(file).parts:
            raise DatasetError(f"{manifest_path}: clip file {file!r} must be a relative path inside the dataset folder")
        resolve_inside(root / file, root, f"{manifest_path}: clip file {file!r}")
        clip = load_clip(root / file, labels)
        check_name(clip.name, "clip name", str(root / file))
        kind = manifest.get("kind", clip.kind)
        if clip.kind != kind:
            raise DatasetError(f"{root / entry['file']}: is a {clip.kind} clip but the dataset kind is {kind!r}")
        if kind == "state" and manifest.get("dim") not in (None, clip.states.shape[1]):
            raise DatasetError(f"{root / entry['file']}: states have D={clip.states.shape[1]}, dataset dim is {manifest['dim']}")
        clips.append(clip)
    dataset = Dataset(clips=clips, labels=labels, description=manifest.get("description", ""), root=root)
    dataset.validate()
    return dataset
