"""Fit one dynamics model per gesture (plus one for all gestures) on a dataset."""
from __future__ import annotations

from typing import Iterable

import numpy as np

from ..data.dataset import Dataset
from ..dynamics import GestureModel, Standardizer, TrainData, model_class, new_run_id, transition_pairs
from ..errors import ConfigError, SmashgError
from ..features import FeatureSpec, dataset_states
from ..labels import ALL


STANDARDIZER_DEFAULTS = {"per": "shared", "fit_on": "frames", "constant": "fix"}
#: the study's code: a StandardScaler per gesture, fitted on the inputs of its pairs
STUDY_STANDARDIZER = {"per": "label", "fit_on": "inputs", "constant": "sklearn"}


def new_dynamics(model_name: str, params: dict | None = None):
    """A fresh :class:`~smashg_torch.dynamics.DynamicsModel` of the registered ``model_name``;
    an unknown model or bad hyperparameters (unknown, out of range) raise a one-line ConfigError."""
    cls = model_class(model_name)
    try:
        return cls(**(params or {}))
    except TypeError as exc:
        raise ConfigError(f"model {model_name!r}: bad parameters ({exc})") from None


def standardizer_settings(settings: dict | None) -> dict:
    """Defaults filled in and checked: ``per`` shared | label, ``fit_on`` frames | inputs,
    ``constant`` fix | sklearn (see :meth:`Standardizer.fit`)."""
    out = {**STANDARDIZER_DEFAULTS, **dict(settings or {})}
    unknown = set(out) - set(STANDARDIZER_DEFAULTS)
    if unknown:
        raise ConfigError(f"unknown standardizer setting(s) {', '.join(sorted(unknown))}; known: {', '.join(STANDARDIZER_DEFAULTS)}")
    choices = {"per": ("shared", "label"), "fit_on": ("frames", "inputs"), "constant": ("fix", "sklearn")}
    for key, allowed in choices.items():
        if out[key] not in allowed:
            raise ConfigError(f"standardizer.{key} must be one of {', '.join(allowed)}, got {out[key]!r}")
    return out


def fit_standardizer(states: list[np.ndarray], settings: dict | None = None) -> Standardizer:
    """A :class:`Standardizer` from (T, D) trajectories (NaN rows = dropped frames): on all
    valid frames (``fit_on="frames"``), or only on the inputs of valid pairs, the frames with
    a valid successor (``fit_on="inputs"``, as the study's code did)."""
    st = standardizer_settings(settings)
    if st["fit_on"] == "inputs":
        rows = transition_pairs(states)[0]
    else:
        rows = np.concatenate(states)
        rows = rows[np.isfinite(rows).all(axis=1)]
    if not len(rows):
        raise SmashgError("no valid frame to fit the standardiser on")
    return Standardizer.fit(rows, constant=st["constant"])


