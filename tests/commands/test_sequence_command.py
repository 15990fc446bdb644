"""The sequence command: its output format (dataset, per-frame segments, switches, video, strip), its checks, bad input."""
import json

import numpy as np
import pytest
from conftest import run_main
from support.gesture_models import six_gestures

from smashg_torch import sequence as sequence_cmd
from smashg_torch.data import load_dataset


@pytest.fixture(scope="module")
def six(tmp_path_factory):
    base = tmp_path_factory.mktemp("six_cmd")
    six_gestures(base)
    return base


def run(argv, capsys):
    return run_main(sequence_cmd.main, ["--model", "krr", *argv], capsys)  # krr checkpoints here; a later --model wins


def test_the_output_is_a_dataset_with_segments_switches_a_video_and_a_strip(six, tmp_path, capsys):
    out = tmp_path / "seq"
    code, stdout, err = run(["--gestures", "scissors,paper,thumbs-up", "--solver", "rk4", "--delta", "1", "--steps", "8",
                             "--return-steps", "6", "--window", "3", "--n", "2", "--no-validity",
                             "--checkpoints", six / "ckpt", "--data", six / "hand", "--out", out], capsys)
    assert code == 0, err
    assert "scissors -> paper -> thumbs_up, switches at frames 8, 14, 22, 28" in stdout
    assert "segments recognised as their gesture" in stdout
    ds = load_dataset(out / "trajectories")
    assert [c.name for c in ds.clips] == ["seq_000", "seq_001"] and ds.labels == ["scissors+paper+thumbs_up"]
    clip = ds.clips[0]
    assert clip.keypoints.shape == (37, 21, 3) and clip.mask.all()
    assert clip.extra["segment"].tolist() == [0] * 8 + [-1] * 6 + [1] * 8 + [-1] * 6 + [2] * 9
    assert clip.extra["segment_label"][0] == "scissors" and clip.extra["segment_label"][-1] == "thumbs_up"
    assert clip.provenance["switches"] == [8, 14, 22, 28] and clip.provenance["command"] == "smashg_torch.sequence"
    config = json.loads((out / "sequence.json").read_text())
    assert config["gestures"] == ["scissors", "paper", "thumbs_up"] and config["files"]["video"] == "sequence.mp4"
    s = config["summary"]
    assert len(s["segments"]) == 6 and 0 <= s["segments_recognised"] <= 1
    assert np.shape(s["switch_steps"]) == (2, 4) and len(s["switch_limits"]) == 4
    assert (out / "sequence.mp4").stat().st_size > 1000 and (out / "sequence_strip.png").stat().st_size > 1000


def test_no_video_and_validity(six, tmp_path, capsys):
    out = tmp_path / "s"
    code, stdout, err = run(["--gestures", "ok,paper", "--steps", "10", "--return-steps", "10", "--no-video",
                             "--checkpoints", six / "ckpt", "--data", six / "hand", "--out", out], capsys)
    assert code == 0, err
    assert "hand validity: palm rigidity" in stdout
    assert sorted(p.name for p in out.iterdir()) == ["sequence.json", "trajectories"]
    v = json.loads((out / "sequence.json").read_text())["summary"]["validity"]
    assert v["synthesis"]["palm_mm"] >= 0 and v["real"]["n"] >= 1


@pytest.mark.parametrize("extra, message", [
    (["--gestures", "ok,rock"], "unknown gesture 'rock'"),
    (["--gestures", " , "], "--gestures: give a comma-separated list"),
    (["--gestures", "ok,paper", "--window", "12", "--steps", "10"], "window (12 frames) must not be longer than a phase"),
    (["--gestures", "ok,paper", "--return-steps", "-1"], "return-steps must be >= 0"),
    (["--gestures", "ok,paper", "--solver", "leapfrog"], "unknown solver 'leapfrog'"),
    (["--gestures", "ok", "--steps", "0"], "steps must be >= 1"),
    (["--gestures", "ok", "--n", "0"], "n must be >= 1"),
    (["--gestures", "ok", "--delta", "-1"], "delta must be positive"),
    (["--gestures", "ok", "--return-speed", "0"], "return-speed must be positive"),
    (["--gestures", "ok,paper", "--steps", "60000", "--max-steps", "100000"], "more than --max-steps"),
    (["--gestures", "ok", "--model", "nosuch"], "unknown model 'nosuch'"),
    (["--gestures", "ok,paper", "--model", "rff"], "no trained 'rff' model for gesture 'ok'"),
])
def test_bad_input_is_one_clear_line_and_leaves_no_output(six, tmp_path, capsys, extra, message):
    out = tmp_path / "bad"
    code, stdout, err = run(["--checkpoints", six / "ckpt", "--data", six / "hand", "--out", out, "--no-video", *extra], capsys)
    assert code == 2, (stdout, err)
    lines = [x for x in err.splitlines() if x.startswith("error:")]
    assert len(lines) == 1 and message in lines[0], err
    assert not out.exists()


def test_an_output_folder_of_something_else_is_not_replaced(six, tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep")
    code, _, err = run(["--gestures", "ok", "--no-video", "--checkpoints", six / "ckpt", "--data", six / "hand", "--out", out], capsys)
    assert code == 2 and "error:" in err
    assert (out / "notes.txt").read_text() == "keep"
