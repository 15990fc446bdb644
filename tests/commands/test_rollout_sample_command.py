"""rollout --sample posterior: sampled trajectories through the command's files, reproducible by
--seed, and bad input of the option (one error line, exit 2, nothing written)."""
import json

import numpy as np
import pytest
import torch
from conftest import run_main

from smashg_torch import rollout as rollout_cmd
from smashg_torch.data import load_dataset
from smashg_torch.dynamics.fitting import fit_models


@pytest.fixture(scope="module")
def gp_states(small_krr):
    """``small_krr``'s 4-D state data with a GP for 'ok' beside its krr (``ckpt_state_gp/ok/{gp,krr}``)."""
    torch.set_num_threads(1)
    ds = load_dataset(small_krr / "states")
    folder = small_krr / "ckpt_state_gp"
    if not (folder / "ok" / "gp").exists():
        fit_models(ds, ["ok"], "gp", {"method": "exact", "epochs": 10}, spec=None)["ok"].save(folder / "ok" / "gp")
        fit_models(ds, ["ok"], "krr", spec=None)["ok"].save(folder / "ok" / "krr")
    return small_krr


def args(base, out, *extra):
    return ["--gesture", "ok", "--model", "gp", "--checkpoints", base / "ckpt_state_gp", "--data", base / "states",
            "--out", out, "--steps", 8, "--no-plot", *extra]


def test_posterior_samples_are_written_and_reproducible_by_seed(gp_states, tmp_path, capsys):
    outs = {}
    for name, extra in (("a", ("--seed", 3)), ("b", ("--seed", 3)), ("c", ("--seed", 4)), ("mean", ("--seed", 3))):
        sample = () if name == "mean" else ("--sample", "posterior")
        code, _, err = run_main(rollout_cmd.main, args(gp_states, tmp_path / name, *extra, *sample), capsys)
        assert code == 0, err
        outs[name] = np.stack([c.states for c in load_dataset(tmp_path / name / "trajectories").clips])
    np.testing.assert_array_equal(outs["a"], outs["b"])
    assert not np.allclose(outs["a"], outs["c"]) and not np.allclose(outs["a"], outs["mean"])
    config = json.loads((tmp_path / "a" / "rollout.json").read_text())
    assert config["sample"] == "posterior"
    clip = load_dataset(tmp_path / "a" / "trajectories").clips[0]
    assert clip.provenance["sample"] == "posterior"


@pytest.mark.parametrize("extra, model, message", [
    (("--sample", "bogus"), "gp", "invalid choice: 'bogus'"),
    (("--sample", "posterior", "--solver", "dopri5"), "gp", "needs a fixed-step solver"),
    (("--sample", "posterior"), "krr", "has no posterior to sample"),
])
def test_bad_sample_input_is_one_line_and_writes_nothing(gp_states, tmp_path, capsys, extra, model, message):
    argv = args(gp_states, tmp_path / "out", *extra)
    argv[argv.index("gp")] = model
    code, out, err = run_main(rollout_cmd.main, argv, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], err
    assert not (tmp_path / "out").exists()
