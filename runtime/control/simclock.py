"""The clock of a launch: the wall clock (``real``) or a simulated one in lock-step (``sim``).

A launch file chooses its clock in one table for the whole launch (``[clock]``)::

    [clock]
    mode = "sim"              # "real" (default: every node on its own wall clock) or "sim"
    realtime_factor = 0.0     # sim only: 0 = as fast as possible, 1 = paced to the wall
                              # clock, r = r times real time (Drake's meaning: only slows down)
    step_s = 0.001            # sim only: simulated time of one tick (s)
    exchange_ticks = 50       # sim only: ticks run between two answers (see the figures below)
    guard_s = 5.0             # sim only: wall-clock wait for an answer before the launch fails
    owner = ""                # sim only: the node that owns the clock (default: the slave)
    clients = []              # sim only: foreign clients that take part (docs/protocol.md)

In sim mode one node owns the clock (the slave, as in PX4's lockstep and CARLA's synchronous
mode); every other node that takes part answers each exchange. The protocol is in
:mod:`runtime.bus.simtime` and docs/protocol.md ("Simulated time").

The exchange size is a trade: every exchange costs a round trip through every participant,
and the messages of one exchange leave together (Zenoh batches them), so larger exchanges
cost less per tick; but a message reaches the others one exchange later. Measured with
``tools/bench_simclock.py`` on the record system (2 cores, 2026-12-23): realtime factor
1.3-1.4 with 5 ticks, 2.0-2.2 with 20, 2.25-2.4 with 50, 2.2 with 100; 50 is the default.

Symbols: tick ``k`` is at simulated time ``k * step_ns``; an exchange is the ticks
``t0 .. t0 + n - 1`` with ``n = exchange_ticks``; a message published in tick ``k`` is seen by
the other nodes in tick ``k + n`` (one exchange later, always), so a run does not depend on
how fast any process is.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta

__all__ = [
    "CLOCK_MODES",
    "ClockSection",
    "ClockSpec",
    "rate_divisor",
]

CLOCK_MODES = ("real", "sim")
HELLO_GUARD_S = 60.0
"""Longest wall-clock wait for every participant to join before tick 0 (node start-up)."""

NodeName = Annotated[str, Meta(pattern=r"^[A-Za-z0-9][A-Za-z0-9_\-]*$(?!\n)")]


class ClockSection(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """``[clock]``: the clock of the whole launch (module docstring).

    Parameters
    ----------
    mode : {"real", "sim"}
        ``real``: every node on the wall clock (hardware, the real-time benchmarks).
        ``sim``: simulated time in lock-step with the clock owner.
    realtime_factor : float
        Sim only: 0 = as fast as possible, r > 0 = at most r times real time.
    step_s : float
        Sim only: simulated time of one tick (s), 1 ms by default.
    exchange_ticks : int
        Sim only: ticks between two answers of the participants.
    guard_s : float
        Sim only: wall-clock time a node waits for an answer (a tick, an acknowledgement, a
        message the manifest names) before the launch fails, naming who did not answer.
    owner : str
        Sim only: the node that owns the clock; empty = the launch's node of a kind that
        owns clocks (the slave).
    clients : tuple of str
        Sim only: names of foreign clients (not nodes of this launch) that take part.
    """

    mode: Literal[CLOCK_MODES] = "real"
    realtime_factor: Annotated[float, Meta(ge=0.0, le=1000.0)] = 0.0
    step_s: Annotated[float, Meta(gt=0.0, le=0.1)] = 0.001
    exchange_ticks: Annotated[int, Meta(ge=1, le=1000)] = 50
    guard_s: Annotated[float, Meta(gt=0.0, le=3600.0)] = 5.0
    owner: str = ""
    clients: tuple[NodeName, ...] = ()

    @property
    def step_ns(self) -> int:
        """The step in nanoseconds."""
        return round(self.step_s * 1e9)


class ClockSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What a node of a sim-clock launch receives in its spec (``"clock"``).

    Parameters
    ----------
    step_ns : int
        Simulated time of one tick (ns); 0: the step of the first Clock (a client).
    exchange_ticks : int
        Ticks per exchange; 0: those of the first Clock (a client).
    realtime_factor : float
        Pacing of the owner (0 = none).
    guard_s : float
        Wall-clock guard of every wait (s).
    owner : str
        The clock owner's node name (empty: a client that does not know it).
    participants : tuple of str
        Every node (and client) that answers each exchange, the owner excluded.
    """

    step_ns: Annotated[int, Meta(ge=0)]
    exchange_ticks: Annotated[int, Meta(ge=0, le=1000)]
    realtime_factor: Annotated[float, Meta(ge=0.0)]
    guard_s: Annotated[float, Meta(gt=0.0)]
    owner: str
    participants: tuple[NodeName, ...] = ()


def rate_divisor(rate_hz: float, step_ns: int) -> int | None:
    """Ticks per period of a loop at ``rate_hz`` on a clock of ``step_ns``, or None when the
    period is not a whole number of ticks (e.g. 300 Hz on a 1 ms step)."""
    ticks = 1e9 / (rate_hz * step_ns)
    n = round(ticks)
    if n < 1 or abs(ticks - n) > 1e-6 * n:
        return None
    return n
