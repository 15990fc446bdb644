"""The study's figures, in matplotlib (Agg, PNG), plus a skeleton view of poses.

- :func:`plot_vector_fields` (Figure 3): per gesture, the learned field stepped once on a
  grid in the plane of the first two principal components of all frames;
- :func:`plot_synthesis` (Figure 4): synthesised trajectories of one gesture in that plane
  and their feature sequences;
- :func:`plot_speeds` (Figure 5): one start at several speeds delta.
"""
from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from sklearn.decomposition import PCA  # noqa: E402

from ..dynamics import GestureModel  # noqa: E402
from ..fileio import atomic_write  # noqa: E402
from ..layout import BONES  # noqa: E402
from ..synthesis import rollout  # noqa: E402

_COLORS = plt.get_cmap("tab10").colors


def _save(fig, path: str | os.PathLike) -> Path:
    path = atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png"))
    plt.close(fig)
    return path


def fit_plane(frames: np.ndarray) -> PCA:
    """PCA with 2 components on (N, D) standardised frames (NaN rows dropped)."""
    frames = frames[np.isfinite(frames).all(axis=1)]
    return PCA(n_components=2).fit(frames)


def _scatter(ax, pca: PCA, frames_by_label: dict[str, np.ndarray], alpha=0.35):
    for i, (label, frames) in enumerate(frames_by_label.items()):
        p = pca.transform(frames[np.isfinite(frames).all(axis=1)])
        ax.scatter(p[:, 0], p[:, 1], s=4, color=_COLORS[i % 10], alpha=alpha, label=label, linewidths=0)


def legend(ax, **kwargs):
    """``ax.legend`` with every marker drawn opaque and large enough to see (the scatters are
    faint and tiny on purpose; their legend entries must not be)."""
    kwargs.setdefault("fontsize", 7)
    kwargs.setdefault("markerscale", 3)
    leg = ax.legend(**kwargs)
    for handle in getattr(leg, "legend_handles", getattr(leg, "legendHandles", [])):
        handle.set_alpha(1.0)
    return leg


def field_on_grid(model: GestureModel, pca: PCA, lo: np.ndarray, hi: np.ndarray, n: int = 50):
    """Grid (n*n, 2) over [lo, hi] in the plane, decoded to feature space, stepped once,
    projected back. Returns (grid, arrows) with arrows = projected step - grid."""
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    z = pca.inverse_transform(grid)
    return grid, pca.transform(model.step(z)) - grid


def _bounds(pca, frames_by_label, margin=0.1):
    allp = pca.transform(np.concatenate([f[np.isfinite(f).all(axis=1)] for f in frames_by_label.values()]))
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = margin * (hi - lo)
    return lo - pad, hi + pad


def plot_vector_fields(models: dict[str, GestureModel], pca: PCA, frames_by_label: dict[str, np.ndarray],
                       path, grid: int = 50) -> Path:
    """Figure 3: one panel per gesture model, arrows of one step over the scatter of all frames."""
    names = list(models)
    cols = min(3, len(names))
    rows = int(np.ceil(len(names) / cols))
    # constrained layout keeps each panel's colour bar, labels and title off its neighbours
    fig, axes = plt.subplots(rows, cols, figsize=(5.6 * cols, 4.5 * rows), squeeze=False, layout="constrained")
    lo, hi = _bounds(pca, frames_by_label)
    for ax, g in zip(axes.flat, names):
        _scatter(ax, pca, frames_by_label, alpha=0.25)
        pts, arrows = field_on_grid(models[g], pca, lo, hi, grid)
        # one step can span many grid cells: scale so the longest arrow covers 3 cells; colour = true length
        norm = np.linalg.norm(arrows, axis=1)
        shrink = max(norm.max() / (3 * (hi[0] - lo[0]) / (grid - 1)), 1e-12)
        q = ax.quiver(pts[:, 0], pts[:, 1], arrows[:, 0], arrows[:, 1], norm, angles="xy", scale_units="xy",
                      scale=shrink, cmap="viridis", width=0.0022, alpha=0.9)
        fig.colorbar(q, ax=ax, fraction=0.046, pad=0.02).set_label("true step length (PC units)", fontsize=8)
        ax.text(0.01, 0.01, f"arrows x{1 / shrink:.2g}", transform=ax.transAxes, fontsize=7)
        ax.set_title(f"vector field: {g}")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_xlabel("PC 1")
        ax.set_ylabel("PC 2")
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    legend(axes.flat[0], loc="best")
    fig.suptitle(f"Learned dynamics: one step on a {grid}x{grid} grid in the plane of the first two principal components\n"
                 "(arrows: the projected step, shortened by the factor shown; colour: its true length)")
    return _save(fig, path)


