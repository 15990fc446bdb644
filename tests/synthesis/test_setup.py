"""What rollout and compare start from: the checkpoint, its data and start clips, the checks before any work."""
import numpy as np
import pytest

from smashg_torch.data import load_dataset
from smashg_torch.errors import ConfigError, SmashgError
from smashg_torch.features import FeatureSpec, clip_states
from smashg_torch.synthesis import synthesize
from smashg_torch.synthesis import setup as S


def test_load_setup_starts_from_the_checkpoints_training_clips(small_krr):
    st = S.load_setup("OK", "krr", str(small_krr / "ckpt"), str(small_krr / "hand"))
    assert st.gesture == "ok" and st.start_source == "train_clips" and st.model_dir == small_krr / "ckpt" / "ok" / "krr"
    assert [c.name for c in st.starts] == list(st.model.info["train_clips"]) and st.spec == FeatureSpec()
    assert len(st.feature_names()) == st.model.dim == 63
    z = st.standardised(st.starts[:1])[0]
    np.testing.assert_allclose(z, st.model.standardizer.transform(clip_states(st.starts[0], st.spec)))
    assert set(st.frames_by_label()) == set(st.dataset.labels)
    # the starts are synthesize's first frames, noise included
    z0 = S.start_states(st, 3, 0.1, 7)
    np.testing.assert_allclose(z0, synthesize(st.model, st.starts, n=3, sigma=0.1, steps=2, seed=7).z[:, 0], atol=1e-12)
    assert S.max_abs(np.array([[1.0, -4.0], [np.nan, 9.0]])) == 4.0


def test_load_setup_errors_name_the_fix(small_krr):
    with pytest.raises(SmashgError, match="train it first: python -m smashg_torch.train gesture=ok model=krr data.path=.* checkpoint_dir="):
        S.load_setup("ok", "krr", str(small_krr / "nowhere"), str(small_krr / "hand"))
    with pytest.raises(SmashgError, match="gives 66 hand features but the model has dimension 63"):
        S.load_setup("ok", "krr", str(small_krr / "ckpt_6d"), str(small_krr / "hand"))
    with pytest.raises(SmashgError, match="was trained on 4-D state trajectories, but .* holds hand keypoints"):
        S.load_setup("ok", "krr", str(small_krr / "ckpt_state"), str(small_krr / "hand"))
    assert S.train_command("ok", "eflow", S.DEFAULT_CHECKPOINTS, S.DEFAULT_DATA) == "python -m smashg_torch.train gesture=ok"
    assert S.train_command("ok", "krr", S.DEFAULT_CHECKPOINTS, S.DEFAULT_DATA) == "python -m smashg_torch.train gesture=ok model=krr"
    assert S.train_command("ok", "gp", "ck", "d") == "python -m smashg_torch.train gesture=ok model=gp data.path=d checkpoint_dir=ck"


def test_gesture_lists_clips_and_start_files(small_krr, tmp_path):
    ds = load_dataset(small_krr / "hand")
    assert S.resolve_gesture_list("ok", ds, "here", "krr", str(small_krr / "ckpt")) == (["ok"], False)
    assert S.resolve_gesture_list("OK, scissors,ok", ds, "here", "krr", str(small_krr / "ckpt")) == (["ok", "scissors"], True)
    assert S.resolve_gesture_list("all", ds, "here", "krr", str(small_krr / "ckpt")) == (list(ds.labels), True)
    with pytest.raises(ConfigError, match="--gesture: give a label"):
        S.resolve_gesture_list(" , ", ds, "here", "krr", "ck")
    assert [c.name for c in S.named_clips("ok_001, ok_000", ds, "here")] == ["ok_001", "ok_000"]
    with pytest.raises(SmashgError, match="--clips: no clip 'nope' in here; it has: "):
        S.named_clips("nope", ds, "here")
    st = S.load_setup("ok", "krr", str(small_krr / "ckpt_state"), str(small_krr / "states"))
    np.savez(tmp_path / "s.npz", states=np.arange(8.0).reshape(2, 4))
    clips = S.read_start_clips(tmp_path / "s.npz", st.dataset, st.model, st.spec, "ok")
    assert [c.name for c in clips] == ["s[0]", "s[1]"] and clips[1].states.tolist() == [[4.0, 5.0, 6.0, 7.0]]


@pytest.mark.parametrize("check,args,message", [
    (S.check_solver, ("rk45",), "unknown solver 'rk45'"),
    (S.check_positive, ("delta", 0.0), "delta must be positive, got 0"),
    (S.check_starts, (0, 0.1), "n must be >= 1, got 0"),
    (S.check_starts, (S.MAX_N + 1, 0.1), f"n must be <= {S.MAX_N}"),
    (S.check_starts, (1, 0.1, -1), "seed must be an integer in 0 .. 4294967295"),
    (S.check_starts, (1, float("nan")), "sigma must be >= 0"),
    (S.check_tolerance, ("rtol", 1e-300), "rtol must be >= 1e-12, got 1e-300"),
    (S.check_steps, (11, 10), r"steps must be <= 10 \(raise the limit with --max-steps\), got 11"),
    (S.check_steps, (1, 0), "max-steps must be >= 1, got 0"),
    (S.check_values, (10**6, 10**3, 63), "use fewer --n or --steps"),
])
def test_checks_before_any_work(check, args, message):
    with pytest.raises(ConfigError, match=message):
        check(*args)
