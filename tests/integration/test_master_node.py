"""The master emulator as a real process on loopback, against a test-side emulated slave (its
measured tips are the last poses received) and against the real slave node: a short session of
two demonstrations (events with the initial conditions, poses at about rate_hz, exit 0 after
session_end), a placement timeout (fault, exit 1), and an interruption mid-demonstration
(demo_abort and session_end, exit 0)."""

from __future__ import annotations

import json
import signal
import threading
from collections.abc import Callable, Iterator

import numpy as np
import pytest
import zenoh
from node_procs import Bus, NodeProcess, wait_until
from teleop_procs import wait_for

from runtime.bus.keys import Keys
from runtime.bus.messages import (
    ARMS,
    FaultEvent,
    MasterPose,
    SessionEvent,
    Setpoint,
    SlaveState,
    decode,
    encode,
)
from runtime.control.loop import FixedRateLoop
from sim.emulator import demo_schedule
from sim.scene import NOMINAL_LEFT_TIP, NOMINAL_RIGHT_TIP

pytestmark = pytest.mark.timeout(120)

TASK = "touch_and_return"
SHORT = {
    "task": TASK,
    "n_demos": 2,
    "seed": 4,
    "speed": 8.0,  # 3-5 s scripts played in about 0.5 s
    "placement_s": 0.2,
    "pause_s": 0.1,
    "start_delay_s": 0.3,
    "placement_timeout_s": 5.0,
}
RATE_TOLERANCE = 0.25
"""Relative tolerance on the pose rate during a demonstration (loaded machine)."""
EXIT_TIMEOUT_S = 60.0


