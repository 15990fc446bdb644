"""MediaPipe's hand pipeline on onnxruntime + OpenCV + numpy (no MediaPipe, no TensorFlow).

Per frame (detection mode):

1. palm detection: the frame letterboxed (zero padding) into 192x192 RGB in [0, 1]; 2016
   SSD anchors decoded to boxes and 7 palm keypoints; weighted NMS (:mod:`.palm`);
2. hand crop: the palm box rotated so wrist -> middle-finger base points up, shifted towards
   the fingers, squared and scaled 2.6x (:func:`.crop.rect_from_palm`);
3. landmarks: the crop resampled to 224x224 RGB in [0, 1] (edge pixels repeated outside the
   frame) through ``hand_landmark_full`` or ``hand_landmark_lite``; the 21 landmarks mapped
   back to the frame, the world landmarks rotated by the crop's rotation.

Tracking mode (``tracking=True``) skips 1-2 when the previous frame gave a hand: the crop comes
from the previous landmarks (:func:`.crop.rect_from_landmarks`); when the presence score
drops below ``min_presence`` the hand is dropped and the palm detector runs again on the
same frame. Call :meth:`MediaPipeHands.reset` between unrelated clips.

Small hands (``tile_search``): the palm detector sees the whole frame at 192 pixels, so a hand
far from the camera (a fist under about 60 pixels in a 640x480 frame) is too small for it.
When it finds no palm in the whole frame, it looks again in overlapping tiles, each
``1.25 / tile_search`` of the frame's width and height on a ``(tile_search + 1)``-square grid,
so a palm is seen at about ``tile_search`` times its size: on a video (tracking) one tile per
frame without a hand, in turn (the cost of a second detection, not nine; a far hand is found
within a grid's worth of frames), on a single image (no tracking) every tile at once.

The ONNX files are converted from MediaPipe 0.10.21 by ``tools/convert_mediapipe.py`` and
ship in ``smashg_torch/pose/models/`` (Apache-2.0, see ``LICENSE-mediapipe.md`` there).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from ..errors import ConfigError, SmashgError
from .backend import register_backend
from .crop import crop_image, crop_to_image, rect_from_landmarks, rect_from_palm
from .palm import PALM_INPUT_SIZE, PALM_MIDDLE_MCP, PALM_WRIST, PalmDetection, decode_palms, ssd_anchors, weighted_nms
from .result import HandRect, HandResult

MODEL_DIR = Path(__file__).resolve().parent / "models"
PALM_MODEL = "palm_detection_full.onnx"
LANDMARK_MODELS = {"full": "hand_landmark_full.onnx", "lite": "hand_landmark_lite.onnx"}
LANDMARK_INPUT_SIZE = 224
#: MediaPipe divides the network's z by 0.4 (its ``normalize_z``, for the z range of the
#: training data) on top of the crop -> image scaling
LANDMARK_Z_SCALE = 1 / 0.4


class PoseModelError(SmashgError, FileNotFoundError):
    """A pose model file is missing or cannot be loaded."""


class ImageInputError(SmashgError, ValueError):
    """The frame given to a pose estimator is not an image."""


def as_bgr_image(frame) -> np.ndarray:
    """Check a frame: (H, W, 3) uint8 BGR; (H, W) gray and (H, W, 4) BGRA are converted."""
    if not isinstance(frame, np.ndarray):
        hint = " (read the file first, e.g. cv2.imread(path))" if isinstance(frame, (str, Path)) else ""
        raise ImageInputError(f"expected an image as a numpy array (H, W, 3) uint8 BGR, got {type(frame).__name__}{hint}")
    if frame.dtype != np.uint8:
        raise ImageInputError(f"expected a uint8 image (H, W, 3) BGR, got dtype {frame.dtype}")
    if frame.ndim == 2:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    elif frame.ndim == 3 and frame.shape[2] == 4:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.shape[0] < 2 or frame.shape[1] < 2:
        raise ImageInputError(f"expected an image (H, W, 3) uint8 BGR, got shape {frame.shape}")
    return frame


def default_providers() -> list[str]:
    """CUDA first when this onnxruntime build has it (``onnxruntime-gpu``), then the CPU."""
    import onnxruntime as ort

    available = ort.get_available_providers()
    return [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in available]



def providers_for(device: str) -> list[str]:
    """onnxruntime providers for ``--device cpu|cuda`` (the commands' and the server's option)."""
    if device == "cpu":
        return ["CPUExecutionProvider"]
    if device == "cuda":
        import onnxruntime as ort

        if "CUDAExecutionProvider" not in ort.get_available_providers():
            raise ConfigError("--device cuda: this onnxruntime has no CUDAExecutionProvider (install onnxruntime-gpu)")
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    raise ConfigError(f"--device must be cpu or cuda, got {device!r}")


def load_session(path, providers: Sequence | None = None, num_threads: int | None = None):
    """An onnxruntime session for ``path``; ``providers`` as onnxruntime takes them
    (names or (name, options) pairs), default :func:`default_providers`."""
    import onnxruntime as ort

    path = Path(path)
    if not path.is_file():
        raise PoseModelError(
            f"pose model not found: {path}. The MediaPipe models ship in {MODEL_DIR}; "
            "regenerate them with tools/convert_mediapipe.py"
        )
    options = ort.SessionOptions()
    if num_threads:
        options.intra_op_num_threads = num_threads
    try:
        return ort.InferenceSession(str(path), sess_options=options, providers=list(providers or default_providers()))
    except Exception as exc:  # onnxruntime raises its own exception types
        raise PoseModelError(f"cannot load pose model {path}: {exc}") from exc


class _Model:
    """One onnxruntime session with a single image input, NCHW or NHWC."""

    def __init__(self, path, providers, num_threads):
        self.session = load_session(path, providers, num_threads)
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        self.channels_first = inp.shape[1] == 3
        self.output_names = [o.name for o in self.session.get_outputs()]
        self.providers = self.session.get_providers()

    def __call__(self, image_rgb01: np.ndarray) -> dict[str, np.ndarray]:
        x = image_rgb01.transpose(2, 0, 1) if self.channels_first else image_rgb01
        out = self.session.run(None, {self.input_name: np.ascontiguousarray(x[None], dtype=np.float32)})
        return dict(zip(self.output_names, out))


class MediaPipeHands:
    """MediaPipe's hand landmarker (palm detector + landmark network) on onnxruntime.

    landmark_model: ``"full"`` (more accurate) or ``"lite"`` (faster); the palm detector is
        always ``palm_detection_full``.
    providers: onnxruntime execution providers, default CUDA when available, else CPU.
    tracking: crop each frame from the previous frame's landmarks (video); False runs the palm
        detector on every frame (unrelated images).
    max_hands: how many hands to return at most (most confident palm first).
    min_detection_score: palm score threshold; min_presence: hand presence threshold.
    model_dir: folder holding the .onnx files (default: the ones shipped with the package).
    num_threads: onnxruntime intra-op threads (default: onnxruntime's choice, one per core;
        on a CPU busy with other work, 1 is often faster).
    tile_search: zoom of the tiles searched when the whole frame shows no palm (see the module
        docstring); 0 turns the search off.
    """

    def __init__(
        self,
        landmark_model: str = "full",
        *,
        providers: Sequence | None = None,
        tracking: bool = False,
        max_hands: int = 1,
        min_detection_score: float = 0.5,
        min_presence: float = 0.5,
        nms_iou: float = 0.3,
        model_dir=None,
        num_threads: int | None = None,
        tile_search: int = 2,
    ):
        if not isinstance(tile_search, int) or isinstance(tile_search, bool) or tile_search < 0:
            raise ConfigError(f"tile_search must be an integer >= 0 (0: off), got {tile_search!r}")
        self.tile_search = tile_search
        self._next_tile = 0
        if landmark_model not in LANDMARK_MODELS:
            raise ConfigError(f"landmark_model must be one of {sorted(LANDMARK_MODELS)}, got {landmark_model!r}")
        model_dir = Path(model_dir) if model_dir is not None else MODEL_DIR
        self.palm_model = _Model(model_dir / PALM_MODEL, providers, num_threads)
        self.landmark_model = _Model(model_dir / LANDMARK_MODELS[landmark_model], providers, num_threads)
        self.landmark_variant = landmark_model
        self.tracking = tracking
        self.max_hands = max_hands
        self.min_detection_score = min_detection_score
        self.min_presence = min_presence
        self.nms_iou = nms_iou
        self.anchors = ssd_anchors()
        self._tracked: list[HandRect] = []
        # MediaPipe's export order: image landmarks (1, 63), presence (1, 1), handedness (1, 1),
        # world landmarks (1, 63)
        outputs = self.landmark_model.session.get_outputs()
        if [int(np.prod(o.shape[1:])) for o in outputs] != [63, 1, 1, 63]:
            raise PoseModelError(f"{LANDMARK_MODELS[landmark_model]}: expected outputs of sizes 63, 1, 1, 63, got "
                                 f"{[o.shape for o in outputs]}")
        self._lm_names = dict(zip(("image", "presence", "handedness", "world"), self.landmark_model.output_names))

    @property
    def providers(self) -> list[str]:
        return self.landmark_model.providers

    def reset(self) -> None:
        """Forget the tracked hands (the next frame runs the palm detector)."""
        self._tracked = []
        self._next_tile = 0

    def tiles(self, width: int, height: int) -> list[tuple[int, int, int, int]]:
        """The tiles ``(x0, y0, w, h)`` (pixels) of the small-hand search (none when it is off)."""
        z = self.tile_search
        if z < 1:
            return []
        tw, th = min(width, int(round(1.25 * width / z))), min(height, int(round(1.25 * height / z)))
        xs = np.linspace(0, width - tw, z + 1).round().astype(int)
        ys = np.linspace(0, height - th, z + 1).round().astype(int)
        return [(int(x), int(y), tw, th) for y in ys for x in xs]

    def tile_rects(self, frame_rgb: np.ndarray, tiles) -> list[HandRect]:
        """Hand crops (frame pixels) from palm detection inside each tile, most confident first."""
        found = []
        for x0, y0, tw, th in tiles:
            tile = np.ascontiguousarray(frame_rgb[y0:y0 + th, x0:x0 + tw])
            for palm in self.detect_palms(tile):
                r = self.palm_to_rect(palm, (tw, th))
                found.append((palm.score, HandRect((r.center[0] + x0, r.center[1] + y0), r.size, r.rotation)))
        found.sort(key=lambda t: -t[0])
        return [r for _, r in found]

    # --- stages -------------------------------------------------------------------------
    def detect_palms(self, frame_rgb: np.ndarray) -> list[PalmDetection]:
        """Palm detections (normalized to the letterboxed 192 square), best first.

        frame_rgb: (H, W, 3) uint8 RGB.
        """
        h, w = frame_rgb.shape[:2]
        square = self._letterbox_rect(w, h)
        tensor = crop_image(frame_rgb, square, (PALM_INPUT_SIZE, PALM_INPUT_SIZE), border=cv2.BORDER_CONSTANT)
        out = self.palm_model(tensor.astype(np.float32) / 255.0)
        raw_boxes, raw_scores = (out[n] for n in self.palm_model.output_names)
        if raw_boxes.shape[-1] == 1:  # the export orders them regressors, classificators
            raw_boxes, raw_scores = raw_scores, raw_boxes
        boxes, keypoints, scores = decode_palms(raw_boxes[0], raw_scores[0], self.anchors)
        return weighted_nms(boxes, keypoints, scores, self.min_detection_score, self.nms_iou)

    @staticmethod
    def _letterbox_rect(width: int, height: int) -> HandRect:
        side = float(max(width, height))
        return HandRect((width / 2, height / 2), (side, side), 0.0)

    def palm_to_rect(self, palm: PalmDetection, image_size: tuple[int, int]) -> HandRect:
        """The hand crop (image pixels) for one palm detection."""
        square = self._letterbox_rect(*image_size)
        side = square.size[0]
        box = np.asarray(palm.box) * PALM_INPUT_SIZE
        kps = crop_to_image(np.asarray(palm.keypoints) * PALM_INPUT_SIZE, square, (PALM_INPUT_SIZE, PALM_INPUT_SIZE))
        centre = crop_to_image((box[:2] + box[2:]) / 2, square, (PALM_INPUT_SIZE, PALM_INPUT_SIZE))
        size = (palm.box[2:] - palm.box[:2]) * side
        return rect_from_palm(centre, size, kps[PALM_WRIST], kps[PALM_MIDDLE_MCP])

    def detect(self, frame_bgr: np.ndarray) -> list[HandRect]:
        """Hand crops from palm detection, most confident first (at most ``max_hands``)."""
        frame_bgr = as_bgr_image(frame_bgr)
        rgb = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB)
        h, w = rgb.shape[:2]
        return [self.palm_to_rect(p, (w, h)) for p in self.detect_palms(rgb)[: self.max_hands]]

    def landmarks_in_rect(self, frame_rgb: np.ndarray, rect: HandRect, tracked: bool = False) -> HandResult:
        """Run the landmark network on one crop. frame_rgb: (H, W, 3) uint8 RGB."""
        size = (LANDMARK_INPUT_SIZE, LANDMARK_INPUT_SIZE)
        crop = crop_image(frame_rgb, rect, size)
        out = self.landmark_model(crop.astype(np.float32) / 255.0)
        names = self._lm_names
        lm = out[names["image"]].reshape(21, 3).astype(np.float64)
        world = out[names["world"]].reshape(21, 3).astype(np.float64)
        presence = float(out[names["presence"]].reshape(-1)[0])
        raw_handedness = float(out[names["handedness"]].reshape(-1)[0])

        image = np.empty_like(lm)
        image[:, :2] = crop_to_image(lm[:, :2], rect, size)
        image[:, 2] = lm[:, 2] / size[0] * rect.size[0] * LANDMARK_Z_SCALE
        c, s = math.cos(rect.rotation), math.sin(rect.rotation)
        world[:, :2] = world[:, :2] @ np.array([[c, -s], [s, c]]).T
        h, w = frame_rgb.shape[:2]
        return HandResult(
            image_landmarks=image,
            world_landmarks=world,
            presence=presence,
            handedness=1.0 - raw_handedness,  # MediaPipe: label map (Left, Right), binary classifier
            image_size=(w, h),
            rect=rect,
            tracked=tracked,
        )

    # --- per frame ----------------------------------------------------------------------
    def estimate_all(self, frame_bgr: np.ndarray) -> list[HandResult]:
        """Up to ``max_hands`` hands in one frame, most confident palm first (tracked ones first)."""
        frame_bgr = as_bgr_image(frame_bgr)
        rgb = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB)
        h, w = rgb.shape[:2]
        hands: list[HandResult] = []
        if self.tracking:
            for rect in self._tracked:
                hand = self.landmarks_in_rect(rgb, rect, tracked=True)
                if hand.presence >= self.min_presence:
                    hands.append(hand)
        if len(hands) < self.max_hands:
            self._add_hands(rgb, [self.palm_to_rect(p, (w, h)) for p in self.detect_palms(rgb)], hands)
        if not hands and self.tile_search:  # no hand at all: look for a small one, tile by tile
            tiles = self.tiles(w, h)
            if self.tracking:  # a video: one tile per frame, in turn
                tiles, self._next_tile = [tiles[self._next_tile % len(tiles)]], (self._next_tile + 1) % len(tiles)
            self._add_hands(rgb, self.tile_rects(rgb, tiles), hands)
        self._tracked = [rect_from_landmarks(hand.image_landmarks) for hand in hands] if self.tracking else []
        return hands

    def _add_hands(self, rgb: np.ndarray, rects: list[HandRect], hands: list[HandResult]) -> None:
        """Run the landmarks on each crop not overlapping a hand already found, keeping those
        present, until ``max_hands``."""
        for rect in rects:
            if len(hands) >= self.max_hands:
                break
            if any(_overlap(rect, other.rect) > 0.5 for other in hands):
                continue  # a hand already tracked
            hand = self.landmarks_in_rect(rgb, rect)
            if hand.presence >= self.min_presence:
                hands.append(hand)

    def estimate(self, frame_bgr: np.ndarray) -> HandResult | None:
        """The first hand of :meth:`estimate_all`, or None. frame_bgr: (H, W, 3) uint8 BGR."""
        hands = self.estimate_all(frame_bgr)
        return hands[0] if hands else None


def _overlap(a: HandRect, b: HandRect) -> float:
    """IoU of the axis-aligned bounding boxes of two rotated rects."""
    from .palm import box_iou

    ca, cb = a.corners(), b.corners()
    box_a = np.concatenate([ca.min(axis=0), ca.max(axis=0)])
    box_b = np.concatenate([cb.min(axis=0), cb.max(axis=0)])
    return float(box_iou(box_a, box_b[None])[0])


@register_backend("mediapipe")
def _mediapipe_full(landmark_model: str = "full", *, providers=None, tracking: bool = False, num_threads: int | None = None,
                    **options) -> MediaPipeHands:
    return MediaPipeHands(landmark_model, providers=providers, tracking=tracking, num_threads=num_threads, **options)


@register_backend("mediapipe-lite")
def _mediapipe_lite(*, providers=None, tracking: bool = False, num_threads: int | None = None, **options) -> MediaPipeHands:
    return MediaPipeHands("lite", providers=providers, tracking=tracking, num_threads=num_threads, **options)
