"""Fields of several gestures in one state space: rebased, mixed, blended over time, and a return home.

Each gesture's :class:`~smashg_torch.dynamics.GestureModel` learns ``dz/dt = f(z)`` in its
own standardised space ``z = (x - mean) / scale``. The models of one ``train gesture=all`` run
share one standardiser (``standardizer.per=shared``, the default), and their fields can then be
added as they are. Models with different standardisers (``per=label``, or two runs) are brought
into the space of a reference model exactly, through the raw features ``x``
(:class:`RebasedField`): ``dz_r/dt = (scale_m / scale_r) f_m(z_m)`` with
``z_m = (scale_r z_r + mean_r - mean_m) / scale_m``.

:func:`common_space` does that for a set of models and says whether they were shared.
On top of it:

- :class:`MixedField`: a fixed weighted sum ``sum_i w_i f_i(z)`` (the weights sum to one):
  gestures as motion primitives that mix;
- :class:`ReturnField`: a speed-limited pull toward a target state (the shared fist start of
  the built-in gestures): ``(target - z) * min(1 / tau, speed / |target - z|)`` -- a constant
  speed while far, an exponential approach with time constant ``tau`` when near;
- :class:`ScheduledField`: a time-dependent field that hands over from one component to the
  next at given times, each hand-over a cosine ramp of the weights over a window, so that the
  velocity (and so the trajectory's frame-to-frame step) never jumps. Any torchdiffeq solver
  integrates it (:func:`smashg_torch.dynamics.integrate` passes ``t``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..dynamics import GestureModel, Standardizer, VectorField
from ..errors import SmashgError


def _dtype(field: VectorField) -> torch.dtype:
    ref = next(iter(list(field.parameters()) + list(field.buffers())), None)
    return ref.dtype if ref is not None else torch.float64


class RebasedField(VectorField):
    """``inner`` (a field in the space of ``own``) seen in the space of ``target``, through the
    raw features; the fixed features of ``own`` are held at 0 in its space (as its
    standardiser's ``transform`` does) and ``target``'s fixed features do not move."""

    def __init__(self, inner: VectorField, own: Standardizer, target: Standardizer):
        super().__init__()
        if own.dim != target.dim:
            raise SmashgError(f"cannot rebase a {own.dim}-D field into a {target.dim}-D space")
        self.inner, self.dim = inner, int(inner.dim)
        dt = _dtype(inner)
        self.register_buffer("a", torch.as_tensor(target.scale / own.scale, dtype=dt))
        self.register_buffer("b", torch.as_tensor((target.mean - own.mean) / own.scale, dtype=dt))
        self.register_buffer("own_free", torch.as_tensor(own.free.astype(np.float64), dtype=dt))
        self.register_buffer("out_free", torch.as_tensor(target.free.astype(np.float64), dtype=dt))

    def f(self, z: torch.Tensor) -> torch.Tensor:
        zm = (self.a.to(z.dtype) * z + self.b.to(z.dtype)) * self.own_free.to(z.dtype)
        return self.inner.f(zm) / self.a.to(z.dtype) * self.out_free.to(z.dtype)


@dataclass
class Space:
    """Several gestures' fields in one standardised space: ``standardizer`` (the reference
    model's), ``fields`` (label -> :class:`VectorField`, masked on the fixed features),
    ``feature_spec`` (the models' common feature configuration, None for state models) and
    ``shared``: whether every model already used this very standardiser (nothing rebased)."""

    standardizer: Standardizer
    fields: dict[str, VectorField]
    feature_spec: dict | None
    reference: str
    shared: bool


def same_standardizer(a: Standardizer, b: Standardizer) -> bool:
    return (np.array_equal(a.mean, b.mean) and np.array_equal(a.scale, b.scale)
            and np.array_equal(a.fixed, b.fixed))


def common_space(models: dict[str, GestureModel], reference: str | None = None) -> Space:
    """Every model's field in the space of ``models[reference]`` (default: the first): as it
    is where a model shares the reference's standardiser, rebased (:class:`RebasedField`)
    otherwise. The models must describe the same features (one feature configuration, one
    dimension)."""
    if not models:
        raise SmashgError("no gesture models to combine")
    reference = next(iter(models)) if reference is None else reference
    if reference not in models:
        raise SmashgError(f"reference gesture {reference!r} is not among the models ({', '.join(models)})")
    ref = models[reference]
    second = [label for label, m in models.items() if getattr(m, "order", 1) != 1]
    if second:
        raise SmashgError(f"sequences and mixes combine first-order models; the model(s) of {', '.join(map(repr, second))} "
                          f"learn a second-order state (state.order=2): train them with state.order=1")
    fields, shared = {}, True
    for label, m in models.items():
        if getattr(m, "order", 1) != getattr(ref, "order", 1):
            raise SmashgError(f"the models of {reference!r} and {label!r} have states of different order; train them alike")
        if m.dim != ref.dim or (m.feature_spec or None) != (ref.feature_spec or None):
            raise SmashgError(f"the models of {reference!r} and {label!r} describe different states "
                              f"({ref.dim}-D {ref.feature_spec}, {m.dim}-D {m.feature_spec}); train them on the same features")
        if same_standardizer(m.standardizer, ref.standardizer):
            fields[label] = m.field()
        else:
            fields[label] = RebasedField(m.field(), m.standardizer, ref.standardizer)
            shared = False
    return Space(ref.standardizer, fields, ref.feature_spec, reference, shared)


class MixedField(VectorField):
    """``sum_i w_i f_i(z)`` over the fields with a non-zero weight; the weights (finite, >= 0)
    must sum to one. A single field of weight one is returned as it is (bit for bit)."""

    def __init__(self, fields: list[VectorField], weights: list[float]):
        super().__init__()
        check_weights(weights)
        if len(fields) != len(weights) or not fields:
            raise SmashgError(f"give one weight per field ({len(fields)} fields, {len(weights)} weights)")
        keep = [(f, float(w)) for f, w in zip(fields, weights) if w > 0]
        self.parts = torch.nn.ModuleList([f for f, _ in keep])
        self.weights = [w for _, w in keep]
        self.dim = int(fields[0].dim)

    def f(self, z: torch.Tensor) -> torch.Tensor:
        if len(self.parts) == 1 and self.weights[0] == 1.0:
            return self.parts[0].f(z)
        out = self.weights[0] * self.parts[0].f(z)
        for w, field in zip(self.weights[1:], self.parts[1:]):
            out = out + w * field.f(z)
        return out


#: how far from one the weights of a mix may sum (rounding of weights typed as decimals)
WEIGHT_TOL = 1e-6


def check_weights(weights) -> None:
    w = np.asarray(list(weights), dtype=np.float64)
    if not len(w):
        raise SmashgError("give at least one weight")
    if not np.isfinite(w).all() or (w < 0).any():
        raise SmashgError(f"weights must be finite and >= 0, got {', '.join(f'{x:g}' for x in w)}")
    if abs(w.sum() - 1.0) > WEIGHT_TOL:
        raise SmashgError(f"weights must sum to 1, got {' + '.join(f'{x:g}' for x in w)} = {w.sum():g}")


class ReturnField(VectorField):
    """A pull toward ``target`` (D,): ``(target - z) * min(1 / tau, speed / |target - z|)`` on
    the ``free`` features (0 on the others). Far from the target it moves at the constant
    ``speed`` (standardised units per unit of time), near it (within ``speed * tau``) it
    approaches exponentially with time constant ``tau``; continuous everywhere."""

    def __init__(self, target: np.ndarray, speed: float, tau: float, free: np.ndarray | None = None):
        super().__init__()
        if not (np.isfinite(speed) and speed > 0 and np.isfinite(tau) and tau > 0):
            raise SmashgError(f"return speed and time constant must be positive, got {speed:g} and {tau:g}")
        target = np.asarray(target, dtype=np.float64)
        self.dim = int(target.shape[-1])
        self.speed, self.tau = float(speed), float(tau)
        self.register_buffer("target", torch.as_tensor(target))
        free = np.ones(self.dim, bool) if free is None else np.asarray(free, bool)
        self.register_buffer("free", torch.as_tensor(free.astype(np.float64)))

    def f(self, z: torch.Tensor) -> torch.Tensor:
        d = (self.target.to(z.dtype) - z) * self.free.to(z.dtype)
        dist = torch.linalg.vector_norm(d, dim=-1, keepdim=True)
        rate = torch.minimum(torch.full_like(dist, 1.0 / self.tau), self.speed / dist.clamp_min(1e-300))
        return d * rate


def cosine_ramp(u: float) -> float:
    """0 for u <= 0, 1 for u >= 1, ``(1 - cos(pi u)) / 2`` between: smooth, zero slope at both ends."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return 0.5 * (1.0 - math.cos(math.pi * u))


class ScheduledField(VectorField):
    """A time-dependent field: component ``phases[k]`` (an index into ``fields``) rules from
    ``times[k]`` on (``times[0]`` = 0, increasing); at each ``times[k]`` (k >= 1) the weights
    hand over from the previous component to the next along a :func:`cosine_ramp` over
    ``window`` units of time (0: a hard switch). ``window`` must not exceed any phase's length,
    so at most two components are ever blended and the weights always sum to one."""

    def __init__(self, fields: list[VectorField], phases: list[int], times: list[float], window: float):
        super().__init__()
        if len(phases) != len(times) or not phases or times[0] != 0 or any(b <= a for a, b in zip(times, times[1:])):
            raise SmashgError("a schedule needs one start time per phase, the first 0, increasing")
        if any(not 0 <= p < len(fields) for p in phases):
            raise SmashgError("a phase names a field that is not there")
        if not (np.isfinite(window) and window >= 0):
            raise SmashgError(f"the blend window must be >= 0, got {window:g}")
        shortest = min([b - a for a, b in zip(times, times[1:])] or [math.inf])
        if window > shortest + 1e-12:
            raise SmashgError(f"the blend window ({window:g}) is longer than the shortest phase ({shortest:g})")
        self.parts = torch.nn.ModuleList(fields)
        self.phases, self.times, self.window = list(phases), [float(t) for t in times], float(window)
        self.dim = int(fields[0].dim)

    def weights(self, t: float) -> dict[int, float]:
        """{field index: weight} at time ``t`` (the weights sum to one)."""
        k = max(i for i, start in enumerate(self.times) if start <= t) if t >= 0 else 0
        if k == 0:
            return {self.phases[0]: 1.0}
        w = 1.0 if self.window == 0 else cosine_ramp((t - self.times[k]) / self.window)
        if w >= 1.0:
            return {self.phases[k]: 1.0}
        out = {self.phases[k - 1]: 1.0 - w}
        out[self.phases[k]] = out.get(self.phases[k], 0.0) + w
        return out

    def forward(self, t: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        out = None
        for i, w in self.weights(float(t)).items():
            if w == 0.0:
                continue
            v = self.parts[i].f(z)
            v = v if w == 1.0 else w * v
            out = v if out is None else out + v
        return out

    def f(self, z: torch.Tensor) -> torch.Tensor:
        raise SmashgError("a scheduled field depends on time; integrate it (forward(t, z))")
