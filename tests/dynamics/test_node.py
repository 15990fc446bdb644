"""Neural ODE: learns a known continuous field, multiple shooting, gaps, seeds, save/load, bad params."""
import io

import numpy as np
import pytest
import torch

from smashg_torch.dynamics import GestureModel, Standardizer, TrainData, integrate, load_model, model_class
from smashg_torch.dynamics import node as node_module
from smashg_torch.dynamics.lightning import windows
from smashg_torch.dynamics.node import NODEDynamics
from smashg_torch.errors import ConfigError, SmashgError

D, K = 4, 4
# tanh, weight_decay=0 (the defaults before they were tuned for jittery hand data): a clean known field to fit closely
SMALL = {"hidden": [32, 32], "activation": "tanh", "window": K, "warm_epochs": 50, "weight_decay": 0.0}


def true_field(y):
    """dy/dt: a nonlinear damped rotation in dimensions 0-1, a sine coupling 3 -> 2, slow decay."""
    out = -0.05 * y
    out[:, 0] += 0.3 * y[:, 1] - 0.1 * y[:, 0] ** 3
    out[:, 1] += -0.3 * y[:, 0] - 0.1 * y[:, 1] ** 3
    out[:, 2] += 0.2 * np.sin(1.5 * y[:, 3])
    return out


