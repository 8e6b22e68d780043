"""Output paths checked before any work: a folder or file that will be written must be
writable now, so that a bad ``--out`` or ``out_dir`` is found by the config check and not
after a whole computation (or by a node that starts, then crashes)."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["output_dir_problem", "output_file_problem"]


def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path("/")


def output_dir_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot be (created and) written as a folder, or None when it can.

    The folder may not exist yet: then its nearest existing ancestor must be a writable
    folder (it will be created there).
    """
    path = Path(path).expanduser().absolute()
    if path.exists():
        if not path.is_dir():
            return f"{path} is a file, not a folder"
        if not os.access(path, os.W_OK | os.X_OK):
            return f"{path}: folder not writable"
        return None
    parent = _nearest_existing(path.parent)
    if not parent.is_dir():
        return f"{path}: cannot create a folder under {parent}, which is a file"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"{path}: cannot create it, {parent} is not writable"
    return None


def output_file_problem(path: str | Path) -> str | None:
    """Why the file ``path`` cannot be written (its folder created if need be), or None."""
    path = Path(path).expanduser().absolute()
    if path.is_dir():
        return f"{path} is a folder, not a file"
    if path.exists():
        return None if os.access(path, os.W_OK) else f"{path}: file not writable"
    return output_dir_problem(path.parent)
