"""``lfd estop`` as a user runs it: it finds the running system from the launch's endpoint.json
(or --connect) and publishes the EmergencyStop, or with --reset the reset SessionEvent."""

from __future__ import annotations

import json
from pathlib import Path

from node_procs import Bus, run_lfd, wait_until

from runtime.bus.keys import Keys
from runtime.bus.messages import EmergencyStop, SessionEvent


def test_lfd_estop_reaches_the_system_and_reset_releases(bus: Bus, tmp_path: Path) -> None:
    keys = Keys(bus.prefix)
    stops = bus.collect(keys.estop(), EmergencyStop)
    events = bus.collect(keys.session_event(), SessionEvent)
    (tmp_path / "endpoint.json").write_text(
        json.dumps({"prefix": bus.prefix, "connect": [bus.endpoint]})
    )
    proc = run_lfd("estop", "--launch", str(tmp_path), "--reason", "test", timeout=60)
    assert proc.returncode == 0, proc.stderr
    wait_until(lambda: stops, 5, "the EmergencyStop")
    assert stops[0].source == "lfd-estop" and stops[0].reason == "test"
    proc = run_lfd(
        "estop", "--connect", bus.endpoint, "--prefix", bus.prefix, "--reset", timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    wait_until(lambda: events, 5, "the reset event")
    assert events[0].event == "reset"


def test_lfd_estop_says_when_no_launch_is_running(tmp_path: Path) -> None:
    proc = run_lfd("estop", "--launch", str(tmp_path), timeout=60)
    assert proc.returncode == 2
    assert "endpoint.json: not found (is the launch running?)" in proc.stderr
