"""sim_server.robot.SimRobot in pybullet DIRECT: eq. 1 base motion, deadman, odometry, arm and
gripper control, and a grasp that holds the contract's cylinder by friction alone."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from protocol.robot import (
    CLOSED_GAP_M,
    OPEN_GAP_M,
    Q_CANDLE,
    Q_FOLDED,
    QD_MAX_RADPS,
    T_BASE_ARM0,
    WHEEL_RADIUS_M,
    fk,
    ik_closest,
    sensors,
    twist_from_wheels,
    wheels_from_twist,
)
from sim_server.robot import PHYSICS_DT_S, SimRobot, configure_physics

# The contract's workpiece.
CYL_RADIUS_M, CYL_HEIGHT_M, CYL_MASS_KG, CYL_FRICTION = 0.015, 0.09, 0.05, 1.0


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    configure_physics(cid, gravity=True)
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=(5, 5, 0.05), physicsClientId=cid)
    floor = p.createMultiBody(0.0, col, basePosition=(0, 0, -0.05), physicsClientId=cid)
    p.changeDynamics(floor, -1, lateralFriction=1.0, physicsClientId=cid)
    yield cid
    p.disconnect(cid)


class Clock:
    """Steps one robot and the physics at the fixed dt, like the sim does."""

    def __init__(self, client: int, robot: SimRobot) -> None:
        self.client, self.robot, self.t_s = client, robot, 0.0

    def run(self, seconds: float, wheels: np.ndarray | None = None) -> None:
        for _ in range(int(round(seconds / PHYSICS_DT_S))):
            if wheels is not None:
                self.robot.set_wheel_speeds(wheels, self.t_s)
            self.robot.apply(self.t_s, PHYSICS_DT_S)
            p.stepSimulation(physicsClientId=self.client)
            self.t_s += PHYSICS_DT_S


def _T(x: float, y: float, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, x], [s, c, y], [0, 0, 1.0]])


START = (0.4, -0.3, 0.7)


@pytest.mark.parametrize(
    ("wheels", "label"),
    [
        (np.full(4, 5.0), "forward"),
        (np.array([-5.0, 5.0, 5.0, -5.0]), "strafe left"),
        (np.array([-5.0, 5.0, -5.0, 5.0]), "rotate ccw"),
        (np.array([2.0, 6.0, 1.0, 3.0]), "mixed"),
    ],
)
def test_base_moves_as_eq1_says(client, wheels, label):
    robot = SimRobot(client, "youbot1", START, q_arm_rad=Q_FOLDED)
    clock = Clock(client, robot)
    duration = 2.0
    clock.run(duration, wheels)
    v_long, v_trans, omega = twist_from_wheels(wheels)
    # Hand integration of a constant body twist (circular arc), in the start frame.
    if abs(omega) < 1e-12:
        dx, dy = v_long * duration, v_trans * duration
    else:
        th = omega * duration
        dx = (v_long * math.sin(th) - v_trans * (1 - math.cos(th))) / omega
        dy = (v_long * (1 - math.cos(th)) + v_trans * math.sin(th)) / omega
    expected = _T(*START) @ np.array([dx, dy, 1.0])
    x, y, yaw = robot.base_pose()
    travel = math.hypot(dx, dy)
    if travel > 0.05:
        assert math.hypot(x - expected[0], y - expected[1]) < 0.02 * travel, label
    else:
        assert math.hypot(x - START[0], y - START[1]) < 2e-3, label
    turned = math.remainder(yaw - START[2], 2 * math.pi)
    if abs(omega * duration) > 0.05:
        assert abs(turned - omega * duration) < 0.02 * abs(omega * duration), label
    else:
        assert abs(turned) < 1e-3, label
    if label == "forward":  # 5 rad/s * 0.0475 m for 2 s = 0.475 m
        assert math.isclose(travel, 5.0 * WHEEL_RADIUS_M * duration)
    # On the floor, level.
    z, roll, pitch = robot.base_height_tilt()
    assert abs(z) < 1e-3 and abs(roll) < 1e-3 and abs(pitch) < 1e-3
    # The wheels spin visually with the commanded speed.
    for name, w in zip(("fl", "fr", "rl", "rr"), wheels, strict=True):
        angle = p.getJointState(
            robot.body_id, robot.link_index(f"wheel_link_{name}"), physicsClientId=client
        )[0]
        expected_angle = math.remainder(w * duration, 2 * math.pi)
        assert abs(math.remainder(angle - expected_angle, 2 * math.pi)) < 1e-3


@pytest.mark.parametrize("push", ["into the side", "into the corner"])
def test_a_base_against_a_box_stalls_and_its_arm_stays(client, push):
    """Driven past a fixed box with its side pressing on it (forward and sideways into it) or
    straight at its face, the base stalls where it touches (no velocity into the box, as
    wheels slip on a real one) and slides along it; the arm keeps its pose (a velocity set into
    the contact had the solver fling the arm's joints by radians)."""
    half = (0.3, 0.3, 0.35)
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    box = p.createMultiBody(0.0, col, basePosition=(0.4, 0.55, half[2]), physicsClientId=client)
    q = np.array(Q_CANDLE)
    robot = SimRobot(client, "youbot1", (0.0, 0.0, 0.0), q_arm_rad=q)
    robot.set_arm_targets(q)
    clock = Clock(client, robot)
    clock.run(0.5)  # settled
    q0 = np.array(robot.joint_state().q_rad)
    wheels = wheels_from_twist(0.2, 0.1, 0.0) if push == "into the side" else \
        wheels_from_twist(0.0, 0.2, 0.0)
    worst = 0.0
    for _ in range(30):
        clock.run(0.1, wheels)
        worst = max(worst, float(np.abs(np.array(robot.joint_state().q_rad) - q0).max()))
    x, y, _ = robot.base_pose()
    assert p.getClosestPoints(robot.body_id, box, 0.01, physicsClientId=client), \
        "the base should have reached the box"
    deepest = min(cp[8] for cp in p.getClosestPoints(robot.body_id, box, 0.01,
                                                     physicsClientId=client))
    assert deepest > -0.005, f"the chassis is {-deepest * 1000:.1f} mm inside the box"
    assert worst < math.radians(2.0), f"an arm joint moved {math.degrees(worst):.1f} deg"
    if push == "into the side":
        assert x > 0.5, f"the base should have slid along the box, it is at x {x:.2f} m"


def test_deadman_stops_the_base(client):
    robot = SimRobot(client, "youbot2", (0.0, 0.0, 0.0), q_arm_rad=Q_FOLDED)
    clock = Clock(client, robot)
    wheels = np.full(4, 8.0)
    robot.set_wheel_speeds(wheels, stamp_s=0.0)  # one command, never refreshed
    clock.run(2.0)
    v = 8.0 * WHEEL_RADIUS_M
    x, y, _ = robot.base_pose()
    # Moved for the 0.3 s deadman time only, then stopped.
    assert abs(x - v * robot.deadman_s) < v * 2 * PHYSICS_DT_S + 1e-3
    np.testing.assert_array_equal(robot.applied_wheel_speeds(), np.zeros(4))
    lin, ang = p.getBaseVelocity(robot.body_id, physicsClientId=client)
    assert math.hypot(lin[0], lin[1]) < 1e-3 and abs(ang[2]) < 1e-3
    # A fresh command drives again.
    clock.run(0.5, wheels)
    assert robot.base_pose()[0] > x + 0.9 * v * 0.5


def _drive_pattern(clock: Clock) -> None:
    for wheels in ([6, 6, 6, 6], [-4, 4, -4, 4], [-3, 5, 5, -3], [2, -1, 4, 0]):
        clock.run(1.0, np.array(wheels, dtype=float))


def test_odometry_without_noise_matches_truth(client):
    robot = SimRobot(client, "youbot1", START, q_arm_rad=Q_FOLDED)
    _drive_pattern(Clock(client, robot))
    odom = robot.odometry()
    truth_in_odom = np.linalg.inv(_T(*START)) @ _T(*robot.base_pose())
    assert math.hypot(odom.x_m - truth_in_odom[0, 2], odom.y_m - truth_in_odom[1, 2]) < 1e-3
    yaw_truth = math.atan2(truth_in_odom[1, 0], truth_in_odom[0, 0])
    assert abs(math.remainder(odom.yaw_rad - yaw_truth, 2 * math.pi)) < math.radians(0.1)
    assert math.hypot(odom.x_m, odom.y_m) > 0.3  # it did go somewhere
    np.testing.assert_allclose(
        (odom.v_long_mps, odom.v_trans_mps, odom.omega_radps), twist_from_wheels([2, -1, 4, 0])
    )
    assert odom.wheel_speeds_radps == (2.0, -1.0, 4.0, 0.0)


def test_noisy_odometry_is_deterministic_per_seed(client):
    results = []
    for seed in (5, 5, 6):
        robot = SimRobot(
            client,
            "youbot1",
            START,
            q_arm_rad=Q_FOLDED,
            rng=np.random.default_rng(seed),
            wheel_noise_fraction=0.1,
        )
        _drive_pattern(Clock(client, robot))
        o = robot.odometry()
        truth = np.linalg.inv(_T(*START)) @ _T(*robot.base_pose())
        results.append((o.x_m, o.y_m, o.yaw_rad, truth[0, 2], truth[1, 2]))
        p.removeBody(robot.body_id, physicsClientId=client)
    assert results[0][:3] == results[1][:3]
    assert results[0][:3] != results[2][:3]
    # Noise makes the odometry drift from the truth, but not wildly.
    drift = math.hypot(results[0][0] - results[0][3], results[0][1] - results[0][4])
    assert 1e-5 < drift < 0.05


def test_arm_moves_at_the_speed_limit_and_camera_follows(client):
    robot = SimRobot(client, "youbot1", START, q_arm_rad=Q_FOLDED)
    clock = Clock(client, robot)
    target = Q_FOLDED + np.array([1.2, -0.6, 0.5, -0.4, 1.0])
    robot.set_arm_targets(target)
    clock.run(0.5)
    moved = robot.joint_state().q_rad - Q_FOLDED
    # Half a second at 90 deg/s: 0.785 rad, not more, on the joints that have further to go.
    assert abs(moved[0] - QD_MAX_RADPS[0] * 0.5) < 0.03
    assert abs(moved[4] - QD_MAX_RADPS[4] * 0.5) < 0.03
    clock.run(1.5)
    state = robot.joint_state()
    np.testing.assert_allclose(state.q_rad, target, atol=2e-3)
    np.testing.assert_allclose(state.dq_radps, 0.0, atol=1e-2)
    # The eye-in-hand camera sits where fk and the mount put it (for the measured q).
    T_world_base = np.eye(4)
    T_world_base[:2, :2] = _T(*robot.base_pose())[:2, :2]
    T_world_base[:2, 3] = robot.base_pose()[:2]
    expected = T_world_base @ T_BASE_ARM0 @ fk(state.q_rad) @ sensors.T_TCP_CAMERA1
    pos, R = robot.camera_pose()
    np.testing.assert_allclose(pos, expected[:3, 3], atol=2e-4)
    np.testing.assert_allclose(R, expected[:3, :3], atol=2e-3)
    lpos, _ = robot.laser_pose()
    np.testing.assert_allclose(lpos, (T_world_base @ sensors.T_BASE_LASER)[:3, 3], atol=2e-4)
    # The arm's reaction did not shove the base.
    np.testing.assert_allclose(robot.base_pose(), START, atol=1e-3)


def test_invalid_commands_raise_and_change_nothing(client):
    robot = SimRobot(client, "youbot2", (0.0, 0.0, 0.0), q_arm_rad=Q_FOLDED)
    good = Q_CANDLE + 0.1
    robot.set_arm_targets(good)
    for bad in (
        [0.0, -0.2, 0.0, 0.0, 0.0],  # joint 2 below its 0 rad stop
        [3.0, 1.0, 0.0, 0.0, 0.0],  # joint 1 beyond 169 deg
        [0.0, 1.0, 0.0, 0.0],  # four joints
        [0.0, 1.0, math.nan, 0.0, 0.0],
    ):
        with pytest.raises(ValueError):
            robot.set_arm_targets(bad)
        np.testing.assert_array_equal(robot.arm_targets(), good)
    with pytest.raises(ValueError, match="joint 2"):
        robot.set_arm_targets([0.0, -0.2, 0.0, 0.0, 0.0])
    for opening, force in ((0.05, 5.0), (0.01, 5.0), (0.03, 0.0), (0.03, 50.0), (math.nan, 5.0)):
        with pytest.raises(ValueError):
            robot.set_gripper(opening, force)
    robot.set_wheel_speeds([1, 1, 1, 1], 0.0)
    for bad_wheels in ([1, 1, 1], [100, 0, 0, 0], [math.inf, 0, 0, 0]):
        with pytest.raises(ValueError):
            robot.set_wheel_speeds(bad_wheels, 0.1)
    Clock(client, robot).run(PHYSICS_DT_S)
    np.testing.assert_array_equal(robot.applied_wheel_speeds(), np.ones(4))
    with pytest.raises(ValueError, match="no laser"):
        robot.laser_pose()


def _make_cylinder(client: int, xy: tuple[float, float]) -> int:
    col = p.createCollisionShape(
        p.GEOM_CYLINDER, radius=CYL_RADIUS_M, height=CYL_HEIGHT_M, physicsClientId=client
    )
    body = p.createMultiBody(
        CYL_MASS_KG, col, basePosition=(xy[0], xy[1], CYL_HEIGHT_M / 2), physicsClientId=client
    )
    p.changeDynamics(body, -1, lateralFriction=CYL_FRICTION, physicsClientId=client)
    return body


def test_grasp_lift_and_hold_by_friction(client):
    robot = SimRobot(client, "youbot1", (0.0, 0.0, 0.0), q_arm_rad=Q_FOLDED)
    clock = Clock(client, robot)
    cyl_xy = (0.45, 0.0)  # 0.16 m beyond the chassis front, in reach of the arm
    cylinder = _make_cylinder(client, cyl_xy)
    q = robot.joint_state().q_rad

    def move_tcp(z_from: float, z_to: float, steps: int) -> None:
        # Straight vertical line, gripper pointing down, in 1 cm waypoints (as the arm service).
        nonlocal q
        for z in np.linspace(z_from, z_to, steps + 1)[1:]:
            target = np.array([cyl_xy[0], cyl_xy[1], z]) - T_BASE_ARM0[:3, 3]
            q = ik_closest(target, math.pi / 2, q)
            robot.set_arm_targets(q)
            clock.run(0.1)

    def cylinder_in_tcp() -> np.ndarray:
        pos, R = robot.tcp_pose()
        c = np.array(p.getBasePositionAndOrientation(cylinder, physicsClientId=client)[0])
        return R.T @ (c - pos)

    # Grasp height: tcp 6 cm above the floor, so the palm (4 cm above the tcp) clears the top.
    robot.set_gripper(OPEN_GAP_M, 10.0)
    move_tcp(0.30, 0.16, 1)
    clock.run(2.0)
    move_tcp(0.16, 0.06, 10)
    clock.run(0.5)
    # The fingers passed either side without touching it.
    c_pos = p.getBasePositionAndOrientation(cylinder, physicsClientId=client)[0]
    np.testing.assert_allclose(c_pos, (*cyl_xy, CYL_HEIGHT_M / 2), atol=1e-3)
    robot.set_gripper(CLOSED_GAP_M, 10.0)
    clock.run(1.0)
    state = robot.joint_state()
    assert state.finger_contacts == (frozenset({cylinder}), frozenset({cylinder}))
    assert min(state.finger_force_n) > 8.0 and state.finger_stalled == (True, True)
    assert math.isclose(state.opening_m, 2 * CYL_RADIUS_M, abs_tol=1e-3)

    move_tcp(0.06, 0.16, 10)
    clock.run(0.5)
    held = cylinder_in_tcp()
    z_lifted = p.getBasePositionAndOrientation(cylinder, physicsClientId=client)[0][2]
    assert z_lifted > CYL_HEIGHT_M / 2 + 0.095  # lifted the full 10 cm
    clock.run(5.0)
    slip = float(np.linalg.norm(cylinder_in_tcp() - held))
    assert slip < 0.005
    assert p.getNumConstraints(physicsClientId=client) == 0  # held by contact and friction only
    state = robot.joint_state()
    assert min(state.finger_force_n) > 8.0 and state.finger_stalled == (True, True)

    # Opening lets it go: it falls to the floor.
    robot.set_gripper(OPEN_GAP_M, 10.0)
    clock.run(1.0)
    assert p.getBasePositionAndOrientation(cylinder, physicsClientId=client)[0][2] < 0.05
    assert robot.joint_state().finger_contacts == (frozenset(), frozenset())
