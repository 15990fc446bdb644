"""The rollout command: the delta = 1 Euler identity through its files, the output format, bad input."""
import json
import os
import subprocess
import sys

import numpy as np
from conftest import ROOT
from conftest import run_main as run_in_process
import pytest

from smashg_torch import rollout as rollout_cmd
from smashg_torch.data import Clip, Dataset, load_dataset, save_dataset
from smashg_torch.dynamics import MODEL_REGISTRY, DynamicsModel, GestureModel, Standardizer, VectorField, load_model, register
from smashg_torch.features import FeatureSpec, decode
from smashg_torch.features import clip_states, split_holdout
from smashg_torch.synthesis import rollout, synthesize
from smashg_torch.dynamics.fitting import fit_models


def state_dataset(root, D=4, labels=("ok", "other"), clip_labels=None, seed=0):
    rng = np.random.default_rng(seed)
    clips = []
    for label in clip_labels or labels:
        for i in range(3):
            y = np.cumsum(0.3 * rng.normal(size=(20, D)), axis=0)
            clips.append(Clip(f"{label}{i}", label, np.ones(20, bool), states=y, handedness="unknown"))
    save_dataset(Dataset(clips, list(labels)), root)
    return root


@pytest.fixture(scope="module")
def env(small_krr):
    """``small_krr`` (hand data with a krr model for 'ok', a checkpoint with a mismatched feature
    configuration, a state dataset with its model), plus more broken checkpoints and data."""
    base = small_krr
    model = load_model(base / "ckpt" / "ok" / "krr")
    # start clips that are not in the dataset: the gesture's clips are used instead
    other = GestureModel(model.dynamics, model.standardizer, "ok", model.feature_spec, dict(model.info, train_clips=["elsewhere"]))
    other.save(base / "ckpt_other" / "ok" / "krr")
    state_dataset(base / "states5", D=5)
    state_dataset(base / "states_no_ok", clip_labels=["other"])
    return base


class DecayField(VectorField):
    def __init__(self, rate, dim):
        super().__init__()
        self.rate, self.dim = rate, dim

    def f(self, z):
        return self.rate * z


class DecayDynamics(DynamicsModel):
    """dz/dt = rate * z, registered for one test only (Euler with delta > 2 / |rate| diverges)."""

    def __init__(self, rate=-3.0, dim=4):
        self.rate, self.dim = float(rate), int(dim)

    def field(self):
        return DecayField(self.rate, self.dim)

    def params(self):
        return {"rate": self.rate, "dim": self.dim}

    def arrays(self):
        return {}

    def set_arrays(self, arrays):
        pass


@pytest.fixture
def decay_checkpoint(tmp_path):
    register("test_decay")(DecayDynamics)
    model = GestureModel(DecayDynamics(), Standardizer(np.zeros(4), np.ones(4)), "ok", None, {"train_clips": ["ok0"]})
    model.save(tmp_path / "ckpt" / "ok" / "test_decay")
    yield tmp_path / "ckpt"
    MODEL_REGISTRY.pop("test_decay")


def test_a_diverging_rollout_is_saved_with_its_non_finite_frames_masked(env, tmp_path, capsys, decay_checkpoint):
    # Euler's factor 1 - 3 delta = -2 per step: 2^k overflows to inf after about 1024 steps, then nan
    out = tmp_path / "d"
    code, _, err = run_main(["--gesture", "ok", "--model", "test_decay", "--solver", "euler", "--delta", "1", "--steps", "1100",
                             "--n", "2", "--checkpoints", decay_checkpoint, "--data", env / "states", "--out", out], capsys)
    assert code == 0, err
    assert "warning: 2 of 2 trajectories left the finite numbers (diverged)" in err
    ds = load_dataset(out / "trajectories")
    for clip in ds.clips:
        assert 1000 < clip.mask.sum() < 1100 and clip.mask[:1000].all() and not clip.mask[-1]
    assert json.loads((out / "rollout.json").read_text())["summary"]["diverged"] == ["ok_syn_000", "ok_syn_001"]
    # a stable step size does not warn
    code, _, err = run_main(["--gesture", "ok", "--model", "test_decay", "--delta", "0.5", "--n", "1", "--checkpoints", decay_checkpoint,
                             "--data", env / "states", "--out", tmp_path / "s"], capsys)
    assert code == 0 and "warning" not in err


