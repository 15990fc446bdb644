"""Writing files so that a crash or bad input never leaves a half-written one."""
from __future__ import annotations

import json
import os
import shlex
import shutil
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np

from .errors import DatasetError, SmashgError


def atomic_write(path: str | os.PathLike, write: Callable[[str], object]) -> Path:
    """Call ``write(tmp_path)`` then rename the temporary file to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~umask())  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


@contextmanager
def staged_folder(path: str | os.PathLike, replace: Iterable[str] | None = None) -> Iterator[Path]:
    """Yield an empty temporary sibling folder of ``path``; when the block ends without an
    exception, swap it in as ``path`` whole: an existing ``path`` is first renamed aside, the
    staged folder renamed to ``path``, then the old one removed. On any exception (an interrupt
    included) the staged folder is removed and ``path`` is left as it was; if the interrupt
    falls between the two renames, the old folder is renamed back.

    ``replace``: if given, only these entries of an existing ``path`` are replaced; its other
    entries (e.g. training logs) are moved into the new folder before the swap. ``None``
    replaces the whole folder.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.tmp-"))
    old = None
    moved: list[str] = []
    done = False
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~umask())  # mkdtemp makes 0700; give the folder the usual mode
        if path.exists():
            if not path.is_dir():
                raise OSError(f"{path}: exists and is not a folder")
            if replace is not None:
                replaced = set(replace)
                for entry in sorted(path.iterdir()):
                    if entry.name not in replaced and not (tmp / entry.name).exists():
                        os.replace(entry, tmp / entry.name)
                        moved.append(entry.name)
            old = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.old-"))
            os.replace(path, old / "x")
        os.replace(tmp, path)
        done = True
    finally:
        if not done:
            if old is not None and (old / "x").exists() and not path.exists():
                os.replace(old / "x", path)  # interrupted between the two renames: put the old one back
            if path.is_dir():
                for name in moved:  # and the entries moved out of it
                    if (tmp / name).exists() and not (path / name).exists():
                        os.replace(tmp / name, path / name)
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def check_out(out: str | os.PathLike, marker: str) -> None:
    """Refuse to replace ``out`` unless it is absent, empty, or an earlier output of the same
    command (it holds the file ``marker``, e.g. ``rollout.json``)."""
    out = Path(out)
    if out.exists():
        if not out.is_dir():
            raise SmashgError(f"{out}: exists and is not a folder")
        if any(out.iterdir()) and not (out / marker).is_file():
            raise SmashgError(f"{out}: exists and is not an earlier output (no {marker}); refusing to replace it, give another --out")


@contextmanager
def staged_output(out: str | os.PathLike, marker: str) -> Iterator[Path]:
    """A command's output folder, written whole: :func:`check_out`, then :func:`staged_folder`
    (the block fills a temporary sibling, swapped in as ``out`` on success, removed on any
    failure, so ``out`` is never half-written). A file-system error becomes a
    :class:`SmashgError` "cannot write OUT: ..."."""
    out = Path(out)
    check_out(out, marker)
    try:
        with staged_folder(out) as tmp:
            yield tmp
    except OSError as exc:
        raise SmashgError(f"cannot write {out}: {exc}") from None


def write_json(path: str | os.PathLike, obj, *, allow_nan: bool = True) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically; numpy scalars and arrays and paths
    are converted. ``allow_nan=False`` refuses NaN/inf (write them as null beforehand)."""
    text = json.dumps(obj, indent=1, default=_json_default, allow_nan=allow_nan) + "\n"
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def _json_default(x):
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


def command_line(module: str, argv=None) -> str:
    """The command that is running, as a user would type it (recorded in outputs)."""
    return f"python -m smashg_torch.{module} " + shlex.join(sys.argv[1:] if argv is None else [str(a) for a in argv])


def umask() -> int:
    """The process's file-mode creation mask (read back at once, so it is left as it was)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: the most an .npz file may hold once decompressed (all its arrays together), and the most
#: arrays: a clip, a checkpoint or a cache is far below both (a 10,000-frame clip is ~10 MB),
#: while a "zip bomb" of a few kB that inflates to gigabytes is refused before it is inflated
NPZ_MAX_BYTES = 256 * 2**20
NPZ_MAX_MEMBERS = 512


def npz_sizes(path: str | os.PathLike, max_bytes: int = NPZ_MAX_BYTES, max_members: int = NPZ_MAX_MEMBERS) -> dict[str, int]:
    """Bytes each array of an .npz will take, read from the members' .npy headers only (a few
    hundred bytes inflated each); raises ValueError when there are more than ``max_members``
    arrays, a member is not a .npy array, an array holds objects, or they would take more than
    ``max_bytes`` together -- before any array is inflated."""
    import zipfile

    from numpy.lib import format as npy

    sizes: dict[str, int] = {}
    with zipfile.ZipFile(path) as zf:
        members = zf.infolist()
        if len(members) > max_members:
            raise ValueError(f"{len(members)} arrays, more than the {max_members} allowed")
        for info in members:
            with zf.open(info) as f:
                version = npy.read_magic(f)
                if version == (1, 0):
                    shape, _, dtype = npy.read_array_header_1_0(f, max_header_size=10000)
                elif version in ((2, 0), (3, 0)):
                    shape, _, dtype = npy.read_array_header_2_0(f, max_header_size=10000)
                else:
                    raise ValueError(f"{info.filename}: unknown .npy version {version}")
            if dtype.hasobject:
                raise ValueError(f"{info.filename}: holds Python objects (pickled), which are not read")
            sizes[info.filename] = int(np.prod(shape, dtype=np.float64) * dtype.itemsize)
            if sum(sizes.values()) > max_bytes:
                raise ValueError(f"its arrays would take more than {max_bytes / 2**20:.0f} MB once decompressed "
                                 f"({info.filename}: shape {tuple(shape)}, {dtype}); refusing to read it")
    return sizes


def read_npz(path: str | os.PathLike, what: str = "array", error: type[SmashgError] = DatasetError,
             max_bytes: int = NPZ_MAX_BYTES) -> dict[str, np.ndarray]:
    """All arrays of an .npz file, read without pickle and only after :func:`npz_sizes` has
    checked, from the headers alone, that they fit in ``max_bytes``; a missing, unreadable or
    oversized file raises ``error`` naming the file and ``what`` it should hold ("clip file not
    found", "not a readable clip .npz (...)")."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {what} file not found")
    try:
        npz_sizes(path, max_bytes)
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # zip/format/pickled-object errors surface as many types
        raise error(f"{path}: not a readable {what} .npz ({exc})") from None


def load_json(data: bytes | str, where: str, error: type[SmashgError] = DatasetError):
    """Parse JSON text (``bytes``: UTF-8); anything wrong with it -- bad UTF-8, bad syntax,
    nesting too deep for the parser (a file of 200,000 ``[``) -- is one ``error`` naming ``where``."""
    try:
        text = data.decode("utf-8") if isinstance(data, bytes) else data
    except UnicodeDecodeError as exc:
        raise error(f"{where}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        return json.loads(text)
    except RecursionError:
        raise error(f"{where}: not valid JSON (nested too deeply)") from None
    except ValueError as exc:
        raise error(f"{where}: not valid JSON ({exc})") from None
