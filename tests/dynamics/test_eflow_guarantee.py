"""The default model's guarantee, case by case (issue 16): far starts settle with every solver
and step the tools accept, steps beyond the bound are refused in one line, the decay rates
have a floor, dimensions outside the flow still decay, the transient is bounded, order 2 is
refused, and held-out gestures are recognised by likelihood where the one-step error fails."""
import numpy as np
import pytest
import torch

from smashg_torch import DEFAULT_MODEL
from smashg_torch.analysis.recognition import recognise_by
from smashg_torch.dynamics import integrate
from smashg_torch.dynamics.eflow import K_MAX, K_MIN, STABILITY_LIMIT, EFlowDynamics
from smashg_torch.dynamics.fitting import fit_models
from smashg_torch.dynamics.node import torch_threads
from smashg_torch.errors import ConfigError, SmashgError
from smashg_torch.features import FeatureSpec, clip_states

from conftest import run_main


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    with torch_threads(1):
        yield


@pytest.fixture(scope="module")
def gestures():
    """The default model of each built-in gesture on clips 0-2; clip 3 of each held out."""
    from smashg_torch.data.synthetic import generate_dataset

    ds = generate_dataset(n_clips=4, seed=11)
    train = [i for i, c in enumerate(ds.clips) if not c.name.endswith("3")]
    models = fit_models(ds, ds.labels, DEFAULT_MODEL, {"epochs": 30}, FeatureSpec(), train_idx=train, trainer={"progress": False})
    return ds, models


def test_the_default_model_is_the_stable_flow():
    from smashg_torch.config import compose

    assert DEFAULT_MODEL == "eflow"
    assert compose("train", []).model.name == DEFAULT_MODEL and compose("evaluate", []).model.name == DEFAULT_MODEL


@pytest.mark.parametrize("solver,delta", [("euler", 0.5), ("euler", 1.0), ("euler", 1.5), ("rk4", 0.5), ("rk4", 1.0), ("rk4", 2.0)])
def test_far_starts_settle_at_the_end_pose(gestures, solver, delta):
    """Starts 3 standardised units from the end in every feature (the data's own spread is 1)."""
    ds, models = gestures
    rng = np.random.default_rng(0)
    for g in ("paper", "thumbs_up"):
        model = models[g]
        x_star = model.dynamics.field().x_star.numpy()
        z0 = model.standardizer.pin(x_star + 3.0 * rng.normal(size=(50, model.dim)))
        out = integrate(model.field(), z0, steps=int(200 / delta), delta=delta, solver=solver).numpy()
        assert np.isfinite(out).all()
        dist = np.linalg.norm(out - x_star, axis=-1)
        assert dist[:, -1].max() < 1e-4, (g, solver, delta)


def _random_flow(seed, dim=5, moving=(True, True, True, False, True)):
    f = EFlowDynamics(layers=4, hidden=8, seed=seed, subspace=None).init_field(0.3 * np.arange(dim), np.array(moving), k0=0.2)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in f.parameters():
            p.copy_(1.5 * torch.randn(p.shape, generator=g, dtype=torch.float64))
        f.k_raw[0] = 30.0  # one rate at its ceiling: the hardest case for a fixed step
    return f.requires_grad_(False)


@pytest.mark.parametrize("solver", ["euler", "midpoint", "rk4", "dopri5"])
def test_every_accepted_step_converges_for_any_parameters(solver):
    """Random flows (any weights, one rate at K_MAX) with the solver's largest accepted step:
    every step brings every latent distance closer, so every start ends at x*."""
    limit = STABILITY_LIMIT[solver] / K_MAX
    deltas = [0.3, 1.0, 4.0] if not np.isfinite(limit) else [0.3, 0.5 * limit, 0.98 * limit]
    rng = np.random.default_rng(1)
    for seed in (0, 1):
        f = _random_flow(seed)
        assert f.max_delta(solver) == pytest.approx(limit)
        x_star = f.x_star.numpy()
        z0 = x_star + 5.0 * rng.normal(size=(20, f.dim))
        for delta in deltas:
            rates = torch.cat([f.K(), f.K_perp()])
            assert rates.min() >= K_MIN
            worst = float(f.factors(rates, 1, delta, solver)[1].abs().max())  # the slowest factor per step
            assert worst < 1.0
            steps = int(np.ceil(np.log(1e-9) / np.log(worst)))
            out = integrate(f, z0, steps=steps, delta=delta, solver=solver).numpy()
            assert np.isfinite(out).all()
            assert np.abs(out[:, -1] - x_star).max() < 1e-6, (solver, delta, seed)


