"""Cross-validated evaluation of a dynamics model on every gesture (Hydra); the method is
:mod:`smashg_torch.analysis.crossval`, the report :mod:`smashg_torch.analysis.reports`.

    python -m smashg_torch.evaluate model=krr
    python -m smashg_torch.evaluate model=gp folds=3 k=10 recognition=likelihood
    python -m smashg_torch.evaluate data.path=my_dataset data.generate=false out=runs/evaluate/mine
    python -m smashg_torch.evaluate --help     (Hydra's help: every option and its default)

Leave-one-clip-out per gesture (``folds=N``: N folds, clip j of a gesture in fold j mod N), every
clip held out exactly once; scored by one-step, k-step, rollout (per frame, DTW, final pose)
errors and recognition (see :mod:`smashg_torch.analysis.crossval`). Writes ``metrics.json``,
``metrics.md``, ``confusion.png`` and ``config.yaml`` into ``out`` and prints the table; and
(unless ``rollouts=false``) the rollouts it scores, in the dataset format, to
``out/rollouts/<label>/<clip>.npz``, their provenance naming the fold, the model and the held-out clip.
"""
from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from .cli import run_command, user_errors
from .config import answered_help, precheck


def run(cfg: DictConfig, echo: bool = True) -> dict:
    """Evaluate as ``cfg`` says, write the report to ``cfg.out`` and (``echo``) print the
    table; returns the metrics. (The evaluation code is imported here, after the command line
    has been read: --help answers at once.)"""
    from .analysis.crossval import evaluate_config
    from .analysis.reports import metrics_table, summary_line

    result, files = evaluate_config(cfg)
    if echo:
        print(f"\n{metrics_table(result)}\n\n{summary_line(result)}\nwrote {files['metrics'].parent}/"
              "metrics.json, metrics.md, confusion.png")
    return result


@hydra.main(version_base="1.3", config_path="../configs", config_name="evaluate")
def _hydra_main(cfg: DictConfig) -> None:
    user_errors(run)(cfg)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    if answered_help("evaluate", argv):
        return
    # Hydra reports a config it cannot compose (model=nonexistent) in many lines with exit 1;
    # compose first, so that such input is one 'error:' line and exit 2 like every other.
    precheck("evaluate", argv)
    _hydra_main()


if __name__ == "__main__":
    run_command(main)
