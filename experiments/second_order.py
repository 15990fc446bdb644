"""First- vs second-order state: the built-in gestures (leaderboard-style) and the LASA development shapes.

    python experiments/second_order.py                                   (krr; 3 folds built-in, 3 folds LASA)
    python experiments/second_order.py --models krr,rff --folds 3 --lasa-folds 7 --out runs/second_order
    python experiments/second_order.py --skip-lasa                       (the built-in part only)

Order 1 learns ``x[t+1] = x[t] + f(x[t])`` on the features (the study); order 2 learns the state
``(x, v)``, ``v[t] = x[t+1] - x[t]``, as a second-order field (``dx/dt = v``, the model's velocity
half learns the next velocity: ``state.velocity_target=auto``; see
``smashg_torch.dynamics.second_order``). Both are fitted and scored by the same library calls.

(a) Built-in data: ``smashg_torch.evaluate``'s cross-validation (``analysis.crossval.evaluate_config``
with ``state.order=1`` / ``2``, ``--folds`` folds), one row per model and order: rollout DTW and
per-frame rollout error from each held-out clip's first frame, the final pose, the k-step error,
recognition accuracy (best-explaining model), the rollouts' jitter and the real held-out clips'
(RMS second difference of the wrist-centred keypoints, mm per frame^2; the generator's noise-free
keypoints give the clean clips' jitter). The one-step error is left out: a second-order state
already holds the next frame, so the two orders' one-step errors do not measure the same thing.
The same rows for two variants of the built-in clips (``--no-clean`` skips them): ``one-euro``,
the measured keypoints through the one-euro filter of ``extract --filter one-euro`` (its
defaults), and ``noise-free``, the generator's keypoints before its estimator-like noise; each
variant is both the training data and the truth its rollouts are scored against.

(b) LASA development shapes (never the held-out ones): per shape and order, demos split into
``--lasa-folds`` folds (demo j -> fold j mod folds), a model fitted on the other folds' demos
(``dynamics.fitting.fit_models``, the standardiser per shape, as ``experiments/lasa_benchmark.py``
does), rolled out from each held-out demo's first frame (order 2: its first two) as many
steps as the demo has (``analysis.evaluation.first_frame_rollout``), DTW against the demo in mm
per step (``analysis.evaluation.dtw_distance``); mean and median over the 20 shapes, diverged
rollouts counted as infinite.

Prints both tables and writes ``summary.md`` and ``results.json`` to ``--out`` (and the
evaluate reports to ``--out/builtin_<model>_o<order>/``).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from smashg_torch.cli import ArgumentParser  # noqa: E402
from smashg_torch.errors import SmashgError  # noqa: E402
from smashg_torch.fileio import atomic_write, write_json  # noqa: E402


def parse_args(argv=None):
    p = ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", default="krr", help="comma-separated models (default: krr)")
    p.add_argument("--folds", type=int, default=3, help="folds on the built-in data (default: 3)")
    p.add_argument("--lasa-folds", type=int, default=3, help="folds per LASA shape, 2..7 (default: 3)")
    p.add_argument("--data", default="data/builtin", help="the built-in data folder (made if absent)")
    p.add_argument("--out", default="runs/second_order", help="output folder (default: runs/second_order)")
    p.add_argument("--skip-lasa", action="store_true", help="only the built-in comparison")
    p.add_argument("--skip-builtin", action="store_true", help="only the LASA comparison")
    p.add_argument("--no-clean", action="store_true", help="skip the built-in clips' filtered and noise-free keypoints")
    return p.parse_args(argv)


def jitter(clips) -> float:
    """RMS over valid interior frames and joints of |k[t+1] - 2 k[t] + k[t-1]| (wrist-centred, mm)."""
    sq = []
    for c in clips:
        k = 1000.0 * (c.keypoints - c.keypoints[:, :1])
        ok = c.mask & np.isfinite(k).reshape(len(k), -1).all(axis=1)
        inner = ok[:-2] & ok[1:-1] & ok[2:]
        d2 = (k[2:] - 2 * k[1:-1] + k[:-2])[inner]
        sq.append((np.linalg.norm(d2, axis=-1) ** 2).ravel())
    sq = np.concatenate(sq) if sq else np.array([np.nan])
    return float(np.sqrt(sq.mean()))


def variant(data: str, out: Path, kind: str) -> Path:
    """The built-in clips as a dataset under ``out``: ``noise-free`` -- the generator's noise-free
    keypoints (no drops); ``one-euro`` -- the measured keypoints through the one-euro filter that
    ``extract --filter one-euro`` applies (its defaults, restarting at every gap)."""
    from smashg_torch.data import Clip, Dataset, load_dataset, save_dataset
    from smashg_torch.pose.filters import filter_segments

    real = load_dataset(data)
    clips = []
    for c in real.clips:
        if kind == "noise-free":
            kp, mask = c.extra["keypoints_clean"], np.ones(len(c), bool)
        else:
            kp, mask = filter_segments(c.keypoints, c.mask, np.arange(len(c)) / c.fps), c.mask
        clips.append(Clip(c.name, c.label, mask, keypoints=kp, fps=c.fps, handedness=c.handedness,
                          extra={"keypoints_clean": c.extra["keypoints_clean"]}))
    return save_dataset(Dataset(clips, list(real.labels), description=f"built-in gestures, {kind} keypoints"),
                        out / f"builtin_{kind}", overwrite=True)


def builtin_rows(models: list[str], folds: int, data: str, out: Path, clean: bool = True) -> list[dict]:
    from smashg_torch.analysis.crossval import evaluate_config
    from smashg_torch.config import compose
    from smashg_torch.data import Clip, load_dataset
    from smashg_torch.data.builtin import open_dataset

    open_dataset(data, True, 9, 0)  # made if absent, as evaluate would
    sets = [("measured", data)] + ([(k, str(variant(data, out, k))) for k in ("one-euro", "noise-free")] if clean else [])
    rows = []
    for (kind, path), name, order in ((d, m, o) for d in sets for m in models for o in (1, 2)):
        t0 = time.perf_counter()
        folder = out / f"builtin_{kind}_{name}_o{order}"
        cfg = compose("evaluate", [f"model={name}", f"folds={folds}", f"state.order={order}", f"data.path={path}",
                                   "data.generate=false", f"out={folder}", "validity=false", "progress=false",
                                   "trainer.progress=false"])
        result = evaluate_config(cfg)[0]
        o = result["overall"]
        made = load_dataset(folder / "rollouts").clips
        real = load_dataset(path)
        held = [real.clips[[c.name for c in real.clips].index(m.name)] for m in made]
        truth = [Clip(c.name, c.label, c.mask, keypoints=c.extra["keypoints_clean"]) for c in held
                 if c.extra.get("keypoints_clean") is not None]
        rows.append({"data": kind, "model": name, "order": order, "dtw": o.get("dtw"), "rollout": o.get("rollout"), "final": o.get("final"),
                     "k_step": o.get("k_step"), "k": result["k"], "recognition": result["recognition"]["accuracy"],
                     "diverged": o.get("diverged"), "jitter": jitter(made), "jitter_real": jitter(held),
                     "jitter_clean": jitter(truth) if truth else None, "folds": result["folds"],
                     "seconds": time.perf_counter() - t0})
        print(f"built-in ({kind}) {name} order {order}: DTW {rows[-1]['dtw']:.2f} mm, recognition {rows[-1]['recognition']:.0%} "
              f"({rows[-1]['seconds']:.0f} s)", file=sys.stderr)
    return rows


FIGURE_SHAPES = ("CShape", "GShape", "Multi_Models_2", "Snake")


def lasa_rows(models: list[str], folds: int, paths: dict | None = None) -> tuple[list[dict], dict]:
    """``paths``: filled with {(shape, order): (demos, held-out demo, its rollout)} for the
    first model's fold-0 rollouts of :data:`FIGURE_SHAPES`."""
    from tqdm.auto import tqdm

    from smashg_torch.analysis.evaluation import dtw_distance, first_frame_rollout
    from smashg_torch.config import compose
    from smashg_torch.data.dataset import Dataset
    from smashg_torch.data.lasa import load_lasa, resolve_shapes
    from smashg_torch.dynamics.fitting import fit_models
    from omegaconf import OmegaConf

    shapes = resolve_shapes("dev")
    data = load_lasa(shapes)
    rows, per_shape = [], {}
    for name in models:
        cfg = compose("evaluate", [f"model={name}", "trainer.progress=false"])
        params = OmegaConf.to_container(cfg.model.params, resolve=True) if cfg.model.get("params") is not None else {}
        trainer = OmegaConf.to_container(cfg.trainer, resolve=True)
        for order in (1, 2):
            t0 = time.perf_counter()
            errors = {}
            for shape in tqdm(shapes, desc=f"LASA {name} order {order}", unit="shape", file=sys.stderr, disable=None):
                ds = Dataset(clips=data.by_label(shape), labels=[shape])
                n, errs = len(ds.clips), [np.nan] * len(ds.clips)
                for fold in range(folds):
                    test = [j for j in range(n) if j % folds == fold]
                    model = fit_models(ds, [shape], name, params, spec=None, train_idx=[j for j in range(n) if j % folds != fold],
                                       trainer=trainer, order=order)[shape]
                    for j in test:
                        clip = ds.clips[j]
                        with np.errstate(all="ignore"):
                            t_first, traj = first_frame_rollout(model, clip)
                            path = model.positions(model.standardizer.inverse(traj))
                            errs[j] = dtw_distance(path, clip.states[t_first:]) if np.isfinite(path).all() else np.inf
                        if paths is not None and name == models[0] and shape in FIGURE_SHAPES and j == test[0] and fold == 0:
                            paths[(shape, order)] = ([c.states for c in ds.clips], clip.states, path)
                errors[shape] = [float(e) if np.isfinite(e) else float("inf") for e in errs]
            means = np.array([np.mean(v) for v in errors.values()])
            rows.append({"model": name, "order": order, "mean": float(np.mean(means)), "median": float(np.median(means)),
                         "diverged": int(sum(np.isinf(v).sum() for v in map(np.array, errors.values()))),
                         "better_shapes": None, "seconds": time.perf_counter() - t0})
            per_shape[f"{name}_o{order}"] = errors
        a, b = per_shape[f"{name}_o1"], per_shape[f"{name}_o2"]
        rows[-1]["better_shapes"] = int(sum(np.mean(b[s]) < np.mean(a[s]) for s in shapes))
    return rows, per_shape


