"""ONNX export of a learned vector field, and running the graphs with onnxruntime.

Two kinds of graph, both with a dynamic batch axis:

- a *field* graph ``z (B, D) -> dz (B, D)``, the vector field ``dz/dt = f(z)`` over
  standardised states (:func:`export_field`); integrate it with :func:`onnx_rollout`, which
  takes the fixed steps torchdiffeq takes (Euler, midpoint, and torchdiffeq's "rk4", the
  3/8-rule variant), so the two agree to rounding;
- a *rollout* graph ``z0 (B, D) -> trajectory (B, steps + 1, D)``: a fixed number of solver
  steps unrolled into one graph (:func:`export_rollout`); one call rolls out every start.

:func:`export_checkpoint` exports the model of a checkpoint folder (``python -m
smashg_torch.export``): the graph is written under a temporary name and checked against torch;
only a graph that passes the check is renamed to its name, and next to it goes the sidecar
``<file>.onnx.json`` (:func:`sidecar`: dim, model, gesture, dtype, and the standardiser's mean
and scale, so that a deployment can map raw states ``x`` to ``z = (x - mean) / scale`` and
back). Any :class:`~smashg_torch.dynamics.field.VectorField` exports: nothing here is specific
to a model.

The graphs are made by torch's TorchScript-based exporter (``dynamo=False``): the newer
``torch.export`` one needs the ``onnxscript`` package, which this project does not depend on.
"""
from __future__ import annotations

import copy
import io
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .. import DEFAULT_MODEL
from ..errors import SmashgError
from ..fileio import atomic_write, write_json

from ..options import FIXED_SOLVERS  # noqa: E402
DTYPES = {"float32": torch.float32, "float64": torch.float64}
NP_DTYPES = {"float32": np.float32, "float64": np.float64}
ORT_TYPES = {"tensor(float)": "float32", "tensor(double)": "float64"}
from ..options import DEFAULT_OPSET, OPSET_RANGE  # noqa: E402  (defined with the command-line options)
SIDECAR_FORMAT = "smashg-onnx"
#: input and output names of each kind of graph
NAMES = {"field": ("z", "dz"), "rollout": ("z0", "trajectory")}
#: limits of the command, checked before any work: every step is unrolled into the graph
from ..options import MAX_EXPORT_DELTA as MAX_DELTA, MAX_ROLLOUT_STEPS  # noqa: E402


# --- the solver steps, shared by the numpy runner and the unrolled graph ----------------------

def solver_increment(f, y, dt, solver: str):
    """The increment ``y1 - y`` of one fixed step of length ``dt``, as torchdiffeq computes it
    (the same operations in the same order): works on numpy arrays and torch tensors alike.

    ``rk4`` is torchdiffeq's ``rk4_alt_step_func``, Kutta's 3/8 rule, not the classic RK4.
    """
    if solver == "euler":
        return dt * f(y)
    if solver == "midpoint":
        half_dt = 0.5 * dt
        return dt * f(y + f(y) * half_dt)
    if solver == "rk4":
        k1 = f(y)
        k2 = f(y + dt * k1 * (1 / 3))
        k3 = f(y + dt * (k2 - k1 * (1 / 3)))
        k4 = f(y + dt * (k1 - k2 + k3))
        return (k1 + 3 * (k2 + k3) + k4) * dt * 0.125
    raise SmashgError(f"unknown solver {solver!r}; choose one of {', '.join(FIXED_SOLVERS)}")


def step_sizes(steps: int, delta: float, dtype="float64") -> np.ndarray:
    """The ``steps`` step lengths torchdiffeq takes on the grid ``t = k * delta`` (in ``dtype``):
    differences of that grid, so equal to ``delta`` up to rounding."""
    _check_rollout_args(steps, delta, "euler")
    dt = NP_DTYPES[_dtype_name(dtype)]
    t = np.arange(steps + 1, dtype=dt) * dt(delta)
    return np.diff(t)


def _check_rollout_args(steps, delta, solver):
    if solver not in FIXED_SOLVERS:
        raise SmashgError(f"unknown solver {solver!r}; choose one of {', '.join(FIXED_SOLVERS)}")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise SmashgError(f"steps must be an integer >= 1, got {steps!r}")
    try:
        ok = np.isfinite(delta) and delta > 0
    except TypeError:
        ok = False
    if not ok:
        raise SmashgError(f"delta must be positive, got {delta!r}")


