"""Models with a known posterior, for the sampling and calibration tests: a linear field
``f(z) = A z`` with a constant one-step variance (latent part ``latent``, predictive
``latent + noise``), and data drawn from a linear system."""
from __future__ import annotations

import numpy as np
import torch

from smashg_torch.data import Clip
from smashg_torch.dynamics import DynamicsModel, GestureModel, Standardizer, VectorField


class LinearField(VectorField):
    def __init__(self, A: np.ndarray):
        super().__init__()
        self.register_buffer("A", torch.as_tensor(A, dtype=torch.float64))
        self.dim = int(self.A.shape[0])

    def f(self, z):
        return z @ self.A.T


class KnownPosterior(DynamicsModel):
    """``f(z) = A z``; ``step_variance``: ``latent`` (without noise) or ``latent + noise``."""

    name = "known_posterior"

    def __init__(self, A, latent=0.0, noise=0.0):
        self.A = np.asarray(A, dtype=np.float64)
        self.latent = np.broadcast_to(np.asarray(latent, dtype=np.float64), (len(self.A),)).copy()
        self.noise = np.broadcast_to(np.asarray(noise, dtype=np.float64), (len(self.A),)).copy()

    def field(self):
        return LinearField(self.A)

    def step_variance(self, Z, observation_noise=True):
        v = self.latent + (self.noise if observation_noise else 0.0)
        return np.broadcast_to(v, np.shape(Z)).copy()


def known_model(A, latent=0.0, noise=0.0, fixed=None) -> GestureModel:
    D = len(A)
    std = Standardizer(mean=np.zeros(D), scale=np.ones(D), fixed=None if fixed is None else np.asarray(fixed, bool))
    return GestureModel(KnownPosterior(A, latent, noise), std, "x", None, {})


def linear_clips(A, sd, n_clips=6, T=60, seed=0, label="x") -> list[Clip]:
    """Clips of ``z[t+1] = z[t] + A z[t] + N(0, sd^2 I)`` from random starts (states, D = len(A))."""
    rng = np.random.default_rng(seed)
    A = np.asarray(A, dtype=np.float64)
    clips = []
    for i in range(n_clips):
        z = np.empty((T, len(A)))
        z[0] = 2.0 * rng.standard_normal(len(A))
        for t in range(T - 1):
            z[t + 1] = z[t] + A @ z[t] + sd * rng.standard_normal(len(A))
        clips.append(Clip(f"{label}{i}", label, np.ones(T, bool), states=z, handedness="unknown"))
    return clips
