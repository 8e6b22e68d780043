"""The PyBullet slave core: RCM kinematics, URDF, validated commands, tracking, distance, rest."""

from __future__ import annotations

import gc
import math
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator
from dataclasses import replace

import numpy as np
import pybullet as pb
import pytest

from sim.instruments import (
    ANGLE_LIMIT,
    FAULT_COLLISION,
    FAULT_JOINT_LIMIT,
    FAULT_WORKSPACE,
    SHAFT_LINK,
    URDF_PATH,
    JointLimitError,
    PortKinematics,
    SlaveSim,
    SlaveState,
    instrument_urdf,
    shaft_length,
    workspace_centre,
)
from sim.scene import ARMS, DEFAULT_SCENE, NOMINAL_LEFT_TIP, NOMINAL_RIGHT_TIP

SCENE = DEFAULT_SCENE
LO, HI = np.array(SCENE.workspace_min), np.array(SCENE.workspace_max)

TRACKING_TOLERANCE = 1e-6
"""Default gains: max |measured tip - setpoint| on a smooth 1 kHz path (m). Measured ~1e-9:
PyBullet computes in single precision; the motor reaches its target within a step."""
LAGGING_TOLERANCE = 1e-3
"""A soft position gain (0.3) lags the path but still tracks within 1 mm."""


@pytest.fixture
def sim() -> Iterator[SlaveSim]:
    with SlaveSim() as s:
        yield s


def workspace_grid(n: int = 15) -> np.ndarray:
    axes = [np.linspace(LO[i], HI[i], n) for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def kinematics(arm: str) -> PortKinematics:
    return PortKinematics.for_arm(SCENE, arm)


def left_shaft_point(fraction: float = 0.5) -> np.ndarray:
    """A point on the axis of the left shaft at the nominal pose, inside the body."""
    port = SCENE.port("left")
    return port + fraction * (NOMINAL_LEFT_TIP - port)


def step_until(
    sim: SlaveSim, predicate: Callable[[SlaveState], bool], max_steps: int = 500
) -> SlaveState:
    for _ in range(max_steps):
        state = sim.step()
        if predicate(state):
            return state
    raise AssertionError(f"condition not met within {max_steps} steps")


# ------------------------------------------------------------------------------ kinematics


@pytest.mark.parametrize("arm", ARMS)
def test_fk_of_ik_is_identity_over_the_workspace(arm: str) -> None:
    kin = kinematics(arm)
    grid = workspace_grid()
    q = kin.ik(grid, check=False)
    assert np.abs(kin.fk(q) - grid).max() < 1e-9
    reachable = kin.within_limits(q)
    assert reachable.mean() > 0.5  # most of the box is reachable by each arm


@pytest.mark.parametrize("arm", ARMS)
def test_ik_point_matches_the_array_ik(arm: str) -> None:
    kin = kinematics(arm)
    grid = workspace_grid(7)
    rows = kin.ik(grid, check=False)
    points = np.array([kin.ik_point(p) for p in grid])
    np.testing.assert_allclose(points, rows, rtol=0, atol=1e-12)


@pytest.mark.parametrize("arm", ARMS)
def test_angle_limits_cover_the_whole_workspace_box(arm: str) -> None:
    """Only the insertion range limits the reach inside the box, never the ±60° angles."""
    kin = kinematics(arm)
    q = kin.ik(workspace_grid(21), check=False)
    assert np.abs(q[:, :2]).max() < ANGLE_LIMIT
    inserted = (q[:, 2] >= SCENE.min_insertion) & (q[:, 2] <= SCENE.max_insertion)
    assert np.array_equal(kin.within_limits(q), inserted)


@pytest.mark.parametrize("arm", ARMS)
def test_zero_pose_points_the_shaft_at_the_workspace_centre(arm: str) -> None:
    kin = kinematics(arm)
    centre = workspace_centre(SCENE)
    distance = float(np.linalg.norm(centre - kin.port))
    np.testing.assert_allclose(kin.fk(np.array([0.0, 0.0, distance])), centre, atol=1e-12)


def test_ik_refuses_out_of_limits_and_names_the_joint() -> None:
    kin = kinematics("right")
    direction = (workspace_centre(SCENE) - kin.port) / np.linalg.norm(
        workspace_centre(SCENE) - kin.port
    )
    with pytest.raises(JointLimitError, match="insertion"):
        kin.ik(kin.port + (SCENE.max_insertion + 0.01) * direction)
    with pytest.raises(JointLimitError, match="insertion"):
        kin.ik(kin.port + 0.5 * SCENE.min_insertion * direction)
    sideways = kin.port + 0.1 * kin.rotation[:, 1]  # 90 degrees of yaw
    with pytest.raises(JointLimitError, match="yaw"):
        kin.ik(sideways)
    downward = kin.port - 0.1 * kin.rotation[:, 2]  # 90 degrees of pitch
    with pytest.raises(JointLimitError, match="pitch"):
        kin.ik(downward)
    with pytest.raises(ValueError, match="shape"):
        kin.ik(np.zeros(2))
    with pytest.raises(ValueError, match="NaN"):
        kin.ik(np.array([np.nan, 0.0, 0.0]))


# ------------------------------------------------------------------------------ URDF


def test_the_urdf_file_loads_in_pybullet_as_is() -> None:
    client = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(URDF_PATH), useFixedBase=True, physicsClientId=client)
        names = [
            pb.getJointInfo(body, j, physicsClientId=client)[1].decode()
            for j in range(pb.getNumJoints(body, physicsClientId=client))
        ]
        assert names == ["yaw", "pitch", "insertion", "tip_joint"]
    finally:
        pb.disconnect(physicsClientId=client)


