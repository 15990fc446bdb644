"""Training by gradient descent with Lightning, shared by every trainable model.

A model supplies a torch module and a loss ``loss_fn(module, batch) -> scalar``; the
:class:`TrajectoryDataModule` supplies batches of ``(y[t], y[t+1])`` pairs, of windows
``y[t : t + k + 1]`` (for multiple shooting), or the whole training set as one batch (for
exact marginal likelihoods); :func:`train_module` runs a Lightning ``Trainer`` with early
stopping, a CSV logger, a progress bar and seeds, and returns the module with the weights
of its best validation epoch. An interrupt (Ctrl+C) during training is raised again as
``KeyboardInterrupt`` (Lightning itself would exit with status 1), so commands report
``error: interrupted`` with status 130. Lightning's checkpoint of the best epoch is removed
once its weights are read back, so none piles up across runs.

Trainer settings (``TrainData.trainer``, from ``configs/trainer/``): ``max_epochs``, ``lr``,
``weight_decay``, ``patience``, ``batch_size``, ``accelerator`` (cpu | gpu | auto),
``precision`` (64-true | 32-true), ``seed``, ``log_dir``, ``progress`` (bool), ``val_clips``.
"""
from __future__ import annotations

import logging
import os
import shutil
import signal
import tempfile
import warnings
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, TensorDataset

from ..errors import ConfigError, SmashgError

TRAINER_DEFAULTS = {
    "max_epochs": 200,
    "lr": 1e-2,
    "weight_decay": 0.0,
    "patience": 20,
    "batch_size": 256,
    "accelerator": "cpu",
    "precision": "64-true",
    "seed": 0,
    "log_dir": None,
    "progress": False,
    "val_clips": 1,
}


def trainer_settings(trainer: dict | None) -> dict:
    """Defaults filled in; unknown keys are an error (a typo should not pass silently), and so is
    a value out of range: ``max_epochs``, ``batch_size`` integers >= 1; ``patience``,
    ``val_clips`` integers >= 0; ``lr`` finite > 0; ``weight_decay`` finite >= 0;
    ``accelerator`` cpu | gpu | auto; ``precision`` 64-true | 32-true; ``seed`` an integer;
    ``progress`` a bool."""
    trainer = dict(trainer or {})
    unknown = set(trainer) - set(TRAINER_DEFAULTS)
    if unknown:
        raise ConfigError(f"unknown trainer setting(s) {', '.join(sorted(unknown))}; known: {', '.join(TRAINER_DEFAULTS)}")
    cfg = {**TRAINER_DEFAULTS, **trainer}
    _check_trainer(cfg)
    return cfg