def _dtype_name(dtype) -> str:
    """'float32' or 'float64' from a string, torch dtype or numpy dtype."""
    if isinstance(dtype, torch.dtype):
        for name, t in DTYPES.items():
            if t == dtype:
                return name
    else:
        try:
            name = np.dtype(dtype).name
        except TypeError:
            name = None
        if name in DTYPES:
            return name
    raise SmashgError(f"dtype must be float32 or float64, got {dtype!r}")


# --- export -----------------------------------------------------------------------------------

class _FieldGraph(nn.Module):
    def __init__(self, field):
        super().__init__()
        self.field = field

    def forward(self, z):
        return self.field.f(z)


class _RolloutGraph(nn.Module):
    """The unrolled solver steps; a field with its own exact solver (``VectorField.solve``, e.g.
    eflow's latent-linear steps) is traced through that instead, as ``integrate`` runs it."""

    def __init__(self, field, dts, solver, delta=None):
        super().__init__()
        self.field, self.dts, self.solver = field, [float(d) for d in dts], solver
        self.delta = float(delta) if delta is not None else None

    def forward(self, z0):
        solve = getattr(self.field, "solve", None)
        own = solve(z0, len(self.dts), self.delta, self.solver) if callable(solve) and self.delta is not None else None
        if own is not None:
            return own
        z, out = z0, [z0]
        for dt in self.dts:
            z = z + solver_increment(self.field.f, z, dt, self.solver)
            out.append(z)
        return torch.stack(out, dim=1)


def _prepare(field, dtype):
    """A CPU copy of ``field`` in ``dtype``, checked to be a usable vector field."""
    if not isinstance(field, nn.Module) or not callable(getattr(field, "f", None)):
        raise SmashgError(f"expected a VectorField (a torch module with f(z)), got {type(field).__name__}")
    dim = getattr(field, "dim", None)
    if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
        raise SmashgError(f"{type(field).__name__}: the field has no valid .dim (got {dim!r})")
    name = _dtype_name(dtype)
    return copy.deepcopy(field).to(device="cpu", dtype=DTYPES[name]).eval(), int(dim), name


def _export(module, path, example, kind, dim, dtype, opset, metadata) -> Path:
    import onnx

    if isinstance(opset, bool) or not isinstance(opset, (int, np.integer)):
        raise SmashgError(f"opset must be an integer, got {opset!r}")
    if not OPSET_RANGE[0] <= int(opset) <= OPSET_RANGE[1]:
        raise SmashgError(f"opset must be in {OPSET_RANGE[0]}..{OPSET_RANGE[1]}, got {opset}")
    inp, out = NAMES[kind]
    buf = io.BytesIO()
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=DeprecationWarning)  # "legacy exporter"
            warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
            torch.onnx.export(module, (example,), buf, dynamo=False, opset_version=int(opset), input_names=[inp],
                              output_names=[out], dynamic_axes={inp: {0: "batch"}, out: {0: "batch"}})
    except Exception as exc:  # the exporter's own errors are many and varied
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SmashgError(f"ONNX export failed (opset {opset}): {first}") from exc
    proto = onnx.load_from_string(buf.getvalue())
    meta = {"kind": kind, "dim": dim, "dtype": dtype, **metadata}
    for k, v in meta.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = f"smashg.{k}", str(v)
    proto.producer_name = "smashg_torch.export"
    try:
        onnx.checker.check_model(proto)
    except Exception as exc:  # onnx.checker.ValidationError and friends
        raise SmashgError(f"ONNX export gave an invalid model (opset {opset}): {str(exc).strip().splitlines()[0]}") from None
    return atomic_write(path, lambda tmp: onnx.save(proto, tmp))


def _example(dim, dtype, batch):
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise SmashgError(f"example_batch must be an integer >= 1, got {batch!r}")
    g = torch.Generator().manual_seed(0)
    return torch.randn(int(batch), dim, generator=g, dtype=torch.float64).to(DTYPES[dtype])


