"""Gestures as motion primitives that mix: a rollout under a weighted sum of fields.

``rollout --mix ok:0.5,paper:0.5`` integrates ``dz/dt = sum_i w_i f_i(z)`` (the weights,
finite and >= 0, sum to one) in the gestures' common space (:func:`~.fields.common_space`:
the standardiser they share, or the raw features when they do not). The starts are those of
the gesture with the largest weight (the first listed on a tie), so a mix that gives one
gesture weight 1 is exactly that gesture's rollout. :func:`plot_mix_end_poses` draws the end
poses of the mixes as the weight moves from one gesture to another.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..data.dataset import Dataset
from ..dynamics import DynamicsModel, GestureModel
from ..errors import ConfigError, SmashgError
from ..labels import resolve_label
from .fields import WEIGHT_TOL, MixedField, Space, check_weights, common_space

from ..options import MIX_HELP, add_mix_args  # noqa: E402,F401  (the rollout command's --mix)


def parse_mix(text: str, labels: list[str] | None = None, where: str = "the dataset") -> list[tuple[str, float]]:
    """``"ok:0.5,paper:0.5"`` -> ``[("ok", 0.5), ("paper", 0.5)]``, checked: each item
    ``LABEL:WEIGHT``, a label of ``labels`` (if given; friendly spellings resolved) named once,
    weights finite, >= 0, summing to one (within :data:`~.fields.WEIGHT_TOL`)."""
    items = [x.strip() for x in str(text).split(",") if x.strip()]
    if not items:
        raise ConfigError("--mix: give LABEL:WEIGHT pairs, e.g. ok:0.5,paper:0.5")
    out = []
    for item in items:
        label, sep, weight = item.rpartition(":")
        if not sep or not label.strip():
            raise ConfigError(f"--mix: {item!r} is not LABEL:WEIGHT (e.g. ok:0.5)")
        try:
            w = float(weight)
        except ValueError:
            raise ConfigError(f"--mix: the weight of {label.strip()!r} is not a number: {weight!r}") from None
        label = label.strip()
        if labels is not None:
            try:
                label = resolve_label(label, labels, where, allow_all=False)
            except SmashgError as exc:
                raise ConfigError(f"--mix: {exc}") from None
        out.append((label, w))
    names = [g for g, _ in out]
    twice = sorted({g for g in names if names.count(g) > 1})
    if twice:
        raise ConfigError(f"--mix: gesture(s) named more than once: {', '.join(twice)}")
    try:
        check_weights([w for _, w in out])
    except SmashgError as exc:
        raise ConfigError(f"--mix: {exc}") from None
    return out


def mix_label(mix: list[tuple[str, float]]) -> str:
    """A name for the mix, usable as a label and a folder name: ``ok0.5+paper0.5``."""
    return "+".join(f"{g}{w:g}" for g, w in mix)


def main_gesture(mix: list[tuple[str, float]]) -> str:
    """The gesture with the largest weight (the first listed on a tie): the mix's starts and reference space."""
    best = max(w for _, w in mix)
    return next(g for g, w in mix if w == best)


class MixedDynamics(DynamicsModel):
    """The weighted sum of gesture models' fields, as a dynamics model in the common space
    (not registered: it is made from checkpoints, never saved). ``f`` sums the models' own
    ``f`` where they share the space (one model of weight one: exactly its ``f``)."""

    name = "mix"

    def __init__(self, space: Space, models: dict[str, GestureModel], mix: list[tuple[str, float]]):
        self.space, self.models, self.mix = space, models, [(g, float(w)) for g, w in mix]
        live = [(g, w) for g, w in self.mix if w > 0]
        solvers = {models[g].dynamics.solver for g, _ in live}
        self.solver = solvers.pop() if len(solvers) == 1 else "euler"
        self._field = None

    def field(self):
        if self._field is None:
            self._field = MixedField([self.space.fields[g] for g, _ in self.mix], [w for _, w in self.mix])
        return self._field

    def f(self, Z: np.ndarray) -> np.ndarray:
        if not self.space.shared:
            return DynamicsModel.f(self, Z)
        live = [(g, w) for g, w in self.mix if w > 0]
        if len(live) == 1 and live[0][1] == 1.0:
            return self.models[live[0][0]].f(Z)
        out = live[0][1] * self.models[live[0][0]].f(Z)
        for g, w in live[1:]:
            out = out + w * self.models[g].f(Z)
        return out

    def params(self) -> dict:
        return {"mix": {g: w for g, w in self.mix}, "models": {g: m.dynamics.name for g, m in self.models.items()},
                "shared_standardizer": self.space.shared}

    def arrays(self) -> dict:
        return {}

    def set_arrays(self, arrays) -> None:
        raise SmashgError("a mix is made from its gestures' checkpoints, not loaded")


