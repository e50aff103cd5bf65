"""The arm service: named poses and their geometry, the goal state machine on synthetic joint
states, grasp judgement, the lockstep adapter on Zenoh, and one grasp-lift-present in physics."""

from __future__ import annotations

import argparse
import math
import queue
import time

import numpy as np
import pybullet as p
import pytest
from _support import decode_qr

from protocol import codec
from protocol import messages as m
from protocol.keys import Keys
from protocol.robot import (
    CLOSED_GAP_M,
    OPEN_GAP_M,
    Q_TUCKED,
    QD_MAX_RADPS,
    XTION,
    fk,
    mounts,
    tool_pitch_roll,
    within_limits,
)
from protocol.robot.gripper import FINGER_MAX_SPEED_MPS
from services.arm import (
    ArmConfig,
    ArmExecutor,
    GoalRefused,
    T_base_camera,
    T_base_tcp,
    camera_pose_q,
    clearance,
    plan_goal,
)
from services.arm.geometry import TAKE_INSERTION_M, path_clearance
from services.arm.goals import ArmState, JudgeGrasp, Move, SetGripper, joint_path
from services.arm.service import ArmService
from services.runtime import Node
from services.settings import add_config_arguments, config_from_args
from sim_server import render, world
from sim_server.config import SimConfig
from sim_server.simulation import Simulation, camera_spec

C = ArmConfig()
DT_S = 1.0 / 30.0  # the sim's default tick
TARGET = (0.405, 0.0, 0.045)  # the cylinder 0.10 m ahead of the bumper, centre 0.045 m up
HANDOVER_END = (0.45, 0.0, 0.45)  # the end face of the object youbot1 holds out, for youbot2
K = XTION.intrinsics()


def goal(goal_id: int, name: str, target=None, stamp: float = 0.0) -> m.ArmGoal:
    return m.ArmGoal(stamp=stamp, goal_id=goal_id, name=name, target_base_m=target)


def plan(robot: str, name: str, q, target=None, holding: bool = False):
    return plan_goal(robot, goal(1, name, target), ArmState(np.asarray(q, float), holding), C)


def pitch_of(q) -> float:
    return tool_pitch_roll(fk(q))[0]


# -- named poses ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def y1_poses() -> dict[str, np.ndarray]:
    """youbot1's chain of goals, each planned from the end of the one before."""
    q_search = plan("youbot1", "search", Q_TUCKED).final_q_rad
    poses = {"search": np.array(q_search)}
    chain = [("approach", None, False), ("pre_grasp", TARGET, False), ("grasp", TARGET, False),
             ("lift", None, True), ("present", None, True), ("release", None, True),
             ("stow", None, False)]
    q = poses["search"]
    for name, target, holding in chain:
        q = np.array(plan("youbot1", name, q, target, holding).final_q_rad)
        poses[name] = q
    return poses


@pytest.mark.parametrize("name", ["search", "approach", "pre_grasp", "grasp", "lift", "present",
                                  "release", "stow"])
def test_every_youbot1_goal_is_reachable_from_the_search_pose(y1_poses, name):
    target = TARGET if name in ("pre_grasp", "grasp") else None
    # lift is relative (0.1 m up from where the tcp is): from the search pose's tcp, 0.4 m up
    # and pitched 20 deg, that is beyond joint 4's limit; it follows a grasp.
    start = y1_poses["grasp" if name == "lift" else "search"]
    pl = plan("youbot1", name, start, target, holding=name in ("lift", "present"))
    q = np.array(pl.final_q_rad)
    assert within_limits(q)
    assert clearance("youbot1", q)[0] >= 0.0
    for step in pl.steps:
        if isinstance(step, Move):
            assert all(within_limits(w) for w in step.waypoints)


def test_youbot1_pose_geometry(y1_poses):
    T = T_base_camera("youbot1", y1_poses["search"])
    assert T[:3, 3] == pytest.approx((C.search_camera_x_m, 0.0, C.search_camera_height_m),
                                     abs=1e-6)
    # Optical axis = approach axis, 20 deg below the horizon, straight ahead.
    assert math.degrees(math.asin(-T[2, 2])) == pytest.approx(20.0, abs=1e-6)
    assert T[1, 2] == pytest.approx(0.0, abs=1e-9)
    assert pitch_of(y1_poses["approach"]) == pytest.approx(math.radians(60.0), abs=1e-6)
    # Grasp from above: tcp 0.06 m up (palm 1 cm over the 0.09 m top), pre-grasp 0.16 m.
    assert T_base_tcp(y1_poses["pre_grasp"])[:3, 3] == pytest.approx((0.405, 0, 0.16), abs=1e-6)
    assert T_base_tcp(y1_poses["grasp"])[:3, 3] == pytest.approx((0.405, 0, 0.06), abs=1e-6)
    assert pitch_of(y1_poses["grasp"]) == pytest.approx(math.pi / 2, abs=1e-6)
    assert T_base_tcp(y1_poses["lift"])[:3, 3] == pytest.approx((0.405, 0, 0.16), abs=1e-6)
    # Present: approach axis level, the camera 5 cm above it looking level ahead.
    Tp = T_base_tcp(y1_poses["present"])
    assert Tp[:3, 3] == pytest.approx((C.present_tcp_x_m, 0, C.present_tcp_height_m), abs=1e-6)
    assert Tp[:3, 2] == pytest.approx((1.0, 0.0, 0.0), abs=1e-9)
    Tc = T_base_camera("youbot1", y1_poses["present"])
    assert Tc[:3, 3] == pytest.approx((C.present_tcp_x_m - 0.15, 0, C.present_tcp_height_m
                                       + 0.05), abs=1e-6)
    np.testing.assert_allclose(y1_poses["stow"], Q_TUCKED, atol=1e-12)


def floor_x_m(T_base_cam: np.ndarray, v_px: float) -> float:
    """x (base_link) where the centre column's ray through row ``v_px`` meets the floor."""
    d = T_base_cam[:3, :3] @ np.array([0.0, (v_px - K.cy_px) / K.fy_px, 1.0])
    return float(T_base_cam[0, 3] - T_base_cam[2, 3] * d[0] / d[2])


