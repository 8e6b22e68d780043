"""PyBullet model of the two port-constrained laparoscopic instruments (pure core, no messaging).

Each instrument enters the body through a fixed port, its remote centre of motion (RCM). It has
two rotations about the port and an insertion along the shaft (``sim/urdf/instrument.urdf``):

- joint 1, ``yaw`` ψ: revolute about the port frame's z axis;
- joint 2, ``pitch`` θ: revolute about the yawed y axis (positive θ lowers the shaft);
- joint 3, ``insertion`` d: prismatic along the shaft, the port-to-tip distance;
- the ``tip`` link, a frame at the end of the shaft.

The port frame R = Rz(a) Ry(e) points its x axis from the port to the workspace centre, so the
zero pose (ψ = θ = 0) aims the shaft at the centre of the workspace box. With the port at c,

    u(ψ, θ) = (cos θ cos ψ, cos θ sin ψ, -sin θ),     tip = c + d R u(ψ, θ)     (forward)
    v = Rᵀ (tip - c),  d = |v|,  ψ = atan2(v_y, v_x),  θ = atan2(-v_z, hypot(v_x, v_y))  (inverse)

Joint limits (in the URDF and in :meth:`PortKinematics.ik`): ψ and θ within ±60° of the nominal
direction (:data:`ANGLE_LIMIT`; with the default scene the whole workspace box needs at most
54° of yaw and 49° of pitch), d between ``scene.min_insertion`` and ``scene.max_insertion``.

The shaft is a rigid capsule of radius ``scene.shaft_radius`` and length ``scene.max_insertion``
(:func:`shaft_length`) that ends at the tip and always passes through the port; at full
insertion its back end is at the port. The distance between the instruments is the surface
distance between the two capsules: the segment-segment distance of their axes minus twice the
radius (:func:`shaft_distance`), or PyBullet's closest points between the two shaft links;
both agree (``tests/unit/test_instruments.py``).

:class:`SlaveSim` runs the two instruments in their own PyBullet client at a fixed step
(1 kHz by default): :meth:`SlaveSim.command` validates a tip setpoint (workspace box, joint
limits, collision of the commanded configuration) and refuses a bad one (the arm holds its last
valid target); :meth:`SlaveSim.step` applies the joint targets with POSITION_CONTROL, steps the
physics once, reads back the measured joints and tips and checks the distance between the
instruments; :meth:`SlaveSim.rest` holds both arms where they are.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
import weakref
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

import numpy as np
import pybullet as pb

from sim.scene import (
    ARMS,
    DEFAULT_SCENE,
    NOMINAL_LEFT_TIP,
    NOMINAL_RIGHT_TIP,
    Scene,
    segment_distance,
)

URDF_PATH = Path(__file__).resolve().parent / "urdf" / "instrument.urdf"
"""The instrument description; its scene-dependent numbers are rewritten on load."""

JOINT_NAMES = ("yaw", "pitch", "insertion")
ANGLE_LIMIT = math.radians(60.0)
"""Yaw and pitch limit (rad) on either side of the nominal direction (port to workspace centre)."""

# Link (= joint) indices in the loaded multibody, in URDF order.
YAW_LINK, PITCH_LINK, SHAFT_LINK, TIP_LINK = 0, 1, 2, 3
_JOINTS = [YAW_LINK, PITCH_LINK, SHAFT_LINK]

FAULT_WORKSPACE = "workspace"
FAULT_JOINT_LIMIT = "joint_limit"
FAULT_COLLISION = "collision"
FAULT_CODES = (FAULT_WORKSPACE, FAULT_JOINT_LIMIT, FAULT_COLLISION)

COLLISION_METHODS = ("analytic", "pybullet")

DEFAULT_POSITION_GAIN = 1.0
"""PyBullet positionGain: 1 drives the joint to its target within one step (force permitting)."""
DEFAULT_VELOCITY_GAIN = 1.0
"""PyBullet velocityGain (toward zero target velocity)."""


class JointLimitError(ValueError):
    """A tip position whose inverse kinematics leaves the joint limits (or is singular)."""


# --------------------------------------------------------------------------------------------
# Kinematics (pure numpy)
# --------------------------------------------------------------------------------------------


def shaft_length(scene: Scene) -> float:
    """Length of the rigid shaft (m): the deepest insertion, ``scene.max_insertion``."""
    return float(scene.max_insertion)


def workspace_centre(scene: Scene) -> np.ndarray:
    """Centre of the workspace box, shape (3,)."""
    return 0.5 * (np.asarray(scene.workspace_min, float) + np.asarray(scene.workspace_max, float))


def _rows_of_3(value: object, name: str) -> np.ndarray:
    """``value`` as a float array of shape (3,) or (N, 3) with finite entries."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim not in (1, 2) or arr.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (3,) or (N, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: NaN or infinite value")
    return arr


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(e: float) -> np.ndarray:
    c, s = math.cos(e), math.sin(e)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True, eq=False)
