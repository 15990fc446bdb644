"""What a hand pose backend returns for one hand in one frame, and left/right mirroring.

Coordinates: image pixels with x to the right and y down, continuous, so the image spans
``[0, width] x [0, height]`` (a landmark at normalized ``u`` is at ``u * width``); mirroring the
image left-right maps ``x -> width - x``.

Handedness: :attr:`HandResult.handedness` is MediaPipe's score for the label ``"Right"``,
which MediaPipe computes as ``1 - raw`` from the landmark network's one sigmoid output (its
label map is ``Left, Right`` with a binary classifier). MediaPipe assumes a mirrored, selfie
view: a *right* label on an unmirrored camera image means the person's *left* hand. This is
a well-known source of confusion; :func:`physical_handedness` states it once. The score is
often far from 0 or 1 on photos that do not look like webcam selfies (0.65 on the test photo).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..layout import NUM_KEYPOINTS


@dataclass(frozen=True)
class HandRect:
    """A rotated square crop in image pixels.

    ``center``: (x, y) pixels; ``size``: (width, height) pixels; ``rotation``: radians,
    clockwise on screen (x right, y down). The crop's x axis points along
    ``(cos rotation, sin rotation)``; rotation 0 is an upright crop. For a hand crop the
    rotation turns the wrist -> middle-finger direction to point up in the crop.
    """

    center: tuple[float, float]
    size: tuple[float, float]
    rotation: float

    def corners(self) -> np.ndarray:
        """(4, 2) corners in image pixels: top-left, top-right, bottom-right, bottom-left of the crop."""
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        half = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64) * np.asarray(self.size) / 2
        rot = np.array([[c, -s], [s, c]])
        return half @ rot.T + np.asarray(self.center)

    def mirrored(self, width: float) -> "HandRect":
        """The same crop in the left-right mirrored image (``x -> width - x``)."""
        return HandRect((width - self.center[0], self.center[1]), self.size, -self.rotation)


@dataclass(frozen=True)
class HandResult:
    """One hand in one frame.

    image_landmarks: (21, 3) float64, canonical layout (``smashg_torch.layout``): x, y in image
        pixels; z on the same pixel scale, relative to the wrist (the wrist's z is about 0,
        smaller is nearer the camera).
    world_landmarks: (21, 3) float64 metres, right-handed camera-aligned axes (x right, y down,
        z away from the camera), origin near the hand's centre; wrist to middle-finger base
        is about 0.09 m.
    presence: hand presence score in [0, 1] from the landmark network.
    handedness: MediaPipe's score for ``"Right"`` in [0, 1] (selfie convention; see the module
        docstring).
    image_size: (width, height) of the frame in pixels.
    rect: the crop the landmarks were read from.
    tracked: True when the crop came from the previous frame's landmarks, False from a palm
        detection.
    """

    image_landmarks: np.ndarray
    world_landmarks: np.ndarray
    presence: float
    handedness: float
    image_size: tuple[int, int]
    rect: HandRect | None = None
    tracked: bool = False

    def __post_init__(self):
        for name in ("image_landmarks", "world_landmarks"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != (NUM_KEYPOINTS, 3):
                raise ValueError(f"HandResult.{name}: expected ({NUM_KEYPOINTS}, 3), got {arr.shape}")
            object.__setattr__(self, name, arr)

    @property
    def label(self) -> str:
        """MediaPipe's handedness label, ``"Right"`` or ``"Left"`` (selfie convention)."""
        return "Right" if self.handedness >= 0.5 else "Left"


def mirror_landmarks(points: np.ndarray, width: float | None = None) -> np.ndarray:
    """Reflect keypoints left-right. points: (..., K, 2|3).

    ``width`` given: image pixels, ``x -> width - x``. ``width`` None: world coordinates,
    ``x -> -x``. y and z are unchanged. Applying it twice gives the input back.
    """
    out = np.array(points, dtype=np.float64, copy=True)
    if out.ndim < 2 or out.shape[-1] not in (2, 3):
        raise ValueError(f"mirror_landmarks: expected (..., K, 2|3), got {out.shape}")
    out[..., 0] = (width - out[..., 0]) if width is not None else -out[..., 0]
    return out


def mirror_hand(result: HandResult) -> HandResult:
    """The hand as it appears in the left-right mirrored frame: a right hand becomes a left one.

    Image x -> width - x, world x -> -x, the crop mirrored, handedness -> 1 - handedness (so
    the label swaps). Use it to bring right hands into the left-hand convention (or back):
    ``mirror_hand(mirror_hand(r))`` equals ``r``.
    """
    width = result.image_size[0]
    return replace(
        result,
        image_landmarks=mirror_landmarks(result.image_landmarks, width),
        world_landmarks=mirror_landmarks(result.world_landmarks),
        handedness=1.0 - result.handedness,
        rect=None if result.rect is None else result.rect.mirrored(width),
    )


def physical_handedness(result: HandResult, mirrored_input: bool) -> str:
    """Which hand it really is: ``"right"`` or ``"left"``.

    MediaPipe's label assumes a mirrored (selfie) frame; on an unmirrored camera frame
    (``mirrored_input=False``) its ``"Right"`` means the person's left hand.
    """
    right = result.handedness >= 0.5
    return "right" if right == mirrored_input else "left"
