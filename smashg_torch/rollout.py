"""Roll a trained gesture model out with an ODE solver: new trajectories at any speed.

    python -m smashg_torch.rollout --gesture ok --model krr --solver rk4 --delta 0.5 --steps 30 --n 5

Loads ``<checkpoints>/<gesture>/<model>/`` (made by ``python -m smashg_torch.train``), starts
from the first valid frame of the gesture's training clips (the names recorded in the
checkpoint; the dataset's clips of that gesture if none of them is found) plus N(0, sigma^2)
noise in standardised units, and integrates ``dz/dt = f(z)`` with torchdiffeq on the grid
``t = k * delta`` (k = 0 .. steps), all starts in one batch. Time is measured in frames of
the training data, so ``--solver euler --delta 1`` is exactly the study's map
``z <- z + f(z)``; a smaller delta samples the motion more finely (slower when played back
at the data's frame rate), a larger one coarser (faster).

Writes to OUT (default ``runs/rollout/<gesture>_<model>_<solver>_d<delta>``):

- ``trajectories/``: the rollouts in the dataset format (hand models: keypoints, plus the
  ``features`` and standardised ``states_std`` per frame; state models: ``states``, plus
  ``states_std``), one clip per start, its settings in each clip's provenance;
- ``rollout.png``: the trajectories in the plane of the first two principal components of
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
from .cli import fail, user_errors
from .data.builtin import open_dataset
from .data.dataset import Clip, Dataset, save_dataset
from .dynamics import SOLVERS, GestureModel, load_model, model_class
from .errors import ConfigError, SmashgError
from .features import FeatureSpec
from .fileio import atomic_write
from .states import clip_states
from .synthesis import synthesize
from .training import ALL, normalize_label

DEFAULT_DATA = "data/builtin"
DEFAULT_CHECKPOINTS = "checkpoints"
#: trajectories are drawn while every |z| is within this times the largest |z| of the training frames
PLOT_BOUND_FACTOR = 3.0


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one 'error: ...' line and exit 2, like every other user error."""

    def error(self, message):  # noqa: D401
        fail(f"{message} (see --help)")


def add_common_args(p: argparse.ArgumentParser) -> None:
    """Options shared by ``rollout`` and ``compare``: which model, which data, which starts."""
    p.add_argument("--gesture", required=True, help="gesture label of the dataset (e.g. ok, thumbs_up), or 'all' for the model of all gestures")
    p.add_argument("--model", default="krr", help="registered model name: krr, rff, gp, node, ... (default: krr)")
    p.add_argument("--n", type=int, default=5, help="number of trajectories / starts (default: 5)")
    p.add_argument("--sigma", type=float, default=0.1, help="start noise, standard deviation in standardised units (default: 0.1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the start noise (default: 0)")
    p.add_argument("--checkpoints", default=DEFAULT_CHECKPOINTS,
                   help="checkpoint folder; the model is read from CHECKPOINTS/<gesture>/<model>/ (default: checkpoints)")
    p.add_argument("--data", default=DEFAULT_DATA,
                   help=f"dataset folder the starts come from; the built-in data is made there if it is {DEFAULT_DATA} and absent (default: {DEFAULT_DATA})")
    p.add_argument("--out", default=None, help="output folder (default: see above)")


