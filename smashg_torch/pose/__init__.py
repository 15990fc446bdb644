"""Hand pose from RGB frames: 21 image landmarks (pixels) and 21 world landmarks (metres) per hand.

In: BGR frames (numpy images; or videos and image folders on disk, for :mod:`.extract`; or
JPEG/PNG over TCP, for :mod:`.server`). Out: :class:`HandResult` per frame (or None), and from
:func:`.extract.extract` a dataset of keypoint clips (:mod:`smashg_torch.data.dataset`).

The shipped backend is MediaPipe's hand landmarker (palm detector + landmark network,
converted to ONNX) running on onnxruntime + OpenCV + numpy::

    import cv2
    from smashg_torch.pose import MediaPipeHands

    hands = MediaPipeHands("full", tracking=True)      # or "lite"; providers=[...] for CUDA
    result = hands.estimate(cv2.imread("hand.jpg"))    # HandResult or None
    result.image_landmarks   # (21, 3) pixels, canonical (MediaPipe) order
    result.world_landmarks   # (21, 3) metres

Other networks plug in behind :class:`PoseBackend` (see :mod:`smashg_torch.pose.backend`).
Modules: ``estimator`` (MediaPipeHands, onnxruntime providers), ``palm``/``crop``/``result``
(its pieces), ``filters`` (one-euro smoothing), ``server`` (the pose server of ``python -m
smashg_torch.serve``), ``wire`` (its wire format), ``remote`` (its client, the ``remote``
backend), ``extract`` (videos -> clips, of ``python -m smashg_torch.extract``), ``benchmark``.
"""
from .backend import BACKEND_REGISTRY, PoseBackend, available_backends, create_backend, register_backend
from .estimator import ImageInputError, MediaPipeHands, PoseModelError, default_providers, load_session
from .result import HandRect, HandResult, mirror_hand, mirror_landmarks, physical_handedness

__all__ = [
    "BACKEND_REGISTRY", "HandRect", "HandResult", "ImageInputError", "MediaPipeHands", "PoseBackend", "PoseModelError",
    "available_backends", "create_backend", "default_providers", "load_session", "mirror_hand", "mirror_landmarks",
    "physical_handedness", "register_backend",
]
