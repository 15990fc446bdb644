"""Gesture sequences: one continuous trajectory that performs several gestures in turn.

In: one trained model per gesture (:class:`~smashg_torch.dynamics.GestureModel`, their fields
brought into one space by :func:`~.fields.common_space`) and each gesture's start clips. Out:
a :class:`SequenceSynthesis` (states, keypoints, per-frame segment labels) and the measurements
of :func:`sequence_checks`.

The timeline, in frames of the output (``delta`` units of time each), for gestures g1, g2, g3::

    [ g1: steps ][ return -> start of g2: return_steps ][ g2: steps ][ return -> g3 ][ g3: steps ]

The first gesture starts as a single rollout does (the first valid frame of one of its
training clips plus N(0, sigma^2) noise, exactly :func:`~.instances.synthesize`'s starts).
At every switch the next phase's field takes over from the current state; the two fields are
blended with a cosine ramp over ``window`` frames (:class:`~.fields.ScheduledField`), so the
velocity -- and so the step from frame to frame -- changes smoothly. A return phase pulls the
hand toward the next gesture's start -- the mean first frame of its training clips, the shared
fist of the built-in data -- with a speed-limited field (:class:`~.fields.ReturnField`) whose
constant speed is by default the one that covers, in :data:`RETURN_SHARE` of the return's
frames, the distance from where the last gesture's own rollout ends to that start
(:func:`return_distance`; ``return_speed`` to set it), and that ends in an exponential
approach (time constant ``return_steps * delta / 8``). ``return_steps = 0``: no return, the next gesture's field takes over
directly from wherever the last one ended (gestures that need no common start). The whole
schedule is one time-dependent field, integrated by any solver of :func:`~smashg_torch.dynamics.integrate`.

Frame ``k`` belongs to the phase that rules at ``t = k * delta`` (the blend window belongs to
the phase being handed over to); ``segment`` (T,) holds the index of the frame's gesture in
``gestures`` and -1 during returns.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import DEFAULT_MODEL
from ..data.builtin import PACKAGE_CAMERA
from ..data.dataset import Clip, Dataset
from ..dynamics import GestureModel, integrate
from ..errors import SmashgError
from ..features import FeatureSpec, clip_states, states_to_keypoints
from ..labels import resolve_label
from .fields import ReturnField, ScheduledField, Space, common_space
from .instances import first_valid, synthesize

RETURN = "return"


@dataclass
class SequenceSynthesis:
    """``n`` sequences through ``gestures``: ``z`` (n, T, D) in the common standardised space,
    ``states`` raw, ``keypoints`` (n, T, 21, 3) for hand models (None for state models);
    ``phases``: one dict per phase (``kind`` gesture | return, ``gesture`` -- the target's for a
    return --, ``start`` / ``stop`` frames, ``stop`` exclusive except for the last);
    ``segment`` (T,): the gesture index of each frame, -1 during returns; ``switches``: the
    first frame of every phase after the first."""

    z: np.ndarray
    states: np.ndarray
    keypoints: np.ndarray | None
    gestures: list[str]
    phases: list[dict]
    segment: np.ndarray
    starts: list[str]
    settings: dict = field(default_factory=dict)

    @property
    def switches(self) -> list[int]:
        return [p["start"] for p in self.phases[1:]]

    @property
    def label(self) -> str:
        return "+".join(self.gestures)

    def segment_labels(self) -> np.ndarray:
        return np.array([self.gestures[s] if s >= 0 else RETURN for s in self.segment])

    def to_dataset(self, fps: float = 15.0, model_name: str = "") -> Dataset:
        """One clip per sequence, labelled ``g1+g2+...``; extra arrays ``segment`` (int),
        ``segment_label`` (str), ``states_std`` (and ``features`` for hands); the phases and
        the switch frames in each clip's provenance."""
        clips = []
        labels = self.segment_labels()
        for i in range(len(self.z)):
            mask = np.isfinite(self.z[i]).all(axis=1)
            prov = {"source": "sequence", "model": model_name, "gestures": self.gestures, "phases": self.phases,
                    "switches": self.switches, "start_clip": self.starts[i], **self.settings}
            extra = {"states_std": self.z[i], "segment": self.segment.astype(np.int64), "segment_label": labels}
            name = f"seq_{i:03d}"
            if self.keypoints is not None:
                extra["features"] = self.states[i]
                clip = Clip(name, self.label, mask, keypoints=self.keypoints[i], fps=fps, provenance=prov, extra=extra)
            else:
                clip = Clip(name, self.label, mask, states=self.states[i], fps=fps, handedness="unknown", provenance=prov, extra=extra)
            clips.append(clip)
        return Dataset(clips, [self.label], description=f"gesture sequence {' -> '.join(self.gestures)}")


