"""Solver comparison: fixed-step ODE solvers and step sizes against a tight dopri5 reference.

:func:`run_comparison` integrates the same standardised starts with every solver at every step
size ``delta`` over the same span ``[0, horizon]`` (horizon / delta steps; each delta must
divide the horizon) and compares each run with an adaptive dopri5 reference (rtol 1e-9,
atol 1e-11 by default) evaluated at the same times. Time is in frames of the training data
(Euler with delta 1 is the study's map). All integration is done in float64.

Metrics per (solver, delta), in standardised units (each feature scaled to unit variance over
the training frames):

- ``jitter``: mean over starts, interior times and features of the squared second difference
  divided by delta^2, i.e. of the finite-difference acceleration ``(z[k+1] - 2 z[k] +
  z[k-1]) / delta^2`` squared -- per unit time^2, so runs at different deltas compare;
  ``ref_jitter`` is the same for the reference sampled on the same grid (what a perfect solver
  would score); jitter well above it is solver-made zig-zag;
- ``deviation``: RMS over starts, times ``t = delta .. horizon`` and features of the
  difference from the reference at the same times; ``deviation_final``: the same at
  ``t = horizon`` only;
- ``diverged``: some value is not finite, or some ``|z|`` exceeds the bound ``bound_factor``
  (default 3) times the largest ``|z|`` of the model's training frames; ``diverged_at``: the
  first time that happens (NaN if never); ``max_abs_z``: the largest ``|z|`` reached;
- ``t_terminal``: per start, the first grid time at which the trajectory's RMS distance (over
  features) from the reference's final state is within ``terminal_tol`` (default 0.25);
  the mean over the starts that get there (``reached`` counts them; NaN if none does);
  ``ref_t_terminal`` is the same for the reference on the same grid.

:func:`compare_checkpoint` is ``python -m smashg_torch.compare``: a trained checkpoint's
starts (as in ``rollout``) through :func:`run_comparison`, written whole to OUT as
``compare.csv``, ``compare.md``, ``compare.json`` and per solver ``speeds_<solver>.png``
(:func:`~smashg_torch.analysis.solver_plots.plot_solver_speeds`).
"""
from __future__ import annotations

import copy
import csv
import io
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .. import __version__
from ..dynamics import VectorField
from ..errors import ConfigError, SmashgError
from ..fileio import check_out, staged_output, write_json
from ..synthesis.setup import (MAX_DURATION, SetupOptions, check_max_steps, check_model_name,
                               check_positive, check_solver, check_starts, check_tolerance, check_values, load_setup, max_abs,
                               start_states)

from ..options import BOUND_FACTOR, DEFAULT_DELTAS, DEFAULT_SOLVERS, REF_ATOL, REF_RTOL, TERMINAL_TOL  # noqa: E402,F401
COLUMNS = ["solver", "delta", "steps", "seconds", "jitter", "ref_jitter", "deviation", "deviation_final", "max_abs_z",
           "diverged", "diverged_at", "t_terminal", "ref_t_terminal", "reached", "n"]


@dataclass
class Comparison:
    """What :func:`run_comparison` computed: the table rows, every trajectory and the reference.

    ``runs[(solver, delta)]``: (N, steps + 1, D) on ``t = k * delta``; ``ref``: (N, T, D) at
    ``ref_times`` (the union of every run's grid)."""

    rows: list[dict]
    runs: dict[tuple[str, float], np.ndarray]
    ref_times: np.ndarray
    ref: np.ndarray
    reference: dict
    bound: float
    terminal_tol: float
    horizon: float
    deltas: list[float] = field(default_factory=list)
    solvers: list[str] = field(default_factory=list)


def steps_for(delta: float, horizon: float) -> int:
    """horizon / delta, which must be a whole number (so that every run ends at ``horizon``)."""
    check_positive("delta", delta)
    k = round(horizon / delta)
    if k < 1 or abs(k * delta - horizon) > 1e-9 * max(horizon, 1.0):
        raise ConfigError(f"delta {delta:g} does not divide the horizon {horizon:g} ({horizon / delta:.3g} steps); "
                          "choose deltas that divide it, so that every run ends at the same time")
    return int(k)


def _float64(f: VectorField) -> VectorField:
    tensors = list(f.parameters()) + list(f.buffers())
    if all(t.dtype == torch.float64 for t in tensors):
        return f
    return copy.deepcopy(f).double()


