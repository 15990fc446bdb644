"""The checkpoint store (smashg_torch.dynamics.store): one place that knows where checkpoints
are, used by every reader -- rollout/compare/sequence (synthesis.setup), export, live, train."""
import numpy as np
import pytest

from smashg_torch.dynamics import store
from smashg_torch.errors import SmashgError


def fake_checkpoint(root, label, model="krr", arrays=True):
    folder = root / label / model
    folder.mkdir(parents=True)
    (folder / "model.json").write_text("{}")
    if arrays:
        np.savez(folder / "model.npz", x=np.zeros(1))
    return folder


def test_find_reads_labels_as_their_folders_spell_them(tmp_path):
    fake_checkpoint(tmp_path, "thumbs_up")
    fake_checkpoint(tmp_path, "CShape")
    fake_checkpoint(tmp_path, "cshape")
    assert store.find(tmp_path, "thumbs-up", "krr") == tmp_path / "thumbs_up" / "krr"  # a friendly spelling
    assert store.find(tmp_path, "CShape", "krr") == tmp_path / "CShape" / "krr"
    with pytest.raises(SmashgError, match="ambiguous: it matches CShape, cshape"):
        store.find(tmp_path, "CSHAPE", "krr")
    with pytest.raises(SmashgError, match="no krr model for gesture 'ok'.*python -m smashg_torch.train gesture=ok model=krr"):
        store.find(tmp_path, "ok", "krr")
    with pytest.raises(SmashgError, match="^my words for ok at "):
        store.find(tmp_path, "ok", "krr", missing=lambda label, path: f"my words for {label} at {path}")


def test_find_refuses_a_name_that_leaves_the_checkpoint_folder(tmp_path):
    (tmp_path / "elsewhere" / "krr").mkdir(parents=True)
    for bad in ("../elsewhere", "/etc"):
        with pytest.raises(SmashgError, match="invalid"):
            store.find(tmp_path / "ck", bad, "krr")


def test_a_folder_without_its_arrays_is_a_checkpoint_only_when_asked(tmp_path):
    half = fake_checkpoint(tmp_path, "ok", arrays=False)
    with pytest.raises(SmashgError, match="no krr model"):
        store.find(tmp_path, "ok", "krr")
    assert store.find(tmp_path, "ok", "krr", need_arrays=False) == half  # loading it then says what is missing
    assert store.trained(tmp_path, "krr") == []


def test_load_all_needs_two_gestures_and_skips_the_pooled_model(tmp_path, monkeypatch):
    loaded = []
    monkeypatch.setattr("smashg_torch.dynamics.store.load_model", lambda folder: loaded.append(folder) or folder.parent.name)
    fake_checkpoint(tmp_path, "ok")
    with pytest.raises(SmashgError, match="1 krr model.s. found, need one per gesture"):
        store.load_all(tmp_path, "krr")
    fake_checkpoint(tmp_path, "paper")
    fake_checkpoint(tmp_path, "all")
    assert store.load_all(tmp_path, "krr") == {"ok": "ok", "paper": "paper"}


def test_every_reader_goes_through_the_store():
    """No module but the store (and the checkpoint's own save/load, the shipped set and the
    viewer's folder search) spells the checkpoint layout out."""
    from conftest import ROOT

    allowed = {"dynamics/store.py", "dynamics/base.py", "dynamics/shipped.py", "viewer/catalog.py"}
    offenders = []
    for path in (ROOT / "smashg_torch").rglob("*.py"):
        rel = path.relative_to(ROOT / "smashg_torch").as_posix()
        if rel not in allowed and '"model.json"' in path.read_text(encoding="utf-8"):
            offenders.append(rel)
    assert not offenders, f"these spell out <gesture>/<model>/model.json instead of using dynamics.store: {offenders}"
