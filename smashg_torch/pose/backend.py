"""The hand pose backend protocol and its registry.

A backend is one small class with ``estimate(frame_bgr) -> HandResult | None``, registered by
name; nothing else needs to change to add one. For example a Zimmermann & Brox network
exported to ONNX can reuse the MediaPipe palm detector and crop, and convert its keypoints at
the edge::

    from smashg_torch.layout import from_zimmermann
    from smashg_torch.pose import HandResult, MediaPipeHands, create_backend, load_session, register_backend
    from smashg_torch.pose.crop import crop_image, crop_to_image

    @register_backend("zimmermann")
    class ZimmermannBackend:
        def __init__(self, model_path, providers=None):
            self.detector = MediaPipeHands(providers=providers)
            self.session = load_session(model_path, providers)
        def estimate(self, frame_bgr):
            rects = self.detector.detect(frame_bgr)          # palm -> rotated hand crops
            if not rects:
                return None
            crop = crop_image(frame_bgr, rects[0], (256, 256))
            uv, xyz = ...                                      # run self.session on crop
            uv, xyz = from_zimmermann(uv), from_zimmermann(xyz)  # -> canonical order
            ...                                                # crop_to_image(uv, rects[0], (256, 256))
            return HandResult(...)

    backend = create_backend("zimmermann", model_path="hand3d.onnx")
"""
from __future__ import annotations

import importlib
import inspect
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from ..errors import ConfigError
from .result import HandResult


@runtime_checkable
class PoseBackend(Protocol):
    """Estimates one hand per frame. ``frame_bgr``: (H, W, 3) uint8, OpenCV's BGR order."""

    def estimate(self, frame_bgr: np.ndarray) -> HandResult | None:
        """The most confident hand in the frame, or None when there is none."""
        ...


BACKEND_REGISTRY: dict[str, Callable[..., PoseBackend]] = {}
#: backends shipped with the package: name -> module that registers it when imported
BUILTIN_BACKENDS = {
    "mediapipe": "smashg_torch.pose.estimator",
    "mediapipe-lite": "smashg_torch.pose.estimator",
    "remote": "smashg_torch.pose.remote",
    "rayserve": "smashg_torch.pose.http_client",
}
#: the backends that talk to a server (--server)
SERVER_BACKENDS = ("remote", "rayserve")


def register_backend(name: str) -> Callable[[Callable[..., PoseBackend]], Callable[..., PoseBackend]]:
    """Decorator: make a backend class (or factory) available as ``create_backend(name, ...)``."""

    def wrap(factory):
        BACKEND_REGISTRY[name] = factory
        return factory

    return wrap


def available_backends() -> tuple[str, ...]:
    return tuple(sorted(set(BACKEND_REGISTRY) | set(BUILTIN_BACKENDS)))


def create_backend(name: str, **kwargs) -> PoseBackend:
    """Build the backend registered as ``name`` with keyword arguments ``kwargs``."""
    if name not in BACKEND_REGISTRY and name in BUILTIN_BACKENDS:
        importlib.import_module(BUILTIN_BACKENDS[name])
    if name not in BACKEND_REGISTRY:
        raise ConfigError(f"unknown pose backend {name!r}; available: {', '.join(available_backends())}")
    return BACKEND_REGISTRY[name](**kwargs)


def _accepts(factory, name: str) -> bool:
    """Does ``factory`` name a parameter ``name`` (a ``**kwargs`` alone does not count: such a
    factory is given only the settings it names)?"""
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return False
    return name in params and params[name].kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)


def make_backend(name: str, *, tracking: bool = True, device: str = "cpu", threads: int | None = None,
                 server: str | None = None, token: str | None = None, timeout: float = 60.0, **options) -> PoseBackend:
    """The backend ``name`` with the settings of ``extract`` and ``live`` (``--device``,
    ``--threads``, ``--server``, ``--token``, tracking), each passed only to a backend that takes
    it -- ``device`` as onnxruntime ``providers``, ``threads`` as ``num_threads`` -- so that a
    backend registered with fewer options (the worked example above) is built the same way.
    ``options`` go to the backend as they are."""
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ConfigError(f"--threads must be an integer >= 1, got {threads!r}")
    if name in SERVER_BACKENDS and not server:
        raise ConfigError(f"--backend {name} needs --server " + ("HOST:PORT" if name == "remote" else "http://HOST:PORT/"))
    if name not in SERVER_BACKENDS and server:
        raise ConfigError(f"--server is only for --backend {' or '.join(SERVER_BACKENDS)} (got --backend {name})")
    if name not in BACKEND_REGISTRY and name in BUILTIN_BACKENDS:
        importlib.import_module(BUILTIN_BACKENDS[name])
    if name not in BACKEND_REGISTRY:
        raise ConfigError(f"unknown pose backend {name!r}; available: {', '.join(available_backends())}")
    factory = BACKEND_REGISTRY[name]
    offered = {"tracking": tracking, "server": server, "token": token, "timeout": timeout, "num_threads": threads}
    if _accepts(factory, "providers"):
        from .estimator import providers_for

        offered["providers"] = providers_for(device)
    kwargs = {k: v for k, v in offered.items() if _accepts(factory, k)}
    return factory(**kwargs, **options)
