"""Videos or images of a hand -> hand keypoint clips -> a dataset on disk, behind ``python -m
smashg_torch.extract``: :func:`find_sources` (the clips an input holds), :func:`open_frames`
(sampled frames), :func:`estimate_frames` (a pose backend over them), :func:`build_clips` (gaps,
handedness, filtering), :func:`extract` (all of it, written atomically). An option ``--x-y``
below is the field ``x_y`` of :class:`ExtractOptions` or the keyword of :func:`extract`; the
command's ``--help`` shows this text from "INPUT" on.

INPUT is a video file, an image, a folder of images (one clip, frames in natural name order),
a folder of videos (one clip each, all labelled ``--label``) or a folder laid out
``<gesture>/<clip>.mp4`` (labels from the folder names; a ``<gesture>/<clip>/`` folder of images
is one clip too). Every ``--every``-th frame is run through the pose backend (MediaPipe's hand
landmarker by default, tracking the hand from frame to frame; ``--backend remote`` sends the
frames to a ``python -m smashg_torch.serve`` server).

Each clip is written in the dataset format (:mod:`smashg_torch.data.dataset`):

- ``keypoints`` (T, 21, 3): the world landmarks in metres (origin near the hand's centre);
- ``mask`` (T,): frames with a hand (detected or interpolated); the others hold NaN;
- extra arrays: ``image_keypoints`` (T, 21, 3) pixels (x, y, and z relative to the wrist),
  ``presence`` (T,) the hand presence score (0 where no hand was detected),
  ``handedness_score`` (T,) MediaPipe's score for "Right" (NaN where no hand was detected),
  ``interpolated`` (T,) bool and ``frame_index`` (T,) the frame's index in the source;
- ``fps`` = the source's frame rate / ``--every`` (``--fps`` gives the source rate of images
  or overrides a video's).

Handedness: the hand is decided once per clip from the presence-weighted mean handedness
score (MediaPipe's label assumes a mirrored selfie view: pass ``--mirrored-input`` for such
video; ``--handedness left|right`` overrides the vote). Right hands are mirrored into the
left-hand convention (world x -> -x, as if the video were flipped), so one gesture model
serves both hands; the clip's ``handedness`` is then ``left`` and the provenance records
``original_handedness``, ``mirrored`` and ``mirrored_arrays`` (``["keypoints"]``). Only the
world keypoints are mirrored: ``image_keypoints`` (and the per-frame ``handedness_score``)
stay as the estimator saw the source, so they overlay the original video. ``--no-mirror``
keeps right hands as they are.

Gaps: leading and trailing frames without a hand are trimmed; inner gaps of at most
``--max-gap`` frames (sampled frames, after ``--every``) are filled by linear interpolation
(``interpolated`` marks them, the provenance lists them); a longer gap splits the clip into
``<name>_part1``, ``<name>_part2``, ... (``--long-gaps split``, default), stays masked
(``mask``) or rejects the clip (``reject``). Pieces shorter than ``--min-frames`` are dropped.
A piece longer than a clip may hold (100,001 frames, ``MAX_CLIP_FRAMES``) is cut into parts of
that length.

Limits: an image of at most 4096x4096 pixels (read from its header, before it is decoded); a
clip of at most 100,001 frames (longer pieces are cut into parts, as above); the dataset is
read back with every ``.npz`` at most 256 MB decompressed and 512 arrays.

``--filter one-euro`` smooths the landmarks over time against jitter
(:mod:`smashg_torch.pose.filters`; ``--min-cutoff``, ``--beta``), restarting at every gap.

``--adapter FILE`` maps the world keypoints (after mirroring and filtering) onto another
skeleton with a skeleton adapter (:mod:`smashg_torch.pose.adapter`; the provenance records
``skeleton_adapter``), e.g. the built-in data's, so that models trained on it recognise the
clips (``experiments/video_roundtrip.py`` fits one on rendered training videos).

The dataset is built in a temporary folder and renamed to ``--out`` at the end (with
``--overwrite``, the old ``--out`` is renamed aside first and removed only once the new one is
in place, so an interrupt leaves one whole dataset, old or new); a bad input
(missing file, unreadable video, no hand in any frame, unknown backend, ...) prints one
``error:`` line, exits with status 2 and writes nothing. ``--skip-bad`` skips clips without a
hand (or rejected ones) with a warning instead.
"""
from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