def reference_solution(f: VectorField, z0: np.ndarray, times: np.ndarray, rtol: float = REF_RTOL, atol: float = REF_ATOL) -> np.ndarray:
    """dopri5 from ``z0`` (N, D) evaluated at ``times`` (increasing, ``times[0] = 0``) -> (N, T, D)."""
    from torchdiffeq import odeint

    f = _float64(f)
    device = next(iter(list(f.parameters()) + list(f.buffers())), torch.zeros(0)).device
    z = torch.as_tensor(np.asarray(z0, dtype=np.float64), device=device)
    t = torch.as_tensor(np.asarray(times, dtype=np.float64), device=device)
    try:
        with torch.no_grad():
            out = odeint(f, z, t, method="dopri5", rtol=rtol, atol=atol)
    except (AssertionError, RuntimeError) as exc:
        raise SmashgError(f"the dopri5 reference failed ({exc}); the field may blow up within the horizon: try a shorter one") from None
    return out.transpose(0, 1).cpu().numpy()


def _rms(x: np.ndarray, axis=None) -> np.ndarray:
    with np.errstate(over="ignore", invalid="ignore"):
        return np.sqrt(np.mean(x * x, axis=axis))


def jitter(traj: np.ndarray, delta: float) -> float:
    """Mean squared finite-difference acceleration of (N, T, D) trajectories on a grid of spacing
    ``delta``: mean of ``((z[k+1] - 2 z[k] + z[k-1]) / delta^2)^2`` (NaN with fewer than 3 frames,
    inf where not finite)."""
    if traj.shape[1] < 3:
        return math.nan
    with np.errstate(over="ignore", invalid="ignore"):
        acc = (traj[:, 2:] - 2 * traj[:, 1:-1] + traj[:, :-2]) / delta**2
        v = float(np.mean(acc * acc))
    return v if np.isfinite(v) else math.inf


def first_time_within(traj: np.ndarray, target: np.ndarray, times: np.ndarray, tol: float) -> np.ndarray:
    """Per start, the first time at which the RMS (over features) distance of ``traj`` (N, T, D)
    from ``target`` (N, D) is <= ``tol``; NaN where it never is."""
    d = _rms(traj - target[:, None, :], axis=2)
    hit = np.nan_to_num(d, nan=np.inf) <= tol
    first = np.argmax(hit, axis=1)
    return np.where(hit.any(axis=1), times[first], np.nan)


def _mean_reached(t: np.ndarray) -> float:
    t = t[np.isfinite(t)]
    return float(np.mean(t)) if len(t) else math.nan


def run_metrics(traj: np.ndarray, ref: np.ndarray, times: np.ndarray, ref_final: np.ndarray, bound: float, tol: float) -> dict:
    """Metrics of one run ``traj`` (N, K+1, D) at ``times`` against the reference ``ref`` at the same times."""
    delta = float(times[1] - times[0])
    with np.errstate(invalid="ignore"):
        absz = np.abs(traj).reshape(traj.shape[0], traj.shape[1], -1)
        out_t = (~np.isfinite(traj).all(axis=2) | (np.nan_to_num(absz, nan=np.inf) > bound).any(axis=2)).any(axis=0)
    finite = bool(np.isfinite(traj).all())
    dev = float(_rms(traj[:, 1:] - ref[:, 1:])) if finite else math.inf
    dev_final = float(_rms(traj[:, -1] - ref[:, -1])) if finite else math.inf
    t_hit = first_time_within(traj, ref_final, times, tol)
    t_ref = first_time_within(ref, ref_final, times, tol)
    return {
        "jitter": jitter(traj, delta),
        "ref_jitter": jitter(ref, delta),
        "deviation": dev if np.isfinite(dev) else math.inf,
        "deviation_final": dev_final if np.isfinite(dev_final) else math.inf,
        "max_abs_z": float(np.nanmax(np.where(np.isfinite(absz), absz, np.inf))),
        "diverged": bool(out_t.any()),
        "diverged_at": float(times[np.argmax(out_t)]) if out_t.any() else math.nan,
        "t_terminal": _mean_reached(t_hit),
        "ref_t_terminal": _mean_reached(t_ref),
        "reached": int(np.isfinite(t_hit).sum()),
        "n": int(traj.shape[0]),
    }


