"""Continuous-time view of a dynamics model: ``dz/dt = f(z)`` integrated with torchdiffeq.

The study's map ``z[t+1] = z[t] + f(z[t])`` is one explicit Euler step of length 1 of this
ODE, so the speed parameter ``delta`` is a true integration step: Euler on the grid
``t = k * delta`` reproduces ``z <- z + delta f(z)`` exactly, and other solvers (midpoint,
RK4, adaptive dopri5) integrate the same field more accurately.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..errors import SmashgError

from ..options import FIXED_SOLVERS, SOLVERS  # noqa: E402,F401  (defined with the command-line options)


class VectorField(nn.Module):
    """``dz/dt = f(z)`` over standardised states (B, D); autonomous, so ``t`` is ignored.

    Subclasses implement :meth:`f`; ``forward(t, z)`` is the signature torchdiffeq calls.
    """

    dim: int

    def f(self, z: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, t: torch.Tensor, z: torch.Tensor) -> torch.Tensor:  # noqa: ARG002
        return self.f(z)

    def max_delta(self, solver: str) -> float:  # noqa: ARG002
        """The step length (exclusive) below which ``solver`` is guaranteed stable on this
        field; :func:`integrate` refuses longer steps. No bound by default."""
        return float("inf")

    def solve(self, z0: torch.Tensor, steps: int, delta: float, solver: str) -> torch.Tensor | None:  # noqa: ARG002
        """A field's own way to apply ``solver`` (B, steps + 1, D), e.g. exactly in coordinates
        where it is linear; None (the default): torchdiffeq integrates :meth:`f`."""
        return None


def integrate(
    field: VectorField,
    z0,
    steps: int = 30,
    delta: float = 1.0,
    solver: str = "euler",
    rtol: float = 1e-7,
    atol: float = 1e-9,
) -> torch.Tensor:
    """Integrate from ``z0`` (N, D) on the grid ``t = 0, delta, ..., steps * delta``.

    Returns (N, steps + 1, D), ``z0`` first. Fixed-step solvers take one step of length
    ``delta`` per grid interval; ``dopri5`` adapts its steps to ``rtol``/``atol`` and is
    evaluated on the grid. All starts are integrated in one batch.
    """
    from torchdiffeq import odeint

    if solver not in SOLVERS:
        raise SmashgError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
    if steps < 1:
        raise SmashgError(f"steps must be >= 1, got {steps}")
    if not (np.isfinite(delta) and delta > 0):
        raise SmashgError(f"delta must be positive, got {delta}")
    param = next(iter(list(field.parameters()) + list(field.buffers())), None)
    dtype = param.dtype if param is not None else torch.float64
    device = param.device if param is not None else torch.device("cpu")
    z0 = torch.as_tensor(z0, dtype=dtype, device=device)
    if z0.ndim == 1:
        z0 = z0[None]
    if z0.shape[-1] != field.dim:
        raise SmashgError(f"start states have D={z0.shape[-1]} but the model expects D={field.dim}")
    limit = field.max_delta(solver) if isinstance(field, VectorField) else float("inf")
    if delta >= limit:
        raise SmashgError(f"delta {delta:g} is outside the model's guaranteed range for {solver}: "
                          f"delta < {limit:.4g} (the step at which {solver} stops converging on its fastest rate)")
    own = field.solve(z0, steps, float(delta), solver) if isinstance(field, VectorField) else None
    if own is not None:
        return own
    t = torch.arange(steps + 1, dtype=dtype, device=device) * delta
    if solver in FIXED_SOLVERS:
        out = odeint(field, z0, t, method=solver, options={"step_size": delta})
    else:
        out = odeint(field, z0, t, method=solver, rtol=rtol, atol=atol)
    return out.transpose(0, 1)  # odeint is time-first


class MaskedField(VectorField):
    """``inner``'s field with the velocity of the ``fixed`` dimensions held at exactly 0.

    Used for the features the standardiser holds constant (see
    :class:`~smashg_torch.dynamics.base.Standardizer`): whatever a model learnt there, no
    integrator can move them. Only a multiplication, so it exports to ONNX like its inner field.
    """

    def __init__(self, inner: VectorField, free: np.ndarray):
        super().__init__()
        self.inner = inner
        ref = next(iter(list(inner.parameters()) + list(inner.buffers())), None)
        dtype = ref.dtype if ref is not None else torch.float64
        self.register_buffer("free_mask", torch.as_tensor(np.asarray(free, dtype=np.float64), dtype=dtype))
        self.dim = int(inner.dim)

    def f(self, z: torch.Tensor) -> torch.Tensor:
        return self.inner.f(z) * self.free_mask.to(z.dtype)

    def max_delta(self, solver: str) -> float:
        return self.inner.max_delta(solver) if isinstance(self.inner, VectorField) else float("inf")

    def solve(self, z0, steps, delta, solver):
        out = self.inner.solve(z0, steps, delta, solver) if isinstance(self.inner, VectorField) else None
        if out is None:
            return None
        mask = self.free_mask.to(z0.dtype)
        return out * mask + z0[:, None, :] * (1 - mask)  # the fixed features stay where they start
