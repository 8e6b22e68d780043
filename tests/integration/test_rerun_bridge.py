"""The Rerun bridge node as a real process on loopback: a short bus stream (1 kHz measured
states, 200 Hz master poses, events, a fault, a plan, a trajectory) lands in its .rrd file
under the documented entity paths, decimated, read back with Rerun's own ``rerun rrd print``;
a malformed payload is counted and survived; SIGTERM closes the file cleanly (exit 0)."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zenoh
from node_procs import Bus, NodeProcess, wait_until

from runtime.bus.keys import Keys
from runtime.bus.messages import (
    FaultEvent,
    MasterPose,
    PlanReply,
    SessionEvent,
    SlaveState,
    Stats,
    TrajectoryMsg,
    encode,
)
from runtime.nodes.rerun_sink import rrd_rows

pytestmark = pytest.mark.timeout(120)

RIGHT_PORT = (0.16, 0.0, 0.03)


def _pub(bus: Bus, key: str) -> zenoh.Publisher:
    return bus.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)


def _slave(i: int) -> bytes:
    tip = (0.04 + 0.01 * np.sin(i / 50), 0.0, 0.02)
    d = float(np.linalg.norm(np.subtract(tip, RIGHT_PORT)))
    msg = SlaveState(
        arm="right", position=tip, joint_positions=(0.0, 0.0, d), setpoint_position=tip
    )
    return encode(msg.stamped(i))


def test_bus_stream_lands_in_the_rrd_under_the_documented_paths(
    tmp_path: Path, bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    keys = Keys(bus.prefix)
    node = start(
        "viz",
        "rerun",
        {"max_rate_hz": 50, "flush_interval_s": 0.1, "right_port": list(RIGHT_PORT)},
    )
    stats = bus.collect(keys.stats("viz"), Stats)
    slave = _pub(bus, keys.slave_measured_cp("right"))
    master = _pub(bus, keys.master_measured_cp("left"))
    events = _pub(bus, keys.session_event())
    fault = _pub(bus, keys.fault("slave"))
    plans = _pub(bus, f"{bus.prefix}/planner/plans")
    move = _pub(bus, keys.interpolator_move_cp())

    events.put(encode(SessionEvent(event="demo_start", task="touch_and_return", demo_index=0)))
    t_start = time.monotonic()
    for i in range(1000):  # about 1 s of a 1 kHz stream
        slave.put(_slave(i))
        if i % 5 == 0:
            master.put(encode(MasterPose(arm="left", position=(-0.03, 0.0, -0.01)).stamped(i)))
        time.sleep(max(0.0, t_start + (i + 1) * 1e-3 - time.monotonic()))
    duration = time.monotonic() - t_start
    slave.put(b"\xc1 not msgpack")  # the newest sample of its key: decoded, counted, survived
    fault.put(encode(FaultEvent(node="slave", code="collision", arm="right", detail="test")))
    traj = TrajectoryMsg(
        times=np.linspace(0.0, 2.0, 30),
        states=np.zeros((30, 6)),
        arms=("right", "left"),
        planner="nearest",
        diagnostics={"plan_ms": 0.5, "weights[0]": 0.25, "weights[1]": 0.75},
    )
    reply = PlanReply(request_id="r1", ok=True, trajectory=traj, planner="nearest",
                      task="touch_and_return", plan_ms=0.4, weights=(0.0, 1.0, 0.0))  # fmt: skip
    plans.put(encode(reply))
    move.put(encode(traj))
    events.put(encode(SessionEvent(event="demo_end", task="touch_and_return", demo_index=0)))

    def counter(name: str) -> int:
        return stats[-1].counters.get(name, 0) if stats else 0

    wait_until(lambda: counter("rerun.decoded") >= 20 + 6, 20, "the bridge to decode the stream")
    wait_until(lambda: counter("rejected.not_msgpack") == 1, 10, "the malformed payload counted")
    node.signal(signal.SIGTERM)
    assert node.wait(30) == 0, node.log()

    rows = rrd_rows(tmp_path / "rerun" / "bus.rrd")
    measured = rows["/slave/right/measured_cp"]["Points3D:positions"]
    # decimated to 50 rows/s: about 50 for one second, never the 1000 published
    assert 15 <= measured <= 55 * duration + 5, (measured, duration)
    assert rows["/slave/right/measured_cp/shaft"]["LineStrips3D:strips"] == measured
    assert rows["/slave/right/measured_cp/tracking_error_mm"]["Scalars:scalars"] == measured
    assert 5 <= rows["/master/left/measured_cp"]["Points3D:positions"] <= 205
    assert rows["/session/event"]["TextLog:text"] == 2
    assert rows["/fault/slave"]["TextLog:text"] == 1
    for arm in ("right", "left"):
        assert rows[f"/planner/plans/{arm}"]["LineStrips3D:strips"] == 1
        assert rows[f"/interpolator/move_cp/{arm}"]["LineStrips3D:strips"] == 1
    assert rows["/planner/plans/diagnostics/weights"]["BarChart:values"] == 1
    assert rows["/planner/plans/diagnostics/plan_ms"]["Scalars:scalars"] == 1
    assert rows["/planner/plans/log"]["TextLog:text"] == 1
    assert rows["/planner/plans/weights"]["BarChart:values"] == 1  # the reply's kernel weights
    assert rows["/planner/plans/plan_ms"]["Scalars:scalars"] == 1
    assert rows["/scene/ports/right"]["Points3D:positions"] == 1
    assert rows["/stats/viz/counters/rerun.decoded"]["Scalars:scalars"] >= 1
