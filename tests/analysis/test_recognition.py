"""Recognition by likelihood with the models' covariances partly shared
(smashg_torch.analysis.recognition.shared_likelihoods), on a known case built here: a broad
model that explains nothing well steals a clip whose true model is narrower than the clip's
noise, and sharing the covariances gives the clip back."""
import numpy as np
import pytest

from smashg_torch.analysis.recognition import SHARE_DEFAULT, recognise_by, shared_likelihoods
from smashg_torch.data import Clip
from smashg_torch.dynamics import GestureModel
from smashg_torch.dynamics.base import Standardizer
from smashg_torch.errors import SmashgError

D = 4


class GaussianStep:
    """A stand-in dynamics: the next state is ``x + drift``, its density a Gaussian with
    covariance ``cov`` (the interface eflow offers: likelihood_covariance, with_likelihood_covariance)."""

    name, solver, likelihood_horizon = "gauss", "euler", 1

    def __init__(self, drift, cov):
        self.drift, self.cov = np.asarray(drift, float), np.asarray(cov, float)

    def f(self, Z):
        return np.broadcast_to(self.drift, Z.shape).copy()

    def log_likelihood(self, X, Y):
        r = Y - X - self.drift
        _, logdet = np.linalg.slogdet(self.cov)
        return -0.5 * (np.einsum("ni,ij,nj->n", r, np.linalg.inv(self.cov), r) + logdet + D * np.log(2 * np.pi))

    def likelihood_covariance(self):
        return self.cov.copy()

    def with_likelihood_covariance(self, cov):
        return GaussianStep(self.drift, cov)


def model(name, drift, var, mean=0.0):
    return GestureModel(dynamics=GaussianStep(drift, np.eye(D) * var), standardizer=Standardizer(np.full(D, mean), np.ones(D)),
                        gesture=name, feature_spec=None, info={})


def clip_of(drift, noise, n=60, seed=0):
    rng = np.random.default_rng(seed)
    steps = np.asarray(drift) + noise * rng.normal(size=(n - 1, D))
    states = np.vstack([np.zeros(D), np.cumsum(steps, axis=0)])
    return Clip("c", "narrow", np.ones(n, bool), states=states)


@pytest.fixture
def models():
    # "narrow": the right drift, trained on clean clips (variance 0.01); "broad": another
    # gesture's drift, explained loosely (variance 1)
    return {"narrow": model("narrow", [0.3, 0, 0, 0], 0.01), "broad": model("broad", [-1.0, 0, 0, 0], 1.0)}


def test_a_broad_model_steals_a_noisy_clip_unless_the_covariances_are_shared(models):
    clip = clip_of([0.3, 0, 0, 0], noise=0.3)  # the narrow model's drift, with more noise than it saw
    assert recognise_by(models, clip, "likelihood", share=0.0)[0] == "broad"
    assert recognise_by(models, clip, "likelihood", share=SHARE_DEFAULT)[0] == "narrow"
    assert recognise_by(models, clip, "likelihood", share=1.0)[0] == "narrow"
    # a clean clip of the broad model's drift is still the broad model's
    assert recognise_by(models, clip_of([-1.0, 0, 0, 0], noise=0.05), "likelihood")[0] == "broad"


def test_the_shared_covariance_is_the_mix_of_own_and_mean(models):
    shared = shared_likelihoods(models, 0.25)
    mean = (0.01 + 1.0) / 2
    assert np.allclose(shared["narrow"].dynamics.cov, np.eye(D) * (0.75 * 0.01 + 0.25 * mean))
    assert np.allclose(shared["broad"].dynamics.cov, np.eye(D) * (0.75 * 1.0 + 0.25 * mean))
    assert np.allclose(models["narrow"].dynamics.cov, np.eye(D) * 0.01)  # the models given are unchanged
    assert all(shared_likelihoods(models, 0.0)[g].dynamics is models[g].dynamics for g in models)
    with pytest.raises(SmashgError, match="0..1"):
        shared_likelihoods(models, 1.5)


def test_models_in_different_spaces_or_without_a_covariance_are_not_shared(models):
    apart = dict(models, broad=model("broad", [-1.0, 0, 0, 0], 1.0, mean=5.0))  # another standardiser
    assert all(shared_likelihoods(apart)[g].dynamics is apart[g].dynamics for g in apart)

    class NoCov(GaussianStep):
        likelihood_covariance = None

    plain = dict(models, broad=GestureModel(NoCov([-1.0, 0, 0, 0], np.eye(D)), models["broad"].standardizer, "broad", None, {}))
    assert all(shared_likelihoods(plain)[g].dynamics is plain[g].dynamics for g in plain)
