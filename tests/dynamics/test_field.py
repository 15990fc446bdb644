"""The continuous-time protocol: the torch port of kernel ridge, the delta = 1 identity, solver order."""
import numpy as np
import pytest
import torch
from scipy.linalg import expm
from sklearn.kernel_ridge import KernelRidge

from smashg_torch.dynamics import TrainData, VectorField, integrate
from smashg_torch.dynamics.krr import KRRDynamics
from smashg_torch.errors import SmashgError


class LinearField(VectorField):
    def __init__(self, A):
        super().__init__()
        self.register_buffer("A", torch.as_tensor(A, dtype=torch.float64))
        self.dim = self.A.shape[0]

    def f(self, z):
        return z @ self.A.T


def data(rng, n=200, D=6):
    X = rng.normal(size=(n, D))
    Y = X + 0.1 * np.tanh(X[:, ::-1]) + 0.01 * rng.normal(size=(n, D))
    return TrainData(X, Y)


@pytest.mark.parametrize("kernel", ["rbf", "laplacian", "linear"])
@pytest.mark.parametrize("target", ["residual", "next"])
def test_krr_port_equals_sklearn(rng, kernel, target):
    d = data(rng)
    model = KRRDynamics(alpha=0.1, gamma=0.05, kernel=kernel, target=target).fit(d)
    Z = rng.normal(size=(31, 6))
    ref = KernelRidge(alpha=0.1, kernel=kernel, gamma=0.05).fit(d.X, d.Y - d.X if target == "residual" else d.Y).predict(Z)
    if target == "next":
        ref = ref - Z
    with torch.no_grad():
        got = model.field().f(torch.as_tensor(Z)).numpy()
    np.testing.assert_allclose(got, ref, atol=1e-6, rtol=0)
    np.testing.assert_allclose(got, ref, atol=1e-10, rtol=0)  # in float64 it is far closer still


def test_krr_field_is_differentiable(rng):
    model = KRRDynamics(gamma=0.05).fit(data(rng))
    z = torch.tensor(rng.normal(size=(3, 6)), requires_grad=True)
    assert torch.autograd.gradcheck(model.field().f, (z,))


def test_euler_with_delta_one_is_the_studys_map(rng):
    model = KRRDynamics(gamma=0.05).fit(data(rng))
    z0 = rng.normal(size=(4, 6))
    traj = integrate(model.field(), z0, steps=6, delta=1.0, solver="euler").numpy()
    z = z0
    for t in range(6):
        z = z + model.f(z)
        np.testing.assert_allclose(traj[:, t + 1], z, atol=1e-12)
    # and delta scales the step
    half = integrate(model.field(), z0, steps=1, delta=0.5, solver="euler").numpy()
    np.testing.assert_allclose(half[:, 1], z0 + 0.5 * model.f(z0), atol=1e-12)


def solver_error(solver, delta, T=2.0):
    A = np.array([[-0.3, 1.0], [-1.0, -0.3]])
    z0 = np.array([[1.0, 0.5]])
    steps = int(round(T / delta))
    out = integrate(LinearField(A), z0, steps=steps, delta=delta, solver=solver).numpy()
    return np.abs(out[0, -1] - expm(A * T) @ z0[0]).max()


@pytest.mark.parametrize("solver,order", [("euler", 1), ("midpoint", 2), ("rk4", 4)])
def test_solver_order_on_a_linear_field(solver, order):
    ratio = solver_error(solver, 0.1) / solver_error(solver, 0.05)
    assert ratio == pytest.approx(2 ** order, rel=0.15)


def test_dopri5_is_accurate_on_any_grid():
    assert solver_error("dopri5", 0.5) < 1e-6


@pytest.mark.parametrize("kw,msg", [({"solver": "leapfrog"}, "unknown solver 'leapfrog'.*rk4"), ({"delta": 0}, "delta"),
                                    ({"steps": 0}, "steps"), ({"z0": np.zeros((1, 3))}, "D=3")])
def test_bad_integration_arguments(kw, msg):
    args = {"z0": np.zeros((1, 2)), "steps": 3, "delta": 1.0, "solver": "euler", **kw}
    with pytest.raises(SmashgError, match=msg):
        integrate(LinearField(np.eye(2)), **args)
