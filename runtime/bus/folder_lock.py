"""One owner per folder: an exclusive ``flock`` on a file inside it, naming its holder.

A launch holds :data:`LAUNCH_LOCK` in its output folder and a recorder :data:`RECORDER_LOCK`
in its recordings folder for as long as they run; a second one is refused with
:class:`FolderBusy`, whose message names the holder (pid, host, command, since when) that
the lock file holds as JSON. The lock is the kernel's (``fcntl.flock``): it goes with the
process, so a crashed holder leaves nothing to clean up (the stale file is simply taken).
"""

from __future__ import annotations

import fcntl
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import IO, Any

LAUNCH_LOCK = ".lfd-launch.lock"
RECORDER_LOCK = ".lfd-recorder.lock"


class FolderBusy(RuntimeError):
    """The folder is held by another process (the message names it)."""


class FolderLock:
    """Hold ``folder/name`` exclusively until :meth:`release` (or the process ends).

    Raises
    ------
    FolderBusy
        If another process holds it.
    OSError
        If the folder or the lock file cannot be created.
    """

    def __init__(self, folder: str | Path, name: str = LAUNCH_LOCK, what: str = "") -> None:
        self.folder = Path(folder)
        self.path = self.folder / name
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        self._file: IO[str] | None = os.fdopen(fd, "r+", encoding="utf-8")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(self._file)
            self._file.close()
            self._file = None
            raise FolderBusy(f"{self.folder} is in use by {describe_holder(holder)}") from None
        self._file.seek(0)
        self._file.truncate()
        json.dump(holder_info(what), self._file)
        self._file.flush()

    def release(self) -> None:
        """Give the folder up (idempotent); the lock file stays, unlocked."""
        if self._file is not None:
            fcntl.flock(self._file.fileno(), fcntl.LOCK_UN)
            self._file.close()
            self._file = None

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def holder_info(what: str = "") -> dict[str, Any]:
    """Who holds a lock: ``pid``, ``host``, ``command``, ``what``, ``since`` (UTC)."""
    return {
        "pid": os.getpid(),
        "host": platform.node(),
        "command": " ".join(sys.orig_argv)[:500],
        "what": what,
        "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def _read_holder(f: IO[str]) -> dict[str, Any]:
    try:
        f.seek(0)
        data = json.loads(f.read(4096) or "{}")
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def describe_holder(holder: dict[str, Any]) -> str:
    """``pid 123 on host h (lfd launch x.toml, since ...)`` from :func:`holder_info`."""
    if not holder:
        return "another process (no holder information)"
    what = f"{holder.get('what')}: " if holder.get("what") else ""
    return (
        f"{what}pid {holder.get('pid', '?')} on host {holder.get('host', '?')} "
        f"({holder.get('command', '?')}, since {holder.get('since', '?')})"
    )
