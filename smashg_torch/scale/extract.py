"""``extract --ray``: many videos into one dataset on Ray Data, resumable.

Every source (a video, or a folder of images) goes whole to one actor of a Ray Data actor pool:
tracking needs a video's frames in order, so a video is never split. Each actor makes its pose
estimator once (:func:`~smashg_torch.pose.backend.make_backend`, one onnxruntime thread per
actor; with a GPU per actor and onnxruntime's CUDA provider when the cluster has GPUs) and runs
exactly what the plain ``extract`` runs on a source (:func:`~smashg_torch.pose.extract.extract_source`),
so the dataset is the plain run's.

As each source finishes, its clips are written to the journal ``OUT.partial/`` (clip files in
the dataset format, and last a ``source.json`` naming them): a run that is stopped, or whose
actor dies (Ray Data restarts it and retries the source), loses no finished source, and
``--resume`` goes on from the journal, and from the clips of a finished ``OUT`` (new videos added
to the input are extracted, the others skipped). A source that fails is reported by name and
the others go on; the dataset is then written with ``--skip-bad``, and without it the run ends
with an error naming the failed sources (the journal kept for ``--resume``). Only when every
source is done is ``OUT`` written, atomically, and the journal removed.
"""
from __future__ import annotations

import hashlib
import io
import json
import shutil
import sys
from pathlib import Path

import numpy as np

from ..data.dataset import MANIFEST, Dataset, load_clip, load_dataset
from ..errors import ConfigError
from ..fileio import atomic_write
from ..pose.extract import ExtractError, ExtractOptions, Source, check_backend, check_out, find_sources, finish
from . import check_address, cluster_cpus, cluster_gpus, connect, require_ray

#: the journal beside OUT
JOURNAL_SUFFIX = ".partial"
DONE = "source.json"


def source_key(source: Source) -> str:
    """A journal folder name for ``source``: its label, name and a hash of its path."""
    digest = hashlib.sha1(str(source.path).encode("utf-8", "surrogateescape")).hexdigest()[:12]
    return f"{source.label}-{source.name}-{digest}"


def _pack(clips) -> bytes:
    """A source's clips as one .npz (no pickle): clip k's arrays under ``c<k>__<name>``."""
    from ..data.dataset import _clip_arrays

    arrays = {}
    for k, clip in enumerate(clips):
        clip.validate()
        arrays.update({f"c{k}__{key}": value for key, value in _clip_arrays(clip).items()})
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _unpack(blob: bytes) -> dict[int, dict[str, np.ndarray]]:
    with np.load(io.BytesIO(blob), allow_pickle=False) as z:
        out: dict[int, dict[str, np.ndarray]] = {}
        for name in z.files:
            k, _, key = name.partition("__")
            out.setdefault(int(k[1:]), {})[key] = z[name]
    return dict(sorted(out.items()))


def _worker_class(**settings) -> type:
    """:class:`SourceWorker` with this run's settings."""
    return type("SourceWorker", (SourceWorker,), {"settings": settings})


class SourceWorker:
    """A Ray Data actor: the pose estimator once, then whole sources, one row at a time."""

    #: the run's settings (backend, tracking, device, threads, server, token, options,
    #: provenance), set on a subclass made per run (:func:`_worker_class`), so that no
    #: constructor argument has to live in Ray's object store
    settings: dict = {}

    def __init__(self):
        from ..pose.backend import make_backend

        s = self.settings
        self.estimator = make_backend(s["backend"], tracking=s["tracking"], device=s["device"], threads=s["threads"],
                                      server=s["server"], token=s["token"])
        self.options = ExtractOptions(**s["options"]).check()
        self.provenance = s["provenance"]

    def __call__(self, batch: dict) -> dict:
        from ..pose.extract import extract_source

        errors, blobs = [], []
        for i in range(len(batch["path"])):
            source = Source(Path(str(batch["path"][i])), str(batch["label"][i]), str(batch["name"][i]), str(batch["kind"][i]),
                            [Path(p) for p in json.loads(str(batch["files"][i]))])
            try:
                clips = extract_source(source, self.estimator, self.options, False, self.provenance)
                blobs.append(_pack(clips))
                errors.append("")
            except Exception as exc:  # one bad source is reported, not fatal to the others
                blobs.append(b"")
                errors.append(str(exc) if str(exc) else type(exc).__name__)
        return {"key": np.asarray(batch["key"]), "error": np.array(errors, dtype=object), "clips": np.array(blobs, dtype=object)}


def _journalled(journal: Path) -> dict[str, list]:
    """{source key: its clips} for every source the journal holds complete."""
    done = {}
    if journal.is_dir():
        for folder in sorted(p for p in journal.iterdir() if (p / DONE).is_file()):
            names = json.loads((folder / DONE).read_text())["clips"]
            done[folder.name] = [load_clip(folder / n) for n in names]
    return done


