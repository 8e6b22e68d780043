"""Every message type on the bus, its msgpack wire format and its validation.

A message is a frozen, keyword-only :class:`msgspec.Struct` with a class constant ``KIND``.
Its field types carry every constraint (``Literal`` sets, fixed-length tuples, bounds and
patterns via :class:`msgspec.Meta`), so msgspec checks a payload in C while it decodes it,
with one cached typed decoder per kind. Building a message from keywords validates it by
the same types (vectors become tuples of floats, numpy scalars Python ones, trajectories
read-only float64 arrays), so a message that exists is valid and :func:`encode` only packs it.

Wire format (schema version :data:`SCHEMA_VERSION`): one msgpack map whose keys are strings::

    {"v": 1, "kind": "master_pose", "seq": 12, "stamp_ns": 123456789, <fields...>}

- ``v``: schema version (int); a payload with another version is rejected (``bad_version``).
- ``kind``: the message type, the ``KIND`` of its class (also a field of every message).
- ``seq``: sequence number of the publisher for that key (int, 0 <= seq < 2**63).
- ``stamp_ns``: ``time.monotonic_ns()`` of the publishing host at publication (int >= 0).
- Vectors are msgpack arrays of float64; an integer element is accepted and read as a float.
  Floats are finite: the :data:`Float` type's bounds (+-DBL_MAX) refuse NaN and infinity.
- :class:`TrajectoryMsg` carries its large arrays as ``bin`` (float64 little-endian).
- A field with a default may be ``nil`` (when optional) or absent; unknown extra keys are
  ignored (forward compatibility within one schema version, see docs/protocol.md).

:func:`decode` validates everything and raises :class:`MessageError` whose ``reason`` is one of
:data:`REASONS`. :class:`RejectCounter` counts rejected payloads per key and reason and logs
them with rate limiting, so that an invalid payload is counted and dropped and never crashes
a node.

How to declare a new message
----------------------------
1. Subclass :class:`Message` with ``kw_only=True`` (msgspec does not inherit it), set
   ``KIND: ClassVar[str] = "my_kind"`` and redeclare ``kind: Literal["my_kind"]`` (the wire
   tag; it keeps its place after ``v``). The class registers itself under ``KIND``.
2. Declare the fields in wire order with the constrained types of this module: ``Float``
   (finite), ``Vec3``/``Quat``, ``FloatVec`` (length >= 1), ``Int64``, ``Count`` (>= 0),
   ``NodeName``, ``Ident``, ``Key`` (map keys), ``Literal[...]`` aliases (``Arm``, ...) for
   closed sets, ``T | None = None`` for an optional field. A field with a default may be
   absent on the wire. Never a bare ``float`` (it would let NaN through) nor a bare ``int``
   (msgpack allows up to 2**64 - 1).
3. A rule across fields goes in ``__post_init__`` (run on decode and on construction),
   raising ``_FieldError(reason, field, what)`` with ``field`` relative to the message
   (``"trajectory"``, ``"times[3]"``); the error users see names the full path.
4. Add its section to docs/protocol.md (tests compare the tables with the wire keys) and an
   example to tests/unit/test_messages.py and tests/property/test_messages_properties.py.
"""

from __future__ import annotations

import inspect
import logging
import math
import re
import sys
import threading
import time
import typing
from collections.abc import Callable, Mapping
from typing import Annotated, Any, ClassVar, Literal, TypeVar, get_args

import msgspec
import numpy as np
from msgspec import Meta

from runtime.planning import Trajectory

SCHEMA_VERSION = 1

_INT64_MAX = 2**63 - 1
_F64_MAX = sys.float_info.max

# --------------------------------------------------------------------------------------------
# Constrained field types: every check of a field lives in its type
# --------------------------------------------------------------------------------------------

Float = Annotated[float, Meta(ge=-_F64_MAX, le=_F64_MAX)]
"""A finite float64: NaN fails both bounds and +-infinity one (checked by msgspec in C)."""
Int64 = Annotated[int, Meta(ge=-(2**63), le=_INT64_MAX)]
Count = Annotated[int, Meta(ge=0, le=_INT64_MAX)]
Vec3 = tuple[Float, Float, Float]
Quat = tuple[Float, Float, Float, Float]
FloatVec = Annotated[tuple[Float, ...], Meta(min_length=1)]
Key = Annotated[str, Meta(min_length=1)]
"""A map key: a non-empty string."""
# ``$`` also matches before a final newline; ``(?!\n)`` refuses that one
NodeName = Annotated[str, Meta(pattern=r"^[A-Za-z0-9][A-Za-z0-9_\-]*$(?!\n)")]
Ident = Annotated[str, Meta(pattern=r"^[a-z][a-z0-9_]*$(?!\n)")]
IdentOrEmpty = Annotated[str, Meta(pattern=r"^([a-z][a-z0-9_]*)?$(?!\n)")]
Scalar = bool | Int64 | Float | str

