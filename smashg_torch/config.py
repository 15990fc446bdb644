"""Hydra configuration shared by the commands: the ``configs/`` tree and one-line errors.

Hydra reports a configuration it cannot compose (``model=nonexistent``, a misspelt key) in
several lines with exit code 1; :func:`precheck` composes first, so that such input is one
``error:`` line and exit 2 like every other bad input.
"""
from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from .cli import user_errors
from .errors import ConfigError

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
GROUPS = ("model", "data", "trainer", "experiment")


def compose(config_name: str, overrides: list[str]) -> DictConfig:
    """Config ``config_name`` with command-line style ``overrides`` (Hydra's compose API);
    composition problems (an unknown model, a misspelt key) become one-line ConfigErrors."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.errors import HydraException, MissingConfigException
    from omegaconf.errors import OmegaConfBaseException

    try:
        with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
            return hydra_compose(config_name=config_name, overrides=list(overrides))
    except MissingConfigException as exc:
        missing = str(getattr(exc, "missing_cfg_file", "") or "")
        group, _, name = missing.partition("/")
        if group in GROUPS and name:
            options = sorted(p.stem for p in (CONFIG_DIR / group).glob("*.yaml"))
            what = "model" if group == "model" else f"{group} config"
            raise ConfigError(f"unknown {what} {name!r}; available: {', '.join(options)} (configs/{group}/)") from None
        raise ConfigError(str(exc).strip().splitlines()[0]) from None
    except (HydraException, OmegaConfBaseException) as exc:
        lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()]
        raise ConfigError(" ".join(lines[:2]).replace(".. ", ". ") or type(exc).__name__) from None


def precheck(config_name: str, argv: list[str]) -> None:
    """Compose ``config_name`` with the command line's overrides, exiting with one line on
    failure; options such as ``--help`` are left to Hydra."""
    if not any(a.startswith("-") for a in argv):
        user_errors(compose)(config_name, [a for a in argv if not a.lstrip("+~").startswith("hydra")])
