"""The demo's end-to-end job on the built-in data: make data, train, synthesise, plot, evaluate, render.

In: a dataset folder (the built-in synthetic gestures are made there if absent) and the demo's
settings (held-out clips per gesture, syntheses, steps, start noise, kernel ridge alpha and
gamma, seed, gestures to render). Out, in the output folder: checkpoints/, real/ (the real
clips, in the dataset format), synthesis/ (trajectories in the dataset format), the study's figures (fig3_vector_fields.png,
fig4_synthesis_<gesture>.png, fig5_speeds_<gesture>.png, end_poses.png), videos/ (one real
and one synthesised clip per rendered gesture), metrics.json and summary.md; a progress bar
on stderr while it runs.
"""
from __future__ import annotations

import platform
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from . import DEFAULT_MODEL, __version__
from .analysis import plots
from .analysis.evaluation import clip_metrics
from .analysis.recognition import recognise
from .data.builtin import open_dataset
from .data.dataset import Dataset, save_dataset
from .dynamics.fitting import fit_models
from .errors import SmashgError
from .features import FeatureSpec, dataset_states, split_holdout, states_to_keypoints
from .fileio import atomic_write, write_json
from .labels import ALL
from .synthesis import first_valid, rollout, synthesize


def run_demo(out, data="data/builtin", holdout: int = 2, n_synth: int = 5, steps: int = 30, sigma: float = 0.1,
             alpha: float = 0.1, gamma: float = 0.01, seed: int = 0, render: str = "all",
             render_backend: str = "auto", default_model: bool = True) -> tuple[dict, list[Path]]:
    """Run the demo into folder ``out`` (see the module docstring; the settings are those of
    ``python -m smashg_torch.demo``, already checked); returns the metrics (what metrics.json
    holds) and the figures written."""
    t_start = time.perf_counter()
    out = Path(out)
    bar = tqdm(total=9, bar_format="{desc:<38} {bar:20} {n_fmt}/{total_fmt} [{elapsed}]")
    try:
        return _run(out, data, holdout, n_synth, steps, sigma, alpha, gamma, seed, render, render_backend, bar, t_start,
                    default_model)
    finally:
        bar.close()  # ends the bar's line, so an error message starts on a line of its own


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


def default_model_checks(dataset, spec, train_idx, test_idx, out: Path, seed: int = 0) -> dict:
    """The default model (:data:`~smashg_torch.DEFAULT_MODEL`) beside kernel ridge on the same
    split: held-out recognition (by likelihood), whether rollouts three times a held-out clip's
    length end within the real end poses' spread, and far starts (3 standardised units from
    the end in every feature) after 200 Euler steps of delta 1 -- against krr's."""
    from .analysis.evaluation import end_states, settling
    from .analysis.recognition import recognise_by
    from .dynamics import integrate

    from .options import resolve_jobs

    flows = fit_models(dataset, list(dataset.labels), DEFAULT_MODEL, None, spec, train_idx, trainer={"progress": False},
                       workers=resolve_jobs("auto", len(dataset.labels)))
    krr = fit_models(dataset, list(dataset.labels), "krr", None, spec, train_idx)
    for g, m in flows.items():
        m.save(out / "checkpoints" / g / DEFAULT_MODEL)
    held = [dataset.clips[i] for i in test_idx]
    rng = np.random.default_rng(seed)
    result = {"model": DEFAULT_MODEL}
    for name, models in ((DEFAULT_MODEL, flows), ("krr", krr)):
        method = "likelihood" if name == DEFAULT_MODEL else "one_step"
        hits = [recognise_by(models, c, method)[0] == c.label for c in held]
        settled, far = [], []
        for g, m in models.items():
            train = [dataset.clips[i] for i in train_idx if dataset.clips[i].label == g]
            ends = end_states(m, train)
            for c in held:
                if c.label == g:
                    s = settling(m, c, ends)
                    settled.append(s["end_long"] <= s["end_spread"])
            end = ends.mean(axis=0)
            radius = float(np.linalg.norm(ends - end, axis=1).max())
            z0 = m.standardizer.pin(end + 3.0 * rng.normal(size=(20, m.dim)))
            with np.errstate(all="ignore"):
                z = integrate(m.field(), z0, steps=200, delta=1.0, solver="euler").numpy()[:, -1]
            far += list(np.nan_to_num(np.linalg.norm(z - end, axis=1), nan=np.inf) <= radius)
        result[name] = {"recognition": float(np.mean(hits)) if hits else float("nan"), "clips": len(held),
                        "settled_3x": float(np.mean(settled)) if settled else float("nan"),
                        "far_starts_settled": float(np.mean(far))}
    return result


def warm_viewer(out: Path) -> None:
    """Fit and cache (beside the clips) the meshes of the two clips ``python -m smashg_torch.view
    OUT`` opens with, so that its page shows a hand at once: a second or so here."""
    from .viewer import Meshes, build_catalog

    meshes = Meshes(log=lambda line: None)
    for entry in build_catalog([out]).first_pair():
        meshes.mesh(entry)


def _stage(bar, text):
    bar.set_description(text)
    bar.update(1)