def run_comparison(model, z0: np.ndarray, deltas=DEFAULT_DELTAS, solvers=DEFAULT_SOLVERS, horizon: float = 30.0,
                   ref_rtol: float = REF_RTOL, ref_atol: float = REF_ATOL, bound: float | None = None,
                   terminal_tol: float = TERMINAL_TOL, say=None) -> Comparison:
    """Integrate the starts ``z0`` (N, D, standardised) with every solver at every delta over
    ``[0, horizon]`` and score each run against a dopri5 reference at the same times.

    ``model``: a :class:`~smashg_torch.dynamics.GestureModel` (or anything with ``.field()``) or
    a :class:`~smashg_torch.dynamics.VectorField`. ``bound``: the ``|z|`` beyond which a run
    counts as diverged (default: 3 x the largest ``|z|`` of ``z0`` and the reference).
    See the module docstring for the metric definitions. ``say``: called with a line of progress
    before the reference solve and before and after each run (``compare`` prints them to stderr).
    """
    from ..dynamics import integrate

    say = say or (lambda line: None)

    check_positive("horizon", horizon)
    check_positive("terminal_tol", terminal_tol)
    deltas = sorted({float(d) for d in deltas})
    solvers = list(dict.fromkeys(solvers))
    if not deltas or not solvers:
        raise ConfigError("give at least one delta and one solver")
    for s in solvers:
        check_solver(s)
    steps = {d: steps_for(d, horizon) for d in deltas}
    f = _float64(model if isinstance(model, VectorField) else model.field())
    z0 = np.atleast_2d(np.asarray(z0, dtype=np.float64))
    if z0.shape[1] != f.dim:
        raise SmashgError(f"start states have D={z0.shape[1]} but the model expects D={f.dim}")

    grids = {d: np.arange(steps[d] + 1) * d for d in deltas}
    ref_times = np.unique(np.round(np.concatenate(list(grids.values())), 9))
    say(f"reference: dopri5 (rtol {ref_rtol:g}) of {len(z0)} starts at {len(ref_times)} times in [0, {horizon:g}] ...")
    t0 = time.perf_counter()
    ref = reference_solution(f, z0, ref_times, ref_rtol, ref_atol)
    ref_seconds = time.perf_counter() - t0
    say(f"reference: done in {ref_seconds:.1f} s")
    index = {d: np.searchsorted(ref_times, np.round(grids[d], 9)) for d in deltas}
    ref_max = float(np.nanmax(np.abs(np.where(np.isfinite(ref), ref, np.nan)))) if np.isfinite(ref).any() else math.inf
    if bound is None:
        bound = BOUND_FACTOR * max(float(np.abs(z0).max()), ref_max)
    ref_final = ref[:, -1]

    rows, runs = [], {}
    total, done = len(solvers) * len(deltas), 0
    for s in solvers:
        for d in deltas:
            done += 1
            say(f"[{done}/{total}] {s}, delta {d:g} ({steps[d]} steps) ...")
            t1 = time.perf_counter()
            with torch.no_grad():
                traj = integrate(f, z0, steps[d], d, s, ref_rtol, ref_atol).cpu().numpy()
            seconds = time.perf_counter() - t1
            runs[(s, d)] = traj
            row = {"solver": s, "delta": d, "steps": steps[d], "seconds": seconds}
            row.update(run_metrics(traj, ref[:, index[d]], grids[d], ref_final, bound, terminal_tol))
            rows.append(row)
    t_ref = first_time_within(ref, ref_final, ref_times, terminal_tol)
    reference = {
        "solver": "dopri5", "rtol": ref_rtol, "atol": ref_atol, "seconds": ref_seconds, "times": len(ref_times),
        "finite": bool(np.isfinite(ref).all()), "max_abs_z": ref_max, "within_bound": bool(ref_max <= bound),
        "t_terminal": _mean_reached(t_ref),
        "travel": float(_rms(ref_final - ref[:, 0])),
    }
    return Comparison(rows, runs, ref_times, ref, reference, float(bound), float(terminal_tol), float(horizon), deltas, solvers)


def compare_solvers(model, z0: np.ndarray, deltas=DEFAULT_DELTAS, solvers=DEFAULT_SOLVERS, horizon: float = 30.0, **kw) -> list[dict]:
    """The rows of :func:`run_comparison`: one dict per (solver, delta), keys :data:`COLUMNS`."""
    return run_comparison(model, z0, deltas, solvers, horizon, **kw).rows


