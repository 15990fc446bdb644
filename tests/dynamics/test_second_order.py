"""The second-order state y = (x, v): its round trip, its field's discrete map, checkpoints, rollouts in positions."""
import json

import numpy as np
import pytest
import torch

from smashg_torch.data import Clip, Dataset, load_dataset
from smashg_torch.dynamics import integrate, load_model
from smashg_torch.dynamics.fitting import fit_models
from smashg_torch.dynamics.second_order import (SecondOrderField, check_order, model_clip_states, positions,
                                                rebuild_positions, velocity_target, with_velocity)
from smashg_torch.errors import ConfigError, SmashgError
from smashg_torch.features import FeatureSpec, clip_states, split_holdout


def _state_dataset(rng, T=25, D=3):
    clips = []
    for label in ("a", "b"):
        for i in range(3):
            x = np.cumsum(0.2 * rng.normal(size=(T, D)), axis=0) + np.sin(np.linspace(0, 3, T))[:, None]
            clips.append(Clip(f"{label}{i}", label, np.ones(T, bool), states=x, handedness="unknown"))
    return Dataset(clips, ["a", "b"])


def test_round_trip_clip_to_position_velocity_and_back(rng):
    x = rng.normal(size=(12, 4))
    mask = np.ones(12, bool)
    mask[[5, 6]] = False  # a gap
    x[~mask] = np.nan
    y = with_velocity(x)
    assert y.shape == (12, 8)
    valid = np.isfinite(y).all(axis=1)
    # defined where frame t and t+1 are both valid: not before the gap, not on the last frame
    assert valid.tolist() == [True, True, True, True, False, False, False, True, True, True, True, False]
    np.testing.assert_array_equal(positions(y, 2)[valid], x[valid])  # exactly the clip's positions
    np.testing.assert_array_equal(y[valid, 4:], (x[1:] - x[:-1])[valid[:-1]])  # the forward difference
    # the velocities alone rebuild the clip on every valid frame with a valid neighbour
    back = rebuild_positions(y)
    ok = np.isfinite(back).all(axis=1)
    assert ok.tolist() == mask.tolist()
    np.testing.assert_allclose(back[ok], x[ok], rtol=0, atol=1e-12)
    assert positions(x, 1) is x


def test_hand_clip_second_order_state(small_krr):
    ds = load_dataset(small_krr / "hand")
    clip = ds.clips[0]

    class M:  # anything with feature_spec and order
        feature_spec, order = FeatureSpec().to_dict(), 2

    y = model_clip_states(M, clip)
    x = clip_states(clip, FeatureSpec())
    assert y.shape == (len(clip), 2 * 63)
    np.testing.assert_array_equal(y[:-1, :63], x[:-1])
    np.testing.assert_allclose(y[:-1, 63:], np.diff(x, axis=0), rtol=0, atol=0)
    assert np.isnan(y[-1]).all()


@pytest.mark.parametrize("bad", [0, 3, "2", True, 1.5])
def test_bad_order_is_one_config_error(bad):
    with pytest.raises(ConfigError, match="state.order must be one of 1, 2"):
        check_order(bad)