def test_approach_pose_sees_the_floor_band_of_the_final_approach(y1_poses):
    T = T_base_camera("youbot1", y1_poses["approach"])
    far, near = floor_x_m(T, 0.0), floor_x_m(T, K.cy_px * 2)
    assert far == pytest.approx(0.80, abs=0.01)
    # The grasp point's foot (front edge on the floor) is seen above the gripper, which fills
    # the image from 14 deg below the centre (test_the_gripper_leaves_the_cylinder_in_view).
    foot = np.linalg.inv(T) @ np.array([TARGET[0] - 0.015, 0.0, 0.0, 1.0])
    assert math.degrees(math.atan2(foot[1], foot[2])) < 13.0
    assert near < TARGET[0] - 0.015


def test_an_unreachable_or_invalid_goal_is_refused_with_its_reason(y1_poses):
    q = y1_poses["search"]
    with pytest.raises(GoalRefused, match=r"^unreachable: .*out of reach"):
        plan("youbot1", "grasp", q, (0.9, 0.0, 0.045))
    with pytest.raises(GoalRefused, match=r"^unreachable: grasp tcp height"):
        plan("youbot1", "grasp", q, (0.405, 0.0, -0.03))
    with pytest.raises(GoalRefused, match=r"^unreachable: .*joint 4 = -103.6 deg"):
        plan("youbot1", "lift", q)  # 0.1 m above the search pose's tcp
    with pytest.raises(GoalRefused, match=r"^invalid: grasp needs target_base_m"):
        plan("youbot1", "grasp", q)
    with pytest.raises(GoalRefused, match=r"^invalid: search takes no target_base_m"):
        plan("youbot1", "search", q, TARGET)
    with pytest.raises(GoalRefused, match=r"^invalid: youbot2 has no goal 'approach'"):
        plan("youbot2", "approach", Q_TUCKED)
    # Right in front of the bumper the fingers would hit the laser: refused by the clearance.
    with pytest.raises(GoalRefused, match=r"^unreachable: the path brings the gripper - laser"):
        plan("youbot1", "grasp", q, (0.33, 0.0, 0.045))


def test_youbot2_poses_and_the_transit_round_its_chassis():
    q_search = np.array(plan("youbot2", "search", Q_TUCKED).final_q_rad)
    np.testing.assert_allclose(q_search, C.search_q_youbot2_rad)
    assert clearance("youbot2", q_search)[0] >= C.clearance_m
    # Swinging round straight from Q_TUCKED would drag the wrist through the chassis top ...
    direct = [Q_TUCKED, *joint_path(Q_TUCKED, q_search, C.joint_step_rad)]
    d, pair, _ = path_clearance("youbot2", direct)
    assert d < 0.0 and pair.endswith("- chassis")
    # ... so the planned move goes over it, through the raised transit pose.
    moves = [s for s in plan("youbot2", "search", Q_TUCKED).steps if isinstance(s, Move)]
    assert len(moves) == 1 and "transit" in moves[0].label
    assert path_clearance("youbot2", [Q_TUCKED, *moves[0].waypoints])[0] >= 0.0
    for name, target in (("stow", None), ("take", HANDOVER_END), ("carry", None),
                         ("release", None)):
        assert within_limits(plan("youbot2", name, q_search, target).final_q_rad)
    for name in ("pre_grasp", "grasp", "lift", "present", "approach"):  # youbot1's goals
        with pytest.raises(GoalRefused, match=rf"^invalid: youbot2 has no goal '{name}'"):
            plan("youbot2", name, q_search, TARGET if "grasp" in name else None)


# -- rendered views --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sim():
    s = Simulation(SimConfig(seed=11, camera_hz=0.0, laser_hz=0.0, fixed_room=True))
    yield s
    s.close()


def own_pixels(sim: Simulation, robot: str) -> tuple[np.ndarray, np.ndarray]:
    """(robot's own pixels, cylinder pixels) in its camera image (segmentation masks)."""
    pos, R = sim.robots[robot].camera_pose()
    spec = camera_spec(mounts(robot).camera, sim.config)
    _, _, _, _, seg = p.getCameraImage(
        spec.width_px, spec.height_px, viewMatrix=render.view_matrix(pos, R),
        projectionMatrix=render.projection_matrix(spec, pixel_shift_px=sim.renderer.pixel_shift_px),
        renderer=sim.renderer.flag, flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
        physicsClientId=sim.client)
    seg = np.asarray(seg).reshape(spec.height_px, spec.width_px)
    body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
    return body == sim.robots[robot].body_id, body == sim.world.cylinder_id


def test_youbot2s_search_pose_keeps_the_arm_out_of_its_camera_view(sim):
    bot2 = sim.robots["youbot2"]
    sim.robots["youbot1"].reset((1.4, 1.4, 0.0), q_arm_rad=Q_TUCKED)
    bot2.reset((-0.5, 0.0, 0.0), q_arm_rad=Q_TUCKED)
    q_take = plan("youbot2", "take", C.search_q_youbot2_rad, HANDOVER_END).final_q_rad
    bot2.reset((-0.5, 0.0, 0.0), q_arm_rad=q_take)
    own, _ = own_pixels(sim, "youbot2")
    assert own[120:].sum() > 500  # reaching out ahead, the arm fills the lower half
    bot2.reset((-0.5, 0.0, 0.0), q_arm_rad=C.search_q_youbot2_rad)
    own, _ = own_pixels(sim, "youbot2")
    assert own.sum() == 0


def test_the_gripper_leaves_the_cylinder_in_view_in_the_approach_pose(sim, y1_poses):
    sim.robots["youbot2"].reset((1.4, 1.4, 0.0), q_arm_rad=Q_TUCKED)
    bot1 = sim.robots["youbot1"]
    bot1.reset((-1.0, 0.0, 0.0), q_arm_rad=y1_poses["approach"])
    seen = {}
    for x in (0.38, TARGET[0], 0.6, 0.7):
        world.place_cylinder(sim.client, sim.world.cylinder_id, (-1.0 + x, 0.0))
        own, cyl = own_pixels(sim, "youbot1")
        rows = np.flatnonzero(cyl.any(axis=1))
        seen[x] = (cyl.sum(), rows.max() if rows.size else -1)
    top_of_gripper = int(np.flatnonzero(own.any(axis=1)).min())
    assert math.degrees(math.atan((top_of_gripper - K.cy_px) / K.fy_px)) == pytest.approx(
        14.0, abs=0.5)
    area, lowest = seen[TARGET[0]]
    assert area > 800 and lowest < top_of_gripper - 5  # whole, foot above the gripper
    assert all(seen[x][0] > 300 for x in seen), seen


