"""What every dynamics model shares: standardisation, training pairs, the registry, save/load.

A dynamics model learns ``y[t+1] = y[t] + f(y[t])`` on standardised states ``y`` (N, D).
Models are registered by name; saving writes arrays to ``model.npz`` and everything else to
``model.json`` in a folder (no pickle), and :func:`load_model` reads any registered model back.
A checkpoint folder is written whole (staged beside it and swapped in by rename), and records
the run it belongs to (``run_id``), so that models loaded together can be checked to come
from one training run (:func:`check_same_run`).
"""
from __future__ import annotations

import json
import os
import uuid
from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ..errors import ConfigError, SmashgError
from ..fileio import load_json, read_npz, staged_folder

MODEL_REGISTRY: dict[str, type] = {}
#: models shipped with the package; each lives in ``smashg_torch/dynamics/<name>.py`` and is
#: imported on first use (so gpytorch is only loaded when a GP is asked for)
from .. import BUILTIN_MODELS  # noqa: E402  (the one list, light to import)
CHECKPOINT_FORMAT = "smashg-dynamics"
#: the files of a checkpoint folder (config.yaml is written by ``train``); other entries of an
#: existing folder (training logs) are kept when a checkpoint is saved over it
CHECKPOINT_FILES = ("model.npz", "model.json", "config.yaml")


def new_run_id() -> str:
    """A fresh id for one training run, recorded in every checkpoint the run saves."""
    return uuid.uuid4().hex


def register(name: str) -> Callable[[type], type]:
    """Class decorator: make a dynamics model available under ``name``."""

    def wrap(cls: type) -> type:
        cls.name = name
        MODEL_REGISTRY[name] = cls
        return cls

    return wrap


def model_class(name: str) -> type:
    """The model class registered as ``name`` (importing a built-in model's module on demand)."""
    if name not in MODEL_REGISTRY and name in BUILTIN_MODELS:
        import importlib

        importlib.import_module(f"{__package__}.{name}")
    if name not in MODEL_REGISTRY:
        names = sorted(set(MODEL_REGISTRY) | set(BUILTIN_MODELS))
        raise ConfigError(f"unknown model {name!r}; available: {', '.join(names)}")
    return MODEL_REGISTRY[name]


#: how a feature that does not vary in the fitting frames is treated (Standardizer.fit)
CONSTANT_MODES = ("fix", "sklearn")
#: a feature whose spread is below this fraction of the largest feature's spread is constant
#: (the palm frame's three zero components come out at ~1e-18 of the others)
CONSTANT_TOL = 1e-9


