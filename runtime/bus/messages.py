"""Every message type on the bus, its msgpack wire format and its validation.

A message is a frozen dataclass with a class constant ``KIND``. It validates and normalises
its fields when it is built (vectors become tuples of floats, trajectories read-only float64
arrays), so a message that exists is valid and :func:`encode` only packs it.

Wire format (schema version :data:`SCHEMA_VERSION`): one msgpack map whose keys are strings::

    {"v": 1, "kind": "master_pose", "seq": 12, "stamp_ns": 123456789, <fields...>}

- ``v``: schema version (int); a payload with another version is rejected (``bad_version``).
- ``kind``: the message type, the ``KIND`` of its class.
- ``seq``: sequence number of the publisher for that key (int, 0 <= seq < 2**63).
- ``stamp_ns``: ``time.monotonic_ns()`` of the publishing host at publication (int >= 0).
- Vectors are msgpack arrays of float64; an integer element is accepted and read as a float.
- :class:`TrajectoryMsg` carries its large arrays as ``bin`` (float64 little-endian).
- A field with a default may be ``nil`` (when optional) or absent; unknown extra keys are
  ignored (forward compatibility within one schema version, see docs/protocol.md).

:func:`decode` validates everything and raises :class:`MessageError` whose ``reason`` is one of
:data:`REASONS`. :class:`RejectCounter` counts rejected payloads per key and reason and logs
them with rate limiting, so that an invalid payload is counted and dropped and never crashes
a node.
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np

from runtime.planning import Trajectory

SCHEMA_VERSION = 1

ARMS = ("right", "left")
"""Arm labels, in the order used by two-arm state vectors (right then left, eq. 14)."""

OPERATING_STATES = ("DISABLED", "ENABLED", "PAUSED", "FAULT")
"""CRTK operating states of a component."""

SESSION_EVENTS = (
    "session_start",
    "session_end",
    "demo_start",
    "demo_end",
    "demo_abort",
    "reset",
    "execute_start",
    "execute_end",
    "planner_select",
)
"""Values of :attr:`SessionEvent.event` (``planner_select``: the planner node swapped its
planner; ``detail`` is a JSON object, see docs/protocol.md)."""

SEVERITIES = ("info", "warning", "error", "fatal")
"""Values of :attr:`FaultEvent.severity`."""

FAULT_CODES = (
    "collision",
    "workspace",
    "joint_limit",
    "watchdog",
    "stale_input",
    "invalid_input",
    "ruckig_error",
    "planner_error",
    "overrun",
    "internal",
)
"""Well-known fault codes; any identifier matching ``[a-z][a-z0-9_]*`` is accepted."""

PLAN_ERROR_CODES = (
    "bad_request",
    "unknown_task",
    "wrong_planner",
    "no_model",
    "bad_dimension",
    "no_measured_state",
    "outside_coverage",
    "planner_error",
    "internal",
)
"""Values of :attr:`PlanReply.code` when ``ok`` is false (an open set: any identifier)."""

REASONS = (
    "not_msgpack",
    "not_a_map",
    "bad_version",
    "unknown_kind",
    "wrong_kind",
    "missing_field",
    "wrong_type",
    "not_finite",
    "bad_length",
    "bad_value",
)
"""Every value of :attr:`MessageError.reason`, in the order :func:`decode` checks them."""

_INT64_MAX = 2**63 - 1
_INT64_MIN = -(2**63)
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_\-]*")
_IDENT_RE = re.compile(r"[a-z][a-z0-9_]*")

log = logging.getLogger(__name__)


class MessageError(ValueError):
    """An invalid message or payload.

    Parameters
    ----------
    reason : str
        Short stable identifier, one of :data:`REASONS` (e.g. ``"missing_field"``).
    detail : str
        Human-readable explanation naming the message type and field.
    field : str or None
        Dotted field path (``"PlanReply.trajectory.states"``) when one field is at fault.
    """

    def __init__(self, reason: str, detail: str, field: str | None = None) -> None:
        super().__init__(reason, detail, field)  # picklable: args rebuild the error
        self.reason = reason
        self.detail = detail
        self.field = field

    def __str__(self) -> str:
        return f"{self.reason}: {self.detail}"


def _err(reason: str, where: str, what: str) -> MessageError:
    return MessageError(reason, f"{where}: {what}", where)


# --------------------------------------------------------------------------------------------
# Field checkers: ``check(value, where) -> normalised value``, raising MessageError.
# They serve both construction (numpy arrays and lists accepted) and decoding (wire values).
# --------------------------------------------------------------------------------------------

Checker = Callable[[Any, str], Any]


def _check_float(value: Any, where: str) -> float:
    t = type(value)
    if t is float:
        if math.isfinite(value):
            return value
        raise _err("not_finite", where, f"{value!r} is not finite")
    if t is bool or isinstance(value, np.bool_):
        raise _err("wrong_type", where, "expected a number, got bool")
    if not isinstance(value, (int, float, np.integer, np.floating)):
        raise _err("wrong_type", where, f"expected a number, got {t.__name__}")
    try:
        out = float(value)
    except OverflowError:
        raise _err("not_finite", where, f"integer {value} too large for a float64") from None
    if not math.isfinite(out):
        raise _err("not_finite", where, f"{value!r} is not finite")
    return out


def _int_checker(lo: int = _INT64_MIN, hi: int = _INT64_MAX) -> Checker:
    def check(value: Any, where: str) -> int:
        t = type(value)
        if t is not int:
            if isinstance(value, np.integer) and not isinstance(value, np.bool_):
                value = int(value)
            else:
                raise _err("wrong_type", where, f"expected an integer, got {t.__name__}")
        if value < lo or value > hi:
            raise _err("bad_value", where, f"{value} outside [{lo}, {hi}]")
        return value

    return check


_check_int = _int_checker()
_check_count = _int_checker(0)


def _check_bool(value: Any, where: str) -> bool:
    if type(value) is bool:
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    raise _err("wrong_type", where, f"expected a bool, got {type(value).__name__}")


def _check_str(value: Any, where: str) -> str:
    if type(value) is str:
        return value
    raise _err("wrong_type", where, f"expected a string, got {type(value).__name__}")


def _choice_checker(choices: tuple[str, ...]) -> Checker:
    def check(value: Any, where: str) -> str:
        if type(value) is not str:
            raise _err("wrong_type", where, f"expected a string, got {type(value).__name__}")
        if value not in choices:
            raise _err("bad_value", where, f"{value!r} not one of {choices}")
        return value

    return check


def _pattern_checker(pattern: re.Pattern[str], what: str) -> Checker:
    def check(value: Any, where: str) -> str:
        if type(value) is not str:
            raise _err("wrong_type", where, f"expected a string, got {type(value).__name__}")
        if pattern.fullmatch(value) is None:
            raise _err("bad_value", where, f"{value!r} is not {what}")
        return value

    return check


_check_arm = _choice_checker(ARMS)
_check_name = _pattern_checker(_NAME_RE, "a node name ([A-Za-z0-9][A-Za-z0-9_-]*)")
_check_ident = _pattern_checker(_IDENT_RE, "an identifier ([a-z][a-z0-9_]*)")


def _as_sequence(value: Any, where: str) -> list[Any] | tuple[Any, ...]:
    t = type(value)
    if t is list or t is tuple:
        return value
    if isinstance(value, np.ndarray):
        if value.ndim != 1:
            raise _err("bad_length", where, f"expected a 1-D array, got shape {value.shape}")
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return tuple(value)
    raise _err("wrong_type", where, f"expected an array of numbers, got {t.__name__}")


def _vector_slow(seq: list[Any] | tuple[Any, ...], where: str) -> tuple[float, ...]:
    return tuple(_check_float(x, f"{where}[{i}]") for i, x in enumerate(seq))


def _vector_checker(n: int | None, min_len: int = 0) -> Checker:
    """Checker of a vector of ``n`` finite floats (any length >= ``min_len`` when ``n`` is None)."""
    isfinite = math.isfinite

    def check(value: Any, where: str) -> tuple[float, ...]:
        t = type(value)
        seq = value if t is list or t is tuple else _as_sequence(value, where)
        if n is not None and len(seq) != n:
            raise _err("bad_length", where, f"expected {n} numbers, got {len(seq)}")
        if len(seq) < min_len:
            raise _err("bad_length", where, f"expected at least {min_len} numbers, got {len(seq)}")
        for x in seq:
            if type(x) is not float or not isfinite(x):
                return _vector_slow(seq, where)
        return tuple(seq)

    return check


def _optional(check: Checker) -> Checker:
    def check_optional(value: Any, where: str) -> Any:
        return None if value is None else check(value, where)

    return check_optional


def _str_tuple_checker(item: Checker, min_len: int = 0, unique: bool = False) -> Checker:
    def check(value: Any, where: str) -> tuple[str, ...]:
        if not isinstance(value, (list, tuple)):
            raise _err("wrong_type", where, f"expected an array, got {type(value).__name__}")
        if len(value) < min_len:
            raise _err("bad_length", where, f"expected at least {min_len} items, got {len(value)}")
        out = tuple(item(x, f"{where}[{i}]") for i, x in enumerate(value))
        if unique and len(set(out)) != len(out):
            raise _err("bad_value", where, f"duplicate items in {out}")
        return out

    return check


def _dict_checker(value_check: Checker) -> Checker:
    def check(value: Any, where: str) -> dict[str, Any]:
        if not isinstance(value, Mapping):
            raise _err("wrong_type", where, f"expected a map, got {type(value).__name__}")
        out: dict[str, Any] = {}
        for k, v in value.items():
            if type(k) is not str or not k:
                raise _err("wrong_type", where, f"map key {k!r} is not a non-empty string")
            out[k] = value_check(v, f"{where}[{k!r}]")
        return out

    return check


def _check_scalar(value: Any, where: str) -> bool | int | float | str:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, str):
        return str(value)
    if isinstance(value, (int, np.integer)):
        return _check_int(value, where)
    if isinstance(value, (float, np.floating)):
        return _check_float(value, where)
    raise _err(
        "wrong_type", where, f"expected a bool, number or string, got {type(value).__name__}"
    )


def _check_array(value: Any, where: str) -> np.ndarray:
    """A float64 array from ``bin`` (little-endian float64), an array of numbers or ndarray."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        if len(value) % 8:
            raise _err("bad_length", where, f"{len(value)} bytes is not a multiple of 8")
        arr = np.frombuffer(value, dtype="<f8").astype(np.float64, copy=False)
    elif isinstance(value, np.ndarray):
        if value.dtype.kind not in "fiu":
            raise _err("wrong_type", where, f"expected a numeric array, got dtype {value.dtype}")
        arr = value.astype(np.float64)
    elif isinstance(value, (list, tuple)):
        arr = np.array(_vector_checker(None)(value, where), dtype=np.float64)
    else:
        raise _err("wrong_type", where, f"expected bin or an array, got {type(value).__name__}")
    return arr  # finiteness is checked with the shape, by _check_trajectory


