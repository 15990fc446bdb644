"""Nested choice of eflow's likelihood horizon h and covariance share on the built-in camera data, and its score.

    python experiments/tune_recognition.py          (h from 1, 3, 5, 8; share from 0, 0.25, 0.5, 0.75, 1; 2 processes)
    python experiments/tune_recognition.py --horizons 1,5 --shares 0,1 --jobs 1 --data data/builtin
    python experiments/tune_recognition.py --ray auto          (the model sets as Ray tasks on a cluster; the extra 'ray')

eflow recognises a clip by the density of ``z[t + h]`` given ``z[t]`` (the exact ``h``-frame
prediction, the full shrunk covariance of its training residuals:
``EFlowDynamics.fit_likelihood``), each covariance pulled by ``share`` towards the mean of the
competing models' (``recognition.shared_likelihoods``). This script picks the pair (h, share) honestly: leave-one-clip-out
(``assign_folds``: fold ``a`` holds one clip of every gesture), and inside every outer fold
``a`` an inner leave-one-clip-out over the other folds ``b`` picks the pair that recognises
most inner held-out clips (ties: the smaller h, then the smaller share); the outer clips of fold
``a`` are then scored with that pair only. The models of (outer a, inner b) are fitted on the folds other than a and
b -- those of (outer b, inner a) too, so each pair is fitted once. Every model is the default
eflow (``fit_models``, the default trainer); the pair only changes the likelihood.

Prints one table: per pair the plain leave-one-clip-out accuracy (not nested: shown for
comparison), then the nested accuracy, the pair each outer fold chose, and the pair chosen on
all clips (the defaults are ``LIK_HORIZON_DEFAULT`` and ``recognition.SHARE_DEFAULT``). Writes ``--out`` (JSON) when given.
"""
from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

_JOB: dict = {}


def parse_args(argv=None):
    from smashg_torch.cli import ArgumentParser

    p = ArgumentParser(prog="python experiments/tune_recognition.py", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default="package:camera", help="dataset (default: the built-in camera data)")
    p.add_argument("--horizons", default="1,3,5,8", help="the horizons to choose from (default: 1,3,5,8)")
    p.add_argument("--shares", default="0,0.25,0.5,0.75,1", help="the covariance shares to choose from (default: 0,0.25,0.5,0.75,1)")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default: 2)")
    p.add_argument("--ray", default=None, metavar="local|auto|ADDRESS",
                   help="fit the model sets as Ray tasks instead of --jobs processes (the extra 'ray')")
    p.add_argument("--out", default=None, help="write the results here (JSON)")
    return p.parse_args(argv)


def _init(job):
    import torch

    torch.set_num_threads(1)
    _JOB.update(job)


def scores_without(excluded: tuple[int, ...]) -> tuple[tuple[int, ...], dict]:
    """Fit every gesture's default eflow on the folds not in ``excluded`` and score each clip of
    the excluded folds under every model at every pair: {(h, share): {clip index: {gesture: score}}}."""
    from smashg_torch import DEFAULT_MODEL
    from smashg_torch.analysis.evaluation import standardised_states
    from smashg_torch.analysis.recognition import log_likelihood_score, shared_likelihoods
    from smashg_torch.dynamics.fitting import fit_models
    from smashg_torch.features import FeatureSpec

    ds, fold_of, labels, horizons, shares = (_JOB[k] for k in ("dataset", "fold_of", "labels", "horizons", "shares"))
    train = [i for i, f in enumerate(fold_of) if f not in excluded]
    test = [i for i, f in enumerate(fold_of) if f in excluded]
    models = fit_models(ds, labels, DEFAULT_MODEL, None, FeatureSpec(), train, trainer={"progress": False})
    out: dict = {}
    for h in horizons:
        for g, m in models.items():
            trajs = [standardised_states(m, ds.clips[i]) for i in train if ds.clips[i].label == g]
            m.dynamics.fit_likelihood(trajs, h)
        for share in shares:
            shared = shared_likelihoods(models, share)
            out[h, share] = {i: {g: log_likelihood_score(m, ds.clips[i]) for g, m in shared.items()} for i in test}
    return excluded, out


def _scores_on_ray(item):
    """:func:`scores_without` as a Ray task: ``item`` is (job, excluded folds)."""
    job, excluded = item
    _init(job)
    return scores_without(excluded)


def _best(scores: dict) -> str:
    finite = {g: s for g, s in scores.items() if np.isfinite(s)}
    return max(finite, key=finite.get) if finite else next(iter(scores))


