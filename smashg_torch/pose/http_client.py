"""The ``rayserve`` pose backend: frames to a pose server on Ray Serve (``serve --ray``) over HTTP.

    python -m smashg_torch.extract videos/ --out data/x --backend rayserve --server http://HOST:8000/

Each frame is sent as a PNG (lossless, so the server sees exactly the frame and answers as the
local backend without tracking would) in one POST on a kept-alive connection; the answer is
JSON (``{"hand": ...}``, the hand-made server's RESULT body), read with
:func:`smashg_torch.pose.remote.hand_from_json`. Standard library only: no Ray on the client.
"""
from __future__ import annotations

import http.client
import json
from urllib.parse import urlsplit

import numpy as np

from ..errors import ConfigError
from .backend import register_backend
from .remote import MAX_RESPONSE_BYTES, RemoteError, encode_image, hand_from_json
from .result import HandResult


def parse_url(server: str) -> tuple[str, int, str]:
    """(host, port, path) of ``http://HOST:PORT/PATH`` (HOST:PORT alone: path /)."""
    text = server if "://" in server else f"http://{server}"
    parts = urlsplit(text)
    if parts.scheme != "http" or not parts.hostname:
        raise ConfigError(f"--server for --backend rayserve: expected http://HOST:PORT/, got {server!r}")
    try:
        port = parts.port or 80
    except ValueError:
        raise ConfigError(f"--server for --backend rayserve: bad port in {server!r}") from None
    return parts.hostname, port, parts.path or "/"


@register_backend("rayserve")
class RayServeHands:
    """``estimate(frame_bgr)`` by POSTing the frame to a Ray Serve pose server (see module doc)."""

    def __init__(self, server: str, token: str | None = None, timeout: float = 60.0, encoding: str = "png"):
        self.host, self.port, self.path = parse_url(server)
        self.token, self.timeout, self.encoding = token, float(timeout), encoding
        self._conn: http.client.HTTPConnection | None = None

    def _post(self, body: bytes) -> tuple[int, bytes]:
        headers = {"Content-Type": "application/octet-stream"}
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        for attempt in (0, 1):  # a kept-alive connection the server closed meanwhile is opened again once
            if self._conn is None:
                self._conn = http.client.HTTPConnection(self.host, self.port, timeout=self.timeout)
            try:
                self._conn.request("POST", self.path, body=body, headers=headers)
                response = self._conn.getresponse()
                return response.status, response.read(MAX_RESPONSE_BYTES + 1)
            except (ConnectionError, http.client.HTTPException, OSError) as exc:
                self.close()
                if attempt:
                    raise RemoteError(f"pose server {self.host}:{self.port}: {exc}") from None
        raise AssertionError("unreachable")

    def estimate(self, frame_bgr: np.ndarray) -> HandResult | None:
        status, data = self._post(encode_image(frame_bgr, self.encoding))
        if len(data) > MAX_RESPONSE_BYTES:
            raise RemoteError(f"pose server {self.host}:{self.port}: an answer over {MAX_RESPONSE_BYTES} bytes")
        try:
            answer = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
            raise RemoteError(f"pose server {self.host}:{self.port}: answered HTTP {status} with no JSON") from None
        if status != 200 or not isinstance(answer, dict) or "hand" not in answer:
            message = answer.get("message", answer) if isinstance(answer, dict) else answer
            raise RemoteError(f"pose server {self.host}:{self.port}: HTTP {status}: {message}")
        return hand_from_json(answer["hand"])

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
