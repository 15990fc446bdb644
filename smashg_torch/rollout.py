"""Roll a trained gesture model out with an ODE solver: new trajectories at any speed.

    python -m smashg_torch.rollout --gesture ok --model krr --solver rk4 --delta 0.5 --steps 30 --n 5
    python -m smashg_torch.rollout --gesture ok,paper --clips ok_003,paper_007 --sigma 0 --no-plot
    python -m smashg_torch.rollout --gesture all --starts my_poses.npz

Loads ``<checkpoints>/<gesture>/<model>/`` (made by ``python -m smashg_torch.train``), starts
from the first valid frame of the gesture's training clips (the names recorded in the
checkpoint; the dataset's clips of that gesture if none of them is found) -- or of the
clips named by ``--clips``, or from the states in ``--starts FILE.npz`` -- plus N(0, sigma^2)
noise in standardised units, and integrates ``dz/dt = f(z)`` with torchdiffeq on the grid
``t = k * delta`` (k = 0 .. steps), all starts in one batch. Time is measured in frames of
the training data, so ``--solver euler --delta 1`` is exactly the study's map
``z <- z + f(z)``; a smaller delta samples the motion more finely (slower when played back
at the data's frame rate), a larger one coarser (faster).

``--starts FILE.npz``: one array (or one named ``keypoints`` or ``states``), either raw
states ``(N, D)`` -- for a hand model its ``D`` hand features, unstandardised, as the
dataset's clips give them -- or hand keypoints ``(N, 21, 3)`` in metres (hand models only).
Without ``--n``, there is one trajectory per start (5 from the training clips); with it,
start i is start ``i mod (number of starts)``.

``--gesture`` takes a label (``Angle``, ``thumbs_up``; a friendly spelling such as
``thumbs-up`` or ``OK`` if it matches one label only), a comma-separated list of them, or
``all``: every label of the dataset, plus the pooled model (``<checkpoints>/all/<model>/``) if
one was trained (``train gesture=all pooled=true``). One gesture writes the layout below
into OUT; several write it into ``OUT/<label>/`` each (``OUT/all/`` for the pooled model),
with a ``rollout.json`` in OUT listing them.

Writes to OUT (default ``runs/rollout/<gesture>_<model>_<solver>_d<delta>``, the gestures
joined by ``+`` or ``all``):

- ``trajectories/``: the rollouts in the dataset format (hand models: keypoints, plus the
  ``features`` and standardised ``states_std`` per frame; state models: ``states``, plus
  ``states_std``), one clip per start, its settings in each clip's provenance;
- ``rollout.png`` (not with ``--no-plot``): the trajectories in the plane of the first two principal components of
  the dataset's frames, and the features that vary most in the training clips over time
  (a trajectory is drawn up to where some ``|z|`` first exceeds 3 x the largest ``|z|`` of
  the training frames, and marked x there);
- ``rollout.json``: the full configuration used and a short summary.

OUT is built in a temporary folder and renamed into place, so a failure leaves nothing
half-written; an existing OUT is replaced only if it is an earlier output of this command.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__
from .cli import ArgumentParser, fail, user_errors
from .data.builtin import open_dataset
from .data.dataset import Clip, Dataset, save_dataset
from .dynamics import SOLVERS, GestureModel, check_same_run, load_model, model_class
from .errors import ConfigError, SmashgError
from .features import FeatureSpec
from .fileio import atomic_write
from .features import clip_states
from .synthesis import synthesize
from .fileio import read_npz
from .labels import ALL, is_all, resolve_label
from .features import states_to_keypoints

DEFAULT_DATA = "data/builtin"
DEFAULT_CHECKPOINTS = "checkpoints"
#: trajectories are drawn while every |z| is within this times the largest |z| of the training frames
PLOT_BOUND_FACTOR = 3.0
#: limits checked before any work, so that a typo cannot hang the command or fill the memory
MAX_STEPS = 100_000        # default of --max-steps
MAX_N = 100_000            # trajectories / starts
MAX_DELTA = 1000.0         # time between frames, in frames of the training data
MAX_DURATION = 1e6         # delta x steps (compare: the horizon)
MAX_VALUES = 100_000_000   # n x (steps + 1) x D numbers of output (800 MB of float64)
MIN_TOL = 1e-12            # smallest rtol / atol of dopri5
MAX_SEED = 2**32 - 1
LIMITS_HELP = (f"Limits (checked before any work): steps <= {MAX_STEPS} (raise with --max-steps), n <= {MAX_N}, "
               f"seed in 0 .. {MAX_SEED}, delta <= {MAX_DELTA:g}, delta x steps <= {MAX_DURATION:g}, "
               f"rtol and atol >= {MIN_TOL:g}, n x (steps + 1) x D <= {MAX_VALUES:g} numbers of output.")


Parser = ArgumentParser  # the shared one: a usage error is one 'error: ...' line and exit 2


GESTURE_HELP = ("gesture label of the dataset (e.g. ok, thumbs_up, Angle; thumbs-up or OK where unambiguous), "
                "or 'all' for the pooled model trained on every gesture (train gesture=all pooled=true)")


def add_common_args(p: argparse.ArgumentParser, gesture_help: str = GESTURE_HELP) -> None:
    """Options shared by ``rollout`` and ``compare``: which model, which data, which starts."""
    p.add_argument("--gesture", required=True, help=gesture_help)
    p.add_argument("--model", default="krr", help="registered model name: krr, rff, gp, node, ... (default: krr)")
    p.add_argument("--n", type=int, default=5, help="number of trajectories / starts (default: 5)")
    p.add_argument("--sigma", type=float, default=0.1, help="start noise, standard deviation in standardised units (default: 0.1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the start noise (default: 0)")
    p.add_argument("--checkpoints", default=DEFAULT_CHECKPOINTS,
                   help="checkpoint folder; the model is read from CHECKPOINTS/<gesture>/<model>/ (default: checkpoints)")
    p.add_argument("--data", default=DEFAULT_DATA,
                   help=f"dataset folder the starts come from; the built-in data is made there if it is {DEFAULT_DATA} and absent (default: {DEFAULT_DATA})")
    p.add_argument("--out", default=None, help="output folder (default: see above)")
    p.add_argument("--max-steps", type=int, default=MAX_STEPS,
                   help=f"refuse more steps than this per trajectory (default: {MAX_STEPS})")


def parse_args(argv=None):
    p = Parser(prog="python -m smashg_torch.rollout", description=__doc__, epilog=LIMITS_HELP,
               formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(p, "a gesture label of the dataset (e.g. ok, thumbs_up, Angle; thumbs-up or OK where unambiguous), "
                       "a comma-separated list of them, or 'all': every label, plus the pooled model if one was trained; "
                       "several gestures go to OUT/<label>/ each")
    p.add_argument("--clips", default=None,
                   help="comma-separated clip names of the dataset (--data) to start from, instead of the model's training clips")
    p.add_argument("--starts", default=None, metavar="FILE.npz",
                   help="start from the states in FILE.npz: raw states (N, D) or hand keypoints (N, 21, 3)")
    p.add_argument("--no-plot", action="store_true", help="write no rollout.png")
    p.add_argument("--noise", default="free", choices=("free", "span"),
                   help="start noise (size --sigma, standardised units): free = N(0, sigma^2) on every feature the "
                        "standardiser leaves free; span = along the directions the gesture's frames vary in (default: free)")
    p.add_argument("--project", default="none", choices=("none", "bones"),
                   help="bones: every output hand keeps the start clip's bone lengths, the dynamics give the directions (default: none)")
    p.add_argument("--no-validity", action="store_true",
                   help="skip the hand-validity check (palm rigidity, bone lengths, IK joint limits, encode/decode consistency)")
    p.set_defaults(n=None)
    p.add_argument("--solver", default="euler", help=f"ODE solver: {', '.join(SOLVERS)} (default: euler)")
    p.add_argument("--delta", type=float, default=1.0, help="time between output frames, in frames of the training data (default: 1)")
    p.add_argument("--steps", type=int, default=30, help="number of steps; each trajectory has steps + 1 frames (default: 30)")
    p.add_argument("--rtol", type=float, default=1e-7, help="relative tolerance of dopri5 (ignored by fixed-step solvers; default: 1e-7)")
    p.add_argument("--atol", type=float, default=1e-9, help="absolute tolerance of dopri5 (ignored by fixed-step solvers; default: 1e-9)")
    return p.parse_args(argv)


# --------------------------------------------------------------------------- shared set-up


def check_model_name(name: str) -> None:
    """A clear error for a model name that is not registered (or whose module cannot be imported)."""
    try:
        model_class(name)
    except ImportError as exc:
        raise ConfigError(f"model {name!r} is not available in this installation ({exc})") from None


def check_solver(solver: str) -> None:
    if solver not in SOLVERS:
        raise ConfigError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")


def check_positive(name: str, value: float) -> None:
    if not (np.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be positive, got {value:g}")


def check_starts(n: int, sigma: float, seed: int = 0) -> None:
    if n < 1:
        raise ConfigError(f"n must be >= 1, got {n}")
    if n > MAX_N:
        raise ConfigError(f"n must be <= {MAX_N}, got {n}")
    if not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"seed must be an integer in 0 .. {MAX_SEED}, got {seed}")
    if not (np.isfinite(sigma) and sigma >= 0):
        raise ConfigError(f"sigma must be >= 0, got {sigma:g}")


def check_tolerance(name: str, value: float) -> None:
    check_positive(name, value)
    if value < MIN_TOL:
        raise ConfigError(f"{name} must be >= {MIN_TOL:g}, got {value:g}")


def check_steps(steps: int, max_steps: int) -> None:
    if max_steps < 1:
        raise ConfigError(f"max-steps must be >= 1, got {max_steps}")
    if steps < 1:
        raise ConfigError(f"steps must be >= 1, got {steps}")
    if steps > max_steps:
        raise ConfigError(f"steps must be <= {max_steps} (raise the limit with --max-steps), got {steps}")


def check_values(n: int, frames: int, dim: int) -> None:
    """The output ``n x frames x dim`` must fit in memory (:data:`MAX_VALUES` numbers)."""
    if n * frames * dim > MAX_VALUES:
        raise ConfigError(f"n x (steps + 1) x D = {n} x {frames} x {dim} = {n * frames * dim:.3g} numbers, more than "
                          f"{MAX_VALUES:g}; use fewer --n or --steps")


def train_command(gesture: str, model: str, checkpoints: str, data: str) -> str:
    cmd = f"python -m smashg_torch.train gesture={gesture}"
    if model != "krr":
        cmd += f" model={model}"
    if data != DEFAULT_DATA:
        cmd += f" data.path={data}"
    if checkpoints != DEFAULT_CHECKPOINTS:
        cmd += f" checkpoint_dir={checkpoints}"
    return cmd


def check_compatible(model: GestureModel, dataset: Dataset, where: str) -> FeatureSpec | None:
    """The model's feature transform, after checking that it fits ``dataset`` and itself."""
    data_where = dataset.root or "the dataset"
    if model.feature_spec is None:
        if dataset.kind == "hand":
            raise SmashgError(f"{where} was trained on {model.dim}-D state trajectories, but {data_where} holds hand keypoints")
        if dataset.dim != model.dim:
            raise SmashgError(f"{where} expects {model.dim}-D states, but {data_where} holds {dataset.dim}-D states")
        spec = None
    else:
        if dataset.kind != "hand":
            raise SmashgError(f"{where} was trained on hand features, but {data_where} holds {dataset.dim}-D state trajectories")
        try:
            spec = FeatureSpec(**model.feature_spec)
        except (TypeError, ValueError) as exc:
            raise SmashgError(f"{where}: bad feature configuration {model.feature_spec} ({exc})") from None
        if spec.dim != model.dim:
            raise SmashgError(f"{where}: its feature configuration (rotation={spec.rotation}, include_root={spec.include_root}) "
                              f"gives {spec.dim} hand features but the model has dimension {model.dim}; retrain it")
    field_dim = getattr(model.field(), "dim", model.dim)
    if field_dim != model.dim:
        raise SmashgError(f"{where}: the vector field has dimension {field_dim} but the standardiser {model.dim}; the checkpoint is inconsistent")
    return spec