def _run(out: Path, data, holdout, n_synth, steps, sigma, alpha, gamma, seed, render_choice, backend, bar, t_start,
         with_default: bool = True):
    bar.set_description("loading data")
    dataset = open_dataset(data, generate=True, seed=seed, log=lambda m: tqdm.write(m))
    spec = FeatureSpec() if dataset.kind == "hand" else None
    train_idx, test_idx = split_holdout(dataset, holdout)
    render = render_list(render_choice, dataset)
    _stage(bar, "training kernel ridge models")
    gestures = list(dataset.labels) + [ALL]
    models = fit_models(dataset, gestures, "krr", {"alpha": alpha, "gamma": gamma}, spec, train_idx)
    for g, m in models.items():
        m.save(out / "checkpoints" / g / "krr")
    # the real clips beside their syntheses, so that the output folder is whole on its own
    # (``python -m smashg_torch.view OUT`` shows both)
    save_dataset(Dataset(list(dataset.clips), list(dataset.labels), description=f"the real clips the demo used ({dataset.description})"),
                 out / "real", overwrite=True)

    _stage(bar, "synthesising")
    states = dataset_states(dataset, spec)
    std = models[ALL].standardizer
    z_all = [std.transform(s) for s in states]
    syn = {}
    for g in dataset.labels:
        starts = [dataset.clips[i] for i in train_idx if dataset.clips[i].label == g]
        syn[g] = synthesize(models[g], starts, n=n_synth, sigma=sigma, steps=steps, seed=seed)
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
                                         steps=steps, feature=top, feature_name=names[top]))
    if spec is not None:
        real, fake = {}, {}
        for g in dataset.labels:
            clip = next(dataset.clips[i] for i in test_idx + train_idx if dataset.clips[i].label == g)
            valid = clip.keypoints[clip.mask]
            real[g] = valid[[0, -1]]
            z = std.transform(states[dataset.clips.index(clip)])
            t0 = first_valid(z)
            traj = rollout(models[g], z[t0][None], steps=len(z) - 1 - t0)[0]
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

    _stage(bar, f"the default model ({DEFAULT_MODEL})" if with_default else "the default model: skipped")
    default = default_model_checks(dataset, spec, train_idx, test_idx, out, seed) if with_default and test_idx else None

    _stage(bar, f"rendering {2 * len(render)} videos" if render else "rendering skipped")
    rendering = None
    if render:
        real_clips = {g: next(dataset.clips[i] for i in test_idx + train_idx if dataset.clips[i].label == g) for g in render}
        rendering = render_gestures(out, render, {g: (c.keypoints, c.mask) for g, c in real_clips.items()},
                                    {g: (syn[g].keypoints[0], np.ones(len(syn[g].keypoints[0]), bool)) for g in render},
                                    fps=dataset.clips[0].fps, backend=backend)

    _stage(bar, "writing summary")
    wall = time.perf_counter() - t_start
    unit = "mm" if spec else "units"
    metrics = {
        "version": __version__,
        "dataset": str(dataset.root),
        "model": {"name": "krr", "alpha": alpha, "gamma": gamma, "kernel": "rbf", "target": "residual"},
        "units": unit,
        "holdout_per_gesture": holdout,
        "per_gesture": per_gesture,
        "mean": {k: float(np.mean([v[k] for v in per_gesture.values()])) for k in next(iter(per_gesture.values())) if k != "clips"} if per_gesture else {},
        "recognition": {"accuracy": accuracy, "clips": len(recog), "pairs": recog},
        "validity": validity,
        "default_model": default,
        "rendering": rendering,
        "wall_seconds": wall,
        "machine": f"{platform.machine()}, {platform.python_version()}",
    }
    write_json(out / "metrics.json", metrics)
    atomic_write(out / "summary.md", lambda tmp: Path(tmp).write_text(summary_markdown(metrics, figures, out)))
    if spec:
        warm_viewer(out)
    _stage(bar, f"done in {wall:.1f} s")
    return metrics, figures


COLUMNS = {"one_step": "one-step", "one_step_static": "no-motion baseline", "one_step_clean": "one-step vs clean",
           "noise_floor": "noise floor", "rollout": "rollout", "final": "final pose", "dtw": "DTW"}


def metrics_table(metrics: dict) -> str:
    """Markdown table of the held-out errors: one row per gesture and their mean."""
    u = metrics["units"]
    rows = list(metrics["per_gesture"].items()) + ([("**mean**", metrics["mean"])] if metrics["mean"] else [])
    keys = [k for k in COLUMNS if rows and k in rows[0][1]]
    lines = ["| gesture | " + " | ".join(f"{COLUMNS[k]} ({u})" for k in keys) + " |", "|---|" + "---:|" * len(keys)]
    for g, m in rows:
        lines.append(f"| {g} | " + " | ".join(f"{m[k]:.2f}" for k in keys) + " |")
    return "\n".join(lines)


def validity_markdown(v: dict | None) -> str:
    """The summary's section on the syntheses' hand validity (empty for state data)."""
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


def default_markdown(d: dict | None) -> str:
    """The summary's section on the default model against kernel ridge (same split)."""
    if not d:
        return ""
    name, rows = d["model"], []
    for key, label in ((name, f"{name} (the default)"), ("krr", "krr (the study's)")):
        m = d[key]
        rows.append(f"| {label} | {100 * m['recognition']:.0f}% | {100 * m['settled_3x']:.0f}% | {100 * m['far_starts_settled']:.0f}% |")
    return f"""
## The default model

The same split, the default model ({name}: stable by construction, every start converges to the
gesture's end; recognition by likelihood) beside kernel ridge: held-out clips recognised;
rollouts three times a held-out clip's length that end within the real end poses' spread;
starts 3 standardised units from the end (20 per gesture) that are there after 200 Euler steps.

| model | recognised | 3x-length rollouts settled | far starts settled |
|---|---:|---:|---:|
{chr(10).join(rows)}
"""


def summary_markdown(metrics: dict, figures: list[Path], out: Path) -> str:
    """summary.md: the settings, the held-out errors, recognition, validity, the figures and videos."""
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
{validity_markdown(metrics.get("validity"))}{default_markdown(metrics.get("default_model"))}
## Figures

{figs}
"""