def start_state(space: Space, clips: list[Clip], spec: FeatureSpec | None) -> np.ndarray:
    """The mean first valid frame of ``clips`` in the common space (a return's target)."""
    zs = []
    for c in clips:
        s = clip_states(c, spec)
        zs.append(space.standardizer.transform(s[first_valid(s)]))
    return space.standardizer.pin(np.mean(zs, axis=0))


#: share of a return phase its constant-speed part is meant to take (the rest: the exponential approach)
RETURN_SHARE = 0.75


def return_distance(space: Space, gesture: str, start: np.ndarray, target: np.ndarray, steps: int, delta: float, solver: str,
                    rtol: float = 1e-7, atol: float = 1e-9) -> float:
    """How far the end of ``gesture``'s own rollout of ``steps`` frames from ``start`` lies from
    ``target``: the distance a return after it has to cover (standardised units)."""
    z = integrate(space.fields[gesture], start[None], steps, delta, solver, rtol, atol).detach().cpu().numpy()[0, -1]
    return float(np.linalg.norm(space.standardizer.pin(z) - target))


def plan_phases(gestures: list[str], steps: int, return_steps: int) -> list[dict]:
    """The phases of the timeline (see the module docstring), in output frames."""
    phases, k = [], 0
    for i, g in enumerate(gestures):
        if i and return_steps:
            phases.append({"kind": RETURN, "gesture": g, "start": k, "stop": k + return_steps})
            k += return_steps
        phases.append({"kind": "gesture", "gesture": g, "start": k, "stop": k + steps})
        k += steps
    return phases


