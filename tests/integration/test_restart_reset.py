"""Issue 12, fault tests: a node crashing in a running system with the restart policy.

``lfd launch`` (``on_failure = "restart"``) runs a slave and an interpolator in teleop mode;
this test's session streams master poses on circles. The interpolator is SIGKILLed mid-motion:
the slave's watchdog faults and both tips rest; the launcher restarts the interpolator, whose
setpoints reach the slave again, but the slave does not move (FAULT, tips at rest, setpoints
counted ``setpoints_ignored``) until an explicit ``reset`` SessionEvent, after which it
follows the master again.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from node_procs import Bus, wait_until
from teleop_procs import MasterStreamer, wait_for
from test_launch import Proc, node_pids, summary, write_config
from test_launch import launches as launches  # the fixture
from test_teleop_chain import (
    REST_SETTLE_S,
    WATCHDOG_S,
    Observed,
    assert_at_rest,
    circles,
    positions,
)

from runtime.bus.keys import Keys
from runtime.bus.messages import ARMS, SessionEvent, Stats, encode

pytestmark = pytest.mark.timeout(90)

HELD_S = 1.0
"""How long (s) the slave is watched, in FAULT with the restarted interpolator streaming,
before the reset."""
RESUME_GAP = 5e-4
"""The first setpoint the slave applies after the reset is this close (m) to its rest: one
interpolator tick at the velocity limit (0.25 m/s per axis) is 0.43 mm at most."""
FOLLOW_MOVE = 1e-3
"""After the reset the right tip moves by more than this (m) along the master's circle."""


def _states_after(seen: Observed, arm: str, t_s: float) -> list:
    return [s for s in list(seen.states[arm]) if s.stamp_ns / 1e9 > t_s]


def test_restarted_interpolator_moves_the_slave_only_after_a_reset(
    tmp_path: Path,
    bus: Bus,
    launches: Callable[..., Proc],
) -> None:
    path = write_config(
        tmp_path,
        {
            "slave": {"kind": "slave", "publish_every": 1, "spin_us": 0, "watchdog_s": WATCHDOG_S},
            "interp": {"kind": "interpolator", "mode": "teleop", "spin_us": 0},
        },
        launch={"on_failure": "restart", "max_restarts": 1, "restart_delay_s": 0.2},
        zenoh={"connect": [bus.endpoint]},  # this test's session meets the nodes
        name="restart",
    )
    seen = Observed(bus)
    interp_stats = bus.collect(Keys(bus.prefix).stats("interp"), Stats)
    launcher = launches(str(path), "--set", f"system.prefix='{bus.prefix}'")
    launcher.wait_for("all 2 node[(]s[)] alive")
    master = MasterStreamer(bus, circles).start()
    try:

        def moving() -> bool:
            assert not seen.slave_faults, [f"{f.code}: {f.detail}" for f in seen.slave_faults]
            last = list(seen.states["right"])[-20:]
            return len(last) == 20 and np.linalg.norm(np.ptp(positions(last), axis=0)) > 1e-4

        wait_until(moving, 10, "the right tip following the master")
        assert not seen.slave_faults, [f"{f.code}: {f.detail}" for f in seen.slave_faults]
        first_pid = node_pids(tmp_path, ["interp"])["interp"]
        os.kill(first_pid, signal.SIGKILL)
        t_kill = time.monotonic()
        fault = wait_for(
            seen.slave_faults, lambda f: f.code == "watchdog", WATCHDOG_S + 5, "watchdog fault"
        )
        assert fault.stamp_ns / 1e9 > t_kill - 0.05, f"tripped before the kill: {fault.detail}"
        wait_for(seen.slave_op, lambda m: m.state == "FAULT", 5, "operating_state FAULT")
        launcher.wait_for("restarting interp [(]1/1[)]", 10)
        wait_until(
            lambda: node_pids(tmp_path, ["interp"])["interp"] != first_pid, 30, "a new interp"
        )
        wait_until(lambda: launcher.text.count("interp is alive") >= 2, 30, "interp alive again")
        # The restarted interpolator sees the slave in FAULT: it ignores the master's poses
        # (its arms idle, no setpoint) instead of moving on without the slave.
        t_back = time.monotonic()
        wait_until(
            lambda: interp_stats and interp_stats[-1].counters.get("ignored_slave_fault", 0) > 0,
            10,
            "the restarted interpolator ignoring poses while the slave is in FAULT",
        )
        wait_until(lambda: time.monotonic() - t_back > HELD_S, HELD_S + 5, "the held time")
        # ...but the slave stayed in FAULT, both tips at rest, every setpoint ignored.
        t_rest = fault.stamp_ns / 1e9 + REST_SETTLE_S
        for arm in ARMS:
            held = [
                s for s in _states_after(seen, arm, t_rest) if s.stamp_ns / 1e9 < time.monotonic()
            ]
            assert held and all(s.operating_state == "FAULT" for s in held), arm
            assert_at_rest(held, f"{arm} in FAULT with the restarted interpolator")
        assert not any(m.state == "ENABLED" for m in seen.slave_op if m.stamp_ns > fault.stamp_ns)
        # The explicit reset: the slave follows again.
        t_reset = time.monotonic()
        reset = bus.publisher(Keys(bus.prefix).session_event())
        reset.put(encode(SessionEvent(event="reset", detail="test").stamped(0)))
        enabled = wait_for(
            seen.slave_op,
            lambda m: m.state == "ENABLED" and m.stamp_ns / 1e9 > t_reset,
            5,
            "ENABLED after the reset",
        )
        t_enabled = enabled.stamp_ns / 1e9  # a loaded VM's slave may take its reset late

        def moved() -> bool:
            after = _states_after(seen, "right", t_reset)
            return len(after) > 10 and float(np.ptp(positions(after), axis=0).max()) > FOLLOW_MOVE

        wait_until(moved, 5, "the right tip following the master after the reset")
        not_enabled = [
            (round(s.stamp_ns / 1e9 - t_enabled, 4), s.operating_state)
            for s in _states_after(seen, "right", t_enabled + 0.001)
            if s.operating_state != "ENABLED"
        ]
        assert not not_enabled, f"states after ENABLED (s after it, state): {not_enabled[:10]}"
        # It resumes from where the slave rests, not from where the master went meanwhile.
        for arm in ARMS:
            states = _states_after(seen, arm, t_reset)
            rest = np.asarray(states[0].position)  # measured at the reset, in FAULT
            held = np.asarray(states[0].setpoint_position)
            first = next(  # the first new setpoint the slave applied
                (
                    s
                    for s in states
                    if s.operating_state == "ENABLED"
                    and not np.allclose(s.setpoint_position, held, atol=1e-9)
                ),
                None,
            )
            assert first is not None, arm
            gap = float(np.linalg.norm(np.asarray(first.setpoint_position) - rest))
            print(f"{arm}: first setpoint after the reset {gap * 1e3:.3f} mm from the rest")
            assert gap < RESUME_GAP, f"{arm}: the slave jumped {gap * 1e3:.1f} mm after the reset"
    finally:
        master.stop()
    launcher.signal(signal.SIGINT)
    assert launcher.wait() == 0, launcher.text
    result = summary(tmp_path)
    assert result["by_name"]["interp"]["restarts"] == 1
    assert result["by_name"]["slave"]["restarts"] == 0
