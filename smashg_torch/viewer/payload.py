"""What the page is sent: meshes as compact binary, the PCA plane as a little JSON.

Mesh of a clip (``GET /api/clips/<id>/mesh``, little-endian)::

    b"SMGV", uint32 version, uint32 T, uint32 V, uint32 K, float32 fps      24-byte header
    float32 vertices (T, V, 3)        the fitted hand mesh of every frame, metres
    float32 keypoints (T, K, 3)       the clip's own keypoints (NaN on invalid frames)
    uint8 mask (T,), zero-padded to a multiple of 4 bytes

so a frame costs ``12 V + 12 K + 1`` bytes. The faces are sent once for all clips
(``GET /api/faces``): ``b"SMGF", uint32 version, uint32 F, uint32 V, uint32 faces (F, 3)``.

The mesh comes from the batched IK (:func:`smashg_torch.hand_model.ik.fit_keypoints`), run
once per clip and cached beside the clip file as ``.<name>.viewer.npz`` (written atomically,
refit when the clip file changes; kept in memory only when the folder is not writable).
"""
from __future__ import annotations

import os
import struct
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SmashgError
from ..fileio import atomic_write, read_npz
from .catalog import Catalog, Entry

MESH_MAGIC, FACES_MAGIC, VERSION = b"SMGV", b"SMGF", 1
MESH_HEADER = struct.Struct("<4sIIIIf")
FACES_HEADER = struct.Struct("<4sIII")
CACHE_VERSION = 1
PLANE_GRID = 15
#: clips fitted at the same time (each IK is batched over all its frames already)
MAX_FITS = 2
#: encoded meshes kept in memory (about 10 kB a frame: some 25,000 frames)
MESH_MEMORY_BYTES = 256 * 2**20


def frame_bytes(vertices: int, keypoints: int = 21) -> int:
    """Bytes per frame of the mesh payload (before the mask's padding)."""
    return 12 * vertices + 12 * keypoints + 1


def encode_mesh(vertices: np.ndarray, keypoints: np.ndarray, mask: np.ndarray, fps: float) -> bytes:
    T, V, _ = vertices.shape
    K = keypoints.shape[1]
    m = np.asarray(mask, dtype=np.uint8).tobytes()
    m += b"\0" * (-len(m) % 4)
    return (MESH_HEADER.pack(MESH_MAGIC, VERSION, T, V, K, float(fps))
            + np.ascontiguousarray(vertices, dtype="<f4").tobytes()
            + np.ascontiguousarray(keypoints, dtype="<f4").tobytes() + m)


def decode_mesh(data: bytes) -> dict:
    """The inverse of :func:`encode_mesh` (used by tests and scripts)."""
    magic, version, T, V, K, fps = MESH_HEADER.unpack_from(data)
    if magic != MESH_MAGIC or version != VERSION:
        raise ValueError("not a viewer mesh payload")
    o = MESH_HEADER.size
    verts = np.frombuffer(data, "<f4", T * V * 3, o).reshape(T, V, 3)
    o += verts.nbytes
    kps = np.frombuffer(data, "<f4", T * K * 3, o).reshape(T, K, 3)
    o += kps.nbytes
    mask = np.frombuffer(data, np.uint8, T, o).astype(bool)
    return {"T": T, "V": V, "K": K, "fps": fps, "vertices": verts, "keypoints": kps, "mask": mask}


def encode_faces(faces: np.ndarray, vertices: int) -> bytes:
    faces = np.ascontiguousarray(faces, dtype="<u4")
    return FACES_HEADER.pack(FACES_MAGIC, VERSION, len(faces), vertices) + faces.tobytes()


