"""Labels, clip names and manifest entries cannot make smashg read or write outside their folder."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from smashg_torch.dynamics.checkpoints import train_gestures
from smashg_torch.data import Clip, Dataset, load_dataset, save_clip, save_dataset
from smashg_torch.errors import DatasetError, SmashgError
from smashg_torch.dynamics.store import folder as checkpoint_folder
from smashg_torch.paths import check_name, is_safe_name, resolve_inside

from conftest import run_main

ROOT = Path(__file__).resolve().parents[2]

BAD_NAMES = ["../../x", "..", ".", "a/b", "a\\b", "/abs/x", ".hidden", "", "a b", "x" * 129, "a\0b", "ok;rm"]
GOOD_NAMES = ["BendedLine", "Multi_Models_2", "thumbs_up", "lets_drink", "ok", "CShape", "heee", "ok_000",
              "BendedLine_3", "ok_syn_000", "paper_syn_012", "clip_part2_1", "a-b", "v1.2", "a+b", "x" * 128]


def clip(name="c_000", label="ok", T=6, seed=0):
    rng = np.random.default_rng(seed)
    return Clip(name, label, np.ones(T, bool), states=np.cumsum(rng.normal(size=(T, 2)), axis=0), handedness="unknown")


def files_under(path):
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


@pytest.fixture
def box(tmp_path):
    """A sandbox two levels deep, so that '../../x' from a dataset inside it would land in tmp_path."""
    inner = tmp_path / "a" / "b"
    inner.mkdir(parents=True)
    return inner


@pytest.mark.parametrize("name", GOOD_NAMES)
def test_real_labels_and_clip_names_are_safe(name):
    assert is_safe_name(name) and check_name(name, "label") == name


@pytest.mark.parametrize("name", BAD_NAMES + [None, 3])
def test_unsafe_names_are_refused_with_one_clear_error(name):
    assert not is_safe_name(name)
    with pytest.raises(DatasetError, match=r"^here: invalid label .*letters, digits"):
        check_name(name, "label", "here")


@pytest.mark.parametrize("name", ["../../x", "a/b", "ABSOLUTE", "..", ".hidden"])
def test_save_dataset_refuses_an_unsafe_clip_name(box, tmp_path, name):
    name = str(tmp_path / "abs_clip") if name == "ABSOLUTE" else name  # an absolute path, still inside tmp_path
    before = files_under(tmp_path)
    with pytest.raises(DatasetError, match=r"invalid clip name"):
        save_dataset(Dataset([clip(name)], ["ok"]), box / "d")
    assert files_under(tmp_path) == before  # nothing written, not even the temporary folder


@pytest.mark.parametrize("label", ["../../x", "a/b", "ABSOLUTE", ".."])
def test_save_dataset_refuses_an_unsafe_label(box, tmp_path, label):
    label = str(tmp_path / "abs_label") if label == "ABSOLUTE" else label
    before = files_under(tmp_path)
    with pytest.raises(DatasetError, match=r"invalid label"):
        save_dataset(Dataset([clip("c_000", label)], [label]), box / "d")
    assert files_under(tmp_path) == before


def test_valid_names_still_round_trip(tmp_path):
    clips = [clip(f"{g}_{i:03d}", g, seed=i) for g in ("BendedLine", "Multi_Models_2") for i in range(2)]
    clips.append(clip("thumbs_up_syn_000", "thumbs_up"))
    root = save_dataset(Dataset(clips, ["BendedLine", "Multi_Models_2", "thumbs_up"]), tmp_path / "d")
    ds = load_dataset(root)
    assert [(c.label, c.name) for c in ds.clips] == [(c.label, c.name) for c in clips]
    assert (root / "Multi_Models_2" / "Multi_Models_2_001.npz").is_file()


@pytest.fixture
def good(tmp_path):
    return save_dataset(Dataset([clip("ok_000"), clip("ok_001", seed=1)], ["ok"]), tmp_path / "good")


def tamper(root, **changes):
    manifest = json.loads((root / "dataset.json").read_text())
    for key, value in changes.items():
        if key == "file":
            manifest["clips"][0]["file"] = value
        else:
            manifest[key] = value
    (root / "dataset.json").write_text(json.dumps(manifest))


def test_load_dataset_refuses_an_unsafe_label_in_the_manifest(good):
    tamper(good, labels=["ok", "../../x"])
    with pytest.raises(DatasetError, match=r"dataset\.json: invalid label '\.\./\.\./x'"):
        load_dataset(good)


@pytest.mark.parametrize("name", ["../../x", "a/b", "/etc/passwd"])
def test_load_dataset_refuses_an_unsafe_clip_name_in_a_clip_file(good, name):
    save_clip(clip(name), good / "ok" / "ok_000.npz")  # a hand-made clip file whose meta names the clip badly
    with pytest.raises(DatasetError, match=r"ok_000\.npz: invalid clip name"):
        load_dataset(good)


@pytest.mark.parametrize("file", ["/etc/passwd", "../outside.npz", "ok/../../outside.npz", "", 7])
def test_load_dataset_refuses_a_manifest_file_outside_the_folder(good, file):
    save_clip(clip("outside"), good.parent / "outside.npz")  # a valid clip exists there: only the path is wrong
    tamper(good, file=file)
    with pytest.raises(DatasetError, match=r"dataset\.json: clip file .* must be a relative path inside the dataset folder"):
        load_dataset(good)


def test_load_dataset_refuses_a_symlink_out_of_the_folder(good):
    save_clip(clip("ok_000"), good.parent / "outside.npz")
    (good / "ok" / "ok_000.npz").unlink()
    (good / "ok" / "ok_000.npz").symlink_to(good.parent / "outside.npz")
    with pytest.raises(DatasetError, match=r"clip file 'ok/ok_000\.npz' points outside"):
        load_dataset(good)
    (good / "ok").rename(good / "ok_real")  # a linked label folder pointing out is refused too
    (good / "ok").symlink_to(good.parent / "elsewhere", target_is_directory=True)
    (good.parent / "elsewhere").mkdir()
    save_clip(clip("ok_000"), good.parent / "elsewhere" / "ok_000.npz")
    with pytest.raises(DatasetError, match=r"points outside"):
        load_dataset(good)


def test_a_symlink_inside_the_folder_is_fine(good):
    (good / "ok" / "ok_001.npz").rename(good / "store.npz")
    (good / "ok" / "ok_001.npz").symlink_to(good / "store.npz")
    assert [c.name for c in load_dataset(good).clips] == ["ok_000", "ok_001"]


def test_checkpoint_folder_stays_inside_checkpoint_dir(tmp_path):
    assert checkpoint_folder(tmp_path / "ck", "thumbs_up", "krr") == tmp_path / "ck" / "thumbs_up" / "krr"
    for gesture, model in [("../../x", "krr"), ("ok", "../x"), ("/etc", "krr"), ("ok", "")]:
        with pytest.raises(SmashgError, match="invalid"):
            checkpoint_folder(tmp_path / "ck", gesture, model)
    (tmp_path / "ck").mkdir()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "ck" / "ok").symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    with pytest.raises(SmashgError, match="points outside"):
        checkpoint_folder(tmp_path / "ck", "ok", "krr")
    with pytest.raises(DatasetError, match="points outside"):
        resolve_inside(tmp_path / "ck" / ".." / "x", tmp_path / "ck", "x")


def run_train(args, tmp_path, monkeypatch, capsys):
    """``python -m smashg_torch.train ARGS`` in-process: the same precheck, composition and error handling."""
    from smashg_torch.cli import user_errors
    from smashg_torch.config import compose, precheck

    monkeypatch.chdir(tmp_path)

    def main(argv):
        precheck("train", argv)
        user_errors(train_gestures)(compose("train", argv))

    return run_main(main, args, capsys)


@pytest.mark.parametrize("how", ["label", "file"])
def test_train_on_a_tampered_dataset_is_one_error_line_and_writes_nothing(box, tmp_path, monkeypatch, capsys, how):
    data = save_dataset(Dataset([clip(f"ok_{i:03d}", seed=i) for i in range(3)], ["ok"]), box / "d")
    if how == "label":  # a label '../../x' would put the checkpoint at box/x/krr, outside checkpoint_dir
        (data / "ok").rename(data / "x")
        manifest = json.loads((data / "dataset.json").read_text())
        manifest["labels"] = ["../../x"]
        manifest["clips"] = [dict(e, file=e["file"].replace("ok/", "x/"), label="../../x") for e in manifest["clips"]]
        (data / "dataset.json").write_text(json.dumps(manifest))
    else:
        tamper(data, file="../outside.npz")
    ck = box / "ck"
    before = files_under(tmp_path)
    code, out, err = run_train(["gesture=all", f"data.path={data}", "data.generate=false", f"checkpoint_dir={ck}"],
                               tmp_path, monkeypatch, capsys)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: ") and "dataset.json" in lines[0], err
    assert "invalid label" in lines[0] if how == "label" else "relative path inside" in lines[0]
    assert files_under(tmp_path) == before and not ck.exists()


def test_train_command_on_a_tampered_dataset_exits_2(box, tmp_path):
    """The real command line (a subprocess): one 'error:' line, exit 2, no checkpoint anywhere."""
    data = save_dataset(Dataset([clip(f"ok_{i:03d}", seed=i) for i in range(3)], ["ok"]), box / "d")
    tamper(data, labels=["../../x"])
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "smashg_torch.train", "gesture=all", f"data.path={data}",
                        "data.generate=false", f"checkpoint_dir={box / 'ck'}"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: ") and "invalid label" in lines[0], r.stderr
    assert not (box / "ck").exists() and not (box.parent / "x").exists() and not (tmp_path / "x").exists()


def test_train_refuses_an_unsafe_model_name(tmp_path, capsys):
    from smashg_torch.config import compose

    data = save_dataset(Dataset([clip(f"ok_{i:03d}", seed=i) for i in range(3)], ["ok"]), tmp_path / "d")
    cfg = compose("train", [f"data.path={data}", "data.generate=false", f"checkpoint_dir={tmp_path / 'ck'}",
                            "gesture=ok", "model.name=../../evil"])
    with pytest.raises(SmashgError, match=r"invalid model name '\.\./\.\./evil'"):
        train_gestures(cfg)
    assert not (tmp_path / "ck").exists() and not (tmp_path / "evil").exists()
    capsys.readouterr()
