"""Command-line options and limits shared by the commands and the library, in a module that
imports nothing heavy: a command builds its parser from these, and imports torch, Lightning
and scikit-learn only once its command line has been read, so that ``--help`` answers at once.

The library modules that use these values (``dynamics.field``, ``synthesis.setup``,
``synthesis.mixing``, ``synthesis.posterior``, ``analysis.solver_comparison``,
``dynamics.shipped``, ``data.builtin``) import them from here: each is defined once.
"""
from __future__ import annotations

import argparse
import ast
from dataclasses import asdict, dataclass
from pathlib import Path

from . import DEFAULT_MODEL

#: fixed-step ODE solvers, and every solver (dopri5: adaptive)
FIXED_SOLVERS = ("euler", "midpoint", "rk4")
SOLVERS = FIXED_SOLVERS + ("dopri5",)

#: the camera data shipped in the package, as a --data value
PACKAGE_CAMERA = "package:camera"
#: the checkpoint folder that ``train`` writes and ``rollout``/``live`` read by default
USER_DIR = "checkpoints"

#: where the starts come from by default: the shipped camera data (what the shipped and the
#: default-trained checkpoints learnt on); data/builtin (the generator) is made when named and absent
DEFAULT_DATA = PACKAGE_CAMERA
BUILTIN_FOLDER = "data/builtin"
DEFAULT_CHECKPOINTS = USER_DIR
#: limits checked before any work, so that a typo cannot hang the command or fill the memory
MAX_STEPS = 100_000        # default of --max-steps
MAX_N = 100_000            # trajectories / starts
MAX_DELTA = 1000.0         # time between frames, in frames of the training data
MAX_DURATION = 1e6         # delta x steps (compare: the horizon)
MAX_VALUES = 100_000_000   # n x (steps + 1) x D numbers of output (800 MB of float64)
MIN_TOL = 1e-12            # smallest rtol / atol of dopri5
MAX_SEED = 2**32 - 1

GESTURE_HELP = ("gesture label of the dataset (e.g. ok, thumbs_up, CShape; thumbs-up or OK where unambiguous), "
                "or 'all' for the pooled model trained on every gesture (train gesture=all pooled=true)")

MIX_HELP = ("roll out a weighted sum of gesture fields instead of one gesture: LABEL:WEIGHT,... with weights >= 0 "
            "that sum to 1 (e.g. ok:0.5,paper:0.5); the starts are those of the largest weight's gesture; instead of --gesture")

#: rollout --sample: integrate the mean field, or sample the model's posterior
SAMPLE_MODES = ("mean", "posterior")

#: compare's defaults
DEFAULT_DELTAS = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0)
DEFAULT_SOLVERS = ("euler", "midpoint", "rk4")
REF_RTOL, REF_ATOL = 1e-9, 1e-11
BOUND_FACTOR = 3.0
TERMINAL_TOL = 0.25


#: export: the default ONNX opset, the opsets accepted (13: the graphs' ops in their current form,
#: 20: the legacy TorchScript exporter's highest), and the command's limits (every rollout step is
#: unrolled into the graph)
DEFAULT_OPSET = 17
OPSET_RANGE = (13, 20)
MAX_ROLLOUT_STEPS = 1000
MAX_EXPORT_DELTA = 1000.0


#: ik: the hand models, the most Levenberg-Marquardt steps accepted (the default 12 converges on
#: clean data) and the fit's settings (see smashg_torch.hand_model.ik)
HAND_MODELS = ("builtin", "mano")
MAX_ITERS = 1000