@dataclass
class Standardizer:
    """Per-feature affine map to zero mean, unit variance: ``z = (x - mean) / scale``.

    ``fixed`` (D,) marks features that are constant in the data the map was fitted on (in
    the hand features: the index knuckle's y and z and the pinky knuckle's y in the palm
    frame, zero by construction). They are not part of the learned state: :meth:`transform`
    puts 0 there, :meth:`inverse` returns their constant value whatever ``z`` holds, so
    neither start noise nor a model's field can move them (a model's field is also masked
    to 0 there, see :meth:`GestureModel.field`). ``free`` is the complement.
    """

    mean: np.ndarray
    scale: np.ndarray
    fixed: np.ndarray | None = None

    def __post_init__(self):
        self.mean = np.asarray(self.mean, dtype=np.float64)
        self.scale = np.asarray(self.scale, dtype=np.float64)
        self.fixed = np.zeros(self.mean.shape, bool) if self.fixed is None else np.asarray(self.fixed, dtype=bool)

    @classmethod
    def fit(cls, X: np.ndarray, constant: str = "fix") -> "Standardizer":
        """X: (N, D) finite rows.

        ``constant="fix"`` (default): features whose spread is below ``CONSTANT_TOL`` of the
        largest are held at their mean (``fixed``), with scale 1. ``constant="sklearn"``:
        exactly scikit-learn's ``StandardScaler`` (what the study's code used): a feature that
        is constant up to rounding keeps its tiny spread as its scale, and only an exactly
        constant one gets scale 1; nothing is fixed.
        """
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or not len(X):
            raise SmashgError(f"cannot fit a standardiser on an array of shape {X.shape}; need (N, D) with N >= 1")
        if constant == "sklearn":
            from sklearn.preprocessing import StandardScaler

            sc = StandardScaler().fit(X)
            return cls(mean=sc.mean_.copy(), scale=sc.scale_.copy())
        if constant != "fix":
            raise ConfigError(f"unknown standardiser constant mode {constant!r}; choose one of {', '.join(CONSTANT_MODES)}")
        scale = X.std(axis=0)
        fixed = scale <= CONSTANT_TOL * max(float(scale.max()), 1e-300)
        scale[fixed] = 1.0
        return cls(mean=X.mean(axis=0), scale=scale, fixed=fixed)

    @property
    def dim(self) -> int:
        return int(self.mean.shape[0])

    @property
    def free(self) -> np.ndarray:
        """(D,) bool: the features the dynamics and the noise may move."""
        return ~self.fixed

    def transform(self, X):
        Z = (X - self.mean) / self.scale
        if self.fixed.any():
            Z = np.array(Z, dtype=np.float64, copy=True)
            Z[..., self.fixed] = np.where(np.isnan(Z[..., self.fixed]), np.nan, 0.0)
        return Z

    def inverse(self, Z):
        X = Z * self.scale + self.mean
        if self.fixed.any():
            X = np.array(X, dtype=np.float64, copy=True)
            X[..., self.fixed] = np.where(np.isnan(X[..., self.fixed]), np.nan, self.mean[self.fixed])
        return X

    def pin(self, Z):
        """``Z`` with the fixed features set to 0 (where they belong in standardised units)."""
        if not self.fixed.any():
            return Z
        Z = np.array(Z, dtype=np.float64, copy=True)
        Z[..., self.fixed] = 0.0
        return Z

    def arrays(self) -> dict[str, np.ndarray]:
        return {"mean": self.mean, "scale": self.scale, "fixed": self.fixed}


