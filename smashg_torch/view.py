"""Look at gestures in the browser: animated 3-D hands, two side by side, over their vector field.

    python -m smashg_torch.view runs/demo
    python -m smashg_torch.view data/builtin runs/rollout --port 8081

Serves a local page listing every hand clip of every dataset under the given folders (the
dataset format, rollout, sequence and demo outputs) and shows two of them on one clock: the
fitted hand mesh and skeleton (drag to turn, wheel to zoom), play and pause, a frame slider,
playback speed, and beside each the clip's path in the PCA plane of its gesture over the
field of a model found in the same folders. The mesh is fitted by the batched IK once per clip
and cached beside it (``.<clip>.viewer.npz``). Bound to 127.0.0.1 unless --host says
otherwise; only GET; nothing outside the given folders is read.

Limits: clips of more than 3,600 frames are not listed (a warning names each); at most two
clips are fitted at a time while fitted ones are answered; at most 256 MB of meshes are kept in
memory; every .npz read (clips, caches) is at most 256 MB decompressed and 512 arrays; at most
32 connections, each sending its request within 10 s; a Host header other than this machine's
names is refused (421).
"""
from __future__ import annotations

from .cli import ArgumentParser, user_errors


def parse_args(argv=None):
    p = ArgumentParser(prog="python -m smashg_torch.view", description=__doc__.split("\n\n")[0],
                       epilog="\n\n".join(__doc__.split("\n\n")[2:]))
    p.add_argument("folders", nargs="*", default=["."], metavar="DIR", help="folders to look for clips in (default: .)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: 127.0.0.1, this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port (default: 8080; 0 picks a free one)")
    p.add_argument("--hand", default="builtin", choices=["builtin", "mano"], help="hand model for the mesh (default: builtin)")
    p.add_argument("--mano-dir", default=None, help="folder with MANO_LEFT.pkl / MANO_RIGHT.pkl (with --hand mano)")
    p.add_argument("--no-cache", action="store_true", help="keep fitted meshes in memory only, write nothing")
    p.add_argument("--verbose", action="store_true", help="log every request")
    return p.parse_args(argv)


@user_errors
def main(argv=None) -> None:
    args = parse_args(argv)
    from .viewer.run import serve

    serve(args.folders, host=args.host, port=args.port, hand=args.hand, mano_dir=args.mano_dir,
          write_cache=not args.no_cache, quiet=not args.verbose)


if __name__ == "__main__":
    main()
