"""ONNX export: onnxruntime rollouts equal torch's, dynamic batch, bad input to the API."""
import copy

import numpy as np
import onnx
import pytest
import torch
from torch import nn

from smashg_torch.dynamics import onnx as ex
from smashg_torch.dynamics import TrainData, VectorField, integrate
from smashg_torch.dynamics.krr import KRRDynamics
from smashg_torch.errors import SmashgError

D = 6


class MLPField(VectorField):
    """Not a kernel model: shows that any VectorField exports."""

    def __init__(self, dim=D, hidden=16):
        super().__init__()
        torch.manual_seed(0)
        self.net = nn.Sequential(nn.Linear(dim, hidden), nn.Tanh(), nn.Linear(hidden, dim)).double()
        self.dim = dim

    def f(self, z):
        return 0.3 * self.net(z) - 0.1 * z


def krr_field():
    rng = np.random.default_rng(1234)
    X = rng.normal(size=(200, D))
    Y = X + 0.1 * np.tanh(X[:, ::-1]) + 0.01 * rng.normal(size=(200, D))
    return KRRDynamics(alpha=0.1, gamma=0.05).fit(TrainData(X, Y)).field()


FIELDS = {"krr": krr_field, "mlp": MLPField}


@pytest.fixture(scope="module")
def fields():
    return {name: make() for name, make in FIELDS.items()}


@pytest.fixture(scope="module")
def exported(fields, tmp_path_factory):
    """{(field, dtype): OnnxField}"""
    folder = tmp_path_factory.mktemp("onnx")
    return {(name, dt): ex.OnnxField(ex.export_field(field, folder / f"{name}_{dt}.onnx", dt))
            for name, field in fields.items() for dt in ("float64", "float32")}


def starts(n=5, seed=0):
    return 0.8 * np.random.default_rng(seed).normal(size=(n, D))


def torch_rollout(field, dtype, z0, steps, delta, solver):
    """torch integrate of a copy of ``field`` cast to ``dtype``."""
    with torch.no_grad():
        return integrate(copy.deepcopy(field).to(ex.DTYPES[dtype]), z0, steps, delta, solver).numpy()


@pytest.mark.parametrize("name", list(FIELDS))
@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("solver", ["euler", "midpoint", "rk4"])
def test_onnxruntime_rollout_equals_torch_integrate(fields, exported, name, dtype, solver):
    z0 = starts()
    got = ex.onnx_rollout(exported[name, dtype], z0, steps=20, delta=0.5, solver=solver)
    ref = torch_rollout(fields[name], dtype, z0, 20, 0.5, solver)
    assert got.shape == (5, 21, D) and got.dtype == np.dtype(dtype)
    np.testing.assert_array_equal(got[:, 0], z0.astype(dtype))
    np.testing.assert_allclose(got, ref, atol=1e-5, rtol=0)
    if dtype == "float64":
        np.testing.assert_allclose(got, ref, atol=1e-10, rtol=0)
    assert np.abs(got[:, -1] - z0).max() > 1e-2  # the states did move


