"""Cross-validation of a dynamics model on every gesture of a dataset.

In: a :class:`~smashg_torch.data.dataset.Dataset` (at least 2 clips of every gesture), a model
name and its parameters, or a composed ``configs/evaluate.yaml``. Out: the JSON-able metrics
(per clip, per gesture, overall; recognition and its confusion matrix; hand validity), and
optionally the scored rollouts in the dataset format; :func:`evaluate_config` also writes the
report (:mod:`smashg_torch.analysis.reports`).

Leave-one-clip-out per gesture, fitted efficiently: fold j holds out clip j (by sorted clip
name) of every gesture at once and fits one model per gesture on the remaining clips, with the
standardiser fitted on that fold's training clips only. ``folds=N`` groups the clips into N
folds (clip j of a gesture goes to fold j mod N), so that only N folds are fitted; by default
there is one fold per clip (true leave-one-out). Either way every clip is held out exactly
once. For each held-out clip: the one-step error, the k-step error (from every valid frame),
the full rollout from its first frame (per-frame, DTW and final-pose errors), and the gesture
recognised by the fold's models (lowest one-step error, or highest log-likelihood for models
that offer one). The rollouts it scores are one per held-out clip, named as it, from its
first valid frame for as many frames as it has, their provenance naming the fold, the model
(and parameters) and the held-out clip.
"""
from __future__ import annotations

import math
import platform
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from .. import __version__
from ..cli import check_output_folder
from ..data.dataset import Dataset
from ..options import resolve_jobs  # noqa: F401  (also importable from here, as before)
from ..errors import ConfigError, SmashgError

# torch, scikit-learn and the models are imported when first needed, so that a bad option
# is reported at once

RECOGNITION = ("auto", "one_step", "likelihood")
#: the longest multi-step horizon (a clip shorter than k + 1 frames has no k-step error)
MAX_K = 1000
#: the per-clip scalar metrics, in table order (``one_step_clean`` and ``noise_floor`` only
#: for synthetic hand clips that carry their noise-free truth)
METRICS = ("one_step", "one_step_static", "k_step", "rollout", "dtw", "final", "one_step_rmse_std",
           "one_step_clean", "noise_floor", "end_long", "end_spread", "drift")


def assign_folds(dataset: Dataset, folds: int | None = None) -> tuple[list[int], int]:
    """The fold of every clip, and the number of folds.

    Clip j (by sorted name) of each gesture goes to fold ``j mod folds``; ``folds=None``
    means one fold per clip of the largest gesture (leave-one-out). Every gesture needs at
    least 2 clips, so that each fold keeps a training clip of every gesture.
    """
    by_label = {g: sorted((i for i, c in enumerate(dataset.clips) if c.label == g), key=lambda i: dataset.clips[i].name)
                for g in dataset.labels}
    for g, idx in by_label.items():
        if len(idx) < 2:
            raise SmashgError(f"gesture {g!r} has {len(idx)} clip{'s' if len(idx) != 1 else ''}; "
                              "cross-validation needs at least 2 clips of every gesture")
    most = max(len(idx) for idx in by_label.values())
    if folds is None:
        folds = most
    if isinstance(folds, bool) or not isinstance(folds, (int, np.integer)) or not 2 <= folds <= most:
        raise ConfigError(f"folds must be an integer from 2 to {most} (the most clips of any gesture; "
                          f"null for leave-one-out), got {folds!r}")
    fold_of = [-1] * len(dataset.clips)
    for idx in by_label.values():
        for j, i in enumerate(idx):
            fold_of[i] = j % int(folds)
    return fold_of, int(folds)


