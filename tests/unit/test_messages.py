"""Tests of runtime.bus.messages: wire layout, every decode error reason, construction checks and
the RejectCounter."""

from __future__ import annotations

import logging
import math
import re
import threading
from pathlib import Path

import msgpack
import numpy as np
import pytest

from runtime.bus.messages import (
    REASONS,
    SCHEMA_VERSION,
    SMALL_MAX_BYTES,
    Ack,
    Clock,
    ClockAck,
    EmergencyStop,
    FaultEvent,
    Heartbeat,
    MasterPose,
    Message,
    MessageError,
    OperatingState,
    PlannerSelect,
    PlannerStatus,
    PlanReply,
    PlanRequest,
    RejectCounter,
    ReplayControl,
    SessionEvent,
    Setpoint,
    SlaveState,
    Stats,
    TrajectoryMsg,
    decode,
    encode,
    message_types,
)
from runtime.planning import Trajectory


def _traj(n: int = 4, arms: tuple[str, ...] = ("right", "left")) -> TrajectoryMsg:
    times = np.linspace(0.0, 1.5, n)
    states = np.arange(n * 3 * len(arms), dtype=float).reshape(n, -1) / 100.0
    return TrajectoryMsg(
        seq=5,
        stamp_ns=77,
        times=times,
        states=states,
        arms=arms,
        planner="dtw_lwr",
        diagnostics={"plan_ms": 3.5},
    )


EXAMPLES: list[Message] = [
    MasterPose(seq=1, stamp_ns=10, arm="right", position=(0.1, 0.2, 0.3), clutch=True, grip=0.4),
    Setpoint(
        seq=2,
        stamp_ns=20,
        arm="left",
        position=(0.0, -0.01, 0.05),
        velocity=(0.1, 0.0, 0.0),
        acceleration=(1.0, 2.0, 3.0),
        source="trajectory",
    ),
    SlaveState(
        seq=3,
        stamp_ns=30,
        arm="right",
        position=(0.01, 0.02, 0.03),
        joint_positions=(0.1, -0.2, 0.08),
        joint_velocities=(0.0, 0.0, 0.01),
        setpoint_position=(0.01, 0.02, 0.031),
        operating_state="ENABLED",
    ),
    SessionEvent(
        seq=4,
        stamp_ns=40,
        event="demo_start",
        task="looping_two_arms",
        demo_index=2,
        initial_condition=(0.03, 0.0, -0.01),
    ),
    PlanRequest(seq=5, stamp_ns=50, request_id="r1", initial_condition=(0.1, 0.2), n_steps=50),
    PlanReply(seq=6, stamp_ns=60, request_id="r1", ok=True, trajectory=_traj()),
    PlanReply(seq=7, stamp_ns=70, request_id="r2", ok=False, error="not fitted"),
    _traj(),
    PlannerSelect(
        seq=8,
        stamp_ns=80,
        request_id="s1",
        planner="nearest",
        params={"k": 3, "d": 0.02, "norm": "l2", "flag": True},
    ),
    Ack(seq=9, stamp_ns=90, request_id="s1", ok=False, error="unknown planner"),
    Stats(seq=10, stamp_ns=100, node="interp", rate_hz=1000.0, ticks=5, counters={"rx": 3}),
    FaultEvent(seq=11, stamp_ns=110, node="slave", code="collision", arm="left", detail="x"),
    OperatingState(seq=12, stamp_ns=120, node="slave", state="FAULT", detail="collision"),
    Heartbeat(seq=13, stamp_ns=130, node="planner", uptime_s=12.5, state="ENABLED"),
    EmergencyStop(seq=14, stamp_ns=140, source="lfd-estop", reason="key e"),
    PlannerStatus(
        seq=14,
        stamp_ns=140,
        node="planner",
        planner="dtw_lwr",
        params={"d": None, "n_steps": 200},
        tasks=("touch_and_return",),
        sources=("generated:sim",),
        n_demos=(9,),
        min_demo_duration_s=(2.96,),
        coverage_radius=(0.024,),
    ),
    ReplayControl(seq=15, stamp_ns=150, command="step", count=3),
    Clock(
        seq=16,
        stamp_ns=5_000_000,
        tick=5,
        n_ticks=5,
        step_ns=1_000_000,
        manifest=[("lfd/slave/right/servo_cp", 4)],
    ),
    ClockAck(
        seq=17,
        stamp_ns=5_000_000,
        tick=5,
        node="master",
        n_ticks=5,
        published=[("lfd/master/right/measured_cp", 1)],
    ),
]


