"""Cross-validated evaluation (analysis.crossval): fold bookkeeping, metrics, recognition, rollouts, errors."""
import json
from collections import Counter

import numpy as np
import pytest
from support.circles import state_dataset

from smashg_torch.analysis.crossval import assign_folds, cross_validate
from smashg_torch.data import load_dataset
from smashg_torch.data.synthetic import generate_dataset
from smashg_torch.dynamics import MODEL_REGISTRY, register
from smashg_torch.dynamics.krr import KRRDynamics
from smashg_torch.errors import SmashgError

KEYS = {"version", "dataset", "kind", "units", "labels", "model", "folds", "leave_one_out", "k", "recognition",
        "per_gesture", "overall", "clips", "fold_assignments", "timing", "machine", "validity", "state"}
CLIP_KEYS = {"name", "label", "fold", "one_step", "one_step_static", "k_step", "horizon", "rollout", "dtw", "final",
             "predicted", "scores"}


@pytest.fixture(scope="module")
def hands():
    return generate_dataset(n_clips=4, seed=3)


@pytest.fixture(scope="module")
def loo(hands):
    return cross_validate(hands, "krr", {"alpha": 0.1, "gamma": 0.01}, k=5, progress=False)


def test_every_clip_held_out_exactly_once_and_never_trained_on(hands, loo):
    assert loo["folds"] == 4 and loo["leave_one_out"]
    held = [name for f in loo["fold_assignments"] for name in f["held_out"]]
    assert Counter(held) == Counter(c.name for c in hands.clips)
    for f in loo["fold_assignments"]:
        # one clip of every gesture per fold, and the fitted models never saw them
        assert sorted(n.rsplit("_", 1)[0] for n in f["held_out"]) == sorted(hands.labels)
        assert not set(f["held_out"]) & set(f["train"])
        assert len(f["train"]) == len(hands.clips) - len(f["held_out"])
    assert {r["name"]: r["fold"] for r in loo["clips"]} == {n: f["fold"] for f in loo["fold_assignments"] for n in f["held_out"]}


def test_grouped_folds_still_hold_each_clip_out_once(hands):
    fold_of, n = assign_folds(hands, 2)
    assert n == 2 and sorted(Counter(fold_of).values()) == [12, 12]
    for label in hands.labels:
        idx = sorted((i for i, c in enumerate(hands.clips) if c.label == label), key=lambda i: hands.clips[i].name)
        assert [fold_of[i] for i in idx] == [0, 1, 0, 1]


def test_recognition_far_above_chance_and_confusion_rows_sum_to_clips(hands, loo):
    r = loo["recognition"]
    assert r["method"] == "one_step" and r["chance"] == pytest.approx(1 / 6)
    assert r["accuracy"] > 0.6, r
    conf = np.array(r["confusion"])
    assert conf.shape == (6, 6) and conf.sum() == len(hands.clips)
    assert list(conf.sum(axis=1)) == [len(hands.by_label(g)) for g in r["labels"]]
    assert np.trace(conf) / conf.sum() == pytest.approx(r["accuracy"])
    for row in loo["clips"]:
        assert set(row["scores"]) == set(hands.labels) and row["predicted"] == min(row["scores"], key=row["scores"].get)


def test_metrics_have_the_documented_keys_and_k_step_grows(loo):
    assert set(loo) == KEYS
    assert loo["units"] == "mm" and loo["k"] == 5 and len(loo["clips"]) == 24
    for row in loo["clips"]:
        assert CLIP_KEYS <= set(row) and len(row["horizon"]) == 5
    for m in list(loo["per_gesture"].values()) + [loo["overall"]]:
        assert {"clips", "one_step", "k_step", "rollout", "dtw", "final", "horizon", "recognition_accuracy"} <= set(m)
        assert m["k_step"] >= m["one_step"]
    h = loo["overall"]["horizon"]
    assert h[0] == pytest.approx(loo["overall"]["one_step"], rel=0.2)  # h=1 is the one-step error
    assert h[-1] > h[0] and all(b >= 0.95 * a for a, b in zip(h, h[1:]))
    t = loo["timing"]
    assert t["models_fitted"] == 24 and t["fit_seconds_per_model"] > 0


def test_rollouts_are_scored_for_hand_validity(loo):
    v = loo["validity"]
    assert v["rollouts"]["n"] == v["real"]["n"] == len(loo["clips"])
    assert all("validity" in row for row in loo["clips"])
    # the held-out clips carry the generator's jitter; the rollouts keep the palm within a few times it
    assert 0.5 < v["real"]["palm_mm"] < 10
    assert v["rollouts"]["palm_mm"] < 3 * v["real"]["palm_mm"]
    assert v["rollouts"]["consistency"] < 1e-6
    assert v["compare"]["palm_mm"]["ratio"] == pytest.approx(v["rollouts"]["palm_mm"] / v["real"]["palm_mm"])


def test_generic_state_datasets_work():
    res = cross_validate(state_dataset(), "krr", {"alpha": 0.01, "gamma": 0.1}, k=3, progress=False)
    assert res["kind"] == "state" and res["units"] == "units" and res["folds"] == 3
    assert res["recognition"]["accuracy"] == 1.0 and "one_step_clean" not in res["overall"]
    assert np.isfinite(res["overall"]["k_step"]) and res["overall"]["k_step"] >= res["overall"]["one_step"]


