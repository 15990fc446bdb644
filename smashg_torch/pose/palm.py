"""Palm detection post-processing: SSD anchors, box and keypoint decoding, weighted NMS.

For MediaPipe's ``palm_detection_full`` (input 192x192): 4 anchor layers with strides
8, 16, 16, 16. Layers of equal stride share one grid, and each layer puts two anchors on every
cell (aspect ratio 1 and an interpolated scale), so the 24x24 grid of stride 8 holds 2 anchors a
cell and the 12x12 grid of stride 16 holds 6: 1152 + 864 = 2016 anchors. The anchors have a
fixed unit size (only their centres matter).

Network output per anchor (18 values): box centre offset x, y and size w, h, then 7 palm
keypoints (x, y), all in input pixels; plus one score logit. Keypoints: 0 wrist centre,
1 index base, 2 middle base, 3 ring base, 4 pinky base, 5 thumb base, 6 thumb joint.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

PALM_INPUT_SIZE = 192
PALM_STRIDES = (8, 16, 16, 16)
NUM_PALM_KEYPOINTS = 7
PALM_WRIST, PALM_MIDDLE_MCP = 0, 2


@dataclass(frozen=True)
class PalmDetection:
    """One palm in normalized input coordinates of the detector (x, y in [0, 1] of the 192 square).

    box: (4,) xmin, ymin, xmax, ymax; keypoints: (7, 2); score: sigmoid probability.
    """

    box: np.ndarray
    keypoints: np.ndarray
    score: float


def ssd_anchors(
    input_size: int = PALM_INPUT_SIZE,
    strides: tuple[int, ...] = PALM_STRIDES,
    min_scale: float = 0.1484375,
    max_scale: float = 0.75,
    offset: float = 0.5,
    fixed_size: bool = True,
) -> np.ndarray:
    """(N, 4) anchors (x_centre, y_centre, w, h) normalized to the input, in the network's order:
    per distinct stride, row by row, column by column, then the anchors of that cell.

    Each layer contributes a square anchor of its scale and one of the geometric mean of its
    scale and the next layer's (MediaPipe's SSD anchor scheme with aspect ratio 1). With
    ``fixed_size`` (the palm models) every anchor has w = h = 1.
    """
    n = len(strides)

    def scale(i: int) -> float:
        return min_scale + (max_scale - min_scale) * i / (n - 1) if n > 1 else (min_scale + max_scale) / 2

    anchors = []
    layer = 0
    while layer < n:
        sizes = []
        last = layer
        while last < n and strides[last] == strides[layer]:
            nxt = 1.0 if last == n - 1 else scale(last + 1)
            sizes += [scale(last), math.sqrt(scale(last) * nxt)]
            last += 1
        grid = math.ceil(input_size / strides[layer])
        ys, xs = np.meshgrid((np.arange(grid) + offset) / grid, (np.arange(grid) + offset) / grid, indexing="ij")
        centres = np.repeat(np.stack([xs.ravel(), ys.ravel()], axis=1), len(sizes), axis=0)
        wh = np.ones((len(centres), 2)) if fixed_size else np.tile(np.repeat(np.array(sizes)[:, None], 2, axis=1), (grid * grid, 1))
        anchors.append(np.hstack([centres, wh]))
        layer = last
    return np.concatenate(anchors, axis=0)


def decode_palms(raw_boxes: np.ndarray, raw_scores: np.ndarray, anchors: np.ndarray, input_size: int = PALM_INPUT_SIZE):
    """Decode the detector's raw output.

    raw_boxes: (N, 18) per anchor: centre x, y, w, h, then 7 keypoints (x, y), in input pixels
        relative to the anchor centre; raw_scores: (N,) or (N, 1) logits; anchors: (N, 4).
    Returns (boxes (N, 4) xmin, ymin, xmax, ymax; keypoints (N, 7, 2); scores (N,)), all
    normalized to [0, 1] of the input; scores = sigmoid(clip(logit, -100, 100)).
    """
    raw_boxes = np.asarray(raw_boxes, dtype=np.float64).reshape(len(anchors), -1)
    if raw_boxes.shape[1] != 4 + 2 * NUM_PALM_KEYPOINTS:
        raise ValueError(f"decode_palms: expected (N, {4 + 2 * NUM_PALM_KEYPOINTS}) raw boxes, got {raw_boxes.shape}")
    a_xy, a_wh = anchors[:, None, :2], anchors[:, None, 2:]
    pts = raw_boxes.reshape(len(anchors), -1, 2) / input_size
    centre = pts[:, 0] * a_wh[:, 0] + a_xy[:, 0]
    size = pts[:, 1] * a_wh[:, 0]
    boxes = np.hstack([centre - size / 2, centre + size / 2])
    keypoints = pts[:, 2:] * a_wh + a_xy
    logits = np.clip(np.asarray(raw_scores, dtype=np.float64).reshape(-1), -100.0, 100.0)
    return boxes, keypoints, 1.0 / (1.0 + np.exp(-logits))


def box_iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one (4,) box with (M, 4) boxes, all xmin, ymin, xmax, ymax."""
    lo = np.maximum(box[:2], boxes[:, :2])
    hi = np.minimum(box[2:], boxes[:, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=1)
    area = np.prod(box[2:] - box[:2])
    areas = np.prod(boxes[:, 2:] - boxes[:, :2], axis=1)
    union = area + areas - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def weighted_nms(boxes, keypoints, scores, min_score: float = 0.5, iou_threshold: float = 0.3, max_detections: int | None = None) -> list[PalmDetection]:
    """Weighted non-maximum suppression (MediaPipe's WEIGHTED algorithm).

    Repeatedly take the best remaining detection; every remaining detection overlapping it by
    IoU > ``iou_threshold`` (itself included) is merged into it: box and keypoints become their
    score-weighted mean, the score stays the best one's. Detections below ``min_score`` are
    dropped first. Returns detections best first.
    """
    keep = np.flatnonzero(scores >= min_score)
    keep = keep[np.argsort(-scores[keep], kind="stable")]
    out: list[PalmDetection] = []
    while len(keep) and (max_detections is None or len(out) < max_detections):
        best = keep[0]
        overlap = box_iou(boxes[best], boxes[keep]) > iou_threshold
        overlap[0] = True
        group = keep[overlap]
        w = scores[group][:, None]
        box = (boxes[group] * w).sum(axis=0) / w.sum()
        kps = (keypoints[group] * w[:, :, None]).sum(axis=0) / w.sum()
        out.append(PalmDetection(box=box, keypoints=kps, score=float(scores[best])))
        keep = keep[~overlap]
    return out
