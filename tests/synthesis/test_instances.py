import numpy as np
import pytest

from smashg_torch.data import Clip, Dataset, load_dataset, save_dataset
from smashg_torch.dynamics import Standardizer, transition_pairs
from smashg_torch.errors import SmashgError
from smashg_torch.synthesis import rollout, synthesize
from smashg_torch.dynamics.fitting import fit_models


def state_dataset(rng, n=4, T=25):
    clips = []
    for label, rate in (("slow", 0.9), ("fast", 0.7)):
        for i in range(n):
            y = [np.array([2.0, -1.0, 0.5]) + 0.1 * rng.normal(size=3)]
            for _ in range(T - 1):
                y.append(rate * y[-1] + 0.01 * rng.normal(size=3))
            clips.append(Clip(f"{label}_{i}", label, np.ones(T, bool), states=np.array(y), handedness="unknown"))
    return Dataset(clips, ["slow", "fast"])


def test_delta_one_equals_the_discrete_map(rng):
    ds = state_dataset(rng)
    model = fit_models(ds, ["slow"], spec=None)["slow"]
    z0 = rng.normal(size=(3, 3))
    traj = rollout(model, z0, steps=4, delta=1.0)
    z = z0
    for t in range(4):
        z = z + model.f(z)  # y[t+1] = y[t] + f(y[t]), the study's map
        np.testing.assert_array_equal(traj[:, t + 1], z)
    half = rollout(model, z0, steps=1, delta=0.5)
    np.testing.assert_allclose(half[:, 1], z0 + 0.5 * model.f(z0))


def test_synthesis_is_deterministic_under_a_seed(rng):
    ds = state_dataset(rng)
    model = fit_models(ds, ["fast"], spec=None)["fast"]
    a = synthesize(model, ds.by_label("fast"), n=4, seed=7)
    b = synthesize(model, ds.by_label("fast"), n=4, seed=7)
    c = synthesize(model, ds.by_label("fast"), n=4, seed=8)
    assert np.array_equal(a.z, b.z) and not np.allclose(a.z, c.z)
    # noise of the asked size around the clips' first frames, in standardised units
    first = np.stack([model.standardizer.transform(ds.by_label("fast")[i % 4].states[0]) for i in range(4)])
    big = synthesize(model, ds.by_label("fast"), n=400, sigma=0.1, seed=1)
    noise = big.z[:, 0] - np.concatenate([first] * 100)
    assert 0.08 < noise.std() < 0.12
    assert np.array_equal(a.starts, [c.name for c in ds.by_label("fast")])


def test_synthesis_converges_like_the_data(rng):
    ds = state_dataset(rng)
    models = fit_models(ds, ["slow", "fast"], spec=None)
    syn = synthesize(models["fast"], ds.by_label("fast"), n=3, sigma=0.0, steps=24)
    truth = np.stack([c.states for c in ds.by_label("fast")[:3]])
    # rolled out from the clips' own first frames, the model tracks them closely in raw units,
    # far closer than standing still at the first frame would
    err = np.abs(syn.states - truth).mean()
    assert err < 0.1 * np.abs(truth[:, 0]).mean()
    assert err < 0.2 * np.abs(truth[:, :1] - truth).mean()


def test_synthesis_written_in_dataset_format(rng, tmp_path):
    ds = state_dataset(rng)
    model = fit_models(ds, ["slow"], spec=None)["slow"]
    syn = synthesize(model, ds.by_label("slow"), n=2, steps=5, delta=0.5)
    save_dataset(syn.to_dataset(), tmp_path / "syn")
    back = load_dataset(tmp_path / "syn")
    assert back.kind == "state" and len(back.clips) == 2 and back.clips[0].states.shape == (6, 3)
    assert back.clips[0].provenance["delta"] == 0.5
    np.testing.assert_allclose(back.clips[1].extra["states_std"], syn.z[1])


@pytest.mark.parametrize("kw,msg", [({"steps": 0}, "steps"), ({"delta": 0.0}, "delta"), ({"delta": -1}, "delta")])
def test_bad_rollout_arguments(rng, kw, msg):
    ds = state_dataset(rng)
    model = fit_models(ds, ["slow"], spec=None)["slow"]
    with pytest.raises(SmashgError, match=msg):
        rollout(model, np.zeros((1, 3)), **{"steps": 3, "delta": 1.0, **kw})
    with pytest.raises(SmashgError, match="D=2"):
        rollout(model, np.zeros((1, 2)))


def test_shared_standardizer(rng):
    ds = state_dataset(rng)
    models = fit_models(ds, ["slow", "fast", "all"], spec=None)
    std = Standardizer.fit(np.concatenate([c.states for c in ds.clips]))
    for m in models.values():
        np.testing.assert_allclose(m.standardizer.mean, std.mean)
    X, _ = transition_pairs([std.transform(c.states) for c in ds.clips])
    assert models["all"].info["pairs"] == len(X)


@pytest.mark.parametrize("solver", ["euler", "rk4"])
def test_synthesis_with_a_solver(rng, solver):
    ds = state_dataset(rng)
    model = fit_models(ds, ["slow"], spec=None)["slow"]
    a = synthesize(model, ds.by_label("slow"), n=3, steps=10, delta=0.5, seed=2)
    b = synthesize(model, ds.by_label("slow"), n=3, steps=10, delta=0.5, seed=2, solver=solver)
    if solver == "euler":  # the same map, computed by torchdiffeq
        np.testing.assert_allclose(b.z, a.z, atol=1e-10)
    else:  # a different integrator of the same field: close, not equal
        assert 0 < np.abs(b.z - a.z).max() < 0.5
    assert b.to_dataset().clips[0].provenance["solver"] == solver


@pytest.mark.parametrize("gesture", ["ok", "call_me"])
def test_encode_of_every_synthesised_hand_equals_its_features(gesture):
    # the synthesised keypoints are the decoded states: encoding them back must give the
    # states again, with the default start noise too (noise must not move features that no
    # hand can have, such as the index knuckle off the palm frame's x axis)
    from smashg_torch.data.synthetic import generate_dataset
    from smashg_torch.features import FeatureSpec, encode

    ds = generate_dataset(n_clips=3, seed=2, gestures=(gesture,))
    model = fit_models(ds, [gesture], "krr", spec=FeatureSpec())[gesture]
    syn = synthesize(model, ds.by_label(gesture), n=4, steps=10, seed=3)
    assert syn.sigma == 0.1 and syn.keypoints.shape == (4, 11, 21, 3)
    back = encode(syn.keypoints, FeatureSpec(**model.feature_spec))
    dev = np.abs(back - syn.states).max(axis=(0, 1))
    names = FeatureSpec(**model.feature_spec).names()
    assert dev.max() < 1e-6, {names[i]: float(dev[i]) for i in np.flatnonzero(dev >= 1e-6)}