def draw_lasa(paths: dict, model: str, path: Path) -> Path:
    """Demos (grey), the held-out demo (black) and its rollouts of order 1 (blue) and 2 (red), per shape."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shapes = [s for s in FIGURE_SHAPES if (s, 1) in paths and (s, 2) in paths]
    fig, axes = plt.subplots(1, len(shapes), figsize=(3.6 * len(shapes), 3.6), squeeze=False)
    for ax, shape in zip(axes[0], shapes):
        demos, held, _ = paths[(shape, 1)]
        for d in demos:
            ax.plot(d[:, 0], d[:, 1], color="0.8", lw=1)
        ax.plot(held[:, 0], held[:, 1], color="k", lw=1.5, label="held-out demo")
        for order, colour in ((1, "tab:blue"), (2, "tab:red")):
            p = paths[(shape, order)][2]
            ax.plot(p[:, 0], p[:, 1], color=colour, lw=1.5, label=f"order {order} rollout")
        ax.plot(held[0, 0], held[0, 1], "ko", ms=4)
        ax.set_title(shape, fontsize=10)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle(f"LASA (development shapes): {model} rollouts from a held-out demo's start, mm", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return path


def _f(v, fmt="{:.2f}"):
    return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else fmt.format(v)


def builtin_table(rows: list[dict]) -> str:
    k = rows[0]["k"] if rows else 5
    lines = ["| keypoints | model | order | rollout DTW (mm) | rollout (mm) | final pose (mm) | "
             f"{k}-step (mm) | recognition | jitter (mm/frame^2) | diverged |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['data']} | {r['model']} | {r['order']} | {_f(r['dtw'])} | {_f(r['rollout'])} | {_f(r['final'])} | {_f(r['k_step'])} | "
                     f"{_f(r['recognition'], '{:.0%}')} | {_f(r['jitter'])} | {r['diverged']} |")
    if rows:
        real = {r["data"]: r["jitter_real"] for r in rows}
        lines.append("\nReal held-out clips' jitter (mm/frame^2): " + ", ".join(f"{k} {_f(v)}" for k, v in real.items())
                     + f"; {rows[0]['folds']} folds.")
    return "\n".join(lines)


def lasa_table(rows: list[dict], folds: int) -> str:
    lines = ["| model | order | DTW mean (mm/step) | DTW median | diverged demos | shapes where order 2 is better |",
             "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        better = "" if r["better_shapes"] is None else f"{r['better_shapes']} / 20"
        lines.append(f"| {r['model']} | {r['order']} | {_f(r['mean'])} | {_f(r['median'])} | {r['diverged']} | {better} |")
    lines.append(f"\nLASA: the 20 development shapes, {folds} folds per shape, held-out demos.")
    return "\n".join(lines)


def main(argv=None) -> int:
    import torch

    torch.set_num_threads(1)
    args = parse_args(argv)
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    if not models:
        print("error: --models is empty", file=sys.stderr)
        return 2
    if args.folds < 2 or not 2 <= args.lasa_folds <= 7:
        print("error: --folds must be >= 2 and --lasa-folds between 2 and 7", file=sys.stderr)
        return 2
    out = Path(args.out)
    t0 = time.perf_counter()
    results, text = {"command": " ".join(sys.argv)}, []
    try:
        if not args.skip_builtin:
            results["builtin"] = builtin_rows(models, args.folds, args.data, out, clean=not args.no_clean)
            text.append("## Built-in gestures\n\n" + builtin_table(results["builtin"]))
        if not args.skip_lasa:
            paths = {}
            results["lasa"], results["lasa_per_shape"] = lasa_rows(models, args.lasa_folds, paths)
            text.append("## LASA development shapes\n\n" + lasa_table(results["lasa"], args.lasa_folds))
            if paths:
                text.append(f"Figure: {draw_lasa(paths, models[0], out / 'lasa_second_order.png')}")
    except SmashgError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    results["seconds"] = time.perf_counter() - t0
    summary = "\n\n".join(text) + f"\n\n({results['seconds']:.0f} s)\n"
    print(summary)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "summary.md", lambda tmp: Path(tmp).write_text(summary))
    write_json(out / "results.json", results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