# -- the executor on synthetic joint states ------------------------------------------------
class FakeArm:
    """Synthetic joint states: joints go to the commanded target at the joint speed limit,
    fingers at their speed; an object ``object_width_m`` wide between the pads stops them
    (both fingers stalled). ``frozen`` arms do not move."""

    def __init__(self, q, *, opening_m: float = OPEN_GAP_M, object_width_m: float | None = None
                 ) -> None:
        self.q = np.array(q, float)
        self.dq = np.zeros(5)
        self.target = self.q.copy()
        self.opening = opening_m
        self.open_cmd = opening_m
        self.force_cmd = 10.0
        self.object_width_m = object_width_m
        self.frozen = False
        self.jostled_until_s = -1.0
        """Before this sim time the left finger reports moving (not stalled) on the object."""
        self.t = 0.0
        self.tick = 0
        self.arm_cmds: list[m.ArmCommand] = []
        self.gripper_cmds: list[m.GripperCommand] = []

    def apply(self, out) -> None:
        if out.arm is not None:
            self.target = np.array(out.arm.q_rad)
            self.arm_cmds.append(out.arm)
        if out.gripper is not None:
            self.open_cmd, self.force_cmd = out.gripper.opening_m, out.gripper.max_force_n
            self.gripper_cmds.append(out.gripper)

    def step(self) -> None:
        if not self.frozen:
            step = np.clip(self.target - self.q, -QD_MAX_RADPS * DT_S, QD_MAX_RADPS * DT_S)
            self.q, self.dq = self.q + step, step / DT_S
            w = self.object_width_m
            lo = w if w is not None and self.opening >= w - 1e-9 else CLOSED_GAP_M
            want = max(self.open_cmd, lo)
            df = np.clip(want - self.opening, -2 * FINGER_MAX_SPEED_MPS * DT_S,
                         2 * FINGER_MAX_SPEED_MPS * DT_S)
            self.opening += df
        self.t += DT_S
        self.tick += 1

    def state(self) -> m.JointState:
        pinched = (self.object_width_m is not None and self.open_cmd < self.object_width_m
                   and self.opening <= self.object_width_m + 1e-9)
        pos = max(0.0, (self.opening - CLOSED_GAP_M) / 2.0)
        return m.JointState(stamp=self.t, tick=self.tick, arm_q_rad=tuple(self.q),
                            arm_dq_radps=tuple(self.dq), finger_position_m=(pos, pos),
                            finger_stalled=(pinched and self.t >= self.jostled_until_s,
                                            pinched))


def run(ex: ArmExecutor, arm: FakeArm, seconds: float, until=None) -> list[m.ArmStatus]:
    """Tick executor and fake arm together; stop early when ``until(status)`` holds."""
    out_statuses = []
    for _ in range(int(round(seconds / DT_S))):
        out = ex.update(arm.t, arm.state())
        arm.apply(out)
        out_statuses += out.statuses + ([out.repeat] if out.repeat else [])
        if until is not None and any(until(s) for s in out.statuses):
            break
        arm.step()
    return out_statuses


def ends(goal_id: int):
    return lambda s: s.goal_id == goal_id and s.state in ("done", "failed")


def states(statuses, goal_id: int) -> list[str]:
    out = []
    for s in statuses:
        if s.goal_id == goal_id and (not out or out[-1] != s.state):
            out.append(s.state)
    return out


def test_a_goal_goes_accepted_moving_done_and_the_arm_gets_there(y1_poses):
    arm = FakeArm(Q_TUCKED)
    ex = ArmExecutor("youbot1", C)
    ex.submit(goal(7, "search"))
    sts = run(ex, arm, 5.0, ends(7))
    assert states(sts, 7) == ["accepted", "moving", "done"]
    assert sts[-1].reason is None
    np.testing.assert_allclose(arm.q, y1_poses["search"], atol=C.goal_tolerance_rad)
    # Joint-space waypoints: no joint moves more than joint_step_rad between two commands.
    qs = [Q_TUCKED] + [np.array(c.q_rad) for c in arm.arm_cmds]
    assert (max(float(np.max(np.abs(b - a))) for a, b in zip(qs[:-1], qs[1:], strict=True))
               <= C.joint_step_rad)
    assert arm.gripper_cmds[0].opening_m == pytest.approx(OPEN_GAP_M)
    # Rate-limited at 90 deg/s, the largest joint move (q2, 129 deg) takes about 1.4 s.
    assert 1.3 < sts[-1].stamp < 2.5


class LateArm(FakeArm):
    """A FakeArm whose commands arrive ``delay_ticks`` ticks after they were sent (the loop's
    latency: a loaded machine, a slow link)."""

    def __init__(self, q, delay_ticks: int) -> None:
        super().__init__(q)
        self.in_flight: list = [None] * delay_ticks

    def apply(self, out) -> None:
        self.in_flight.append(out)
        super().apply(self.in_flight.pop(0) or _NO_OUTPUT)


class _NoOutput:
    arm = None
    gripper = None


_NO_OUTPUT = _NoOutput()


def search(robot: str, delay_ticks: int, config: ArmConfig) -> m.ArmStatus:
    """The final status of the search goal from tucked, the commands ``delay_ticks`` late."""
    arm = LateArm(Q_TUCKED, delay_ticks)
    ex = ArmExecutor(robot, config)
    ex.submit(goal(1, "search"))
    return run(ex, arm, 30.0, ends(1))[-1]


def test_a_joint_move_takes_as_long_whatever_the_loops_latency():
    """youBot_2's search goes via the transit pose (38 waypoints): its waypoints stream, so
    0.2 s of latency (6 ticks) costs about that once, not once per waypoint."""
    quick, late = search("youbot2", 0, C), search("youbot2", 6, C)
    assert quick.state == late.state == "done"
    assert late.stamp - quick.stamp < 1.0, (quick, late)
    # Waypoint by waypoint (no streaming) the same latency is paid at every waypoint: the goal
    # overran its 8 s (what a loaded machine did to youBot_2's first goal in realtime).
    strict = C.model_copy(update={"stream_lookahead_s": 0.0})
    assert search("youbot2", 0, strict).state == "done"
    slow = search("youbot2", 6, strict)
    assert slow.state == "failed" and slow.reason.startswith("timeout"), slow


