"""Choose a model's hyperparameters by an inner split of the training clips, never on evaluation clips.

    python experiments/tune_inner.py --model node --data data/builtin \\
        --grid '{"hidden": [[32], [64]], "weight_decay": [0.001, 0.01, 0.1]}'
    python experiments/tune_inner.py --model node --data data/lasa --labels CShape,GShape,Snake \\
        --standardizer '{"per": "label"}' --grid '{"weight_decay": [0.01, 0.1]}'
    python experiments/tune_inner.py --model krr --data DIR --grid '{"alpha": [0.01, 0.1]}' --inner-folds 2

For every label the outer held-out clips are set aside first: the last ``--outer-holdout`` clips
of the label by name (:func:`smashg_torch.features.split_holdout`; default 2 for hand data, as
``data.holdout=2`` of the built-in data, and 1 for state data, i.e. demo 7 of each LASA shape).
They are never fitted on, never scored and never used for the standardiser. The remaining
(training) clips of each label are split into ``--inner-folds`` folds (clip j of a label, by
name, goes to fold ``j mod k``); for every setting of the grid and every inner fold, one model
per label is fitted on the other folds' clips (:func:`smashg_torch.dynamics.fitting.fit_models`, which
also fits the standardiser on them) and scored on the fold's clips with
:func:`smashg_torch.analysis.evaluation.clip_metrics`: ``one_step`` (mean error of one step from the true
frame) and ``dtw`` (the rollout from the clip's first frame, as long as the clip, against the
clip after dynamic time warping). Hand errors are mean per-joint distances in mm; state errors
are Euclidean distances in the data's units. A diverged rollout counts as an infinite DTW.

The table has one row per setting: the means over labels and inner folds (every inner clip
weighs the same within its label and fold), and the chosen setting is the one with the lowest
mean rollout DTW, ties broken by the lower one-step error. Parameters the grid does not set come
from ``configs/model/<model>.yaml`` (``--base`` overrides them), the trainer settings from
``configs/trainer/default.yaml`` (``--trainer`` overrides them), the feature transform and the
standardiser from the train config (``--standardizer`` overrides it).

A state dataset that holds any of the held-out LASA shapes is refused before it is loaded:
those shapes are for the final check only.
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from smashg_torch.errors import ConfigError, SmashgError  # noqa: E402
from smashg_torch.fileio import write_json  # noqa: E402

DEFAULT_DATA = "data/builtin"
#: outer held-out clips per label when --outer-holdout is not given
OUTER_HOLDOUT = {"hand": 2, "state": 1}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="See the module docstring for what is fitted and scored.")
    p.add_argument("--model", required=True, help="a registered model (krr, rff, gp, node, ...)")
    p.add_argument("--data", default=DEFAULT_DATA, help=f"dataset folder (default {DEFAULT_DATA}, made if absent)")
    p.add_argument("--grid", default="{}", help='JSON: {"param": [value, ...], ...} (every combination) '
                                                'or a list of settings [{"param": value}, ...]')
    p.add_argument("--base", default="{}", help="JSON: parameters for every setting, over configs/model/<model>.yaml")
    p.add_argument("--labels", default=None, help="comma-separated labels to tune on (default: all)")
    p.add_argument("--inner-folds", type=int, default=3, help="folds of each label's training clips (default 3)")
    p.add_argument("--outer-holdout", type=int, default=None,
                   help="clips per label never looked at (default: 2 for hand data, 1 for state data)")
    p.add_argument("--trainer", default="{}", help="JSON: trainer settings over configs/trainer/default.yaml")
    p.add_argument("--standardizer", default=None, help='JSON: standardiser settings, e.g. {"per": "label"}')
    p.add_argument("--out", default=None, help="write the results (every fold and clip) to this JSON file")
    p.add_argument("--ray", default=None, metavar="local|auto|ADDRESS",
                   help="fit each inner fold's gestures as Ray tasks (the extra 'ray'; default: here)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


# --- inputs -------------------------------------------------------------------------------
def _json(text: str, what: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"--{what} is not valid JSON ({exc.msg} at character {exc.pos}): {text!r}") from None


def grid_settings(grid) -> list[dict]:
    """The settings of a grid: ``{"a": [1, 2], "b": [3]}`` -> every combination, in order;
    a list of dicts -> those settings; ``{}`` -> one setting (the base parameters)."""
    if isinstance(grid, list):
        if not grid or not all(isinstance(s, dict) for s in grid):
            raise ConfigError("--grid as a list must hold one or more settings (JSON objects)")
        return [dict(s) for s in grid]
    if not isinstance(grid, dict):
        raise ConfigError(f"--grid must be a JSON object of lists or a list of objects, got {grid!r}")
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"--grid: {key!r} must map to a non-empty list of values, got {values!r} "
                              f"(a list parameter such as hidden needs a list of lists: [[32], [64]])")
    keys = list(grid)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]


def model_settings(name: str) -> tuple[dict, dict, dict, dict]:
    """(params, trainer, features, standardizer) of model ``name`` from configs/; a registered
    model without a ``configs/model/<name>.yaml`` gets its constructor defaults."""
    from omegaconf import OmegaConf

    from smashg_torch.config import CONFIG_DIR, compose
    from smashg_torch.dynamics import model_class

    model_class(name)  # an unknown model is an error listing the known ones
    has_config = (CONFIG_DIR / "model" / f"{name}.yaml").is_file()
    cfg = compose("train", ([f"model={name}"] if has_config else []) + ["trainer.progress=false"])
    params = OmegaConf.to_container(cfg.model.params, resolve=True) if has_config and cfg.model.get("params") is not None else {}
    return (dict(params or {}), OmegaConf.to_container(cfg.trainer, resolve=True),
            OmegaConf.to_container(cfg.features, resolve=True), OmegaConf.to_container(cfg.standardizer, resolve=True))


def check_development_lasa(path: Path) -> None:
    """Refuse a LASA dataset (read from its manifest, before any clip) holding a shape outside
    the 20 development shapes: tuning runs on those only."""
    from smashg_torch.data.dataset import MANIFEST
    from smashg_torch.data.lasa import require_development

    manifest = path / MANIFEST
    if not manifest.is_file():
        return
    try:
        meta = json.loads(manifest.read_text())
        labels, description = meta.get("labels") or [], str(meta.get("description") or "")
    except (OSError, ValueError, AttributeError):
        return  # the loader reports a broken manifest
    if description.startswith("LASA"):
        require_development([str(x) for x in labels])


def open_data(path: str):
    from smashg_torch.data.builtin import open_dataset

    path = Path(path)
    check_development_lasa(path)
    default = path.resolve() == Path(DEFAULT_DATA).resolve()
    return open_dataset(path, generate=default, log=lambda m: print(m, file=sys.stderr))


def resolve_labels(dataset, text: str | None) -> list[str]:
    from smashg_torch.labels import resolve_label

    if text is None:
        return list(dataset.labels)
    names = [t for t in (s.strip() for s in text.split(",")) if t]
    if not names:
        raise ConfigError("--labels is empty")
    out = []
    for name in names:
        label = resolve_label(name, dataset.labels, allow_all=False)
        if label not in out:
            out.append(label)
    return out


# --- the split ----------------------------------------------------------------------------
def inner_split(dataset, outer_holdout: int, inner_folds: int) -> tuple[list[int], list[int], dict[int, int]]:
    """``(train, outer, fold_of)``: the outer training and held-out clip indices, and the inner
    fold of every training clip (clip j of its label, by name, -> ``j mod inner_folds``)."""
    from smashg_torch.features import split_holdout

    if isinstance(inner_folds, bool) or not isinstance(inner_folds, int) or inner_folds < 2:
        raise ConfigError(f"--inner-folds must be an integer >= 2, got {inner_folds!r}")
    train, outer = split_holdout(dataset, outer_holdout)
    fold_of = {}
    for label in dataset.labels:
        idx = sorted((i for i in train if dataset.clips[i].label == label), key=lambda i: dataset.clips[i].name)
        if len(idx) < inner_folds:
            raise SmashgError(f"label {label!r} has {len(idx)} training clip(s) after holding out {outer_holdout}; "
                              f"{inner_folds} inner folds need at least {inner_folds} (use --inner-folds or --outer-holdout)")
        for j, i in enumerate(idx):
            fold_of[i] = j % inner_folds
    return train, outer, fold_of


def _mean(values) -> float:
    arr = np.asarray([v for v in values if not np.isnan(v)], dtype=np.float64)
    return float(arr.mean()) if len(arr) else float("nan")


def tune(dataset, model: str, settings: list[dict], labels: list[str] | None = None, inner_folds: int = 3,
         outer_holdout: int | None = None, base: dict | None = None, trainer: dict | None = None, spec=None,
         standardizer: dict | None = None, progress: bool = True, ray: str | None = None) -> dict:
    """Fit and score every setting on the inner folds (see the module docstring); ``ray``: each
    fold's gestures fitted as Ray tasks (local, auto or an address; the extra 'ray').

    Returns ``{"outer_held_out": [...names], "rows": [...], "chosen": index}``; each row has the
    setting, its full ``params``, the means ``one_step``, ``one_step_static``, ``dtw``, the count of
    ``diverged`` rollouts, ``seconds``, and ``folds``: per fold the clips ``fitted`` on (every
    model's training clips) and per scored clip its metrics.
    """
    from tqdm.auto import tqdm

    from smashg_torch.analysis.evaluation import clip_metrics
    from smashg_torch.features import FeatureSpec
    from smashg_torch.dynamics.fitting import fit_models

    labels = list(dataset.labels) if labels is None else list(labels)
    if outer_holdout is None:
        outer_holdout = OUTER_HOLDOUT.get(dataset.kind, 1)
    train, outer, fold_of = inner_split(dataset, outer_holdout, inner_folds)
    outer_set = set(outer)
    spec = (spec or FeatureSpec()) if dataset.kind == "hand" else None
    rows = []
    total = len(settings) * inner_folds * len(labels)
    bar = tqdm(total=total, desc=f"{model}: fits", unit="fit", disable=True if not progress else None,
               file=sys.stderr, dynamic_ncols=True)
    with tempfile.TemporaryDirectory(prefix="smashg-tune-") as tmp:
        for s, setting in enumerate(settings):
            params = {**dict(base or {}), **setting}
            t0 = time.perf_counter()
            folds, scores = [], []
            for fold in range(inner_folds):
                fit_idx = [i for i in train if fold_of[i] != fold]
                score_idx = [i for i in train if fold_of[i] == fold and dataset.clips[i].label in labels]
                if outer_set & (set(fit_idx) | set(score_idx)):  # cannot happen; never let it pass silently
                    raise RuntimeError("tune_inner: an outer held-out clip reached the inner split")
                settings_t = {**dict(trainer or {}), "log_dir": str(Path(tmp) / f"s{s}" / f"fold{fold}" / "{gesture}")}
                bar.set_postfix_str(f"setting {s + 1}/{len(settings)}, fold {fold + 1}/{inner_folds}")
                models = fit_models(dataset, labels, model, params, spec, train_idx=fit_idx, trainer=settings_t,
                                    standardizer=standardizer, progress=lambda g: bar.update(1), ray=ray)
                clips = {}
                for i in score_idx:
                    clip = dataset.clips[i]
                    with np.errstate(all="ignore"):
                        m = clip_metrics(models[clip.label], clip)
                    dtw = m["dtw"]
                    m["dtw"] = float("inf") if not np.isfinite(dtw) else float(dtw)
                    clips[clip.name] = {"label": clip.label, **{k: float(v) for k, v in m.items()}}
                    scores.append(clips[clip.name])
                folds.append({"fold": fold, "fitted": sorted({n for g in models.values() for n in g.info["train_clips"]}),
                              "scored": clips})
            # every inner clip weighs the same
            row = {"setting": setting, "params": params,
                   "one_step": _mean([c["one_step"] for c in scores]),
                   "one_step_static": _mean([c["one_step_static"] for c in scores]),
                   "dtw": _mean([c["dtw"] for c in scores]),
                   "dtw_median": float(np.median([c["dtw"] for c in scores])),
                   "diverged": int(sum(not math.isfinite(c["dtw"]) for c in scores)),
                   "clips": len(scores), "seconds": round(time.perf_counter() - t0, 1), "folds": folds}
            rows.append(row)
            bar.write(f"  {setting_text(setting)}: one-step {row['one_step']:.3f}, DTW {row['dtw']:.3f}")
    bar.close()
    return {"model": model, "labels": labels, "inner_folds": inner_folds, "outer_holdout": outer_holdout,
            "outer_held_out": sorted(dataset.clips[i].name for i in outer), "rows": rows, "chosen": choose(rows)}


def choose(rows: list[dict]) -> int:
    """Index of the row with the lowest mean DTW, ties broken by one-step (NaN counts as worst)."""
    def key(j):
        r = rows[j]
        return (np.inf if np.isnan(r["dtw"]) else r["dtw"], np.inf if np.isnan(r["one_step"]) else r["one_step"], j)

    return min(range(len(rows)), key=key)


# --- output -------------------------------------------------------------------------------
def setting_text(setting: dict) -> str:
    return ", ".join(f"{k}={json.dumps(v)}" for k, v in setting.items()) or "(base)"


def table(result: dict) -> str:
    lines = ["| setting | one-step | no-motion | rollout DTW | DTW median | diverged | seconds |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for j, r in enumerate(result["rows"]):
        mark = " **(chosen)**" if j == result["chosen"] else ""
        lines.append(f"| {setting_text(r['setting'])}{mark} | {r['one_step']:.3f} | {r['one_step_static']:.3f} | "
                     f"{r['dtw']:.3f} | {r['dtw_median']:.3f} | {r['diverged']}/{r['clips']} | {r['seconds']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        import torch

        torch.set_num_threads(1)
        settings = grid_settings(_json(args.grid, "grid"))
        base_cli, trainer_cli = _json(args.base, "base"), _json(args.trainer, "trainer")
        if not isinstance(base_cli, dict) or not isinstance(trainer_cli, dict):
            raise ConfigError("--base and --trainer must be JSON objects")
        params, trainer, features, standardizer = model_settings(args.model)
        if args.standardizer is not None:
            override = _json(args.standardizer, "standardizer")
            if not isinstance(override, dict):
                raise ConfigError("--standardizer must be a JSON object")
            standardizer = {**standardizer, **override}
        from smashg_torch.dynamics import model_class
        from smashg_torch.dynamics.lightning import trainer_settings
        from smashg_torch.features import FeatureSpec
        from smashg_torch.dynamics.fitting import standardizer_settings

        trainer = {**trainer, **trainer_cli}
        trainer_settings(trainer)
        standardizer_settings(standardizer)
        base = {**params, **base_cli}
        cls = model_class(args.model)
        for setting in settings:  # bad parameters fail before anything is fitted
            try:
                cls(**{**base, **setting})
            except TypeError as exc:
                raise ConfigError(f"model {args.model!r}, setting {setting_text(setting)}: bad parameters ({exc})") from None
        dataset = open_data(args.data)
        labels = resolve_labels(dataset, args.labels)
        try:
            spec = FeatureSpec(**features)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"features: {exc}") from None
        holdout = OUTER_HOLDOUT.get(dataset.kind, 1) if args.outer_holdout is None else args.outer_holdout
        inner_split(dataset, holdout, args.inner_folds)  # too few clips: fail before fitting
        print(f"{args.model} on {args.data} ({dataset.kind}, {len(labels)} of {len(dataset.labels)} labels), "
              f"{len(settings)} setting(s) x {args.inner_folds} inner folds; outer held-out: last {holdout} "
              f"clip(s) of each label, never used", flush=True)
        t0 = time.perf_counter()
        if args.ray:  # one Ray for the whole search (every fold's fit_models call joins it)
            from smashg_torch.scale import connect

            with connect(args.ray):
                result = tune(dataset, args.model, settings, labels, args.inner_folds, holdout, base, trainer, spec,
                              standardizer, progress=not args.no_progress, ray=args.ray)
        else:
            result = tune(dataset, args.model, settings, labels, args.inner_folds, holdout, base, trainer, spec,
                          standardizer, progress=not args.no_progress)
    except SmashgError as exc:  # ConfigError / DatasetError are SmashgErrors
        print(f"error: {exc}", file=sys.stderr)
        return 2
    unit = "mm" if dataset.kind == "hand" else "data units"
    print(f"\nmeans over {len(labels)} label(s) x {args.inner_folds} inner folds ({unit}; base {setting_text(base)}):\n")
    print(table(result))
    best = result["rows"][result["chosen"]]
    print(f"\nchosen: {setting_text(best['setting'])} (DTW {best['dtw']:.3f}, one-step {best['one_step']:.3f}); "
          f"{time.perf_counter() - t0:.0f} s")
    if args.out:
        result.update({"data": str(args.data), "trainer": trainer, "standardizer": standardizer,
                       "features": features if dataset.kind == "hand" else None})
        write_json(args.out, result)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
