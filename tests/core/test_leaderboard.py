"""experiments/leaderboard.py: the cross-validated evaluation of several models, one table."""
import json
from importlib import util

from conftest import ROOT
from support.circles import state_dataset

from smashg_torch.data import save_dataset


def test_leaderboard_reports_unavailable_models_as_skipped(tmp_path):
    data = save_dataset(state_dataset(), tmp_path / "states")
    spec = util.spec_from_file_location("leaderboard", ROOT / "experiments" / "leaderboard.py")
    board = util.module_from_spec(spec)
    spec.loader.exec_module(board)
    code = board.main(["--models", "krr,nosuch", "--folds", "2", "--data", str(data), "--out", str(tmp_path / "lb"),
                       "model.params.gamma=0.1"])
    assert code == 0
    table = (tmp_path / "lb" / "leaderboard.md").read_text()
    assert "| krr | " in table and "| nosuch | skipped: unknown model 'nosuch'" in table
    entries = json.loads((tmp_path / "lb" / "leaderboard.json").read_text())
    assert entries[0]["status"] == "ok" and entries[0]["accuracy"] == 1.0
    assert (tmp_path / "lb" / "krr" / "metrics.json").is_file()
