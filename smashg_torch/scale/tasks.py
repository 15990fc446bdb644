"""Folds and gestures as Ray tasks: ``evaluate ray=...`` and ``train gesture=all ray=...``.

Each task runs exactly what the plain run runs for one fold
(:func:`smashg_torch.analysis.crossval.run_fold`) on one torch thread, as the plain run's
worker processes do, so the metrics are the plain run's; the job (the dataset and settings) is
put in Ray's object store once and shared by every task.
"""
from __future__ import annotations

from . import connect


def _one_thread():
    import torch

    torch.set_num_threads(1)


def _fold(job: dict, fold: int) -> dict:
    from ..analysis.crossval import run_fold

    _one_thread()
    return run_fold(job, fold)


def fold_results(job: dict, n_folds: int, address: str):
    """(fold, result) of every fold as its Ray task finishes (one CPU each)."""
    with connect(address) as ray:
        task = ray.remote(num_cpus=1, max_retries=2)(_fold)
        shared = ray.put(job)
        pending = {task.remote(shared, fold): fold for fold in range(n_folds)}
        try:
            while pending:
                finished, _ = ray.wait(list(pending), num_returns=1)
                for ref in finished:
                    yield pending.pop(ref), ray.get(ref)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)


def _call(fn, item):
    _one_thread()
    return fn(item)


def map_in_order(fn, items: list, address: str):
    """``fn(item)`` for every item as Ray tasks (one CPU each, on one torch thread, as the
    training of eflow always is), yielded in the items' order."""
    with connect(address) as ray:
        task = ray.remote(num_cpus=1, max_retries=2)(_call)
        refs = [task.remote(fn, item) for item in items]
        try:
            for ref in refs:
                yield ray.get(ref)
        finally:
            for ref in refs:
                ray.cancel(ref, force=True)