def test_an_unreachable_goal_fails_at_once_without_a_command(y1_poses):
    arm = FakeArm(y1_poses["search"])
    ex = ArmExecutor("youbot1", C)
    ex.submit(goal(3, "grasp", (1.5, 0.0, 0.045)))
    out = ex.update(0.0, arm.state())
    assert out.arm is None and out.gripper is None
    assert [s.state for s in out.statuses] == ["failed"]
    assert out.statuses[0].reason.startswith("unreachable:")
    assert not ex.busy


def test_a_stuck_arm_times_out_and_is_told_to_stay(y1_poses):
    arm = FakeArm(y1_poses["search"])
    arm.frozen = True
    ex = ArmExecutor("youbot1", C)
    ex.submit(goal(1, "present"))
    sts = run(ex, arm, C.present_timeout_s + 1.0, ends(1))
    assert states(sts, 1) == ["accepted", "moving", "failed"]
    assert sts[-1].reason.startswith(f"timeout after {C.present_timeout_s:g} s (present")
    assert sts[-1].stamp == pytest.approx(C.present_timeout_s, abs=2 * DT_S)
    np.testing.assert_allclose(arm.arm_cmds[-1].q_rad, arm.q)  # hold where it is


def test_a_new_goal_preempts_the_running_one(y1_poses):
    arm = FakeArm(Q_TUCKED)
    ex = ArmExecutor("youbot1", C)
    ex.submit(goal(1, "search"))
    sts = run(ex, arm, 0.5)
    assert states(sts, 1) == ["accepted", "moving"]
    ex.submit(goal(1, "search"))  # a repeat of the running goal changes nothing
    ex.submit(goal(2, "approach"))
    sts = run(ex, arm, 5.0, ends(2))
    assert states(sts, 1) == ["failed"] and sts[0].reason == "preempted by goal 2 (approach)"
    assert states(sts, 2) == ["accepted", "moving", "done"]
    np.testing.assert_allclose(arm.q, y1_poses["approach"], atol=C.goal_tolerance_rad)


def test_the_status_repeats_once_per_second():
    arm = FakeArm(Q_TUCKED)
    ex = ArmExecutor("youbot1", C)
    ex.submit(goal(4, "stow"))  # already there: done at once
    out = ex.update(0.0, arm.state())
    assert [s.state for s in out.statuses] == ["accepted", "moving", "done"]
    repeats = []
    for k in range(1, 106):
        out = ex.update(k * DT_S, arm.state())
        assert out.statuses == []
        if out.repeat is not None:
            repeats.append(out.repeat)
    assert [(s.goal_id, s.state) for s in repeats] == [(4, "done")] * 3
    assert [s.stamp for s in repeats] == pytest.approx([1.0, 2.0, 3.0], abs=DT_S)
    # The same goal again is a repeat: answered with its status, not run again.
    ex.submit(goal(4, "stow"))
    out = ex.update(3.6, arm.state())
    assert out.statuses == [] and (out.repeat.goal_id, out.repeat.state) == (4, "done")
    ex.submit(goal(5, "stow"))  # a new id is a new goal
    assert [s.state for s in ex.update(3.7, arm.state()).statuses] == [
        "accepted", "moving", "done"]


def grasp_on(arm: FakeArm, ex: ArmExecutor) -> list[m.ArmStatus]:
    ex.submit(goal(1, "pre_grasp", TARGET))
    sts = run(ex, arm, 5.0, ends(1))
    ex.submit(goal(2, "grasp", TARGET))
    return sts + run(ex, arm, 8.0, ends(2))


def test_grasp_success_is_judged_from_stalls_and_opening(y1_poses):
    arm = FakeArm(y1_poses["approach"], object_width_m=0.03)
    ex = ArmExecutor("youbot1", C)
    sts = grasp_on(arm, ex)
    assert states(sts, 1)[-1] == "done"
    assert states(sts, 2) == ["accepted", "moving", "done"], sts[-1].reason
    assert ex.holding
    # The descent: straight down in 1 cm steps, no faster than 0.1 m/s.
    tcp = [T_base_tcp(c.q_rad)[:3, 3] for c in arm.arm_cmds[-10:]]
    np.testing.assert_allclose([t[2] for t in tcp], np.linspace(0.15, 0.06, 10), atol=1e-6)
    np.testing.assert_allclose([t[:2] for t in tcp], [TARGET[:2]] * 10, atol=1e-6)
    stamps = [c.stamp for c in arm.arm_cmds[-10:]]
    assert min(np.diff(stamps)) >= 0.1 - 1e-9
    close = arm.gripper_cmds[-1]
    assert close.opening_m == CLOSED_GAP_M and close.max_force_n == C.grip_force_n
    # Judged the settle time after the close command.
    assert sts[-1].stamp - close.stamp == pytest.approx(C.grasp_settle_s, abs=1.5 * DT_S)


@pytest.mark.parametrize("jostled_s, verdict", [(0.5, "done"), (5.0, "failed")])
def test_a_finger_jostled_at_the_judgement_is_waited_for(y1_poses, jostled_s, verdict):
    """A finger on the object that still moves at the settle time (the other robot's grip on
    it, in the take) is judged again until the judgement window ends; only then missed."""
    arm = FakeArm(y1_poses["approach"], object_width_m=0.03)
    ex = ArmExecutor("youbot1", C)
    ex.submit(goal(1, "pre_grasp", TARGET))
    run(ex, arm, 5.0, ends(1))
    ex.submit(goal(2, "grasp", TARGET))
    while not arm.gripper_cmds or arm.gripper_cmds[-1].opening_m != CLOSED_GAP_M:
        run(ex, arm, DT_S)
    close_s = arm.gripper_cmds[-1].stamp
    arm.jostled_until_s = close_s + C.grasp_settle_s + jostled_s
    sts = run(ex, arm, 8.0, ends(2))
    assert states(sts, 2)[-1] == verdict
    if verdict == "done":
        assert sts[-1].stamp == pytest.approx(arm.jostled_until_s, abs=1.5 * DT_S)
        assert ex.holding
    else:
        assert sts[-1].reason.startswith("missed: fingers stalled no/yes")
        assert sts[-1].stamp - close_s == pytest.approx(
            C.grasp_settle_s + C.grasp_judge_window_s, abs=1.5 * DT_S)


