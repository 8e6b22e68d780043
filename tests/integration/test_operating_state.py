"""Every node publishes its operating state on change: ENABLED once set up, DISABLED when it
stops (the node base), here on an echo node as a real process."""

from __future__ import annotations

import signal
from collections.abc import Callable

from node_procs import Bus, NodeProcess, wait_until

from runtime.bus.keys import Keys
from runtime.bus.messages import OperatingState


def test_a_node_publishes_enabled_then_disabled(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    states = bus.collect(Keys(bus.prefix).operating_state("echo"), OperatingState)
    proc = start("echo", "echo", {})
    wait_until(lambda: states, 10, "ENABLED")
    proc.signal(signal.SIGTERM)
    assert proc.wait(10) == 0
    wait_until(lambda: len(states) >= 2, 10, "DISABLED")
    assert [(s.state, s.is_busy) for s in states] == [("ENABLED", False), ("DISABLED", False)]
    assert states[0].node == "echo" and "SIGTERM" in states[1].detail
