"""Every Zenoh key expression of the system, under one configurable prefix.

Names follow the CRTK conventions used by the dVRK (``measured_cp``, ``servo_cp``,
``setpoint_cp``, ``move_cp``, ``operating_state``), so that a surgical-robotics reader finds
them where expected. With the default prefix ``lfd``:

========================================  ==================  ==============================
key                                       message             publisher -> subscribers
========================================  ==================  ==============================
``lfd/master/{arm}/measured_cp``          MasterPose          master -> interpolator, recorder
``lfd/slave/{arm}/servo_cp``              Setpoint            interpolator -> slave
``lfd/slave/{arm}/setpoint_cp``           Setpoint            slave (applied setpoint echo)
``lfd/slave/{arm}/measured_cp``           SlaveState          slave -> planner, recorder, ...
``lfd/interpolator/move_cp``              TrajectoryMsg       planner/executive -> interpolator
``lfd/{node}/operating_state``            OperatingState      every node, on change
``lfd/session/event``                     SessionEvent        master/executive -> recorder
``lfd/safety/estop``                      EmergencyStop       anyone -> interpolator, executive
``lfd/planner/plan``                      PlanRequest (query) -> PlanReply (reply)
``lfd/planner/select``                    PlannerSelect (query) -> Ack (reply)
``lfd/planner/status``                    (query, no payload) -> PlannerStatus (reply)
``lfd/planner/plans``                     PlanReply           planner -> recorder, rerun bridge
``lfd/stats/{node}``                      Stats               every node, 1 Hz
``lfd/fault/{node}``                      FaultEvent          any node, when it happens
``lfd/heartbeat/{node}``                  Heartbeat           every node, 1 Hz
``lfd/alive/{node}``                      (liveliness token)  every node
``lfd/replay/{node}``                     ReplayControl       any client -> replay node
``lfd/clock/tick``                        Clock               clock owner -> participants
``lfd/clock_ack/{node}``                  ClockAck            participant -> clock owner
========================================  ==================  ==============================

``arm`` is ``"right"`` or ``"left"``; node names match ``[A-Za-z0-9][A-Za-z0-9_-]*`` and
must not be ``operating_state``. :meth:`Keys.decode` is the one decode path of received
payloads: a message whose ``arm`` is not the arm of its per-arm key is refused
(``key_mismatch``). See docs/protocol.md.
"""

from __future__ import annotations

import re
from typing import Any

from runtime.bus.messages import (
    ARMS,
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
)

DEFAULT_PREFIX = "lfd"
MAX_NODE_NAME = 64
"""Longest node name (it names files and threads too)."""
_CHUNK_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_\-]*")
_RESERVED_NODE_NAMES = frozenset({"operating_state"})


class KeyExprError(ValueError):
    """A bad prefix, arm or node name."""


def check_node_name(node: str) -> str:
    """Return ``node`` if it is a valid node name (one key chunk), else raise KeyExprError."""
    if isinstance(node, str) and len(node) > MAX_NODE_NAME:
        raise KeyExprError(
            f"node name {node[:20]!r}... ({len(node)} characters): at most {MAX_NODE_NAME}"
        )
    if not isinstance(node, str) or _CHUNK_RE.fullmatch(node) is None:
        raise KeyExprError(
            f"node name {node!r:.80}: expected one key chunk matching [A-Za-z0-9][A-Za-z0-9_-]*"
        )
    if node in _RESERVED_NODE_NAMES:
        raise KeyExprError(f"node name {node!r} is reserved")
    return node


def check_arm(arm: str) -> str:
    """Return ``arm`` if it is one of :data:`runtime.bus.messages.ARMS`, else raise KeyExprError."""
    if arm not in ARMS:
        raise KeyExprError(f"arm {arm!r}: expected one of {ARMS}")
    return arm


def check_prefix(prefix: str) -> str:
    """Return ``prefix`` if it is a valid key prefix, else raise KeyExprError.

    A prefix is one or more chunks separated by ``/``, each matching
    ``[A-Za-z0-9][A-Za-z0-9_-]*``: no wildcard, no leading or trailing slash, no empty chunk.
    """
    if not isinstance(prefix, str) or not prefix:
        raise KeyExprError(f"key prefix {prefix!r}: expected a non-empty string")
    for chunk in prefix.split("/"):
        if _CHUNK_RE.fullmatch(chunk) is None:
            raise KeyExprError(
                f"key prefix {prefix!r}: chunk {chunk!r} must match [A-Za-z0-9][A-Za-z0-9_-]* "
                "(no wildcard, no empty chunk, no leading or trailing '/')"
            )
    return prefix


