"""Data: the dataset format on disk, the built-in gesture generator, and LASA handwriting.

In: a dataset folder (``dataset.json`` + one ``.npz`` per clip), or nothing (the built-in
generator makes the six gestures; :mod:`.lasa` reads the LASA shapes). Out:
:class:`Dataset` / :class:`Clip` objects: keypoints ``(T, 21, 3)`` or states ``(T, D)``
with a validity mask, and the same written back atomically.
"""
from .builtin import open_dataset
from .dataset import Clip, Dataset, load_clip, load_dataset, save_clip, save_dataset

__all__ = ["Clip", "Dataset", "load_clip", "load_dataset", "open_dataset", "save_clip", "save_dataset"]