def _spec(check: Checker, default: Any = MISSING, factory: Any = MISSING) -> Any:
    """A dataclass field carrying its checker in ``metadata``."""
    meta = {"check": check}
    if factory is not MISSING:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------------------------
# Message base and registry
# --------------------------------------------------------------------------------------------

M = TypeVar("M", bound="Message")
_REGISTRY: dict[str, type[Message]] = {}


@dataclass(frozen=True, kw_only=True)
class Message:
    """Base of every message: the fields common to all of them.

    Parameters
    ----------
    seq : int
        Sequence number of the publisher on its key (0 <= seq < 2**63), default 0.
    stamp_ns : int
        ``time.monotonic_ns()`` at publication, in nanoseconds; defaults to now.
    """

    KIND: ClassVar[str] = ""
    _SPEC: ClassVar[tuple[tuple[str, Checker, bool, Any, str], ...]] = ()

    seq: int = _spec(_check_count, 0)
    stamp_ns: int = _spec(_check_count, factory=time.monotonic_ns)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.KIND:
            if cls.KIND in _REGISTRY and _REGISTRY[cls.KIND].__qualname__ != cls.__qualname__:
                raise TypeError(f"message kind {cls.KIND!r} registered twice")
            _REGISTRY[cls.KIND] = cls

    def __post_init__(self) -> None:
        setattr_ = object.__setattr__
        for fname, check, _, _, path in _spec_of(type(self)):
            setattr_(self, fname, check(getattr(self, fname), path))

    def stamped(self: M, seq: int, stamp_ns: int | None = None) -> M:
        """A copy with a new ``seq`` and ``stamp_ns`` (now by default), without re-validation.

        Parameters
        ----------
        seq : int
            New sequence number (0 <= seq < 2**63).
        stamp_ns : int or None
            New ``time.monotonic_ns()`` stamp; ``None`` means now.
        """
        name = type(self).__name__
        new = object.__new__(type(self))
        d = new.__dict__
        d.update(self.__dict__)
        d["seq"] = _check_count(seq, f"{name}.seq")
        d["stamp_ns"] = (
            time.monotonic_ns() if stamp_ns is None else _check_count(stamp_ns, f"{name}.stamp_ns")
        )
        return new

    def to_wire(self) -> dict[str, Any]:
        """The msgpack map of this message (``v``, ``kind``, then every field)."""
        d: dict[str, Any] = {"v": SCHEMA_VERSION, "kind": self.KIND}
        d.update(self.__dict__)
        return d

    @classmethod
    def from_wire(cls: type[M], obj: dict[Any, Any], where: str = "") -> M:
        """Build a message of this class from a decoded map whose ``v`` and ``kind`` are checked.

        Fields are checked one by one; a field with a default may be absent.
        """
        nested = bool(where) and where != cls.__name__
        new = object.__new__(cls)
        values = new.__dict__
        missing = MISSING
        for fname, check, required, default, path in _spec_of(cls):
            if nested:
                path = f"{where}.{fname}"
            raw = obj.get(fname, missing)
            if raw is missing:
                if required:
                    raise _err("missing_field", path, "missing")
                values[fname] = default() if callable(default) else default
            else:
                values[fname] = check(raw, path)
        return new