def export_field(field, path, dtype="float64", opset: int = DEFAULT_OPSET, example_batch: int = 2) -> Path:
    """Write ``f``: ``z`` (batch, D) -> ``dz`` (batch, D) of a VectorField to the ONNX file
    ``path`` (atomically). ``dtype``: "float32"/"float64" (or the torch/numpy dtype); the field
    is copied and cast, the original is left as it is. The batch axis is dynamic, whatever
    ``example_batch`` the graph is traced with."""
    module, dim, name = _prepare(field, dtype)
    return _export(_FieldGraph(module), path, _example(dim, name, example_batch), "field", dim, name, opset, {})


def export_rollout(field, path, steps: int = 30, delta: float = 1.0, solver: str = "euler", dtype="float64",
                   opset: int = DEFAULT_OPSET, example_batch: int = 2) -> Path:
    """Write a rollout ``z0`` (batch, D) -> ``trajectory`` (batch, steps + 1, D), ``z0`` first:
    ``steps`` fixed steps of ``solver`` (euler, midpoint, rk4) of length ``delta`` unrolled
    into one graph; equals :func:`~smashg_torch.dynamics.integrate` with the same arguments."""
    _check_rollout_args(steps, delta, solver)
    module, dim, name = _prepare(field, dtype)
    limit = module.max_delta(solver) if callable(getattr(module, "max_delta", None)) else float("inf")
    if delta >= limit:
        raise SmashgError(f"delta {delta:g} is outside the model's guaranteed range for {solver}: delta < {limit:.4g}")
    graph = _RolloutGraph(module, step_sizes(steps, delta, name), solver, delta)
    return _export(graph, path, _example(dim, name, example_batch), "rollout", dim, name, opset,
                   {"steps": int(steps), "delta": float(delta), "solver": solver})


# --- running with onnxruntime -----------------------------------------------------------------

def default_providers() -> list[str]:
    """CUDA when this onnxruntime build has it, then the CPU."""
    import onnxruntime as ort

    available = ort.get_available_providers()
    return [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in available]


class OnnxField:
    """An exported graph in an onnxruntime session: ``f(z)`` for a field graph, ``run(z0)`` for
    either kind. ``model``: a path, the file's bytes, or an InferenceSession. Inputs are cast
    to the graph's dtype and checked: (batch, D) or (D,), finite."""

    def __init__(self, model, providers: list[str] | None = None, threads: int | None = None):
        import onnxruntime as ort

        if isinstance(model, ort.InferenceSession):
            self.session = model
        else:
            if isinstance(model, (str, os.PathLike)) and not Path(model).is_file():
                raise SmashgError(f"{model}: no such ONNX file")
            opts = ort.SessionOptions()
            if threads:
                opts.intra_op_num_threads = int(threads)
            try:
                self.session = ort.InferenceSession(model if isinstance(model, bytes) else str(model), opts,
                                                    providers=providers or default_providers())
            except Exception as exc:  # onnxruntime raises its own Fail/InvalidGraph/... types
                raise SmashgError(f"{model if not isinstance(model, bytes) else 'ONNX bytes'}: cannot load ({exc})") from exc
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if len(inputs) != 1 or len(outputs) != 1 or len(inputs[0].shape) != 2 or not isinstance(inputs[0].shape[1], int):
            raise SmashgError("not a smashg graph: expected one input (batch, D) and one output")
        if inputs[0].type not in ORT_TYPES:
            raise SmashgError(f"unsupported input type {inputs[0].type}; expected float32 or float64")
        self.input_name, self.output_name = inputs[0].name, outputs[0].name
        self.dim = int(inputs[0].shape[1])
        self.dtype = NP_DTYPES[ORT_TYPES[inputs[0].type]]
        self.metadata = dict(self.session.get_modelmeta().custom_metadata_map)
        self.kind = self.metadata.get("smashg.kind", "rollout" if len(outputs[0].shape) == 3 else "field")

    @property
    def providers(self) -> list[str]:
        return self.session.get_providers()

    def _input(self, z) -> np.ndarray:
        try:
            z = np.asarray(z, dtype=self.dtype)
        except (TypeError, ValueError) as exc:
            raise SmashgError(f"states must be a numeric array ({exc})") from None
        if z.ndim == 1:
            z = z[None]
        if z.ndim != 2 or z.shape[0] == 0:
            raise SmashgError(f"states must be (batch, D) with batch >= 1, got shape {z.shape}")
        if z.shape[1] != self.dim:
            raise SmashgError(f"start states have D={z.shape[1]} but the model expects D={self.dim}")
        if not np.isfinite(z).all():
            raise SmashgError("states contain NaN or inf")
        return np.ascontiguousarray(z)

    def run(self, z) -> np.ndarray:
        """The graph's output for ``z`` (batch, D): dz for a field, the trajectory for a rollout."""
        return self.session.run([self.output_name], {self.input_name: self._input(z)})[0]

    def f(self, z) -> np.ndarray:
        """(batch, D) standardised states -> (batch, D) ``dz/dt``."""
        if self.kind != "field":
            raise SmashgError(f"this is a {self.kind} graph, not a field; call run(z0)")
        return self.run(z)

    __call__ = f