class PortKinematics:
    """Analytic kinematics of one instrument pivoting about its port.

    Parameters
    ----------
    port : ndarray of shape (3,)
        The remote centre of motion c (m).
    base_yaw, base_pitch : float
        Orientation of the port frame, R = Rz(base_yaw) Ry(base_pitch) (rad).
    lower, upper : ndarray of shape (3,)
        Joint limits (ψ, θ in rad; d in m), inclusive.
    """

    port: np.ndarray
    base_yaw: float
    base_pitch: float
    lower: np.ndarray
    upper: np.ndarray
    rotation: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "port", np.asarray(self.port, dtype=float).reshape(3))
        object.__setattr__(self, "lower", np.asarray(self.lower, dtype=float).reshape(3))
        object.__setattr__(self, "upper", np.asarray(self.upper, dtype=float).reshape(3))
        rotation = _rot_z(self.base_yaw) @ _rot_y(self.base_pitch)
        object.__setattr__(self, "rotation", rotation)
        # Plain floats for the one-point fast path (numpy costs microseconds on (3,) arrays).
        object.__setattr__(self, "_r", tuple(float(x) for x in rotation.T.ravel()))
        object.__setattr__(self, "_c", tuple(float(x) for x in self.port))
        object.__setattr__(self, "_lo", tuple(float(x) for x in self.lower))
        object.__setattr__(self, "_hi", tuple(float(x) for x in self.upper))

    @classmethod
    def for_arm(cls, scene: Scene, arm: str, angle_limit: float = ANGLE_LIMIT) -> PortKinematics:
        """Kinematics of ``arm`` in ``scene``: zero pose aimed at the workspace centre."""
        port = scene.port(arm)
        n = workspace_centre(scene) - port
        if float(np.linalg.norm(n)) == 0.0:
            raise ValueError(f"{arm} port {port.tolist()} is at the workspace centre")
        base_yaw = math.atan2(n[1], n[0])
        base_pitch = math.atan2(-n[2], math.hypot(n[0], n[1]))
        lower = np.array([-angle_limit, -angle_limit, scene.min_insertion])
        upper = np.array([angle_limit, angle_limit, scene.max_insertion])
        return cls(port, base_yaw, base_pitch, lower, upper)

    @property
    def base_quaternion(self) -> tuple[float, float, float, float]:
        """Orientation of the port frame as a quaternion (x, y, z, w)."""
        return tuple(pb.getQuaternionFromEuler([0.0, self.base_pitch, self.base_yaw]))

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Tip position(s) from joint values.

        Parameters
        ----------
        q : ndarray of shape (3,) or (N, 3)
            (ψ, θ, d) per row.

        Returns
        -------
        ndarray of shape (3,) or (N, 3)
            Tip positions c + d R u(ψ, θ) in the world frame (m).
        """
        q = _rows_of_3(q, "fk: q")
        yaw, pitch, d = q[..., 0], q[..., 1], q[..., 2]
        cp = np.cos(pitch)
        u = np.stack([cp * np.cos(yaw), cp * np.sin(yaw), -np.sin(pitch)], axis=-1)
        return self.port + d[..., None] * (u @ self.rotation.T)

    def ik(self, tip: np.ndarray, check: bool = True) -> np.ndarray:
        """Joint values reaching ``tip``.

        Parameters
        ----------
        tip : ndarray of shape (3,) or (N, 3)
            Tip position(s) in the world frame (m).
        check : bool
            Raise :class:`JointLimitError` when a solution leaves the joint limits.

        Returns
        -------
        ndarray of shape (3,) or (N, 3)
            (ψ, θ, d) per row.
        """
        tip = _rows_of_3(tip, "ik: tip")
        q = np.array(self.ik_point(tip)) if tip.ndim == 1 else self._ik_rows(tip)
        if check:
            problem = self.limit_violation(q)
            if problem is not None:
                raise JointLimitError(f"tip {np.round(tip, 6).tolist()}: {problem}")
        return q

    def ik_point(self, tip: Sequence[float]) -> tuple[float, float, float]:
        """Inverse kinematics of one tip (3,) in plain floats, without the limit check.

        Returns
        -------
        tuple of 3 floats
            (ψ, θ, d).
        """
        r = self._r  # rows of Rᵀ
        x, y, z = tip[0] - self._c[0], tip[1] - self._c[1], tip[2] - self._c[2]
        vx = r[0] * x + r[1] * y + r[2] * z
        vy = r[3] * x + r[4] * y + r[5] * z
        vz = r[6] * x + r[7] * y + r[8] * z
        horizontal = math.hypot(vx, vy)
        return math.atan2(vy, vx), math.atan2(-vz, horizontal), math.hypot(horizontal, vz)

    def point_within_limits(self, q: Sequence[float]) -> bool:
        """True when one joint vector (ψ, θ, d) respects every limit (plain-float check)."""
        lo, hi = self._lo, self._hi
        return lo[0] <= q[0] <= hi[0] and lo[1] <= q[1] <= hi[1] and lo[2] <= q[2] <= hi[2]

    def _ik_rows(self, tip: np.ndarray) -> np.ndarray:
        v = (tip - self.port) @ self.rotation
        horizontal = np.hypot(v[..., 0], v[..., 1])
        d = np.sqrt(horizontal * horizontal + v[..., 2] * v[..., 2])
        return np.stack(
            [np.arctan2(v[..., 1], v[..., 0]), np.arctan2(-v[..., 2], horizontal), d], axis=-1
        )

    def within_limits(self, q: np.ndarray) -> np.ndarray | bool:
        """True where joint values ``q`` of shape (3,) or (N, 3) respect every limit."""
        q = np.asarray(q, dtype=float)
        ok = np.all((q >= self.lower) & (q <= self.upper), axis=-1)
        return bool(ok) if ok.ndim == 0 else ok

    def limit_violation(self, q: np.ndarray) -> str | None:
        """None when ``q`` (3,) or (N, 3) is within limits, else what is wrong (first bad row)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        bad = (q < self.lower) | (q > self.upper)
        if not bad.any():
            return None
        row, j = (int(i) for i in np.argwhere(bad)[0])
        where = f" (row {row})" if len(q) > 1 else ""
        return (
            f"joint {JOINT_NAMES[j]} = {q[row, j]:.6g} outside "
            f"[{self.lower[j]:.6g}, {self.upper[j]:.6g}]{where}"
        )

    def shaft_back(self, tip: np.ndarray, length: float) -> np.ndarray:
        """Back end of a shaft of ``length`` ending at ``tip`` (3,) through the port, shape (3,)."""
        axis = tip - self.port
        return tip - axis * (length / math.sqrt(float(axis @ axis)))