class FakeSlave:
    """Test-side slave: publishes SlaveState at 200 Hz with each arm's last master pose.

    With ``follow=False`` the tips stay where they started (a slave that never arrives).
    """

    def __init__(self, bus: Bus, follow: bool = True) -> None:
        keys = Keys(bus.prefix)
        self.tips = {"right": tuple(NOMINAL_RIGHT_TIP), "left": tuple(NOMINAL_LEFT_TIP)}
        self.follow = follow
        self._pubs = {arm: bus.publisher(keys.slave_measured_cp(arm)) for arm in ARMS}
        self._subs = [
            bus.session.declare_subscriber(keys.master_measured_cp(arm), self._on_pose)
            for arm in ARMS
        ]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on_pose(self, sample: zenoh.Sample) -> None:
        pose = decode(sample.payload.to_bytes(), MasterPose)
        if self.follow:
            self.tips[pose.arm] = pose.position

    def _run(self) -> None:
        for seq, _tick in enumerate(FixedRateLoop(200.0, spin_us=0).ticks(self._stop)):
            for arm, pub in self._pubs.items():
                tip = self.tips[arm]
                msg = SlaveState(
                    arm=arm, position=tip, joint_positions=(0.0, 0.0, 0.1), setpoint_position=tip
                )
                pub.put(encode(msg.stamped(seq)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for sub in self._subs:
            sub.undeclare()


@pytest.fixture
def fake_slave(bus: Bus) -> Iterator[Callable[..., FakeSlave]]:
    made: list[FakeSlave] = []

    def make(follow: bool = True) -> FakeSlave:
        made.append(FakeSlave(bus, follow))
        return made[-1]

    try:
        yield make
    finally:
        for slave in made:
            slave.close()


def _observe(bus: Bus) -> tuple[list[SessionEvent], list[MasterPose], list[FaultEvent]]:
    keys = Keys(bus.prefix)
    return (
        bus.collect(keys.session_event(), SessionEvent),
        bus.collect(keys.master_measured_cp("right"), MasterPose),
        bus.collect(keys.fault("master"), FaultEvent),
    )


def test_session_of_two_demos_then_exit_0(
    bus: Bus, start: Callable[..., NodeProcess], fake_slave: Callable[..., FakeSlave]
) -> None:
    events, poses, faults = _observe(bus)
    fake_slave()
    master = start("master", "master", SHORT)
    assert master.wait(EXIT_TIMEOUT_S) == 0, master.log()
    wait_until(lambda: not bus.is_alive("master"), 5, "the master's token withdrawn")

    names = [(e.event, e.demo_index) for e in events]
    assert names == [
        ("session_start", None),
        ("demo_start", 0),
        ("demo_end", 0),
        ("demo_start", 1),
        ("demo_end", 1),
        ("session_end", None),
    ]
    assert not faults
    plans = demo_schedule(TASK, 2, seed=4)
    for k, plan in enumerate(plans):
        begin, end = events[1 + 2 * k], events[2 + 2 * k]
        assert begin.task == TASK and begin.initial_condition == tuple(plan.initial_condition)
        facts = json.loads(begin.detail)
        assert facts["arms"] == ["right"] and facts["duration_s"] == plan.script.duration
        assert facts["speed"] == 8.0 and facts["right_start"] == plan.script.right_start.tolist()
        during = [p for p in poses if begin.stamp_ns <= p.stamp_ns <= end.stamp_ns]
        played_s = (end.stamp_ns - begin.stamp_ns) / 1e9
        assert played_s == pytest.approx(plan.script.duration / 8.0, abs=0.1)
        rate = len(during) / played_s
        assert rate == pytest.approx(200.0, rel=RATE_TOLERANCE), f"{rate:.0f} Hz"
        np.testing.assert_allclose(during[0].position, plan.script.right_start, atol=1e-9)
        end_tip = plan.script.sample(plan.script.duration)[0]
        np.testing.assert_allclose(during[-1].position, end_tip, atol=1e-9)
    log = master.log()
    assert "demo 1/2 started" in log and "demo 2/2 done" in log and "session complete" in log


def test_placement_timeout_is_a_fault_and_exit_1(
    bus: Bus, start: Callable[..., NodeProcess], fake_slave: Callable[..., FakeSlave]
) -> None:
    events, _poses, faults = _observe(bus)
    fake_slave(follow=False)
    master = start("master", "master", {**SHORT, "placement_timeout_s": 0.5})
    assert master.wait(EXIT_TIMEOUT_S) == 1
    assert [f.code for f in faults] == ["placement_timeout"]
    assert faults[0].severity == "fatal" and "demo 0" in faults[0].detail
    assert [e.event for e in events] == ["session_start", "session_end"]
    assert events[-1].detail.startswith("aborted: placement_timeout")


def test_interrupted_demo_is_aborted_and_the_session_closed(
    bus: Bus, start: Callable[..., NodeProcess], fake_slave: Callable[..., FakeSlave]
) -> None:
    events, _poses, _faults = _observe(bus)
    fake_slave()
    master = start("master", "master", {**SHORT, "speed": 1.0})
    wait_for(events, lambda e: e.event == "demo_start", 30, "demo_start")
    master.signal(signal.SIGINT)
    assert master.wait(EXIT_TIMEOUT_S) == 0
    assert [e.event for e in events] == ["session_start", "demo_start", "demo_abort", "session_end"]
    assert events[2].demo_index == 0 and "SIGINT" in events[2].detail


def test_master_places_the_real_slave_before_each_demo(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    """Master -> (test-side zero-order hold at 1 kHz, standing in for the interpolator) ->
    slave node; the master waits on the slave's measured tips."""
    keys = Keys(bus.prefix)
    events, _poses, faults = _observe(bus)
    states = bus.collect(keys.slave_measured_cp("right"), SlaveState)
    start("slave", "slave", {"watchdog_s": 0.5})
    latest: dict[str, MasterPose] = {}
    subs = [
        bus.session.declare_subscriber(
            keys.master_measured_cp(arm),
            lambda s: latest.__setitem__((p := decode(s.payload.to_bytes(), MasterPose)).arm, p),
        )
        for arm in ARMS
    ]
    pubs = {arm: bus.publisher(keys.slave_servo_cp(arm)) for arm in ARMS}
    stop = threading.Event()

    def hold() -> None:
        for seq, _tick in enumerate(FixedRateLoop(1000.0).ticks(stop)):
            for arm, pose in list(latest.items()):
                sp = Setpoint(arm=arm, position=pose.position, source="teleop")
                pubs[arm].put(encode(sp.stamped(seq)))

    thread = threading.Thread(target=hold, daemon=True)
    thread.start()
    try:
        params = {**SHORT, "n_demos": 1, "placement_tolerance": 0.0005}
        master = start("master", "master", params)
        assert master.wait(EXIT_TIMEOUT_S) == 0, master.log()
    finally:
        stop.set()
        thread.join(timeout=5)
        for sub in subs:
            sub.undeclare()
    assert not faults
    assert [e.event for e in events] == ["session_start", "demo_start", "demo_end", "session_end"]
    begin = events[1]
    plan = demo_schedule(TASK, 1, seed=4)[0]
    before = [s for s in states if s.stamp_ns <= begin.stamp_ns]
    assert np.linalg.norm(np.subtract(before[-1].position, plan.script.right_start)) <= 0.0005
