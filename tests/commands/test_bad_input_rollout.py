"""Out-of-range inputs to rollout, compare and export: one 'error:' line, exit 2, nothing written, no hang."""
import signal
from pathlib import Path

import numpy as np
import pytest
from conftest import run_main

from smashg_torch import compare as compare_cmd
from smashg_torch import export as export_cmd
from smashg_torch import rollout as rollout_cmd
from smashg_torch.data import Clip, Dataset, load_dataset, save_dataset
from smashg_torch.dynamics.fitting import fit_models

MAINS = {"rollout": rollout_cmd.main, "compare": compare_cmd.main, "export": export_cmd.main}


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """A small 4-D state dataset with a krr model for 'ok' (as in conftest's small_krr state data)."""
    base = tmp_path_factory.mktemp("bad_input")
    rng = np.random.default_rng(0)
    clips = [Clip(f"ok{i}", "ok", np.ones(20, bool), states=np.cumsum(0.3 * rng.normal(size=(20, 4)), axis=0),
                  handedness="unknown") for i in range(3)]
    save_dataset(Dataset(clips, ["ok"]), base / "states")
    fit_models(load_dataset(base / "states"), ["ok"], "krr", spec=None)["ok"].save(base / "ckpt" / "ok" / "krr")
    (base / "file.txt").write_text("not a folder\n")
    (base / "a_folder").mkdir()
    return base


def base_argv(command, env, out):
    if command == "export":
        return ["--gesture", "ok", "--checkpoints", env / "ckpt"]
    argv = ["--gesture", "ok", "--checkpoints", env / "ckpt", "--data", env / "states", "--out", out]
    if command == "compare":
        argv += ["--deltas", "1,2", "--horizon", "6", "--n", "1", "--solvers", "euler"]
    return argv + ["--no-plot"] if command == "rollout" else argv


BAD = [
    ("rollout", ["--delta", "1e308"], "delta must be <= 1000, got 1e+308"),
    ("rollout", ["--delta", "1000", "--steps", "10000"], "delta x steps must be <= 1e+06"),
    ("rollout", ["--steps", "1000000000"], "steps must be <= 100000 (raise the limit with --max-steps), got 1000000000"),
    ("rollout", ["--steps", "11", "--max-steps", "10"], "steps must be <= 10 (raise the limit with --max-steps), got 11"),
    ("rollout", ["--max-steps", "0"], "max-steps must be >= 1, got 0"),
    ("rollout", ["--seed", "-1"], "seed must be an integer in 0 .. 4294967295, got -1"),
    ("rollout", ["--solver", "dopri5", "--rtol", "1e-300", "--atol", "1e-300"], "rtol must be >= 1e-12, got 1e-300"),
    ("rollout", ["--solver", "dopri5", "--atol", "1e-300"], "atol must be >= 1e-12, got 1e-300"),
    ("rollout", ["--n", "1000000000"], "n must be <= 100000, got 1000000000"),
    ("rollout", ["--n", "100000", "--steps", "100000"], "n x (steps + 1) x D"),
    ("compare", ["--deltas", "1e-9"], "delta 1e-09 gives 6e+09 steps over the horizon 6, more than 100000 (raise the limit with --max-steps)"),
    ("compare", ["--horizon", "1000000000"], "horizon must be <= 1e+06, got 1e+09"),
    ("compare", ["--seed", "-1"], "seed must be an integer in 0 .. 4294967295, got -1"),
    ("compare", ["--n", "1000000000"], "n must be <= 100000, got 1000000000"),
    ("compare", ["--ref-rtol", "1e-300"], "ref-rtol must be >= 1e-12, got 1e-300"),
    ("export", ["--rollout-steps", "1000000000"], "rollout-steps must be <= 1000, got 1000000000"),
    ("export", ["--out", "{base}/a_folder"], "{base}/a_folder: is a folder; give the name of the ONNX file to write"),
    ("export", ["--out", "{base}/file.txt/x.onnx"], "cannot write {base}/file.txt/x.onnx: {base}/file.txt is not a folder"),
    ("export", ["--delta", "-1"], "delta must be positive, got -1"),
    ("export", ["--rollout-steps", "3", "--delta", "1e308"], "delta must be <= 1000, got 1e+308"),
]


def snapshot(*roots):
    return {p for r in roots for p in Path(r).rglob("*")}


def _too_slow(signum, frame):
    raise TimeoutError("the command did not refuse the input at the door")


@pytest.mark.parametrize("command,extra,message", BAD, ids=[f"{c}:{' '.join(e)}" for c, e, _ in BAD])
def test_out_of_range_input_is_one_line_exit_2_and_writes_nothing(env, tmp_path, capsys, monkeypatch, command, extra, message):
    monkeypatch.chdir(tmp_path)  # a default output folder would land here
    out = tmp_path / "runs" / "out"
    argv = base_argv(command, env, out) + [a.format(base=env) for a in extra]
    before = snapshot(env)
    old = signal.signal(signal.SIGALRM, _too_slow)
    signal.alarm(60)
    try:
        code, _, err = run_main(MAINS[command], argv, capsys)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert code == 2, err
    assert message.format(base=env) in err and "Traceback" not in err
    assert err.startswith("error: ") and err.strip().count("\n") == 0
    assert list(tmp_path.iterdir()) == []
    assert snapshot(env) == before


def test_limits_are_in_the_help(capsys):
    for main, words in ((rollout_cmd.main, ["100000", "--max-steps", "1e-12", "1000"]),
                        (compare_cmd.main, ["100000", "--max-steps", "1e+06"]),
                        (export_cmd.main, ["1000"])):
        code, out, _ = run_main(main, ["--help"], capsys)
        assert code == 0
        for w in words:
            assert w in out, (main.__module__, w)
