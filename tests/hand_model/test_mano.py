"""A MANO .pkl is untrusted input: loading one may build numpy arrays, scipy.sparse.csc_matrix
and chumpy stand-ins, and nothing may run. Each payload here would create a marker file if any
code in it ran; loading gives one clear error naming what was refused and the marker never
appears (the ik command given such a file: tests/commands/test_ik_command.py)."""
import builtins
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing._private.utils import runstring

from smashg_torch.hand_model import HandModelError, load_hand_model
from smashg_torch.hand_model.mano import read_mano_pkl

sys.path.insert(0, str(Path(__file__).parent))
from test_hand_models import write_fake_mano  # noqa: E402


class _Call:
    """Pickles as a call ``fn(*args)`` (what an attacker's __reduce__ would do)."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return self.fn, self.args


def _payloads(marker: Path):
    m = str(marker)
    return {
        "os.system": (_Call(os.system, f"touch '{m}'"), rf"{os.system.__module__}\.system"),
        "builtins.eval": (_Call(builtins.eval, f"open({m!r}, 'w').close()"), r"(__builtin__|builtins)\.eval"),
        "runstring": (_Call(runstring, f"open({m!r}, 'w').close()", {}), r"numpy\.testing\._private\.utils\.runstring"),
        "subprocess.Popen": (_Call(subprocess.Popen, ["touch", m]), r"(subprocess|commands)\.Popen"),
    }


PAYLOADS = ["os.system", "builtins.eval", "runstring", "subprocess.Popen", "object array"]


def _write_evil(folder: Path, kind: str, marker: Path, protocol: int = 2):
    """A MANO_LEFT.pkl with all of MANO's keys, one of them (the first) replaced by the payload."""
    if kind == "object array":  # a nested reduce inside an array's state
        arr = np.empty(2, dtype=object)
        arr[0], arr[1] = _Call(os.system, f"touch '{marker}'"), 1.0
        value, refused = arr, "an object dtype"
    else:
        value, refused = _payloads(marker)[kind]
    path, _, _ = write_fake_mano(folder / "MANO_LEFT.pkl", replace={"v_template": value}, protocol=protocol)
    return path, refused


# protocol 2 names Python 3's builtins as __builtin__, protocols 3+ as builtins: both are refused
@pytest.mark.parametrize("protocol", [2, 4])
@pytest.mark.parametrize("kind", PAYLOADS)
def test_malicious_pkl_is_refused_and_runs_nothing(tmp_path, kind, protocol):
    marker = tmp_path / "PWNED"
    path, refused = _write_evil(tmp_path / "mano", kind, marker, protocol)
    with pytest.raises(HandModelError) as exc:
        read_mano_pkl(path)
    msg = str(exc.value)
    assert msg.startswith(str(path)) and re.search(f"refusing .*{refused}", msg), msg
    with pytest.raises(HandModelError, match="refusing"):
        load_hand_model("mano", mano_dir=path.parent)
    assert not marker.exists()
    assert not path.with_suffix(".npz").exists()  # nothing cached


def _raw(ops: bytes) -> bytes:
    return b"\x80\x02" + ops + b"."


