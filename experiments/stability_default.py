"""Stability of the default model against kernel ridge (the report's equation 7, the study's parameters): far starts, every solver and step.

    python experiments/stability_default.py                       (the shipped camera data, 50 starts per gesture)
    python experiments/stability_default.py --data data/builtin --starts 100

For each gesture, both models are fitted on every clip (the default standardiser, shared).
Starts are the gesture's mean end pose plus sigma = 3 standardised units of noise in every
moving feature (the data's own spread is 1). Each start is integrated for 200 time units
(``200 / delta`` steps) with Euler at delta 0.5, 1, 1.5 and RK4 at 0.5, 1, 2. A start
*settles* when its last state is within the real end poses' spread of their mean (the largest
distance of a training clip's last frame from the mean, standardised). Printed: the share of
starts that settle, the largest final distance, and for eflow its delta bound per solver and
the transient bound from starts 100x the data's range against the largest transient seen.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

CASES = (("euler", 0.5), ("euler", 1.0), ("euler", 1.5), ("rk4", 0.5), ("rk4", 1.0), ("rk4", 2.0))


def parse_args(argv=None):
    from smashg_torch.cli import ArgumentParser

    p = ArgumentParser(prog="python experiments/stability_default.py", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default="package:camera", help="dataset (default: package:camera, the shipped camera data)")
    p.add_argument("--starts", type=int, default=50, help="far starts per gesture (default: 50)")
    p.add_argument("--sigma", type=float, default=3.0, help="start noise, standardised units (default: 3)")
    p.add_argument("--models", default="eflow,krr", help="models to compare (default: eflow,krr)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from smashg_torch.data.builtin import open_dataset
    from smashg_torch.dynamics import integrate
    from smashg_torch.dynamics.fitting import fit_models
    from smashg_torch.errors import SmashgError
    from smashg_torch.features import FeatureSpec, dataset_states

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    ds = open_dataset(args.data, generate=args.data == "data/builtin", log=lambda m: print(m, file=sys.stderr))
    spec = FeatureSpec() if ds.kind == "hand" else None
    states = dataset_states(ds, spec)
    names = [m.strip() for m in args.models.split(",") if m.strip()]
    rows, extra = [], []
    rng = np.random.default_rng(0)
    for name in names:
        models = fit_models(ds, ds.labels, name, spec=spec, trainer={"progress": False})
        settled = {c: [] for c in CASES}
        final = {c: 0.0 for c in CASES}
        for g, model in models.items():
            std = model.standardizer
            ends = np.stack([std.transform(s)[np.isfinite(s).all(1)][-1] for s, c in zip(states, ds.clips) if c.label == g])
            end, radius = ends.mean(0), np.linalg.norm(ends - ends.mean(0), axis=1).max()
            z0 = std.pin(end + args.sigma * rng.normal(size=(args.starts, model.dim)))
            for solver, delta in CASES:
                try:
                    out = integrate(model.field(), z0, steps=int(200 / delta), delta=delta, solver=solver).numpy()
                    d = np.linalg.norm(out[:, -1] - end, axis=1)
                    d = np.where(np.isfinite(d), d, np.inf)
                except SmashgError as exc:
                    print(f"{name} {g} {solver} {delta}: {exc}", file=sys.stderr)
                    d = np.full(args.starts, np.inf)
                settled[solver, delta].extend(d <= radius)
                final[solver, delta] = max(final[solver, delta], float(d.max()))
            if name == "eflow":
                inner = model.dynamics.field()
                x_star = inner.x_star.numpy()
                zs = np.concatenate([std.transform(s) for s, c in zip(states, ds.clips) if c.label == g])
                zs = zs[np.isfinite(zs).all(1)]
                rho = 100 * float((zs.max(0) - zs.min(0)).max())
                dirs = rng.normal(size=(200, inner.dim))
                far = x_star + rho * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
                path = integrate(inner, far, steps=300, delta=1.0, solver="rk4").numpy()
                peak = float(np.linalg.norm(path - x_star, axis=-1).max())
                extra.append((g, rho, peak / rho, inner.transient_bound(rho) / rho,
                              {s: inner.max_delta(s) for s in ("euler", "midpoint", "rk4", "dopri5")}))
        rows.append((name, {c: float(np.mean(settled[c])) for c in CASES}, final))
    head = " | ".join(f"{s} {d:g}" for s, d in CASES)
    print(f"\n| model | {head} |")
    print("|---|" + "---:|" * len(CASES))
    for name, share, final in rows:
        print(f"| {name} (settled) | " + " | ".join(f"{100 * share[c]:.0f}%" for c in CASES) + " |")
        print(f"| {name} (largest final distance) | " + " | ".join(f"{final[c]:.3g}" for c in CASES) + " |")
    if extra:
        print("\n| gesture (eflow) | delta bound euler / midpoint / rk4 / dopri5 | 100x start: rho | largest transient / rho | bound / rho |")
        print("|---|---|---:|---:|---:|")
        for g, rho, peak, bound, lim in extra:
            print(f"| {g} | {lim['euler']:.3g} / {lim['midpoint']:.3g} / {lim['rk4']:.4g} / {lim['dopri5']:g} | {rho:.3g} | "
                  f"{peak:.3g} | {bound:.3g} |")
    print(f"\n{args.starts} starts per gesture at sigma {args.sigma:g}, {len(ds.labels)} gestures, {ds.root or args.data}; "
          f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