def shaft_distance(
    tip_a: np.ndarray,
    back_a: np.ndarray,
    tip_b: np.ndarray,
    back_b: np.ndarray,
    radius: float,
) -> float:
    """Surface distance between two capsule shafts (m); negative when they interpenetrate.

    Parameters
    ----------
    tip_a, back_a, tip_b, back_b : ndarray of shape (3,)
        The ends of each shaft axis.
    radius : float
        Shaft radius (m).
    """
    return segment_distance(back_a, tip_a, back_b, tip_b) - 2.0 * radius


# --------------------------------------------------------------------------------------------
# URDF
# --------------------------------------------------------------------------------------------


def _fmt(x: float) -> str:
    return repr(float(x))


def instrument_urdf(scene: Scene = DEFAULT_SCENE, angle_limit: float = ANGLE_LIMIT) -> str:
    """Text of ``sim/urdf/instrument.urdf`` with the numbers of ``scene`` written in.

    Sets the yaw/pitch limits to ±``angle_limit``, the insertion limits to the scene's, and the
    shaft's radius, length (:func:`shaft_length`), geometry offset and inertia.
    """
    root = ET.parse(URDF_PATH).getroot()
    length, radius = shaft_length(scene), float(scene.shaft_radius)

    def find(path: str) -> ET.Element:
        element = root.find(path)
        if element is None:
            raise ValueError(f"{URDF_PATH}: element {path!r} not found")
        return element

    for name in ("yaw", "pitch"):
        limit = find(f"joint[@name='{name}']/limit")
        limit.set("lower", _fmt(-angle_limit))
        limit.set("upper", _fmt(angle_limit))
    limit = find("joint[@name='insertion']/limit")
    limit.set("lower", _fmt(scene.min_insertion))
    limit.set("upper", _fmt(scene.max_insertion))
    centre = f"{_fmt(-length / 2)} 0 0"
    for part in ("inertial", "visual", "collision"):
        find(f"link[@name='shaft']/{part}/origin").set("xyz", centre)
    for shape in ("visual/geometry/cylinder", "collision/geometry/capsule"):
        element = find(f"link[@name='shaft']/{shape}")
        element.set("radius", _fmt(radius))
        element.set("length", _fmt(length))
    mass = float(find("link[@name='shaft']/inertial/mass").attrib["value"])
    inertia = find("link[@name='shaft']/inertial/inertia")
    inertia.set("ixx", _fmt(mass * radius * radius / 2))
    inertia.set("iyy", _fmt(mass * length * length / 12))
    inertia.set("izz", _fmt(mass * length * length / 12))
    return ET.tostring(root, encoding="unicode")


