"""What a rollout or a solver comparison starts from: a trained model, its dataset, the start clips.

:func:`load_setup` opens the dataset, resolves the gesture label, loads and checks the
checkpoint ``<checkpoints>/<gesture>/<model>/`` and picks the clips the starts come from (the
checkpoint's training clips; the gesture's clips of the dataset if none of them is found);
:func:`read_start_clips` and :func:`named_clips` give other starts (``--starts FILE.npz``,
``--clips``). The ``check_*`` functions and the ``MAX_*`` limits refuse, before any work,
values that would hang a command or fill the memory. :func:`add_setup_args` adds the options
that select all this to a command's parser (``rollout`` and ``compare`` share them).
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import DEFAULT_MODEL
from ..data.builtin import PACKAGE_CAMERA, open_dataset
from ..dynamics.store import find as find_checkpoint, trained as trained_labels
from ..data.dataset import Clip, Dataset
from ..dynamics import SOLVERS, GestureModel, load_model, model_class
from ..errors import ConfigError, SmashgError
from ..features import FeatureSpec, clip_states, states_to_keypoints
from ..dynamics.second_order import model_clip_states, model_order
from ..fileio import read_npz
from ..labels import ALL, is_all, resolve_label
from .instances import synthesize

from ..options import (BUILTIN_FOLDER, DEFAULT_CHECKPOINTS, DEFAULT_DATA, GESTURE_HELP, MAX_DELTA,  # noqa: E402,F401
                       MAX_DURATION, MAX_N, MAX_SEED, MAX_STEPS, MAX_VALUES, MIN_TOL, add_setup_args)


@dataclass
class SetupOptions:
    """The options of :func:`add_setup_args` as settings (the same names and defaults), the
    common part of the ``rollout`` and ``compare`` settings."""

    gesture: str | None = None
    model: str = DEFAULT_MODEL
    n: int | None = 5
    sigma: float = 0.1
    seed: int = 0
    checkpoints: str = DEFAULT_CHECKPOINTS
    data: str = DEFAULT_DATA
    out: str | None = None
    max_steps: int = MAX_STEPS


# --------------------------------------------------------------------------- checks before any work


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


def check_max_steps(max_steps: int) -> None:
    if max_steps < 1:
        raise ConfigError(f"max-steps must be >= 1, got {max_steps}")


def check_steps(steps: int, max_steps: int) -> None:
    check_max_steps(max_steps)
    if steps < 1:
        raise ConfigError(f"steps must be >= 1, got {steps}")
    if steps > max_steps:
        raise ConfigError(f"steps must be <= {max_steps} (raise the limit with --max-steps), got {steps}")


def check_values(n: int, frames: int, dim: int) -> None:
    """The output ``n x frames x dim`` must fit in memory (:data:`MAX_VALUES` numbers)."""
    if n * frames * dim > MAX_VALUES:
        raise ConfigError(f"n x (steps + 1) x D = {n} x {frames} x {dim} = {n * frames * dim:.3g} numbers, more than "
                          f"{MAX_VALUES:g}; use fewer --n or --steps")


# --------------------------------------------------------------------------- the model and its data


def train_command(gesture: str, model: str, checkpoints: str, data: str) -> str:
    """The ``train`` command line that makes the checkpoint ``load_setup`` looked for."""
    cmd = f"python -m smashg_torch.train gesture={gesture}"
    if model != DEFAULT_MODEL:
        cmd += f" model={model}"
    if data != DEFAULT_DATA:
        cmd += f" data.path={data}"
    if checkpoints != DEFAULT_CHECKPOINTS:
        cmd += f" checkpoint_dir={checkpoints}"
    return cmd


def check_compatible(model: GestureModel, dataset: Dataset, where: str) -> FeatureSpec | None:
    """The model's feature transform, after checking that it fits ``dataset`` and itself."""
    data_where = dataset.root or "the dataset"
    order = model_order(model)  # a second-order state holds the positions and their velocities
    if model.feature_spec is None:
        if dataset.kind == "hand":
            raise SmashgError(f"{where} was trained on {model.dim}-D state trajectories, but {data_where} holds hand keypoints")
        if dataset.dim * order != model.dim:
            raise SmashgError(f"{where} expects {model.dim}-D states, but {data_where} holds {dataset.dim}-D states")
        spec = None
    else:
        if dataset.kind != "hand":
            raise SmashgError(f"{where} was trained on hand features, but {data_where} holds {dataset.dim}-D state trajectories")
        try:
            spec = FeatureSpec(**model.feature_spec)
        except (TypeError, ValueError) as exc:
            raise SmashgError(f"{where}: bad feature configuration {model.feature_spec} ({exc})") from None
        if spec.dim * order != model.dim:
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
        return [self.model.standardizer.transform(model_clip_states(self.model, c)) for c in clips]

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
        order = model_order(self.model)  # a second-order state: the positions, then their velocities
        names = self.spec.names() if self.spec is not None else [f"x{i}" for i in range(self.model.dim // order)]
        return names if order == 1 else names + [f"d({n})/dt" for n in names]


def open_data(data: str) -> Dataset:
    """The dataset the starts come from; the built-in data is made if ``data`` is its folder and absent."""
    return open_dataset(Path(data), generate=os.path.normpath(data) == os.path.normpath(BUILTIN_FOLDER),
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
    folder = find_checkpoint(checkpoints, g, model_name, need_arrays=False, missing=lambda label, path: (
        f"no trained {model_name!r} model for gesture {label!r} in {path}; "
        f"train it first: {train_command(label, model_name, checkpoints, data)}"))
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


# --------------------------------------------------------------------------- which gestures, which starts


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
            if ALL in trained_labels(checkpoints, model):
                out.append(ALL)
        else:
            out.append(resolve_label(item, dataset.labels, where))
    return list(dict.fromkeys(out)), len(items) > 1 or any(is_all(x) for x in items)


def read_start_clips(path: str | os.PathLike, dataset: Dataset, model: GestureModel, spec: FeatureSpec | None,
                     label: str) -> list[Clip]:
    """One one-frame clip per start state of the ``--starts`` file ``path``, checked against
    ``model``. The file holds one array (or one named ``keypoints`` or ``states``): raw states
    (N, D) -- for a hand model its D hand features, unstandardised -- or hand keypoints
    (N, 21, 3) in metres (hand models only); hand clips get keypoints (from raw features:
    decoded, wrist at 0). For a second-order model each clip holds its pose twice: it starts at rest (v = 0)."""
    path = Path(path)
    reps = model_order(model)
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
        if arr.shape[1] != model.dim // reps:
            raise SmashgError(f"{path}: start states have D={arr.shape[1]}, but the model expects {model.dim // reps}-D states")
        return [Clip(f"{path.stem}[{i}]", label, np.ones(reps, bool), states=np.repeat(arr[i:i + 1], reps, 0), handedness="unknown")
                for i in range(len(arr))]
    if not is_keypoints:
        if arr.shape[1] != spec.dim:
            raise SmashgError(f"{path}: start states have D={arr.shape[1]}, but the model expects {spec.dim} raw hand features "
                              f"(rotation={spec.rotation}, include_root={spec.include_root}) or keypoints (N, 21, 3)")
        arr = states_to_keypoints(arr, spec)
    clips = [Clip(f"{path.stem}[{i}]", label, np.ones(reps, bool), keypoints=np.repeat(arr[i:i + 1], reps, 0)) for i in range(len(arr))]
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