def _wire(msg: Message, **changes: object) -> bytes:
    """The payload of ``msg`` with some keys replaced (a value of ... deletes the key)."""
    obj = msgpack.unpackb(encode(msg), raw=False)
    for k, v in changes.items():
        if v is ...:
            del obj[k]
        else:
            obj[k] = v
    return msgpack.packb(obj, use_bin_type=True)


POSE = EXAMPLES[0]
HEARTBEAT = next(m for m in EXAMPLES if isinstance(m, Heartbeat))


# -- round trips and layout ------------------------------------------------------------------


def test_every_kind_has_an_example() -> None:
    assert {type(m) for m in EXAMPLES} == set(message_types().values())


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: f"{type(m).__name__}")
def test_round_trip(msg: Message) -> None:
    out = decode(encode(msg), type(msg))
    assert type(out) is type(msg)
    assert out == msg
    assert out.seq == msg.seq and out.stamp_ns == msg.stamp_ns


def test_wire_layout_of_master_pose() -> None:
    obj = msgpack.unpackb(encode(POSE), raw=False)
    assert list(obj)[:4] == ["v", "kind", "seq", "stamp_ns"]
    assert obj == {
        "v": SCHEMA_VERSION,
        "kind": "master_pose",
        "seq": 1,
        "stamp_ns": 10,
        "arm": "right",
        "position": [0.1, 0.2, 0.3],
        "orientation": [0.0, 0.0, 0.0, 1.0],
        "clutch": True,
        "grip": 0.4,
    }


def test_trajectory_arrays_travel_as_float64_le_bin() -> None:
    msg = _traj(n=3)
    obj = msgpack.unpackb(encode(msg), raw=False)
    assert obj["n_dims"] == 6
    assert isinstance(obj["times"], bytes) and len(obj["times"]) == 3 * 8
    assert np.array_equal(np.frombuffer(obj["states"], "<f8").reshape(3, 6), msg.states)


def test_trajectory_accepts_arrays_of_numbers_on_the_wire() -> None:
    msg = _traj(n=3, arms=("left",))
    payload = _wire(msg, times=msg.times.tolist(), states=msg.states.ravel().tolist())
    out = decode(payload, TrajectoryMsg)
    assert out == msg
    assert out.states.shape == (3, 3) and out.arms == ("left",)


def test_trajectory_arrays_are_read_only_copies() -> None:
    times = np.array([0.0, 1.0])
    msg = TrajectoryMsg(times=times, states=np.zeros((2, 3)))
    times[0] = -5.0
    assert msg.times[0] == 0.0
    with pytest.raises(ValueError):
        msg.states[0, 0] = 1.0
    with pytest.raises(ValueError):
        decode(encode(msg)).times[0] = 1.0


def test_trajectory_to_and_from_planning_trajectory() -> None:
    traj = Trajectory(
        times=np.array([0.0, 0.5, 1.0]),
        states=np.ones((3, 3)),
        diagnostics={"plan_ms": 2.0, "weights": np.ones(4), "n_in_kernel": 4, "name": "x"},
    )
    msg = TrajectoryMsg.from_trajectory(traj, ("right",), planner="nearest", seq=3)
    assert msg.diagnostics == {"plan_ms": 2.0, "n_in_kernel": 4.0}
    back = decode(encode(msg), TrajectoryMsg).to_trajectory()
    assert np.array_equal(back.states, traj.states) and np.array_equal(back.times, traj.times)


def test_integers_are_read_as_floats_and_unknown_fields_ignored() -> None:
    out = decode(_wire(POSE, position=[1, 2, 3], grip=0, future_field="x"), MasterPose)
    assert out.position == (1.0, 2.0, 3.0) and type(out.position[0]) is float
    assert type(out.grip) is float
    assert not hasattr(out, "future_field")


def test_absent_optional_fields_take_their_defaults() -> None:
    out = decode(_wire(POSE, clutch=..., grip=..., orientation=...), MasterPose)
    assert out.clutch is False and out.grip == 0.0 and out.orientation == (0.0, 0.0, 0.0, 1.0)


