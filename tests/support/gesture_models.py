"""Every built-in gesture's krr model on small hand data, for the sequence and mixing tests.

    from support.gesture_models import six_gestures
"""
from pathlib import Path

from smashg_torch.data import load_dataset
from smashg_torch.data.synthetic import write_builtin_dataset
from smashg_torch.dynamics.fitting import fit_models
from smashg_torch.features import FeatureSpec, split_holdout


def six_gestures(base: Path, n_clips: int = 3, seed: int = 1):
    """``base/hand``: the built-in generator's data (``n_clips`` per gesture); ``base/ckpt/<g>/krr``:
    one krr model per gesture from one run (shared standardiser, the last clip of each held out).
    Returns (dataset, {gesture: model}, {gesture: its training clips})."""
    write_builtin_dataset(base / "hand", n_clips=n_clips, seed=seed)
    ds = load_dataset(base / "hand")
    train_idx, _ = split_holdout(ds, 1)
    models = fit_models(ds, list(ds.labels), "krr", spec=FeatureSpec(), train_idx=train_idx)
    for g, m in models.items():
        m.save(base / "ckpt" / g / "krr")
    starts = {g: [c for c in ds.by_label(g) if c.name in m.info["train_clips"]] for g, m in models.items()}
    return ds, models, starts