def synthesize_sequence(models: dict[str, GestureModel], gestures: list[str], start_clips: dict[str, list[Clip]], n: int = 1,
                        sigma: float = 0.1, seed: int = 0, steps: int = 30, return_steps: int = 30, window: int = 4,
                        delta: float = 1.0, solver: str = "rk4", return_speed: float | None = None, return_tau: float | None = None,
                        rtol: float = 1e-7, atol: float = 1e-9) -> SequenceSynthesis:
    """``n`` sequences through ``gestures`` (labels of ``models``; repeats allowed, e.g.
    rock, paper, rock). ``steps``: frames per gesture; ``return_steps``: frames of each return
    (0: none); ``window``: frames of each blend (<= every phase's length); ``return_speed``:
    standardised units per unit of time (default: :func:`return_distance` over
    ``RETURN_SHARE * return_steps * delta``); ``return_tau``: the return's final time constant
    (default: ``return_steps * delta / 8``)."""
    if not gestures:
        raise SmashgError("give at least one gesture")
    unknown = [g for g in gestures if g not in models]
    if unknown:
        raise SmashgError(f"no model for gesture(s) {', '.join(unknown)}")
    if steps < 1 or return_steps < 0 or window < 0:
        raise SmashgError(f"steps must be >= 1, return steps and window >= 0; got {steps}, {return_steps}, {window}")
    shortest = min([steps] + ([return_steps] if return_steps and len(gestures) > 1 else []))
    if window > shortest:
        raise SmashgError(f"the blend window ({window} frames) must not be longer than a phase ({shortest} frames)")
    used = list(dict.fromkeys(gestures))
    space = common_space({g: models[g] for g in used}, reference=gestures[0])
    spec = FeatureSpec(**space.feature_spec) if space.feature_spec else None
    first = synthesize(models[gestures[0]], start_clips[gestures[0]], n=n, sigma=sigma, steps=1, delta=1.0, seed=seed, solver="map")
    z0 = first.z[:, 0]
    if not space.shared:  # synthesize made them in the first model's space, which is the reference
        z0 = space.standardizer.transform(models[gestures[0]].standardizer.inverse(z0))

    phases = plan_phases(gestures, steps, return_steps)
    fields = [space.fields[g] for g in used]
    index = {g: i for i, g in enumerate(used)}
    comp = []
    for k, p in enumerate(phases):
        if p["kind"] != RETURN:
            comp.append(index[p["gesture"]])
            continue
        g, prev = p["gesture"], phases[k - 1]["gesture"]
        target = start_state(space, start_clips[g], spec)
        speed = return_speed
        if speed is None:
            speed = return_distance(space, prev, start_state(space, start_clips[prev], spec), target, steps, delta, solver,
                                    rtol, atol) / (RETURN_SHARE * return_steps * delta)
            speed = speed if np.isfinite(speed) and speed > 1e-6 else 1e-6
        tau = return_tau if return_tau is not None else return_steps * delta / 8.0
        p["speed"], p["tau"] = float(speed), float(tau)
        comp.append(len(fields))
        fields.append(ReturnField(target, speed, tau, space.standardizer.free))
    sched = ScheduledField(fields, comp, [p["start"] * delta for p in phases], window * delta)
    total = phases[-1]["stop"]
    z = integrate(sched, z0, total, delta, solver, rtol, atol).detach().cpu().numpy()
    z = space.standardizer.pin(z)
    raw = space.standardizer.inverse(z)
    keypoints = None
    if spec is not None:
        by_name = {c.name: c for c in start_clips[gestures[0]]}
        roots = []
        for name in first.starts:
            c = by_name[name]
            roots.append(c.keypoints[first_valid(clip_states(c, spec)), 0])
        root = None if spec.include_root else np.broadcast_to(np.stack(roots)[:, None, :], raw.shape[:2] + (3,))
        keypoints = states_to_keypoints(raw, spec, root=root)
    segment = np.full(total + 1, -1, dtype=np.int64)
    gi = -1
    for p in phases:
        if p["kind"] == "gesture":
            gi += 1
            segment[p["start"]:p["stop"]] = gi
    segment[-1] = segment[-2] if total >= 1 else 0
    settings = {"steps": steps, "return_steps": return_steps, "window": window, "delta": delta, "solver": solver,
                "sigma": sigma, "seed": seed, "shared_standardizer": space.shared, "rtol": rtol, "atol": atol}
    return SequenceSynthesis(z, raw, keypoints, list(gestures), phases, segment, first.starts, settings)


# --------------------------------------------------------------------------- measurements


def frame_steps(seq_or_traj) -> np.ndarray:
    """The step from each frame to the next: for hands the largest keypoint displacement (mm),
    for states the norm of the standardised step. (n, T, ...) -> (n, T - 1)."""
    if isinstance(seq_or_traj, SequenceSynthesis):
        arr = seq_or_traj.keypoints if seq_or_traj.keypoints is not None else seq_or_traj.z
    else:
        arr = seq_or_traj
    arr = np.asarray(arr, dtype=np.float64)
    d = np.diff(arr, axis=1)
    if arr.ndim == 4:  # keypoints, metres
        return 1000.0 * np.linalg.norm(d, axis=-1).max(axis=-1)
    return np.linalg.norm(d, axis=-1)


