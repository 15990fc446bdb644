"""The shipped data and checkpoints cannot rot: retraining gives the shipped files, regenerating
camera clips gives the shipped clips; commands fall back to them, from any folder, in one line."""
import numpy as np
import pytest

from smashg_torch import DEFAULT_MODEL, GESTURES
from smashg_torch.data.camera import CAMERA_DATA, camera_clip, open_camera_data
from smashg_torch.dynamics import load_model
from smashg_torch.dynamics.shipped import SHIPPED_DIR, note, shipped_folder, shipped_gestures, train_shipped
from smashg_torch.fileio import read_npz

from conftest import run_main


def test_every_gesture_has_a_shipped_default_model():
    assert shipped_gestures() == list(GESTURES)
    for g in GESTURES:
        model = load_model(shipped_folder(g))
        assert model.dynamics.name == DEFAULT_MODEL and model.gesture == g
        assert model.info["dataset"].endswith("camera_data")  # trained on the camera data
    assert shipped_folder("ok", "krr") is None and shipped_folder("Circle") is None


def test_retraining_gives_the_shipped_checkpoints(tmp_path):
    folders = train_shipped(tmp_path / "ck")
    assert sorted(folders) == sorted(GESTURES)
    for g in GESTURES:
        new, old = read_npz(tmp_path / "ck" / g / DEFAULT_MODEL / "model.npz"), read_npz(SHIPPED_DIR / g / DEFAULT_MODEL / "model.npz")
        assert sorted(new) == sorted(old), g
        for key in old:  # equal here; the tolerance only forgives another CPU's last digits
            np.testing.assert_allclose(new[key], old[key], rtol=1e-7, atol=1e-10, err_msg=f"{g}: {key}")


@pytest.mark.parametrize("gesture,index", [("thumbs_up", 4), ("scissors", 7)])
def test_regenerating_a_camera_clip_gives_the_shipped_clip(gesture, index):
    shipped = next(c for c in open_camera_data().clips if c.name == f"{gesture}_{index:03d}")
    again = camera_clip(gesture, index)
    np.testing.assert_array_equal(again.mask, shipped.mask)
    np.testing.assert_allclose(again.keypoints[again.mask], shipped.keypoints[shipped.mask], atol=1e-5)
    np.testing.assert_allclose(again.extra["truth"], shipped.extra["truth"], atol=1e-6)


def test_the_camera_data_is_the_pose_networks_view_of_every_gesture():
    ds = open_camera_data()
    assert ds.root.resolve() == CAMERA_DATA.resolve()
    assert ds.labels == list(GESTURES) and all(len(ds.by_label(g)) == 9 for g in GESTURES)
    hands = {c.provenance["appearance"]["hand"] for c in ds.clips}
    assert hands == {"left", "right"}
    assert np.mean([c.mask.mean() for c in ds.clips]) > 0.9  # the hand is found in most frames
    for c in ds.clips:
        assert c.mask.mean() > 0.4 and c.extra["truth"].shape == c.keypoints.shape


def test_rollout_from_any_folder_uses_the_shipped_checkpoint_and_says_so(tmp_path, capsys, monkeypatch):
    from smashg_torch import rollout
    from smashg_torch.data.dataset import load_dataset

    monkeypatch.chdir(tmp_path)  # no checkpoints/ here, no data/builtin
    code, _, err = run_main(rollout.main, ["--gesture", "ok", "--n", "2", "--steps", "40", "--no-plot", "--out", tmp_path / "r"], capsys)
    assert code == 0, err
    assert note(DEFAULT_MODEL, ["ok"]) in err and err.count("shipped") == 1
    out = load_dataset(tmp_path / "r" / "trajectories")
    assert len(out.clips) == 2
    code, _, err = run_main(rollout.main, ["--gesture", "ok", "--checkpoints", tmp_path / "mine", "--no-plot",
                                           "--out", tmp_path / "r2"], capsys)
    assert code == 2 and "train it first" in err  # a folder the user named is never replaced


def test_live_uses_the_shipped_models_when_none_are_trained(tmp_path, monkeypatch, capsys):
    from smashg_torch.analysis.live import load_gesture_models

    monkeypatch.chdir(tmp_path)
    models = load_gesture_models("checkpoints")
    assert sorted(models) == sorted(GESTURES)
    assert "shipped" in capsys.readouterr().err