Arm = Literal["right", "left"]
OperatingStateName = Literal["DISABLED", "ENABLED", "PAUSED", "FAULT"]
SessionEventName = Literal[
    "session_start",
    "session_end",
    "demo_start",
    "demo_end",
    "demo_abort",
    "reset",
    "execute_start",
    "execute_end",
    "planner_select",
]
Severity = Literal["info", "warning", "error", "fatal"]

ARMS: tuple[str, ...] = get_args(Arm)
"""Arm labels, in the order used by two-arm state vectors (right then left, eq. 14)."""

OPERATING_STATES: tuple[str, ...] = get_args(OperatingStateName)
"""CRTK operating states of a component."""

SESSION_EVENTS: tuple[str, ...] = get_args(SessionEventName)
"""Values of :attr:`SessionEvent.event` (``planner_select``: the planner node swapped its
planner; ``detail`` is a JSON object, see docs/protocol.md)."""

SEVERITIES: tuple[str, ...] = get_args(Severity)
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
    "too_large",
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
    "key_mismatch",
)
"""Every value of :attr:`MessageError.reason`, in the order :func:`decode` checks them
(``key_mismatch``, checked last by :meth:`runtime.bus.keys.Keys.decode`: a valid message on
a key that names another arm)."""

SMALL_MAX_BYTES = 64 * 2**10
"""Payload limit of every kind of a fixed size (a pose, a setpoint, an event: a few hundred
bytes, their free text included)."""
REPORT_MAX_BYTES = 2**20
"""Payload limit of Stats, PlannerStatus and PlanRequest (counters, lists and parameters)."""
TRAJECTORY_MAX_BYTES = 256 * 2**20
"""Payload limit of TrajectoryMsg and PlanReply (100 000 samples of 300 dimensions)."""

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


class _FieldError(ValueError):
    """A check of ``__post_init__``, a decode hook or construction failed at ``rel``, a field
    path relative to the value being checked (``"times[3]"``, ``""`` for the value itself).
    msgspec wraps it in a ValidationError whose path says where that value is."""

    def __init__(self, reason: str, rel: str, what: str) -> None:
        super().__init__(f"{reason}: {rel}: {what}")
        self.reason, self.rel, self.what = reason, rel, what


# --------------------------------------------------------------------------------------------
# float64 arrays (the trajectory's ``bin`` fields): the one custom field type
# --------------------------------------------------------------------------------------------


def _dec_hook(tp: type, obj: Any) -> Any:
    """msgspec decode hook of ``np.ndarray`` fields: ``bin`` f64le or an array of numbers."""
    if tp is not np.ndarray:
        raise NotImplementedError(f"no decoder for {tp!r}")
    if isinstance(obj, np.ndarray):  # msgspec.convert at construction: already prepared
        return obj
    if isinstance(obj, (bytes, bytearray, memoryview)):
        if len(obj) % 8:
            raise _FieldError("bad_length", "", f"{len(obj)} bytes is not a multiple of 8")
        return np.frombuffer(obj, dtype="<f8").astype(np.float64, copy=False)
    if isinstance(obj, list):
        try:
            return np.array(msgspec.convert(obj, tuple[float, ...]), dtype=np.float64)
        except msgspec.ValidationError as exc:
            text, at = _split(str(exc))
            raise _FieldError("wrong_type", at.removeprefix("$"), text) from None
    raise _FieldError("wrong_type", "", f"expected bin or an array, got {type(obj).__name__}")


def _enc_hook(obj: Any) -> Any:
    """msgspec encode hook: an ``np.ndarray`` travels as ``bin`` of float64 little-endian."""
    if isinstance(obj, np.ndarray):
        return memoryview(np.ascontiguousarray(obj, dtype="<f8")).cast("B")
    raise NotImplementedError(f"cannot encode {type(obj).__name__}")


