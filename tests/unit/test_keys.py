"""Tests of runtime.bus.keys: every key expression, validation and the key -> message type map."""

from __future__ import annotations

import pytest
import zenoh

from runtime.bus.keys import DEFAULT_PREFIX, KeyExprError, Keys, check_node_name
from runtime.bus.messages import (
    Ack,
    FaultEvent,
    Heartbeat,
    MasterPose,
    MessageError,
    OperatingState,
    PlannerSelect,
    PlanReply,
    PlanRequest,
    SessionEvent,
    Setpoint,
    SlaveState,
    Stats,
    TrajectoryMsg,
    encode,
)

K = Keys()


def test_default_prefix() -> None:
    assert K.prefix == DEFAULT_PREFIX == "lfd"


@pytest.mark.parametrize(
    ("key", "expected"),
    [
        (K.master_measured_cp("right"), "lfd/master/right/measured_cp"),
        (K.slave_servo_cp("left"), "lfd/slave/left/servo_cp"),
        (K.slave_setpoint_cp("right"), "lfd/slave/right/setpoint_cp"),
        (K.slave_measured_cp("left"), "lfd/slave/left/measured_cp"),
        (K.interpolator_move_cp(), "lfd/interpolator/move_cp"),
        (K.session_event(), "lfd/session/event"),
        (K.planner_plan(), "lfd/planner/plan"),
        (K.planner_select(), "lfd/planner/select"),
        (K.operating_state("slave"), "lfd/slave/operating_state"),
        (K.stats("interp-1"), "lfd/stats/interp-1"),
        (K.fault("slave"), "lfd/fault/slave"),
        (K.heartbeat("planner"), "lfd/heartbeat/planner"),
        (K.alive("recorder_2"), "lfd/alive/recorder_2"),
        (K.all(), "lfd/**"),
        (K.alive_all(), "lfd/alive/*"),
        (K.stats_all(), "lfd/stats/*"),
        (K.fault_all(), "lfd/fault/*"),
        (K.heartbeat_all(), "lfd/heartbeat/*"),
        (K.operating_state_all(), "lfd/*/operating_state"),
        (K.master_all(), "lfd/master/*/measured_cp"),
        (K.slave_all(), "lfd/slave/**"),
    ],
)
def test_keys(key: str, expected: str) -> None:
    assert key == expected
    assert str(zenoh.KeyExpr(key)) == expected  # canonical for Zenoh as written


def test_multi_chunk_prefix() -> None:
    keys = Keys("test/run-42")
    assert keys.slave_servo_cp("right") == "test/run-42/slave/right/servo_cp"
    assert keys.all() == "test/run-42/**"
    assert keys == Keys("test/run-42") and keys != K and hash(keys) == hash(Keys("test/run-42"))


@pytest.mark.parametrize(
    "prefix", ["", "/lfd", "lfd/", "lfd//x", "lfd/*", "lfd/**", "a b", "l$fd", "lfd/?", "@/x", 3]
)
def test_bad_prefix(prefix: object) -> None:
    with pytest.raises(KeyExprError, match="prefix"):
        Keys(prefix)  # type: ignore[arg-type]


@pytest.mark.parametrize("arm", ["middle", "Right", "", "*"])
def test_bad_arm(arm: str) -> None:
    with pytest.raises(KeyExprError, match="arm"):
        K.master_measured_cp(arm)
    with pytest.raises(KeyExprError, match="arm"):
        K.slave_servo_cp(arm)


@pytest.mark.parametrize("node", ["", "a/b", "*", "-x", "a b", "operating_state", None])
def test_bad_node_name(node: object) -> None:
    with pytest.raises(KeyExprError, match="node name"):
        K.stats(node)  # type: ignore[arg-type]
    with pytest.raises(KeyExprError):
        check_node_name(node)  # type: ignore[arg-type]


def test_key_errors_are_value_errors() -> None:
    assert issubclass(KeyExprError, ValueError)


