"""The closed loop on video (issue 11, part 6): held-out built-in clips rendered as hand videos,
the shipped pose models run on them, the gestures recognised in batch and live.

    python experiments/video_roundtrip.py --per-gesture 3 --background dark --out runs/video_roundtrip

Kernel ridge (krr) gesture models are fitted on the built-in data's other clips (the last
``--per-gesture`` clips of each gesture are held out), in up to three ways (``--train-on``):
``keypoints`` -- on the built-in keypoints themselves; ``video`` -- on the keypoints the pose
models recover from the training clips' rendered videos (the estimator's own domain;
``OUT/train``); ``keypoints+adapter`` -- the ``keypoints`` models, with the held-out clips'
recovered keypoints first mapped onto the built-in skeleton by a skeleton adapter
(:mod:`smashg_torch.pose.adapter`, ``--adapter-form``, ``--adapter-ridge``) fitted on the
training clips' rendered videos only (recovered vs rendered truth, frame by frame; written to
``OUT/adapter.npz``; the form and ridge were chosen on a split of the training clips,
``experiments/skeleton_adapter.py``; ``--adapter FILE`` uses a saved one instead). ``--reuse`` keeps videos and extractions already in
``OUT`` and ``OUT/train`` when they were made with the same clips and settings. Each held-out clip is rendered (IK fit, mesh with a forearm, the
clip's camera) to ``OUT/videos``, extracted with the ONNX MediaPipe models (``OUT/extracted``)
and streamed through the live recogniser (every frame, no pacing). Prints a table per model
set (one line per clip, then the summary, markdown) and writes them to ``OUT/table.md``;
``OUT/strip.png`` shows the first held-out clip of each gesture (first, middle, last frame)
with the landmarks the pose models found; ``OUT/adapter.png`` (with the adapter) a frame of each
of them as skeletons: the truth, the pose models' keypoints and the adapter's.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

import numpy as np  # noqa: E402

from smashg_torch.analysis.roundtrip import (BACKGROUNDS, adapter_figure, aligned_error_mm, frame_pairs, holdout_clips,  # noqa: E402
                                             render_and_extract, run_roundtrip, strip_figure, table)
from smashg_torch.cli import ArgumentParser, user_errors  # noqa: E402
from smashg_torch.data.builtin import open_dataset  # noqa: E402
from smashg_torch.data.dataset import Dataset  # noqa: E402
from smashg_torch.dynamics.fitting import fit_models  # noqa: E402
from smashg_torch.features import FeatureSpec  # noqa: E402
from smashg_torch.fileio import atomic_write  # noqa: E402
from smashg_torch.pose.adapter import FORMS, fit_adapter, load_adapter  # noqa: E402

TITLES = {"keypoints": "the built-in keypoints", "video": "keypoints recovered from rendered training videos",
          "keypoints+adapter": "the built-in keypoints, the recovered held-out keypoints through the skeleton adapter "
                               "(fitted on the rendered training videos)"}


@user_errors
def main(argv=None):
    p = ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default="data/builtin", help="the built-in data (made if absent)")
    p.add_argument("--per-gesture", type=int, default=3, help="held-out clips per gesture (the last ones)")
    p.add_argument("--gestures", default=None, help="comma-separated subset of gestures to test (default: all)")
    p.add_argument("--train-on", default="keypoints,video,keypoints+adapter",
                   help="keypoints, video, keypoints+adapter (comma-separated; default: all three)")
    p.add_argument("--adapter-form", default="linear", choices=FORMS, help="the skeleton adapter's form (default: linear)")
    p.add_argument("--adapter-ridge", type=float, default=1e-3, help="its ridge toward the identity (default: 1e-3)")
    p.add_argument("--adapter", default=None, help="use this saved adapter (.npz) instead of fitting one (e.g. one fitted on another background)")
    p.add_argument("--reuse", action="store_true", help="reuse videos and extractions in OUT made with the same clips and settings")
    p.add_argument("--background", default="dark", choices=BACKGROUNDS)
    p.add_argument("--size", default="640x480", help="video size WxH")
    p.add_argument("--no-forearm", action="store_true", help="render the hand alone (no forearm), to see what the palm detector makes of it")
    p.add_argument("--out", default="runs/video_roundtrip")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    out = Path(args.out)
    ds = open_dataset(args.data)
    train, held = holdout_clips(ds, args.per_gesture)
    wanted = set(args.gestures.split(",")) if args.gestures else set(ds.labels)
    clips = [ds.clips[i] for i in held if ds.clips[i].label in wanted]
    size = tuple(int(v) for v in args.size.lower().split("x"))
    kw = dict(background=args.background, size=size, log=print)
    render_kw = dict(kw, forearm=not args.no_forearm, reuse=args.reuse)
    modes = args.train_on.split(",")
    for how in modes:
        if how not in TITLES:
            p.error(f"--train-on: unknown {how!r} ({', '.join(TITLES)})")
    sets, adapter, train_rendered = {}, None, None
    if "video" in modes or ("keypoints+adapter" in modes and not args.adapter):
        t0 = time.perf_counter()
        train_rendered = render_and_extract([ds.clips[i] for i in train], out / "train", **render_kw)
        if not train_rendered[1]:
            p.error("the pose models found no hand in any rendered training video")
        print(f"training clips rendered and extracted in {time.perf_counter() - t0:.0f} s")
    for how in modes:
        if how == "keypoints" or (how == "keypoints+adapter" and "keypoints" not in sets):
            sets["keypoints"] = fit_models(ds, ds.labels, "krr", spec=FeatureSpec(), train_idx=train)
        if how == "video":
            got = list(train_rendered[1].values())
            rec = Dataset(got, sorted({c.label for c in got}))
            sets[how] = fit_models(rec, rec.labels, "krr", spec=FeatureSpec())
        if how == "keypoints+adapter" and args.adapter:
            adapter = load_adapter(args.adapter)
            print(f"read {args.adapter}: {adapter.form}, ridge {adapter.ridge:g}, fitted on {adapter.frames} frames")
            sets[how] = sets["keypoints"]
        elif how == "keypoints+adapter":
            pred, truth = frame_pairs(train_rendered)
            adapter = fit_adapter(pred, truth, args.adapter_form, args.adapter_ridge)
            before, after = aligned_error_mm(pred, truth)[0], aligned_error_mm(adapter.apply(pred), truth)[0]
            print(f"wrote {adapter.save(out / 'adapter.npz')}: {args.adapter_form}, ridge {args.adapter_ridge:g}, "
                  f"{adapter.frames} training frames, their error {np.median(before):.1f} -> {np.median(after):.1f} mm")
            sets[how] = sets["keypoints"]
    t0 = time.perf_counter()
    rendered = render_and_extract(clips, out, **render_kw)
    firsts = list({c.label: (c.label, c.name) for c in reversed(clips)}.values())[::-1]
    print(f"wrote {strip_figure(rendered[2], rendered[1], firsts, out / 'strip.png')}")
    if adapter is not None:
        print(f"wrote {adapter_figure(rendered, adapter, firsts, out / 'adapter.png')}")
    texts = []
    for how in [m for m in TITLES if m in modes]:
        rows = run_roundtrip(clips, sets[how], out, rendered=rendered, adapter=adapter if how == "keypoints+adapter" else None, **kw)
        texts.append(f"### krr trained on {TITLES[how]}\n\n" + table(rows))
    text = (f"{len(clips)} held-out clips ({args.per_gesture} per gesture), background {args.background}, "
            f"{'no forearm, ' if args.no_forearm else ''}"
            f"{size[0]}x{size[1]}, {time.perf_counter() - t0:.0f} s\n\n" + "\n\n".join(texts))
    print("\n" + text)
    atomic_write(out / "table.md", lambda tmp: Path(tmp).write_text(text + "\n"))


if __name__ == "__main__":
    main()
