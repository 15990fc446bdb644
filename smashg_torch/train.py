"""Train gesture dynamics models (Hydra).

    python -m smashg_torch.train gesture=ok
    python -m smashg_torch.train gesture=all model.params.gamma=0.02     (one model per label)
    python -m smashg_torch.train gesture=all pooled=true model=rff        (and one on every clip)
    python -m smashg_torch.train data.path=my_dataset data.generate=false
    python -m smashg_torch.train gesture=ok state.order=2                 (positions and velocities)
    python -m smashg_torch.train --help     (Hydra's help: every option and its default)

Writes ``<checkpoint_dir>/<gesture>/<model>/`` (model.npz, model.json, config.yaml) and
prints the held-out one-step error of each model.
"""
from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from .cli import run_command, user_errors
from .config import answered_help, compose, precheck

# the training code (torch, Lightning, scikit-learn: seconds to import) is imported once the
# command line has been read, so that --help answers at once


def run(cfg: DictConfig) -> dict:
    """Train as ``cfg`` says (:func:`~smashg_torch.dynamics.checkpoints.train_gestures`), printing
    each fitted model and a table of the held-out errors; returns {gesture: checkpoint folder}."""
    from .dynamics.checkpoints import train_gestures

    header = [f"\n{'gesture':<12} {'pairs':>6} {'held-out one-step error':>24}"]

    def saved(row: dict) -> None:
        if header:  # once, before the first row
            print(header.pop())
        err = f"{row['error']:.2f} {row['unit']}" if row["error"] is not None else "n/a (holdout=0)"
        print(f"{row['gesture']:<12} {row['pairs']:>6} {err:>24}   -> {row['folder']}")

    return train_gestures(cfg, progress=lambda g: print(f"  trained {cfg.model.name} for {g}", flush=True), saved=saved)


@hydra.main(version_base="1.3", config_path="../configs", config_name="train")
def _hydra_main(cfg: DictConfig) -> None:
    user_errors(run)(cfg)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    if answered_help("train", argv):
        return
    precheck("train", argv)
    if not any(a.startswith("-") for a in argv):
        from .dynamics.checkpoints import preflight

        # bad settings are one line before Hydra writes its run folder (runs/train/...)
        user_errors(lambda: preflight(compose("train", [a for a in argv if not a.lstrip("+~").startswith("hydra")])))()
    _hydra_main()


if __name__ == "__main__":
    run_command(main)
