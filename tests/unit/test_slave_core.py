"""Pure parts of the slave node (sim.slave): fault rate limiting, the per-arm watchdog and the
validation of the node's parameters (before any process starts)."""

from __future__ import annotations

import pytest

from runtime.bus.node import build_params
from sim.scene import NOMINAL_LEFT_TIP
from sim.slave import FaultLimiter, SlaveParams, Watchdog

# ------------------------------------------------------------------------- FaultLimiter


def test_fault_reported_on_change_then_at_most_once_per_interval() -> None:
    limiter = FaultLimiter(interval_s=1.0, clear_s=0.1)
    key = ("collision", "right")
    reports = []
    for k in range(2500):  # 2.5 s of a fault at every 1 kHz tick
        n = limiter.offer(key, k * 1e-3)
        if n is not None:
            reports.append((k, n))
    assert reports == [(0, 1), (1000, 1000), (2000, 1000)]


def test_fault_after_a_gap_is_new_and_keys_are_independent() -> None:
    limiter = FaultLimiter(interval_s=1.0, clear_s=0.1)
    assert limiter.offer(("workspace", "right"), 0.0) == 1
    assert limiter.offer(("workspace", "right"), 0.05) is None  # persisting
    assert limiter.offer(("workspace", "left"), 0.05) == 1  # another arm
    assert limiter.offer(("joint_limit", "right"), 0.05) == 1  # another code
    assert limiter.offer(("workspace", "right"), 0.2) == 1  # 150 ms gap: a new episode
    limiter.reset()
    assert limiter.offer(("workspace", "right"), 0.21) == 1


def test_fault_limiter_rejects_bad_intervals() -> None:
    with pytest.raises(ValueError, match="interval_s"):
        FaultLimiter(interval_s=0.0)


# ------------------------------------------------------------------------- Watchdog


def test_watchdog_watches_only_armed_arms() -> None:
    dog = Watchdog(0.05)
    assert dog.expired(100.0) is None  # nothing armed: never expires before the first setpoint
    dog.feed("right", 1.0)
    assert dog.armed == ("right",)
    assert dog.expired(1.049) is None  # within the timeout
    arm, silence = dog.expired(1.051)
    assert arm == "right" and silence == pytest.approx(0.051)
    dog.feed("right", 0.9)  # an older sample never moves the last time back
    assert dog.expired(1.051) is not None
    dog.feed("left", 1.06)
    dog.feed("right", 1.06)
    assert dog.expired(1.1) is None
    assert dog.expired(1.2)[0] in ("right", "left")
    dog.disarm()
    assert dog.armed == () and dog.expired(10.0) is None


def test_watchdog_zero_timeout_is_off() -> None:
    dog = Watchdog(0.0)
    dog.feed("right", 0.0)
    assert dog.armed == () and dog.expired(1e6) is None
    with pytest.raises(ValueError, match="timeout_s"):
        Watchdog(-1.0)


# ------------------------------------------------------------------------- parameters


def test_default_params_and_overrides() -> None:
    params = build_params(SlaveParams, {"rate_hz": 500, "publish_every": 2})
    assert params.rate_hz == 500.0 and params.publish_every == 2 and params.watchdog_s == 0.25


@pytest.mark.parametrize(
    ("mapping", "message"),
    [
        ({"initial_right_tip": [0.3, 0.0, 0.0]}, "initial_right_tip.*outside the workspace"),
        ({"initial_left_tip": [-0.03, 0.0]}, "initial_left_tip"),
        ({"initial_right_tip": NOMINAL_LEFT_TIP.tolist()}, "collide"),
        ({"clearance": 0.2}, "collide"),
        ({"collision_method": "bvh"}, "collision_method"),
        ({"publish_every": 0}, "publish_every"),
        ({"watchdog_s": -0.1}, "watchdog_s"),
        ({"rt_priority": 100}, "rt_priority"),
        ({"rate": 1000}, "unknown parameter"),
    ],
)
def test_bad_params_are_refused_with_the_field_named(mapping: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        build_params(SlaveParams, mapping, "slave.params")