def load_instrument(client: int, kinematics: PortKinematics, urdf_text: str) -> int:
    """Load one instrument into PyBullet ``client`` at its port; return the body id.

    The URDF text is written to a temporary file (PyBullet loads only files) and removed once
    loaded. Every link's collision group/mask is set to 0: no contact is ever computed in the
    physics, the slave measures the distance between the instruments itself.
    """
    fd, path = tempfile.mkstemp(prefix="instrument_", suffix=".urdf")
    try:
        with os.fdopen(fd, "w") as handle:
            handle.write(urdf_text)
        body = pb.loadURDF(
            path,
            basePosition=kinematics.port.tolist(),
            baseOrientation=kinematics.base_quaternion,
            useFixedBase=True,
            flags=pb.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=client,
        )
    finally:
        os.unlink(path)
    if body < 0:
        raise RuntimeError(f"PyBullet could not load the instrument URDF ({URDF_PATH})")
    for link in range(-1, pb.getNumJoints(body, physicsClientId=client)):
        pb.setCollisionFilterGroupMask(body, link, 0, 0, physicsClientId=client)
        pb.changeDynamics(
            body,
            link,
            linearDamping=0.0,
            angularDamping=0.0,
            jointDamping=0.0,
            physicsClientId=client,
        )
    return body


# --------------------------------------------------------------------------------------------
# The simulation core
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Fault:
    """A refused setpoint or a detected event.

    Parameters
    ----------
    arm : str
        'right', 'left', or 'both' (a collision measured between the instruments).
    code : str
        One of :data:`FAULT_CODES`: 'workspace', 'joint_limit', 'collision'.
    detail : str
        What was wrong, with the numbers.
    """

    arm: str
    code: str
    detail: str


@dataclass(frozen=True)
class SlaveState:
    """What the simulation measured after a step (rows in the order of ``ARMS``: right, left).

    Parameters
    ----------
    step : int
        Steps since the last reset.
    time : float
        Simulated time since the last reset (s), ``step / rate_hz``.
    tips : ndarray of shape (2, 3)
        Measured tip positions (m), read from the tip links.
    joints : ndarray of shape (2, 3)
        Measured (ψ, θ, d) per arm.
    joint_velocities : ndarray of shape (2, 3)
        Measured joint velocities (rad/s, rad/s, m/s).
    target_joints : ndarray of shape (2, 3)
        Joint targets applied in this step (the last accepted setpoints, or the hold).
    target_tips : ndarray of shape (2, 3)
        Tip positions of ``target_joints``.
    orientations : ndarray of shape (2, 4)
        Measured orientation of each tip frame, quaternion (x, y, z, w) in the world frame,
        read from the tip link: R = R_port Rz(ψ) Ry(θ); its x axis points along the shaft from
        the port to the tip, its z axis is the port frame's z after the yaw and the pitch.
    min_distance : float
        Surface distance between the instruments (m); with the 'pybullet' method it saturates
        at the query distance.
    faults : tuple of Fault
        Setpoints refused since the previous step, then events detected in this step.
    """

    step: int
    time: float
    tips: np.ndarray
    joints: np.ndarray
    joint_velocities: np.ndarray
    target_joints: np.ndarray
    target_tips: np.ndarray
    min_distance: float
    faults: tuple[Fault, ...] = ()
    orientations: np.ndarray = field(default_factory=lambda: np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)))

    def tip(self, arm: str) -> np.ndarray:
        """Measured tip of ``arm``, shape (3,)."""
        return self.tips[_arm_index(arm)]

    @property
    def fault_codes(self) -> tuple[str, ...]:
        """The codes of :attr:`faults`, in order."""
        return tuple(f.code for f in self.faults)