import cv2
import numpy as np

from .. import __version__
from ..cli import check_writable
from ..data.dataset import MAX_CLIP_FRAMES, Clip, Dataset, save_dataset
from ..errors import ConfigError, SmashgError
from ..fileio import staged_folder
from ..layout import NUM_KEYPOINTS
from . import remote as _remote  # noqa: F401  (registers the 'remote' backend)
from .backend import available_backends, make_backend
from .filters import DEFAULT_BETA, DEFAULT_D_CUTOFF, DEFAULT_MIN_CUTOFF, filter_keypoints, runs
from .result import HandResult, mirror_landmarks, physical_handedness

VIDEO_EXTS = {".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv", ".flv", ".ogv"}
IMAGE_EXTS = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm"}
DEFAULT_FPS = 30.0
LONG_GAP_POLICIES = ("split", "mask", "reject")
FILTERS = ("none", "one-euro")


class ExtractError(SmashgError):
    """The input cannot be turned into clips (unreadable, no hand, ...)."""


# --- inputs ---------------------------------------------------------------------------------
@dataclass
class Source:
    """One clip's frames: a video file, a list of image files, or one image."""

    path: Path
    label: str
    name: str
    kind: str  # "video" | "images" | "image"
    files: list[Path] = field(default_factory=list)


def _natural_key(path: Path):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", path.name)]


def _media(folder: Path, exts) -> list[Path]:
    return sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in exts and not p.name.startswith(".")),
                  key=_natural_key)


def check_label(label: str) -> str:
    if not label or label in (".", "..") or any(c in label for c in "/\\\0") or label.startswith("."):
        raise ConfigError(f"invalid label {label!r} (a label becomes a folder name)")
    return label


def find_sources(input_path, label: str | None = None) -> list[Source]:
    """The clips in ``input_path`` (see the module docstring for the layouts)."""
    path = Path(input_path)
    if not path.exists():
        raise ExtractError(f"{path}: no such file or folder")
    default_label = check_label(label) if label is not None else "unlabeled"
    if path.is_file():
        kind = "image" if path.suffix.lower() in IMAGE_EXTS else "video"
        return [Source(path, default_label, path.stem, kind, [path] if kind == "image" else [])]
    images, videos = _media(path, IMAGE_EXTS), _media(path, VIDEO_EXTS)
    subdirs = sorted((p for p in path.iterdir() if p.is_dir() and not p.name.startswith(".")), key=_natural_key)
    if images and videos:
        raise ExtractError(f"{path}: holds both images and videos; put them in separate folders")
    if images:
        return [Source(path, default_label, path.name, "images", images)]
    if videos and not subdirs:
        return [Source(v, default_label, v.stem, "video") for v in videos]
    sources = []
    for sub in subdirs:
        gesture_label = check_label(sub.name)
        for v in _media(sub, VIDEO_EXTS):
            sources.append(Source(v, gesture_label, v.stem, "video"))
        for clip_dir in sorted((p for p in sub.iterdir() if p.is_dir() and not p.name.startswith(".")), key=_natural_key):
            imgs = _media(clip_dir, IMAGE_EXTS)
            if imgs:
                sources.append(Source(clip_dir, gesture_label, clip_dir.name, "images", imgs))
    if videos:
        raise ExtractError(f"{path}: holds videos next to gesture folders; put every video in a <gesture>/ folder")
    if not sources:
        raise ExtractError(f"{path}: no videos or images found (expected a video, images, or <gesture>/<clip>.mp4)")
    if label is not None:
        raise ConfigError(f"{path}: labels come from the <gesture>/ folder names; drop --label")
    return sources


@dataclass
class FrameStream:
    """Sampled frames of a source: ``frames`` yields (source index, BGR frame)."""

    frames: Iterator[tuple[int, np.ndarray]]
    source_fps: float
    fps_known: bool
    total: int | None  # number of sampled frames, when known


