"""Random Fourier features: convergence to kernel ridge, learning a field, fine-tuning, save/load."""
import io

import numpy as np
import pytest
import torch
from sklearn.kernel_ridge import KernelRidge

from smashg_torch.dynamics import GestureModel, Standardizer, TrainData, integrate, load_model, model_class, transition_pairs
from smashg_torch.dynamics.rff import RFFDynamics, ridge_solve
from smashg_torch.errors import ConfigError

FAST = {"max_epochs": 60, "patience": 60, "progress": False}


def damped_rotation(y):
    """A nonlinear damped rotation in the first two dimensions, a slow sine coupling in the others."""
    out = -0.05 * y
    out[:, 0] += 0.25 * y[:, 1] - 0.1 * y[:, 0] ** 3
    out[:, 1] += -0.25 * y[:, 0] - 0.1 * y[:, 1] ** 3
    out[:, 2] += 0.2 * np.sin(1.5 * y[:, 3])
    return out


def clips(rng, n, T=30, D=4, noise=0.01):
    out = []
    for _ in range(n):
        y = [rng.uniform(-2, 2, size=D)]
        for _ in range(T - 1):
            y.append(y[-1] + damped_rotation(y[-1][None])[0] + noise * rng.normal(size=D))
        out.append(np.array(y))
    return out


def one_step_mse(model, trajs):
    X, Y = transition_pairs(trajs)
    return float(np.mean((X + model.f(X) - Y) ** 2))


def test_ridge_solve_primal_equals_dual(rng):
    R = rng.normal(size=(40, 3))
    for M in (10, 100):  # M < N: primal system; M > N: dual system
        Phi = rng.normal(size=(40, M))
        w = ridge_solve(Phi, R, 0.3)
        np.testing.assert_allclose(Phi.T @ (Phi @ w - R) + 0.3 * w, 0, atol=1e-9)  # the normal equations


def test_many_features_approach_kernel_ridge(rng):
    X = rng.normal(size=(300, 6))
    Y = X + 0.3 * np.tanh(X[:, ::-1])
    Z = rng.normal(size=(50, 6))
    ref = KernelRidge(alpha=0.1, kernel="rbf", gamma=0.1).fit(X, Y - X).predict(Z)
    errs = [np.abs(RFFDynamics(n_features=M, gamma=0.1, alpha=0.1, seed=3).fit(TrainData(X, Y)).f(Z) - ref).mean()
            for M in (100, 1000, 10000)]
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.05 * np.abs(ref).mean()


def test_rff_learns_a_known_field(rng):
    train, test = clips(rng, 10), clips(rng, 4)
    model = RFFDynamics(n_features=500, gamma=0.1).fit(TrainData.from_trajectories(train))
    X, Y = transition_pairs(test)
    zero = float(np.mean((Y - X) ** 2))
    assert one_step_mse(model, test) < 0.2 * zero
    # the map z + f(z) is one Euler step of the torch field
    out = integrate(model.field(), X[:5], steps=1, solver="euler").numpy()
    np.testing.assert_allclose(out[:, 1], X[:5] + model.f(X[:5]), atol=1e-12)


def test_finetuning_lowers_the_one_step_loss(rng):
    train, val = clips(rng, 10), clips(rng, 4)
    # gamma far too small (lengthscale ~13 on unit-scale states): the lengthscales should shrink
    data = TrainData.from_trajectories(train, val, {**FAST, "lr": 0.03})
    base = RFFDynamics(n_features=200, gamma=0.003).fit(data)
    tuned = RFFDynamics(n_features=200, gamma=0.003, finetune=True).fit(data)
    assert np.array_equal(base.omega, tuned.omega)  # same random features, same seed
    assert one_step_mse(tuned, val) < 0.95 * one_step_mse(base, val)
    assert one_step_mse(tuned, train) < 0.95 * one_step_mse(base, train)
    assert (tuned.lengthscales < base.lengthscales).all()
    assert tuned.params()["finetune"] is True