def _arm_index(arm: str) -> int:
    try:
        return ARMS.index(arm)
    except ValueError:
        raise ValueError(f"unknown arm {arm!r}; expected one of {ARMS}") from None


def _as_tip(tip: object, name: str) -> np.ndarray:
    try:
        arr = np.array(tip, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array ({exc})") from None
    if arr.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got {arr.shape}")
    x, y, z = arr.tolist()
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise ValueError(f"{name}: NaN or infinite value in {[x, y, z]}")
    return arr


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def _positive(value: float, name: str) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return value


def _three_positive(values: Sequence[float] | None, name: str) -> list[float] | None:
    if values is None:
        return None
    out = [_positive(v, f"{name}[{i}]") for i, v in enumerate(values)]
    if len(out) != 3:
        raise ValueError(f"{name}: expected 3 values (yaw, pitch, insertion), got {len(out)}")
    return out


def _disconnect(client: int) -> None:
    with contextlib.suppress(pb.error):
        pb.disconnect(physicsClientId=client)


class SlaveSim:
    """Two port-constrained instruments in their own PyBullet client, stepped at a fixed rate.

    Parameters
    ----------
    scene : Scene
        Ports, shaft radius, workspace box and insertion limits.
    rate_hz : float
        Step rate; PyBullet's timeStep is ``1 / rate_hz``.
    gui : bool
        Open PyBullet's GUI instead of DIRECT (one GUI per process; never needed in tests).
    clearance : float
        Smallest allowed surface distance between the instruments (m); below it a setpoint is
        refused and a measured configuration is a collision.
    collision_method : {'analytic', 'pybullet'}
        How the measured distance is computed every step: capsule segment distance
        (:func:`shaft_distance`, exact at any range) or PyBullet's closest points between the
        two shaft links within ``query_distance``. Commands are always checked analytically
        (the commanded configuration is not in the physics).
    query_distance : float
        Threshold of the closest-points query (m), larger than ``clearance``.
    angle_limit : float
        Yaw and pitch limit either side of the nominal direction (rad).
    position_gain, velocity_gain : float
        PyBullet POSITION_CONTROL gains. With ``position_gain = 1`` the motor (a velocity
        constraint) reaches its target within one step unless a limit below saturates.
    max_forces, max_velocities : sequence of 3 floats, optional
        Motor torque/force and speed limits for yaw, pitch, insertion (N m, N m, N; rad/s,
        rad/s, m/s); default the URDF's ``effort`` and ``velocity`` limits.
    solver_iterations : int
        PyBullet numSolverIterations (only the joint motors and limits are solved).
    initial_tips : pair of ndarray of shape (3,), optional
        Right and left tips to start from; default the scene's nominal tips.

    Notes
    -----
    With the default gains (1, 1) the joint motor, a velocity constraint, reaches its target
    within one step while the motion stays under the velocity limits (URDF: 3 rad/s, 0.5 m/s):
    the measured tip matches the setpoint of the same step to about 1e-9 m on a smooth 1 kHz
    path (single-precision read-back). A larger jump is followed at the velocity limit
    without overshoot; the torque/force limits stop the arm from full speed within one step.

    Commands are checked at their end configuration only, not along the motion toward it;
    a jump that sweeps through the other instrument is caught by the measured check in
    :meth:`step`. Smooth 1 kHz setpoints (the interpolator's) move a few micrometres a step.
    """

    def __init__(
        self,
        scene: Scene = DEFAULT_SCENE,
        rate_hz: float = 1000.0,
        gui: bool = False,
        *,
        clearance: float = 0.0,
        collision_method: str = "analytic",
        query_distance: float = 0.01,
        angle_limit: float = ANGLE_LIMIT,
        position_gain: float = DEFAULT_POSITION_GAIN,
        velocity_gain: float = DEFAULT_VELOCITY_GAIN,
        max_forces: Sequence[float] | None = None,
        max_velocities: Sequence[float] | None = None,
        solver_iterations: int = 4,
        initial_tips: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        self.scene = scene
        self.rate_hz = _positive(rate_hz, "rate_hz")
        self.dt = 1.0 / self.rate_hz
        self.clearance = float(clearance)
        if not math.isfinite(self.clearance) or self.clearance < 0.0:
            raise ValueError(f"clearance must be finite and >= 0, got {clearance!r}")
        if collision_method not in COLLISION_METHODS:
            raise ValueError(
                f"collision_method {collision_method!r}; expected one of {COLLISION_METHODS}"
            )
        self.collision_method = collision_method
        self.query_distance = _positive(query_distance, "query_distance")
        if self.query_distance <= self.clearance:
            raise ValueError(
                f"query_distance {query_distance!r} must exceed clearance {clearance!r}"
            )
        angle_limit = _positive(angle_limit, "angle_limit")
        if angle_limit >= math.pi / 2:
            raise ValueError(
                f"angle_limit must be below pi/2 (pitch singularity), got {angle_limit}"
            )
        velocity_gain = float(velocity_gain)
        if not math.isfinite(velocity_gain) or velocity_gain < 0.0:
            raise ValueError(f"velocity_gain must be finite and >= 0, got {velocity_gain!r}")
        self._gains = (_positive(position_gain, "position_gain"), velocity_gain)
        self._forces = _three_positive(max_forces, "max_forces")
        self._max_velocities = _three_positive(max_velocities, "max_velocities")
        if int(solver_iterations) < 1:
            raise ValueError(f"solver_iterations must be >= 1, got {solver_iterations!r}")

        self.kinematics = {arm: PortKinematics.for_arm(scene, arm, angle_limit) for arm in ARMS}
        self._kin = [self.kinematics[arm] for arm in ARMS]
        self._length = shaft_length(scene)
        self._ports = np.array([kin.port for kin in self._kin])
        self._port_floats = [tuple(float(x) for x in kin.port) for kin in self._kin]
        self._radius = float(scene.shaft_radius)
        self._box = (
            tuple(float(x) for x in scene.workspace_min),
            tuple(float(x) for x in scene.workspace_max),
        )
        self._client = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self._client < 0:
            raise RuntimeError("PyBullet could not open a physics client")
        self._finalizer = weakref.finalize(self, _disconnect, self._client)
        try:
            self._setup(angle_limit, int(solver_iterations))
            right, left = initial_tips or (NOMINAL_RIGHT_TIP, NOMINAL_LEFT_TIP)
            self.reset(right, left)
        except BaseException:
            self.close()
            raise

    def _setup(self, angle_limit: float, solver_iterations: int) -> None:
        cid = self._client
        pb.setPhysicsEngineParameter(
            fixedTimeStep=self.dt,
            numSolverIterations=solver_iterations,
            numSubSteps=0,
            enableFileCaching=0,
            physicsClientId=cid,
        )
        pb.setGravity(0.0, 0.0, 0.0, physicsClientId=cid)
        text = instrument_urdf(self.scene, angle_limit)
        self._bodies = [load_instrument(cid, kin, text) for kin in self._kin]
        self.bodies = dict(zip(ARMS, self._bodies, strict=True))
        infos = [pb.getJointInfo(self._bodies[0], j, physicsClientId=cid) for j in _JOINTS]
        if self._forces is None:
            self._forces = [float(info[10]) for info in infos]
        if self._max_velocities is None:
            self._max_velocities = [float(info[11]) for info in infos]

    # ---------------------------------------------------------------- lifecycle

    @property
    def client_id(self) -> int:
        """The PyBullet physics client of this instance."""
        return self._client

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran (the physics client is disconnected)."""
        return not self._finalizer.alive

    def close(self) -> None:
        """Disconnect the physics client (idempotent)."""
        self._finalizer()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _check_open(self) -> None:
        if self.closed:
            raise RuntimeError("SlaveSim is closed")

    # ---------------------------------------------------------------- state

    @property
    def state(self) -> SlaveState:
        """The last measured state (after the last :meth:`step` or :meth:`reset`)."""
        return self._state

    def reset(self, right_tip: np.ndarray, left_tip: np.ndarray) -> SlaveState:
        """Teleport both arms to the inverse kinematics of the given tips, at rest.

        Raises
        ------
        ValueError
            A tip outside the workspace box, outside the joint limits (:class:`JointLimitError`)
            or a configuration in which the instruments collide.
        """
        self._check_open()
        tips = [
            _as_tip(t, f"reset: {arm} tip")
            for arm, t in zip(ARMS, (right_tip, left_tip), strict=True)
        ]
        q = np.empty((2, 3))
        for i, (arm, tip) in enumerate(zip(ARMS, tips, strict=True)):
            if not self.scene.in_workspace(tip):
                raise ValueError(f"reset: {arm} tip {tip.tolist()} outside the workspace box")
            q[i] = self._kin[i].ik(tip)
        backs = [
            kin.shaft_back(tip, self._length) for kin, tip in zip(self._kin, tips, strict=True)
        ]
        distance = shaft_distance(tips[0], backs[0], tips[1], backs[1], self._radius)
        if distance < self.clearance:
            raise ValueError(
                f"reset: the instruments collide (surface distance {distance:.6g} m "
                f"< clearance {self.clearance:.6g} m)"
            )
        for body, qi in zip(self._bodies, q, strict=True):
            for joint, value in zip(_JOINTS, qi, strict=True):
                pb.resetJointState(body, joint, float(value), 0.0, physicsClientId=self._client)
        self._target_q = q
        self._target_tip = np.array(tips)
        self._target_back = np.array(backs)
        self._dirty = [True, True]
        self._pending: list[Fault] = []
        self._in_collision = False
        self._step = 0
        tips_m, joints, velocities, quats = self._read()
        self._state = self._make_state(
            tips_m, joints, velocities, self._distance(tips_m), (), orientations=quats
        )
        return self._state

    # ---------------------------------------------------------------- commands

    def command(self, arm: str, tip_position: np.ndarray) -> str | None:
        """Validate a tip setpoint of ``arm`` and make it the arm's joint target.

        A setpoint outside the workspace box, outside the joint limits, or whose configuration
        comes closer than ``clearance`` to the other arm's current target is refused: the arm
        keeps its last valid target, and a :class:`Fault` is reported with the next state.

        Parameters
        ----------
        arm : str
            'right' or 'left'.
        tip_position : ndarray of shape (3,)
            Commanded tip position (m).

        Returns
        -------
        str or None
            None when accepted, else the fault code ('workspace', 'joint_limit', 'collision').
        """
        self._check_open()
        i = _arm_index(arm)
        tip = _as_tip(tip_position, f"command: {arm} tip")
        if not self._in_box(tip):
            return self._refuse(arm, FAULT_WORKSPACE, f"tip {tip.tolist()} outside the box")
        kin = self._kin[i]
        q = kin.ik_point(tip)
        if not kin.point_within_limits(q):
            problem = kin.limit_violation(np.array(q))
            return self._refuse(arm, FAULT_JOINT_LIMIT, f"tip {tip.tolist()}: {problem}")
        back = kin.shaft_back(tip, self._length)
        j = 1 - i
        distance = shaft_distance(
            tip, back, self._target_tip[j], self._target_back[j], self._radius
        )
        if distance < self.clearance:
            return self._refuse(
                arm,
                FAULT_COLLISION,
                f"tip {tip.tolist()}: surface distance {distance:.6g} m to the {ARMS[j]} "
                f"instrument < clearance {self.clearance:.6g} m",
            )
        self._target_q[i] = q
        self._target_tip[i] = tip
        self._target_back[i] = back
        self._dirty[i] = True
        return None

    def _in_box(self, tip: np.ndarray) -> bool:
        """``scene.in_workspace`` in plain floats (inclusive box)."""
        lo, hi = self._box
        x, y, z = tip
        return lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]

    def _refuse(self, arm: str, code: str, detail: str) -> str:
        self._pending.append(Fault(arm, code, detail))
        return code

    def rest(self) -> None:
        """Bring both arms to rest: hold the last measured joints (clipped to the limits).

        The hold takes effect at the next :meth:`step`, which stops the motion (zero target
        velocity); a later accepted :meth:`command` moves the arm again.
        """
        self._check_open()
        self._hold(self._state.joints)

    def _hold(self, joints: np.ndarray) -> None:
        for i, kin in enumerate(self._kin):
            q = np.clip(joints[i], kin.lower, kin.upper)
            tip = kin.fk(q)
            self._target_q[i] = q
            self._target_tip[i] = tip
            self._target_back[i] = kin.shaft_back(tip, self._length)
            self._dirty[i] = True

    # ---------------------------------------------------------------- stepping

    def step(self) -> SlaveState:
        """Apply the joint targets, step the physics once, read back and check the distance.

        When the measured surface distance falls below ``clearance`` a 'collision' fault (arm
        'both') is reported every step; on entering the collision both arms hold where they
        are measured (later commands are accepted only if they are collision-free).
        """
        self._check_open()
        cid = self._client
        kp, kd = self._gains
        forces, speeds = self._forces, self._max_velocities
        for i, body in enumerate(self._bodies):
            if self._dirty[i]:
                # One call per joint: only setJointMotorControl2 takes a maxVelocity.
                for j, target in enumerate(self._target_q[i].tolist()):
                    pb.setJointMotorControl2(
                        body,
                        j,
                        pb.POSITION_CONTROL,
                        targetPosition=target,
                        targetVelocity=0.0,
                        force=forces[j],
                        positionGain=kp,
                        velocityGain=kd,
                        maxVelocity=speeds[j],
                        physicsClientId=cid,
                    )
                self._dirty[i] = False
        target_q = self._target_q.copy()
        target_tip = self._target_tip.copy()
        pb.stepSimulation(physicsClientId=cid)
        self._step += 1
        tips, joints, velocities, quats = self._read()
        distance = self._distance(tips)
        faults, self._pending = self._pending, []
        if distance < self.clearance:
            faults.append(
                Fault(
                    "both",
                    FAULT_COLLISION,
                    f"measured surface distance {distance:.6g} m < clearance "
                    f"{self.clearance:.6g} m",
                )
            )
            if not self._in_collision:
                self._hold(joints)
            self._in_collision = True
        else:
            self._in_collision = False
        self._state = self._make_state(
            tips,
            joints,
            velocities,
            distance,
            tuple(faults),
            target_q,
            target_tip,
            orientations=quats,
        )
        return self._state

    def _read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Measured tips (2, 3), joints (2, 3), joint velocities (2, 3), tip quaternions (2, 4)."""
        cid = self._client
        tips = np.empty((2, 3))
        joints = np.empty((2, 3))
        velocities = np.empty((2, 3))
        quats = np.empty((2, 4))
        for i, body in enumerate(self._bodies):
            states = pb.getJointStates(body, _JOINTS, physicsClientId=cid)
            joints[i] = [s[0] for s in states]
            velocities[i] = [s[1] for s in states]
            link = pb.getLinkState(body, TIP_LINK, computeForwardKinematics=1, physicsClientId=cid)
            tips[i] = link[4]
            quats[i] = link[5]  # worldLinkFrameOrientation (x, y, z, w)
        return tips, joints, velocities, quats

    def _make_state(
        self,
        tips: np.ndarray,
        joints: np.ndarray,
        velocities: np.ndarray,
        distance: float,
        faults: tuple[Fault, ...],
        target_q: np.ndarray | None = None,
        target_tip: np.ndarray | None = None,
        *,
        orientations: np.ndarray,
    ) -> SlaveState:
        return SlaveState(
            step=self._step,
            time=self._step * self.dt,
            tips=_frozen(tips),
            joints=_frozen(joints),
            joint_velocities=_frozen(velocities),
            target_joints=_frozen(self._target_q.copy() if target_q is None else target_q),
            target_tips=_frozen(self._target_tip.copy() if target_tip is None else target_tip),
            min_distance=float(distance),
            faults=faults,
            orientations=_frozen(orientations),
        )

    # ---------------------------------------------------------------- distance

    def _distance(self, tips: np.ndarray) -> float:
        if self.collision_method == "analytic":
            return self.analytic_distance(tips)
        return self.pybullet_distance()

    def analytic_distance(self, tips: np.ndarray | None = None) -> float:
        """Surface distance between the shafts as capsules (m), from ``tips`` (2, 3).

        Default: the last measured tips.
        """
        tips = self._state.tips if tips is None else tips
        (right, left), length = tips.tolist(), self._length
        backs = []
        for tip, port in zip((right, left), self._port_floats, strict=True):
            axis = [t - c for t, c in zip(tip, port, strict=True)]
            k = length / math.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
            backs.append([t - a * k for t, a in zip(tip, axis, strict=True)])
        return segment_distance(backs[0], right, backs[1], left) - 2.0 * self._radius

    def pybullet_distance(self, query_distance: float | None = None) -> float:
        """Surface distance between the two shaft links from PyBullet's closest points (m).

        Only the shaft link of one instrument is queried against the other's, within
        ``query_distance`` (default the instance's); beyond it the threshold is returned.
        """
        self._check_open()
        threshold = self.query_distance if query_distance is None else query_distance
        points = pb.getClosestPoints(
            self._bodies[0],
            self._bodies[1],
            threshold,
            SHAFT_LINK,
            SHAFT_LINK,
            physicsClientId=self._client,
        )
        return min((p[8] for p in points), default=threshold)
