"""The reference model: RBF kernel ridge regression (scikit-learn), as in the study."""
from __future__ import annotations

import numpy as np
import torch
from sklearn.kernel_ridge import KernelRidge
from sklearn.metrics.pairwise import pairwise_kernels

from ..errors import ConfigError
from .base import DynamicsModel, TrainData, register
from .field import VectorField

KERNELS = ("rbf", "laplacian", "linear")
TARGETS = ("residual", "next")


@register("krr")
class KRRDynamics(DynamicsModel):
    """Kernel ridge regression of the step.

    ``target="residual"`` fits ``y[t+1] - y[t]`` (the report's Eq. 7, the default);
    ``target="next"`` fits ``y[t+1]`` directly (what the study's code did), and then
    ``f(y) = g(y) - y``. Prediction is ``k(Z, X_fit) @ dual_coef`` -- the very arrays
    scikit-learn fitted, so a saved and reloaded model predicts bit-for-bit the same.
    """

    def __init__(self, alpha: float = 0.1, gamma: float = 0.01, kernel: str = "rbf", target: str = "residual"):
        if kernel not in KERNELS:
            raise ConfigError(f"krr: unknown kernel {kernel!r}; choose one of {', '.join(KERNELS)}")
        if target not in TARGETS:
            raise ConfigError(f"krr: unknown target {target!r}; choose one of {', '.join(TARGETS)}")
        for key, value in (("alpha", alpha), ("gamma", gamma)):
            if (isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating))
                    or not np.isfinite(value) or not value > 0):
                raise ConfigError(f"krr: {key} must be positive (a finite number > 0), got {value!r}")
        self.alpha, self.gamma, self.kernel, self.target = float(alpha), float(gamma), kernel, target
        self.X_fit: np.ndarray | None = None
        self.dual_coef: np.ndarray | None = None

    def sklearn_estimator(self) -> KernelRidge:
        return KernelRidge(alpha=self.alpha, kernel=self.kernel, gamma=self.gamma)

    def fit(self, data: TrainData) -> "KRRDynamics":
        """Fit on the pairs ``data.X`` (N, D) -> ``data.Y`` (N, D), standardised."""
        X, Y = data.X, data.Y
        est = self.sklearn_estimator().fit(X, Y - X if self.target == "residual" else Y)
        self.X_fit = np.asarray(est.X_fit_, dtype=np.float64)
        self.dual_coef = np.asarray(est.dual_coef_, dtype=np.float64)
        return self

    def _kernel(self, Z: np.ndarray) -> np.ndarray:
        kw = {} if self.kernel == "linear" else {"gamma": self.gamma}
        return pairwise_kernels(np.asarray(Z, dtype=np.float64), self.X_fit, metric=self.kernel, **kw)

    def f(self, Z: np.ndarray) -> np.ndarray:
        if self.X_fit is None:
            raise RuntimeError("krr: model is not fitted")
        out = self._kernel(Z) @ self.dual_coef
        return out if self.target == "residual" else out - Z

    def field(self) -> "KRRField":
        if self.X_fit is None:
            raise RuntimeError("krr: model is not fitted")
        return KRRField(self.X_fit, self.dual_coef, self.gamma, self.kernel, self.target)

    def params(self) -> dict:
        return {"alpha": self.alpha, "gamma": self.gamma, "kernel": self.kernel, "target": self.target}

    def arrays(self) -> dict[str, np.ndarray]:
        return {"X_fit": self.X_fit, "dual_coef": self.dual_coef}

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        self.X_fit, self.dual_coef = arrays["X_fit"], arrays["dual_coef"]


class KRRField(VectorField):
    """The fitted kernel ridge model in torch: ``f(z) = k(z, X_fit) @ dual_coef`` (minus ``z``
    for the next-state form). Same arrays, same kernel as scikit-learn, so it can be
    integrated, differentiated and exported."""

    def __init__(self, X_fit: np.ndarray, dual_coef: np.ndarray, gamma: float, kernel: str, target: str):
        super().__init__()
        self.register_buffer("X_fit", torch.as_tensor(X_fit, dtype=torch.float64))
        self.register_buffer("dual_coef", torch.as_tensor(dual_coef, dtype=torch.float64))
        self.gamma, self.kernel, self.residual = gamma, kernel, target == "residual"
        self.dim = int(X_fit.shape[1])

    def kernel_matrix(self, z: torch.Tensor) -> torch.Tensor:
        """(B, D) -> (B, N) kernel values against the training inputs."""
        if self.kernel == "linear":
            return z @ self.X_fit.T
        if self.kernel == "laplacian":
            return torch.exp(-self.gamma * (z[:, None, :] - self.X_fit[None]).abs().sum(-1))
        # |z - x|^2 expanded: one matmul instead of a (B, N, D) difference tensor
        sq = (z * z).sum(-1, keepdim=True) - 2 * z @ self.X_fit.T + (self.X_fit * self.X_fit).sum(-1)
        return torch.exp(-self.gamma * sq.clamp_min(0))

    def f(self, z: torch.Tensor) -> torch.Tensor:
        out = self.kernel_matrix(z) @ self.dual_coef
        return out if self.residual else out - z