def switch_steps(seq: SequenceSynthesis) -> np.ndarray:
    """(n, number of switches): the largest frame-to-frame step from one frame before each
    switch to the end of its blend window."""
    steps = frame_steps(seq)
    w = int(seq.settings.get("window", 0))
    out = []
    for s in seq.switches:
        lo, hi = max(s - 1, 0), min(s + w + 1, steps.shape[1])
        out.append(steps[:, lo:hi].max(axis=1))
    return np.stack(out, axis=1) if out else np.zeros((len(seq.z), 0))


def segment_clips(seq: SequenceSynthesis, i: int = 0, fps: float = 15.0) -> list[tuple[str, Clip]]:
    """Each gesture segment of sequence ``i`` as a clip of its own: (gesture, clip)."""
    out = []
    for k, g in enumerate(seq.gestures):
        idx = np.flatnonzero(seq.segment == k)
        name = f"seq{i}_{k}_{g}"
        if seq.keypoints is not None:
            clip = Clip(name, g, np.ones(len(idx), bool), keypoints=seq.keypoints[i, idx], fps=fps)
        else:
            clip = Clip(name, g, np.ones(len(idx), bool), states=seq.states[i, idx], fps=fps, handedness="unknown")
        out.append((g, clip))
    return out


def recognise_segments(models: dict[str, GestureModel], seq: SequenceSynthesis) -> list[dict]:
    """Every segment of every sequence, recognised by one-step error among ``models``:
    ``{"sequence", "segment", "gesture", "recognised"}`` per segment."""
    from ..analysis.recognition import recognise

    rows = []
    for i in range(len(seq.z)):
        for k, (g, clip) in enumerate(segment_clips(seq, i)):
            rows.append({"sequence": i, "segment": k, "gesture": g, "recognised": recognise(models, clip)[0]})
    return rows


def single_rollout_steps(models: dict[str, GestureModel], start_clips: dict[str, list[Clip]], gestures: list[str],
                         steps: int, delta: float, solver: str, sigma: float = 0.1, seed: int = 0, n: int = 5,
                         rtol: float = 1e-7, atol: float = 1e-9) -> dict[str, float]:
    """The largest frame-to-frame step inside single-gesture rollouts (``n`` each, the same
    solver, delta and steps as the sequence's gesture phases), per gesture."""
    out = {}
    for g in dict.fromkeys(gestures):
        syn = synthesize(models[g], start_clips[g], n=n, sigma=sigma, steps=steps, delta=delta, seed=seed, solver=solver,
                         rtol=rtol, atol=atol)
        out[g] = float(frame_steps(syn.keypoints if syn.keypoints is not None else syn.z).max())
    return out


def sequence_validity(seq: SequenceSynthesis, model: GestureModel, start_clips: list[Clip], ik: bool = True) -> dict:
    """Hand validity of the sequences (:mod:`smashg_torch.analysis.validity`, as ``rollout``
    reports it), each against the real clip it started from; ``model``: one with the common
    standardiser (for the encode/decode check)."""
    from ..analysis import validity as V

    by_name = {c.name: c.keypoints[c.mask] for c in start_clips}
    return V.validity_of(list(seq.keypoints), model, list(seq.z), ik=ik, refs=[by_name.get(s) for s in seq.starts])


# --------------------------------------------------------------------------- pictures


def render_frames(keypoints: np.ndarray, tmp, size: int = 300, backend: str = "auto") -> list[np.ndarray]:
    """Fit the built-in hand mesh to each of ``keypoints`` (K, 21, 3) and render it alone:
    K RGB images (size x size, the frame counter cropped off). ``tmp``: a scratch folder."""
    import imageio.v2 as imageio

    from ..rendering.pipeline import render_clip_video

    frames = Path(tmp) / "frames"
    render_clip_video(keypoints, np.ones(len(keypoints), bool), None, frames_dir=frames, side_by_side_view=False,
                      size=(size, size), backend=backend)
    crop = int(0.08 * size)
    return [imageio.imread(p)[:-crop] for p in sorted(frames.glob("*.png"))]