@pytest.mark.parametrize(
    "blob, refused",
    [
        # the allowed callables called with something else than what numpy / copyreg pickles hold
        (_raw(b"cnumpy.core.multiarray\n_reconstruct\ncsubprocess\nPopen\n(K\x00tU\x01b\x87R"), "subprocess.Popen"),
        (_raw(b"cnumpy._core.multiarray\n_reconstruct\ncbuiltins\nobject\n(K\x00tU\x01b\x87R"), "_reconstruct"),
        (_raw(b"cnumpy\ndtype\nU\x02O8\x89\x88\x87R"), "object"),
        (_raw(b"cnumpy\ndtype\nU\x04f8,O\x89\x88\x87R"), "dtype"),
        (_raw(b"cnumpy\nndarray\n(K\x01tU\x02O8\x86R"), "numpy.ndarray"),
        (_raw(b"ccopy_reg\n_reconstructor\ncbuiltins\nset\ncbuiltins\nobject\nN\x87R"), "_reconstructor"),
        (_raw(b"c_codecs\nencode\nX\x01\x00\x00\x00aX\x05\x00\x00\x00rot13\x86R"), "encode"),
        (_raw(b"cbuiltins\ngetattr\ncbuiltins\nobject\nX\x03\x00\x00\x00mro\x86R"), "builtins.getattr"),
        (_raw(b"cchumpy.ch\n__builtins__\n."), "chumpy.ch.__builtins__"),
        (_raw(b"cscipy.sparse\nload_npz\n."), "scipy.sparse.load_npz"),
        (_raw(b"cnumpy\nload\n."), "numpy.load"),
    ],
)
def test_allowed_names_cannot_be_abused(tmp_path, blob, refused):
    path = tmp_path / "MANO_LEFT.pkl"
    path.write_bytes(blob)
    with pytest.raises(HandModelError, match="refusing") as exc:
        read_mano_pkl(path)
    assert refused in str(exc.value)


def test_a_real_model_file_still_loads_with_every_protocol(tmp_path):
    for protocol in (0, 1, 2, 4):
        path, data, shapedirs = write_fake_mano(tmp_path / str(protocol) / "MANO_LEFT.pkl", protocol=protocol)
        arrays = read_mano_pkl(path)
        assert np.array_equal(arrays["shapedirs"], shapedirs)
        assert np.array_equal(arrays["J_regressor"], data["J_regressor"])
        assert arrays["f"].dtype == np.uint32 and np.array_equal(arrays["f"], data["f"])
        assert np.array_equal(arrays["kintree_table"], data["kintree_table"])


def test_python2_style_array_bytes_as_latin1_str(tmp_path):
    """Python 2 pickles (the released MANO files) store an array's dtype code and data as str."""
    import io

    from smashg_torch.hand_model.mano import _ManoUnpickler, _resolve

    data = np.arange(2, dtype="<f8").tobytes()
    blob = (b"\x80\x02cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\nK\x00\x85U\x01b\x87R"
            b"(K\x01K\x02\x85cnumpy\ndtype\nU\x02f8K\x00K\x01\x87R(K\x03U\x01<NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tb"
            b"\x89U\x10" + data + b"tb.")
    arr = _resolve(_ManoUnpickler(io.BytesIO(blob), encoding="latin1").load())
    assert arr.dtype == np.dtype("<f8") and np.array_equal(arr, [0.0, 1.0])


def test_a_sparse_matrix_with_out_of_range_indices_is_refused(tmp_path):
    import scipy.sparse

    J = scipy.sparse.csc_matrix(np.eye(16, 778))
    J.indices = J.indices.copy()
    J.indices[3] = 10_000  # would index outside the 16 rows when densified
    path, _, _ = write_fake_mano(tmp_path / "MANO_LEFT.pkl", replace={"J_regressor": J})
    with pytest.raises(HandModelError, match="MANO_LEFT.pkl: not a readable MANO model file"):
        read_mano_pkl(path)


def test_an_array_whose_data_does_not_match_its_shape_is_refused():
    """A shape of 2**32 x 2**32 (its size overflows int64 to 0) with no data is refused, not allocated."""
    import io

    from smashg_torch.hand_model.mano import _ManoUnpickler, _Refused, _resolve

    blob = (b"\x80\x02cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\nK\x00\x85U\x01b\x87R"
            b"(K\x01\x8a\x05\x00\x00\x00\x00\x01\x8a\x05\x00\x00\x00\x00\x01\x86cnumpy\ndtype\nU\x02f8K\x00K\x01\x87R"
            b"(K\x03U\x01<NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tb\x89U\x00tb.")
    stub = _ManoUnpickler(io.BytesIO(blob), encoding="latin1").load()
    with pytest.raises(_Refused, match="refusing a numpy array of shape"):
        _resolve(stub)


