"""What the viewer can show: every hand clip of every dataset under the served folders.

A served folder is searched (symlinked folders are not entered, hidden folders skipped, at
most :data:`MAX_DEPTH` levels) for dataset folders (a ``dataset.json``): the dataset format,
``rollout`` outputs (``trajectories/``), ``sequence`` and ``demo`` outputs (``synthesis/<g>/``,
``real/``) are all such folders. Each hand clip becomes an :class:`Entry` with a number; the
page asks for clips by that number only, so no path ever comes from a request. A dataset whose
folder or files resolve outside the served folder is skipped with a warning.

Trained models found under the same folder (``.../<gesture>/<model>/model.json``) give the
vector field drawn in the PCA plane of a clip's gesture.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from .. import BUILTIN_MODELS, DEFAULT_MODEL
from ..data.dataset import MANIFEST, Clip, load_dataset
from ..errors import SmashgError
from ..paths import resolve_inside

MAX_DEPTH = 6
#: the longest clip the viewer lists (two minutes at 30 fps); its mesh is about 10 kB a frame
MAX_FRAMES = 3600
#: models preferred for the PCA plane's field, in order (any other found is used after these)
MODEL_ORDER = (DEFAULT_MODEL,) + tuple(m for m in BUILTIN_MODELS if m != DEFAULT_MODEL)


@dataclass
class Entry:
    """One clip the page can show. ``kind``: ``real`` or ``synthesised``."""

    index: int
    root: Path
    dataset: Path
    clip: Clip
    kind: str

    @property
    def label(self) -> str:
        return self.clip.label

    @property
    def path(self) -> Path:
        """The clip's file, resolved (inside ``root``)."""
        return (self.dataset / self.clip.label / f"{self.clip.name}.npz").resolve()

    def describe(self) -> dict:
        folder = self.root.name if self.dataset == self.root else f"{self.root.name}/{self.dataset.relative_to(self.root).as_posix()}"
        return {"id": self.index, "name": self.clip.name, "label": self.clip.label, "kind": self.kind,
                "frames": len(self.clip), "fps": float(self.clip.fps), "folder": folder,
                "sequence": isinstance(self.clip.extra, dict) and "segment_label" in self.clip.extra,
                "source": self.clip.provenance.get("source", "") if isinstance(self.clip.provenance, dict) else ""}


@dataclass
class Catalog:
    roots: list[Path]
    entries: list[Entry] = field(default_factory=list)
    models: dict[str, list[Path]] = field(default_factory=dict)  # gesture -> model folders, preferred first
    warnings: list[str] = field(default_factory=list)

    def get(self, index: int) -> Entry | None:
        return self.entries[index] if 0 <= index < len(self.entries) else None

    def first_pair(self) -> list[Entry]:
        """The clips the page opens with (viewer.js picks the same): the first real clip, and a
        synthesised one of its gesture (else any synthesised one, else the second clip)."""
        if not self.entries:
            return []
        real = next((e for e in self.entries if e.kind == "real"), self.entries[0])
        synth = (next((e for e in self.entries if e.kind == "synthesised" and e.label == real.label), None)
                 or next((e for e in self.entries if e.kind == "synthesised"), None)
                 or self.entries[min(1, len(self.entries) - 1)])
        return [real] if synth is real else [real, synth]

    def same_gesture(self, entry: Entry, kind: str | None = "real") -> list[Entry]:
        return [e for e in self.entries if e.label == entry.label and (kind is None or e.kind == kind)]


def _is_synthesised(clip: Clip) -> bool:
    prov = clip.provenance if isinstance(clip.provenance, dict) else {}
    return str(prov.get("source", "")).startswith(("synthesis", "sequence", "mix")) or "_syn_" in clip.name


def _walk(root: Path):
    """Folders under ``root`` (itself included), not entering symlinks or hidden folders."""
    for here, dirs, _files in os.walk(root, followlinks=False):
        depth = len(Path(here).relative_to(root).parts)
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and depth < MAX_DEPTH)
        yield Path(here)


def add_shipped_models(cat: Catalog) -> list[str]:
    """Give every gesture that has clips but no model in the folders the shipped default model
    (:mod:`smashg_torch.dynamics.shipped`); returns those gestures."""
    from ..dynamics.shipped import shipped_folder

    added = []
    for entry in cat.entries:
        g = entry.label
        shipped = shipped_folder(g) if g not in cat.models else None
        if shipped is not None:
            cat.models[g] = [shipped]
            added.append(g)
    return added


def build_catalog(folders) -> Catalog:
    """Scan ``folders`` (each must be an existing folder) into a :class:`Catalog`."""
    roots = []
    for f in folders:
        p = Path(f)
        if not p.is_dir():
            raise SmashgError(f"{f}: not a folder")
        roots.append(p.resolve())
    cat = Catalog(roots=roots)
    found_models: dict[str, list[Path]] = {}
    seen: set[Path] = set()
    for root in roots:
        for here in _walk(root):
            if (here / MANIFEST).is_file():
                _add_dataset(cat, root, here, seen)
            if (here / "model.json").is_file() and (here / "model.npz").is_file():
                try:
                    resolve_inside(here / "model.npz", root, "model file")
                except SmashgError as exc:
                    cat.warnings.append(str(exc))
                    continue
                found_models.setdefault(here.parent.name, []).append(here)
    for gesture, dirs in found_models.items():
        rank = {m: i for i, m in enumerate(MODEL_ORDER)}
        cat.models[gesture] = sorted(dirs, key=lambda d: (rank.get(d.name, len(rank)), str(d)))
    return cat


def _add_dataset(cat: Catalog, root: Path, folder: Path, seen: set[Path]) -> None:
    real = folder.resolve()
    if real in seen:
        return
    seen.add(real)
    try:
        resolve_inside(folder / MANIFEST, root, "dataset manifest")
        dataset = load_dataset(folder)  # every clip file is checked to resolve inside the dataset folder
    except SmashgError as exc:
        cat.warnings.append(f"skipped {folder}: {exc}")
        return
    for clip in dataset.clips:
        if clip.kind != "hand":
            continue
        if len(clip) > MAX_FRAMES:
            cat.warnings.append(f"skipped {folder}/{clip.name}: {len(clip)} frames, more than the {MAX_FRAMES} the viewer "
                                "shows (its mesh is fitted and sent whole); split the clip")
            continue
        cat.entries.append(Entry(len(cat.entries), root, folder, clip, "synthesised" if _is_synthesised(clip) else "real"))
