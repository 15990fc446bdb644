"""Euclideanizing flow (after Rana et al. 2020): a stable field with a convergence guarantee.

A learned diffeomorphism ``phi: R^D -> R^D`` maps the state ``x`` to a latent ``y = phi(x)``
where the dynamics are linear and stable, ``dy/dt = -K (y - y*)``, with ``K`` a positive
diagonal matrix, every rate ``K_MIN + (K_MAX - K_MIN) sigmoid(raw)`` inside [0.001, 1] per
frame for every value of the learned ``raw`` (so it never underflows to 0), and ``y* =
phi(x*)``, ``x*`` the end state (the mean of the training clips' last valid frames,
standardised). Pulled back to ``x``:

    dx/dt = f(x) = -J_phi(x)^{-1} K (phi(x) - phi(x*)).

``phi`` is a stack of affine coupling layers. Layer ``l`` splits the dimensions by a fixed
permutation (stored as an array) into a conditioning half ``a`` and a transformed half ``b``:

    y_a = x_a,   y_b = x_b * exp(s(x_a)) + t(x_a),   s = scale * tanh(.),

``s`` and ``t`` read off one hidden layer ``h = tanh(x_a W + c)`` shared by both. Each layer is
a smooth bijection of R^D with the smooth inverse ``x_b = (y_b - t(y_a)) exp(-s(y_a))``, so
``phi`` is a diffeomorphism of R^D onto R^D, and ``phi^{-1}`` is analytic too.

**Guarantee** (continuous time): from every start ``x0`` in R^D the solution exists for all
``t >= 0`` and converges to ``x*``; ``x*`` is the only equilibrium. *Proof sketch.* ``f`` is
smooth (so solutions are unique). Put ``y(t) = y* + exp(-K t)(phi(x0) - y*)`` and
``x(t) = phi^{-1}(y(t))``, defined for all ``t`` because ``phi`` is onto R^D. By the chain
rule ``J_phi(x) dx/dt = dy/dt = -K (y - y*) = -K (phi(x) - y*)``, and ``J_phi`` is invertible
(each layer's Jacobian is block triangular with diagonal blocks ``I`` and ``diag(exp(s))``),
so ``x(t)`` solves ``dx/dt = f(x)``: it is *the* solution. ``y(t) -> y*`` exponentially (every
``K_ii > 0``), and ``phi^{-1}`` is continuous, so ``x(t) -> phi^{-1}(y*) = x*``. An equilibrium
needs ``phi(x) = y*``, i.e. ``x = x*`` (``phi`` is injective). ``V(x) = |phi(x) - y*|^2`` is a
Lyapunov function: ``dV/dt = -2 (phi - y*)^T K (phi - y*) < 0`` away from ``x*``.

**Solvers.** The fixed-step solvers are applied exactly in the latent coordinates
(:meth:`EFlowField.solve`, used by :func:`~smashg_torch.dynamics.field.integrate`): there the
field is linear, so the n-th step of a solver multiplies each latent distance to ``y*`` by
``R(-delta K_ii)^n``, ``R`` its stability polynomial (Euler ``1 + z``, midpoint ``1 + z +
z^2/2``, RK4 to ``z^4/24``; dopri5 is taken as the exact flow ``exp(-n delta K)``). With every
``K_ii`` in [K_MIN, K_MAX], ``|R| < 1`` for every reachable parameter as long as ``delta K_MAX``
is inside the solver's real stability interval: ``delta < 2`` (Euler, midpoint), ``delta <
2.785`` (RK4), any ``delta`` (dopri5) -- :data:`STABILITY_LIMIT`; ``integrate`` refuses any
other step in one line. The transient from a start ``rho`` away is bounded by
:meth:`EFlowField.transient_bound`. ``state.order=2`` is refused (the proof is first-order).

The field needs ``J_phi^{-1} v``; it is computed analytically, layer by layer in reverse: for
one layer with input ``x`` and ``w = J^{-1} v``, ``w_a = v_a``, ``w_b = exp(-s) (v_b - C w_a)``
with ``C w_a = x_b * exp(s) * (ds . w_a) + (dt . w_a)`` (the closed-form directional
derivative through the tanh layers). So the field uses only gathers, matmuls, tanh, exp:
no linear solve and no autograd, and it exports to ONNX like any other field.

Training: the latent flow is exact, so a ``k``-frame window ``x[t : t + k + 1]`` (never
across a dropped frame) is predicted in closed form, ``x_hat(t + j) = phi^{-1}(y* +
exp(-K j) (phi(x_t) - y*))`` for ``j = 1..k``, and the loss is the mean squared error of those
predictions (plus ``velocity_weight`` times that of ``f(x_t)`` against the central finite
difference, where the window has one). Lightning runs it
(:func:`~smashg_torch.dynamics.lightning.train_module`, early stopping on held-out
clips). The flow acts on the dimensions that move in the training clips (on their top
principal directions, ``subspace``); every other direction -- including dimensions that never
moved -- decays to ``x*`` at its own learned rate ``K_perp`` in the same bounds, so ``x*`` is
the only equilibrium of the whole state. The likelihood (recognition) is a Gaussian of the
state ``h`` frames on (:data:`LIK_HORIZON_DEFAULT`) around the exact ``h``-frame prediction,
with the full covariance of the training residuals shrunk towards its diagonal
(:meth:`EFlowDynamics.fit_likelihood`); a checkpoint saved without it falls back to each
feature's one-frame residual variance (``lik_var``, floored at :data:`LIK_VAR_FLOOR`).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..errors import ConfigError, SmashgError
from .base import DynamicsModel, TrainData, register
from .field import SOLVERS, VectorField
from .node import MOTION_TOL, torch_threads

#: the flow acts on at most this many principal directions of the training frames (around the
#: end state); the rest of the state decays to the end state linearly. None: every dimension.
SUBSPACE_DEFAULT = 4
#: every decay rate is K = K_MIN + (K_MAX - K_MIN) sigmoid(raw): in [K_MIN, K_MAX] (per frame)
#: for every parameter value (softplus underflowed to exactly 0 in float32 at raw <= -17)
K_MIN, K_MAX = 1e-3, 1.0
#: bounds of the data-driven initial decay rate (per frame), inside (K_MIN, K_MAX)
K_INIT_RANGE = (2e-3, 0.9)
#: the variance floor (standardised units squared) of the likelihood's per-feature residuals:
#: 1% of a feature's spread, a fixed choice (not tuned), so a feature the gesture never moved
#: in training cannot give an infinite density
LIK_VAR_FLOOR = 1e-4
#: the likelihood's horizon (frames): a clip is scored by the density of ``z[t + h]`` given
#: ``z[t]``. Chosen with the covariance share of recognition (``recognition.SHARE_DEFAULT``) by
#: ``experiments/tune_recognition.py`` on all the built-in camera data: the pair (5, 0.25) from
#: h in 1, 3, 5, 8 and share in 0, 0.25, 0.5, 0.75, 1 (leave-one-clip-out 96%; h = 8 with no
#: share, the earlier default, 93%). The same choice made inside every outer fold by an inner
#: leave-one-clip-out over that fold's training clips scores 96% (52/54) on the outer clips,
#: the figure that is nested (docs/tuning.md)
LIK_HORIZON_DEFAULT = 5


def _stability_limit(coeffs) -> float:
    """The smallest ``x > 0`` with ``|R(-x)| = 1`` for the stability polynomial
    ``R(z) = sum c_k z^k`` (``|R(-x)| < 1`` on (0, x)): the nearest negative real root of
    ``R - 1`` or ``R + 1`` other than 0."""
    roots = []
    for shift in (-1.0, 1.0):
        c = np.array(coeffs[::-1], dtype=np.float64)
        c[-1] += shift
        roots += [-z.real for z in np.roots(c) if abs(z.imag) < 1e-9 and z.real < -1e-9]
    return float(min(roots))


#: stability polynomials ``R(z)`` of the fixed-step solvers on ``dy/dt = -k y`` (z = -delta k):
#: one step multiplies ``y - y*`` by ``R(z)``; the latent flow is exactly this linear system
STABILITY_POLY = {"euler": (1.0, 1.0), "midpoint": (1.0, 1.0, 0.5), "rk4": (1.0, 1.0, 0.5, 1 / 6, 1 / 24)}
#: |R(-delta k)| < 1 exactly while delta k < this (euler, midpoint: 2; rk4: 2.785...; dopri5:
#: the exact flow, no limit)
STABILITY_LIMIT = {name: _stability_limit(c) for name, c in STABILITY_POLY.items()} | {"dopri5": float("inf")}


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def _rate_raw(k) -> np.ndarray:
    """The raw parameter of a decay rate ``k`` in (K_MIN, K_MAX): the inverse of :meth:`EFlowField.rate`."""
    p = (np.asarray(k, dtype=np.float64) - K_MIN) / (K_MAX - K_MIN)
    return np.log(p) - np.log1p(-p)


@register("eflow")
class EFlowDynamics(DynamicsModel):
    """Euclideanizing flow: ``dx/dt = -J_phi^{-1} K (phi(x) - phi(x*))``, globally convergent.

    ``layers``: coupling layers of ``phi``; ``hidden``: width of each layer's tanh layer;
    ``scale``: the bound of ``s`` (``|s| <= scale``); ``init_scale``: the standard deviation of
    the hidden layer's input weights (a lengthscale of ``1 / init_scale`` standardised units);
    ``window``: k, frames predicted from each window's first frame; ``velocity_weight``: weight
    of the velocity-matching term; ``epochs`` (None: the trainer's ``max_epochs``), ``lr`` and
    ``weight_decay``, ``batch_size`` (None: the trainer's; small batches because Lightning's
    overhead is per epoch, so more, cheaper steps per epoch train faster); ``seed``: permutations and initial weights;
    ``solver``: the integrator used at evaluation time (one step per frame); ``subspace``: the
    flow's dimension (below; None: every moving dimension).

    Defaults were chosen on LASA handwriting (D = 2) by an inner split only
    (experiments/tune_eflow.py inner): on the 20 development shapes, demo 0 of each never used,
    demos 1-4 trained and 5-6 scored; score: DTW (mm per step along the warping path) of RK4
    rollouts from the scored demos' first points, mean over the shapes. Measured:
    layers=8, hidden=32, window=16, scale=1: 2.75 (worst shape 7.2); layers=6, hidden=32,
    window=8: 3.13; layers=4, hidden=16, window=16: 3.37; layers=4, hidden=16, window=8: 4.10
    (scale=0.5: 4.41; scale=2 collapsed on some shapes: BendedLine 16.8, GShape 27.7).
    A too small initial K made training stall (softplus near 0 barely moves), hence the
    initial rate from the clip length (:func:`initial_rate`). lr, epochs, batch size, weight
    decay (0) and velocity_weight (0) were not searched (the 2-core machine was too busy).

    ``subspace`` (default 4): in D = 63 with a few clips per gesture the flow on every
    dimension grew huge fields away from the data (one-step error 55 mm, no-motion 11.5). So
    the flow acts on the top ``subspace`` principal directions ``U`` of the training frames
    around the end state, ``u = U^T (x - x*)``, and the rest of the state,
    ``w = (I - U U^T)(x - x*)``, decays linearly, ``dw/dt = -K_perp w`` (``K_perp`` learned):
    the two parts are independent, each converges, so the guarantee holds unchanged. Chosen
    on the built-in hand data by an inner split only (fit on clips 0-4 of each gesture, score
    clips 5-6; clips 7-8, the outer hold-out, never used), mean one-step / rollout DTW / final
    pose (mm): subspace 2: 11.01 / 13.23 / 13.80; 4: 11.44 / 12.50 / 13.07; 8: 11.10 / 12.86 /
    13.53; all 63: 55.4 / 34.7 / 13.3 (no-motion one-step 11.47). LASA (D = 2) is below the
    subspace size, so it is unaffected.
    """

    def __init__(self, layers: int = 8, hidden: int = 32, scale: float = 1.0, init_scale: float = 1.0,
                 window: int = 16, velocity_weight: float = 0.0, epochs: int | None = 60,
                 lr: float | None = 0.01, weight_decay: float | None = 0.0, batch_size: int | None = 64,
                 solver: str = "rk4", seed: int = 0, subspace: int | None = SUBSPACE_DEFAULT,
                 lik_horizon: int = LIK_HORIZON_DEFAULT):
        if not _is_int(lik_horizon) or lik_horizon < 1:
            raise ConfigError(f"eflow: lik_horizon must be an integer >= 1 (frames), got {lik_horizon!r}")
        self.lik_horizon = int(lik_horizon)
        if subspace is not None and (not _is_int(subspace) or subspace < 1):
            raise ConfigError(f"eflow: subspace must be an integer >= 1 or null (the flow on every dimension), got {subspace!r}")
        self.subspace = None if subspace is None else int(subspace)
        if not _is_int(layers) or layers < 1:
            raise ConfigError(f"eflow: layers must be an integer >= 1, got {layers!r}")
        if not _is_int(hidden) or hidden < 1:
            raise ConfigError(f"eflow: hidden must be an integer >= 1, got {hidden!r}")
        for key, v in (("scale", scale), ("init_scale", init_scale)):
            if not _is_num(v) or not v > 0:
                raise ConfigError(f"eflow: {key} must be a positive number, got {v!r}")
        if not _is_int(window) or window < 1:
            raise ConfigError(f"eflow: window must be an integer >= 1 (frames predicted per window), got {window!r}")
        if not _is_num(velocity_weight) or not velocity_weight >= 0:
            raise ConfigError(f"eflow: velocity_weight must be a number >= 0, got {velocity_weight!r}")
        if epochs is not None and (not _is_int(epochs) or epochs < 1):
            raise ConfigError(f"eflow: epochs must be an integer >= 1 or null (the trainer's max_epochs), got {epochs!r}")
        if lr is not None and (not _is_num(lr) or not lr > 0):
            raise ConfigError(f"eflow: lr must be a positive number or null (the trainer's), got {lr!r}")
        if weight_decay is not None and (not _is_num(weight_decay) or not weight_decay >= 0):
            raise ConfigError(f"eflow: weight_decay must be a number >= 0 or null (the trainer's), got {weight_decay!r}")
        if batch_size is not None and (not _is_int(batch_size) or batch_size < 1):
            raise ConfigError(f"eflow: batch_size must be an integer >= 1 or null (the trainer's), got {batch_size!r}")
        if solver not in SOLVERS:
            raise ConfigError(f"eflow: unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
        if not _is_int(seed):
            raise ConfigError(f"eflow: seed must be an integer, got {seed!r}")
        self.layers, self.hidden, self.window, self.seed = int(layers), int(hidden), int(window), int(seed)
        self.scale, self.init_scale, self.velocity_weight = float(scale), float(init_scale), float(velocity_weight)
        self.epochs = None if epochs is None else int(epochs)
        self.lr = None if lr is None else float(lr)
        self.weight_decay = None if weight_decay is None else float(weight_decay)
        self.batch_size = None if batch_size is None else int(batch_size)
        self.solver = solver
        self._state: dict[str, np.ndarray] | None = None
        self._field = None

    # -- fitting -------------------------------------------------------------------------
    def init_field(self, x_star: np.ndarray, moving: np.ndarray, k0: float = 0.05,
                   basis: np.ndarray | None = None) -> "EFlowField":
        """A fresh field (``phi`` = identity, ``K = k0``) with end state ``x_star`` (D,), moving
        the dimensions where ``moving`` (D,) is True; permutations and weights from ``seed``.
        ``basis`` (m, r): orthonormal directions (of the moving dimensions) the flow acts on;
        None: all of them."""
        idx = np.flatnonzero(moving)
        m_all = len(idx)
        m = m_all if basis is None else int(basis.shape[1])
        n_layers = self.layers if m >= 2 else 0
        rng = np.random.default_rng(self.seed)
        perms, h = [], m // 2
        for j in range(n_layers):
            if j % 2 == 0:
                p = rng.permutation(m)
                perms.append(p)
            else:  # the other half is transformed next
                perms.append(np.concatenate([p[h:], p[:h]]))
        g = torch.Generator().manual_seed(self.seed)
        state: dict[str, torch.Tensor] = {}
        for j, p in enumerate(perms):
            na = h if j % 2 == 0 else m - h
            nb = m - na
            state[f"perm{j}"] = torch.as_tensor(p, dtype=torch.long)
            state[f"w{j}"] = torch.randn(na, self.hidden, generator=g, dtype=torch.float64) * self.init_scale
            state[f"c{j}"] = torch.randn(self.hidden, generator=g, dtype=torch.float64)
            state[f"ws{j}"] = torch.zeros(self.hidden, nb, dtype=torch.float64)
            state[f"bs{j}"] = torch.zeros(nb, dtype=torch.float64)
            state[f"wt{j}"] = torch.zeros(self.hidden, nb, dtype=torch.float64)
            state[f"bt{j}"] = torch.zeros(nb, dtype=torch.float64)
        k0 = float(np.clip(k0, *K_INIT_RANGE))
        state["moving"] = torch.as_tensor(idx, dtype=torch.long)
        state["x_star"] = torch.as_tensor(np.asarray(x_star, dtype=np.float64))
        state["k_raw"] = torch.as_tensor(_rate_raw(np.full(m, k0)), dtype=torch.float64)
        state["kp_raw"] = torch.as_tensor(_rate_raw(np.full(1, k0)), dtype=torch.float64)
        state["k_bounds"] = torch.tensor([K_MIN, K_MAX], dtype=torch.float64)
        state["lik_var"] = torch.ones(len(x_star), dtype=torch.float64)
        if basis is not None:
            state["basis"] = torch.as_tensor(np.asarray(basis, dtype=np.float64))
        return EFlowField.from_state(state, self.scale)

    def fit(self, data: TrainData) -> "EFlowDynamics":
        from .lightning import trainer_settings, train_module
        from .node import _datamodule

        cfg = trainer_settings(data.trainer)
        for key in ("lr", "weight_decay", "batch_size"):
            if getattr(self, key) is not None:
                cfg[key] = getattr(self, key)
        if self.epochs is not None:
            cfg["max_epochs"] = self.epochs
        dtype = torch.float32 if str(cfg["precision"]).startswith("32") else torch.float64
        trajs, val_clips = list(data.trajectories), cfg["val_clips"]
        if not trajs:  # pairs only: each pair is a two-frame clip
            trajs, val_clips = list(np.stack([data.X, data.Y], axis=1)), 0
        window = min(self.window, max(1, max(_longest_run(t) for t in trajs) - 1))
        moving = (np.abs(data.Y - data.X) > MOTION_TOL).any(axis=0)
        x_star = end_state(trajs)
        k0 = initial_rate(trajs)
        field = self.init_field(x_star, moving, k0, self.flow_basis(trajs, x_star, moving))
        field = field.to(dtype)
        dm = _datamodule(trajs, data.val_trajectories, window, cfg, val_clips, dtype)
        with torch_threads(1):
            field = train_module(field, window_loss(self.velocity_weight), dm, cfg, name="eflow")
        field = field.double()
        with torch.no_grad():  # the one-frame residual variance on the training pairs
            res = torch.as_tensor(data.Y) - field.next_frame(torch.as_tensor(data.X, dtype=torch.float64))
            field.lik_var.copy_(torch.clamp((res * res).mean(dim=0), min=LIK_VAR_FLOOR))
        self._state = {k: (v.detach().cpu().numpy().copy() if v.dtype == torch.long
                           else v.detach().cpu().double().numpy().copy()) for k, v in field.state_dict().items()}
        self._field = None
        self.fit_likelihood(trajs if data.trajectories else [], self.lik_horizon)
        return self

    # -- the likelihood ------------------------------------------------------------------
    @property
    def likelihood_horizon(self) -> int:
        """The frames ``h`` between the states :meth:`log_likelihood` relates (``Y = z[t + h]``)."""
        if self._state is not None and "lik_h" in self._state:
            return int(np.asarray(self._state["lik_h"]).reshape(-1)[0])
        return 1

    def ahead(self, X: np.ndarray, h: int) -> np.ndarray:
        """The exact flow ``h`` frames on from the states ``X`` (N, D) (standardised)."""
        if getattr(self, "_field", None) is None:
            self._field = self.field()
        with torch.no_grad():
            return self._field.frames_ahead(torch.as_tensor(np.asarray(X, dtype=np.float64)), h).numpy()

    def fit_likelihood(self, trajs: list[np.ndarray], h: int) -> "EFlowDynamics":
        """The likelihood at horizon ``h``: a Gaussian of ``z[t + h]`` around the exact
        ``h``-frame prediction from ``z[t]``, its full covariance that of the residuals on the
        training trajectories ``trajs`` (every ``t`` with both frames valid), shrunk towards
        its diagonal by the Ledoit-Wolf rule (no tuned constant) and floored at
        :data:`LIK_VAR_FLOOR`. Without two such residuals it stays the one-frame diagonal
        Gaussian (``lik_var``)."""
        if self._state is None:
            raise RuntimeError("eflow: model is not fitted")
        h = int(h)
        X, Y = [], []
        for t in trajs:
            ok = np.isfinite(t).all(axis=1)
            if len(t) > h:
                both = np.flatnonzero(ok[:-h] & ok[h:])
                X.append(t[both])
                Y.append(t[both + h])
        R = (np.concatenate(Y) - self.ahead(np.concatenate(X), h)) if X and sum(map(len, X)) >= 2 else None
        for key in LIK_ARRAYS:
            self._state.pop(key, None)
        if R is not None:
            cov = shrunk_covariance(R)
            cov[np.diag_indices_from(cov)] += LIK_VAR_FLOOR
            _, logdet = np.linalg.slogdet(cov)
            self._state.update(lik_h=np.array([h], dtype=np.int64), lik_prec=np.linalg.inv(cov),
                               lik_logdet=np.array([logdet], dtype=np.float64))
        return self

    def likelihood_covariance(self) -> np.ndarray | None:
        """(D, D) the covariance of the fitted likelihood (:meth:`fit_likelihood`), or None for a
        checkpoint without one."""
        if self._state is None or "lik_prec" not in self._state:
            return None
        return np.linalg.inv(self._state["lik_prec"])

    def with_likelihood_covariance(self, cov: np.ndarray) -> "EFlowDynamics":
        """A copy of this fitted model (the same field, the same horizon) whose likelihood has the
        covariance ``cov`` (D, D, symmetric positive definite); this model is unchanged."""
        import copy

        if self.likelihood_covariance() is None:
            raise SmashgError("eflow: this model has no fitted likelihood covariance to replace")
        cov = np.asarray(cov, dtype=np.float64)
        sign, logdet = np.linalg.slogdet(cov)
        if cov.shape != self._state["lik_prec"].shape or sign <= 0:
            raise SmashgError(f"eflow: a likelihood covariance must be a {self._state['lik_prec'].shape} positive definite matrix")
        other = copy.copy(self)
        other._state = dict(self._state, lik_prec=np.linalg.inv(cov), lik_logdet=np.array([logdet], dtype=np.float64))
        return other

    def flow_basis(self, trajs: list[np.ndarray], x_star: np.ndarray, moving: np.ndarray) -> np.ndarray | None:
        """(m, r) the top ``subspace`` principal directions of the training frames around the end
        state, on the moving dimensions; None when the flow should act on all of them."""
        m = int(moving.sum())
        if self.subspace is None or self.subspace >= m:
            return None
        X = np.concatenate([t[np.isfinite(t).all(axis=1)] for t in trajs])[:, moving] - x_star[moving]
        _, _, vt = np.linalg.svd(X, full_matrices=False)
        return vt[: self.subspace].T.copy()

    # -- use -----------------------------------------------------------------------------
    def field(self) -> "EFlowField":
        if self._state is None:
            raise RuntimeError("eflow: model is not fitted")
        state = {k: torch.as_tensor(v) for k, v in self._state.items() if k not in LIK_ARRAYS}
        return EFlowField.from_state(state, self.scale).double().requires_grad_(False)

    f = DynamicsModel.cached_f

    #: the guarantee is for first-order states: ``fit_models`` refuses ``state.order=2``
    second_order = False

    def log_likelihood(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """(N,) log density of the states ``Y`` = ``z[t + h]`` given ``X`` = ``z[t]``
        (standardised, ``h`` = :attr:`likelihood_horizon`): a Gaussian around the model's exact
        ``h``-frame prediction with the full (shrunk) covariance of its training residuals (see
        :meth:`fit_likelihood`); a checkpoint without one: ``h = 1`` and the per-feature
        one-frame variance. A gesture that moves where this one held still, or moves otherwise,
        scores low."""
        if self._state is not None and "lik_prec" in self._state:
            h = self.likelihood_horizon
            res = np.asarray(Y, dtype=np.float64) - self.ahead(X, h)
            prec, logdet = self._state["lik_prec"], float(np.asarray(self._state["lik_logdet"]).reshape(-1)[0])
            maha = np.einsum("ni,ij,nj->n", res, prec, res)
            return -0.5 * (maha + logdet + res.shape[1] * np.log(2 * np.pi))
        if getattr(self, "_field", None) is None:
            self._field = self.field()
        with torch.no_grad():
            X = torch.as_tensor(np.asarray(X, dtype=np.float64))
            res = torch.as_tensor(np.asarray(Y, dtype=np.float64)) - self._field.next_frame(X)
            var = self._field.lik_var
            return (-0.5 * (res * res / var + torch.log(2 * np.pi * var))).sum(dim=1).numpy()

    def max_delta(self, solver: str) -> float:
        """The largest step (exclusive) ``solver`` is guaranteed stable at: see :data:`STABILITY_LIMIT`."""
        return STABILITY_LIMIT[solver] / K_MAX

    # -- save / load ---------------------------------------------------------------------
    def params(self) -> dict:
        return {"layers": self.layers, "hidden": self.hidden, "scale": self.scale, "init_scale": self.init_scale,
                "window": self.window, "velocity_weight": self.velocity_weight, "epochs": self.epochs, "lr": self.lr,
                "weight_decay": self.weight_decay, "batch_size": self.batch_size, "solver": self.solver, "seed": self.seed,
                "subspace": self.subspace, "lik_horizon": self.lik_horizon}

    def arrays(self) -> dict[str, np.ndarray]:
        if self._state is None:
            raise RuntimeError("eflow: model is not fitted")
        return dict(self._state)

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        arrays = {k: np.asarray(v) for k, v in arrays.items()}
        if "k_bounds" not in arrays:
            raise SmashgError("eflow: this checkpoint was saved by an older eflow (softplus rates, unbounded); retrain it")
        for key in ("moving", "x_star", "k_raw", "kp_raw", "lik_var"):
            if key not in arrays:
                raise SmashgError(f"eflow: saved arrays lack {key!r}")
        if not np.allclose(arrays["k_bounds"], [K_MIN, K_MAX]):
            raise SmashgError(f"eflow: saved rate bounds {arrays['k_bounds'].tolist()} differ from this version's "
                              f"[{K_MIN:g}, {K_MAX:g}]; retrain it")
        n = sum(1 for k in arrays if k.startswith("perm"))
        m = int(arrays["basis"].shape[1]) if "basis" in arrays else int(arrays["moving"].shape[0])
        if n not in (0, self.layers) or (n == 0 and m >= 2):
            raise SmashgError(f"eflow: saved weights have {n} coupling layers, expected layers={self.layers}")
        for j in range(n):
            if arrays[f"w{j}"].shape[1] != self.hidden:
                raise SmashgError(f"eflow: saved layer {j} has hidden width {arrays[f'w{j}'].shape[1]}, "
                                  f"expected hidden={self.hidden}")
        self._state = arrays
        self._field = None


#: the likelihood's arrays (kept beside the field's state, not in it)
LIK_ARRAYS = ("lik_h", "lik_prec", "lik_logdet")


def shrunk_covariance(R: np.ndarray) -> np.ndarray:
    """(D, D) covariance of the residuals ``R`` (N, D) about zero, shrunk towards its diagonal
    with the Ledoit-Wolf intensity (computed on the columns scaled to unit second moment, where
    the diagonal target is the identity): a full covariance that stays well conditioned with
    few residuals, and no constant to tune."""
    from sklearn.covariance import ledoit_wolf

    R = np.asarray(R, dtype=np.float64)
    scale = np.sqrt((R * R).mean(axis=0))
    scale = np.where(scale > 0, scale, 1.0)
    corr, _ = ledoit_wolf(R / scale, assume_centered=True)
    return corr * np.outer(scale, scale)


def _longest_run(traj: np.ndarray) -> int:
    ok = np.isfinite(traj).all(axis=1)
    best = run = 0
    for v in ok:
        run = run + 1 if v else 0
        best = max(best, run)
    return best


def end_state(trajs: list[np.ndarray]) -> np.ndarray:
    """Mean of the clips' last valid frames: the state every rollout converges to."""
    last = []
    for t in trajs:
        ok = np.flatnonzero(np.isfinite(t).all(axis=1))
        if len(ok):
            last.append(t[ok[-1]])
    if not last:
        raise SmashgError("eflow: no valid frame to take the end state from")
    return np.mean(last, axis=0)


def initial_rate(trajs: list[np.ndarray]) -> float:
    """The initial decay rate per frame: the latent distance to the end falls to 1% over a
    clip of the mean length (so rollouts do reach the end within a clip's time); inside
    :data:`K_INIT_RANGE`."""
    mean_len = float(np.mean([np.isfinite(t).all(axis=1).sum() for t in trajs]))
    return float(np.clip(np.log(100.0) / max(mean_len - 1, 1.0), *K_INIT_RANGE))


def window_loss(velocity_weight: float = 0.0):
    """``loss(field, batch)``: mean squared error of the closed-form ``j``-frame predictions
    ``phi^{-1}(y* + exp(-K j)(phi(x_t) - y*))``, j = 1..k, from each window's first frame (plus
    ``velocity_weight`` times the squared error of ``f`` at the window's second frame against
    the central difference, when windows have three frames or more)."""

    def loss(field, batch):
        w = torch.stack(batch, dim=1) if len(batch) == 2 else batch[0]
        w = w[:, :, field.moving] if not field.all_moving else w
        k = w.shape[1] - 1
        pred = field.predict(w[:, 0], torch.arange(1, k + 1, dtype=w.dtype, device=w.device))
        err = pred - w[:, 1:]
        out = (err * err).mean()
        if velocity_weight > 0 and k >= 2:
            v = field.f_moving(w[:, 1])
            dv = v - 0.5 * (w[:, 2] - w[:, 0])
            out = out + velocity_weight * (dv * dv).mean()
        return out

    return loss


class EFlowField(VectorField):
    """``f(x) = -J_phi(x)^{-1} K (phi(x) - phi(x*))`` on the moving dimensions, ``-K_perp (x - x*)`` elsewhere.

    Buffers: ``perm{j}`` (m,) the layer's permutation (first ``na`` entries: the conditioning
    half), ``w{j}``, ``c{j}`` the hidden layer, ``moving`` the moved dimensions, ``x_star`` (D,);
    parameters: ``ws{j}``, ``bs{j}``, ``wt{j}``, ``bt{j}`` (the heads of s and t), ``k_raw``
    (K = :meth:`rate` of k_raw, K_perp of kp_raw). Plain gathers, matmuls, tanh and exp only.
    """

    def __init__(self, dim: int, m: int, sizes: list[tuple[int, int]], hidden: int, scale: float, r: int | None = None):
        super().__init__()
        self.dim, self.m, self.scale, self.n_layers = int(dim), int(m), float(scale), len(sizes)
        self.all_moving = self.m == self.dim
        # the flow's own dimension: m, or r principal directions of the moving dimensions
        self.r = self.m if r is None else int(r)
        self.has_basis = r is not None
        if self.has_basis:
            self.register_buffer("basis", torch.zeros(m, self.r, dtype=torch.float64))
        self.kp_raw = nn.Parameter(torch.zeros(1, dtype=torch.float64))
        self.register_buffer("k_bounds", torch.tensor([K_MIN, K_MAX], dtype=torch.float64))
        #: per-feature residual variance of the training pairs (the likelihood's)
        self.register_buffer("lik_var", torch.ones(dim, dtype=torch.float64))
        for j, (na, nb) in enumerate(sizes):
            self.register_buffer(f"perm{j}", torch.zeros(na + nb, dtype=torch.long))
            self.register_buffer(f"inv{j}", torch.zeros(na + nb, dtype=torch.long), persistent=False)
            self.register_buffer(f"w{j}", torch.zeros(na, hidden, dtype=torch.float64))
            self.register_buffer(f"c{j}", torch.zeros(hidden, dtype=torch.float64))
            self.register_parameter(f"ws{j}", nn.Parameter(torch.zeros(hidden, nb, dtype=torch.float64)))
            self.register_parameter(f"bs{j}", nn.Parameter(torch.zeros(nb, dtype=torch.float64)))
            self.register_parameter(f"wt{j}", nn.Parameter(torch.zeros(hidden, nb, dtype=torch.float64)))
            self.register_parameter(f"bt{j}", nn.Parameter(torch.zeros(nb, dtype=torch.float64)))
        self.na = [na for na, _ in sizes]
        self.register_buffer("moving", torch.zeros(m, dtype=torch.long))
        # where each output dimension reads from [moving part (m), every dimension (dim)]
        self.register_buffer("out_idx", torch.arange(dim, dtype=torch.long) + m, persistent=False)
        self.register_buffer("x_star", torch.zeros(dim, dtype=torch.float64))
        self.k_raw = nn.Parameter(torch.zeros(self.r, dtype=torch.float64))

    @classmethod
    def from_state(cls, state: dict[str, torch.Tensor], scale: float) -> "EFlowField":
        n = sum(1 for k in state if k.startswith("perm"))
        m, dim = int(state["moving"].shape[0]), int(state["x_star"].shape[0])
        r = int(state["basis"].shape[1]) if "basis" in state else None
        sizes = [(int(state[f"w{j}"].shape[0]), (m if r is None else r) - int(state[f"w{j}"].shape[0])) for j in range(n)]
        hidden = int(state["w0"].shape[1]) if n else 1
        out = cls(dim, m, sizes, hidden, scale, r)
        try:
            out.load_state_dict({k: v.long() if k.startswith("perm") or k == "moving" else v.double()
                                 for k, v in state.items()})
        except RuntimeError as exc:
            raise SmashgError(f"eflow: saved arrays do not fit the model ({str(exc).splitlines()[0]})") from None
        out._index()
        return out

    def _index(self):
        with torch.no_grad():
            for j in range(self.n_layers):
                getattr(self, f"inv{j}").copy_(torch.argsort(getattr(self, f"perm{j}")))
            self.out_idx.copy_(torch.arange(self.dim) + self.m)
            self.out_idx[self.moving] = torch.arange(self.m)

    def rate(self, raw):
        """``K_MIN + (K_MAX - K_MIN) sigmoid(raw)``, written out (exp and a division: every ONNX
        runtime has them in float64): in [K_MIN, K_MAX] for every raw value, +-inf included."""
        lo, hi = self.k_bounds[:1], self.k_bounds[1:]  # slices, not 0-d: the ONNX exporter folds those in float32
        return lo + (hi - lo) / (1 + torch.exp(-raw))

    def K(self) -> torch.Tensor:
        """The latent decay rates of the flow's directions, (r,)."""
        return self.rate(self.k_raw)

    def K_perp(self) -> torch.Tensor:
        """The decay rate of the rest of the state: the moving dimensions outside the flow's
        subspace (with a basis) and the dimensions that never moved in training."""
        return self.rate(self.kp_raw)

    # one coupling layer ------------------------------------------------------------------
    def _heads(self, j, xa):
        h = torch.tanh(xa @ getattr(self, f"w{j}") + getattr(self, f"c{j}"))
        th = torch.tanh(h @ getattr(self, f"ws{j}") + getattr(self, f"bs{j}"))
        return h, th, self.scale * th, h @ getattr(self, f"wt{j}") + getattr(self, f"bt{j}")

    def _split(self, j, x):
        x = x[..., getattr(self, f"perm{j}")]
        return x[..., : self.na[j]], x[..., self.na[j]:]

    def _join(self, j, a, b):
        return torch.cat([a, b], dim=-1)[..., getattr(self, f"inv{j}")]

    def layer(self, j, x):
        xa, xb = self._split(j, x)
        _, _, s, t = self._heads(j, xa)
        return self._join(j, xa, xb * torch.exp(s) + t)

    def layer_inverse(self, j, y):
        ya, yb = self._split(j, y)
        _, _, s, t = self._heads(j, ya)
        return self._join(j, ya, (yb - t) * torch.exp(-s))

    def layer_jinv(self, j, x, v):
        """``J^{-1} v`` of layer ``j`` at its input ``x``."""
        xa, xb = self._split(j, x)
        va, vb = self._split(j, v)
        h, th, s, _ = self._heads(j, xa)
        dh = (1 - h * h) * (va @ getattr(self, f"w{j}"))
        ds = self.scale * (1 - th * th) * (dh @ getattr(self, f"ws{j}"))
        dt = dh @ getattr(self, f"wt{j}")
        es = torch.exp(s)
        return self._join(j, va, (vb - (xb * es * ds + dt)) / es)

    # the flow ------------------------------------------------------------------------------
    def phi(self, x):
        for j in range(self.n_layers):
            x = self.layer(j, x)
        return x

    def phi_inverse(self, y):
        for j in reversed(range(self.n_layers)):
            y = self.layer_inverse(j, y)
        return y

    def jinv(self, x, v):
        """``J_phi(x)^{-1} v`` (x, v: (B, m)), analytically, layer by layer in reverse."""
        xs = []
        for j in range(self.n_layers):
            xs.append(x)
            x = self.layer(j, x)
        for j in reversed(range(self.n_layers)):
            v = self.layer_jinv(j, xs[j], v)
        return v

    def x_star_moving(self):
        return self.x_star[self.moving] if not self.all_moving else self.x_star

    def _flow_f(self, x, x_star):
        """The flow's field in its own coordinates, x: (B, r), end ``x_star`` (r,)."""
        xs = []
        for j in range(self.n_layers):
            xs.append(x)
            x = self.layer(j, x)
        v = -self.K() * (x - self.phi(x_star))
        for j in reversed(range(self.n_layers)):
            v = self.layer_jinv(j, xs[j], v)
        return v

    def _flow_path(self, x0, x_star, factors):
        """The flow's states ``phi^{-1}(y* + factors * (phi(x0) - y*))`` in its own coordinates:
        x0 (B, r), factors (k, r) -> (B, k, r)."""
        y_star = self.phi(x_star)
        y0 = self.phi(x0)
        return self.phi_inverse(y_star + factors * (y0 - y_star)[:, None, :])

    def f_moving(self, x):
        """The field on the moving dimensions, x: (B, m). With a basis ``U`` (m, r): the flow
        acts on ``u = U^T (x - x*)`` (its end at u = 0), the rest ``w = (I - U U^T)(x - x*)``
        decays as ``dw/dt = -K_perp w``; the two are independent, so both converge."""
        if not self.has_basis:
            return self._flow_f(x, self.x_star_moving())
        c = x - self.x_star_moving()
        u = c @ self.basis
        w = c - u @ self.basis.T
        return self._flow_f(u, torch.zeros_like(u[0])) @ self.basis.T - self.K_perp() * w

    def path_moving(self, x0, flow_factors, perp_factors):
        """States of the moving dimensions from ``x0`` (B, m) when the latent distance to the
        end is multiplied by ``flow_factors`` (k, r) and the rest's by ``perp_factors`` (k, 1)
        -> (B, k, m): ``exp(-K t)`` gives the exact flow at times t, a solver's stability
        polynomial ``R(-delta K)^n`` its n-th step (the latent system is linear)."""
        if not self.has_basis:
            return self._flow_path(x0, self.x_star_moving(), flow_factors)
        c0 = x0 - self.x_star_moving()
        u0 = c0 @ self.basis
        w0 = c0 - u0 @ self.basis.T
        u = self._flow_path(u0, torch.zeros_like(u0[0]), flow_factors)  # (B, k, r)
        return self.x_star_moving() + u @ self.basis.T + perp_factors[None] * w0[:, None, :]

    def predict(self, x0, times):
        """The exact flow: states at ``times`` (k,) from ``x0`` (B, m) -> (B, k, m)."""
        return self.path_moving(x0, torch.exp(-times[:, None] * self.K()), torch.exp(-times[:, None] * self.K_perp()))

    def _full(self, moving_part, rest):
        """Every dimension from the moving ones' values (..., m) and the rest's (..., dim)."""
        if self.all_moving:
            return moving_part
        return torch.cat([moving_part, rest], dim=-1)[..., self.out_idx]

    def f(self, z: torch.Tensor) -> torch.Tensor:
        """The flow's field on the moving dimensions; ``-K_perp (z - x*)`` on the others (so
        ``x*`` is the only equilibrium and every dimension converges)."""
        rest = -self.K_perp() * (z - self.x_star)
        if self.m == 0:
            return rest
        return self._full(self.f_moving(z if self.all_moving else z[:, self.moving]), rest)

    def path(self, z0, flow_factors, perp_factors):
        """Every dimension's states (B, k, dim), as :meth:`path_moving` for the moving ones, the
        others' distance to ``x*`` multiplied by ``perp_factors`` (k, 1)."""
        rest = self.x_star + perp_factors[None] * (z0 - self.x_star)[:, None, :]
        if self.m == 0:
            return rest
        moving = self.path_moving(z0 if self.all_moving else z0[:, self.moving], flow_factors, perp_factors)
        return self._full(moving, rest)

    def frames_ahead(self, z, h: float = 1.0):
        """The exact flow ``h`` frames on: (B, dim) -> (B, dim)."""
        t = torch.full((1, 1), float(h), dtype=z.dtype, device=z.device)
        return self.path(z, torch.exp(-t * self.K()), torch.exp(-t * self.K_perp()))[:, 0]

    def next_frame(self, z):
        """The exact flow one frame on: (B, dim) -> (B, dim)."""
        return self.frames_ahead(z, 1.0)

    # the solvers, exactly, in the latent coordinates ---------------------------------------
    def factors(self, rates, steps: int, delta: float, solver: str):
        """(steps + 1, n) the factor ``R(-delta k)^n`` by which ``solver``'s n-th step has
        multiplied a latent distance decaying at the rates ``k`` (n,): ``exp(-n delta k)`` for
        dopri5 (the exact flow)."""
        n = torch.arange(steps + 1, dtype=rates.dtype, device=rates.device)[:, None]
        z = -delta * rates
        if solver == "dopri5":
            return torch.exp(n * z)
        R = torch.zeros_like(z)
        for c in reversed(STABILITY_POLY[solver]):
            R = R * z + c
        return torch.sign(R) ** n * torch.abs(R) ** n

    def max_delta(self, solver: str) -> float:
        return STABILITY_LIMIT[solver] / float(self.k_bounds[1])

    def solve(self, z0, steps: int, delta: float, solver: str):
        """``solver`` with ``steps`` steps of length ``delta`` from ``z0`` (B, dim), applied in
        the latent coordinates ``y = phi(x)`` where the field is linear: the n-th step is
        ``phi^{-1}(y* + R(-delta K)^n (phi(x0) - y*))`` (and ``R(-delta K_perp)^n`` for the
        rest), with ``R`` the solver's stability polynomial (dopri5: the exact flow). Below
        :meth:`max_delta` every factor is below 1 in size, so every step is closer to the end in
        the latent space, for every start and every parameter value. -> (B, steps + 1, dim)."""
        return self.path(z0, self.factors(self.K(), steps, delta, solver), self.factors(self.K_perp(), steps, delta, solver))

    # the transient bound -------------------------------------------------------------------
    def transient_bound(self, rho: float) -> float:
        """An upper bound on ``|x(t) - x*|`` (Euclidean, every dimension, every t >= 0) for any
        start with ``|x0 - x*| <= rho``, for the exact flow and for every solver below
        :meth:`max_delta`. Each coupling layer changes a coordinate of its transformed half
        by at most ``|x_b e^s + t| <= e^scale |x_b| + T`` (``T``: the bound of ``|t|``, from
        ``|tanh| <= 1``), and its inverse by ``e^scale (|y_b| + T)``; following those through the
        layers coordinate by coordinate bounds the latent start's distance to ``y*``, which never
        grows (every factor is at most 1 in size), and then the way back. The rest of the state
        only decays. A bound, not an estimate: the real transient is usually far smaller."""
        with torch.no_grad():
            r = self.r
            if self.has_basis or self.m == 0:
                end = torch.zeros(r, dtype=torch.float64)
            else:
                end = self.x_star_moving().double()
            if r == 0 or self.m == 0:
                return float(rho)
            es = float(np.exp(self.scale))
            tb = [(getattr(self, f"wt{j}").abs().sum(dim=0) + getattr(self, f"bt{j}").abs()).double()
                  for j in range(self.n_layers)]

            def fwd(bound):  # |phi(v)_i| <= fwd(|v_i| bound)
                b = bound.clone()
                for j in range(self.n_layers):
                    idx = getattr(self, f"perm{j}")[self.na[j]:]
                    b[idx] = es * b[idx] + tb[j]
                return b

            def back(bound):  # |phi^{-1}(y)_i| <= back(|y_i| bound)
                b = bound.clone()
                for j in reversed(range(self.n_layers)):
                    idx = getattr(self, f"perm{j}")[self.na[j]:]
                    b[idx] = es * (b[idx] + tb[j])
                return b

            y_end = fwd(end.abs())  # |y*_i|
            y_gap = fwd(end.abs() + rho) + y_end  # |y0_i - y*_i|, never grows
            v_max = back(y_end + y_gap) + end.abs()  # |v(t)_i - v*_i|
            return float(torch.sqrt((v_max * v_max).sum() + rho * rho))