def open_frames(source: Source, every: int = 1, fps: float | None = None) -> FrameStream:
    """Open a source and sample every ``every``-th frame; raises ExtractError if unreadable."""
    if source.kind == "video":
        cap = cv2.VideoCapture(str(source.path))
        ok = cap.isOpened()
        first = cap.read() if ok else (False, None)
        if not ok or not first[0] or first[1] is None:
            cap.release()
            raise ExtractError(f"{source.path}: cannot read it as a video (not a video, or a codec OpenCV lacks)")
        src_fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        known = fps is not None or (math.isfinite(src_fps) and src_fps > 0)
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        total = (n + every - 1) // every if n > 0 else None

        def video_frames():
            try:
                index, frame = 0, first[1]
                while True:
                    if index % every == 0:
                        yield index, frame
                    index += 1
                    if index % every == 0:
                        ok, frame = cap.read()
                        if not ok:
                            return
                    elif not cap.grab():
                        return
            finally:
                cap.release()

        return FrameStream(video_frames(), fps if fps is not None else (src_fps if known else DEFAULT_FPS), known, total)

    files = source.files[::every]

    def image_frames():
        for k, f in enumerate(files):
            check_image_size(f)
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if img is None:
                raise ExtractError(f"{f}: cannot read it as an image")
            yield k * every, img

    return FrameStream(image_frames(), fps if fps is not None else DEFAULT_FPS, fps is not None, len(files))


#: the most pixels an input image may have (as the pose server's ``--max-pixels``): a 48 kB 1-bit
#: PNG can declare 20000x20000 and take 2.5 GB to decode
MAX_IMAGE_PIXELS = 4096 * 4096


def check_image_size(path) -> None:
    """Refuse a PNG or JPEG whose header declares more than :data:`MAX_IMAGE_PIXELS`, or whose
    size cannot be read from its header, before it is decoded (other formats: OpenCV's own
    limit)."""
    from .server import JPEG_SOI, PNG_SIGNATURE, image_dimensions

    try:
        with open(path, "rb") as fh:
            head = fh.read(1 << 20)
    except OSError as exc:
        raise ExtractError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if not (head[:8] == PNG_SIGNATURE or head[:2] == JPEG_SOI):
        return
    try:
        _, width, height = image_dimensions(head)
    except ValueError as exc:
        raise ExtractError(f"{path}: cannot read the image's size from its header ({exc})") from None
    if width * height > MAX_IMAGE_PIXELS:
        raise ExtractError(f"{path}: {width}x{height} pixels, more than the {MAX_IMAGE_PIXELS} allowed (4096x4096)")


# --- options and per-clip processing ------------------------------------------------------------
@dataclass
class ExtractOptions:
    every: int = 1
    max_gap: int = 3
    long_gaps: str = "split"
    min_frames: int = 2
    filter: str = "none"
    min_cutoff: float = DEFAULT_MIN_CUTOFF
    beta: float = DEFAULT_BETA
    d_cutoff: float = DEFAULT_D_CUTOFF
    fps: float | None = None
    handedness: str = "auto"
    mirrored_input: bool = False
    mirror: bool = True

    def check(self) -> "ExtractOptions":
        if self.every < 1:
            raise ConfigError(f"--every must be at least 1, got {self.every}")
        if self.max_gap < 0:
            raise ConfigError(f"--max-gap must be >= 0, got {self.max_gap}")
        if self.min_frames < 1:
            raise ConfigError(f"--min-frames must be at least 1, got {self.min_frames}")
        if self.long_gaps not in LONG_GAP_POLICIES:
            raise ConfigError(f"--long-gaps must be one of {', '.join(LONG_GAP_POLICIES)}, got {self.long_gaps!r}")
        if self.filter not in FILTERS:
            raise ConfigError(f"--filter must be one of {', '.join(FILTERS)}, got {self.filter!r}")
        if not (math.isfinite(self.min_cutoff) and math.isfinite(self.d_cutoff) and math.isfinite(self.beta)
                and self.min_cutoff > 0 and self.d_cutoff > 0 and self.beta >= 0):
            raise ConfigError(f"one-euro filter: need a finite --min-cutoff > 0 and --beta >= 0, got "
                              f"--min-cutoff {self.min_cutoff:g}, --beta {self.beta:g}")
        if self.fps is not None and not (math.isfinite(self.fps) and self.fps > 0):
            raise ConfigError(f"--fps must be positive, got {self.fps}")
        if self.handedness not in ("auto", "left", "right"):
            raise ConfigError(f"--handedness must be auto, left or right, got {self.handedness!r}")
        return self