def test_a_restarted_executor_knows_the_grip_its_gripper_still_has(y1_poses):
    """A fresh executor (the arm service restarted) whose first joint state shows both
    fingers stalled on something holds it: the grip is monitored, a later loss reported."""
    arm = FakeArm(y1_poses["approach"], object_width_m=0.03)
    ex = ArmExecutor("youbot1", C)
    ex.submit(goal(1, "pre_grasp", TARGET))
    run(ex, arm, 5.0, ends(1))
    ex.submit(goal(2, "grasp", TARGET))
    run(ex, arm, 8.0, ends(2))
    assert ex.holding
    fresh = ArmExecutor("youbot1", C)
    fresh.update(arm.t, arm.state())
    assert fresh.holding
    arm.object_width_m = None  # it slips out: the fingers close on nothing
    fresh.submit(goal(3, "stow"))
    sts = run(fresh, arm, 3.0)
    assert any(st.reason and st.reason.startswith("object lost") for st in sts), sts
    empty = ArmExecutor("youbot1", C)  # open fingers: nothing held
    empty.update(0.0, FakeArm(y1_poses["approach"]).state())
    assert not empty.holding


def test_a_flood_of_goals_costs_one_plan_per_interval(y1_poses, monkeypatch):
    """50 goals at once: only the latest is planned, the others are answered "superseded";
    one that comes sooner than min_goal_interval_s after a start waits for it."""
    from services.arm import executor

    plans = []
    real = executor.plan_goal
    monkeypatch.setattr(executor, "plan_goal",
                        lambda *a, **k: plans.append(a[1].goal_id) or real(*a, **k))
    arm = FakeArm(y1_poses["search"])
    ex = ArmExecutor("youbot1", C)
    for i in range(1, 51):
        ex.submit(goal(i, "approach" if i % 2 else "search"))
    sts = ex.update(0.0, arm.state()).statuses
    assert plans == [50]
    assert [st.goal_id for st in sts if st.state == "failed"] == list(range(1, 50))
    assert all(st.reason == "superseded by goal 50 (search) before it started"
               for st in sts if st.state == "failed")
    ex.submit(goal(51, "approach"))
    ex.submit(goal(51, "approach"))  # the same goal twice: it runs once, never "superseded"
    assert ex.update(C.min_goal_interval_s / 2, arm.state()).statuses == [] and plans == [50]
    sts = ex.update(C.min_goal_interval_s, arm.state()).statuses
    assert plans == [50, 51] and states(sts, 51)[:2] == ["accepted", "moving"]


def test_a_grasp_on_nothing_is_missed(y1_poses):
    arm = FakeArm(y1_poses["approach"], object_width_m=None)
    ex = ArmExecutor("youbot1", C)
    sts = grasp_on(arm, ex)
    assert states(sts, 2) == ["accepted", "moving", "failed"]
    assert sts[-1].reason.startswith("missed: fingers stalled no/no")
    assert "opening 20.0 mm" in sts[-1].reason
    assert not ex.holding


def test_fingers_that_do_not_close_do_not_grip(y1_poses):
    """Both fingers "stalled" where they stood at the close command (an object wedged across
    the open pads, as in a take whose fingers were pushed to 43.4 mm) is no grip: missed,
    nothing held. Closed from there by a few millimetres onto something, it is held."""
    arm = FakeArm(y1_poses["approach"], object_width_m=OPEN_GAP_M)
    ex = ArmExecutor("youbot1", C)
    sts = grasp_on(arm, ex)
    assert states(sts, 2) == ["accepted", "moving", "failed"]
    assert sts[-1].reason.startswith("missed: the fingers did not close on it: opening 43.0 mm")
    assert not ex.holding
    arm = FakeArm(y1_poses["approach"], object_width_m=OPEN_GAP_M - 0.0015)
    ex = ArmExecutor("youbot1", C)
    assert states(grasp_on(arm, ex), 2) == ["accepted", "moving", "done"]
    assert ex.holding


def test_a_finger_touching_during_the_descent_is_missed(y1_poses):
    arm = FakeArm(y1_poses["approach"])
    ex = ArmExecutor("youbot1", C)
    ex.submit(goal(1, "grasp", TARGET))
    while not arm.arm_cmds or T_base_tcp(arm.arm_cmds[-1].q_rad)[2, 3] > 0.12:
        run(ex, arm, DT_S)  # until it is on the way down
    state = arm.state().model_copy(update={"finger_stalled": (True, False)})
    out = ex.update(arm.t, state)
    assert [s.state for s in out.statuses] == ["failed"]
    assert out.statuses[0].reason.startswith("missed: a finger touched something during the "
                                             "descent")
    np.testing.assert_allclose(out.arm.q_rad, arm.q)


def test_the_object_lost_during_lift_and_after_present(y1_poses):
    arm = FakeArm(y1_poses["approach"], object_width_m=0.03)
    ex = ArmExecutor("youbot1", C)
    assert states(grasp_on(arm, ex), 2)[-1] == "done"
    ex.submit(goal(3, "lift"))
    sts = run(ex, arm, 0.3)
    assert states(sts, 3) == ["accepted", "moving"]
    arm.object_width_m = None  # it slips out: the fingers close on nothing
    t_drop = arm.t
    sts = run(ex, arm, 3.0, ends(3))
    assert states(sts, 3) == ["failed"] and sts[-1].reason.startswith("object lost:")
    # Lost once the fingers, closing on nothing, are below the minimum opening for
    # lost_after_s (the gripper reports positions, not forces).
    closing_s = (0.03 - C.grasp_min_opening_m) / (2 * FINGER_MAX_SPEED_MPS)
    assert C.lost_after_s + closing_s - DT_S <= sts[-1].stamp - t_drop \
        <= C.lost_after_s + closing_s + 3 * DT_S
    assert not ex.holding

    # Held through present; a loss after "done" still fails that goal.
    arm = FakeArm(y1_poses["approach"], object_width_m=0.03)
    ex = ArmExecutor("youbot1", C)
    grasp_on(arm, ex)
    ex.submit(goal(4, "present"))
    assert states(run(ex, arm, 8.0, ends(4)), 4)[-1] == "done"
    sts = run(ex, arm, 1.1)
    assert states(sts, 4) == ["done"]  # still holding: only the periodic status
    arm.object_width_m = None
    sts = run(ex, arm, 2.0, ends(4))
    assert sts[-1].state == "failed" and sts[-1].reason.startswith("object lost:")


