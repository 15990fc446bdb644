"""Hand pose from RGB (smashg_torch.pose): anchors, decoding, crops, mirroring, and the ONNX
pipeline against MediaPipe 0.10.21's own output on a real photo."""
import json
import math

import cv2
import numpy as np
import pytest
from conftest import FIXTURES

from smashg_torch.errors import ConfigError
from smashg_torch.pose import (
    HandRect, HandResult, ImageInputError, MediaPipeHands, PoseBackend, PoseModelError, available_backends,
    create_backend, mirror_hand, mirror_landmarks, physical_handedness, register_backend,
)
from smashg_torch.pose.backend import BACKEND_REGISTRY
from smashg_torch.pose.crop import crop_image, crop_to_image, image_to_crop, rect_from_landmarks, rect_from_palm
from smashg_torch.pose.palm import decode_palms, ssd_anchors, weighted_nms

PHOTO = FIXTURES / "handSrc.jpg"
REFERENCE = FIXTURES / "handSrc_mediapipe.json"


@pytest.fixture(scope="module")
def photo():
    img = cv2.imread(str(PHOTO))
    assert img is not None and img.shape == (480, 640, 3)
    return img


@pytest.fixture(scope="module")
def reference():
    return json.loads(REFERENCE.read_text())


@pytest.fixture(scope="module")
def full():
    return MediaPipeHands("full", providers=["CPUExecutionProvider"])


def ref_rect(d, width, height) -> HandRect:
    return HandRect((d["x_center"] * width, d["y_center"] * height), (d["width"] * width, d["height"] * height), d["rotation"])


# --- anchors and decoding -------------------------------------------------------------
def test_anchor_count_and_layout():
    a = ssd_anchors()
    assert a.shape == (2016, 4)
    # stride 8: 24x24 cells, 2 anchors each, row-major, centres at (i + 0.5) / 24
    assert np.allclose(a[0, :2], [0.5 / 24, 0.5 / 24]) and np.allclose(a[1], a[0])
    assert np.allclose(a[2, :2], [1.5 / 24, 0.5 / 24])
    assert np.allclose(a[48, :2], [0.5 / 24, 1.5 / 24])  # second row starts after 24 cells x 2
    assert np.allclose(a[1151, :2], [23.5 / 24, 23.5 / 24])
    # stride 16 (three layers on one 12x12 grid): 6 anchors a cell
    assert np.allclose(a[1152:1158, :2], [0.5 / 12, 0.5 / 12])
    assert np.allclose(a[1158, :2], [1.5 / 12, 0.5 / 12])
    assert np.allclose(a[-1, :2], [11.5 / 12, 11.5 / 12])
    assert np.all(a[:, 2:] == 1.0)  # fixed anchor size
    # strides recovered from the spacing of the centres
    assert np.isclose(np.diff(np.unique(a[:1152, 0]))[0] * 192, 8)
    assert np.isclose(np.diff(np.unique(a[1152:, 0]))[0] * 192, 16)


def test_anchor_scales_without_fixed_size():
    a = ssd_anchors(fixed_size=False)
    # layer 0: scale 0.1484375 and sqrt(0.1484375 * scale_1), scale_1 = 0.1484375 + (0.75 - 0.1484375) / 3
    s0, s1 = 0.1484375, 0.1484375 + (0.75 - 0.1484375) / 3
    assert np.allclose(a[0, 2:], s0) and np.allclose(a[1, 2:], math.sqrt(s0 * s1))
    assert np.allclose(a[-1, 2:], math.sqrt(0.75 * 1.0))  # last layer interpolates towards 1


