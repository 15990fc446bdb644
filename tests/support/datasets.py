"""Small datasets for the tests that write and replace dataset folders.

    from support.datasets import assert_intact, small_dataset
"""
import numpy as np

from smashg_torch.data import Clip, Dataset, load_dataset


def small_dataset(label, n=2, seed=0) -> Dataset:
    """``n`` clips ``<label>0``, ``<label>1``, ... of 5 random states, all labelled ``label``."""
    rng = np.random.default_rng(seed)
    clips = [Clip(f"{label}{i}", label, np.ones(5, bool), states=rng.normal(size=(5, 3)), handedness="unknown") for i in range(n)]
    return Dataset(clips, [label])


def assert_intact(path, label) -> Dataset:
    """The dataset at ``path`` loads and holds exactly the two clips of ``small_dataset(label)``."""
    ds = load_dataset(path)
    assert sorted(c.name for c in ds.clips) == [f"{label}0", f"{label}1"]
    return ds