@pytest.mark.parametrize("target", ["next", "rate"])
def test_euler_delta_one_is_the_documented_discrete_map(rng, target):
    ds = _state_dataset(rng)
    model = fit_models(ds, ["a"], "krr", spec=None, order=2, velocity_target=target)["a"]
    assert model.order == 2 and model.dim == 6 and model.position_dim == 3 and model.velocity_target == target
    std = model.standardizer
    z0 = std.transform(with_velocity(ds.clips[0].states)[:1])
    z = integrate(model.field(), z0, steps=4, delta=1.0, solver="euler").detach().numpy()[0]
    # x[t+1] = x[t] + v[t]; v[t+1] = v[t] + a(x[t], v[t]) (rate: a is the model's velocity half o_v)
    # or v[t+1] = o_v (next: the next velocity), in raw units
    y = [std.inverse(z0)[0]]
    for _ in range(4):
        o_v = model.dynamics.f(std.transform(y[-1][None]))[0, 3:]
        v = y[-1][3:] + o_v * std.scale[3:] if target == "rate" else o_v * std.scale[3:] + std.mean[3:]
        y.append(np.concatenate([y[-1][:3] + y[-1][3:], v]))
    np.testing.assert_allclose(std.inverse(z), np.stack(y), rtol=0, atol=1e-9)
    # the numpy step (the study's map) is the same map, and delta scales both halves
    np.testing.assert_allclose(model.step(z[:1]), z[1:2], rtol=0, atol=1e-9)
    half = std.inverse(model.step(z0, delta=0.5))[0]
    np.testing.assert_allclose(half[:3], y[0][:3] + 0.5 * y[0][3:], rtol=0, atol=1e-9)
    # the field's position half is exactly the velocity, whatever the model learnt there
    rate = model.field().f(torch.as_tensor(z[:3])).detach().numpy()[:, :3] * std.scale[:3]
    np.testing.assert_allclose(rate, std.inverse(z[:3])[:, 3:], rtol=0, atol=1e-9)
    # on the training pairs, one step predicts the next state (the fit learnt what it should)
    zc = std.transform(with_velocity(ds.clips[0].states))
    ok = np.isfinite(zc).all(axis=1)
    pair = ok[:-1] & ok[1:]
    err = np.abs(model.step(zc[:-1][pair]) - zc[1:][pair])[:, 3:].mean()
    assert err < 0.8 * np.abs(zc[1:][pair] - zc[:-1][pair])[:, 3:].mean()  # vs "the velocity stays"


def test_velocity_target_choices():
    assert velocity_target("auto", "euler") == "next" and velocity_target("auto", "rk4") == "rate"
    with pytest.raises(ConfigError, match="needs a model fitted on pairs"):
        velocity_target("next", "rk4")
    with pytest.raises(ConfigError, match="must be one of auto, next, rate"):
        velocity_target("fast", "euler")


def test_second_order_field_needs_matching_even_dimension():
    class Inner(torch.nn.Module):
        dim = 3

    with pytest.raises(ValueError, match="even dimension"):
        SecondOrderField(Inner(), np.zeros(3), np.ones(3))


def test_checkpoint_records_the_order(rng, tmp_path):
    ds = _state_dataset(rng)
    model = fit_models(ds, ["a"], "krr", spec=None, order=2)["a"]
    model.save(tmp_path / "m")
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    assert meta["order"] == 2 and meta["dim"] == 6 and meta["info"]["order"] == 2 and meta["velocity_target"] == "next"
    back = load_model(tmp_path / "m")
    assert back.order == 2 and back.velocity_target == "next"
    z = rng.normal(size=(5, 6))
    np.testing.assert_allclose(back.f(z), model.f(z), rtol=0, atol=1e-12)
    # a checkpoint saved before the order was recorded is first order; a bad order is refused
    for value, ok in ((None, 1), (3, None), ("2", None)):
        m = dict(meta)
        if value is None:
            m.pop("order")
        else:
            m["order"] = value
        (tmp_path / "m" / "model.json").write_text(json.dumps(m))
        if ok is None:
            with pytest.raises(SmashgError, match="'order' must be 1 or 2"):
                load_model(tmp_path / "m")
        else:
            assert load_model(tmp_path / "m").order == ok


def test_rollout_of_a_second_order_checkpoint_gives_positions(small_krr, tmp_path):
    from smashg_torch.synthesis import synthesize
    from smashg_torch.synthesis.run import RolloutSettings, run_rollouts

    ds = load_dataset(small_krr / "hand")
    train_idx, _ = split_holdout(ds, 1)
    first = load_model(small_krr / "ckpt" / "ok" / "krr")
    second = fit_models(ds, ["ok"], "krr", spec=FeatureSpec(), train_idx=train_idx, order=2)["ok"]
    second.save(tmp_path / "ckpt" / "ok" / "krr")
    starts = ds.by_label("ok")
    a = synthesize(first, starts, n=2, steps=6, sigma=0.0)
    b = synthesize(load_model(tmp_path / "ckpt" / "ok" / "krr"), starts, n=2, steps=6, sigma=0.0)
    assert b.keypoints.shape == a.keypoints.shape == (2, 7, 21, 3)
    assert b.states.shape == a.states.shape == (2, 7, 63) and b.z.shape == (2, 7, 126)
    # its first step lands exactly on the start clip's second frame (x + v)
    x = clip_states(starts[0], FeatureSpec())
    np.testing.assert_allclose(b.states[0, :2], x[:2], rtol=0, atol=1e-9)
    # the rollout command's library call writes hands of the dataset format, as for order 1
    out = tmp_path / "r"
    run_rollouts(RolloutSettings("ok", model="krr", n=2, steps=5, no_plot=True, checkpoints=str(tmp_path / "ckpt"),
                                 data=str(small_krr / "hand"), out=str(out)), "test")
    clips = load_dataset(out / "trajectories").clips
    assert len(clips) == 2 and clips[0].keypoints.shape == (6, 21, 3) and clips[0].extra["features"].shape == (6, 63)
    assert np.isfinite(clips[0].keypoints).all()


