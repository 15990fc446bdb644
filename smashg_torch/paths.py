"""Names that become file or folder names (labels, clip names), and keeping paths inside their folder.

A label becomes a folder (``<dataset>/<label>/``, ``checkpoints/<label>/<model>/``) and a clip
name a file (``<label>/<name>.npz``), so both must be plain, portable names: letters, digits
and ``_ - . +``, not starting with ``.`` (so never ``.`` or ``..``), at most
:data:`MAX_NAME_LENGTH` characters. Anything else is refused with one clear error.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

from .errors import DatasetError, SmashgError

MAX_NAME_LENGTH = 128
_SAFE_NAME = re.compile(r"[A-Za-z0-9_+\-][A-Za-z0-9_.+\-]*")
NAME_RULE = (f"use letters, digits, '_', '-', '.', '+' (not starting with '.'), "
             f"at most {MAX_NAME_LENGTH} characters")


def is_safe_name(name: object) -> bool:
    """True if ``name`` may be used as one file or folder name (see the module docstring)."""
    return (isinstance(name, str) and 0 < len(name) <= MAX_NAME_LENGTH
            and _SAFE_NAME.fullmatch(name) is not None)


def check_name(name: object, what: str, where: str = "", error: type[SmashgError] = DatasetError) -> str:
    """``name`` if it is safe, else ``error`` naming ``where`` and ``what`` (e.g. 'label', 'clip name')."""
    if is_safe_name(name):
        return name
    prefix = f"{where}: " if where else ""
    raise error(f"{prefix}invalid {what} {name!r} (it becomes a file or folder name; {NAME_RULE})")


def resolve_inside(path: str | os.PathLike, root: str | os.PathLike, what: str,
                   error: type[SmashgError] = DatasetError) -> Path:
    """``path`` resolved (symlinks followed); ``error`` unless it lies inside ``root`` (also resolved)."""
    base = Path(root).resolve()
    target = Path(path).resolve()
    if target == base or not target.is_relative_to(base):
        raise error(f"{what} points outside {root}: {path}")
    return target
