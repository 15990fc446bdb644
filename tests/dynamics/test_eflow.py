"""Euclideanizing flow: the coupling map and its inverse, the analytic J^{-1} v, global
convergence (trained and random flows, RK4 at several step lengths), gaps, save/load, ONNX."""
import numpy as np
import pytest
import torch

from smashg_torch.dynamics import onnx as ex
from smashg_torch.dynamics import GestureModel, Standardizer, TrainData, integrate, load_model, model_class
from smashg_torch.dynamics import eflow as eflow_module
from smashg_torch.dynamics.eflow import EFlowDynamics, EFlowField
from smashg_torch.dynamics.node import torch_threads
from smashg_torch.errors import ConfigError, SmashgError

T = 30
SMALL = {"layers": 4, "hidden": 8, "window": 6, "epochs": 15}


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Small tensors: a second thread only adds synchronisation (much slower on a busy machine)."""
    with torch_threads(1):
        yield


def spiral_clips(rng, n=6, T=T, noise=0.01):
    """A damped spiral into (1, -0.5) in dimensions 0-1 with a bend, dimension 2 constant."""
    out = []
    for _ in range(n):
        x = np.array([3.0, 1.0]) + 0.3 * rng.normal(size=2)
        frames = []
        for _ in range(T):
            frames.append(x.copy())
            d = x - np.array([1.0, -0.5])
            x = x + np.array([-0.12 * d[0] + 0.25 * d[1], -0.25 * d[0] - 0.12 * d[1]]) + 0.05 * np.sin(2 * d[::-1])
        clip = np.column_stack([np.array(frames), np.full(T, 0.7)])
        clip[:, :2] += noise * rng.normal(size=(T, 2))
        out.append(clip)
    return out


def random_field(dim=5, moving=None, seed=3, layers=4, hidden=8, amp=0.5):
    """An untrained flow with random weights (not identity): the guarantee is structural."""
    moving = np.ones(dim, bool) if moving is None else np.asarray(moving, bool)
    f = EFlowDynamics(layers=layers, hidden=hidden, seed=seed).init_field(0.3 * np.arange(dim), moving, k0=0.2)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in f.parameters():
            p.copy_(amp * torch.randn(p.shape, generator=g, dtype=torch.float64))
    return f.requires_grad_(False)


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(5)
    raw = spiral_clips(rng)
    std = Standardizer.fit(np.concatenate(raw))
    trajs = [std.transform(c) for c in raw]
    dyn = EFlowDynamics(**SMALL).fit(TrainData.from_trajectories(trajs))
    return GestureModel(dyn, std, "spiral", None, {}), trajs


def test_coupling_map_is_invertible():
    f = random_field(amp=1.0)
    x = 3 * torch.randn(50, 5, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    y = f.phi(x)
    assert (y - x).abs().max() > 0.1  # not the identity
    assert (f.phi_inverse(y) - x).abs().max() < 1e-9
    assert (f.phi(f.phi_inverse(x)) - x).abs().max() < 1e-9


@pytest.mark.parametrize("dim", [2, 5])
def test_analytic_inverse_jacobian_equals_a_linear_solve(dim):
    f = random_field(dim=dim, amp=1.0)
    g = torch.Generator().manual_seed(1)
    for _ in range(4):
        x = 2 * torch.randn(dim, generator=g, dtype=torch.float64)
        v = torch.randn(dim, generator=g, dtype=torch.float64)
        J = torch.autograd.functional.jacobian(lambda z: f.phi(z[None])[0], x)
        np.testing.assert_allclose(f.jinv(x[None], v[None])[0].numpy(), torch.linalg.solve(J, v).numpy(), rtol=1e-9, atol=1e-10)
        # and so the field is -J^{-1} K (phi(x) - phi(x*))
        ref = -torch.linalg.solve(J, f.K() * (f.phi(x[None])[0] - f.phi(f.x_star[None])[0]))
        np.testing.assert_allclose(f.f(x[None])[0].numpy(), ref.numpy(), rtol=1e-9, atol=1e-10)


def test_random_flows_converge_too():
    f = random_field(dim=4, amp=0.7)
    z0 = 4 * torch.randn(40, 4, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    out = integrate(f, z0, steps=400, delta=0.25, solver="rk4")
    assert torch.isfinite(out).all()
    assert (out[:, -1] - f.x_star).abs().max() < 1e-3


@pytest.mark.parametrize("delta", [0.5, 1.0, 2.0])
def test_starts_far_outside_the_data_converge(fitted, delta):
    model, trajs = fitted
    frames = np.concatenate(trajs)
    lo, hi = frames.min(0), frames.max(0)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    rng = np.random.default_rng(0)
    z0 = mid + 3 * half * rng.uniform(-1, 1, size=(100, 3))  # 3x the data's range
    z0[:, 2] = frames[0, 2]  # the constant dimension is where the data has it
    x_star = model.dynamics.field().x_star.numpy()
    out = integrate(model.field(), z0, steps=int(120 / delta), delta=delta, solver="rk4").numpy()
    assert np.isfinite(out).all()
    assert np.abs(out).max() < 10 * np.abs(z0).max()  # no blow-up on the way
    assert np.abs(out[:, -1] - x_star).max() < 1e-3


def test_a_long_rollout_ends_and_stays_among_the_real_end_poses(fitted):
    model, trajs = fitted
    ends = np.stack([t[-1] for t in trajs])
    radius = np.linalg.norm(ends - ends.mean(0), axis=1).max()
    starts = np.stack([t[0] for t in trajs])
    out = integrate(model.field(), starts, steps=3 * T, solver="rk4").numpy()
    tail = out[:, T:]  # from the gesture's length to three times it
    assert np.linalg.norm(tail - ends.mean(0), axis=-1).max() <= radius
    assert np.all(out[:, :, 2] == trajs[0][0, 2])  # the constant dimension never moves


def test_training_fits_the_clips(fitted):
    model, trajs = fitted
    fresh = model.dynamics.init_field(model.dynamics.field().x_star.numpy(), np.array([True, True, False]))
    W = np.stack(trajs)

    def err(field):
        with torch.no_grad():
            out = integrate(field.double(), W[:, 0], steps=T - 1, solver="rk4").numpy()
        return float(np.mean((out - W) ** 2))

    assert err(model.field()) < 0.25 * err(fresh)  # phi = identity, K fitted: straight lines


def test_windows_never_span_a_gap(rng, monkeypatch):
    trajs = spiral_clips(rng, n=4, T=20)
    for t in trajs:
        t[[5, 13]] = np.nan
    seen, make = [], eflow_module.window_loss

    def checked(weight):
        loss = make(weight)

        def wrapped(field, batch):
            assert all(torch.isfinite(b).all() for b in batch), "a window across a gap reached the loss"
            seen.append(batch[0].shape[1])
            return loss(field, batch)

        return wrapped

    monkeypatch.setattr(eflow_module, "window_loss", checked)
    dyn = EFlowDynamics(layers=2, hidden=4, window=4, epochs=2).fit(TrainData.from_trajectories(trajs))
    assert seen and set(seen) == {5} and all(np.isfinite(a).all() for a in dyn.arrays().values() if a.dtype.kind == "f")


def test_save_load_predicts_exactly_the_same(fitted, tmp_path):
    model, _ = fitted
    model.save(tmp_path / "m")
    back = load_model(tmp_path / "m")
    assert isinstance(back.dynamics, EFlowDynamics) and back.dynamics.params() == model.dynamics.params()
    Z = np.random.default_rng(3).normal(size=(9, 3))
    assert np.array_equal(back.step(Z, 0.5), model.step(Z, 0.5))
    assert torch.equal(integrate(back.field(), Z, steps=5, solver="rk4"), integrate(model.field(), Z, steps=5, solver="rk4"))
    with pytest.raises(SmashgError, match="coupling layers"):
        EFlowDynamics(layers=3).set_arrays(model.dynamics.arrays())


def test_onnx_round_trip(fitted, tmp_path):
    pytest.importorskip("onnxruntime")
    model, trajs = fitted
    folder = model.save(tmp_path / "m")
    path, side, dev = ex.export_checkpoint(folder)  # what python -m smashg_torch.export runs
    assert path.is_file() and side.is_file() and dev < 1e-9
    z0 = np.stack([t[0] for t in trajs])
    got = ex.onnx_rollout(ex.OnnxField(path), z0, steps=T, delta=1.0, solver="rk4")
    # a field graph holds only f: its numpy rollout is the plain RK4 on f ...
    from torchdiffeq import odeint
    with torch.no_grad():
        plain = odeint(model.field(), torch.as_tensor(z0), torch.arange(T + 1.0, dtype=torch.float64), method="rk4",
                       options={"step_size": 1.0}).transpose(0, 1).numpy()
    np.testing.assert_allclose(got, plain, rtol=1e-9, atol=1e-10)
    # ... and the rollout graph is the model's own (latent) steps, as integrate takes them
    rpath, _, rdev = ex.export_checkpoint(folder, rollout_steps=T, delta=1.0, solver="rk4")
    assert rdev < 1e-9
    ref = integrate(model.field(), z0, steps=T, solver="rk4").numpy()
    np.testing.assert_allclose(ex.OnnxField(rpath).run(z0), ref, rtol=1e-9, atol=1e-10)
    assert np.abs(plain - ref).max() < 0.05  # two integrators of one field, both near the exact flow
    with pytest.raises(SmashgError, match="guaranteed range"):
        ex.export_checkpoint(folder, rollout_steps=5, delta=2.0, solver="euler")


def test_one_moving_dimension_and_none(rng):
    # one moving dimension: no coupling possible, phi = identity (linear decay to x*)
    clip = np.column_stack([np.exp(-0.1 * np.arange(15)), np.zeros(15)])
    dyn = EFlowDynamics(epochs=2).fit(TrainData.from_trajectories([clip, clip + 0.01, clip - 0.01]))
    field = dyn.field()
    z = rng.normal(size=(4, 2))
    # the dimension that never moved is pulled to x* (not held: x* is then the only equilibrium)
    kp = float(field.K_perp())
    assert field.n_layers == 0 and np.allclose(dyn.f(z)[:, 1], -kp * (z[:, 1] - field.x_star[1].item()))
    assert np.abs(dyn.f(field.x_star.numpy()[None])).max() < 1e-12
    still = EFlowDynamics(epochs=2).fit(TrainData.from_trajectories([np.ones((6, 3))] * 3))
    sf = still.field()
    assert np.allclose(still.f(z3 := rng.normal(size=(4, 3))), -float(sf.K_perp()) * (z3 - 1.0))
    end = integrate(sf, z3, steps=3000, delta=1.0, solver="euler")[:, -1].numpy()
    assert np.abs(end - 1.0).max() < 1e-3  # nothing moved in training, yet every start settles at x*


@pytest.mark.parametrize("kw,msg", [({"layers": 0}, "layers"), ({"hidden": 2.5}, "hidden"), ({"scale": 0}, "scale"),
                                    ({"window": 0}, "window"), ({"velocity_weight": -1}, "velocity_weight"),
                                    ({"epochs": 0}, "epochs"), ({"lr": -1}, "lr"), ({"solver": "leapfrog"}, "solver"),
                                    ({"batch_size": 0}, "batch_size"), ({"seed": "a"}, "seed")])
def test_bad_parameters(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        EFlowDynamics(**kw)


def test_registered_by_name():
    assert model_class("eflow") is EFlowDynamics and EFlowDynamics().solver == "rk4"
    assert isinstance(random_field(), EFlowField)
    with pytest.raises(RuntimeError, match="not fitted"):
        EFlowDynamics().field()


def subspace_field(dim=8, r=3, seed=4, amp=0.5):
    """An untrained flow on r principal directions of a dim-D state, random weights and basis."""
    basis, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((dim, r)))
    f = EFlowDynamics(layers=4, hidden=8, seed=seed, subspace=r).init_field(0.2 * np.arange(dim), np.ones(dim, bool), k0=0.2,
                                                                           basis=basis)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in f.parameters():
            p.copy_(amp * torch.randn(p.shape, generator=g, dtype=torch.float64))
    return f.requires_grad_(False)


def test_subspace_flow_is_the_field_it_integrates_and_converges():
    f = subspace_field()
    assert f.has_basis and f.r == 3 and f.dim == 8
    x0 = torch.as_tensor(np.random.default_rng(0).normal(scale=3.0, size=(5, 8)))
    times = torch.tensor([1.0, 2.5, 6.0], dtype=torch.float64)
    exact = f.predict(x0, times)  # the closed-form solution used in training ...
    ode = integrate(f, x0, steps=12, delta=0.5, solver="dopri5", rtol=1e-10, atol=1e-12)[:, [2, 5, 12]]
    torch.testing.assert_close(exact, ode, atol=1e-6, rtol=1e-6)  # ... is the field's own flow
    for delta in (0.5, 1.0, 2.0):  # far starts converge with RK4 too
        z = integrate(f, 10 * x0, steps=int(round(200 / delta)), delta=delta, solver="rk4")
        assert torch.isfinite(z).all()
        assert (z[:, -1] - f.x_star).norm(dim=-1).max() < 1e-3


def test_subspace_mode_fits_high_dimensional_clips(rng):
    # the spiral embedded in 12 dimensions with small noise in every one: the flow on 2
    # principal directions learns it, the rest decays; a full flow is not needed
    Q, _ = np.linalg.qr(rng.standard_normal((12, 12)))
    raw = [np.column_stack([c[:, :2], np.zeros((len(c), 10))]) @ Q.T + 0.01 * rng.standard_normal((len(c), 12))
           for c in spiral_clips(rng)]
    std = Standardizer.fit(np.concatenate(raw))
    trajs = [std.transform(c) for c in raw]
    dyn = EFlowDynamics(**SMALL, subspace=2).fit(TrainData.from_trajectories(trajs))
    m = GestureModel(dyn, std, "spiral12", None, {})
    field = m.field()
    assert field.inner.has_basis if hasattr(field, "inner") else field.has_basis
    x0 = np.stack([t[0] for t in trajs])
    z = integrate(field, x0, steps=T - 1, delta=1.0, solver="rk4").numpy()
    still = np.abs(np.stack(trajs) - x0[:, None]).mean()
    assert np.abs(z - np.stack(trajs)).mean() < 0.5 * still  # follows the clips, far better than standing still
    long = integrate(field, x0, steps=3 * T, delta=1.0, solver="rk4").numpy()[:, -1]
    ends = np.stack([t[-1] for t in trajs])
    assert np.linalg.norm(long - ends.mean(0), axis=1).max() < 3 * np.linalg.norm(ends - ends.mean(0), axis=1).max() + 0.05


@pytest.fixture(scope="module")
def hand_model():
    from smashg_torch.data.synthetic import generate_dataset
    from smashg_torch.features import FeatureSpec
    from smashg_torch.dynamics.fitting import fit_models

    ds = generate_dataset(n_clips=5, seed=7, gestures=("paper",))
    model = fit_models(ds, ["paper"], "eflow", {"epochs": 30}, FeatureSpec(), trainer={"progress": False})["paper"]
    return model, ds


@pytest.mark.parametrize("delta", [1.0, 2.0])
def test_hand_gesture_starts_over_three_times_the_range_converge(hand_model, delta):
    from smashg_torch.features import FeatureSpec
    from smashg_torch.features import clip_states

    model, ds = hand_model
    z = np.concatenate([model.standardizer.transform(clip_states(c, FeatureSpec())) for c in ds.clips])
    z = z[np.isfinite(z).all(1)]
    lo, hi = z.min(0), z.max(0)
    z0 = model.standardizer.pin((lo + hi) / 2 + 1.5 * (hi - lo) * np.random.default_rng(1).uniform(-1, 1, (50, model.dim)))
    out = integrate(model.field(), z0, steps=int(300 / delta), delta=delta, solver="rk4").numpy()
    assert np.isfinite(out).all() and np.abs(out).max() < 10 * np.abs(z0).max()
    x_star = model.dynamics.field().x_star.numpy()
    assert np.abs(out[:, -1] - x_star).max() < 1e-2


def test_hand_rollouts_three_times_as_long_end_among_the_real_end_poses(hand_model):
    from smashg_torch.analysis.evaluation import end_states, settling

    model, ds = hand_model
    ends = end_states(model, ds.clips)
    for clip in ds.clips:
        s = settling(model, clip, ends)
        assert s["end_long"] < s["end_spread"]  # mm: within the real end poses' own spread
