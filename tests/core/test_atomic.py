"""Interrupts and overwrites lose or mix no data: checkpoint folders are written whole and
record their training run; a mix of runs is refused."""
import json
import os

import numpy as np
from conftest import run_main
import pytest

from smashg_torch import rollout as rollout_cmd
from smashg_torch.dynamics.checkpoints import train_gestures
from smashg_torch.config import compose
from smashg_torch.data import Clip, Dataset, save_dataset
from smashg_torch.dynamics import check_same_run, load_model
from smashg_torch.errors import SmashgError
from smashg_torch.fileio import staged_output


def state_dataset(root, labels=("ok", "other"), n=3, T=15, D=3, seed=0):
    rng = np.random.default_rng(seed)
    clips = [Clip(f"{g}{i}", g, np.ones(T, bool), states=np.cumsum(0.3 * rng.normal(size=(T, D)), axis=0), handedness="unknown")
             for g in labels for i in range(n)]
    save_dataset(Dataset(clips, list(labels)), root)
    return root


def train_cfg(data, ckpt, *overrides):
    return compose("train", ["model=krr", f"data.path={data}", "data.generate=false", "data.holdout=1", f"checkpoint_dir={ckpt}",
                             "model.params.gamma=0.1", *overrides])


def snapshot(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def siblings(parent):
    return sorted(p.name for p in parent.iterdir())


@pytest.fixture
def trained(tmp_path, capsys):
    data = state_dataset(tmp_path / "d")
    ckpt = tmp_path / "ck"
    train_gestures(train_cfg(data, ckpt, "gesture=all"))
    capsys.readouterr()
    return data, ckpt



def interrupt_rename_onto(monkeypatch, target) -> list:
    """Make the first ``os.replace`` onto ``target`` raise KeyboardInterrupt: the moment the old
    folder is aside and the new one not yet in. Returns a list that gets an item when it fired."""
    real, fired = os.replace, []

    def replace(src, dst):
        if not fired and str(dst) == str(target):
            fired.append(1)
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    return fired

def test_one_train_run_records_one_run_id_and_config_is_in_the_folder(trained):
    _, ckpt = trained
    ids = {json.loads((ckpt / g / "krr" / "model.json").read_text())["run_id"] for g in ("ok", "other")}
    assert len(ids) == 1 and None not in ids
    assert sorted(p.name for p in (ckpt / "ok" / "krr").iterdir()) == ["config.yaml", "model.json", "model.npz"]
    check_same_run([load_model(ckpt / g / "krr") for g in ("ok", "other")])


@pytest.mark.parametrize("where", ["savez", "json"])
def test_an_interrupt_while_saving_leaves_the_old_checkpoint_whole(trained, monkeypatch, capsys, where):
    data, ckpt = trained
    folder = ckpt / "ok" / "krr"
    (folder / "logs").mkdir()
    (folder / "logs" / "metrics.csv").write_text("x\n")  # other entries (training logs) are kept
    before = snapshot(folder)
    if where == "savez":
        real = np.savez

        def savez(file, **arrays):
            real(file, **arrays)  # a part written, then the interrupt
            raise KeyboardInterrupt

        monkeypatch.setattr(np, "savez", savez)
    else:
        real_write = type(folder).write_text

        def write_text(self, text, *a, **k):
            if self.name == "model.json":
                real_write(self, text[: len(text) // 2])
                raise KeyboardInterrupt
            return real_write(self, text, *a, **k)

        monkeypatch.setattr(type(folder), "write_text", write_text)
    with pytest.raises(KeyboardInterrupt):
        train_gestures(train_cfg(data, ckpt, "gesture=ok", "model.params.gamma=0.5"))
    monkeypatch.undo()
    capsys.readouterr()
    assert snapshot(folder) == before  # npz, json and config.yaml all from the old run
    assert (folder / "logs" / "metrics.csv").read_text() == "x\n"
    assert siblings(folder.parent) == ["krr"]  # no staged or torn folder left beside it
    load_model(folder)


def test_an_interrupt_between_the_renames_puts_the_old_folder_back(trained, monkeypatch, capsys):
    data, ckpt = trained
    folder = ckpt / "ok" / "krr"
    before = snapshot(folder)
    real = os.replace

    def replace(src, dst):
        if str(src).rsplit(os.sep, 1)[-1].startswith(".krr.tmp-"):
            raise KeyboardInterrupt  # the old folder is aside, the new one not yet in
        return real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        train_gestures(train_cfg(data, ckpt, "gesture=ok", "model.params.gamma=0.5"))
    monkeypatch.undo()
    capsys.readouterr()
    assert snapshot(folder) == before and siblings(folder.parent) == ["krr"]


def test_overwriting_replaces_the_checkpoint_and_keeps_logs(trained, capsys):
    data, ckpt = trained
    folder = ckpt / "ok" / "krr"
    (folder / "logs").mkdir()
    old_id = json.loads((folder / "model.json").read_text())["run_id"]
    train_gestures(train_cfg(data, ckpt, "gesture=ok", "model.params.gamma=0.5"))
    capsys.readouterr()
    meta = json.loads((folder / "model.json").read_text())
    assert meta["run_id"] != old_id and meta["params"]["gamma"] == 0.5
    assert sorted(p.name for p in folder.iterdir()) == ["config.yaml", "logs", "model.json", "model.npz"]
    assert siblings(folder.parent) == ["krr"]


def test_gestures_of_two_runs_are_refused_together(trained, tmp_path, capsys):
    data, ckpt = trained
    # an interrupted `train gesture=all` rerun: 'ok' is from the new run, 'other' from the old one
    train_gestures(train_cfg(data, ckpt, "gesture=ok", "model.params.gamma=0.5"))
    capsys.readouterr()
    models = [load_model(ckpt / g / "krr") for g in ("ok", "other")]
    with pytest.raises(SmashgError, match="different training runs"):
        check_same_run(models)
    code, _, err = run_main(rollout_cmd.main, ["--model", "krr", "--gesture", "ok,other", "--n", "1", "--steps", "2", "--no-plot",
                                               "--checkpoints", ckpt, "--data", data, "--out", tmp_path / "r"], capsys)
    assert code != 0 and "different training runs" in err
    assert not (tmp_path / "r").exists()
    # one gesture alone is fine
    code, _, err = run_main(rollout_cmd.main, ["--model", "krr", "--gesture", "ok", "--n", "1", "--steps", "2", "--no-plot",
                                               "--checkpoints", ckpt, "--data", data, "--out", tmp_path / "r1"], capsys)
    assert code == 0, err


def test_rollout_output_interrupted_between_the_renames_keeps_the_earlier_output(tmp_path, monkeypatch):
    out = tmp_path / "r"
    out.mkdir()
    (out / "rollout.json").write_text("{}")
    fired = interrupt_rename_onto(monkeypatch, out)  # the earlier output is aside, the new one not yet in
    with pytest.raises(KeyboardInterrupt):
        with staged_output(out, "rollout.json") as tmp:
            (tmp / "rollout.json").write_text('{"new": 1}')
    monkeypatch.undo()
    assert fired and (out / "rollout.json").read_text() == "{}" and siblings(tmp_path) == ["r"]


def _small_dataset(n, value):
    clips = [Clip(name=f"c{i}", label="a", mask=np.ones(5, bool), states=np.full((5, 2), float(value))) for i in range(n)]
    return Dataset(clips, ["a"])


@pytest.mark.parametrize("moment", ["while writing clips", "between the renames"])
def test_an_interrupt_while_overwriting_a_dataset_leaves_the_old_one_whole(tmp_path, monkeypatch, moment):
    from smashg_torch.data import load_dataset
    from smashg_torch.data import dataset as dataset_mod

    root = tmp_path / "ds"
    save_dataset(_small_dataset(3, 1.0), root)
    fired = []
    if moment == "while writing clips":
        real_save = dataset_mod.save_clip

        def save_clip(clip, path):
            if clip.name == "c1":
                fired.append(1)
                raise KeyboardInterrupt
            return real_save(clip, path)

        monkeypatch.setattr(dataset_mod, "save_clip", save_clip)
    else:
        fired = interrupt_rename_onto(monkeypatch, root)  # the old dataset is aside, the new one not yet in
    with pytest.raises(KeyboardInterrupt):
        save_dataset(_small_dataset(2, 2.0), root, overwrite=True)
    monkeypatch.undo()
    assert fired
    old = load_dataset(root)  # the manifest names exactly the clips that are there
    assert [c.name for c in old.clips] == ["c0", "c1", "c2"] and all(np.all(c.states == 1.0) for c in old.clips)
    assert siblings(tmp_path) == ["ds"]
    save_dataset(_small_dataset(2, 2.0), root, overwrite=True)
    new = load_dataset(root)
    assert [c.name for c in new.clips] == ["c0", "c1"] and all(np.all(c.states == 2.0) for c in new.clips)
