"""The closed loop on appearance the models never saw: render, then `live --source VIDEO`.

    python experiments/closed_loop.py                          (the shipped checkpoints, 3 clips per gesture)
    python experiments/closed_loop.py --checkpoints checkpoints --clips 3 --out runs/closed_loop

Each clip is a built-in gesture with a generator seed the shipped data never used (``--seed``,
default 1) rendered as a 640x480 video under an appearance of the ``HELD_OUT`` set of
``smashg_torch/data/camera.py`` (skin tones, backgrounds, lighting, hand sizes, camera
distances and angles kept out of the shipped data; left and right hands), and then streamed
through exactly what ``python -m smashg_torch.live --source VIDEO`` runs: the shipped pose
network with tracking, the live recogniser, no skeleton adapter. A clip is decided correctly
when live's first decision is its gesture; "at" is the decision frame over the clip's frames.
Prints two markdown tables (per gesture and overall; per appearance setting: background,
lighting, skin, camera distance) and writes ``OUT/closed_loop.json``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


def parse_args(argv=None):
    from smashg_torch import DEFAULT_MODEL
    from smashg_torch.cli import ArgumentParser

    p = ArgumentParser(prog="python experiments/closed_loop.py", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoints", default="checkpoints",
                   help="checkpoint folder as live's --models (default: checkpoints, or the shipped ones if it holds none)")
    p.add_argument("--model", default=DEFAULT_MODEL, help=f"model of each gesture (default: {DEFAULT_MODEL})")
    p.add_argument("--clips", type=int, default=3, help="clips per gesture (default: 3)")
    p.add_argument("--seed", type=int, default=1, help="generator seed of the motions (default: 1; the shipped data used 0)")
    p.add_argument("--out", default="runs/closed_loop", help="folder for the videos and closed_loop.json")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    from smashg_torch import GESTURES
    from smashg_torch.analysis.live import LiveSettings, load_gesture_models, run_live
    from smashg_torch.data.camera import HELD_OUT, VIDEO_SIZE, appearance_for, builtin_clip, render_video
    from smashg_torch.pose.backend import make_backend
    from smashg_torch.rendering.mesh import MeshRenderer

    t0 = time.perf_counter()
    out = Path(args.out)
    (out / "videos").mkdir(parents=True, exist_ok=True)
    models = load_gesture_models(args.checkpoints, args.model)
    settings = LiveSettings(model_fps=next(iter(models.values())).info.get("fps", 15.0) or 15.0).check()
    estimator = make_backend("mediapipe", tracking=True, device="cpu", threads=1)  # live's default backend, "onnx"
    renderer = MeshRenderer(VIDEO_SIZE)
    rows = []
    try:
        for g in GESTURES:
            for i in range(args.clips):
                clip = builtin_clip(g, i, args.seed)
                look = appearance_for(g, i, args.seed, HELD_OUT)
                path = out / "videos" / f"{clip.name}.mp4"
                render_video(clip, look, path, renderer=renderer)
                report = run_live(str(path), estimator, models, settings)
                first = report.decisions[0] if report.decisions else None
                rows.append({"clip": clip.name, "gesture": g, "appearance": look.to_dict(), "frames": len(clip),
                             "decided": first[0] if first else None, "decision_frame": first[2] if first else None,
                             "at": (first[2] + 1) / len(clip) if first else None,
                             "hand_found": float(np.mean([u.hand for u in report.updates])) if report.updates else 0.0,
                             "onset": next((u.onset for u in report.updates if u.onset is not None), None)})
                print(f"{clip.name}: {look.hand} {look.skin} {look.background} {look.lighting} -> "
                      f"{rows[-1]['decided']} at {rows[-1]['at'] if first else '-'} (hand in {rows[-1]['hand_found']:.0%} of the frames, "
                      f"onset {rows[-1]['onset']})", file=sys.stderr, flush=True)
    finally:
        renderer.close()
        if hasattr(estimator, "close"):
            estimator.close()

    def summary(sel):
        right = [r for r in sel if r["decided"] == r["gesture"]]
        at = [r["at"] for r in right]
        return len(right), len(sel), float(np.mean(at)) if at else float("nan")

    def found(sel):
        return float(np.mean([r["hand_found"] for r in sel]))

    def wrong(sel):
        return sum(r["decided"] not in (None, r["gesture"]) for r in sel)

    print("\n| gesture | decided correctly | at (share of the clip, mean) | wrong decisions | hand found (frames) |\n|---|---:|---:|---:|---:|")
    for g in GESTURES:
        sel = [r for r in rows if r["gesture"] == g]
        k, n, at = summary(sel)
        print(f"| {g} | {k}/{n} | {at:.2f} | {wrong(sel)} | {found(sel):.0%} |")
    k, n, at = summary(rows)
    print(f"| **all** | **{k}/{n} ({100 * k / n:.0f}%)** | **{at:.2f}** | {wrong(rows)} | {found(rows):.0%} |")
    print("\n| setting | clips | decided correctly | hand found (frames) |\n|---|---:|---:|---:|")
    for factor in ("background", "lighting", "skin", "distance"):
        for value in sorted({r["appearance"][factor] for r in rows}, key=str):
            sel = [r for r in rows if r["appearance"][factor] == value]
            print(f"| {factor} {value} | {len(sel)} | {summary(sel)[0]}/{len(sel)} | {found(sel):.0%} |")
    (out / "closed_loop.json").write_text(json.dumps({"checkpoints": args.checkpoints, "model": args.model, "seed": args.seed,
                                                      "rows": rows, "correct": k, "clips": n, "mean_at": at}, indent=1))
    print(f"\n{n} held-out-appearance clips, {time.perf_counter() - t0:.0f} s; wrote {out}/closed_loop.json", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
