"""A rollout run from settings: the files it writes, what it returns, the checks before any work."""
import json
import re

import numpy as np
import pytest

from smashg_torch.data import load_dataset
from smashg_torch.dynamics import load_model
from smashg_torch.errors import SmashgError
from smashg_torch.synthesis import rollout
from smashg_torch.synthesis.run import RolloutSettings, check_settings, default_out, run_rollouts, validity_line


def test_run_rollouts_writes_the_folder_and_returns_what_it_wrote(small_krr, tmp_path):
    out = tmp_path / "r"
    s = RolloutSettings("ok", model="krr", n=2, steps=4, delta=0.5, solver="euler", no_plot=True, checkpoints=str(small_krr / "ckpt_state"),
                        data=str(small_krr / "states"), out=str(out))
    result = run_rollouts(s, "the command line")
    assert result.out == out and not result.several and [r.gesture for r in result.runs] == ["ok"]
    run = result.runs[0]
    assert run.folder == out and len(run.trajectories.clips) == 2
    cfg = json.loads((out / "rollout.json").read_text())
    assert cfg["command"] == "the command line" and cfg["n"] == 2 and cfg["duration"] == 2.0 and cfg["files"]["plot"] is None
    assert cfg["n"] == run.config["n"] and cfg["start_clips"] == run.config["start_clips"]
    z = np.stack([c.extra["states_std"] for c in load_dataset(out / "trajectories").clips])
    model = load_model(small_krr / "ckpt_state" / "ok" / "krr")
    np.testing.assert_allclose(z, rollout(model, z[:, 0], steps=4, delta=0.5), atol=1e-10, rtol=0)
    # an output folder that is not an earlier one is refused before any work
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    with pytest.raises(SmashgError, match="refusing to replace it"):
        run_rollouts(RolloutSettings("ok", out=str(tmp_path / "mine"), data=str(tmp_path / "no_data")), "x")


def test_settings_are_checked_before_the_data_is_read(tmp_path):
    missing = str(tmp_path / "missing")
    for kw, message in [({"delta": 2000.0}, "delta must be <= 1000"), ({"delta": 1000.0, "steps": 10_000}, "delta x steps must be <= 1e+06"),
                        ({"clips": "a", "starts": "b.npz"}, "give --clips or --starts, not both"), ({"model": "nosuch"}, "unknown model")]:
        with pytest.raises(SmashgError, match=re.escape(message)):
            check_settings(RolloutSettings("ok", data=missing, **kw))
    assert str(default_out("ok+paper", "krr", "rk4", 0.5)) == "runs/rollout/ok+paper_krr_rk4_d0.5"


def test_validity_line():
    v = {"synthesis": {"palm_mm": 1.25, "bone_mm": 2.0, "consistency": 3e-9}, "real": {"palm_mm": 0.5}}
    assert validity_line(v) == ("hand validity: palm rigidity 1.2 mm (real 0.5 mm), bone-length change 2.0 mm, "
                                "encode/decode mismatch 3e-09")