def plot_synthesis(model: GestureModel, z: np.ndarray, pca: PCA, frames_by_label: dict[str, np.ndarray],
                   train_z: list[np.ndarray], feature_names: list[str], path, n_features: int = 6,
                   keypoints: np.ndarray | None = None, bands: bool = False) -> Path:
    """Figure 4: synthesised trajectories ``z`` (N, T, D) in the PCA plane, and the
    ``n_features`` features that vary most in the gesture's training clips over time; with
    the syntheses' ``keypoints`` (N, T, 21, 3), a last column draws their first and last hands
    (so a broken hand shows). ``bands``: ``z`` are samples (e.g. from the posterior,
    :mod:`smashg_torch.synthesis.posterior`); the feature panels show their mean +- 2 standard
    deviations per step as a band instead of each trajectory, and the plane their mean on top."""
    hands = keypoints is not None
    fig = plt.figure(figsize=(15 + 4.5 * hands, 6))
    cols = (n_features + 1) // 2
    gs = fig.add_gridspec(2, 1 + cols + hands, width_ratios=[2.2] + [1] * cols + [2.6] * hands, hspace=0.3)
    if hands:
        for row, (t, which) in enumerate(((0, "first"), (-1, "last"))):
            a = fig.add_subplot(gs[row, -1])
            shown = keypoints[:5]  # a few hands side by side (overlaid, noisy starts were a tangle)
            width = max(float(np.ptp(kp[t][:, 0])) for kp in shown) * 1.25 + 1e-9
            for i, kp in enumerate(shown):
                draw_skeleton(a, kp[t] - kp[t, :1] + [i * width, 0.0, 0.0], color=f"C{i % 10}", lw=1)
            a.set_aspect("equal")
            a.invert_yaxis()
            a.set_xticks([])
            a.set_yticks([])
            a.set_title(f"{which} hands ({len(shown)} of {len(keypoints)}, side by side)", fontsize=9)
    ax = fig.add_subplot(gs[:, 0])
    _scatter(ax, pca, frames_by_label, alpha=0.2)
    for i, traj in enumerate(z):
        p = pca.transform(traj)
        ax.plot(p[:, 0], p[:, 1], "-", color="C3", lw=0.6 if bands else 1.2, alpha=0.45 if bands else 0.9,
                label=("posterior samples" if bands else "synthesised") if i == 0 else None)
        ax.plot(p[0, 0], p[0, 1], "o", color="C3", ms=4)
    if bands:
        pm = pca.transform(z.mean(axis=0))
        ax.plot(pm[:, 0], pm[:, 1], "-", color="k", lw=2.2, label="mean of the samples")
    ax.set_title(f"{len(z)} {'sampled' if bands else 'synthesised'} '{model.gesture}' trajectories (o = start)")
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    legend(ax)
    stacked = np.concatenate([t[np.isfinite(t).all(axis=1)] for t in train_z])
    top = np.argsort(stacked.std(axis=0))[::-1][:n_features]
    for k, fi in enumerate(top):
        a = fig.add_subplot(gs[k % 2, 1 + k // 2])
        for t in train_z:
            a.plot(t[:, fi], color="0.7", lw=0.8)
        if bands:
            m, sd = z[:, :, fi].mean(axis=0), z[:, :, fi].std(axis=0)
            a.fill_between(np.arange(len(m)), m - 2 * sd, m + 2 * sd, color="C3", alpha=0.25, lw=0)
            a.plot(m, color="C3", lw=1.5)
        else:
            for traj in z:
                a.plot(traj[:, fi], color="C3", lw=1)
        a.set_title(feature_names[fi] if fi < len(feature_names) else f"feature {fi}", fontsize=9)
        if k % 2 == 1 or k == len(top) - 1:  # the bottom row only: a top-row label sat on the title below it
            a.set_xlabel("step", fontsize=8)
    fig.suptitle("Posterior samples: mean +- 2 sd (red band) against the training clips (grey), standardised units" if bands
                 else "Synthesis (red) against the training clips (grey), standardised units")
    return _save(fig, path)


def plot_speeds(model: GestureModel, z0: np.ndarray, pca: PCA, frames_by_label: dict[str, np.ndarray],
                path, deltas=(0.5, 1.0, 1.5), steps: int = 30, feature: int = 0, feature_name: str = "") -> Path:
    """Figure 5: one start ``z0`` (D,) rolled out at each delta; the PCA plane and one feature."""
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 5))
    _scatter(ax, pca, frames_by_label, alpha=0.2)
    for i, d in enumerate(deltas):
        traj = rollout(model, z0[None], steps=steps, delta=d)[0]
        p = pca.transform(traj)
        ax.plot(p[:, 0], p[:, 1], ".-", color=f"C{i}", lw=1.2, ms=4, label=f"delta = {d}")
        ax2.plot(np.arange(steps + 1), traj[:, feature], ".-", color=f"C{i}", label=f"delta = {d}")
    ax.set_title(f"'{model.gesture}': one start at several speeds ({steps} steps)")
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    legend(ax, fontsize=8, markerscale=1)
    ax2.set_title(f"feature '{feature_name or feature}' per step")
    ax2.set_xlabel("step")
    ax2.legend(fontsize=8)
    return _save(fig, path)


def draw_skeleton(ax, keypoints: np.ndarray, color="k", lw=1.5, label=None):
    """Draw (21, 3) keypoints projected on the image plane (x right, y down)."""
    for b, (p, c) in enumerate(BONES):
        ax.plot(keypoints[[p, c], 0], keypoints[[p, c], 1], "-", color=color, lw=lw, label=label if b == 0 else None)
    ax.plot(keypoints[:, 0], keypoints[:, 1], ".", color=color, ms=3)


def plot_end_poses(real: dict[str, np.ndarray], synth: dict[str, np.ndarray], path) -> Path:
    """Per gesture, the first and last pose of a real clip and of a synthesised one
    (each (T, 21, 3), wrist-centred), drawn in the image plane."""
    names = list(real)
    fig, axes = plt.subplots(2, len(names), figsize=(2.6 * len(names), 5.4), squeeze=False)
    for j, g in enumerate(names):
        for i, (which, t) in enumerate((("first", 0), ("last", -1))):
            ax = axes[i, j]
            draw_skeleton(ax, real[g][t] - real[g][t, :1], color="0.55", label="real")
            if g in synth:
                draw_skeleton(ax, synth[g][t] - synth[g][t, :1], color="C3", label="synthesised")
            ax.set_aspect("equal")
            ax.invert_yaxis()
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{g} ({which})", fontsize=9)
    axes[0, 0].legend(fontsize=7, loc="lower left")
    fig.suptitle("First and last poses: real clip (grey) and synthesised from its first frame (red)")
    return _save(fig, path)
