"""Plots for rollouts on a time axis and for solver comparisons (matplotlib, Agg, PNG).

Unlike :mod:`smashg_torch.analysis.plots`, which counts steps, these plots put every
trajectory on its true time axis ``t = k * delta`` (in frames of the training data), so runs
at different speeds and the training clips can be read against one another. Trajectories
that diverge are drawn up to the last point inside ``bound`` (and marked with an x).
"""
from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .plots import _save, _scatter, fit_plane, legend  # noqa: E402


def drawable(traj: np.ndarray, bound: float = np.inf) -> int:
    """Number of leading frames of ``traj`` (T, D) that are finite and within ``bound``."""
    with np.errstate(invalid="ignore"):
        ok = (np.abs(traj) <= bound).all(axis=1) & np.isfinite(traj).all(axis=1)
    bad = np.flatnonzero(~ok)
    return int(bad[0]) if len(bad) else len(traj)


def top_features(train_z: list[np.ndarray], k: int) -> np.ndarray:
    """Indices of the ``k`` features that vary most over the training clips (T, D) each."""
    stacked = np.concatenate([t[np.isfinite(t).all(axis=1)] for t in train_z])
    return np.argsort(stacked.std(axis=0))[::-1][:k]


def plot_rollout(z: np.ndarray, times: np.ndarray, frames_by_label: dict[str, np.ndarray], train_z: list[np.ndarray],
                 feature_names: list[str], path: str | os.PathLike, title: str = "", n_features: int = 6,
                 bound: float = np.inf) -> Path:
    """Rollouts ``z`` (N, T, D) at ``times`` (T,): the PCA plane of ``frames_by_label`` and the
    ``n_features`` features that vary most in ``train_z`` (grey, one time unit per frame)."""
    pca = fit_plane(np.concatenate(list(frames_by_label.values())))
    cols = (n_features + 1) // 2
    fig = plt.figure(figsize=(15, 6))
    gs = fig.add_gridspec(2, 1 + cols, width_ratios=[2.2] + [1] * cols, hspace=0.4)
    ax = fig.add_subplot(gs[:, 0])
    _scatter(ax, pca, frames_by_label, alpha=0.2)
    for i, traj in enumerate(z):
        m = drawable(traj, bound)
        if m == 0:
            continue
        p = pca.transform(traj[:m])
        ax.plot(p[:, 0], p[:, 1], "-", color="k", lw=1.2, alpha=0.9, label="rollout" if i == 0 else None)
        ax.plot(p[0, 0], p[0, 1], "o", color="k", ms=4)
        if m < len(traj):
            ax.plot(p[-1, 0], p[-1, 1], "x", color="C3", ms=8, mew=2)
    ax.set_title("PCA plane of the dataset's frames (o = start, x = diverged)", fontsize=10)
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    legend(ax)
    for k, fi in enumerate(top_features(train_z, n_features)):
        a = fig.add_subplot(gs[k % 2, 1 + k // 2])
        for t in train_z:
            a.plot(np.arange(len(t)), t[:, fi], color="0.7", lw=0.8)
        for traj in z:
            m = drawable(traj, bound)
            a.plot(times[:m], traj[:m, fi], color="C3", lw=1)
        a.set_title(feature_names[fi] if fi < len(feature_names) else f"feature {fi}", fontsize=9)
        a.set_xlabel("time (frames)", fontsize=8)
    fig.suptitle((title + "\n" if title else "") + "rollouts (red) against the training clips (grey), standardised units")
    return _save(fig, path)


def plot_solver_speeds(runs: dict[float, np.ndarray], ref_times: np.ndarray, ref: np.ndarray,
                       frames_by_label: dict[str, np.ndarray], feature: int, path: str | os.PathLike,
                       feature_name: str = "", title: str = "", bound: float = np.inf) -> Path:
    """Figure-5 style: one start integrated at several deltas (``runs``: delta -> (T_d, D) on
    ``t = k * delta``) and the reference (``ref`` (T, D) at ``ref_times``); left the PCA plane,
    right feature ``feature`` against time."""
    pca = fit_plane(np.concatenate(list(frames_by_label.values())))
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 5))
    _scatter(ax, pca, frames_by_label, alpha=0.2)
    cmap = plt.get_cmap("viridis")
    for i, (d, traj) in enumerate(sorted(runs.items())):
        color = cmap(i / max(len(runs) - 1, 1))
        m = drawable(traj, bound)
        t = np.arange(len(traj)) * d
        label = f"delta = {d:g}" + ("" if m == len(traj) else " (diverged)")
        if m:
            p = pca.transform(traj[:m])
            ax.plot(p[:, 0], p[:, 1], ".-", color=color, lw=1.1, ms=3, label=label)
            ax2.plot(t[:m], traj[:m, feature], ".-", color=color, lw=1.1, ms=3, label=label)
            if m < len(traj):
                ax.plot(p[-1, 0], p[-1, 1], "x", color="C3", ms=8, mew=2)
                ax2.plot(t[m - 1], traj[m - 1, feature], "x", color="C3", ms=8, mew=2)
    m = drawable(ref, bound)
    if m:
        p = pca.transform(ref[:m])
        ax.plot(p[:, 0], p[:, 1], "--", color="k", lw=1.5, label="reference (dopri5)")
        ax.plot(p[0, 0], p[0, 1], "o", color="k", ms=5)
        ax2.plot(ref_times[:m], ref[:m, feature], "--", color="k", lw=1.5, label="reference (dopri5)")
    ax.set_title("PCA plane (o = start, x = diverged)", fontsize=10)
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    legend(ax, markerscale=1)
    ax2.set_title(f"feature '{feature_name or feature}' over time", fontsize=10)
    ax2.set_xlabel("time (frames of the training data)")
    ax2.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return _save(fig, path)
