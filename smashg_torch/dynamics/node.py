"""Neural ODE: an MLP vector field trained by integrating through ``torchdiffeq.odeint``.

Training is multiple shooting on short windows of the real clips: every window
``y[t : t + k + 1]`` (never across a dropped frame) starts at its true frame ``y[t]``, is
integrated ``k`` steps of one frame each with the training solver, and the loss is the mean
squared error over the ``k`` predicted frames. A warm start fits the one-step loss first
(pairs ``y[t] -> y[t+1]``, one solver step), then the ``k``-step loss; both phases run
through :func:`~smashg_torch.dynamics.lightning.train_module` (early stopping on the
held-out clip, best epoch kept).

Weight decay (the model's own ``weight_decay``, 0.01 by default) is what keeps the field from
fitting the frames' jitter; see :class:`NODEDynamics` for how the defaults were chosen (an inner
split of the training clips, ``experiments/tune_inner.py``).

The last layer starts small, so the initial field is nearly zero (no motion), and state
dimensions that never move in the training pairs (constant features, e.g. bone components
fixed by the palm frame) are masked to an exactly zero velocity: the standardiser leaves
constant features in raw units, so any drift learnt there would be magnified. The field is
continuous-time: integrate it with the training solver (``rk4`` by default) for the
predictions it was trained to make; ``z + f(z)`` is only its Euler approximation.
"""
from __future__ import annotations

import contextlib

import numpy as np
import torch
from torch import nn

from ..errors import ConfigError, SmashgError
from .base import DynamicsModel, TrainData, register
from .field import SOLVERS, VectorField

ACTIVATIONS = {"tanh": nn.Tanh, "softplus": nn.Softplus, "silu": nn.SiLU}
#: the last layer's initial weights are the default initialisation times this
OUTPUT_INIT_SCALE = 0.01
#: a state dimension whose training residuals all stay within this is held still (f = 0)
MOTION_TOL = 1e-9