_WIRE_REQUIRED = frozenset({"seq", "stamp_ns"})


def _spec_of(cls: type[Message]) -> tuple[tuple[str, Checker, bool, Any, str], ...]:
    """``(name, checker, required, default, path)`` of every field, cached on the class."""
    spec = cls.__dict__.get("_SPEC")
    if spec:
        return spec
    out = []
    for f in fields(cls):
        check = f.metadata.get("check")
        if check is None:
            continue
        # seq and stamp_ns have defaults when building a message but are required on the wire
        required = f.name in _WIRE_REQUIRED or (
            f.default is MISSING and f.default_factory is MISSING
        )
        default = f.default_factory if f.default is MISSING else f.default
        if default is not MISSING and not callable(default):
            default = check(default, f"{cls.__name__}.{f.name}") if default is not None else None
        out.append((f.name, check, required, default, f"{cls.__name__}.{f.name}"))
    spec = tuple(out)
    cls._SPEC = spec
    return spec


def message_types() -> dict[str, type[Message]]:
    """Every message class by ``KIND``."""
    return dict(_REGISTRY)


_VEC3 = _vector_checker(3)
_QUAT = _vector_checker(4)
_OPT_VEC3 = _optional(_VEC3)
_ARM_LIST = _str_tuple_checker(_check_arm, 1, unique=True)
_FLOAT_MAP = _dict_checker(_check_float)
_INT_MAP = _dict_checker(_check_int)
_SCALAR_MAP = _dict_checker(_check_scalar)
_OPT_SCALAR_MAP = _dict_checker(_optional(_check_scalar))


def _check_code(value: Any, where: str) -> str:
    """An identifier, or the empty string (no code)."""
    return value if value == "" else _check_ident(value, where)


# --------------------------------------------------------------------------------------------
# Message types
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class MasterPose(Message):
    """Pose of one master manipulator (the surgeon's hand), published at 200 Hz.

    Parameters
    ----------
    arm : {"right", "left"}
    position : tuple of 3 floats
        Tip position x, y, z in metres, in the world frame of the patient.
    orientation : tuple of 4 floats
        Orientation quaternion x, y, z, w (not necessarily normalised by the sender).
    clutch : bool
        True while the clutch pedal is pressed: the slave must not follow this pose.
    grip : float
        Gripper opening angle in radians (0 = closed).
    """

    KIND: ClassVar[str] = "master_pose"
    arm: str = _spec(_check_arm)
    position: tuple[float, ...] = _spec(_VEC3)
    orientation: tuple[float, ...] = _spec(_QUAT, (0.0, 0.0, 0.0, 1.0))
    clutch: bool = _spec(_check_bool, False)
    grip: float = _spec(_check_float, 0.0)


@dataclass(frozen=True, kw_only=True)
class Setpoint(Message):
    """Cartesian setpoint of one slave arm, from the interpolator at 1 kHz.

    Parameters
    ----------
    arm : {"right", "left"}
    position : tuple of 3 floats
        Tip position setpoint in metres (world frame).
    velocity : tuple of 3 floats
        Tip velocity in m/s.
    acceleration : tuple of 3 floats or None
        Tip acceleration in m/s^2, when the source knows it.
    orientation : tuple of 4 floats
        Orientation quaternion x, y, z, w.
    source : str
        Identifier of what produced it: ``"teleop"``, ``"trajectory"``, ``"hold"``, ...
    """

    KIND: ClassVar[str] = "setpoint"
    arm: str = _spec(_check_arm)
    position: tuple[float, ...] = _spec(_VEC3)
    velocity: tuple[float, ...] = _spec(_VEC3, (0.0, 0.0, 0.0))
    acceleration: tuple[float, ...] | None = _spec(_OPT_VEC3, None)
    orientation: tuple[float, ...] = _spec(_QUAT, (0.0, 0.0, 0.0, 1.0))
    source: str = _spec(_check_ident, "teleop")


