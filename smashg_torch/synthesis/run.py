"""A rollout run, as ``python -m smashg_torch.rollout`` does it: settings in, output folder out.

:func:`run_rollouts` checks the :class:`RolloutSettings` (limits first, before any work),
loads each gesture's :class:`~smashg_torch.synthesis.setup.Setup`, rolls the starts out with
:func:`~smashg_torch.synthesis.synthesize` (all starts in one batch), checks the syntheses'
hand validity, and writes the output folder whole (:func:`~smashg_torch.fileio.staged_output`):

- ``trajectories/``: the rollouts in the dataset format, one clip per start, its settings in
  each clip's provenance (frames that left the finite numbers are masked invalid);
- ``rollout.png`` (unless ``no_plot``): the trajectories in the PCA plane of the dataset's frames
  and the features that vary most over time, each drawn up to where some ``|z|`` first exceeds
  :data:`PLOT_BOUND_FACTOR` x the largest ``|z|`` of the training frames;
- ``rollout.json``: the full configuration used and a short summary.

Several gestures go to ``OUT/<label>/`` each, with a ``rollout.json`` in OUT listing them.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..data.dataset import Clip, Dataset, save_dataset
from ..dynamics import check_same_run
from ..errors import ConfigError
from ..fileio import check_out, staged_output, write_json
from ..labels import ALL, is_all
from .instances import synthesize
from .posterior import add_sample_args, check_sampling  # noqa: F401 (add_sample_args: the rollout command's --sample)
from .mixing import add_mix_args  # noqa: F401 (the rollout command's --mix)
from .setup import (MAX_DELTA, SetupOptions, MAX_DURATION, Setup, check_model_name, check_positive,
                    check_solver, check_starts, check_steps, check_tolerance, check_values, load_setup, max_abs, named_clips,
                    open_data, read_start_clips, resolve_gesture_list)

#: trajectories are drawn while every |z| is within this times the largest |z| of the training frames
PLOT_BOUND_FACTOR = 3.0


@dataclass
class RolloutSettings(SetupOptions):
    """Everything a rollout run needs; the names and defaults are the ``rollout`` command's options
    (those of :class:`~.setup.SetupOptions` and these).

    ``gesture``: a label, a comma-separated list of labels, or 'all'; ``n``: None for 5 starts
    (one per start with ``clips`` or ``starts``); ``clips``: comma-separated clip names to start
    from; ``starts``: an .npz file of start states; ``out``: None for :func:`default_out`;
    ``mix``: ``LABEL:WEIGHT,...`` -- roll out the weighted sum of those gestures' fields
    (:mod:`.mixing`) instead of ``gesture``."""

    n: int | None = None  # here None: 5, or one per start of ``clips`` / ``starts``
    clips: str | None = None
    starts: str | None = None
    no_plot: bool = False
    noise: str = "free"
    project: str = "none"
    no_validity: bool = False
    solver: str = "euler"
    delta: float = 1.0
    steps: int = 30
    rtol: float = 1e-7
    atol: float = 1e-9
    sample: str = "mean"
    mix: str | None = None


@dataclass
class GestureRollout:
    """One gesture's rollouts: the folder they were written to, the trajectories and rollout.json's content."""

    gesture: str
    folder: Path
    trajectories: Dataset
    config: dict


@dataclass
class Rollouts:
    """What :func:`run_rollouts` wrote: ``out``, and one :class:`GestureRollout` per gesture
    (``several``: they are in ``out/<label>/``)."""

    out: Path
    several: bool
    runs: list[GestureRollout]


def default_out(gesture: str, model: str, solver: str, delta: float) -> Path:
    """``gesture``: the resolved label (or labels joined by '+', or 'all')."""
    return Path("runs") / "rollout" / f"{gesture}_{model}_{solver}_d{delta:g}"


def check_settings(s: RolloutSettings) -> None:
    """Refuse out-of-range settings before any work (no dataset or checkpoint is read)."""
    if s.mix is None and not s.gesture:
        raise ConfigError("give --gesture (a label, a list of labels or 'all') or --mix LABEL:WEIGHT,...")
    if s.mix is not None and s.gesture:
        raise ConfigError("give --gesture or --mix, not both")
    if s.mix is not None:
        from .mixing import parse_mix

        parse_mix(s.mix)  # the form and the weights; the labels are checked against the dataset
    check_model_name(s.model)
    check_solver(s.solver)
    check_positive("delta", s.delta)
    if s.delta > MAX_DELTA:
        raise ConfigError(f"delta must be <= {MAX_DELTA:g}, got {s.delta:g}")
    check_steps(s.steps, s.max_steps)
    if s.delta * s.steps > MAX_DURATION:
        raise ConfigError(f"delta x steps must be <= {MAX_DURATION:g} frames of the training data, got "
                          f"{s.delta:g} x {s.steps} = {s.delta * s.steps:g}")
    check_starts(5 if s.n is None else s.n, s.sigma, s.seed)
    check_tolerance("rtol", s.rtol)
    check_tolerance("atol", s.atol)
    check_sampling(s.sample, s.solver)
    if s.n is not None:
        check_values(s.n, s.steps + 1, 1)
    if s.clips is not None and s.starts is not None:
        raise ConfigError("give --clips or --starts, not both")
    if s.out:
        check_out(Path(s.out), "rollout.json")


def run_rollouts(s: RolloutSettings, command: str) -> Rollouts:
    """Check ``s``, roll every gesture out and write the output folder (see the module docstring).
    ``command``: the command line recorded in rollout.json."""
    t_start = time.perf_counter()
    check_settings(s)
    dataset = open_data(s.data)
    if s.mix is not None:
        from .mixing import mixed_setup

        mixed, _ = mixed_setup(s.mix, s.model, s.checkpoints, s.data, dataset)
        gestures, several, name = [mixed.gesture], False, f"mix_{mixed.gesture}"
    else:
        gestures, several = resolve_gesture_list(s.gesture, dataset, str(s.data), s.model, s.checkpoints)
        name = ALL if any(is_all(x) for x in str(s.gesture).split(",")) else "+".join(gestures)
    out = Path(s.out) if s.out else default_out(name, s.model, s.solver, s.delta)
    check_out(out, "rollout.json")
    given = named_clips(s.clips, dataset, str(s.data)) if s.clips is not None else None

    setups = [mixed] if s.mix is not None else [load_setup(g, s.model, s.checkpoints, s.data, dataset=dataset) for g in gestures]
    # gestures of two training runs (e.g. an interrupted `train gesture=all`) may not share a standardiser
    check_same_run({str(st.model_dir): st.model for st in setups})
    if s.n is not None:
        for st in setups:
            check_values(s.n, s.steps + 1, st.model.dim)
    # every gesture is computed before anything is written
    runs = [roll_gesture(setup, s, command, given, out / g if several else out) for g, setup in zip(gestures, setups)]
    with staged_output(out, "rollout.json") as tmp:
        for g, (ds, config, plot) in zip(gestures, runs):
            folder = tmp / g if several else tmp
            save_dataset(ds, folder / "trajectories")
            if plot is not None:
                from ..analysis.solver_plots import plot_rollout

                plot_rollout(*plot[0], folder / "rollout.png", **plot[1])
            config["wall_seconds"] = time.perf_counter() - t_start
            write_json(folder / "rollout.json", config)
        if several:
            write_json(tmp / "rollout.json", {
                "command": command, "version": __version__, "gestures": gestures, "model": s.model,
                "folders": {g: g for g in gestures}, "out": str(out), "wall_seconds": time.perf_counter() - t_start,
                "summary": {g: config["summary"] for g, (_, config, _) in zip(gestures, runs)}})
    return Rollouts(out, several, [GestureRollout(g, out / g if several else out, ds, config)
                                   for g, (ds, config, _) in zip(gestures, runs)])


def mask_nonfinite(ds: Dataset) -> list[int]:
    """Mark frames that are not finite (a diverged rollout) invalid; return the affected clips."""
    bad = []
    for i, clip in enumerate(ds.clips):
        ok = np.isfinite(clip.data.reshape(len(clip), -1)).all(axis=1)
        if not ok.all():
            clip.mask = ok & clip.mask
            bad.append(i)
    return bad


def roll_gesture(setup: Setup, s: RolloutSettings, command: str, given: list[Clip] | None,
                 out: Path) -> tuple[Dataset, dict, tuple | None]:
    """One gesture's rollouts: the trajectories as a dataset, rollout.json's content, and the
    plot's arguments (None with ``no_plot``). ``given``: the ``--clips`` start clips, if any."""
    model = setup.model
    if s.starts is not None:
        starts, source = read_start_clips(s.starts, setup.dataset, model, setup.spec, setup.gesture), "starts_file"
    elif given is not None:
        starts, source = given, "clips"
    else:
        starts, source = setup.starts, setup.start_source
    n = len(starts) if s.n is None and source in ("clips", "starts_file") else (5 if s.n is None else s.n)
    check_starts(n, s.sigma, s.seed)  # a --starts file gives one trajectory per start
    check_values(n, s.steps + 1, model.dim)
    t0 = time.perf_counter()
    syn = synthesize(model, starts, n=n, sigma=s.sigma, steps=s.steps, delta=s.delta, seed=s.seed,
                     solver=s.solver, rtol=s.rtol, atol=s.atol, noise=s.noise, project=s.project, sample=s.sample)
    seconds = time.perf_counter() - t0
    validity = None
    if syn.keypoints is not None and not s.no_validity and np.isfinite(syn.keypoints).all():
        from ..analysis import validity as V

        real = V.real_clips_validity([c for c in starts if len(c) > 1]) if source != "starts_file" else None
        synth = V.synthesis_validity(syn, model, starts)
        validity = {"synthesis": synth, "real": real, "compare": V.compare(synth, real) if real else None}
    fps = float(setup.starts[0].fps)
    ds = syn.to_dataset(fps=fps, model_name=s.model)
    ds.description = f"{s.model} rollout of {setup.gesture!r}: {s.solver}, delta={s.delta:g}, {s.steps} steps"
    for clip in ds.clips:
        clip.provenance.update({"steps": s.steps, "rtol": s.rtol, "atol": s.atol, "checkpoint": str(setup.model_dir),
                                "time_per_frame": s.delta, "command": "smashg_torch.rollout", "start_source": source})
        if source == "starts_file":
            clip.provenance["starts_file"] = str(s.starts)
    diverged = mask_nonfinite(ds)
    if diverged:
        print(f"warning: {len(diverged)} of {n} trajectories left the finite numbers (diverged); those frames are "
              f"masked invalid; try a smaller --delta or another --solver (gesture {setup.gesture!r})", file=sys.stderr)

    times = np.arange(s.steps + 1) * s.delta
    train_z = setup.standardised(setup.starts)
    bound = PLOT_BOUND_FACTOR * max_abs(np.concatenate(train_z))
    with np.errstate(invalid="ignore"):
        left = [ds.clips[i].name for i in range(n) if not (np.abs(syn.z[i]) <= bound).all()]
    config = {
        "command": command,
        "version": __version__,
        "gesture": setup.gesture,
        "model": s.model,
        "checkpoint": str(setup.model_dir),
        "model_params": model.dynamics.params(),
        "feature_spec": model.feature_spec,
        "dim": model.dim,
        "solver": s.solver,
        "delta": s.delta,
        "steps": s.steps,
        "duration": float(times[-1]),
        "time_unit": "one frame of the training data",
        "rtol": s.rtol,
        "atol": s.atol,
        "n": n,
        "sigma": s.sigma,
        "seed": s.seed,
        "data": str(s.data),
        "dataset_kind": setup.dataset.kind,
        "start_source": source,
        "start_clips": syn.starts,
        "starts_file": str(s.starts) if source == "starts_file" else None,
        "fps": fps,
        "out": str(out),
        "files": {"trajectories": "trajectories", "plot": None if s.no_plot else "rollout.png", "config": "rollout.json"},
        "summary": {
            "diverged": [ds.clips[i].name for i in diverged],
            "bound": bound,
            "left_bound": left,
            "max_abs_z": float(np.abs(syn.z).max()) if np.isfinite(syn.z).all() else float("inf"),
            "integration_seconds": seconds,
        },
        "noise": syn.noise,
        "project": syn.project,
        "sample": syn.sample,
        "validity": validity,
    }
    plot = None
    if not s.no_plot:
        plot = ((syn.z, times, setup.frames_by_label(), train_z, setup.feature_names()),
                {"title": f"{n} '{setup.gesture}' {'posterior samples' if syn.sample == 'posterior' else 'rollouts'} of "
                          f"{s.model}: {s.solver}, delta = {s.delta:g}, {s.steps} steps",
                 "bound": bound})
    return ds, config, plot


def validity_line(v: dict) -> str:
    """One line: the syntheses' hand validity (rollout.json's ``validity``), beside the real start clips' where known."""
    syn, real = v["synthesis"], v.get("real") or {}

    def both(key, unit, fmt="{:.1f}"):
        text = fmt.format(syn[key]) + unit
        return text + (f" (real {fmt.format(real[key])}{unit})" if key in real else "")

    parts = [f"palm rigidity {both('palm_mm', ' mm')}", f"bone-length change {both('bone_mm', ' mm')}"]
    if "limit_deg" in syn:
        parts.append(f"IK joint limits {both('limit_deg', ' deg')}")
    parts.append(f"encode/decode mismatch {syn.get('consistency', float('nan')):.1g}")
    return "hand validity: " + ", ".join(parts)
