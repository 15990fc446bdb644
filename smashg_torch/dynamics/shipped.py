"""The checkpoints shipped with the package: the default model of every built-in gesture,
trained on the built-in data as the camera sees it (``data=camera``, every clip).

    python -m smashg_torch.dynamics.shipped --out DIR     (retrain them; the same files, bit for bit)

They live in ``smashg_torch/shipped/<gesture>/<model>/`` (package data: found from any working
folder, also after a non-editable install). The top-level ``checkpoints/`` stays the user's:
``rollout``, ``sequence``, ``live`` and ``export`` read a user's own checkpoint when there is
one, and fall back to the shipped one only when the user named no checkpoint folder and has
trained none for that gesture; ``view`` gives it to every gesture whose clips have no model in
the folders it shows -- each saying so in one line.

They are exactly what :data:`TRAIN_OVERRIDES` trains (training is deterministic on the CPU:
fixed seeds, one thread); ``tests/dynamics/test_shipped.py`` retrains them and compares.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from .. import DEFAULT_MODEL, GESTURES

#: where they are (package data)
SHIPPED_DIR = Path(__file__).resolve().parents[1] / "shipped"
#: the ``train`` overrides that make them (``python -m smashg_torch.train`` plus these)
TRAIN_OVERRIDES = ("data=camera", "gesture=all", "data.holdout=0", "trainer.progress=false")
#: the folder a user's own training goes to (``train``'s ``checkpoint_dir``), relative to the working folder
from ..options import USER_DIR  # noqa: E402  (defined with the command-line options)
#: the line a command prints when it falls back to them
NOTE = ("using the shipped {model} checkpoint{s} of {what} (trained on the built-in camera data; "
        "python -m smashg_torch.train writes your own to checkpoints/)")


def shipped_folder(gesture: str, model: str = DEFAULT_MODEL) -> Path | None:
    """``smashg_torch/shipped/<gesture>/<model>`` if that checkpoint is shipped, else None."""
    if gesture not in GESTURES:
        return None
    folder = SHIPPED_DIR / gesture / model
    return folder if (folder / "model.json").is_file() else None


def is_user_dir(checkpoints) -> bool:
    """``checkpoints`` is the default folder, :data:`USER_DIR` (so the user named none)."""
    return os.path.normpath(checkpoints) == USER_DIR


def fallback_folder(checkpoints, gesture: str, model: str = DEFAULT_MODEL) -> Path | None:
    """The shipped checkpoint to use for ``gesture`` when ``<checkpoints>/<gesture>/<model>`` has
    none: only if ``checkpoints`` is the default folder; None otherwise or if none is shipped."""
    return shipped_folder(gesture, model) if is_user_dir(checkpoints) else None


def shipped_gestures(model: str = DEFAULT_MODEL) -> list[str]:
    """The gestures with a shipped ``model`` checkpoint, in the built-in order."""
    return [g for g in GESTURES if shipped_folder(g, model) is not None]


def note(model: str, gestures) -> str:
    gestures = list(gestures)
    what = gestures[0] if len(gestures) == 1 else f"{len(gestures)} gestures ({', '.join(gestures)})"
    return NOTE.format(model=model, s="" if len(gestures) == 1 else "s", what=what)


def say(model: str, gestures) -> None:
    print(note(model, gestures), file=sys.stderr)


def train_shipped(out, extra=()) -> dict:
    """Train the shipped checkpoints into ``out`` (``out/<gesture>/<model>/``)."""
    from ..config import compose
    from .checkpoints import train_gestures

    import shutil

    cfg = compose("train", [*TRAIN_OVERRIDES, f"checkpoint_dir={out}", *extra])
    folders = train_gestures(cfg)
    for folder in folders.values():  # the training logs are not part of a shipped checkpoint
        shutil.rmtree(Path(folder) / "logs", ignore_errors=True)
    return folders


def main(argv=None) -> None:
    from ..cli import ArgumentParser, user_errors

    p = ArgumentParser(prog="python -m smashg_torch.dynamics.shipped",
                       description="Retrain the shipped checkpoints (the default model of every built-in gesture on "
                                   "data=camera, every clip) into --out; with --out smashg_torch/shipped this "
                                   "rewrites the package's own, bit for bit.")
    p.add_argument("--out", required=True, help="checkpoint folder to write (<out>/<gesture>/<model>/)")

    @user_errors
    def run(args):
        folders = train_shipped(args.out)
        print(f"wrote {len(folders)} checkpoints to {args.out}")

    run(p.parse_args(argv))


if __name__ == "__main__":
    main()
