"""Gesture recognition figure: the confusion matrix of held-out clips (matplotlib, PNG)."""
from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..fileio import atomic_write  # noqa: E402


def plot_confusion(matrix, labels: list[str], path: str | os.PathLike, title: str = "") -> Path:
    """Counts ``matrix[true, predicted]`` as a heat map, each cell annotated with its count
    (and the row's share of it); rows are the true gestures. Written atomically to ``path``."""
    m = np.asarray(matrix, dtype=float)
    rows = m.sum(axis=1, keepdims=True)
    share = np.divide(m, rows, out=np.zeros_like(m), where=rows > 0)
    n = len(labels)
    fig, ax = plt.subplots(figsize=(1.1 * n + 2.4, 1.0 * n + 1.6))
    im = ax.imshow(share, cmap="Blues", vmin=0.0, vmax=1.0)
    for i in range(n):
        for j in range(n):
            if m[i, j] or i == j:
                ax.text(j, i, f"{int(m[i, j])}\n{share[i, j]:.0%}", ha="center", va="center", fontsize=8,
                        color="white" if share[i, j] > 0.6 else "black")
    ax.set_xticks(range(n), labels, rotation=40, ha="right")
    ax.set_yticks(range(n), [f"{g} ({int(r)})" for g, r in zip(labels, rows[:, 0])])
    ax.set_xlabel("recognised as")
    ax.set_ylabel("true gesture (clips)")
    acc = np.trace(m) / m.sum() if m.sum() else float("nan")
    ax.set_title(f"{title}: accuracy {acc:.0%}" if title else f"accuracy {acc:.0%}")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="share of the row")
    path = atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png"))
    plt.close(fig)
    return path