def test_release_opens_and_forgets_the_object(y1_poses):
    arm = FakeArm(y1_poses["approach"], object_width_m=0.03)
    ex = ArmExecutor("youbot1", C)
    grasp_on(arm, ex)
    assert ex.holding
    ex.submit(goal(5, "release"))
    sts = run(ex, arm, 2.0, ends(5))
    assert states(sts, 5) == ["accepted", "moving", "done"]
    assert arm.opening >= OPEN_GAP_M - C.open_tolerance_m and not ex.holding


def test_reset_forgets_everything():
    ex = ArmExecutor("youbot1", C)
    ex.submit(goal(1, "search"))
    ex.reset()
    assert ex.update(0.0, FakeArm(Q_TUCKED).state()).statuses == []


def test_config_flags():
    parser = argparse.ArgumentParser()
    add_config_arguments(parser, ArmConfig, "arm")
    args = parser.parse_args(["--present-tcp-height-m", "0.5",
                              "--stow-q-youbot1-rad", "0,0.5,-1,0.5,0"])
    c = config_from_args(args, ArmConfig, "arm")
    assert c.present_tcp_height_m == 0.5 and c.stow_q_youbot1_rad == (0, 0.5, -1, 0.5, 0)
    assert config_from_args(parser.parse_args([]), ArmConfig, "arm") == ArmConfig()
    with pytest.raises(SystemExit, match=r"handover arm: invalid settings: "
                                         r"--stow-q-youbot1-rad 0,-1,0,0,0: .*joint 2"):
        config_from_args(parser.parse_args(["--stow-q-youbot1-rad", "0,-1,0,0,0"]),
                         ArmConfig, "arm")
    steps = plan("youbot1", "grasp", Q_TUCKED, TARGET).steps
    assert isinstance(steps[-2], SetGripper) and isinstance(steps[-1], JudgeGrasp)


# -- the adapter on Zenoh, lockstep ---------------------------------------------------------
def test_lockstep_service_acts_at_the_servos_ack(session, client_settings):
    from protocol.session import open_session

    keys, robot = Keys(), "youbot1"
    got: queue.Queue = queue.Queue()
    wanted = {keys.arm_cmd(robot), keys.gripper_cmd(robot), keys.arm_status(robot),
              keys.ack(robot, "arm")}
    # One subscriber: separate ones call back on their own threads and reorder samples.
    sub = session.declare_subscriber(keys.everything, lambda s: got.put((str(s.key_expr), s))
                                     if str(s.key_expr) in wanted else None)
    pubs = {k: session.declare_publisher(k, encoding=codec.JSON) for k in (
        keys.joints_state(robot), keys.clock, keys.arm_goal(robot), keys.ack(robot, "servo"),
        keys.joints_state("youbot2"))}
    with open_session(client_settings) as arm_session:
        node = Node(arm_session, keys, robot, "arm")
        svc = ArmService(node, C, lockstep=True)
        node.declare()
        assert node.wait_ready(svc.ready_keys(), 10.0)
        fake = FakeArm(Q_TUCKED)

        def tick(k: int, goal_msg: m.ArmGoal | None = None, episode: int = 0,
                 stale_ack: bool = False) -> dict[str, list]:
            """Play the sim and the servo for one tick; return what the arm sent, by key."""

            def send() -> None:
                js = fake.state().model_copy(update={"tick": k, "stamp": k * DT_S})
                codec.put_json(pubs[keys.joints_state(robot)], None, js)
                codec.put_json(pubs[keys.clock], None, m.Clock(
                    stamp=k * DT_S, tick=k, dt_s=DT_S, episode=episode))
                if goal_msg is not None:
                    codec.put_json(pubs[keys.arm_goal(robot)], None, goal_msg)
                if stale_ack:  # the previous episode's servo ack, overtaken by the new clock
                    codec.put_json(pubs[keys.ack(robot, "servo")], None,
                                   m.LockstepAck(stamp=3 * DT_S, tick=3, episode=episode - 1))
                codec.put_json(pubs[keys.ack(robot, "servo")], None,
                               m.LockstepAck(stamp=k * DT_S, tick=k, episode=episode))

            out: dict[str, list] = {}
            deadline = time.monotonic() + 10.0
            sent_at = -1.0
            while keys.ack(robot, "arm") not in out and time.monotonic() < deadline:
                # Resent until answered: the first samples may precede the routes (the test's
                # publishers match their own session's subscriber at once). The arm ignores
                # repeats of a tick it answered and of the goal it runs.
                if time.monotonic() - sent_at > 0.5:
                    send()
                    sent_at = time.monotonic()
                node.poll(0.02)
                while not got.empty():
                    key, sample = got.get()
                    out.setdefault(key, []).append(sample)
            assert keys.ack(robot, "arm") in out, f"no ack for tick {k}"
            return out

        out = tick(0)
        assert set(out) == {keys.ack(robot, "arm")}  # nothing to do, still acked
        ack = codec.decode_sample(m.LockstepAck, out[keys.ack(robot, "arm")][0])
        assert (ack.tick, ack.episode) == (0, 0)
        # A sample on the other robot's key is not this service's business.
        codec.put_json(pubs[keys.joints_state("youbot2")], None, fake.state())
        out = tick(1, goal(9, "search", stamp=DT_S))
        sts = [codec.decode_sample(m.ArmStatus, s) for s in out[keys.arm_status(robot)]]
        assert [(s.goal_id, s.state) for s in sts] == [(9, "accepted"), (9, "moving")]
        cmd = codec.decode_sample(m.ArmCommand, out[keys.arm_cmd(robot)][0])
        assert within_limits(cmd.q_rad)
        grip = codec.decode_sample(m.GripperCommand, out[keys.gripper_cmd(robot)][0])
        assert grip.opening_m == pytest.approx(OPEN_GAP_M)
        # An invalid goal is counted and never acted on.
        codec.put_json(pubs[keys.arm_goal(robot)], None, m.Clock(stamp=0.0, tick=0, dt_s=0.1,
                                                                 episode=0))
        out = tick(2)
        assert keys.arm_status(robot) not in out
        assert node.invalid.get(keys.arm_goal(robot)) == 1
        # A new episode resets; a late ack of the old one neither resets nor gets an answer.
        out = tick(0, goal(1, "stow"), episode=1, stale_ack=True)
        acks = [codec.decode_sample(m.LockstepAck, s) for s in out[keys.ack(robot, "arm")]]
        assert [(a.episode, a.tick) for a in acks] == [(1, 0)]
        sts = [codec.decode_sample(m.ArmStatus, s) for s in out[keys.arm_status(robot)]]
        assert [(s.goal_id, s.state) for s in sts] == [(1, "accepted"), (1, "moving"),
                                                       (1, "done")]
    sub.undeclare()


