"""Cross-validated evaluation: fold bookkeeping, metrics, recognition, the command and its errors."""
import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from smashg_torch.data import Clip, Dataset, load_dataset, save_dataset
from smashg_torch.data.synthetic import generate_dataset, write_builtin_dataset
from smashg_torch.dynamics import MODEL_REGISTRY, register
from smashg_torch.dynamics.krr import KRRDynamics
from smashg_torch.errors import SmashgError
from smashg_torch.evaluate import assign_folds, cross_validate

ROOT = Path(__file__).resolve().parents[1]
KEYS = {"version", "dataset", "kind", "units", "labels", "model", "folds", "leave_one_out", "k", "recognition",
        "per_gesture", "overall", "clips", "fold_assignments", "timing", "machine", "validity"}
CLIP_KEYS = {"name", "label", "fold", "one_step", "one_step_static", "k_step", "horizon", "rollout", "dtw", "final",
             "predicted", "scores"}


def run(args, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def state_dataset(n=3, T=40, seed=0) -> Dataset:
    """Two labels of generic (T, 3) states: circles turning one way or the other, slowly rising."""
    rng = np.random.default_rng(seed)
    clips = []
    for label, sign in (("a", 1.0), ("b", -1.0)):
        for i in range(n):
            th = sign * 0.3 * np.arange(T) + rng.uniform(0, 2 * np.pi)
            r = 1.0 + 0.2 * rng.standard_normal()
            y = np.stack([r * np.cos(th), r * np.sin(th), np.linspace(0, 1, T) + 0.05 * rng.standard_normal()], axis=1)
            y += 0.01 * rng.standard_normal(y.shape)
            clips.append(Clip(f"{label}{i}", label, np.ones(T, bool), states=y, handedness="unknown"))
    return Dataset(clips, ["a", "b"])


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


@pytest.fixture(scope="module")
def small_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data") / "builtin"
    write_builtin_dataset(root, n_clips=3, seed=5)
    return root


def test_command_writes_the_report(small_data, tmp_path):
    out = tmp_path / "report"
    r = run(["-m", "smashg_torch.evaluate", f"data.path={small_data}", "data.generate=false", "folds=2", "k=3", f"out={out}"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "| **all** | 18 |" in r.stdout and "recognition (lowest one-step error)" in r.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == KEYS and metrics["folds"] == 2 and not metrics["leave_one_out"] and metrics["k"] == 3
    assert Counter(n for f in metrics["fold_assignments"] for n in f["held_out"]) == Counter(
        f"{g}_{i:03d}" for g in metrics["labels"] for i in range(3))
    assert (out / "confusion.png").stat().st_size > 5000
    assert "| **all** |" in (out / "metrics.md").read_text() and "folds: 2" in (out / "config.yaml").read_text()
    rollouts = load_dataset(out / "rollouts")  # the scored rollouts, one per held-out clip, as hand clips
    assert rollouts.kind == "hand" and len(rollouts.clips) == 18 and rollouts.labels == metrics["labels"]
    folds = {r["name"]: r["fold"] for r in metrics["clips"]}
    assert {c.name: c.provenance["fold"] for c in rollouts.clips} == folds
    assert all(c.provenance["held_out_clip"] == c.name and c.provenance["model"] == "krr" for c in rollouts.clips)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]  # Hydra leaves nothing behind


@pytest.fixture(scope="module")
def one_clip_gesture(tmp_path_factory):
    ds = state_dataset()
    ds.clips = ds.clips[:4]  # a0 a1 a2 b0
    return save_dataset(ds, tmp_path_factory.mktemp("data") / "states")


@pytest.mark.parametrize("args,message", [
    (["model=nosuch"], "unknown model 'nosuch'; available: "),
    (["folds=1"], "folds must be an integer from 2 to 3"),
    (["DATA"], "gesture 'b' has 1 clip; cross-validation needs at least 2"),
])
def test_command_bad_input_is_one_clear_line(small_data, one_clip_gesture, tmp_path, args, message):
    data = one_clip_gesture if args == ["DATA"] else small_data
    args = [] if args == ["DATA"] else args
    r = run(["-m", "smashg_torch.evaluate", f"data.path={data}", "data.generate=false", f"out={tmp_path / 'out'}", *args], tmp_path)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0
    assert list(tmp_path.iterdir()) == []


def test_leaderboard_reports_unavailable_models_as_skipped(tmp_path):
    data = save_dataset(state_dataset(), tmp_path / "states")
    from importlib import util

    spec = util.spec_from_file_location("leaderboard", ROOT / "experiments" / "leaderboard.py")
    board = util.module_from_spec(spec)
    spec.loader.exec_module(board)
    code = board.main(["--models", "krr,nosuch", "--folds", "2", "--data", str(data), "--out", str(tmp_path / "lb"),
                       "model.params.gamma=0.1"])
    assert code == 0
    table = (tmp_path / "lb" / "leaderboard.md").read_text()
    assert "| krr | " in table and "| nosuch | skipped: unknown model 'nosuch'" in table
    entries = json.loads((tmp_path / "lb" / "leaderboard.json").read_text())
    assert entries[0]["status"] == "ok" and entries[0]["accuracy"] == 1.0
    assert (tmp_path / "lb" / "krr" / "metrics.json").is_file()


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


def test_settling_tells_a_motion_that_stops_from_one_that_goes_on():
    from smashg_torch.data.dataset import Clip, Dataset
    from smashg_torch.analysis.evaluation import end_states, settling
    from smashg_torch.dynamics.fitting import fit_models

    rng = np.random.default_rng(0)
    t = np.arange(30.0)[:, None]
    stops = [np.hstack([3 * np.exp(-t / 4), 2 * np.exp(-t / 5)]) + 0.01 * rng.standard_normal((30, 2)) for _ in range(4)]
    goes = [np.hstack([0.1 * t, -0.05 * t]) + 0.01 * rng.standard_normal((30, 2)) for _ in range(4)]
    ds = Dataset([Clip(f"s{i}", "stops", np.ones(30, bool), states=x) for i, x in enumerate(stops)]
                 + [Clip(f"g{i}", "goes", np.ones(30, bool), states=x) for i, x in enumerate(goes)], ["stops", "goes"])
    models = fit_models(ds, ["stops", "goes"], "krr", spec=None, standardizer={"per": "label"})
    s = settling(models["stops"], ds.clips[0], end_states(models["stops"], ds.by_label("stops")))
    g = settling(models["goes"], ds.clips[4], end_states(models["goes"], ds.by_label("goes")))
    # the decays start 3.6 units from where they end; the lines travel 3.3 units per clip
    assert s["drift"] < 0.3 and s["end_long"] < 0.3
    assert g["drift"] > 10 * s["drift"] and g["end_long"] > 10 * g["end_spread"]
