"""The compare command: its table, csv, json and plots, the same numbers as the library, bad input."""
import csv
import json
import os
import subprocess
import sys

from conftest import ROOT
from conftest import run_main as run_in_process
import pytest

from smashg_torch import compare as compare_cmd
from smashg_torch.analysis.solver_comparison import COLUMNS, compare_solvers
from smashg_torch.dynamics import load_model
from smashg_torch.synthesis.setup import load_setup, start_states


@pytest.fixture(scope="module")
def env(small_krr):
    """``small_krr``: hand data with a krr model for 'ok', a mismatched checkpoint, state data with its model."""
    return small_krr


def run_main(argv, capsys):
    return run_in_process(compare_cmd.main, ["--model", "krr", *argv], capsys)  # krr checkpoints here; a later --model wins


def test_compare_command_writes_table_csv_json_and_plots(env, tmp_path):
    out = tmp_path / "cmp"
    args = ["--gesture", "ok", "--deltas", "1,0.5", "--solvers", "euler,rk4", "--horizon", "6", "--n", "2",
            "--checkpoints", env / "ckpt", "--data", env / "hand", "--out", out]
    r = subprocess.run([sys.executable, "-m", "smashg_torch.compare", "--model", "krr", *map(str, args)], cwd=tmp_path, capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=120)
    assert r.returncode == 0, r.stderr
    with open(out / "compare.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(x["solver"], float(x["delta"]), int(x["steps"])) for x in rows] == [("euler", 0.5, 12), ("euler", 1.0, 6), ("rk4", 0.5, 12), ("rk4", 1.0, 6)]
    assert list(rows[0]) == COLUMNS and all(x["diverged"] == "false" and x["n"] == "2" for x in rows)
    md = (out / "compare.md").read_text()
    table = [line for line in md.splitlines() if line.startswith("|")]
    assert len(table) == 2 + 4 and table[0].startswith("| solver | delta | steps | jitter |")
    assert table[2].startswith("| euler | 0.5 | 12 |") and table[5].startswith("| rk4 | 1 | 6 |")
    assert "\n".join(table) in r.stdout and "reference: dopri5 rtol 1e-09, atol 1e-11" in r.stdout
    # progress on stderr, as it goes: the reference solve, then each of the four runs
    progress = [line for line in r.stderr.splitlines() if line.startswith("compare: ")]
    assert progress[0].startswith("compare: reference: dopri5") and progress[1].startswith("compare: reference: done in")
    assert [line.split(" ...")[0] for line in progress[2:]] == [
        "compare: [1/4] euler, delta 0.5 (12 steps)", "compare: [2/4] euler, delta 1 (6 steps)",
        "compare: [3/4] rk4, delta 0.5 (12 steps)", "compare: [4/4] rk4, delta 1 (6 steps)"]
    cfg = json.loads((out / "compare.json").read_text())
    assert cfg["deltas"] == [0.5, 1.0] and cfg["solvers"] == ["euler", "rk4"] and cfg["horizon"] == 6 and len(cfg["rows"]) == 4
    for s in ("euler", "rk4"):
        assert (out / f"speeds_{s}.png").stat().st_size > 1000
    # the numbers are those of compare_solvers on the same starts
    setup = load_setup("ok", "krr", str(env / "ckpt"), str(env / "hand"))
    direct = compare_solvers(load_model(env / "ckpt" / "ok" / "krr"), start_states(setup, 2, 0.1, 0), [0.5, 1.0], ["euler", "rk4"], 6.0)
    for row, d in zip(rows, direct):
        assert float(row["deviation"]) == pytest.approx(d["deviation"], rel=1e-5)
        assert float(row["jitter"]) == pytest.approx(d["jitter"], rel=1e-5)


def test_compare_on_state_data(env, tmp_path, capsys):
    code, out, err = run_main(["--gesture", "ok", "--deltas", "1,2", "--solvers", "midpoint", "--horizon", "4", "--n", "1",
                               "--checkpoints", env / "ckpt_state", "--data", env / "states", "--out", tmp_path / "c"], capsys)
    assert code == 0, err
    assert "| midpoint | 2 | 2 |" in out and (tmp_path / "c" / "speeds_midpoint.png").is_file()


BAD = [
    (["--model", "nosuch"], "unknown model 'nosuch'; available: "),
    (["--solvers", "euler,rk45"], "unknown solver 'rk45'; choose one of euler, midpoint, rk4, dopri5"),
    (["--gesture", "wave"], "unknown gesture 'wave'"),
    (["--deltas", "0.5,0"], "delta must be positive, got 0"),
    (["--deltas", "0.5,-1"], "delta must be positive, got -1"),
    (["--deltas", "0.5,fast"], "--deltas: not a comma-separated list of numbers"),
    (["--deltas", "0.7"], "delta 0.7 does not divide the horizon 6"),
    (["--horizon", "0"], "horizon must be positive, got 0"),
    (["--n", "0"], "n must be >= 1, got 0"),
    (["--checkpoints", "{base}/nowhere"], "no trained 'krr' model for gesture 'ok' in {base}/nowhere/ok/krr; train it first"),
    (["--checkpoints", "{base}/ckpt_6d"], "gives 66 hand features but the model has dimension 63"),
    (["--checkpoints", "{base}/ckpt_state"], "was trained on 4-D state trajectories, but {base}/hand holds hand keypoints"),
    (["--data", "{base}/states"], "was trained on hand features, but {base}/states holds 4-D state trajectories"),
]


@pytest.mark.parametrize("extra,message", BAD, ids=[m[:30] for _, m in BAD])
def test_bad_input_is_one_clear_line_and_leaves_no_output(env, tmp_path, capsys, extra, message):
    argv = ["--gesture", "ok", "--deltas", "1,2", "--horizon", "6", "--n", "1", "--checkpoints", env / "ckpt", "--data", env / "hand",
            "--out", tmp_path / "runs" / "out"]
    argv += [a.format(base=env) for a in extra]
    code, _, err = run_main(argv, capsys)
    assert code == 2
    assert message.format(base=env) in err and "Traceback" not in err
    assert err.startswith("error: ") and err.strip().count("\n") == 0
    assert not (tmp_path / "runs").exists()
