"""What every dynamics model shares: standardisation, training pairs, the registry, save/load.

A dynamics model learns ``y[t+1] = y[t] + f(y[t])`` on standardised states ``y`` (N, D).
Models are registered by name; saving writes arrays to ``model.npz`` and everything else to
``model.json`` in a folder (no pickle), and :func:`load_model` reads any registered model back.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ..errors import ConfigError, SmashgError
from ..fileio import atomic_write, read_npz

MODEL_REGISTRY: dict[str, type] = {}
#: models shipped with the package; each lives in ``smashg_torch/dynamics/<name>.py`` and is
#: imported on first use (so gpytorch is only loaded when a GP is asked for)
BUILTIN_MODELS = ("krr", "rff", "gp", "node")
CHECKPOINT_FORMAT = "smashg-dynamics"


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


@dataclass
class Standardizer:
    """Per-feature affine map to zero mean, unit variance: ``z = (x - mean) / scale``."""

    mean: np.ndarray
    scale: np.ndarray

    @classmethod
    def fit(cls, X: np.ndarray) -> "Standardizer":
        """X: (N, D) finite rows. Constant features get scale 1 (as scikit-learn does)."""
        scale = X.std(axis=0)
        scale[scale < 1e-12] = 1.0
        return cls(mean=X.mean(axis=0), scale=scale)

    def transform(self, X):
        return (X - self.mean) / self.scale

    def inverse(self, Z):
        return Z * self.scale + self.mean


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

    @property
    def dim(self) -> int:
        return int(self.standardizer.mean.shape[0])

    def f(self, Z: np.ndarray) -> np.ndarray:
        return self.dynamics.f(Z)

    def step(self, Z: np.ndarray, delta: float = 1.0) -> np.ndarray:
        """One step of length ``delta`` with the model's own integrator, in standardised units:
        the map ``Z + delta f(Z)`` for models of the map, one RK4 step for an ODE trained
        through RK4, and so on. Z: (N, D)."""
        if self.dynamics.solver == "euler":
            return Z + delta * self.dynamics.f(Z)
        import torch

        from .field import integrate

        with torch.no_grad():
            return integrate(self.field(), Z, steps=1, delta=delta, solver=self.dynamics.solver)[:, 1].cpu().numpy()

    def field(self):
        """The vector field ``dz/dt = f(z)`` as a torch module (cached)."""
        if getattr(self, "_field", None) is None:
            self._field = self.dynamics.field()
        return self._field

    def save(self, folder: str | os.PathLike) -> Path:
        """Write ``model.npz`` + ``model.json`` into ``folder``; each file is written under a
        temporary name and renamed, so a crash never leaves a half-written one."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        arrays = {f"dyn.{k}": v for k, v in self.dynamics.arrays().items()}
        arrays["std.mean"] = self.standardizer.mean
        arrays["std.scale"] = self.standardizer.scale
        meta = {
            "format": CHECKPOINT_FORMAT,
            "version": 1,
            "model": self.dynamics.name,
            "params": self.dynamics.params(),
            "gesture": self.gesture,
            "dim": self.dim,
            "feature_spec": self.feature_spec,
            "info": self.info,
        }
        atomic_write(folder / "model.npz", lambda tmp: np.savez(tmp, **arrays))
        atomic_write(folder / "model.json", lambda tmp: Path(tmp).write_text(json.dumps(meta, indent=1)))
        return folder


def load_model(folder: str | os.PathLike) -> GestureModel:
    """Read a model saved by :meth:`GestureModel.save` (any registered model class)."""
    folder = Path(folder)
    meta_path, arr_path = folder / "model.json", folder / "model.npz"
    if not meta_path.is_file() or not arr_path.is_file():
        raise SmashgError(f"{folder}: no trained model here (expected model.json and model.npz); train one first")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise SmashgError(f"{meta_path}: not valid JSON ({exc})") from None
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise SmashgError(f"{meta_path}: not a smashg dynamics checkpoint")
    cls = model_class(meta["model"])
    arrays = read_npz(arr_path, "model arrays", SmashgError)
    dyn = cls(**meta["params"])
    dyn.set_arrays({k[4:]: v for k, v in arrays.items() if k.startswith("dyn.")})
    std = Standardizer(mean=arrays["std.mean"], scale=arrays["std.scale"])
    return GestureModel(dyn, std, meta["gesture"], meta.get("feature_spec"), meta.get("info", {}))