def krr(argv):
    """The checkpoints here are the study's krr (cheap to fit); a test's own --model comes later and wins."""
    return ["--model", "krr", *argv]


def run_main(argv, capsys):
    return run_in_process(rollout_cmd.main, krr(argv), capsys)


def test_euler_with_delta_one_is_the_studys_map_through_the_files(env, tmp_path):
    out = tmp_path / "out"
    args = ["--gesture", "ok", "--solver", "euler", "--delta", "1", "--steps", "12", "--n", "4", "--sigma", "0.1", "--seed", "3",
            "--checkpoints", env / "ckpt", "--data", env / "hand", "--out", out]
    r = subprocess.run([sys.executable, "-m", "smashg_torch.rollout", *map(str, krr(args))], cwd=tmp_path, capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=120)
    assert r.returncode == 0, r.stderr
    ds = load_dataset(out / "trajectories")
    z = np.stack([c.extra["states_std"] for c in ds.clips])
    assert z.shape == (4, 13, 63)
    model = load_model(env / "ckpt" / "ok" / "krr")
    np.testing.assert_allclose(z, rollout(model, z[:, 0], steps=12, delta=1.0), atol=1e-10, rtol=0)
    step = z[:, 0]
    for t in range(12):
        step = model.step(step)
        np.testing.assert_allclose(z[:, t + 1], step, atol=1e-10, rtol=0)
    # and the starts are the training clips' first frames plus the seeded noise, as synthesize makes them
    starts = [c for c in load_dataset(env / "hand").clips if c.name in model.info["train_clips"]]
    np.testing.assert_allclose(z, synthesize(model, starts, n=4, sigma=0.1, steps=12, seed=3).z, atol=1e-10, rtol=0)


def test_rollout_output_round_trips_with_shapes_and_provenance(env, tmp_path, capsys):
    out = tmp_path / "out"
    code, stdout, err = run_main(["--gesture", "OK", "--solver", "rk4", "--delta", "0.5", "--steps", "10", "--n", "3",
                                  "--checkpoints", env / "ckpt", "--data", env / "hand", "--out", out], capsys)
    assert code == 0, err
    assert "wrote 3 trajectories of 11 frames" in stdout
    ds = load_dataset(out / "trajectories")
    model = load_model(env / "ckpt" / "ok" / "krr")
    hand = load_dataset(env / "hand")
    assert ds.kind == "hand" and ds.labels == ["ok"] and len(ds.clips) == 3
    for clip in ds.clips:
        assert clip.keypoints.shape == (11, 21, 3) and clip.mask.all()
        assert clip.extra["features"].shape == (11, 63) and clip.extra["states_std"].shape == (11, 63)
        np.testing.assert_allclose(clip.extra["features"], model.standardizer.inverse(clip.extra["states_std"]), atol=1e-9)
        # keypoints are the decoded features, the wrist held where it was in the start clip's first frame
        start = next(c for c in hand.clips if c.name == clip.provenance["start_clip"])
        np.testing.assert_allclose(clip.keypoints[:, 0], np.broadcast_to(start.keypoints[start.mask][0, 0], (11, 3)), atol=1e-12)
        np.testing.assert_allclose(clip.keypoints, decode(clip.extra["features"], root=clip.keypoints[:, 0]), atol=1e-12)
        p = clip.provenance
        assert p["solver"] == "rk4" and p["delta"] == 0.5 and p["steps"] == 10 and p["model"] == "krr"
        assert p["start_clip"] in model.info["train_clips"] and p["checkpoint"].endswith(os.path.join("ok", "krr"))
    cfg = json.loads((out / "rollout.json").read_text())
    assert cfg["solver"] == "rk4" and cfg["delta"] == 0.5 and cfg["steps"] == 10 and cfg["n"] == 3 and cfg["duration"] == 5.0
    assert cfg["model_params"]["gamma"] == 0.01 and cfg["start_source"] == "train_clips" and cfg["dim"] == 63
    assert cfg["command"].startswith("python -m smashg_torch.rollout --model krr --gesture OK")
    assert (out / "rollout.png").stat().st_size > 1000
    # every synthesis is checked for being a hand, beside the real start clips
    v = cfg["validity"]
    assert v["synthesis"]["n"] == 3 and v["synthesis"]["consistency"] < 1e-6 and v["real"]["palm_mm"] > 0
    assert v["synthesis"]["palm_mm"] < 3 * v["real"]["palm_mm"]
    assert "hand validity: palm rigidity" in stdout
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folder left
    # running again replaces the earlier output; a folder that is not one is refused
    assert run_main(["--gesture", "ok", "--n", "2", "--steps", "3", "--checkpoints", env / "ckpt", "--data", env / "hand", "--out", out], capsys)[0] == 0
    assert len(load_dataset(out / "trajectories").clips) == 2
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    code, _, err = run_main(["--gesture", "ok", "--checkpoints", env / "ckpt", "--data", env / "hand", "--out", tmp_path / "mine"], capsys)
    assert code == 2 and "refusing to replace it" in err and (tmp_path / "mine" / "notes.txt").read_text() == "keep"