def test_decode_hand_computed():
    anchors = np.array([[0.25, 0.5, 1.0, 1.0], [0.75, 0.75, 1.0, 1.0]])
    raw = np.zeros((2, 18))
    # anchor 0: centre moved by (+19.2, -9.6) px of 192 -> (+0.1, -0.05); size 38.4 x 19.2 px -> 0.2 x 0.1
    raw[0, :4] = [19.2, -9.6, 38.4, 19.2]
    raw[0, 4:6] = [-48.0, 96.0]  # keypoint 0 at anchor + (-0.25, +0.5)
    raw[0, 16:18] = [0.0, 0.0]  # keypoint 6 on the anchor centre
    scores_raw = np.array([0.0, 200.0])  # sigmoid(0) = 0.5; 200 is clipped to 100 before the sigmoid
    boxes, kps, scores = decode_palms(raw, scores_raw, anchors)
    assert np.allclose(boxes[0], [0.35 - 0.1, 0.45 - 0.05, 0.35 + 0.1, 0.45 + 0.05])
    assert np.allclose(kps[0, 0], [0.0, 1.0]) and np.allclose(kps[0, 6], [0.25, 0.5])
    assert np.allclose(boxes[1], [0.75, 0.75, 0.75, 0.75])  # zero size at its anchor
    assert np.allclose(scores, [0.5, 1.0])
    with pytest.raises(ValueError):
        decode_palms(np.zeros((2, 10)), scores_raw, anchors)


def test_weighted_nms_merges_overlaps_by_score():
    boxes = np.array([[0.0, 0.0, 1.0, 1.0], [0.1, 0.0, 1.1, 1.0], [3.0, 3.0, 4.0, 4.0], [5.0, 5.0, 6.0, 6.0]])
    kps = np.repeat(boxes[:, None, :2], 7, axis=1)
    scores = np.array([0.9, 0.6, 0.8, 0.2])
    out = weighted_nms(boxes, kps, scores, min_score=0.5, iou_threshold=0.3)
    assert [round(d.score, 6) for d in out] == [0.9, 0.8]  # best first; 0.2 is below min_score
    # first: score-weighted mean of boxes 0 and 1 (IoU 0.9/1.1 > 0.3): x offset 0.1 * 0.6 / 1.5
    assert np.allclose(out[0].box, [0.04, 0.0, 1.04, 1.0]) and np.allclose(out[0].keypoints[:, 0], 0.04)
    assert np.allclose(out[1].box, boxes[2])


# --- crops ------------------------------------------------------------------------------
@pytest.mark.parametrize("rotation", [0.0, 0.7, -2.5, math.pi])
def test_crop_round_trip(rotation):
    rng = np.random.default_rng(0)
    rect = HandRect((300.0, 210.0), (250.0, 180.0), rotation)
    pts = rng.uniform(0, 640, size=(50, 2))
    crop_pts = image_to_crop(pts, rect, (224, 224))
    assert np.allclose(crop_to_image(crop_pts, rect, (224, 224)), pts, atol=1e-9)
    # the crop's corners land on the rect's corners (top-left, top-right, bottom-right, bottom-left)
    corners = crop_to_image(np.array([[0, 0], [224, 0], [224, 224], [0, 224]]), rect, (224, 224))
    assert np.allclose(corners, rect.corners())


def test_crop_image_samples_rotated_content():
    img = np.zeros((200, 300, 3), np.uint8)
    img[40:60, 200:220] = 255  # a bright square, pixel centres 200..219 x 40..59 (OpenCV: centre (209.5, 49.5))
    rect = HandRect((150.0, 100.0), (200.0, 200.0), math.pi / 2)
    crop = crop_image(img, rect, (100, 100))
    ys, xs = np.nonzero(crop[..., 0] > 128)
    # rotated +90 deg the crop's x axis is the image's +y and its y axis the image's -x: the
    # square, above (-y) and right (+x) of the centre, lands in the crop's top-left quarter
    assert xs.mean() < 50 and ys.mean() < 50
    # mapping the crop's bright centre back gives the square's centre
    assert np.allclose(crop_to_image(np.array([xs.mean(), ys.mean()]), rect, (100, 100)), [209.5, 49.5], atol=1.0)


