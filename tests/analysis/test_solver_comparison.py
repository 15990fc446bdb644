"""Solver comparison: metrics on known fields and on a trained model."""
import math

import numpy as np
import pytest
import torch
from scipy.linalg import expm

from smashg_torch.analysis.solver_comparison import COLUMNS, compare_solvers, run_comparison
from smashg_torch.dynamics import DynamicsModel, GestureModel, Standardizer, VectorField
from smashg_torch.errors import SmashgError
from smashg_torch.synthesis.setup import load_setup, start_states


class LinearField(VectorField):
    def __init__(self, A):
        super().__init__()
        self.register_buffer("A", torch.as_tensor(np.atleast_2d(A), dtype=torch.float64))
        self.dim = self.A.shape[0]

    def f(self, z):
        return z @ self.A.T


class CubicField(VectorField):
    dim = 1

    def f(self, z):
        return -z**3


class FieldDynamics(DynamicsModel):
    """A hand-made model around a given field (whose exact solution is known)."""

    name = "toy"

    def __init__(self, field):
        self._field = field

    def field(self):
        return self._field


def toy_model(field) -> GestureModel:
    return GestureModel(FieldDynamics(field), Standardizer(np.zeros(field.dim), np.ones(field.dim)), "toy", None, {})


def linear_model(A) -> GestureModel:
    return toy_model(LinearField(A))


def by(rows, solver, delta):
    return next(r for r in rows if r["solver"] == solver and r["delta"] == delta)


SPIRAL = np.array([[-0.1, 1.0], [-1.0, -0.1]])


def test_reference_is_exact_and_solver_orders_show_in_the_deviation():
    z0 = np.array([[1.0, 0.5], [-0.3, 0.8]])
    c = run_comparison(linear_model(SPIRAL), z0, deltas=[0.05, 0.1], solvers=["euler", "rk4", "dopri5"], horizon=5.0)
    exact = np.stack([z0 @ expm(SPIRAL * t).T for t in c.ref_times], axis=1)
    np.testing.assert_allclose(c.ref, exact, atol=1e-8)
    assert by(c.rows, "euler", 0.1)["deviation"] / by(c.rows, "euler", 0.05)["deviation"] == pytest.approx(2, rel=0.1)
    assert by(c.rows, "rk4", 0.1)["deviation"] / by(c.rows, "rk4", 0.05)["deviation"] == pytest.approx(16, rel=0.15)
    assert by(c.rows, "dopri5", 0.1)["deviation"] < 1e-6
    assert [(r["solver"], r["delta"]) for r in c.rows] == [(s, d) for s in ("euler", "rk4", "dopri5") for d in (0.05, 0.1)]
    assert all(list(r) == COLUMNS for r in c.rows)
    assert not any(r["diverged"] for r in c.rows) and all(math.isnan(r["diverged_at"]) for r in c.rows)
    # smooth runs: jitter is the squared acceleration, close to the reference's on the same grid
    r = by(c.rows, "rk4", 0.05)
    assert r["jitter"] == pytest.approx(r["ref_jitter"], rel=1e-3)


def test_divergence_is_detected_for_a_stiff_field_at_large_delta():
    # dz/dt = -3 z: Euler's factor 1 - 3 delta leaves the unit circle for delta > 2/3
    rows = compare_solvers(linear_model([[-3.0]]), np.array([[1.0], [0.5]]), deltas=[0.25, 1.0], solvers=["euler", "rk4"], horizon=6.0)
    assert not by(rows, "euler", 0.25)["diverged"] and not by(rows, "rk4", 0.25)["diverged"]
    bad = by(rows, "euler", 1.0)
    # |z| grows as 2^k; the bound is 3 x max |z0| = 3, first passed at k = 2
    assert bad["diverged"] and bad["diverged_at"] == 2.0 and bad["max_abs_z"] == 64.0
    assert bad["jitter"] > 1000 * bad["ref_jitter"]
    assert bad["reached"] == 0 and math.isnan(bad["t_terminal"])


def test_non_finite_values_count_as_divergence():
    # dz/dt = -z^3 from 3 decays as 3 / sqrt(1 + 18 t), but Euler with delta 1 overshoots:
    # 3, -24, 13800, -2.6e12, 1.8e37, -5.6e111, inf (overflow at k = 6), then nan
    c = run_comparison(toy_model(CubicField()), np.array([[3.0]]), deltas=[0.01, 1.0], solvers=["euler"], horizon=10.0, bound=math.inf)
    np.testing.assert_allclose(c.ref[0, :, 0], 3 / np.sqrt(1 + 18 * c.ref_times), rtol=1e-7)
    ok, r = by(c.rows, "euler", 0.01), by(c.rows, "euler", 1.0)
    assert not ok["diverged"] and ok["deviation"] < 0.01
    assert r["diverged"] and r["diverged_at"] == 6.0
    assert r["deviation"] == math.inf and r["jitter"] == math.inf and r["max_abs_z"] == math.inf


def test_time_to_reach_the_terminal_pose():
    # dz/dt = -z/2 from 1: within 0.1 of the final state (about 0) once exp(-t/2) <= 0.1, t >= 4.6
    rows = compare_solvers(linear_model([[-0.5]]), np.array([[1.0]]), deltas=[0.25], solvers=["rk4"], horizon=20.0, terminal_tol=0.1)
    assert rows[0]["t_terminal"] == 4.75 and rows[0]["ref_t_terminal"] == 4.75 and rows[0]["reached"] == 1


def test_bad_arguments_of_the_function():
    m = linear_model([[-1.0]])
    with pytest.raises(SmashgError, match="delta 0.7 does not divide the horizon 3"):
        compare_solvers(m, np.ones((1, 1)), deltas=[0.7], horizon=3.0)
    with pytest.raises(SmashgError, match="unknown solver 'heun'"):
        compare_solvers(m, np.ones((1, 1)), deltas=[1.0], solvers=["heun"], horizon=3.0)
    with pytest.raises(SmashgError, match="start states have D=2 but the model expects D=1"):
        compare_solvers(m, np.ones((1, 2)), deltas=[1.0], horizon=3.0)
    with pytest.raises(SmashgError, match="delta must be positive"):
        compare_solvers(m, np.ones((1, 1)), deltas=[0.0], horizon=3.0)


def test_rk4_beats_euler_on_a_trained_model(small_krr):
    setup = load_setup("ok", "krr", str(small_krr / "ckpt"), str(small_krr / "hand"))
    z0 = start_states(setup, n=3, sigma=0.1, seed=0)
    rows = compare_solvers(setup.model, z0, deltas=[0.25, 0.5, 1.0], solvers=["euler", "rk4"], horizon=10.0)
    euler = [by(rows, "euler", d)["deviation"] for d in (0.25, 0.5, 1.0)]
    assert euler[0] < euler[1] < euler[2]
    for d, e in zip((0.25, 0.5, 1.0), euler):
        assert by(rows, "rk4", d)["deviation"] < e / 10
    assert not any(r["diverged"] for r in rows)
