"""Property tests of runtime.bus.messages: every valid message survives a round trip, and no
payload, however broken, raises anything but MessageError."""

from __future__ import annotations

import msgpack
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.bus.messages import (
    ARMS,
    FAULT_CODES,
    OPERATING_STATES,
    REPLAY_COMMANDS,
    SESSION_EVENTS,
    SEVERITIES,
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

FLOAT = st.floats(allow_nan=False, allow_infinity=False)
COUNT = st.integers(0, 2**63 - 1)
INT64 = st.integers(-(2**63), 2**63 - 1)
ARM = st.sampled_from(ARMS)
STATE = st.sampled_from(OPERATING_STATES)
NAME = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_\-]{0,15}", fullmatch=True)
IDENT = st.from_regex(r"[a-z][a-z0-9_]{0,15}", fullmatch=True)
TEXT = st.text(max_size=20)


def vec(n: int) -> st.SearchStrategy[tuple[float, ...]]:
    return st.tuples(*([FLOAT] * n))


VARVEC = st.lists(FLOAT, min_size=1, max_size=8).map(tuple)
COMMON = {"seq": COUNT, "stamp_ns": COUNT}
KEYS = ("lfd/slave/right/servo_cp", "lfd/master/left/measured_cp", "lfd/session/event")


@st.composite
def trajectories(draw: st.DrawFn) -> TrajectoryMsg:
    arms = draw(st.sampled_from([("right",), ("left",), ("right", "left"), ("left", "right")]))
    n = draw(st.integers(1, 20))
    steps = draw(st.lists(st.floats(1e-3, 10.0), min_size=n, max_size=n))
    t0 = draw(st.floats(-10.0, 10.0))
    times = t0 + np.cumsum(steps)
    states = draw(st.lists(FLOAT, min_size=n * 3 * len(arms), max_size=n * 3 * len(arms)))
    return TrajectoryMsg(
        seq=draw(COUNT),
        stamp_ns=draw(COUNT),
        times=times,
        states=np.array(states).reshape(n, -1),
        arms=arms,
        planner=draw(TEXT),
        diagnostics=draw(st.dictionaries(st.text(min_size=1, max_size=8), FLOAT, max_size=3)),
    )


SCALAR = st.one_of(st.booleans(), INT64, FLOAT, TEXT)

