"""Choosing the skeleton adapter's form and ridge on the TRAINING clips only (issue 11, part 6).

    python experiments/skeleton_adapter.py --out runs/video_roundtrip_adapter --reuse

The built-in data's training clips (all but the last ``--per-gesture`` of each gesture, the
held-out clips of ``experiments/video_roundtrip.py``, which this never touches) are rendered
and extracted into ``OUT/train`` (``--reuse``: the videos and extraction video_roundtrip.py
made there). They are split again: the last ``--val-per-gesture`` training clips of each
gesture validate, the others fit the adapter (:mod:`smashg_torch.pose.adapter`) and the krr
gesture models (on their built-in keypoints). Per form and ridge, on the validation clips'
recovered keypoints: the keypoint error after a similarity alignment and wrist-centred (no
alignment), the bones' error in the palm frame and the palm orientation's (median |difference|
of roll, tilt, yaw), and how many validation clips the built-in-keypoint models recognise
(batch). Prints a markdown table and writes it to ``OUT/adapter_choice.md``.
"""
from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from smashg_torch.analysis.recognition import recognise  # noqa: E402
from smashg_torch.analysis.roundtrip import aligned_error_mm, frame_pairs, holdout_clips, render_and_extract  # noqa: E402
from smashg_torch.cli import ArgumentParser, user_errors  # noqa: E402
from smashg_torch.data.builtin import open_dataset  # noqa: E402
from smashg_torch.dynamics.fitting import fit_models  # noqa: E402
from smashg_torch.features import FeatureSpec, encode  # noqa: E402
from smashg_torch.fileio import atomic_write  # noqa: E402
from smashg_torch.pose.adapter import fit_adapter  # noqa: E402

CANDIDATES = [("none", None), ("offset", 0.0)] + [("joint-affine", r) for r in (0.0, 1e-2, 1e-1)] + \
             [("linear", r) for r in (0.0, 1e-4, 1e-3, 1e-2, 1e-1, 1.0)]


def errors(pred: np.ndarray, truth: np.ndarray) -> list[float]:
    aligned = float(np.median(aligned_error_mm(pred, truth)[0]))
    centred = float(np.median(1000 * np.linalg.norm((pred - pred[:, :1]) - (truth - truth[:, :1]), axis=-1).mean(-1)))
    fp, ft = encode(pred), encode(truth)
    bones = float(np.median(1000 * np.linalg.norm((fp[:, 3:] - ft[:, 3:]).reshape(-1, 20, 3), axis=-1).mean(-1)))
    roll, tilt, yaw = np.degrees(np.median(np.abs(fp[:, :3] - ft[:, :3]), axis=0))
    return [aligned, centred, bones, roll, tilt, yaw]


@user_errors
def main(argv=None):
    p = ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default="data/builtin", help="the built-in data (made if absent)")
    p.add_argument("--per-gesture", type=int, default=3, help="held-out clips per gesture (never used here)")
    p.add_argument("--val-per-gesture", type=int, default=2, help="training clips per gesture that validate")
    p.add_argument("--background", default="dark")
    p.add_argument("--size", default="640x480", help="video size WxH")
    p.add_argument("--reuse", action="store_true", help="reuse the training videos and extraction in OUT/train")
    p.add_argument("--out", default="runs/video_roundtrip")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    out = Path(args.out)
    ds = open_dataset(args.data)
    train, _ = holdout_clips(ds, args.per_gesture)
    size = tuple(int(v) for v in args.size.lower().split("x"))
    truths, extracted, videos = render_and_extract([ds.clips[i] for i in train], out / "train", background=args.background,
                                                   size=size, log=print, reuse=args.reuse)
    val = set()
    for label in ds.labels:
        names = sorted(ds.clips[i].name for i in train if ds.clips[i].label == label)
        val |= {(label, n) for n in names[-args.val_per_gesture:]}
    fit_keys = [k for k in truths if k not in val and k in extracted]
    val_keys = sorted(k for k in val if k in extracted)
    pick = lambda keys: ({k: truths[k] for k in keys}, {k: extracted[k] for k in keys}, videos)  # noqa: E731
    xf, yf = frame_pairs(pick(fit_keys))
    xv, yv = frame_pairs(pick(val_keys))
    fit_idx = [i for i in train if (ds.clips[i].label, ds.clips[i].name) in set(fit_keys)]
    models = fit_models(ds, ds.labels, "krr", spec=FeatureSpec(), train_idx=fit_idx)
    lines = [f"skeleton adapter candidates: fitted on {len(fit_keys)} training clips ({len(xf)} frames), validated on "
             f"{len(val_keys)} other training clips ({len(xv)} frames); the held-out clips are not used", "",
             "| form | ridge | error mm (aligned) | error mm (wrist-centred) | bones mm (palm frame) | roll deg | tilt deg | yaw deg | "
             "validation clips recognised |", "|---|---|---|---|---|---|---|---|---|"]
    for form, ridge in CANDIDATES:
        adapter = None if form == "none" else fit_adapter(xf, yf, form, ridge)
        e = errors(xv if adapter is None else adapter.apply(xv), yv)
        good = 0
        for k in val_keys:
            got = extracted[k]
            clip = got if adapter is None else replace(got, keypoints=adapter.apply(got.keypoints))
            good += recognise(models, clip)[0] == got.label
        lines.append(f"| {form} | {'-' if ridge is None else f'{ridge:g}'} | " + " | ".join(f"{v:.1f}" for v in e)
                     + f" | {good}/{len(val_keys)} |")
    text = "\n".join(lines)
    print("\n" + text)
    atomic_write(out / "adapter_choice.md", lambda tmp: Path(tmp).write_text(text + "\n"))


if __name__ == "__main__":
    main()
