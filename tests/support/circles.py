"""A small generic state dataset for the cross-validation tests (library, command, leaderboard).

    from support.circles import state_dataset
"""
import numpy as np

from smashg_torch.data import Clip, Dataset


def state_dataset(n=3, T=40, seed=0) -> Dataset:
    """Two labels of generic (T, 3) states: circles turning one way or the other, slowly rising."""
    rng = np.random.default_rng(seed)
    clips = []
    for label, sign in (("a", 1.0), ("b", -1.0)):
        for i in range(n):
            th = sign * 0.3 * np.arange(T) + rng.uniform(0, 2 * np.pi)
            r = 1.0 + 0.2 * rng.standard_normal()
            y = np.stack([r * np.cos(th), r * np.sin(th), np.linspace(0, 1, T) + 0.05 * rng.standard_normal()], axis=1)
            y += 0.01 * rng.standard_normal(y.shape)
            clips.append(Clip(f"{label}{i}", label, np.ones(T, bool), states=y, handedness="unknown"))
    return Dataset(clips, ["a", "b"])
