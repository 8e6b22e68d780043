"""Single keys from the terminal while a command runs (``lfd replay``, ``lfd run``)."""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable, Iterator


@contextlib.contextmanager
def single_keys(on_key: Callable[[str], None], name: str = "keys") -> Iterator[None]:
    """Call ``on_key(key)`` for every key typed on stdin, in cbreak mode, while the block runs.

    Does nothing when stdin is not a terminal; the terminal's mode is restored at the end.
    ``on_key`` runs on a daemon thread named ``name``.
    """
    if not sys.stdin.isatty():
        yield
        return
    import select
    import termios
    import tty

    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    done = threading.Event()

    def read_keys() -> None:
        while not done.is_set():
            ready, _, _ = select.select([fd], [], [], 0.1)
            if ready:
                on_key(sys.stdin.read(1))

    tty.setcbreak(fd)
    thread = threading.Thread(target=read_keys, name=name, daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join(timeout=1.0)
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