def test_rect_from_palm_points_fingers_up():
    # wrist below, middle base above: no rotation; box 100 px -> 260 px, shifted up 50 px
    rect = rect_from_palm((200, 300), (100, 100), wrist=(200, 340), middle_mcp=(200, 260))
    assert math.isclose(rect.rotation, 0.0, abs_tol=1e-12)
    assert np.allclose(rect.center, (200, 250)) and np.allclose(rect.size, (260, 260))
    # fingers pointing right: rotation +90 deg, the shift goes right
    rect = rect_from_palm((200, 300), (100, 100), wrist=(160, 300), middle_mcp=(240, 300))
    assert math.isclose(rect.rotation, math.pi / 2) and np.allclose(rect.center, (250, 300))


# --- mirroring --------------------------------------------------------------------------
def _hand(rng):
    return HandResult(
        image_landmarks=rng.uniform(0, 400, (21, 3)), world_landmarks=rng.normal(0, 0.05, (21, 3)),
        presence=0.97, handedness=0.8, image_size=(640, 480), rect=HandRect((100.0, 200.0), (300.0, 300.0), 0.4),
    )


def test_mirror_is_an_involution_and_swaps_handedness():
    hand = _hand(np.random.default_rng(3))
    m = mirror_hand(hand)
    assert hand.label == "Right" and m.label == "Left"
    assert np.allclose(m.image_landmarks[:, 0], 640 - hand.image_landmarks[:, 0])
    assert np.allclose(m.image_landmarks[:, 1:], hand.image_landmarks[:, 1:])
    assert np.allclose(m.world_landmarks[:, 0], -hand.world_landmarks[:, 0])
    assert np.allclose(m.rect.corners()[[1, 0, 3, 2]], np.c_[640 - hand.rect.corners()[:, 0], hand.rect.corners()[:, 1]])
    back = mirror_hand(m)
    assert np.allclose(back.image_landmarks, hand.image_landmarks) and np.allclose(back.world_landmarks, hand.world_landmarks)
    assert back.handedness == pytest.approx(hand.handedness) and back.rect == hand.rect
    pts = np.random.default_rng(4).normal(size=(5, 21, 3))
    assert np.allclose(mirror_landmarks(mirror_landmarks(pts, 640), 640), pts)
    assert physical_handedness(hand, mirrored_input=True) == "right"
    assert physical_handedness(hand, mirrored_input=False) == "left"


def test_mirrored_photo_gives_mirrored_hand(photo, full):
    hand = full.estimate(photo)
    flipped = full.estimate(cv2.flip(photo, 1))
    assert hand is not None and flipped is not None
    expected = mirror_hand(hand)
    assert np.abs(flipped.image_landmarks[:, :2] - expected.image_landmarks[:, :2]).mean() < 3.0
    assert np.linalg.norm(flipped.world_landmarks - expected.world_landmarks, axis=1).mean() < 0.01
    assert (flipped.handedness - 0.5) * (hand.handedness - 0.5) < 0  # the label swaps


# --- the real photo against MediaPipe itself -----------------------------------------------
def _errors(hand, ref):
    px = np.linalg.norm(hand.image_landmarks[:, :2] - np.array(ref["image_landmarks_px"])[:, :2], axis=1)
    mm = 1000 * np.linalg.norm(hand.world_landmarks - np.array(ref["world_landmarks_m"]), axis=1)
    return px, mm


def test_full_pipeline_matches_mediapipe(photo, reference, full):
    assert reference["mediapipe_version"] == "0.10.21"
    ref = reference["full"]
    hand = full.estimate(photo)
    assert hand is not None and not hand.tracked
    px, mm = _errors(hand, ref)
    assert px.mean() < 2.0 and px.max() < 8.0, (px.mean(), px.max())
    assert mm.mean() < 5.0, mm.mean()
    z_ref = np.array(ref["image_landmarks_px"])[:, 2]
    assert np.abs(hand.image_landmarks[:, 2] - z_ref).mean() < 2.0
    assert hand.presence > 0.9
    assert hand.handedness == pytest.approx(ref["handedness"]["score"], abs=0.02) and hand.label == ref["handedness"]["label"]
    # the crop derived from the palm detection is MediaPipe's
    rect = ref_rect(ref["hand_rect_from_palm"], 640, 480)
    assert np.allclose(hand.rect.center, rect.center, atol=1.0) and np.allclose(hand.rect.size, rect.size, atol=1.0)
    assert hand.rect.rotation == pytest.approx(rect.rotation, abs=2e-3)
    # wrist to middle-finger base is a hand's length scale: about 9 cm
    assert 0.06 < np.linalg.norm(hand.world_landmarks[9] - hand.world_landmarks[0]) < 0.12