def test_a_step_beyond_the_bound_is_refused_in_one_line(gestures, tmp_path, capsys):
    from smashg_torch import rollout

    ds, models = gestures
    field = models["ok"].field()
    z0 = models["ok"].dynamics.field().x_star.numpy()[None]
    for solver, bad in [("euler", 2.0), ("midpoint", 2.5), ("rk4", 2.8)]:
        with pytest.raises(SmashgError, match=rf"delta {bad:g} is outside the model's guaranteed range for {solver}: delta < "):
            integrate(field, z0, steps=3, delta=bad, solver=solver)
    integrate(field, z0, steps=3, delta=50.0, solver="dopri5")  # the exact flow: any step
    from smashg_torch.data.dataset import save_dataset

    save_dataset(ds, tmp_path / "data")
    models["ok"].save(tmp_path / "ck" / "ok" / DEFAULT_MODEL)
    code, _, err = run_main(rollout.main, ["--gesture", "ok", "--checkpoints", tmp_path / "ck", "--data", tmp_path / "data",
                                           "--delta", "2.5", "--out", tmp_path / "out", "--no-plot"], capsys)
    assert code == 2 and err.count("\n") == 1 and "delta 2.5 is outside the model's guaranteed range for euler: delta < 2" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_rates_have_a_floor_and_a_ceiling_for_any_parameter(dtype):
    f = _random_flow(0).to(dtype)
    with torch.no_grad():
        f.k_raw.fill_(-1e4)
        f.kp_raw.fill_(-1e4)
    assert torch.all(f.K() > 0) and torch.all(f.K_perp() > 0)  # softplus(-1e4) is exactly 0
    np.testing.assert_allclose(f.K().numpy(), K_MIN, rtol=1e-6)
    np.testing.assert_allclose(f.K_perp().numpy(), K_MIN, rtol=1e-6)
    with torch.no_grad():
        f.k_raw.fill_(1e4)
        f.kp_raw.fill_(float("inf"))
    np.testing.assert_allclose(f.K().numpy(), K_MAX, rtol=1e-6)
    np.testing.assert_allclose(f.K_perp().numpy(), K_MAX, rtol=1e-6)


def test_dimensions_outside_the_flow_decay_so_the_end_is_the_only_equilibrium(gestures):
    ds, models = gestures
    inner = models["paper"].dynamics.field()  # the whole state, none held by the standardiser
    x_star = inner.x_star.numpy()
    moving = set(inner.moving.tolist())
    outside = [i for i in range(inner.dim) if i not in moving]
    rng = np.random.default_rng(2)
    if outside:
        z = np.repeat(x_star[None], 3, axis=0)
        z[:, outside] += rng.normal(size=(3, len(outside)))
        fz = inner.f(torch.as_tensor(z)).numpy()
        assert np.all(np.abs(fz[:, outside]) > 0)
        assert np.all(fz[:, outside] * (z - x_star)[:, outside] < 0)  # back towards x*
    # directions of the moving dimensions outside the flow's subspace decay as well
    z = x_star + rng.normal(size=(20, inner.dim))
    assert np.linalg.norm(inner.f(torch.as_tensor(z)).numpy(), axis=1).min() > 0
    out = integrate(inner, z, steps=300, delta=1.0, solver="euler").numpy()
    assert np.abs(out[:, -1] - x_star).max() < 1e-6


def test_the_transient_from_far_starts_stays_within_its_bound(gestures):
    """|x(t) - x*| <= transient_bound(rho) for starts rho from the end: at 1x and 100x the data's
    range. At 1x some paths first move away (peak > rho), so the naive bound rho would fail."""
    ds, models = gestures
    model = models["paper"]
    inner = model.dynamics.field()
    x_star = inner.x_star.numpy()
    z = np.concatenate([model.standardizer.transform(clip_states(c, FeatureSpec())) for c in ds.by_label("paper")])
    z = z[np.isfinite(z).all(1)]
    span = float((z.max(0) - z.min(0)).max())
    rng = np.random.default_rng(3)
    peaks = {}
    for mult in (1, 100):
        rho = mult * span
        d = rng.normal(size=(200, inner.dim))
        z0 = x_star + rho * d / np.linalg.norm(d, axis=1, keepdims=True)
        for solver, delta in [("rk4", 1.0), ("euler", 1.5), ("dopri5", 1.0)]:
            out = integrate(inner, z0, steps=300, delta=delta, solver=solver).numpy()
            peak = np.linalg.norm(out - x_star, axis=-1).max()
            assert peak <= inner.transient_bound(rho), (mult, solver)
            peaks[mult, solver] = peak / rho
    assert peaks[1, "rk4"] > 1.0