def test_finetuning_on_clips_with_gaps_stays_finite(rng):
    train = clips(rng, 5, T=20)
    for t in train:
        t[[3, 11]] = np.nan
    model = RFFDynamics(n_features=50, gamma=0.1, finetune=True).fit(
        TrainData.from_trajectories(train, trainer={"max_epochs": 5, "precision": "32-true"}))
    assert all(np.isfinite(a).all() for a in model.arrays().values())
    assert model.field().coef.dtype == torch.float64


@pytest.mark.parametrize("finetune", [False, True])
def test_a_dimension_that_never_moves_stays_still(rng, finetune):
    train = clips(rng, 4)
    for t in train:
        t[:, 1] = 0.0  # a constant feature
    model = RFFDynamics(n_features=50, gamma=0.1, finetune=finetune).fit(
        TrainData.from_trajectories(train, trainer={"max_epochs": 5}))
    out = model.f(rng.normal(size=(7, 4)))
    assert np.all(out[:, 1] == 0.0) and np.all(out[:, [0, 2, 3]] != 0.0)


def test_seeded_and_deterministic(rng):
    data = TrainData.from_trajectories(clips(rng, 4))
    a, b = RFFDynamics(n_features=64, seed=5).fit(data), RFFDynamics(n_features=64, seed=5).fit(data)
    c = RFFDynamics(n_features=64, seed=6).fit(data)
    assert all(np.array_equal(a.arrays()[k], b.arrays()[k]) for k in a.arrays())
    assert not np.array_equal(a.omega, c.omega)


@pytest.mark.parametrize("finetune", [False, True])
def test_save_load_predicts_exactly_the_same(rng, tmp_path, finetune):
    trajs = clips(rng, 4)
    std = Standardizer.fit(np.concatenate(trajs))
    data = TrainData.from_trajectories([std.transform(t) for t in trajs], trainer={"max_epochs": 3})
    model = GestureModel(RFFDynamics(n_features=80, gamma=0.2, finetune=finetune).fit(data), std, "spin", None, {})
    model.save(tmp_path / "m")
    back = load_model(tmp_path / "m")
    assert isinstance(back.dynamics, RFFDynamics) and back.dynamics.params() == model.dynamics.params()
    Z = rng.normal(size=(9, 4))
    assert np.array_equal(back.step(Z, 0.7), model.step(Z, 0.7))
    a = integrate(model.field(), Z, steps=5, solver="rk4")
    assert a.dtype == torch.float64 and torch.equal(a, integrate(back.field(), Z, steps=5, solver="rk4"))
    with np.load(tmp_path / "m" / "model.npz", allow_pickle=False) as z:
        assert {"dyn.omega", "dyn.b", "dyn.log_lengthscale", "dyn.coef"} <= set(z.files)


def test_field_exports_to_onnx(rng):
    ort = pytest.importorskip("onnxruntime")
    model = RFFDynamics(n_features=40, gamma=0.2).fit(TrainData.from_trajectories(clips(rng, 3)))
    buf, Z = io.BytesIO(), rng.normal(size=(6, 4))
    torch.onnx.export(model.field(), (torch.zeros((), dtype=torch.float64), torch.as_tensor(Z)), buf, dynamo=False,
                      input_names=["t", "z"], output_names=["dz"], dynamic_axes={"z": {0: "batch"}})
    sess = ort.InferenceSession(buf.getvalue())
    feeds = {i.name: Z for i in sess.get_inputs() if i.name == "z"}
    np.testing.assert_allclose(sess.run(None, feeds)[0], model.f(Z), atol=1e-10)


@pytest.mark.parametrize("kw,msg", [({"n_features": 0}, "n_features must be an integer >= 1"),
                                    ({"n_features": 2.5}, "n_features"), ({"alpha": 0}, "alpha must be positive"),
                                    ({"gamma": -1.0}, "gamma must be positive"), ({"finetune": "yes"}, "finetune")])
def test_bad_parameters(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        RFFDynamics(**kw)


def test_registered_by_name():
    assert model_class("rff") is RFFDynamics
    with pytest.raises(RuntimeError, match="not fitted"):
        RFFDynamics().field()