def onnx_rollout(session, z0, steps: int = 30, delta: float = 1.0, solver: str = "euler") -> np.ndarray:
    """Integrate an exported field from ``z0`` (N, D) on ``t = 0, delta, ..., steps * delta``
    in numpy -> (N, steps + 1, D), ``z0`` first, in the graph's dtype. The same fixed steps
    :func:`~smashg_torch.dynamics.integrate` takes, so the results agree to rounding -- except
    for a field that solves itself (``VectorField.solve``: eflow steps exactly in its latent
    coordinates, where its guarantee holds): a field graph holds only ``f``, so these are the
    plain steps on ``f``; export a rollout graph (``--rollout-steps``) for the model's own.
    ``session``: an :class:`OnnxField`, an InferenceSession or a path to the file."""
    _check_rollout_args(steps, delta, solver)
    field = session if isinstance(session, OnnxField) else OnnxField(session)
    z = field._input(z0)
    if field.kind != "field":
        raise SmashgError(f"this is a {field.kind} graph, not a field; call OnnxField(path).run(z0)")
    out = np.empty((z.shape[0], steps + 1, z.shape[1]), dtype=field.dtype)
    out[:, 0] = z

    def f(y):
        return field.session.run([field.output_name], {field.input_name: y})[0]

    for k, dt in enumerate(step_sizes(steps, delta, field.dtype)):
        z = z + solver_increment(f, z, dt, solver)
        out[:, k + 1] = z
    return out


# --- a checkpoint's export and its sidecar ----------------------------------------------------

def sidecar_path(path) -> Path:
    """``field.onnx`` -> ``field.onnx.json`` (never ``field.json``: no clash with ``model.json``)."""
    return Path(f"{path}.json")


def sidecar(model, onnx_path, kind: str, dtype: str, opset: int, checkpoint=None, rollout: dict | None = None) -> dict:
    """What a deployment needs next to the graph of a :class:`GestureModel`'s field."""
    inp, out = NAMES[kind]
    dim = model.dim
    shapes = {"field": ([None, dim], [None, dim]), "rollout": ([None, dim], [None, None if rollout is None else rollout["steps"] + 1, dim])}
    meta = {
        "format": SIDECAR_FORMAT,
        "version": 1,
        "onnx": Path(onnx_path).name,
        "kind": kind,
        "input": {"name": inp, "shape": shapes[kind][0]},
        "output": {"name": out, "shape": shapes[kind][1]},
        "dim": dim,
        "dtype": dtype,
        "opset": int(opset),
        "model": model.dynamics.name,
        "params": model.dynamics.params(),
        "gesture": model.gesture,
        "checkpoint": None if checkpoint is None else str(checkpoint),
        "run_id": getattr(model, "run_id", None),
        "feature_spec": model.feature_spec,
        # 2: the state is (x, v), the field's first half is v (smashg_torch.dynamics.second_order)
        "order": int(getattr(model, "order", 1)),
        "velocity_target": getattr(model, "velocity_target", "rate") if getattr(model, "order", 1) == 2 else None,
        "standardizer": {"mean": [float(v) for v in model.standardizer.mean],
                         "scale": [float(v) for v in model.standardizer.scale]},
        "usage": "z = (x - mean) / scale; the study's map is z <- z + delta * f(z) (one Euler step); x = z * scale + mean",
    }
    if rollout is not None:
        meta["rollout"] = dict(rollout)
    return meta


