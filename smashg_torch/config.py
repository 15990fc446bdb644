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


def help_text(config_name: str) -> str:
    """What Hydra's ``--help`` prints for ``config_name`` (its help template filled with the
    config groups and the composed config), made here from one compose: Hydra's own help
    composes twice and takes about twice as long."""
    import string

    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from omegaconf import OmegaConf, open_dict

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3", job_name=config_name):
        cfg = hydra_compose(config_name=config_name, return_hydra_config=True)
    template = str(cfg.hydra.help.template)
    with open_dict(cfg):
        del cfg["hydra"]
    groups = "".join(f"{g}: {', '.join(sorted(p.stem for p in (CONFIG_DIR / g).glob('*.yaml')))}\n"
                     for g in sorted(p.name for p in CONFIG_DIR.iterdir() if p.is_dir()))
    return string.Template(template).safe_substitute(APP_CONFIG_GROUPS=groups, CONFIG=OmegaConf.to_yaml(cfg))


def answered_help(config_name: str, argv: list[str]) -> bool:
    """``--help`` / ``-h`` alone on the command line: print :func:`help_text` and say so (the
    command then returns); anything else, ``--hydra-help`` included, is left to Hydra."""
    if list(argv) in (["--help"], ["-h"]):
        print(help_text(config_name))
        return True
    return False


def precheck(config_name: str, argv: list[str]) -> None:
    """Compose ``config_name`` with the command line's overrides, exiting with one line on
    failure; options such as ``--help`` are left to Hydra."""
    if not any(a.startswith("-") for a in argv):
        user_errors(compose)(config_name, [a for a in argv if not a.lstrip("+~").startswith("hydra")])