def fit_models(
    dataset: Dataset,
    gestures: Iterable[str],
    model_name: str = "krr",
    model_params: dict | None = None,
    spec: FeatureSpec | None = FeatureSpec(),
    train_idx: list[int] | None = None,
    progress=None,
    trainer: dict | None = None,
    standardizer: dict | None = None,
    order: int = 1,
    velocity_target: str = "auto",
    ray: str | None = None,
    workers: int = 1,
) -> dict[str, GestureModel]:
    """Fit a model per gesture on the training clips ``train_idx`` (default: all); ``ray``
    (local, auto or an address; the extra 'ray'): the gestures as Ray tasks; ``workers`` > 1:
    that many worker processes (each on one torch thread, as eflow always trains): the same models.

    By default one :class:`Standardizer` is fitted on the training frames of every gesture and
    shared by all models, so their fields live in one space (their vector fields can be drawn
    in one plane); ``standardizer={"per": "label"}`` fits one per gesture instead (the pooled
    "all" model then gets its own, on all its clips), ``fit_on`` and ``constant`` choose what
    it is fitted on and how constant features are treated (:func:`fit_standardizer`).
    :data:`STUDY_STANDARDIZER` is the study's code. All models of one call share one ``run_id``.
    ``order=2`` learns the second-order state (positions and velocities,
    :mod:`smashg_torch.dynamics.second_order`); the standardiser is then fitted on it, and
    ``velocity_target`` (auto | next | rate) says what the model's velocity half learns.
    """
    from .second_order import check_order, order_states, velocity_target as resolve_target

    order = check_order(order)
    if order == 2 and not getattr(model_class(model_name), "second_order", True):
        raise ConfigError(f"model {model_name!r} does not learn second-order states (state.order=2): its convergence "
                          f"guarantee is proved for first-order states only; use state.order=1, or krr, rff, gp or node")
    target = resolve_target(velocity_target, getattr(new_dynamics(model_name, model_params), "solver", "euler")) \
        if order == 2 else "rate"
    st = standardizer_settings(standardizer)
    model_class(model_name)  # an unknown model fails before anything is fitted
    spec = spec if dataset.kind == "hand" else None
    states = [order_states(s, order) for s in dataset_states(dataset, spec)]
    train_idx = list(range(len(dataset.clips))) if train_idx is None else list(train_idx)
    shared = fit_standardizer([states[i] for i in train_idx], st) if st["per"] == "shared" else None
    run_id = new_run_id()  # one run: every model of this call records the same id
    jobs = []
    for g in gestures:
        idx = [i for i in train_idx if g == ALL or dataset.clips[i].label == g]
        if not idx:
            raise SmashgError(f"no training clip of gesture {g!r}")
        std = shared if shared is not None else fit_standardizer([states[i] for i in idx], st)
        settings = dict(trainer or {})
        if settings.get("log_dir"):  # "{gesture}" in the folder name is filled in per model
            settings["log_dir"] = str(settings["log_dir"]).replace("{gesture}", g)
        info = {
            "train_clips": [dataset.clips[i].name for i in idx],
            "pairs": None,  # filled in by fit_one
            "dataset": str(dataset.root) if dataset.root else None,
            "labels": list(dataset.labels),
            "standardizer": st,
            "order": order,
            "velocity_target": target if order == 2 else None,
        }
        jobs.append(dict(gesture=g, trajectories=[std.transform(states[i]) for i in idx], standardizer=std, settings=settings,
                         model_name=model_name, model_params=model_params, target=target, order=order, info=info,
                         spec=spec.to_dict() if spec else None, run_id=run_id))
    if ray is None and workers > 1 and len(jobs) > 1:
        fitted = _in_processes(jobs, min(workers, len(jobs)))
    elif ray is None:
        fitted = map(fit_one, jobs)
    else:
        from ..scale.tasks import map_in_order  # the extra 'ray'

        fitted = map_in_order(fit_one, jobs, ray)
    models = {}
    for job, model in zip(jobs, fitted):
        models[job["gesture"]] = model
        if progress is not None:
            progress(job["gesture"])
    return models


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def _in_processes(jobs: list[dict], workers: int):
    """:func:`fit_one` of every job in ``workers`` forked processes, yielded in the jobs' order."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_one_thread) as pool:
        yield from pool.map(fit_one, jobs)


def fit_one(job: dict) -> GestureModel:
    """One gesture's model from its job (made by :func:`fit_models`: its standardised
    trajectories, standardiser, settings and what its ``info`` records)."""
    from .second_order import next_velocity_pairs

    data = TrainData.from_trajectories(job["trajectories"], trainer=job["settings"])
    if job["target"] == "next":  # the velocity half learns the next velocity, on the pairs alone
        data = TrainData(data.X, next_velocity_pairs(data.X, data.Y), [], [], data.trainer)
    dyn = new_dynamics(job["model_name"], job["model_params"])
    dyn.fit(data)
    info = dict(job["info"], pairs=int(len(data.X)))
    return GestureModel(dyn, job["standardizer"], job["gesture"], job["spec"], info, job["run_id"], job["order"], job["target"])
