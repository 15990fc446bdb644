"""Shared command-line plumbing: user errors become one line on stderr and a non-zero exit."""
from __future__ import annotations

import functools
import sys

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