@dataclass(frozen=True, kw_only=True)
class SlaveState(Message):
    """Measured state of one slave instrument, published by the slave at 1 kHz.

    Parameters
    ----------
    arm : {"right", "left"}
    position : tuple of 3 floats
        Measured tip position in metres (world frame).
    orientation : tuple of 4 floats
        Measured tip orientation quaternion x, y, z, w.
    joint_positions : tuple of 3 floats
        Yaw (rad), pitch (rad) and insertion (m) about the remote centre of motion.
    joint_velocities : tuple of 3 floats
        Their rates: rad/s, rad/s, m/s.
    setpoint_position : tuple of 3 floats
        Tip position setpoint applied at this tick, in metres (after the slave's own limits).
    operating_state : {"DISABLED", "ENABLED", "PAUSED", "FAULT"}
        CRTK operating state of the arm.
    """

    KIND: ClassVar[str] = "slave_state"
    arm: str = _spec(_check_arm)
    position: tuple[float, ...] = _spec(_VEC3)
    orientation: tuple[float, ...] = _spec(_QUAT, (0.0, 0.0, 0.0, 1.0))
    joint_positions: tuple[float, ...] = _spec(_VEC3)
    joint_velocities: tuple[float, ...] = _spec(_VEC3, (0.0, 0.0, 0.0))
    setpoint_position: tuple[float, ...] = _spec(_VEC3)
    operating_state: str = _spec(_choice_checker(OPERATING_STATES), "ENABLED")


@dataclass(frozen=True, kw_only=True)
class SessionEvent(Message):
    """A session or demonstration boundary (published on change).

    Parameters
    ----------
    event : str
        One of :data:`SESSION_EVENTS`.
    task : str
        Task name (e.g. ``"looping_two_arms"``); empty when not relevant.
    demo_index : int or None
        Index of the demonstration (>= 0) for ``demo_*`` events.
    initial_condition : tuple of floats or None
        Initial condition of the demonstration, shape (K,) (left tip minus right tip, eq. 12).
    detail : str
        Free text.
    """

    KIND: ClassVar[str] = "session_event"
    event: str = _spec(_choice_checker(SESSION_EVENTS))
    task: str = _spec(_check_str, "")
    demo_index: int | None = _spec(_optional(_check_count), None)
    initial_condition: tuple[float, ...] | None = _spec(_optional(_vector_checker(None, 1)), None)
    detail: str = _spec(_check_str, "")


@dataclass(frozen=True, kw_only=True)
class PlanRequest(Message):
    """Query payload of the planner's ``plan`` queryable.

    Parameters
    ----------
    request_id : str
        Chosen by the requester, echoed in the reply.
    initial_condition : tuple of floats or None
        The query, shape (K,), K >= 1 (left tip minus right tip, eq. 12); ``None`` together
        with ``from_measured``.
    planner : str or None
        Planner that must answer; ``None`` means the planner currently selected.
    n_steps : int or None
        Number of trajectory samples (>= 2); ``None`` means the planner's own setting.
    task : str
        Task whose model plans; empty means the only task the planner node serves.
    from_measured : bool
        Take the initial condition from the slave's newest measured tips (left minus right,
        eq. 12) instead of ``initial_condition`` (which must then be ``None``).
    """

    KIND: ClassVar[str] = "plan_request"
    request_id: str = _spec(_check_str)
    initial_condition: tuple[float, ...] | None = _spec(_optional(_vector_checker(None, 1)), None)
    planner: str | None = _spec(_optional(_check_str), None)
    n_steps: int | None = _spec(_optional(_int_checker(2)), None)
    # -- added with the planner node (issue 9); defaults keep older senders valid --
    task: str = _spec(_check_str, "")
    from_measured: bool = _spec(_check_bool, False)


