"""Gaussian-process dynamics: GP regression of the step ``y[t+1] - y[t]`` on ``y[t]`` (gpytorch).

One independent GP per output feature, batched over the D outputs (``batch_shape=[D]``), each
with a constant mean, an ARD RBF kernel ``ScaleKernel(RBFKernel(ard_num_dims=D))`` and its own
Gaussian noise. The targets are standardised per output inside the model (so one set of
initial values and constraints suits every feature); hyperparameters are learned with Adam
through :func:`~smashg_torch.dynamics.lightning.train_module`. The gpytorch models hold
the hyperparameters and give the reference posterior; the objectives are written out in plain
torch (:func:`exact_neg_mll`, :func:`sparse_neg_elbo`), equal to gpytorch's
``ExactMarginalLogLikelihood`` / ``VariationalELBO`` in value and gradient (tested) but 2-3x
faster here, where memory traffic over the (D, N, N) arrays bounds a fit:

* ``exact``: the exact marginal likelihood of every training pair (one full batch); the
  posterior is then conditioned on all pairs, held-out clips included;
* ``variational``: a sparse GP (``ApproximateGP``, whitened inducing points, initialised by
  k-means and learned) trained with the ELBO in minibatches; at the end ``q(u)`` is set to
  its closed-form optimum (Titsias 2009) for the learned hyperparameters on all pairs;
* ``auto``: exact up to ``max_exact`` pairs, variational above.

Sampling: :meth:`GPDynamics.step_variance` is the posterior hook that
:mod:`smashg_torch.synthesis.posterior` samples trajectories through (one step at a time from
the predictive distribution of the next frame); :mod:`smashg_torch.analysis.calibration`
checks its bands against held-out frames.

The posterior mean is the vector field: :class:`GPField` evaluates it (and the predictive
variance) in plain torch from buffers, so it integrates with torchdiffeq, differentiates and
exports like any other field. Saving stores hyperparameters and training pairs (or inducing
variables) as arrays; the posterior is recomputed from them by the same code on fit and on
load, so a reloaded model predicts bit-for-bit what the fitted one did.
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import torch

from ..errors import ConfigError
from .base import DynamicsModel, TrainData, register
from .field import VectorField

METHODS = ("exact", "variational", "auto")
#: lower bounds (in standardised input / target units) that keep the fit well posed
LENGTHSCALE_MIN = 0.05
NOISE_MIN = 1e-4  # the smallest ``noise_floor`` accepted
JITTER = 1e-6  # added to K_ZZ of the sparse GP (gpytorch's float64 default)
#: Adam epochs when ``epochs`` is None: full-batch steps (exact) or passes over the pairs (variational)
DEFAULT_EPOCHS = {"exact": 60, "variational": 20}
_LOG_2PI = math.log(2 * math.pi)
_DT = torch.float64


def _positive_int(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigError(f"gp: {name} must be a positive integer, got {value!r}")
    return int(value)


def _positive_float(name, value, optional=False):
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
            or not (math.isfinite(value) and value > 0):
        raise ConfigError(f"gp: {name} must be a positive number, got {value!r}")
    return float(value)


# --------------------------------------------------------------------------------------------
# plain-torch posterior (shared by fit, load and the field)
# --------------------------------------------------------------------------------------------

def _sqdist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(..., n, d), (..., m, d) -> (..., n, m) squared distances, clamped at 0."""
    sq = (a * a).sum(-1, keepdim=True) - 2 * a @ b.transpose(-1, -2) + (b * b).sum(-1)[..., None, :]
    return sq.clamp_min(0)


def _cholesky(K: torch.Tensor) -> torch.Tensor:
    """Cholesky factor; adds a growing jitter (deterministically) if K is numerically singular."""
    L, info = torch.linalg.cholesky_ex(K)
    jitter = 1e-10
    eye = torch.eye(K.shape[-1], dtype=K.dtype, device=K.device)
    while bool((info > 0).any()):
        if jitter > 1e-2:
            raise FloatingPointError("gp: kernel matrix is not positive definite")
        L, info = torch.linalg.cholesky_ex(K + jitter * eye)
        jitter *= 10
    return L