def check_options(model_name: str, params: dict | None, k, recognition: str) -> tuple[type, str]:
    """Validate everything that can be checked before fitting; returns (class, method)."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= MAX_K:
        raise ConfigError(f"k (the multi-step horizon) must be an integer >= 1 and <= {MAX_K}, got {k!r}")
    if recognition not in RECOGNITION:
        raise ConfigError(f"unknown recognition {recognition!r}; choose one of {', '.join(RECOGNITION)}")
    from ..dynamics.fitting import new_dynamics
    from .recognition import has_likelihood

    cls = type(new_dynamics(model_name, params))  # bad hyperparameters fail here, before any fold is fitted
    likely = has_likelihood(cls)
    if recognition == "likelihood" and not likely:
        raise ConfigError(f"model {model_name!r} has no log_likelihood; use recognition=one_step (or auto)")
    return cls, ("likelihood" if likely else "one_step") if recognition == "auto" else recognition


def _mean(values) -> float:
    """Mean ignoring NaN (a clip too short for the horizon); a diverged clip (inf) makes it inf."""
    arr = np.asarray(values, dtype=np.float64)
    arr = arr[~np.isnan(arr)]
    return float(arr.mean()) if len(arr) else float("nan")


def aggregate(rows: list[dict], k: int) -> dict:
    """Means of the per-clip metrics of ``rows`` (NaN ignored, see :func:`_mean`), the k-step horizon curve, the
    diverged rollouts and the recognition accuracy."""
    out = {"clips": len(rows)}
    for key in METRICS:
        if rows and all(key in r for r in rows):
            out[key] = _mean([r[key] for r in rows])
    horizon = np.array([r["horizon"] for r in rows], dtype=np.float64).reshape(len(rows), k)
    out["horizon"] = [_mean(horizon[:, h]) for h in range(k)]
    out["diverged"] = sum(1 for r in rows if r["diverged"])
    out["recognition_accuracy"] = float(np.mean([r["predicted"] == r["label"] for r in rows])) if rows else float("nan")
    return out


def finite_or_none(obj):
    """JSON has no NaN: non-finite floats become null."""
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def cross_validate(
    dataset: Dataset,
    model_name: str = "krr",
    params: dict | None = None,
    spec=None,
    trainer: dict | None = None,
    folds: int | None = None,
    k: int = 5,
    recognition: str = "auto",
    progress: bool = True,
    standardizer: dict | None = None,
    rollouts: str | Path | None = None,
    validity: bool = True,
    order: int = 1,
    velocity_target: str = "auto",
    jobs: int | str = 1,
    ray: str | None = None,
) -> dict:
    """Cross-validate ``model_name`` on ``dataset`` (see the module docstring); returns the
    JSON-able metrics (what ``metrics.json`` holds; non-finite values as None).

    ``spec``: the feature transform for hand clips (default ``FeatureSpec()``; ignored for
    state data). ``trainer`` settings go to every fit; without a ``log_dir``, training logs go to a
    temporary folder removed at the end. ``progress``: a tqdm bar over the folds (shown only
    on a terminal). ``standardizer``: settings for :func:`~smashg_torch.dynamics.fitting.fit_standardizer`.
    ``rollouts``: a folder to write the scored rollouts to (see :func:`_rollout_clip`), or None.
    ``validity``: for hand data, the hand validity (:mod:`smashg_torch.analysis.validity`) of
    every scored rollout against its held-out clip, and of the held-out clips themselves.
    ``order``: 2 learns positions and velocities (:mod:`smashg_torch.dynamics.second_order`),
    ``velocity_target`` what their velocity half learns. ``jobs``: folds fitted at once in worker
    processes (``"auto"``: one per core, at most 4); the metrics are those of ``jobs=1``.
    ``ray``: run the folds as Ray tasks instead (local, auto or a cluster's address; the extra
    'ray', :mod:`smashg_torch.scale.tasks`); the metrics are again the plain run's.
    """
    t_start = time.perf_counter()
    fold_of, n_folds = assign_folds(dataset, folds)
    _, method = check_options(model_name, params, k, recognition)
    k = int(k)

    from tqdm.auto import tqdm

    from .recognition import confusion_matrix
    from ..features import FeatureSpec

    spec = (spec or FeatureSpec()) if dataset.kind == "hand" else None
    labels = list(dataset.labels)
    jobs = resolve_jobs(jobs, n_folds)
    if ray is not None:
        from ..scale import check_address, require_ray

        ray = check_address(ray)
        require_ray()
    rows, assignments, fit_seconds, kept, real_rows = [], [], 0.0, [], []
    user_log_dir = (trainer or {}).get("log_dir")
    with tempfile.TemporaryDirectory(prefix="smashg-evaluate-") as tmp:
        job = dict(dataset=dataset, fold_of=fold_of, labels=labels, model_name=model_name, params=params, spec=spec,
                   trainer=trainer, log_root=str(user_log_dir or tmp), standardizer=standardizer, order=order,
                   velocity_target=velocity_target, k=k, method=method, keep=rollouts is not None, validity=validity)
        per_fold_lines = bool(progress) and not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty())
        where = f" (Ray: {ray})" if ray is not None else (f" ({jobs} jobs)" if jobs > 1 else "")
        bar = tqdm(total=n_folds, desc=f"{model_name}: folds{where}", unit="fold",
                   disable=None if progress else True, file=sys.stderr, dynamic_ncols=True)
        results = {}
        try:
            if ray is not None:
                from ..scale.tasks import fold_results

                stream = fold_results(job, n_folds, ray)
            else:
                stream = _fold_results(job, n_folds, jobs)
            for fold, res in stream:
                results[fold] = res
                done = [r["predicted"] == r["label"] for f in results for r in results[f]["rows"]]
                bar.update(1)
                bar.set_postfix(accuracy=f"{np.mean(done):.0%}")
                if per_fold_lines:  # no bar off a terminal: one line per fold, so a log shows progress
                    print(f"{model_name}: fold {fold + 1}/{n_folds} done ({len(res['rows'])} clips held out, "
                          f"{res['seconds']:.1f} s); {len(results)}/{n_folds} folds, recognised so far "
                          f"{np.mean(done):.0%} of {len(done)}", file=sys.stderr, flush=True)
        finally:
            bar.close()
        for fold in sorted(results):  # in fold order, whatever order the jobs finished in
            res = results[fold]
            rows += res["rows"]
            assignments.append(res["assignment"])
            fit_seconds += res["fit_seconds"]
            kept += res["kept"]
            real_rows += res["real_rows"]
    rows.sort(key=lambda r: (labels.index(r["label"]), r["name"]))
    valid_summary = None
    if real_rows:
        from . import validity as V

        synth = V.summarise([r["validity"] for r in rows if "validity" in r])
        real = V.summarise(real_rows)
        valid_summary = {"rollouts": synth, "real": real, "compare": V.compare(synth, real)}
    if rollouts is not None:
        from ..data.dataset import save_dataset

        kept.sort(key=lambda c: (labels.index(c.label), c.name))
        save_dataset(Dataset(kept, labels, description=f"{model_name} rollouts of the held-out clips from their first frame "
                             f"({n_folds}-fold cross-validation)"), rollouts, overwrite=True)
    conf = confusion_matrix([(r["label"], r["predicted"]) for r in rows], labels)
    n_models = n_folds * len(labels)
    result = {
        "version": __version__,
        "dataset": str(dataset.root) if dataset.root else None,
        "kind": dataset.kind,
        "units": "mm" if spec is not None else "units",
        "labels": labels,
        "model": {"name": model_name, "params": dict(params or {})},
        "state": {"order": int(order), "velocity_target": velocity_target if int(order) == 2 else None},
        "folds": n_folds,
        "leave_one_out": max(Counter((c.label, f) for c, f in zip(dataset.clips, fold_of)).values()) == 1,
        "k": k,
        "recognition": {
            "method": method,
            "accuracy": float(np.trace(conf) / conf.sum()),
            "chance": 1.0 / len(labels),
            "clips": int(conf.sum()),
            "labels": labels,
            "confusion": conf.tolist(),
        },
        "per_gesture": {g: aggregate([r for r in rows if r["label"] == g], k) for g in labels},
        "overall": aggregate(rows, k),
        "validity": valid_summary,
        "clips": rows,
        "fold_assignments": assignments,
        "timing": {
            "fit_seconds": fit_seconds,
            "models_fitted": n_models,
            "fit_seconds_per_model": fit_seconds / n_models,
            "wall_seconds": time.perf_counter() - t_start,
        },
        "machine": f"{platform.machine()}, Python {platform.python_version()}",
    }
    return finite_or_none(result)


def _rollout_clip(model, clip, t0: int, traj: np.ndarray, model_name: str, params, fold: int, dataset: Dataset):
    """The scored rollout of held-out ``clip`` (from its first valid frame ``t0``, as many steps
    as the clip has) as a clip of the dataset format, named and labelled as the held-out clip,
    its provenance naming the fold, the model and the held-out clip."""
    from .evaluation import rollout_clip

    return rollout_clip(model, clip, t0, traj, model_name, {
        "command": "smashg_torch.evaluate", "fold": int(fold), "model_params": dict(params or {}),
        "dataset": str(dataset.root) if dataset.root else None, "train_clips": list(model.info.get("train_clips", []))})


def _fold_results(job: dict, n_folds: int, jobs: int):
    """(fold, result) of every fold: in this process one after the other, or in ``jobs`` worker
    processes (each on one torch thread), as they finish."""
    if jobs == 1:
        for fold in range(n_folds):
            yield fold, run_fold(job, fold)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_worker_init) as pool:
        futures = {pool.submit(run_fold, job, fold): fold for fold in range(n_folds)}
        try:
            for future in as_completed(futures):
                yield futures[future], future.result()
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)  # the jobs share the cores: one thread each


def run_fold(job: dict, fold: int) -> dict:
    """Fit fold ``fold``'s models (every gesture, on the other folds' clips) and score its
    held-out clips: their metric rows, the fold's assignment, the fit time, the scored rollouts
    (``job["keep"]`` or validity) and the real clips' validity rows."""
    from .evaluation import clip_metrics, end_states, first_frame_rollout, horizon_errors, settling
    from .recognition import recognise_by
    from ..dynamics.fitting import fit_models

    t_fold = time.perf_counter()
    dataset, fold_of, labels, spec = job["dataset"], job["fold_of"], job["labels"], job["spec"]
    model_name, params, k, method = job["model_name"], job["params"], job["k"], job["method"]
    test_idx = [i for i, f in enumerate(fold_of) if f == fold]
    train_idx = [i for i, f in enumerate(fold_of) if f != fold]
    settings = dict(job["trainer"] or {})
    settings["log_dir"] = str(Path(job["log_root"]) / f"fold{fold:02d}" / "{gesture}")
    t0 = time.perf_counter()
    models = fit_models(dataset, labels, model_name, params, spec, train_idx, trainer=settings,
                        standardizer=job["standardizer"], order=job["order"], velocity_target=job["velocity_target"])
    fit_seconds = time.perf_counter() - t0
    trained = sorted({name for m in models.values() for name in m.info["train_clips"]})
    assignment = {"fold": fold, "held_out": sorted(dataset.clips[i].name for i in test_idx), "train": trained}
    rows, kept, real_rows = [], [], []
    for i in test_idx:
        clip = dataset.clips[i]
        model = models[clip.label]
        row = {"name": clip.name, "label": clip.label, "fold": fold}
        with np.errstate(all="ignore"):  # a diverging rollout is a result (inf), not a crash
            t_first, traj = first_frame_rollout(model, clip)
            row.update(clip_metrics(model, clip, rollout_from=(t_first, traj)))
            row["diverged"] = not all(np.isfinite(row[key]) for key in ("rollout", "dtw", "final"))
            for key in ("rollout", "dtw", "final"):  # NaN here only from a rollout that blew up
                row[key] = float(np.inf) if np.isnan(row[key]) else row[key]
            ends = end_states(model, [dataset.clips[j] for j in train_idx if dataset.clips[j].label == clip.label])
            row.update(settling(model, clip, ends))
            h = horizon_errors(model, clip, k)
            row["k_step"] = float(h[-1])
            row["horizon"] = [float(v) for v in h]
            pred, scores = recognise_by(models, clip, method)
        row["predicted"] = pred
        row["scores"] = {g: float(s) for g, s in scores.items()}
        rows.append(row)
        if job["keep"] or (job["validity"] and spec is not None):
            made = _rollout_clip(model, clip, t_first, traj, model_name, params, fold, dataset)
            if job["keep"]:
                kept.append(made)
            if job["validity"] and spec is not None:
                from . import validity as V

                real_kp = clip.keypoints[clip.mask]
                row["validity"] = V.trajectory_validity(made.keypoints[made.mask], model, traj, ref=real_kp)
                real_rows.append(V.trajectory_validity(real_kp))
    return {"rows": rows, "assignment": assignment, "fit_seconds": fit_seconds, "kept": kept, "real_rows": real_rows,
            "seconds": time.perf_counter() - t_fold}



