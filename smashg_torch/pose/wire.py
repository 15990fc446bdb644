"""The wire format of the pose server (:mod:`.server`) and its client (:mod:`.remote`): message
types, flags, the 16-byte header, :func:`pack` and :func:`unpack_header`.

Wire format (version 1): TCP; every message, in both directions, is a 16-byte header followed
by ``length`` payload bytes. All integers are unsigned big-endian::

    offset size field
    0      4    magic   b"SMHP"
    4      1    version 1
    5      1    type    (below)
    6      2    flags   (below)
    8      4    id      request id chosen by the client; a response carries its request's id
    12     4    length  payload bytes that follow (at most the server's --max-bytes)

Client -> server:

- ``1 AUTH``: payload = the shared token (UTF-8). When the server has a token, this must be the
  first message (only HEALTH may come before it); the answer is ``129 OK`` or a closing ERROR.
- ``2 ESTIMATE``: payload = one JPEG or PNG image. flags: ``1 TRACK`` crop from the hand this
  connection's previous TRACK frame found (TRACK frames are processed in the order they were
  sent; other frames are independent and run concurrently); ``2 RESET`` forget the tracked hand
  first. The answer is ``130 RESULT``.
- ``3 HEALTH``: empty payload; the answer is ``131 HEALTH``.

Server -> client, payloads UTF-8 JSON:

- ``129 OK``: ``{"ok": true}``.
- ``130 RESULT``: ``{"hand": null}`` or ``{"hand": {"image_landmarks": [[x, y, z] * 21],
  "world_landmarks": [[x, y, z] * 21], "presence": p, "handedness": h, "image_size": [w, h],
  "rect": {"center": [x, y], "size": [w, h], "rotation": r}, "tracked": bool}, "ms": m}`` --
  the fields of :class:`~smashg_torch.pose.result.HandResult` (pixels and metres), ``ms`` the
  server's processing time.
- ``131 HEALTH``: ``{"status": "ok", "version": 1, "model": ..., "workers": ..., "clients": ...,
  "in_flight": ..., "served": ..., "errors": ..., "uptime_s": ..., "max_bytes": ..., "auth": bool}``.
- ``255 ERROR``: ``{"error": message, "code": code}``; flag ``1 CLOSE`` means the server closes the
  connection after it. Codes: ``bad_image`` (undecodable, not JPEG/PNG, or too many pixels) and
  ``bad_request`` (unknown type) keep the connection; ``bad_magic``, ``bad_version``,
  ``too_large``, ``unauthorized``, ``timeout`` (a message not completed within the read timeout,
  or no first request / AUTH soon enough after connecting) and ``busy`` (too many clients) close
  it. ``busy`` without the CLOSE flag answers one ESTIMATE refused because the server's queue of
  image bytes is full (retry later). ``internal`` is a server fault. A connection may also be
  closed without an ERROR: evicted for a newcomer while unauthenticated or idle, or because it
  left its answers unread for the server's write timeout.

Responses may come in any order (match them by id); the server reads at most
``--max-in-flight`` requests of one connection ahead of its answers. Nothing is pickled: the
server only decodes images and the client only parses JSON.
"""
from __future__ import annotations

import struct

MAGIC = b"SMHP"
VERSION = 1
HEADER = struct.Struct(">4sBBHII")
HEADER_SIZE = HEADER.size  # 16

AUTH, ESTIMATE, HEALTH = 1, 2, 3
OK, RESULT, HEALTH_REPLY, ERROR = 129, 130, 131, 255
FLAG_TRACK, FLAG_RESET = 1, 2
FLAG_CLOSE = 1
MAX_ID = 2 ** 32 - 1

#: the server's port unless told otherwise
DEFAULT_PORT = 3333
#: the largest message the server accepts unless told otherwise (``--max-bytes``)
DEFAULT_MAX_BYTES = 8 * 1024 * 1024


def pack(msg_type: int, request_id: int, payload: bytes = b"", flags: int = 0) -> bytes:
    """One message: header + payload."""
    return HEADER.pack(MAGIC, VERSION, msg_type, flags, request_id, len(payload)) + payload


def unpack_header(data: bytes) -> tuple[bytes, int, int, int, int, int]:
    """(magic, version, type, flags, id, length) of a 16-byte header."""
    return HEADER.unpack(data)


#: the environment variable that holds the pose server's token (server and clients)
TOKEN_ENV = "SMASHG_POSE_TOKEN"


def resolve_token(token: str | None = None, token_file=None) -> str | None:
    """The shared token: ``--token`` if given (visible to other local users in ``ps``), else the
    first line of ``--token-file``, else ``$SMASHG_POSE_TOKEN``, else None. An unreadable or
    empty file is a :class:`~smashg_torch.errors.ConfigError`."""
    import os
    from pathlib import Path

    from ..errors import ConfigError

    if token is not None and token_file is not None:
        raise ConfigError("give --token or --token-file, not both")
    if token is not None:
        return token
    if token_file is not None:
        try:
            if Path(token_file).stat().st_size > 4096:
                raise ConfigError(f"--token-file {token_file}: larger than a token (4096 bytes)")
            text = Path(token_file).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"--token-file {token_file}: cannot be read ({getattr(exc, 'strerror', None) or exc})") from None
        value = text.splitlines()[0].strip() if text.strip() else ""
        if not value:
            raise ConfigError(f"--token-file {token_file}: empty")
        return value
    return os.environ.get(TOKEN_ENV) or None

