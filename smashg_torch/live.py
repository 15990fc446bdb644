"""Recognise hand gestures live, as they unfold, from a video file or a camera.

    python -m smashg_torch.live --source clip.mp4 --models checkpoints --model krr
    python -m smashg_torch.live --source 0                        # camera 0 (always real time)
    python -m smashg_torch.live --source clip.mp4 --realtime      # play the file at its frame rate, dropping frames
    python -m smashg_torch.live --source 0 --backend remote --server 127.0.0.1:3333

Frames are read by a thread into a buffer of --buffer frames; when the pose estimator falls
behind a camera (or a file played with --realtime) the oldest frames are dropped and counted,
never queued without bound. Without --realtime a file gives every frame. Each processed frame
prints its latency (capture to recognised; the pose backend's share in brackets) and the
recogniser's state: resting, the onset of a motion, the best gesture over the sliding window
with its confidence, and DECIDED when it is sure. Train the models on keypoints from the same
pose estimator (extract videos, then train), or map the estimator's keypoints onto the models'
skeleton with --adapter: on rendered videos, models trained on the built-in synthetic keypoints
recognise none of 18 held-out clips, with the adapter 13, models trained on the estimator's
own keypoints 17 (experiments/video_roundtrip.py). (How the recogniser decides:
:mod:`smashg_torch.analysis.live`.) The models are the per-gesture checkpoints that
``python -m smashg_torch.train`` writes (``<models>/<gesture>/<model>/``).
"""
from __future__ import annotations

import argparse

from . import DEFAULT_MODEL
from .analysis.live_settings import LiveSettings
from .cli import ArgumentParser, user_errors
from .pose.backend import available_backends

# the recogniser and the pose network (torch, onnxruntime: seconds to import) are imported once the
# command line has been read, so that --help answers at once

#: live's own names for the shipped network; every registered backend is accepted by its name too
ALIASES = {"onnx": "mediapipe", "onnx-lite": "mediapipe-lite"}


def parse_args(argv=None):
    d = LiveSettings()
    p = ArgumentParser(prog="python -m smashg_torch.live", description=__doc__.split("(How the recogniser")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--source", required=True, help="a video file, or a camera index (0, 1, ...)")
    p.add_argument("--backend", default="onnx", choices=sorted(set(ALIASES) | set(available_backends())),
                   help="pose backend: onnx (the shipped MediaPipe models; onnx-lite the small one), remote or rayserve (default: onnx)")
    p.add_argument("--server", default=None, help="HOST:PORT of a 'python -m smashg_torch.serve' server (--backend remote), or "
                        "http://HOST:PORT/ of 'serve --ray' (--backend rayserve)")
    p.add_argument("--token-file", default=None,
                   help="file whose first line is the remote server's token (default: $SMASHG_POSE_TOKEN if set)")
    p.add_argument("--token", default=None, help="the token itself (other local users can read it in ps: prefer --token-file)")
    p.add_argument("--models", default="checkpoints", help="checkpoints folder: <models>/<gesture>/<model>/ (default: checkpoints)")
    p.add_argument("--model", default=DEFAULT_MODEL, help=f"which model of each gesture (default: {DEFAULT_MODEL})")
    p.add_argument("--realtime", action="store_true", help="play a file at its frame rate, dropping frames when behind")
    p.add_argument("--buffer", type=int, default=2, help="frames the reader may hold (default: 2)")
    p.add_argument("--fps", type=float, default=None, help="the source's frame rate (default: read from it)")
    p.add_argument("--mirrored-input", action="store_true", help="the frames are mirrored (a selfie view)")
    p.add_argument("--threads", type=int, default=None, help="onnxruntime threads")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="onnxruntime device (default: cpu)")
    p.add_argument("--window", type=int, default=d.window, help="frames in the sliding window (default: %(default)s)")
    p.add_argument("--confidence", type=float, default=d.confidence, help="confidence for a decision (default: %(default)s)")
    p.add_argument("--hold", type=int, default=d.hold, help="frames in a row the decision must hold (default: %(default)s)")
    p.add_argument("--onset-mm", type=float, default=d.onset_mm, help="distance from rest that starts a gesture, mm (default: %(default)s)")
    p.add_argument("--adapter", default=None, help="a skeleton adapter .npz (experiments/video_roundtrip.py writes one)")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many processed frames")
    p.add_argument("--quiet", action="store_true", help="print the decisions and the summary only")
    return p.parse_args(argv)


@user_errors
def run(args):
    from .analysis.live import load_gesture_models, run_live, update_line
    from .pose.adapter import load_adapter
    from .pose.backend import make_backend
    from .pose.stream import open_source
    from .pose.wire import resolve_token

    open_source(args.source, fps=args.fps).release()  # a bad --source fails before models load
    models = load_gesture_models(args.models, args.model)
    adapter = load_adapter(args.adapter) if args.adapter else None
    settings = LiveSettings(window=args.window, confidence=args.confidence, hold=args.hold, onset_mm=args.onset_mm,
                            model_fps=next(iter(models.values())).info.get("fps", 15.0) or 15.0).check()
    estimator = make_backend(ALIASES.get(args.backend, args.backend), tracking=True, device=args.device, threads=args.threads,
                             server=args.server, token=resolve_token(args.token, args.token_file))

    def log(update, latency, pose_ms):
        if not args.quiet or update.new_decision:
            print(update_line(update, latency, pose_ms), flush=True)

    try:
        report = run_live(args.source, estimator, models, settings, realtime=args.realtime, buffer=args.buffer,
                          mirrored_input=args.mirrored_input, fps=args.fps, max_frames=args.max_frames, log=log, adapter=adapter)
    finally:
        if hasattr(estimator, "close"):
            estimator.close()
    for gesture, onset, frame in report.decisions:
        print(f"decision: {gesture} (onset frame {onset}, decided at frame {frame})")
    if not report.decisions:
        print("decision: none (no gesture was recognised with enough confidence)")
    lat = sorted(report.latency_ms)
    median = lat[len(lat) // 2] if lat else float("nan")
    print(f"{report.processed} frames processed, {report.frames_read} read, {report.frames_dropped} dropped "
          f"(buffer {report.max_buffered}/{report.buffer_size}); median latency {median:.1f} ms")
    return report


def main(argv=None):
    return run(parse_args(argv))


if __name__ == "__main__":
    main()
