"""python -m smashg_torch.evaluate: the report it writes, and its bad-input messages."""
import json
from collections import Counter

import pytest
from conftest import run_python
from support.circles import state_dataset

from smashg_torch.data import load_dataset, save_dataset
from smashg_torch.data.synthetic import write_builtin_dataset

#: the top-level keys of metrics.json
KEYS = {"version", "dataset", "kind", "units", "labels", "model", "folds", "leave_one_out", "k", "recognition",
        "per_gesture", "overall", "clips", "fold_assignments", "timing", "machine", "validity", "state"}


def run(args, cwd):
    return run_python(args, cwd)


@pytest.fixture(scope="module")
def small_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data") / "builtin"
    write_builtin_dataset(root, n_clips=3, seed=5)
    return root


def test_command_writes_the_report(small_data, tmp_path):
    out = tmp_path / "report"
    r = run(["-m", "smashg_torch.evaluate", "model=krr", f"data.path={small_data}", "data.generate=false", "folds=2", "k=3", f"out={out}"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "| **all** | 18 |" in r.stdout and "recognition (lowest one-step error)" in r.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == KEYS and metrics["folds"] == 2 and not metrics["leave_one_out"] and metrics["k"] == 3
    assert Counter(n for f in metrics["fold_assignments"] for n in f["held_out"]) == Counter(
        f"{g}_{i:03d}" for g in metrics["labels"] for i in range(3))
    assert (out / "confusion.png").stat().st_size > 5000
    assert "| **all** |" in (out / "metrics.md").read_text() and "folds: 2" in (out / "config.yaml").read_text()
    rollouts = load_dataset(out / "rollouts")  # the scored rollouts, one per held-out clip, as hand clips
    assert rollouts.kind == "hand" and len(rollouts.clips) == 18 and rollouts.labels == metrics["labels"]
    folds = {r["name"]: r["fold"] for r in metrics["clips"]}
    assert {c.name: c.provenance["fold"] for c in rollouts.clips} == folds
    assert all(c.provenance["held_out_clip"] == c.name and c.provenance["model"] == "krr" for c in rollouts.clips)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]  # Hydra leaves nothing behind


@pytest.fixture(scope="module")
def one_clip_gesture(tmp_path_factory):
    ds = state_dataset()
    ds.clips = ds.clips[:4]  # a0 a1 a2 b0
    return save_dataset(ds, tmp_path_factory.mktemp("data") / "states")


@pytest.mark.parametrize("args,message", [
    (["model=nosuch"], "unknown model 'nosuch'; available: "),
    (["folds=1"], "folds must be an integer from 2 to 3"),
    (["DATA"], "gesture 'b' has 1 clip; cross-validation needs at least 2"),
])
def test_command_bad_input_is_one_clear_line(small_data, one_clip_gesture, tmp_path, monkeypatch, capsys, args, message):
    from conftest import run_main
    from test_bad_input_train import in_process

    from smashg_torch import evaluate

    data = one_clip_gesture if args == ["DATA"] else small_data
    args = [] if args == ["DATA"] else args
    argv = [f"data.path={data}", "data.generate=false", f"out={tmp_path / 'out'}", *args]
    if args == ["model=nosuch"]:  # this one from the shell
        r = run(["-m", "smashg_torch.evaluate", *argv], tmp_path)
        code, err = r.returncode, r.stderr
    else:
        monkeypatch.chdir(tmp_path)
        code, _, err = run_main(in_process("evaluate", evaluate), argv, capsys)
    assert code == 2, err
    assert message in err and "Traceback" not in err
    assert err.strip().count("\n") == 0
    assert list(tmp_path.iterdir()) == []