def test_expected_may_be_a_kind_string() -> None:
    assert decode(encode(POSE), "master_pose") == POSE
    with pytest.raises(MessageError) as exc:
        decode(encode(POSE), "heartbeat")
    assert exc.value.reason == "wrong_kind"


def test_decode_without_expected_returns_the_payload_kind() -> None:
    assert [type(decode(encode(m))) for m in EXAMPLES] == [type(m) for m in EXAMPLES]


def test_decode_accepts_bytearray_and_memoryview() -> None:
    payload = encode(POSE)
    assert decode(bytearray(payload)) == POSE
    assert decode(memoryview(payload)) == POSE


def test_stamped_copies_with_new_seq_and_stamp() -> None:
    msg = POSE.stamped(42, 1234)
    assert (msg.seq, msg.stamp_ns, msg.position) == (42, 1234, POSE.position)
    assert POSE.seq == 1
    assert POSE.stamped(1).stamp_ns > 10
    with pytest.raises(MessageError):
        POSE.stamped(-1)


def test_messages_are_frozen() -> None:
    with pytest.raises(AttributeError):
        POSE.seq = 3  # type: ignore[misc]


def test_encode_rejects_non_messages() -> None:
    with pytest.raises(TypeError):
        encode({"kind": "master_pose"})  # type: ignore[arg-type]


# -- decode errors: every reason, naming the field ---------------------------------------------


DECODE_ERRORS = [
    ("not_msgpack", b"\xc1", None),
    ("not_msgpack", encode(POSE)[:-3], None),
    ("not_a_map", msgpack.packb([1, 2, 3]), None),
    ("unknown_kind", _wire(POSE, kind="teleport"), "kind"),
    ("wrong_type", _wire(POSE, kind=7), "kind"),
    ("missing_field", _wire(POSE, kind=...), "kind"),
    ("bad_version", _wire(POSE, v=2), "v"),
    ("bad_version", _wire(POSE, v=True), "v"),
    ("missing_field", _wire(POSE, v=...), "v"),
    ("missing_field", _wire(POSE, position=...), "MasterPose.position"),
    ("missing_field", _wire(POSE, seq=...), "MasterPose.seq"),
    ("missing_field", _wire(POSE, stamp_ns=...), "MasterPose.stamp_ns"),
    ("wrong_type", _wire(POSE, grip=True), "MasterPose.grip"),
    ("wrong_type", _wire(POSE, grip="0.1"), "MasterPose.grip"),
    ("wrong_type", _wire(POSE, clutch=1), "MasterPose.clutch"),
    ("wrong_type", _wire(POSE, arm=1), "MasterPose.arm"),
    ("wrong_type", _wire(POSE, seq=1.0), "MasterPose.seq"),
    ("wrong_type", _wire(POSE, position="abc"), "MasterPose.position"),
    ("wrong_type", _wire(POSE, position=[0.1, None, 0.3]), "MasterPose.position[1]"),
    ("wrong_type", _wire(POSE, position=[0.1, False, 0.3]), "MasterPose.position[1]"),
    ("not_finite", _wire(POSE, grip=math.nan), "MasterPose.grip"),
    ("not_finite", _wire(POSE, position=[0.1, 0.2, math.inf]), "MasterPose.position[2]"),
    ("bad_length", _wire(POSE, position=[0.1, 0.2]), "MasterPose.position"),
    ("bad_length", _wire(POSE, orientation=[0.0, 0.0, 0.0, 1.0, 0.0]), "MasterPose.orientation"),
    ("bad_value", _wire(POSE, arm="middle"), "MasterPose.arm"),
    ("bad_value", _wire(POSE, seq=-1), "MasterPose.seq"),
    ("bad_value", _wire(HEARTBEAT, state="ON"), "Heartbeat.state"),
    ("bad_value", _wire(HEARTBEAT, node="a/b"), "Heartbeat.node"),
    ("bad_value", _wire(EXAMPLES[13], state="ON"), "Heartbeat.state"),
    ("bad_value", _wire(EXAMPLES[13], node="a/b"), "Heartbeat.node"),
    ("bad_value", _wire(EXAMPLES[3], event="party"), "SessionEvent.event"),
    ("bad_length", _wire(EXAMPLES[4], initial_condition=[]), "PlanRequest.initial_condition"),
    ("bad_value", _wire(EXAMPLES[4], n_steps=1), "PlanRequest.n_steps"),
    ("wrong_type", _wire(EXAMPLES[10], counters={"rx": 1.5}), "Stats.counters['rx']"),
    ("wrong_type", _wire(EXAMPLES[8], params={"k": [1]}), "PlannerSelect.params['k']"),
    ("bad_value", _wire(EXAMPLES[11], code="Bad Code"), "FaultEvent.code"),
    ("too_large", _wire(POSE, source="x" * SMALL_MAX_BYTES), None),
]


