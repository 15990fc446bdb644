"""Synthetic videos for the tests and the benchmarks (experiments/bench_pose.py and bench_server.py
import this file with the repository's tests/ folder on sys.path): a photo moved about smoothly,
and OpenCV's video writer.

    from support.videos import moving_photo_frames, write_video
"""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from smashg_torch.pose.extract import ExtractError


def moving_photo_transforms(n: int, size: tuple[int, int], *, rotation_deg: float = 20.0, scale: float = 0.15,
                            shift: tuple[float, float] = (40.0, 25.0)) -> list[np.ndarray]:
    """(2, 3) affine maps of :func:`moving_photo_frames` (photo pixels -> frame pixels)."""
    w, h = size
    maps = []
    for i in range(n):
        t = i / max(n, 1)
        m = cv2.getRotationMatrix2D((w / 2, h / 2), rotation_deg * math.sin(2 * math.pi * t), 1 + scale * math.sin(4 * math.pi * t + 1))
        m[:, 2] += (shift[0] * math.sin(2 * math.pi * t + 0.5), shift[1] * math.cos(2 * math.pi * t))
        maps.append(m)
    return maps


def moving_photo_frames(photo: np.ndarray, n: int = 48, **motion) -> list[np.ndarray]:
    """``n`` frames of ``photo`` moved about smoothly (rotation up to 20 degrees, scale +-15 %,
    shifts of tens of pixels; edges repeated): a synthetic video for tests and benchmarks.
    ``motion``: the keywords of :func:`moving_photo_transforms`."""
    h, w = photo.shape[:2]
    return [cv2.warpAffine(photo, m, (w, h), borderMode=cv2.BORDER_REPLICATE)
            for m in moving_photo_transforms(n, (w, h), **motion)]


def write_video(path, frames: list[np.ndarray], fps: float = 30.0, fourcc: str = "mp4v") -> Path:
    """Write BGR frames to a video file with OpenCV (``mp4v`` .mp4 or ``MJPG`` .avi)."""
    path = Path(path)
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    if not writer.isOpened():
        raise ExtractError(f"{path}: OpenCV cannot write {fourcc} video")
    try:
        for f in frames:
            writer.write(f)
    finally:
        writer.release()
    return path
