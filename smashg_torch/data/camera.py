"""The built-in gestures as a camera sees them: the shipped pose network's keypoints on rendered
videos of the generator's hands.

    python -m smashg_torch.data.camera --out DIR        (regenerate the shipped dataset)

Each clip is a built-in clip (:func:`smashg_torch.data.synthetic.make_clip`, the very clip
``data=builtin`` holds for the same seed, gesture and index) filmed under one
:class:`Appearance`:

1. its noise-free keypoints are placed in front of a fixed webcam (:func:`webcam`: 640x480,
   focal length 520 px, about 63 degrees across): scaled to the appearance's hand size,
   turned by its camera angle about the hand's centre and moved to its camera distance
   (:func:`stage`); a right hand is the mirror image (x -> -x) of the left one;
2. the existing renderer draws it (:func:`smashg_torch.analysis.roundtrip.render_clip`: the
   hand model fitted by IK, its mesh with a forearm, the appearance's skin colour and lights,
   composited onto its background) as an H.264 video at the clip's 15 fps (:func:`render_video`);
3. the shipped ONNX MediaPipe models extract it as ``python -m smashg_torch.extract`` would
   (:func:`smashg_torch.pose.extract.extract_source`, tracking on, gaps of up to 3 frames
   interpolated, longer ones masked): the world landmarks, metres, a right hand mirrored into the
   left-hand convention by extract's own handedness vote.

The clip holds what extract writes (``keypoints`` (T, 21, 3), ``mask``, ``image_keypoints``,
``presence``, ``handedness_score``, ``interpolated``, ``frame_index``) and beside them

- ``truth`` (T, 21, 3): the generator's noise-free keypoints of the same frames, as staged in
  step 1 (camera frame, metres, left-hand convention: a right hand's truth is mirrored back);
- ``truth_rendered`` (T, 21, 3): the fitted mesh's keypoints, what the video shows (also
  left-hand convention);

float32 (the loader reads keypoints as float64). ``provenance`` records the generator's
settings, the appearance, the renderer, the video and extract's handedness decision.

Appearances: every setting is named, and two disjoint sets are defined, :data:`BUILD` (the
shipped dataset is made with it) and :data:`HELD_OUT` (skin tones, backgrounds, lighting, hand
sizes, camera distances and angles never used in :data:`BUILD`; left and right hands are in
both), for testing on appearance the models never saw. :func:`appearance_for` draws a clip's
appearance from a set, balanced within each gesture; :func:`render_video` renders any clip with
any appearance; :func:`camera_clip` does all three steps for one clip.

The shipped dataset (:data:`CAMERA_DATA`, ``data=camera``, ``--data package:camera``) was made
by :func:`generate` with seed 0, 9 clips per gesture; regenerating it with the same seed on the
same software gives the same keypoints (rendering: pyrender on EGL; estimation: onnxruntime on
one thread). See docs/camera_data.md.
"""
from __future__ import annotations

import sys
import tempfile
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from .. import GESTURES, __version__
from ..errors import DatasetError, SmashgError
from .dataset import MANIFEST, Clip, Dataset, load_dataset

GENERATOR = "smashg_torch.data.camera"
GENERATOR_VERSION = 1
#: the shipped dataset (package data)
CAMERA_DATA = Path(__file__).resolve().parents[1] / "camera_data"
#: the webcam: frame size and focal length (pixels)
VIDEO_SIZE = (640, 480)
FOCAL_PX = 520.0
#: extract's settings for the rendered videos (those of :func:`~smashg_torch.analysis.roundtrip.render_and_extract`)
EXTRACT_SETTINGS = {"long_gaps": "mask", "max_gap": 3, "min_frames": 2}

# ----------------------------------------------------------------------------------------
# named settings
# ----------------------------------------------------------------------------------------

