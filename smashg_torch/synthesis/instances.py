"""Synthesis: new instances of a gesture from a noisy starting pose, at any speed.

The discrete map ``z <- z + delta * f(z)`` in standardised units; ``delta = 1`` is the
study's map, smaller is slower, larger faster. Batched over all starts.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.dataset import Clip, Dataset
from ..dynamics import GestureModel
from ..errors import SmashgError
from ..features import FeatureSpec
from ..features import states_to_keypoints
from ..dynamics.second_order import model_clip_states, model_positions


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
    noise: str = "free"
    project: str = "none"
    sample: str = "mean"

    def to_dataset(self, fps: float = 15.0, model_name: str = "") -> Dataset:
        clips = []
        for i in range(len(self.z)):
            mask = np.ones(self.z.shape[1], dtype=bool)
            prov = {"source": "synthesis", "model": model_name, "gesture": self.gesture, "delta": self.delta,
                    "sigma": self.sigma, "seed": self.seed, "solver": self.solver, "noise": self.noise, "project": self.project,
                    "sample": self.sample, "start_clip": self.starts[i]}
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


NOISE_MODES = ("free", "span")
PROJECTIONS = ("none", "bones")


def start_noise(model: GestureModel, n: int, sigma: float, rng: np.random.Generator, mode: str = "free",
                span_states: np.ndarray | None = None) -> np.ndarray:
    """(n, D) start noise in standardised units.

    ``mode="free"``: N(0, sigma^2) on every feature the standardiser leaves free, 0 on the
    fixed ones (the palm frame's three zero components) -- the study's noise, without the
    part that could only break the hand. ``mode="span"``: N(0, sigma^2 C), C the covariance of
    ``span_states`` (the gesture's own frames, standardised): noise only along directions in
    which the gesture's frames vary, in proportion to how much they do.
    """
    D = model.dim
    if mode == "free":
        eps = rng.standard_normal((n, D))
        return model.standardizer.pin(sigma * eps) if model.standardizer.fixed.any() else sigma * eps
    if mode == "span":
        if span_states is None or len(span_states) < 2:
            raise SmashgError("noise='span' needs at least two valid frames of the gesture")
        C = np.cov(np.asarray(span_states, dtype=np.float64), rowvar=False)
        w, V = np.linalg.eigh(C)
        L = V * np.sqrt(np.clip(w, 0.0, None))
        return model.standardizer.pin(sigma * rng.standard_normal((n, D)) @ L.T)
    raise SmashgError(f"unknown noise mode {mode!r}; choose one of {', '.join(NOISE_MODES)}")


def project_bones(keypoints: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Keep each bone's direction, give it the length in ``lengths``: (N, T, 21, 3) keypoints,
    (N, 20) lengths -> (N, T, 21, 3), wrist unchanged."""
    from ..features import bone_vectors, keypoints_from_bones

    b = bone_vectors(keypoints)
    norm = np.linalg.norm(b, axis=-1, keepdims=True)
    b = b / np.where(norm > 0, norm, 1.0) * lengths[:, None, :, None]
    return keypoints_from_bones(b, keypoints[..., 0, :])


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
    noise: str = "free",
    project: str = "none",
    sample: str = "mean",
) -> Synthesis:
    """``n`` trajectories: start i is the first valid frame of ``start_clips[i % len]`` plus
    noise of size ``sigma`` in standardised units (:func:`start_noise`, ``noise`` free | span),
    then ``steps`` steps of length ``delta``: ``solver="map"`` iterates the study's map
    ``z + delta f(z)`` (numpy); ``euler``, ``midpoint``, ``rk4``, ``dopri5`` integrate
    ``dz/dt = f(z)`` with torchdiffeq (Euler is the same map, in torch).

    ``project="bones"`` (hand models): every output frame keeps the direction of each bone
    and takes its length from the start clip's own first frame (before the noise), so the
    hand's proportions cannot drift; ``states`` are then the projected hands' features.

    ``sample="posterior"``: each step is drawn from the model's posterior
    (:func:`~smashg_torch.synthesis.posterior.sample_rollout`, the same ``seed``'s generator
    after the start noise) instead of following the mean field.
    """
    if not start_clips:
        raise SmashgError(f"no clip of gesture {model.gesture!r} to start from")
    if n < 1:
        raise SmashgError(f"n must be >= 1, got {n}")
    if sigma < 0:
        raise SmashgError(f"sigma must be >= 0, got {sigma}")
    if project not in PROJECTIONS:
        raise SmashgError(f"unknown projection {project!r}; choose one of {', '.join(PROJECTIONS)}")
    spec = FeatureSpec(**model.feature_spec) if model.feature_spec else None
    if project != "none" and spec is None:
        raise SmashgError("project='bones' needs a hand model (this one learns generic states)")
    rng = np.random.default_rng(seed)
    starts, z0, roots, lengths = [], [], [], []
    for i in range(n):
        clip = start_clips[i % len(start_clips)]
        states = model_clip_states(model, clip)  # order 2: with the velocities
        t0 = first_valid(states)
        starts.append(clip.name)
        z0.append(model.standardizer.transform(states[t0]))
        roots.append(clip.keypoints[t0, 0] if clip.keypoints is not None else None)
        if project == "bones":
            from ..analysis.validity import bone_lengths

            lengths.append(bone_lengths(clip.keypoints[t0]))
    span = None
    if noise == "span":
        span = np.concatenate([model.standardizer.transform(model_clip_states(model, c)) for c in start_clips])
        span = span[np.isfinite(span).all(axis=1)]
    z0 = np.stack(z0) + start_noise(model, n, sigma, rng, noise, span)
    if sample != "mean":
        from .posterior import check_posterior, check_sampling, sample_rollout

        check_sampling(sample, solver)
        check_posterior(model)
        z = sample_rollout(model, z0, steps, delta, rng, solver)
    elif solver == "map":
        z = rollout(model, z0, steps, delta)
    else:
        from ..dynamics import integrate

        z = integrate(model.field(), z0, steps, delta, solver, rtol, atol).detach().cpu().numpy()
    full = model.standardizer.inverse(z)
    raw = model_positions(model, full)  # positions: a second-order state's first half
    keypoints = None
    if spec is not None:
        root = np.stack(roots)[:, None, :] if not spec.include_root else None
        keypoints = states_to_keypoints(raw, spec, root=None if root is None else np.broadcast_to(root, raw.shape[:2] + (3,)))
        if project == "bones":
            from ..features import encode

            keypoints = project_bones(keypoints, np.stack(lengths))
            with np.errstate(all="ignore"):
                raw = encode(keypoints, spec)
            z = model.standardizer.transform(raw if raw.shape[-1] == full.shape[-1] else
                                             np.concatenate([raw, full[..., raw.shape[-1]:]], axis=-1))
    return Synthesis(z, raw, keypoints, starts, model.gesture, float(delta), float(sigma), int(seed), solver, noise, project, sample)