def _posterior(a: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """The field's buffers from the saved arrays (hyperparameters in standardised-target units).

    Exact: ``L = chol(K_XX + s I)``, ``alpha = (K_XX + s I)^{-1} (t - c)``.
    Variational (whitened): ``L = chol(K_ZZ + jitter I)``, ``alpha = L^{-T} m``, ``R = chol(S)``.
    """
    t = {k: torch.as_tensor(np.asarray(v), dtype=_DT) for k, v in a.items()}
    inv_ls = (1.0 / t["lengthscale"])[:, None, :]                         # (D, 1, Din)
    os_ = t["outputscale"]                                                 # (D,)
    variational = "inducing" in t
    if variational:
        centers = t["inducing"] * inv_ls                                   # (D, M, Din)
    else:
        centers = t["X"][None] * inv_ls                                    # (D, N, Din)
    n = centers.shape[-2]
    eye = torch.eye(n, dtype=_DT)
    K = os_[:, None, None] * torch.exp(-0.5 * _sqdist(centers, centers))
    out = {}
    if variational:
        L = _cholesky(K + float(t["jitter"]) * eye)
        alpha = torch.linalg.solve_triangular(L.transpose(-1, -2), t["q_mean"][..., None], upper=True)
        out["q_chol"] = torch.tril(t["q_chol"])
        out["jitter"] = t["jitter"].reshape(())
    else:
        L = _cholesky(K + t["noise"][:, None, None] * eye)
        targets = ((t["R"] - t["y_mean"]) / t["y_scale"]).T                # (D, N)
        alpha = torch.cholesky_solve((targets - t["const"][:, None])[..., None], L)
        out["jitter"] = torch.zeros((), dtype=_DT)
    ys = t["y_scale"]
    out.update(
        centers=centers,
        centers_sq=(centers * centers).sum(-1)[:, None, :],
        inv_ls=inv_ls,
        weights=(ys * os_)[:, None, None] * alpha,
        bias=t["y_mean"] + ys * t["const"],
        outputscale=os_,
        chol=L,
        var_scale=ys * ys,
        noise=ys * ys * t["noise"],
    )
    return out


class GPField(VectorField):
    """The GP posterior in plain torch: per output ``d``,
    ``f_d(z) = b_d + sum_i w_di exp(-0.5 |(z - x_i) / l_d|^2)`` (``x_i`` the training inputs, or
    the inducing points), and :meth:`variance` the posterior (predictive) variance."""

    def __init__(self, buffers: dict[str, torch.Tensor]):
        super().__init__()
        for k, v in buffers.items():
            self.register_buffer(k, v.clone())
        self.sparse = "q_chol" in buffers
        self.dim = int(self.inv_ls.shape[-1])

    def _k(self, z: torch.Tensor) -> torch.Tensor:
        """(B, D) -> (D, B, N) unit-scale kernel values against the centres."""
        zs = z[None] * self.inv_ls                                         # (D, B, Din)
        sq = (zs * zs).sum(-1, keepdim=True) - 2 * zs @ self.centers.transpose(-1, -2) + self.centers_sq
        return torch.exp(-0.5 * sq.clamp_min(0))

    def f(self, z: torch.Tensor) -> torch.Tensor:
        return (self._k(z) @ self.weights)[..., 0].T + self.bias

    def variance(self, z: torch.Tensor, observation_noise: bool = True) -> torch.Tensor:
        """(B, D) posterior variance of the step at ``z``; with ``observation_noise`` the
        predictive variance of an observed step (the Gaussian noise added)."""
        k = self.outputscale[:, None, None] * self._k(z)                   # (D, B, N)
        A = torch.linalg.solve_triangular(self.chol, k.transpose(-1, -2), upper=False)  # (D, N, B)
        var = self.outputscale[:, None] + self.jitter - (A * A).sum(-2)
        if self.sparse:
            RA = self.q_chol.transpose(-1, -2) @ A
            var = var + (RA * RA).sum(-2)
        var = var.clamp_min(0) * self.var_scale[:, None]
        if observation_noise:
            var = var + self.noise[:, None]
        return var.T

    def log_density(self, z: torch.Tensor, z_next: torch.Tensor) -> torch.Tensor:
        """(B,) predictive log density of ``z_next`` given ``z``, summed over the outputs."""
        var = self.variance(z)
        r = z_next - z - self.f(z)
        return -0.5 * (_LOG_2PI + var.log() + r * r / var).sum(-1)


# --------------------------------------------------------------------------------------------
# gpytorch models (used for learning the hyperparameters)
# --------------------------------------------------------------------------------------------

def _kernel_parts(D: int, din: int):
    import gpytorch
    from gpytorch.constraints import GreaterThan

    batch = torch.Size([D])
    mean = gpytorch.means.ConstantMean(batch_shape=batch)
    covar = gpytorch.kernels.ScaleKernel(
        gpytorch.kernels.RBFKernel(ard_num_dims=din, batch_shape=batch, lengthscale_constraint=GreaterThan(LENGTHSCALE_MIN)),
        batch_shape=batch,
    )
    return mean, covar


def _make_exact(x: torch.Tensor, t: torch.Tensor, D: int, noise_floor: float = NOISE_MIN):
    import gpytorch

    class BatchExactGP(gpytorch.models.ExactGP):
        def __init__(self, x, t, likelihood):
            super().__init__(x, t, likelihood)
            self.mean_module, self.covar_module = _kernel_parts(D, x.shape[-1])

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))

    lik = _likelihood(D, noise_floor)
    return BatchExactGP(_batched(x, D), t, lik), lik