# --------------------------------------------------------------------------- tables


def _fmt(x, digits: int = 3) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, float):
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf"
        return f"{x:.{digits}g}"
    return str(x)


def to_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([_fmt(r[c], 6) for c in COLUMNS])
    return buf.getvalue()


def to_markdown(rows: list[dict]) -> str:
    head = ["solver", "delta", "steps", "jitter", "jitter (ref)", "deviation", "final dev.", "max abs z", "diverged",
            "t terminal", "t terminal (ref)", "reached", "time (s)"]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for r in rows:
        div = f"yes, t={_fmt(r['diverged_at'])}" if r["diverged"] else "no"
        cells = [r["solver"], _fmt(r["delta"]), str(r["steps"]), _fmt(r["jitter"]), _fmt(r["ref_jitter"]), _fmt(r["deviation"]),
                 _fmt(r["deviation_final"]), _fmt(r["max_abs_z"]), div, _fmt(r["t_terminal"]), _fmt(r["ref_t_terminal"]),
                 f"{r['reached']}/{r['n']}", f"{r['seconds']:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def reference_line(c: Comparison) -> str:
    r = c.reference
    return (f"reference: dopri5 rtol {r['rtol']:g}, atol {r['atol']:g} at {r['times']} times in [0, {c.horizon:g}] "
            f"({r['seconds']:.2f} s); max |z| {r['max_abs_z']:.3g} (bound {c.bound:.3g}); travels {r['travel']:.3g} (RMS) "
            f"and is within {c.terminal_tol:g} of its final state from t = {_fmt(r['t_terminal'])}")


# --------------------------------------------------------------------------- a trained checkpoint, written to a folder


@dataclass
class ComparisonSettings(SetupOptions):
    """What :func:`compare_checkpoint` compares; the names and defaults are the ``compare`` command's
    options (those of :class:`~smashg_torch.synthesis.setup.SetupOptions` and these).
    ``gesture`` is required. ``deltas``, ``solvers``: lists, or comma-separated text (as the
    command gets them)."""

    gesture: str = field()  # required here (no default; the inherited field keeps its place, first)
    n: int = 5
    deltas: str | list[float] = ",".join(f"{d:g}" for d in DEFAULT_DELTAS)
    solvers: str | list[str] = ",".join(DEFAULT_SOLVERS)
    horizon: float = 30.0
    ref_rtol: float = REF_RTOL
    ref_atol: float = REF_ATOL
    bound_factor: float = BOUND_FACTOR
    terminal_tol: float = TERMINAL_TOL
    plot_start: int = 0


@dataclass
class CheckpointComparison:
    """What :func:`compare_checkpoint` computed and wrote: the comparison, the output folder, the
    markdown table (as in compare.md) and compare.json's content."""

    comparison: Comparison
    out: Path
    table: str
    config: dict


def parse_list(text, what: str, conv) -> list:
    """The comma-separated ``text`` of option ``--what`` as a list of ``conv`` values (a list is taken as it is)."""
    items = [x.strip() for x in str(text).split(",") if x.strip()] if isinstance(text, str) else list(text)
    if not items:
        raise ConfigError(f"--{what}: give a comma-separated list")
    try:
        return [conv(x) for x in items]
    except ValueError:
        raise ConfigError(f"--{what}: not a comma-separated list of numbers: {text!r}") from None


def check_settings(s: ComparisonSettings) -> tuple[list[float], list[str], int]:
    """Refuse out-of-range settings before any work; the sorted deltas, the solvers and the
    number of frames of every run together."""
    check_model_name(s.model)
    solvers = list(dict.fromkeys(parse_list(s.solvers, "solvers", str)))
    for name in solvers:
        check_solver(name)
    deltas = sorted(set(parse_list(s.deltas, "deltas", float)))
    check_positive("horizon", s.horizon)
    if s.horizon > MAX_DURATION:
        raise ConfigError(f"horizon must be <= {MAX_DURATION:g}, got {s.horizon:g}")
    check_max_steps(s.max_steps)
    for d in deltas:
        check_positive("delta", d)
        if s.horizon / d > s.max_steps:
            raise ConfigError(f"delta {d:g} gives {s.horizon / d:.3g} steps over the horizon {s.horizon:g}, more than "
                              f"{s.max_steps} (raise the limit with --max-steps)")
        steps_for(d, s.horizon)
    check_starts(s.n, s.sigma, s.seed)
    for name in ("ref_rtol", "ref_atol"):
        check_tolerance(name.replace("_", "-"), getattr(s, name))
    for name in ("bound_factor", "terminal_tol"):
        check_positive(name.replace("_", "-"), getattr(s, name))
    frames = len(solvers) * sum(steps_for(d, s.horizon) + 1 for d in deltas)
    check_values(s.n, frames, 1)
    if not 0 <= s.plot_start < s.n:
        raise ConfigError(f"plot-start must be in 0 .. {s.n - 1}, got {s.plot_start}")
    if s.out:
        check_out(Path(s.out), "compare.json")
    return deltas, solvers, frames


def compare_checkpoint(s: ComparisonSettings, command: str) -> CheckpointComparison:
    """Check ``s``, compare the solvers on the checkpoint's starts and write OUT (default
    ``runs/compare/<gesture>_<model>``) whole. ``command``: the command line recorded in the files."""
    t_start = time.perf_counter()
    deltas, solvers, frames = check_settings(s)
    setup = load_setup(s.gesture, s.model, s.checkpoints, s.data)
    check_values(s.n, frames, setup.model.dim)
    out = Path(s.out) if s.out else Path("runs") / "compare" / f"{setup.gesture}_{s.model}"
    check_out(out, "compare.json")
    z0 = start_states(setup, s.n, s.sigma, s.seed)
    train_z = setup.standardised(setup.starts)
    train_max = max_abs(np.concatenate(train_z))
    bound = s.bound_factor * train_max
    c = run_comparison(setup.model, z0, deltas, solvers, s.horizon, s.ref_rtol, s.ref_atol, bound, s.terminal_tol,
                       say=lambda line: print(f"compare: {line}", file=sys.stderr, flush=True))

    table = to_markdown(c.rows)
    title = f"Solvers on '{setup.gesture}' ({s.model}), {s.n} starts, t in [0, {s.horizon:g}]"
    md = (f"# {title}\n\nCommand: `{command}`\n\n{reference_line(c)}.\n\n"
          f"Divergence bound: |z| > {bound:.3g} ({s.bound_factor:g} x the largest |z| of the training frames, {train_max:.3g}). "
          "Units: standardised; jitter per unit time^2; times in frames of the training data. "
          "See `python -m smashg_torch.compare --help` for the metric definitions.\n\n" + table + "\n")
    config = {
        "command": command, "version": __version__, "gesture": setup.gesture, "model": s.model,
        "checkpoint": str(setup.model_dir), "model_params": setup.model.dynamics.params(), "feature_spec": setup.model.feature_spec,
        "dim": setup.model.dim, "deltas": deltas, "solvers": solvers, "horizon": s.horizon, "n": s.n, "sigma": s.sigma,
        "seed": s.seed, "data": str(s.data), "dataset_kind": setup.dataset.kind, "start_source": setup.start_source,
        "start_clips": [setup.starts[i % len(setup.starts)].name for i in range(s.n)], "bound_factor": s.bound_factor,
        "train_max_abs_z": train_max, "bound": bound, "terminal_tol": s.terminal_tol, "reference": c.reference,
        "time_unit": "one frame of the training data", "jitter_unit": "standardised units^2 per unit time^4 (squared acceleration)",
        "rows": c.rows,
    }
    from .solver_plots import plot_solver_speeds, top_features

    by_label = setup.frames_by_label()
    feature = int(top_features(train_z, 1)[0])
    name = setup.feature_names()[feature]
    i = s.plot_start
    with staged_output(out, "compare.json") as tmp:
        (tmp / "compare.csv").write_text(to_csv(c.rows))
        (tmp / "compare.md").write_text(md)
        for solver in solvers:
            plot_solver_speeds({d: c.runs[(solver, d)][i] for d in deltas}, c.ref_times, c.ref[i], by_label, feature,
                               tmp / f"speeds_{solver}.png", feature_name=name,
                               title=f"{solver}: start {i} ({config['start_clips'][i]}) of '{setup.gesture}' at every delta", bound=bound)
        config["wall_seconds"] = time.perf_counter() - t_start
        write_json(tmp / "compare.json", config)
    return CheckpointComparison(c, out, table, config)
