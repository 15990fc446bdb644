"""Turn videos or images of a hand into a dataset of hand keypoint clips.

    python -m smashg_torch.extract clip.mp4 --out data/mine --label ok
    python -m smashg_torch.extract videos/ --out data/mine            # videos/<gesture>/<clip>.mp4
    python -m smashg_torch.extract frames/ --out data/mine --label ok --fps 30   # a folder of images
    python -m smashg_torch.extract clip.mp4 --out data/mine --backend remote --server 127.0.0.1:3333
    python -m smashg_torch.extract videos/ --out data/mine --ray local [--resume]   # many videos on Ray (the extra 'ray')

(Inputs, the clip format, handedness, gaps and filters: :mod:`smashg_torch.pose.extract`; ``--help`` shows them.)
"""
from __future__ import annotations

import argparse

from .cli import ArgumentParser, user_errors
from .data.dataset import Dataset
from .errors import ConfigError
from .pose import extract as _extract
from .pose.adapter import load_adapter
from .pose.backend import available_backends
from .pose.extract import FILTERS, LONG_GAP_POLICIES, ExtractOptions, extract
from .pose.filters import DEFAULT_BETA, DEFAULT_MIN_CUTOFF
from .pose.wire import resolve_token

#: --help: this docstring's usage, then the library's description (its module docstring from "INPUT" on)
DESCRIPTION = __doc__.partition("(Inputs, the clip format,")[0] + "INPUT" + _extract.__doc__.partition("\nINPUT")[2]


def parse_args(argv=None):
    p = ArgumentParser(prog="python -m smashg_torch.extract", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", help="a video, an image, a folder of images, or a folder of <gesture>/<clip>.mp4")
    p.add_argument("--out", required=True, help="dataset folder to write (must not exist unless --overwrite)")
    p.add_argument("--label", default=None, help="gesture label of the clips (default: the <gesture>/ folder names, else 'unlabeled')")
    p.add_argument("--every", type=int, default=1, help="keep every N-th frame (default: 1)")
    p.add_argument("--fps", type=float, default=None, help="frame rate of the source (images: default 30; videos: read from the file)")
    p.add_argument("--backend", default="mediapipe", help=f"pose backend: {', '.join(available_backends())} (default: mediapipe)")
    p.add_argument("--server", default=None, help="HOST:PORT of a 'python -m smashg_torch.serve' server (--backend remote), or "
                        "http://HOST:PORT/ of 'serve --ray' (--backend rayserve)")
    p.add_argument("--token-file", default=None,
                   help="file whose first line is the remote server's token (default: $SMASHG_POSE_TOKEN if set)")
    p.add_argument("--token", default=None, help="the token itself (other local users can read it in ps: prefer --token-file)")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="onnxruntime device for the local backends (default: cpu)")
    p.add_argument("--threads", type=int, default=None, help="onnxruntime threads (default: onnxruntime's choice)")
    p.add_argument("--tracking", action=argparse.BooleanOptionalAction, default=True,
                   help="crop each frame from the previous frame's hand (default: on; --no-tracking detects in every frame)")
    p.add_argument("--max-gap", type=int, default=3, help="interpolate gaps of at most this many sampled frames (default: 3)")
    p.add_argument("--long-gaps", default="split", choices=LONG_GAP_POLICIES, help="longer gaps: split the clip, keep them masked, or reject the clip (default: split)")
    p.add_argument("--min-frames", type=int, default=2, help="drop pieces shorter than this (default: 2)")
    p.add_argument("--filter", default="none", choices=FILTERS, help="temporal filter against jitter (default: none)")
    p.add_argument("--min-cutoff", type=float, default=DEFAULT_MIN_CUTOFF, help="one-euro minimum cut-off, Hz (default: %(default)s)")
    p.add_argument("--beta", type=float, default=DEFAULT_BETA, help="one-euro speed coefficient, per metre (default: %(default)s)")
    p.add_argument("--handedness", default="auto", choices=("auto", "left", "right"), help="which hand it is (default: vote per clip)")
    p.add_argument("--mirrored-input", action="store_true", help="the video is mirrored (a selfie view)")
    p.add_argument("--mirror", action=argparse.BooleanOptionalAction, default=True, help="mirror right hands into left ones (default: on)")
    p.add_argument("--adapter", default=None, help="a skeleton adapter .npz: map the keypoints onto its skeleton (default: none)")
    p.add_argument("--skip-bad", action="store_true", help="skip clips without a hand (warning) instead of failing")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.add_argument("--ray", default=None, metavar="local|auto|ADDRESS",
                   help="spread the videos over Ray actors: local (a Ray on this machine), auto (the cluster this machine "
                        "joined) or a cluster's HOST:PORT; needs the extra: pip install -e \".[ray]\" (default: no Ray)")
    p.add_argument("--workers", type=int, default=None, help="with --ray: actors (default: one per CPU, or per GPU)")
    p.add_argument("--resume", action="store_true",
                   help="with --ray: go on from OUT.partial/ (an interrupted run) and skip the videos already in OUT")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None, help="progress bar (default: when stderr is a terminal)")
    return p.parse_args(argv)


@user_errors
def run(args) -> Dataset:
    options = ExtractOptions(every=args.every, max_gap=args.max_gap, long_gaps=args.long_gaps, min_frames=args.min_frames,
                             filter=args.filter, min_cutoff=args.min_cutoff, beta=args.beta, fps=args.fps,
                             handedness=args.handedness, mirrored_input=args.mirrored_input, mirror=args.mirror)
    common = dict(label=args.label, backend=args.backend, options=options, overwrite=args.overwrite,
                  skip_bad=args.skip_bad, progress=args.progress, tracking=args.tracking, device=args.device,
                  threads=args.threads, server=args.server, token=resolve_token(args.token, args.token_file),
                  adapter=load_adapter(args.adapter) if args.adapter else None)
    if args.ray is None:
        if args.resume or args.workers is not None:
            raise ConfigError("--resume and --workers go with --ray (the plain run writes OUT only at its end)")
        return extract(args.input, args.out, **common)
    from .scale.extract import extract_on_ray

    return extract_on_ray(args.input, args.out, address=args.ray, workers=args.workers, resume=args.resume, **common)


def main(argv=None):
    run(parse_args(argv))


if __name__ == "__main__":
    main()
