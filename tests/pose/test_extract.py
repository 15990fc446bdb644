"""The library side of video -> dataset (smashg_torch.pose.extract): writing the dataset with
--overwrite never leaves a torn one, whatever rename or removal an interrupt falls on (the command
itself: tests/commands/test_extract_command.py)."""
import os
from pathlib import Path

import pytest
from support.datasets import assert_intact, small_dataset

from smashg_torch.pose.extract import write_dataset


@pytest.mark.parametrize("step", ["new in", "old aside"])
def test_overwrite_interrupted_at_a_rename_keeps_the_old_dataset(tmp_path, monkeypatch, step):
    out = tmp_path / "ds"
    write_dataset(small_dataset("old"), out)
    real, fired = os.replace, []

    def replace(src, dst):  # the interrupt comes once, at this rename
        src, dst = Path(src), Path(dst)
        if not fired and ((step == "new in" and dst == out) or (step == "old aside" and src == out)):
            fired.append(1)
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        write_dataset(small_dataset("new"), out)
    monkeypatch.undo()
    assert fired
    assert_intact(out, "old")
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # no temporary or set-aside folder left


def test_overwrite_interrupted_while_removing_the_old_one_has_the_new_dataset_whole(tmp_path, monkeypatch):
    import shutil

    out = tmp_path / "ds"
    write_dataset(small_dataset("old"), out)

    real_rmtree = shutil.rmtree

    def rmtree(path, *a, **k):  # the interrupt comes while the set-aside old dataset is removed
        if Path(path).name.startswith(".ds.old-"):
            raise KeyboardInterrupt
        return real_rmtree(path, *a, **k)

    monkeypatch.setattr(shutil, "rmtree", rmtree)
    with pytest.raises(KeyboardInterrupt):
        write_dataset(small_dataset("new"), out)
    monkeypatch.undo()
    assert_intact(out, "new")  # the manifest names exactly the clips that are there