def test_off_a_terminal_each_fold_prints_one_line(capsys):
    res = cross_validate(state_dataset(), "krr", {"alpha": 0.01, "gamma": 0.1}, k=3, progress=True)  # stderr is captured: no tty
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("krr: fold ")]
    assert len(lines) == res["folds"] == 3
    assert lines[0].startswith("krr: fold 1/3 done") and lines[-1].endswith(f"recognised so far 100% of {res['recognition']['clips']}")
    cross_validate(state_dataset(), "krr", {"alpha": 0.01, "gamma": 0.1}, k=3, progress=False)
    assert "fold" not in capsys.readouterr().err


def test_folds_in_worker_processes_give_the_same_metrics():
    from smashg_torch.analysis.crossval import resolve_jobs

    one = cross_validate(state_dataset(), "krr", {"alpha": 0.01, "gamma": 0.1}, k=3, progress=False, jobs=1)
    two = cross_validate(state_dataset(), "krr", {"alpha": 0.01, "gamma": 0.1}, k=3, progress=False, jobs=2)
    for key in ("overall", "per_gesture", "recognition", "fold_assignments"):
        assert two[key] == one[key], key
    assert [r["name"] for r in two["clips"]] == [r["name"] for r in one["clips"]]
    assert resolve_jobs("auto", 2) in (1, 2) and resolve_jobs(8, 3) == 3
    with pytest.raises(SmashgError, match="jobs must be a positive integer or auto"):
        resolve_jobs(0, 3)


@pytest.fixture
def likelihood_model():
    @register("test_gauss")
    class GaussKRR(KRRDynamics):
        """Kernel ridge with an isotropic Gaussian likelihood of the next state."""

        def log_likelihood(self, X, Y):
            return -0.5 * ((Y - X - self.f(X)) ** 2).sum(axis=1)

    yield "test_gauss"
    MODEL_REGISTRY.pop("test_gauss", None)


def test_auto_recognition_uses_the_likelihood_when_offered(likelihood_model):
    res = cross_validate(state_dataset(), likelihood_model, {"alpha": 0.01, "gamma": 0.1}, recognition="auto", progress=False)
    assert res["recognition"]["method"] == "likelihood" and res["recognition"]["accuracy"] == 1.0
    for row in res["clips"]:
        assert row["predicted"] == max(row["scores"], key=row["scores"].get)


def test_a_diverging_model_is_reported_not_crashed():
    @register("test_blowup")
    class Blowup(KRRDynamics):
        def f(self, Z):
            return 1e120 * np.asarray(Z)

    try:
        res = cross_validate(state_dataset(), "test_blowup", k=5, progress=False)
    finally:
        MODEL_REGISTRY.pop("test_blowup", None)
    assert res["overall"]["diverged"] == 6 and res["overall"]["rollout"] is None and res["overall"]["k_step"] is None
    json.dumps(res, allow_nan=False)


@pytest.mark.parametrize("kwargs,message", [
    ({"k": 0}, "k (the multi-step horizon) must be an integer >= 1"),
    ({"recognition": "likelihood"}, "has no log_likelihood"),
    ({"recognition": "vote"}, "unknown recognition 'vote'"),
    ({"folds": 4}, "folds must be an integer from 2 to 3"),
    ({"model_name": "nosuch"}, "unknown model 'nosuch'"),
])
def test_bad_options_raise_clear_errors(kwargs, message):
    with pytest.raises(SmashgError, match=message.replace("(", r"\(").replace(")", r"\)")):
        cross_validate(state_dataset(), **{"progress": False, **kwargs})


def test_the_scored_rollouts_are_written_with_their_provenance(tmp_path):
    ds = state_dataset()
    res = cross_validate(ds, "krr", {"alpha": 0.01, "gamma": 0.1}, k=3, progress=False, rollouts=tmp_path / "rollouts")
    out = load_dataset(tmp_path / "rollouts")
    assert out.labels == ds.labels and sorted(c.name for c in out.clips) == sorted(c.name for c in ds.clips)
    truth = {c.name: c for c in ds.clips}
    rows = {r["name"]: r for r in res["clips"]}
    for clip in out.clips:
        held, row, p = truth[clip.name], rows[clip.name], clip.provenance
        assert clip.label == held.label and clip.states.shape == held.states.shape and clip.mask.all()
        np.testing.assert_allclose(clip.states[0], held.states[0], atol=1e-12)  # from the clip's own first frame
        # the very rollout that was scored: its error against the held-out clip is the reported one
        assert np.linalg.norm(clip.states - held.states, axis=1).mean() == pytest.approx(row["rollout"], rel=1e-9)
        assert p["fold"] == row["fold"] and p["model"] == "krr" and p["held_out_clip"] == clip.name
        assert p["model_params"] == {"alpha": 0.01, "gamma": 0.1} and p["source"] == "evaluate" and p["start_frame"] == 0
        assert clip.name not in p["train_clips"] and p["train_clips"]
    assert res["fold_assignments"][0]["held_out"] == sorted(c.name for c in out.clips if c.provenance["fold"] == 0)


def test_diverged_rollouts_are_written_with_their_frames_masked(tmp_path):
    @register("test_blowup2")
    class Blowup(KRRDynamics):
        def f(self, Z):
            return 1e120 * np.asarray(Z)

    try:
        cross_validate(state_dataset(), "test_blowup2", k=2, progress=False, rollouts=tmp_path / "r")
    finally:
        MODEL_REGISTRY.pop("test_blowup2", None)
    for clip in load_dataset(tmp_path / "r").clips:
        assert clip.mask[0] and not clip.mask.all()
