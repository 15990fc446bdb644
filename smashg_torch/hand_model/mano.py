"""MANO (Romero et al. 2017) from a user's own licensed ``MANO_LEFT.pkl`` / ``MANO_RIGHT.pkl``.

The model files cannot be shipped; point ``mano_dir`` at the folder that holds them (or at
one .pkl). They are Python 2 pickles whose ``shapedirs`` is a chumpy object; chumpy does not
import on current Python/numpy, so the file is read with a restricted unpickler that maps
chumpy classes to a stub holding their state and allows only numpy, scipy.sparse and a few
builtins (anything else is refused). The arrays are then cached as a plain ``.npz`` (next to
the pkl, or in ``cache_dir`` / ``~/.cache/smashg_torch/mano`` if that folder is read-only),
keyed by the pkl's sha256.

Fixes applied on load: the left model's ``shapedirs[:, 0, :]`` has the wrong sign in the
released files (the x displacement of the right hand, not mirrored) and is multiplied by -1
(``fix_shapedirs=False`` keeps it as it is).
"""
from __future__ import annotations

import hashlib
import os
import pickle
import warnings
from pathlib import Path

import numpy as np
import torch

from ..fileio import atomic_write
from ..layout import MANO_TIP_VERTICES
from .base import HandModel, HandModelError

FILE_NAMES = {"left": "MANO_LEFT.pkl", "right": "MANO_RIGHT.pkl"}
CACHE_VERSION = 1
NUM_JOINTS = 16
#: (key, expected shape with None for "any"), V vertices, L shape coefficients
_SPEC = (
    ("v_template", ("V", 3)),
    ("shapedirs", ("V", 3, "L")),
    ("posedirs", ("V", 3, 9 * (NUM_JOINTS - 1))),
    ("J_regressor", (NUM_JOINTS, "V")),
    ("weights", ("V", NUM_JOINTS)),
    ("kintree_table", (2, NUM_JOINTS)),
    ("f", (None, 3)),
    ("hands_components", (None, 45)),
    ("hands_mean", (45,)),
)
REQUIRED_KEYS = tuple(k for k, _ in _SPEC)


class _ChumpyStub:
    """Stands in for any chumpy class while unpickling; keeps the pickled arguments and state."""

    def __init__(self, *args, **kwargs):
        self._args, self._state = args, {}

    def __setstate__(self, state):
        self._state = state if isinstance(state, dict) else {"state": state}

    def array(self) -> np.ndarray | None:
        """The stored value: chumpy keeps a plain ``Ch``'s array in its state as ``x``."""
        x = self._state.get("x")
        if isinstance(x, np.ndarray):
            return x
        for a in getattr(self, "_args", ()):
            if isinstance(a, np.ndarray):
                return a
        return None


_ALLOWED_BUILTINS = {"object", "set", "frozenset", "list", "dict", "tuple", "slice", "complex", "float", "int", "bool", "bytearray", "range"}


class _ManoUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if module == "chumpy" or module.startswith("chumpy."):
            return _ChumpyStub
        if module.split(".")[0] == "numpy":
            return super().find_class(module, name)
        if module.startswith("scipy.sparse"):  # old files name scipy.sparse.csc, deprecated since
            import scipy.sparse

            return getattr(scipy.sparse, name) if hasattr(scipy.sparse, name) else super().find_class(module, name)
        if module in ("copyreg", "copy_reg") and name in ("_reconstructor", "__newobj__") or (module, name) == ("_codecs", "encode"):
            return super().find_class(module, name)
        if module in ("builtins", "__builtin__") and name in _ALLOWED_BUILTINS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name} (not part of a MANO model file)")


def _dense(value, key: str, path: Path) -> np.ndarray:
    if isinstance(value, _ChumpyStub):
        arr = value.array()
        if arr is None:
            raise HandModelError(f"{path}: '{key}' is a chumpy expression, not a stored array; cannot read it without chumpy")
        return arr
    if hasattr(value, "toarray"):  # scipy.sparse
        return np.asarray(value.toarray())
    try:
        return np.asarray(value)
    except Exception as exc:  # pragma: no cover - odd objects
        raise HandModelError(f"{path}: '{key}' is not an array ({type(value).__name__}: {exc})") from None