def decide_handedness(results: list[HandResult | None], options: ExtractOptions) -> tuple[str, float]:
    """(physical hand 'left'|'right', presence-weighted mean 'Right' score) over the detections."""
    hands = [r for r in results if r is not None]
    weights = np.array([max(r.presence, 1e-6) for r in hands])
    score = float(np.average([r.handedness for r in hands], weights=weights))
    if options.handedness != "auto":
        return options.handedness, score
    vote = HandResult(np.zeros((NUM_KEYPOINTS, 3)), np.zeros((NUM_KEYPOINTS, 3)), 1.0, score, (1, 1))
    return physical_handedness(vote, mirrored_input=options.mirrored_input), score


def _interpolate(arr: np.ndarray, start: int, stop: int) -> None:
    """Fill arr[start:stop] linearly between arr[start - 1] and arr[stop] (in place)."""
    a, b = arr[start - 1], arr[stop]
    for k in range(start, stop):
        w = (k - start + 1) / (stop - start + 1)
        arr[k] = (1 - w) * a + w * b


def build_clips(source: Source, results: list[HandResult | None], frame_index: list[int], source_fps: float,
                options: ExtractOptions, provenance: dict | None = None) -> list[Clip]:
    """Clips from the per-frame results of one source (see the module docstring)."""
    n = len(results)
    detected = np.array([r is not None for r in results], dtype=bool)
    if not detected.any():
        raise ExtractError(f"{source.path}: no hand found in any of its {n} frames")
    physical, score = decide_handedness(results, options)
    # only what the dynamics use (the world keypoints) is mirrored; the image landmarks stay in
    # the source's pixels, as seen in the video, so overlays on it land on the hand
    mirrored = options.mirror and physical == "right"

    world = np.full((n, NUM_KEYPOINTS, 3), np.nan)
    image = np.full((n, NUM_KEYPOINTS, 3), np.nan)
    presence = np.zeros(n, np.float32)
    hand_score = np.full(n, np.nan, np.float32)
    for k, r in enumerate(results):
        if r is not None:
            world[k] = mirror_landmarks(r.world_landmarks) if mirrored else r.world_landmarks
            image[k], presence[k], hand_score[k] = r.image_landmarks, r.presence, r.handedness
    frame_index = np.asarray(frame_index, dtype=np.int64)

    first, last = np.flatnonzero(detected)[[0, -1]]
    keep = slice(first, last + 1)
    world, image, presence, hand_score, frame_index, detected = (a[keep] for a in (world, image, presence, hand_score, frame_index, detected))
    interpolated = np.zeros(len(detected), bool)
    cuts = []  # (start, stop) of long gaps
    for start, stop in runs(~detected):
        if stop - start <= options.max_gap:
            _interpolate(world, start, stop)
            _interpolate(image, start, stop)
            interpolated[start:stop] = True
        else:
            cuts.append((start, stop))
    long_gaps = [[int(frame_index[a]), int(frame_index[b - 1])] for a, b in cuts]
    if cuts and options.long_gaps == "reject":
        a, b = long_gaps[0]
        raise ExtractError(f"{source.path}: no hand in source frames {a}..{b} ({cuts[0][1] - cuts[0][0]} sampled frames, "
                           f"more than --max-gap {options.max_gap}); use --long-gaps split or mask, or a larger --max-gap")
    valid = detected | interpolated
    if options.long_gaps == "split":
        pieces = runs(valid)
    else:
        pieces = [(0, len(valid))]

    fps = source_fps / options.every
    times = frame_index / source_fps
    if options.filter == "one-euro":
        world, image = filter_keypoints(world, image, valid, times, min_cutoff=options.min_cutoff, beta=options.beta,
                                        d_cutoff=options.d_cutoff)
    base = dict(provenance or {})
    base.update({
        "source": str(source.path), "source_kind": source.kind, "source_fps": source_fps, "every": options.every,
        "source_sampled_frames": n, "source_detected_frames": int(detected.sum()),
        "original_handedness": physical, "handedness_score_mean": score, "mirrored": mirrored,
        "mirrored_arrays": ["keypoints"] if mirrored else [], "image_keypoints_frame": "source pixels, never mirrored",
        "mirrored_input": options.mirrored_input, "handedness_decided_by": "vote" if options.handedness == "auto" else "option",
        "max_gap": options.max_gap, "long_gaps": long_gaps, "long_gap_policy": options.long_gaps,
        "filter": {"name": "one-euro", "min_cutoff": options.min_cutoff, "beta_per_metre": options.beta,
                   "d_cutoff": options.d_cutoff} if options.filter == "one-euro" else {"name": "none"},
        "smashg_version": __version__,
    })
    base["image_size"] = list(next(r for r in results if r is not None).image_size)

    clips = []
    min_frames = 1 if source.kind == "image" else options.min_frames
    kept = [(a, b) for a, b in pieces if b - a >= min_frames]
    for a, b in pieces:
        if b - a < min_frames:
            print(f"warning: {source.path}: dropped {b - a} frame(s) {frame_index[a]}..{frame_index[b - 1]} "
                  f"(fewer than --min-frames {min_frames})", file=sys.stderr)
    if not kept:
        raise ExtractError(f"{source.path}: no piece of at least {min_frames} frames with a hand")
    # a piece longer than a clip may hold is cut into clips of MAX_CLIP_FRAMES
    kept = [(s, min(s + MAX_CLIP_FRAMES, b)) for a, b in kept for s in range(a, b, MAX_CLIP_FRAMES)
            if valid[s:min(s + MAX_CLIP_FRAMES, b)].any()]
    for part, (a, b) in enumerate(kept, start=1):
        name = source.name if len(kept) == 1 else f"{source.name}_part{part}"
        prov = dict(base)
        prov.update({
            "frame_range": [int(frame_index[a]), int(frame_index[b - 1])],
            "detected_frames": int(detected[a:b].sum()),
            "interpolated_frames": np.flatnonzero(interpolated[a:b]).tolist(),
            "part": [part, len(kept)],
        })
        mask = valid[a:b].copy()
        clips.append(Clip(
            name=name, label=source.label, mask=mask, keypoints=world[a:b].copy(), fps=fps,
            handedness="left" if mirrored else physical, provenance=prov,
            extra={"image_keypoints": image[a:b].copy(), "presence": presence[a:b].copy(),
                   "handedness_score": hand_score[a:b].copy(), "interpolated": interpolated[a:b].copy(),
                   "frame_index": frame_index[a:b].copy()},
        ))
    return clips


