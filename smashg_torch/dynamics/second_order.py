"""Second-order state ``y = (x, v)``: positions and their per-frame velocity, learnt as a second-order field.

In: (T, D) state trajectories (hand features from :func:`smashg_torch.features.clip_states`, or
generic states; with ``features.include_root`` the wrist position and its velocity are part of it).
Out: (T, 2D) second-order trajectories, their positions back, and the field that integrates them.

The velocity is the **forward difference** in frames, ``v[t] = x[t+1] - x[t]``: it is defined
where frames ``t`` and ``t+1`` are both valid, so the last frame of a clip and the frame before
a gap are NaN rows (invalid) in the second-order state. The position half is ``x`` itself, so
``positions(with_velocity(x))`` is ``x`` exactly on those frames, and ``x[t0] + cumsum(v)``
rebuilds the clip over any run of valid frames (see :func:`rebuild_positions`). Euler angles
are differenced as they are, with no wrap to +-pi: the built-in data never crosses it (|yaw| up
to 169 deg, the largest change in one frame 57 deg); for data that may, use ``features.rotation=6d``.

The field is ``dy/dt = (dx/dt, dv/dt) = (v, a(x, v))``: only the acceleration ``a`` is learnt
(from the velocity half of a registered model's output, fitted on the pairs ``y[t] -> y[t+1]``),
the position half is the state's own velocity. With the standardiser ``z = (y - mean) / scale``
that is, in standardised units, ``dz_x/dt = (z_v scale_v + mean_v) / scale_x`` (exact, affine).
What the velocity half of the model's output ``o_v(z)`` means is the ``velocity_target``:

- ``"next"`` (models fitted on pairs: krr, rff, gp): ``o_v`` is the next velocity, ``z_v[t+1]``;
  the model is fitted on the pairs with the target ``z_v[t+1] + z_v[t]`` (so that its residual
  ``target - z_v[t]`` is the next velocity), and ``dz_v/dt = o_v(z) - z_v``. Where a kernel
  model knows nothing its output falls to 0, so the hand comes to rest (the data's mean
  velocity) instead of flying on at its last speed;
- ``"rate"`` (models trained through their own integrator on windows: node, eflow):
  ``dz_v/dt = o_v(z)``, the acceleration itself.

One explicit Euler step of length 1 is therefore the discrete map

    x[t+1] = x[t] + v[t]            (exact for data, by the forward difference)
    v[t+1] = v[t] + a(x[t], v[t])   (learnt; "next": v[t+1] = the model's next velocity)

and a step of length ``delta`` is ``x + delta v``, ``v + delta a``: time is still in frames.
Rollouts start from ``(x[t0], x[t0+1] - x[t0])``, so a second-order rollout sees one frame
more of its start clip than a first-order one. Models fitted by gradient descent through their
own integrator (node) learn the position half too; it is replaced by ``v`` when used.
"""
from __future__ import annotations

import numpy as np
import torch

from ..errors import ConfigError
from .field import VectorField

#: the state orders a model may learn: 1 = positions (the study), 2 = positions and velocities
ORDERS = (1, 2)
#: what the velocity half of a second-order model's output is (see the module docstring)
VELOCITY_TARGETS = ("next", "rate")


def velocity_target(choice: str, solver: str) -> str:
    """``state.velocity_target`` resolved for a model whose integrator is ``solver``: ``auto`` is
    ``next`` for models of the map (solver euler, fitted on pairs), ``rate`` for the others;
    ``next`` for a model trained through another integrator is a ConfigError."""
    if choice not in VELOCITY_TARGETS + ("auto",):
        raise ConfigError(f"state.velocity_target must be one of auto, {', '.join(VELOCITY_TARGETS)}, got {choice!r}")
    if choice == "auto":
        return "next" if solver == "euler" else "rate"
    if choice == "next" and solver != "euler":
        raise ConfigError(f"state.velocity_target=next needs a model fitted on pairs (its solver is {solver}); use rate or auto")
    return choice