def flow(y, substeps=10):
    """The true flow over one frame (fine RK4)."""
    h = 1.0 / substeps
    for _ in range(substeps):
        k1 = true_field(y)
        k2 = true_field(y + h / 2 * k1)
        k3 = true_field(y + h / 2 * k2)
        k4 = true_field(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


def clips(rng, n, T=25, noise=0.02):
    y = rng.uniform(-2, 2, size=(n, D))
    frames = [y]
    for _ in range(T - 1):
        y = flow(y)
        frames.append(y)
    out = np.stack(frames, axis=1)
    return list(out + noise * rng.normal(size=out.shape))


def rollout_mse(model, W):
    """Mean squared error of K-step rollouts (with the training solver) from each window start."""
    out = integrate(model.field(), W[:, 0], steps=W.shape[1] - 1, solver=model.solver).numpy()
    return float(np.mean((out[:, 1:] - W[:, 1:]) ** 2))


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(7)
    train, test = clips(rng, 12), clips(rng, 4, noise=0.0)
    data = TrainData.from_trajectories(train, trainer={"max_epochs": 100})
    warm_only = NODEDynamics(**SMALL, epochs=0).fit(data)
    full = NODEDynamics(**SMALL).fit(data)
    return data, windows(test, K), warm_only, full


def test_initial_field_is_near_zero(rng):
    f = NODEDynamics().init_field(63).double()
    with torch.no_grad():
        assert f.f(torch.as_tensor(rng.normal(size=(20, 63)))).abs().max() < 0.05


def test_node_learns_a_known_field(fitted):
    _, W, warm_only, full = fitted
    zero = float(np.mean((W[:, 1:] - W[:, :1]) ** 2))  # the field f = 0: no motion
    assert rollout_mse(full, W) < 0.1 * zero
    assert rollout_mse(warm_only, W) < 0.15 * zero  # the one-step warm start already learns the field


def test_k_step_training_beats_the_warm_start(fitted):
    _, W, warm_only, full = fitted
    assert rollout_mse(full, W) < rollout_mse(warm_only, W)  # measured: about half


def test_seeded_and_deterministic(fitted):
    data, W, _, full = fitted
    again = NODEDynamics(**SMALL).fit(data)
    assert all(np.array_equal(v, again.arrays()[k]) for k, v in full.arrays().items())
    a, b = NODEDynamics(seed=0).init_field(D), NODEDynamics(seed=1).init_field(D)
    assert not torch.equal(a.layers[0].weight, b.layers[0].weight)
    assert torch.equal(a.layers[0].weight, NODEDynamics(seed=0).init_field(D).layers[0].weight)


def test_windows_never_span_a_gap(rng, monkeypatch):
    train = clips(rng, 5, T=20)
    for t in train:
        t[[4, 12]] = np.nan  # dropped frames
    seen = []
    make_loss = node_module.rollout_loss

    def checked(solver):
        loss = make_loss(solver)

        def wrapped(field, batch):
            assert all(torch.isfinite(b).all() for b in batch), "a window across a gap reached the loss"
            seen.append(tuple(batch[0].shape) if len(batch) == 1 else ("pairs", len(batch[0])))
            return loss(field, batch)

        return wrapped

    monkeypatch.setattr(node_module, "rollout_loss", checked)
    model = NODEDynamics(hidden=[16], window=3, warm_epochs=3, epochs=3).fit(
        TrainData.from_trajectories(train, trainer={"max_epochs": 3}))
    assert all(np.isfinite(a).all() for a in model.arrays().values())
    assert any(s[0] == "pairs" for s in seen) and any(len(s) == 3 and s[1] == 4 for s in seen)
    # a window longer than any run of valid frames is a clear error
    with pytest.raises(SmashgError, match="consecutive valid frames"):
        NODEDynamics(hidden=[8], window=8, warm_epochs=0, epochs=1).fit(TrainData.from_trajectories(train))


def test_dimensions_that_never_move_are_held_still(rng):
    # a constant feature (standardised to 0 with scale 1, i.e. left in raw units): any drift
    # learnt there would be magnified, so the field is exactly zero in it
    train = clips(rng, 4, T=12)
    for t in train:
        t[:, 2] = 0.0
    dyn = NODEDynamics(hidden=[16], warm_epochs=3, epochs=3).fit(TrainData.from_trajectories(train, trainer={"max_epochs": 3}))
    Z = rng.normal(size=(7, D))
    out = dyn.f(Z)
    assert np.all(out[:, 2] == 0.0) and np.all(out[:, [0, 1, 3]] != 0.0)
    np.testing.assert_array_equal(dyn.arrays()["mask"], [1.0, 1.0, 0.0, 1.0])


def test_pairs_only_data_needs_window_one(rng):
    X = rng.normal(size=(40, D))
    Y = X + 0.1 * np.tanh(X)
    with pytest.raises(SmashgError, match="window=4 needs whole clips"):
        NODEDynamics(hidden=[8]).fit(TrainData(X, Y))
    model = NODEDynamics(hidden=[8], window=1, warm_epochs=2, epochs=2).fit(TrainData(X, Y, trainer={"precision": "32-true"}))
    assert model.field().layers[0].weight.dtype == torch.float64 and np.isfinite(model.f(X)).all()


def test_save_load_predicts_exactly_the_same(rng, tmp_path):
    trajs = clips(rng, 4, T=12)
    std = Standardizer.fit(np.concatenate(trajs))
    data = TrainData.from_trajectories([std.transform(t) for t in trajs], trainer={"max_epochs": 3})
    dyn = NODEDynamics(hidden=[16, 8], activation="softplus", window=2, warm_epochs=2).fit(data)
    model = GestureModel(dyn, std, "spin", None, {})
    model.save(tmp_path / "m")
    back = load_model(tmp_path / "m")
    assert isinstance(back.dynamics, NODEDynamics) and back.dynamics.params() == dyn.params()
    Z = rng.normal(size=(9, D))
    assert np.array_equal(back.step(Z, 0.5), model.step(Z, 0.5))
    a = integrate(model.field(), Z, steps=4, solver="rk4")
    assert a.dtype == torch.float64 and torch.equal(a, integrate(back.field(), Z, steps=4, solver="rk4"))
    with pytest.raises(SmashgError, match="do not match hidden"):
        NODEDynamics(hidden=[16]).set_arrays(dyn.arrays())


def test_field_exports_to_onnx(rng):
    ort = pytest.importorskip("onnxruntime")
    dyn = NODEDynamics(hidden=[16], activation="silu", warm_epochs=2, epochs=1).fit(
        TrainData.from_trajectories(clips(rng, 3, T=10), trainer={"max_epochs": 2}))
    buf, Z = io.BytesIO(), rng.normal(size=(6, D))
    torch.onnx.export(dyn.field(), (torch.zeros((), dtype=torch.float64), torch.as_tensor(Z)), buf, dynamo=False,
                      input_names=["t", "z"], output_names=["dz"], dynamic_axes={"z": {0: "batch"}})
    sess = ort.InferenceSession(buf.getvalue())
    feeds = {i.name: Z for i in sess.get_inputs() if i.name == "z"}
    np.testing.assert_allclose(sess.run(None, feeds)[0], dyn.f(Z), atol=1e-10)


@pytest.mark.parametrize("kw,msg", [({"activation": "relu6"}, "unknown activation 'relu6'.*tanh"),
                                    ({"window": 0}, "window must be an integer >= 1"),
                                    ({"hidden": [32, 0]}, "hidden layer sizes"), ({"hidden": "big"}, "hidden"),
                                    ({"solver": "leapfrog"}, "unknown solver 'leapfrog'"),
                                    ({"warm_epochs": -1}, "warm_epochs"), ({"epochs": 1.5}, "epochs"),
                                    ({"weight_decay": -0.1}, "weight_decay"), ({"weight_decay": "big"}, "weight_decay")])
def test_bad_parameters(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        NODEDynamics(**kw)


def test_weight_decay_overrides_the_trainer(rng, monkeypatch):
    from smashg_torch.dynamics import lightning

    seen, train = [], lightning.train_module

    def spy(module, loss_fn, dm, cfg, name="model"):
        seen.append(cfg["weight_decay"])
        return train(module, loss_fn, dm, cfg, name=name)

    monkeypatch.setattr(lightning, "train_module", spy)
    data = TrainData.from_trajectories(clips(rng, 3, T=8), trainer={"max_epochs": 1, "weight_decay": 0.5})
    NODEDynamics(hidden=[8], warm_epochs=1, epochs=1).fit(data)
    NODEDynamics(hidden=[8], warm_epochs=1, epochs=1, weight_decay=None).fit(data)
    assert seen == [0.01, 0.01, 0.5, 0.5] and NODEDynamics().params()["weight_decay"] == 0.01


def test_registered_by_name():
    assert model_class("node") is NODEDynamics
    with pytest.raises(RuntimeError, match="not fitted"):
        NODEDynamics().field()
