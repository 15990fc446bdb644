"""Gesture labels (case-preserving, friendly spellings only when unambiguous) and the optional pooled model,
as the gestures of a training run (dynamics.checkpoints.train_gestures) resolve and fit them."""
import json

import numpy as np
import pytest

from smashg_torch.config import compose
from smashg_torch.data import Clip, Dataset, load_dataset, save_dataset
from smashg_torch.dynamics.checkpoints import train_gestures
from smashg_torch.errors import SmashgError
from smashg_torch.labels import ALL, normalize_label, resolve_gestures, resolve_label

BUILTIN = ["paper", "scissors", "thumbs_up", "ok", "call_me", "lets_drink"]


def state_dataset(root, labels, n=3, T=15, D=3, seed=0):
    rng = np.random.default_rng(seed)
    clips = [Clip(f"{label}{i}", label, np.ones(T, bool), states=np.cumsum(0.3 * rng.normal(size=(T, D)), axis=0),
                  handedness="unknown") for label in labels for i in range(n)]
    return save_dataset(Dataset(clips, list(labels)), root)


@pytest.mark.parametrize("name,label", [
    ("thumbs-up", "thumbs_up"), ("OK", "ok"), ("call-me", "call_me"), ("let's-drink", "lets_drink"),
    ("Lets_Drink", "lets_drink"), (" paper ", "paper"), ("all", ALL), ("ALL", ALL),
])
def test_friendly_spellings_of_the_builtin_gestures(name, label):
    assert resolve_label(name, BUILTIN) == label


def test_labels_keep_their_case_and_an_exact_match_wins():
    labels = ["CShape", "BendedLine", "cshape"]
    assert resolve_label("CShape", labels) == "CShape" and resolve_label("cshape", labels) == "cshape"
    assert resolve_label("BendedLine", labels) == "BendedLine"
    assert resolve_label("bendedline", labels) == "BendedLine"  # the only label with that key
    with pytest.raises(SmashgError, match=r"gesture 'CSHAPE' is ambiguous: it matches CShape, cshape; give the exact label"):
        resolve_label("CSHAPE", labels)
    with pytest.raises(SmashgError, match=r"^unknown gesture 'Circle'; my data has: CShape, BendedLine, cshape \(or 'all'\)$"):
        resolve_label("Circle", labels, "my data")
    with pytest.raises(SmashgError, match=r"unknown gesture 'all'; this dataset has: CShape, BendedLine, cshape$"):
        resolve_label("all", labels, allow_all=False)
    assert normalize_label("Let's-Drink") == "lets_drink"  # the comparison key only


def test_resolve_gestures_pooled_or_not(tmp_path):
    ds = load_dataset(state_dataset(tmp_path / "d", ["CShape", "BendedLine"]))
    assert resolve_gestures(ds, "all") == ["CShape", "BendedLine", ALL]
    assert resolve_gestures(ds, "all", pooled=False) == ["CShape", "BendedLine"]
    assert resolve_gestures(ds, "bendedline") == ["BendedLine"]
    clash = load_dataset(state_dataset(tmp_path / "c", ["All", "b"]))
    with pytest.raises(SmashgError, match="clashes with the pooled model's name"):
        resolve_gestures(clash, "all")
    assert resolve_gestures(clash, "all", pooled=False) == ["All", "b"]


def train_cfg(data, ckpt, *overrides):
    return compose("train", ["model=krr", f"data.path={data}", "data.generate=false", "data.holdout=1", f"checkpoint_dir={ckpt}",
                             "model.params.gamma=0.1", *overrides])


def test_train_all_without_and_with_the_pooled_model(tmp_path, capsys):
    data = state_dataset(tmp_path / "d", ["CShape", "BendedLine"])
    assert compose("train", []).pooled is False  # the default: one model per label only
    out = train_gestures(train_cfg(data, tmp_path / "a", "gesture=all"))
    assert sorted(out) == ["BendedLine", "CShape"]
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["BendedLine", "CShape"]
    out = train_gestures(train_cfg(data, tmp_path / "b", "gesture=all", "pooled=true"))
    assert sorted(out) == ["BendedLine", "CShape", "all"]
    meta = json.loads((tmp_path / "b" / "all" / "krr" / "model.json").read_text())
    assert meta["gesture"] == "all" and len(meta["info"]["train_clips"]) == 4  # 2 of each label (1 held out)
    with pytest.raises(SmashgError, match="pooled must be true or false"):
        train_gestures(train_cfg(data, tmp_path / "c", "gesture=all", "pooled=maybe"))
    capsys.readouterr()


def test_train_a_case_preserving_label_into_its_own_folder(tmp_path):
    data = state_dataset(tmp_path / "d", ["CShape", "BendedLine"])
    out = train_gestures(train_cfg(data, tmp_path / "ck", "gesture=cshape"))
    assert list(out) == ["CShape"] and out["CShape"] == tmp_path / "ck" / "CShape" / "krr"
    meta = json.loads((out["CShape"] / "model.json").read_text())
    assert meta["gesture"] == "CShape" and all(n.startswith("CShape") for n in meta["info"]["train_clips"])
    with pytest.raises(SmashgError, match=r"unknown gesture 'circle'; this dataset has: CShape, BendedLine \(or 'all'\)"):
        train_gestures(train_cfg(data, tmp_path / "ck", "gesture=circle"))


def test_gestures_fitted_in_worker_processes_are_the_models_fitted_here(small_builtin):
    """fit_models(workers=2) (what train's jobs=auto and the demo use) gives every gesture the
    same model as one process: eflow arrays bit for bit."""
    from smashg_torch import DEFAULT_MODEL
    from smashg_torch.data import load_dataset
    from smashg_torch.dynamics.fitting import fit_models
    from smashg_torch.features import FeatureSpec

    ds = load_dataset(small_builtin)
    gestures = list(ds.labels)[:3]
    params = {"epochs": 2}
    here = fit_models(ds, gestures, DEFAULT_MODEL, params, FeatureSpec(), trainer={"progress": False})
    apart = fit_models(ds, gestures, DEFAULT_MODEL, params, FeatureSpec(), trainer={"progress": False}, workers=2)
    assert list(here) == list(apart) == gestures
    for g in gestures:
        a, b = here[g].dynamics.arrays(), apart[g].dynamics.arrays()
        assert sorted(a) == sorted(b) and all(np.array_equal(a[k], b[k]) for k in a)
        assert here[g].run_id != apart[g].run_id and here[g].info == apart[g].info