@dataclass(frozen=True, kw_only=True, eq=False)
class TrajectoryMsg(Message):
    """A planned trajectory of tip positions for one or two arms.

    Parameters
    ----------
    times : ndarray of shape (N,)
        Seconds from the start of the motion, strictly increasing, N >= 1.
    states : ndarray of shape (N, D)
        Tip positions in metres, D = 3 * len(arms): columns x, y, z of ``arms[0]``, then of
        ``arms[1]`` (eq. 14 stacks the right then the left tip).
    arms : tuple of str
        Arm of each block of 3 columns, distinct, from :data:`ARMS`.
    planner : str
        Name of the planner that produced it.
    diagnostics : dict of str to float
        Scalars the planner reports (``plan_ms``, ``n_in_kernel``, ...).

    Notes
    -----
    On the wire ``times`` and ``states`` are ``bin`` of float64 little-endian (``states``
    flattened row-major) with an extra ``n_dims`` = D; decoding also accepts arrays of numbers.
    The arrays are read-only.
    """

    KIND: ClassVar[str] = "trajectory"
    times: np.ndarray = _spec(_check_array)  # noqa: RUF009 (a field)
    states: np.ndarray = _spec(_check_array)  # noqa: RUF009 (a field)
    arms: tuple[str, ...] = _spec(_ARM_LIST, ("right",))
    planner: str = _spec(_check_str, "")
    diagnostics: dict[str, float] = _spec(_FLOAT_MAP, factory=dict)  # noqa: RUF009 (a field)

    def __post_init__(self) -> None:
        states = self.states
        if isinstance(states, (list, tuple)) and states and isinstance(states[0], (list, tuple)):
            try:
                object.__setattr__(self, "states", np.array(states, dtype=np.float64))
            except (TypeError, ValueError) as exc:
                raise _err("wrong_type", "TrajectoryMsg.states", str(exc)) from None
        super().__post_init__()
        _check_trajectory(self.times, self.states, self.arms, type(self).__name__)

    @property
    def n_dims(self) -> int:
        """State dimension D."""
        return int(self.states.shape[1])

    @property
    def n_steps(self) -> int:
        """Number of samples N."""
        return int(self.times.shape[0])

    @classmethod
    def from_trajectory(
        cls, trajectory: Trajectory, arms: tuple[str, ...], planner: str = "", seq: int = 0
    ) -> TrajectoryMsg:
        """Build from a :class:`runtime.planning.Trajectory`.

        Only the finite scalar numbers of ``trajectory.diagnostics`` are kept (arrays such as
        ``weights`` are dropped; bools become 0.0 or 1.0).
        """
        diag = {
            str(k): float(v)
            for k, v in trajectory.diagnostics.items()
            if isinstance(v, (int, float, np.integer, np.floating)) and math.isfinite(float(v))
        }
        return cls(
            seq=seq,
            times=trajectory.times,
            states=trajectory.states,
            arms=tuple(arms),
            planner=planner,
            diagnostics=diag,
        )

    def to_trajectory(self) -> Trajectory:
        """The :class:`runtime.planning.Trajectory` it carries (diagnostics copied)."""
        return Trajectory(times=self.times, states=self.states, diagnostics=dict(self.diagnostics))

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        a, b = self.__dict__, other.__dict__
        return all(
            np.array_equal(a[k], b[k]) if isinstance(a[k], np.ndarray) else a[k] == b[k] for k in a
        )

    __hash__ = None  # type: ignore[assignment]

    def to_wire(self) -> dict[str, Any]:
        d = super().to_wire()
        d["times"] = np.ascontiguousarray(self.times, dtype="<f8").tobytes()
        d["n_dims"] = self.n_dims
        d["states"] = np.ascontiguousarray(self.states, dtype="<f8").tobytes()
        d["arms"] = list(self.arms)
        return d

    @classmethod
    def from_wire(cls, obj: dict[Any, Any], where: str = "") -> TrajectoryMsg:
        where = where or cls.__name__
        if "n_dims" not in obj:
            raise _err("missing_field", f"{where}.n_dims", "missing")
        n_dims = _int_checker(1)(obj["n_dims"], f"{where}.n_dims")
        msg = super().from_wire(obj, where)
        states = msg.states
        if states.size % n_dims:
            raise _err(
                "bad_length", f"{where}.states", f"{states.size} values not a multiple of {n_dims}"
            )
        states = states.reshape(-1, n_dims)
        _check_trajectory(msg.times, states, msg.arms, where)
        msg.__dict__["states"] = states
        return msg


def _check_trajectory(
    times: np.ndarray, states: np.ndarray, arms: tuple[str, ...], where: str
) -> None:
    """Check shapes and monotonicity of a trajectory, making its arrays read-only."""
    if times.ndim != 1 or times.size < 1:
        raise _err(
            "bad_length", f"{where}.times", f"expected shape (N,), N >= 1, got {times.shape}"
        )
    if not np.isfinite(times).all():
        i = int(np.argmin(np.isfinite(times)))
        raise _err("not_finite", f"{where}.times[{i}]", f"{times[i]!r} is not finite")
    if states.ndim != 2:
        raise _err("bad_length", f"{where}.states", f"expected shape (N, D), got {states.shape}")
    if not np.isfinite(states).all():
        i, j = (int(k) for k in np.argwhere(~np.isfinite(states))[0])
        raise _err("not_finite", f"{where}.states[{i}, {j}]", f"{states[i, j]!r} is not finite")
    if states.shape[0] != times.shape[0]:
        raise _err(
            "bad_length", f"{where}.states", f"{states.shape[0]} rows for {times.shape[0]} times"
        )
    if states.shape[1] != 3 * len(arms):
        raise _err(
            "bad_length",
            f"{where}.states",
            f"{states.shape[1]} columns, expected 3 per arm for arms {arms}",
        )
    steps = np.diff(times)
    if (steps <= 0).any():
        i = int(np.argmax(steps <= 0)) + 1
        raise _err("bad_value", f"{where}.times[{i}]", "times must strictly increase")
    times.flags.writeable = False
    states.flags.writeable = False


def _check_trajectory_msg(value: Any, where: str) -> TrajectoryMsg:
    if isinstance(value, TrajectoryMsg):
        return value
    if type(value) is not dict:
        raise _err("wrong_type", where, f"expected a trajectory map, got {type(value).__name__}")
    return _from_map(value, TrajectoryMsg, where)  # type: ignore[return-value]


_OPT_TRAJECTORY = _optional(_check_trajectory_msg)