class Meshes:
    """Fitted meshes of catalog entries: memory, then the cache file, then the IK.

    A clip is fitted once even when asked for twice at once (a lock per clip), at most
    :data:`MAX_FITS` clips at a time; a clip in memory or in its cache file is answered while
    others are being fitted. The memory holds at most ``memory_bytes`` of encoded meshes (the
    least recently asked for are dropped first; one larger mesh is sent and not kept)."""

    def __init__(self, hand: str = "builtin", mano_dir=None, write_cache: bool = True, log=print,
                 memory_bytes: int = MESH_MEMORY_BYTES):
        self.hand, self.mano_dir, self.write_cache, self.log = hand, mano_dir, write_cache, log
        self.memory_bytes = int(memory_bytes)
        self._memory: OrderedDict[int, bytes] = OrderedDict()
        self._lock = threading.Lock()  # guards _memory, _clip_locks and the model
        self._clip_locks: dict[int, threading.Lock] = {}
        self._fits = threading.Semaphore(MAX_FITS)
        self._model = None

    def model(self):
        with self._lock:
            if self._model is None:
                from ..hand_model import load_hand_model

                self._model = load_hand_model(self.hand, mano_dir=self.mano_dir)
            return self._model

    def faces(self, entries=()) -> bytes:
        """The faces payload: from the first valid cache file among ``entries`` when there is one
        (the hand model, and torch with it, need not load for a page whose meshes are cached),
        else from the hand model."""
        for entry in list(entries)[:8]:
            path = self.cache_path(entry)
            if not path.is_file():
                continue
            try:
                arrays = read_npz(path, "viewer cache")
            except SmashgError:
                continue
            v, f = arrays.get("vertices"), arrays.get("faces")
            if (f is not None and v is not None and str(arrays.get("hand", "")) == self.hand and v.ndim == 3 and f.ndim == 2
                    and f.shape[1] == 3 and f.dtype.kind in "iu" and len(f) and 0 <= f.min() and f.max() < v.shape[1]):
                return encode_faces(f, int(v.shape[1]))
        model = self.model()
        return encode_faces(np.asarray(model.faces), int(model.v_template.shape[0]))

    @staticmethod
    def cache_path(entry: Entry) -> Path:
        p = entry.path
        return p.with_name(f".{p.stem}.viewer.npz")

    def _stamp(self, entry: Entry) -> np.ndarray:
        st = os.stat(entry.path)
        return np.array([st.st_size, st.st_mtime_ns, CACHE_VERSION], dtype=np.int64)

    def _remembered(self, index: int) -> bytes | None:
        with self._lock:
            body = self._memory.get(index)
            if body is not None:
                self._memory.move_to_end(index)
            return body

    def _remember(self, index: int, body: bytes) -> None:
        with self._lock:
            if len(body) > self.memory_bytes:
                return
            self._memory[index] = body
            total = sum(len(b) for b in self._memory.values())
            while total > self.memory_bytes:
                _, dropped = self._memory.popitem(last=False)
                total -= len(dropped)

    def memory_used(self) -> int:
        with self._lock:
            return sum(len(b) for b in self._memory.values())

    def mesh(self, entry: Entry) -> bytes:
        body = self._remembered(entry.index)
        if body is not None:
            return body
        with self._lock:
            clip_lock = self._clip_locks.setdefault(entry.index, threading.Lock())
        with clip_lock:  # two requests for one clip fit it once
            body = self._remembered(entry.index)
            if body is None:
                vertices = self._cached(entry)
                if vertices is None:
                    with self._fits:
                        vertices = self._fit(entry)
                kps = np.where(entry.clip.mask[:, None, None], entry.clip.keypoints, np.nan)
                body = encode_mesh(vertices, kps, entry.clip.mask, entry.clip.fps)
                self._remember(entry.index, body)
            return body

    def _cached(self, entry: Entry) -> np.ndarray | None:
        path = self.cache_path(entry)
        if not path.is_file():
            return None
        try:
            arrays = read_npz(path, "viewer cache")
        except SmashgError:
            return None
        ok = ("stamp" in arrays and "vertices" in arrays and "hand" in arrays and str(arrays["hand"]) == self.hand
              and np.array_equal(arrays["stamp"], self._stamp(entry)) and arrays["vertices"].ndim == 3
              and len(arrays["vertices"]) == len(entry.clip))
        return arrays["vertices"].astype(np.float32) if ok else None

    def _fit(self, entry: Entry) -> np.ndarray:
        from ..hand_model.ik import fit_keypoints
        from ..hand_model.poses import poses_to_mesh

        clip = entry.clip
        poses = fit_keypoints(clip.keypoints, clip.mask, hand=self.model(), progress=False, log=lambda m: None)
        vertices, _, _ = poses_to_mesh(poses, hand=self.model())
        vertices = vertices.astype(np.float32)
        if self.write_cache:
            path = self.cache_path(entry)
            try:
                faces = np.asarray(self.model().faces, dtype=np.int32)
                atomic_write(path, lambda tmp: np.savez(tmp, vertices=vertices, stamp=self._stamp(entry),
                                                        hand=np.array(self.hand), faces=faces))
            except OSError as exc:
                self.log(f"note: cannot cache the mesh of {entry.clip.name} beside it ({exc.strerror or exc}); kept in memory")
        return vertices


