"""``serve --ray``: pose estimation for many cameras on Ray Serve.

A Serve deployment of the shipped estimator (``--replicas`` replicas, each one CPU, or one GPU
with onnxruntime's CUDA provider when the cluster has GPUs) behind Ray Serve's HTTP proxy:

    POST /            body: one JPEG or PNG frame; header ``Authorization: Bearer TOKEN`` when a
                      token is set
    200               {"hand": null | {image_landmarks, world_landmarks, presence, handedness,
                      image_size, tracked, rect}}  (the hand-made server's RESULT body)
    400 bad_image     not a JPEG/PNG, outside the pixel limits, or undecodable (one line why)
    401 unauthorized  a missing or wrong token (each wrong one answered after 0.5 s)
    413 too_large     a body over ``--max-bytes``
    503               Serve's bounded queue is full (``max_queued_requests``)

The hand-made server's limits hold: the same header checks before any decoding (sides of at
least 8 pixels, at most ``--max-pixels``, at most 64 JPEG scans), a costly decode (more than
2^24 pixel-passes) in a child process killed after ``--decode-timeout``, every request at most
``REQUEST_TIMEOUT`` seconds (Serve's HTTP timeout), at most ``MAX_ONGOING`` requests per replica
and ``MAX_QUEUED`` waiting; JSON out, nothing pickled on the wire. Each frame is detected
afresh (no tracking: a replica serves many cameras). Clients: the ``rayserve`` pose backend
(:mod:`smashg_torch.pose.http_client`), ``extract --backend rayserve --server URL``.
"""
from __future__ import annotations

import asyncio
import hmac
import json

from . import cluster_gpus, connect

#: Serve's limits: requests in work per replica, waiting in the queue, and the HTTP deadline (s)
MAX_ONGOING = 4
MAX_QUEUED = 32
REQUEST_TIMEOUT = 30.0
#: the route and the application's name
ROUTE = "/"
APP = "smashg-pose"
#: seconds before a wrong token is answered
TOKEN_DELAY = 0.5


class PoseReplica:
    """One replica: the estimator once (no tracking), the frame checks, JSON answers."""

    def __init__(self, model: str = "full", threads: int = 1, device: str = "cpu", token: str | None = None,
                 max_bytes: int = 8 * 1024 * 1024, max_pixels: int = 4096 * 4096, decode_timeout: float = 5.0):
        from ..pose.backend import make_backend
        from ..pose.decoder import IsolatedDecoder

        name = "mediapipe" if model == "full" else "mediapipe-lite"
        self.estimator = make_backend(name, tracking=False, device=device, threads=threads)
        self.token, self.max_bytes, self.max_pixels, self.decode_timeout = token, int(max_bytes), int(max_pixels), float(decode_timeout)
        self.isolated = IsolatedDecoder()

    def frame(self, body: bytes):
        """The decoded frame of a request body, as the hand-made server decodes it (BadImage otherwise)."""
        import cv2
        import numpy as np

        from ..pose.decoder import IN_THREAD_WORK, DecodeTimeout, decode_work
        from ..pose.server import BadImage, check_frame_size, checked_frame

        fmt, width, height = check_frame_size(body, self.max_pixels)
        scans = body.count(b"\xff\xda") if fmt == "jpeg" else 1
        if decode_work(fmt, width, height, scans) > IN_THREAD_WORK:
            try:
                image = self.isolated.decode(body, self.decode_timeout)
            except DecodeTimeout:
                raise BadImage(f"the {fmt} image of {width}x{height} pixels took more than {self.decode_timeout:g} s "
                               "to decode; stopped") from None
        else:
            image = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
        return checked_frame(image, fmt, width, height)

    def answer(self, body: bytes) -> tuple[int, dict]:
        from ..pose.server import BadImage, hand_to_json

        if len(body) > self.max_bytes:
            return 413, {"error": "too_large", "message": f"a frame of {len(body)} bytes is over the limit of {self.max_bytes}"}
        try:
            frame = self.frame(body)
        except BadImage as exc:
            return 400, {"error": "bad_image", "message": str(exc)}
        return 200, {"hand": hand_to_json(self.estimator.estimate(frame))}

    async def __call__(self, request):
        from starlette.responses import Response

        def reply(status: int, body: dict):
            return Response(json.dumps(body), status_code=status, media_type="application/json")

        if self.token is not None:
            given = request.headers.get("authorization", "")
            if not hmac.compare_digest(given.encode(), f"Bearer {self.token}".encode()):
                await asyncio.sleep(TOKEN_DELAY)
                return reply(401, {"error": "unauthorized", "message": "a missing or wrong token"})
        size = request.headers.get("content-length")
        if size is not None and size.isdigit() and int(size) > self.max_bytes:
            return reply(413, {"error": "too_large", "message": f"a frame of {size} bytes is over the limit of {self.max_bytes}"})
        body = await request.body()
        status, answer = await asyncio.get_running_loop().run_in_executor(None, self.answer, body)
        return reply(status, answer)


def deploy(ray, replicas: int = 1, host: str = "127.0.0.1", port: int = 8000, **settings) -> str:
    """Start the Serve application on the Ray ``ray`` is connected to; returns its URL."""
    from ray import serve

    gpus = cluster_gpus(ray)
    serve.start(http_options={"host": host, "port": int(port), "request_timeout_s": REQUEST_TIMEOUT})
    options = {"num_gpus": 1} if gpus else {"num_cpus": 1}
    if gpus:
        settings["device"] = "cuda"
    app = serve.deployment(PoseReplica, name="pose", num_replicas=int(replicas), max_ongoing_requests=MAX_ONGOING,
                           max_queued_requests=MAX_QUEUED, ray_actor_options=options).bind(**settings)
    serve.run(app, name=APP, route_prefix=ROUTE, blocking=False)
    return f"http://{host}:{int(port)}{ROUTE}"


def shutdown() -> None:
    from ray import serve

    serve.shutdown()


def serve_forever(address: str, replicas: int, host: str, port: int, log=print, **settings) -> None:
    """``serve --ray``: deploy, say where, and serve until interrupted."""
    import time

    with connect(address) as ray:
        url = deploy(ray, replicas, host, port, **settings)
        log(f"pose server on Ray Serve: {url} ({replicas} replica(s)); clients: --backend rayserve --server {url}")
        try:
            while True:
                time.sleep(3600)
        finally:
            shutdown()