def test_a_lockstep_arm_acts_only_at_its_servos_ack_never_at_a_repeated_clock(client_settings):
    """A repeated tick (the sim waits for someone) does not make the arm act on its own: had
    the servo not yet answered it, the servo's goal of that tick would come after the arm's
    action, a tick late, and the run would depend on which process came up first."""
    from protocol.session import open_session

    with open_session(client_settings) as arm_session:
        node = Node(arm_session, Keys(), "youbot1", "arm")
        svc = ArmService(node, C, lockstep=True)
        acks: list[tuple[int, int]] = []
        node.ack = lambda tick, episode, stamp: acks.append((episode, tick))
        svc.on_joints(FakeArm(Q_TUCKED).state())
        for _ in range(3):
            svc.on_clock(m.Clock(stamp=0.0, tick=0, dt_s=DT_S, episode=0))
        assert acks == [] and svc.executor.status is None
        sent: list[str] = []
        publish = node.publish
        node.publish = lambda key, msg: (sent.append(key), publish(key, msg))
        svc.on_goal(goal(1, "search"))  # the servo's goal of tick 0, then its ack
        svc.on_servo_ack(m.LockstepAck(stamp=0.0, tick=0, episode=0))
        acted = len(sent)
        assert acks == [(0, 0)] and acted > 0
        svc.on_servo_ack(m.LockstepAck(stamp=0.0, tick=0, episode=0))  # its re-ack of a repeat
        assert acks == [(0, 0), (0, 0)] and len(sent) == acted  # acked again, not acted on
        assert svc.executor.busy
        assert (svc.executor.status.goal_id, svc.executor.status.state) == (1, "moving")


def test_realtime_service_acts_on_every_joint_state(session, client_settings):
    from protocol.session import open_session

    keys, robot = Keys(), "youbot2"
    got: queue.Queue = queue.Queue()
    sub = session.declare_subscriber(keys.everything, lambda s: got.put(str(s.key_expr)))
    pubs = {k: session.declare_publisher(k, encoding=codec.JSON)
            for k in (keys.joints_state(robot), keys.arm_goal(robot))}
    with open_session(client_settings) as arm_session:
        node = Node(arm_session, keys, robot, "arm")
        ArmService(node, C, lockstep=False)
        node.declare()
        seen: set[str] = set()
        deadline = time.monotonic() + 10.0
        want = {keys.arm_cmd(robot), keys.gripper_cmd(robot), keys.arm_status(robot)}
        sent_at = -1.0
        while not want <= seen and time.monotonic() < deadline:
            if time.monotonic() - sent_at > 0.5:  # resent until routed (see the lockstep test)
                codec.put_json(pubs[keys.arm_goal(robot)], None, goal(1, "search"))
                codec.put_json(pubs[keys.joints_state(robot)], None, FakeArm(Q_TUCKED).state())
                sent_at = time.monotonic()
            node.poll(0.02)
            while not got.empty():
                seen.add(got.get())
        assert want <= seen
        assert keys.ack(robot, "arm") not in seen  # no acks outside lockstep
    sub.undeclare()


# -- physics: grasp, lift and present in the sim -------------------------------------------
SEED = 49


def test_grasp_lift_present_in_the_sim_holds_by_friction():
    sim = Simulation(SimConfig(seed=SEED, camera_hz=0.0, laser_hz=0.0, fixed_room=True))
    try:
        cx, cy = -0.89, 0.16  # room for youbot1 behind it
        world.place_cylinder(sim.client, sim.world.cylinder_id, (cx, cy))
        bot1, bot2 = sim.robots["youbot1"], sim.robots["youbot2"]
        q_app = camera_pose_q("approach", C, Q_TUCKED)
        bot1.reset((cx - TARGET[0], cy, 0.0), q_arm_rad=q_app)  # cylinder 0.405 m ahead
        bot2.reset((1.2, -1.2, 0.0), q_arm_rad=Q_TUCKED)  # out of the way
        ex = ArmExecutor("youbot1", C)

        def run_goal(goal_id: int, name: str, target=None) -> tuple[m.ArmStatus, float]:
            ex.submit(goal(goal_id, name, target, sim.time_s))
            t0 = sim.time_s
            while sim.time_s - t0 < C.timeout_s(name) + 1.0:
                out = ex.update(sim.time_s, sim.joint_state("youbot1"))
                for cmd in (out.arm, out.gripper):
                    if cmd is not None:
                        sim.apply_command("youbot1", cmd)
                end = [s for s in out.statuses if s.goal_id == goal_id and s.state in
                       ("done", "failed")]
                if end:
                    return end[0], sim.time_s - t0
                sim.step_tick()
            raise AssertionError(f"{name} never ended")

        for _ in range(5):
            sim.step_tick()
        took = {}
        for i, name in enumerate(("pre_grasp", "grasp", "lift", "present")):
            st, took[name] = run_goal(i + 1, name, TARGET if i < 2 else None)
            assert st.state == "done", f"{name}: {st.reason}"
            t = sim.truth()
            if name == "grasp":
                assert sorted(t.workpiece_contacts) == [
                    "floor", "youbot1/gripper_finger_link_l", "youbot1/gripper_finger_link_r"]
            if name == "lift":
                assert t.workpiece.position_m[2] == pytest.approx(0.045 + C.lift_height_m,
                                                                  abs=0.005)
        assert took["pre_grasp"] < 2.0 and took["grasp"] < 2.5 and took["lift"] < 1.5
        assert took["present"] < 1.5
        for _ in range(60):  # hold it for 2 s
            out = ex.update(sim.time_s, sim.joint_state("youbot1"))
            assert not [s for s in out.statuses if s.state == "failed"]
            sim.step_tick()
        t = sim.truth()
        assert t.workpiece.position_m[2] == pytest.approx(C.present_tcp_height_m, abs=0.01)
        assert t.workpiece_contacts == ["youbot1/gripper_finger_link_l",
                                        "youbot1/gripper_finger_link_r"]
        assert p.getNumConstraints(physicsClientId=sim.client) == 0
        assert ex.holding

        # With the cylinder in hand, the wrist camera reads youbot2's QR board at 1.4 and 2 m;
        # the cylinder shows at the bottom of the image only.
        cam, R = bot1.camera_pose()
        assert R[:, 2] == pytest.approx((1.0, 0.0, 0.0), abs=1e-2)
        for distance_m in (1.4, 2.0):
            bot2.reset((0.0, 0.0, math.pi), q_arm_rad=C.search_q_youbot2_rad)
            board = bot2.link_pose("qr_board")[0]
            bot2.reset((cam[0] + distance_m - board[0], cam[1], math.pi),
                       q_arm_rad=C.search_q_youbot2_rad)
            rgb, _ = sim.render_camera("youbot1")
            assert decode_qr(rgb.pixels) == "youbot2/front", distance_m
            blue = (rgb.pixels[:, :, 2] > 120) & (rgb.pixels[:, :, 0] < 60)
            rows = np.flatnonzero(blue.sum(axis=1) > 2)
            assert rows.size and rows.min() > 0.6 * rgb.pixels.shape[0]
    finally:
        sim.close()