def _make_variational(Z: torch.Tensor, D: int, jitter: float, noise_floor: float = NOISE_MIN):
    import gpytorch

    class BatchSparseGP(gpytorch.models.ApproximateGP):
        def __init__(self, Z):
            q = gpytorch.variational.CholeskyVariationalDistribution(Z.shape[-2], batch_shape=torch.Size([D]))
            strategy = gpytorch.variational.VariationalStrategy(self, Z, q, learn_inducing_locations=True, jitter_val=jitter)
            super().__init__(strategy)
            self.mean_module, self.covar_module = _kernel_parts(D, Z.shape[-1])

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))

    return BatchSparseGP(Z), _likelihood(D, noise_floor)


def _likelihood(D: int, noise_floor: float = NOISE_MIN):
    """Gaussian noise per output, constrained above ``noise_floor`` (standardised-target units,
    i.e. a fraction of each output's step variance)."""
    import gpytorch
    from gpytorch.constraints import GreaterThan

    return gpytorch.likelihoods.GaussianLikelihood(batch_shape=torch.Size([D]), noise_constraint=GreaterThan(noise_floor))


def _batched(x: torch.Tensor, D: int) -> torch.Tensor:
    """(N, Din) -> (D, N, Din): the same inputs for each output's GP."""
    return x.expand(D, *x.shape)


class _threads:
    """Run with ``n`` torch threads (restored after). Batched Cholesky factorisations of many
    small matrices are far slower multi-threaded on small or busy machines."""

    def __init__(self, n: int | None):
        self.n = n

    def __enter__(self):
        self.prev = torch.get_num_threads()
        if self.n is not None:
            torch.set_num_threads(self.n)

    def __exit__(self, *exc):
        torch.set_num_threads(self.prev)


def _gp_settings():
    """Exact linear algebra (Cholesky, never CG/Lanczos) at every size we use."""
    import contextlib

    import gpytorch

    stack = contextlib.ExitStack()
    stack.enter_context(gpytorch.settings.max_cholesky_size(10**7))
    stack.enter_context(gpytorch.settings.fast_pred_var(False))
    return stack


def _lognormal_nlp(v: torch.Tensor, median: float, sigma: float) -> torch.Tensor:
    """Negative log density of a log-normal prior (median ``median``, log-sd ``sigma``) at ``v``."""
    lv = v.log()
    return lv + 0.5 * ((lv - math.log(median)) / sigma) ** 2 + math.log(sigma) + 0.5 * _LOG_2PI


def neg_log_prior(gp, D: int, ls_median: float | None, ls_sigma: float, os_sigma: float | None) -> torch.Tensor:
    """(D,) negative log prior density of each output GP's hyperparameters: independent
    log-normal priors on the ARD lengthscales (median ``ls_median``, log-sd ``ls_sigma``;
    none if ``ls_median`` is None) and on the outputscale (median 1, the standardised target
    variance, log-sd ``os_sigma``; none if None)."""
    kern = gp.covar_module
    out = torch.zeros(D, dtype=kern.outputscale.dtype, device=kern.outputscale.device)
    if ls_median is not None:
        out = out + _lognormal_nlp(kern.base_kernel.lengthscale.reshape(D, -1), ls_median, ls_sigma).sum(-1)
    if os_sigma is not None:
        out = out + _lognormal_nlp(kern.outputscale.reshape(D), 1.0, os_sigma)
    return out


class _Wrapped(torch.nn.Module):
    """gp + likelihood as one module for Lightning; ``y_mean``/``y_scale`` standardise targets;
    ``prior``: (ls_median, ls_sigma, os_sigma) of :func:`neg_log_prior`."""

    def __init__(self, gp, likelihood, y_mean, y_scale, num_data, exact, prior=(None, 1.0, None)):
        super().__init__()
        self.gp, self.likelihood = gp, likelihood
        self.register_buffer("y_mean", torch.as_tensor(y_mean, dtype=_DT))
        self.register_buffer("y_scale", torch.as_tensor(y_scale, dtype=_DT))
        self.num_data, self.exact = num_data, exact
        self.prior = tuple(prior)

    def targets(self, x, y):
        return ((y - x - self.y_mean) / self.y_scale).T                    # (D, B)


