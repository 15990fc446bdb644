"""MANO (Romero et al. 2017) from a user's own licensed ``MANO_LEFT.pkl`` / ``MANO_RIGHT.pkl``.

The model files cannot be shipped; point ``mano_dir`` at the folder that holds them (or at
one .pkl). They are Python 2 pickles whose ``shapedirs`` is a chumpy object; chumpy does not
import on current Python/numpy, and a pickle can run any code it names, so the file is read
with a restricted unpickler that knows only the exact globals a MANO file holds (numpy's
``_reconstruct`` / ``ndarray`` / ``dtype`` / ``scalar``, ``scipy.sparse.csc_matrix``, chumpy's
``Ch``, and copyreg / ``_codecs.encode`` / ``object`` / ``set`` as pickles use them). Each maps
to an inert stand-in of this module that only records its arguments; the numpy arrays and the
sparse matrix are built after the whole pickle is read, from plain bytes, numeric dtypes (object
arrays are refused) and checked shapes. Any other global is refused with an error naming it,
before anything of the file is used. The arrays are then cached as a plain ``.npz`` (next to
the pkl, or in ``cache_dir`` / ``~/.cache/smashg_torch/mano`` if that folder is read-only),
keyed by the pkl's sha256.

Fixes applied on load: the left model's ``shapedirs[:, 0, :]`` has the wrong sign in the
released files (the x displacement of the right hand, not mirrored) and is multiplied by -1
(``fix_shapedirs=False`` keeps it as it is).
"""
from __future__ import annotations

import hashlib
import io
import math
import os
import pickle
import re
import zipfile
from pathlib import Path

import numpy as np
import torch

from ..fileio import atomic_write, npz_sizes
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


class _Refused(pickle.UnpicklingError):
    """The pickle asks for something a MANO model file does not hold (the message says what)."""


class _ChumpyStub:
    """Stands in for chumpy's ``Ch`` while unpickling; keeps the pickled arguments and state."""

    _args: tuple = ()
    _state: dict = {}

    def __init__(self, *args, **kwargs):
        self._args, self._state = args, {}

    def __setstate__(self, state):
        self._state = state if isinstance(state, dict) else {"state": state}

    def array(self) -> np.ndarray | None:
        """The stored value: chumpy keeps a plain ``Ch``'s array in its state as ``x``."""
        x = _resolve(self._state.get("x"))
        if isinstance(x, np.ndarray):
            return x
        for a in self._args:
            a = _resolve(a)
            if isinstance(a, np.ndarray):
                return a
        return None


class _SparseStub:
    """Stands in for ``scipy.sparse.csc_matrix`` while unpickling: its state (``data``, ``indices``,
    ``indptr``, ``_shape``) is checked and turned into a real matrix only after the pickle is read."""

    _state: dict = {}

    def __init__(self, *args, **kwargs):
        if args or kwargs:
            raise _Refused("refusing to call scipy.sparse.csc_matrix with arguments (a pickled matrix has none)")
        self._state = {}

    def __setstate__(self, state):
        if not isinstance(state, dict):
            raise _Refused("refusing a scipy.sparse.csc_matrix whose state is not a dict")
        self._state = state

    def matrix(self):
        import scipy.sparse

        st = self._state
        shape = st.get("_shape", st.get("shape"))
        parts = [_resolve(st.get(k)) for k in ("data", "indices", "indptr")]
        if not (isinstance(shape, tuple) and len(shape) == 2 and all(type(n) is int and n >= 0 for n in shape)):
            raise _Refused(f"refusing a scipy.sparse.csc_matrix with shape {shape!r}")
        if not all(isinstance(a, np.ndarray) and a.ndim == 1 for a in parts):
            raise _Refused("refusing a scipy.sparse.csc_matrix whose data / indices / indptr are not 1-d arrays")
        if not all(a.dtype.kind in "iu" for a in parts[1:]):
            raise _Refused("refusing a scipy.sparse.csc_matrix with non-integer indices")
        m = scipy.sparse.csc_matrix(tuple(parts), shape=shape)
        m.check_format(full_check=True)  # indices in range, indptr monotonic: toarray() must not read out of bounds
        return m


#: dtype codes a numpy pickle names (``numpy.dtype('f8', False, True)``): bool, integers, floats, complex, bytes, str
_DTYPE_CODE = re.compile(r"[biufc][0-9]{1,2}|[SU][0-9]{1,9}")


