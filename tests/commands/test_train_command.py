"""python -m smashg_torch.train: end to end on small data, what it prints, and its bad-input messages."""
import json

import numpy as np
import pytest
from conftest import run_module

from smashg_torch import train
from smashg_torch.config import compose
from smashg_torch.data import Clip, Dataset, save_dataset


@pytest.fixture
def small_data(small_builtin):
    return small_builtin


def test_train_one_gesture_writes_a_checkpoint(small_data, tmp_path):
    r = run_module(["smashg_torch.train", "model=krr", "gesture=OK", f"data.path={small_data}", "data.holdout=1"], tmp_path)
    assert r.returncode == 0, r.stderr
    folder = tmp_path / "checkpoints" / "ok" / "krr"
    meta = json.loads((folder / "model.json").read_text())
    assert meta["gesture"] == "ok" and meta["dim"] == 63 and meta["params"]["gamma"] == 0.01
    assert len(meta["info"]["train_clips"]) == 3 and meta["info"]["holdout"] == ["ok_003"]
    assert "gesture: OK" in (folder / "config.yaml").read_text()
    assert not (tmp_path / "checkpoints" / "paper").exists()


CASES = [
    (["gesture=wave"], "unknown gesture 'wave'"),
    (["data.path=nowhere", "data.generate=false"], "nowhere: dataset not found"),
    (["model=krr", "model.params.alpha=-1"], "alpha must be positive"),
    (["features.rotation=quaternion"], "unknown rotation 'quaternion'"),
    (["data.holdout=4"], "cannot hold out 4"),
    (["model=bogus"], "unknown model 'bogus'; available: "),
    (["trainer.nonsense=1"], "nonsense"),
]


@pytest.mark.parametrize("args,message", [CASES[0], CASES[5]])
def test_train_bad_input_is_one_clear_line_from_the_shell(small_data, tmp_path, args, message):
    r = run_module(["smashg_torch.train", f"data.path={small_data}", *args], tmp_path)
    assert r.returncode == 2
    assert message in r.stderr and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0
    assert not (tmp_path / "checkpoints").exists()


@pytest.mark.parametrize("args,message", CASES)
def test_train_bad_input_is_one_clear_line(small_data, tmp_path, monkeypatch, capsys, args, message):
    """The same checks in this process (the shell's exit path is the one above)."""
    from conftest import run_main
    from test_bad_input_train import in_process

    monkeypatch.chdir(tmp_path)
    code, _, err = run_main(in_process("train", train), [f"data.path={small_data}", *args], capsys)
    assert code == 2 and message in err and "Traceback" not in err
    assert err.strip().count("\n") == 0
    assert not (tmp_path / "checkpoints").exists()


def test_train_on_generic_state_trajectories(tmp_path):
    rng = np.random.default_rng(0)
    clips = []
    for label in ("a", "b"):
        for i in range(3):
            y = np.cumsum(rng.normal(size=(20, 4)), axis=0) * (1 if label == "a" else -1)
            clips.append(Clip(f"{label}{i}", label, np.ones(20, bool), states=y, handedness="unknown"))
    save_dataset(Dataset(clips, ["a", "b"]), tmp_path / "states")
    r = run_module(["smashg_torch.train", "model=krr", "gesture=all", "pooled=true", f"data.path={tmp_path / 'states'}", "data.generate=false"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["a", "all", "b"]
    meta = json.loads((tmp_path / "checkpoints" / "all" / "krr" / "model.json").read_text())
    assert meta["dim"] == 4 and meta["feature_spec"] is None


def test_train_prints_each_model_and_the_held_out_errors(tmp_path, capsys):
    rng = np.random.default_rng(0)
    clips = [Clip(f"{label}{i}", label, np.ones(15, bool), states=np.cumsum(0.3 * rng.normal(size=(15, 3)), axis=0),
                  handedness="unknown") for label in ("CShape", "BendedLine") for i in range(3)]
    data = save_dataset(Dataset(clips, ["CShape", "BendedLine"]), tmp_path / "d")
    cfg = compose("train", ["model=krr", f"data.path={data}", "data.generate=false", "data.holdout=1", f"checkpoint_dir={tmp_path / 'ck'}",
                            "model.params.gamma=0.1", "gesture=cshape"])
    out = train.run(cfg)
    assert list(out) == ["CShape"] and out["CShape"] == tmp_path / "ck" / "CShape" / "krr"
    assert "CShape" in capsys.readouterr().out