# --- running a backend over frames ----------------------------------------------------------------
def estimate_frames(backend, frames: Iterable[tuple[int, np.ndarray]], progress=None) -> tuple[list, list[int]]:
    """Run ``backend`` over (index, frame) pairs in order: (results, indices).

    A backend with ``estimate_many(frames)`` (the remote one: many frames in flight) is used
    through it; any other through ``estimate(frame)``."""
    indices: list[int] = []

    def only_frames():
        for index, frame in frames:
            indices.append(index)
            yield frame

    results = []
    stream = backend.estimate_many(only_frames()) if hasattr(backend, "estimate_many") else map(backend.estimate, only_frames())
    for r in stream:
        results.append(r)
        if progress is not None:
            progress.update(1)
    return results, indices[: len(results)]


def extract_source(source: Source, backend, options: ExtractOptions, progress: bool | None = None,
                   provenance: dict | None = None) -> list[Clip]:
    """Clips of one source with ``backend`` (reset first when it tracks)."""
    from tqdm.auto import tqdm

    stream = open_frames(source, options.every, options.fps)
    if not stream.fps_known:
        print(f"warning: {source.path}: frame rate unknown, assuming {DEFAULT_FPS:g} fps (give --fps)", file=sys.stderr)
    if hasattr(backend, "reset"):
        backend.reset()
    bar = tqdm(total=stream.total, desc=f"{source.label}/{source.name}", unit="frame", leave=False, dynamic_ncols=True,
               disable=None if progress is None else not progress, file=sys.stderr)
    try:
        results, indices = estimate_frames(backend, stream.frames, bar)
    finally:
        bar.close()
    return build_clips(source, results, indices, stream.source_fps, options, provenance)