class _DtypeStub:
    """``numpy.dtype(code, align, copy)`` as pickled, with its state (byte order); built after loading."""

    def __init__(self, code, align=False, copy=False, *rest):
        if not isinstance(code, str) or not _DTYPE_CODE.fullmatch(code) or rest:
            what = "an object" if isinstance(code, str) and code.startswith("O") else "this"
            raise _Refused(f"refusing numpy.dtype({code!r}): {what} dtype is not part of a MANO model file "
                           "(only plain numeric / string arrays; object arrays are never loaded)")
        self.code, self.order = code, "="

    def __setstate__(self, state):
        if not (isinstance(state, tuple) and len(state) >= 5 and state[1] in ("<", ">", "|", "=")
                and state[2] is None and state[3] is None and state[4] is None):
            raise _Refused(f"refusing numpy.dtype({self.code!r}) with a structured or sub-array state")
        self.order = state[1]

    def dtype(self) -> np.dtype:
        dt = np.dtype(self.code)
        return dt.newbyteorder(self.order) if self.order in "<>" else dt


class _ArrayStub:
    """An ndarray as pickled (``_reconstruct(ndarray, (0,), b'b')`` + state); built after loading."""

    def __init__(self):
        self.state = None

    def __setstate__(self, state):
        self.state = state

    def array(self) -> np.ndarray:
        st = self.state
        if isinstance(st, tuple) and len(st) == 5:
            st = st[1:]  # (version, shape, dtype, is_fortran, data)
        if not (isinstance(st, tuple) and len(st) == 4):
            raise _Refused("refusing a numpy array without its (shape, dtype, order, data) state")
        shape, dtype, fortran, raw = st
        if not isinstance(dtype, _DtypeStub):
            raise _Refused(f"refusing a numpy array whose dtype is {type(dtype).__name__}, not numpy.dtype")
        dt = dtype.dtype()
        if isinstance(raw, str):  # a Python 2 str read with encoding='latin1'
            raw = raw.encode("latin1")
        if not isinstance(raw, (bytes, bytearray)):
            raise _Refused(f"refusing a numpy array whose data is {type(raw).__name__}, not bytes (object arrays are never loaded)")
        if not (isinstance(shape, tuple) and all(type(n) is int and n >= 0 for n in shape)) or not isinstance(fortran, (bool, int)):
            raise _Refused(f"refusing a numpy array with shape {shape!r}")
        if len(raw) != math.prod(shape) * dt.itemsize:
            raise _Refused(f"refusing a numpy array of shape {shape} {dt} with {len(raw)} bytes of data")
        return np.frombuffer(bytes(raw), dtype=dt).reshape(shape, order="F" if fortran else "C").copy()


class _ScalarStub:
    """``numpy.core.multiarray.scalar(dtype, data)`` as pickled; built after loading."""

    def __init__(self, dtype, data=None):
        if not isinstance(dtype, _DtypeStub) or not isinstance(data, (str, bytes)):
            raise _Refused("refusing numpy scalar() with something else than a plain dtype and its bytes")
        self.dtype, self.data = dtype, data.encode("latin1") if isinstance(data, str) else data

    def value(self):
        dt = self.dtype.dtype()
        if len(self.data) != dt.itemsize:
            raise _Refused(f"refusing a numpy {dt} scalar with {len(self.data)} bytes")
        return np.frombuffer(self.data, dtype=dt)[0]


class _NdarrayToken:
    """What ``numpy.ndarray`` unpickles to: only ``_reconstruct`` accepts it; calling it is refused."""

    def __call__(self, *args, **kwargs):
        raise _Refused("refusing to call numpy.ndarray directly (a pickled array is built by _reconstruct)")


def _reconstruct(cls, shape=None, typecode=None, *rest, ndarray=None, array_stub=None):
    if cls is not ndarray or shape != (0,) or typecode not in (b"b", "b") or rest:
        raise _Refused(f"refusing numpy _reconstruct({getattr(cls, '__name__', type(cls).__name__)}, {shape!r}, {typecode!r}): "
                       "not how a pickled numpy array starts")
    return array_stub()


def _object_class(cls, allowed) -> bool:
    return isinstance(cls, type) and cls in allowed


def _copyreg_reconstructor(cls, base=None, state=None, *, allowed=()):
    if not _object_class(cls, allowed) or base is not object or state is not None:
        raise _Refused("refusing copy_reg._reconstructor with something else than a chumpy Ch / csc_matrix and object")
    return cls.__new__(cls)


def _copyreg_newobj(cls, *args, allowed=()):
    if not _object_class(cls, allowed) or args:
        raise _Refused("refusing copy_reg.__newobj__ with something else than a chumpy Ch / csc_matrix")
    return cls.__new__(cls)


def _codecs_encode(text, encoding="utf-8", errors="strict"):
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1") or errors != "strict":
        raise _Refused(f"refusing _codecs.encode(..., {encoding!r}) (a Python 3 pickle only uses it for latin1 bytes)")
    return text.encode("latin1")