def test_train_and_evaluate_configs_read_the_state():
    from smashg_torch.config import compose
    from smashg_torch.dynamics.checkpoints import state_config

    for name in ("train", "evaluate"):
        assert state_config(compose(name, [])) == {"order": 1, "velocity_target": "auto"}
        assert state_config(compose(name, ["state.order=2", "state.velocity_target=rate"])) == {"order": 2, "velocity_target": "rate"}
        for bad, message in (("state.order=3", "state.order must be one of 1, 2"),
                             ("state.velocity_target=fast", "must be one of auto, next, rate"),
                             ("+state.speed=1", "unknown state setting")):
            with pytest.raises(ConfigError, match=message):
                state_config(compose(name, [bad]))


def test_a_starts_file_starts_a_second_order_model_at_rest(rng, tmp_path):
    from smashg_torch.data import save_dataset
    from smashg_torch.synthesis.run import RolloutSettings, run_rollouts

    ds = _state_dataset(rng)
    save_dataset(ds, tmp_path / "data")
    fit_models(ds, ["a"], "krr", spec=None, order=2)["a"].save(tmp_path / "ckpt" / "a" / "krr")
    np.savez(tmp_path / "starts.npz", states=np.array([[0.5, -0.2, 1.0]]))  # positions only (D = 3)
    out = tmp_path / "r"
    run_rollouts(RolloutSettings("a", model="krr", n=1, sigma=0.0, steps=3, no_plot=True, checkpoints=str(tmp_path / "ckpt"),
                                 data=str(tmp_path / "data"), starts=str(tmp_path / "starts.npz"), out=str(out)), "test")
    clip = load_dataset(out / "trajectories").clips[0]
    assert clip.states.shape == (4, 3)
    np.testing.assert_allclose(clip.states[:2], [[0.5, -0.2, 1.0]] * 2, rtol=0, atol=1e-12)  # v = 0: the first step stays
    with pytest.raises(SmashgError, match="expects 3-D states"):
        np.savez(tmp_path / "bad.npz", states=np.zeros((1, 6)))
        run_rollouts(RolloutSettings("a", model="krr", n=1, no_plot=True, checkpoints=str(tmp_path / "ckpt"), data=str(tmp_path / "data"),
                                     starts=str(tmp_path / "bad.npz"), out=str(tmp_path / "r2")), "test")


def test_likelihood_recognition_scores_the_targets_the_model_was_fitted_on(rng):
    from smashg_torch.analysis.evaluation import standardised_states
    from smashg_torch.analysis.recognition import log_likelihood_score
    from smashg_torch.dynamics.second_order import next_velocity_pairs

    ds = _state_dataset(rng, T=15, D=2)
    model = fit_models(ds, ["a"], "gp", {"method": "exact", "epochs": 5}, spec=None, order=2)["a"]
    assert model.velocity_target == "next"
    clip = ds.clips[0]
    z = standardised_states(model, clip)
    ok = np.isfinite(z).all(axis=1)
    pair = ok[:-1] & ok[1:]
    X, Y = z[:-1][pair], z[1:][pair]
    fitted = model.dynamics.log_likelihood(X, next_velocity_pairs(X, Y)).mean()
    assert log_likelihood_score(model, clip) == pytest.approx(fitted)
    assert fitted > model.dynamics.log_likelihood(X, Y).mean()  # the raw pairs are not what it predicts
