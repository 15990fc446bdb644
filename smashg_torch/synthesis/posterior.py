"""Trajectories sampled from a model's posterior, not only its mean field.

A model with a posterior gives, through the optional hook
:meth:`~smashg_torch.dynamics.base.DynamicsModel.step_variance`, the (N, D) variance of the
one-step transition ``z[t+1] - z[t]`` at ``z``: without observation noise ``s_f^2(z)`` (the GP:
its latent posterior variance, the uncertainty about the field ``f``), with it ``s_f^2(z) +
s_n^2(z)`` (the GP adds its learned Gaussian noise). :func:`sample_rollout` draws a hidden
trajectory and the frames seen of it:

    x[t+1] = step(x[t]) + sqrt(delta) * s_f(x[t]) * eps[t],   x[0] = z0,
    y[t]   = x[t] + sqrt(s_n^2(x[t]) / 2) * nu[t]   (t >= 1; y[0] = z0),   eps, nu ~ N(0, I) i.i.d.,

``step`` the mean field's deterministic step (``x + delta f(x)`` for the map / Euler, one
midpoint or RK4 step otherwise): Euler-Maruyama of ``dx = f(x) dt + s_f(x) dW`` in frames of
the training data, seen through white jitter. Returned are the frames ``y``.

Why this and not the predictive ``N(z + f(z), s_f^2 + s_n^2)`` drawn afresh and fed back each
step: the GP's noise is the jitter of the observed frames (the pose estimator's), at least half
of each feature's step variance (``noise_floor=0.5``); fed back as process noise it is a random
walk, and on the built-in data the sampled end poses spread 5-10x as far as the real clips'.
Jitter of variance ``v`` on two frames gives their step a residual of variance ``2 v``, so the
frames get ``s_n^2 / 2`` each, on top of the hidden motion, and only the uncertainty about the
field itself (``s_f``) moves the hidden state. Independent draws of ``s_f`` per step, not one
consistent function sample per trajectory (random features from the posterior): simple, exact
for the chain of a field whose uncertainty decorrelates from frame to frame, using only the
variance the model already computes (exact and sparse GPs alike); near the data ``s_f`` is
small, so the difference is small too (measured: ``experiments/posterior_calibration.py``).
``delta`` keeps the variance per frame of time (``k`` steps of ``1/k`` accumulate ``s_f^2``).
The features the standardiser holds fixed get no noise, like the mean field, which never moves them.
"""
from __future__ import annotations


import numpy as np

from ..dynamics import GestureModel
from ..errors import ConfigError, SmashgError

#: ``mean``: integrate the mean field (the default); ``posterior``: sample (:func:`sample_rollout`)
from ..options import SAMPLE_MODES, add_sample_args  # noqa: E402,F401  (the rollout command's --sample)
#: the solvers a sampled rollout takes its deterministic step from ("map": the model's own step)
SAMPLE_SOLVERS = ("map", "euler", "midpoint", "rk4")


def has_posterior(model: GestureModel) -> bool:
    """Does ``model``'s dynamics give a one-step variance (the ``step_variance`` hook)? First-order states only."""
    hook = getattr(model.dynamics, "step_variance", None)
    if not callable(hook) or getattr(model, "order", 1) != 1:  # a second-order state is not sampled (yet)
        return False
    return hook(np.zeros((1, model.dim))) is not None


def check_sampling(sample: str, solver: str) -> None:
    """Refuse an unknown ``sample`` mode, or sampling with an adaptive solver (before any work)."""
    if sample not in SAMPLE_MODES:
        raise ConfigError(f"unknown sample mode {sample!r}; choose one of {', '.join(SAMPLE_MODES)}")
    if sample == "posterior" and solver not in SAMPLE_SOLVERS:
        raise ConfigError(f"--sample posterior needs a fixed-step solver ({', '.join(SAMPLE_SOLVERS[1:])}), got {solver!r}")


def check_posterior(model: GestureModel, name: str = "") -> None:
    """A clear error for sampling a model without a posterior."""
    if not has_posterior(model):
        label = name or model.dynamics.name
        raise ConfigError(f"model {label!r} has no posterior to sample (no step variance); use --sample mean, "
                          f"or a model with one (gp)")


def transition_std(model: GestureModel, Z: np.ndarray, observation_noise: bool = True) -> np.ndarray:
    """(N, D) standard deviation ``s(z)`` of the one-step transition at the standardised states
    ``Z``; 0 on the standardiser's fixed features."""
    var = model.dynamics.step_variance(np.asarray(Z, dtype=np.float64), observation_noise)
    if var is None:
        raise SmashgError(f"model {model.dynamics.name!r} has no posterior (no step variance)")
    std = np.sqrt(np.clip(np.asarray(var, dtype=np.float64), 0.0, None))
    if model.standardizer.fixed.any():
        std = std * model.standardizer.free
    return std


def sample_rollout(model: GestureModel, z0: np.ndarray, steps: int = 30, delta: float = 1.0,
                   rng: np.random.Generator | int | None = 0, solver: str = "map", scale: float = 1.0,
                   emission: bool = True) -> np.ndarray:
    """Sample ``steps`` steps from ``z0`` (N, D) -> the frames (N, steps + 1, D), ``z0`` first
    (see the module docstring). ``rng``: a generator or a seed (the same seed gives the same
    samples); ``scale`` multiplies both noises (0 gives the mean-field rollout of ``solver``);
    ``emission=False`` returns the hidden trajectory ``x`` (no frame jitter)."""
    if steps < 1:
        raise SmashgError(f"steps must be >= 1, got {steps}")
    if not (np.isfinite(delta) and delta > 0):
        raise SmashgError(f"delta must be positive, got {delta}")
    if not (np.isfinite(scale) and scale >= 0):
        raise SmashgError(f"scale must be >= 0, got {scale}")
    check_sampling("posterior", solver)
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    z0 = np.atleast_2d(np.asarray(z0, dtype=np.float64))
    if z0.shape[1] != model.dim:
        raise SmashgError(f"start states have D={z0.shape[1]} but the model expects D={model.dim}")
    x = np.empty((z0.shape[0], steps + 1, z0.shape[1]))
    x[:, 0] = z0
    field = None if solver == "map" else model.field()
    root = np.sqrt(delta) * scale
    for t in range(steps):
        z = x[:, t]
        if field is None:
            drift = model.step(z, delta)
        else:
            import torch

            from ..dynamics import integrate

            with torch.no_grad():
                drift = integrate(field, z, 1, delta, solver)[:, 1].cpu().numpy()
        with np.errstate(all="ignore"):
            x[:, t + 1] = drift + root * transition_std(model, z, False) * rng.standard_normal(z.shape)
    if not emission:
        return x
    flat = x[:, 1:].reshape(-1, x.shape[-1])
    with np.errstate(all="ignore"):
        jitter = np.sqrt(np.clip(transition_std(model, flat, True) ** 2 - transition_std(model, flat, False) ** 2, 0, None) / 2)
        y = x.copy()
        y[:, 1:] += scale * (jitter * rng.standard_normal(flat.shape)).reshape(x[:, 1:].shape)
    return y