@contextlib.contextmanager
def torch_threads(n: int = 1):
    """Run torch on ``n`` intra-op threads for a while. These models are small (matrices of a
    few hundred rows), where extra threads only add synchronisation; on a busy 2-core machine
    2 threads made an MLP step 80x slower than 1."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


@register("node")
class NODEDynamics(DynamicsModel):
    """MLP field ``dz/dt = f(z)`` trained on ``window``-step rollouts (multiple shooting).

    ``hidden``: hidden layer sizes; ``activation``: tanh | softplus | silu; ``window``: k,
    frames integrated per window; ``solver``: the training solver (one step per frame);
    ``warm_epochs``: epochs of the one-step warm start (0: none); ``epochs``: epochs of the
    k-step phase (None: the trainer's ``max_epochs``; 0: none); ``weight_decay``: Adam's L2
    penalty for this model (None: the trainer's ``weight_decay``); ``seed``: the initial weights.
    Learning rate, batch size, early stopping, precision come from the trainer settings.

    Defaults (one softplus layer of 64, ``weight_decay=0.01``, ``window=4``, rk4,
    ``warm_epochs=50``) were chosen by an inner split of the training clips only
    (``experiments/tune_inner.py``): on the built-in hand data (6 gestures, D = 63), the last 2
    clips of each gesture (``data.holdout=2``, the evaluation clips) set aside unseen, and a
    3-fold split of the other 7 per gesture; mean over 6 gestures x 3 folds (42 inner clips) of
    one-step error / rollout DTW (mm), no-motion one-step 11.33::

        python experiments/tune_inner.py --model node --data data/builtin \\
            --grid '{"hidden": [[32], [64]], "weight_decay": [0.001, 0.01, 0.1]}'

        hidden  weight_decay   one-step   DTW
        [32]    0.001          14.35      34.76
        [32]    0.01           10.58      18.76
        [32]    0.1            11.04      20.33
        [64]    0.001          12.56      22.98
        [64]    0.01           10.58      17.54   (chosen)
        [64]    0.1            11.18      21.62

    With weight decay 0.01: ``window=8`` gave 18.75 ([32]) and 22.00 ([64]), no better;
    ``seed=1`` gave 19.95 ([32]) and 17.27 ([64]), so the wider layer won with a second seed too.
    Too little weight decay lets the field fit the frames' jitter (one-step worse than
    predicting no motion), 0.1 pulls it towards no motion. On 4 LASA development shapes
    (BendedLine, LShape, NShape, Snake; demo 7 set aside, 3 folds of demos 1-6,
    ``--standardizer '{"per": "label"}'``; DTW in mm, no-motion one-step 1.10) weight decay 0.01
    won again, the width did not matter: [32] 7.72 (one-step 0.77), [64] 7.76 (0.77);
    [64] with 0.001: 27.96 (0.60), with 0.1: 11.09 (0.89).
    """

    def __init__(self, hidden=(64,), activation: str = "softplus", window: int = 4, solver: str = "rk4",
                 warm_epochs: int = 50, epochs: int | None = None, weight_decay: float | None = 0.01, seed: int = 0):
        if _is_int(hidden):
            hidden = [hidden]
        try:
            hidden = [h for h in hidden]
        except TypeError:
            raise ConfigError(f"node: hidden must be a list of layer sizes, got {hidden!r}") from None
        if not all(_is_int(h) and h >= 1 for h in hidden):
            raise ConfigError(f"node: hidden layer sizes must be integers >= 1, got {hidden!r}")
        if activation not in ACTIVATIONS:
            raise ConfigError(f"node: unknown activation {activation!r}; choose one of {', '.join(ACTIVATIONS)}")
        if not _is_int(window) or window < 1:
            raise ConfigError(f"node: window must be an integer >= 1 (frames integrated per window), got {window!r}")
        if solver not in SOLVERS:
            raise ConfigError(f"node: unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
        if not _is_int(warm_epochs) or warm_epochs < 0:
            raise ConfigError(f"node: warm_epochs must be an integer >= 0, got {warm_epochs!r}")
        if epochs is not None and (not _is_int(epochs) or epochs < 0):
            raise ConfigError(f"node: epochs must be an integer >= 0 or null (the trainer's max_epochs), got {epochs!r}")
        if weight_decay is not None and (isinstance(weight_decay, bool) or not isinstance(weight_decay, (int, float))
                                         or not weight_decay >= 0):
            raise ConfigError(f"node: weight_decay must be a number >= 0 or null (the trainer's), got {weight_decay!r}")
        if not _is_int(seed):
            raise ConfigError(f"node: seed must be an integer, got {seed!r}")
        self.hidden = [int(h) for h in hidden]
        self.activation, self.window, self.solver = activation, int(window), solver
        self.warm_epochs, self.epochs, self.seed = int(warm_epochs), None if epochs is None else int(epochs), int(seed)
        self.weight_decay = None if weight_decay is None else float(weight_decay)
        self._state: dict[str, np.ndarray] | None = None
        self._field = None

    # -- fitting -------------------------------------------------------------------------
    def init_field(self, dim: int, mask: np.ndarray | None = None) -> "MLPField":
        """A fresh field for states of dimension ``dim``, initialised from ``seed``; ``mask``
        (D,) of 0/1: the dimensions that may move (default all)."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            return MLPField(dim, self.hidden, self.activation, init=True, mask=mask)

    def fit(self, data: TrainData) -> "NODEDynamics":
        from .lightning import trainer_settings, train_module

        cfg = trainer_settings(data.trainer)
        if self.weight_decay is not None:
            cfg["weight_decay"] = self.weight_decay
        dtype = torch.float32 if str(cfg["precision"]).startswith("32") else torch.float64
        trajs, val_clips = list(data.trajectories), cfg["val_clips"]
        if not trajs:  # pairs only: each pair is a two-frame clip, no clip held out
            if self.window > 1:
                raise SmashgError(f"node: window={self.window} needs whole clips (TrainData.trajectories), "
                                  "but only frame pairs were given; use window=1")
            trajs, val_clips = list(np.stack([data.X, data.Y], axis=1)), 0
        moving = (np.abs(data.Y - data.X) > MOTION_TOL).any(axis=0)
        module = self.init_field(int(data.X.shape[1]), moving.astype(np.float64)).to(dtype)
        loss_fn = rollout_loss(self.solver)
        epochs = cfg["max_epochs"] if self.epochs is None else self.epochs
        with torch_threads(1):
            if self.warm_epochs > 0:
                dm = _datamodule(trajs, data.val_trajectories, 1, cfg, val_clips, dtype)
                module = train_module(module, loss_fn, dm, {**cfg, "max_epochs": self.warm_epochs}, name="node-warm")
            if epochs > 0:
                dm = _datamodule(trajs, data.val_trajectories, self.window, cfg, val_clips, dtype)
                module = train_module(module, loss_fn, dm, {**cfg, "max_epochs": epochs}, name="node")
        self._state = {k: v.detach().cpu().double().numpy().copy() for k, v in module.state_dict().items()}
        self._field = None
        return self

    # -- use -----------------------------------------------------------------------------
    def field(self) -> "MLPField":
        if self._state is None:
            raise RuntimeError("node: model is not fitted")
        dim = int(self._state["layers.0.weight"].shape[1])
        out = MLPField(dim, self.hidden, self.activation).double()
        out.load_state_dict({k: torch.as_tensor(v, dtype=torch.float64) for k, v in self._state.items()})
        return out.requires_grad_(False)

    f = DynamicsModel.cached_f

    # -- save / load ---------------------------------------------------------------------
    def params(self) -> dict:
        return {"hidden": list(self.hidden), "activation": self.activation, "window": self.window,
                "solver": self.solver, "warm_epochs": self.warm_epochs, "epochs": self.epochs,
                "weight_decay": self.weight_decay, "seed": self.seed}

    def arrays(self) -> dict[str, np.ndarray]:
        if self._state is None:
            raise RuntimeError("node: model is not fitted")
        return dict(self._state)

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        n = len(self.hidden) + 1
        expected = {f"layers.{i}.{p}" for i in range(n) for p in ("weight", "bias")} | {"mask"}
        if set(arrays) != expected:
            raise SmashgError(f"node: saved weights {sorted(arrays)} do not match hidden={self.hidden}")
        sizes = [int(arrays["layers.0.weight"].shape[1])] + self.hidden + [int(arrays["layers.0.weight"].shape[1])]
        for i in range(n):
            if arrays[f"layers.{i}.weight"].shape != (sizes[i + 1], sizes[i]):
                raise SmashgError(f"node: saved layer {i} has shape {arrays[f'layers.{i}.weight'].shape}, "
                                  f"expected {(sizes[i + 1], sizes[i])} for hidden={self.hidden}")
        self._state = {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}
        self._field = None


def _datamodule(trajs, val, window, cfg, val_clips, dtype):
    """Pairs (window 1) or k-step windows; a held-out clip too short or gappy for one window
    is not a reason to fail, so then training goes on without validation."""
    from .lightning import TrajectoryDataModule

    kind = "pairs" if window == 1 else "windows"
    kw = dict(kind=kind, window=window, batch_size=cfg["batch_size"], dtype=dtype)
    try:
        return TrajectoryDataModule(trajs, val, val_clips=val_clips, **kw)
    except SmashgError:
        pass
    try:
        return TrajectoryDataModule(trajs, None, val_clips=0, **kw)
    except SmashgError:
        raise SmashgError(f"node: no run of {window + 1} consecutive valid frames in the training clips "
                          f"to train window={window} on; use a smaller window") from None


def rollout_loss(solver: str):
    """``loss(field, batch)``: mean squared error of ``k``-step rollouts from each window's first
    frame. A batch is pairs ``(y_t, y_next)`` (k = 1) or windows ``(B, k + 1, D)``."""
    from torchdiffeq import odeint

    def loss(field, batch):
        w = torch.stack(batch, dim=1) if len(batch) == 2 else batch[0]
        t = torch.arange(w.shape[1], dtype=w.dtype, device=w.device)
        if solver == "dopri5":
            pred = odeint(field, w[:, 0], t, method=solver, rtol=1e-5, atol=1e-7)
        else:
            pred = odeint(field, w[:, 0], t, method=solver, options={"step_size": 1.0})
        err = pred[1:] - w[:, 1:].transpose(0, 1)
        return (err * err).mean()

    return loss


class MLPField(VectorField):
    """``f(z) = mask * MLP(z)``: linear layers with an activation between them, plain torch ops;
    the buffer ``mask`` (D,) is 0 for dimensions held still."""

    def __init__(self, dim: int, hidden: list[int], activation: str = "tanh", init: bool = False,
                 mask: np.ndarray | None = None):
        super().__init__()
        sizes = [dim, *hidden, dim]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        self.act = ACTIVATIONS[activation]()
        self.register_buffer("mask", torch.ones(dim) if mask is None else torch.as_tensor(np.asarray(mask), dtype=torch.float32))
        self.dim = int(dim)
        if init:  # small output layer: the initial field is close to zero
            with torch.no_grad():
                self.layers[-1].weight.mul_(OUTPUT_INIT_SCALE)
                self.layers[-1].bias.zero_()

    def f(self, z: torch.Tensor) -> torch.Tensor:
        for layer in self.layers[:-1]:
            z = self.act(layer(z))
        return self.layers[-1](z) * self.mask