def export_checkpoint(folder, out=None, float32: bool = False, opset: int = DEFAULT_OPSET,
                      rollout_steps: int | None = None, delta: float = 1.0, solver: str = "euler") -> tuple[Path, Path, float]:
    """Export the model saved in ``folder``; returns (onnx path, sidecar path, max |ORT - torch|
    of ``f`` or of the rollout on 16 random states)."""
    from . import load_model

    model = load_model(folder)
    dtype = "float32" if float32 else "float64"
    suffix = "_float32" if float32 else ""
    field = model.field()
    if rollout_steps is None:
        out = Path(out) if out else Path(folder) / f"field{suffix}.onnx"
        roll = None
    else:
        _check_rollout_args(rollout_steps, delta, solver)
        out = Path(out) if out else Path(folder) / f"rollout_{solver}_{rollout_steps}{suffix}.onnx"
        roll = {"steps": int(rollout_steps), "delta": float(delta), "solver": solver}
    # the graph is staged under a temporary name and renamed in only once it passed the check
    check_out_file(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, staged = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    except OSError as exc:
        raise SmashgError(f"cannot write {out}: {exc}") from None
    os.close(fd)
    staged = Path(staged)
    try:
        if roll is None:
            export_field(field, staged, dtype, opset)
        else:
            export_rollout(field, staged, rollout_steps, delta, solver, dtype, opset)
        dev = _check_export(staged, out, model, field, dtype, roll)
        meta = sidecar(model, out, "field" if roll is None else "rollout", dtype, opset, checkpoint=folder, rollout=roll)
        os.replace(staged, out)
    finally:
        if staged.exists():
            staged.unlink()
    side = write_json(sidecar_path(out), meta)
    return out, side, dev


def _check_export(path, name, model, field, dtype, roll) -> float:
    """Run the graph file ``path`` with onnxruntime against torch on 16 random states, in the
    same dtype; the largest deviation, or an error naming ``name`` past the tolerance."""
    from .field import integrate

    float32 = dtype == "float32"
    ort_field = OnnxField(path, providers=["CPUExecutionProvider"])
    z = np.random.default_rng(0).standard_normal((16, model.dim))
    torch_field = copy.deepcopy(field).to(device="cpu", dtype=DTYPES[dtype])
    with torch.no_grad():
        zt = torch.as_tensor(z, dtype=DTYPES[dtype])
        ref = (torch_field.f(zt) if roll is None else integrate(torch_field, zt, roll["steps"], roll["delta"], roll["solver"])).numpy()
    dev = float(np.abs(ort_field.run(z) - ref).max())
    tol = (1e-4 if float32 else 1e-8) * max(1.0, float(np.abs(ref).max()))
    if not dev <= tol:
        raise SmashgError(f"{name}: the exported graph disagrees with torch by {dev:.3g} (> {tol:.3g}); nothing written")
    return dev


# --- the export command's checks, before any work ---------------------------------------------

def check_export_args(delta: float = 1.0, rollout_steps: int | None = None, out=None) -> None:
    """Refuse out-of-range values of the command and an unwritable ``out`` before any work."""
    try:
        ok = bool(np.isfinite(delta) and delta > 0)
    except TypeError:
        ok = False
    if not ok:
        raise SmashgError(f"delta must be positive, got {delta:g}")
    if delta > MAX_DELTA:
        raise SmashgError(f"delta must be <= {MAX_DELTA:g}, got {delta:g}")
    if rollout_steps is not None:
        if rollout_steps < 1:
            raise SmashgError(f"steps must be an integer >= 1, got {rollout_steps}")
        if rollout_steps > MAX_ROLLOUT_STEPS:
            raise SmashgError(f"rollout-steps must be <= {MAX_ROLLOUT_STEPS}, got {rollout_steps} (every step is "
                              "unrolled into the graph; for longer rollouts export the field and integrate it with onnx_rollout)")
    if out:
        check_out_file(Path(out))


def check_out_file(out: Path) -> None:
    """``out`` must name a file (not a folder) whose first existing parent is a writable folder."""
    if out.is_dir():
        raise SmashgError(f"{out}: is a folder; give the name of the ONNX file to write")
    parent = out.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise SmashgError(f"cannot write {out}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise SmashgError(f"cannot write {out}: {parent} is not writable")


def find_checkpoint(checkpoints, gesture: str, model: str = DEFAULT_MODEL) -> Path:
    """The checkpoint folder of ``gesture`` (:func:`smashg_torch.dynamics.store.find`)."""
    from .store import find

    return find(checkpoints, gesture, model)

