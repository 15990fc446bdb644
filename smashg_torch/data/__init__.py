"""Datasets: the on-disk clip format and the built-in gesture generator."""
from .builtin import open_dataset
from .dataset import Clip, Dataset, load_clip, load_dataset, save_clip, save_dataset

__all__ = ["Clip", "Dataset", "load_clip", "load_dataset", "open_dataset", "save_clip", "save_dataset"]
