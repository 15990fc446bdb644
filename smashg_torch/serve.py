"""A hand pose server: JPEG/PNG frames in, hand landmarks (JSON) out, over TCP.

    python -m smashg_torch.serve --host 127.0.0.1 --port 3333 [--model full|lite] [--token-file FILE]
                                 [--max-bytes N] [--workers N] [--device cpu|cuda]

Clients: ``smashg_torch.pose.remote.RemoteHands`` (the ``remote`` pose backend), e.g.
``python -m smashg_torch.extract clip.mp4 --out data/x --backend remote --server 127.0.0.1:3333``.

    python -m smashg_torch.serve --ray local|auto|ADDRESS --replicas N --port 8000   (HTTP on Ray Serve, many cameras)

serves the same estimator as a Ray Serve deployment (the extra 'ray'; :mod:`smashg_torch.scale.serve`),
for ``--backend rayserve --server http://HOST:8000/``.

(Wire format and behaviour: :mod:`smashg_torch.pose.server`; ``--help`` shows them.)
"""
from __future__ import annotations

import argparse
import logging
import sys

from .cli import ArgumentParser, user_errors
from .errors import ConfigError
from .pose import server as _server
from .pose.server import DEFAULT_MAX_PIXELS, PoseServer, log, serve_until_signal
from .pose.wire import DEFAULT_MAX_BYTES, DEFAULT_PORT, TOKEN_ENV, resolve_token

#: --help: this docstring's usage, then the server's wire format and behaviour (its module docstring after the summary)
DESCRIPTION = __doc__.partition("(Wire format and behaviour:")[0] + _server.__doc__.partition("\n\n")[2]
#: the server keywords that come straight from the options of the same name
SETTINGS = ("model", "max_bytes", "max_pixels", "workers", "threads", "device", "read_timeout", "idle_timeout", "max_in_flight",
            "max_clients", "max_per_ip", "hello_timeout", "write_timeout", "evict_after", "max_queued_bytes", "decode_timeout")


def parse_args(argv=None):
    p = ArgumentParser(prog="python -m smashg_torch.serve", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: 127.0.0.1, this machine only)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"TCP port, 0 for any free one (default: {DEFAULT_PORT})")
    p.add_argument("--model", default="full", choices=("full", "lite"), help="landmark network (default: full)")
    p.add_argument("--token-file", default=None,
                   help=f"file whose first line is the shared token clients must send (default: ${TOKEN_ENV} if set, else none)")
    p.add_argument("--token", default=None, help="the token itself (other local users can read it in ps: prefer --token-file)")
    p.add_argument("--max-bytes", type=int, default=DEFAULT_MAX_BYTES, help="largest message accepted, bytes (default: %(default)s)")
    p.add_argument("--max-pixels", type=int, default=DEFAULT_MAX_PIXELS, help="largest image accepted, pixels (default: %(default)s)")
    p.add_argument("--workers", type=int, default=2, help="estimator threads (default: 2)")
    p.add_argument("--threads", type=int, default=None, help="onnxruntime threads per worker (default: cores / workers)")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="onnxruntime device (default: cpu)")
    p.add_argument("--read-timeout", type=float, default=10.0, help="seconds to receive a whole message (default: 10)")
    p.add_argument("--idle-timeout", type=float, default=300.0, help="seconds a silent connection is kept (default: 300)")
    p.add_argument("--max-in-flight", type=int, default=16, help="requests per connection read ahead of their answers (default: 16)")
    p.add_argument("--max-clients", type=int, default=64, help="simultaneous connections (default: 64)")
    p.add_argument("--max-per-ip", type=int, default=32, help="simultaneous connections from one address (default: 32)")
    p.add_argument("--hello-timeout", type=float, default=5.0,
                   help="seconds a new connection has to complete its first request, with a token its AUTH (default: 5)")
    p.add_argument("--write-timeout", type=float, default=10.0,
                   help="seconds a client may leave its answers unread before it is dropped (default: 10)")
    p.add_argument("--evict-after", type=float, default=1.0,
                   help="when full, a newcomer replaces a connection unauthenticated or idle this long (default: 1)")
    p.add_argument("--max-queued-bytes", type=int, default=64 * 1024 * 1024,
                   help="payload bytes buffered for all connections together; more get busy (default: %(default)s)")
    p.add_argument("--decode-timeout", type=float, default=5.0,
                   help="seconds a costly frame (a large progressive JPEG) may take to decode before it is stopped (default: 5)")
    p.add_argument("--ray", default=None, metavar="local|auto|ADDRESS",
                   help="serve over HTTP on Ray Serve instead (the extra 'ray'): --port defaults to 8000 there")
    p.add_argument("--replicas", type=int, default=1, help="with --ray: estimator replicas, one CPU or GPU each (default: 1)")
    p.add_argument("--quiet", action="store_true", help="log warnings only")
    return p.parse_args(argv)


@user_errors
def run(args) -> None:
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="%(asctime)s %(levelname)s %(message)s",
                        stream=sys.stderr)
    token = resolve_token(args.token, args.token_file)
    if args.ray is not None:
        from .scale.serve import serve_forever

        if args.replicas < 1:
            raise ConfigError(f"--replicas must be >= 1, got {args.replicas}")
        return serve_forever(args.ray, args.replicas, args.host, 8000 if args.port == DEFAULT_PORT else args.port,
                             model=args.model, threads=args.threads or 1, device=args.device, token=token,
                             max_bytes=args.max_bytes, max_pixels=args.max_pixels, decode_timeout=args.decode_timeout)
    server = PoseServer(args.host, args.port, token=token, **{k: getattr(args, k) for k in SETTINGS})
    server.load_models()
    if token is None and args.host not in ("127.0.0.1", "localhost", "::1"):
        log.warning("listening on %s without --token: anyone who can reach the port can use it", args.host)
    serve_until_signal(server, lambda host, port: print(
        f"listening on {host}:{port} (model {args.model}, {args.workers} workers, {args.device})", flush=True))


def main(argv=None):
    run(parse_args(argv))


if __name__ == "__main__":
    main()
