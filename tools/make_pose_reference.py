#!/usr/bin/env python
"""Run MediaPipe 0.10.21 itself on a photo and write its hand landmarks as a JSON reference.

The ONNX pipeline in ``smashg_torch.pose`` is tested against this file
(``tests/fixtures/handSrc_mediapipe.json``). MediaPipe pins numpy<2, protobuf<5 and the
non-headless OpenCV, so it runs in a side virtual environment, never the project's::

    python3.11 -m venv /tmp/mpvenv
    /tmp/mpvenv/bin/pip install mediapipe==0.10.21
    /tmp/mpvenv/bin/python tools/make_pose_reference.py tests/fixtures/handSrc.jpg \\
        --out tests/fixtures/handSrc_mediapipe.json

The photo: ``handSrc.jpg`` (640x480, an open palm) from the Debian package ``opencv-doc``
(``apt-get download opencv-doc``; ``usr/share/doc/opencv-doc/opencv4/html/handSrc.jpg``).

For each model complexity (1 = full, 0 = lite) it runs the legacy ``mediapipe.solutions.hands``
graph in static-image mode (palm detection on every image, one hand) and records:

- ``image_landmarks_px`` (21, 3): x, y in pixels; z = MediaPipe's normalized z times the image
  width, i.e. pixels on the x scale, relative to the wrist (the wrist's z is about 0);
- ``world_landmarks_m`` (21, 3): metres, origin near the hand's centre;
- ``handedness``: MediaPipe's top label and score (it assumes a mirrored, selfie image);
- ``hand_rect_from_palm``: the rotated crop MediaPipe derived from the palm detection
  (normalized centre, size, rotation in radians), for debugging the crop;
- ``hand_rect_from_landmarks``: the crop MediaPipe would track into the next frame from these
  landmarks (same format);
- ``palm_detection``: the palm box (normalized xmin, ymin, w, h), its 7 keypoints and score.

Note that complexity 0 also switches the palm detector to ``palm_detection_lite``, which
``smashg_torch.pose`` does not ship; its ``lite`` record is for information.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
from pathlib import Path


def _rect(rect) -> dict:
    return {"x_center": rect.x_center, "y_center": rect.y_center, "width": rect.width, "height": rect.height, "rotation": rect.rotation}


def run_mediapipe(image_rgb, model_complexity: int) -> dict:
    import mediapipe as mp
    from mediapipe.python.solution_base import SolutionBase
    from mediapipe.python.solutions import hands as mp_hands

    graph = SolutionBase(
        binary_graph_path=mp_hands._BINARYPB_FILE_PATH,
        side_inputs={"model_complexity": model_complexity, "num_hands": 1, "use_prev_landmarks": False},
        calculator_params={
            "palmdetectioncpu__TensorsToDetectionsCalculator.min_score_thresh": 0.5,
            "handlandmarkcpu__ThresholdingCalculator.threshold": 0.5,
        },
        outputs=[
            "multi_hand_landmarks",
            "multi_hand_world_landmarks",
            "multi_handedness",
            "hand_rects_from_palm_detections",
            "palm_detections",
            "hand_rects_from_landmarks",
        ],
    )
    with graph:
        res = graph.process(image_rgb)
    if not res.multi_hand_landmarks:
        raise SystemExit("mediapipe found no hand")
    h, w = image_rgb.shape[:2]
    lms = res.multi_hand_landmarks[0].landmark
    world = res.multi_hand_world_landmarks[0].landmark
    cls = res.multi_handedness[0].classification[0]
    rect = res.hand_rects_from_palm_detections[0]
    next_rect = res.hand_rects_from_landmarks[0]
    det = res.palm_detections[0]
    box = det.location_data.relative_bounding_box
    return {
        "image_landmarks_px": [[p.x * w, p.y * h, p.z * w] for p in lms],
        "image_landmarks_normalized": [[p.x, p.y, p.z] for p in lms],
        "world_landmarks_m": [[p.x, p.y, p.z] for p in world],
        "handedness": {"label": cls.label, "score": cls.score},
        "hand_rect_from_palm": _rect(rect),
        "hand_rect_from_landmarks": _rect(next_rect),
        "palm_detection": {
            "score": det.score[0],
            "box_xmin_ymin_w_h": [box.xmin, box.ymin, box.width, box.height],
            "keypoints": [[k.x, k.y] for k in det.location_data.relative_keypoints],
        },
        "mediapipe_version": mp.__version__,
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("image", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)

    import cv2

    bgr = cv2.imread(str(args.image), cv2.IMREAD_COLOR)
    if bgr is None:
        raise SystemExit(f"cannot read {args.image}")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    full = run_mediapipe(rgb, model_complexity=1)
    lite = run_mediapipe(rgb, model_complexity=0)
    version = full.pop("mediapipe_version")
    lite.pop("mediapipe_version")
    out = {
        "mediapipe_version": version,
        "settings": "mediapipe.solutions.hands graph, static_image_mode, max_num_hands=1, "
        "min_detection_confidence=0.5, min_tracking_confidence=0.5; input RGB",
        "image": {
            "file": args.image.name,
            "sha256": hashlib.sha256(args.image.read_bytes()).hexdigest(),
            "width": int(bgr.shape[1]),
            "height": int(bgr.shape[0]),
        },
        "units": {"image_landmarks_px": "pixels (z on the x scale, relative to the wrist)", "world_landmarks_m": "metres"},
        "full": full,
        "lite": lite,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + os.linesep)
    print(f"wrote {args.out}: mediapipe {version}, handedness {full['handedness']}")


if __name__ == "__main__":
    main()