@dataclass
class Setup:
    """A loaded model, the dataset it is used on, and the clips the starts come from."""

    model: GestureModel
    model_dir: Path
    dataset: Dataset
    gesture: str
    spec: FeatureSpec | None
    starts: list[Clip]
    start_source: str  # "train_clips" (the checkpoint's) or "dataset" (the gesture's clips); rollout adds "clips", "starts_file"

    def standardised(self, clips: list[Clip]) -> list[np.ndarray]:
        return [self.model.standardizer.transform(clip_states(c, self.spec)) for c in clips]

    def frames_by_label(self) -> dict[str, np.ndarray]:
        """Standardised frames of every clip of the dataset, per label (NaN rows dropped)."""
        out = {}
        for label in self.dataset.labels:
            zs = self.standardised(self.dataset.by_label(label))
            if zs:
                z = np.concatenate(zs)
                out[label] = z[np.isfinite(z).all(axis=1)]
        return out

    def feature_names(self) -> list[str]:
        return self.spec.names() if self.spec is not None else [f"x{i}" for i in range(self.model.dim)]


def open_data(data: str) -> Dataset:
    """The dataset the starts come from; the built-in data is made if ``data`` is its folder and absent."""
    return open_dataset(Path(data), generate=os.path.normpath(data) == os.path.normpath(DEFAULT_DATA),
                        log=lambda m: print(m, file=sys.stderr))


