"""What ``python -m smashg_torch.view`` does: check, scan the folders, serve until Ctrl+C."""
from __future__ import annotations

import sys

from ..errors import SmashgError
from .. import DEFAULT_MODEL
from .catalog import add_shipped_models, build_catalog
from .payload import Meshes
from .server import ViewerServer

LOOPBACK = ("127.0.0.1", "localhost", "::1")


def serve(folders, host: str = "127.0.0.1", port: int = 8080, *, hand: str = "builtin", mano_dir=None,
          write_cache: bool = True, quiet: bool = True) -> None:
    if not 0 <= int(port) <= 65535:
        raise SmashgError(f"--port must be 0..65535, got {port}")
    catalog = build_catalog(folders)
    for w in catalog.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if not catalog.entries:
        raise SmashgError(f"no hand clips found under {', '.join(map(str, folders))} (looked for dataset.json folders)")
    meshes = Meshes(hand=hand, mano_dir=mano_dir, write_cache=write_cache)
    meshes.model()  # a missing MANO file is an error now, not on the first request
    try:
        server = ViewerServer(catalog, host, port, meshes=meshes, quiet=quiet)
    except OSError as exc:
        raise SmashgError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    shipped = add_shipped_models(catalog)  # gestures without a model of the user's: the shipped default one
    if shipped:
        from ..dynamics.shipped import note

        print(note(DEFAULT_MODEL, shipped))
    kinds = [e.kind for e in catalog.entries]
    print(f"{len(kinds)} clips ({kinds.count('real')} real, {kinds.count('synthesised')} synthesised), "
          f"models for {len(catalog.models)} gestures, from {', '.join(map(str, folders))}")
    if host not in LOOPBACK:
        print(f"warning: listening on {host}: anyone who can reach this port can see these clips", file=sys.stderr)
    print(f"open {server.url} in a browser (Ctrl+C to stop)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print("stopped")
    finally:
        server.server_close()