def test_default_out_folder_and_dopri5(env, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_main(["--gesture", "ok", "--solver", "dopri5", "--delta", "0.25", "--steps", "4", "--n", "1",
                             "--checkpoints", env / "ckpt", "--data", env / "hand"], capsys)
    assert code == 0, err
    out = tmp_path / "runs" / "rollout" / "ok_krr_dopri5_d0.25"
    assert json.loads((out / "rollout.json").read_text())["rtol"] == 1e-7
    assert len(load_dataset(out / "trajectories").clips) == 1


def test_state_dataset_rollout_and_start_fallback(env, tmp_path, capsys):
    out = tmp_path / "s"
    code, _, err = run_main(["--gesture", "ok", "--solver", "midpoint", "--steps", "5", "--n", "2",
                             "--checkpoints", env / "ckpt_state", "--data", env / "states", "--out", out], capsys)
    assert code == 0, err
    ds = load_dataset(out / "trajectories")
    assert ds.kind == "state" and ds.dim == 4 and ds.clips[0].states.shape == (6, 4)
    code, _, err = run_main(["--gesture", "ok", "--steps", "2", "--n", "2", "--checkpoints", env / "ckpt_other",
                             "--data", env / "hand", "--out", tmp_path / "f"], capsys)
    assert code == 0, err
    cfg = json.loads((tmp_path / "f" / "rollout.json").read_text())
    assert cfg["start_source"] == "dataset" and cfg["start_clips"] == ["ok_000", "ok_001"]


BAD = [
    (["--model", "nosuch"], "unknown model 'nosuch'; available: "),
    (["--solver", "rk45"], "unknown solver 'rk45'; choose one of euler, midpoint, rk4, dopri5"),
    (["--gesture", "wave"], "unknown gesture 'wave'; {hand} has: paper, scissors, thumbs_up, ok, call_me, lets_drink (or 'all')"),
    (["--delta", "0"], "delta must be positive, got 0"),
    (["--delta", "-0.5"], "delta must be positive, got -0.5"),
    (["--delta", "fast"], "argument --delta: invalid float value: 'fast'"),
    (["--steps", "0"], "steps must be >= 1, got 0"),
    (["--n", "0"], "n must be >= 1, got 0"),
    (["--sigma", "-1"], "sigma must be >= 0"),
    (["--checkpoints", "{base}/nowhere"], "no trained 'krr' model for gesture 'ok' in {base}/nowhere/ok/krr; train it first: "
     "python -m smashg_torch.train gesture=ok model=krr data.path={hand} checkpoint_dir={base}/nowhere"),
    (["--checkpoints", "{base}/ckpt_6d"], "gives 66 hand features but the model has dimension 63"),
    (["--checkpoints", "{base}/ckpt_state"], "was trained on 4-D state trajectories, but {hand} holds hand keypoints"),
    (["--data", "{base}/states"], "was trained on hand features, but {base}/states holds 4-D state trajectories"),
    (["--checkpoints", "{base}/ckpt_state", "--data", "{base}/states5"], "expects 4-D states, but {base}/states5 holds 5-D states"),
    (["--checkpoints", "{base}/ckpt_state", "--data", "{base}/states_no_ok"], "{base}/states_no_ok has no clip of gesture 'ok'"),
    (["--data", "{base}/missing"], "{base}/missing: dataset not found"),
]


@pytest.mark.parametrize("extra,message", BAD, ids=[m[:30] for _, m in BAD])
def test_bad_input_is_one_clear_line_and_leaves_no_output(env, tmp_path, capsys, extra, message):
    fill = {"base": str(env), "hand": str(env / "hand")}
    argv = ["--gesture", "ok", "--checkpoints", env / "ckpt", "--data", env / "hand", "--out", tmp_path / "runs" / "out"]
    argv += [a.format(**fill) for a in extra]
    code, _, err = run_main(argv, capsys)
    assert code == 2
    assert message.format(**fill) in err and "Traceback" not in err
    assert err.startswith("error: ") and err.strip().count("\n") == 0
    assert not (tmp_path / "runs").exists()


def test_bad_input_from_the_shell(env, tmp_path):
    r = subprocess.run([sys.executable, "-m", "smashg_torch.rollout", "--gesture", "ok", "--model", "krr", "--checkpoints", "nowhere",
                        "--data", str(env / "hand")], cwd=tmp_path, capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=120)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0
    assert "train it first: python -m smashg_torch.train gesture=ok" in r.stderr
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- several gestures, given starts, labels


@pytest.fixture(scope="module")
def multi(env):
    """Models of 'ok' and 'scissors' (and the pooled 'all') on the hand data; models of a state
    dataset whose labels keep their case ('CShape', 'BendedLine')."""
    ds = load_dataset(env / "hand")
    train_idx, _ = split_holdout(ds, 1)
    for g, m in fit_models(ds, ["ok", "scissors"], "krr", spec=FeatureSpec(), train_idx=train_idx).items():
        m.save(env / "ckpt_multi" / g / "krr")
    cased = state_dataset(env / "cased", D=3, labels=("CShape", "BendedLine"))
    models = fit_models(load_dataset(cased), ["CShape", "BendedLine", "all"], "krr", spec=None)
    for g in ("CShape", "BendedLine"):
        models[g].save(env / "ckpt_cased" / g / "krr")
    models["all"].save(env / "ckpt_cased_pooled" / "all" / "krr")
    for g in ("CShape", "BendedLine"):
        models[g].save(env / "ckpt_cased_pooled" / g / "krr")
    return env


def test_several_gestures_go_to_one_subfolder_each_and_no_plot_writes_none(multi, tmp_path, capsys):
    out = tmp_path / "m"
    code, stdout, err = run_main(["--gesture", "OK,scissors", "--n", "2", "--steps", "3", "--no-plot",
                                  "--checkpoints", multi / "ckpt_multi", "--data", multi / "hand", "--out", out], capsys)
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["ok", "rollout.json", "scissors"]
    top = json.loads((out / "rollout.json").read_text())
    assert top["gestures"] == ["ok", "scissors"] and top["folders"] == {"ok": "ok", "scissors": "scissors"}
    for g in ("ok", "scissors"):
        ds = load_dataset(out / g / "trajectories")
        assert ds.labels == [g] and len(ds.clips) == 2 and ds.clips[0].keypoints.shape == (4, 21, 3)
        cfg = json.loads((out / g / "rollout.json").read_text())
        assert cfg["gesture"] == g and cfg["files"]["plot"] is None and cfg["checkpoint"].endswith(os.path.join(g, "krr"))
        assert all(c.provenance["start_clip"].startswith(g) for c in ds.clips)
    assert not list(out.rglob("*.png"))
    assert stdout.count("wrote 2 trajectories") == 2
    # a single gesture keeps the flat layout, and --no-plot works there too
    code, _, err = run_main(["--gesture", "ok", "--n", "1", "--steps", "2", "--no-plot", "--checkpoints", multi / "ckpt_multi",
                             "--data", multi / "hand", "--out", tmp_path / "one"], capsys)
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "one").iterdir()) == ["rollout.json", "trajectories"]