def read_mano_pkl(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a MANO .pkl without chumpy -> ``{key: array}`` for :data:`REQUIRED_KEYS`, checked."""
    path = Path(path)
    if not path.is_file():
        raise HandModelError(f"{path}: MANO model file not found")
    try:
        with open(path, "rb") as fh, warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # numpy.core.* names in old pickles
            data = _ManoUnpickler(fh, encoding="latin1").load()
    except HandModelError:
        raise
    except Exception as exc:
        raise HandModelError(f"{path}: not a readable MANO model file ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict):
        raise HandModelError(f"{path}: expected a dict of arrays, got {type(data).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise HandModelError(f"{path}: missing key(s) {', '.join(missing)} (a MANO model file has {', '.join(REQUIRED_KEYS)})")
    arrays = {k: _dense(data[k], k, path) for k in REQUIRED_KEYS}
    check_arrays(arrays, path)
    return arrays


def check_arrays(arrays: dict[str, np.ndarray], where) -> None:
    """Raise HandModelError naming ``where`` unless the arrays have MANO's keys and shapes."""
    sizes: dict[str, int] = {}
    for key, spec in _SPEC:
        if key not in arrays:
            raise HandModelError(f"{where}: missing key '{key}'")
        shape = np.shape(arrays[key])
        ok = len(shape) == len(spec)
        for dim, want in zip(shape, spec) if ok else ():
            if isinstance(want, str):
                ok = ok and sizes.setdefault(want, dim) == dim
            elif want is not None:
                ok = ok and dim == want
        if not ok:
            pretty = "x".join(str(sizes.get(d, d)) if isinstance(d, str) else ("N" if d is None else str(d)) for d in spec)
            raise HandModelError(f"{where}: '{key}' has shape {'x'.join(map(str, shape))}, expected {pretty}")
    if not np.issubdtype(np.asarray(arrays["f"]).dtype, np.integer):
        raise HandModelError(f"{where}: 'f' (faces) must be integer")
    V = sizes["V"]
    f = np.asarray(arrays["f"])
    if f.size and (f.min() < 0 or f.max() >= V):
        raise HandModelError(f"{where}: 'f' indexes vertices outside 0..{V - 1}")
    if max(MANO_TIP_VERTICES) >= V:
        raise HandModelError(f"{where}: {V} vertices, but the fingertip vertices go up to {max(MANO_TIP_VERTICES)}")
    parents = np.asarray(arrays["kintree_table"])[0].astype(np.int64)
    parents[0] = -1  # stored as 4294967295
    if any(not 0 <= parents[j] < j for j in range(1, NUM_JOINTS)):
        raise HandModelError(f"{where}: 'kintree_table' is not a tree in MANO's joint order")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _cache_candidates(pkl: Path, cache_dir) -> list[Path]:
    name = pkl.stem + ".npz"
    if cache_dir is not None:
        return [Path(cache_dir) / name]
    home = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "smashg_torch" / "mano"
    return [pkl.with_suffix(".npz"), home / name]


def load_mano_arrays(path: str | os.PathLike, cache_dir=None) -> tuple[dict[str, np.ndarray], Path | None]:
    """The arrays of a MANO .pkl (as stored, no fixes), from the .npz cache when it matches
    the pkl's sha256, else read from the pkl and cached. Returns (arrays, cache path or None)."""
    path = Path(path)
    if not path.is_file():
        raise HandModelError(f"{path}: MANO model file not found")
    digest = _sha256(path)
    candidates = _cache_candidates(path, cache_dir)
    for cache in candidates:
        if cache.is_file():
            try:
                with np.load(cache, allow_pickle=False) as z:
                    if str(z["source_sha256"]) == digest and int(z["cache_version"]) == CACHE_VERSION:
                        arrays = {k: z[k] for k in REQUIRED_KEYS}
                        check_arrays(arrays, cache)
                        return arrays, cache
            except (OSError, KeyError, ValueError, HandModelError):
                pass  # stale or broken cache: rebuild it
    arrays = read_mano_pkl(path)
    payload = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    payload["f"] = payload["f"].astype(np.int64)
    payload.update(source_sha256=np.array(digest), cache_version=np.array(CACHE_VERSION))
    for cache in candidates:
        try:
            atomic_write(cache, lambda tmp: np.savez(tmp, **payload))
            return arrays, cache
        except OSError:
            continue
    return arrays, None


def find_mano_file(mano_dir, side: str) -> Path:
    """``mano_dir`` (a folder with MANO_LEFT.pkl / MANO_RIGHT.pkl, or a .pkl) -> the file for ``side``."""
    if mano_dir is None:
        raise HandModelError("the MANO hand model needs --mano-dir: the folder with your licensed MANO_LEFT.pkl / MANO_RIGHT.pkl "
                             "(from https://mano.is.tue.mpg.de; it cannot be shipped)")
    p = Path(mano_dir)
    if p.is_file():
        return p
    if not p.is_dir():
        raise HandModelError(f"{p}: MANO folder not found")
    f = p / FILE_NAMES[side]
    if not f.is_file():
        raise HandModelError(f"{p}: no {FILE_NAMES[side]} there (the licensed MANO model for a {side} hand)")
    return f


class MANO(HandModel):
    """MANO with MANO's joints (16) and the 5 fingertip vertices of :data:`MANO_TIP_VERTICES`.

    ``use_pca``: ``hand_pose`` is ``(B, num_pca_comps)`` coefficients of the first PCA
    components; ``flat_hand_mean`` (default True here, unlike smplx): the zero pose is the flat
    hand, so ``hand_pose`` holds absolute joint rotations (else ``hands_mean`` is added).
    """

    def __init__(self, mano_dir, side: str = "left", use_pca: bool = False, num_pca_comps: int = 6,
                 flat_hand_mean: bool = True, fix_shapedirs: bool = True, cache_dir=None, dtype=torch.float32):
        if side not in FILE_NAMES:
            raise HandModelError(f"side must be 'left' or 'right', got {side!r}")
        path = find_mano_file(mano_dir, side)
        arrays, cache = load_mano_arrays(path, cache_dir)
        shapedirs = np.array(arrays["shapedirs"], dtype=np.float64)
        if side == "left" and fix_shapedirs:
            shapedirs[:, 0, :] *= -1.0
        V = arrays["v_template"].shape[0]
        posedirs = np.asarray(arrays["posedirs"], dtype=np.float64).reshape(3 * V, -1).T  # (135, 3V)
        self.path, self.cache_path = path, cache
        self.fix_shapedirs = bool(fix_shapedirs)
        super().__init__("mano", side, arrays["v_template"], shapedirs, posedirs, arrays["J_regressor"], arrays["weights"],
                         arrays["f"], MANO_TIP_VERTICES, hands_components=arrays["hands_components"],
                         hands_mean=arrays["hands_mean"], use_pca=use_pca, num_pca_comps=num_pca_comps,
                         flat_hand_mean=flat_hand_mean, dtype=dtype)
        self.mano_dir = str(Path(mano_dir).resolve())

    def describe(self) -> dict:
        return super().describe() | {"mano_dir": self.mano_dir, "fix_shapedirs": self.fix_shapedirs}