@dataclass(frozen=True, kw_only=True)
class PlanReply(Message):
    """Reply of the planner's ``plan`` queryable.

    Parameters
    ----------
    request_id : str
        The ``request_id`` of the :class:`PlanRequest`.
    ok : bool
        True when ``trajectory`` holds the plan.
    error : str
        Why planning failed (empty when ``ok``).
    trajectory : TrajectoryMsg or None
        The plan; on the wire a complete trajectory map (with its own ``v`` and ``kind``).
    code : str
        Empty when ``ok``; else what failed, an identifier (see :data:`PLAN_ERROR_CODES`).
    task : str
        The task planned for (empty when the request named none and none could be chosen).
    initial_condition : tuple of floats or None
        The initial condition planned from (the request's, or the measured one), shape (K,).
    planner : str
        Name of the planner that answered.
    params : dict of str to bool, int, float, str or None
        Its parameters (``None``: chosen automatically at fit time).
    plan_ms : float
        Planning time in the planner node (ms), from the request's arrival to the plan.
    weights : tuple of floats
        Equivalent weight of each training demonstration in the plan, shape (M,).
    n_in_kernel : int or None
        Demonstrations in the planner's kernel (``None`` when the planner has no kernel).
    nearest_distance : float or None
        Distance from the initial condition to the nearest training initial condition.
    coverage_radius : float or None
        Largest ``nearest_distance`` the node accepts for this task (``None``: unchecked).
    min_demo_duration_s : float or None
        Duration of the shortest demonstration of the task's model (s).
    n_demos : int
        Demonstrations in the task's model (0 when unknown).
    """

    KIND: ClassVar[str] = "plan_reply"
    request_id: str = _spec(_check_str)
    ok: bool = _spec(_check_bool)
    error: str = _spec(_check_str, "")
    trajectory: TrajectoryMsg | None = _spec(_OPT_TRAJECTORY, None)  # noqa: RUF009 (a field)
    # -- added with the planner node (issue 9); defaults keep older senders valid --
    code: str = _spec(_check_code, "")
    task: str = _spec(_check_str, "")
    initial_condition: tuple[float, ...] | None = _spec(_optional(_vector_checker(None, 1)), None)
    planner: str = _spec(_check_str, "")
    params: dict[str, Any] = _spec(_OPT_SCALAR_MAP, factory=dict)  # noqa: RUF009 (a field)
    plan_ms: float = _spec(_check_float, 0.0)
    weights: tuple[float, ...] = _spec(_vector_checker(None), ())
    n_in_kernel: int | None = _spec(_optional(_check_count), None)
    nearest_distance: float | None = _spec(_optional(_check_float), None)
    coverage_radius: float | None = _spec(_optional(_check_float), None)
    min_demo_duration_s: float | None = _spec(_optional(_check_float), None)
    n_demos: int = _spec(_check_count, 0)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.ok and self.trajectory is None:
            raise _err("bad_value", f"{type(self).__name__}.trajectory", "ok reply without one")

    def to_wire(self) -> dict[str, Any]:
        d = super().to_wire()
        if self.trajectory is not None:
            d["trajectory"] = self.trajectory.to_wire()
        return d


@dataclass(frozen=True, kw_only=True)
class PlannerSelect(Message):
    """Query payload of the planner's ``select`` queryable: swap the planner at run time.

    Parameters
    ----------
    request_id : str
        Echoed in the :class:`Ack`.
    planner : str
        Registered planner name (entry point ``lfd.planners``).
    params : dict of str to bool, int, float or str
        Constructor parameters of the planner.
    model_path : str or None
        A saved model (``.npz``) to load instead of fitting; ``None`` to fit on the
        planner node's demonstrations.
    """

    KIND: ClassVar[str] = "planner_select"
    request_id: str = _spec(_check_str)
    planner: str = _spec(_check_str)
    params: dict[str, Any] = _spec(_SCALAR_MAP, factory=dict)  # noqa: RUF009 (a field)
    model_path: str | None = _spec(_optional(_check_str), None)


@dataclass(frozen=True, kw_only=True)
class Ack(Message):
    """Generic reply to a command query (e.g. :class:`PlannerSelect`).

    Parameters
    ----------
    request_id : str
        The request's ``request_id``.
    ok : bool
        Whether the command succeeded.
    error : str
        Why it failed (empty when ``ok``).
    """

    KIND: ClassVar[str] = "ack"
    request_id: str = _spec(_check_str)
    ok: bool = _spec(_check_bool)
    error: str = _spec(_check_str, "")


@dataclass(frozen=True, kw_only=True)
class Stats(Message):
    """Statistics of one node, published at 1 Hz.

    The loop fields mirror :class:`runtime.control.loop.LoopStatsSnapshot`; a node without a
    fixed-rate loop leaves them at 0.

    Parameters
    ----------
    node : str
        Node name.
    rate_hz : float
        Nominal rate of the node's fixed-rate loop in Hz (0 when it has none).
    ticks : int
        Loop iterations since the statistics were last reset.
    overruns : int
        Ticks that started after their deadline had passed.
    skipped : int
        Ticks skipped to catch up after a stall.
    late_ticks : int
        Ticks that ran more than 1 ms after their deadline.
    lateness_p50_ns, lateness_p99_ns, lateness_max_ns : int
        Lateness of the ticks (actual start minus deadline), in nanoseconds.
    jitter_p50_ns, jitter_p99_ns, jitter_max_ns : int
        Period jitter ``|dt - T|`` between consecutive ticks, in nanoseconds.
    counters : dict of str to int
        Other counts (``received``, ``rejected.wrong_type``, ...).
    gauges : dict of str to float
        Other finite values (``cpu_fraction``, ``queue_depth``, ...).
    """

    KIND: ClassVar[str] = "stats"
    node: str = _spec(_check_name)
    rate_hz: float = _spec(_check_float, 0.0)
    ticks: int = _spec(_check_count, 0)
    overruns: int = _spec(_check_count, 0)
    skipped: int = _spec(_check_count, 0)
    late_ticks: int = _spec(_check_count, 0)
    lateness_p50_ns: int = _spec(_check_int, 0)
    lateness_p99_ns: int = _spec(_check_int, 0)
    lateness_max_ns: int = _spec(_check_int, 0)
    jitter_p50_ns: int = _spec(_check_int, 0)
    jitter_p99_ns: int = _spec(_check_int, 0)
    jitter_max_ns: int = _spec(_check_int, 0)
    counters: dict[str, int] = _spec(_INT_MAP, factory=dict)  # noqa: RUF009 (a field)
    gauges: dict[str, float] = _spec(_FLOAT_MAP, factory=dict)  # noqa: RUF009 (a field)

    @classmethod
    def from_loop(
        cls,
        node: str,
        snapshot: Any,
        counters: Mapping[str, int] | None = None,
        gauges: Mapping[str, float] | None = None,
        seq: int = 0,
    ) -> Stats:
        """Build from a :class:`runtime.control.loop.LoopStatsSnapshot` (or ``None``: no loop).

        ``cpu_fraction`` and ``spin_fraction`` of the snapshot are added to ``gauges``.
        """
        g = dict(gauges or {})
        loop: dict[str, Any] = {}
        if snapshot is not None:
            for name in ("cpu_fraction", "spin_fraction"):
                g.setdefault(name, getattr(snapshot, name))
            loop = {
                "rate_hz": snapshot.rate_hz,
                "ticks": snapshot.ticks,
                "overruns": snapshot.overruns,
                "skipped": snapshot.skipped,
                "late_ticks": snapshot.late_over_1ms,
                "lateness_p50_ns": snapshot.lateness_p50_ns,
                "lateness_p99_ns": snapshot.lateness_p99_ns,
                "lateness_max_ns": snapshot.lateness_max_ns,
                "jitter_p50_ns": snapshot.jitter_p50_ns,
                "jitter_p99_ns": snapshot.jitter_p99_ns,
                "jitter_max_ns": snapshot.jitter_max_ns,
            }
        return cls(seq=seq, node=node, counters=dict(counters or {}), gauges=g, **loop)