def load_setup(gesture: str, model_name: str, checkpoints: str, data: str, dataset: Dataset | None = None) -> Setup:
    """Open the dataset (unless given), resolve the gesture, load and check its checkpoint, pick the start clips."""
    path = Path(data)
    if dataset is None:
        dataset = open_data(data)
    g = resolve_label(gesture, dataset.labels, str(path))
    pool = dataset.clips if g == ALL else dataset.by_label(g)
    if not pool:
        raise SmashgError(f"{path} has no clip of gesture {g!r} to start from")
    folder = Path(checkpoints) / g / model_name
    if not (folder / "model.json").is_file():
        raise SmashgError(f"no trained {model_name!r} model for gesture {g!r} in {folder}; "
                          f"train it first: {train_command(g, model_name, checkpoints, data)}")
    model = load_model(folder)
    if model.dynamics.name != model_name:
        raise SmashgError(f"{folder} holds a {model.dynamics.name!r} model, not {model_name!r}")
    spec = check_compatible(model, dataset, f"checkpoint {folder}")
    wanted = list(model.info.get("train_clips") or [])
    by_name = {c.name: c for c in pool}
    starts = [by_name[name] for name in wanted if name in by_name]
    source = "train_clips"
    if not starts:
        starts, source = list(pool), "dataset"
    return Setup(model, folder, dataset, g, spec, starts, source)