def test_urdf_numbers_come_from_the_scene() -> None:
    scene = replace(SCENE, shaft_radius=0.004, min_insertion=0.05, max_insertion=0.24)
    root = ET.fromstring(instrument_urdf(scene))
    capsule = root.find("link[@name='shaft']/collision/geometry/capsule")
    assert float(capsule.get("radius")) == 0.004
    assert float(capsule.get("length")) == shaft_length(scene) == 0.24
    limit = root.find("joint[@name='insertion']/limit")
    assert (float(limit.get("lower")), float(limit.get("upper"))) == (0.05, 0.24)
    with SlaveSim(scene) as s:
        cid, body = s.client_id, s.bodies["right"]
        shape = pb.getCollisionShapeData(body, SHAFT_LINK, physicsClientId=cid)[0]
        assert shape[2] == pb.GEOM_CAPSULE
        assert shape[3][:2] == pytest.approx((0.24, 0.004))
        for j, kin_lo, kin_hi in zip(
            range(3), s.kinematics["right"].lower, s.kinematics["right"].upper, strict=True
        ):
            info = pb.getJointInfo(body, j, physicsClientId=cid)
            assert info[8:10] == pytest.approx((kin_lo, kin_hi))


# ------------------------------------------------------------------------------ simulation


def test_pybullet_tip_matches_fk_after_convergence(sim: SlaveSim) -> None:
    targets = {
        "right": NOMINAL_RIGHT_TIP + np.array([0.01, 0.01, -0.01]),
        "left": NOMINAL_LEFT_TIP + 0.01,
    }
    for arm, tip in targets.items():
        assert sim.command(arm, tip) is None
    state = step_until(sim, lambda s: np.abs(s.joint_velocities).max() < 1e-9 and s.step > 5)
    for i, arm in enumerate(ARMS):
        kin = sim.kinematics[arm]
        np.testing.assert_allclose(state.tips[i], kin.fk(state.joints[i]), atol=1e-6)
        np.testing.assert_allclose(state.tips[i], targets[arm], atol=1e-6)