@pytest.mark.parametrize("prefix", ["lfd", "t/x1"])
def test_message_type_of_every_key(prefix: str) -> None:
    k = Keys(prefix)
    expected = {
        k.master_measured_cp("right"): MasterPose,
        k.master_measured_cp("left"): MasterPose,
        k.slave_servo_cp("left"): Setpoint,
        k.slave_setpoint_cp("right"): Setpoint,
        k.slave_measured_cp("right"): SlaveState,
        k.interpolator_move_cp(): TrajectoryMsg,
        k.session_event(): SessionEvent,
        k.planner_plan(): PlanRequest,
        k.planner_select(): PlannerSelect,
        k.operating_state("slave"): OperatingState,
        k.operating_state("planner"): OperatingState,
        k.operating_state("stats"): OperatingState,
        k.stats("slave"): Stats,
        k.fault("interp"): FaultEvent,
        k.heartbeat("master"): Heartbeat,
    }
    for key, cls in expected.items():
        assert k.message_type(key) is cls, key
    assert k.reply_type(k.planner_plan()) is PlanReply
    assert k.reply_type(k.planner_select()) is Ack
    assert k.reply_type(k.session_event()) is None


@pytest.mark.parametrize(
    "key",
    [
        "lfd/alive/slave",
        "other/master/right/measured_cp",
        "lfdx/master/right/measured_cp",
        "lfd/master/middle/measured_cp",
        "lfd/master/right/servo_cp",
        "lfd/slave/right/move_cp",
        "lfd/slave/right/measured_cp/extra",
        "lfd/stats/*",
        "lfd/unknown/thing",
        "lfd",
        "lfd/",
    ],
)
def test_message_type_of_keys_without_a_message(key: str) -> None:
    assert K.message_type(key) is None


def test_relative() -> None:
    assert K.relative("lfd/session/event") == "session/event"
    assert K.relative("other/session/event") is None


@pytest.mark.parametrize("prefix", ["lfd", "master/right"])
def test_arm_of(prefix: str) -> None:
    k = Keys(prefix)
    assert k.arm_of(k.master_measured_cp("left")) == "left"
    assert k.arm_of(k.slave_servo_cp("right")) == "right"
    assert k.arm_of(k.slave_measured_cp("left")) == "left"
    assert k.arm_of(k.stats("right")) is None  # a node named "right" is not an arm
    assert k.arm_of(k.operating_state("right")) is None
    assert k.arm_of("elsewhere/master/right/measured_cp") is None


@pytest.mark.parametrize(
    ("key", "msg"),
    [
        (K.master_measured_cp("right"), MasterPose(arm="left", position=(0.0, 0.0, 0.0))),
        (K.slave_servo_cp("right"), Setpoint(arm="left", position=(0.0, 0.0, 0.0))),
        (K.slave_setpoint_cp("left"), Setpoint(arm="right", position=(0.0, 0.0, 0.0))),
        (
            K.slave_measured_cp("left"),
            SlaveState(
                arm="right",
                position=(0.0, 0.0, 0.0),
                joint_positions=(0.0, 0.0, 0.0),
                joint_velocities=(0.0, 0.0, 0.0),
                setpoint_position=(0.0, 0.0, 0.0),
                operating_state="ENABLED",
            ),
        ),
    ],
)
def test_decode_refuses_a_payload_of_another_arm(key: str, msg: object) -> None:
    payload = encode(msg)
    with pytest.raises(MessageError) as exc:
        K.decode(key, payload)
    assert exc.value.reason == "key_mismatch"
    assert key in str(exc.value) and "arm" in str(exc.value)
    other = key.replace("right", "@").replace("left", "right").replace("@", "left")
    assert K.decode(other, payload) == msg  # the same payload on its own arm's key decodes


def test_decode_checks_the_kind_of_the_key() -> None:
    payload = encode(Setpoint(arm="right", position=(0.0, 0.0, 0.0)))
    with pytest.raises(MessageError) as exc:
        K.decode(K.master_measured_cp("right"), payload)
    assert exc.value.reason == "wrong_kind"
