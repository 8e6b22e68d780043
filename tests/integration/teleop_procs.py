"""Fixtures and helpers shared by the slave and master node tests (built on ``node_procs``).

(the ``bus`` and ``start`` fixtures are in ``conftest.py``)
- :class:`Streamer` (Setpoints at 1 kHz, as the interpolator sends) and
  :class:`MasterStreamer` (MasterPoses at 200 Hz, as a console sends): a thread publishing
  along a path, recording what it sent.

"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from node_procs import Bus, wait_until

from runtime.bus.keys import Keys
from runtime.bus.messages import ARMS, MasterPose, Setpoint, encode
from runtime.control.loop import FixedRateLoop

PathFn = Callable[[float], dict[str, np.ndarray]]
"""Time since the start of the stream (s) -> setpoint position (3,) per arm to send."""


@dataclass(frozen=True)
class Sent:
    """One published message: monotonic send time (s), its ``stamp_ns``, arm, position."""

    t: float
    stamp_ns: int
    arm: str
    position: tuple[float, float, float]


class PathStreamer:
    """Publish one message per arm at ``rate_hz`` along a path from a thread of the test's
    session, recording every message sent. Subclasses choose what they stand in for.

    Parameters
    ----------
    bus : Bus
        Session to publish from.
    path : callable
        ``path(t) -> {arm: position (3,)}``, t in seconds since :meth:`start`; an arm missing
        from the dict gets nothing at that tick. :meth:`set_path` swaps it while running.
    rate_hz : float, optional
        Publication rate (default: the class's ``RATE_HZ``).
    """

    MESSAGE: ClassVar[type[Setpoint] | type[MasterPose]]
    RATE_HZ: ClassVar[float]

    def __init__(self, bus: Bus, path: PathFn, rate_hz: float | None = None) -> None:
        self._pubs = {arm: bus.publisher(self.key(Keys(bus.prefix), arm)) for arm in ARMS}
        self._path = path
        self.rate_hz = self.RATE_HZ if rate_hz is None else rate_hz
        self.sent: list[Sent] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)
        self.t0 = 0.0  # monotonic time (s) of path time 0
        self._lock = threading.Lock()

    @staticmethod
    def key(keys: Keys, arm: str) -> str:  # pragma: no cover - overridden
        raise NotImplementedError

    def start(self) -> PathStreamer:
        """Start streaming."""
        self.t0 = time.monotonic()
        self._thread.start()
        return self

    def set_path(self, path: PathFn) -> None:
        """Follow ``path`` from the next tick on (its time keeps counting from :meth:`start`)."""
        with self._lock:
            self._path = path

    def stop(self) -> float:
        """Stop streaming (idempotent); return the monotonic time of the last message (s)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        assert not self._thread.is_alive(), f"{type(self).__name__} thread did not stop"
        return self.sent[-1].t if self.sent else float("nan")

    def last(self, arm: str) -> Sent | None:
        """The last message sent for ``arm``."""
        for s in reversed(self.sent):
            if s.arm == arm:
                return s
        return None

    def _run(self) -> None:
        loop = FixedRateLoop(self.rate_hz, name=type(self).__name__)
        for seq, _tick in enumerate(loop.ticks(self._stop)):
            with self._lock:
                targets = self._path(time.monotonic() - self.t0)
            for arm, pos in targets.items():
                position = tuple(float(x) for x in pos)
                msg = self.MESSAGE(arm=arm, position=position).stamped(seq)
                self._pubs[arm].put(encode(msg))
                self.sent.append(Sent(time.monotonic(), msg.stamp_ns, arm, position))


class Streamer(PathStreamer):
    """Setpoints on ``slave/{arm}/servo_cp`` at 1 kHz: what the interpolator sends."""

    MESSAGE = Setpoint
    RATE_HZ = 1000.0

    @staticmethod
    def key(keys: Keys, arm: str) -> str:
        return keys.slave_servo_cp(arm)


class MasterStreamer(PathStreamer):
    """MasterPoses on ``master/{arm}/measured_cp`` at 200 Hz: what a console sends."""

    MESSAGE = MasterPose
    RATE_HZ = 200.0

    @staticmethod
    def key(keys: Keys, arm: str) -> str:
        return keys.master_measured_cp(arm)


def wait_for(items: list, pred: Callable[[object], bool], timeout: float, what: str) -> object:
    """The first item of the (growing) list ``items`` matching ``pred``, waiting up to timeout."""

    def found() -> object:
        for item in list(items):
            if pred(item):
                return item
        return None

    return wait_until(found, timeout, what)


STALL_GAP_S = 0.005
"""A gap longer than this, and than 3 periods of its stream, between two consecutive slave
states or master poses is a stall of the machine (the VM's own, or load): what follows is
catch-up, not tracking."""
RECOVERY_S = 0.1
"""States this soon after a stall are left out of the 95th percentile (counted instead)."""


def after_stalls(t: np.ndarray, *others: np.ndarray) -> np.ndarray:
    """Which of the stamps ``t`` (s) fall within RECOVERY_S after a stall (a gap longer than
    STALL_GAP_S and 3 periods) of ``t`` or of any of the ``others`` streams, shape (len(t),)."""
    ends = []
    for seq in (t, *others):
        if seq.size > 1:
            gaps = np.diff(seq)
            ends.append(seq[1:][gaps > max(STALL_GAP_S, 3.0 * float(np.median(gaps)))])
    stall_ends = np.concatenate(ends) if ends else np.empty(0)
    if stall_ends.size == 0:
        return np.zeros(t.shape, dtype=bool)
    since = t[:, None] - stall_ends[None, :]
    return ((since >= 0.0) & (since < RECOVERY_S)).any(axis=1)
