"""Hand validity of syntheses under each start-noise mode and projection, against the real clips.

    python experiments/synthesis_validity.py [--data data/builtin] [--n 5] [--sigma 0.1] [--steps 30]

Kernel ridge per gesture on the built-in data's training clips (the last 2 of each gesture
held out), 5 syntheses per gesture from noisy first frames. Rows: the real start clips (the
data's own jitter), the old standardiser (scale 1 on the palm frame's three constant
features, what main did before), and the current one with each noise mode and with or
without the bone-length projection. Columns: see smashg_torch.analysis.validity.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from smashg_torch.analysis import validity as V  # noqa: E402
from smashg_torch.data.builtin import open_dataset  # noqa: E402
from smashg_torch.data.dataset import Clip  # noqa: E402
from smashg_torch.dynamics import GestureModel, Standardizer  # noqa: E402
from smashg_torch.analysis.recognition import recognise  # noqa: E402
from smashg_torch.features import split_holdout  # noqa: E402
from smashg_torch.synthesis import synthesize  # noqa: E402
from smashg_torch.dynamics.fitting import fit_models  # noqa: E402


def unfixed(m: GestureModel) -> GestureModel:
    """The same model under the old standardiser: nothing fixed, scale 1 on constant features."""
    return GestureModel(m.dynamics, Standardizer(m.standardizer.mean, m.standardizer.scale), m.gesture, m.feature_spec, m.info)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default="data/builtin")
    p.add_argument("--n", type=int, default=5)
    p.add_argument("--sigma", type=float, default=0.1)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    ds = open_dataset(a.data, log=lambda m: print(m, file=sys.stderr))
    train_idx, _ = split_holdout(ds, 2)
    models = fit_models(ds, list(ds.labels), "krr", train_idx=train_idx)
    starts = {g: [ds.clips[i] for i in train_idx if ds.clips[i].label == g] for g in ds.labels}
    rows = {"real start clips": V.real_clips_validity([c for g in ds.labels for c in starts[g]])}
    recognised = {}
    variants = [("old standardiser, free noise", "free", "none", True), ("free noise", "free", "none", False),
                ("free noise + bone projection", "free", "bones", False), ("span noise", "span", "none", False),
                ("span noise + bone projection", "span", "bones", False)]
    for name, noise, project, old in variants:
        kps, zs, ms, refs, hits = [], [], [], [], []
        for g in ds.labels:
            m = unfixed(models[g]) if old else models[g]
            syn = synthesize(m, starts[g], n=a.n, sigma=a.sigma, steps=a.steps, seed=a.seed, noise=noise, project=project)
            by_name = {c.name: c.keypoints[c.mask] for c in starts[g]}
            for i, kp in enumerate(syn.keypoints):
                kps.append(kp), zs.append(syn.z[i]), ms.append(m), refs.append(by_name[syn.starts[i]])
                hits.append(recognise(models, Clip(f"s{i}", g, np.ones(len(kp), bool), keypoints=kp))[0] == g)
        rows[name] = V.validity_of(kps, ms, zs, refs=refs)
        recognised[name] = float(np.mean(hits))
    print(f"sigma {a.sigma}, {a.n} syntheses x {len(ds.labels)} gestures, {a.steps} steps, kernel ridge\n")
    print(V.markdown_table(rows))
    print("\nrecognised as their gesture: " + ", ".join(f"{k} {100 * v:.0f}%" for k, v in recognised.items()))


if __name__ == "__main__":
    main()