class _ExactNLL(torch.autograd.Function):
    """Negative exact marginal log likelihood per pair, one value per output GP (D,), of targets
    ``t`` (D, N) at shared inputs ``x`` (N, Din) under ``K = os * exp(-0.5 |(x_i - x_j) * s|^2) +
    noise * I`` and a constant mean; ``s`` (D, Din) are inverse lengthscales.

    The gradient is analytic: with ``a = K^{-1} (t - c)`` and ``W = (K^{-1} - a a^T) / 2``,
    ``d noise = tr W``, ``d os = sum(W * E)``, and for ``G = W * E``
    ``d s_k = -os s_k (2 sum_i (G 1)_i x_ik^2 - 2 (x^T G x)_kk)``. It touches each (D, N, N)
    array a few times instead of the dozen elementwise passes of differentiating the kernel
    graph (this machine's memory bandwidth, not its arithmetic, is what limits a GP fit here)."""

    @staticmethod
    def forward(ctx, x, t, inv_ls, os_, noise, const):
        # in-place where possible: allocating and first touching a (D, N, N) array costs as
        # much as an arithmetic pass over it
        n = x.shape[0]
        xs = x[None] * inv_ls[:, None, :]                                   # (D, N, Din)
        h = -0.5 * (xs * xs).sum(-1, keepdim=True)
        one = torch.ones_like(h)
        # one matmul gives -|xs_i - xs_j|^2 / 2 = xs_i.xs_j - |xs_i|^2/2 - |xs_j|^2/2
        E = torch.bmm(torch.cat([xs, h, one], -1), torch.cat([xs, one, h], -1).transpose(-1, -2))
        E.clamp_(max=0).exp_()
        K = E * os_[:, None, None]
        K.diagonal(dim1=-2, dim2=-1).add_(noise[:, None])
        L = _cholesky(K)
        del K
        logdet = 2 * L.diagonal(dim1=-2, dim2=-1).log().sum(-1)
        Kinv = torch.cholesky_inverse(L)
        del L
        r = t - const[:, None]
        a = (Kinv @ r[..., None])[..., 0]                                  # (D, N)
        ctx.save_for_backward(x, inv_ls, os_, E, Kinv, a)
        return 0.5 * ((r * a).sum(-1) + logdet + n * _LOG_2PI) / n

    @staticmethod
    def backward(ctx, g):
        x, inv_ls, os_, E, W, a = ctx.saved_tensors
        n = x.shape[0]
        gn = g / n
        W.baddbmm_(a[:, :, None], a[:, None, :], alpha=-1)                 # 2 dNLL/dK, up to gn
        half = 0.5 * gn
        d_noise = half * W.diagonal(dim1=-2, dim2=-1).sum(-1)
        W.mul_(E)                                                          # G = W * E
        rows = W.sum(-1)                                                   # (D, N)
        d_os = half * rows.sum(-1)
        quad = (x[None] * torch.matmul(W, x)).sum(-2)                      # (x^T G x)_kk: (D, Din)
        term = 2 * (rows @ (x * x)) - 2 * quad
        d_inv_ls = -(half * os_)[:, None] * inv_ls * term
        d_const = -gn * a.sum(-1)
        return None, None, d_inv_ls, d_os, d_noise, d_const