def _as_f64(value: Any, rel: str, ndim: int) -> np.ndarray:
    """A float64 copy of ``value`` (ndarray, list or tuple, nested for ``ndim`` 2)."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "fiu":
            raise _FieldError(
                "wrong_type", rel, f"expected a numeric array, got dtype {value.dtype}"
            )
        return value.astype(np.float64)
    if isinstance(value, (list, tuple)):
        if ndim == 2 and value and isinstance(value[0], (list, tuple, np.ndarray)):
            try:
                return np.array(value, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise _FieldError("wrong_type", rel, str(exc)) from None
        try:
            return _dec_hook(np.ndarray, _plain(list(value), rel))
        except _FieldError as exc:
            raise _FieldError(exc.reason, rel + exc.rel, exc.what) from None
    raise _FieldError("wrong_type", rel, f"expected an array, got {type(value).__name__}")


# --------------------------------------------------------------------------------------------
# Message base, construction and registry
# --------------------------------------------------------------------------------------------

M = TypeVar("M", bound="Message")
_REGISTRY: dict[str, type[Message]] = {}
_PLAIN = frozenset({float, int, str, bool, type(None)})
_KEYWORDS: dict[type, frozenset[str]] = {}  # the construction keywords of each class


def _plain(value: Any, where: str) -> Any:
    """``value`` with numpy arrays and scalars made Python lists and scalars."""
    t = type(value)
    if t in _PLAIN:
        return value
    if t is tuple or t is list:
        for x in value:
            if type(x) not in _PLAIN:
                return [_plain(x, where) for x in value]
        return value
    if isinstance(value, np.ndarray):
        if value.ndim != 1:
            raise _FieldError("bad_length", where, f"expected a 1-D array, got shape {value.shape}")
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {k: _plain(v, where) for k, v in value.items()}
    return value


class _Default:
    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text


class _MessageMeta(msgspec.StructMeta):
    """Keyword construction of a message validates it like a decoded payload."""

    def __call__(cls, **kwargs: Any) -> Any:
        return cls._build(kwargs)

    @property
    def __signature__(cls) -> inspect.Signature:
        """The keywords of construction: not the fields it sets itself (``v``, ``kind``, ...)."""
        sig = msgspec.StructMeta.__dict__["__signature__"].__get__(cls, type(cls))
        defaults = {"seq": 0, "stamp_ns": _Default("time.monotonic_ns()")}
        params = [
            p.replace(default=defaults[p.name]) if p.name in defaults else p
            for p in sig.parameters.values()
            if p.name not in cls._DERIVED
        ]
        return sig.replace(parameters=params)


class Message(msgspec.Struct, metaclass=_MessageMeta, frozen=True, kw_only=True):
    """Base of every message: the fields common to all of them.

    Parameters
    ----------
    seq : int
        Sequence number of the publisher on its key (0 <= seq < 2**63), default 0.
    stamp_ns : int
        ``time.monotonic_ns()`` at publication, in nanoseconds; defaults to now.

    Notes
    -----
    ``v`` (the schema version) and ``kind`` (``KIND``) are fields too, set by construction
    and required on the wire, as ``seq`` and ``stamp_ns`` are.
    """

    KIND: ClassVar[str] = ""
    MAX_BYTES: ClassVar[int] = SMALL_MAX_BYTES
    """Largest payload of this kind that :func:`decode` reads and :func:`encode` writes."""
    _RAW: ClassVar[frozenset[str]] = frozenset()  # fields _plain leaves alone (arrays)
    _DERIVED: ClassVar[frozenset[str]] = frozenset({"v", "kind"})  # set by _build, not given

    v: Literal[1]
    kind: str
    seq: Count
    stamp_ns: Count
    tick: Count | msgspec.UnsetType = msgspec.UNSET
    """Simulated time only: the tick of the sim clock in which the message was published
    (absent on the wire otherwise, see docs/protocol.md, "Simulated time")."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.KIND:
            if cls.KIND in _REGISTRY and _REGISTRY[cls.KIND].__qualname__ != cls.__qualname__:
                raise TypeError(f"message kind {cls.KIND!r} registered twice")
            _REGISTRY[cls.KIND] = cls

    @classmethod
    def _build(cls: type[M], kwargs: dict[str, Any]) -> M:
        """The message of these keyword arguments, validated by msgspec like a payload."""
        name = cls.__name__
        if not cls.KIND:
            raise TypeError(f"{name} is not a message kind (it has no KIND)")
        init = _KEYWORDS.get(cls)
        if init is None:
            init = _KEYWORDS[cls] = frozenset(cls.__struct_fields__) - cls._DERIVED
        d: dict[str, Any] = {"v": SCHEMA_VERSION, "kind": cls.KIND, "seq": 0}
        raw = cls._RAW
        try:
            for key, value in kwargs.items():
                if key not in init:
                    raise TypeError(f"{name}() got an unexpected keyword argument {key!r}")
                d[key] = value if type(value) in _PLAIN or key in raw else _plain(value, key)
            if "stamp_ns" not in d:
                d["stamp_ns"] = time.monotonic_ns()
            cls._prepare(d)
            return msgspec.convert(d, cls, dec_hook=_dec_hook)
        except _FieldError as exc:
            raise _err(exc.reason, _join(name, exc.rel), exc.what) from None
        except msgspec.ValidationError as exc:
            raise _explain(exc, cls, d) from None

    @classmethod
    def _prepare(cls, d: dict[str, Any]) -> None:
        """Adjust the keyword arguments ``d`` in place before validation (override)."""

    def stamped(self: M, seq: int, stamp_ns: int | None = None, tick: int | None = None) -> M:
        """A copy with a new ``seq`` and ``stamp_ns`` (now by default), and ``tick`` when given.

        Parameters
        ----------
        seq : int
            New sequence number (0 <= seq < 2**63).
        stamp_ns : int or None
            New ``time.monotonic_ns()`` stamp; ``None`` means now.
        tick : int or None
            The sim clock's tick (simulated time only); ``None`` keeps the message's own.
        """
        name = type(self).__name__
        seq = _count(seq, f"{name}.seq")
        stamp = time.monotonic_ns() if stamp_ns is None else _count(stamp_ns, f"{name}.stamp_ns")
        if tick is None:
            return msgspec.structs.replace(self, seq=seq, stamp_ns=stamp)
        return msgspec.structs.replace(self, seq=seq, stamp_ns=stamp, tick=tick)


