"""End-to-end demo on the built-in data: make data, train, synthesise, plot, evaluate.

    python -m smashg_torch.demo [--out runs/demo] [--data data/builtin]

Writes to OUT: checkpoints/, synthesis/ (trajectories in the dataset format), the study's
figures (fig3_vector_fields.png, fig4_synthesis_<gesture>.png, fig5_speeds_<gesture>.png,
end_poses.png), metrics.json and summary.md.

Every argument is checked before any work (limits: --holdout 0..1000, --n-synth 1..1000,
--steps 1..10000, --seed 0..2**32-1, --sigma finite >= 0, --alpha and --gamma finite > 0,
--out a folder that can be made): a bad one is one ``error:`` line, exit 2, nothing written.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from . import __version__
from .analysis import plots
from .cli import ArgumentParser, check_writable, fail, user_errors
from .errors import SmashgError
from .data.builtin import open_dataset
from .data.dataset import save_dataset
from .analysis.evaluation import clip_metrics, recognise
from .features import FeatureSpec
from .fileio import atomic_write
from .features import dataset_states, split_holdout
from .synthesis import first_valid, rollout, synthesize
from .dynamics.fitting import ALL, fit_models


def parse_args(argv=None):
    p = ArgumentParser(prog="python -m smashg_torch.demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    p.add_argument("--data", default="data/builtin", help="dataset folder; the built-in data is made there if absent (default: data/builtin)")
    p.add_argument("--holdout", type=int, default=2, help="clips per gesture held out for the metrics (default: 2)")
    p.add_argument("--n-synth", type=int, default=5, help="synthesised trajectories per gesture (default: 5)")
    p.add_argument("--steps", type=int, default=30, help="synthesis steps (default: 30)")
    p.add_argument("--sigma", type=float, default=0.1, help="start noise, standardised units (default: 0.1)")
    p.add_argument("--alpha", type=float, default=0.1, help="kernel ridge alpha (default: 0.1)")
    p.add_argument("--gamma", type=float, default=0.01, help="RBF gamma (default: 0.01)")
    p.add_argument("--seed", type=int, default=0, help="seed for data generation and synthesis noise (default: 0)")
    p.add_argument("--render", default="all",
                   help="render one real and one synthesised clip per gesture to video: 'all' (default), 'none', "
                        "or a comma-separated list of gestures")
    p.add_argument("--render-backend", default="auto", choices=("auto", "egl", "osmesa", "matplotlib"),
                   help="renderer (default: auto, the first of egl, osmesa, matplotlib that works)")
    args = p.parse_args(argv)
    check_args(args)
    return args


MAX_HOLDOUT = 1000
MAX_N_SYNTH = 1000
MAX_STEPS = 10000
MAX_SEED = 2**32 - 1


def check_args(args) -> None:
    """Every argument is checked here, before any work or folder: a bad one is one ``error:``
    line and exit 2 (see :data:`MAX_STEPS` and the other limits)."""
    def whole(name, value, lo, hi):
        if not lo <= value <= hi:
            fail(f"--{name} must be in {lo}..{hi}, got {value}")

    whole("holdout", args.holdout, 0, MAX_HOLDOUT)
    whole("n-synth", args.n_synth, 1, MAX_N_SYNTH)
    whole("steps", args.steps, 1, MAX_STEPS)
    whole("seed", args.seed, 0, MAX_SEED)
    if not (math.isfinite(args.sigma) and args.sigma >= 0):
        fail(f"--sigma must be a finite number >= 0, got {args.sigma}")
    for name in ("alpha", "gamma"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            fail(f"--{name} must be a finite number > 0, got {value}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        fail(f"--out {out}: exists and is not a folder")
    try:
        check_writable(out, "--out")
        data = Path(args.data)
        if data.exists() and not data.is_dir():
            raise SmashgError(f"--data {data}: exists and is not a folder")
        if not data.exists():
            check_writable(data, "--data")
    except SmashgError as exc:
        fail(str(exc))


def render_list(choice: str, dataset) -> list[str]:
    """The gestures to render: 'all', 'none' or a comma-separated list (hand datasets only)."""
    from .labels import matching_labels, resolve_label

    if choice == "none" or dataset.kind != "hand":
        return []
    if choice == "all":
        return list(dataset.labels)
    names, unknown = [], []
    for x in (x.strip() for x in choice.split(",") if x.strip()):
        if matching_labels(x, dataset.labels):
            names.append(resolve_label(x, dataset.labels, allow_all=False))  # the label's own spelling; ambiguous -> error
        else:
            unknown.append(x)
    if unknown:
        raise SmashgError(f"--render: unknown gesture(s) {', '.join(unknown)}; this dataset has: {', '.join(dataset.labels)}")
    return names


def render_gestures(out: Path, gestures: list[str], real: dict, synth: dict, fps: float, backend: str) -> dict:
    """Fit the built-in hand mesh to one real and one synthesised clip per gesture and render
    each side by side with its keypoints to ``out/videos/<gesture>_{real,synth}.mp4``."""
    from .hand_model import load_hand_model
    from .rendering.mesh import MeshRenderer
    from .rendering.pipeline import render_clip_video

    hand = load_hand_model("builtin")
    videos, fit_s, frames, render_s = [], 0.0, 0, 0.0
    with MeshRenderer((640, 480), backend=backend) as renderer:
        for g in gestures:
            for kind, (keypoints, mask) in (("real", real[g]), ("synth", synth[g])):
                path = out / "videos" / f"{g}_{kind}.mp4"
                res = render_clip_video(keypoints, mask, path, fps=fps, hand=hand, renderer=renderer,
                                        title=f"{g} ({'real' if kind == 'real' else 'synthesised'})")
                videos.append(path)
                fit_s, frames, render_s = fit_s + res.fit_seconds, frames + res.n_frames, render_s + res.render_seconds
        name = renderer.backend
    return {"videos": [str(v) for v in videos], "backend": name, "frames": frames,
            "fit_ms_per_frame": 1000 * fit_s / max(frames, 1), "render_fps": frames / max(render_s, 1e-9)}


def synthesis_checks(dataset, models, syn, train_idx) -> dict:
    """Is every synthesis a hand, and its gesture? Hand validity of the real start clips and
    of the syntheses (:mod:`smashg_torch.analysis.validity`), and the share of syntheses the
    recogniser assigns to the gesture they were made for."""
    from .analysis import validity as V
    from .data.dataset import Clip

    starts, per_gesture, rows, hits = [], {}, [], []
    gesture_models = {g: models[g] for g in dataset.labels}
    for g in dataset.labels:
        clips = [dataset.clips[i] for i in train_idx if dataset.clips[i].label == g]
        starts += clips
        by_name = {c.name: c.keypoints[c.mask] for c in clips}
        mine = [V.trajectory_validity(kp, models[g], syn[g].z[i], ref=by_name[syn[g].starts[i]])
                for i, kp in enumerate(syn[g].keypoints)]  # one IK fit per synthesis
        per_gesture[g] = V.summarise(mine)
        rows += mine
        for i, kp in enumerate(syn[g].keypoints):
            clip = Clip(f"{g}_syn_{i}", g, np.ones(len(kp), bool), keypoints=kp, fps=dataset.clips[0].fps)
            hits.append(recognise(gesture_models, clip)[0] == g)
    real = V.real_clips_validity(starts)
    synth = V.summarise(rows)
    return {"real": real, "synthesis": synth, "compare": V.compare(synth, real),
            "synthesis_recognised": float(np.mean(hits)), "per_gesture": per_gesture}


def _stage(bar, text):
    bar.set_description(text)
    bar.update(1)


@user_errors
def run(args) -> dict:
    t_start = time.perf_counter()
    out = Path(args.out)
    bar = tqdm(total=8, bar_format="{desc:<38} {bar:20} {n_fmt}/{total_fmt} [{elapsed}]")
    try:
        return _run(args, bar, out, t_start)
    finally:
        bar.close()  # ends the bar's line, so an error message starts on a line of its own


def _run(args, bar, out: Path, t_start: float) -> dict:
    bar.set_description("loading data")
    dataset = open_dataset(args.data, generate=True, seed=args.seed, log=lambda m: tqdm.write(m))
    spec = FeatureSpec() if dataset.kind == "hand" else None
    train_idx, test_idx = split_holdout(dataset, args.holdout)
    render = render_list(args.render, dataset)
    _stage(bar, "training kernel ridge models")
    gestures = list(dataset.labels) + [ALL]
    models = fit_models(dataset, gestures, "krr", {"alpha": args.alpha, "gamma": args.gamma}, spec, train_idx)
    for g, m in models.items():
        m.save(out / "checkpoints" / g / "krr")

    _stage(bar, "synthesising")
    states = dataset_states(dataset, spec)
    std = models[ALL].standardizer
    z_all = [std.transform(s) for s in states]
    syn = {}
    for g in dataset.labels:
        starts = [dataset.clips[i] for i in train_idx if dataset.clips[i].label == g]
        syn[g] = synthesize(models[g], starts, n=args.n_synth, sigma=args.sigma, steps=args.steps, seed=args.seed)
        save_dataset(syn[g].to_dataset(fps=dataset.clips[0].fps, model_name="krr"), out / "synthesis" / g, overwrite=True)

    _stage(bar, "plotting vector fields (Fig. 3)")
    frames_by_label = {g: np.concatenate([z_all[i] for i in train_idx if dataset.clips[i].label == g]) for g in dataset.labels}
    pca = plots.fit_plane(np.concatenate(list(frames_by_label.values())))
    figures = [plots.plot_vector_fields({g: models[g] for g in dataset.labels}, pca, frames_by_label, out / "fig3_vector_fields.png")]

    _stage(bar, "plotting synthesis and speeds (Figs. 4-5)")
    names = spec.names() if spec else [f"x{i}" for i in range(dataset.dim)]
    for g in dataset.labels:
        train_z = [z_all[i] for i in train_idx if dataset.clips[i].label == g]
        figures.append(plots.plot_synthesis(models[g], syn[g].z, pca, frames_by_label, train_z, names, out / f"fig4_synthesis_{g}.png",
                                            keypoints=syn[g].keypoints))
        z0 = train_z[0][first_valid(train_z[0])]
        top = int(np.argmax(np.nanstd(np.concatenate(train_z), axis=0)))
        figures.append(plots.plot_speeds(models[g], z0, pca, frames_by_label, out / f"fig5_speeds_{g}.png",
                                         steps=args.steps, feature=top, feature_name=names[top]))
    if spec is not None:
        real, fake = {}, {}
        for g in dataset.labels:
            clip = next(dataset.clips[i] for i in test_idx + train_idx if dataset.clips[i].label == g)
            valid = clip.keypoints[clip.mask]
            real[g] = valid[[0, -1]]
            z = std.transform(states[dataset.clips.index(clip)])
            t0 = first_valid(z)
            traj = rollout(models[g], z[t0][None], steps=len(z) - 1 - t0)[0]
            from .features import states_to_keypoints

            fake[g] = states_to_keypoints(std.inverse(traj[[0, -1]]), spec)
        figures.append(plots.plot_end_poses(real, fake, out / "end_poses.png"))

    _stage(bar, "evaluating held-out clips")
    per_gesture = {}
    for g in dataset.labels:
        held = [dataset.clips[i] for i in test_idx if dataset.clips[i].label == g]
        if not held:
            continue
        rows = [clip_metrics(models[g], c) for c in held]
        per_gesture[g] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]} | {"clips": len(held)}
    held_all = [dataset.clips[i] for i in test_idx]
    recog = [(c.label, recognise({g: models[g] for g in dataset.labels}, c)[0]) for c in held_all]
    accuracy = float(np.mean([a == b for a, b in recog])) if recog else float("nan")
    validity = synthesis_checks(dataset, models, syn, train_idx) if spec is not None else None

    _stage(bar, f"rendering {2 * len(render)} videos" if render else "rendering skipped")
    rendering = None
    if render:
        real_clips = {g: next(dataset.clips[i] for i in test_idx + train_idx if dataset.clips[i].label == g) for g in render}
        rendering = render_gestures(out, render, {g: (c.keypoints, c.mask) for g, c in real_clips.items()},
                                    {g: (syn[g].keypoints[0], np.ones(len(syn[g].keypoints[0]), bool)) for g in render},
                                    fps=dataset.clips[0].fps, backend=args.render_backend)

    _stage(bar, "writing summary")
    wall = time.perf_counter() - t_start
    unit = "mm" if spec else "units"
    metrics = {
        "version": __version__,
        "dataset": str(dataset.root),
        "model": {"name": "krr", "alpha": args.alpha, "gamma": args.gamma, "kernel": "rbf", "target": "residual"},
        "units": unit,
        "holdout_per_gesture": args.holdout,
        "per_gesture": per_gesture,
        "mean": {k: float(np.mean([v[k] for v in per_gesture.values()])) for k in next(iter(per_gesture.values())) if k != "clips"} if per_gesture else {},
        "recognition": {"accuracy": accuracy, "clips": len(recog), "pairs": recog},
        "validity": validity,
        "rendering": rendering,
        "wall_seconds": wall,
        "machine": f"{platform.machine()}, {platform.python_version()}",
    }
    atomic_write(out / "metrics.json", lambda tmp: Path(tmp).write_text(json.dumps(metrics, indent=1)))
    atomic_write(out / "summary.md", lambda tmp: Path(tmp).write_text(summary_markdown(metrics, figures, out)))
    _stage(bar, f"done in {wall:.1f} s")
    bar.close()
    print(f"\nwrote {out}/summary.md, metrics.json and {len(figures)} figures")
    print(metrics_table(metrics))
    return metrics


COLUMNS = {"one_step": "one-step", "one_step_static": "no-motion baseline", "one_step_clean": "one-step vs clean",
           "noise_floor": "noise floor", "rollout": "rollout", "final": "final pose", "dtw": "DTW"}


def metrics_table(metrics: dict) -> str:
    u = metrics["units"]
    rows = list(metrics["per_gesture"].items()) + ([("**mean**", metrics["mean"])] if metrics["mean"] else [])
    keys = [k for k in COLUMNS if rows and k in rows[0][1]]
    lines = ["| gesture | " + " | ".join(f"{COLUMNS[k]} ({u})" for k in keys) + " |", "|---|" + "---:|" * len(keys)]
    for g, m in rows:
        lines.append(f"| {g} | " + " | ".join(f"{m[k]:.2f}" for k in keys) + " |")
    return "\n".join(lines)


def validity_markdown(v: dict | None) -> str:
    if not v:
        return ""
    from .analysis.validity import markdown_table

    return f"""