STRATEGIES: dict[type[Message], st.SearchStrategy[Message]] = {
    MasterPose: st.builds(
        MasterPose,
        arm=ARM,
        position=vec(3),
        orientation=vec(4),
        clutch=st.booleans(),
        grip=FLOAT,
        **COMMON,
    ),
    Setpoint: st.builds(
        Setpoint,
        arm=ARM,
        position=vec(3),
        velocity=vec(3),
        acceleration=st.none() | vec(3),
        orientation=vec(4),
        source=IDENT,
        **COMMON,
    ),
    SlaveState: st.builds(
        SlaveState,
        arm=ARM,
        position=vec(3),
        orientation=vec(4),
        joint_positions=vec(3),
        joint_velocities=vec(3),
        setpoint_position=vec(3),
        operating_state=STATE,
        **COMMON,
    ),
    SessionEvent: st.builds(
        SessionEvent,
        event=st.sampled_from(SESSION_EVENTS),
        task=TEXT,
        demo_index=st.none() | COUNT,
        initial_condition=st.none() | VARVEC,
        detail=TEXT,
        **COMMON,
    ),
    PlanRequest: st.builds(
        PlanRequest,
        request_id=TEXT,
        initial_condition=st.none() | VARVEC,
        planner=st.none() | TEXT,
        n_steps=st.none() | st.integers(2, 10_000),
        task=TEXT,
        from_measured=st.booleans(),
        **COMMON,
    ),
    TrajectoryMsg: trajectories(),
    PlanReply: st.one_of(
        st.builds(
            PlanReply, request_id=TEXT, ok=st.just(True), trajectory=trajectories(), **COMMON
        ),
        st.builds(
            PlanReply,
            request_id=TEXT,
            ok=st.just(False),
            error=TEXT,
            trajectory=st.none(),
            code=st.just("") | IDENT,
            task=TEXT,
            initial_condition=st.none() | VARVEC,
            planner=TEXT,
            params=st.dictionaries(st.text(min_size=1, max_size=8), st.none() | SCALAR, max_size=4),
            plan_ms=FLOAT,
            weights=st.lists(FLOAT, max_size=8).map(tuple),
            n_in_kernel=st.none() | COUNT,
            nearest_distance=st.none() | FLOAT,
            coverage_radius=st.none() | FLOAT,
            min_demo_duration_s=st.none() | FLOAT,
            n_demos=COUNT,
            **COMMON,
        ),
    ),
    PlannerSelect: st.builds(
        PlannerSelect,
        request_id=TEXT,
        planner=TEXT,
        params=st.dictionaries(st.text(min_size=1, max_size=8), SCALAR, max_size=4),
        model_path=st.none() | TEXT,
        **COMMON,
    ),
    Ack: st.builds(Ack, request_id=TEXT, ok=st.booleans(), error=TEXT, **COMMON),
    Stats: st.builds(
        Stats,
        node=NAME,
        rate_hz=FLOAT,
        ticks=COUNT,
        overruns=COUNT,
        skipped=COUNT,
        late_ticks=COUNT,
        lateness_p50_ns=INT64,
        lateness_p99_ns=INT64,
        lateness_max_ns=INT64,
        jitter_p50_ns=INT64,
        jitter_p99_ns=INT64,
        jitter_max_ns=INT64,
        counters=st.dictionaries(st.text(min_size=1, max_size=8), INT64, max_size=4),
        gauges=st.dictionaries(st.text(min_size=1, max_size=8), FLOAT, max_size=4),
        **COMMON,
    ),
    FaultEvent: st.builds(
        FaultEvent,
        node=NAME,
        code=st.sampled_from(FAULT_CODES) | IDENT,
        severity=st.sampled_from(SEVERITIES),
        arm=st.none() | ARM,
        detail=TEXT,
        **COMMON,
    ),
    OperatingState: st.builds(
        OperatingState, node=NAME, state=STATE, is_busy=st.booleans(), detail=TEXT, **COMMON
    ),
    Heartbeat: st.builds(Heartbeat, node=NAME, uptime_s=FLOAT, state=STATE, **COMMON),
    PlannerStatus: st.integers(0, 3).flatmap(
        lambda n: st.builds(
            PlannerStatus,
            node=NAME,
            planner=TEXT,
            params=st.dictionaries(st.text(min_size=1, max_size=8), st.none() | SCALAR, max_size=4),
            tasks=st.lists(TEXT, min_size=n, max_size=n).map(tuple),
            sources=st.lists(TEXT, min_size=n, max_size=n).map(tuple),
            n_demos=st.lists(COUNT, min_size=n, max_size=n).map(tuple),
            min_demo_duration_s=st.lists(FLOAT, min_size=n, max_size=n).map(tuple),
            coverage_radius=st.lists(FLOAT, min_size=n, max_size=n).map(tuple),
            swaps=COUNT,
            plans_served=COUNT,
            plans_refused=COUNT,
            selecting=st.booleans(),
            detail=TEXT,
            **COMMON,
        )
    ),
    EmergencyStop: st.builds(EmergencyStop, source=NAME, reason=TEXT, **COMMON),
    Clock: st.builds(
        Clock,
        tick=COUNT,
        n_ticks=st.integers(0, 1000),
        step_ns=st.integers(1, 10**8),
        manifest=st.lists(st.tuples(st.sampled_from(KEYS), COUNT), max_size=6),
        stopped=st.booleans(),
        **COMMON,
    ),
    ClockAck: st.builds(
        ClockAck,
        tick=COUNT,
        node=NAME,
        n_ticks=st.integers(0, 1000),
        published=st.lists(st.tuples(st.sampled_from(KEYS), COUNT), max_size=6),
        leaving=st.booleans(),
        **COMMON,
    ),
    ReplayControl: st.builds(
        ReplayControl,
        command=st.sampled_from(REPLAY_COMMANDS),
        count=st.integers(1, 2**63 - 1),
        **COMMON,
    ),
}

ANY_MESSAGE = st.one_of(*STRATEGIES.values())


def test_strategies_cover_every_kind() -> None:
    assert set(STRATEGIES) == set(message_types().values())


@settings(max_examples=200, deadline=None)
@given(ANY_MESSAGE)
def test_round_trip(msg: Message) -> None:
    payload = encode(msg)
    out = decode(payload, type(msg))
    assert out == msg
    assert encode(out) == payload  # encoding is deterministic


MSGPACK_VALUES = st.recursive(
    st.none() | st.booleans() | INT64 | st.floats() | TEXT | st.binary(max_size=24),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(TEXT, inner, max_size=4),
    max_leaves=10,
)


@settings(max_examples=200, deadline=None)
@given(ANY_MESSAGE, st.data())
def test_corrupted_field_raises_only_message_error(msg: Message, data: st.DataObject) -> None:
    obj = msgpack.unpackb(encode(msg), raw=False)
    key = data.draw(st.sampled_from(sorted(obj)))
    obj[key] = data.draw(MSGPACK_VALUES)
    try:
        out = decode(msgpack.packb(obj, use_bin_type=True))
    except MessageError as exc:
        assert exc.reason and exc.detail
    else:
        assert isinstance(out, Message)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=64) | MSGPACK_VALUES.map(msgpack.packb))
def test_arbitrary_bytes_raise_only_message_error(payload: bytes) -> None:
    try:
        out = decode(payload)
    except MessageError:
        pass
    else:
        assert isinstance(out, Message)
