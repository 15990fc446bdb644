"""python -m smashg_torch.live: bad sources and models are one error line; a run prints frames and a summary."""
import numpy as np
import pytest

from conftest import run_main
from smashg_torch.live import main


def _one_error(code, out, err):
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def test_a_missing_file_is_one_error_line(tmp_path, capsys):
    line = _one_error(*run_main(main, ["--model", "krr", "--source", tmp_path / "none.mp4", "--models", tmp_path], capsys))
    assert "no such file" in line


def test_a_camera_that_cannot_be_opened_is_one_error_line(tmp_path, capsys):
    line = _one_error(*run_main(main, ["--model", "krr", "--source", "97", "--models", tmp_path], capsys))
    assert "camera 97: cannot open it" in line


def test_a_file_that_is_not_a_video_is_one_error_line(tmp_path, capsys):
    junk = tmp_path / "junk.mp4"
    junk.write_text("nope")
    line = _one_error(*run_main(main, ["--model", "krr", "--source", junk, "--models", tmp_path], capsys))
    assert "cannot read it as a video" in line


def test_missing_models_are_one_error_line(tmp_path, capsys):
    from support.videos import write_video

    video = write_video(tmp_path / "v.avi", [np.zeros((32, 32, 3), np.uint8)] * 3, fourcc="MJPG")
    line = _one_error(*run_main(main, ["--model", "krr", "--source", video, "--models", tmp_path / "ck"], capsys))
    assert "train" in line


def test_bad_options_are_one_error_line(tmp_path, capsys):
    _one_error(*run_main(main, ["--model", "krr", "--source", "0", "--backend", "nope"], capsys))
    _one_error(*run_main(main, ["--model", "krr", "--source", tmp_path / "x.mp4", "--window", "abc"], capsys))


def test_help_explains_dropping_and_the_decision(capsys):
    code, out, _ = run_main(main, ["--help"], capsys)
    assert code == 0
    assert "dropped" in out and "--realtime" in out and "camera index" in out and "confidence" in out


@pytest.mark.filterwarnings("ignore")
def test_a_run_on_a_video_without_a_hand_prints_every_frame_and_the_summary(tmp_path, capsys, small_krr):
    from support.videos import write_video

    video = write_video(tmp_path / "v.avi", [np.full((64, 64, 3), 120, np.uint8)] * 6, fps=15.0, fourcc="MJPG")
    code, out, err = run_main(main, ["--model", "krr", "--source", video, "--models", _two_models(small_krr, tmp_path / "ck"), "--threads", "1"], capsys)
    assert code in (0, None), err
    frames = [line for line in out.splitlines() if line.startswith("frame ")]
    assert len(frames) == 6 and all("latency" in f and "no hand" in f for f in frames)
    assert "decision: none" in out and "6 frames processed, 6 read, 0 dropped" in out


def _two_models(small_krr, folder):
    from smashg_torch.dynamics import load_model

    for g in ("ok", "paper"):  # two gestures' checkpoints (the same model twice is enough here)
        load_model(small_krr / "ckpt" / "ok" / "krr").save(folder / g / "krr")
    return folder


@pytest.mark.filterwarnings("ignore")
def test_a_run_through_the_pose_server_finds_the_hand(tmp_path, capsys, small_krr):
    import cv2

    from conftest import FIXTURES
    from smashg_torch.pose.server import ServerThread
    from support.videos import moving_photo_frames, write_video

    video = write_video(tmp_path / "v.mp4", moving_photo_frames(cv2.imread(str(FIXTURES / "handSrc.jpg")), 8), fps=15.0)
    models = _two_models(small_krr, tmp_path / "ck")
    with ServerThread(workers=1, threads=1, read_timeout=1.5) as srv:
        code, out, err = run_main(main, ["--model", "krr", "--source", video, "--models", models, "--backend", "remote", "--server", srv.server], capsys)
    assert code in (0, None), err
    frames = [line for line in out.splitlines() if line.startswith("frame ")]
    assert len(frames) == 8
    assert sum("no hand" not in f for f in frames) >= 6  # the server's estimator finds the photo's hand
    assert "8 frames processed, 8 read, 0 dropped" in out


def test_remote_without_a_server_is_one_error_line(tmp_path, capsys, small_krr):
    from support.videos import write_video

    video = write_video(tmp_path / "v.avi", [np.zeros((32, 32, 3), np.uint8)] * 3, fourcc="MJPG")
    line = _one_error(*run_main(main, ["--model", "krr", "--source", video, "--models", _two_models(small_krr, tmp_path / "ck"), "--backend", "remote"], capsys))
    assert "--server" in line


def test_a_bad_adapter_is_one_error_line_and_a_good_one_runs(tmp_path, capsys, small_krr):
    from support.videos import write_video

    from smashg_torch.pose.adapter import SkeletonAdapter

    video = write_video(tmp_path / "v.avi", [np.full((64, 64, 3), 120, np.uint8)] * 3, fps=15.0, fourcc="MJPG")
    models = _two_models(small_krr, tmp_path / "ck")
    line = _one_error(*run_main(main, ["--model", "krr", "--source", video, "--models", models, "--adapter", tmp_path / "none.npz"], capsys))
    assert "none.npz" in line and "skeleton adapter" in line
    adapter = SkeletonAdapter.identity().save(tmp_path / "a.npz")
    code, out, err = run_main(main, ["--model", "krr", "--source", video, "--models", models, "--adapter", adapter, "--threads", "1", "--quiet"], capsys)
    assert code in (0, None), err
    assert "3 frames processed" in out