def test_measured_orientation_is_the_tool_frame_of_the_joint_angles(sim: SlaveSim) -> None:
    targets = {"right": NOMINAL_RIGHT_TIP + np.array([0.0, 0.02, -0.01]), "left": NOMINAL_LEFT_TIP}
    for arm, tip in targets.items():
        assert sim.command(arm, tip) is None
    state = step_until(sim, lambda s: np.abs(s.joint_velocities).max() < 1e-9 and s.step > 5)
    assert state.orientations.shape == (2, 4)
    for i, arm in enumerate(ARMS):
        kin = sim.kinematics[arm]
        q = state.orientations[i]
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-6)
        rot = np.array(pb.getMatrixFromQuaternion(q)).reshape(3, 3)
        shaft = state.tips[i] - kin.port
        np.testing.assert_allclose(rot[:, 0], shaft / np.linalg.norm(shaft), atol=1e-6)
        yaw, pitch, _ = state.joints[i]
        c, s_ = math.cos(yaw), math.sin(yaw)
        rz = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        c, s_ = math.cos(pitch), math.sin(pitch)
        ry = np.array([[c, 0.0, s_], [0.0, 1.0, 0.0], [-s_, 0.0, c]])
        np.testing.assert_allclose(rot, kin.rotation @ rz @ ry, atol=1e-6)  # no roll
    with pytest.raises(ValueError):
        state.orientations[0, 0] = 1.0


def test_reset_teleports_to_the_ik_solution(sim: SlaveSim) -> None:
    right, left = (
        NOMINAL_RIGHT_TIP + np.array([0.0, 0.02, 0.0]),
        NOMINAL_LEFT_TIP - np.array([0.0, 0.02, 0.0]),
    )
    state = sim.reset(right, left)
    assert state.step == 0 and state.faults == ()
    np.testing.assert_allclose(state.tips, [right, left], atol=1e-6)
    np.testing.assert_array_equal(state.joint_velocities, 0.0)
    with pytest.raises(ValueError, match="workspace"):
        sim.reset(HI + 0.01, left)
    with pytest.raises(ValueError, match="collide"):
        sim.reset(left_shaft_point(), NOMINAL_LEFT_TIP)


def test_setpoint_outside_the_workspace_is_refused_and_the_arm_holds(sim: SlaveSim) -> None:
    start = sim.state.tips.copy()
    outside = NOMINAL_RIGHT_TIP.copy()
    outside[1] = HI[1] + 0.005
    assert sim.command("right", outside) == FAULT_WORKSPACE
    state = sim.step()
    assert [(f.arm, f.code) for f in state.faults] == [("right", FAULT_WORKSPACE)]
    for _ in range(20):
        state = sim.step()
    assert state.faults == ()
    np.testing.assert_allclose(state.tips, start, atol=1e-6)


def test_setpoint_beyond_the_insertion_limit_is_refused(sim: SlaveSim) -> None:
    kin = sim.kinematics["right"]
    grid = workspace_grid()
    too_deep = grid[kin.ik(grid, check=False)[:, 2] > SCENE.max_insertion]
    assert len(too_deep) > 0, "the scene changed: no box point is beyond the right arm's reach"
    target_before = sim.state.target_tips[0].copy()
    assert sim.command("right", too_deep[0]) == FAULT_JOINT_LIMIT
    state = sim.step()
    assert state.fault_codes == (FAULT_JOINT_LIMIT,)
    assert "insertion" in state.faults[0].detail
    np.testing.assert_array_equal(state.target_tips[0], target_before)


def test_setpoint_onto_the_other_shaft_is_refused(sim: SlaveSim) -> None:
    """Commanding the right tip onto the left shaft: the right arm holds, fault 'collision'."""
    start = sim.state.tips.copy()
    on_shaft = left_shaft_point(0.8)
    assert SCENE.in_workspace(on_shaft)
    assert sim.kinematics["right"].within_limits(sim.kinematics["right"].ik(on_shaft, False))
    assert sim.command("right", on_shaft) == FAULT_COLLISION
    for k in range(30):
        state = sim.step()
        if k == 0:
            assert [(f.arm, f.code) for f in state.faults] == [("right", FAULT_COLLISION)]
    np.testing.assert_allclose(state.tips, start, atol=1e-6)
    assert state.min_distance > 0.01
    # A valid setpoint afterwards is followed again.
    assert sim.command("right", NOMINAL_RIGHT_TIP + np.array([0.0, 0.005, 0.0])) is None