#: skin colours, display RGB 0..1 (the renderer's default is "default")
SKIN_TONES: dict[str, tuple[float, float, float]] = {
    "default": (0.88, 0.66, 0.54),
    "fair": (0.94, 0.76, 0.66),
    "tan": (0.72, 0.50, 0.36),
    "brown": (0.52, 0.34, 0.24),
    # held out
    "pale_pink": (0.97, 0.82, 0.78),
    "olive": (0.78, 0.62, 0.42),
    "deep_brown": (0.33, 0.21, 0.15),
}


def _lighting(ambient, *lights):
    from ..rendering.mesh import Light

    return {"ambient": tuple(float(a) for a in ambient), "lights": tuple(Light(*light) for light in lights)}


#: lighting: ambient RGB and directional lights (colour, intensity, yaw, pitch; degrees, yaw < 0
#: from the left, pitch > 0 from above; see :class:`smashg_torch.rendering.mesh.Light`)
LIGHTINGS: dict[str, dict] = {
    # the renderer's own: a key light from the camera, a fill from the upper left
    "studio": _lighting((0.36, 0.36, 0.36), ((1.0, 1.0, 1.0), 0.62, 0.0, 0.0), ((1.0, 1.0, 1.0), 0.3, -40.0, 35.0)),
    "warm_lamp": _lighting((0.30, 0.27, 0.24), ((1.0, 0.85, 0.65), 0.72, 35.0, 25.0), ((0.8, 0.85, 1.0), 0.15, -30.0, 0.0)),
    "overcast": _lighting((0.52, 0.54, 0.58), ((0.95, 0.97, 1.0), 0.35, 0.0, 10.0)),
    "side_window": _lighting((0.22, 0.23, 0.25), ((0.92, 0.96, 1.0), 0.85, -60.0, 10.0), ((1.0, 1.0, 1.0), 0.12, 20.0, 0.0)),
    # held out
    "dim_evening": _lighting((0.17, 0.15, 0.14), ((1.0, 0.74, 0.48), 0.45, 20.0, -20.0)),
    "overhead_fluorescent": _lighting((0.34, 0.36, 0.35), ((0.92, 1.0, 0.95), 0.75, 0.0, 70.0)),
    "harsh_right": _lighting((0.12, 0.12, 0.12), ((1.0, 1.0, 1.0), 1.0, 70.0, 5.0)),
}

#: backgrounds (see :func:`background_image`)
BACKGROUNDS = ("plain", "dark", "textured", "wood", "office",
               "white_wall", "green_curtain", "bookshelf", "noisy_warm")


@dataclass(frozen=True)
class AppearanceSet:
    """The settings a set of clips is drawn from (names of :data:`SKIN_TONES`,
    :data:`BACKGROUNDS`, :data:`LIGHTINGS`; hand sizes relative to the reference adult hand;
    camera distances in metres from the camera to the hand's centre; camera angles
    ``(yaw, pitch)`` in degrees, the camera moved around the hand's centre)."""

    name: str
    skins: tuple[str, ...]
    backgrounds: tuple[str, ...]
    lightings: tuple[str, ...]
    hand_sizes: tuple[float, ...]
    distances: tuple[float, ...]
    angles: tuple[tuple[float, float], ...]
    hands: tuple[str, ...] = ("left", "right")

    #: the factors that are kept apart between sets (hands are in every set)
    FACTORS = ("skins", "backgrounds", "lightings", "hand_sizes", "distances", "angles")


BUILD = AppearanceSet(
    name="build",
    skins=("default", "fair", "tan", "brown"),
    backgrounds=("plain", "dark", "textured", "wood", "office"),
    lightings=("studio", "warm_lamp", "overcast", "side_window"),
    hand_sizes=(0.92, 1.0, 1.08),
    distances=(0.40, 0.50, 0.60),
    angles=((0.0, 0.0), (15.0, 0.0), (-15.0, 0.0), (0.0, 12.0), (0.0, -12.0)),
)
HELD_OUT = AppearanceSet(
    name="held_out",
    skins=("pale_pink", "olive", "deep_brown"),
    backgrounds=("white_wall", "green_curtain", "bookshelf", "noisy_warm"),
    lightings=("dim_evening", "overhead_fluorescent", "harsh_right"),
    hand_sizes=(0.84, 1.16),
    distances=(0.34, 0.70),
    angles=((28.0, 0.0), (-25.0, 10.0), (0.0, -22.0), (18.0, 18.0)),
)
APPEARANCE_SETS = {s.name: s for s in (BUILD, HELD_OUT)}


