"""Synthesis: new instances of a gesture from a noisy starting pose, at any speed.

The discrete map ``z <- z + delta * f(z)`` in standardised units; ``delta = 1`` is the
study's map, smaller is slower, larger faster. Batched over all starts.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .data.dataset import Clip, Dataset
from .dynamics import GestureModel
from .errors import SmashgError
from .features import FeatureSpec
from .states import clip_states, states_to_keypoints


def rollout(model: GestureModel, z0: np.ndarray, steps: int = 30, delta: float = 1.0) -> np.ndarray:
    """Iterate the map from ``z0`` (N, D) for ``steps`` steps -> (N, steps + 1, D), z0 first."""
    if steps < 1:
        raise SmashgError(f"steps must be >= 1, got {steps}")
    if not delta > 0:
        raise SmashgError(f"delta must be positive, got {delta}")
    z0 = np.atleast_2d(np.asarray(z0, dtype=np.float64))
    if z0.shape[1] != model.dim:
        raise SmashgError(f"start states have D={z0.shape[1]} but the model expects D={model.dim}")
    out = np.empty((z0.shape[0], steps + 1, z0.shape[1]))
    out[:, 0] = z0
    for t in range(steps):
        out[:, t + 1] = model.step(out[:, t], delta)
    return out


@dataclass
class Synthesis:
    """Synthesised trajectories. ``z``: (N, T+1, D) standardised; ``states``: the same in raw
    units; ``keypoints``: (N, T+1, 21, 3) for hand models (None for generic states);
    ``starts``: the name of the clip each start came from."""

    z: np.ndarray
    states: np.ndarray
    keypoints: np.ndarray | None
    starts: list[str]
    gesture: str
    delta: float
    sigma: float
    seed: int
    solver: str = "map"

    def to_dataset(self, fps: float = 15.0, model_name: str = "") -> Dataset:
        clips = []
        for i in range(len(self.z)):
            mask = np.ones(self.z.shape[1], dtype=bool)
            prov = {"source": "synthesis", "model": model_name, "gesture": self.gesture, "delta": self.delta,
                    "sigma": self.sigma, "seed": self.seed, "solver": self.solver, "start_clip": self.starts[i]}
            extra = {"states_std": self.z[i]}
            if self.keypoints is not None:
                extra["features"] = self.states[i]
                clip = Clip(f"{self.gesture}_syn_{i:03d}", self.gesture, mask, keypoints=self.keypoints[i], fps=fps,
                            provenance=prov, extra=extra)
            else:
                clip = Clip(f"{self.gesture}_syn_{i:03d}", self.gesture, mask, states=self.states[i], fps=fps,
                            handedness="unknown", provenance=prov, extra=extra)
            clips.append(clip)
        return Dataset(clips, [self.gesture], description=f"synthesised {self.gesture}, delta={self.delta}")


def first_valid(states: np.ndarray) -> int:
    ok = np.flatnonzero(np.isfinite(states).all(axis=1))
    if not len(ok):
        raise SmashgError("clip has no valid frame to start from")
    return int(ok[0])


def synthesize(
    model: GestureModel,
    start_clips: list[Clip],
    n: int = 5,
    sigma: float = 0.1,
    steps: int = 30,
    delta: float = 1.0,
    seed: int = 0,
    solver: str = "map",
    rtol: float = 1e-7,
    atol: float = 1e-9,
) -> Synthesis:
    """``n`` trajectories: start i is the first valid frame of ``start_clips[i % len]`` plus
    N(0, sigma^2) noise in standardised units, then ``steps`` steps of length ``delta``:
    ``solver="map"`` iterates the study's map ``z + delta f(z)`` (numpy); ``euler``,
    ``midpoint``, ``rk4``, ``dopri5`` integrate ``dz/dt = f(z)`` with torchdiffeq (Euler is
    the same map, in torch)."""
    if not start_clips:
        raise SmashgError(f"no clip of gesture {model.gesture!r} to start from")
    if n < 1:
        raise SmashgError(f"n must be >= 1, got {n}")
    if sigma < 0:
        raise SmashgError(f"sigma must be >= 0, got {sigma}")
    spec = FeatureSpec(**model.feature_spec) if model.feature_spec else None
    rng = np.random.default_rng(seed)
    starts, z0, roots = [], [], []
    for i in range(n):
        clip = start_clips[i % len(start_clips)]
        states = clip_states(clip, spec)
        t0 = first_valid(states)
        starts.append(clip.name)
        z0.append(model.standardizer.transform(states[t0]))
        roots.append(clip.keypoints[t0, 0] if clip.keypoints is not None else None)
    z0 = np.stack(z0) + sigma * rng.standard_normal((n, model.dim))
    if solver == "map":
        z = rollout(model, z0, steps, delta)
    else:
        from .dynamics import integrate

        z = integrate(model.field(), z0, steps, delta, solver, rtol, atol).detach().cpu().numpy()
    raw = model.standardizer.inverse(z)
    keypoints = None
    if spec is not None:
        root = np.stack(roots)[:, None, :] if not spec.include_root else None
        keypoints = states_to_keypoints(raw, spec, root=None if root is None else np.broadcast_to(root, raw.shape[:2] + (3,)))
    return Synthesis(z, raw, keypoints, starts, model.gesture, float(delta), float(sigma), int(seed), solver)