def _count(value: Any, where: str) -> int:
    if type(value) is not int:
        if not isinstance(value, np.integer):
            raise _err("wrong_type", where, f"expected an integer, got {type(value).__name__}")
        value = int(value)
    if not 0 <= value <= _INT64_MAX:
        raise _err("bad_value", where, f"{value} outside [0, {_INT64_MAX}]")
    return value


def message_types() -> dict[str, type[Message]]:
    """Every message class by ``KIND``."""
    return dict(_REGISTRY)


# --------------------------------------------------------------------------------------------
# Message types
# --------------------------------------------------------------------------------------------


class MasterPose(Message, kw_only=True):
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
    kind: Literal["master_pose"]
    arm: Arm
    position: Vec3
    orientation: Quat = (0.0, 0.0, 0.0, 1.0)
    clutch: bool = False
    grip: Float = 0.0


class Setpoint(Message, kw_only=True):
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
    kind: Literal["setpoint"]
    arm: Arm
    position: Vec3
    velocity: Vec3 = (0.0, 0.0, 0.0)
    acceleration: Vec3 | None = None
    orientation: Quat = (0.0, 0.0, 0.0, 1.0)
    source: Ident = "teleop"


class SlaveState(Message, kw_only=True):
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
    kind: Literal["slave_state"]
    arm: Arm
    position: Vec3
    orientation: Quat = (0.0, 0.0, 0.0, 1.0)
    joint_positions: Vec3
    joint_velocities: Vec3 = (0.0, 0.0, 0.0)
    setpoint_position: Vec3
    operating_state: OperatingStateName = "ENABLED"


class SessionEvent(Message, kw_only=True):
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
    kind: Literal["session_event"]
    event: SessionEventName
    task: str = ""
    demo_index: Count | None = None
    initial_condition: FloatVec | None = None
    detail: str = ""


class PlanRequest(Message, kw_only=True):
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
    MAX_BYTES: ClassVar[int] = REPORT_MAX_BYTES
    kind: Literal["plan_request"]
    request_id: str
    initial_condition: FloatVec | None = None
    planner: str | None = None
    n_steps: Annotated[int, Meta(ge=2, le=_INT64_MAX)] | None = None
    # -- added with the planner node (issue 9); defaults keep older senders valid --
    task: str = ""
    from_measured: bool = False


