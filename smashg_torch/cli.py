"""Shared command-line plumbing: user errors become one line on stderr and a non-zero exit."""
from __future__ import annotations

import argparse
import functools
import os
import sys
from pathlib import Path

from .errors import SmashgError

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


class ArgumentParser(argparse.ArgumentParser):
    """argparse, but a usage error is one 'error: ...' line and exit 2, like every other user error."""

    def error(self, message):  # noqa: D401
        fail(f"{message} (see --help)")


def check_writable(path, option: str, *, error=SmashgError) -> Path:
    """Raise ``error`` unless ``path`` could be created: no part of its folder may be an
    existing file, and the nearest existing folder above it must be writable."""
    path = Path(path)
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise error(f"{option} {path}: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise error(f"{option} {path}: {parent} is not writable")
            break
    return path