def _resolve(value):
    """A stub from unpickling -> the real numpy / scipy value (anything else as it is)."""
    if isinstance(value, _ArrayStub):
        return value.array()
    if isinstance(value, _ScalarStub):
        return value.value()
    if isinstance(value, _DtypeStub):
        return value.dtype()
    if isinstance(value, _SparseStub):
        return value.matrix()
    return value


def _stand_ins() -> dict:
    """(module, name) -> what it unpickles to: the exact globals a MANO file needs, nothing by
    prefix. Made anew for every file read: a pickle can BUILD on (set attributes of) any global it
    names, so each load gets its own classes (subclasses of the stand-ins above) and functions,
    and nothing it does outlives it; ``object`` and ``set`` are immutable builtins."""
    fresh = {base: type(base.__name__, (base,), {"_state": {}, "_args": ()} if base is _ChumpyStub else {})
             for base in (_ChumpyStub, _SparseStub, _DtypeStub, _ScalarStub, _ArrayStub)}
    ndarray = _NdarrayToken()
    objects = (fresh[_ChumpyStub], fresh[_SparseStub])

    def reconstruct(*args):
        return _reconstruct(*args, ndarray=ndarray, array_stub=fresh[_ArrayStub])

    def reconstructor(*args):
        return _copyreg_reconstructor(*args, allowed=objects)

    def newobj(*args):
        return _copyreg_newobj(*args, allowed=objects)

    def encode(*args):
        return _codecs_encode(*args)

    return {
        **{(m, "_reconstruct"): reconstruct for m in ("numpy.core.multiarray", "numpy._core.multiarray")},
        **{(m, "scalar"): fresh[_ScalarStub] for m in ("numpy.core.multiarray", "numpy._core.multiarray")},
        ("numpy", "ndarray"): ndarray,
        ("numpy", "dtype"): fresh[_DtypeStub],
        **{(m, "csc_matrix"): fresh[_SparseStub] for m in ("scipy.sparse.csc", "scipy.sparse._csc", "scipy.sparse")},
        **{(m, "Ch"): fresh[_ChumpyStub] for m in ("chumpy.ch", "chumpy")},
        **{(m, "_reconstructor"): reconstructor for m in ("copy_reg", "copyreg")},
        **{(m, "__newobj__"): newobj for m in ("copy_reg", "copyreg")},
        ("_codecs", "encode"): encode,
        **{(m, "object"): object for m in ("builtins", "__builtin__")},  # only as _reconstructor's base
        **{(m, "set"): set for m in ("builtins", "__builtin__")},  # chumpy's Ch state holds a set
    }


#: the globals a MANO file may name (each load gets fresh stand-ins for them: :func:`_stand_ins`)
ALLOWED_GLOBALS = frozenset(_stand_ins())
#: what a MANO model file may contain, for the error message
_MAY_CONTAIN = "a MANO .pkl may hold only numeric numpy arrays, scipy.sparse.csc_matrix and chumpy Ch"


