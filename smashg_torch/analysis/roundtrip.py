"""The closed loop on video: clips -> rendered hand videos -> the shipped pose models -> recognition.

In: a hand dataset's (held-out) clips and one trained model per gesture. Out: per clip, the share
of frames where the pose models found the hand, the keypoint error against the rendered truth,
the batch recognition (one-step error over the recovered clip) and the live recogniser's
decision (:mod:`smashg_torch.analysis.live`) with how early in the clip it came; and a summary.

Rendering (:func:`render_clip`): the hand model is fitted to the clip (the existing IK,
:func:`smashg_torch.rendering.pipeline.fit_clip`), its mesh rendered by the existing renderer
(skin colour :data:`smashg_torch.rendering.mesh.SKIN`) from the camera the clip was recorded
with (the data are in the camera frame), with a plain forearm (a tapered tube from the wrist,
:func:`forearm_mesh`) -- without it MediaPipe's palm detector finds the bare rendered hand in
only a minority of frames (fists especially) -- on a ``plain`` (the renderer's light grey),
``dark`` (slate) or ``textured`` (blurred blotches) background. The truth is the fitted mesh's
21 keypoints, which is what the video shows.

Keypoint error: MediaPipe's world landmarks have their own origin and scale, so every frame is
aligned to the truth by a similarity (:func:`smashg_torch.hand_model.ik.similarity_align`)
before the mean per-joint distance (mm) is taken; the scale it needed is reported too.

Skeleton adapter: MediaPipe's skeleton differs from the built-in one systematically, so models
trained on the built-in keypoints recognise no recovered clip. :func:`frame_pairs` gives the
(recovered, truth) frame pairs of rendered TRAINING clips, on which a
:class:`~smashg_torch.pose.adapter.SkeletonAdapter` is fitted; :func:`run_roundtrip` maps the
recovered keypoints through it (``adapter``), :func:`adapter_figure` draws its effect.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..data.dataset import Clip, Dataset
from ..dynamics import GestureModel
from ..errors import SmashgError
from .live import LiveSettings, run_live
from .recognition import recognise

BACKGROUNDS = ("plain", "dark", "textured")
DARK = (52, 60, 70)  # RGB


def forearm_mesh(keypoints: np.ndarray, length: float = 0.22, segments: int = 20, rings: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """A forearm for one hand ``keypoints`` (21, 3) metres: an elliptic tube from just inside the
    wrist away from the middle finger's knuckle, as wide as a wrist and widening a little.
    Returns (V, 3) vertices and (F, 3) faces."""
    k = np.asarray(keypoints, dtype=np.float64)
    wrist = k[0]
    d = wrist - k[9]
    d /= max(np.linalg.norm(d), 1e-9)
    a = k[5] - k[17]
    a -= d * (a @ d)
    a /= max(np.linalg.norm(a), 1e-9)
    b = np.cross(d, a)
    th = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    verts = []
    for s in np.linspace(-0.015, length, rings):
        grow = max(s, 0.0) / length
        verts.append(wrist + s * d + np.outer(np.cos(th), a) * (0.026 + 0.012 * grow) + np.outer(np.sin(th), b) * (0.017 + 0.01 * grow))
    faces = []
    for i in range(rings - 1):
        for j in range(segments):
            p, q = i * segments + j, i * segments + (j + 1) % segments
            faces += [[p, q, p + segments], [q, q + segments, p + segments]]
    return np.concatenate(verts), np.asarray(faces, dtype=np.int64)


def background_image(kind: str, size: tuple[int, int], seed: int = 0) -> np.ndarray | None:
    """(H, W, 3) uint8 RGB background, or None for the renderer's own (``plain``)."""
    import cv2

    if kind not in BACKGROUNDS:
        raise SmashgError(f"unknown background {kind!r}; choose one of {', '.join(BACKGROUNDS)}")
    width, height = size
    if kind == "plain":
        return None
    if kind == "dark":
        return np.broadcast_to(np.array(DARK, np.uint8), (height, width, 3)).copy()
    rng = np.random.default_rng(seed)
    small = rng.integers(40, 130, (max(height // 12, 2), max(width // 12, 2), 3)).astype(np.uint8)
    return cv2.GaussianBlur(cv2.resize(small, (width, height), interpolation=cv2.INTER_NEAREST), (0, 0), 4)


def _composite(frame: np.ndarray, background: np.ndarray | None) -> np.ndarray:
    if background is None:
        return frame
    from ..rendering.mesh import BACKGROUND

    bg = np.round(255 * np.asarray(BACKGROUND)).astype(int)
    empty = np.abs(frame.astype(int) - bg).max(axis=-1) <= 2
    out = frame.copy()
    out[empty] = background[empty]
    return out


def _fit_mesh(clip: Clip, hand):
    from ..rendering.pipeline import fit_clip, poses_mesh

    poses = fit_clip(clip.keypoints, clip.mask, hand, side=clip.handedness, progress=False, log=lambda *_: None)
    vertices, faces, truth = poses_mesh(poses, hand=None if isinstance(hand, str) else hand)
    truth = np.array(truth, dtype=np.float64)
    fitted = np.asarray(poses["mask"], dtype=bool)
    truth[~fitted] = np.nan
    return vertices, faces, truth, fitted


def clip_truth(clip: Clip, hand="builtin") -> np.ndarray:
    """The keypoints (T, 21, 3) a rendered video of ``clip`` shows (the fitted mesh's, NaN where
    the fit left a frame out), as :func:`render_clip` returns them, without rendering."""
    return _fit_mesh(clip, hand)[2]


def render_clip(clip: Clip, path, *, renderer, hand, background: str | np.ndarray = "dark", fill: float = 0.5,
                seed: int = 0, forearm: bool = True, camera=None) -> np.ndarray:
    """Render ``clip`` (a hand clip, camera frame) to the mp4 ``path``; returns the truth, the
    fitted mesh's keypoints (T, 21, 3) metres (NaN where the fit left a frame out).

    ``background``: a name of :data:`BACKGROUNDS` or an (H, W, 3) uint8 RGB image of the
    renderer's size; ``camera``: a :class:`~smashg_torch.rendering.camera.Camera` to film with
    (default: one at the origin zoomed so that the hand fills ``fill`` of the frame). The
    renderer's look (skin colour, lights: ``renderer.set_look``) is used as it is set."""
    from ..rendering.video import VideoOutputs

    vertices, faces, truth, fitted = _fit_mesh(clip, hand)
    arm = [forearm_mesh(k) for k in truth[fitted]] if (forearm and fitted.any()) else []
    if camera is None:
        renderer.set_view(vertices[fitted], fill=fill)
    else:
        renderer.set_camera(camera)
    if isinstance(background, np.ndarray):
        width, height = renderer.size
        if background.shape != (height, width, 3) or background.dtype != np.uint8:
            raise SmashgError(f"background image must be ({height}, {width}, 3) uint8, got {background.dtype} {background.shape}")
        bg = background
    else:
        bg = background_image(background, renderer.size, seed)
    arm_faces = arm[0][1] + vertices.shape[1] if arm else None
    all_faces = np.concatenate([faces, arm_faces]) if arm else faces
    with VideoOutputs(mp4=path, fps=clip.fps) as out:
        k = 0
        for t in range(len(vertices)):
            if fitted[t]:
                frame = renderer.render(np.concatenate([vertices[t], arm[k][0]]) if arm else vertices[t], all_faces)
                k += 1
            else:
                frame = renderer.render(None)
            out.write(_composite(frame, bg))
    return truth


def aligned_error_mm(pred: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame (N,): the mean per-joint distance (mm) of ``pred`` (N, 21, 3) to ``truth``
    after the best similarity transform of ``pred``, and that transform's scale."""
    import torch

    from ..hand_model.ik import similarity_align

    p = torch.as_tensor(np.asarray(pred, dtype=np.float64))
    q = torch.as_tensor(np.asarray(truth, dtype=np.float64))
    s, R, t = similarity_align(p, q)
    aligned = s[:, None, None] * (p @ R.transpose(1, 2)) + t[:, None, :]
    err = (aligned - q).norm(dim=-1).mean(dim=-1)
    return 1000.0 * err.numpy(), s.numpy()


@dataclass
class RoundtripRow:
    name: str
    label: str
    frames: int
    found: int = 0  # frames where the pose models found the hand
    error_mm: float = float("nan")  # median over detected frames of the aligned per-joint error
    scale: float = float("nan")  # median similarity scale, MediaPipe -> truth
    batch: str | None = None  # recognised from the recovered keypoints (one-step error)
    batch_truth: str | None = None  # recognised from the rendered truth keypoints
    live: str | None = None  # the live recogniser's first decision
    live_onset: int | None = None
    live_frame: int | None = None  # source frame of that decision
    live_latency_ms: float = float("nan")  # median per-frame latency of the live run
    notes: list[str] = field(default_factory=list)

    @property
    def live_fraction(self) -> float:
        """How far into the clip the decision came: (decision frame + 1) / frames."""
        return (self.live_frame + 1) / self.frames if self.live_frame is not None else float("nan")


def render_and_extract(clips: list[Clip], out, *, background: str = "dark", size=(640, 480), fill: float = 0.5,
                       threads: int | None = 1, progress: bool = False, log=None, forearm: bool = True,
                       reuse: bool = False) -> tuple[dict, dict, Path]:
    """Render ``clips`` as videos ``out/videos/<label>/<name>.mp4`` and extract them with the
    shipped pose models into ``out/extracted``: (truth keypoints by (label, name), recovered
    clips by (label, name) -- missing where no hand was found --, the videos folder).

    ``out/render.json`` records what was rendered (the clips, background, size, fill, forearm);
    with ``reuse``, when it matches and ``out/extracted`` is there, the videos are neither
    rendered nor extracted again (the truths are refitted, which takes a fraction of a second
    per clip)."""
    import json

    from ..data.dataset import load_dataset
    from ..fileio import write_json
    from ..pose.extract import ExtractOptions, extract
    from ..rendering.mesh import MeshRenderer

    out = Path(out)
    videos = out / "videos"
    background_image(background, size)  # a bad name fails before any work
    record = {"clips": [[c.label, c.name, len(c)] for c in clips], "background": background, "size": list(size),
              "fill": fill, "forearm": forearm}
    marker = out / "render.json"
    if reuse and marker.is_file() and (out / "extracted" / "dataset.json").is_file():
        try:
            same = json.loads(marker.read_text()) == record
        except (OSError, ValueError):
            same = False
        if same:
            truths = {(c.label, c.name): clip_truth(c) for c in clips}
            ds = load_dataset(out / "extracted")
            if log:
                log(f"reused the videos and extraction in {out}")
            return truths, {(c.label, c.name): c for c in ds.clips}, videos
    marker.unlink(missing_ok=True)
    truths = {}
    with MeshRenderer(size) as renderer:
        for i, clip in enumerate(clips):
            path = videos / clip.label / f"{clip.name}.mp4"
            truths[(clip.label, clip.name)] = render_clip(clip, path, renderer=renderer, hand="builtin", background=background,
                                                          fill=fill, seed=i, forearm=forearm)
            if log:
                log(f"rendered {path}")
    options = ExtractOptions(long_gaps="mask", max_gap=3, min_frames=2)
    try:
        ds = extract(videos, out / "extracted", options=options, skip_bad=True, progress=progress, threads=threads,
                     overwrite=True, log=lambda *_: None)
    except SmashgError as exc:  # no hand in any video
        if log:
            log(f"warning: {exc}")
        return truths, {}, videos
    write_json(marker, record)
    return truths, {(c.label, c.name): c for c in ds.clips}, videos


def frame_pairs(rendered: tuple) -> tuple[np.ndarray, np.ndarray]:
    """From what :func:`render_and_extract` returned: (recovered, truth) keypoints (N, 21, 3) of
    every frame where the pose models found the hand (interpolated frames left out), the pairs
    a :func:`~smashg_torch.pose.adapter.fit_adapter` learns from."""
    truths, extracted, _ = rendered
    pred, true = [], []
    for key, got in sorted(extracted.items()):
        idx = np.asarray(got.extra["frame_index"], dtype=int)
        det = got.mask & ~np.asarray(got.extra["interpolated"], dtype=bool)
        truth = truths[key][idx[det]]
        ok = np.isfinite(truth).all(axis=(1, 2))
        pred.append(got.keypoints[det][ok])
        true.append(truth[ok])
    if not pred or not sum(len(p) for p in pred):
        raise SmashgError("no frame where the pose models found the hand")
    return np.concatenate(pred), np.concatenate(true)


def recovered_clips(clips: list[Clip], out, **kwargs) -> Dataset:
    """The clips as the pose models recover them from their rendered videos (a dataset to
    train gesture models on the estimator's own keypoints)."""
    _, extracted, _ = render_and_extract(clips, out, **kwargs)
    if not extracted:
        raise SmashgError("the pose models found no hand in any rendered video")
    got = list(extracted.values())
    return Dataset(got, sorted({c.label for c in got}))


def run_roundtrip(clips: list[Clip], models: dict[str, GestureModel], out, *, background: str = "dark",
                  size=(640, 480), fill: float = 0.5, settings: LiveSettings | None = None, threads: int | None = 1,
                  progress: bool = False, log=None, rendered: tuple | None = None, adapter=None) -> list[RoundtripRow]:
    """Render ``clips`` as videos under ``out/videos/<label>/<name>.mp4``, extract them with the
    shipped pose models (``out/extracted``), and recognise them in batch and live with
    ``models``. ``rendered``: what :func:`render_and_extract` returned for these clips before
    (to score another set of models without rendering again). ``adapter``: a
    :class:`~smashg_torch.pose.adapter.SkeletonAdapter` the recovered keypoints go through
    first, in batch and live (the keypoint error is then the adapted keypoints')."""
    from ..pose.backend import make_backend

    if rendered is None:
        rendered = render_and_extract(clips, out, background=background, size=size, fill=fill, threads=threads,
                                      progress=progress, log=log)
    truths, extracted, videos = rendered
    rows = [RoundtripRow(c.name, c.label, len(c)) for c in clips]
    estimator = make_backend("mediapipe", tracking=True, threads=threads)
    for row in rows:
        truth = truths[(row.label, row.name)]
        ok_truth = np.isfinite(truth).all(axis=(1, 2))
        truth_clip = Clip(row.name, row.label, ok_truth, keypoints=np.where(ok_truth[:, None, None], truth, np.nan), fps=clips[0].fps)
        row.batch_truth = recognise(models, truth_clip)[0]
        got = extracted.get((row.label, row.name))
        if got is not None and adapter is not None:
            got = replace(got, keypoints=adapter.apply(got.keypoints))
        if got is not None:
            idx = np.asarray(got.extra["frame_index"], dtype=int)
            detected = got.mask & ~np.asarray(got.extra["interpolated"], dtype=bool)
            row.found = int(detected.sum())
            both = detected & ok_truth[idx]
            if both.any():
                err, scale = aligned_error_mm(got.keypoints[both], truth[idx[both]])
                row.error_mm, row.scale = float(np.median(err)), float(np.median(scale))
            if (got.mask[:-1] & got.mask[1:]).any():  # a recovered clip needs one pair of frames to be scored
                row.batch = recognise(models, got)[0]
            else:
                row.notes.append("no two consecutive frames with a hand")
        t0 = time.perf_counter()
        report = run_live(videos / row.label / f"{row.name}.mp4", estimator, models, settings, realtime=False, adapter=adapter)
        if report.decisions:
            row.live, row.live_onset, row.live_frame = report.decisions[0]
        row.live_latency_ms = float(np.median(report.latency_ms)) if report.latency_ms else float("nan")
        if log:
            log(f"{row.label}/{row.name}: hand in {row.found}/{row.frames} frames, batch {row.batch}, live {row.live} "
                f"({time.perf_counter() - t0:.1f} s)")
    if hasattr(estimator, "close"):
        estimator.close()
    return rows


def summary(rows: list[RoundtripRow]) -> dict:
    """The closed loop's numbers over ``rows``."""
    frames = sum(r.frames for r in rows)
    fin = lambda xs: [x for x in xs if np.isfinite(x)]  # noqa: E731
    decided = [r for r in rows if r.live is not None]
    return {
        "clips": len(rows),
        "hand_found": sum(r.found for r in rows) / frames if frames else float("nan"),
        "error_mm": float(np.median(fin([r.error_mm for r in rows]))) if fin([r.error_mm for r in rows]) else float("nan"),
        "batch_accuracy": float(np.mean([r.batch == r.label for r in rows])) if rows else float("nan"),
        "truth_accuracy": float(np.mean([r.batch_truth == r.label for r in rows])) if rows else float("nan"),
        "live_accuracy": float(np.mean([r.live == r.label for r in rows])) if rows else float("nan"),
        "live_decided": len(decided) / len(rows) if rows else float("nan"),
        "live_fraction": float(np.mean([r.live_fraction for r in decided])) if decided else float("nan"),
        "live_latency_ms": float(np.median(fin([r.live_latency_ms for r in rows]))) if fin([r.live_latency_ms for r in rows]) else float("nan"),
    }


def table(rows: list[RoundtripRow]) -> str:
    """A markdown table: one line per clip, then the summary."""
    lines = ["| clip | gesture | frames | hand found | error mm (aligned) | scale | batch | batch on truth | live | live at (share of clip) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.name} | {r.label} | {r.frames} | {r.found / r.frames:.0%} | {r.error_mm:.1f} | {r.scale:.2f} | "
                     f"{r.batch or '-'} | {r.batch_truth or '-'} | {r.live or 'undecided'} | "
                     f"{'-' if r.live_frame is None else f'frame {r.live_frame} ({r.live_fraction:.2f})'} |")
    s = summary(rows)
    lines += ["", "| clips | hand found | keypoint error mm (median, aligned) | batch accuracy | batch on rendered truth | "
                  "live accuracy | live decided | live decision at (mean share of clip) | live latency ms (median) |",
              "|---|---|---|---|---|---|---|---|---|",
              f"| {s['clips']} | {s['hand_found']:.1%} | {s['error_mm']:.1f} | {s['batch_accuracy']:.0%} | {s['truth_accuracy']:.0%} | "
              f"{s['live_accuracy']:.0%} | {s['live_decided']:.0%} | {s['live_fraction']:.2f} | {s['live_latency_ms']:.1f} |"]
    return "\n".join(lines)


def holdout_clips(dataset: Dataset, per_gesture: int) -> tuple[list[int], list[int]]:
    """(train, held-out) clip indices: the last ``per_gesture`` clips of each gesture held out."""
    from ..features import split_holdout

    return split_holdout(dataset, per_gesture)


def strip_figure(videos, extracted: dict, keys: list[tuple[str, str]], path, width: int = 240) -> Path:
    """A PNG: for each (label, name) in ``keys`` a row of its video's first, middle and last
    frames with the landmarks the pose models found drawn over them (green; none: no hand)."""
    import cv2

    from ..fileio import atomic_write
    from ..layout import BONES

    rows = []
    for label, name in keys:
        cap = cv2.VideoCapture(str(Path(videos) / label / f"{name}.mp4"))
        frames = []
        while True:
            ok, f = cap.read()
            if not ok:
                break
            frames.append(f)
        cap.release()
        if not frames:
            continue
        got = extracted.get((label, name))
        where = {}
        if got is not None:
            det = got.mask & ~np.asarray(got.extra["interpolated"], dtype=bool)
            where = {int(i): got.extra["image_keypoints"][k] for k, i in enumerate(got.extra["frame_index"]) if det[k]}
        cells = []
        for t in (0, len(frames) // 2, len(frames) - 1):
            img = frames[t].copy()
            pts = where.get(t)
            if pts is not None:
                for a, b in BONES:
                    cv2.line(img, tuple(int(v) for v in pts[a, :2]), tuple(int(v) for v in pts[b, :2]), (60, 220, 60), 2, cv2.LINE_AA)
            cv2.putText(img, f"{label} {t + 1}/{len(frames)}{'' if pts is not None else ' no hand'}", (8, 24),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2, cv2.LINE_AA)
            h = int(round(img.shape[0] * width / img.shape[1]))
            cells.append(cv2.resize(img, (width, h), interpolation=cv2.INTER_AREA))
        rows.append(np.concatenate(cells, axis=1))
    if not rows:
        raise SmashgError("no video frames to draw")
    sheet = np.concatenate(rows, axis=0)
    return atomic_write(path, lambda tmp: cv2.imwrite(tmp + ".png", sheet) and Path(tmp + ".png").replace(tmp))


def adapter_figure(rendered: tuple, adapter, keys: list[tuple[str, str]], path) -> Path:
    """A PNG: for each (label, name) in ``keys`` (one column each) the middle frame where the
    pose models found the hand, wrist-centred, seen face-on to the TRUTH's palm (one rotation for
    all three, no alignment, so a turned estimate shows): the rendered truth (grey), the pose
    models' keypoints (red) and the same mapped through ``adapter`` (green), with each one's
    mean per-joint distance to the truth."""
    from ..features import palm_frame
    from .plots import _save, draw_skeleton, plt

    truths, extracted, _ = rendered
    cols = []
    for key in keys:
        got = extracted.get(key)
        if got is None:
            continue
        idx = np.asarray(got.extra["frame_index"], dtype=int)
        det = np.flatnonzero(got.mask & ~np.asarray(got.extra["interpolated"], dtype=bool))
        det = [k for k in det if np.isfinite(truths[key][idx[k]]).all()]
        if det:
            k = det[len(det) // 2]
            cols.append((key, idx[k], truths[key][idx[k]], got.keypoints[k], adapter.apply(got.keypoints[k])))
    if not cols:
        raise SmashgError("no frame with a found hand to draw")
    fig, axes = plt.subplots(1, len(cols), figsize=(2.4 * len(cols), 2.9), squeeze=False)
    for ax, ((label, name), t, truth, pred, mapped) in zip(axes[0], cols):
        R = palm_frame(truth)
        centred = [1000 * (k - k[0]) @ R.T for k in (truth, pred, mapped)]  # truth's palm frame: index knuckle on +x
        err = [np.linalg.norm(c - centred[0], axis=-1).mean() for c in centred[1:]]
        for c, color, what in zip(centred, ("0.55", "C3", "C2"), ("rendered truth", "pose models", "through the adapter")):
            draw_skeleton(ax, np.stack([c[:, 2], -c[:, 0], c[:, 1]], axis=-1), color=color, label=what)
        ax.set_aspect("equal")
        ax.invert_yaxis()
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"{name} frame {t}\nred {err[0]:.0f} mm, green {err[1]:.0f} mm", fontsize=8)
    fig.legend(*axes[0, 0].get_legend_handles_labels(), fontsize=7, loc="lower center", ncol=3, bbox_to_anchor=(0.5, -0.08))
    fig.suptitle("Held-out frames, wrist-centred, face-on to the true palm: truth (grey), MediaPipe (red), "
                 "through the skeleton adapter (green)", fontsize=8, y=1.06)
    return _save(fig, path)