def strip_frames(seq: SequenceSynthesis) -> list[tuple[int, str]]:
    """The frames a strip shows, with captions: the start, each gesture's middle and end, each return's end."""
    out = [(0, f"start ({seq.gestures[0]})")]
    for p in seq.phases:
        last = min(p["stop"], len(seq.segment) - 1) - (0 if p is seq.phases[-1] else 1)
        if p["kind"] == "gesture":
            out.append(((p["start"] + last) // 2, f"{p['gesture']}"))
            out.append((last, f"{p['gesture']} end"))
        else:
            out.append((last, f"back (-> {p['gesture']})"))
    return out


def plot_strip(seq: SequenceSynthesis, path, i: int = 0, size: int = 260, backend: str = "auto") -> Path:
    """A PNG strip of sequence ``i``'s frames (:func:`strip_frames`), the hand mesh fitted by IK."""
    import tempfile

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..fileio import atomic_write

    chosen = strip_frames(seq)
    with tempfile.TemporaryDirectory() as tmp:
        images = render_frames(seq.keypoints[i, [k for k, _ in chosen]], tmp, size=size, backend=backend)
    fig, axes = plt.subplots(1, len(images), figsize=(1.75 * len(images), 2.2))
    for ax, img, (k, caption) in zip(np.atleast_1d(axes), images, chosen):
        ax.imshow(img)
        ax.set_axis_off()
        ax.set_title(f"{caption}\nframe {k}", fontsize=8)
    fig.suptitle(f"one synthesised sequence: {' -> '.join(seq.gestures)} ({seq.settings.get('solver')}, "
                 f"delta {seq.settings.get('delta'):g}, blend {seq.settings.get('window')} frames)", fontsize=9)
    fig.tight_layout()
    path = atomic_write(path, lambda t: fig.savefig(t, dpi=110, format="png"))
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- what the `sequence` command does


@dataclass
class SequenceSettings:
    """The ``sequence`` command's options (names and defaults)."""

    gestures: str
    model: str = DEFAULT_MODEL
    n: int = 1
    sigma: float = 0.1
    seed: int = 0
    checkpoints: str = "checkpoints"
    data: str = PACKAGE_CAMERA
    out: str | None = None
    solver: str = "rk4"
    delta: float = 1.0
    steps: int = 30
    return_steps: int = 30
    window: int = 4
    return_speed: float | None = None
    rtol: float = 1e-7
    atol: float = 1e-9
    max_steps: int = 100_000
    no_video: bool = False
    no_validity: bool = False


def check_sequence_settings(s: SequenceSettings) -> list[str]:
    """Refuse bad settings before any work; the gesture names as given."""
    from ..errors import ConfigError
    from ..fileio import check_out
    from .setup import (
        MAX_DELTA,
        check_model_name,
        check_positive,
        check_solver,
        check_starts,
        check_steps,
        check_tolerance,
        check_values,
    )

    names = [x.strip() for x in str(s.gestures).split(",") if x.strip()]
    if not names:
        raise ConfigError("--gestures: give a comma-separated list of gesture labels, e.g. scissors,paper,thumbs_up")
    if len(names) > 100:
        raise ConfigError(f"--gestures: at most 100 gestures, got {len(names)}")
    check_model_name(s.model)
    check_solver(s.solver)
    check_positive("delta", s.delta)
    if s.delta > MAX_DELTA:
        raise ConfigError(f"delta must be <= {MAX_DELTA:g}, got {s.delta:g}")
    if s.return_steps < 0:
        raise ConfigError(f"return-steps must be >= 0, got {s.return_steps}")
    if s.window < 0:
        raise ConfigError(f"window must be >= 0, got {s.window}")
    total = len(names) * s.steps + (len(names) - 1) * s.return_steps
    check_steps(s.steps, s.max_steps)
    if total > s.max_steps:
        raise ConfigError(f"the sequence has {total} steps, more than --max-steps {s.max_steps}")
    shortest = min([s.steps] + ([s.return_steps] if s.return_steps and len(names) > 1 else []))
    if s.window > shortest:
        raise ConfigError(f"window ({s.window} frames) must not be longer than a phase ({shortest} frames: --steps, --return-steps)")
    if s.return_speed is not None:
        check_positive("return-speed", s.return_speed)
    check_starts(s.n, s.sigma, s.seed)
    check_tolerance("rtol", s.rtol)
    check_tolerance("atol", s.atol)
    check_values(s.n, total + 1, 1)
    if s.out:
        check_out(Path(s.out), "sequence.json")
    return names


@dataclass
class SequenceRun:
    out: Path
    synthesis: SequenceSynthesis
    config: dict


def sequence_checks(models: dict[str, GestureModel], seq: SequenceSynthesis, start_clips: dict[str, list[Clip]],
                    validity: bool = True) -> dict:
    """The measurements of a sequence run: the largest frame-to-frame step at the switches
    against the largest inside single-gesture rollouts (same solver, delta, steps), every
    segment recognised among all ``models``, hand validity."""
    st = seq.settings
    single = single_rollout_steps(models, start_clips, seq.gestures, st["steps"], st["delta"], st["solver"], st["sigma"],
                                  st["seed"], rtol=st["rtol"], atol=st["atol"])
    sw = switch_steps(seq)
    rows = recognise_segments(models, seq)
    out = {"step_unit": "mm (largest keypoint displacement)" if seq.keypoints is not None else "standardised units",
           "switch_step_max": float(sw.max()) if sw.size else None, "switch_steps": sw.tolist(),
           "single_rollout_step_max": max(single.values()), "single_rollout_steps": single,
           "segments_recognised": float(np.mean([r["gesture"] == r["recognised"] for r in rows])), "segments": rows}
    # each switch against the single rollouts of the two gestures it joins
    joined = [(seq.phases[k - 1]["gesture"], seq.phases[k]["gesture"]) for k in range(1, len(seq.phases))]
    limits = np.array([max(single[a], single[b]) for a, b in joined])
    out["switch_limits"] = limits.tolist()
    out["no_larger"] = bool((sw <= limits[None, :]).all()) if sw.size else True
    if validity and seq.keypoints is not None and np.isfinite(seq.keypoints).all():
        from ..analysis import validity as V

        ref = models[seq.gestures[0]]
        std_model = GestureModel(ref.dynamics, common_space({g: models[g] for g in dict.fromkeys(seq.gestures)},
                                                            reference=seq.gestures[0]).standardizer, ref.gesture, ref.feature_spec, ref.info)
        synth = sequence_validity(seq, std_model, start_clips[seq.gestures[0]])
        real = V.real_clips_validity([c for g in dict.fromkeys(seq.gestures) for c in start_clips[g] if len(c) > 1])
        out["validity"] = {"synthesis": synth, "real": real, "compare": V.compare(synth, real)}
    return out


def run_sequence(s: SequenceSettings, command: str, progress: bool = True) -> SequenceRun:
    """Check ``s``, synthesise the sequences, measure them and write OUT whole:
    ``trajectories/`` (the dataset format, one clip per sequence), ``sequence.json`` (the
    settings, the phases and the measurements of :func:`sequence_checks`) and, unless
    ``no_video``, ``sequence.mp4`` and ``sequence_strip.png`` of the first sequence (hands only)."""
    import time

    from tqdm import tqdm

    from ..fileio import check_out
    from .setup import load_setup, open_data

    t_start = time.perf_counter()
    names = check_sequence_settings(s)
    dataset = open_data(s.data)
    gestures = [resolve_label(x, dataset.labels, str(s.data), allow_all=False) for x in names]
    setups = {g: load_setup(g, s.model, s.checkpoints, s.data, dataset=dataset) for g in dict.fromkeys(gestures)}
    for g in dataset.labels:  # the recogniser needs every gesture's model; those not in the sequence if trained
        if g not in setups:
            try:
                setups[g] = load_setup(g, s.model, s.checkpoints, s.data, dataset=dataset)
            except SmashgError:
                pass
    models = {g: st.model for g, st in setups.items()}
    starts = {g: st.starts for g, st in setups.items()}
    from .setup import check_values

    total = len(gestures) * s.steps + (len(gestures) - 1) * s.return_steps
    check_values(s.n, total + 1, models[gestures[0]].dim)
    out = Path(s.out) if s.out else Path("runs") / "sequence" / f"{'+'.join(gestures)}_{s.model}_{s.solver}_d{s.delta:g}"
    check_out(out, "sequence.json")
    common_space({g: models[g] for g in dict.fromkeys(gestures)}, reference=gestures[0])  # the models combine (first order, one state)
    bar = tqdm(total=3, desc="synthesis", disable=not progress, leave=False)  # after every check of the input
    try:
        return _synthesise_and_write(s, command, t_start, gestures, setups, models, starts, out, bar)
    finally:
        bar.close()  # also on an error, so that its message starts a line of its own


def _synthesise_and_write(s, command, t_start, gestures, setups, models, starts, out, bar) -> SequenceRun:
    import time

    from .. import __version__
    from ..data.dataset import save_dataset
    from ..fileio import staged_output, write_json

    seq = synthesize_sequence(models, gestures, starts, n=s.n, sigma=s.sigma, seed=s.seed, steps=s.steps,
                              return_steps=s.return_steps, window=s.window, delta=s.delta, solver=s.solver,
                              return_speed=s.return_speed, rtol=s.rtol, atol=s.atol)
    if not np.isfinite(seq.z).all():
        raise SmashgError("the sequence left the finite numbers (diverged); try a smaller --delta or another --solver")
    bar.set_description("checks")
    bar.update(1)
    checks = sequence_checks(models, seq, starts, validity=not s.no_validity)
    fps = float(starts[gestures[0]][0].fps)
    ds = seq.to_dataset(fps=fps, model_name=s.model)
    for clip in ds.clips:
        clip.provenance.update({"command": "smashg_torch.sequence", "checkpoints": {g: str(setups[g].model_dir) for g in dict.fromkeys(gestures)}})
    video = seq.keypoints is not None and not s.no_video
    config = {"command": command, "version": __version__, "gestures": gestures, "model": s.model, "data": str(s.data),
              "checkpoints": {g: str(setups[g].model_dir) for g in dict.fromkeys(gestures)}, "n": s.n, "fps": fps,
              **seq.settings, "return_speed": s.return_speed, "phases": seq.phases, "switches": seq.switches,
              "frames": int(seq.z.shape[1]), "start_clips": seq.starts, "out": str(out),
              "files": {"trajectories": "trajectories", "config": "sequence.json",
                        "video": "sequence.mp4" if video else None, "strip": "sequence_strip.png" if video else None},
              "summary": checks}
    bar.set_description("writing" + (" and rendering" if video else ""))
    bar.update(1)
    with staged_output(out, "sequence.json") as tmp:
        save_dataset(ds, tmp / "trajectories")
        if video:
            from ..rendering.pipeline import render_clip_video

            render_clip_video(seq.keypoints[0], np.ones(seq.z.shape[1], bool), tmp / "sequence.mp4", fps=fps,
                              title=" -> ".join(gestures))
            plot_strip(seq, tmp / "sequence_strip.png")
        config["wall_seconds"] = time.perf_counter() - t_start
        write_json(tmp / "sequence.json", config)
    bar.update(1)
    return SequenceRun(out, seq, config)