class Planes:
    """The PCA plane of a clip's gesture: the model's field on a grid and the clip's path."""

    def __init__(self, catalog: Catalog):
        self.catalog = catalog
        self._models: dict[str, object] = {}
        self._gesture_planes: dict[str, _GesturePlane | None] = {}
        self._lock = threading.Lock()

    def _model(self, gesture: str):
        dirs = self.catalog.models.get(gesture)
        if not dirs:
            return None, None
        if gesture not in self._models:
            from ..dynamics import load_model

            self._models[gesture] = load_model(dirs[0])
        return self._models[gesture], dirs[0]

    def plane(self, entry: Entry) -> dict:
        with self._lock:
            return self._plane(entry)

    def _segments(self, entry: Entry) -> list[str] | None:
        """Per-frame gesture of a sequence clip (its ``segment_label`` array), if it has one."""
        labels = entry.clip.extra.get("segment_label") if isinstance(entry.clip.extra, dict) else None
        if labels is None or len(labels) != len(entry.clip):
            return None
        return [str(x) for x in np.asarray(labels).ravel()]

    def _plane(self, entry: Entry) -> dict:
        segments = self._segments(entry) if entry.label not in self.catalog.models else None
        if segments:
            return self._sequence_plane(entry, segments)
        model, folder = self._model(entry.label)
        if model is None:
            return self._plane_without_model(entry)
        try:
            own = standardised(model, entry.clip)
            plane = self._gesture_plane(entry.label, model) or _GesturePlane.fit(model, {entry.index: own})
        except SmashgError as exc:
            return {"model": None, "why": f"the model in {folder.name} does not fit this clip ({exc})"}
        others = [p for i, p in plane.real_paths.items() if i != entry.index]
        return {"model": f"{folder.parent.name}/{folder.name}", "gesture": entry.label,
                "bounds": plane.bounds, "grid": plane.grid, "arrows": plane.arrows,
                "trajectory": _path(plane.pca, own), "others": others[:12], "explained": plane.explained}

    def warm(self) -> None:
        """Make the plane of every gesture that has a model (loading the model, standardising its
        real clips, the field on the grid) before anyone asks: the viewer runs this in a
        background thread at start, so that the first plane of a gesture is not a wait."""
        for gesture in list(self.catalog.models):
            entry = next((e for e in self.catalog.entries if e.label == gesture), None)
            if entry is not None:
                try:
                    self.plane(entry)
                except Exception:  # noqa: BLE001 - a request for it will say what is wrong
                    pass

    def _plane_without_model(self, entry: Entry) -> dict:
        """No model for the gesture: its real clips (and this one) in the PCA plane of their
        default features, standardised by their own mean and spread, and the command that trains
        one where the viewer will find it."""
        from ..features import FeatureSpec, clip_states

        label, root = entry.label, entry.root
        data = entry.dataset.relative_to(root).as_posix() if entry.dataset != root else "."
        command = (f"python -m smashg_torch.train gesture={label} model=krr data.path={root / data} data.generate=false "
                   f"checkpoint_dir={root / 'checkpoints'}")
        why = f"no trained model for {label!r} under the served folders; to draw its field, train one: {command}"
        spec = FeatureSpec()
        try:
            clips = {e.index: clip_states(e.clip, spec) for e in self.catalog.entries if e.kind == "real" and e.label == label}
            clips[entry.index] = clip_states(entry.clip, spec)
        except SmashgError as exc:
            return {"model": None, "why": f"{why} (and its clips cannot be drawn: {exc})", "command": command}
        stacked = np.concatenate([z[np.isfinite(z).all(axis=1)] for z in clips.values()])
        mean, sd = stacked.mean(axis=0), stacked.std(axis=0) + 1e-9
        clips = {i: (z - mean) / sd for i, z in clips.items()}
        pca, lo, hi = _plane_of(list(clips.values()))
        return {"model": None, "why": why, "command": command, "gesture": label,
                "bounds": [lo.round(4).tolist(), hi.round(4).tolist()], "grid": [], "arrows": [],
                "trajectory": _path(pca, clips[entry.index]),
                "others": [_path(pca, z) for i, z in clips.items() if i != entry.index][:12],
                "explained": [round(float(v), 3) for v in pca.explained_variance_ratio_]}

    def _gesture_plane(self, gesture: str, model) -> "_GesturePlane | None":
        """The plane of a gesture's real clips and its model's field on it, made once per gesture
        (the same for every clip of the gesture, so two views compare); None without real clips
        (a clip is then drawn in the plane of its own frames)."""
        if gesture not in self._gesture_planes:
            real = {e.index: standardised(model, e.clip) for e in self.catalog.entries if e.kind == "real" and e.label == gesture}
            self._gesture_planes[gesture] = _GesturePlane.fit(model, real) if real else None
        return self._gesture_planes[gesture]

    def _sequence_plane(self, entry: Entry, segments: list[str]) -> dict:
        """A sequence: one plane for all its gestures (their real clips, in the first gesture's
        model's standardised space), and each gesture's field, the one drawn changing with the
        frame's segment (``frame_field``: an index into ``fields``, -1 where the frame is a
        return between gestures, which no learned field drives). Needs the gestures' models to
        share one standardiser (one train run)."""
        from ..synthesis.fields import same_standardizer

        gestures = [g for g in dict.fromkeys(segments) if g in self.catalog.models]  # not the returns
        if not gestures:
            return {"model": None, "why": f"no trained model for the gestures of {entry.label!r} under the served folders"}
        models = {}
        for g in gestures:
            model, folder = self._model(g)
            if model is None:
                return {"model": None, "why": f"no trained model for {g!r} (a gesture of this sequence) under the served folders"}
            models[g] = (model, folder)
        ref = models[gestures[0]][0]
        if not all(same_standardizer(m.standardizer, ref.standardizer) for m, _ in models.values()):
            return {"model": None, "why": "the models of this sequence's gestures have different standardisers (train them in one run)"}
        try:
            own = standardised(ref, entry.clip)
            real = [standardised(ref, e.clip) for e in self.catalog.entries if e.kind == "real" and e.label in models]
        except SmashgError as exc:
            return {"model": None, "why": f"the models do not fit this clip ({exc})"}
        pca, lo, hi = _plane_of(real or [own])
        grid, _ = _field(ref, pca, lo, hi)
        fields = [{"gesture": g, "model": f"{f.parent.name}/{f.name}", "arrows": _field(m, pca, lo, hi)[1]}
                  for g, (m, f) in models.items()]
        index = {g: i for i, g in enumerate(gestures)}
        return {"model": " + ".join(x["model"] for x in fields), "gesture": entry.label,
                "bounds": [lo.round(4).tolist(), hi.round(4).tolist()], "grid": grid.round(4).tolist(),
                "arrows": fields[0]["arrows"], "fields": fields, "frame_field": [index.get(g, -1) for g in segments],
                "frame_label": segments,
                "trajectory": _path(pca, own), "others": [], "explained": [round(float(v), 3) for v in pca.explained_variance_ratio_]}