def test_order_two_is_refused_in_one_line(gestures):
    ds, _ = gestures
    with pytest.raises(ConfigError) as info:
        fit_models(ds, ["ok"], DEFAULT_MODEL, {"epochs": 1}, FeatureSpec(), order=2)
    assert "state.order=2" in str(info.value) and "\n" not in str(info.value)


def test_held_out_gestures_are_recognised_by_likelihood(gestures):
    """On this known case the likelihood recognises all six held-out clips; the one-step error
    (the study's score) confuses three of them with thumbs_up."""
    ds, models = gestures
    held = [c for c in ds.clips if c.name.endswith("3")]
    by_likelihood = [recognise_by(models, c, "likelihood")[0] for c in held]
    by_one_step = [recognise_by(models, c, "one_step")[0] for c in held]
    assert by_likelihood == [c.label for c in held]
    assert sum(p == c.label for p, c in zip(by_one_step, held)) < len(held)


def test_the_likelihood_is_a_full_gaussian_at_the_model_horizon(gestures):
    """log p(z[t+h] | z[t]) is the Gaussian around the exact h-frame prediction with the stored
    (shrunk, full) covariance, and the recogniser pairs frames h apart."""
    from scipy.stats import multivariate_normal

    from smashg_torch.analysis.evaluation import standardised_states
    from smashg_torch.analysis.recognition import likelihood_terms
    from smashg_torch.dynamics.eflow import LIK_HORIZON_DEFAULT

    ds, models = gestures
    model = models["ok"]
    dyn = model.dynamics
    assert dyn.likelihood_horizon == LIK_HORIZON_DEFAULT == dyn.params()["lik_horizon"]
    clip = next(c for c in ds.clips if c.label == "ok" and c.name.endswith("3"))
    z = standardised_states(model, clip)
    h = dyn.likelihood_horizon
    cov = np.linalg.inv(dyn.arrays()["lik_prec"])
    assert np.abs(cov - np.diag(np.diag(cov))).max() > 1e-6  # full, not diagonal
    t = 4
    pred = dyn.ahead(z[t:t + 1], h)
    assert np.allclose(pred, integrate(model.field(), z[t:t + 1], steps=h * 20, delta=0.05, solver="rk4").numpy()[:, -1], atol=1e-6)
    want = multivariate_normal(mean=pred[0], cov=cov, allow_singular=False).logpdf(z[t + h])
    terms = likelihood_terms(model, clip)
    assert terms[t] == pytest.approx(want, rel=1e-9)
    assert np.isnan(terms[len(z) - h:]).all() and np.isfinite(terms[: len(z) - h]).all()
    # refitting at another horizon changes what is paired
    trajs = [standardised_states(model, c) for c in ds.clips if c.label == "ok" and not c.name.endswith("3")]
    dyn.fit_likelihood(trajs, 1)
    try:
        assert dyn.likelihood_horizon == 1
        one = likelihood_terms(model, clip)
        assert np.isfinite(one[: len(z) - 1]).all() and one[t] != pytest.approx(terms[t])
    finally:
        dyn.fit_likelihood(trajs, h)
    with pytest.raises(ConfigError, match="lik_horizon"):
        EFlowDynamics(lik_horizon=0)


def test_the_shrunk_covariance_keeps_strong_correlations_and_stays_invertible():
    from smashg_torch.dynamics.eflow import shrunk_covariance

    rng = np.random.default_rng(3)
    a = rng.normal(size=(400, 1))
    R = np.hstack([a, a + 0.1 * rng.normal(size=(400, 1)), rng.normal(size=(400, 2))])
    C = shrunk_covariance(R)
    corr = C[0, 1] / np.sqrt(C[0, 0] * C[1, 1])
    assert 0.9 < corr < 0.999 and np.allclose(np.diag(C), (R * R).mean(axis=0))
    few = shrunk_covariance(rng.normal(size=(5, 20)))  # fewer residuals than dimensions
    assert np.linalg.eigvalsh(few).min() > 0