@pytest.mark.parametrize(("reason", "payload", "field"), DECODE_ERRORS)
def test_decode_error(reason: str, payload: bytes, field: str | None) -> None:
    with pytest.raises(MessageError) as exc:
        decode(payload, MasterPose if b"master_pose" in payload else None)
    err = exc.value
    assert err.reason == reason, str(err)
    assert err.field == field
    assert str(err).startswith(f"{reason}: ")
    if field is not None:
        assert field in str(err)


def test_too_large_is_refused_before_parsing_and_by_kind() -> None:
    deep = b"\x91" * 60_000 + b"\xc0"  # under a pose's limit: parsed, refused as msgpack
    with pytest.raises(MessageError, match="not_msgpack"):
        decode(deep, MasterPose)
    with pytest.raises(MessageError, match=r"too_large.*MasterPose limit of 65536"):
        decode(b"\x91" * 100_000 + b"\xc0", MasterPose)  # never parsed
    # A Stats payload above a pose's limit is a valid Stats (its limit is 1 MiB).
    big = Stats(node="n", counters={f"c{i}": i for i in range(10_000)})
    payload = encode(big)
    assert SMALL_MAX_BYTES < len(payload) <= Stats.MAX_BYTES
    assert decode(payload, Stats) == big and decode(payload) == big
    with pytest.raises(MessageError, match=r"too_large: payload: \d+ bytes, above the Stats"):
        encode(Stats(node="n", counters={f"counter_{i:07d}": i for i in range(70_000)}))


def test_every_reason_is_tested() -> None:
    # wrong_kind: below; key_mismatch: tests/unit/test_keys.py (Keys.decode)
    tested = {r for r, _, _ in DECODE_ERRORS} | {"wrong_kind", "key_mismatch"}
    assert tested == set(REASONS)


def test_wrong_kind_names_both_kinds() -> None:
    with pytest.raises(MessageError) as exc:
        decode(encode(HEARTBEAT), MasterPose)
        decode(encode(EXAMPLES[13]), MasterPose)
    assert exc.value.reason == "wrong_kind"
    assert "heartbeat" in str(exc.value) and "master_pose" in str(exc.value)


TRAJ = _traj(n=3)
TRAJ_ERRORS = [
    ("missing_field", _wire(TRAJ, n_dims=...), "TrajectoryMsg.n_dims"),
    ("bad_length", _wire(TRAJ, times=b"\x00" * 7), "TrajectoryMsg.times"),
    ("bad_length", _wire(TRAJ, n_dims=4), "TrajectoryMsg.states"),
    ("bad_length", _wire(TRAJ, n_dims=3), "TrajectoryMsg.states"),
    ("bad_length", _wire(TRAJ, times=TRAJ.times[:2].tobytes()), "TrajectoryMsg.states"),
    ("bad_length", _wire(TRAJ, times=b""), "TrajectoryMsg.times"),
    (
        "not_finite",
        _wire(TRAJ, times=np.array([0.0, np.nan, 1]).tobytes()),
        "TrajectoryMsg.times[1]",
    ),
    ("bad_value", _wire(TRAJ, times=np.array([0.0, 2.0, 1.0]).tobytes()), "TrajectoryMsg.times[2]"),
    ("wrong_type", _wire(TRAJ, states="x"), "TrajectoryMsg.states"),
    ("bad_value", _wire(TRAJ, arms=["right", "right"]), "TrajectoryMsg.arms"),
    ("bad_value", _wire(TRAJ, arms=["up", "left"]), "TrajectoryMsg.arms[0]"),
]


@pytest.mark.parametrize(("reason", "payload", "field"), TRAJ_ERRORS)
def test_trajectory_decode_error(reason: str, payload: bytes, field: str) -> None:
    with pytest.raises(MessageError) as exc:
        decode(payload, TrajectoryMsg)
    assert (exc.value.reason, exc.value.field) == (reason, field), str(exc.value)


