"""Posterior sampling: the GP's step-variance hook, sampled rollouts (reproducible by seed,
spread that grows with the variance, the noise scheme's exact variances), through synthesize."""
import numpy as np
import pytest
import torch
from support.posterior import known_model, linear_clips

from smashg_torch.data import Dataset
from smashg_torch.dynamics.fitting import fit_models
from smashg_torch.errors import ConfigError, SmashgError
from smashg_torch.synthesis import rollout, synthesize
from smashg_torch.synthesis.posterior import check_sampling, has_posterior, sample_rollout, transition_std

A = np.array([[-0.1, 0.05], [-0.05, -0.1]])


@pytest.fixture(scope="module")
def gp():
    """A GP (exact) on 3 clips of a noisy 2-D linear system."""
    torch.set_num_threads(1)
    clips = linear_clips(A, 0.1, n_clips=3, T=40, seed=0)
    ds = Dataset(clips, ["x"])
    return fit_models(ds, ["x"], "gp", {"method": "exact", "epochs": 30}, spec=None)["x"]


def test_the_gp_gives_its_variance_through_the_hook_and_krr_none(gp):
    z = np.random.default_rng(0).standard_normal((5, 2))
    np.testing.assert_array_equal(gp.dynamics.step_variance(z), gp.dynamics.variance(z))
    np.testing.assert_array_equal(gp.dynamics.step_variance(z, False), gp.dynamics.variance(z, False))
    assert (gp.dynamics.step_variance(z) > gp.dynamics.step_variance(z, False)).all()
    assert has_posterior(gp)
    krr = fit_models(Dataset(linear_clips(A, 0.1, n_clips=2, T=10), ["x"]), ["x"], "krr", spec=None)["x"]
    assert krr.dynamics.step_variance(z) is None and not has_posterior(krr)


def test_sampled_rollouts_are_reproducible_by_seed(gp):
    z0 = np.zeros((3, 2)) + 1.0
    a, b = sample_rollout(gp, z0, 20, rng=7), sample_rollout(gp, z0, 20, rng=7)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, sample_rollout(gp, z0, 20, rng=8))
    np.testing.assert_array_equal(a[:, 0], z0)
    # through synthesize: the seed fixes start noise and posterior draws together
    clips = linear_clips(A, 0.1, n_clips=2, T=5, seed=3)
    s1 = synthesize(gp, clips, n=4, sigma=0.1, steps=10, seed=5, sample="posterior")
    s2 = synthesize(gp, clips, n=4, sigma=0.1, steps=10, seed=5, sample="posterior")
    np.testing.assert_array_equal(s1.z, s2.z)
    assert s1.to_dataset().clips[0].provenance["sample"] == "posterior"
    mean = synthesize(gp, clips, n=4, sigma=0.1, steps=10, seed=5)
    assert not np.allclose(s1.z, mean.z) and mean.sample == "mean"


def test_scale_zero_is_the_mean_field_rollout(gp):
    z0 = np.array([[1.0, -0.5], [0.3, 0.2]])
    np.testing.assert_allclose(sample_rollout(gp, z0, 15, 0.5, rng=0, scale=0.0), rollout(gp, z0, 15, 0.5), atol=1e-12)
    for solver in ("euler", "rk4"):
        assert np.isfinite(sample_rollout(gp, z0, 5, 0.5, rng=0, solver=solver)).all()


def test_hidden_walk_and_frame_jitter_have_the_documented_variances():
    """Zero field: the hidden state after T steps of delta has variance T delta latent; each
    frame adds noise / 2 on top (half the step noise: the jitter of one of the two frames)."""
    latent, noise, T, delta = 0.04, 0.3, 20, 0.5
    m = known_model(np.zeros((2, 2)), latent, noise)
    z0 = np.zeros((4000, 2))
    hidden = sample_rollout(m, z0, T, delta, rng=1, emission=False)
    frames = sample_rollout(m, z0, T, delta, rng=1)
    np.testing.assert_allclose(hidden[:, -1].var(axis=0), T * delta * latent, rtol=0.08)
    np.testing.assert_allclose(frames[:, -1].var(axis=0), T * delta * latent + noise / 2, rtol=0.08)
    np.testing.assert_array_equal(frames[:, 0], z0)


def test_the_spread_grows_with_the_variance():
    z0 = np.ones((200, 2))
    spreads = []
    for latent in (0.001, 0.01, 0.1):
        ends = sample_rollout(known_model(A, latent, 2 * latent), z0, 30, rng=0)[:, -1]
        spreads.append(np.linalg.norm(ends - ends.mean(0), axis=1).mean())
    assert spreads[0] < spreads[1] < spreads[2]
    assert spreads[2] / spreads[0] > 5  # ~ sqrt(100)


def test_fixed_features_get_no_noise():
    m = known_model(A, 0.1, 0.1, fixed=[False, True])
    out = sample_rollout(m, np.zeros((10, 2)), 10, rng=0)
    assert np.all(out[..., 1] == 0.0) and out[..., 0].std() > 0
    assert (transition_std(m, np.zeros((3, 2)))[:, 1] == 0).all()


def test_bad_sampling_input_is_refused():
    with pytest.raises(ConfigError, match="unknown sample mode"):
        check_sampling("bogus", "euler")
    with pytest.raises(ConfigError, match="fixed-step solver"):
        check_sampling("posterior", "dopri5")
    check_sampling("mean", "dopri5")  # the mean field takes any solver
    m = known_model(A, 0.1, 0.1)
    with pytest.raises(SmashgError, match="steps"):
        sample_rollout(m, np.zeros((1, 2)), 0)
    with pytest.raises(SmashgError, match="scale"):
        sample_rollout(m, np.zeros((1, 2)), 3, scale=-1.0)
    with pytest.raises(SmashgError, match="D=3"):
        sample_rollout(m, np.zeros((1, 3)), 3)
    krr = known_model(A)
    krr.dynamics.step_variance = lambda Z, observation_noise=True: None
    with pytest.raises(ConfigError, match="no posterior"):
        synthesize(krr, linear_clips(A, 0.1, n_clips=1, T=3), n=1, steps=3, sample="posterior")


def test_a_sparse_gp_samples_too():
    torch.set_num_threads(1)
    ds = Dataset(linear_clips(A, 0.1, n_clips=3, T=30, seed=1), ["x"])
    sparse = fit_models(ds, ["x"], "gp", {"method": "variational", "inducing": 8, "epochs": 3, "batch_size": 32}, spec=None)["x"]
    assert sparse.dynamics.fitted_method == "variational" and has_posterior(sparse)
    z0 = np.ones((4, 2))
    out = sample_rollout(sparse, z0, 10, rng=0)
    assert np.isfinite(out).all() and not np.allclose(out, rollout(sparse, z0, 10))
    lat, pred = (sparse.dynamics.step_variance(out[:, -1], noise) for noise in (False, True))
    assert (lat > 0).all() and (pred > lat).all()