def mixed_model(models: dict[str, GestureModel], mix: list[tuple[str, float]]) -> GestureModel:
    """A :class:`GestureModel` whose field is ``sum_i w_i f_i`` in the space of the mix's
    :func:`main_gesture` (its standardiser, feature configuration and training clips)."""
    check_weights([w for _, w in mix])
    main = main_gesture(mix)
    used = {g: models[g] for g, _ in mix}
    space = common_space(used, reference=main)
    ref = models[main]
    info = dict(ref.info, mix={g: w for g, w in mix})
    return GestureModel(MixedDynamics(space, used, mix), space.standardizer, mix_label(mix), space.feature_spec, info, ref.run_id)


def mixed_setup(text: str, model_name: str, checkpoints: str, data: str, dataset: Dataset):
    """The :class:`~.setup.Setup` of a ``--mix`` rollout: the mixed model, the dataset, and
    the main gesture's start clips; and the parsed mix."""
    from .setup import Setup, check_compatible, load_setup

    mix = parse_mix(text, dataset.labels, str(data))
    setups = {g: load_setup(g, model_name, checkpoints, data, dataset=dataset) for g, _ in mix}
    main = setups[main_gesture(mix)]
    model = mixed_model({g: s.model for g, s in setups.items()}, mix)
    spec = check_compatible(model, dataset, f"the mix {text!r}")
    return Setup(model, main.model_dir, dataset, mix_label(mix), spec, main.starts, main.start_source), mix


# --------------------------------------------------------------------------- the figure


def mix_end_poses(models: dict[str, GestureModel], a: str, b: str, start_clips: list, weights=(0.0, 0.25, 0.5, 0.75, 1.0),
                  steps: int = 40, delta: float = 1.0, solver: str = "rk4") -> tuple[np.ndarray, np.ndarray]:
    """The end poses of rollouts under ``(1 - w) f_a + w f_b`` for each ``w`` of ``weights``,
    all from the mean first frame of ``start_clips`` (no noise): (len(weights), 21, 3)
    keypoints (wrist at the first start clip's) and the end states (len(weights), D)."""
    from ..dynamics import integrate
    from ..features import FeatureSpec, clip_states, states_to_keypoints
    from .instances import first_valid
    from .sequence import start_state

    space = common_space({a: models[a], b: models[b]}, reference=a)
    spec = FeatureSpec(**space.feature_spec) if space.feature_spec else None
    z0 = start_state(space, start_clips, spec)
    ends = []
    for w in weights:
        mix = [(a, 1.0 - float(w)), (b, float(w))]
        z = integrate(MixedField([space.fields[g] for g, _ in mix], [x for _, x in mix]), z0[None], steps, delta, solver)
        ends.append(space.standardizer.pin(z.detach().cpu().numpy()[0, -1]))
    ends = np.stack(ends)
    if spec is None:
        return None, ends
    c = start_clips[0]
    root = c.keypoints[first_valid(clip_states(c, spec)), 0]
    return states_to_keypoints(space.standardizer.inverse(ends), spec, root=np.broadcast_to(root, (len(ends), 3))), ends


def plot_mix_end_poses(keypoints: np.ndarray, weights, a: str, b: str, path: str | os.PathLike, size: int = 300,
                       backend: str = "auto") -> Path:
    """The hands of :func:`mix_end_poses` (IK-fitted built-in mesh), side by side, each titled
    with its weights; written atomically to ``path`` (PNG)."""
    import tempfile

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..fileio import atomic_write
    from .sequence import render_frames

    with tempfile.TemporaryDirectory() as tmp:
        images = render_frames(keypoints, Path(tmp), size=size, backend=backend)
    fig, axes = plt.subplots(1, len(images), figsize=(2.3 * len(images), 2.7))
    for ax, img, w in zip(np.atleast_1d(axes), images, weights):
        ax.imshow(img)
        ax.set_axis_off()
        ax.set_title(f"{1 - w:g} {a} + {w:g} {b}" if 0 < w < 1 else (a if w == 0 else b), fontsize=10)
    fig.suptitle(f"end poses of rollouts under (1 - w) f_{a} + w f_{b}, w = {', '.join(f'{w:g}' for w in weights)}", fontsize=10)
    fig.tight_layout()
    path = atomic_write(path, lambda t: fig.savefig(t, dpi=110, format="png"))
    plt.close(fig)
    return path


__all__ = ["MIX_HELP", "WEIGHT_TOL", "MixedDynamics", "add_mix_args", "main_gesture", "mix_end_poses", "mix_label", "mixed_model",
           "mixed_setup", "parse_mix", "plot_mix_end_poses"]