def test_lite_landmarks_match_mediapipe_on_its_crop(photo, reference):
    # MediaPipe's lite graph also swaps in palm_detection_lite (not shipped), so compare the
    # landmark stage on MediaPipe's own crop
    ref = reference["lite"]
    lite = MediaPipeHands("lite", providers=["CPUExecutionProvider"])
    hand = lite.landmarks_in_rect(cv2.cvtColor(photo, cv2.COLOR_BGR2RGB), ref_rect(ref["hand_rect_from_palm"], 640, 480))
    px, mm = _errors(hand, ref)
    assert px.mean() < 2.0 and mm.mean() < 5.0, (px.mean(), mm.mean())
    assert _errors(lite.estimate(photo), ref)[0].mean() < 8.0  # with the full palm detector's crop


def test_tracking_crop_matches_mediapipe(reference):
    for variant in ("full", "lite"):
        ref = reference[variant]
        rect = rect_from_landmarks(np.array(ref["image_landmarks_px"]))
        expected = ref_rect(ref["hand_rect_from_landmarks"], 640, 480)
        assert np.allclose(rect.center, expected.center, atol=0.05) and np.allclose(rect.size, expected.size, atol=0.05)
        assert rect.rotation == pytest.approx(expected.rotation, abs=1e-5)


def test_tracking_follows_a_shifted_photo(photo, reference):
    tracker = MediaPipeHands("full", tracking=True, providers=["CPUExecutionProvider"])
    ref = np.array(reference["full"]["image_landmarks_px"])[:, :2]
    calls = {"palm": 0}
    detect = tracker.detect_palms

    def counting(rgb):
        calls["palm"] += 1
        return detect(rgb)

    tracker.detect_palms = counting
    for i, (dx, dy) in enumerate([(0, 0), (4, 2), (8, -3), (12, 1)]):
        frame = cv2.warpAffine(photo, np.float32([[1, 0, dx], [0, 1, dy]]), (640, 480), borderMode=cv2.BORDER_REPLICATE)
        hand = tracker.estimate(frame)
        assert hand is not None and hand.tracked == (i > 0) and hand.presence > 0.9
        err = np.linalg.norm(hand.image_landmarks[:, :2] - (ref + [dx, dy]), axis=1)
        # the wrist and thumb base sit on the photo's left edge, where the arm is cut off: the
        # network places them up to ~40 px apart depending on the crop (the tracking crop is
        # larger than the palm one); the rest of the hand follows the shift closely
        assert err[2:].mean() < 4.0 and err.max() < 60.0, (i, err[2:].mean(), err.max())
    assert calls["palm"] == 1  # detection only on the first frame
    # no hand: presence drops, the tracker re-detects (the whole frame, then one tile of the
    # small-hand search), finds nothing and forgets the hand
    assert tracker.estimate(np.full((480, 640, 3), 127, np.uint8)) is None
    assert calls["palm"] == 3 and tracker._tracked == []
    assert tracker.estimate(photo) is not None and calls["palm"] == 4


# --- errors and the backend registry ------------------------------------------------------------
def test_bad_inputs_and_missing_models(full, tmp_path):
    with pytest.raises(ImageInputError, match="cv2.imread"):
        full.estimate(str(PHOTO))
    with pytest.raises(ImageInputError, match="uint8"):
        full.estimate(np.zeros((48, 64, 3), np.float32))
    with pytest.raises(ImageInputError, match="shape"):
        full.estimate(np.zeros((48, 64, 2), np.uint8))
    assert full.estimate(np.zeros((48, 64), np.uint8)) is None  # gray is converted
    with pytest.raises(PoseModelError, match="convert_mediapipe"):
        MediaPipeHands(model_dir=tmp_path)
    with pytest.raises(ConfigError):
        MediaPipeHands("huge")


