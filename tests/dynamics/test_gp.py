"""The GP dynamics model: its plain-torch field equals gpytorch's posterior, save/load, learning."""
import gpytorch
import numpy as np
import pytest
import torch

from smashg_torch.dynamics import GestureModel, Standardizer, TrainData, integrate, load_model, model_class
from smashg_torch.dynamics.gp import (NOISE_MIN, GPDynamics, GPField, _batched, _gp_settings, _make_exact,
                                      _make_variational, exact_neg_mll, neg_log_prior, sparse_neg_elbo)
from smashg_torch.dynamics.krr import KRRDynamics
from smashg_torch.errors import ConfigError

D = 3
TRAINER = {"progress": False, "seed": 0}


def rotation_step(z):
    """A rotation in the (0, 1) plane and a contraction of axis 2: a smooth nonlinear-free field."""
    c, s = np.cos(0.3), np.sin(0.3)
    A = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 0.8]])
    return z @ A.T - z


def saddle_step(z):
    """Another field: expansion along axis 0, contraction along 1, a drift along 2."""
    return np.stack([0.15 * z[:, 0], -0.25 * z[:, 1], 0.2 * np.tanh(z[:, 0])], axis=1)


def clips(step, seed, n=6, T=25, noise=0.01):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        z = [rng.normal(size=D)]
        for _ in range(T - 1):
            z.append(z[-1] + step(z[-1][None])[0] + noise * rng.normal(size=D))
        out.append(np.array(z))
    return out


@pytest.fixture(scope="module")
def data():
    return TrainData.from_trajectories(clips(rotation_step, 0), trainer=TRAINER)


@pytest.fixture(scope="module")
def exact(data):
    return GPDynamics(method="exact", epochs=40).fit(data)


@pytest.fixture(scope="module")
def sparse(data):
    return GPDynamics(method="variational", inducing=24, epochs=25, batch_size=48).fit(data)


def random_states(seed, n=11):
    return np.random.default_rng(seed).normal(size=(n, D))