def main(argv=None) -> int:
    args = parse_args(argv)
    from smashg_torch.analysis.crossval import assign_folds
    from smashg_torch.synthesis.setup import open_data
    from smashg_torch.analysis.recognition import SHARE_DEFAULT
    from smashg_torch.dynamics.eflow import LIK_HORIZON_DEFAULT

    try:
        horizons = sorted({int(h) for h in args.horizons.split(",")})
    except ValueError:
        raise SystemExit(f"--horizons: comma-separated integers, got {args.horizons!r}")
    if not horizons or min(horizons) < 1:
        raise SystemExit("--horizons: integers >= 1")
    try:
        shares = sorted({float(v) for v in args.shares.split(",")})
    except ValueError:
        raise SystemExit(f"--shares: comma-separated numbers, got {args.shares!r}")
    if not shares or min(shares) < 0 or max(shares) > 1:
        raise SystemExit("--shares: numbers in 0..1")
    pairs = [(h, v) for h in horizons for v in shares]
    t0 = time.perf_counter()
    ds = open_data(args.data)
    fold_of, n = assign_folds(ds, None)
    labels = list(ds.labels)
    truth = [c.label for c in ds.clips]
    job = dict(dataset=ds, fold_of=fold_of, labels=labels, horizons=horizons, shares=shares)
    tasks = [(a,) for a in range(n)] + list(itertools.combinations(range(n), 2))
    results: dict = {}
    if args.ray:
        from smashg_torch.scale.tasks import map_in_order  # the extra 'ray'

        for k, (excluded, out) in enumerate(map_in_order(_scores_on_ray, [(job, t) for t in tasks], args.ray), 1):
            results[excluded] = out
            print(f"{k}/{len(tasks)} model sets fitted ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    elif args.jobs > 1:
        from multiprocessing import get_context

        with get_context("spawn").Pool(args.jobs, initializer=_init, initargs=(job,)) as pool:
            for k, (excluded, out) in enumerate(pool.imap_unordered(scores_without, tasks), 1):
                results[excluded] = out
                print(f"{k}/{len(tasks)} model sets fitted ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    else:
        _init(job)
        for k, t in enumerate(tasks, 1):
            results[t] = scores_without(t)[1]
            print(f"{k}/{len(tasks)} model sets fitted ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    def correct(excluded, fold, pair):
        return [_best(results[excluded][pair][i]) == truth[i] for i, f in enumerate(fold_of) if f == fold]

    def rank(pair, hits):  # most clips; ties: the smaller h, then the smaller share
        return hits, -pair[0], -pair[1]

    plain = {p: float(np.mean([c for a in range(n) for c in correct((a,), a, p)])) for p in pairs}
    chosen, nested = [], []
    for a in range(n):
        inner = {p: sum(sum(correct(tuple(sorted((a, b))), b, p)) for b in range(n) if b != a) for p in pairs}
        best = max(pairs, key=lambda p: rank(p, inner[p]))
        chosen.append(best)
        nested += correct((a,), a, best)
    on_all = max(pairs, key=lambda p: rank(p, plain[p]))
    clips = len(truth)
    print(f"\neflow's likelihood horizon h and covariance share on {args.data} ({clips} clips, {n} folds, "
          f"leave-one-clip-out), {time.perf_counter() - t0:.0f} s\n")
    print("| horizon h | " + " | ".join(f"share {v:g}" for v in shares) + " |")
    print("|---:|" + "---:|" * len(shares))
    for h in horizons:
        print(f"| {h} | " + " | ".join(f"{plain[h, v]:.0%} ({round(plain[h, v] * clips)}/{clips})" for v in shares) + " |")
    print("\n(recognised, leave-one-clip-out, not nested)")
    print(f"\n**nested** ((h, share) chosen inside each outer fold): {np.mean(nested):.1%} ({sum(nested)}/{clips}); "
          f"chosen per outer fold: {chosen}; chosen on all clips: {on_all} "
          f"(defaults: LIK_HORIZON_DEFAULT = {LIK_HORIZON_DEFAULT}, SHARE_DEFAULT = {SHARE_DEFAULT})")
    if args.out:
        from smashg_torch.fileio import atomic_write

        text = json.dumps({"data": args.data, "horizons": horizons, "shares": shares,
                           "plain": [{"h": h, "share": v, "accuracy": a} for (h, v), a in plain.items()],
                           "nested": float(np.mean(nested)), "chosen": chosen, "on_all": on_all}, indent=1)
        atomic_write(args.out, lambda tmp: Path(tmp).write_text(text))
    return 0


if __name__ == "__main__":
    sys.exit(main())