def _unique_names(clips: list[Clip]) -> None:
    seen: dict[tuple[str, str], int] = {}
    for clip in clips:
        key = (clip.label, clip.name)
        if key in seen:
            seen[key] += 1
            clip.name = f"{clip.name}_{seen[key]}"
        else:
            seen[key] = 1


def write_dataset(dataset: Dataset, out: Path) -> Path:
    """Write ``dataset`` as folder ``out``, replacing an existing one without ever leaving a
    mix or nothing: the new dataset is built in a temporary sibling, the old ``out`` renamed
    aside, the new one renamed in, and only then the old one removed (an interrupt between
    the two renames puts the old one back)."""
    out = Path(out)
    with staged_folder(out) as tmp:
        save_dataset(dataset, tmp, overwrite=True)  # tmp is empty: save_dataset builds beside it and renames onto it
    dataset.root = out
    return out


def check_out(out, overwrite: bool, exists_hint: str = "pass --overwrite to replace it") -> Path:
    """``out`` as a dataset folder to write: writable, not a file, not there unless ``overwrite``."""
    out = check_writable(out, "--out", error=ExtractError)
    if out.exists() and not out.is_dir():
        raise ExtractError(f"{out}: exists and is not a folder; give another --out")
    if out.exists() and not overwrite:
        raise ExtractError(f"{out}: already exists ({exists_hint})")
    return out


def check_backend(backend: str, tracking: bool, server: str | None) -> dict:
    """A clear error for an unknown backend; the provenance every clip of the run carries."""
    if backend not in available_backends():
        raise ConfigError(f"unknown pose backend {backend!r}; available: {', '.join(available_backends())}")
    prov = {"backend": backend, "tracking": tracking}
    if server:
        prov["server"] = server
    return prov


def finish(clips: list[Clip], input_path, out: Path, backend: str, log=print, adapter=None, note: str = "") -> Dataset:
    """The extracted ``clips`` (in source order) as the dataset ``out``: names made unique, the
    ``adapter`` applied (not to clips that carry one already), written atomically, one line per clip logged."""
    if not clips:
        raise ExtractError(f"{input_path}: no clip could be extracted")
    _unique_names(clips)
    if adapter is not None:
        for c in clips:
            if "skeleton_adapter" not in c.provenance:
                c.keypoints = adapter.apply(c.keypoints)
                c.provenance["skeleton_adapter"] = {"form": adapter.form, "ridge": adapter.ridge, "frames": adapter.frames}
    labels = sorted({c.label for c in clips})
    dataset = Dataset(clips, labels, description=f"hand keypoints extracted from {input_path} by smashg_torch.extract ({backend})")
    write_dataset(dataset, out)
    for c in clips:
        p = c.provenance
        log(f"{c.label}/{c.name}: {len(c)} frames at {c.fps:g} fps, hand detected in {p['detected_frames']} "
            f"and interpolated in {len(p['interpolated_frames'])}; {p['original_handedness']} hand"
            f"{' (mirrored to left)' if p['mirrored'] else ''}")
    log(f"wrote {out}: {len(clips)} clip(s), labels {', '.join(labels)}{note}")
    return dataset


def extract(input_path, out, *, label: str | None = None, backend: str = "mediapipe", options: ExtractOptions | None = None,
            overwrite: bool = False, skip_bad: bool = False, progress: bool | None = None, tracking: bool = True,
            device: str = "cpu", threads: int | None = None, server: str | None = None, token: str | None = None,
            log=print, adapter=None) -> Dataset:
    """Extract every clip of ``input_path`` and write the dataset to ``out`` (atomically);
    ``adapter``: a :class:`~smashg_torch.pose.adapter.SkeletonAdapter` for the world keypoints."""
    options = (options or ExtractOptions()).check()
    out = check_out(out, overwrite)
    sources = find_sources(input_path, label)
    prov = check_backend(backend, tracking, server)
    estimator = make_backend(backend, tracking=tracking, device=device, threads=threads, server=server, token=token)
    clips: list[Clip] = []
    try:
        for source in sources:
            try:
                clips.extend(extract_source(source, estimator, options, progress, prov))
            except ExtractError as exc:
                if not skip_bad:
                    raise
                print(f"warning: skipped: {exc}", file=sys.stderr)
    finally:
        if hasattr(estimator, "close"):
            estimator.close()
    return finish(clips, input_path, out, backend, log, adapter)
