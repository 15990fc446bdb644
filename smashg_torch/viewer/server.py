"""The viewer's local web server: the page, its scripts, and the clips of the catalog.

Safe by construction: the only files it reads for a request are the page's own (a fixed list
shipped in the package) and the clips of the catalog, asked for by number; no request path is
ever joined to a folder. Anything else is 404, any method but GET (and HEAD) 405, and nothing a
request says is executed. Bound to 127.0.0.1 unless told otherwise.

Routes: ``/`` (the page), ``/static/<file>``, ``/api/info`` (bones, folders, counts),
``/api/clips`` (the catalog), ``/api/faces`` (binary), ``/api/clips/<id>/mesh`` (binary),
``/api/clips/<id>/plane`` (JSON).
"""
from __future__ import annotations

import json
import re
import sys
import threading
import traceback
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import unquote, urlsplit

from ..layout import BONES, JOINT_NAMES
from .catalog import Catalog
from .payload import Meshes, Planes

#: the page's files: URL path -> (file in the package's static/ folder, content type)
STATIC = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/static/viewer.js": ("viewer.js", "text/javascript; charset=utf-8"),
    "/static/viewer.css": ("viewer.css", "text/css; charset=utf-8"),
    "/static/vendor/three.bundle.min.js": ("vendor/three.bundle.min.js", "text/javascript; charset=utf-8"),
}
_CLIP_ROUTE = re.compile(r"/api/clips/(\d{1,9})/(mesh|plane)")
SECURITY_HEADERS = {
    "X-Content-Type-Options": "nosniff",
    # nothing is loaded from anywhere but this server
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'",
    "Referrer-Policy": "no-referrer",
}


def _static_bytes(name: str) -> bytes:
    return resources.files("smashg_torch.viewer").joinpath("static", *name.split("/")).read_bytes()


#: seconds a connection may take to send its request (and to read an answer) before it is closed
SOCKET_TIMEOUT = 10.0
#: connections handled at once; beyond that a newcomer is closed at once (503 unsent)
MAX_CONNECTIONS = 32


def host_allowed(host_header: str | None, bound_host: str, port: int) -> bool:
    """Whether a request's ``Host`` header names this server: ``localhost``, an IP literal or the
    bound host name, with the server's port. A page on another origin that re-binds its own name
    to 127.0.0.1 (DNS rebinding) sends its own name, and is refused; a request without a Host
    header (HTTP/1.0 tools) is let through."""
    import ipaddress

    if host_header is None:
        return True
    host_header = host_header.strip().lower()
    if host_header.startswith("["):
        name, _, rest = host_header[1:].partition("]")
        port_text = rest[1:] if rest.startswith(":") else ""
    else:
        name, _, port_text = host_header.partition(":")
    if (port_text or "80") != str(port):
        return False
    if name in ("localhost", bound_host.lower().strip("[]")):
        return True
    try:
        ipaddress.ip_address(name)
        return True
    except ValueError:
        return False


class ViewerServer(ThreadingHTTPServer):
    daemon_threads = True

    def process_request(self, request, client_address):
        """Refuse a connection beyond :data:`MAX_CONNECTIONS` at once (no thread is started)."""
        with self._count_lock:
            if self._active >= MAX_CONNECTIONS:
                self.shutdown_request(request)
                return
            self._active += 1
        super().process_request(request, client_address)

    def process_request_thread(self, request, client_address):
        try:
            super().process_request_thread(request, client_address)
        finally:
            with self._count_lock:
                self._active -= 1

    def __init__(self, catalog: Catalog, host: str = "127.0.0.1", port: int = 8080, *, meshes: Meshes | None = None,
                 quiet: bool = True, log=None):
        self.catalog = catalog
        self.meshes = meshes or Meshes()
        self.planes = Planes(catalog)
        threading.Thread(target=self.warm, name="viewer-warm", daemon=True).start()
        self.quiet = quiet
        self.log = log or (lambda m: print(m, file=sys.stderr, flush=True))
        self._faces: bytes | None = None
        self._count_lock = threading.Lock()
        self._active = 0
        self.bound_host = host
        super().__init__((host, port), _Handler)

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://{'[' + host + ']' if ':' in host else host}:{port}/"

    def info(self) -> dict:
        kinds = [e.kind for e in self.catalog.entries]
        from ..rendering.skeleton import bone_colors, keypoint_colors

        return {"bones": [list(b) for b in BONES], "bone_colors": bone_colors(), "keypoint_colors": keypoint_colors(),
                "joints": list(JOINT_NAMES),
                "folders": [r.name for r in self.catalog.roots], "clips": len(kinds),
                "real": kinds.count("real"), "synthesised": kinds.count("synthesised"),
                "models": {g: f"{d[0].parent.name}/{d[0].name}" for g, d in self.catalog.models.items()}}

    def warm(self) -> None:
        """Before anyone asks, in a background thread: the hand model and its faces, the meshes of
        the two clips the page shows first (:meth:`Catalog.first_pair`), then every gesture's
        plane. A request for any of them meanwhile waits for it instead of doing it twice."""
        try:
            self.faces()
            for entry in self.catalog.first_pair():
                self.meshes.mesh(entry)
        except Exception:  # noqa: BLE001 - the page's request for it will say what is wrong
            pass
        self.planes.warm()

    def faces(self) -> bytes:
        if self._faces is None:
            self._faces = self.meshes.faces(self.catalog.first_pair())
        return self._faces


