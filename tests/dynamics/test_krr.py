import numpy as np
import pytest
from sklearn.kernel_ridge import KernelRidge

from smashg_torch.dynamics import GestureModel, Standardizer, TrainData, load_model, model_class, transition_pairs
from smashg_torch.dynamics.krr import KRRDynamics
from smashg_torch.errors import ConfigError, SmashgError


def spiral(rng, n=4, T=30, D=5):
    """Noisy trajectories of a stable linear system in D dimensions."""
    A = np.eye(D) * 0.9
    A[0, 1], A[1, 0] = 0.2, -0.2
    out = []
    for _ in range(n):
        y = [rng.normal(size=D)]
        for _ in range(T - 1):
            y.append(A @ y[-1] + 0.01 * rng.normal(size=D))
        out.append(np.array(y))
    return out


def test_pairs_skip_gaps():
    t = np.arange(12.0).reshape(6, 2)
    t[3] = np.nan
    X, Y = transition_pairs([t])
    assert len(X) == 3  # pairs 0-1, 1-2, 4-5
    np.testing.assert_array_equal(Y - X, 2.0)


def test_krr_equals_sklearn_and_study_form(rng):
    X, Y = transition_pairs(spiral(rng))
    Z = rng.normal(size=(17, X.shape[1]))
    res = KRRDynamics(alpha=0.1, gamma=0.01).fit(TrainData(X, Y))
    ref = KernelRidge(alpha=0.1, kernel="rbf", gamma=0.01).fit(X, Y - X)
    np.testing.assert_allclose(res.f(Z), ref.predict(Z), rtol=0, atol=1e-12)
    # the study's code regressed the next state itself: next = g(y), so f = g(y) - y
    nxt = KRRDynamics(alpha=0.1, gamma=0.01, target="next").fit(TrainData(X, Y))
    g = KernelRidge(alpha=0.1, kernel="rbf", gamma=0.01).fit(X, Y)
    np.testing.assert_allclose(Z + nxt.f(Z), g.predict(Z), rtol=0, atol=1e-12)
    # kernel ridge is linear in its targets: the next-state fit is the residual fit plus the
    # fit of the identity (y -> y); with both forms the same kernel system is solved
    ident = KernelRidge(alpha=0.1, kernel="rbf", gamma=0.01).fit(X, X)
    np.testing.assert_allclose(Z + nxt.f(Z), res.f(Z) + ident.predict(Z), atol=1e-10)
    # and the two forms are different models (the residual form keeps the identity exact)
    assert np.abs(nxt.f(Z) - res.f(Z)).max() > 1e-3


def test_save_load_predicts_exactly_the_same(rng, tmp_path):
    trajs = spiral(rng)
    std = Standardizer.fit(np.concatenate(trajs))
    X, Y = transition_pairs([std.transform(t) for t in trajs])
    model = GestureModel(KRRDynamics(alpha=0.3, gamma=0.05, kernel="laplacian").fit(TrainData(X, Y)), std, "spin", None, {"k": 1})
    model.save(tmp_path / "m")
    back = load_model(tmp_path / "m")
    Z = rng.normal(size=(9, 5))
    assert np.array_equal(back.step(Z, 0.7), model.step(Z, 0.7))
    assert back.dynamics.params() == model.dynamics.params() and back.gesture == "spin" and back.info == {"k": 1}
    assert np.array_equal(back.standardizer.scale, std.scale)
    # the arrays file holds no pickled objects
    np.load(tmp_path / "m" / "model.npz", allow_pickle=False)["dyn.X_fit"]


def test_bad_hyperparameters_and_names(tmp_path):
    with pytest.raises(ConfigError, match="unknown model 'nope'.*krr"):
        model_class("nope")
    with pytest.raises(ConfigError, match="kernel"):
        KRRDynamics(kernel="poly9")
    with pytest.raises(ConfigError, match="alpha"):
        KRRDynamics(alpha=0)
    with pytest.raises(SmashgError, match="no trained model"):
        load_model(tmp_path)


def test_krr_learns_the_linear_step(rng):
    trajs = spiral(rng, n=8)
    X, Y = transition_pairs(trajs)
    m = KRRDynamics(alpha=1e-3, gamma=0.05).fit(TrainData(X, Y))
    err = np.abs(X + m.f(X) - Y).mean()
    assert err < 0.5 * np.abs(Y - X).mean()  # far better than predicting no motion