def test_all_is_every_label_plus_the_pooled_model_if_trained(multi, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_main(["--gesture", "all", "--n", "1", "--steps", "2", "--no-plot", "--checkpoints", multi / "ckpt_cased",
                             "--data", multi / "cased"], capsys)
    assert code == 0, err
    out = tmp_path / "runs" / "rollout" / "all_krr_euler_d1"
    assert json.loads((out / "rollout.json").read_text())["gestures"] == ["CShape", "BendedLine"]
    code, _, err = run_main(["--gesture", "all", "--n", "1", "--steps", "2", "--no-plot", "--checkpoints", multi / "ckpt_cased_pooled",
                             "--data", multi / "cased", "--out", tmp_path / "p"], capsys)
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == ["BendedLine", "CShape", "all", "rollout.json"]
    assert json.loads((tmp_path / "p" / "all" / "rollout.json").read_text())["gesture"] == "all"


def test_labels_are_case_preserving_and_friendly_spellings_must_be_unambiguous(multi, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for spelling in ("CShape", "cshape"):
        code, _, err = run_main(["--gesture", spelling, "--n", "1", "--steps", "2", "--no-plot", "--checkpoints", multi / "ckpt_cased",
                                 "--data", multi / "cased"], capsys)
        assert code == 0, err
        cfg = json.loads((tmp_path / "runs" / "rollout" / "CShape_krr_euler_d1" / "rollout.json").read_text())
        assert cfg["gesture"] == "CShape" and cfg["checkpoint"].endswith(os.path.join("CShape", "krr"))
    state_dataset(tmp_path / "twin", D=3, labels=("CShape", "cshape"))
    code, _, err = run_main(["--gesture", "CSHAPE", "--checkpoints", multi / "ckpt_cased", "--data", tmp_path / "twin",
                             "--out", tmp_path / "x"], capsys)
    assert code == 2 and "gesture 'CSHAPE' is ambiguous: it matches CShape, cshape" in err and err.count("\n") == 1
    assert not (tmp_path / "x").exists()


def test_start_from_named_clips(multi, tmp_path, capsys):
    out = tmp_path / "c"
    code, _, err = run_main(["--gesture", "ok", "--clips", "ok_002,scissors_000", "--sigma", "0", "--steps", "3", "--no-plot",
                             "--checkpoints", multi / "ckpt_multi", "--data", multi / "hand", "--out", out], capsys)
    assert code == 0, err
    ds = load_dataset(out / "trajectories")
    hand = {c.name: c for c in load_dataset(multi / "hand").clips}
    model = load_model(multi / "ckpt_multi" / "ok" / "krr")
    assert [c.provenance["start_clip"] for c in ds.clips] == ["ok_002", "scissors_000"]  # one trajectory per clip
    for clip in ds.clips:
        first = hand[clip.provenance["start_clip"]]
        z0 = model.standardizer.transform(clip_states(first, FeatureSpec())[0])
        np.testing.assert_allclose(clip.extra["states_std"][0], z0, atol=1e-10)
        assert clip.provenance["start_source"] == "clips"
    assert json.loads((out / "rollout.json").read_text())["start_source"] == "clips"
    code, _, err = run_main(["--gesture", "ok", "--clips", "ok_002,nope", "--checkpoints", multi / "ckpt_multi", "--data", multi / "hand",
                             "--out", tmp_path / "bad"], capsys)
    assert code == 2 and "--clips: no clip 'nope' in" in err and "ok_000" in err and not (tmp_path / "bad").exists()


def test_start_from_a_file_of_states_or_keypoints(multi, env, tmp_path, capsys):
    hand = load_dataset(multi / "hand")
    model = load_model(multi / "ckpt_multi" / "ok" / "krr")
    kp = np.stack([c.keypoints[0] for c in hand.by_label("ok")[:3]])
    np.savez(tmp_path / "kp.npz", keypoints=kp)
    feats = np.stack([clip_states(c, FeatureSpec())[0] for c in hand.by_label("ok")[:2]])
    np.savez(tmp_path / "f.npz", feats)
    for name, n in (("kp.npz", 3), ("f.npz", 2)):
        out = tmp_path / name.split(".")[0]
        code, _, err = run_main(["--gesture", "ok", "--starts", tmp_path / name, "--sigma", "0", "--steps", "2", "--no-plot",
                                 "--checkpoints", multi / "ckpt_multi", "--data", multi / "hand", "--out", out], capsys)
        assert code == 0, err
        ds = load_dataset(out / "trajectories")
        assert len(ds.clips) == n and ds.clips[0].provenance["starts_file"] == str(tmp_path / name)
        z = np.stack([c.extra["states_std"][0] for c in ds.clips])
        np.testing.assert_allclose(model.standardizer.inverse(z), feats if n == 2 else np.stack(
            [clip_states(c, FeatureSpec())[0] for c in hand.by_label("ok")[:3]]), atol=1e-8)
        if name == "kp.npz":  # the wrist stays where the start put it
            np.testing.assert_allclose(ds.clips[1].keypoints[:, 0], np.broadcast_to(kp[1, 0], (3, 3)), atol=1e-12)
    # state models: raw states (N, D), used as they are
    np.savez(tmp_path / "s.npz", states=np.array([[0.1, 0.2, 0.3, 0.4], [1.0, 0.0, -1.0, 0.5]]))
    code, _, err = run_main(["--gesture", "ok", "--starts", tmp_path / "s.npz", "--sigma", "0", "--n", "3", "--steps", "2",
                             "--no-plot", "--checkpoints", env / "ckpt_state", "--data", env / "states", "--out", tmp_path / "s"], capsys)
    assert code == 0, err
    ds = load_dataset(tmp_path / "s" / "trajectories")
    assert len(ds.clips) == 3  # --n cycles through the starts
    np.testing.assert_allclose(ds.clips[2].states[0], [0.1, 0.2, 0.3, 0.4], atol=1e-12)


STARTS_BAD = [
    ("states", np.zeros((2, 5)), "state", "start states have D=5, but the model expects 4-D states"),
    ("states", np.zeros(4), "state", "must be raw states (N, D) or hand keypoints (N, 21, 3), got shape (4,)"),
    ("keypoints", np.zeros((2, 21, 2)), "hand", "got shape (2, 21, 2)"),
    ("keypoints", np.zeros((2, 21, 3)), "state", "holds hand keypoints, but the model was trained on 4-D state trajectories"),
    ("states", np.zeros((2, 10)), "hand", "start states have D=10, but the model expects 63 raw hand features"),
    ("states", np.full((1, 4), np.nan), "state", "start states contain NaN or infinite values"),
    ("two", None, "state", "give one array, or one named 'keypoints' or 'states'; found a, b"),
    ("missing", None, "state", "start states file not found"),
    ("keypoints", np.zeros((2, 21, 3)), "hand", ""),  # all joints on the wrist: a degenerate palm
]


@pytest.mark.parametrize("key,arr,kind,message", STARTS_BAD, ids=[f"{m[:25]}-{k}" for k, _, _, m in STARTS_BAD])
def test_bad_start_files_are_one_clear_line(env, tmp_path, capsys, key, arr, kind, message):
    path = tmp_path / "starts.npz"
    if key == "two":
        np.savez(path, a=np.zeros((1, 4)), b=np.zeros((1, 4)))
    elif key != "missing":
        np.savez(path, **{key: arr})
    ckpt, data = (env / "ckpt_state", env / "states") if kind == "state" else (env / "ckpt", env / "hand")
    code, _, err = run_main(["--gesture", "ok", "--starts", path, "--checkpoints", ckpt, "--data", data,
                             "--out", tmp_path / "o"], capsys)
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err
    assert message in err and (message or "starts[0]" in err)
    assert not (tmp_path / "o").exists()


def test_clips_and_starts_together_are_refused(env, tmp_path, capsys):
    code, _, err = run_main(["--gesture", "ok", "--clips", "ok_000", "--starts", tmp_path / "s.npz", "--checkpoints", env / "ckpt",
                             "--data", env / "hand", "--out", tmp_path / "o"], capsys)
    assert code == 2 and "give --clips or --starts, not both" in err


# --------------------------------------------------------------------------- --mix: a weighted sum of fields


def test_a_mix_with_weight_one_is_the_gestures_own_rollout_through_the_files(multi, tmp_path, capsys):
    common = ["--n", "3", "--steps", "8", "--solver", "rk4", "--seed", "4", "--no-plot", "--no-validity",
              "--checkpoints", multi / "ckpt_multi", "--data", multi / "hand"]
    code, _, err = run_main(["--gesture", "ok", "--out", tmp_path / "single", *common], capsys)
    assert code == 0, err
    code, stdout, err = run_main(["--mix", "ok:1,scissors:0", "--out", tmp_path / "mix", *common], capsys)
    assert code == 0, err
    single, mixed = load_dataset(tmp_path / "single" / "trajectories"), load_dataset(tmp_path / "mix" / "trajectories")
    for a, b in zip(single.clips, mixed.clips):
        assert np.array_equal(a.extra["states_std"], b.extra["states_std"]) and np.array_equal(a.keypoints, b.keypoints)
    assert mixed.labels == ["ok1+scissors0"]
    config = json.loads((tmp_path / "mix" / "rollout.json").read_text())
    assert config["model_params"]["mix"] == {"ok": 1.0, "scissors": 0.0} and config["gesture"] == "ok1+scissors0"


def test_an_even_mix_steps_along_the_average_field(multi, tmp_path, capsys):
    out = tmp_path / "even"
    code, _, err = run_main(["--mix", "ok:0.5,scissors:0.5", "--n", "2", "--steps", "3", "--solver", "euler", "--no-plot",
                             "--checkpoints", multi / "ckpt_multi", "--data", multi / "hand", "--out", out], capsys)
    assert code == 0, err
    z = np.stack([c.extra["states_std"] for c in load_dataset(out / "trajectories").clips])
    ok, sc = load_model(multi / "ckpt_multi" / "ok" / "krr"), load_model(multi / "ckpt_multi" / "scissors" / "krr")
    for t in range(3):
        np.testing.assert_allclose(z[:, t + 1], z[:, t] + 0.5 * (ok.f(z[:, t]) + sc.f(z[:, t])), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("extra, message", [
    (["--mix", "ok:0.5,scissors:0.6"], "--mix: weights must sum to 1, got 0.5 + 0.6 = 1.1"),
    (["--mix", "ok:0.5,rock:0.5"], "--mix: unknown gesture 'rock'"),
    (["--mix", "ok:1.5,scissors:-0.5"], "weights must be finite and >= 0"),
    (["--mix", "ok=1"], "is not LABEL:WEIGHT"),
    (["--mix", "ok:1", "--gesture", "ok"], "give --gesture or --mix, not both"),
    ([], "give --gesture (a label, a list of labels or 'all') or --mix"),
])
def test_bad_mixes_are_one_clear_line_and_leave_no_output(multi, tmp_path, capsys, extra, message):
    out = tmp_path / "bad"
    code, _, err = run_main([*extra, "--checkpoints", multi / "ckpt_multi", "--data", multi / "hand", "--out", out], capsys)
    assert code == 2
    lines = [x for x in err.splitlines() if x.startswith("error:")]
    assert len(lines) == 1 and message in lines[0], err
    assert not out.exists()
