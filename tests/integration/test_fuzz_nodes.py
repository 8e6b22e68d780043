"""Fuzz every key the interpolator and the slave subscribe to, through real processes.

Hostile payloads (``tests/hostile.py``: random bytes, truncated msgpack, deep nesting, huge
declared lengths, wrong types, NaN and infinity, wrong lengths, wrong arm, wrong kind) are
published on each key; the expected verdict of each payload comes from the protocol's own
decoder (:meth:`runtime.bus.keys.Keys.decode`). Then: no node died, every rejection is
counted (per key: rejected = the invalid payloads sent, and every valid one received),
resident memory stayed bounded and both 1 kHz loops kept ticking (at least half the rate they
had just before: the machine is shared, the speed itself is a benchmark's business). Default
run: 300 payloads per key; ``-m slow``: 100 000 per key.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh
from hostile import hostile_payloads, valid_example
from node_procs import Bus, NodeProcess, wait_until

from runtime.bus.keys import Keys
from runtime.bus.messages import (
    EmergencyStop,
    MasterPose,
    Message,
    MessageError,
    SessionEvent,
    Setpoint,
    Stats,
    TrajectoryMsg,
)

pytestmark = pytest.mark.timeout(600)
MAX_RSS_GROWTH_MB = 64
PUBLISH_HZ = 2000.0  # hostile payloads per second over all keys (a flood at twice the loop rate)
MIN_RATE_FRACTION = 0.5  # of the rate just before (the machine is shared: no absolute aim)


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


def _targets(keys: Keys) -> dict[str, tuple[type[Message], tuple[str, ...]]]:
    """key -> (message type, the nodes subscribed to it)."""
    return {
        keys.master_measured_cp("right"): (MasterPose, ("interp",)),
        keys.master_measured_cp("left"): (MasterPose, ("interp",)),
        keys.interpolator_move_cp(): (TrajectoryMsg, ("interp",)),
        keys.estop(): (EmergencyStop, ("interp",)),
        keys.session_event(): (SessionEvent, ("interp", "slave")),
        keys.slave_servo_cp("right"): (Setpoint, ("slave",)),
        keys.slave_servo_cp("left"): (Setpoint, ("slave",)),
    }


def _counted(stats: list[Stats], key: str) -> tuple[int, int]:
    """(rejected, received) on ``key`` in the newest Stats."""
    if not stats:
        return 0, 0
    c = stats[-1].counters
    rejected = sum(n for k, n in c.items() if k.startswith("rejected.") and k.endswith(f"[{key}]"))
    return rejected, c.get(f"received[{key}]", 0)


def _fuzz(bus: Bus, start: Callable[..., NodeProcess], per_key: int) -> None:
    keys = Keys(bus.prefix)
    stats = {n: bus.collect(keys.stats(n), Stats) for n in ("interp", "slave")}
    procs = {
        "interp": start("interp", "interpolator", {}, heartbeat_hz=5.0),
        "slave": start("slave", "slave", {"spin_us": 0}, heartbeat_hz=5.0),
    }
    wait_until(lambda: all(len(s) >= 2 for s in stats.values()), 20, "Stats of both nodes")
    rss0 = {n: _rss_mb(p.proc.pid) for n, p in procs.items()}
    before = {n: (s[-1].ticks, time.monotonic()) for n, s in stats.items()}
    time.sleep(1.0)  # the baseline: each loop's rate without fuzzing
    ticks0 = {n: (s[-1].ticks, time.monotonic()) for n, s in stats.items()}
    baseline = {n: (ticks0[n][0] - b[0]) / (ticks0[n][1] - b[1]) for n, b in before.items()}
    expected: dict[str, int] = {}
    for seed, (key, (msg_type, _)) in enumerate(_targets(keys).items()):
        arm = "left" if "/left/" in key else "right"
        pub = bus.session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.BLOCK, express=False
        )
        rejected = 0
        next_t = time.monotonic()
        for _, payload in hostile_payloads(valid_example(msg_type, arm), per_key, seed):
            try:
                keys.decode(key, payload, msg_type)
            except MessageError:
                rejected += 1
            next_t += 1.0 / PUBLISH_HZ
            time.sleep(max(0.0, next_t - time.monotonic()))
            pub.put(payload)
        expected[key] = rejected
        pub.undeclare()

    def all_counted() -> bool:  # received >=: the interpolator publishes servo_cp too
        return all(
            _counted(stats[node], key)[0] == expected[key]
            and _counted(stats[node], key)[1] >= per_key - expected[key]
            for key, (_, nodes) in _targets(keys).items()
            for node in nodes
        )

    try:
        wait_until(all_counted, 60 + per_key / 200, "every payload counted by every node")
    except AssertionError:
        seen = {
            (node, key): (_counted(stats[node], key), expected[key])
            for key, (_, nodes) in _targets(keys).items()
            for node in nodes
        }
        raise AssertionError(f"(rejected, received) vs expected rejections: {seen}") from None
    for name, proc in procs.items():
        assert proc.proc.poll() is None and bus.is_alive(name), f"{name} died:\n{proc.log()}"
        growth = _rss_mb(proc.proc.pid) - rss0[name]
        assert growth < MAX_RSS_GROWTH_MB, f"{name}: resident memory grew by {growth:.0f} MB"
        n0, t0 = ticks0[name]
        newest = stats[name][-1]
        rate = (newest.ticks - n0) / (time.monotonic() - t0)
        assert rate > MIN_RATE_FRACTION * baseline[name], (
            f"{name}: {rate:.0f} Hz while fuzzed, {baseline[name]:.0f} Hz before"
        )
    assert sum(expected.values()) > 0.9 * per_key * len(expected)  # nearly all are invalid


def test_fuzzed_inputs_are_counted_and_no_node_dies(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    _fuzz(bus, start, per_key=300)


@pytest.mark.slow
def test_fuzzed_inputs_100k_per_key(bus: Bus, start: Callable[..., NodeProcess]) -> None:
    _fuzz(bus, start, per_key=100_000)