def test_a_pickle_whose_memo_index_would_allocate_gigabytes_is_refused_before_unpickling(tmp_path):
    """9 bytes: None, then LONG_BINPUT at index 2**31 -- CPython's unpickler would grow its memo to
    that index (gigabytes, zeroed) before any find_class; the prescan refuses it first."""
    import struct
    import time

    from smashg_torch.hand_model.mano import prescan_pickle, read_mano_pkl

    bomb = tmp_path / "MANO_RIGHT.pkl"
    bomb.write_bytes(b"\x80\x02N" + b"r" + struct.pack("<I", 2**31) + b".")
    assert bomb.stat().st_size == 9
    t0 = time.perf_counter()
    with pytest.raises(HandModelError, match="memo index 2147483648"):
        read_mano_pkl(bomb)
    assert time.perf_counter() - t0 < 1.0
    # a pickle that shares objects through the memo, as picklers number them, passes
    import pickle

    shared = [1.5, "x"]
    prescan_pickle(pickle.dumps({"a": shared, "b": shared, "c": (shared, shared)}, protocol=2))
    prescan_pickle(pickle.dumps({"a": shared, "b": shared}, protocol=0))
    prescan_pickle(pickle.dumps({"a": shared, "b": shared}, protocol=4))


def test_a_pickle_cannot_change_the_stand_ins_of_later_loads(tmp_path):
    """BUILD on a global the allow-list hands out sets attributes on it: here numpy's scalar gets
    value = None, which would break every later load of a file with a numpy scalar in the
    process. Each load has its own stand-ins, so nothing outlives the load."""
    from smashg_torch.hand_model import mano

    evil = tmp_path / "evil" / "MANO_LEFT.pkl"
    evil.parent.mkdir()
    # scalar, (None, {"value": None}), BUILD -> setattr(scalar, "value", None); then x = 1 on _reconstruct
    evil.write_bytes(_raw(b"cnumpy.core.multiarray\nscalar\nN}X\x05\x00\x00\x00valueNs\x86b0"
                          b"cnumpy.core.multiarray\n_reconstruct\n}X\x01\x00\x00\x00xK\x01sb"))
    with pytest.raises(HandModelError, match="expected a dict"):
        read_mano_pkl(evil)
    assert callable(mano._ScalarStub.value) and not hasattr(mano._reconstruct, "x")
    path, _, shapedirs = write_fake_mano(tmp_path / "good" / "MANO_LEFT.pkl")
    assert np.array_equal(read_mano_pkl(path)["shapedirs"], shapedirs)


def test_a_dict_of_colliding_keys_is_refused_before_it_is_built(tmp_path):
    """Integers k * (2**61 - 1) all hash to 0: a dict of n of them costs n**2 probes to build
    (40,000: 38 s). The prescan counts the keys and refuses before unpickling."""
    import time

    n = 6000
    keys = b"".join(b"\x8a\x10" + (k * (2**61 - 1)).to_bytes(16, "little") + b"K\x00" for k in range(1, n + 1))
    bomb = tmp_path / "MANO_LEFT.pkl"
    bomb.write_bytes(_raw(b"}(" + keys + b"u"))
    t0 = time.perf_counter()
    with pytest.raises(HandModelError, match="dict and set keys"):
        read_mano_pkl(bomb)
    assert time.perf_counter() - t0 < 0.5
    # the same keys put one SETITEM at a time are counted too
    one_by_one = b"".join(b"\x8a\x10" + (k * (2**61 - 1)).to_bytes(16, "little") + b"K\x00s" for k in range(1, n + 1))
    bomb.write_bytes(_raw(b"}" + one_by_one))
    with pytest.raises(HandModelError, match="dict and set keys"):
        read_mano_pkl(bomb)