def next_velocity_pairs(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """The fitting targets of ``"next"``: ``Y`` with its velocity half ``Y_v + X_v``, so that a
    model's residual ``target - X`` has the next velocity ``Y_v`` as its velocity half."""
    d = X.shape[1] // 2
    out = np.array(Y, dtype=np.float64, copy=True)
    out[:, d:] += X[:, d:]
    return out


def check_order(order) -> int:
    """``order`` as an int, or a one-line ConfigError naming the choices."""
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or int(order) not in ORDERS:
        raise ConfigError(f"state.order must be one of {', '.join(map(str, ORDERS))}, got {order!r}")
    return int(order)


def with_velocity(states: np.ndarray) -> np.ndarray:
    """(T, D) positions (NaN rows = invalid frames) -> (T, 2D) ``(x, v)``, ``v[t] = x[t+1] - x[t]``;
    a row is NaN where frame ``t`` or ``t + 1`` is invalid or missing (the last frame)."""
    x = np.asarray(states, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"with_velocity: expected (T, D) states, got shape {x.shape}")
    out = np.full((len(x), 2 * x.shape[1]), np.nan)
    ok = np.isfinite(x).all(axis=1)
    keep = np.zeros(len(x), bool)
    keep[:-1] = ok[:-1] & ok[1:]
    out[keep, : x.shape[1]] = x[:-1][keep[:-1]]
    out[keep, x.shape[1]:] = (x[1:] - x[:-1])[keep[:-1]]
    return out


def order_states(states: np.ndarray, order: int) -> np.ndarray:
    """(T, D) positions -> the state of ``order`` (the same for 1, :func:`with_velocity` for 2)."""
    return np.asarray(states, dtype=np.float64) if check_order(order) == 1 else with_velocity(states)


def positions(states, order: int):
    """(..., order * D) states -> (..., D) positions (the first half of a second-order state)."""
    order = check_order(order)
    if order == 1:
        return states
    d = states.shape[-1]
    if d % 2:
        raise ValueError(f"a second-order state has an even dimension, got {d}")
    return states[..., : d // 2]


def rebuild_positions(y: np.ndarray) -> np.ndarray:
    """(T, 2D) second-order states -> (T, D) positions rebuilt from the velocities alone: over
    each run of valid rows ``t0 .. t1``, ``x[t0]`` and then ``x[t0] + v[t0] + ... + v[t-1]`` up
    to ``t = t1 + 1`` (where the run's last velocity lands); NaN elsewhere (T + 1 rows when the
    last row is valid). On a clip's second-order state this is the clip again on every frame
    that was valid with a valid neighbour: the check that the velocity half is the documented
    forward difference of the position half."""
    y = np.asarray(y, dtype=np.float64)
    d = y.shape[1] // 2
    out = np.full((len(y) + 1, d), np.nan)
    ok = np.isfinite(y).all(axis=1)
    t = 0
    while t < len(y):
        if not ok[t]:
            t += 1
            continue
        end = t
        while end < len(y) and ok[end]:
            end += 1
        out[t] = y[t, :d]
        out[t + 1 : end + 1] = y[t, :d] + np.cumsum(y[t:end, d:], axis=0)
        t = end
    return out[: len(y)] if not ok[-1] else out


class SecondOrderField(VectorField):
    """``dz/dt = (position rate, inner's velocity rate)`` over standardised second-order states.

    ``inner``: any fitted field over the (B, 2D) standardised state; only its velocity half (the
    acceleration) is used. The position half is ``(z_v * scale_v + mean_v) / scale_x``, the
    state's velocity in the position's standardised units. Elementwise and a concat only, so it
    exports to ONNX as its inner field does.
    """

    def __init__(self, inner: VectorField, mean: np.ndarray, scale: np.ndarray, target: str = "rate"):
        super().__init__()
        if target not in VELOCITY_TARGETS:
            raise ValueError(f"unknown velocity target {target!r}")
        self.inner, self.target = inner, target
        self.dim = int(inner.dim)
        if self.dim % 2 or len(mean) != self.dim:
            raise ValueError(f"a second-order field needs an even dimension matching the standardiser, got {self.dim}, {len(mean)}")
        d = self.dim // 2
        ref = next(iter(list(inner.parameters()) + list(inner.buffers())), None)
        dtype = ref.dtype if ref is not None else torch.float64
        mean, scale = np.asarray(mean, np.float64), np.asarray(scale, np.float64)
        self.register_buffer("rate", torch.as_tensor(scale[d:] / scale[:d], dtype=dtype))
        self.register_buffer("offset", torch.as_tensor(mean[d:] / scale[:d], dtype=dtype))

    def f(self, z: torch.Tensor) -> torch.Tensor:
        d = self.dim // 2
        accel = self.inner.f(z)[..., d:]
        if self.target == "next":
            accel = accel - z[..., d:]
        return torch.cat([z[..., d:] * self.rate.to(z.dtype) + self.offset.to(z.dtype), accel], dim=-1)


def second_order_f(residual: np.ndarray, Z: np.ndarray, mean: np.ndarray, scale: np.ndarray,
                   target: str = "rate") -> np.ndarray:
    """The numpy twin of :class:`SecondOrderField`: a model's (N, 2D) output ``residual`` at the
    standardised states ``Z`` with its position half replaced by the velocity (and, for the
    ``"next"`` target, the next velocity turned into its rate)."""
    Z = np.asarray(Z, dtype=np.float64)
    d = Z.shape[-1] // 2
    out = np.array(residual, dtype=np.float64, copy=True)
    out[..., :d] = (Z[..., d:] * scale[d:] + mean[d:]) / scale[:d]
    if target == "next":
        out[..., d:] -= Z[..., d:]
    return out


def model_order(model) -> int:
    """The state order of a GestureModel (1 for anything that records none, e.g. a wrapper)."""
    return int(getattr(model, "order", 1))


def model_clip_states(model, clip) -> np.ndarray:
    """(T, dim) raw states of ``clip`` in ``model``'s state: its features (or generic states),
    and for a second-order model their velocities; NaN rows where undefined."""
    from ..features import FeatureSpec, clip_states

    spec = FeatureSpec(**model.feature_spec) if model.feature_spec else None
    return order_states(clip_states(clip, spec), model_order(model))


def model_positions(model, raw):
    """(..., dim) raw states of ``model`` -> (..., dim / order) positions (features or states)."""
    return positions(raw, model_order(model))