@dataclass(frozen=True)
class Appearance:
    """How one clip is filmed: skin, background, lighting (names), hand size (relative to the
    reference adult hand, replacing the generator's own size), camera distance (m) and angle
    (yaw, pitch; degrees) and which hand."""

    skin: str = "default"
    background: str = "plain"
    lighting: str = "studio"
    hand_size: float = 1.0
    distance: float = 0.5
    yaw: float = 0.0
    pitch: float = 0.0
    hand: str = "left"

    def check(self) -> "Appearance":
        for what, value, known in (("skin", self.skin, SKIN_TONES), ("background", self.background, BACKGROUNDS),
                                   ("lighting", self.lighting, LIGHTINGS), ("hand", self.hand, ("left", "right"))):
            if value not in known:
                raise SmashgError(f"unknown {what} {value!r}; known: {', '.join(known)}")
        if not (0.5 <= self.hand_size <= 1.5):
            raise SmashgError(f"hand_size must be in 0.5..1.5, got {self.hand_size}")
        if not (0.2 <= self.distance <= 1.5):
            raise SmashgError(f"distance must be in 0.2..1.5 m, got {self.distance}")
        if not (abs(self.yaw) <= 60 and abs(self.pitch) <= 60):
            raise SmashgError(f"camera angle must be within 60 degrees, got yaw {self.yaw}, pitch {self.pitch}")
        return self

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Appearance":
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise SmashgError(f"unknown appearance field(s) {sorted(unknown)}; known: {', '.join(sorted(names))}")
        return cls(**d).check()

    def look(self):
        """The renderer's :class:`~smashg_torch.rendering.mesh.Look` for this appearance."""
        from ..rendering.mesh import Look

        light = LIGHTINGS[self.lighting]
        return Look(skin=SKIN_TONES[self.skin], ambient=light["ambient"], lights=light["lights"])

    def in_set(self, appearances: AppearanceSet) -> bool:
        """Whether every setting of this appearance belongs to ``appearances``."""
        return (self.skin in appearances.skins and self.background in appearances.backgrounds
                and self.lighting in appearances.lightings and self.hand_size in appearances.hand_sizes
                and self.distance in appearances.distances and (self.yaw, self.pitch) in appearances.angles
                and self.hand in appearances.hands)


def appearance_for(gesture: str, index: int, seed: int = 0, appearances: AppearanceSet = BUILD) -> Appearance:
    """The appearance of clip ``index`` of ``gesture``: each setting taken from ``appearances``
    through a permutation per gesture and factor (so a gesture's clips cycle through every value
    before any repeats), hands alternating (left first for even gesture numbers). Depends only
    on (seed, set, gesture, index)."""
    g = GESTURES.index(gesture)
    set_id = list(APPEARANCE_SETS).index(appearances.name) if appearances.name in APPEARANCE_SETS else 99
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7919, set_id, g]))
    picks = {}
    for factor in ("skins", "backgrounds", "lightings", "hand_sizes", "distances", "angles"):
        options = getattr(appearances, factor)
        perm = rng.permutation(len(options))
        picks[factor] = options[int(perm[index % len(options)])]
    hands = appearances.hands
    return Appearance(skin=picks["skins"], background=picks["backgrounds"], lighting=picks["lightings"],
                      hand_size=float(picks["hand_sizes"]), distance=float(picks["distances"]),
                      yaw=float(picks["angles"][0]), pitch=float(picks["angles"][1]),
                      hand=hands[(index + g) % len(hands)]).check()