def _save_source(journal: Path, key: str, parts: dict[int, dict[str, np.ndarray]]) -> list:
    folder = journal / key
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for k, arrays in parts.items():
        name = f"{k:04d}.npz"
        atomic_write(folder / name, lambda tmp, a=arrays: np.savez_compressed(tmp, **a))
        names.append(name)
    atomic_write(folder / DONE, lambda tmp: Path(tmp).write_text(json.dumps({"clips": names})))
    return [load_clip(folder / n) for n in names]


def extract_on_ray(input_path, out, *, address: str = "local", workers: int | None = None, resume: bool = False,
                   label: str | None = None, backend: str = "mediapipe", options: ExtractOptions | None = None,
                   overwrite: bool = False, skip_bad: bool = False, progress: bool | None = None, tracking: bool = True,
                   device: str = "cpu", threads: int | None = None, server: str | None = None, token: str | None = None,
                   log=print, adapter=None) -> Dataset:
    """As :func:`smashg_torch.pose.extract.extract`, with the sources spread over Ray actors
    (``workers``: actors, None for one per CPU or GPU of the cluster); ``resume`` skips the
    sources already in the journal or in a finished ``out``."""
    from tqdm.auto import tqdm

    address = check_address(address)
    require_ray()  # before any work: a missing extra is one line
    options = (options or ExtractOptions()).check()
    out = check_out(out, overwrite or resume, "pass --resume to add the sources it lacks, or --overwrite to replace it")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"--workers must be an integer >= 1, got {workers!r}")
    journal = out.with_name(out.name + JOURNAL_SUFFIX)
    if journal.exists() and not resume:
        raise ExtractError(f"{journal}: holds an interrupted run's finished sources; pass --resume to go on from it, or remove it")
    sources = find_sources(input_path, label)
    prov = check_backend(backend, tracking, server)
    keys = [source_key(s) for s in sources]
    done = _journalled(journal) if resume else {}
    if resume and (out / MANIFEST).is_file() and not overwrite:  # a finished run: its sources are done
        by_path: dict[str, list] = {}
        for clip in load_dataset(out).clips:
            by_path.setdefault(clip.provenance.get("source", ""), []).append(clip)
        done.update({k: by_path[str(s.path)] for s, k in zip(sources, keys) if k not in done and str(s.path) in by_path})
    todo = [(s, k) for s, k in zip(sources, keys) if k not in done]
    failed: dict[str, str] = {}
    if todo:
        with connect(address) as ray:
            gpus = cluster_gpus(ray)
            n = workers or (gpus if gpus else cluster_cpus(ray))
            n = max(1, min(int(n), len(todo)))
            per_actor = 1 if gpus else max(1, cluster_cpus(ray) // n)  # CPUs (and onnxruntime threads) per actor
            rows = [{"key": k, "path": str(s.path), "label": s.label, "name": s.name, "kind": s.kind,
                     "files": json.dumps([str(p) for p in s.files])} for s, k in todo]
            ctx = ray.data.DataContext.get_current()
            ctx.enable_progress_bars = False
            ctx.execution_options.preserve_order = False
            results = ray.data.from_items(rows, override_num_blocks=len(rows)).map_batches(
                _worker_class(backend=backend, tracking=tracking, device="cuda" if gpus else device, threads=threads or per_actor,
                              server=server, token=token, options=options.__dict__.copy(), provenance=prov),
                batch_size=1, compute=ray.data.ActorPoolStrategy(size=n), num_cpus=0 if gpus else per_actor, num_gpus=1 if gpus else 0)
            names = {k: f"{s.label}/{s.name}" for s, k in todo}
            bar = tqdm(total=len(todo), desc=f"videos on Ray ({n} actor{'s' if n > 1 else ''})", unit="video",
                       disable=None if progress is None else not progress, file=sys.stderr, dynamic_ncols=True)
            try:
                for row in results.iter_rows():
                    key = str(row["key"])
                    if row["error"]:
                        failed[key] = str(row["error"])
                        print(f"warning: {names[key]}: {row['error']}", file=sys.stderr)
                    else:
                        done[key] = _save_source(journal, key, _unpack(row["clips"]))
                    bar.update(1)
            finally:
                bar.close()
    if failed and not skip_bad:
        raise ExtractError(f"{len(failed)} source(s) failed ({', '.join(sorted(names[k] for k in failed))}); the others are kept in {journal}: "
                           "fix or remove the failed ones and rerun with --resume, or pass --skip-bad")
    clips = [c for k in keys if k in done for c in done[k]]
    dataset = finish(clips, input_path, out, backend, log, adapter, f"; {len(failed)} source(s) skipped" if failed else "")
    shutil.rmtree(journal, ignore_errors=True)
    return dataset