def test_backend_registry(photo):
    assert {"mediapipe", "mediapipe-lite"} <= set(available_backends())
    backend = create_backend("mediapipe-lite", providers=["CPUExecutionProvider"])
    assert isinstance(backend, PoseBackend) and backend.landmark_variant == "lite"
    with pytest.raises(ConfigError, match="unknown pose backend"):
        create_backend("nope")

    @register_backend("constant-test")
    class Constant:
        def estimate(self, frame_bgr):
            h, w = frame_bgr.shape[:2]
            return HandResult(np.zeros((21, 3)), np.zeros((21, 3)), 1.0, 0.5, (w, h))

    try:
        hand = create_backend("constant-test").estimate(photo)
        assert isinstance(hand, HandResult) and hand.image_size == (640, 480)
    finally:
        del BACKEND_REGISTRY["constant-test"]


def _small_hand(photo, scale=0.11, at=(380, 250)):
    """The photo's hand shrunk to about 60 pixels, pasted off-centre into a plain frame of the
    photo's size, and where its landmarks should be (from the full-size photo's)."""
    small = cv2.resize(photo, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    frame = np.empty_like(photo)
    frame[:] = photo.reshape(-1, 3).mean(axis=0)
    x0, y0 = at
    frame[y0:y0 + small.shape[0], x0:x0 + small.shape[1]] = small
    return frame, scale, np.array(at, dtype=float)


def test_tile_search_finds_a_hand_too_small_for_the_whole_frame(photo, full):
    ref = full.estimate(photo).image_landmarks[:, :2]
    frame, scale, at = _small_hand(photo)
    expected = ref * scale + at
    off = MediaPipeHands("full", providers=["CPUExecutionProvider"], tile_search=0)
    assert off.estimate(frame) is None  # too small for the detector's view of the whole frame
    hand = full.estimate(frame)  # a single image: every tile at once
    assert hand is not None
    assert np.abs(hand.image_landmarks[:, :2] - expected).mean() < 2.0
    # a video: one tile per frame without a hand, so it is found within a grid's worth of frames,
    # and tracked from then on
    video = MediaPipeHands("full", providers=["CPUExecutionProvider"], tracking=True)
    n_tiles = len(video.tiles(frame.shape[1], frame.shape[0]))
    assert n_tiles == 9
    found = [video.estimate(frame) for _ in range(n_tiles + 1)]
    first = next(i for i, h in enumerate(found) if h is not None)
    assert first < n_tiles and found[-1] is not None and found[-1].tracked
    assert np.abs(found[-1].image_landmarks[:, :2] - expected).mean() < 2.0
    with pytest.raises(ConfigError, match="tile_search"):
        MediaPipeHands("full", providers=["CPUExecutionProvider"], tile_search=-1)


def test_make_backend_passes_a_backend_only_the_settings_it_takes():
    """A backend registered as backend.py's worked example registers one (``model_path``,
    ``providers``; no ``tracking`` or ``num_threads``) is built by the settings extract and live
    pass, without a TypeError; one that names ``tracking`` gets it."""
    from smashg_torch.pose.backend import BACKEND_REGISTRY, make_backend

    made = {}

    @register_backend("example-test")
    class ExampleBackend:
        def __init__(self, model_path="hand3d.onnx", providers=None):
            made["example"] = (model_path, providers)

        def estimate(self, frame_bgr):
            return None

    @register_backend("tracking-test")
    class TrackingBackend:
        def __init__(self, *, tracking=False, num_threads=None):
            made["tracking"] = (tracking, num_threads)

        def estimate(self, frame_bgr):
            return None

    try:
        make_backend("example-test", tracking=True, device="cpu", threads=2, model_path="zb.onnx")
        assert made["example"][0] == "zb.onnx" and made["example"][1]  # onnxruntime providers for the cpu
        make_backend("tracking-test", tracking=True, threads=3)
        assert made["tracking"] == (True, 3)
    finally:
        BACKEND_REGISTRY.pop("example-test", None)
        BACKEND_REGISTRY.pop("tracking-test", None)