def parse_args(argv=None):
    p = Parser(prog="python -m smashg_torch.rollout", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(p)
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


def check_starts(n: int, sigma: float) -> None:
    if n < 1:
        raise ConfigError(f"n must be >= 1, got {n}")
    if not (np.isfinite(sigma) and sigma >= 0):
        raise ConfigError(f"sigma must be >= 0, got {sigma:g}")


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
    start_source: str  # "train_clips" (the checkpoint's) or "dataset" (the gesture's clips)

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


def load_setup(gesture: str, model_name: str, checkpoints: str, data: str) -> Setup:
    """Open the dataset, resolve the gesture, load and check its checkpoint, pick the start clips."""
    path = Path(data)
    dataset = open_dataset(path, generate=os.path.normpath(data) == os.path.normpath(DEFAULT_DATA),
                           log=lambda m: print(m, file=sys.stderr))
    g = normalize_label(gesture)
    if g != ALL and g not in dataset.labels:
        raise SmashgError(f"unknown gesture {gesture!r}; {path} has: {', '.join(dataset.labels)} (or 'all')")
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
    finally:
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
    return Path("runs") / "rollout" / f"{normalize_label(gesture)}_{model}_{solver}_d{delta:g}"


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
    if args.steps < 1:
        raise ConfigError(f"steps must be >= 1, got {args.steps}")
    check_starts(args.n, args.sigma)
    check_positive("rtol", args.rtol)
    check_positive("atol", args.atol)
    out = Path(args.out) if args.out else default_out(args.gesture, args.model, args.solver, args.delta)
    check_out(out, "rollout.json")

    setup = load_setup(args.gesture, args.model, args.checkpoints, args.data)
    model = setup.model
    t0 = time.perf_counter()
    syn = synthesize(model, setup.starts, n=args.n, sigma=args.sigma, steps=args.steps, delta=args.delta, seed=args.seed,
                     solver=args.solver, rtol=args.rtol, atol=args.atol)
    seconds = time.perf_counter() - t0
    fps = float(setup.starts[0].fps)
    ds = syn.to_dataset(fps=fps, model_name=args.model)
    ds.description = f"{args.model} rollout of {setup.gesture!r}: {args.solver}, delta={args.delta:g}, {args.steps} steps"
    for clip in ds.clips:
        clip.provenance.update({"steps": args.steps, "rtol": args.rtol, "atol": args.atol, "checkpoint": str(setup.model_dir),
                                "time_per_frame": args.delta, "command": "smashg_torch.rollout"})
    diverged = _mask_nonfinite(ds)
    if diverged:
        print(f"warning: {len(diverged)} of {args.n} trajectories left the finite numbers (diverged); those frames are "
              "masked invalid; try a smaller --delta or another --solver", file=sys.stderr)

    times = np.arange(args.steps + 1) * args.delta
    train_z = setup.standardised(setup.starts)
    bound = PLOT_BOUND_FACTOR * max_abs(np.concatenate(train_z))
    with np.errstate(invalid="ignore"):
        left = [ds.clips[i].name for i in range(args.n) if not (np.abs(syn.z[i]) <= bound).all()]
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
        "n": args.n,
        "sigma": args.sigma,
        "seed": args.seed,
        "data": str(args.data),
        "dataset_kind": setup.dataset.kind,
        "start_source": setup.start_source,
        "start_clips": syn.starts,
        "fps": fps,
        "out": str(out),
        "files": {"trajectories": "trajectories", "plot": "rollout.png", "config": "rollout.json"},
        "summary": {
            "diverged": [ds.clips[i].name for i in diverged],
            "bound": bound,
            "left_bound": left,
            "max_abs_z": float(np.abs(syn.z).max()) if np.isfinite(syn.z).all() else float("inf"),
            "integration_seconds": seconds,
        },
    }
    from .analysis.solvers import plot_rollout

    frames = setup.frames_by_label()
    with staged_output(out, "rollout.json") as tmp:
        save_dataset(ds, tmp / "trajectories")
        plot_rollout(syn.z, times, frames, train_z, setup.feature_names(), tmp / "rollout.png",
                     title=f"{args.n} '{setup.gesture}' rollouts of {args.model}: {args.solver}, delta = {args.delta:g}, {args.steps} steps",
                     bound=bound)
        config["wall_seconds"] = time.perf_counter() - t_start
        write_json(tmp / "rollout.json", config)
    print(f"wrote {args.n} trajectories of {args.steps + 1} frames (t = 0 .. {times[-1]:g}) to {out}/trajectories, "
          f"rollout.png and rollout.json")
    return out


def main(argv=None):
    run(parse_args(argv), argv)


if __name__ == "__main__":
    main()
