"""Shared command-line plumbing: user errors become one line on stderr and a non-zero exit.

In: a command's entry point and its user-given paths. Out: ``error: ...`` on stderr with exit 2
for a user error, exit 130 for an interrupt (:func:`run_command`), and the output-folder checks
(:func:`check_writable`, :func:`check_output_folder`) that run before any work.
"""
from __future__ import annotations

import argparse
import functools
import os
import sys
from pathlib import Path

from .errors import ConfigError, SmashgError

EXIT_USER_ERROR = 2


def fail(message: str, code: int = EXIT_USER_ERROR):
    print(f"error: {message}", file=sys.stderr)
    sys.exit(code)


def user_errors(fn):
    """Decorator for entry points: SmashgError (and bad values) -> 'error: ...' and exit 2."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except SmashgError as exc:
            fail(str(exc))
        except KeyboardInterrupt:
            fail("interrupted", 130)

    return wrapper


def run_command(main) -> None:
    """Run a command's ``main()`` as its ``__main__`` and exit: an interrupt that reaches it
    (outside the run that :func:`user_errors` guards, e.g. while Hydra sets up, or the
    ``KeyboardInterrupt`` that :mod:`smashg_torch.dynamics.lightning` raises again after Lightning
    caught Ctrl+C and removed its checkpoints) is ``error: interrupted`` with exit 130; otherwise exit 0."""
    try:
        main()
    except KeyboardInterrupt:
        fail("interrupted", 130)
    sys.exit(0)


class ArgumentParser(argparse.ArgumentParser):
    """argparse, but a usage error is one 'error: ...' line and exit 2, like every other user error."""

    def error(self, message):  # noqa: D401
        fail(f"{message} (see --help)")


def can_create_in(folder) -> bool:
    """Whether an entry can really be made in the existing ``folder``: a temporary folder is made
    there and removed (``os.access`` says yes to root even where the file system refuses,
    as under /sys)."""
    import tempfile

    try:
        os.rmdir(tempfile.mkdtemp(dir=folder, prefix=".smashg-probe-"))
        return True
    except OSError:
        return False


def check_writable(path, option: str, *, error=SmashgError) -> Path:
    """Raise ``error`` unless ``path`` could be created: no part of its folder may be an
    existing file, and the nearest existing folder above it must be writable."""
    path = Path(path)
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise error(f"{option} {path}: {parent} is a file, not a folder")
            if not can_create_in(parent):
                raise error(f"{option} {path}: {parent} is not writable")
            break
    return path


def check_output_folder(path, what: str) -> Path:
    """Refuse an output folder that is an existing file, lies under a file, or whose nearest
    existing parent cannot be written to (a :class:`ConfigError` naming the setting ``what``),
    before anything is read, trained or written."""
    if path is None or str(path).strip() == "":
        raise ConfigError(f"{what} must be a folder path, got {path!r}")
    path = Path(str(path))
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{what}={path}: is an existing file, not a folder")
    parent = path if path.exists() else path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise ConfigError(f"{what}={path}: cannot be made, {parent} is a file")
    if not can_create_in(parent):
        raise ConfigError(f"{what}={path}: cannot be written ({parent} is not writable)")
    return path