@dataclass
class _GesturePlane:
    """A PCA plane fitted on standardised clips, a model's field on its grid, and the clips' paths."""

    pca: object
    bounds: list
    grid: list
    arrows: list
    explained: list
    real_paths: dict

    @classmethod
    def fit(cls, model, states: dict) -> "_GesturePlane":
        pca, lo, hi = _plane_of(list(states.values()))
        grid, arrows = _field(model, pca, lo, hi)
        return cls(pca, [lo.round(4).tolist(), hi.round(4).tolist()], grid.round(4).tolist(), arrows,
                   [round(float(v), 3) for v in pca.explained_variance_ratio_], {i: _path(pca, z) for i, z in states.items()})


def standardised(model, clip) -> np.ndarray:
    from ..analysis.evaluation import standardised_states

    return standardised_states(model, clip)


def _plane_of(frames_list):
    from ..analysis.plots import fit_plane

    frames = np.concatenate(frames_list)
    frames = frames[np.isfinite(frames).all(axis=1)]
    pca = fit_plane(frames)
    pts = pca.transform(frames)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.15 * (hi - lo) + 1e-9
    return pca, lo - pad, hi + pad


def _field(model, pca, lo, hi):
    from ..analysis.plots import field_on_grid

    grid, arrows = field_on_grid(model, pca, lo, hi, n=PLANE_GRID)
    return grid, np.nan_to_num(arrows, nan=0.0, posinf=0.0, neginf=0.0).round(4).tolist()


def _path(pca, z):
    ok = np.isfinite(z).all(axis=1)
    p = np.full((len(z), 2), np.nan)
    if ok.any():
        p[ok] = pca.transform(z[ok])
    return [None if not np.isfinite(q).all() else [round(float(q[0]), 4), round(float(q[1]), 4)] for q in p]
