"""Random Fourier features: a finite, explicit approximation of RBF kernel ridge regression.

The RBF kernel ``k(x, x') = exp(-gamma |x - x'|^2)`` is the expectation of
``phi(x) . phi(x')`` over random features ``phi(x) = sqrt(2 / M) cos(W x + b)`` with
``W ~ N(0, 2 gamma I)`` and ``b ~ U(0, 2 pi)`` (Rahimi & Recht). Ridge regression of the
residual ``y[t+1] - y[t]`` on ``M`` such features,
``min_w |R - Phi w|^2 + alpha |w|^2``, is solved in closed form and, as ``M`` grows,
predicts what kernel ridge with the same ``gamma`` and ``alpha`` predicts.

The frequencies are stored as unit draws ``omega ~ N(0, I)`` and per-dimension
lengthscales, ``W = omega / lengthscale`` (``lengthscale = 1 / sqrt(2 gamma)`` before any
fine-tuning). With ``finetune=True`` the log-lengthscales and the output weights are then
trained jointly by gradient descent (Lightning) on the one-step loss plus the same ridge
penalty, starting from the closed-form fit on the training clips; the epoch with the best
loss on the validation clip (held out of both fits) is kept.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg
import torch
from torch import nn

from ..errors import ConfigError
from .base import DynamicsModel, TrainData, register
from .field import VectorField


def _features(Z: np.ndarray, omega: np.ndarray, b: np.ndarray, log_lengthscale: np.ndarray) -> np.ndarray:
    """(N, D) -> (N, M) random Fourier features, in numpy float64 (for the closed-form fit)."""
    M = omega.shape[0]
    proj = (Z * np.exp(-log_lengthscale)) @ omega.T + b
    return math.sqrt(2.0 / M) * np.cos(proj)


def ridge_solve(Phi: np.ndarray, R: np.ndarray, alpha: float) -> np.ndarray:
    """argmin_w |R - Phi w|^2 + alpha |w|^2 for Phi (N, M), R (N, D): (M, D).

    Solved in whichever of the primal (M x M) or dual (N x N) form is smaller; both give
    the same ``w``."""
    N, M = Phi.shape
    if M <= N:
        A = Phi.T @ Phi
        A[np.diag_indices_from(A)] += alpha
        return scipy.linalg.solve(A, Phi.T @ R, assume_a="pos")
    K = Phi @ Phi.T
    K[np.diag_indices_from(K)] += alpha
    return Phi.T @ scipy.linalg.solve(K, R, assume_a="pos")


#: the most random features a model may have (the (N, M) feature matrix and the M x M solve
#: grow with it; 100000 features of 10000 pairs are already 8 GB)
MAX_FEATURES = 100_000


@register("rff")
class RFFDynamics(DynamicsModel):
    """Ridge regression of the step on ``n_features`` random Fourier features of the RBF kernel.

    ``gamma`` and ``alpha`` mean what they mean for ``krr`` (``exp(-gamma |x - x'|^2)`` and the
    ridge penalty); ``seed`` draws the features. ``finetune=True`` then learns one lengthscale
    per state dimension (and the weights) by gradient descent with the trainer settings.
    """

    def __init__(self, n_features: int = 1000, gamma: float = 0.01, alpha: float = 0.1, seed: int = 0,
                 finetune: bool = False):
        if (isinstance(n_features, bool) or not isinstance(n_features, (int, np.integer))
                or not 1 <= n_features <= MAX_FEATURES):
            raise ConfigError(f"rff: n_features must be an integer >= 1 and <= {MAX_FEATURES}, got {n_features!r}")
        if not (isinstance(alpha, (int, float)) and not isinstance(alpha, bool) and alpha > 0 and math.isfinite(alpha)):
            raise ConfigError(f"rff: alpha must be positive, got {alpha!r}")
        if not (isinstance(gamma, (int, float)) and not isinstance(gamma, bool) and gamma > 0 and math.isfinite(gamma)):
            raise ConfigError(f"rff: gamma must be positive, got {gamma!r}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ConfigError(f"rff: seed must be an integer, got {seed!r}")
        if not isinstance(finetune, bool):
            raise ConfigError(f"rff: finetune must be true or false, got {finetune!r}")
        self.n_features, self.gamma, self.alpha = int(n_features), float(gamma), float(alpha)
        self.seed, self.finetune = int(seed), finetune
        self.omega: np.ndarray | None = None  # (M, D) unit normal frequencies
        self.b: np.ndarray | None = None  # (M,) phases in [0, 2 pi)
        self.log_lengthscale: np.ndarray | None = None  # (D,)
        self.coef: np.ndarray | None = None  # (M, D) output weights
        self._field = None

    # -- fitting -------------------------------------------------------------------------
    def draw_features(self, dim: int) -> None:
        """Draw ``omega`` and ``b`` for states of dimension ``dim`` from ``seed``."""
        rng = np.random.default_rng(self.seed)
        self.omega = rng.standard_normal((self.n_features, dim))
        self.b = rng.uniform(0.0, 2.0 * np.pi, size=self.n_features)
        # W = omega / lengthscale ~ N(0, 2 gamma I)  <=>  lengthscale = 1 / sqrt(2 gamma)
        self.log_lengthscale = np.full(dim, -0.5 * math.log(2.0 * self.gamma))

    def features(self, Z: np.ndarray) -> np.ndarray:
        """(N, D) standardised states -> (N, M) features."""
        if self.omega is None:
            raise RuntimeError("rff: model is not fitted")
        return _features(np.asarray(Z, dtype=np.float64), self.omega, self.b, self.log_lengthscale)

    def fit(self, data: TrainData) -> "RFFDynamics":
        X, Y = np.asarray(data.X, dtype=np.float64), np.asarray(data.Y, dtype=np.float64)
        self.draw_features(X.shape[1])
        self._field = None
        if self.finetune:
            self._finetune(data)
        else:
            self.coef = ridge_solve(self.features(X), Y - X, self.alpha)
        return self

    def _finetune(self, data: TrainData) -> None:
        from .lightning import TrajectoryDataModule, train_module, trainer_settings

        cfg = trainer_settings(data.trainer)
        dtype = torch.float32 if str(cfg["precision"]).startswith("32") else torch.float64
        trajs, val_clips = list(data.trajectories), cfg["val_clips"]
        if not trajs:  # pairs only: each pair is a two-frame clip, no clip held out
            trajs, val_clips = list(np.stack([data.X, data.Y], axis=1)), 0
        dm = TrajectoryDataModule(trajs, data.val_trajectories, kind="pairs", batch_size=cfg["batch_size"],
                                  val_clips=val_clips, dtype=dtype)
        # start from the closed-form fit on the training clips (the validation clip, used for
        # early stopping, stays unseen)
        x_tr, y_tr = (t.double().numpy() for t in dm.train_set)
        self.coef = ridge_solve(self.features(x_tr), y_tr - x_tr, self.alpha)
        n_pairs = len(x_tr)
        module = _TrainableRFF(self.omega, self.b, self.log_lengthscale, self.coef).to(dtype)
        # the ridge objective per squared-error term, so batches of any size weigh it alike
        penalty = self.alpha / (n_pairs * self.coef.shape[1])

        def loss_fn(m, batch):  # training: one-step MSE + ridge penalty; validation: the MSE
            x, y = batch
            err = x + m.f(x) - y
            loss = (err * err).mean()
            if m.training:
                coef = m.coef()
                loss = loss + penalty * (coef * coef).sum()
            return loss

        from .node import torch_threads

        with torch_threads(1):
            module = train_module(module, loss_fn, dm, cfg, name="rff")
        self.log_lengthscale = module.log_lengthscale.detach().double().numpy().copy()
        self.coef = module.coef().detach().double().numpy().copy()

    # -- use -----------------------------------------------------------------------------
    def _check_fitted(self):
        if self.omega is None or self.coef is None:
            raise RuntimeError("rff: model is not fitted")

    def field(self) -> "RFFField":
        self._check_fitted()
        return RFFField(self.omega, self.b, self.log_lengthscale, self.coef)

    def f(self, Z: np.ndarray) -> np.ndarray:
        self._check_fitted()
        if self._field is None:
            self._field = self.field()
        with torch.no_grad():
            return self._field.f(torch.as_tensor(np.asarray(Z, dtype=np.float64))).numpy()

    @property
    def lengthscales(self) -> np.ndarray:
        """(D,) the per-dimension lengthscales (all ``1 / sqrt(2 gamma)`` unless fine-tuned)."""
        self._check_fitted()
        return np.exp(self.log_lengthscale)

    # -- save / load ---------------------------------------------------------------------
    def params(self) -> dict:
        return {"n_features": self.n_features, "gamma": self.gamma, "alpha": self.alpha, "seed": self.seed,
                "finetune": self.finetune}

    def arrays(self) -> dict[str, np.ndarray]:
        self._check_fitted()
        return {"omega": self.omega, "b": self.b, "log_lengthscale": self.log_lengthscale, "coef": self.coef}

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        self.omega, self.b = np.asarray(arrays["omega"]), np.asarray(arrays["b"])
        self.log_lengthscale, self.coef = np.asarray(arrays["log_lengthscale"]), np.asarray(arrays["coef"])
        self._field = None


class RFFField(VectorField):
    """``f(z) = sqrt(2 / M) cos((z / lengthscale) @ omega.T + b) @ coef`` in plain torch.

    float64 buffers (``.float()`` for float32)."""

    def __init__(self, omega: np.ndarray, b: np.ndarray, log_lengthscale: np.ndarray, coef: np.ndarray):
        super().__init__()
        self.register_buffer("omega", torch.as_tensor(np.asarray(omega), dtype=torch.float64))
        self.register_buffer("b", torch.as_tensor(np.asarray(b), dtype=torch.float64))
        self.register_buffer("log_lengthscale", torch.as_tensor(np.asarray(log_lengthscale), dtype=torch.float64))
        self.register_buffer("coef", torch.as_tensor(np.asarray(coef), dtype=torch.float64))
        self.dim = int(self.omega.shape[1])
        self.scale = math.sqrt(2.0 / self.omega.shape[0])

    def features(self, z: torch.Tensor) -> torch.Tensor:
        """(B, D) -> (B, M)."""
        return self.scale * torch.cos((z * torch.exp(-self.log_lengthscale)) @ self.omega.T + self.b)

    def f(self, z: torch.Tensor) -> torch.Tensor:
        return self.features(z) @ self.coef


class _TrainableRFF(nn.Module):
    """The field with trainable log-lengthscales and weights, for fine-tuning.

    The weights are trained as ``coef = theta / sqrt(M)``: Adam moves every parameter by about
    the learning rate per step, and this scale keeps such a step a small change of ``f``
    whatever the number of features (unscaled, ``lr = 0.01`` on 1000 weights that move
    together shifts ``f`` by ~0.4 and the fit diverges)."""

    def __init__(self, omega, b, log_lengthscale, coef):
        super().__init__()
        self.register_buffer("omega", torch.as_tensor(np.asarray(omega), dtype=torch.float64))
        self.register_buffer("b", torch.as_tensor(np.asarray(b), dtype=torch.float64))
        M = self.omega.shape[0]
        self.feature_scale, self.coef_scale = math.sqrt(2.0 / M), 1.0 / math.sqrt(M)
        self.log_lengthscale = nn.Parameter(torch.as_tensor(np.asarray(log_lengthscale), dtype=torch.float64).clone())
        self.theta = nn.Parameter(torch.as_tensor(np.asarray(coef), dtype=torch.float64) / self.coef_scale)

    def coef(self) -> torch.Tensor:
        return self.theta * self.coef_scale

    def f(self, z: torch.Tensor) -> torch.Tensor:
        phi = self.feature_scale * torch.cos((z * torch.exp(-self.log_lengthscale)) @ self.omega.T + self.b)
        return phi @ self.coef()