@dataclass
class IKSettings:
    """Weights and steps of the fit (see the module docstring)."""

    iters: int = 12  # Levenberg-Marquardt steps
    limit_weight: float = 100.0  # per rad² outside a limit
    prior_weight: float = 1e-3  # per rad² of every free angle
    smooth_weight: float = 1.0  # per rad² between a frame's angles and the mean of its two neighbours
    degenerate_ratio: float = 0.05  # knuckles count as collinear below this singular-value ratio
    fit_shape: bool = True  # fit shared shape coefficients (betas) to the clip, then refine the poses
    shape_weight: float = 1e-4  # ridge on the betas, m² per unit² per frame
    cpu_threads: int = 1  # torch threads on CPU during the solve: the tensors are small, and extra threads only wait on each other

    def to_dict(self) -> dict:
        return asdict(self)


def add_setup_args(p: argparse.ArgumentParser, gesture_help: str = GESTURE_HELP, gesture_required: bool = True) -> None:
    """Options shared by ``rollout`` and ``compare``: which model, which data, which starts
    (``gesture_required=False``: the command checks that ``--gesture`` or an alternative is given)."""
    p.add_argument("--gesture", required=gesture_required, default=None, help=gesture_help)
    p.add_argument("--model", default=DEFAULT_MODEL, help=f"registered model name: eflow, krr, rff, gp, node, ... (default: {DEFAULT_MODEL})")
    p.add_argument("--n", type=int, default=5, help="number of trajectories / starts (default: 5)")
    p.add_argument("--sigma", type=float, default=0.1, help="start noise, standard deviation in standardised units (default: 0.1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the start noise (default: 0)")
    p.add_argument("--checkpoints", default=DEFAULT_CHECKPOINTS,
                   help="checkpoint folder; the model is read from CHECKPOINTS/<gesture>/<model>/ (default: checkpoints)")
    p.add_argument("--data", default=DEFAULT_DATA,
                   help=f"dataset folder the starts come from (default: {DEFAULT_DATA}, the shipped camera data); "
                        f"the generator's built-in data is made in {BUILTIN_FOLDER} if named and absent")
    p.add_argument("--out", default=None, help="output folder (default: see above)")
    p.add_argument("--max-steps", type=int, default=MAX_STEPS,
                   help=f"refuse more steps than this per trajectory (default: {MAX_STEPS})")


def add_mix_args(p: argparse.ArgumentParser) -> None:
    """``--mix`` (``rollout``)."""
    p.add_argument("--mix", default=None, metavar="G:W,...", help=MIX_HELP)


def add_sample_args(p: argparse.ArgumentParser) -> None:
    """``--sample``: the rollout command's option (see :data:`SAMPLE_MODES`)."""
    p.add_argument("--sample", default="mean", choices=SAMPLE_MODES,
                   help="mean: integrate the mean field; posterior: sample from the model's posterior: a hidden "
                        "trajectory x' = step(x) + sqrt(delta) * s_f(x) * eps (s_f^2 the uncertainty about the field), "
                        "seen through the frame jitter the model learned (half its step noise); models with a posterior "
                        "only (gp), fixed-step solvers; the draws follow --seed ""(default: mean)")


def module_doc(name: str) -> str:
    """The docstring of module ``name`` (``smashg_torch.x.y``) read from its source file, without
    importing it or its packages (whose ``__init__`` may import torch): for a ``--help`` that
    quotes the library."""
    parts = name.split(".")
    if parts[0] != __package__:
        raise ValueError(f"{name}: not a module of {__package__}")
    path = Path(__file__).resolve().parent.joinpath(*parts[1:]).with_suffix(".py")
    return ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""


def resolve_jobs(jobs, n_work: int) -> int:
    """Worker processes for ``n_work`` independent pieces (folds, gestures): ``jobs`` an integer
    >= 1, or ``"auto"`` / None (one per CPU core, at most 4 and ``n_work``)."""
    import numbers
    import os

    from .errors import ConfigError

    if jobs in (None, "auto"):
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        return max(1, min(cores, 4, n_work))
    if isinstance(jobs, bool) or not isinstance(jobs, numbers.Integral) or jobs < 1:
        raise ConfigError(f"jobs must be a positive integer or auto, got {jobs!r}")
    return int(min(jobs, n_work))