def test_trajectory_states_not_finite_names_row_and_column() -> None:
    states = TRAJ.states.copy()
    states[1, 4] = np.inf
    with pytest.raises(MessageError) as exc:
        decode(_wire(TRAJ, states=states.tobytes()), TrajectoryMsg)
    assert (exc.value.reason, exc.value.field) == ("not_finite", "TrajectoryMsg.states[1, 4]")


def test_nested_trajectory_error_names_the_path() -> None:
    reply = EXAMPLES[5]
    obj = msgpack.unpackb(encode(reply), raw=False)
    obj["trajectory"]["times"] = b"\x00" * 9
    with pytest.raises(MessageError) as exc:
        decode(msgpack.packb(obj), PlanReply)
    assert exc.value.field == "PlanReply.trajectory.times"
    obj["trajectory"] = [1, 2]
    with pytest.raises(MessageError) as exc:
        decode(msgpack.packb(obj), PlanReply)
    assert (exc.value.reason, exc.value.field) == ("wrong_type", "PlanReply.trajectory")


# -- construction -----------------------------------------------------------------------------


def test_construction_normalises_vectors() -> None:
    msg = MasterPose(arm="left", position=np.array([1, 2, 3]), orientation=[0, 0, 0, 1])
    assert msg.position == (1.0, 2.0, 3.0) and isinstance(msg.orientation, tuple)
    assert all(type(x) is float for x in msg.position + msg.orientation)


@pytest.mark.parametrize(
    ("kwargs", "reason", "field"),
    [
        ({"arm": "up", "position": (0, 0, 0)}, "bad_value", "MasterPose.arm"),
        ({"arm": "left", "position": (0, 0)}, "bad_length", "MasterPose.position"),
        ({"arm": "left", "position": (0, math.nan, 0)}, "not_finite", "MasterPose.position[1]"),
        ({"arm": "left", "position": (0, 0, 10**400)}, "not_finite", "MasterPose.position[2]"),
        ({"arm": "left", "position": np.zeros((3, 1))}, "bad_length", "MasterPose.position"),
        ({"arm": "left", "position": (0, 0, 0), "grip": None}, "wrong_type", "MasterPose.grip"),
        ({"arm": "left", "position": (0, 0, 0), "seq": 2**63}, "bad_value", "MasterPose.seq"),
    ],
)
def test_construction_errors(kwargs: dict, reason: str, field: str) -> None:
    with pytest.raises(MessageError) as exc:
        MasterPose(**kwargs)
    assert (exc.value.reason, exc.value.field) == (reason, field)


def test_trajectory_construction_errors() -> None:
    with pytest.raises(MessageError) as exc:
        TrajectoryMsg(times=[0.0, 1.0], states=np.zeros((2, 6)), arms=("right",))
    assert exc.value.reason == "bad_length" and "3 per arm" in str(exc.value)
    with pytest.raises(MessageError) as exc:
        TrajectoryMsg(times=[0.0, 1.0], states=np.zeros((3, 3)))
    assert exc.value.reason == "bad_length" and "rows" in str(exc.value)
    with pytest.raises(MessageError) as exc:
        TrajectoryMsg(times=[0.0, 1.0], states=np.zeros((2, 3), dtype=bool))
    assert exc.value.reason == "wrong_type"
    nested = TrajectoryMsg(times=[0, 1], states=[[0, 0, 0], [1, 1, 1]])
    assert nested.states.shape == (2, 3) and nested.states.dtype == np.float64


def test_ok_plan_reply_needs_a_trajectory() -> None:
    with pytest.raises(MessageError) as exc:
        PlanReply(request_id="r", ok=True)
    assert exc.value.field == "PlanReply.trajectory"


def test_stats_from_loop_snapshot() -> None:
    from runtime.control.loop import FixedRateLoop, ManualClock

    loop = FixedRateLoop(500.0, clock=ManualClock(), spin_us=0, timer_slack_ns=None)
    for _ in range(3):
        loop.wait()
    stats = Stats.from_loop("interp", loop.stats(), counters={"rx": 2}, seq=4)
    snap = loop.stats()
    assert (stats.rate_hz, stats.ticks, stats.overruns) == (500.0, snap.ticks, snap.overruns)
    assert stats.counters == {"rx": 2, "loop.triggered": 0} and "cpu_fraction" in stats.gauges
    assert decode(encode(stats), Stats) == stats
    assert (stats.lateness_p999_ns, stats.jitter_p999_ns, stats.miss_run_max) == (
        snap.lateness_p999_ns,
        snap.jitter_p999_ns,
        snap.miss_run_max,
    )
    empty = Stats.from_loop("rec", None)
    assert (empty.rate_hz, empty.ticks) == (0.0, 0)