def max_abs(frames: np.ndarray) -> float:
    """Largest |z| over the finite rows of (T, D) frames."""
    frames = frames[np.isfinite(frames).all(axis=1)]
    return float(np.abs(frames).max()) if frames.size else float("inf")


def start_states(setup: Setup, n: int, sigma: float, seed: int) -> np.ndarray:
    """The (n, D) standardised starts, exactly as :func:`smashg_torch.synthesis.synthesize` makes them."""
    return synthesize(setup.model, setup.starts, n=n, sigma=sigma, steps=1, delta=1.0, seed=seed, solver="map").z[:, 0]


# --------------------------------------------------------------------------- atomic output folder


def check_out(out: Path, marker: str) -> None:
    """Refuse to replace a folder that is not an earlier output of this command."""
    if out.exists():
        if not out.is_dir():
            raise SmashgError(f"{out}: exists and is not a folder")
        if any(out.iterdir()) and not (out / marker).is_file():
            raise SmashgError(f"{out}: exists and is not an earlier output (no {marker}); refusing to replace it, give another --out")


@contextmanager
def staged_output(out: Path, marker: str):
    """Yield a temporary sibling folder of ``out``; on success rename it to ``out`` (replacing an
    earlier output), on any failure remove it, so ``out`` is never half-written."""
    out = Path(out)
    check_out(out, marker)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.tmp-"))
    except OSError as exc:
        raise SmashgError(f"cannot write {out}: {exc}") from None
    old = None
    done = False
    try:
        try:
            yield tmp
        except OSError as exc:
            raise SmashgError(f"cannot write {out}: {exc}") from None
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700; give the folder the usual mode
        if out.exists():
            old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.old-"))
            os.replace(out, old / "x")
        os.replace(tmp, out)
        done = True
    finally:
        if not done and old is not None and (old / "x").exists() and not out.exists():
            os.replace(old / "x", out)  # stopped between the two renames: the earlier output goes back
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_json(path: Path, obj) -> None:
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(obj, indent=1, default=_json_default) + "\n"))


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


