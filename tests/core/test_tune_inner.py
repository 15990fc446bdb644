"""experiments/tune_inner.py: the inner split never fits on or scores the outer held-out clips,
and it picks the better of two settings."""
import json
from importlib import util

import numpy as np
import pytest
from conftest import ROOT

from smashg_torch.data.dataset import Clip, Dataset, save_dataset
from smashg_torch.errors import SmashgError


@pytest.fixture(scope="module")
def tuner():
    spec = util.spec_from_file_location("tune_inner", ROOT / "experiments" / "tune_inner.py")
    mod = util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def tiny_states(n_clips=5, T=25, seed=0) -> Dataset:
    """Two labels of noisy 2-D spirals into the origin, ``n_clips`` clips each."""
    rng = np.random.default_rng(seed)
    rot = {"a": 0.25, "b": -0.35}
    clips = []
    for label, w in rot.items():
        A = 0.9 * np.array([[np.cos(w), -np.sin(w)], [np.sin(w), np.cos(w)]])
        for k in range(n_clips):
            x = [rng.uniform(2, 4, size=2) * rng.choice([-1, 1], size=2)]
            for _ in range(T - 1):
                x.append(A @ x[-1])
            states = np.array(x) + 0.01 * rng.standard_normal((T, 2))
            clips.append(Clip(f"{label}_{k}", label, np.ones(T, dtype=bool), states=states))
    return Dataset(clips, list(rot))


def test_never_fits_or_scores_outer_clips(tuner, monkeypatch):
    import smashg_torch.analysis.evaluation as evaluation
    import smashg_torch.dynamics.fitting as training

    ds = tiny_states()
    fitted, scored = [], []
    real_fit, real_metrics = training.fit_models, evaluation.clip_metrics

    def fit_spy(dataset, labels, *a, train_idx=None, **kw):
        fitted.append({dataset.clips[i].name for i in train_idx})  # the standardiser sees these too
        return real_fit(dataset, labels, *a, train_idx=train_idx, **kw)

    def metrics_spy(model, clip, *a, **kw):
        scored.append((clip.name, set(model.info["train_clips"])))
        return real_metrics(model, clip, *a, **kw)

    monkeypatch.setattr(training, "fit_models", fit_spy)
    monkeypatch.setattr(evaluation, "clip_metrics", metrics_spy)
    result = tuner.tune(ds, "krr", [{"alpha": 0.1}, {"alpha": 1.0}], inner_folds=2, outer_holdout=1, progress=False)

    outer = {"a_4", "b_4"}  # the last clip of each label, by name
    assert set(result["outer_held_out"]) == outer
    assert len(fitted) == 2 * 2 and len(scored) == 2 * 8  # settings x folds; every training clip once per setting
    assert all(not (names & outer) for names in fitted)
    assert {name for name, _ in scored} == {f"{g}_{k}" for g in "ab" for k in range(4)}
    for name, train in scored:
        assert name not in outer and name not in train and not (train & outer)
    for row in result["rows"]:
        for fold in row["folds"]:
            assert not (set(fold["fitted"]) | set(fold["scored"])) & outer
            assert not set(fold["fitted"]) & set(fold["scored"])


def test_picks_the_better_setting(tuner):
    ds = tiny_states()
    # alpha huge: the field is ~0, the rollout stays at the first frame
    result = tuner.tune(ds, "krr", [{"alpha": 1e6}, {"alpha": 0.01}], inner_folds=2, outer_holdout=1, progress=False)
    bad, good = result["rows"]
    assert good["dtw"] < 0.5 * bad["dtw"]
    assert result["chosen"] == 1
    assert "(chosen)" in tuner.table(result).splitlines()[3]


def test_choose_breaks_ties_by_one_step(tuner):
    rows = [{"dtw": 1.0, "one_step": 2.0}, {"dtw": 1.0, "one_step": 1.0}, {"dtw": float("nan"), "one_step": 0.1}]
    assert tuner.choose(rows) == 1


def test_grid_and_errors(tuner, tmp_path, capsys):
    assert tuner.grid_settings({"hidden": [[32], [64]], "weight_decay": [0.1, 1]}) == [
        {"hidden": [32], "weight_decay": 0.1}, {"hidden": [32], "weight_decay": 1},
        {"hidden": [64], "weight_decay": 0.1}, {"hidden": [64], "weight_decay": 1}]
    assert tuner.grid_settings({}) == [{}]
    with pytest.raises(SmashgError, match="list of values"):
        tuner.grid_settings({"alpha": 0.1})
    with pytest.raises(SmashgError, match="inner folds need"):
        tuner.inner_split(tiny_states(n_clips=3), 1, 3)
    # a LASA folder holding a shape outside the development shapes is refused before it is read
    (tmp_path / "lasa").mkdir()
    (tmp_path / "lasa" / "dataset.json").write_text(json.dumps({"labels": ["CShape", "MyShape"],
                                                                "description": "LASA handwriting, 2 named shape(s)"}))
    assert tuner.main(["--model", "krr", "--data", str(tmp_path / "lasa")]) == 2
    assert "MyShape are not development shapes" in capsys.readouterr().err


def test_command_line(tuner, tmp_path, capsys):
    save_dataset(tiny_states(), tmp_path / "ds")
    out = tmp_path / "r.json"
    assert tuner.main(["--model", "krr", "--data", str(tmp_path / "ds"), "--grid", '{"alpha": [1e6, 0.01]}',
                       "--inner-folds", "2", "--no-progress", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "chosen: alpha=0.01" in text and "last 1 clip(s)" in text
    assert json.loads(out.read_text())["outer_held_out"] == ["a_4", "b_4"]
