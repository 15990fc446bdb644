"""Uncertainty you can sample: the GP's posterior samples against the real clips, and its one-step bands.

    python experiments/posterior_calibration.py [--data data/builtin] [--checkpoints runs/ckpt] [--folds 3]
        [--samples 4] [--seed 0] [--figure docs/fig4_posterior_ok.png --figure-gesture ok]

1. Spread (per gesture): the GP of every clip of the gesture (``--checkpoints DIR``: the models
   ``DIR/<gesture>/gp`` that ``python -m smashg_torch.train gesture=all model=gp
   checkpoint_dir=DIR`` wrote; without it they are fitted here through the library on every
   clip), ``--samples`` posterior samples (:func:`smashg_torch.synthesis.posterior.sample_rollout`,
   delta 1, the map) from each real clip's first valid frame for as many frames as the clip
   has, against the real clips and the mean field's rollouts from the same starts: end-pose
   spread (mean distance of the last frames to their mean, mean per-joint mm) and duration
   (frames until first within 25% of the start-to-end distance of the trajectory's own last
   frame): mean and standard deviation. Target: sampled / real spread in 0.5-2. Two ablations
   (ratios end spread, duration sd): the hidden trajectory without the frame jitter, and the
   whole one-step predictive drawn and fed back each step (the jitter as process noise).
2. Calibration (per gesture and overall): ``--folds`` folds (clip j of a gesture -> fold j mod
   folds), a GP per gesture fitted on the other folds; the share of the held-out clips' next
   frames (one step, given the current real frame) inside the 2-sigma band, per value
   (frame x feature; nominal 95.45%), per frame (the whole frame inside the ellipsoid of the
   same probability), and the rms of the standardised residuals (1 = honest). The same on every
   clip under the GP of section 1 for comparison (mostly in-sample).
3. ``--figure``: Figure 4 of one gesture with mean +- 2 sd bands of posterior samples.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from smashg_torch.analysis import calibration as C  # noqa: E402
from smashg_torch.analysis import plots  # noqa: E402
from smashg_torch.data.builtin import open_dataset  # noqa: E402
from smashg_torch.dynamics import load_model  # noqa: E402
from smashg_torch.dynamics.fitting import fit_models  # noqa: E402
from smashg_torch.features import FeatureSpec, dataset_states  # noqa: E402
from smashg_torch.synthesis import synthesize  # noqa: E402
from smashg_torch.synthesis.posterior import sample_rollout, transition_std  # noqa: E402


def fed_back(model, z0, steps, rng):
    """Ablation: the whole one-step predictive N(z + f(z), s_f^2 + s_n^2) drawn and fed back each step."""
    z = [np.asarray(z0, dtype=np.float64)]
    for _ in range(steps):
        z.append(model.step(z[-1]) + transition_std(model, z[-1], True) * rng.standard_normal(z[-1].shape))
    return np.stack(z, axis=1)


def hidden_only(model, z0, steps, rng):
    """Ablation: the hidden trajectory alone (no frame jitter)."""
    return sample_rollout(model, z0, steps, 1.0, rng, emission=False)


def figure(models, dataset, gesture, path, n, seed):
    spec = FeatureSpec(**models[gesture].feature_spec)
    std = models[gesture].standardizer
    z_all = [std.transform(s) for s in dataset_states(dataset, spec)]
    frames_by_label = {g: np.concatenate([z for z, c in zip(z_all, dataset.clips) if c.label == g]) for g in dataset.labels}
    pca = plots.fit_plane(np.concatenate(list(frames_by_label.values())))
    clips = [c for c in dataset.clips if c.label == gesture]
    train_z = [z for z, c in zip(z_all, dataset.clips) if c.label == gesture]
    steps = int(np.median([len(c) for c in clips])) - 1
    syn = synthesize(models[gesture], clips, n=n, sigma=0.0, steps=steps, seed=seed, sample="posterior")
    return plots.plot_synthesis(models[gesture], syn.z, pca, frames_by_label, train_z, spec.names(), path,
                                keypoints=syn.keypoints, bands=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default="data/builtin")
    p.add_argument("--checkpoints", default=None, help="read DIR/<gesture>/gp instead of fitting on every clip")
    p.add_argument("--folds", type=int, default=3)
    p.add_argument("--samples", type=int, default=4, help="posterior samples per real clip")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--figure", default=None, help="write Figure 4 with posterior bands here (PNG)")
    p.add_argument("--figure-gesture", default="ok")
    p.add_argument("--figure-n", type=int, default=24)
    p.add_argument("--no-calibration", action="store_true", help="skip the held-out folds")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    ds = open_dataset(a.data, log=lambda *x: None)
    if a.checkpoints:
        models = {g: load_model(Path(a.checkpoints) / g / "gp") for g in ds.labels}
        source = f"{a.checkpoints}/<gesture>/gp"
    else:
        models = fit_models(ds, ds.labels, "gp", trainer={"progress": False})
        source = "fitted here on every clip"

    print(f"## Spread of posterior samples vs real clips (GP: {source}; {a.samples} samples per clip, seed {a.seed})\n")
    print("| gesture | clips | end spread real / sampled / mean field (mm) | ratio | duration real / sampled / mean field "
          "(mean +- sd, frames) | sd ratio | ratios, hidden only | ratios, predictive fed back |")
    print("|---|---|---|---|---|---|---|---|")
    for g in ds.labels:
        clips = [c for c in ds.clips if c.label == g]
        r = C.spread_comparison(models[g], clips, samples=a.samples, seed=a.seed)
        R, S, M = r["real"], r["sampled"], r["mean"]
        abl = [C.spread_comparison(models[g], clips, samples=a.samples, seed=a.seed, sampler=f) for f in (hidden_only, fed_back)]
        print(f"| {g} | {R['n']} | {R['end_spread']:.1f} / {S['end_spread']:.1f} / {M['end_spread']:.1f} | "
              f"{r['end_spread_ratio']:.2f} | {R['duration_mean']:.1f}+-{R['duration_sd']:.1f} / "
              f"{S['duration_mean']:.1f}+-{S['duration_sd']:.1f} / {M['duration_mean']:.1f}+-{M['duration_sd']:.1f} | "
              f"{r['duration_sd_ratio']:.2f} | " +
              " | ".join(f"{x['end_spread_ratio']:.2f}, {x['duration_sd_ratio']:.2f}" for x in abl) + " |")

    def table(title, per, overall):
        print(f"\n## {title}\n")
        print("| gesture | pairs | inside 2-sigma band (values) | gap to 95.45 (points) | frame inside ellipsoid | rms of u |")
        print("|---|---|---|---|---|---|")
        for g, c in list(per.items()) + [("overall", overall)]:
            print(f"| {g} | {c['pairs']} | {100 * c['coverage']:.1f}% | {100 * (c['coverage'] - c['nominal']):+.1f} | "
                  f"{100 * c['joint']:.1f}% | {c['rms']:.2f} |")

    in_per = {g: C.coverage_of(C.standardised_residuals(models[g], [c for c in ds.clips if c.label == g])) for g in ds.labels}
    in_all = C.coverage_of(np.concatenate([C.standardised_residuals(models[g], [c for c in ds.clips if c.label == g])
                                           for g in ds.labels]))
    table("One-step 2-sigma band on every clip under the GP of section 1 (" +
          ("its training clips and the clips train held out)" if a.checkpoints else "in-sample: every clip trained it)"), in_per, in_all)
    if not a.no_calibration:
        cal = C.heldout_calibration(ds, "gp", folds=a.folds)
        table(f"One-step 2-sigma band on held-out clips ({cal['folds']} folds)", cal["per_gesture"], cal["overall"])
    if a.figure:
        print(f"\nwrote {figure(models, ds, a.figure_gesture, a.figure, a.figure_n, a.seed)}")


if __name__ == "__main__":
    main()