def command_line(module: str, argv) -> str:
    return f"python -m smashg_torch.{module} " + shlex.join(sys.argv[1:] if argv is None else list(argv))


# --------------------------------------------------------------------------- the command


def default_out(gesture: str, model: str, solver: str, delta: float) -> Path:
    """``gesture``: the resolved label (or labels joined by '+', or 'all')."""
    return Path("runs") / "rollout" / f"{gesture}_{model}_{solver}_d{delta:g}"


def resolve_gesture_list(text: str, dataset: Dataset, where: str, model: str, checkpoints: str) -> tuple[list[str], bool]:
    """The labels ``--gesture`` names, and whether it named several (or 'all'): 'all' is every
    label, plus the pooled model :data:`ALL` if ``checkpoints/all/<model>/`` exists."""
    items = [x.strip() for x in str(text).split(",") if x.strip()]
    if not items:
        raise ConfigError("--gesture: give a label, a comma-separated list of labels, or 'all'")
    out = []
    for item in items:
        if is_all(item):
            out += list(dataset.labels)
            if (Path(checkpoints) / ALL / model / "model.json").is_file():
                out.append(ALL)
        else:
            out.append(resolve_label(item, dataset.labels, where))
    return list(dict.fromkeys(out)), len(items) > 1 or any(is_all(x) for x in items)


