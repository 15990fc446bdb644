"""The closed loop on video (issue 11, part 6): held-out built-in clips rendered as hand videos,
the shipped pose models run on them, the gestures recognised in batch and live.

    python experiments/video_roundtrip.py --per-gesture 3 --background dark --out runs/video_roundtrip

Kernel ridge (krr) models are fitted on the built-in data's other clips (seconds); each held-out
clip is rendered (IK fit, mesh with a forearm, the clip's camera) to ``OUT/videos``, extracted
with the ONNX MediaPipe models (``OUT/extracted``) and streamed through the live recogniser
(every frame, no pacing). Prints one line per clip and the summary (markdown) and writes it to
``OUT/table.md``.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from smashg_torch.analysis.roundtrip import BACKGROUNDS, holdout_clips, run_roundtrip, table  # noqa: E402
from smashg_torch.cli import ArgumentParser, user_errors  # noqa: E402
from smashg_torch.data.builtin import open_dataset  # noqa: E402
from smashg_torch.dynamics.fitting import fit_models  # noqa: E402
from smashg_torch.features import FeatureSpec  # noqa: E402
from smashg_torch.fileio import atomic_write  # noqa: E402


@user_errors
def main(argv=None):
    p = ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default="data/builtin", help="the built-in data (made if absent)")
    p.add_argument("--per-gesture", type=int, default=3, help="held-out clips per gesture (the last ones)")
    p.add_argument("--gestures", default=None, help="comma-separated subset of gestures (default: all)")
    p.add_argument("--background", default="dark", choices=BACKGROUNDS)
    p.add_argument("--size", default="640x480", help="video size WxH")
    p.add_argument("--out", default="runs/video_roundtrip")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    ds = open_dataset(args.data)
    train, held = holdout_clips(ds, args.per_gesture)
    models = fit_models(ds, ds.labels, "krr", spec=FeatureSpec(), train_idx=train)
    wanted = set(args.gestures.split(",")) if args.gestures else set(ds.labels)
    clips = [ds.clips[i] for i in held if ds.clips[i].label in wanted]
    size = tuple(int(v) for v in args.size.lower().split("x"))
    t0 = time.perf_counter()
    rows = run_roundtrip(clips, models, args.out, background=args.background, size=size, log=print)
    text = table(rows)
    print(f"\n{len(clips)} held-out clips, background {args.background}, {size[0]}x{size[1]}, "
          f"{time.perf_counter() - t0:.0f} s\n")
    print(text)
    atomic_write(Path(args.out) / "table.md", lambda tmp: Path(tmp).write_text(text + "\n"))


if __name__ == "__main__":
    main()