@dataclass(frozen=True, kw_only=True)
class FaultEvent(Message):
    """A fault detected by a node (published when it happens).

    Parameters
    ----------
    node : str
        Node that detected it.
    code : str
        Identifier, see :data:`FAULT_CODES` (``"collision"``, ``"watchdog"``, ...).
    severity : {"info", "warning", "error", "fatal"}
    arm : {"right", "left"} or None
        Arm concerned, if any.
    detail : str
        Free text.
    """

    KIND: ClassVar[str] = "fault"
    node: str = _spec(_check_name)
    code: str = _spec(_check_ident)
    severity: str = _spec(_choice_checker(SEVERITIES), "error")
    arm: str | None = _spec(_optional(_check_arm), None)
    detail: str = _spec(_check_str, "")


@dataclass(frozen=True, kw_only=True)
class OperatingState(Message):
    """CRTK operating state of a component, published on every change.

    Parameters
    ----------
    node : str
        Component (node) name.
    state : {"DISABLED", "ENABLED", "PAUSED", "FAULT"}
    is_busy : bool
        True while executing a motion (e.g. a trajectory).
    detail : str
        Free text (why it changed).
    """

    KIND: ClassVar[str] = "operating_state"
    node: str = _spec(_check_name)
    state: str = _spec(_choice_checker(OPERATING_STATES))
    is_busy: bool = _spec(_check_bool, False)
    detail: str = _spec(_check_str, "")


@dataclass(frozen=True, kw_only=True)
class Heartbeat(Message):
    """Periodic sign of life of a node, published at 1 Hz.

    Parameters
    ----------
    node : str
        Node name.
    uptime_s : float
        Seconds since the node started.
    state : {"DISABLED", "ENABLED", "PAUSED", "FAULT"}
        Current CRTK operating state.
    """

    KIND: ClassVar[str] = "heartbeat"
    node: str = _spec(_check_name)
    uptime_s: float = _spec(_check_float)
    state: str = _spec(_choice_checker(OPERATING_STATES), "ENABLED")


# --------------------------------------------------------------------------------------------
# encode / decode
# --------------------------------------------------------------------------------------------


def encode(msg: Message) -> bytes:
    """Pack a message into its msgpack payload.

    Parameters
    ----------
    msg : Message
        Any message instance (validated when it was built).

    Returns
    -------
    bytes
    """
    if not isinstance(msg, Message) or not msg.KIND:
        raise TypeError(f"encode expects a message instance, got {type(msg).__name__}")
    return msgpack.packb(msg.to_wire(), use_bin_type=True)


_unpackb = msgpack.unpackb


def decode(payload: bytes | bytearray | memoryview, expected: type[M] | str | None = None) -> M:
    """Unpack and validate a payload.

    Parameters
    ----------
    payload : bytes-like
        msgpack bytes as produced by :func:`encode`.
    expected : message class, KIND string or None
        When given, a payload of another kind raises ``wrong_kind``.

    Returns
    -------
    Message
        An instance of the class named by the payload's ``kind``.

    Raises
    ------
    MessageError
        With ``reason`` in :data:`REASONS`.
    """
    try:
        obj = _unpackb(payload, raw=False)
    except Exception as exc:  # msgpack raises several unrelated exception types
        what = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        raise MessageError("not_msgpack", f"payload: not valid msgpack ({what})") from None
    if type(obj) is not dict:
        raise MessageError("not_a_map", f"payload: expected a map, got {type(obj).__name__}")
    return _from_map(obj, expected, "")  # type: ignore[return-value]


def _from_map(obj: dict[Any, Any], expected: type[Message] | str | None, where: str) -> Message:
    v = obj.get("v", MISSING)
    prefix = f"{where}." if where else ""
    if v is MISSING:
        raise _err("missing_field", f"{prefix}v", "missing schema version")
    if type(v) is not int or v != SCHEMA_VERSION:
        raise _err("bad_version", f"{prefix}v", f"schema version {v!r}, expected {SCHEMA_VERSION}")
    kind = obj.get("kind", MISSING)
    if kind is MISSING:
        raise _err("missing_field", f"{prefix}kind", "missing")
    cls = _REGISTRY.get(kind) if type(kind) is str else None
    if cls is None:
        if type(kind) is not str:
            raise _err(
                "wrong_type", f"{prefix}kind", f"expected a string, got {type(kind).__name__}"
            )
        raise _err("unknown_kind", f"{prefix}kind", f"unknown message kind {kind!r}")
    if expected is not None and cls is not expected and kind != expected:
        want = expected if isinstance(expected, str) else expected.KIND
        raise _err("wrong_kind", f"{prefix}kind", f"got {kind!r}, expected {want!r}")
    return cls.from_wire(obj, where or cls.__name__)


# --------------------------------------------------------------------------------------------
# Counting rejected payloads
# --------------------------------------------------------------------------------------------


