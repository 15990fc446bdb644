"""Where the built-in gesture data lives, and making it on first use."""
from __future__ import annotations

from pathlib import Path

from ..errors import DatasetError
from .dataset import MANIFEST, Dataset, load_dataset

#: the name of the shipped camera dataset wherever a dataset folder is asked for (data=camera)
from ..options import PACKAGE_CAMERA  # noqa: E402  (defined with the command-line options)


def open_dataset(path: str | Path, generate: bool = True, n_clips: int = 9, seed: int = 0, log=print) -> Dataset:
    """Load the dataset at ``path``; if it is absent and ``generate``, write the built-in
    synthetic gestures there first. ``package:camera`` is the camera dataset shipped with the
    package (:mod:`smashg_torch.data.camera`), found from any working folder."""
    if str(path) == PACKAGE_CAMERA:
        from .camera import open_camera_data

        return open_camera_data()
    path = Path(path)
    if not (path / MANIFEST).exists():
        if not generate:
            raise DatasetError(f"{path}: dataset not found (no {MANIFEST}); give a dataset folder, or enable generation of the built-in data")
        if path.exists() and any(path.iterdir()):
            raise DatasetError(f"{path}: exists but is not a dataset (no {MANIFEST}); refusing to write the built-in data over it")
        from .synthetic import write_builtin_dataset

        if log:
            log(f"making the built-in gesture data in {path} ({n_clips} clips per gesture, seed {seed})")
        write_builtin_dataset(path, n_clips=n_clips, seed=seed, overwrite=path.exists())
    return load_dataset(path)