def evaluate_config(cfg) -> tuple[dict, dict[str, Path]]:
    """Evaluate as the evaluate config ``cfg`` says and write the report to ``cfg.out``
    (:func:`~smashg_torch.analysis.reports.write_report`, and the rollouts to ``out/rollouts``
    unless ``rollouts=false``); returns the metrics and the files written."""
    from omegaconf import OmegaConf

    from ..data.builtin import open_dataset
    from ..dynamics.checkpoints import features_config, standardizer_config, state_config
    from ..dynamics.lightning import trainer_settings
    from .reports import write_report

    # cheap checks before the data is opened or anything fitted: the output folder, k, the trainer
    check_output_folder(cfg.out, "out")
    params = OmegaConf.to_container(cfg.model.params, resolve=True) if cfg.model.get("params") is not None else {}
    check_options(cfg.model.name, params, cfg.k, cfg.recognition)
    resolve_jobs(cfg.get("jobs", 1), 1)  # a bad jobs value is reported before any work
    if cfg.get("ray") is not None:  # and a bad ray value, or Ray missing
        from ..scale import check_address, require_ray

        check_address(cfg.ray)
        require_ray()
    trainer_settings(OmegaConf.to_container(cfg.trainer, resolve=True))
    dataset = open_dataset(cfg.data.path, cfg.data.generate, cfg.data.n_clips, cfg.data.seed)
    assign_folds(dataset, cfg.folds)  # cheap checks first: a bad folds value or too few clips
    spec = features_config(cfg)
    trainer = OmegaConf.to_container(cfg.trainer, resolve=True)
    result = cross_validate(dataset, cfg.model.name, params, spec, trainer, cfg.folds, cfg.k, cfg.recognition,
                            progress=cfg.get("progress", True), standardizer=standardizer_config(cfg),
                            rollouts=Path(cfg.out) / "rollouts" if cfg.get("rollouts", True) else None,
                            validity=bool(cfg.get("validity", True)), jobs=cfg.get("jobs", 1), ray=cfg.get("ray"),
                            **state_config(cfg))
    return result, write_report(result, cfg.out, OmegaConf.to_yaml(cfg, resolve=True))