## Are the syntheses hands?

Hand validity of the real clips the syntheses start from and of the syntheses (palm rigidity
and bone-length change against the start clip, in mm; the hand mesh fitted by IK with a soft
joint-limit penalty: mean violation, share of frames more than 10 deg outside, residual;
largest `encode(decode(z))` mismatch in standardised units):

{markdown_table({"real clips": v["real"], "syntheses": v["synthesis"]})}

The recogniser assigns {100 * v["synthesis_recognised"]:.0f}% of the syntheses to the gesture they were made for.
"""


def summary_markdown(metrics: dict, figures: list[Path], out: Path) -> str:
    r = metrics["recognition"]
    figs = "\n".join(f"- [{p.name}]({p.name})" for p in figures)
    rend = metrics.get("rendering")
    if rend:
        figs += "\n\n## Videos\n\nThe built-in hand mesh fitted by batched inverse kinematics "
        figs += f"({rend['fit_ms_per_frame']:.1f} ms per frame) and rendered with {rend['backend']} "
        figs += f"({rend['render_fps']:.0f} frames/s, encoding included), beside the input keypoints:\n\n"
        figs += "\n".join(f"- [{Path(v).name}](videos/{Path(v).name})" for v in rend["videos"])
    return f"""# smashg-torch demo

Dataset `{metrics['dataset']}`, model: kernel ridge regression (alpha {metrics['model']['alpha']},
RBF gamma {metrics['model']['gamma']}) of `y[t+1] - y[t]` on standardised features, one model per
gesture plus one for all. {metrics['holdout_per_gesture']} clips per gesture held out.
Wall time {metrics['wall_seconds']:.1f} s on {metrics['machine']}.

## Held-out errors

Mean per-joint distance of wrist-centred keypoints. *one-step*: predicting each next frame
from the true current one (*no-motion baseline*: predicting no change; *vs clean*: the same
prediction against the generator's noise-free next frame, and *noise floor*: the measured next
frame against that, i.e. the jitter no model can predict). *rollout*: from the
held-out clip's own first frame, stepping the model as many frames as the clip has, compared
at matching times; *final pose*: at the last frame; *DTW*: after dynamic time warping.

{metrics_table(metrics)}

Recognition (each held-out clip assigned to the gesture model with the lowest one-step
error): {r['accuracy'] * 100:.0f}% of {r['clips']} clips.
{validity_markdown(metrics.get("validity"))}
## Figures

{figs}
"""


def main(argv=None):
    run(parse_args(argv))


if __name__ == "__main__":
    main()
