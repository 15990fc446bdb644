"""``python -m smashg_torch``: the commands, in pipeline order, and the version.

    python -m smashg_torch                 list the commands
    python -m smashg_torch --version
    python -m smashg_torch COMMAND ARGS    the same as python -m smashg_torch.COMMAND ARGS
"""
from __future__ import annotations

import runpy
import sys

from . import __version__

#: (command, what it does), in the order of the pipeline: video -> keypoints -> features ->
#: dynamics -> trajectories -> poses -> frames; the end-to-end demo last.
COMMANDS = (
    ("serve", "run the hand pose estimator as a server that clients stream frames to"),
    ("extract", "videos or images of a hand -> a dataset of keypoint clips"),
    ("train", "learn each gesture's dynamics from a dataset (Hydra: gesture=ok model=krr ...)"),
    ("evaluate", "cross-validate a dynamics model on every gesture, with recognition (Hydra)"),
    ("live", "recognise gestures live as they unfold, from a video file or a camera"),
    ("rollout", "synthesise new instances of a gesture from noisy starts, any solver and speed"),
    ("sequence", "synthesise one trajectory performing several gestures in turn, blended switches, video"),
    ("compare", "compare ODE solvers and step sizes (Euler vs RK4 stability) against a reference"),
    ("export", "export a learned vector field or a whole rollout to ONNX"),
    ("ik", "fit the hand mesh to every frame of a clip by batched inverse kinematics"),
    ("render", "render fitted hand meshes, or keypoint clips, to video"),
    ("demo", "the whole pipeline on the built-in data: data, training, synthesis, figures, videos"),
    ("view", "look at clips and syntheses in the browser: 3-D hands side by side, their vector field"),
)

USAGE = "usage: python -m smashg_torch [--version] [COMMAND [ARGS ...]]"


def listing() -> str:
    width = max(len(name) for name, _ in COMMANDS)
    lines = [f"smashg-torch {__version__}: model, analyze and synthesize hand gestures", "", USAGE, "",
             "commands (python -m smashg_torch.COMMAND --help for each one's options):"]
    lines += [f"  {name:<{width}}  {text}" for name, text in COMMANDS]
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(listing())
        return 0
    if argv[0] in ("-V", "--version"):
        print(f"smashg-torch {__version__}")
        return 0
    name = argv[0]
    if name not in dict(COMMANDS):
        print(f"error: unknown command {name!r} (commands: {', '.join(n for n, _ in COMMANDS)}; see --help)",
              file=sys.stderr)
        return 2
    sys.argv = [f"python -m smashg_torch.{name}", *argv[1:]]
    runpy.run_module(f"smashg_torch.{name}", run_name="__main__", alter_sys=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