ACCELERATORS = ("cpu", "gpu", "auto")
PRECISIONS = ("64-true", "32-true", "64", "32")


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _is_real(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and bool(np.isfinite(v))


def _check_trainer(cfg: dict) -> None:
    """Every setting in range, so that a bad one fails before any log folder is made."""
    def bad(key, what):
        raise ConfigError(f"trainer.{key} must be {what}, got {cfg[key]!r}")

    for key in ("max_epochs", "batch_size"):
        if not (_is_int(cfg[key]) and cfg[key] >= 1):
            bad(key, "an integer >= 1")
    for key in ("patience", "val_clips"):
        if not (_is_int(cfg[key]) and cfg[key] >= 0):
            bad(key, "an integer >= 0")
    if not (_is_real(cfg["lr"]) and cfg["lr"] > 0):
        bad("lr", "a finite number > 0")
    if not (_is_real(cfg["weight_decay"]) and cfg["weight_decay"] >= 0):
        bad("weight_decay", "a finite number >= 0")
    if cfg["accelerator"] not in ACCELERATORS:
        bad("accelerator", f"one of {', '.join(ACCELERATORS)}")
    if str(cfg["precision"]) not in PRECISIONS:
        bad("precision", "64-true or 32-true")
    if not _is_int(cfg["seed"]):
        bad("seed", "an integer")
    if not isinstance(cfg["progress"], bool):
        bad("progress", "true or false")
    if cfg["log_dir"] is not None and not isinstance(cfg["log_dir"], (str, os.PathLike)):
        bad("log_dir", "a folder path or null")


def windows(trajectories: list[np.ndarray], k: int) -> np.ndarray:
    """All windows of k + 1 consecutive valid frames: (M, k + 1, D). No window spans a gap."""
    out = []
    for traj in trajectories:
        ok = np.isfinite(traj).all(axis=1)
        for t in range(len(traj) - k):
            if ok[t : t + k + 1].all():
                out.append(traj[t : t + k + 1])
    if not out:
        raise SmashgError(f"no window of {k + 1} consecutive valid frames to train on")
    return np.stack(out)


def pairs(trajectories: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    w = windows(trajectories, 1)
    return w[:, 0], w[:, 1]


class TrajectoryDataModule(L.LightningDataModule):
    """Batches from standardised trajectories for one of three kinds of loss.

    ``kind="pairs"``: batches ``(y_t (B, D), y_next (B, D))``; ``kind="windows"``: batches of
    windows (B, k + 1, D); ``kind="full"``: one batch holding every pair.
    Validation uses ``val`` trajectories, or else the last ``val_clips`` training clips
    when at least ``val_clips + 2`` are given (none otherwise).
    """

    def __init__(self, train: list[np.ndarray], val: list[np.ndarray] | None = None, kind: str = "pairs",
                 window: int = 4, batch_size: int = 256, val_clips: int = 1, dtype=torch.float64):
        super().__init__()
        if kind not in ("pairs", "windows", "full"):
            raise ValueError(f"unknown batch kind {kind!r}")
        train, val = list(train), list(val or [])
        if not val and val_clips > 0 and len(train) >= val_clips + 2:
            train, val = train[:-val_clips], train[-val_clips:]
        self.kind, self.window, self.batch_size, self.dtype = kind, window, batch_size, dtype
        self.train_set = self._tensors(train)
        self.val_set = self._tensors(val) if val else None

    def _tensors(self, trajs):
        if self.kind == "windows":
            return (torch.as_tensor(windows(trajs, self.window), dtype=self.dtype),)
        x, y = pairs(trajs)
        return torch.as_tensor(x, dtype=self.dtype), torch.as_tensor(y, dtype=self.dtype)

    def _loader(self, tensors, shuffle):
        if self.kind == "full":
            return DataLoader(TensorDataset(*tensors), batch_size=len(tensors[0]), shuffle=False)
        return DataLoader(TensorDataset(*tensors), batch_size=self.batch_size, shuffle=shuffle,
                          generator=torch.Generator().manual_seed(0))

    def train_dataloader(self):
        return self._loader(self.train_set, shuffle=True)

    def val_dataloader(self):
        # Lightning treats an empty list as "no validation"
        return self._loader(self.val_set, shuffle=False) if self.val_set is not None else []


def _lit_module(module, loss_fn, lr, weight_decay):
    class LitField(L.LightningModule):
        def __init__(self):
            super().__init__()
            self.module = module

        def training_step(self, batch, batch_idx):
            loss = loss_fn(self.module, batch)
            self.log("train_loss", loss, prog_bar=True, on_epoch=True, on_step=False, batch_size=len(batch[0]))
            return loss

        def validation_step(self, batch, batch_idx):
            loss = loss_fn(self.module, batch)
            self.log("val_loss", loss, prog_bar=True, on_epoch=True, batch_size=len(batch[0]))
            return loss

        def configure_optimizers(self):
            return torch.optim.Adam(self.module.parameters(), lr=lr, weight_decay=weight_decay)

    return LitField()


def train_module(module: torch.nn.Module, loss_fn, data: TrajectoryDataModule, trainer: dict | None = None,
                 name: str = "model") -> torch.nn.Module:
    """Fit ``module`` by minimising ``loss_fn(module, batch)``; returns it with its best weights.

    Early stopping watches the validation loss (the training loss when there is no
    validation data); the best epoch's weights are restored from Lightning's checkpoint,
    read back with ``weights_only=True``.
    """
    from lightning.pytorch.callbacks import EarlyStopping, ModelCheckpoint
    from lightning.pytorch.loggers import CSVLogger

    cfg = trainer_settings(trainer)
    if cfg["accelerator"] == "gpu" and not torch.cuda.is_available():
        raise ConfigError("trainer.accelerator=gpu but no CUDA device is available here; use cpu or auto")
    for logger_name in ("lightning.pytorch", "lightning.fabric"):  # no banners and tips on every fit
        logging.getLogger(logger_name).setLevel(logging.WARNING)
    L.seed_everything(cfg["seed"], workers=True, verbose=False)
    lit = _lit_module(module, loss_fn, cfg["lr"], cfg["weight_decay"])
    monitor = "val_loss" if data.val_set is not None else "train_loss"
    own_log_dir = not cfg["log_dir"]  # a temporary folder of ours: removed when done
    log_dir = Path(cfg["log_dir"]) if cfg["log_dir"] else Path(tempfile.mkdtemp(prefix="smashg-train-"))
    ckpt = ModelCheckpoint(dirpath=log_dir / "lightning", filename=f"{name}-best", monitor=monitor, mode="min", save_top_k=1)
    callbacks = [EarlyStopping(monitor=monitor, patience=cfg["patience"], mode="min"), ckpt]
    with warnings.catch_warnings():
        # small data: Lightning's advice about dataloader workers and log intervals is noise here
        warnings.filterwarnings("ignore", ".*does not have many workers.*")
        warnings.filterwarnings("ignore", ".*log_every_n_steps.*")
        warnings.filterwarnings("ignore", ".*GPU available but not used.*")
        warnings.filterwarnings("ignore", ".*LeafSpec.*")
        warnings.filterwarnings("ignore", ".*exists and is not empty.*")  # a model's phases share a log folder
        warnings.filterwarnings("ignore", ".*Total length of .* across ranks is zero.*")  # no validation clips: intended
        pl_trainer = L.Trainer(
            max_epochs=cfg["max_epochs"], accelerator=cfg["accelerator"], devices=1, precision=cfg["precision"],
            logger=CSVLogger(str(log_dir), name=name), callbacks=callbacks, enable_progress_bar=bool(cfg["progress"]),
            enable_model_summary=False, deterministic=True, num_sanity_val_steps=0,
        )
        # Lightning catches Ctrl+C, ignores SIGINT from then on and calls sys.exit(1): give the
        # caller its KeyboardInterrupt back (and the SIGINT handler it had)
        sigint = signal.getsignal(signal.SIGINT)
        try:
            try:
                pl_trainer.fit(lit, datamodule=data)
            except SystemExit:
                if pl_trainer.interrupted:
                    raise KeyboardInterrupt from None
                raise
            if pl_trainer.interrupted:  # a Lightning that returns after an interrupt instead
                raise KeyboardInterrupt
            best = ckpt.best_model_path
            if best and os.path.exists(best):
                state = torch.load(best, map_location="cpu", weights_only=True)["state_dict"]
                module.load_state_dict({k.removeprefix("module."): v for k, v in state.items()})
        finally:
            if sigint is not None and signal.getsignal(signal.SIGINT) is not sigint:
                try:
                    signal.signal(signal.SIGINT, sigint)
                except ValueError:  # not the main thread: Lightning could not have changed it either
                    pass
            _remove_checkpoints(ckpt, log_dir / "lightning")
            if own_log_dir:
                shutil.rmtree(log_dir, ignore_errors=True)
    return module.cpu()


def _remove_checkpoints(ckpt, folder: Path) -> None:
    """Remove the files Lightning's ModelCheckpoint wrote (and its folder, if left empty)."""
    paths = {ckpt.best_model_path, ckpt.last_model_path, *getattr(ckpt, "best_k_models", {})}
    for path in paths:
        if path and os.path.isfile(path):
            os.remove(path)
    try:
        folder.rmdir()
    except OSError:  # not there, or holds something else
        pass