def exact_neg_mll(gp, likelihood, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """(D,) negative exact marginal log likelihood per pair of targets ``t`` (D, N) at inputs
    ``x`` (N, Din): what gpytorch's ``ExactMarginalLogLikelihood`` gives for the batch GP
    (no priors are used), from the gpytorch model's hyperparameters with the analytic
    gradient of :class:`_ExactNLL`."""
    kern = gp.covar_module
    D = t.shape[0]
    inv_ls = 1.0 / kern.base_kernel.lengthscale.reshape(D, -1)
    return _ExactNLL.apply(x, t, inv_ls, kern.outputscale, likelihood.noise.reshape(D), gp.mean_module.constant)


def _scaled_kernel(a: torch.Tensor, b: torch.Tensor, os_: torch.Tensor) -> torch.Tensor:
    """``os * exp(-|a_i - b_j|^2 / 2)`` for inputs already divided by the lengthscales (one
    matmul of inputs augmented with their half squared norms)."""
    ha, hb = -0.5 * (a * a).sum(-1, keepdim=True), -0.5 * (b * b).sum(-1, keepdim=True)
    half_neg_sq = torch.cat([a, ha, torch.ones_like(ha)], -1) @ torch.cat([b, torch.ones_like(hb), hb], -1).transpose(-1, -2)
    return os_[:, None, None] * torch.exp(half_neg_sq.clamp(max=0))


def sparse_neg_elbo(gp, likelihood, x: torch.Tensor, t: torch.Tensor, num_data: int) -> torch.Tensor:
    """(D,) negative ELBO per pair of the sparse batch GP on a minibatch ``x`` (B, Din), ``t``
    (D, B): what gpytorch's ``VariationalELBO`` gives for the whitened ``VariationalStrategy``
    (expected log likelihood averaged over the batch minus ``KL(q(u) || N(0, I)) / num_data``),
    written out in plain torch with fewer passes over the (D, M, B) arrays."""
    strat = gp.variational_strategy
    q = strat._variational_distribution
    kern = gp.covar_module
    D = t.shape[0]
    inv_ls = 1.0 / kern.base_kernel.lengthscale.reshape(D, -1)
    os_, s, c = kern.outputscale, likelihood.noise.reshape(D), gp.mean_module.constant
    Zs, xs = strat.inducing_points * inv_ls[:, None, :], x[None] * inv_ls[:, None, :]
    M, jitter = Zs.shape[-2], strat.jitter_val
    L = torch.linalg.cholesky(_scaled_kernel(Zs, Zs, os_) + jitter * torch.eye(M, dtype=x.dtype, device=x.device))
    A = torch.linalg.solve_triangular(L, _scaled_kernel(Zs, xs, os_), upper=False)  # K_ZZ^{-1/2} K_ZX
    m, R = q.variational_mean, torch.tril(q.chol_variational_covar)
    mu = c[:, None] + (m[:, None, :] @ A)[:, 0]
    RA = R.transpose(-1, -2) @ A
    var = os_[:, None] + jitter - (A * A).sum(-2) + (RA * RA).sum(-2)
    ell = -0.5 * (_LOG_2PI + s.log()[:, None]) - ((t - mu) ** 2 + var) / (2 * s[:, None])
    kl = 0.5 * ((R * R).sum((-1, -2)) + (m * m).sum(-1) - M - 2 * R.diagonal(dim1=-2, dim2=-1).abs().log().sum(-1))
    return kl / num_data - ell.mean(-1)


def _gp_loss(module: _Wrapped, batch) -> torch.Tensor:
    """Training: negative exact MLL (or ELBO) plus the hyperparameter prior's negative log
    density, per pair, summed over outputs. Validation
    (module in eval mode): negative predictive log density of the held-out pairs."""
    import gpytorch

    x, y = batch[0], batch[1]
    t = module.targets(x, y)
    D = t.shape[0]
    xb = _batched(x, D)
    with _gp_settings(), warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=gpytorch.utils.warnings.NumericalWarning)
        if module.training:
            # MAP: the prior's negative log density, per training pair like the objectives
            nlp = neg_log_prior(module.gp, D, *module.prior) / module.num_data
            if module.exact:
                module.gp.set_train_data(xb, t, strict=False)  # the full batch, for validation's posterior
                return (exact_neg_mll(module.gp, module.likelihood, x, t) + nlp).sum()
            return (sparse_neg_elbo(module.gp, module.likelihood, x, t, module.num_data) + nlp).sum()
        pred = module.likelihood(module.gp(xb))
        var = pred.variance
        return 0.5 * (_LOG_2PI + var.log() + (t - pred.mean) ** 2 / var).sum(0).mean()


# --------------------------------------------------------------------------------------------
# the model
# --------------------------------------------------------------------------------------------