def test_stats_without_the_newer_loop_fields_decode_with_zeros() -> None:
    old = {
        "v": SCHEMA_VERSION,
        "kind": "stats",
        "seq": 1,
        "stamp_ns": 5,
        "node": "slave",
        "ticks": 7,
    }
    stats = decode(msgpack.packb(old), Stats)
    assert stats.ticks == 7
    assert (stats.lateness_p999_ns, stats.jitter_p999_ns, stats.miss_run_max) == (0, 0, 0)


# -- RejectCounter ----------------------------------------------------------------------------


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _error(reason: str) -> MessageError:
    return MessageError(reason, f"x: {reason}")


def test_reject_counter_counts_per_key_and_reason() -> None:
    counter = RejectCounter(interval_s=5.0, clock=FakeClock())
    assert counter.record("a", _error("wrong_type")) == 1
    assert counter.record("a", _error("wrong_type")) == 2
    counter.record("a", _error("not_finite"))
    counter.record("b", _error("wrong_type"))
    counter.record("b", KeyError("boom"))
    assert counter.counts() == {
        ("a", "wrong_type"): 2,
        ("a", "not_finite"): 1,
        ("b", "wrong_type"): 1,
        ("b", "KeyError"): 1,
    }
    assert counter.by_reason() == {"wrong_type": 3, "not_finite": 1, "KeyError": 1}
    assert counter.total() == 5


def test_reject_counter_rate_limits_logging(caplog: pytest.LogCaptureFixture) -> None:
    clock = FakeClock()
    logger = logging.getLogger("test.rejects")
    counter = RejectCounter(logger=logger, interval_s=5.0, clock=clock)
    with caplog.at_level(logging.WARNING, logger="test.rejects"):
        for _ in range(10):
            counter.record("k", _error("wrong_type"))
            clock.t += 0.1
        counter.record("k", _error("bad_length"))  # a new reason is logged at once
        assert len(caplog.records) == 2
        clock.t = 105.0  # 5 s after the first wrong_type line
        counter.record("k", _error("wrong_type"))
        counter.record("k", _error("wrong_type"))
    assert len(caplog.records) == 3
    assert all(r.levelno == logging.WARNING for r in caplog.records)
    assert "11 so far" in caplog.records[2].getMessage()
    assert "k" in caplog.records[0].getMessage() and "wrong_type" in caplog.records[0].getMessage()


def test_reject_counter_is_thread_safe() -> None:
    counter = RejectCounter(logger=logging.getLogger("test.quiet"), interval_s=1e9)
    n_threads, n_each = 4, 2000

    def work() -> None:
        for _ in range(n_each):
            counter.record("k", _error("wrong_type"))

    threads = [threading.Thread(target=work) for _ in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=10)
    assert counter.counts() == {("k", "wrong_type"): n_threads * n_each}


@pytest.mark.parametrize("interval", [-1.0, math.nan, "5"])
def test_reject_counter_rejects_bad_interval(interval: object) -> None:
    with pytest.raises(ValueError, match="interval_s"):
        RejectCounter(interval_s=interval)  # type: ignore[arg-type]


# -- docs/protocol.md agrees with the code ----------------------------------------------------

PROTOCOL = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


def _doc_sections() -> dict[str, tuple[str, str]]:
    """``kind -> (class name, section text)`` of every message section of protocol.md."""
    text = PROTOCOL.read_text(encoding="utf-8")
    parts = re.split(r"^### (\w+) \(`(\w+)`\)\n", text, flags=re.M)
    return {
        parts[i + 1]: (parts[i], parts[i + 2].split("\n## ")[0]) for i in range(1, len(parts), 3)
    }


def test_protocol_doc_lists_every_kind_and_field() -> None:
    sections = _doc_sections()
    assert set(sections) == set(message_types())
    common = {"v", "kind", "seq", "stamp_ns", "tick"}
    for msg in EXAMPLES:
        cls_name, section = sections[msg.KIND]
        assert cls_name == type(msg).__name__
        documented = re.findall(r"^\| `(\w+)` \|", section, flags=re.M)
        wire = list(msgpack.unpackb(encode(msg), raw=False))
        assert documented == [k for k in wire if k not in common], msg.KIND


