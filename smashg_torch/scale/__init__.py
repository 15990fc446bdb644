"""Scale-out on Ray (the optional extra ``pip install -e ".[ray]"``): the only package that imports ray.

In: the work of a plain command (videos to extract, the folds of an evaluation) and where to
run it (``local``, ``auto`` or a cluster's address). Out: the plain command's outputs (the same
dataset, the same metrics); only the timings differ.

What runs where (docs/scaling-out.md):

- ``extract --ray``: whole videos to Ray Data actors, each holding the pose estimator once
  (:mod:`smashg_torch.scale.extract`);
- ``evaluate ray=...``: the folds as Ray tasks (:mod:`smashg_torch.scale.tasks`).

``--ray local`` starts a Ray on this machine for the run (stopped at its end); ``auto`` joins
the cluster this machine belongs to (``ray start --head`` or ``ray start --address``); any
other value is a cluster's address (``HOST:PORT`` or ``ray://HOST:PORT``). In a process
where Ray is already running (``ray.init`` called by the caller, as the tests do), that Ray is
used whatever the value and left running.

Without the extra, asking for Ray is one error line naming it; nothing else in the package
imports this module unless Ray was asked for.
"""
from __future__ import annotations

import contextlib
import importlib

from ..errors import ConfigError

#: how to get Ray
RAY_EXTRA = 'pip install -e ".[ray]"'
#: what --ray / ray= accept besides an address
RAY_MODES = ("local", "auto")


def require_ray():
    """The ray module, or a :class:`ConfigError` naming the extra when it is not installed."""
    try:
        return importlib.import_module("ray")
    except ImportError:
        raise ConfigError(f"Ray is not installed: {RAY_EXTRA} (the optional extra 'ray'), or run without --ray/ray=") from None


def check_address(value) -> str:
    """``value`` as a Ray target: local, auto, HOST:PORT or ray://HOST:PORT (a clear error otherwise)."""
    text = "" if value is None else str(value).strip()
    if text in RAY_MODES:
        return text
    host, sep, port = text.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"ray: expected local, auto, HOST:PORT or ray://HOST:PORT, got {value!r}")
    return text


@contextlib.contextmanager
def connect(address: str, num_cpus: int | None = None):
    """Ray for the length of the block: a running one is used and left running; otherwise
    ``local`` starts one on this machine (``num_cpus``: None for all its cores) and ``auto`` or
    an address joins a cluster, both shut down at the end. Yields the ray module."""
    address = check_address(address)
    ray = require_ray()
    if ray.is_initialized():
        yield ray
        return
    import logging

    import os

    for name in ("ray", "ray.data"):  # Ray's own INFO and notices would bury the command's output
        logging.getLogger(name).setLevel(logging.ERROR)
    os.environ.setdefault("RAY_DATA_LOG_LEVEL", "ERROR")  # read when ray.data configures its loggers
    settings = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR)
    try:
        if address == "local":
            ray.init(num_cpus=num_cpus, **settings)
        else:
            ray.init(address=address, **settings)
    except (ConnectionError, ValueError, RuntimeError) as exc:
        raise ConfigError(f"ray: could not {'start a local Ray' if address == 'local' else f'join {address}'} ({exc})") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def cluster_gpus(ray) -> int:
    """Whole GPUs in the cluster Ray is connected to."""
    return int(ray.cluster_resources().get("GPU", 0))


def cluster_cpus(ray) -> int:
    """CPUs in the cluster Ray is connected to (at least 1)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1)))
