"""The ik command: POSES written from a clip file or a dataset folder's clip, exactly at --out,
and bad input (one ``error:`` line, exit 2, nothing written), a malicious MANO file included."""
import re
import sys
from pathlib import Path

import pytest

from smashg_torch.data.dataset import Dataset, save_dataset
from smashg_torch.hand_model.poses import load_poses
from smashg_torch.ik import main

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "hand_model"))
from test_ik import clip_file, hand  # noqa: E402,F401  (fixtures)
from test_mano import PAYLOADS, _write_evil  # noqa: E402


def test_cli_writes_poses(tmp_path, clip_file, capsys):
    path, clip = clip_file
    out = tmp_path / "out" / "POSES.npz"
    assert main([str(path), "--out", str(out), "--iters", "6"]) == 0
    poses = load_poses(out)
    assert poses["hand_pose"].shape == (30, 45) and not poses["mask"][7]
    assert poses["meta"]["source"] == str(path) and poses["meta"]["settings"]["iters"] == 6
    assert "1 frames" not in capsys.readouterr().out
    # a dataset folder with --clip
    root = save_dataset(Dataset(clips=[clip], labels=["ok"]), tmp_path / "ds")
    assert main([str(root), "--clip", "ok_000", "--out", str(tmp_path / "p2.npz"), "--iters", "3"]) == 0
    assert (tmp_path / "p2.npz").is_file()


def test_out_without_npz_suffix_is_written_exactly_there(tmp_path, clip_file, capsys):
    path, _ = clip_file
    out = tmp_path / "o" / "poses"
    out.parent.mkdir()
    out.write_bytes(b"old")  # an existing file of that name is replaced by the result
    assert main([str(path), "--out", str(out), "--iters", "3"]) == 0
    assert load_poses(out)["hand_pose"].shape == (30, 45)
    assert [p.name for p in out.parent.iterdir()] == ["poses"]  # no poses.npz, no temporary file
    assert str(out) in capsys.readouterr().out


@pytest.mark.parametrize(
    "extra, message",
    [
        ([], "clip file not found"),
        (["--hand", "smplx"], "unknown hand model 'smplx'"),
        (["--hand", "mano"], "needs --mano-dir"),
        (["--hand", "mano", "--mano-dir", "MANODIR"], "MANO_LEFT.pkl: not a readable MANO model file"),
        (["--clip", "x"], "--clip is only for a dataset folder"),
        (["--iters", "-1"], "--iters must be >= 0"),
    ],
)
def test_cli_bad_inputs_exit_2_and_write_nothing(tmp_path, clip_file, capsys, extra, message):
    path, _ = clip_file
    mano = tmp_path / "mano"
    mano.mkdir()
    (mano / "MANO_LEFT.pkl").write_bytes(b"garbage")
    source = tmp_path / "missing.npz" if message == "clip file not found" else path
    out = tmp_path / "o" / "POSES.npz"
    args = [str(source), "--out", str(out)] + [str(mano) if a == "MANODIR" else a for a in extra]
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0]
    assert not out.exists() and not out.parent.exists()


def test_cli_dataset_folder_errors(tmp_path, clip_file, capsys):
    _, clip = clip_file
    root = save_dataset(Dataset(clips=[clip], labels=["ok"]), tmp_path / "ds")
    for args, message in (([], "needs --clip NAME (one of ok_000)"), (["--clip", "nope"], "no clip named 'nope'")):
        with pytest.raises(SystemExit) as exc:
            main([str(root), "--out", str(tmp_path / "P.npz")] + args)
        assert exc.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "P.npz").exists()


@pytest.mark.parametrize("kind", PAYLOADS)
def test_ik_command_with_malicious_mano_exits_2(tmp_path, clip_file, capsys, kind):  # noqa: F811
    marker = tmp_path / "PWNED"
    path, refused = _write_evil(tmp_path / "mano", kind, marker)
    out = tmp_path / "o" / "POSES.npz"
    with pytest.raises(SystemExit) as exc:
        main([str(clip_file[0]), "--out", str(out), "--hand", "mano", "--mano-dir", str(path.parent)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and re.search(f"refusing .*{refused}", err[0]), err
    assert not marker.exists() and not out.exists()


def test_cli_refuses_a_poses_file_as_input(tmp_path, clip_file, capsys):
    path, _ = clip_file
    poses = tmp_path / "P.npz"
    assert main([str(path), "--out", str(poses), "--iters", "2"]) == 0
    with pytest.raises(SystemExit) as exc:
        main([str(poses), "--out", str(tmp_path / "again.npz")])
    assert exc.value.code == 2 and "is a POSES file" in capsys.readouterr().err
    assert not (tmp_path / "again.npz").exists()