class _ManoUnpickler(pickle.Unpickler):
    """Builds only inert stand-ins, fresh for each load (:func:`_stand_ins`); numpy / scipy
    values are made after loading."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._globals = _stand_ins()

    def find_class(self, module: str, name: str):
        try:
            return self._globals[(module, name)]
        except (KeyError, TypeError):
            raise _Refused(f"refusing to load {module}.{name} (not part of a MANO model file; {_MAY_CONTAIN})") from None

    def persistent_load(self, pid):
        raise _Refused("refusing a persistent id (not part of a MANO model file)")


def _dense(value, key: str, path: Path) -> np.ndarray:
    if isinstance(value, _ChumpyStub):
        arr = value.array()
        if arr is None:
            raise HandModelError(f"{path}: '{key}' is a chumpy expression, not a stored array; cannot read it without chumpy")
        return arr
    value = _resolve(value)
    if hasattr(value, "toarray"):  # scipy.sparse
        return np.asarray(value.toarray())
    if isinstance(value, np.ndarray):
        return value
    if isinstance(value, (int, float, np.generic)):
        return np.asarray(value)
    raise HandModelError(f"{path}: '{key}' is not an array ({type(value).__name__})")


#: a MANO .pkl is about 4 MB with a few thousand opcodes and a few dozen dict items; these bounds
#: are far above that
MANO_MAX_BYTES = 64 * 2**20
MANO_MAX_OPCODES = 1_000_000
#: keys all dicts and sets of a pickle may get together: inserting n keys whose hashes collide
#: (integers k * (2**61 - 1) all hash to 0) costs n**2 probes -- 40,000 keys took 38 s, 4096 take
#: a fraction of a second however they are spread over containers
MANO_MAX_HASHED_ITEMS = 4096

#: opcodes that fill a dict or set from the items above the last MARK (k/v pairs for a dict)
_HASHED_FROM_MARK = {"SETITEMS": 2, "DICT": 2, "ADDITEMS": 1, "FROZENSET": 1}


def prescan_pickle(data: bytes) -> None:
    """Walk a pickle's opcodes (:func:`pickletools.genops`, nothing is built) and raise
    :class:`_Refused` for what a MANO file never holds but an unpickler would pay for before
    any ``find_class``: a memo index beyond the objects memoised so far (picklers number them
    0, 1, 2, ...; a 9-byte pickle with index 2**31 made CPython allocate and zero gigabytes),
    more than :data:`MANO_MAX_OPCODES` opcodes, or more than :data:`MANO_MAX_HASHED_ITEMS` keys
    put into dicts and sets (counted from SETITEM, and from the stack's depth above the MARK of
    SETITEMS, DICT, ADDITEMS and FROZENSET)."""
    import pickletools

    puts = 0
    hashed = 0
    above_mark = [0]  # items pushed above each open MARK (the first entry: the stack's bottom)
    try:
        for n, (op, arg, _) in enumerate(pickletools.genops(data)):
            if n >= MANO_MAX_OPCODES:
                raise _Refused(f"more than {MANO_MAX_OPCODES} pickle opcodes (a MANO file has a few thousand)")
            name = op.name
            if name in ("PUT", "BINPUT", "LONG_BINPUT", "GET", "BINGET", "LONG_BINGET"):
                index = int(arg)
                if index > puts:  # a PUT numbers the next object; a GET reads one already put
                    raise _Refused(f"pickle memo index {index} beyond the {puts} objects memoised so far")
                puts += name.endswith("PUT") and index == puts
            elif name == "MEMOIZE":
                puts += 1
            before, after = op.stack_before, op.stack_after
            if pickletools.markobject in before:  # pops everything above the last MARK, then what lies below it
                if len(above_mark) < 2:
                    raise ValueError(f"{name} without a MARK")
                items = above_mark.pop()
                per = _HASHED_FROM_MARK.get(name)
                if per:
                    hashed += items // per
                popped = before.index(pickletools.markobject)
            else:
                popped = len(before)
                hashed += name == "SETITEM"
            if hashed > MANO_MAX_HASHED_ITEMS:
                raise _Refused(f"more than {MANO_MAX_HASHED_ITEMS} dict and set keys (a MANO file has a few dozen)")
            if pickletools.markobject in after:  # MARK
                above_mark.append(0)
                continue
            above_mark[-1] += len(after) - popped
    except ValueError as exc:  # a malformed opcode stream
        raise _Refused(f"not a readable MANO model file (not a well-formed pickle: {exc})") from None


def read_mano_pkl(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a MANO .pkl without chumpy -> ``{key: array}`` for :data:`REQUIRED_KEYS`, checked
    (the file's size and opcodes first: :func:`prescan_pickle`)."""
    path = Path(path)
    if not path.is_file():
        raise HandModelError(f"{path}: MANO model file not found")
    if path.stat().st_size > MANO_MAX_BYTES:
        raise HandModelError(f"{path}: {path.stat().st_size} bytes, more than a MANO model file "
                             f"({MANO_MAX_BYTES // 2**20} MB at most)")
    try:
        raw = path.read_bytes()
        prescan_pickle(raw)
        data = _ManoUnpickler(io.BytesIO(raw), encoding="latin1").load()
    except _Refused as exc:
        raise HandModelError(f"{path}: {exc}") from None
    except HandModelError:
        raise
    except Exception as exc:
        raise HandModelError(f"{path}: not a readable MANO model file ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict):
        raise HandModelError(f"{path}: expected a dict of arrays, got {type(data).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise HandModelError(f"{path}: missing key(s) {', '.join(missing)} (a MANO model file has {', '.join(REQUIRED_KEYS)})")
    try:
        arrays = {k: _dense(data[k], k, path) for k in REQUIRED_KEYS}
    except _Refused as exc:
        raise HandModelError(f"{path}: {exc}") from None
    except Exception as exc:  # e.g. an inconsistent csc_matrix, a stand-in made without its arguments
        raise HandModelError(f"{path}: not a readable MANO model file ({type(exc).__name__}: {exc})") from None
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
                npz_sizes(cache)  # a cache that would inflate beyond the bound is rebuilt, not read
                with np.load(cache, allow_pickle=False) as z:
                    if str(z["source_sha256"]) == digest and int(z["cache_version"]) == CACHE_VERSION:
                        arrays = {k: z[k] for k in REQUIRED_KEYS}
                        check_arrays(arrays, cache)
                        return arrays, cache
            except (OSError, KeyError, ValueError, HandModelError, zipfile.BadZipFile):
                pass  # stale, broken or oversized cache: rebuild it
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