def test_clearance_refuses_setpoints_that_come_too_close() -> None:
    beside = left_shaft_point(0.8) + np.array([0.0, 2 * SCENE.shaft_radius + 0.002, 0.0])
    with SlaveSim() as loose:
        assert loose.command("right", beside) is None
    with SlaveSim(clearance=0.004) as strict:
        assert strict.command("right", beside) == FAULT_COLLISION


def test_a_collision_while_moving_is_detected_and_both_arms_hold(sim: SlaveSim) -> None:
    """Both ends are collision-free, but the jump between them sweeps through the left shaft."""
    side = np.array([0.0, 0.01, 0.0])
    above, below = left_shaft_point(0.8) + side, left_shaft_point(0.8) - side
    sim.reset(above, NOMINAL_LEFT_TIP)
    assert sim.command("right", below) is None
    hit = step_until(sim, lambda s: FAULT_COLLISION in s.fault_codes, max_steps=200)
    assert hit.faults[-1].arm == "both" and hit.min_distance < 0.0
    held = [sim.step() for _ in range(10)][-1]
    np.testing.assert_allclose(held.tips, hit.tips, atol=1e-4)
    np.testing.assert_allclose(held.joint_velocities, 0.0, atol=1e-6)
    assert FAULT_COLLISION in held.fault_codes  # still touching: reported every step
    # Backing out is a collision-free target: accepted, followed, and the fault clears.
    assert sim.command("right", above) is None
    clear = step_until(sim, lambda s: s.min_distance > 0.0 and not s.faults, max_steps=200)
    assert clear.min_distance > 0.0


def test_measured_tips_follow_a_circle_at_1khz(sim: SlaveSim) -> None:
    centre, radius = NOMINAL_RIGHT_TIP, 0.01
    errors = []
    for k in range(1, 1001):  # one turn in one second at 1 kHz
        phase = 2 * math.pi * k / 1000
        target = centre + radius * np.array([0.0, math.sin(phase), math.cos(phase) - 1.0])
        assert sim.command("right", target) is None
        state = sim.step()
        errors.append(np.linalg.norm(state.tips[0] - target))
    assert max(errors) < TRACKING_TOLERANCE
    assert state.time == pytest.approx(1.0)
    np.testing.assert_allclose(state.tips[1], NOMINAL_LEFT_TIP, atol=1e-6)


def test_a_soft_gain_lags_but_still_tracks_within_a_millimetre() -> None:
    """The measured tip is read from the physics: with a soft gain it visibly lags."""
    with SlaveSim(position_gain=0.3) as soft:
        errors = []
        for k in range(1, 501):
            phase = 2 * math.pi * k / 1000
            target = NOMINAL_RIGHT_TIP + 0.01 * np.array([0.0, math.sin(phase), 0.0])
            soft.command("right", target)
            errors.append(np.linalg.norm(soft.step().tips[0] - target))
    assert 1e-5 < max(errors[50:]) < LAGGING_TOLERANCE


def test_rest_stops_the_motion_and_holds(sim: SlaveSim) -> None:
    assert sim.command("right", NOMINAL_RIGHT_TIP + np.array([0.0, 0.03, 0.0])) is None
    for _ in range(5):
        moving = sim.step()
    assert np.abs(moving.joint_velocities[0]).max() > 0.1
    sim.rest()
    stopped = sim.step()
    np.testing.assert_allclose(stopped.joint_velocities, 0.0, atol=1e-6)
    later = [sim.step() for _ in range(50)][-1]
    np.testing.assert_allclose(later.tips, stopped.tips, atol=1e-6)
    for i, arm in enumerate(ARMS):
        assert sim.kinematics[arm].within_limits(later.joints[i])