@register("gp")
class GPDynamics(DynamicsModel):
    """GP regression of the step (see the module docstring).

    Parameters: ``method`` exact | variational | auto; ``max_exact``: the most pairs ``auto``
    fits exactly; ``inducing``: inducing points of the sparse GP; ``epochs``: Adam epochs for
    the hyperparameters (None: 60 full-batch steps for exact, 20 passes for variational);
    ``lr``: Adam's learning rate (None: the trainer's ``lr``); ``init_lengthscale``: initial
    lengthscale in standardised units (None: sqrt(D)); ``init_noise``: initial noise variance
    as a fraction of each output's step variance (raised to twice ``noise_floor``);
    ``batch_size``: minibatch of the sparse GP's ELBO (None: the trainer's ``batch_size``);
    ``validate``: early stopping on the predictive density of held-out clips (the trainer's
    ``val_clips``, or the given validation clips); False (default): every clip trains, the
    marginal likelihood (ELBO) itself is the criterion and the best epoch's is kept;
    ``threads``: torch threads while fitting (None: leave torch's setting; 1 is fastest for
    these many small factorisations on a small machine). The GP always trains in float64.

    Regularisation (the hyperparameters are MAP estimates, not maximum likelihood):
    ``noise_floor``: lower bound (gpytorch ``GreaterThan``) on each output's noise variance as a
    fraction of its step variance (the targets are standardised), the noise starting at
    ``max(init_noise, 2 * noise_floor)``; ``lengthscale_prior``: median of a log-normal prior
    on every ARD lengthscale, in units of sqrt(D) like the initial lengthscale (None: no prior),
    with log-sd ``lengthscale_prior_sd``; ``outputscale_prior_sd``: log-sd of a log-normal prior
    of median 1 on the outputscale (None: none). The prior's negative log density is added to
    the objective per training pair, as gpytorch's marginal likelihood does.

    Why: fitted by maximum likelihood on human demonstrations (LASA handwriting, a few smooth
    demos per shape), the noise went to ~0 and the lengthscales short: the GP interpolated its
    training demos and a rollout from a new demo's start could leave them. The defaults
    (``noise_floor=0.5``, ``lengthscale_prior=2.0``, ``lengthscale_prior_sd=0.25``, no
    outputscale prior) were chosen only on an inner split of the training demos of 20 LASA
    development shapes (per shape: fit on 5 of demos 0-5, DTW of the rollout on the 6th, one
    inner fold per shape; demo 6 and the other LASA shapes never looked at;
    ``experiments/tune_gp.py inner --offsets 0``). Mean (median) DTW over the shapes, mm/step:
    kernel ridge 3.84 (2.71); the unregularised GP 11.80 (2.76); noise floor only 0.1: 7.09,
    0.3: 4.53; lengthscale prior only: 11.5-12.1; floor 0.3 with prior 1.41/0.5: 3.60,
    2.0/0.25: 2.92 (1.47), 3.0/0.25: 2.74 (1.51); floor 0.5 with prior 2.0/0.25: 2.40 (1.52),
    the best tried. ``noise_floor=1e-4, lengthscale_prior=None`` is the old, unregularised GP.
    Checked once afterwards (not used to choose): fit on demos 0-5, rollout DTW on held-out demo
    6 / on the training demos, mean over the 20 shapes: regularised GP 3.99 / 1.96, the old GP
    13.62 / 1.75, kernel ridge 5.53 / 3.91 (``experiments/tune_gp.py outer``).
    """

    def __init__(self, method: str = "auto", max_exact: int = 800, inducing: int = 128, epochs: int | None = None,
                 lr: float | None = 0.1, init_lengthscale: float | None = None, init_noise: float = 0.1,
                 batch_size: int | None = None, validate: bool = False, threads: int | None = 1,
                 noise_floor: float = 0.5, lengthscale_prior: float | None = 2.0,
                 lengthscale_prior_sd: float = 0.25, outputscale_prior_sd: float | None = None):
        if method not in METHODS:
            raise ConfigError(f"gp: unknown method {method!r}; choose one of {', '.join(METHODS)}")
        self.method = method
        self.max_exact = _positive_int("max_exact", max_exact)
        self.inducing = _positive_int("inducing", inducing)
        self.epochs = None if epochs is None else _positive_int("epochs", epochs)
        self.lr = _positive_float("lr", lr, optional=True)
        self.init_lengthscale = _positive_float("init_lengthscale", init_lengthscale, optional=True)
        self.init_noise = _positive_float("init_noise", init_noise)
        self.batch_size = None if batch_size is None else _positive_int("batch_size", batch_size)
        self.threads = None if threads is None else _positive_int("threads", threads)
        if not isinstance(validate, bool):
            raise ConfigError(f"gp: validate must be true or false, got {validate!r}")
        self.validate = validate
        self.noise_floor = _positive_float("noise_floor", noise_floor)
        if self.noise_floor < NOISE_MIN:
            raise ConfigError(f"gp: noise_floor must be at least {NOISE_MIN}, got {noise_floor!r}")
        self.lengthscale_prior = _positive_float("lengthscale_prior", lengthscale_prior, optional=True)
        self.lengthscale_prior_sd = _positive_float("lengthscale_prior_sd", lengthscale_prior_sd)
        self.outputscale_prior_sd = _positive_float("outputscale_prior_sd", outputscale_prior_sd, optional=True)
        self._arrays: dict[str, np.ndarray] | None = None
        self._buffers: dict[str, torch.Tensor] | None = None
        self._field: GPField | None = None
        self.gp_ = self.likelihood_ = None  # the fitted gpytorch objects (not saved)

    # -- configuration ------------------------------------------------------------------------
    def params(self) -> dict:
        return {"method": self.method, "max_exact": self.max_exact, "inducing": self.inducing, "epochs": self.epochs,
                "lr": self.lr, "init_lengthscale": self.init_lengthscale, "init_noise": self.init_noise,
                "batch_size": self.batch_size, "validate": self.validate, "threads": self.threads,
                "noise_floor": self.noise_floor, "lengthscale_prior": self.lengthscale_prior,
                "lengthscale_prior_sd": self.lengthscale_prior_sd, "outputscale_prior_sd": self.outputscale_prior_sd}

    def resolve_method(self, n_pairs: int) -> str:
        """The method used for ``n_pairs`` training pairs (``auto``: exact up to ``max_exact``)."""
        if self.method != "auto":
            return self.method
        return "exact" if n_pairs <= self.max_exact else "variational"

    @property
    def fitted_method(self) -> str | None:
        if self._arrays is None:
            return None
        return "variational" if "inducing" in self._arrays else "exact"

    # -- fitting ------------------------------------------------------------------------------
    def fit(self, data: TrainData) -> "GPDynamics":
        """Learn the hyperparameters on ``data`` (standardised pairs) and set the posterior."""
        with _threads(self.threads):
            return self._fit(data)

    def _fit(self, data: TrainData) -> "GPDynamics":
        from .lightning import TrajectoryDataModule, train_module, trainer_settings

        X = np.asarray(data.X, dtype=np.float64)
        R = np.asarray(data.Y, dtype=np.float64) - X
        N, D = X.shape
        method = self.resolve_method(N)
        cfg = trainer_settings(data.trainer)
        cfg["max_epochs"] = self.epochs or DEFAULT_EPOCHS[method]
        if self.lr is not None:
            cfg["lr"] = self.lr
        cfg["precision"] = "64-true"
        trajs, val = list(data.trajectories), list(data.val_trajectories)
        if not self.validate:
            val, cfg["val_clips"] = [], 0
        if not trajs:  # bare pairs: each pair is a two-frame clip, no held-out data
            trajs, val, cfg["val_clips"] = [np.stack([x, x + r]) for x, r in zip(X, R)], [], 0
        kind = "full" if method == "exact" else "pairs"
        batch_size = self.batch_size or cfg["batch_size"]
        dm = TrajectoryDataModule(trajs, val, kind=kind, batch_size=batch_size, val_clips=cfg["val_clips"])
        x_tr, y_tr = dm.train_set

        y_mean = R.mean(0)
        y_scale = R.std(0)
        y_scale[y_scale < 1e-12] = 1.0
        if method == "exact":
            t_tr = ((y_tr - x_tr) - torch.as_tensor(y_mean)) / torch.as_tensor(y_scale)
            gp, lik = _make_exact(x_tr, t_tr.T.contiguous(), D, self.noise_floor)
        else:
            Z = torch.as_tensor(self._initial_inducing(X, cfg["seed"]), dtype=_DT)
            gp, lik = _make_variational(_batched(Z, D).clone(), D, JITTER, self.noise_floor)
        gp, lik = gp.double(), lik.double()
        ls = self.init_lengthscale or math.sqrt(D)
        gp.covar_module.base_kernel.lengthscale = torch.full((D, 1, D), ls, dtype=_DT)
        gp.covar_module.outputscale = torch.ones(D, dtype=_DT)
        gp.mean_module.constant.data.zero_()
        lik.noise = torch.full((D, 1), max(self.init_noise, 2 * self.noise_floor), dtype=_DT)
        # the lengthscale prior's median scales with sqrt(D), like the initial lengthscale:
        # distances between standardised states grow so
        ls_median = None if self.lengthscale_prior is None else self.lengthscale_prior * math.sqrt(D)
        prior = (ls_median, self.lengthscale_prior_sd, self.outputscale_prior_sd)
        module = _Wrapped(gp, lik, y_mean, y_scale, len(x_tr), method == "exact", prior)
        if method == "variational":  # start q(u) at its optimum for the initial hyperparameters
            self._set_optimal_q(module, x_tr, y_tr)
        module.train()  # gpytorch shares constraint transforms between models; a finished fit left them in eval
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", ".*no `val_dataloader`.*")
            module = train_module(module, _gp_loss, dm, cfg, name="gp")
        gp, lik = module.gp, module.likelihood

        arrays = {
            "lengthscale": gp.covar_module.base_kernel.lengthscale.detach().reshape(D, D).numpy().copy(),
            "outputscale": gp.covar_module.outputscale.detach().numpy().copy(),
            "noise": lik.noise.detach().reshape(D).numpy().copy(),
            "const": gp.mean_module.constant.detach().numpy().copy(),
            "y_mean": y_mean,
            "y_scale": y_scale,
        }
        xa, ya = torch.as_tensor(X), torch.as_tensor(X + R)
        if method == "exact":  # condition on every pair, held-out clips included
            gp.set_train_data(_batched(xa, D), module.targets(xa, ya).contiguous(), strict=False)
            arrays.update(X=X.copy(), R=R.copy())
        else:  # q(u) in closed form for the learned hyperparameters, on every pair
            self._set_optimal_q(module, xa, ya)
            q = gp.variational_strategy._variational_distribution
            arrays.update(inducing=gp.variational_strategy.inducing_points.detach().numpy().copy(),
                          q_mean=q.variational_mean.detach().numpy().copy(),
                          q_chol=torch.tril(q.chol_variational_covar.detach()).numpy().copy(),
                          jitter=np.array(JITTER))
        gp.eval(), lik.eval()
        self.gp_, self.likelihood_ = gp, lik
        self._set(arrays)
        return self

    def _initial_inducing(self, X: np.ndarray, seed: int) -> np.ndarray:
        """``inducing`` points by k-means (deterministic: fixed seed, one init); all X if fewer."""
        M = min(self.inducing, len(X))
        if M >= len(X):
            return X.copy()
        from sklearn.cluster import KMeans

        km = KMeans(n_clusters=M, n_init=1, max_iter=100, random_state=int(seed or 0)).fit(X)
        return np.asarray(km.cluster_centers_, dtype=np.float64)

    @staticmethod
    @torch.no_grad()
    def _set_optimal_q(module: _Wrapped, x: torch.Tensor, y: torch.Tensor, chunk: int = 2048) -> None:
        """Set the whitened ``q(u) = N(m, S)`` to the ELBO's optimum for a Gaussian likelihood:
        with ``A = L^{-1} K_ZX``, ``S = (I + A A^T / s)^{-1}`` and ``m = S A (t - c) / s``."""
        gp, lik = module.gp, module.likelihood
        strat = gp.variational_strategy
        Z = strat.inducing_points.detach()
        D, M = Z.shape[0], Z.shape[-2]
        kern = gp.covar_module
        eye = torch.eye(M, dtype=_DT)
        L = _cholesky(kern(Z).to_dense() + strat.jitter_val * eye)
        s = lik.noise.detach().reshape(D, 1, 1)
        c = gp.mean_module.constant.detach()
        P = torch.zeros(D, M, M, dtype=_DT)
        b = torch.zeros(D, M, 1, dtype=_DT)
        for i in range(0, len(x), chunk):
            xc, yc = x[i:i + chunk], y[i:i + chunk]
            A = torch.linalg.solve_triangular(L, kern(Z, _batched(xc, D)).to_dense(), upper=False)  # (D, M, n)
            P += A @ A.transpose(-1, -2)
            b += A @ (module.targets(xc, yc) - c[:, None])[..., None]
        P = eye + P / s
        C = _cholesky(P)
        S = torch.cholesky_inverse(C)
        q = strat._variational_distribution
        q.variational_mean.copy_(torch.cholesky_solve(b / s, C)[..., 0])
        q.chol_variational_covar.copy_(_cholesky(0.5 * (S + S.transpose(-1, -2))))
        strat.variational_params_initialized.fill_(1)  # else gpytorch's first call resets q to the prior

    # -- state --------------------------------------------------------------------------------
    def _set(self, arrays: dict[str, np.ndarray]) -> None:
        self._arrays = {k: np.asarray(v) for k, v in arrays.items()}
        with _threads(self.threads):
            self._buffers = _posterior(self._arrays)
        self._field = None

    def arrays(self) -> dict[str, np.ndarray]:
        if self._arrays is None:
            raise RuntimeError("gp: model is not fitted")
        return dict(self._arrays)

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        self._set(arrays)

    # -- prediction ---------------------------------------------------------------------------
    def field(self) -> GPField:
        """A fresh :class:`GPField` (float64 buffers) of the posterior mean and variance."""
        if self._buffers is None:
            raise RuntimeError("gp: model is not fitted")
        return GPField(self._buffers)

    def _cached_field(self) -> GPField:
        if self._field is None:
            self._field = self.field()
        return self._field

    def f(self, Z: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self._cached_field().f(torch.as_tensor(np.asarray(Z, dtype=np.float64))).numpy()

    def variance(self, Z: np.ndarray, observation_noise: bool = True) -> np.ndarray:
        """(N, D) posterior variance of the step at ``Z`` (with the noise: predictive)."""
        with torch.no_grad():
            return self._cached_field().variance(torch.as_tensor(np.asarray(Z, dtype=np.float64)), observation_noise).numpy()

    def step_variance(self, Z: np.ndarray, observation_noise: bool = True) -> np.ndarray:
        """The posterior hook of :class:`~smashg_torch.dynamics.base.DynamicsModel`: the GP's
        (N, D) variance of the step at ``Z`` (:meth:`variance`). With ``observation_noise`` it is
        the variance of the next real frame given the current one under the model the GP was
        fitted as (``z[t+1] = z[t] + f(z[t]) + e``, ``f`` ~ GP, ``e`` Gaussian noise), which is
        what :func:`~smashg_torch.synthesis.posterior.sample_rollout` draws each step from."""
        return self.variance(Z, observation_noise)

    def log_likelihood(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """(N,) predictive log density of the observed next states ``Y`` given ``X`` (both
        standardised), summed over the outputs: higher means the model explains the pair better."""
        with torch.no_grad():
            return self._cached_field().log_density(torch.as_tensor(np.asarray(X, dtype=np.float64)),
                                                    torch.as_tensor(np.asarray(Y, dtype=np.float64))).numpy()

    def gpytorch_posterior(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """gpytorch's own posterior at ``Z`` after :meth:`fit` (for checking the field):
        (mean, latent variance, predictive variance), each (N, D), in the field's units."""
        if self.gp_ is None:
            raise RuntimeError("gp: gpytorch objects exist only on a freshly fitted model")
        a = self._arrays
        z = torch.as_tensor(np.asarray(Z, dtype=np.float64))
        with torch.no_grad(), _gp_settings():
            latent = self.gp_(_batched(z, z.shape[-1]))
            pred = self.likelihood_(latent)
            mean, var, pvar = latent.mean.T.numpy(), latent.variance.T.numpy(), pred.variance.T.numpy()
        return a["y_mean"] + a["y_scale"] * mean, a["y_scale"] ** 2 * var, a["y_scale"] ** 2 * pvar