class Keys:
    """Builder of every key expression under ``prefix``.

    Parameters
    ----------
    prefix : str
        First chunk(s) of every key, e.g. ``"lfd"`` or ``"test/run42"`` (see
        :func:`check_prefix`).
    """

    def __init__(self, prefix: str = DEFAULT_PREFIX) -> None:
        self.prefix = check_prefix(prefix)
        self._p = prefix + "/"

    def __repr__(self) -> str:
        return f"Keys({self.prefix!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Keys) and other.prefix == self.prefix

    def __hash__(self) -> int:
        return hash(self.prefix)

    # -- teleoperation and control ------------------------------------------------------------

    def master_measured_cp(self, arm: str) -> str:
        """Master pose of ``arm`` (:class:`MasterPose`, 200 Hz)."""
        return f"{self._p}master/{check_arm(arm)}/measured_cp"

    def slave_servo_cp(self, arm: str) -> str:
        """Setpoint stream commanded to the slave ``arm`` (:class:`Setpoint`, 1 kHz)."""
        return f"{self._p}slave/{check_arm(arm)}/servo_cp"

    def slave_setpoint_cp(self, arm: str) -> str:
        """Setpoint the slave ``arm`` applied, after its limits (:class:`Setpoint`)."""
        return f"{self._p}slave/{check_arm(arm)}/setpoint_cp"

    def slave_measured_cp(self, arm: str) -> str:
        """Measured state of the slave ``arm`` (:class:`SlaveState`, 1 kHz)."""
        return f"{self._p}slave/{check_arm(arm)}/measured_cp"

    def interpolator_move_cp(self) -> str:
        """Trajectory to execute autonomously, both arms in one (:class:`TrajectoryMsg`)."""
        return f"{self._p}interpolator/move_cp"

    # -- session and planning -----------------------------------------------------------------

    def session_event(self) -> str:
        """Session and demonstration boundaries (:class:`SessionEvent`)."""
        return f"{self._p}session/event"

    def estop(self) -> str:
        """Emergency stop of every arm (:class:`EmergencyStop`); a ``reset`` event clears it."""
        return f"{self._p}safety/estop"

    def planner_plan(self) -> str:
        """Queryable: :class:`PlanRequest` payload, :class:`PlanReply` reply."""
        return f"{self._p}planner/plan"

    def planner_select(self) -> str:
        """Queryable: :class:`PlannerSelect` payload, :class:`Ack` reply."""
        return f"{self._p}planner/select"

    def planner_status(self) -> str:
        """Queryable: no payload, :class:`PlannerStatus` reply."""
        return f"{self._p}planner/status"

    def planner_plans(self) -> str:
        """Every :class:`PlanReply` the planner node served, published as it answers."""
        return f"{self._p}planner/plans"

    # -- simulated time -----------------------------------------------------------------------

    def clock(self) -> str:
        """The sim clock's exchanges (:class:`Clock`), put by the clock owner."""
        return f"{self._p}clock/tick"

    def clock_ack(self, node: str) -> str:
        """``node``'s answers to the sim clock (:class:`ClockAck`)."""
        return f"{self._p}clock_ack/{check_node_name(node)}"

    def clock_ack_all(self) -> str:
        """Every participant's answers: ``{prefix}/clock_ack/*``."""
        return f"{self._p}clock_ack/*"

    # -- per node -----------------------------------------------------------------------------

    def operating_state(self, node: str) -> str:
        """CRTK operating state of ``node`` (:class:`OperatingState`, on change)."""
        return f"{self._p}{check_node_name(node)}/operating_state"

    def stats(self, node: str) -> str:
        """Statistics of ``node`` (:class:`Stats`, 1 Hz)."""
        return f"{self._p}stats/{check_node_name(node)}"

    def fault(self, node: str) -> str:
        """Faults detected by ``node`` (:class:`FaultEvent`)."""
        return f"{self._p}fault/{check_node_name(node)}"

    def heartbeat(self, node: str) -> str:
        """Heartbeat of ``node`` (:class:`Heartbeat`, 1 Hz)."""
        return f"{self._p}heartbeat/{check_node_name(node)}"

    def alive(self, node: str) -> str:
        """Liveliness token of ``node`` (no payload)."""
        return f"{self._p}alive/{check_node_name(node)}"

    def replay_control(self, node: str) -> str:
        """Commands to the replay node ``node`` (:class:`ReplayControl`)."""
        return f"{self._p}replay/{check_node_name(node)}"

    # -- wildcards ----------------------------------------------------------------------------

    def all(self) -> str:
        """Every key under the prefix: ``{prefix}/**``."""
        return f"{self._p}**"

    def alive_all(self) -> str:
        """Every liveliness token: ``{prefix}/alive/*``."""
        return f"{self._p}alive/*"

    def stats_all(self) -> str:
        """Every node's statistics: ``{prefix}/stats/*``."""
        return f"{self._p}stats/*"

    def fault_all(self) -> str:
        """Every node's faults: ``{prefix}/fault/*``."""
        return f"{self._p}fault/*"

    def heartbeat_all(self) -> str:
        """Every node's heartbeat: ``{prefix}/heartbeat/*``."""
        return f"{self._p}heartbeat/*"

    def operating_state_all(self) -> str:
        """Every node's operating state: ``{prefix}/*/operating_state``."""
        return f"{self._p}*/operating_state"

    def master_all(self) -> str:
        """Both master poses: ``{prefix}/master/*/measured_cp``."""
        return f"{self._p}master/*/measured_cp"

    def slave_all(self) -> str:
        """Every slave key of both arms: ``{prefix}/slave/**``."""
        return f"{self._p}slave/**"

    # -- key -> message type ------------------------------------------------------------------

    def relative(self, key: str) -> str | None:
        """``key`` without ``{prefix}/``, or None when it is not under the prefix."""
        if not isinstance(key, str) or not key.startswith(self._p):
            return None
        return key[len(self._p) :]

    def message_type(self, key: str) -> type[Message] | None:
        """Message class published (or sent as query payload) on a concrete ``key``.

        Returns None for keys that carry no message: liveliness tokens, keys outside the
        prefix, unknown keys. For the queryables the query payload type is returned (see
        :meth:`reply_type`).
        """
        rest = self.relative(key)
        if rest is None:
            return None
        parts = rest.split("/")
        if len(parts) == 3:
            head, arm, tail = parts
            if arm not in ARMS:
                return None
            if head == "master":
                return MasterPose if tail == "measured_cp" else None
            if head == "slave":
                return _SLAVE_TYPES.get(tail)
            return None
        if len(parts) == 2:
            head, tail = parts
            if tail == "operating_state":
                return OperatingState if _CHUNK_RE.fullmatch(head) else None
            fixed = _FIXED_TYPES.get(rest)
            if fixed is not None:
                return fixed
            if _CHUNK_RE.fullmatch(tail) is None:
                return None
            return _PER_NODE_TYPES.get(head)
        return None

    def arm_of(self, key: str) -> str | None:
        """The arm a concrete per-arm ``key`` names (``master/{arm}/...``,
        ``slave/{arm}/...``), else None."""
        rest = self.relative(key)
        if rest is None:
            return None
        parts = rest.split("/")
        if len(parts) == 3 and parts[0] in _ARM_HEADS and parts[1] in ARMS:
            return parts[1]
        return None

    def decode(
        self, key: str, payload: bytes | bytearray | memoryview, expected: Any = None
    ) -> Message:
        """Decode and validate a ``payload`` received on the concrete ``key``: the one decode
        path of every node (:meth:`runtime.bus.node.Node.subscribe`, the recorder, the
        rerun bridge, the recording reader).

        :func:`runtime.bus.messages.decode` with ``expected`` (default: the key's
        :meth:`message_type`), then the key and the payload must agree: a message whose
        ``arm`` differs from the arm its per-arm key names (a MasterPose with
        ``arm="left"`` on ``master/right/measured_cp``) raises ``key_mismatch``.

        Raises
        ------
        MessageError
            With ``reason`` in :data:`runtime.bus.messages.REASONS`.
        """
        if expected is None:
            expected = self.message_type(key)
        msg = decode(payload, expected)
        arm = getattr(msg, "arm", None)
        if arm is not None:
            key_arm = self.arm_of(key)
            if key_arm is not None and key_arm != arm:
                raise MessageError(
                    "key_mismatch",
                    f"{type(msg).__name__}.arm: payload arm {arm!r} on {key!r}, a key of "
                    f"arm {key_arm!r}",
                    f"{type(msg).__name__}.arm",
                )
        return msg

    def reply_type(self, key: str) -> type[Message] | None:
        """Reply message class of a queryable ``key`` (``planner/plan``, ``planner/select``,
        ``planner/status``)."""
        rest = self.relative(key)
        return _REPLY_TYPES.get(rest) if rest is not None else None


_ARM_HEADS = frozenset({"master", "slave"})
_SLAVE_TYPES: dict[str, type[Message]] = {
    "servo_cp": Setpoint,
    "setpoint_cp": Setpoint,
    "measured_cp": SlaveState,
}
_FIXED_TYPES: dict[str, type[Message]] = {
    "interpolator/move_cp": TrajectoryMsg,
    "session/event": SessionEvent,
    "safety/estop": EmergencyStop,
    "planner/plan": PlanRequest,
    "planner/select": PlannerSelect,
    "planner/plans": PlanReply,
    "clock/tick": Clock,
}
_PER_NODE_TYPES: dict[str, type[Message]] = {
    "stats": Stats,
    "fault": FaultEvent,
    "heartbeat": Heartbeat,
    "replay": ReplayControl,
    "clock_ack": ClockAck,
}
_REPLY_TYPES: dict[str, type[Message]] = {
    "planner/plan": PlanReply,
    "planner/select": Ack,
    "planner/status": PlannerStatus,
}