def test_two_instances_are_independent() -> None:
    a, b = SlaveSim(), SlaveSim()
    try:
        assert a.client_id != b.client_id
        assert a.command("right", NOMINAL_RIGHT_TIP + np.array([0.0, 0.02, 0.0])) is None
        for _ in range(100):
            a.step()
            state_b = b.step()
        assert a.state.tips[0, 1] == pytest.approx(NOMINAL_RIGHT_TIP[1] + 0.02, abs=1e-6)
        np.testing.assert_allclose(state_b.tips[0], NOMINAL_RIGHT_TIP, atol=1e-6)
        a.close()
        assert b.step().step == 101
        with pytest.raises(RuntimeError, match="closed"):
            a.step()
    finally:
        a.close()
        b.close()


def test_context_manager_disconnects() -> None:
    with SlaveSim() as s:
        client = s.client_id
        assert pb.getConnectionInfo(physicsClientId=client)["isConnected"] == 1
    assert s.closed
    assert pb.getConnectionInfo(physicsClientId=client)["isConnected"] == 0
    s.close()  # idempotent


def test_an_unclosed_instance_disconnects_when_collected() -> None:
    s = SlaveSim()
    client = s.client_id
    del s
    gc.collect()
    assert pb.getConnectionInfo(physicsClientId=client)["isConnected"] == 0


def random_reachable_pairs(n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Tip pairs inside the box and the joint limits, many of them close to each other."""
    rng = np.random.default_rng(seed)
    kins = [kinematics(arm) for arm in ARMS]
    pairs = []
    while len(pairs) < n:
        left = rng.uniform(LO, HI)
        if len(pairs) % 2:  # near the left shaft, to test the short range
            left_port = SCENE.port("left")
            right = left_port + rng.uniform(0.5, 1.0) * (left - left_port)
            right = right + rng.normal(scale=0.006, size=3)
        else:
            right = rng.uniform(LO, HI)
        tips = (right, left)
        if all(
            SCENE.in_workspace(t) and k.within_limits(k.ik(t, False))
            for k, t in zip(kins, tips, strict=True)
        ):
            pairs.append(tips)
    return pairs


def test_analytic_and_pybullet_distances_agree() -> None:
    """Over random configurations, including touching and interpenetrating shafts."""
    with SlaveSim() as s:
        distances = []
        for right, left in random_reachable_pairs(60):
            for arm, tip in zip(ARMS, (right, left), strict=True):
                q = s.kinematics[arm].ik(tip)
                for j in range(3):
                    pb.resetJointState(s.bodies[arm], j, q[j], physicsClientId=s.client_id)
            analytic = s.analytic_distance(np.array([right, left]))
            assert s.pybullet_distance(1.0) == pytest.approx(analytic, abs=1e-6)
            narrow = s.pybullet_distance(0.005)
            assert narrow == (pytest.approx(analytic, abs=1e-6) if analytic < 0.005 else 0.005)
            distances.append(analytic)
        assert min(distances) < 0.0 < max(distances)  # both sides of contact were compared
        assert sum(d < 0.005 for d in distances) > 10
    with SlaveSim(collision_method="pybullet") as s:
        assert s.state.min_distance == s.query_distance  # nominal tips are far apart


def test_state_shapes_and_read_only_arrays(sim: SlaveSim) -> None:
    state = sim.step()
    for name in ("tips", "joints", "joint_velocities", "target_joints", "target_tips"):
        arr = getattr(state, name)
        assert arr.shape == (2, 3)
        with pytest.raises(ValueError):
            arr[0, 0] = 1.0
    np.testing.assert_array_equal(state.tip("left"), state.tips[1])


def test_bad_input_gets_a_clear_error(sim: SlaveSim) -> None:
    with pytest.raises(ValueError, match="unknown arm"):
        sim.command("middle", NOMINAL_RIGHT_TIP)
    with pytest.raises(ValueError, match="NaN"):
        sim.command("right", [0.0, np.inf, 0.0])
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        sim.command("right", [0.0, 0.0])
    with pytest.raises(ValueError, match="rate_hz"):
        SlaveSim(rate_hz=0.0)
    with pytest.raises(ValueError, match="collision_method"):
        SlaveSim(collision_method="magic")
    with pytest.raises(ValueError, match="max_forces"):
        SlaveSim(max_forces=(1.0, 1.0))
