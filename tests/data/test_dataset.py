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