def read_start_clips(path: str | os.PathLike, dataset: Dataset, model: GestureModel, spec: FeatureSpec | None,
                     label: str) -> list[Clip]:
    """One one-frame clip per start state of ``--starts`` ``path`` (see the module docstring),
    checked against ``model``; hand clips get keypoints (from raw features: decoded, wrist at 0)."""
    path = Path(path)
    arrays = read_npz(path, "start states", error=SmashgError)
    named = [k for k in ("keypoints", "states") if k in arrays]
    if named:
        arr = arrays[named[0]]
    elif len(arrays) == 1:
        arr = next(iter(arrays.values()))
    else:
        raise SmashgError(f"{path}: give one array, or one named 'keypoints' or 'states'; found {', '.join(sorted(arrays)) or 'none'}")
    arr = np.asarray(arr)
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise SmashgError(f"{path}: start states must be real numbers, got {arr.dtype}")
    arr = arr.astype(np.float64)
    is_keypoints = arr.ndim == 3 and arr.shape[1:] == (21, 3)
    if not (is_keypoints or arr.ndim == 2) or arr.shape[0] < 1:
        raise SmashgError(f"{path}: start states must be raw states (N, D) or hand keypoints (N, 21, 3), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise SmashgError(f"{path}: start states contain NaN or infinite values")
    if spec is None:
        if is_keypoints:
            raise SmashgError(f"{path}: holds hand keypoints, but the model was trained on {model.dim}-D state trajectories")
        if arr.shape[1] != model.dim:
            raise SmashgError(f"{path}: start states have D={arr.shape[1]}, but the model expects {model.dim}-D states")
        return [Clip(f"{path.stem}[{i}]", label, np.ones(1, bool), states=arr[i:i + 1], handedness="unknown")
                for i in range(len(arr))]
    if not is_keypoints:
        if arr.shape[1] != spec.dim:
            raise SmashgError(f"{path}: start states have D={arr.shape[1]}, but the model expects {spec.dim} raw hand features "
                              f"(rotation={spec.rotation}, include_root={spec.include_root}) or keypoints (N, 21, 3)")
        arr = states_to_keypoints(arr, spec)
    clips = [Clip(f"{path.stem}[{i}]", label, np.ones(1, bool), keypoints=arr[i:i + 1]) for i in range(len(arr))]
    for clip in clips:
        clip_states(clip, spec)  # a degenerate hand (collinear palm, ...) is one clear error here
    return clips


def named_clips(names: str, dataset: Dataset, where: str) -> list[Clip]:
    """The clips of ``dataset`` named in the comma-separated ``names`` (``--clips``)."""
    wanted = [x.strip() for x in str(names).split(",") if x.strip()]
    if not wanted:
        raise ConfigError("--clips: give a comma-separated list of clip names")
    by_name = {c.name: c for c in dataset.clips}
    unknown = [x for x in wanted if x not in by_name]
    if unknown:
        known = sorted(by_name)
        shown = ", ".join(known[:12]) + (f", ... ({len(known)} clips)" if len(known) > 12 else "")
        raise SmashgError(f"--clips: no clip {', '.join(map(repr, unknown))} in {where}; it has: {shown}")
    return [by_name[x] for x in wanted]


def _mask_nonfinite(ds: Dataset) -> list[int]:
    """Mark frames that are not finite (a diverged rollout) invalid; return the affected clips."""
    bad = []
    for i, clip in enumerate(ds.clips):
        ok = np.isfinite(clip.data.reshape(len(clip), -1)).all(axis=1)
        if not ok.all():
            clip.mask = ok & clip.mask
            bad.append(i)
    return bad


@user_errors
def run(args, argv=None) -> Path:
    t_start = time.perf_counter()
    check_model_name(args.model)
    check_solver(args.solver)
    check_positive("delta", args.delta)
    if args.delta > MAX_DELTA:
        raise ConfigError(f"delta must be <= {MAX_DELTA:g}, got {args.delta:g}")
    check_steps(args.steps, getattr(args, "max_steps", MAX_STEPS))
    if args.delta * args.steps > MAX_DURATION:
        raise ConfigError(f"delta x steps must be <= {MAX_DURATION:g} frames of the training data, got "
                          f"{args.delta:g} x {args.steps} = {args.delta * args.steps:g}")
    check_starts(5 if args.n is None else args.n, args.sigma, args.seed)
    check_tolerance("rtol", args.rtol)
    check_tolerance("atol", args.atol)
    if args.n is not None:
        check_values(args.n, args.steps + 1, 1)
    clips_arg, starts_arg = getattr(args, "clips", None), getattr(args, "starts", None)
    if clips_arg is not None and starts_arg is not None:
        raise ConfigError("give --clips or --starts, not both")
    if args.out:
        check_out(Path(args.out), "rollout.json")

    dataset = open_data(args.data)
    gestures, several = resolve_gesture_list(args.gesture, dataset, str(args.data), args.model, args.checkpoints)
    name = ALL if any(is_all(x) for x in str(args.gesture).split(",")) else "+".join(gestures)
    out = Path(args.out) if args.out else default_out(name, args.model, args.solver, args.delta)
    check_out(out, "rollout.json")
    given = named_clips(clips_arg, dataset, str(args.data)) if clips_arg is not None else None

    setups = [load_setup(g, args.model, args.checkpoints, args.data, dataset=dataset) for g in gestures]
    # gestures of two training runs (e.g. an interrupted `train gesture=all`) may not share a standardiser
    check_same_run({str(st.model_dir): st.model for st in setups})
    if args.n is not None:
        for st in setups:
            check_values(args.n, args.steps + 1, st.model.dim)
    runs = []  # (sub-folder, dataset of trajectories, config, plot arguments or None), all computed before writing
    for g, setup in zip(gestures, setups):
        runs.append(_roll(setup, args, argv, given, out / g if several else out))
    with staged_output(out, "rollout.json") as tmp:
        for g, (ds, config, plot) in zip(gestures, runs):
            folder = tmp / g if several else tmp
            save_dataset(ds, folder / "trajectories")
            if plot is not None:
                from .analysis.solvers import plot_rollout

                plot_rollout(*plot[0], folder / "rollout.png", **plot[1])
            config["wall_seconds"] = time.perf_counter() - t_start
            write_json(folder / "rollout.json", config)
        if several:
            write_json(tmp / "rollout.json", {
                "command": command_line("rollout", argv), "version": __version__, "gestures": gestures, "model": args.model,
                "folders": {g: g for g in gestures}, "out": str(out), "wall_seconds": time.perf_counter() - t_start,
                "summary": {g: config["summary"] for g, (_, config, _) in zip(gestures, runs)}})
    for g, (ds, config, _) in zip(gestures, runs):
        where = out / g if several else out
        files = "rollout.png and rollout.json" if config["files"]["plot"] else "rollout.json"
        print(f"wrote {config['n']} trajectories of {args.steps + 1} frames (t = 0 .. {config['duration']:g}) to "
              f"{where}/trajectories, {files}" + (f" ({g})" if several else ""))
        if config.get("validity"):
            print(validity_line(config["validity"]))
    return out


def validity_line(v: dict) -> str:
    """One line: the syntheses' hand validity, beside the real start clips' where known."""
    s, r = v["synthesis"], v.get("real") or {}

    def both(key, unit, fmt="{:.1f}"):
        text = fmt.format(s[key]) + unit
        return text + (f" (real {fmt.format(r[key])}{unit})" if key in r else "")

    parts = [f"palm rigidity {both('palm_mm', ' mm')}", f"bone-length change {both('bone_mm', ' mm')}"]
    if "limit_deg" in s:
        parts.append(f"IK joint limits {both('limit_deg', ' deg')}")
    parts.append(f"encode/decode mismatch {s.get('consistency', float('nan')):.1g}")
    return "hand validity: " + ", ".join(parts)


def _roll(setup: Setup, args, argv, given: list[Clip] | None, out: Path) -> tuple[Dataset, dict, tuple | None]:
    """One gesture's rollouts: the trajectories as a dataset, rollout.json's content, and the plot's arguments."""
    model = setup.model
    if getattr(args, "starts", None) is not None:
        starts, source = read_start_clips(args.starts, setup.dataset, model, setup.spec, setup.gesture), "starts_file"
    elif given is not None:
        starts, source = given, "clips"
    else:
        starts, source = setup.starts, setup.start_source
    n = len(starts) if args.n is None and source in ("clips", "starts_file") else (5 if args.n is None else args.n)
    check_starts(n, args.sigma, args.seed)  # a --starts file gives one trajectory per start
    check_values(n, args.steps + 1, model.dim)
    t0 = time.perf_counter()
    syn = synthesize(model, starts, n=n, sigma=args.sigma, steps=args.steps, delta=args.delta, seed=args.seed,
                     solver=args.solver, rtol=args.rtol, atol=args.atol, noise=getattr(args, "noise", "free"),
                     project=getattr(args, "project", "none"))
    seconds = time.perf_counter() - t0
    validity = None
    if syn.keypoints is not None and not getattr(args, "no_validity", False) and np.isfinite(syn.keypoints).all():
        from .analysis import validity as V

        real = V.real_clips_validity([c for c in starts if len(c) > 1]) if source != "starts_file" else None
        synth = V.synthesis_validity(syn, model, starts)
        validity = {"synthesis": synth, "real": real, "compare": V.compare(synth, real) if real else None}
    fps = float(setup.starts[0].fps)
    ds = syn.to_dataset(fps=fps, model_name=args.model)
    ds.description = f"{args.model} rollout of {setup.gesture!r}: {args.solver}, delta={args.delta:g}, {args.steps} steps"
    for clip in ds.clips:
        clip.provenance.update({"steps": args.steps, "rtol": args.rtol, "atol": args.atol, "checkpoint": str(setup.model_dir),
                                "time_per_frame": args.delta, "command": "smashg_torch.rollout", "start_source": source})
        if source == "starts_file":
            clip.provenance["starts_file"] = str(args.starts)
    diverged = _mask_nonfinite(ds)
    if diverged:
        print(f"warning: {len(diverged)} of {n} trajectories left the finite numbers (diverged); those frames are "
              f"masked invalid; try a smaller --delta or another --solver (gesture {setup.gesture!r})", file=sys.stderr)

    times = np.arange(args.steps + 1) * args.delta
    train_z = setup.standardised(setup.starts)
    bound = PLOT_BOUND_FACTOR * max_abs(np.concatenate(train_z))
    with np.errstate(invalid="ignore"):
        left = [ds.clips[i].name for i in range(n) if not (np.abs(syn.z[i]) <= bound).all()]
    config = {
        "command": command_line("rollout", argv),
        "version": __version__,
        "gesture": setup.gesture,
        "model": args.model,
        "checkpoint": str(setup.model_dir),
        "model_params": model.dynamics.params(),
        "feature_spec": model.feature_spec,
        "dim": model.dim,
        "solver": args.solver,
        "delta": args.delta,
        "steps": args.steps,
        "duration": float(times[-1]),
        "time_unit": "one frame of the training data",
        "rtol": args.rtol,
        "atol": args.atol,
        "n": n,
        "sigma": args.sigma,
        "seed": args.seed,
        "data": str(args.data),
        "dataset_kind": setup.dataset.kind,
        "start_source": source,
        "start_clips": syn.starts,
        "starts_file": str(args.starts) if source == "starts_file" else None,
        "fps": fps,
        "out": str(out),
        "files": {"trajectories": "trajectories", "plot": None if args.no_plot else "rollout.png", "config": "rollout.json"},
        "summary": {
            "diverged": [ds.clips[i].name for i in diverged],
            "bound": bound,
            "left_bound": left,
            "max_abs_z": float(np.abs(syn.z).max()) if np.isfinite(syn.z).all() else float("inf"),
            "integration_seconds": seconds,
        },
        "noise": syn.noise,
        "project": syn.project,
        "validity": validity,
    }
    plot = None
    if not args.no_plot:
        plot = ((syn.z, times, setup.frames_by_label(), train_z, setup.feature_names()),
                {"title": f"{n} '{setup.gesture}' rollouts of {args.model}: {args.solver}, delta = {args.delta:g}, {args.steps} steps",
                 "bound": bound})
    return ds, config, plot


def main(argv=None):
    run(parse_args(argv), argv)


if __name__ == "__main__":
    main()
