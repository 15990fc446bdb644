import json

import numpy as np
import pytest

from smashg_torch.data import Clip, Dataset, load_clip, load_dataset, save_clip, save_dataset
from smashg_torch.errors import DatasetError


def hand_clip(name="a", label="ok", T=5):
    k = np.random.default_rng(0).normal(size=(T, 21, 3)) * 0.05
    mask = np.ones(T, bool)
    mask[2] = False
    k[2] = np.nan
    return Clip(name, label, mask, keypoints=k, fps=15.0, provenance={"source": "test"})


def test_hand_and_state_round_trip(tmp_path):
    ds = Dataset([hand_clip("a"), hand_clip("b", "paper")], ["ok", "paper"], description="t")
    save_dataset(ds, tmp_path / "d")
    back = load_dataset(tmp_path / "d")
    assert back.kind == "hand" and back.labels == ["ok", "paper"]
    a = back.clips[0]
    assert a.label == "ok" and a.fps == 15.0 and a.handedness == "left" and a.provenance == {"source": "test"}
    np.testing.assert_array_equal(a.keypoints, ds.clips[0].keypoints)
    np.testing.assert_array_equal(a.mask, ds.clips[0].mask)

    states = Clip("s", "walk", np.ones(4, bool), states=np.arange(12.0).reshape(4, 3), extra={"t": np.arange(4.0)})
    save_dataset(Dataset([states], ["walk"]), tmp_path / "s")
    sback = load_dataset(tmp_path / "s")
    assert sback.kind == "state" and sback.dim == 3
    np.testing.assert_array_equal(sback.clips[0].extra["t"], np.arange(4.0))


def write(tmp_path, clip_arrays, labels=("ok",), name="c.npz"):
    root = tmp_path / "ds"
    root.mkdir(exist_ok=True)
    np.savez(root / name, **clip_arrays)
    (root / "dataset.json").write_text(json.dumps({"format": "smashg-dataset", "version": 1, "kind": "hand",
                                                   "labels": list(labels), "clips": [{"file": name}]}))
    return root


def meta(label="ok"):
    return np.array(json.dumps({"label": label, "fps": 15}))


def test_wrong_shape_names_the_file(tmp_path):
    root = write(tmp_path, {"keypoints": np.zeros((4, 20, 3)), "mask": np.ones(4, bool), "meta": meta()})
    with pytest.raises(DatasetError, match=r"c\.npz.*\(T, 21, 3\)"):
        load_dataset(root)


def test_nan_in_valid_frame(tmp_path):
    k = np.zeros((4, 21, 3))
    k[3, 5, 1] = np.nan
    root = write(tmp_path, {"keypoints": k, "mask": np.ones(4, bool), "meta": meta()})
    with pytest.raises(DatasetError, match=r"c\.npz.*valid frame 3"):
        load_dataset(root)


def test_nan_in_masked_frame_is_fine(tmp_path):
    k = np.zeros((4, 21, 3))
    k[3] = np.nan
    root = write(tmp_path, {"keypoints": k, "mask": np.array([1, 1, 1, 0], bool), "meta": meta()})
    assert load_dataset(root).clips[0].mask.sum() == 3


def test_unknown_label(tmp_path):
    root = write(tmp_path, {"keypoints": np.zeros((4, 21, 3)), "mask": np.ones(4, bool), "meta": meta("wave")})
    with pytest.raises(DatasetError, match=r"c\.npz.*unknown label 'wave'"):
        load_dataset(root)


@pytest.mark.parametrize("T,mask", [(0, []), (3, [0, 0, 0])])
def test_empty_clip(tmp_path, T, mask):
    root = write(tmp_path, {"keypoints": np.zeros((T, 21, 3)), "mask": np.array(mask, bool), "meta": meta()})
    with pytest.raises(DatasetError, match=r"c\.npz.*empty"):
        load_dataset(root)


def test_missing_folder_and_manifest(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        load_dataset(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="dataset.json"):
        load_dataset(tmp_path / "empty")


def test_pickled_object_arrays_are_refused(tmp_path):
    root = write(tmp_path, {"keypoints": np.zeros((2, 21, 3)), "mask": np.ones(2, bool),
                            "meta": np.array([{"label": "ok"}], dtype=object)})
    with pytest.raises(DatasetError, match="not a readable"):
        load_dataset(root)


def test_save_is_atomic_on_bad_clip(tmp_path):
    bad = Clip("x", "ok", np.ones(3, bool), keypoints=np.zeros((3, 20, 3)))
    with pytest.raises(DatasetError):
        save_clip(bad, tmp_path / "x.npz")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(DatasetError):
        save_dataset(Dataset([hand_clip(), bad], ["ok"]), tmp_path / "d")
    assert list(tmp_path.iterdir()) == []


def test_load_clip_directly(tmp_path):
    c = hand_clip()
    save_clip(c, tmp_path / "one.npz")
    assert load_clip(tmp_path / "one.npz").name == "a"


def _bomb(path, mb=260):
    """An .npz of a few hundred kB whose one array, all zeros, inflates to ``mb`` MB."""
    import zipfile

    from numpy.lib import format as npy

    n = mb * 2**20 // 8
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        with zf.open("keypoints.npy", "w", force_zip64=True) as f:
            npy.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": (n // 63, 21, 3)})
            chunk = bytes(2**20)
            for _ in range(mb):
                f.write(chunk)
    return path


def test_an_npz_that_would_inflate_past_the_bound_is_refused_before_it_is_read(tmp_path):
    from smashg_torch.fileio import NPZ_MAX_BYTES, npz_sizes, read_npz

    bomb = _bomb(tmp_path / "c.npz")
    assert bomb.stat().st_size < 2 * 2**20 and NPZ_MAX_BYTES < 260 * 2**20
    with pytest.raises(DatasetError, match="more than 256 MB once decompressed"):
        read_npz(bomb, "clip")
    # a clip in a dataset: the same one-line error, naming the file
    save_dataset(Dataset([hand_clip("c")], ["ok"]), tmp_path / "d")
    assert (tmp_path / "d" / "ok" / "c.npz").is_file()
    bomb.replace(tmp_path / "d" / "ok" / "c.npz")
    with pytest.raises(DatasetError, match=r"c\.npz.*more than 256 MB"):
        load_dataset(tmp_path / "d")
    # the bound is from the headers: a small clip's sizes are exact
    save_clip(hand_clip(), tmp_path / "small.npz")
    assert npz_sizes(tmp_path / "small.npz")["keypoints.npy"] == 5 * 21 * 3 * 8


def test_json_nested_too_deeply_is_one_clear_error(tmp_path):
    from smashg_torch.dynamics.base import load_model
    from smashg_torch.errors import SmashgError

    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "dataset.json").write_text("[" * 200_000)
    with pytest.raises(DatasetError, match="nested too deeply"):
        load_dataset(tmp_path / "d")
    ck = tmp_path / "ck"
    ck.mkdir()
    (ck / "model.json").write_text("[" * 200_000)
    np.savez(ck / "model.npz", x=np.zeros(1))
    with pytest.raises(SmashgError, match="nested too deeply"):
        load_model(ck)