def transition_pairs(trajectories: Iterable[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Consecutive pairs ``(y[t], y[t+1])`` from (T, D) arrays, skipping any pair with a NaN
    (dropped frames are NaN), so that no pair spans a gap."""
    xs, ys = [], []
    for traj in trajectories:
        ok = np.isfinite(traj).all(axis=1)
        keep = ok[:-1] & ok[1:]
        xs.append(traj[:-1][keep])
        ys.append(traj[1:][keep])
    if not xs or sum(len(x) for x in xs) == 0:
        raise SmashgError("no valid consecutive frame pairs to learn from")
    return np.concatenate(xs), np.concatenate(ys)


@dataclass
class TrainData:
    """What a model may learn from, all in standardised units.

    ``X``, ``Y``: (N, D) pairs ``y[t]``, ``y[t+1]`` (never across a gap); ``trajectories``: the
    training clips as (T, D) arrays with NaN rows at dropped frames (for models trained on
    windows, e.g. the neural ODE); ``val_trajectories``: clips held out for early stopping
    (may be empty); ``trainer``: training settings (epochs, learning rate, accelerator, seed,
    log folder ...) for the models that train by gradient descent.
    """

    X: np.ndarray
    Y: np.ndarray
    trajectories: list[np.ndarray] = dc_field(default_factory=list)
    val_trajectories: list[np.ndarray] = dc_field(default_factory=list)
    trainer: dict = dc_field(default_factory=dict)

    @classmethod
    def from_trajectories(cls, train: list[np.ndarray], val: list[np.ndarray] | None = None, trainer: dict | None = None):
        X, Y = transition_pairs(train)
        return cls(X, Y, list(train), list(val or []), dict(trainer or {}))


class DynamicsModel:
    """Protocol for a dynamics model over standardised states (any dimension D).

    A model is one small class registered with :func:`register`: it fits from
    :class:`TrainData`, exposes its vector field as a torch module (:meth:`field`), and
    saves as named arrays plus JSON-able hyperparameters. ``f`` (numpy) comes for free.
    """

    name = "base"
    #: the integrator the model was fitted for: "euler" for models of the map
    #: ``y + f(y)`` (krr, rff, gp); a neural ODE trained through RK4 says "rk4"
    solver = "euler"

    def fit(self, data: TrainData) -> "DynamicsModel":
        raise NotImplementedError

    def field(self):
        """The fitted vector field as a :class:`~smashg_torch.dynamics.field.VectorField`
        (float64 buffers; ``.float()`` for float32)."""
        raise NotImplementedError

    def f(self, Z: np.ndarray) -> np.ndarray:
        """(N, D) standardised states -> (N, D) residuals, so that next = Z + f(Z)."""
        import torch

        with torch.no_grad():
            return self.field().f(torch.as_tensor(np.asarray(Z, dtype=np.float64))).numpy()

    def cached_f(self, Z: np.ndarray) -> np.ndarray:
        """:meth:`f` through a field built once and kept in ``self._field``: for models whose
        ``fit`` and ``set_arrays`` reset ``self._field = None`` (use as ``f = DynamicsModel.cached_f``)."""
        import torch

        if getattr(self, "_field", None) is None:
            self._field = self.field()
        with torch.no_grad():
            return self._field.f(torch.as_tensor(np.asarray(Z, dtype=np.float64))).numpy()

    def step_variance(self, Z: np.ndarray, observation_noise: bool = True) -> np.ndarray | None:
        """Optional posterior hook: (N, D) variance of the one-step transition ``z[t+1] - z[t]``
        at the standardised states ``Z`` (with ``observation_noise``: of an observed step, the
        predictive), or None for a model without a posterior (the default). Models that give
        one can be sampled (:mod:`smashg_torch.synthesis.posterior`) and calibrated
        (:mod:`smashg_torch.analysis.calibration`)."""
        return None

    def params(self) -> dict:
        """JSON-able hyperparameters; ``cls(**params())`` rebuilds an unfitted twin."""
        raise NotImplementedError

    def arrays(self) -> dict[str, np.ndarray]:
        """Fitted state as named arrays."""
        raise NotImplementedError

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        raise NotImplementedError


@dataclass
class GestureModel:
    """A fitted dynamics model with everything needed to use it on raw data.

    ``standardizer`` maps raw states (features or generic states, D columns) to the model's
    space; ``feature_spec`` is the feature transform (a dict of FeatureSpec fields) or None for
    generic state data; ``gesture`` is the label it was trained on ("all" for every label).
    """

    dynamics: DynamicsModel
    standardizer: Standardizer
    gesture: str
    feature_spec: dict | None
    info: dict
    #: the training run this model came from (shared by the models of one ``fit_models`` /
    #: ``train`` run); None for a checkpoint saved before run ids were recorded
    run_id: str | None = None
    #: the state's order: 1 = positions (features or states), 2 = positions and their velocities
    #: (:mod:`smashg_torch.dynamics.second_order`; the field's position half is the velocity)
    order: int = 1
    #: for order 2, what the velocity half of the model's output is: "next" (the next velocity)
    #: or "rate" (the acceleration); see :mod:`smashg_torch.dynamics.second_order`
    velocity_target: str = "rate"

    @property
    def position_dim(self) -> int:
        """Dimension of the positions (features or states): ``dim`` for order 1, half of it for 2."""
        return self.dim // self.order

    def clip_states(self, clip) -> "np.ndarray":
        """(T, dim) raw states of ``clip`` in this model's state (its features, and for order 2
        their velocities); NaN rows where undefined."""
        from .second_order import model_clip_states

        return model_clip_states(self, clip)

    def positions(self, raw):
        """(..., dim) raw states -> (..., position_dim) positions (features or states)."""
        from .second_order import positions

        return positions(raw, self.order)

    @property
    def dim(self) -> int:
        return self.standardizer.dim

    def f(self, Z: np.ndarray) -> np.ndarray:
        """(N, D) -> (N, D) residuals; 0 on the standardiser's fixed features."""
        out = self.dynamics.f(Z)
        if self.order == 2:
            from .second_order import second_order_f

            out = second_order_f(out, Z, self.standardizer.mean, self.standardizer.scale, self.velocity_target)
        if self.standardizer.fixed.any():
            out = out * self.standardizer.free
        return out

    def step(self, Z: np.ndarray, delta: float = 1.0) -> np.ndarray:
        """One step of length ``delta`` with the model's own integrator, in standardised units:
        the map ``Z + delta f(Z)`` for models of the map, one RK4 step for an ODE trained
        through RK4, and so on. Z: (N, D)."""
        if self.dynamics.solver == "euler":
            return Z + delta * self.f(Z)
        import torch

        from .field import integrate

        with torch.no_grad():
            return integrate(self.field(), Z, steps=1, delta=delta, solver=self.dynamics.solver)[:, 1].cpu().numpy()

    def field(self):
        """The vector field ``dz/dt = f(z)`` as a torch module (cached)."""
        if getattr(self, "_field", None) is None:
            field = self.dynamics.field()
            if self.order == 2:
                from .second_order import SecondOrderField

                field = SecondOrderField(field, self.standardizer.mean, self.standardizer.scale, self.velocity_target)
            if self.standardizer.fixed.any():
                from .field import MaskedField

                field = MaskedField(field, self.standardizer.free)
            self._field = field
        return self._field

    def save(self, folder: str | os.PathLike, files: dict[str, str | bytes] | None = None) -> Path:
        """Write ``model.npz`` + ``model.json`` (and ``files``: name -> text or bytes, e.g.
        ``config.yaml``) as the checkpoint folder ``folder``.

        The folder is staged beside ``folder`` and swapped in whole by rename, so an interrupt
        leaves either the old checkpoint or the new one, never a mix of the two; entries of an
        existing folder other than :data:`CHECKPOINT_FILES` (training logs) are kept. The
        model's ``run_id`` is recorded (a fresh one is made if it has none).
        """
        folder = Path(folder)
        files = dict(files or {})
        bad = [n for n in files if n in ("model.npz", "model.json") or Path(n).name != n]
        if bad:
            raise ValueError(f"save: invalid extra file name(s) {bad}")
        if self.run_id is None:
            self.run_id = new_run_id()
        arrays = {f"dyn.{k}": v for k, v in self.dynamics.arrays().items()}
        arrays["std.mean"] = self.standardizer.mean
        arrays["std.scale"] = self.standardizer.scale
        arrays["std.fixed"] = self.standardizer.fixed
        meta = {
            "format": CHECKPOINT_FORMAT,
            "version": 1,
            "model": self.dynamics.name,
            "params": self.dynamics.params(),
            "gesture": self.gesture,
            "run_id": self.run_id,
            "dim": self.dim,
            "order": self.order,
            "velocity_target": self.velocity_target,
            "feature_spec": self.feature_spec,
            "info": self.info,
        }
        with staged_folder(folder, replace=CHECKPOINT_FILES + tuple(files)) as tmp:
            with open(tmp / "model.npz", "wb") as fh:
                np.savez(fh, **arrays)
            (tmp / "model.json").write_text(json.dumps(meta, indent=1))
            for name, content in files.items():
                if isinstance(content, bytes):
                    (tmp / name).write_bytes(content)
                else:
                    (tmp / name).write_text(content)
        return folder


def load_model(folder: str | os.PathLike) -> GestureModel:
    """Read a model saved by :meth:`GestureModel.save` (any registered model class).

    A tampered or damaged checkpoint is refused with one :class:`SmashgError` naming the file:
    ``model.json`` must be an object with ``model``, ``params`` (an object the model accepts)
    and ``gesture``; ``model.npz`` must hold the model's arrays and the standardiser's (1-D, of
    one length), every numeric array finite, and the model must predict a step from them.
    """
    folder = Path(folder)
    meta_path, arr_path = folder / "model.json", folder / "model.npz"
    if not meta_path.is_file() or not arr_path.is_file():
        raise SmashgError(f"{folder}: no trained model here (expected model.json and model.npz); train one first")
    meta = load_json(meta_path.read_bytes(), str(meta_path), SmashgError)
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        raise SmashgError(f"{meta_path}: not a smashg dynamics checkpoint")
    for key, kind in (("model", str), ("params", dict), ("gesture", str)):
        if not isinstance(meta.get(key), kind):
            raise SmashgError(f"{meta_path}: '{key}' is missing or not a {'string' if kind is str else 'JSON object'}")
    for key in ("feature_spec", "info"):
        if meta.get(key) is not None and not isinstance(meta[key], dict):
            raise SmashgError(f"{meta_path}: '{key}' must be a JSON object")
    try:
        cls = model_class(meta["model"])
    except SmashgError as exc:
        raise SmashgError(f"{meta_path}: {exc}") from None
    try:
        dyn = cls(**meta["params"])
    except (TypeError, ValueError, SmashgError) as exc:
        raise SmashgError(f"{meta_path}: bad model parameters ({exc})") from None
    arrays = read_npz(arr_path, "model arrays", SmashgError)
    for key in ("std.mean", "std.scale"):
        if key not in arrays:
            raise SmashgError(f"{arr_path}: array '{key}' is missing")
    for key, arr in arrays.items():
        if arr.dtype == bool:
            continue
        if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise SmashgError(f"{arr_path}: array '{key}' is not numeric ({arr.dtype})")
        if not np.isfinite(arr).all():
            raise SmashgError(f"{arr_path}: array '{key}' holds NaN or infinite values; the checkpoint is damaged, retrain it")
    mean, scale, fixed = arrays["std.mean"], arrays["std.scale"], arrays.get("std.fixed")
    if mean.ndim != 1 or not len(mean) or scale.shape != mean.shape or (fixed is not None and fixed.shape != mean.shape):
        raise SmashgError(f"{arr_path}: the standardiser arrays must be 1-D of one length, got "
                          f"{mean.shape}, {scale.shape}{'' if fixed is None else f', {fixed.shape}'}")
    if not (scale > 0).all():
        raise SmashgError(f"{arr_path}: array 'std.scale' must be positive")
    if meta.get("dim") is not None and meta["dim"] != len(mean):
        raise SmashgError(f"{meta_path}: dim {meta['dim']!r} does not match the standardiser's {len(mean)}")
    try:
        dyn.set_arrays({k[4:]: v for k, v in arrays.items() if k.startswith("dyn.")})
    except KeyError as exc:
        raise SmashgError(f"{arr_path}: array 'dyn.{exc.args[0]}' is missing") from None
    except (TypeError, ValueError, IndexError, SmashgError) as exc:
        raise SmashgError(f"{arr_path}: the model arrays do not fit the model ({exc})") from None
    std = Standardizer(mean=mean, scale=scale, fixed=fixed)
    order = meta.get("order", 1)  # checkpoints saved before the order was recorded are first order
    if isinstance(order, bool) or order not in (1, 2) or len(mean) % order:
        raise SmashgError(f"{meta_path}: 'order' must be 1 or 2 (2 needs an even dimension), got {order!r} for dimension {len(mean)}")
    target = meta.get("velocity_target", "rate")
    if target not in ("next", "rate"):
        raise SmashgError(f"{meta_path}: 'velocity_target' must be next or rate, got {target!r}")
    model = GestureModel(dyn, std, meta["gesture"], meta.get("feature_spec"), meta.get("info") or {}, meta.get("run_id"),
                         int(order), target)
    try:  # one step from the origin: arrays of the wrong shape fail here, not in the middle of a command
        step = np.asarray(model.f(np.zeros((1, std.dim))))
    except Exception as exc:  # shape mismatches surface as many types (torch, numpy, scikit-learn)
        raise SmashgError(f"{arr_path}: the model arrays do not fit the model ({type(exc).__name__}: {exc})") from None
    if step.shape != (1, std.dim):
        raise SmashgError(f"{arr_path}: the model predicts a step of shape {step.shape} for a state of dimension {std.dim}")
    model._field = None
    model.folder = folder
    return model


def check_same_run(models) -> None:
    """Refuse models that come from different training runs (different ``run_id``): gestures
    of two runs may use different standardisers, so using them together would mix spaces.

    ``models``: GestureModels, or a dict {name: GestureModel}. Models that all lack a run id
    (checkpoints saved before run ids were recorded) cannot be checked and pass; a mix of
    such a model with models that have one is refused.
    """
    items = list(models.items()) if isinstance(models, dict) else [(getattr(m, "folder", None) or m.gesture, m) for m in models]
    ids = {str(name): m.run_id for name, m in items}
    if len(set(ids.values())) <= 1:
        return
    groups: dict = {}
    for name, rid in ids.items():
        groups.setdefault(rid, []).append(name)
    desc = "; ".join(f"run {rid or '(none recorded)'}: {', '.join(names)}" for rid, names in groups.items())
    raise SmashgError(f"these checkpoints come from different training runs and cannot be used together ({desc}); "
                      f"retrain them in one run (python -m smashg_torch.train gesture=...) or use one run's checkpoints")