class RejectCounter:
    """Count rejected payloads per (key, reason) and log them with rate limiting.

    The first rejection of each (key, reason) is logged at WARNING at once; later ones at
    most once per ``interval_s`` for that pair, with the count so far. Thread-safe.

    Parameters
    ----------
    logger : logging.Logger or None
        Where to log (default: this module's logger).
    interval_s : float
        Minimum time between two log lines for the same (key, reason), in seconds.
    clock : callable returning float seconds
        Monotonic clock, injectable for tests.
    """

    def __init__(
        self,
        logger: logging.Logger | None = None,
        interval_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (isinstance(interval_s, (int, float)) and math.isfinite(interval_s)) or (
            interval_s < 0
        ):
            raise ValueError(f"RejectCounter.interval_s: expected >= 0 seconds, got {interval_s!r}")
        self._log = logger or log
        self._interval = float(interval_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._counts: dict[tuple[str, str], int] = {}
        self._next_log: dict[tuple[str, str], float] = {}

    def record(self, key: str, error: BaseException) -> int:
        """Count one rejected payload on ``key``; return the count for (key, reason).

        Parameters
        ----------
        key : str
            Key expression the payload arrived on.
        error : MessageError or other exception
            Why it was rejected; a non-:class:`MessageError` counts under its class name.
        """
        reason = error.reason if isinstance(error, MessageError) else type(error).__name__
        pair = (key, reason)
        now = self._clock()
        with self._lock:
            n = self._counts.get(pair, 0) + 1
            self._counts[pair] = n
            due = now >= self._next_log.get(pair, -math.inf)
            if due:
                self._next_log[pair] = now + self._interval
        if due:
            self._log.warning("rejected payload on %s (%s, %d so far): %s", key, reason, n, error)
        return n

    def counts(self) -> dict[tuple[str, str], int]:
        """Rejections so far per (key, reason)."""
        with self._lock:
            return dict(self._counts)

    def by_reason(self) -> dict[str, int]:
        """Rejections so far per reason, summed over keys."""
        out: dict[str, int] = {}
        for (_, reason), n in self.counts().items():
            out[reason] = out.get(reason, 0) + n
        return out

    def total(self) -> int:
        """Rejections so far."""
        with self._lock:
            return sum(self._counts.values())


# --------------------------------------------------------------------------------------------
# Planner node status (added with the planner node, issue 9)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class PlannerStatus(Message):
    """Reply of the planner's ``status`` queryable: what the planner node serves.

    The per-task arrays (``tasks``, ``sources``, ``n_demos``, ``min_demo_duration_s``,
    ``coverage_radius``) have one entry per task, in the same order.

    Parameters
    ----------
    node : str
        The planner node.
    planner : str
        Name of the planner serving every task.
    params : dict of str to bool, int, float, str or None
        Its parameters.
    tasks : tuple of str
        Tasks served.
    sources : tuple of str
        Where each task's model came from (``model:PATH``, ``sessions:DIR``,
        ``generated:PROVIDER``, followed by how it was obtained).
    n_demos : tuple of int
        Demonstrations in each task's model.
    min_demo_duration_s : tuple of floats
        Shortest demonstration of each task (s).
    coverage_radius : tuple of floats
        Largest distance to the nearest training initial condition accepted per task
        (0: not checked).
    swaps : int
        Successful planner swaps since the start.
    plans_served, plans_refused : int
        Plan requests answered with a plan, and with an error.
    selecting : bool
        A swap is being prepared (plans are meanwhile served by the current planner).
    detail : str
        The outcome of the last swap attempt, free text.
    """

    KIND: ClassVar[str] = "planner_status"
    node: str = _spec(_check_name)
    planner: str = _spec(_check_str)
    params: dict[str, Any] = _spec(_OPT_SCALAR_MAP, factory=dict)  # noqa: RUF009 (a field)
    tasks: tuple[str, ...] = _spec(_str_tuple_checker(_check_str), ())
    sources: tuple[str, ...] = _spec(_str_tuple_checker(_check_str), ())
    n_demos: tuple[int, ...] = _spec(_str_tuple_checker(_check_count), ())
    min_demo_duration_s: tuple[float, ...] = _spec(_vector_checker(None), ())
    coverage_radius: tuple[float, ...] = _spec(_vector_checker(None), ())
    swaps: int = _spec(_check_count, 0)
    plans_served: int = _spec(_check_count, 0)
    plans_refused: int = _spec(_check_count, 0)
    selecting: bool = _spec(_check_bool, False)
    detail: str = _spec(_check_str, "")

    def __post_init__(self) -> None:
        super().__post_init__()
        self._check_lengths("PlannerStatus")

    @classmethod
    def from_wire(cls, obj: dict[Any, Any], where: str = "") -> PlannerStatus:
        msg = super().from_wire(obj, where)
        msg._check_lengths(where or cls.__name__)
        return msg

    def _check_lengths(self, where: str) -> None:
        n = len(self.tasks)
        for name in ("sources", "n_demos", "min_demo_duration_s", "coverage_radius"):
            got = len(getattr(self, name))
            if got != n:
                raise _err("bad_length", f"{where}.{name}", f"{got} entries for {n} tasks")


# --------------------------------------------------------------------------------------------
# Autonomous execution: the emergency stop (added with the executive; docs/protocol.md)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class EmergencyStop(Message):
    """Stop every arm now, jerk-limited; nothing moves again until a ``reset`` SessionEvent.

    Published on ``{prefix}/safety/estop`` by ``lfd estop``, ``lfd run`` (its terminal key and
    Ctrl-C) and the executive (on a FaultEvent of the slave or the interpolator).

    Parameters
    ----------
    source : str
        Who asked for it (a node name, ``lfd-estop``, ``lfd-run``): a node name.
    reason : str
        Why (free text).
    """

    KIND: ClassVar[str] = "estop"
    source: str = _spec(_check_name)
    reason: str = _spec(_check_str, "")
