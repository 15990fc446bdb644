"""Dynamics: models ``y[t+1] = y[t] + f(y[t])`` over standardised states, registered by name.

In: state trajectories (from :func:`smashg_torch.features.dataset_states`) of one gesture.
Out: a trained :class:`GestureModel` (standardiser + :class:`DynamicsModel`) whose
:class:`VectorField` is integrated in continuous time (:func:`integrate`: euler, midpoint,
rk4, dopri5), saved as a checkpoint folder and exportable to ONNX.
"""
from . import krr  # noqa: F401  (registers "krr"; the others are imported on first use)
from .base import (BUILTIN_MODELS, MODEL_REGISTRY, DynamicsModel, GestureModel, Standardizer, TrainData, check_same_run, load_model,
                   model_class, new_run_id, register, transition_pairs)
from .field import SOLVERS, VectorField, integrate

__all__ = ["BUILTIN_MODELS", "MODEL_REGISTRY", "SOLVERS", "DynamicsModel", "GestureModel", "Standardizer", "TrainData", "VectorField",
           "check_same_run", "integrate", "load_model", "model_class", "new_run_id", "register", "transition_pairs"]
