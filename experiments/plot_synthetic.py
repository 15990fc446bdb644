"""Draw the first and last frame of one synthetic clip per gesture (image-plane x/y, y down).

    python experiments/plot_synthetic.py out.png [--seed 0] [--index 0] [--side]

``--side`` adds a side view (z/y) of the last frame, to see depth (e.g. the thumb in front of
the fingers), which the image plane hides.
"""
from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from smashg_torch.data.synthetic import GESTURE_NAMES, generate_dataset
from smashg_torch.layout import BONES, FINGER_KEYPOINTS, FINGERS

COLOURS = dict(zip(FINGERS, ("tab:red", "tab:orange", "tab:green", "tab:blue", "tab:purple")))


def bone_colour(child: int) -> str:
    return next(COLOURS[f] for f in FINGERS if child in FINGER_KEYPOINTS[f])


def draw(ax, kp: np.ndarray, axes=(0, 1), title: str = "") -> None:
    h, v = axes
    for parent, child in BONES:
        ax.plot(kp[[parent, child], h], kp[[parent, child], v], "-", color=bone_colour(child), lw=2)
    ax.plot(kp[:, h], kp[:, v], "k.", ms=4)
    ax.plot(kp[0, h], kp[0, v], "ks", ms=5)
    ax.set_aspect("equal")
    ax.invert_yaxis()  # image y points down
    ax.set_xlabel("xyz"[h] + " (m)")
    ax.set_title(title, fontsize=9)
    ax.tick_params(labelsize=6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", help="PNG path")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--index", type=int, default=0, help="which clip of each gesture")
    parser.add_argument("--side", action="store_true", help="add a z/y side view of the last frame")
    args = parser.parse_args()

    data = generate_dataset(n_clips=args.index + 1, seed=args.seed)
    cols = 3 if args.side else 2
    fig, axes = plt.subplots(len(GESTURE_NAMES), cols, figsize=(3.2 * cols, 3.0 * len(GESTURE_NAMES)))
    for row, gesture in zip(axes, GESTURE_NAMES):
        clip = data.by_label(gesture)[args.index]
        clean = clip.extra["keypoints_clean"]
        draw(row[0], clean[0], title=f"{clip.name}: first frame")
        draw(row[1], clean[-1], title=f"{clip.name}: last frame")
        if args.side:
            draw(row[2], clean[-1], axes=(2, 1), title="last frame, side (z/y)")
    fig.tight_layout()
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