# ----------------------------------------------------------------------------------------
# camera, staging, backgrounds
# ----------------------------------------------------------------------------------------


def webcam(size=VIDEO_SIZE, focal: float = FOCAL_PX):
    """The fixed camera every clip is filmed with: at the origin, OpenCV axes, principal point at
    the centre."""
    from ..rendering.camera import Camera

    width, height = size
    return Camera(int(width), int(height), float(focal), float(focal), width / 2, height / 2, np.zeros(3), znear=0.01, zfar=10.0)


def _rotation(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """The camera's turn about the hand: yaw about the vertical (y), then pitch about x."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("yx", [yaw_deg, pitch_deg], degrees=True).as_matrix()


def stage(keypoints: np.ndarray, appearance: Appearance, hand_scale: float = 1.0) -> np.ndarray:
    """The generator's noise-free left-hand ``keypoints`` (T, 21, 3), camera frame, metres, as the
    webcam sees them under ``appearance`` (left-hand convention, whatever ``appearance.hand``):
    scaled about the hand's centre (the mean of the wrist and knuckles over the clip) from
    ``hand_scale`` (the generator's size) to ``appearance.hand_size``, turned by the camera angle
    about that centre, and moved along the line of sight so that the centre is
    ``appearance.distance`` from the camera."""
    k = np.asarray(keypoints, dtype=np.float64)
    centre = k[:, [0, 5, 9, 13, 17]].mean(axis=(0, 1))
    factor = appearance.hand_size / float(hand_scale)
    R = _rotation(appearance.yaw, appearance.pitch)
    moved = centre * (appearance.distance / centre[2])
    return factor * (k - centre) @ R + moved


MIRROR = np.array([-1.0, 1.0, 1.0])  # world x -> -x, as extract mirrors a right hand


def background_image(name: str, size=VIDEO_SIZE, seed: int = 0) -> np.ndarray | None:
    """(H, W, 3) uint8 RGB background ``name`` (:data:`BACKGROUNDS`), or None for ``plain``
    (the renderer's own light grey). ``seed`` varies the random ones (textured, wood, office,
    bookshelf, noisy_warm, green_curtain)."""
    import cv2

    from ..analysis import roundtrip

    if name not in BACKGROUNDS:
        raise SmashgError(f"unknown background {name!r}; known: {', '.join(BACKGROUNDS)}")
    if name in roundtrip.BACKGROUNDS:
        return roundtrip.background_image(name, size, seed)
    width, height = (int(s) for s in size)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 104729, BACKGROUNDS.index(name)]))
    x = np.arange(width)[None, :]
    y = np.arange(height)[:, None]
    if name == "wood":  # vertical planks with grain
        edges = np.sort(rng.integers(0, width, 5))
        plank = np.searchsorted(edges, np.arange(width))
        tint = rng.uniform(0.8, 1.15, len(edges) + 1)[plank][None, :]
        grain = 0.85 + 0.15 * np.sin(x / rng.uniform(3, 6) + 3 * np.sin(y / rng.uniform(40, 90)) + rng.uniform(0, 6))
        img = np.array([128, 86, 52], float)[None, None] * (tint * grain)[..., None]
        img = cv2.GaussianBlur(img, (0, 0), 1.2)
    elif name == "office":  # a wall, a desk edge and blurred shapes (a monitor, shelves)
        img = np.empty((height, width, 3))
        img[:] = rng.uniform(150, 200, 3)
        img[int(height * rng.uniform(0.7, 0.85)):] = rng.uniform(60, 120, 3)
        for _ in range(6):
            x0, y0 = rng.integers(0, width), rng.integers(0, height)
            w, h = rng.integers(40, 200), rng.integers(30, 160)
            img[y0:y0 + h, x0:x0 + w] = rng.uniform(30, 210, 3)
        img = cv2.GaussianBlur(img, (0, 0), 8)
    elif name == "white_wall":  # near white, lit from one side
        shade = 0.88 + 0.1 * (x / width) + 0.03 * np.cos(y / height * np.pi)
        img = np.array([236, 233, 226], float)[None, None] * shade[..., None]
    elif name == "green_curtain":  # folds
        phase = x / rng.uniform(14, 22) + 0.6 * np.sin(y / rng.uniform(60, 120))
        shade = 0.62 + 0.38 * (0.5 + 0.5 * np.sin(phase))
        img = np.array([48, 118, 66], float)[None, None] * shade[..., None]
    elif name == "bookshelf":  # rows of coloured spines, sharp edges, shelf boards
        img = np.empty((height, width, 3))
        rows = np.linspace(0, height, 4).astype(int)
        for r0, r1 in zip(rows[:-1], rows[1:]):
            xs = 0
            while xs < width:
                w = int(rng.integers(8, 28))
                img[r0:r1, xs:xs + w] = rng.uniform(25, 200, 3)
                img[r0:r0 + int(rng.integers(0, 25)), xs:xs + w] = 35  # gaps above shorter books
                xs += w
            img[max(r1 - 10, r0):r1] = (110, 78, 50)
    elif name == "noisy_warm":  # fine warm blotches
        small = rng.uniform(0, 1, (max(height // 6, 2), max(width // 6, 2), 1))
        palette = np.array([[150, 90, 60], [210, 170, 110], [90, 50, 40]], float)
        mix = small * palette[0] + (1 - small) * palette[1]
        mix = mix * rng.uniform(0.75, 1.1, small.shape)
        img = cv2.GaussianBlur(cv2.resize(mix, (width, height), interpolation=cv2.INTER_NEAREST), (0, 0), 1.5)
    else:  # pragma: no cover - every name is handled above
        raise AssertionError(name)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


# ----------------------------------------------------------------------------------------
# one clip: render, extract
# ----------------------------------------------------------------------------------------


def builtin_clip(gesture: str, index: int, seed: int = 0) -> Clip:
    """Clip ``index`` of ``gesture`` of the built-in data made with ``seed`` (the same stream as
    :func:`smashg_torch.data.synthetic.generate_dataset`)."""
    from .synthetic import make_clip

    if gesture not in GESTURES:
        raise SmashgError(f"unknown gesture {gesture!r}; known: {', '.join(GESTURES)}")
    key = [int(seed), GESTURES.index(gesture), int(index)]
    clip = make_clip(gesture, np.random.default_rng(np.random.SeedSequence(key)), index=int(index))
    clip.provenance.update(seed=int(seed), seed_sequence=key)
    return clip


def _background_seed(clip: Clip) -> int:
    p = clip.provenance
    return int(np.random.SeedSequence(list(p.get("seed_sequence", [0, 0, 0])) + [31]).generate_state(1)[0])


def render_video(clip: Clip, appearance: Appearance, path, *, renderer=None, forearm: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Render built-in ``clip``'s noise-free motion (``extra['keypoints_clean']``) under
    ``appearance`` to the mp4 ``path`` (written atomically); returns (truth, truth_rendered),
    (T, 21, 3) each, left-hand convention, camera frame, metres: the staged generator keypoints
    (:func:`stage`) and the fitted mesh's keypoints (what the video shows; NaN where the fit left
    a frame out). ``renderer``: a :class:`~smashg_torch.rendering.mesh.MeshRenderer` of
    :data:`VIDEO_SIZE` to reuse (its look is set here)."""
    from ..analysis.roundtrip import render_clip
    from ..rendering.mesh import MeshRenderer

    appearance.check()
    clean = clip.extra.get("keypoints_clean")
    if clean is None:
        raise SmashgError(f"{clip.name}: not a built-in clip (no keypoints_clean)")
    truth = stage(clean, appearance, clip.provenance.get("hand_scale", 1.0))
    right = appearance.hand == "right"
    shown = Clip(clip.name, clip.label, np.ones(len(truth), bool), keypoints=truth * MIRROR if right else truth,
                 fps=clip.fps, handedness=appearance.hand)
    own = renderer is None
    renderer = renderer or MeshRenderer(VIDEO_SIZE)
    try:
        renderer.set_look(appearance.look())
        bg = background_image(appearance.background, renderer.size, _background_seed(clip))
        if bg is None:
            bg = "plain"
        rendered = render_clip(shown, path, renderer=renderer, hand="builtin", background=bg, forearm=forearm,
                               camera=webcam(renderer.size))
    finally:
        if own:
            renderer.close()
    return truth, rendered * MIRROR if right else rendered


def make_estimator(threads: int = 1):
    """The shipped pose models as extract runs them (MediaPipe, tracking, CPU, ``threads``)."""
    from ..pose.backend import make_backend

    return make_backend("mediapipe", tracking=True, threads=threads)


def _f32(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float32)


def camera_clip(gesture: str, index: int, seed: int = 0, appearance: Appearance | None = None, *,
                appearances: AppearanceSet = BUILD, renderer=None, estimator=None, workdir=None,
                video=None) -> Clip | None:
    """Built-in clip ``index`` of ``gesture`` (``seed``) filmed under ``appearance`` (default:
    :func:`appearance_for` from ``appearances``) and extracted by the shipped pose models: a
    dataset clip (see the module docstring), or None when no hand is found in any frame.
    ``renderer``, ``estimator`` (:func:`make_estimator`): reuse them across clips; ``video``: keep
    the rendered mp4 at this path (else it is written under ``workdir`` or a temporary folder
    and removed)."""
    from ..pose.extract import ExtractError, ExtractOptions, Source, extract_source

    base = builtin_clip(gesture, index, seed)
    appearance = (appearance or appearance_for(gesture, index, seed, appearances)).check()
    set_name = next((s.name for s in APPEARANCE_SETS.values() if appearance.in_set(s)), "custom")
    from ..rendering.mesh import MeshRenderer

    own_estimator, own_renderer = estimator is None, renderer is None
    estimator = estimator or make_estimator()
    try:
        renderer = renderer or MeshRenderer(VIDEO_SIZE)
        backend = renderer.backend
        with tempfile.TemporaryDirectory(dir=workdir, prefix="smashg-camera-") as tmp:
            path = Path(video) if video is not None else Path(tmp) / gesture / f"{base.name}.mp4"
            truth, rendered = render_video(base, appearance, path, renderer=renderer)
            try:
                got = extract_source(Source(path, gesture, base.name, "video"), estimator, ExtractOptions(**EXTRACT_SETTINGS),
                                     progress=False, provenance={"backend": "mediapipe", "tracking": True})
            except ExtractError:
                return None
    finally:
        if own_renderer and renderer is not None:
            renderer.close()
        if own_estimator and hasattr(estimator, "close"):
            estimator.close()
    (got,) = got  # long gaps are masked, so one clip per video
    idx = np.asarray(got.extra["frame_index"], dtype=np.int64)
    prov = {k: v for k, v in got.provenance.items() if k not in ("source", "smashg_version")}
    provenance = {
        "generator": GENERATOR,
        "generator_version": GENERATOR_VERSION,
        "smashg_version": __version__,
        "base": base.provenance,
        "appearance": appearance.to_dict(),
        "appearance_set": set_name,
        "rendered_hand": appearance.hand,
        "video": {"size": list(VIDEO_SIZE), "focal_px": FOCAL_PX, "fps": base.fps, "frames": len(base),
                  "renderer": backend, "forearm": True},
        "extract": prov,
        "frame": "keypoints: MediaPipe world landmarks (metres, camera-aligned axes, origin near the hand's centre); "
                 "truth, truth_rendered: camera frame (OpenCV), metres; all in the left-hand convention",
    }
    return Clip(
        name=base.name, label=gesture, mask=got.mask, keypoints=_f32(got.keypoints), fps=got.fps,
        handedness=got.handedness, provenance=provenance,
        extra={"truth": _f32(truth[idx]), "truth_rendered": _f32(rendered[idx]),
               "image_keypoints": _f32(got.extra["image_keypoints"]), "presence": _f32(got.extra["presence"]),
               "handedness_score": _f32(got.extra["handedness_score"]), "interpolated": got.extra["interpolated"],
               "frame_index": idx.astype(np.int32)},
    )


# ----------------------------------------------------------------------------------------
# the dataset
# ----------------------------------------------------------------------------------------


def generate(n_clips: int = 9, seed: int = 0, gestures=GESTURES, appearances: AppearanceSet = BUILD, *,
             progress: bool = True, threads: int = 1, videos=None, log=None) -> Dataset:
    """``n_clips`` camera clips of each gesture (:func:`camera_clip`), appearances from
    ``appearances``; clips with no hand found are left out (``log`` says so). ``videos``: keep
    the rendered videos in this folder as ``<gesture>/<clip>.mp4``."""
    from tqdm.auto import tqdm

    from ..rendering.mesh import MeshRenderer

    gestures = list(gestures)
    for g in gestures:
        if g not in GESTURES:
            raise SmashgError(f"unknown gesture {g!r}; known: {', '.join(GESTURES)}")
    try:
        import torch

        torch.set_num_threads(1)  # the IK fit: one thread, so that its floating-point sums do not depend on the machine
    except ImportError:  # pragma: no cover
        pass
    clips, missing = [], []
    jobs = [(g, i) for g in gestures for i in range(n_clips)]
    estimator = make_estimator(threads)
    bar = tqdm(jobs, desc="camera data", unit="clip", file=sys.stderr, disable=not progress, dynamic_ncols=True)
    try:
        with MeshRenderer(VIDEO_SIZE) as renderer:
            for g, i in bar:
                bar.set_postfix_str(f"{g} {i}")
                video = None if videos is None else Path(videos) / g / f"{g}_{i:03d}.mp4"
                clip = camera_clip(g, i, seed, appearances=appearances, renderer=renderer, estimator=estimator, video=video)
                if clip is None:
                    missing.append(f"{g}_{i:03d}")
                    if log:
                        log(f"warning: {g}_{i:03d}: the pose models found no hand in any frame; left out")
                    continue
                clips.append(clip)
    finally:
        bar.close()
        if hasattr(estimator, "close"):
            estimator.close()
    if not clips:
        raise SmashgError("the pose models found no hand in any rendered video")
    description = (f"the built-in gestures as the camera sees them ({GENERATOR} v{GENERATOR_VERSION}): seed {seed}, "
                   f"{n_clips} clips per gesture, appearance set {appearances.name!r}"
                   + (f"; no hand found in {', '.join(missing)}" if missing else ""))
    return Dataset(clips=clips, labels=gestures, description=description)


def open_camera_data(path=None) -> Dataset:
    """The shipped camera dataset (:data:`CAMERA_DATA`), or the one at ``path``."""
    root = Path(path) if path is not None else CAMERA_DATA
    if not (root / MANIFEST).is_file():
        raise DatasetError(f"{root}: the camera dataset is missing (no {MANIFEST}); regenerate it with "
                           f"python -m smashg_torch.data.camera --out {root}")
    return load_dataset(root)


def clip_error_mm(clip: Clip, against: str = "truth") -> np.ndarray:
    """Per detected (not interpolated) frame, the mean per-joint distance (mm) of the clip's
    keypoints to ``against`` (``truth`` or ``truth_rendered``) after the best similarity
    transform (the pose models' world landmarks have their own origin and scale)."""
    from ..analysis.roundtrip import aligned_error_mm

    det = clip.mask & ~np.asarray(clip.extra["interpolated"], dtype=bool)
    ref = np.asarray(clip.extra[against], dtype=np.float64)[det]
    ok = np.isfinite(ref).all(axis=(1, 2))
    return aligned_error_mm(clip.keypoints[det][ok], ref[ok])[0]


# ----------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------


def _check_out(out: Path, overwrite: bool) -> Path:
    from ..cli import check_writable

    check_writable(out, "--out")
    if out.exists():
        if not out.is_dir():
            raise SmashgError(f"--out {out}: exists and is not a folder")
        if any(out.iterdir()):
            if not (out / MANIFEST).is_file():
                raise SmashgError(f"--out {out}: exists and is not a dataset (no {MANIFEST}); refusing to replace it")
            if not overwrite:
                raise SmashgError(f"--out {out}: already exists (pass --overwrite to replace it)")
    return out


def main(argv=None) -> None:
    from ..cli import ArgumentParser, user_errors

    p = ArgumentParser(
        prog="python -m smashg_torch.data.camera",
        description="Make the built-in gestures as the camera sees them: each built-in clip rendered as a "
                    "640x480 video (its own appearance: skin, background, lighting, hand size, camera distance "
                    "and angle, left or right hand), and the shipped pose models' keypoints read back from it, "
                    "mirrored as extract mirrors a right hand, with the generator's truth beside them. "
                    "With the defaults this regenerates the dataset shipped in smashg_torch/camera_data "
                    "(same seed, same keypoints). It takes several minutes (see docs/camera_data.md).",
        epilog="Examples:\n  python -m smashg_torch.data.camera --out runs/camera_data\n"
               "  python -m smashg_torch.data.camera --out runs/held_out --set held_out --clips 3 --videos runs/held_out_videos\n"
               "Train on the result with: python -m smashg_torch.train data=camera data.path=DIR",
        formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="the dataset folder to write (made atomically; must not exist unless --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it is an existing dataset")
    p.add_argument("--seed", type=int, default=0, help="generator seed (default: 0, the shipped data)")
    p.add_argument("--clips", type=int, default=9, help="clips per gesture (default: 9, the shipped data)")
    p.add_argument("--gestures", default=None, help=f"comma-separated subset of {', '.join(GESTURES)} (default: all)")
    p.add_argument("--set", default="build", choices=list(APPEARANCE_SETS),
                   help="appearance set: build (the shipped data) or held_out (settings the shipped data never uses)")
    p.add_argument("--videos", default=None, help="also keep the rendered videos in this folder (<gesture>/<clip>.mp4)")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads (default: 1; other values may change the last digits)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")

    @user_errors
    def run(args):
        out = _check_out(Path(args.out), args.overwrite)
        if args.clips < 1:
            raise SmashgError(f"--clips must be at least 1, got {args.clips}")
        if args.threads < 1:
            raise SmashgError(f"--threads must be at least 1, got {args.threads}")
        gestures = args.gestures.split(",") if args.gestures else list(GESTURES)
        for g in gestures:
            if g not in GESTURES:
                raise SmashgError(f"--gestures: unknown gesture {g!r}; known: {', '.join(GESTURES)}")
        if args.videos is not None:
            from ..cli import check_writable

            check_writable(args.videos, "--videos")
        t0 = time.perf_counter()
        ds = generate(args.clips, args.seed, gestures, APPEARANCE_SETS[args.set], progress=not args.no_progress,
                      threads=args.threads, videos=args.videos, log=lambda m: print(m, file=sys.stderr))
        from .dataset import save_dataset

        try:
            save_dataset(ds, out, overwrite=True)
        except OSError as exc:
            raise SmashgError(f"cannot write {out}: {exc}") from None
        seconds = time.perf_counter() - t0
        err = np.concatenate([clip_error_mm(c) for c in ds.clips])
        counts = {g: len(ds.by_label(g)) for g in gestures}
        print(f"wrote {out}: {len(ds.clips)} clips ({', '.join(f'{g} {n}' for g, n in counts.items())}) in {seconds:.0f} s; "
              f"keypoints vs truth {np.mean(err):.1f} mm mean (aligned)")

    run(p.parse_args(argv))


if __name__ == "__main__":
    main()