class _Handler(BaseHTTPRequestHandler):
    server: ViewerServer
    server_version = "smashg-view"
    sys_version = ""
    timeout = SOCKET_TIMEOUT  # a half-sent request cannot hold its thread

    def log_message(self, fmt, *args):  # noqa: D401
        if not self.server.quiet:
            self.server.log(f"{self.address_string()} {fmt % args}")

    # --- methods -------------------------------------------------------------------------------
    def do_GET(self):
        self._serve(head=False)

    def do_HEAD(self):
        self._serve(head=True)

    def _refuse_method(self):
        self._send(HTTPStatus.METHOD_NOT_ALLOWED, b"only GET\n", "text/plain; charset=utf-8", extra={"Allow": "GET, HEAD"})

    do_POST = do_PUT = do_DELETE = do_PATCH = do_OPTIONS = do_TRACE = do_CONNECT = _refuse_method

    # --- routing -------------------------------------------------------------------------------
    def _serve(self, head: bool):
        if not host_allowed(self.headers.get("Host"), self.server.bound_host, self.server.server_address[1]):
            return self._send(HTTPStatus.MISDIRECTED_REQUEST, b"this viewer answers only to its own address\n",
                              "text/plain; charset=utf-8", head=head)
        path = urlsplit(self.path).path
        if path != unquote(path) or "\\" in path or "//" in path:
            return self._not_found(head)  # an encoded or doubled path names nothing here
        try:
            if path in STATIC:
                name, ctype = STATIC[path]
                return self._send(HTTPStatus.OK, _static_bytes(name), ctype, head=head)
            if path == "/api/info":
                return self._json(self.server.info(), head)
            if path == "/api/clips":
                return self._json([e.describe() for e in self.server.catalog.entries], head)
            if path == "/api/faces":
                return self._send(HTTPStatus.OK, self.server.faces(), "application/octet-stream", head=head)
            m = _CLIP_ROUTE.fullmatch(path)
            if m:
                entry = self.server.catalog.get(int(m.group(1)))
                if entry is None:
                    return self._not_found(head)
                if m.group(2) == "mesh":
                    return self._send(HTTPStatus.OK, self.server.meshes.mesh(entry), "application/octet-stream", head=head)
                return self._json(self.server.planes.plane(entry), head)
        except (BrokenPipeError, ConnectionResetError):
            return None
        except Exception as exc:  # a clip that cannot be fitted or drawn: say so, keep serving
            self.server.log(f"error: {path}: {exc}")
            if not self.server.quiet:
                traceback.print_exc()
            return self._send(HTTPStatus.INTERNAL_SERVER_ERROR, json.dumps({"error": str(exc)}).encode(),
                              "application/json", head=head)
        return self._not_found(head)

    def _not_found(self, head=False):
        self._send(HTTPStatus.NOT_FOUND, b"not found\n", "text/plain; charset=utf-8", head=head)

    def _json(self, obj, head=False):
        self._send(HTTPStatus.OK, json.dumps(obj, allow_nan=False).encode(), "application/json", head=head)

    def _send(self, status, body: bytes, ctype: str, head: bool = False, extra: dict | None = None):
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        for k, v in {**SECURITY_HEADERS, **(extra or {})}.items():
            self.send_header(k, v)
        self.end_headers()
        if not head:
            self.wfile.write(body)


class ViewerThread:
    """A :class:`ViewerServer` on a background thread (for tests and scripts): ``with
    ViewerThread(catalog, port=0) as srv: srv.url``."""

    def __init__(self, catalog: Catalog, host: str = "127.0.0.1", port: int = 0, **kw):
        self.server = ViewerServer(catalog, host, port, **kw)
        self.url = self.server.url
        self._thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self.server.shutdown()
        self.server.server_close()
        self._thread.join(5)