@pytest.mark.parametrize("which", ["exact", "sparse"])
def test_field_is_gpytorchs_posterior(which, exact, sparse):
    model = exact if which == "exact" else sparse
    assert model.fitted_method == ("exact" if which == "exact" else "variational")
    Z = random_states(1)
    mean, latent_var, pred_var = model.gpytorch_posterior(Z)
    field = model.field()
    assert isinstance(field, GPField) and field.dim == D
    with torch.no_grad():
        z = torch.as_tensor(Z)
        np.testing.assert_allclose(field.f(z).numpy(), mean, rtol=0, atol=1e-6)
        np.testing.assert_allclose(field.f(z).numpy(), mean, rtol=0, atol=1e-10)  # float64: far closer still
        np.testing.assert_allclose(field.variance(z, observation_noise=False).numpy(), latent_var, rtol=1e-6, atol=1e-12)
        np.testing.assert_allclose(field.variance(z).numpy(), pred_var, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(model.f(Z), mean, atol=1e-10)


def test_training_objectives_are_gpytorchs():
    """The fast plain-torch losses equal gpytorch's ExactMarginalLogLikelihood and
    VariationalELBO, values and gradients."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(30, D, dtype=torch.float64, generator=g)
    t = torch.randn(D, 30, dtype=torch.float64, generator=g)
    gp, lik = _make_exact(x, t, D)
    gp, lik = gp.double().train(), lik.double().train()
    gp.covar_module.base_kernel.lengthscale = 1 + 2 * torch.rand(D, 1, D, dtype=torch.float64, generator=g)
    gp.covar_module.outputscale = 0.5 + torch.rand(D, dtype=torch.float64, generator=g)
    lik.noise = 0.05 + 0.2 * torch.rand(D, 1, dtype=torch.float64, generator=g)
    gp.mean_module.constant.data = 0.1 * torch.randn(D, dtype=torch.float64, generator=g)
    params = list(gp.parameters())
    with _gp_settings():
        ref = -gpytorch.mlls.ExactMarginalLogLikelihood(lik, gp)(gp(_batched(x, D)), t)
    ours = exact_neg_mll(gp, lik, x, t)
    torch.testing.assert_close(ours, ref, rtol=0, atol=1e-10)
    for a, b in zip(torch.autograd.grad(ours.sum(), params), torch.autograd.grad(ref.sum(), params)):
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-10)

    Zi = torch.randn(D, 8, D, dtype=torch.float64, generator=g)
    sgp, slik = _make_variational(Zi, D, 1e-6)
    sgp, slik = sgp.double().train(), slik.double().train()
    q = sgp.variational_strategy._variational_distribution
    q.variational_mean.data = 0.3 * torch.randn(D, 8, dtype=torch.float64, generator=g)
    q.chol_variational_covar.data = 0.5 * torch.eye(8, dtype=torch.float64) + 0.05 * torch.randn(D, 8, 8, dtype=torch.float64, generator=g)
    sgp.variational_strategy.variational_params_initialized.fill_(1)
    sparams = list(dict.fromkeys(list(sgp.parameters()) + list(slik.parameters())))
    with _gp_settings():
        ref = -gpytorch.mlls.VariationalELBO(slik, sgp, num_data=100)(sgp(_batched(x, D)), t)
    ours = sparse_neg_elbo(sgp, slik, x, t, 100)
    torch.testing.assert_close(ours, ref, rtol=0, atol=1e-10)
    for a, b in zip(torch.autograd.grad(ours.sum(), sparams), torch.autograd.grad(ref.sum(), sparams)):
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("which", ["exact", "sparse"])
def test_save_load_predicts_exactly_the_same(which, exact, sparse, data, tmp_path):
    dyn = exact if which == "exact" else sparse
    std = Standardizer(mean=np.zeros(D), scale=np.ones(D))
    GestureModel(dyn, std, "spin", None, {"pairs": len(data.X)}).save(tmp_path / "m")
    back = load_model(tmp_path / "m")
    assert isinstance(back.dynamics, GPDynamics) and back.dynamics.params() == dyn.params()
    assert back.dynamics.fitted_method == dyn.fitted_method
    Z = random_states(2)
    assert np.array_equal(back.step(Z, 0.7), GestureModel(dyn, std, "spin", None, {}).step(Z, 0.7))
    assert np.array_equal(back.dynamics.variance(Z), dyn.variance(Z))
    assert np.array_equal(back.dynamics.log_likelihood(data.X, data.Y), dyn.log_likelihood(data.X, data.Y))
    with np.load(tmp_path / "m" / "model.npz", allow_pickle=False) as z:  # plain arrays, no pickle
        assert all(z[k].dtype != object for k in z.files)


def test_variance_small_at_data_and_prior_far_away(exact, data):
    a = exact.arrays()
    prior = a["outputscale"] * a["y_scale"] ** 2
    noise = a["noise"] * a["y_scale"] ** 2
    at_data = exact.variance(data.X[:20], observation_noise=False)
    assert (at_data < 0.05 * prior).all()
    far = exact.variance(np.full((2, D), 60.0), observation_noise=False)
    np.testing.assert_allclose(far, np.broadcast_to(prior, far.shape), rtol=1e-9)
    np.testing.assert_allclose(exact.variance(data.X[:5]) - exact.variance(data.X[:5], observation_noise=False),
                               np.broadcast_to(noise, (5, D)), rtol=1e-9)
    # far away the mean falls back to the constant mean of each output
    np.testing.assert_allclose(exact.f(np.full((1, D), 60.0))[0], a["y_mean"] + a["y_scale"] * a["const"], atol=1e-9)


@pytest.mark.parametrize("which", ["exact", "sparse"])
def test_learns_a_rotation_field(which, exact, sparse):
    model = exact if which == "exact" else sparse
    Z = random_states(3, n=200) * 0.8
    err = np.abs(model.f(Z) - rotation_step(Z)).mean()
    assert err < 0.15 * np.abs(rotation_step(Z)).mean()  # predicting zero would score 1.0


def test_auto_switches_to_variational_above_max_exact(data):
    auto = GPDynamics(method="auto", max_exact=100)
    assert auto.resolve_method(100) == "exact" and auto.resolve_method(101) == "variational"
    assert GPDynamics(method="exact", max_exact=1).resolve_method(10**6) == "exact"
    model = GPDynamics(method="auto", max_exact=len(data.X) - 1, inducing=8, epochs=2).fit(data)
    assert model.fitted_method == "variational" and model.arrays()["inducing"].shape == (D, 8, D)
    model = GPDynamics(method="auto", max_exact=len(data.X), epochs=2).fit(data)
    assert model.fitted_method == "exact" and model.arrays()["X"].shape == data.X.shape


def test_log_likelihood_recognises_the_field(exact, data):
    other = GPDynamics(method="exact", epochs=40).fit(TrainData.from_trajectories(clips(saddle_step, 5), trainer=TRAINER))
    for step, seed in [(rotation_step, 10), (saddle_step, 11)]:
        test = TrainData.from_trajectories(clips(step, seed, n=3))
        ll_rot, ll_saddle = exact.log_likelihood(test.X, test.Y), other.log_likelihood(test.X, test.Y)
        assert ll_rot.shape == (len(test.X),) and np.isfinite(ll_rot).all()
        if step is rotation_step:
            assert ll_rot.mean() > ll_saddle.mean() + 1.0
        else:
            assert ll_saddle.mean() > ll_rot.mean() + 1.0


@pytest.mark.parametrize("kw,msg", [
    ({"method": "kriging"}, "unknown method 'kriging'; choose one of exact, variational, auto"),
    ({"inducing": 0}, "inducing must be a positive integer, got 0"),
    ({"inducing": -5}, "inducing must be a positive integer"),
    ({"inducing": 2.5}, "inducing must be a positive integer"),
    ({"max_exact": 0}, "max_exact must be a positive integer"),
    ({"epochs": 0}, "epochs must be a positive integer"),
    ({"lr": -0.1}, "lr must be a positive number"),
    ({"init_noise": 0}, "init_noise must be a positive number"),
    ({"validate": "yes"}, "validate must be true or false"),
    ({"noise_floor": 1e-6}, "noise_floor must be at least 0.0001"),
    ({"noise_floor": 0}, "noise_floor must be a positive number"),
    ({"lengthscale_prior": 0}, "lengthscale_prior must be a positive number"),
    ({"lengthscale_prior_sd": -1}, "lengthscale_prior_sd must be a positive number"),
    ({"outputscale_prior_sd": 0}, "outputscale_prior_sd must be a positive number"),
])
def test_bad_parameters(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        GPDynamics(**kw)


def test_registered_and_unfitted_errors():
    assert model_class("gp") is GPDynamics
    with pytest.raises(RuntimeError, match="not fitted"):
        GPDynamics().field()


def test_field_gradients(exact, sparse):
    z = torch.tensor(random_states(4, n=3), requires_grad=True)
    for model in (exact, sparse):
        field = model.field()
        assert torch.autograd.gradcheck(field.f, (z,))
        assert torch.autograd.gradcheck(lambda v: field.variance(v), (z,))
        jac = torch.autograd.functional.jacobian(lambda v: field.f(v).sum(0), z)
        assert torch.isfinite(jac).all()


def test_integration_stays_finite(exact, sparse):
    z0 = random_states(5, n=4)
    for model in (exact, sparse):
        traj = integrate(model.field(), z0, steps=25, delta=1.0, solver="rk4")
        assert traj.shape == (4, 26, D) and torch.isfinite(traj).all()
        # float32 works too (as for ONNX export or a GPU)
        assert torch.isfinite(integrate(model.field().float(), z0, steps=5, solver="rk4")).all()


def test_gaps_and_validation_clips():
    """Dropped frames (NaN rows) never form a pair; validate=True holds out a clip for early
    stopping, and the posterior still uses every pair."""
    trajs = clips(rotation_step, 7, n=4, T=20)
    trajs[1][5] = np.nan
    data = TrainData.from_trajectories(trajs, trainer={**TRAINER, "val_clips": 1})
    model = GPDynamics(method="exact", epochs=5, validate=True).fit(data)
    assert model.arrays()["X"].shape == data.X.shape and np.isfinite(model.arrays()["X"]).all()
    mean, _, _ = model.gpytorch_posterior(data.X[:5])
    np.testing.assert_allclose(model.f(data.X[:5]), mean, atol=1e-10)


def test_field_exports_to_onnx(exact, sparse):
    ort = pytest.importorskip("onnxruntime")
    import io
    import warnings

    Z = random_states(6, n=5)
    for model in (exact, sparse):
        buf = io.BytesIO()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            torch.onnx.export(model.field(), (torch.zeros((), dtype=torch.float64), torch.as_tensor(Z)), buf, dynamo=False,
                              input_names=["t", "z"], output_names=["dz"], dynamic_axes={"z": {0: "batch"}})
        sess = ort.InferenceSession(buf.getvalue())
        feeds = {i.name: Z for i in sess.get_inputs() if i.name == "z"}
        np.testing.assert_allclose(sess.run(None, feeds)[0], model.f(Z), atol=1e-10)


def test_prior_is_lognormal_per_output():
    """The MAP term: independent log-normal priors on each output's lengthscales and outputscale."""
    g = torch.Generator().manual_seed(1)
    gp, _ = _make_exact(torch.randn(10, D, dtype=torch.float64, generator=g), torch.zeros(D, 10, dtype=torch.float64), D)
    gp = gp.double()
    ls = 0.5 + 3 * torch.rand(D, 1, D, dtype=torch.float64, generator=g)
    os_ = 0.2 + torch.rand(D, dtype=torch.float64, generator=g)
    gp.covar_module.base_kernel.lengthscale, gp.covar_module.outputscale = ls, os_
    ls, os_ = gp.covar_module.base_kernel.lengthscale.detach(), gp.covar_module.outputscale.detach()  # as stored
    f64 = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    ref = -(torch.distributions.LogNormal(f64(np.log(2.5)), f64(0.3)).log_prob(ls.reshape(D, D)).sum(-1)
            + torch.distributions.LogNormal(f64(0.0), f64(0.7)).log_prob(os_))
    torch.testing.assert_close(neg_log_prior(gp, D, 2.5, 0.3, 0.7), ref, rtol=0, atol=1e-12)
    torch.testing.assert_close(neg_log_prior(gp, D, None, 0.3, None), torch.zeros(D, dtype=torch.float64))


def wobbly_clips(seed, n, T=30, noise=0.0005, wobble=0.08):
    """Nearly noise-free clips of a contracting spiral, each with its own smooth deviation (like
    demonstrations of one shape by a person): an unregularised GP explains each clip's wiggles
    by short lengthscales and almost no noise, and generalises worse to a new clip."""
    rng = np.random.default_rng(seed)
    c, s = np.cos(0.25), np.sin(0.25)
    A = 0.9 * np.array([[c, -s], [s, c]])
    out = []
    for _ in range(n):
        z = [np.array([2.0, 0.0]) + 0.3 * rng.normal(size=2)]
        w, ph = 2 * rng.normal(size=(2, 2)), rng.uniform(0, 2 * np.pi, size=2)
        for _ in range(T - 1):
            z.append(A @ z[-1] + wobble * np.sin(w @ z[-1] + ph) + noise * rng.normal(size=2))
        out.append(np.array(z))
    return out


def test_noise_floor_and_prior_stop_memorising():
    train = TrainData.from_trajectories(wobbly_clips(0, 4), trainer=TRAINER)
    test = TrainData.from_trajectories(wobbly_clips(100, 3))

    def rmse(model, d):
        return np.sqrt(((d.X + model.f(d.X) - d.Y) ** 2).mean())

    reg = GPDynamics(method="exact").fit(train)  # the defaults: noise floor and priors
    free = GPDynamics(method="exact", noise_floor=NOISE_MIN, lengthscale_prior=None, outputscale_prior_sd=None).fit(train)
    krr = KRRDynamics().fit(train)
    # the learned noise respects the floor; without it the likelihood takes far less noise
    assert (reg.arrays()["noise"] >= reg.noise_floor).all()
    assert (free.arrays()["noise"] < reg.noise_floor).all()
    # the unregularised GP memorises: far better on its training clips than on new ones
    assert rmse(free, test) > 1.5 * rmse(free, train)
    # the regularised one generalises better than it, and is close to kernel ridge (whose very long
    # lengthscale suits this nearly linear field: 0.0559 against 0.0506)
    assert rmse(reg, test) < rmse(free, test)
    assert rmse(reg, test) < 1.2 * rmse(krr, test)


# --- interrupts and Lightning's files ------------------------------------------------------

def test_an_interrupted_training_raises_keyboard_interrupt_and_leaves_no_checkpoint(tmp_path, monkeypatch):
    import signal

    from smashg_torch.dynamics import gp as gp_mod

    real, calls = gp_mod._gp_loss, []

    def loss(module, batch):  # Ctrl+C in the third step
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(module, batch)

    monkeypatch.setattr(gp_mod, "_gp_loss", loss)
    before = signal.getsignal(signal.SIGINT)
    train = TrainData.from_trajectories(clips(rotation_step, 0), trainer={**TRAINER, "log_dir": str(tmp_path / "logs")})
    with pytest.raises(KeyboardInterrupt):
        GPDynamics(method="exact", epochs=10).fit(train)
    assert signal.getsignal(signal.SIGINT) is before  # Lightning's SIG_IGN is undone
    assert not list(tmp_path.rglob("*.ckpt"))


def test_repeated_trainings_leave_no_lightning_checkpoints(tmp_path):
    train = TrainData.from_trajectories(clips(rotation_step, 0), trainer={**TRAINER, "log_dir": str(tmp_path / "logs")})
    a = GPDynamics(method="exact", epochs=3).fit(train)
    b = GPDynamics(method="exact", epochs=3).fit(train)
    assert not list(tmp_path.rglob("*.ckpt")) and not (tmp_path / "logs" / "lightning").exists()
    Z = np.random.default_rng(0).normal(size=(4, D))
    np.testing.assert_allclose(a.f(Z), b.f(Z), atol=1e-10)  # the best weights were still read back


def test_train_command_interrupted_is_error_interrupted_and_status_130(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    from smashg_torch.data import Clip, Dataset, save_dataset

    rng = np.random.default_rng(0)
    ds = [Clip(f"a{i}", "a", np.ones(12, bool), states=np.cumsum(0.3 * rng.normal(size=(12, 3)), axis=0), handedness="unknown")
          for i in range(3)]
    save_dataset(Dataset(ds, ["a"]), tmp_path / "d")
    # run the command as `python -m smashg_torch.train`, with Ctrl+C arriving during the GP's training
    script = (
        "import runpy, sys\n"
        "from smashg_torch.dynamics import gp\n"
        "def loss(module, batch): raise KeyboardInterrupt\n"
        "gp._gp_loss = loss\n"
        "sys.argv = ['smashg_torch.train'] + sys.argv[1:]\n"
        "runpy.run_module('smashg_torch.train', run_name='__main__')\n"
    )
    root = Path(__file__).resolve().parents[2]
    r = subprocess.run([sys.executable, "-c", script, "gesture=a", "model=gp", f"data.path={tmp_path / 'd'}", "data.generate=false",
                        "data.holdout=0", f"checkpoint_dir={tmp_path / 'ck'}", "trainer.progress=false", f"hydra.run.dir={tmp_path / 'h'}"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300, env={**__import__("os").environ, "PYTHONPATH": str(root)})
    assert r.returncode == 130, r.stderr
    assert r.stderr.strip().splitlines()[-1] == "error: interrupted"
    assert not (tmp_path / "ck" / "a" / "gp" / "model.json").exists() and not list(tmp_path.rglob("*.ckpt"))