def test_camera_pose_matches_the_sim(sim, y1_poses):
    """T_base_camera from the joint angles is where the sim renders each camera from."""
    for robot, q in (("youbot1", y1_poses["approach"]), ("youbot2", C.search_q_youbot2_rad)):
        sim.robots[robot].reset((0.3 if robot == "youbot1" else -1.0, -0.2, 0.7), q_arm_rad=q)
        pos, R = sim.robots[robot].camera_pose()
        x, y, yaw = sim.robots[robot].base_pose()
        T_wb = np.eye(4)
        T_wb[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        T_wb[:2, 3] = (x, y)
        T = T_wb @ T_base_camera(robot, q)
        np.testing.assert_allclose(pos, T[:3, 3], atol=1e-4)
        np.testing.assert_allclose(R, T[:3, :3], atol=1e-4)


def test_youbot2_take_and_place_plans():
    from services.arm.geometry import held_object_span_m

    q_search = np.asarray(C.search_q_youbot2_rad, float)
    take = plan("youbot2", "take", q_search, HANDOVER_END)
    moves = [s for s in take.steps if isinstance(s, Move)]
    insertion = moves[-1]
    assert insertion.label == "insertion" and insertion.stop_on_stall
    start, end = T_base_tcp(insertion.waypoints[0])[:3, 3], T_base_tcp(take.final_q_rad)[:3, 3]
    np.testing.assert_allclose(end, np.add(HANDOVER_END, (TAKE_INSERTION_M, 0, 0)), atol=1e-3)
    assert start[0] < end[0] and abs(start[2] - end[2]) < 1e-3  # straight in, level
    assert take.holding_after is True
    with pytest.raises(GoalRefused, match=r"^invalid: place needs a held object"):
        plan("youbot2", "place", take.final_q_rad, (0.45, 0.0, 0.0))
    place = plan("youbot2", "place", take.final_q_rad, (0.45, 0.0, 0.0), holding=True)
    descent = next(s for s in place.steps if isinstance(s, Move) and s.label == "descent")
    low = T_base_tcp(descent.waypoints[-1])
    # Pointing down, the object's foot (its far end) 4 mm over the floor at the point.
    assert low[:3, 2] @ np.array([0.0, 0.0, -1.0]) > 0.999
    assert low[2, 3] - held_object_span_m("youbot2")[1] == pytest.approx(C.place_gap_m, abs=1e-3)
    np.testing.assert_allclose(low[:2, 3], (0.45, 0.0), atol=1e-3)
    assert place.holding_after is False


@pytest.mark.parametrize("end", [HANDOVER_END, (0.5, 0.0, 0.45), (0.55, -0.05, 0.47),
                                 (0.46, 0.04, 0.43)])
def test_youbot2s_way_to_the_take_keeps_the_fingers_off_the_held_object(end):
    """From the search pose, the joint move's arc keeps the fingertips (1 cm beyond the tcp)
    at least 2.5 cm short of the end face wherever they come within 7 cm of the object's axis
    (the arc ends farther back than the pre-take point; it ended 1 cm short of the face at the
    first of these ends before), and a straight line along the axis goes on to the pre-take
    point."""
    take = plan("youbot2", "take", C.search_q_youbot2_rad, end)
    moves = [s for s in take.steps if isinstance(s, Move)]
    assert [mv.label for mv in moves] == ["clear of the object", "to the pre-take point",
                                          "insertion"]

    def near_axis(mvs) -> np.ndarray:
        pts = np.array([T_base_tcp(q)[:3, 3] for mv in mvs for q in mv.waypoints])
        return pts[np.hypot(pts[:, 1] - end[1], pts[:, 2] - end[2]) < 0.07]

    arc = near_axis(moves[:1])
    assert len(arc) and float(np.max(arc[:, 0])) + 0.01 <= end[0] - 0.025
    pre = T_base_tcp(moves[1].waypoints[-1])[:3, 3]
    np.testing.assert_allclose(pre, np.add(end, (TAKE_INSERTION_M - C.take_standoff_m, 0, 0)),
                               atol=1e-3)
    line = np.array([T_base_tcp(q)[:3, 3] for q in moves[1].waypoints])
    assert np.all(np.diff(line[:, 0]) > 0.0)  # straight along the axis towards the object
    np.testing.assert_allclose(line[:, 1:], np.broadcast_to(pre[1:], line[:, 1:].shape),
                               atol=1e-3)


def test_every_goal_of_either_robot_has_a_timeout():
    from services.arm.goals import YOUBOT1_GOALS, YOUBOT2_GOALS

    for name in YOUBOT1_GOALS | YOUBOT2_GOALS:
        assert C.timeout_s(name) > 0.0, name