class TrajectoryMsg(Message, kw_only=True, eq=False):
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
    flattened row-major) with an extra ``n_dims`` = D, written last; decoding also accepts
    arrays of numbers. The arrays are read-only. ``n_dims`` is set from ``states`` when
    building one.
    """

    KIND: ClassVar[str] = "trajectory"
    MAX_BYTES: ClassVar[int] = TRAJECTORY_MAX_BYTES
    _RAW: ClassVar[frozenset[str]] = frozenset({"times", "states"})
    _DERIVED: ClassVar[frozenset[str]] = frozenset({"v", "kind", "n_dims"})
    kind: Literal["trajectory"]
    times: np.ndarray
    states: np.ndarray
    arms: Annotated[tuple[Arm, ...], Meta(min_length=1)] = ("right",)
    planner: str = ""
    diagnostics: dict[Key, Float] = {}
    n_dims: Annotated[int, Meta(ge=1, le=_INT64_MAX)]

    @classmethod
    def _prepare(cls, d: dict[str, Any]) -> None:
        if "times" in d:
            d["times"] = _as_f64(d["times"], "times", 1)
        if "states" in d:
            states = d["states"] = _as_f64(d["states"], "states", 2)
            if states.ndim != 2:
                raise _FieldError(
                    "bad_length", "states", f"expected shape (N, D), got {states.shape}"
                )
            d["n_dims"] = max(states.shape[1], 1)

    def __post_init__(self) -> None:
        times, states, arms = self.times, self.states, self.arms
        if states.ndim == 1:  # from the wire: n_dims values per row
            if states.size % self.n_dims:
                raise _FieldError(
                    "bad_length", "states", f"{states.size} values not a multiple of {self.n_dims}"
                )
            states = states.reshape(-1, self.n_dims)
            TrajectoryMsg.states.__set__(self, states)  # type: ignore[attr-defined]
        _check_trajectory(times, states, arms)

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
        return all(
            np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b
            for a, b in zip(
                msgspec.structs.astuple(self), msgspec.structs.astuple(other), strict=True
            )
        )

    __hash__ = None  # type: ignore[assignment]


def _check_trajectory(times: np.ndarray, states: np.ndarray, arms: tuple[str, ...]) -> None:
    """Check shapes, finiteness and monotonicity of a trajectory; make its arrays read-only."""
    if times.ndim != 1 or times.size < 1:
        raise _FieldError("bad_length", "times", f"expected shape (N,), N >= 1, got {times.shape}")
    if not np.isfinite(times).all():
        i = int(np.argmin(np.isfinite(times)))
        raise _FieldError("not_finite", f"times[{i}]", f"{times[i]!r} is not finite")
    if states.ndim != 2:
        raise _FieldError("bad_length", "states", f"expected shape (N, D), got {states.shape}")
    if not np.isfinite(states).all():
        i, j = (int(k) for k in np.argwhere(~np.isfinite(states))[0])
        raise _FieldError("not_finite", f"states[{i}, {j}]", f"{states[i, j]!r} is not finite")
    if states.shape[0] != times.shape[0]:
        raise _FieldError(
            "bad_length", "states", f"{states.shape[0]} rows for {times.shape[0]} times"
        )
    if states.shape[1] != 3 * len(arms):
        raise _FieldError(
            "bad_length", "states", f"{states.shape[1]} columns, expected 3 per arm for arms {arms}"
        )
    if len(set(arms)) != len(arms):
        raise _FieldError("bad_value", "arms", f"duplicate items in {arms}")
    steps = np.diff(times)
    if (steps <= 0).any():
        i = int(np.argmax(steps <= 0)) + 1
        raise _FieldError("bad_value", f"times[{i}]", "times must strictly increase")
    times.flags.writeable = False
    states.flags.writeable = False


class PlanReply(Message, kw_only=True):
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
    MAX_BYTES: ClassVar[int] = TRAJECTORY_MAX_BYTES
    kind: Literal["plan_reply"]
    request_id: str
    ok: bool
    error: str = ""
    trajectory: TrajectoryMsg | None = None
    # -- added with the planner node (issue 9); defaults keep older senders valid --
    code: IdentOrEmpty = ""
    task: str = ""
    initial_condition: FloatVec | None = None
    planner: str = ""
    params: dict[Key, Scalar | None] = {}
    plan_ms: Float = 0.0
    weights: tuple[Float, ...] = ()
    n_in_kernel: Count | None = None
    nearest_distance: Float | None = None
    coverage_radius: Float | None = None
    min_demo_duration_s: Float | None = None
    n_demos: Count = 0

    def __post_init__(self) -> None:
        if self.ok and self.trajectory is None:
            raise _FieldError("bad_value", "trajectory", "ok reply without one")


class PlannerSelect(Message, kw_only=True):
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
    kind: Literal["planner_select"]
    request_id: str
    planner: str
    params: dict[Key, Scalar] = {}
    model_path: str | None = None


class Ack(Message, kw_only=True):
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
    kind: Literal["ack"]
    request_id: str
    ok: bool
    error: str = ""


class Stats(Message, kw_only=True):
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
    tick_p50_ns, tick_p99_ns, tick_max_ns : int
        Duration of the loop's tick (its body: from the tick's start until the loop waits
        again), in nanoseconds; a tick longer than the period makes the next one overrun.
    lateness_p999_ns, jitter_p999_ns : int
        99.9th percentiles of the lateness and of the period jitter, in nanoseconds.
    miss_run_max : int
        Longest run of consecutive missed deadlines (overrun ticks, each with the ticks it
        skipped).
    counters : dict of str to int
        Other counts (``received``, ``rejected.wrong_type``, ...).
    gauges : dict of str to float
        Other finite values (``cpu_fraction``, ``queue_depth``, ...).
    """

    KIND: ClassVar[str] = "stats"
    MAX_BYTES: ClassVar[int] = REPORT_MAX_BYTES
    kind: Literal["stats"]
    node: NodeName
    rate_hz: Float = 0.0
    ticks: Count = 0
    overruns: Count = 0
    skipped: Count = 0
    late_ticks: Count = 0
    lateness_p50_ns: Int64 = 0
    lateness_p99_ns: Int64 = 0
    lateness_max_ns: Int64 = 0
    jitter_p50_ns: Int64 = 0
    jitter_p99_ns: Int64 = 0
    jitter_max_ns: Int64 = 0
    tick_p50_ns: Int64 = 0
    tick_p99_ns: Int64 = 0
    tick_max_ns: Int64 = 0
    lateness_p999_ns: Int64 = 0
    jitter_p999_ns: Int64 = 0
    miss_run_max: Count = 0
    counters: dict[Key, Int64] = {}
    gauges: dict[Key, Float] = {}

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

        ``cpu_fraction`` and ``spin_fraction`` of the snapshot are added to ``gauges``, its
        ``triggered`` ticks to ``counters`` as ``loop.triggered``.
        """
        g = dict(gauges or {})
        c = dict(counters or {})
        loop: dict[str, Any] = {}
        if snapshot is not None:
            for name in ("cpu_fraction", "spin_fraction"):
                g.setdefault(name, getattr(snapshot, name))
            c.setdefault("loop.triggered", getattr(snapshot, "triggered", 0))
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
                "tick_p50_ns": getattr(snapshot, "tick_p50_ns", 0),
                "tick_p99_ns": getattr(snapshot, "tick_p99_ns", 0),
                "tick_max_ns": getattr(snapshot, "tick_max_ns", 0),
                "lateness_p999_ns": getattr(snapshot, "lateness_p999_ns", 0),
                "jitter_p999_ns": getattr(snapshot, "jitter_p999_ns", 0),
                "miss_run_max": getattr(snapshot, "miss_run_max", 0),
            }
        return cls(seq=seq, node=node, counters=c, gauges=g, **loop)


class FaultEvent(Message, kw_only=True):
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
    kind: Literal["fault"]
    node: NodeName
    code: Ident
    severity: Severity = "error"
    arm: Arm | None = None
    detail: str = ""


class OperatingState(Message, kw_only=True):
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
    kind: Literal["operating_state"]
    node: NodeName
    state: OperatingStateName
    is_busy: bool = False
    detail: str = ""


class Heartbeat(Message, kw_only=True):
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
    kind: Literal["heartbeat"]
    node: NodeName
    uptime_s: Float
    state: OperatingStateName = "ENABLED"


class PlannerStatus(Message, kw_only=True):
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
    MAX_BYTES: ClassVar[int] = REPORT_MAX_BYTES
    kind: Literal["planner_status"]
    node: NodeName
    planner: str
    params: dict[Key, Scalar | None] = {}
    tasks: tuple[str, ...] = ()
    sources: tuple[str, ...] = ()
    n_demos: tuple[Count, ...] = ()
    min_demo_duration_s: tuple[Float, ...] = ()
    coverage_radius: tuple[Float, ...] = ()
    swaps: Count = 0
    plans_served: Count = 0
    plans_refused: Count = 0
    selecting: bool = False
    detail: str = ""

    def __post_init__(self) -> None:
        n = len(self.tasks)
        for name in ("sources", "n_demos", "min_demo_duration_s", "coverage_radius"):
            got = len(getattr(self, name))
            if got != n:
                raise _FieldError("bad_length", name, f"{got} entries for {n} tasks")


# --------------------------------------------------------------------------------------------
# encode / decode
# --------------------------------------------------------------------------------------------

_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)
_DECODERS: dict[Any, tuple[Callable[[Any], Any], type[Message]]] = {}
"""``expected`` (a registered class or its KIND) -> (its typed decoder's decode, the class)."""


class _Head(msgspec.Struct):
    """The two keys :func:`decode` reads first when it does not know the kind."""

    v: Any = msgspec.UNSET
    kind: Any = msgspec.UNSET


_HEAD = msgspec.msgpack.Decoder(_Head)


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
    payload = _ENCODER.encode(msg)
    if len(payload) > msg.MAX_BYTES:
        raise _too_large(len(payload), type(msg))
    return payload


def _too_large(n: int, cls: type[Message]) -> MessageError:
    return MessageError(
        "too_large", f"payload: {n} bytes, above the {cls.__name__} limit of {cls.MAX_BYTES}"
    )


_DECODER_LOCK = threading.Lock()


def _decoder(cls: type[Message]) -> tuple[Callable[[Any], Any], type[Message]]:
    """The cached typed decoder of ``cls``. Every registered kind's is built when this module
    is imported (see the end of the module), because building a msgspec Decoder while another
    thread decodes is not safe: two Zenoh callback threads of one node, one building the first
    SlaveState decoder while the other decoded, crashed nodes with SIGSEGV (interpolator,
    master, slave, executive; seen in faulthandler stacks on 2026-12-16). A class registered
    later is built under a lock."""
    entry = _DECODERS.get(cls)
    if entry is None:
        with _DECODER_LOCK:
            entry = _DECODERS.get(cls)
            if entry is None:
                entry = (msgspec.msgpack.Decoder(cls, dec_hook=_dec_hook).decode, cls)
                _DECODERS[cls] = _DECODERS[cls.KIND] = entry
    return entry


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
    entry = _DECODERS.get(expected)  # the fast path: a kind decoded before
    if entry is None:
        cls = _REGISTRY.get(expected) if type(expected) is str else expected
        if cls is None or _REGISTRY.get(cls.KIND) is not cls:
            if len(payload) > TRAJECTORY_MAX_BYTES:  # the largest limit of any kind
                raise _too_large(len(payload), TrajectoryMsg)
            cls = _class_of(payload, expected)
        entry = _decoder(cls)
    if len(payload) > entry[1].MAX_BYTES:  # before any parsing: a bound on the work
        raise _too_large(len(payload), entry[1])
    try:
        return entry[0](payload)
    except (msgspec.MsgspecError, TypeError, ValueError, RecursionError) as exc:  # bad UTF-8, deep
        raise _decode_error(payload, exc, entry[1]) from None


def _class_of(payload: Any, expected: type[Message] | str | None) -> type[Message]:
    """The class named by the payload's ``kind``, checking ``v`` and ``kind`` first."""
    try:
        head = _HEAD.decode(payload)
    except (msgspec.MsgspecError, TypeError, ValueError, RecursionError) as exc:  # bad UTF-8, deep
        _untyped(payload)  # raises not_msgpack or not_a_map
        raise _not_msgpack(exc) from None  # a map with a key that is not a string
    return _check_head(head.v, head.kind, expected)


def _check_head(v: Any, kind: Any, expected: type[Message] | str | None) -> type[Message]:
    if v is msgspec.UNSET:
        raise _err("missing_field", "v", "missing schema version")
    if type(v) is not int or v != SCHEMA_VERSION:
        raise _err("bad_version", "v", f"schema version {v!r}, expected {SCHEMA_VERSION}")
    if kind is msgspec.UNSET:
        raise _err("missing_field", "kind", "missing")
    if type(kind) is not str:
        raise _err("wrong_type", "kind", f"expected a string, got {type(kind).__name__}")
    cls = _REGISTRY.get(kind)
    if cls is None:
        raise _err("unknown_kind", "kind", f"unknown message kind {kind!r}")
    if expected is not None and cls is not expected and kind != expected:
        want = expected if isinstance(expected, str) else expected.KIND
        raise _err("wrong_kind", "kind", f"got {kind!r}, expected {want!r}")
    return cls


def _not_msgpack(exc: Exception) -> MessageError:
    return MessageError("not_msgpack", f"payload: not valid msgpack ({_split(str(exc))[0]})")


def _untyped(payload: Any) -> dict[Any, Any]:
    """The payload as an untyped map, else raise ``not_msgpack`` or ``not_a_map``."""
    try:
        obj = msgspec.msgpack.decode(payload)
    except (msgspec.MsgspecError, TypeError, ValueError, RecursionError) as exc:  # bad UTF-8, deep
        raise _not_msgpack(exc) from None
    if type(obj) is not dict:
        raise MessageError("not_a_map", f"payload: expected a map, got {type(obj).__name__}")
    return obj


def _decode_error(payload: Any, exc: Exception, cls: type[Message]) -> MessageError:
    """Explain why the typed decoder of ``cls`` refused ``payload``: ``v``, then ``kind``, then
    the field msgspec names (this path only runs for invalid payloads)."""
    if not isinstance(exc, msgspec.ValidationError):  # malformed (ValidationError is a subclass)
        return _not_msgpack(exc)
    try:
        obj = _untyped(payload)
        _check_head(obj.get("v", msgspec.UNSET), obj.get("kind", msgspec.UNSET), cls)
    except MessageError as error:
        return error
    return _explain(exc, cls, obj)


# --------------------------------------------------------------------------------------------
# From msgspec's ValidationError to a MessageError: reason and dotted field path
# --------------------------------------------------------------------------------------------

_AT = re.compile(r"^(.*?)(?: - at (`key` in )?`(\$[^`]*)`)?$", re.S)
_PATH_PART = re.compile(r"\.(\w+)|\[(\d+)\]|\[\.\.\.\]")
_MISSING_FIELD = re.compile(r"Object missing required field `(\w+)`")
_BOUND = re.compile(r"Expected `\w+` (>=|<=|>|<|matching|of length)")
_FINITE_BOUNDS = (f">= {-_F64_MAX!r}", f"<= {_F64_MAX!r}")


def _split(text: str) -> tuple[str, str]:
    """msgspec's error text and its ``$...`` path (``$`` when it names none)."""
    m = _AT.match(text)
    assert m is not None  # the pattern matches any text
    return m[1], m[3] or "$"


def _explain(exc: msgspec.ValidationError, cls: type[Message], obj: Any) -> MessageError:
    """The MessageError of ``exc``, raised by msgspec on ``obj`` (the untyped map) for ``cls``."""
    text, path = _split(str(exc))
    is_key = " - at `key` in `" in str(exc)
    where, value, tail = _walk(cls, obj, path)
    cause = exc.__cause__
    if isinstance(cause, _FieldError):
        field = _join(where, cause.rel)
        return _err(cause.reason, field, cause.what)
    missing = _MISSING_FIELD.match(text)
    if missing:
        return _err("missing_field", _join(where, missing[1]), "missing")
    reason = _reason(text, tail, value, is_key)
    if reason == "not_finite" and isinstance(value, float):
        text = f"{value!r} is not finite"
    elif reason in ("unknown_kind", "wrong_kind"):
        text = f"message kind {value!r} not expected here ({text})"
    return _err(reason, where, f"map key: {text}" if is_key else text)


def _reason(text: str, tail: str, value: Any, is_key: bool) -> str:
    if is_key:
        return "not_msgpack" if text.startswith("Expected `str`, got") else "wrong_type"
    if tail == "v":
        return "bad_version"
    if tail == "kind" and text.startswith("Invalid enum value"):
        return "wrong_kind" if value in _REGISTRY else "unknown_kind"
    if text.endswith(_FINITE_BOUNDS) or text == "Number out of range":
        return "not_finite"
    if text.startswith("Expected `array` of length"):
        return "bad_length"
    if text.startswith("Invalid enum value") or _BOUND.match(text):
        return "bad_value"
    if text.startswith("Expected `"):
        return "wrong_type"
    return "bad_value"


def _join(where: str, rel: str) -> str:
    if not rel:
        return where
    return f"{where}{rel}" if rel.startswith("[") else f"{where}.{rel}"


def _walk(cls: type[Message], obj: Any, path: str) -> tuple[str, Any, str]:
    """Follow msgspec's ``path`` (``$.trajectory.times``, ``$.counters[...]``) through ``obj``
    and the type hints of ``cls``: the dotted field path, the value there and the last name.

    A ``[...]`` (msgspec's "some value of this map") becomes the key of the first value that
    does not convert to the map's value type."""
    where, value, tp, tail = cls.__name__, obj, Any, ""
    hints = _hints(cls)
    for m in _PATH_PART.finditer(path):
        name, index = m[1], m[2]
        if name is not None:
            tail, where = name, f"{where}.{name}"
            value = value.get(name) if isinstance(value, dict) else getattr(value, name, None)
            tp = _unwrap(hints.get(name, Any))
            hints = _hints(tp) if isinstance(tp, type) and issubclass(tp, Message) else {}
        elif index is not None:
            i = int(index)
            value = value[i] if isinstance(value, (list, tuple)) and i < len(value) else None
            where = f"{where}[{i}]"
            args = [a for a in typing.get_args(tp) if a is not Ellipsis]  # tuple[T, ...]: T
            tp = _unwrap(args[min(i, len(args) - 1)]) if args else Any
        else:
            args = typing.get_args(tp)
            key = _bad_key(value, args[1] if len(args) == 2 else Any)
            where = f"{where}[{key!r}]" if key is not None else f"{where}[...]"
            value = value.get(key) if isinstance(value, dict) else None
            tp = _unwrap(args[1]) if len(args) == 2 else Any
    return where, value, tail


def _bad_key(value: Any, value_type: Any) -> Any:
    if not isinstance(value, dict):
        return None
    for k, v in value.items():
        try:
            msgspec.convert(v, value_type, dec_hook=_dec_hook)
        except (msgspec.ValidationError, _FieldError):
            return k
    return None


def _unwrap(tp: Any) -> Any:
    """``tp`` without ``Annotated`` and without the ``None`` of an optional type."""
    while True:
        if typing.get_origin(tp) is Annotated:
            tp = typing.get_args(tp)[0]
            continue
        args = typing.get_args(tp)
        if type(None) in args and len(args) == 2:
            tp = next(a for a in args if a is not type(None))
            continue
        return tp


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = typing.get_type_hints(cls, include_extras=True)
    return hints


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


ReplayCommand = Literal["pause", "resume", "toggle", "step", "stop"]
REPLAY_COMMANDS: tuple[str, ...] = get_args(ReplayCommand)
"""Commands of :class:`ReplayControl` (a closed set)."""


class ReplayControl(Message, kw_only=True):
    """A command to a replay node, put on ``{prefix}/replay/{node}``.

    Parameters
    ----------
    command : {"pause", "resume", "toggle", "step", "stop"}
        ``step`` releases the next recorded message(s) and leaves the replay paused;
        ``stop`` ends the replay.
    count : int
        Messages released by ``step`` (>= 1); ignored by the other commands.
    """

    KIND: ClassVar[str] = "replay_control"
    kind: Literal["replay_control"]
    command: ReplayCommand
    count: Annotated[int, Meta(ge=1, le=_INT64_MAX)] = 1


class EmergencyStop(Message, kw_only=True):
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
    kind: Literal["estop"]
    source: NodeName
    reason: str = ""


ManifestEntry = tuple[Key, Count]
"""One publication of a tick: its concrete key and its ``seq``."""


class Clock(Message, kw_only=True):
    """One exchange of the sim clock, put by the clock owner on ``{prefix}/clock/tick``.

    The base field ``tick`` is the first tick of the exchange. Every participant runs the
    ticks ``tick .. tick + n_ticks - 1`` and answers with a :class:`ClockAck`
    (docs/protocol.md, "Simulated time").

    Parameters
    ----------
    n_ticks : int
        Ticks in this exchange (>= 1); 0 in the hellos that precede tick 0 and in the
        last Clock of a stopping owner.
    step_ns : int
        Simulated time of one tick (ns); tick ``k`` is at ``k * step_ns``.
    manifest : list of (key, seq)
        Every message the participants published in the previous exchange, in a fixed
        order (participants by name, each in publication order): a participant waits until
        it has received each one on its subscriptions before it runs this exchange.
    """

    KIND: ClassVar[str] = "clock"
    MAX_BYTES: ClassVar[int] = REPORT_MAX_BYTES
    kind: Literal["clock"]
    n_ticks: Annotated[int, Meta(ge=0, le=1_000_000)]
    step_ns: Annotated[int, Meta(ge=1, le=_INT64_MAX)]
    manifest: list[ManifestEntry] = []
    stopped: bool = False
    """True in the last Clock of an owner that stops: no exchange follows."""


class ClockAck(Message, kw_only=True):
    """A participant's answer to one :class:`Clock` exchange, on ``{prefix}/clock/ack/{node}``.

    The base field ``tick`` is the first tick of the exchange answered.

    Parameters
    ----------
    node : str
        The participant.
    n_ticks : int
        The answered Clock's ``n_ticks`` (0: the answer to a hello).
    published : list of (key, seq)
        What it published during the exchange, in publication order.
    leaving : bool
        True when the participant leaves the run (its session is over): the owner stops
        waiting for it.
    """

    KIND: ClassVar[str] = "clock_ack"
    MAX_BYTES: ClassVar[int] = REPORT_MAX_BYTES
    kind: Literal["clock_ack"]
    node: NodeName
    n_ticks: Annotated[int, Meta(ge=0, le=1_000_000)]
    published: list[ManifestEntry] = []
    leaving: bool = False


for _cls in list(_REGISTRY.values()):  # single-threaded, at import: see _decoder
    _decoder(_cls)
