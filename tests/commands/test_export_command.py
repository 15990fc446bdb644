"""The export command: the graph and its sidecar, float32 and rollout graphs, a failed check leaves nothing, bad input."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from conftest import ROOT
import pytest

from smashg_torch import export as export_cmd
from smashg_torch.data.synthetic import generate_dataset
from smashg_torch.dynamics.fitting import fit_models
from smashg_torch.dynamics.onnx import OnnxField


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    root = tmp_path_factory.mktemp("ckpt")
    model = fit_models(generate_dataset(n_clips=3, gestures=("ok",)), ["ok"], "krr")["ok"]
    model.save(root / "ok" / "krr")
    return root, model


def test_command_writes_the_graph_and_its_sidecar(checkpoints, capsys):
    root, model = checkpoints
    export_cmd.main(["--model", "krr", "--gesture", "OK", "--checkpoints", str(root)])
    folder = root / "ok" / "krr"
    assert "max |onnxruntime - torch|" in capsys.readouterr().out
    meta = json.loads((folder / "field.onnx.json").read_text())
    assert meta["format"] == "smashg-onnx" and meta["onnx"] == "field.onnx" and meta["kind"] == "field"
    assert (meta["dim"], meta["model"], meta["gesture"], meta["dtype"]) == (63, "krr", "ok", "float64")
    assert meta["input"] == {"name": "z", "shape": [None, 63]} and meta["params"]["gamma"] == 0.01
    assert meta["feature_spec"] == model.feature_spec
    mean, scale = np.array(meta["standardizer"]["mean"]), np.array(meta["standardizer"]["scale"])
    np.testing.assert_array_equal(mean, model.standardizer.mean)
    np.testing.assert_array_equal(scale, model.standardizer.scale)
    # a deployment: raw states -> standardise with the sidecar -> the graph -> the model's f
    x = model.standardizer.inverse(np.random.default_rng(3).normal(size=(4, 63)))
    z = (x - mean) / scale
    np.testing.assert_allclose(OnnxField(folder / "field.onnx").f(z), model.f(z), atol=1e-10, rtol=0)
    assert json.loads((folder / "model.json").read_text())["format"] == "smashg-dynamics"  # checkpoint untouched
    assert not [p for p in folder.iterdir() if p.name.startswith(".")]


def test_command_float32_rollout_and_out(checkpoints, tmp_path, capsys):
    root, _ = checkpoints
    export_cmd.main(["--model", "krr", "--gesture", "ok", "--checkpoints", str(root), "--float32"])
    assert json.loads((root / "ok" / "krr" / "field_float32.onnx.json").read_text())["dtype"] == "float32"
    out = tmp_path / "deploy" / "ok_rk4.onnx"
    export_cmd.main(["--model", "krr", "--gesture", "ok", "--checkpoints", str(root), "--out", str(out), "--rollout-steps", "5", "--solver", "rk4"])
    meta = json.loads(Path(f"{out}.json").read_text())
    assert meta["kind"] == "rollout" and meta["rollout"] == {"steps": 5, "delta": 1.0, "solver": "rk4"}
    assert meta["output"] == {"name": "trajectory", "shape": [None, 6, 63]}
    assert OnnxField(out).run(np.zeros((2, 63))).shape == (2, 6, 63)
    capsys.readouterr()


def run_cli(args, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "smashg_torch.export", "--model", "krr", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_a_graph_that_fails_its_check_is_not_left_behind(checkpoints, tmp_path, monkeypatch, capsys):
    root, _ = checkpoints
    out = tmp_path / "deploy" / "f.onnx"
    export_cmd.main(["--model", "krr", "--gesture", "ok", "--checkpoints", str(root), "--out", str(out)])
    good, good_side = out.read_bytes(), Path(f"{out}.json").read_bytes()
    capsys.readouterr()
    monkeypatch.setattr(OnnxField, "run", lambda self, z: np.full((len(z), 63), 1e3))  # the check fails
    with pytest.raises(SystemExit) as exc:
        export_cmd.main(["--model", "krr", "--gesture", "ok", "--checkpoints", str(root), "--out", str(out)])
    assert exc.value.code == 2 and "disagrees with torch" in capsys.readouterr().err
    # the earlier graph and its sidecar are as they were, and no staged file is left
    assert out.read_bytes() == good and Path(f"{out}.json").read_bytes() == good_side
    assert sorted(p.name for p in out.parent.iterdir()) == ["f.onnx", "f.onnx.json"]
    fresh = tmp_path / "new" / "g.onnx"
    with pytest.raises(SystemExit):
        export_cmd.main(["--model", "krr", "--gesture", "ok", "--checkpoints", str(root), "--out", str(fresh)])
    assert list(fresh.parent.iterdir()) == []  # a first export that fails leaves nothing


def test_missing_checkpoint_is_one_clear_line(tmp_path):
    r = run_cli(["--gesture", "ok", "--model", "rff"], tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0
    assert "no rff model for gesture 'ok'" in r.stderr and "python -m smashg_torch.train gesture=ok model=rff" in r.stderr
    assert not list(tmp_path.iterdir())


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("args,message", [
    (["--gesture", "ok", "--model", "kr"], "gp, krr, node, rff)"),
    (["--gesture", "ok", "--rollout-steps", "0"], "steps must be an integer >= 1"),
    (["--gesture", "ok", "--rollout-steps", "3", "--delta", "-1"], "delta must be positive"),
    (["--gesture", "ok", "--opset", "3"], "opset must be in 13..20, got 3"),
    (["--gesture", "ok", "--opset", "1"], "opset must be in 13..20, got 1"),
    (["--gesture", "ok", "--opset", "99"], "opset must be in 13..20"),
])
def test_command_bad_input(checkpoints, capsys, args, message):
    root, _ = checkpoints
    with pytest.raises(SystemExit) as e:
        export_cmd.main(["--model", "krr", *args, "--checkpoints", str(root)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert message in err and err.strip().count("\n") == 0