def test_rk4_is_torchdiffeqs_three_eighths_rule_not_classic_rk4(fields):
    """On a non-linear field one step of the two RK4 variants differs; torchdiffeq's is 3/8."""
    f = fields["mlp"]
    z = torch.as_tensor(starts())
    with torch.no_grad():
        ref = integrate(f, z, steps=1, delta=2.0, solver="rk4")[:, 1]
        ours = z + ex.solver_increment(f.f, z, 2.0, "rk4")
        k1 = f.f(z); k2 = f.f(z + k1 / 2); k3 = f.f(z + k2 / 2); k4 = f.f(z + k3)  # noqa: E702
        classic = z + (k1 + 2 * k2 + 2 * k3 + k4) / 6
    assert torch.allclose(ours, ref, atol=1e-14, rtol=0)
    assert (classic - ref).abs().max() > 1e-8


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("solver", ["euler", "rk4"])
def test_unrolled_rollout_graph_equals_torch_integrate(fields, tmp_path, dtype, solver):
    path = ex.export_rollout(fields["krr"], tmp_path / "roll.onnx", steps=12, delta=0.7, solver=solver, dtype=dtype)
    graph = ex.OnnxField(path)
    assert graph.kind == "rollout" and graph.metadata["smashg.steps"] == "12"
    z0 = starts(n=7)
    got = graph.run(z0)
    assert got.shape == (7, 13, D)
    np.testing.assert_allclose(got, torch_rollout(fields["krr"], dtype, z0, 12, 0.7, solver), atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", list(FIELDS))
def test_batch_axis_is_dynamic(fields, tmp_path, name):
    path = ex.export_field(fields[name], tmp_path / "f.onnx", "float64", example_batch=1)
    shape = [d.dim_param or d.dim_value for d in onnx.load(path).graph.input[0].type.tensor_type.shape.dim]
    assert shape == ["batch", D]
    graph = ex.OnnxField(path)
    z = starts(n=7)
    with torch.no_grad():
        ref = fields[name].f(torch.as_tensor(z)).numpy()
    np.testing.assert_allclose(graph.f(z), ref, atol=1e-12, rtol=0)
    assert graph.f(z[0]).shape == (1, D)  # one state, (D,), is a batch of one
    roll = ex.export_rollout(fields[name], tmp_path / "r.onnx", steps=3, example_batch=1)
    assert ex.OnnxField(roll).run(z).shape == (7, 4, D)


def test_export_leaves_the_field_as_it_was(fields, tmp_path):
    field = fields["krr"]
    ex.export_field(field, tmp_path / "f.onnx", torch.float32)
    assert field.X_fit.dtype == torch.float64
    assert ex.OnnxField(tmp_path / "f.onnx").dtype == np.float32
    assert [p.name for p in tmp_path.iterdir()] == ["f.onnx"]  # no temporary file left behind


# --- bad input to the API -------------------------------------------------------------------

@pytest.mark.parametrize("z,message", [
    (np.zeros((2, 3)), "D=3 but the model expects D=6"),
    (np.zeros((2, 3, D)), r"\(batch, D\)"),
    (np.zeros((0, D)), "batch >= 1"),
    (np.full((1, D), np.nan), "NaN"),
    ([["a"] * D], "numeric"),
])
def test_bad_states(exported, z, message):
    with pytest.raises(SmashgError, match=message):
        exported["krr", "float64"].f(z)
    with pytest.raises(SmashgError, match=message):
        ex.onnx_rollout(exported["krr", "float64"], z, steps=2)


@pytest.mark.parametrize("kw,message", [({"solver": "leapfrog"}, "unknown solver 'leapfrog'.*rk4"), ({"solver": "dopri5"}, "unknown solver"),
                                        ({"steps": 0}, "steps"), ({"steps": 2.5}, "steps"), ({"delta": 0}, "delta"),
                                        ({"delta": float("nan")}, "delta")])
def test_bad_rollout_arguments(exported, kw, message):
    with pytest.raises(SmashgError, match=message):
        ex.onnx_rollout(exported["krr", "float64"], starts(), **{"steps": 3, "delta": 1.0, **kw})


def test_bad_export_arguments(fields, tmp_path):
    with pytest.raises(SmashgError, match="dtype must be float32 or float64"):
        ex.export_field(fields["krr"], tmp_path / "f.onnx", "float16")
    with pytest.raises(SmashgError, match="expected a VectorField"):
        ex.export_field(lambda z: z, tmp_path / "f.onnx")
    with pytest.raises(SmashgError, match="unknown solver"):
        ex.export_rollout(fields["krr"], tmp_path / "r.onnx", steps=3, solver="dopri5")
    with pytest.raises(SmashgError, match="no such ONNX file"):
        ex.OnnxField(tmp_path / "missing.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not onnx")
    with pytest.raises(SmashgError, match="cannot load"):
        ex.OnnxField(tmp_path / "junk.onnx")
    assert not (tmp_path / "f.onnx").exists() and not (tmp_path / "r.onnx").exists()


def test_a_rollout_graph_is_not_a_field(fields, tmp_path):
    graph = ex.OnnxField(ex.export_rollout(fields["krr"], tmp_path / "r.onnx", steps=2))
    with pytest.raises(SmashgError, match="rollout graph, not a field"):
        graph.f(starts())
    with pytest.raises(SmashgError, match="rollout graph, not a field"):
        ex.onnx_rollout(graph, starts(), steps=2)