def test_protocol_doc_lists_every_key() -> None:
    from runtime.bus.keys import Keys

    text = PROTOCOL.read_text(encoding="utf-8")
    k = Keys("PREFIX")
    builders = [
        k.master_measured_cp("right"),
        k.slave_servo_cp("right"),
        k.slave_setpoint_cp("right"),
        k.slave_measured_cp("right"),
        k.interpolator_move_cp(),
        k.operating_state("NODE"),
        k.session_event(),
        k.planner_plan(),
        k.planner_select(),
        k.stats("NODE"),
        k.fault("NODE"),
        k.heartbeat("NODE"),
        k.alive("NODE"),
        k.replay_control("NODE"),
    ]
    for key in builders:
        pattern = key.replace("PREFIX", "{prefix}").replace("NODE", "{node}")
        pattern = pattern.replace("/right/", "/{arm}/")
        assert f"`{pattern}`" in text, pattern


def test_protocol_doc_example_bytes() -> None:
    text = PROTOCOL.read_text(encoding="utf-8")
    block = text.split("## Example")[1].split("```")[3]
    msg = MasterPose(
        seq=7, stamp_ns=1234567890, arm="right", position=(0.01, -0.02, 0.05), grip=0.0
    )
    assert bytes.fromhex(block.replace("\n", " ")) == encode(msg)
    assert f"its {len(encode(msg))} bytes" in text


def test_protocol_doc_lists_every_reason_and_closed_set() -> None:
    from runtime.bus.messages import OPERATING_STATES, SESSION_EVENTS, SEVERITIES

    text = PROTOCOL.read_text(encoding="utf-8")
    table = text.split("## Invalid payloads")[1]
    assert re.findall(r"^\| `(\w+)` \|", table, flags=re.M) == list(REASONS)
    for value in (*SESSION_EVENTS, *OPERATING_STATES, *SEVERITIES):
        assert f"`{value}`" in text, value


def test_message_error_pickles_and_numpy_scalars_are_accepted() -> None:
    import pickle

    err = pickle.loads(pickle.dumps(MessageError("wrong_type", "X.y: bad", "X.y")))
    assert (err.reason, err.detail, err.field, str(err)) == (
        "wrong_type",
        "X.y: bad",
        "X.y",
        "wrong_type: X.y: bad",
    )
    sel = PlannerSelect(
        request_id="r",
        planner="p",
        params={"d": np.float64(0.5), "k": np.int64(3), "b": np.bool_(True)},
    )
    assert sel.params == {"d": 0.5, "k": 3, "b": True}
    assert [type(v) for v in sel.params.values()] == [float, int, bool]
    with pytest.raises(MessageError) as exc:
        PlannerSelect(request_id="r", planner="p", params={"d": np.nan})
    assert exc.value.field == "PlannerSelect.params['d']"


def test_benchmark_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import importlib.util
    import json

    path = Path(__file__).resolve().parents[2] / "tools" / "bench_messages.py"
    monkeypatch.syspath_prepend(str(path.parent))  # its benchlib, as when run as a script
    spec = importlib.util.spec_from_file_location("bench_messages", path)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "bench.json"
    assert bench.main(["--seconds", "0.005", "--json", str(out)]) == 0
    results = json.loads(out.read_text())["results"]
    assert {(r["message"], r["op"]) for r in results} >= {("master_pose", "decode")}
    assert all(r["us_per_call"] > 0 for r in results)
    assert "master_pose" in capsys.readouterr().out


@pytest.mark.parametrize("opener", [b"\x91", b"\x81\xa1k"])
def test_deep_nesting_is_not_msgpack_not_a_recursion_error(opener: bytes) -> None:
    payload = opener * 100_000 + b"\xc0"  # [[[...]]] or {"k": {"k": ...}}, 100 000 deep
    for expected, reason in ((TrajectoryMsg, "not_msgpack"), (None, "not_msgpack")):
        with pytest.raises(MessageError) as exc:
            decode(payload, expected)
        assert exc.value.reason == reason
    with pytest.raises(MessageError) as exc:
        decode(payload, MasterPose)  # above a pose's limit: refused unparsed
    assert exc.value.reason == "too_large"
