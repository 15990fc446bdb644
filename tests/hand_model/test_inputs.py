"""The one input reader of ik and render: a clip file, a dataset or rollout folder's clip, a POSES
file recognised by its format marker, and the errors for everything else."""
import json

import numpy as np
import pytest

from smashg_torch.data.dataset import Clip, Dataset, save_clip, save_dataset
from smashg_torch.errors import DatasetError
from smashg_torch.hand_model.inputs import read_input, short_list
from smashg_torch.hand_model.poses import FORMAT_NAME, POSE_ARRAYS, is_poses, save_poses


def hand_clip(name="ok_000", T=6, fps=30.0):
    kp = np.random.default_rng(0).normal(0, 0.05, (T, 21, 3))
    return Clip(name=name, label="ok", mask=np.ones(T, bool), keypoints=kp, fps=fps, handedness="right")


def fake_poses(T=4, meta=None):
    arrays = {k: np.zeros((T, 3)) for k in POSE_ARRAYS}
    arrays["meta"] = json.dumps({"format": FORMAT_NAME, "fps": 25} if meta is None else meta)
    return arrays


def test_a_clip_file(tmp_path):
    path = save_clip(hand_clip(), tmp_path / "c.npz")
    inp = read_input(path)
    assert inp.kind == "clip" and inp.name == "ok_000" and inp.source == str(path) and inp.fps == 30.0
    assert inp.clip.keypoints.shape == (6, 21, 3) and inp.poses is None


def test_dataset_and_rollout_folders(tmp_path):
    ds = Dataset(clips=[hand_clip("ok_000"), hand_clip("ok_001")], labels=["ok"])
    root = save_dataset(ds, tmp_path / "ds")
    inp = read_input(root, "ok_001")
    assert inp.kind == "clip" and inp.name == "ok_001" and inp.source == str(root / "ok" / "ok_001.npz")
    save_dataset(ds, tmp_path / "run" / "trajectories")
    inp = read_input(tmp_path / "run", "ok_000")
    assert inp.name == "ok_000" and inp.source == str(tmp_path / "run" / "trajectories" / "ok" / "ok_000.npz")
    with pytest.raises(DatasetError, match=r"needs --clip NAME \(one of ok_000, ok_001\)"):
        read_input(root)
    with pytest.raises(DatasetError, match="no clip named 'x'"):
        read_input(root, "x")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="not a dataset"):
        read_input(tmp_path / "empty", "ok_000")


def test_a_poses_file_is_recognised_by_its_marker(tmp_path):
    path = save_poses(tmp_path / "P.npz", fake_poses())
    inp = read_input(path)
    assert inp.kind == "poses" and inp.name == "P" and inp.fps == 25.0 and inp.clip is None
    assert inp.poses["meta"]["format"] == FORMAT_NAME
    assert is_poses({"meta": np.array(json.dumps({"format": FORMAT_NAME}))})
    assert is_poses({"global_orient": 0, "hand_pose": 0})  # no marker, but the pose arrays
    assert not is_poses({"keypoints": 0, "mask": 0, "meta": np.array(json.dumps({"label": "ok"}))})
    with pytest.raises(DatasetError, match="is a POSES file"):
        read_input(path, poses=False)


def test_bad_inputs(tmp_path):
    with pytest.raises(DatasetError, match="clip file not found"):
        read_input(tmp_path / "missing.npz", poses=False)
    with pytest.raises(DatasetError, match="not found"):
        read_input(tmp_path / "missing.npz")
    path = save_clip(hand_clip(), tmp_path / "c.npz")
    with pytest.raises(DatasetError, match="--clip is only for a dataset folder"):
        read_input(path, "ok_000")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="not a readable"):
        read_input(tmp_path / "junk.npz")
    states = Clip(name="s", label="ok", mask=np.ones(5, bool), states=np.zeros((5, 4)))
    with pytest.raises(DatasetError, match="holds states, not hand keypoints"):
        read_input(save_clip(states, tmp_path / "s.npz"))


def test_short_list():
    assert short_list([1, 2]) == "1, 2"
    assert short_list(range(20)).endswith(", 11, ... (20 in all)")
