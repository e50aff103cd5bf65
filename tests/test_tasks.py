"""The servo's task layer tick by tick, without Zenoh: every leaf, guard, condition and node kind
of :mod:`services.servo.tasks`, the control laws (:mod:`services.servo.laws`) and the agent's
skip/resume. A leaf is ticked with a :class:`Context` whose senses are filled by hand."""

from __future__ import annotations

import math

import numpy as np
import py_trees
import pytest
from py_trees.common import Status

from protocol import messages as m
from protocol.robot import CHASSIS_SIZE_M, Q_TUCKED, ik_closest
from protocol.robot.sensors import CHASSIS_TOP_M, PARTNER_CODE_TEXTS, T_PEDESTAL_QR_BOARDS
from protocol.task import PLACE_SPOT_FROM_BOARD_M, WORKPIECE_LENGTH_M
from services.servo.agent import RESUME_PHASES, Agent
from services.servo.config import ServoConfig
from services.servo.laws import Feature, ServoTask
from services.servo.pd import PdGains
from services.servo.senses import LASER_XY_M, Senses
from services.servo.tasks import features as feats
from services.servo.tasks import youbot1, youbot2
from services.servo.tasks.core import (
    Condition,
    Context,
    Leaf,
    Phase,
    Recover,
    guarded,
    node_kind,
    phases,
    tree_message,
    walk,
)
from services.servo.tasks.guards import (
    KeepClear,
    SweepClear,
    back_guard,
    bump_guard,
    move_blocked,
    rear_blocked,
)
from services.servo.tasks.leaves import (
    DETOUR_MARGIN,
    DETOUR_STEP_M,
    NEAR_ENOUGH_M,
    PROGRESS_M,
    STRAIGHT_NEAR_M,
    STUCK_S,
    ArmGoal,
    ArmPoseIs,
    Do,
    DriveByOdometry,
    DriveToPoint,
    Fail,
    HeldFor,
    Holding,
    Known,
    Measurement,
    SayWord,
    Search,
    Servo,
    TurnTo,
    WaitForWord,
    WaitUntil,
    detour,
    orbit,
    turn_rate,
)

C = ServoConfig()
DT = 1.0 / 30.0
INFO = m.CameraInfo(stamp=0.0, seq=0, tick=0, frame="youbot1/camera_optical", width=320,
                    height=240, fx_px=289.7056274847714, fy_px=289.7056274847714, cx_px=159.5,
                    cy_px=119.5, hfov_deg=57.8, vfov_deg=45.0, depth_min_m=0.8, depth_max_m=3.5,
                    rate_hz=15.0)
N_BEAMS = 683
ANGLE_MIN = -2.0944
ANGLE_INC = 4.1888 / (N_BEAMS - 1)


# -- helpers ----------------------------------------------------------------------------------
def make_ctx(robot: str = "youbot1", **config) -> Context:
    return Context(robot, ServoConfig(**config))


def tick(node: py_trees.behaviour.Behaviour, ctx: Context, now: float,
         dt: float = DT) -> Status:
    ctx.begin_tick(now, dt)
    node.tick_once()
    return node.status


def odom(x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> m.Odometry:
    return m.Odometry(stamp=0.0, tick=0, pose=m.Pose2D(x_m=x, y_m=y, yaw_rad=yaw),
                      v_long_mps=0.0, v_trans_mps=0.0, omega_radps=0.0,
                      wheel_speeds_radps=(0.0,) * 4)


def joints(q=(0.0,) * 5, stalled=(False, False)) -> m.JointState:
    return m.JointState(stamp=0.0, tick=0, arm_q_rad=tuple(float(v) for v in q),
                        arm_dq_radps=(0.0,) * 5, finger_position_m=(0.005, 0.005),
                        finger_stalled=stalled)


def arm_status(goal_id: int, state: str, reason: str | None = None,
               name: str = "search", stamp: float = 0.0) -> m.ArmStatus:
    return m.ArmStatus(stamp=stamp, goal_id=goal_id, name=name, state=state, reason=reason)


def scan(returns: dict[float, float] | None = None, fill: float = 0.0,
         sectors: list[tuple[float, float, float]] = ()) -> m.LaserScan:
    """youBot_1's scan (683 beams over +-120 deg, 0.0 = no return): ``fill`` everywhere,
    ``(lo, hi, r)`` in each sector of beam angles, and the beam nearest each angle of
    ``returns`` at its range."""
    ang = ANGLE_MIN + np.arange(N_BEAMS) * ANGLE_INC
    r = np.full(N_BEAMS, float(fill))
    for lo, hi, rng in sectors:
        r[(ang >= lo) & (ang <= hi)] = rng
    for a, rng in (returns or {}).items():
        r[int(round((a - ANGLE_MIN) / ANGLE_INC))] = rng
    return m.LaserScan(stamp=0.0, seq=0, tick=0, frame="youbot1/laser", angle_min_rad=ANGLE_MIN,
                       angle_max_rad=-ANGLE_MIN, angle_increment_rad=ANGLE_INC,
                       range_min_m=0.02, range_max_m=5.6, ranges_m=r.tolist())


def beam_point(angle: float, rng: float) -> np.ndarray:
    """The base_link point of a return ``rng`` along the beam nearest ``angle`` (as Senses
    reads it)."""
    angle = ANGLE_MIN + round((angle - ANGLE_MIN) / ANGLE_INC) * ANGLE_INC
    return LASER_XY_M + rng * np.array([math.cos(angle), math.sin(angle)])


class Script(Leaf):
    """A test leaf: each tick the next of ``steps`` ("run", "ok" or a failure kind; the last
    repeats), driving ``twist`` while it runs. Counts its ticks and starts."""

    def __init__(self, name: str, ctx: Context, steps, twist=(0.0, 0.0, 0.0)) -> None:
        super().__init__(name, ctx)
        self.steps, self.twist = list(steps), twist
        self.ticks = self.starts = 0

    def initialise(self) -> None:
        self.starts += 1

    def update(self) -> Status:
        step = self.steps[min(self.ticks, len(self.steps) - 1)]
        self.ticks += 1
        if step == "run":
            self.ctx.drive(*self.twist)
            self.feedback_message = "running"
            return Status.RUNNING
        if step == "ok":
            return Status.SUCCESS
        return self.ctx.fail(step, f"{step} #{self.ticks}", f"detail {self.ticks}")


class Flag(Condition):
    """A test condition: holds while ``ok``."""

    def __init__(self, name: str, ctx: Context) -> None:
        super().__init__(name, ctx)
        self.ok = True

    def check(self) -> str | None:
        return None if self.ok else "flag down"


# -- ServoTask (laws.py) ----------------------------------------------------------------------
def test_servo_task_maps_each_feature_to_its_component():
    task = ServoTask(Feature("e_x_px", "v_t", PdGains(kp=0.01)),
                     Feature("e_y_px", "v_l", PdGains(kp=0.02)),
                     Feature("e_d_m", "omega", PdGains(kp=2.0)))
    assert task.twist({"e_x_px": 10.0, "e_y_px": -5.0, "e_d_m": 0.1}, 0.0) == \
        pytest.approx((-0.1, 0.1, 0.2))


def test_servo_task_unmeasured_feature_drives_nothing_and_shared_components_add():
    task = ServoTask(Feature("a", "v_l", PdGains(kp=1.0)), Feature("b", "v_l", PdGains(kp=2.0)),
                     Feature("c", "omega", PdGains(kp=1.0)))
    assert task.twist({"a": 0.1, "b": None, "c": None}, 0.0) == pytest.approx((0.1, 0.0, 0.0))
    assert task.twist({"a": 0.1, "b": 0.1}, 0.1) == pytest.approx((0.3, 0.0, 0.0))
    assert task.twist({}, 0.2) == (0.0, 0.0, 0.0)


def test_servo_task_clips_and_takes_the_derivative_between_measurements():
    task = ServoTask(Feature("e", "v_l", PdGains(kp=1.0, kd=1.0, u_max=0.5, tau_s=0.1)))
    assert task.twist({"e": 0.1}, 0.0)[0] == pytest.approx(0.1)  # no slope from one sample
    assert task.twist({"e": 0.2}, 0.0)[0] == pytest.approx(0.2)  # same stamp: no new slope
    u = task.twist({"e": 0.3}, 0.1)[0]  # rising: the derivative adds
    assert u > 0.3
    assert task.twist({"e": 10.0}, 0.2)[0] == 0.5  # clipped
    task.reset()
    assert task.twist({"e": 0.3}, 0.3)[0] == pytest.approx(0.3)  # the slope forgotten


def test_servo_task_refuses_a_feature_named_twice():
    with pytest.raises(ValueError, match="named twice"):
        ServoTask(Feature("e", "v_l", PdGains(kp=1.0)), Feature("e", "v_t", PdGains(kp=1.0)))


# -- ArmGoal ----------------------------------------------------------------------------------
def test_arm_goal_sends_one_goal_and_succeeds_on_done():
    ctx = make_ctx()
    leaf = ArmGoal("grip", ctx, "grasp", target=lambda x: np.array([0.4, 0.01, 0.045, 1.0]))
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    goal = ctx.cmd.arm_goal
    assert goal is not None and goal.name == "grasp"
    assert goal.target_base_m == pytest.approx((0.4, 0.01, 0.045))
    assert ctx.mem.arm_pose == "grasp" and ctx.mem.last_goal_id == goal.goal_id
    for t in (0.1, 0.2):
        assert tick(leaf, ctx, t) == Status.RUNNING
        assert ctx.cmd.arm_goal is None  # sent once only
    ctx.s.on_arm_status(arm_status(goal.goal_id + 1, "done"))  # someone else's goal
    assert tick(leaf, ctx, 0.3) == Status.RUNNING
    ctx.s.on_arm_status(arm_status(goal.goal_id, "done", name="stow"))  # same id, not it
    assert tick(leaf, ctx, 0.35) == Status.RUNNING
    ctx.s.on_arm_status(arm_status(goal.goal_id, "moving", name="grasp"))
    assert tick(leaf, ctx, 0.4) == Status.RUNNING and leaf.feedback_message == "moving"
    ctx.s.on_arm_status(arm_status(goal.goal_id, "done", name="grasp"))
    assert tick(leaf, ctx, 0.5) == Status.SUCCESS
    assert ctx.cmd.arm_goal is None and ctx.failure is None


def test_arm_goal_unanswered_is_sent_again_with_the_same_id():
    ctx = make_ctx()
    resend_s = ctx.c.arm_goal_resend_s
    leaf = ArmGoal("stow", ctx, "stow")
    tick(leaf, ctx, 0.0)
    goal = ctx.cmd.arm_goal
    assert tick(leaf, ctx, resend_s) == Status.RUNNING and ctx.cmd.arm_goal is None
    tick(leaf, ctx, resend_s + 0.1)  # nothing heard of it: a restarted arm never had it
    again = ctx.cmd.arm_goal
    assert again is not None and (again.goal_id, again.name) == (goal.goal_id, goal.name)
    assert again.stamp == pytest.approx(resend_s + 0.1)
    assert tick(leaf, ctx, resend_s + 0.2) == Status.RUNNING and ctx.cmd.arm_goal is None
    # The arm's status (repeated every second while it works on it): no resend.
    for k in range(1, 8):
        t = resend_s + 0.1 + k
        ctx.s.on_arm_status(arm_status(goal.goal_id, "moving", name="stow", stamp=t))
        assert tick(leaf, ctx, t + 0.5) == Status.RUNNING and ctx.cmd.arm_goal is None
    ctx.s.on_arm_status(arm_status(goal.goal_id, "done", name="stow", stamp=20.0))
    assert tick(leaf, ctx, 20.0) == Status.SUCCESS


def test_a_restarted_servos_goals_follow_the_ids_the_arm_still_reports():
    ctx = make_ctx()  # a new servo; the arm repeats the status of its predecessor's goal 2
    ctx.s.on_arm_status(arm_status(2, "failed", "preempted", name="take"))
    leaf = ArmGoal("release", ctx, "release")
    tick(leaf, ctx, 0.0)
    assert ctx.cmd.arm_goal.goal_id == 3  # not 1 or 2: no old status can answer it
    ctx.s.on_arm_status(arm_status(3, "done", name="release"))
    assert tick(leaf, ctx, 0.1) == Status.SUCCESS


def test_arm_goal_without_target_sends_none_and_a_rerun_sends_a_new_goal():
    ctx = make_ctx()
    leaf = ArmGoal("arm to search pose", ctx, "search")
    tick(leaf, ctx, 0.0)
    first = ctx.cmd.arm_goal
    assert first.name == "search" and first.target_base_m is None
    ctx.s.on_arm_status(arm_status(first.goal_id, "done"))
    assert tick(leaf, ctx, 0.1) == Status.SUCCESS
    assert tick(leaf, ctx, 0.2) == Status.RUNNING  # started again: a new goal
    assert ctx.cmd.arm_goal.goal_id == first.goal_id + 1


def test_arm_goal_fails_with_its_kind_and_the_arms_reason():
    ctx = make_ctx()
    leaf = ArmGoal("grip the end face", ctx, "take", target=lambda x: np.zeros(3), kind="missed")
    tick(leaf, ctx, 0.0)
    ctx.s.on_arm_status(arm_status(ctx.mem.last_goal_id, "failed", "no grip", "take"))
    assert tick(leaf, ctx, 0.1) == Status.FAILURE
    assert ctx.failure.kind == "missed"
    assert ctx.failure.text == "arm goal take failed: no grip"
    assert ctx.failure.detail == "no grip"
    assert leaf.feedback_message == "failed: no grip"


def test_arm_goal_default_failure_kind_is_arm():
    ctx = make_ctx()
    leaf = ArmGoal("lift", ctx, "lift")
    tick(leaf, ctx, 0.0)
    ctx.s.on_arm_status(arm_status(ctx.mem.last_goal_id, "failed", "unreachable", "lift"))
    assert tick(leaf, ctx, 0.1) == Status.FAILURE and ctx.failure.kind == "arm"


def test_arm_goal_fails_unseen_when_its_target_is_not_known():
    ctx = make_ctx()
    leaf = ArmGoal("pre-grasp", ctx, "pre_grasp", target=lambda x: None,
                   no_target="object not in view for the grasp")
    assert tick(leaf, ctx, 0.0) == Status.FAILURE
    assert ctx.cmd.arm_goal is None and ctx.mem.last_goal_id == 0
    assert ctx.failure.kind == "unseen"
    assert ctx.failure.text == "object not in view for the grasp"


# -- Search -----------------------------------------------------------------------------------
def test_search_turns_at_the_search_rate_and_succeeds_after_two_frames_seen():
    ctx = make_ctx()
    seen = {"v": False}
    leaf = Search("search", ctx, lambda x: seen["v"])
    ctx.s.on_odom(odom())
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert ctx.cmd.twist == (0.0, 0.0, C.search_omega_radps)
    seen["v"] = True
    assert tick(leaf, ctx, 0.1) == Status.RUNNING  # one frame is not enough
    seen["v"] = False
    assert tick(leaf, ctx, 0.2) == Status.RUNNING  # a break: counts again
    seen["v"] = True
    assert tick(leaf, ctx, 0.3) == Status.RUNNING
    assert tick(leaf, ctx, 0.4) == Status.SUCCESS
    assert ctx.cmd.twist == (0.0, 0.0, 0.0)


def test_search_turns_the_way_its_direction_says():
    ctx = make_ctx()
    leaf = Search("search", ctx, lambda x: False, direction=lambda x: -0.3)
    tick(leaf, ctx, 0.0)
    assert ctx.cmd.twist == (0.0, 0.0, -C.search_omega_radps)


def test_search_fails_unseen_after_a_full_turn_by_odometry():
    ctx = make_ctx()
    leaf = Search("search", ctx, lambda x: False)
    yaw = 2.5  # crosses +-pi on the way: the turn is measured across the wrap
    for i in range(21):  # 20 steps of 0.3 rad: 6.0 rad, less than a turn
        ctx.s.on_odom(odom(yaw=math.remainder(yaw + 0.3 * i, 2 * math.pi)))
        assert tick(leaf, ctx, 0.1 * i) == Status.RUNNING, i
    ctx.s.on_odom(odom(yaw=math.remainder(yaw + 0.3 * 21, 2 * math.pi)))  # 6.3 rad
    assert tick(leaf, ctx, 2.1) == Status.FAILURE
    assert ctx.failure.kind == "unseen" and ctx.failure.text == "not seen in 1 turn(s)"


def test_search_without_odometry_never_gives_up():
    ctx = make_ctx()
    leaf = Search("search", ctx, lambda x: False)
    for i in range(500):
        assert tick(leaf, ctx, 0.1 * i) == Status.RUNNING


# -- Servo ------------------------------------------------------------------------------------
def approach_task() -> ServoTask:
    return ServoTask(Feature("e_x_px", "v_t", C.gains_x), Feature("e_y_px", "v_l", C.gains_y))


class Seen:
    """A feature whose errors the test sets (None: the target out of view)."""

    def __init__(self) -> None:
        self.errors: dict | None = None
        self.feedforward = (0.0, 0.0, 0.0)

    def __call__(self, ctx: Context) -> Measurement | None:
        if self.errors is None:
            return None
        return Measurement(dict(self.errors), ctx.now, (100.0, 50.0),
                           feedforward=self.feedforward)


def servo_leaf(ctx, feature, post=None, hold_s=0.3, lost_s=1.5) -> Servo:
    return Servo("servo", ctx, approach_task(), feature, {"e_x_px": 5.0, "e_y_px": 5.0},
                 hold_s, lost_s, post=post)


def test_servo_twist_follows_the_errors_signs_and_reports_them():
    ctx = make_ctx()
    feature = Seen()
    leaf = servo_leaf(ctx, feature)
    feature.errors = {"e_x_px": 40.0, "e_y_px": -20.0}
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    v_l, v_t, w = ctx.cmd.twist
    assert v_t == pytest.approx(C.gains_x.kp * 40.0) and v_t > 0
    assert v_l == pytest.approx(C.gains_y.kp * -20.0) and v_l < 0
    assert w == 0.0
    assert ctx.cmd.error == {"e_x_px": 40.0, "e_y_px": -20.0}
    assert ctx.cmd.ref_px == (100.0, 50.0)


@pytest.mark.parametrize("omega", [0.3, -0.3])
def test_orbit_turns_about_the_target_so_it_keeps_its_bearing(omega):
    """Integrated over a second, the target 1.2 m ahead stays straight ahead (it would drift
    0.3 rad off with the turn alone), and the base turns as commanded."""
    x_m = 1.2
    v_l, v_t, w = orbit((0.0, 0.0, omega), x_m, speed_max_mps=0.5)
    assert w == omega and v_t == pytest.approx(-omega * x_m)
    pose, dt = np.zeros(3), 0.001
    for _ in range(1000):  # the base's pose in the start frame
        c, s_ = math.cos(pose[2]), math.sin(pose[2])
        pose += dt * np.array([c * v_l - s_ * v_t, s_ * v_l + c * v_t, w])
    rel = np.array([x_m, 0.0]) - pose[:2]
    bearing = math.atan2(rel[1], rel[0]) - pose[2]
    assert abs(pose[2]) == pytest.approx(0.3)
    assert abs(bearing) < 0.01 and np.linalg.norm(rel) == pytest.approx(x_m, abs=0.01)


def test_orbit_slows_the_turn_to_keep_the_sideways_move_in_bounds():
    assert orbit((0.1, 0.0, 0.4), 1.0, 0.15) == pytest.approx((0.1, -0.15, 0.15))
    assert orbit((0.1, 0.0, -0.4), 1.0, 0.15) == pytest.approx((0.1, 0.15, -0.15))
    assert orbit((0.0, 0.0, 0.4), -0.2, 0.15) == (0.0, 0.0, 0.4)  # behind the axis: no orbit


def test_servo_orbits_a_target_with_a_known_distance():
    ctx = make_ctx()
    task = ServoTask(Feature("e_x_px", "v_t", C.gains_x_partner),
                     Feature("e_d_m", "omega", C.gains_d_partner))
    meas = Measurement({"e_x_px": 0.0, "e_d_m": 0.05}, 0.0, orbit_x_m=1.0)
    leaf = Servo("align", ctx, task, lambda x: meas, {"e_d_m": 0.01}, 0.3, 1.5)
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    _, v_t, w = ctx.cmd.twist
    assert w == pytest.approx(C.gains_d_partner.kp * 0.05) and v_t == pytest.approx(-w * 1.0)


def test_servo_succeeds_once_within_tolerance_for_hold_s():
    ctx = make_ctx()
    feature = Seen()
    leaf = servo_leaf(ctx, feature, hold_s=0.3)
    feature.errors = {"e_x_px": 2.0, "e_y_px": -1.0}
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert tick(leaf, ctx, 0.2) == Status.RUNNING
    feature.errors = {"e_x_px": 6.0, "e_y_px": -1.0}  # out for a tick: the hold restarts
    assert tick(leaf, ctx, 0.25) == Status.RUNNING
    feature.errors = {"e_x_px": 2.0, "e_y_px": -1.0}
    assert tick(leaf, ctx, 0.3) == Status.RUNNING
    assert tick(leaf, ctx, 0.55) == Status.RUNNING  # 0.25 s held
    assert tick(leaf, ctx, 0.65) == Status.SUCCESS
    assert ctx.cmd.twist == (0.0, 0.0, 0.0)


def test_servo_ends_as_far_as_the_room_allows_once_an_error_stops_shrinking():
    """e_x 20 px (tolerance 5, room tolerance 30, ``stuck_s`` 1 s) that stays put while the
    servo drives: it counts as converged after 1 s, and the servo succeeds after hold_s more.
    An error that shrinks (the move happens), one beyond the room tolerance, or one still in
    its first second does not end it."""
    ctx = make_ctx()
    feature = Seen()
    leaf = Servo("servo", ctx, approach_task(), feature, {"e_x_px": 5.0, "e_y_px": 5.0},
                 0.3, 1.5, room_tolerances={"e_x_px": 30.0}, stuck_s=1.0)
    feature.errors = {"e_x_px": 20.0, "e_y_px": 1.0}
    for i in range(10):
        assert tick(leaf, ctx, 0.1 * i) == Status.RUNNING
        assert ctx.cmd.twist[1] > 0.0  # it drives, to no effect
    assert tick(leaf, ctx, 1.0) == Status.RUNNING
    assert "e_x_px: as far as the room allows" in leaf.feedback_message
    assert tick(leaf, ctx, 1.2) == Status.RUNNING
    assert tick(leaf, ctx, 1.35) == Status.SUCCESS
    for name, errors in (("shrinking", lambda i: 25.0 - 0.5 * i),
                         ("beyond the room", lambda i: 35.0),
                         ("noisy, not nearing", lambda i: 20.0 + (-1) ** i)):
        leaf.stop(Status.INVALID)
        statuses = []
        for i in range(30):
            feature.errors = {"e_x_px": errors(i), "e_y_px": 1.0}
            statuses.append(tick(leaf, ctx, 10.0 + 0.1 * i))
        assert (Status.SUCCESS in statuses) == (name == "noisy, not nearing"), name
        assert Status.SUCCESS not in statuses[:13]  # 1 s to judge it, then hold_s
    plain = servo_leaf(ctx, feature)  # without room tolerances: never
    for i in range(40):
        feature.errors = {"e_x_px": 20.0, "e_y_px": 1.0}
        assert tick(plain, ctx, 20.0 + 0.1 * i) == Status.RUNNING


def test_move_blocked_sees_a_corner_against_a_wall():
    """Turned 45 deg to a wall the grid shows (y = -2 m) with the chassis's rear right corner
    2 cm from it: a move right or back would press that corner in, a move left or ahead
    would not."""
    ctx = make_ctx()
    ctx.mem.grid = _room_grid(-3.0, 3.0, -2.0, 2.0)
    yaw = math.pi / 4
    corner = np.array([-float(CHASSIS_SIZE_M[0]), -float(CHASSIS_SIZE_M[1])]) / 2
    c, s = math.cos(yaw), math.sin(yaw)
    y = -2.0 + 0.02 - (s * corner[0] + c * corner[1])
    ctx.s.on_odom(odom(0.0, y, yaw))
    assert move_blocked(ctx, (0.0, -1.0)) and move_blocked(ctx, (-1.0, 0.0))
    assert not move_blocked(ctx, (0.0, 1.0)) and not move_blocked(ctx, (1.0, 0.0))


def test_servo_needs_every_toleranced_error_measured():
    ctx = make_ctx()
    feature = Seen()
    leaf = servo_leaf(ctx, feature, hold_s=0.0)
    feature.errors = {"e_x_px": 0.0, "e_y_px": None}
    for i in range(5):
        assert tick(leaf, ctx, 0.1 * i) == Status.RUNNING


def test_servo_fails_lost_after_lost_s_unseen():
    ctx = make_ctx()
    feature = Seen()
    leaf = servo_leaf(ctx, feature, lost_s=1.5)
    feature.errors = {"e_x_px": 30.0, "e_y_px": 30.0}
    tick(leaf, ctx, 0.0)
    feature.errors = None
    assert tick(leaf, ctx, 1.0) == Status.RUNNING
    assert ctx.cmd.twist == (0.0, 0.0, 0.0)  # no driving blind
    assert ctx.cmd.error == {"e_x_px": None, "e_y_px": None}
    feature.errors = {"e_x_px": 30.0, "e_y_px": 30.0}
    tick(leaf, ctx, 1.2)  # seen again: the clock restarts
    feature.errors = None
    assert tick(leaf, ctx, 2.6) == Status.RUNNING
    assert tick(leaf, ctx, 2.8) == Status.FAILURE
    assert ctx.failure.kind == "lost"
    assert ctx.failure.text == "lost the target: not seen for 1.6 s"


def test_servo_never_seen_is_lost_from_its_start():
    ctx = make_ctx()
    leaf = servo_leaf(ctx, Seen(), lost_s=1.5)
    assert tick(leaf, ctx, 10.0) == Status.RUNNING
    assert tick(leaf, ctx, 11.5) == Status.RUNNING
    assert tick(leaf, ctx, 11.6) == Status.FAILURE


def test_servo_adds_the_feedforward_and_applies_its_post_filter():
    ctx = make_ctx()
    feature = Seen()
    feature.errors = {"e_x_px": 40.0, "e_y_px": 20.0}
    feature.feedforward = (0.05, 0.0, 0.1)
    leaf = servo_leaf(ctx, feature)
    tick(leaf, ctx, 0.0)
    assert ctx.cmd.twist == pytest.approx((C.gains_y.kp * 20 + 0.05, C.gains_x.kp * 40, 0.1))
    leaf2 = servo_leaf(ctx, feature, post=lambda x, tw: (0.0, tw[1], -1.0))
    tick(leaf2, ctx, 0.0)
    assert ctx.cmd.twist == pytest.approx((0.0, C.gains_x.kp * 40, -1.0))


def look_down_q() -> np.ndarray:
    """youBot_1's wrist camera 40 deg down from 0.35 m over the front bumper."""
    return ik_closest((0.075, 0.0, 0.075), math.radians(40.0), Q_TUCKED)


def test_servo_on_the_object_centroid_closes_the_loop_to_the_target():
    """youBot_1's approach: the blob's centroid is the projection of the cylinder's centre;
    the base moves by the commanded twist. The servo ends with the object at the target."""
    ctx = make_ctx()
    ctx.s.on_camera_info(INFO)
    ctx.s.on_joints(joints(look_down_q()))
    target_x = 0.5
    leaf = Servo("approach", ctx, approach_task(), lambda x: feats.object_centroid(x, target_x),
                 {"e_x_px": C.stop_ex_px, "e_y_px": C.stop_ey_px}, C.stop_hold_s, C.lost_s)
    obj = np.array([0.75, 0.08])  # farther and to the left
    t, first = 0.0, None
    while leaf.status != Status.SUCCESS and t < 60.0:
        u, v = ctx.s.project(np.array([*obj, WORKPIECE_LENGTH_M / 2]))
        blob = m.BlobDetection(centroid_px=(u, v), area_px=200.0,
                               bbox_px=(int(u) - 5, int(v) - 10, 10, 20), depth_m=None)
        ctx.s.on_object(m.PerceptionObject(stamp=t, frame_seq=0, tick=0, latency_s=0.0,
                                           blob=blob))
        status = tick(leaf, ctx, t)
        assert status != Status.FAILURE
        if first is None:
            first = (ctx.cmd.twist, dict(ctx.cmd.error))
        v_l, v_t, _ = ctx.cmd.twist
        obj = obj - DT * np.array([v_l, v_t])
        t += DT
    (v_l, v_t, w), err = first
    assert err["e_x_px"] > 0 and err["e_y_px"] > 0  # left of and above the reference
    assert v_l > 0 and v_t > 0 and w == 0.0  # ahead and left: towards it
    assert leaf.status == Status.SUCCESS
    assert obj == pytest.approx([target_x, 0.0], abs=0.015)


# -- DriveByOdometry --------------------------------------------------------------------------
def test_drive_by_odometry_stops_at_the_distance():
    ctx = make_ctx()
    ctx.s.on_odom(odom(1.0, 0.5))
    leaf = DriveByOdometry("back off", ctx, 0.35, (-0.12, 0.0))
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert ctx.cmd.twist == (-0.12, 0.0, 0.0)
    ctx.s.on_odom(odom(0.7, 0.5))
    assert tick(leaf, ctx, 1.0) == Status.RUNNING
    ctx.s.on_odom(odom(0.64, 0.5))
    assert tick(leaf, ctx, 2.0) == Status.SUCCESS
    assert ctx.cmd.twist == (0.0, 0.0, 0.0)
    assert leaf.feedback_message == "0.36 m moved"


def test_drive_by_odometry_measures_from_the_first_odometry_after_its_start():
    ctx = make_ctx()
    leaf = DriveByOdometry("step", ctx, 0.3, (0.1, 0.0))
    assert tick(leaf, ctx, 0.0) == Status.RUNNING  # no odometry yet: drives on
    ctx.s.on_odom(odom(5.0))
    assert tick(leaf, ctx, 0.1) == Status.RUNNING
    ctx.s.on_odom(odom(5.31))
    assert tick(leaf, ctx, 0.2) == Status.SUCCESS


def test_drive_by_odometry_until_stop_when_and_fail_at_distance():
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    there = {"v": False}
    leaf = DriveByOdometry("creep", ctx, 0.6, (0.08, 0.0), until=lambda x: there["v"])
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    there["v"] = True
    assert tick(leaf, ctx, 0.1) == Status.SUCCESS and ctx.cmd.twist == (0.0, 0.0, 0.0)

    why = {"v": None}
    leaf = DriveByOdometry("step", ctx, 0.5, (0.12, 0.0), stop_when=lambda x: why["v"])
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    why["v"] = "not free ahead"
    assert tick(leaf, ctx, 0.1) == Status.SUCCESS
    assert leaf.feedback_message == "stopped after 0.00 m: not free ahead"

    leaf = DriveByOdometry("creep", ctx, 0.6, (0.08, 0.0), fail_at_distance="crept 0.6 m")
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    ctx.s.on_odom(odom(0.61))
    assert tick(leaf, ctx, 5.0) == Status.FAILURE
    assert (ctx.failure.kind, ctx.failure.text) == ("lost", "crept 0.6 m")


def test_drive_by_odometry_reads_a_callable_velocity_at_its_start_and_filters_it():
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    speed = {"v": (0.1, -0.05)}
    leaf = DriveByOdometry("go", ctx, 1.0, lambda x: speed["v"],
                           post=lambda x, tw: (tw[0] / 2, tw[1], 0.3))
    tick(leaf, ctx, 0.0)
    assert ctx.cmd.twist == pytest.approx((0.05, -0.05, 0.3))
    speed["v"] = (1.0, 1.0)
    tick(leaf, ctx, 0.1)  # read once, at the start
    assert ctx.cmd.twist == pytest.approx((0.05, -0.05, 0.3))


# -- DriveToPoint, detour, turn_rate ----------------------------------------------------------
def test_drive_to_point_turns_first_then_drives():
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    leaf = DriveToPoint("go", ctx, lambda x: np.array([2.0, 1.0]), 0.15, lambda x, d: True)
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert ctx.cmd.twist == (0.0, 0.0, C.search_omega_radps)  # 27 deg left: turn on the spot
    ctx.s.on_odom(odom(yaw=math.atan2(1.0, 2.0) - 0.1))
    assert tick(leaf, ctx, 0.1) == Status.RUNNING
    v_l, v_t, w = ctx.cmd.twist
    assert v_l == C.travel_speed_mps and v_t == 0.0
    assert w == pytest.approx(C.heading_gain_per_s * 0.1)  # steering on
    ctx.s.on_odom(odom(1.9, 0.95))
    assert tick(leaf, ctx, 10.0) == Status.SUCCESS


@pytest.mark.parametrize("left_m, want_mps", [(0.25, 0.2), (0.12, C.back_off_speed_mps)])
def test_drive_to_point_slows_to_the_distance_left_per_second_near_the_goal(left_m, want_mps):
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    leaf = DriveToPoint("go", ctx, lambda x: np.array([left_m, 0.0]), 0.05, lambda x, d: True)
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert ctx.cmd.twist[0] == pytest.approx(want_mps)


def test_drive_to_point_uses_its_speed_and_fails_unseen_without_a_goal():
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    leaf = DriveToPoint("go", ctx, lambda x: np.array([2.0, 0.0]), 0.15, lambda x, d: True,
                        speed_mps=0.2)
    tick(leaf, ctx, 0.0)
    assert ctx.cmd.twist == (0.2, 0.0, 0.0)
    leaf = DriveToPoint("go", ctx, lambda x: None, 0.15, lambda x, d: True)
    assert tick(leaf, ctx, 0.0) == Status.FAILURE
    assert (ctx.failure.kind, ctx.failure.text) == ("unseen", "no goal to drive to")
    ctx2 = make_ctx()  # no odometry: the goal cannot be placed
    leaf = DriveToPoint("go", ctx2, lambda x: np.array([2.0, 0.0]), 0.15, lambda x, d: True)
    assert tick(leaf, ctx2, 0.0) == Status.FAILURE and ctx2.failure.kind == "unseen"


def test_drive_to_point_blocked_waits_then_fails_blocked():
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    free = {"v": False}
    asked = []

    def way_free(x, dist):
        asked.append(dist)
        return free["v"]

    leaf = DriveToPoint("go", ctx, lambda x: np.array([2.0, 0.0]), 0.15, way_free,
                        blocked_s=3.0)
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert ctx.cmd.twist == (0.0, 0.0, 0.0) and asked[-1] == pytest.approx(2.0)
    assert tick(leaf, ctx, 2.0) == Status.RUNNING
    free["v"] = True  # free for a tick: the wait starts again
    assert tick(leaf, ctx, 2.5) == Status.RUNNING and ctx.cmd.twist[0] > 0
    free["v"] = False
    assert tick(leaf, ctx, 3.5) == Status.RUNNING
    assert tick(leaf, ctx, 6.5) == Status.RUNNING
    assert tick(leaf, ctx, 6.6) == Status.FAILURE
    assert ctx.failure.kind == "blocked"
    assert ctx.failure.text == "the way is blocked 2.00 m from the goal"


def test_drive_to_point_blocked_near_enough_is_there():
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    near = NEAR_ENOUGH_M - 0.05
    leaf = DriveToPoint("go", ctx, lambda x: np.array([near, 0.0]), 0.15, lambda x, d: False)
    assert tick(leaf, ctx, 0.0) == Status.SUCCESS
    assert leaf.feedback_message == f"as near as the way lets it: {near:.2f} m"


def test_drive_to_point_goes_straight_to_a_near_goal_whatever_the_plan():
    """A goal within STRAIGHT_NEAR_M is not planned for: a grid that shows a wall 0.3 m
    beside the way (the goal inside the plan's clearance, where the planned way swung from side
    to side) does not turn the base away from the goal."""
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    ctx.mem.grid = _room_grid(-2.0, 2.0, -2.0, 0.3)
    goal = np.array([STRAIGHT_NEAR_M - 0.05, 0.0])
    leaf = DriveToPoint("go", ctx, lambda x: goal, 0.15, lambda x, d: True, plan=True)
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    v_l, v_t, w = ctx.cmd.twist
    assert v_l > 0.0 and w == pytest.approx(0.0, abs=1e-9)  # straight at it
    assert leaf.path is None  # no plan made


def test_drive_to_point_until_succeeds_early():
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    leaf = DriveToPoint("go", ctx, lambda x: None, 0.15, lambda x, d: True,
                        until=lambda x: True)
    assert tick(leaf, ctx, 0.0) == Status.SUCCESS


def test_drive_to_point_heads_for_the_detour_round_a_circle_on_the_way():
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    goal = lambda x: np.array([4.0, 0.0])  # noqa: E731
    straight = DriveToPoint("go", ctx, goal, 0.15, lambda x, d: True)
    tick(straight, ctx, 0.0)
    assert ctx.cmd.twist == (C.travel_speed_mps, 0.0, 0.0)
    around = DriveToPoint("go", ctx, goal, 0.15, lambda x, d: True,
                          avoid=lambda x: (np.array([2.0, 0.3]), 1.0))
    tick(around, ctx, 0.0)
    assert ctx.cmd.twist == (0.0, 0.0, -C.search_omega_radps)  # to the right of the circle
    via = detour(np.zeros(2), np.array([4.0, 0.0]), np.array([2.0, 0.3]), DETOUR_MARGIN * 1.0)
    ctx.s.on_odom(odom(yaw=math.atan2(via[1], via[0])))  # heading for the tangent point
    tick(around, ctx, 0.1)
    assert ctx.cmd.twist[0] == C.travel_speed_mps
    assert ctx.cmd.twist[2] == pytest.approx(0.0, abs=1e-9)
    assert f"{np.linalg.norm(via):.2f} m to go" in around.feedback_message


def test_drive_to_point_keeps_the_side_it_chose_round_a_circle():
    """Chosen anew every tick, the side round the circle flips as the base crosses the line to
    the centre (and the base turns back and forth beside the circle); the drive keeps the side
    it chose first, and a new drive chooses again."""
    centre = np.array([2.0, 0.05])  # a little left of the way: round it on the right
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    goal = lambda x: np.array([4.0, 0.0])  # noqa: E731
    leaf = DriveToPoint("go", ctx, goal, 0.15, lambda x, d: True,
                        avoid=lambda x: (centre, 1.0))
    tick(leaf, ctx, 0.0)
    assert ctx.cmd.twist[2] < 0.0  # right
    ctx.s.on_odom(odom(0.0, 0.2))  # now the centre lies right of the way
    tick(leaf, ctx, 0.1)
    assert ctx.cmd.twist[2] < 0.0  # still right
    fresh = DriveToPoint("go", ctx, goal, 0.15, lambda x, d: True,
                         avoid=lambda x: (centre, 1.0))
    tick(fresh, ctx, 0.2)
    assert ctx.cmd.twist[2] > 0.0  # chosen from here: left


def test_drive_to_point_near_its_goal_goes_round_the_circle_without_the_margin():
    """A goal beside the circle: the short way that skims the margin (but not the circle) is
    driven straight, not round a tangent point."""
    centre = np.array([0.15, 1.095])  # the way to (0.3, 0) passes 1.095 m from it
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    leaf = DriveToPoint("go", ctx, lambda x: np.array([0.3, 0.0]), 0.05, lambda x, d: True,
                        avoid=lambda x: (centre, 1.0))
    assert detour(np.zeros(2), np.array([0.3, 0.0]), centre, DETOUR_MARGIN) is not None
    tick(leaf, ctx, 0.0)
    assert ctx.cmd.twist[0] > 0.0 and ctx.cmd.twist[2] == pytest.approx(0.0, abs=1e-9)


def test_detour_heading_is_continuous_across_the_wider_circle():
    """On the wider circle the tangent point and the point inside it lie the same way (along
    the circle); deeper inside, the heading turns outwards smoothly, straight out within the
    circle itself (a jump there turned the base back and forth on the circle)."""
    centre, goal = np.array([0.0, 1.0]), np.array([0.0, 2.5])

    # The base on the line below the centre, 1.1 m +- 1 mm from it: along the circle (+x: the
    # right of the line to the centre).
    outside = detour(np.array([0.0, -0.101]), goal, centre, 1.0, -1.0, 1.1)
    inside = detour(np.array([0.0, -0.099]), goal, centre, 1.0, -1.0, 1.1)
    for via, start in ((outside, -0.101), (inside, -0.099)):
        step = via - np.array([0.0, start])
        assert math.degrees(math.atan2(step[1], step[0])) == pytest.approx(0.0, abs=3.0)
    halfway = detour(np.array([0.0, -0.05]), goal, centre, 1.0, -1.0, 1.1)
    assert np.linalg.norm(halfway - np.array([0.0, -0.05])) == pytest.approx(DETOUR_STEP_M)
    step = halfway - np.array([0.0, -0.05])
    assert math.degrees(math.atan2(step[1], step[0])) == pytest.approx(-45.0, abs=1e-6)
    deep = detour(np.array([0.0, 0.05]), goal, centre, 1.0, -1.0, 1.1)
    assert deep == pytest.approx([0.0, 0.05 - DETOUR_STEP_M])  # straight out


def test_drive_to_point_fails_when_it_comes_no_nearer():
    """A drive whose base neither comes PROGRESS_M nearer its goal nor moves that far for
    STUCK_S fails ("blocked": the recovery looks from elsewhere) instead of running on to its
    phase's timeout; going round something (farther, but moving) is not stuck."""
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    leaf = DriveToPoint("go", ctx, lambda x: np.array([1.0, 0.0]), 0.15,
                        lambda x, d: False, blocked_s=math.inf)  # held back, never "blocked"
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert tick(leaf, ctx, STUCK_S - 0.1) == Status.RUNNING
    ctx.s.on_odom(odom(PROGRESS_M / 2))  # not enough nearer, nor moved enough
    assert tick(leaf, ctx, STUCK_S + 0.1) == Status.FAILURE
    assert ctx.failure.kind == "blocked" and "stuck" in ctx.failure.text
    ctx.failure = None
    ctx.s.on_odom(odom())
    again = DriveToPoint("go", ctx, lambda x: np.array([1.0, 0.0]), 0.15,
                         lambda x, d: False, blocked_s=math.inf)
    tick(again, ctx, 20.0)
    ctx.s.on_odom(odom(PROGRESS_M * 2))  # nearer: the clock starts again
    tick(again, ctx, 20.0 + STUCK_S - 1.0)
    assert tick(again, ctx, 20.0 + STUCK_S + 1.0) == Status.RUNNING
    ctx.s.on_odom(odom(PROGRESS_M * 2, 0.3))  # round something: farther, but moving on
    tick(again, ctx, 20.0 + 2 * STUCK_S - 2.0)
    assert tick(again, ctx, 20.0 + 2 * STUCK_S) == Status.RUNNING


def test_detour_on_a_given_side():
    start, goal, centre = np.zeros(2), np.array([4.0, 0.0]), np.array([2.0, 0.3])
    assert detour(start, goal, centre, 1.0)[1] < 0.0  # its own choice: right
    left = detour(start, goal, centre, 1.0, side=1.0)
    _touches(left, centre, 1.0)
    assert left[1] > 0.0
    assert detour(start, goal, centre, 1.0, side=-1.0)[1] < 0.0


def _touches(via, centre, r):
    """The ray from the origin through ``via`` touches the circle (tangent) at ``via``."""
    assert np.linalg.norm(via - centre) == pytest.approx(r)
    assert float(via @ (via - centre)) == pytest.approx(0.0, abs=1e-9)


def test_detour_geometry():
    start, goal = np.zeros(2), np.array([4.0, 0.0])
    # The circle's centre left of the way: go round it on the right, along the tangent.
    centre = np.array([2.0, 0.3])
    via = detour(start, goal, centre, 1.0)
    _touches(via, centre, 1.0)
    assert via[1] < 0.0
    centre = np.array([2.0, -0.3])
    via = detour(start, goal, centre, 1.0)
    _touches(via, centre, 1.0)
    assert via[1] > 0.0
    # Through the centre: to the left of the way.
    assert detour(start, goal, np.array([2.0, 0.0]), 1.0)[1] > 0.0
    assert detour(start, np.array([0.0, 4.0]), np.array([0.0, 2.0]), 1.0)[0] < 0.0
    # A diagonal way: the tangent point on the nearest point's side.
    centre = np.array([2.0, 1.5])
    via = detour(start, np.array([4.0, 4.0]), centre, 1.0)
    _touches(via, centre, 1.0)
    assert via[1] > via[0]  # the centre is below the line y = x: round it above the line
    # From inside the circle: straight out, DETOUR_STEP_M away.
    via = detour(start, goal, np.array([0.3, 0.0]), 1.0)
    assert via == pytest.approx([-DETOUR_STEP_M, 0.0])
    # Clear: None.
    assert detour(start, goal, np.array([2.0, 1.5]), 1.0) is None
    assert detour(start, goal, np.array([5.5, 0.0]), 1.2) is None  # beyond the goal
    assert detour(start, goal, np.array([-1.5, 0.0]), 1.2) is None  # behind the start
    # The goal inside the circle: None (nothing to go round).
    assert detour(start, goal, np.array([4.2, 0.0]), 0.5) is None


def test_turn_rate_is_proportional_within_the_search_rate():
    ctx = make_ctx()
    assert turn_rate(ctx, 0.1) == pytest.approx(C.heading_gain_per_s * 0.1)
    assert turn_rate(ctx, -0.1) == pytest.approx(-C.heading_gain_per_s * 0.1)
    assert turn_rate(ctx, 2.0) == C.search_omega_radps
    assert turn_rate(ctx, -2.0) == -C.search_omega_radps


# -- TurnTo -----------------------------------------------------------------------------------
def test_turn_to_turns_the_short_way_and_succeeds_within_tolerance():
    ctx = make_ctx()
    want = {"v": 1.0}
    leaf = TurnTo("face", ctx, lambda x: want["v"], 0.2)
    ctx.s.on_odom(odom())
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert ctx.cmd.twist == (0.0, 0.0, C.search_omega_radps)
    ctx.s.on_odom(odom(yaw=0.9))
    assert tick(leaf, ctx, 0.1) == Status.SUCCESS
    want["v"] = 3.0  # from -3.0: 0.28 rad clockwise across +-pi, not 6 rad the other way
    ctx.s.on_odom(odom(yaw=-3.0))
    assert tick(leaf, ctx, 0.2) == Status.RUNNING
    assert ctx.cmd.twist[2] == pytest.approx(C.heading_gain_per_s * (6.0 - 2 * math.pi))
    assert ctx.cmd.twist[2] < 0


def test_turn_to_fails_unseen_without_a_heading_or_odometry():
    ctx = make_ctx()
    leaf = TurnTo("face", ctx, lambda x: 1.0, 0.2)
    assert tick(leaf, ctx, 0.0) == Status.FAILURE and ctx.failure.kind == "unseen"
    ctx.s.on_odom(odom())
    leaf = TurnTo("face", ctx, lambda x: None, 0.2)
    assert tick(leaf, ctx, 0.0) == Status.FAILURE
    assert ctx.failure.text == "no heading to turn to"


# -- WaitForWord, SayWord, HeldFor, Fail, Do --------------------------------------------------
def test_wait_for_word_stands_still_until_the_word():
    ctx = make_ctx()
    leaf = WaitForWord("wait", ctx, "grasped")
    ctx.s.on_word("view")
    for i in range(3):
        assert tick(leaf, ctx, 0.1 * i) == Status.RUNNING
        assert ctx.cmd.twist == (0.0, 0.0, 0.0) and ctx.cmd.words == []
    ctx.s.on_word("grasped")
    assert tick(leaf, ctx, 1.0) == Status.SUCCESS


def test_say_word_says_it_once_only():
    ctx = make_ctx()
    leaf = SayWord("say view", ctx, "view")
    assert tick(leaf, ctx, 0.0) == Status.SUCCESS
    assert ctx.cmd.words == ["view"]
    assert tick(leaf, ctx, 0.1) == Status.SUCCESS  # run again: not said again
    assert ctx.cmd.words == []
    resumed = SayWord("say view", ctx, "view")
    resumed.said = True  # a restarted servo past it
    assert tick(resumed, ctx, 0.2) == Status.SUCCESS and ctx.cmd.words == []


def test_held_for_restarts_on_a_break():
    ctx = make_ctx()
    holds = {"v": True}
    leaf = HeldFor("held", ctx, lambda x: holds["v"], 1.0)
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert tick(leaf, ctx, 0.9) == Status.RUNNING
    holds["v"] = False
    assert tick(leaf, ctx, 0.95) == Status.RUNNING
    holds["v"] = True
    assert tick(leaf, ctx, 1.0) == Status.RUNNING
    assert tick(leaf, ctx, 1.9) == Status.RUNNING
    assert tick(leaf, ctx, 2.0) == Status.SUCCESS
    assert ctx.cmd.twist == (0.0, 0.0, 0.0)


def test_held_for_rides_over_a_short_break():
    ctx = make_ctx()
    holds = {"v": True}
    leaf = HeldFor("held", ctx, lambda x: holds["v"], 1.0, break_s=0.2)
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    holds["v"] = False
    assert tick(leaf, ctx, 0.15) == Status.RUNNING  # 0.15 s off: the count goes on
    holds["v"] = True
    assert tick(leaf, ctx, 0.9) == Status.RUNNING
    holds["v"] = False
    assert tick(leaf, ctx, 1.05) == Status.RUNNING  # never succeeds on a false tick
    holds["v"] = True
    assert tick(leaf, ctx, 1.1) == Status.SUCCESS
    holds["v"] = False  # a break longer than break_s restarts it
    leaf.initialise()
    assert tick(leaf, ctx, 2.0) == Status.RUNNING
    assert tick(leaf, ctx, 2.05) == Status.RUNNING
    holds["v"] = True
    assert tick(leaf, ctx, 2.1) == Status.RUNNING
    holds["v"] = False
    assert tick(leaf, ctx, 2.35) == Status.RUNNING
    holds["v"] = True
    assert tick(leaf, ctx, 3.2) == Status.RUNNING
    assert tick(leaf, ctx, 4.2) == Status.SUCCESS


def test_fail_fails_with_its_kind_and_text():
    ctx = make_ctx()
    assert tick(Fail("loop", ctx, "again", "a code seen"), ctx, 0.0) == Status.FAILURE
    assert (ctx.failure.kind, ctx.failure.text, ctx.failure.detail) == \
        ("again", "a code seen", "a code seen")


def test_do_runs_its_action_each_time_and_succeeds():
    ctx = make_ctx()
    calls = []
    leaf = Do("note", ctx, lambda x: calls.append(x.now))
    assert tick(leaf, ctx, 1.0) == Status.SUCCESS
    assert tick(leaf, ctx, 2.0) == Status.SUCCESS
    assert calls == [1.0, 2.0]


# -- conditions -------------------------------------------------------------------------------
def test_holding_fails_dropped_when_the_latest_goal_failed():
    ctx = make_ctx()
    cond = Holding("still holding", ctx)
    assert tick(cond, ctx, 0.0) == Status.SUCCESS  # no goal yet
    first = ctx.send_goal("lift")
    second = ctx.send_goal("present")
    ctx.s.on_arm_status(arm_status(second, "moving", name="present"))
    assert tick(cond, ctx, 0.1) == Status.SUCCESS
    ctx.s.on_arm_status(arm_status(first, "failed", "grip lost", "lift"))
    assert tick(cond, ctx, 0.2) == Status.SUCCESS  # an earlier goal: not the latest
    ctx.s.on_arm_status(arm_status(second, "failed", "grip lost", "present"))
    assert tick(cond, ctx, 0.3) == Status.FAILURE
    assert (ctx.failure.kind, ctx.failure.text) == ("dropped", "arm: grip lost")
    assert cond.feedback_message == "arm: grip lost"


def test_arm_pose_is_and_known():
    ctx = make_ctx()
    cond = ArmPoseIs("looking down", ctx, "approach")
    assert tick(cond, ctx, 0.0) == Status.FAILURE
    assert ctx.failure.kind == "guard"
    assert ctx.failure.text == "the arm is in None, not 'approach'"
    ctx.send_goal("approach")
    assert tick(cond, ctx, 0.1) == Status.SUCCESS and cond.feedback_message == ""
    ctx.send_goal("search")
    assert tick(cond, ctx, 0.2) == Status.FAILURE

    known = Known("front known", ctx, lambda x: x.mem.partner_front_odom)
    assert tick(known, ctx, 0.0) == Status.FAILURE and ctx.failure.text == "not known"
    ctx.mem.partner_front_odom = np.zeros(2)
    assert tick(known, ctx, 0.1) == Status.SUCCESS


# -- guards -----------------------------------------------------------------------------------
def test_bump_guard_stops_driving_on_into_a_near_return():
    ctx = make_ctx()
    assert bump_guard(ctx, (0.1, 0.05, 0.2)) == (0.1, 0.05, 0.2)  # no scan
    ctx.s.on_laser(scan({0.0: 2.0}))
    assert bump_guard(ctx, (0.1, 0.05, 0.2)) == (0.1, 0.05, 0.2)
    ctx.s.on_laser(scan({0.0: 0.3}))
    assert bump_guard(ctx, (0.1, 0.05, 0.2)) == (0.0, 0.05, 0.2)
    assert bump_guard(ctx, (-0.1, 0.05, 0.2)) == (-0.1, 0.05, 0.2)  # backing off is fine
    ctx.s.on_laser(scan({math.radians(40): 0.3}))  # off to the side: not ahead
    assert bump_guard(ctx, (0.1, 0.0, 0.0)) == (0.1, 0.0, 0.0)


def test_bump_guard_turns_instead_of_moving_sideways_into_what_is_beside():
    """A box the grid shows 5 cm beside the chassis's left side (x 0.0-0.3 m, base_link,
    yawed 90 deg in the odometry frame): no move left, a turn left instead; a move right, away
    from it, passes."""
    ctx = make_ctx()
    ctx.s.on_odom(odom(1.0, 0.5, math.pi / 2))
    ctx.mem.grid = _room_grid(-3.0, 3.0, -3.0, 3.0)
    half_y = float(CHASSIS_SIZE_M[1]) / 2.0
    box = ctx.mem.grid.mark_disc((1.0 - (half_y + 0.05), 0.65), 0.1)  # base_link (0.15, 0.24)
    ctx.mem.grid.logodds[box] = 3.0
    v_l, v_t, w = bump_guard(ctx, (0.05, 0.08, 0.0))
    assert (v_l, v_t) == (0.05, 0.0) and w == pytest.approx(0.08 / C.far_handover_x_m)
    assert ctx.held_back is not None
    assert bump_guard(ctx, (0.05, -0.08, 0.1)) == (0.05, -0.08, 0.1)
    ctx.mem.grid = _room_grid(-3.0, 3.0, -3.0, 3.0)  # nothing beside
    assert bump_guard(ctx, (0.05, 0.08, 0.0)) == (0.05, 0.08, 0.0)


def test_sweep_clear_steps_away_from_a_return_inside_the_sweep():
    ctx = make_ctx()
    child = Script("turn", ctx, ["run"], twist=(0.0, 0.0, 0.3))
    guard = SweepClear("keep the sweep clear", child, ctx)
    ctx.s.on_laser(scan({0.0: 0.2}))  # 0.515 m ahead of the base centre
    assert tick(guard, ctx, 0.0) == Status.RUNNING
    assert child.ticks == 0  # paused
    assert ctx.cmd.twist == pytest.approx((-C.back_off_speed_mps, 0.0, 0.0))
    assert guard.feedback_message.startswith("stepping away")
    # Out to the sweep radius and its margin once stepping.
    ctx.s.on_laser(scan({0.0: C.sweep_radius_m + 0.03 - LASER_XY_M[0]}))
    assert tick(guard, ctx, 0.1) == Status.RUNNING and child.ticks == 0
    ctx.s.on_laser(scan({0.0: C.sweep_radius_m + C.sweep_margin_m + 0.02 - LASER_XY_M[0]}))
    assert tick(guard, ctx, 0.2) == Status.RUNNING
    assert child.ticks == 1 and ctx.cmd.twist == (0.0, 0.0, 0.3)
    assert guard.feedback_message == ""
    # Not stepping any more: the margin no longer counts.
    ctx.s.on_laser(scan({0.0: C.sweep_radius_m + 0.03 - LASER_XY_M[0]}))
    assert tick(guard, ctx, 0.3) == Status.RUNNING and child.ticks == 2


def test_sweep_clear_lets_a_child_drive_on_past_a_return_inside_the_sweep():
    """Driving ahead (not turning on the spot) along a wall 0.5 m beside the base: the guard
    with ``drives_pass`` lets the child drive; once the child turns on the spot, it steps away
    first. Without ``drives_pass`` (the alignment) it steps away from the wall at once."""
    ctx = make_ctx()
    strict = SweepClear("keep the sweep clear", Script("drive", ctx, ["run"],
                                                       twist=(0.2, 0.0, 0.1)), ctx)
    ctx.s.on_laser(scan({math.pi / 2: 0.5}))
    for i in range(3):
        tick(strict, ctx, 0.1 * i)
        assert ctx.cmd.twist[1] < 0.0 and strict.decorated.ticks == 0
    child = Script("drive", ctx, ["run"], twist=(0.2, 0.0, 0.1))
    guard = SweepClear("keep the sweep clear", child, ctx, drives_pass=True)
    ctx.s.on_laser(scan({math.pi / 2: 0.5}))
    assert tick(guard, ctx, 0.0) == Status.RUNNING and child.ticks == 0  # at first: stepping
    guard.child_turns = False  # (as after a tick of the child driving on)
    for i in range(3):
        assert tick(guard, ctx, 0.1 * (i + 1)) == Status.RUNNING
        assert ctx.cmd.twist == (0.2, 0.0, 0.1) and child.ticks == i + 1
    child.twist = (0.0, 0.0, 0.3)  # now a turn on the spot ...
    tick(guard, ctx, 0.5)
    assert ctx.cmd.twist == (0.0, 0.0, 0.3) and child.ticks == 4
    tick(guard, ctx, 0.6)  # ... so the guard steps away before the next
    assert ctx.cmd.twist[2] == 0.0 and ctx.cmd.twist[1] < 0.0 and child.ticks == 4


def test_pursuit_point_is_the_lookahead_along_the_path_beyond_the_nearest_point():
    from services.servo.tasks.leaves import pursuit_point

    path = [np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([1.0, 1.0])]
    assert pursuit_point(path, np.array([0.2, 0.1]), 0.3) == pytest.approx([0.5, 0.0])
    assert pursuit_point(path, np.array([0.9, -0.1]), 0.3) == pytest.approx([1.0, 0.2])
    assert pursuit_point(path, np.array([1.1, 0.9]), 0.3) == pytest.approx([1.0, 1.0])  # end
    assert pursuit_point(path[:1], np.array([5.0, 5.0]), 0.3) == pytest.approx([0.0, 0.0])


def test_sweep_clear_steps_straight_away_from_the_nearest_return():
    ctx = make_ctx()
    child = Script("turn", ctx, ["run"], twist=(0.0, 0.0, 0.3))
    guard = SweepClear("keep the sweep clear", child, ctx)
    ctx.s.on_laser(scan({math.pi / 2: 0.3, 0.0: 0.3}))
    tick(guard, ctx, 0.0)
    p = beam_point(math.pi / 2, 0.3)  # (0.315, 0.3): nearer than (0.615, 0)
    v = np.array(ctx.cmd.twist[:2])
    assert np.linalg.norm(v) == pytest.approx(C.back_off_speed_mps)
    assert v / np.linalg.norm(v) == pytest.approx(-p / np.linalg.norm(p))
    assert ctx.cmd.twist[2] == 0.0 and child.ticks == 0


def test_sweep_clear_ignores_the_robots_own_body_and_passes_the_child_status():
    ctx = make_ctx()
    child = Script("turn", ctx, ["run", "ok"], twist=(0.0, 0.0, 0.3))
    guard = SweepClear("keep the sweep clear", child, ctx)
    own = beam_point(2.0, 0.2)  # behind the laser, over the chassis
    assert np.all(np.abs(own) < [0.29, 0.19])
    ctx.s.on_laser(scan({2.0: 0.2, 0.3: 0.05}))  # and one nearer than the laser's self range
    assert tick(guard, ctx, 0.0) == Status.RUNNING
    assert child.ticks == 1 and ctx.cmd.twist == (0.0, 0.0, 0.3)
    assert tick(guard, ctx, 0.1) == Status.SUCCESS
    assert tick(SweepClear("no scan", Script("x", ctx, ["fail_kind"]), ctx), ctx, 0.2) == \
        Status.FAILURE


def test_sweep_clear_steps_away_from_a_wall_behind_that_only_the_grid_shows():
    """Backed against a wall the laser cannot see (behind it), the grid's wall cells inside the
    sweep pause a turn on the spot and the base steps ahead, away from them."""
    ctx = make_ctx()
    child = Script("turn", ctx, ["run"], twist=(0.0, 0.0, 0.3))
    guard = SweepClear("keep the sweep clear", child, ctx)
    ctx.s.on_odom(odom(0.0, 1.6, -math.pi / 2))  # facing -y, the wall at y = 2 behind it
    ctx.s.on_laser(scan({}))  # nothing in the laser's view
    ctx.mem.grid = _room_grid(-2.0, 2.0, -2.0, 2.0)
    assert tick(guard, ctx, 0.0) == Status.RUNNING and child.ticks == 0
    v_l, v_t, w = ctx.cmd.twist
    assert v_l == pytest.approx(C.back_off_speed_mps, abs=1e-3) and abs(v_t) < 0.02 and w == 0
    ctx.s.on_odom(odom(0.0, 0.5, -math.pi / 2))  # well away from it
    assert tick(guard, ctx, 0.1) == Status.RUNNING and child.ticks == 1


def _beam_to(xy) -> tuple[float, float]:
    """The beam angle and range (rad, m) of youBot_1's laser return at a base_link point."""
    d = np.asarray(xy, dtype=float) - LASER_XY_M
    return math.atan2(d[1], d[0]), float(np.linalg.norm(d))


def test_sweep_clear_for_small_turns_heeds_only_the_chassis_circle_and_the_held_objects_way():
    """With ``small_turns``: a return 0.5 m off the base centre at 75 deg (inside the sweep,
    out of the chassis's circle, well off the held object's line) lets the child run; one
    0.55 m ahead at 10 deg (before the object) pauses it and the base steps away from it; one
    0.37 m off at 60 deg, beside the chassis (inside its turning circle) does too. The way it
    turns counts: a return at -25 deg is in the way of a turn to the right, not to the left."""
    chassis_m = float(np.hypot(*CHASSIS_SIZE_M[:2])) / 2

    def at(bearing_deg: float, dist_m: float) -> dict[float, float]:
        a = math.radians(bearing_deg)
        return dict([_beam_to((dist_m * math.cos(a), dist_m * math.sin(a)))])

    ctx = make_ctx()
    child = Script("align", ctx, ["run"], twist=(0.0, 0.0, 0.2))
    guard = SweepClear("keep the sweep clear", child, ctx, small_turns=True)
    ctx.s.on_laser(scan(at(75, 0.5)))
    assert chassis_m + 0.1 < 0.5 < C.sweep_radius_m
    assert tick(guard, ctx, 0.0) == Status.RUNNING and child.ticks == 1
    assert tick(SweepClear("full circle", Script("a", ctx, ["run"], twist=(0.0, 0.0, 0.2)),
                           ctx), ctx, 0.1) == Status.RUNNING
    assert ctx.cmd.twist[2] == 0.0  # without small_turns the same return holds it back
    ctx.s.on_laser(scan(at(10, 0.55)))
    assert tick(guard, ctx, 0.2) == Status.RUNNING and child.ticks == 1  # paused
    v = np.array(ctx.cmd.twist[:2])
    q = beam_point(*next(iter(at(10, 0.55).items())))
    assert v / np.linalg.norm(v) == pytest.approx(-q / np.linalg.norm(q))
    ctx.s.on_laser(scan(at(60, 0.37)))
    assert 0.37 < chassis_m + C.sweep_margin_m
    assert tick(guard, ctx, 0.3) == Status.RUNNING and child.ticks == 1
    ctx.s.on_laser(scan(at(-25, 0.5)))
    assert tick(guard, ctx, 0.4) == Status.RUNNING and child.ticks == 2  # turning left
    assert guard.turn_sign == 1.0
    child.twist = (0.0, 0.0, -0.2)
    tick(guard, ctx, 0.5)  # the child turns right: from the next tick on, that return counts
    assert child.ticks == 3 and guard.turn_sign == -1.0
    assert tick(guard, ctx, 0.6) == Status.RUNNING and child.ticks == 3


def test_back_guard_stops_backing_into_what_the_grid_shows_behind():
    """Facing +x 0.35 m from a wall behind it (x = -2 m; the chassis's rear 0.06 m from it):
    no backing, the rest of the twist passes; ahead and well away from the wall, it backs."""
    ctx = make_ctx()
    ctx.mem.grid = _room_grid(-2.0, 2.0, -2.0, 2.0)
    ctx.s.on_odom(odom(-2.0 + float(CHASSIS_SIZE_M[0]) / 2 + 0.06, 0.0, 0.0))
    assert rear_blocked(ctx)
    assert back_guard(ctx, (-0.1, 0.05, 0.2)) == (0.0, 0.05, 0.2)
    assert ctx.held_back is not None
    assert back_guard(ctx, (0.1, 0.05, 0.2)) == (0.1, 0.05, 0.2)
    ctx.s.on_odom(odom(0.0, 0.0, 0.0))
    assert not rear_blocked(ctx)
    assert back_guard(ctx, (-0.1, 0.0, 0.0)) == (-0.1, 0.0, 0.0)


def test_occupied_within_gives_the_occupied_cells_in_a_circle():
    grid = _room_grid(-2.0, 2.0, -2.0, 2.0)
    near = grid.occupied_within((0.0, 1.6), 0.5)
    assert len(near) and np.all(np.hypot(near[:, 0], near[:, 1] - 1.6) <= 0.5)
    assert np.all(near[:, 1] > 1.95)  # the wall's cells only
    assert grid.occupied_within((0.0, 0.0), 0.5).shape == (0, 2)
    assert len(grid.occupied_within((5.9, 5.9), 0.5)) == 0  # at the grid's edge


def test_sweep_clear_without_a_scan_runs_its_child():
    ctx = make_ctx()
    child = Script("turn", ctx, ["run"], twist=(0.0, 0.0, 0.3))
    guard = SweepClear("keep the sweep clear", child, ctx)
    assert tick(guard, ctx, 0.0) == Status.RUNNING and child.ticks == 1


def keep_clear_ctx(robot_xy, yaw, partner_xy):
    ctx = make_ctx("youbot2")
    ctx.s.on_odom(odom(*robot_xy, yaw))
    ctx.mem.partner_xy_odom = np.array(partner_xy, dtype=float)
    return ctx


def test_keep_clear_removes_only_the_velocity_towards_the_partner_within_keep_clear_m():
    ctx = keep_clear_ctx((1.0, 0.0), 0.0, (2.0, 0.0))  # 1 m ahead: within 1.3 m
    child = Script("drive", ctx, ["run"], twist=(0.1, 0.05, 0.2))
    guard = KeepClear("keep clear", child, ctx)
    assert tick(guard, ctx, 0.0) == Status.RUNNING
    assert ctx.cmd.twist == pytest.approx((0.0, 0.05, 0.2))
    assert ctx.held_back is not None and ctx.held_back[0] == 0.0
    assert "youbot1" in ctx.held_back[1]
    child.twist = (-0.1, 0.05, 0.2)  # moving away: left as it is
    ctx.held_back = None
    tick(guard, ctx, 0.1)
    assert ctx.cmd.twist == pytest.approx((-0.1, 0.05, 0.2))
    assert ctx.held_back is None
    ctx.s.on_odom(odom(0.6, 0.0, 0.0))  # 1.4 m from it: outside
    child.twist = (0.1, 0.05, 0.2)
    tick(guard, ctx, 0.2)
    assert ctx.cmd.twist == pytest.approx((0.1, 0.05, 0.2))


def test_keep_clear_works_in_the_odometry_frame():
    # Facing +y, the partner at odometry (1, 0) is 1 m to its right (base_link -y).
    ctx = keep_clear_ctx((0.0, 0.0), math.pi / 2, (1.0, 0.0))
    child = Script("drive", ctx, ["run"], twist=(0.1, -0.1, 0.0))
    guard = KeepClear("keep clear", child, ctx)
    tick(guard, ctx, 0.0)
    assert ctx.cmd.twist == pytest.approx((0.1, 0.0, 0.0), abs=1e-12)


def test_keep_clear_uses_the_shorter_rear_distance_behind():
    ctx = keep_clear_ctx((1.0, 0.0), 0.0, (0.0, 0.0))  # 1 m behind: outside 0.9 m
    child = Script("drive", ctx, ["run"], twist=(-0.1, 0.0, 0.0))
    guard = KeepClear("keep clear", child, ctx)
    tick(guard, ctx, 0.0)
    assert ctx.cmd.twist == pytest.approx((-0.1, 0.0, 0.0))
    ctx.s.on_odom(odom(0.8, 0.0, 0.0))  # 0.8 m behind: inside
    tick(guard, ctx, 0.1)
    assert ctx.cmd.twist == pytest.approx((0.0, 0.0, 0.0))


def test_keep_clear_without_a_partner_point_or_with_the_child_done_changes_nothing():
    ctx = keep_clear_ctx((1.0, 0.0), 0.0, (2.0, 0.0))
    ctx.mem.partner_xy_odom = None
    child = Script("drive", ctx, ["run", "ok"], twist=(0.1, 0.0, 0.0))
    guard = KeepClear("keep clear", child, ctx)
    tick(guard, ctx, 0.0)
    assert ctx.cmd.twist == (0.1, 0.0, 0.0)
    assert tick(guard, ctx, 0.1) == Status.SUCCESS


def test_keep_clear_held_back_long_glances_at_the_partner():
    ctx = keep_clear_ctx((0.0, 0.0), 0.0, (0.5, 0.5))  # 45 deg left, 0.71 m
    child = Script("drive", ctx, ["run"], twist=(0.1, 0.0, 0.0))
    guard = KeepClear("keep clear", child, ctx)
    t = 0.0
    while t < C.glance_after_s - 0.05:
        tick(guard, ctx, t)
        assert ctx.cmd.twist == pytest.approx((0.05, -0.05, 0.0))  # kept clear, not glancing
        t += 0.1
    tick(guard, ctx, C.glance_after_s)
    assert ctx.cmd.twist == pytest.approx((0.0, 0.0, C.search_omega_radps))
    assert guard.feedback_message == "glancing at where youbot1 stood"
    tick(guard, ctx, C.glance_after_s + C.glance_timeout_s + 0.1)  # the glance ends
    assert ctx.cmd.twist == pytest.approx((0.05, -0.05, 0.0))
    tick(guard, ctx, C.glance_after_s + C.glance_timeout_s + 5.0)  # not again for a pause
    assert ctx.cmd.twist == pytest.approx((0.05, -0.05, 0.0))


def test_keep_clear_glance_steps_back_from_a_place_too_near_for_the_depth_image():
    # youBot_1's place 1.0 m ahead: the depth check's box about it reaches within the depth
    # minimum, so the glance backs straight away from it until the box is beyond it.
    from _support import camera_info, joints

    ctx = keep_clear_ctx((0.0, 0.0), 0.0, (1.0, 0.0))
    ctx.s.on_camera_info(camera_info("youbot2"))
    ctx.s.on_joints(joints())
    guard = KeepClear("keep clear", Script("drive", ctx, ["run"], twist=(0.1, 0.0, 0.0)), ctx)
    t = 0.0
    while t < C.glance_after_s + 0.05:
        tick(guard, ctx, t)
        t += 0.1
    assert guard.feedback_message == "stepping back to see where youbot1 stood"
    assert ctx.cmd.twist == pytest.approx((-C.back_off_speed_mps, 0.0, 0.0))
    cam_x = float(ctx.s.T_base_camera()[0, 3])
    need = camera_info("youbot2").depth_min_m + math.sqrt(2.0) * C.partner_box_half_m + 0.05
    ctx.s.on_odom(odom(1.0 - cam_x - need - 0.01, 0.0, 0.0))  # far enough now
    tick(guard, ctx, t)
    assert guard.feedback_message == "glancing at where youbot1 stood"
    assert ctx.cmd.twist == pytest.approx((0.0, 0.0, 0.0))  # facing it: looking, not moving


def test_keep_clear_forgets_the_partner_once_seen_gone_in_frames_in_a_row():
    ctx = keep_clear_ctx((0.0, 0.0), 0.0, (3.0, 0.0))
    answers = iter([True, True, False, None, True, True, True])
    calls = []

    def empty(*args, **kwargs):
        calls.append(args)
        return next(answers)

    ctx.s.partner_box_empty = empty
    guard = KeepClear("keep clear", Script("drive", ctx, ["run"]), ctx)
    for i in range(6):
        ctx.s.depth_stamp = 0.1 * i
        tick(guard, ctx, 0.1 * i)
        assert ctx.mem.partner_xy_odom is not None, i
    tick(guard, ctx, 0.6)  # the same depth image: not looked at again
    assert len(calls) == 6 and ctx.mem.partner_xy_odom is not None
    ctx.s.depth_stamp = 0.7
    tick(guard, ctx, 0.7)  # the third empty frame in a row (None: no news, no break)
    assert ctx.mem.partner_xy_odom is None and ctx.mem.partner_gone_s == 0.7
    assert calls[0][0] == pytest.approx([3.0, 0.0])


def test_keep_clear_glance_ends_once_the_place_is_seen_occupied():
    ctx = keep_clear_ctx((0.0, 0.0), 0.0, (0.5, 0.5))
    answers = {"v": None}
    ctx.s.partner_box_empty = lambda *a, **k: answers["v"]
    guard = KeepClear("keep clear", Script("drive", ctx, ["run"], twist=(0.1, 0.0, 0.0)), ctx)
    for i in range(int(C.glance_after_s / 0.1) + 2):
        ctx.s.depth_stamp = 0.1 * i
        tick(guard, ctx, 0.1 * i)
    assert ctx.cmd.twist[2] == pytest.approx(C.search_omega_radps)  # glancing
    answers["v"] = False  # youBot_1 still there
    ctx.s.depth_stamp = 10.0
    tick(guard, ctx, 2.3)
    assert ctx.cmd.twist == pytest.approx((0.05, -0.05, 0.0))  # the glance over
    assert ctx.mem.partner_xy_odom is not None


# -- Phase ------------------------------------------------------------------------------------
def test_phase_passes_its_childs_result():
    ctx = make_ctx()
    ok = Phase("p", Script("a", ctx, ["run", "ok"]), ctx, 5.0)
    assert tick(ok, ctx, 0.0) == Status.RUNNING
    assert tick(ok, ctx, 0.1) == Status.SUCCESS
    bad = Phase("p", Script("a", ctx, ["lost"]), ctx, 5.0)
    assert tick(bad, ctx, 0.0) == Status.FAILURE
    assert ctx.failure.kind == "lost"


def test_phase_times_out_in_sim_time():
    ctx = make_ctx()
    child = Script("a", ctx, ["run"])
    phase = Phase("approach", child, ctx, 5.0)
    assert tick(phase, ctx, 10.0) == Status.RUNNING
    assert phase.since == 10.0
    assert tick(phase, ctx, 15.0) == Status.RUNNING
    assert tick(phase, ctx, 15.1) == Status.FAILURE
    assert child.status == Status.INVALID  # stopped
    assert ctx.failure.kind == "timeout"
    assert ctx.failure.text == "timeout after 5 s (running)"
    assert phase.feedback_message == "timeout after 5 s"


def test_phase_timeout_names_the_node_the_time_ran_out_in():
    ctx = make_ctx()
    seq = py_trees.composites.Sequence("s", memory=True, children=[
        Script("first", ctx, ["ok"]), Script("drive there", ctx, ["run"])])
    phase = Phase("search", seq, ctx, 5.0)
    tick(phase, ctx, 0.0)
    assert tick(phase, ctx, 5.1) == Status.FAILURE
    assert ctx.failure.text == "timeout after 5 s (in 'drive there': running)"


def test_phase_timeout_says_why_it_was_held_back_just_now():
    ctx = make_ctx()
    phase = Phase("carry", Script("a", ctx, ["run"]), ctx, 2.5)
    tick(phase, ctx, 0.0)
    ctx.held_back = (2.0, "youbot1 is in the way")
    assert tick(phase, ctx, 2.6) == Status.FAILURE
    assert ctx.failure.text == "timeout after 2.5 s (running): youbot1 is in the way"
    ctx.held_back = (1.0, "long ago")
    phase = Phase("carry", Script("a", ctx, ["run"]), ctx, 2.5)
    tick(phase, ctx, 0.0)
    assert tick(phase, ctx, 2.6) == Status.FAILURE
    assert ctx.failure.text == "timeout after 2.5 s (running)"


def test_phase_timeout_ok_succeeds_and_no_timeout_never_times_out():
    ctx = make_ctx()
    child = Script("a", ctx, ["run"])
    phase = Phase("align_wall", child, ctx, 3.0, timeout_ok=True)
    tick(phase, ctx, 0.0)
    assert tick(phase, ctx, 3.1) == Status.SUCCESS
    assert child.status == Status.INVALID and ctx.failure is None
    assert phase.feedback_message == "timed out after 3 s: going on"
    forever = Phase("wait_view", Script("a", ctx, ["run"]), ctx, None)
    assert tick(forever, ctx, 0.0) == Status.RUNNING
    assert tick(forever, ctx, 1e6) == Status.RUNNING


def test_phase_skip_succeeds_at_once_without_running_its_child():
    ctx = make_ctx()
    child = Script("a", ctx, ["run"])
    phase = Phase("init", child, ctx, 1.0)
    phase.skip = True
    assert tick(phase, ctx, 0.0) == Status.SUCCESS
    assert tick(phase, ctx, 100.0) == Status.SUCCESS
    assert child.ticks == 0 and ctx.failure is None
    assert phase.feedback_message.startswith("skipped")


# -- Recover ----------------------------------------------------------------------------------
def run_until_done(node, ctx, t0=0.0, limit=100) -> tuple[Status, int]:
    for i in range(limit):
        st = tick(node, ctx, t0 + 0.1 * i)
        if st != Status.RUNNING:
            return st, i + 1
    return Status.RUNNING, limit


def test_recover_retries_after_its_kinds_running_the_recovery_between():
    ctx = make_ctx()
    main = Script("main", ctx, ["lost"])
    recovery = Script("search again", ctx, ["run", "ok"])
    rec = Recover("reach", main, ctx, on={"lost"}, attempts=2, reason="lost it: search again",
                  recovery=recovery)
    assert tick(rec, ctx, 0.0) == Status.RUNNING
    assert rec.failures == 1 and ctx.failure is None  # the failure handled
    assert rec.feedback_message == "lost it: search again (1/2: lost #1)"
    assert tick(rec, ctx, 0.1) == Status.RUNNING and recovery.ticks == 1  # recovery runs
    main.steps = ["lost", "run", "ok"]  # its second start runs, then succeeds
    assert tick(rec, ctx, 0.2) == Status.RUNNING and recovery.ticks == 2  # ... and succeeds
    assert tick(rec, ctx, 0.3) == Status.RUNNING and main.ticks == 2  # main again
    assert tick(rec, ctx, 0.4) == Status.SUCCESS
    assert rec.failures == 1 and recovery.starts == 1


def test_recover_too_many_failures_fails_worded_by_too_many():
    ctx = make_ctx()
    main = Script("main", ctx, ["missed"])
    recovery = Script("back off", ctx, ["ok"])
    rec = Recover("take", main, ctx, on={"missed"}, attempts=2, reason="missed",
                  recovery=recovery, too_many=lambda n, why: f"take failed {n} times: {why}")
    st, ticks = run_until_done(rec, ctx)
    assert st == Status.FAILURE
    assert main.ticks == 3 and recovery.ticks == 2 and ticks == 5
    assert ctx.failure.kind == "missed"
    assert ctx.failure.text == "take failed 3 times: detail 3"
    assert ctx.failure.detail == "detail 3"


def test_recover_too_many_without_wording_leaves_the_last_failure():
    ctx = make_ctx()
    rec = Recover("r", Script("main", ctx, ["lost"]), ctx, on={"lost"}, attempts=1,
                  reason="again")
    st, ticks = run_until_done(rec, ctx)
    assert st == Status.FAILURE and ticks == 2
    assert ctx.failure.text == "lost #2"


def test_recover_fails_at_once_on_other_kinds():
    ctx = make_ctx()
    main = Script("main", ctx, ["timeout"])
    recovery = Script("rec", ctx, ["ok"])
    rec = Recover("r", main, ctx, on={"lost"}, attempts=5, reason="again", recovery=recovery)
    assert tick(rec, ctx, 0.0) == Status.FAILURE
    assert recovery.ticks == 0 and ctx.failure.text == "timeout #1"


def test_recover_runs_the_recovery_only_for_recover_on_kinds():
    ctx = make_ctx()
    main = Script("main", ctx, ["again", "unseen", "ok"])
    recovery = Script("step ahead", ctx, ["ok"])
    rec = Recover("look", main, ctx, on={"unseen", "blocked", "again"}, attempts=8,
                  reason="not in view", recovery=recovery, recover_on={"unseen", "blocked"})
    assert tick(rec, ctx, 0.0) == Status.RUNNING  # "again": main straight away
    assert tick(rec, ctx, 0.1) == Status.RUNNING and main.ticks == 2 and recovery.ticks == 0
    assert tick(rec, ctx, 0.2) == Status.RUNNING and recovery.ticks == 1  # after "unseen"
    assert tick(rec, ctx, 0.3) == Status.SUCCESS and rec.failures == 2


def test_recover_fails_when_its_recovery_fails():
    ctx = make_ctx()
    rec = Recover("r", Script("main", ctx, ["lost"]), ctx, on={"lost"}, attempts=5,
                  reason="again", recovery=Script("rec", ctx, ["blocked"]))
    st, _ = run_until_done(rec, ctx)
    assert st == Status.FAILURE and ctx.failure.kind == "blocked"
    assert ctx.failure.text == "blocked #1"


def test_recover_counts_afresh_each_time_it_starts():
    ctx = make_ctx()
    main = Script("main", ctx, ["lost"])
    rec = Recover("r", main, ctx, on={"lost"}, attempts=1, reason="again")
    assert run_until_done(rec, ctx)[0] == Status.FAILURE
    assert tick(rec, ctx, 5.0) == Status.RUNNING and rec.failures == 1
    assert tick(rec, ctx, 5.1) == Status.FAILURE


# -- guarded ----------------------------------------------------------------------------------
def test_guarded_stops_the_running_child_the_tick_its_condition_fails():
    ctx = make_ctx()
    cond = Holding("still holding", ctx)
    first = Script("say", ctx, ["ok"])
    second = Script("wait", ctx, ["run"], twist=(0.1, 0.0, 0.0))
    node = guarded("holding the object", cond, first, second)
    assert tick(node, ctx, 0.0) == Status.RUNNING
    assert (first.ticks, second.ticks) == (1, 1) and ctx.cmd.twist == (0.1, 0.0, 0.0)
    assert tick(node, ctx, 0.1) == Status.RUNNING
    assert (first.ticks, second.ticks) == (1, 2)  # the steps keep their place
    goal = ctx.send_goal("present")
    ctx.s.on_arm_status(arm_status(goal, "failed", "object slipped", "present"))
    assert tick(node, ctx, 0.2) == Status.FAILURE
    assert second.ticks == 2 and second.status == Status.INVALID  # stopped, not ticked
    assert ctx.cmd.twist == (0.0, 0.0, 0.0)
    assert (ctx.failure.kind, ctx.failure.text) == ("dropped", "arm: object slipped")


def test_guarded_with_one_child_and_a_condition_checked_every_tick():
    ctx = make_ctx()
    cond = Flag("flag", ctx)
    child = Script("run", ctx, ["run"])
    node = guarded("g", cond, child)
    assert node.children == [cond, child]
    assert tick(node, ctx, 0.0) == Status.RUNNING
    assert tick(node, ctx, 0.1) == Status.RUNNING and child.ticks == 2
    cond.ok = False
    assert tick(node, ctx, 0.2) == Status.FAILURE and child.status == Status.INVALID
    assert (ctx.failure.kind, ctx.failure.text) == ("guard", "flag down")


# -- node kinds, walk, phases, tree_message ---------------------------------------------------
def small_tree(ctx):
    leaf_a = Script("a", ctx, ["ok"])
    leaf_b = Script("b", ctx, ["run"])
    cond = Flag("c", ctx)
    cond.ok = False
    root = py_trees.composites.Sequence("root", memory=True, children=[
        Phase("first", leaf_a, ctx, 5.0),
        py_trees.composites.Selector("pick", memory=True, children=[
            cond, Phase("second", leaf_b, ctx, 5.0)]),
        Phase("third", Script("d", ctx, ["run"]), ctx, 5.0)])
    return root


def test_node_kinds():
    ctx = make_ctx()
    leaf = Script("a", ctx, ["ok"])
    assert node_kind(leaf) == "action"
    assert node_kind(Flag("c", ctx)) == "condition"
    assert node_kind(Holding("h", ctx)) == "condition"
    assert node_kind(Phase("p", Script("b", ctx, ["ok"]), ctx)) == "decorator"
    assert node_kind(SweepClear("s", Script("b", ctx, ["ok"]), ctx)) == "decorator"
    assert node_kind(KeepClear("k", Script("b", ctx, ["ok"]), ctx)) == "decorator"
    assert node_kind(guarded("g", Flag("c", ctx), Script("b", ctx, ["ok"]))) == "sequence"
    assert node_kind(py_trees.composites.Selector("s", memory=True)) == "selector"
    assert node_kind(py_trees.composites.Parallel(
        "p", policy=py_trees.common.ParallelPolicy.SuccessOnAll())) == "parallel"


def test_walk_and_phases_are_depth_first_root_first():
    ctx = make_ctx()
    root = small_tree(ctx)
    names = [n.name for n, _ in walk(root)]
    assert names == ["root", "first", "a", "pick", "c", "second", "b", "third", "d"]
    parents = {n.name: (p.name if p else None) for n, p in walk(root)}
    assert parents["root"] is None and parents["b"] == "second" and parents["c"] == "pick"
    assert [p.name for p in phases(root)] == ["first", "second", "third"]


def test_tree_message_ids_parents_statuses_and_notes():
    ctx = make_ctx()
    root = small_tree(ctx)
    tick(root, ctx, 0.0)
    msg = tree_message(root, "youbot1", "second", 1.5)
    assert (msg.robot, msg.phase, msg.stamp) == ("youbot1", "second", 1.5)
    assert [n.id for n in msg.nodes] == list(range(9))
    by_name = {n.name: n for n in msg.nodes}
    assert [n.name for n in msg.nodes] == ["root", "first", "a", "pick", "c", "second", "b",
                                           "third", "d"]
    assert msg.nodes[0].parent is None
    for name, parent in [("first", "root"), ("a", "first"), ("pick", "root"), ("c", "pick"),
                         ("second", "pick"), ("b", "second"), ("third", "root"),
                         ("d", "third")]:
        assert by_name[name].parent == by_name[parent].id < by_name[name].id
    assert {n.name: n.status for n in msg.nodes} == {
        "root": "running", "first": "success", "a": "success", "pick": "running",
        "c": "failure", "second": "running", "b": "running", "third": "invalid",
        "d": "invalid"}
    assert {n.name: n.kind for n in msg.nodes} == {
        "root": "sequence", "first": "decorator", "a": "action", "pick": "selector",
        "c": "condition", "second": "decorator", "b": "action", "third": "decorator",
        "d": "action"}
    assert by_name["c"].note == "flag down" and by_name["b"].note == "running"


def test_tree_message_cuts_long_names_and_notes():
    ctx = make_ctx()
    leaf = Script("x" * 100, ctx, ["run"])
    leaf.feedback_message = "y" * 300
    msg = tree_message(leaf, "youbot2", "p", 0.0)
    assert msg.nodes[0].name == "x" * 64 and msg.nodes[0].note == "y" * 200


@pytest.mark.parametrize("robot", ["youbot1", "youbot2"])
def test_each_robots_tree_is_a_valid_tree_message_with_its_resume_phases(robot):
    agent = Agent(robot, ServoConfig())
    msg = agent.tree(0.0)
    assert msg.nodes[0].status == "invalid" and len(msg.nodes) > 10
    agent.step(0.0, DT)
    msg = agent.tree(0.1)
    assert msg.phase == "init" and msg.nodes[0].status == "running"
    running = [n.name for n in msg.nodes if n.status == "running"]
    assert "init" in running
    names = agent.phase_names
    assert names[0] == "init" and len(set(names)) == len(names)
    mine = {"youbot1": {"view_said", "grasped_heard", "left_said"},
            "youbot2": {"view_heard", "grasped_said", "left_heard"}}[robot]
    for state in mine:
        assert RESUME_PHASES[state] in names


# -- Agent.skip_to / resume -------------------------------------------------------------------
def test_skip_to_an_unknown_phase_raises():
    agent = Agent("youbot1", ServoConfig())
    with pytest.raises(ValueError, match="no phase 'nowhere'"):
        agent.skip_to("nowhere", 0.0)
    with pytest.raises(ValueError):
        agent.skip_to("wait_left", 0.0)  # youBot_2's, not youBot_1's


def test_skip_to_skips_earlier_phases_and_words_only():
    agent = Agent("youbot1", ServoConfig())
    agent.skip_to("wait_grasped", 30.0)
    assert agent.phase == "wait_grasped" and agent.phase_since == 30.0
    out = agent.step(30.0, DT)
    assert agent.phase == "wait_grasped"
    assert out.words == [] and out.arm_goal is None  # "view" not said again, no init goal
    assert out.twist == (0.0, 0.0, 0.0)
    skipped = {p.name for p in agent._phase_nodes if p.skip}
    names = agent.phase_names
    assert skipped == set(names[:names.index("wait_grasped")])
    agent.senses.on_word("grasped")
    out = agent.step(30.1, DT)
    assert agent.phase == "release" and out.arm_goal.name == "release"
    agent.senses.on_arm_status(arm_status(out.arm_goal.goal_id, "done", name="release"))
    out = agent.step(30.2, DT)
    assert out.words == ["left"]  # a word after the phase: said


def test_without_a_skip_the_agent_starts_at_init():
    agent = Agent("youbot1", ServoConfig())
    out = agent.step(0.0, DT)
    assert agent.phase == "init" and out.arm_goal.name == "search"


def test_resume_goes_on_from_the_link_state():
    agent = Agent("youbot2", ServoConfig())
    agent.resume("left_heard", 80.0)
    out = agent.step(80.0, DT)
    assert agent.phase == "back_away"
    assert out.words == []  # "grasped" not said again
    assert out.twist[0] < 0  # backing away
    other = Agent("youbot2", ServoConfig())
    other.resume("nothing_yet", 5.0)  # not a resume state: from the start
    other.step(5.0, DT)
    assert other.phase == "init"


# -- youBot_1's laser senses, as its trees use them -------------------------------------------
def test_narrow_return_finds_a_thin_object_before_a_wall():
    ctx = make_ctx()
    ctx.s.on_laser(scan({0.2: 1.5}, fill=4.0))
    bearing, rng = ctx.s.narrow_return(C.laser_search_max_m)
    assert bearing == pytest.approx(0.2, abs=ANGLE_INC) and rng == 1.5
    assert youbot1._laser_direction(ctx) == 1.0
    ctx.s.on_laser(scan({-0.2: 1.5}, fill=4.0))
    assert youbot1._laser_direction(ctx) == -1.0
    ctx.s.on_laser(scan(fill=4.0))  # a wall only
    assert ctx.s.narrow_return(C.laser_search_max_m) is None
    assert youbot1._laser_direction(ctx) == 1.0


def test_narrow_returns_are_every_thin_thing_once_nearest_first():
    ctx = make_ctx()
    s = scan({0.5: 2.5, -0.3: 1.2}, fill=4.5)
    r = list(s.ranges_m)
    i = int(round((0.5 - ANGLE_MIN) / ANGLE_INC))
    r[i + 1] = 2.52  # the far thing two beams wide: one thing, its nearest beam
    ctx.s.on_laser(s.model_copy(update={"ranges_m": r}))
    found = ctx.s.narrow_returns(5.0)
    assert [rng for _, rng in found] == [1.2, 2.5]
    assert found[0][0] == pytest.approx(-0.3, abs=ANGLE_INC)
    assert ctx.s.narrow_returns(2.0) == found[:1]  # within the range asked for only


def test_youbot1_remembers_thin_returns_and_picks_the_nearest_not_looked_at():
    ctx = make_ctx()
    ctx.s.on_laser(scan({0.0: 2.0}, fill=4.5))
    youbot1.remember_thin_returns(ctx)
    assert ctx.mem.thin_returns_odom == []  # no odometry: nowhere to keep them
    ctx.s.on_odom(odom(1.0, 0.0, math.pi / 2))
    youbot1.remember_thin_returns(ctx)
    want = np.array([1.0, 0.0]) + rot2(math.pi / 2) @ beam_point(0.0, 2.0)
    assert ctx.mem.thin_returns_odom[0] == pytest.approx(want)
    ctx.s.on_laser(scan({0.0: 2.02, 1.0: 3.0}, fill=4.5))  # the same thing again, one more
    youbot1.remember_thin_returns(ctx)
    assert len(ctx.mem.thin_returns_odom) == 2
    assert youbot1._pick_thin(ctx) and ctx.mem.thin_target_odom == pytest.approx(
        np.array([1.0, 0.0]) + rot2(math.pi / 2) @ beam_point(0.0, 2.02))
    assert youbot1._pick_thin(ctx)  # the other one next
    assert float(np.linalg.norm(ctx.mem.thin_target_odom - want)) > 1.0
    assert not youbot1._pick_thin(ctx) and ctx.mem.thin_target_odom is None  # all looked at


def test_narrow_return_finds_a_thin_object_with_no_return_either_side():
    ctx = make_ctx()
    ctx.s.on_laser(scan({0.2: 1.5}, fill=0.0))
    assert ctx.s.narrow_return(C.laser_search_max_m) is not None


def test_youbot1_drive_at_the_thin_return_stops_object_drive_stop_m_from_the_laser():
    ctx = make_ctx()
    leaf = next(n for n, _ in walk(youbot1.build(ctx)) if n.name == "drive at it")
    x, r, t, dt = 0.0, 2.0, 0.0, 0.05  # a thin return 2 m ahead of the laser, a wall behind
    ctx.mem.thin_target_odom = youbot1.LASER_XY_M + np.array([2.0, 0.0])
    while t < 30.0:
        ctx.s.on_odom(odom(x))
        ctx.s.on_laser(scan({0.0: r}, fill=4.0))
        if tick(leaf, ctx, t, dt) != Status.RUNNING:
            break
        v_l = ctx.cmd.twist[0]
        x, r, t = x + v_l * dt, r - v_l * dt, t + dt
    assert leaf.status == Status.SUCCESS, ctx.failure
    assert r == pytest.approx(C.object_drive_stop_m, abs=0.01)


# -- youBot_1's leaves and observations -------------------------------------------------------
def test_align_wall_turns_without_a_wall():
    ctx = make_ctx()
    leaf = youbot1.AlignWall("align", ctx)
    ctx.s.on_odom(odom())
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert ctx.cmd.twist == (0.0, 0.0, C.search_omega_radps)
    assert ctx.cmd.error == {"e_d_m": None}
    ctx.s.on_wall_depth(0.1, None, 2.0)  # one point only, far: still no wall to align with
    assert tick(leaf, ctx, 0.1) == Status.RUNNING
    assert ctx.cmd.twist == (0.0, 0.0, C.search_omega_radps)
    assert leaf.feedback_message == "no wall in range: turning"


def test_align_wall_pd_on_e_d_and_succeeds_after_hold_s():
    ctx = make_ctx()
    leaf = youbot1.AlignWall("align", ctx)
    ctx.s.on_wall_depth(0.0, 2.0, 2.1)  # right farther: turn left (CCW) to square up
    tick(leaf, ctx, 0.0)
    assert ctx.cmd.error["e_d_m"] == pytest.approx(0.1)
    assert ctx.cmd.twist[2] == pytest.approx(C.gains_d.kp * 0.1)
    assert ctx.cmd.twist[:2] == (0.0, 0.0)
    leaf = youbot1.AlignWall("align", ctx)
    ctx.s.on_wall_depth(0.0, 2.1, 2.0)
    tick(leaf, ctx, 0.0)
    assert ctx.cmd.twist[2] < 0
    ctx.s.on_wall_depth(0.1, 2.0, 2.005)
    assert tick(leaf, ctx, 0.1) == Status.RUNNING
    assert tick(leaf, ctx, 0.1 + C.hold_s - 0.05) == Status.RUNNING
    ctx.s.on_wall_depth(0.6, 2.0, 2.02)  # a break
    assert tick(leaf, ctx, 0.6) == Status.RUNNING
    ctx.s.on_wall_depth(0.7, 2.0, 1.995)
    assert tick(leaf, ctx, 0.7) == Status.RUNNING
    assert tick(leaf, ctx, 0.7 + C.hold_s + 0.01) == Status.SUCCESS


def test_align_wall_turns_away_from_a_wall_too_near():
    ctx = make_ctx()
    leaf = youbot1.AlignWall("align", ctx)
    ctx.s.on_odom(odom(yaw=0.0))
    ctx.s.on_wall_depth(0.0, None, 1.0)  # the other point nearer than the depth minimum
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert leaf.feedback_message == "turning away from a wall too near"
    ctx.s.on_wall_depth(0.1, 2.0, 2.05)  # a wall in range, but still turning away
    ctx.s.on_odom(odom(yaw=C.wall_turn_away_rad - 0.1))
    assert tick(leaf, ctx, 0.1) == Status.RUNNING
    assert leaf.feedback_message == "turning away from a wall too near"
    assert ctx.cmd.twist == (0.0, 0.0, C.search_omega_radps)
    ctx.s.on_odom(odom(yaw=C.wall_turn_away_rad + 0.05))
    assert tick(leaf, ctx, 0.2) == Status.RUNNING
    assert ctx.cmd.error["e_d_m"] == pytest.approx(0.05)  # aligning now


def clear_place_ctx(pose, spot=None, laser=None) -> Context:
    ctx = make_ctx()
    ctx.s.on_odom(odom(*pose))
    ctx.mem.place_spot_odom = None if spot is None else np.array(spot, dtype=float)
    ctx.s.on_laser(laser or scan(fill=3.0))
    return ctx


@pytest.mark.parametrize("spot, side", [((1.0, 0.5), -1.0), ((1.0, -0.5), 1.0)])
def test_clear_place_moves_to_the_side_away_from_the_spot(spot, side):
    ctx = clear_place_ctx((0.0, 0.0, 0.0), spot)
    leaf = youbot1.ClearPlace("aside", ctx)
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert ctx.cmd.twist == (0.0, side * C.back_off_speed_mps, 0.0)
    ctx.s.on_odom(odom(0.0, side * 0.9))
    assert tick(leaf, ctx, 8.0) == Status.RUNNING
    ctx.s.on_odom(odom(0.0, side * C.clear_side_m))  # 1.8 m from the spot: far enough
    assert tick(leaf, ctx, 9.0) == Status.SUCCESS


def test_clear_place_side_in_the_odometry_frame_and_on_until_clear_of_the_spot():
    # Facing +y: its left is -x. The spot ahead and a little to the right (+x): go left.
    ctx = clear_place_ctx((0.0, 0.0, math.pi / 2), (0.3, 0.2))
    leaf = youbot1.ClearPlace("aside", ctx)
    tick(leaf, ctx, 0.0)
    assert ctx.cmd.twist == (0.0, C.back_off_speed_mps, 0.0)
    ctx.s.on_odom(odom(-1.0, 0.0, math.pi / 2))  # 1 m aside, but 1.32 m from the spot
    assert tick(leaf, ctx, 9.0) == Status.RUNNING
    ctx.s.on_odom(odom(-1.2, 0.0, math.pi / 2))  # 1.52 m
    assert tick(leaf, ctx, 10.0) == Status.SUCCESS


def test_clear_place_without_the_spot_takes_the_freer_side_and_stops_when_blocked():
    laser = scan(fill=3.0, sectors=[(0.5, 2.1, 1.0)])  # a wall 1 m on its left
    ctx = clear_place_ctx((0.0, 0.0, 0.0), None, laser)
    leaf = youbot1.ClearPlace("aside", ctx)
    tick(leaf, ctx, 0.0)
    assert ctx.cmd.twist == (0.0, -C.back_off_speed_mps, 0.0)
    laser = scan(fill=3.0, sectors=[(-2.1, -0.5, 1.0)])
    ctx = clear_place_ctx((0.0, 0.0, 0.0), None, laser)
    leaf = youbot1.ClearPlace("aside", ctx)
    tick(leaf, ctx, 0.0)
    assert ctx.cmd.twist == (0.0, C.back_off_speed_mps, 0.0)
    # Hemmed in on both sides: as far as it goes (nowhere).
    ctx = clear_place_ctx((0.0, 0.0, 0.0), (1.0, 0.5), scan(fill=0.5))
    leaf = youbot1.ClearPlace("aside", ctx)
    assert tick(leaf, ctx, 0.0) == Status.SUCCESS and ctx.cmd.twist == (0.0, 0.0, 0.0)


def present_q() -> np.ndarray:
    from services.arm.geometry import tcp_target_arm0

    return ik_closest(tcp_target_arm0((0.45, 0.0, 0.45)), 0.0, np.zeros(5))


def rot2(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


PED_ODOM = np.array([3.0, 1.0])
PED_YAW = 0.4
"""youBot_2's pedestal in youBot_1's odometry frame."""


def expected_front():
    fwd = rot2(PED_YAW) @ [1.0, 0.0]
    front = PED_ODOM + rot2(PED_YAW) @ T_PEDESTAL_QR_BOARDS["front"][:2, 3]
    return front + C.partner_front_look_m * fwd, math.remainder(PED_YAW + math.pi, 2 * math.pi)


def code_seen_from_before(ctx: Context, side: str, off_rad: float = 0.25,
                          dist_m: float = 1.6) -> m.Marker:
    """Stand youBot_1 ``dist_m`` in front of youBot_2's ``side`` board (``off_rad`` off its
    axis), facing its centre, and make the marker its camera would see: the code's corners
    and centre projected through ``Senses.project``, their camera z-depths."""
    T_board = T_PEDESTAL_QR_BOARDS[side]
    R = rot2(PED_YAW)
    c_odom = PED_ODOM + R @ T_board[:2, 3]
    n_odom = R @ T_board[:2, 0]
    me = c_odom + dist_m * (rot2(off_rad) @ n_odom)
    yaw = math.atan2(*(c_odom - me)[::-1])
    ctx.s.on_odom(odom(me[0], me[1], yaw))
    # The board's frame in youBot_1's base_link.
    Rb = rot2(PED_YAW - yaw)
    T = np.eye(4)
    T[:2, :2] = Rb
    T[:2, 3] = rot2(-yaw) @ (PED_ODOM - me)
    T[2, 3] = CHASSIS_TOP_M
    T = T @ T_board
    h = 0.15
    corners_board = [(0, -h, h), (0, h, h), (0, h, -h), (0, -h, -h)]  # TL, TR, BR, BL seen
    T_cam = ctx.s.T_base_camera()
    px, depths = [], []
    for p in corners_board:
        pb = (T @ np.array([*p, 1.0]))[:3]
        px.append(ctx.s.project(pb))
        depths.append(float((np.linalg.inv(T_cam) @ np.array([*pb, 1.0]))[2]))
    centre = ctx.s.project(T[:3, 3])
    for u, v in [*px, centre]:
        assert 0 <= u < INFO.width and 0 <= v < INFO.height
    xs, ys = np.array(px).T
    area = 0.5 * abs(np.dot(xs, np.roll(ys, 1)) - np.dot(ys, np.roll(xs, 1)))
    return m.Marker(text=PARTNER_CODE_TEXTS[side], corners_px=tuple(px), centroid_px=centre,
                    area_px=float(area), orientation_rad=0.0, corner_depth_m=tuple(depths))


def yb1_with_camera() -> Context:
    ctx = make_ctx()
    ctx.s.on_camera_info(INFO)
    ctx.s.on_joints(joints(present_q()))
    return ctx


@pytest.mark.parametrize("side", ["front", "left", "back", "right"])
def test_partner_front_from_code_is_the_same_whichever_side_is_seen(side):
    ctx = yb1_with_camera()
    mk = code_seen_from_before(ctx, side)
    ctx.s.on_markers(m.PerceptionMarkers(stamp=0.0, frame_seq=0, tick=0, latency_s=0.0,
                                         markers=[mk]))
    stand, heading, centre = youbot1.partner_front_from_code(ctx)
    want_stand, want_heading = expected_front()
    assert stand == pytest.approx(want_stand, abs=1e-6)
    assert heading == pytest.approx(want_heading, abs=1e-6)
    assert centre == pytest.approx(PED_ODOM, abs=1e-6)


@pytest.mark.parametrize("side", ["front", "left", "back", "right"])
def test_partner_front_pose_algebra_with_a_known_code_pose(side, monkeypatch):
    """The same with the code's pose given (Senses.marker_pose patched): youBot_1 at an odometry
    pose, youBot_2's pedestal at a known pose in its base_link."""
    ctx = make_ctx()
    x0, y0, yaw0 = 0.5, -0.2, 0.3
    ctx.s.on_odom(odom(x0, y0, yaw0))
    ped_base, psi = np.array([1.8, 0.4]), 2.9
    T = T_PEDESTAL_QR_BOARDS[side]
    centre = np.array([*(ped_base + rot2(psi) @ T[:2, 3]), 0.8])
    normal = rot2(psi) @ T[:2, 0]
    monkeypatch.setattr(Senses, "marker_pose", lambda self, mk: (centre, normal))
    mk = m.Marker(text=PARTNER_CODE_TEXTS[side], corners_px=((0, 0),) * 4, centroid_px=(0, 0),
                  area_px=1.0, orientation_rad=0.0, corner_depth_m=(1.0,) * 4)
    ctx.s.on_markers(m.PerceptionMarkers(stamp=0.0, frame_seq=0, tick=0, latency_s=0.0,
                                         markers=[mk]))
    stand, heading, origin = youbot1.partner_front_from_code(ctx)
    to_odom = lambda p: np.array([x0, y0]) + rot2(yaw0) @ p  # noqa: E731
    fwd = rot2(psi) @ [1.0, 0.0]
    front = ped_base + rot2(psi) @ T_PEDESTAL_QR_BOARDS["front"][:2, 3]
    assert stand == pytest.approx(to_odom(front + C.partner_front_look_m * fwd))
    assert heading == pytest.approx(math.remainder(yaw0 + psi + math.pi, 2 * math.pi))
    assert origin == pytest.approx(to_odom(ped_base))


def test_partner_front_from_code_prefers_the_front_code_and_needs_a_code(monkeypatch):
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    assert youbot1.partner_front_from_code(ctx) is None  # no frame
    poses = {"youbot2/left": (np.array([2.0, 0.0, 0.8]), np.array([-1.0, 0.0])),
             "youbot2/front": (np.array([1.5, 0.0, 0.8]), np.array([-1.0, 0.0]))}
    monkeypatch.setattr(Senses, "marker_pose", lambda self, mk: poses.get(mk.text))

    def marker(text):
        return m.Marker(text=text, corners_px=((0, 0),) * 4, centroid_px=(0, 0), area_px=1.0,
                        orientation_rad=0.0, corner_depth_m=(1.0,) * 4)

    frame = lambda *texts: m.PerceptionMarkers(  # noqa: E731
        stamp=0.0, frame_seq=0, tick=0, latency_s=0.0, markers=[marker(t) for t in texts])
    ctx.s.on_markers(frame("place", "youbot2/left", "youbot2/front"))
    stand, heading, _ = youbot1.partner_front_from_code(ctx)
    front = np.array([1.5, 0.0])  # youBot_2 faces -x here: its front code straight ahead
    assert stand == pytest.approx(front + C.partner_front_look_m * np.array([-1.0, 0.0]))
    assert heading == pytest.approx(0.0, abs=1e-12)
    ctx.s.on_markers(frame("place"))
    assert youbot1.partner_front_from_code(ctx) is None
    poses["youbot2/left"] = None  # no depth on it
    ctx.s.on_markers(frame("youbot2/left"))
    assert youbot1.partner_front_from_code(ctx) is None


def test_observe_remembers_the_partners_front_and_the_place_spot():
    ctx = yb1_with_camera()
    mk = code_seen_from_before(ctx, "left")
    x, y, yaw = ctx.s.pose_xy_yaw()
    # The place code straight ahead of the camera at 1.6 m.
    cx, cy = INFO.cx_px, INFO.cy_px
    place = m.Marker(text="place", corners_px=((cx - 60, cy - 60), (cx + 60, cy - 60),
                                               (cx + 60, cy + 60), (cx - 60, cy + 60)),
                     centroid_px=(cx, cy), area_px=14400.0, orientation_rad=0.0,
                     corner_depth_m=(1.6,) * 4)
    ctx.s.on_markers(m.PerceptionMarkers(stamp=0.0, frame_seq=0, tick=0, latency_s=0.0,
                                         markers=[mk, place]))
    ctx.begin_tick(0.0, DT)
    youbot1.observe(ctx)
    assert ctx.mem.partner_front_odom == pytest.approx(expected_front()[0], abs=1e-6)
    assert ctx.mem.partner_front_heading_rad == pytest.approx(expected_front()[1], abs=1e-6)
    assert ctx.mem.partner_centre_odom == pytest.approx(PED_ODOM, abs=1e-6)
    cam_x = float(ctx.s.T_base_camera()[0, 3])
    spot_base = np.array([cam_x + 1.6 - PLACE_SPOT_FROM_BOARD_M, 0.0])
    want = np.array([x, y]) + rot2(yaw) @ spot_base
    assert ctx.mem.place_spot_odom == pytest.approx(want, abs=1e-6)


# -- youBot_2's leaves ------------------------------------------------------------------------
def test_step_for_floor_steps_ahead_while_the_floor_is_free():
    ctx = make_ctx("youbot2")
    ctx.s.on_odom(odom(1.0, 1.0, 0.0))
    ctx.s.on_floor_ahead(2.0)
    leaf = youbot2.StepForFloor("step", ctx)
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert ctx.cmd.twist == (C.back_off_speed_mps, 0.0, 0.0)
    ctx.s.on_odom(odom(1.0 + C.explore_step_m - 0.01, 1.0, 0.0))
    assert tick(leaf, ctx, 1.0) == Status.RUNNING
    ctx.s.on_odom(odom(1.0 + C.explore_step_m, 1.0, 0.0))
    assert tick(leaf, ctx, 2.0) == Status.SUCCESS
    # Blocked after some way: as far as it got.
    leaf = youbot2.StepForFloor("step", ctx)
    tick(leaf, ctx, 3.0)
    ctx.s.on_odom(odom(1.0 + C.explore_step_m + 0.1, 1.0, 0.0))
    ctx.s.on_floor_ahead(0.5)
    assert tick(leaf, ctx, 4.0) == Status.SUCCESS


def test_step_for_floor_blocked_at_once_turns_a_quarter():
    ctx = make_ctx("youbot2")
    ctx.s.on_odom(odom(0.0, 0.0, 3.0))
    ctx.s.on_floor_ahead(None)
    leaf = youbot2.StepForFloor("step", ctx)
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert ctx.cmd.twist == (0.0, 0.0, C.search_omega_radps)
    ctx.s.on_floor_ahead(3.0)  # free now, but it finishes its quarter turn
    ctx.s.on_odom(odom(0.0, 0.0, math.remainder(3.0 + 1.5, 2 * math.pi)))
    assert tick(leaf, ctx, 1.0) == Status.RUNNING
    assert ctx.cmd.twist == (0.0, 0.0, C.search_omega_radps)
    ctx.s.on_odom(odom(0.0, 0.0, math.remainder(3.0 + math.pi / 2 + 0.01, 2 * math.pi)))
    assert tick(leaf, ctx, 2.0) == Status.SUCCESS
    no_odom = make_ctx("youbot2")
    assert tick(youbot2.StepForFloor("step", no_odom), no_odom, 0.0) == Status.SUCCESS


def test_note_partner_puts_youbot1_behind_the_end_face_in_the_odometry_frame():
    ctx = make_ctx("youbot2")
    ctx.s.on_odom(odom(1.0, 2.0, math.pi / 2))
    youbot2.note_partner(ctx)
    assert ctx.mem.partner_xy_odom is None  # no take target
    ctx.mem.take_target_m = np.array([0.48, 0.02, 0.45])
    youbot2.note_partner(ctx)
    ahead = 0.48 + C.partner_base_behind_end_m + C.retreat_m
    assert ctx.mem.partner_xy_odom == pytest.approx([1.0 - 0.02, 2.0 + ahead])


def test_fingers_pressing_needs_both_fingers_stalled():
    ctx = make_ctx("youbot2")
    assert youbot2.fingers_pressing(ctx) is False
    ctx.s.on_joints(joints(stalled=(True, False)))
    assert youbot2.fingers_pressing(ctx) is False
    ctx.s.on_joints(joints(stalled=(True, True)))
    assert youbot2.fingers_pressing(ctx) is True


# -- features ---------------------------------------------------------------------------------
def test_blob_seen_needs_the_minimum_area():
    ctx = make_ctx()
    assert not feats.blob_seen(ctx)
    blob = m.BlobDetection(centroid_px=(10.0, 10.0), area_px=C.min_blob_area_px - 1,
                           bbox_px=(0, 0, 2, 2), depth_m=None)
    ctx.s.on_object(m.PerceptionObject(stamp=0.0, frame_seq=0, tick=0, latency_s=0.0, blob=blob))
    assert not feats.blob_seen(ctx)
    ctx.s.on_object(ctx.s.obj.model_copy(update={"blob": blob.model_copy(
        update={"area_px": C.min_blob_area_px})}))
    assert feats.blob_seen(ctx)


def test_code_alignment_errors_and_the_push_without_a_depth():
    ctx = make_ctx()
    ctx.s.on_camera_info(INFO)

    def frame(depths, area=5000.0, u=150.0):
        mk = m.Marker(text="youbot2/front", corners_px=((0, 0),) * 4, centroid_px=(u, 100.0),
                      area_px=area, orientation_rad=0.0, corner_depth_m=depths)
        ctx.s.on_markers(m.PerceptionMarkers(stamp=2.0, frame_seq=0, tick=0, latency_s=0.0,
                                             markers=[mk]))

    frame((1.5, 1.6, 1.7, 1.8))
    meas = feats.code_alignment(ctx, "youbot2/front", 1.4, True)
    assert meas.errors["e_x_px"] == pytest.approx(9.5)
    assert meas.errors["e_d_m"] == pytest.approx(0.1)
    assert meas.errors["e_z_m"] == pytest.approx(0.15)  # the top corners' mean 1.55
    assert meas.stamp_s == 2.0 and meas.feedforward == (0.0, 0.0, 0.0)
    meas = feats.code_alignment(ctx, "youbot2/front", 1.4, False)
    assert meas.errors["e_z_m"] == pytest.approx(0.25)  # every corner: 1.65
    frame((None, None, None, None))
    meas = feats.code_alignment(ctx, "youbot2/front", 1.4, True)
    assert meas.errors["e_d_m"] is None and meas.errors["e_z_m"] is None
    assert meas.feedforward == (C.back_off_speed_mps, 0.0, 0.0)  # small: towards it
    frame((None, None, None, None), area=C.partner_close_area_px + 1)
    meas = feats.code_alignment(ctx, "youbot2/front", 1.4, True)
    assert meas.feedforward == (-C.back_off_speed_mps, 0.0, 0.0)  # too close: away
    assert feats.code_alignment(ctx, "place", 1.4, True) is None


# -- youBot_1's look for partner-sized things -------------------------------------------------
def _chassis_scan(distance_m: float, bearing_rad: float, width_m: float, wall_m: float = 3.0):
    """A wall ``wall_m`` away all round and a flat face ``width_m`` wide ``distance_m`` away
    at ``bearing_rad`` (ranges along each beam that hits it)."""
    half = math.atan2(width_m / 2.0, distance_m)
    return scan(fill=wall_m, sectors=[(bearing_rad - half, bearing_rad + half, distance_m)])


def test_laser_objects_finds_a_chassis_sized_thing_and_not_the_walls():
    from services.servo.tasks.youbot1 import laser_objects

    ctx = make_ctx()
    ctx.s.on_laser(_chassis_scan(1.2, 0.4, 0.5))
    objs = laser_objects(ctx)
    assert len(objs) == 1
    from services.servo.senses import LASER_XY_M

    seen_from_laser = objs[0] - LASER_XY_M
    bearing = math.atan2(seen_from_laser[1], seen_from_laser[0])
    assert bearing == pytest.approx(0.4, abs=0.03)
    assert 1.2 < np.linalg.norm(seen_from_laser) < 1.4  # its face, pushed back into the box
    ctx.s.on_laser(_chassis_scan(1.2, 0.4, 2.0))  # a wall-sized run: not a robot
    assert laser_objects(ctx) == []
    ctx.s.on_laser(scan(fill=3.0))  # walls only
    assert laser_objects(ctx) == []


def test_pick_candidate_takes_the_nearest_not_yet_looked_at_then_the_next():
    from services.servo.tasks.youbot1 import _pick_candidate, _standoff, remember_laser_objects

    ctx = make_ctx()
    ctx.s.on_odom(odom())
    ang = ANGLE_MIN + np.arange(N_BEAMS) * ANGLE_INC
    r = np.full(N_BEAMS, 3.5)
    for b, d in ((0.5, 1.0), (-0.8, 2.0)):
        half = math.atan2(0.25, d)
        r[(ang >= b - half) & (ang <= b + half)] = d
    ctx.s.on_laser(m.LaserScan(stamp=0.0, seq=0, tick=0, frame="youbot1/laser",
                               angle_min_rad=ANGLE_MIN, angle_max_rad=-ANGLE_MIN,
                               angle_increment_rad=ANGLE_INC, range_min_m=0.02,
                               range_max_m=5.6, ranges_m=r.tolist()))
    remember_laser_objects(ctx)
    assert _pick_candidate(ctx)
    first = ctx.mem.candidate_odom.copy()
    assert math.atan2(first[1], first[0]) > 0.0  # the nearer one, at +0.5 rad
    stand = _standoff(ctx)
    assert np.linalg.norm(stand - first) == pytest.approx(C.partner_look_m)
    assert _pick_candidate(ctx)
    assert math.atan2(ctx.mem.candidate_odom[1], ctx.mem.candidate_odom[0]) < 0.0
    assert not _pick_candidate(ctx) and ctx.mem.candidate_odom is None  # both looked at


def test_youbot1_remembers_laser_objects_and_looks_at_one_now_behind_it():
    from services.servo.tasks.youbot1 import _pick_candidate, remember_laser_objects

    ctx = make_ctx()
    ctx.s.on_odom(odom())
    ctx.s.on_laser(_chassis_scan(1.2, 0.4, 0.5))
    remember_laser_objects(ctx)
    remember_laser_objects(ctx)  # the same thing again: kept once
    assert len(ctx.mem.laser_objects_odom) == 1
    seen = ctx.mem.laser_objects_odom[0].copy()
    ctx.s.on_odom(odom(yaw=math.pi))  # turned about: it is behind now, the scan shows walls
    ctx.s.on_laser(scan(fill=3.0))
    assert _pick_candidate(ctx) and ctx.mem.candidate_odom == pytest.approx(seen)


def test_every_servo_setting_is_read_by_the_task_layer():
    """No dead settings: every ServoConfig field is read somewhere in services/servo."""
    import pathlib
    import re

    root = pathlib.Path(__file__).resolve().parents[1] / "services" / "servo"
    src = "".join(p.read_text() for p in root.rglob("*.py") if p.name != "config.py")
    dead = [f for f in ServoConfig.model_fields if not re.search(rf"\.{f}\b", src)]
    assert dead == []


# -- youBot_1's choice of the side of youBot_2 to hand over at ---------------------------------
def _room_grid(x_min: float, x_max: float, y_min: float, y_max: float):
    """An occupancy grid of an empty rectangular room (odometry frame), seen all over: the
    walls occupied, the inside free, the outside unknown."""
    from services.servo.mapping import OccupancyGrid

    grid = OccupancyGrid()
    n = grid.logodds.shape[0]
    xy = np.array([[grid.centre_m(r, c) for c in range(n)] for r in range(n)])
    inside = ((xy[..., 0] > x_min) & (xy[..., 0] < x_max) & (xy[..., 1] > y_min)
              & (xy[..., 1] < y_max))
    wall = ((xy[..., 0] > x_min - 0.1) & (xy[..., 0] < x_max + 0.1)
            & (xy[..., 1] > y_min - 0.1) & (xy[..., 1] < y_max + 0.1) & ~inside)
    grid.logodds[inside] = -2.0
    grid.logodds[wall] = 3.0
    return grid


@pytest.mark.parametrize("wall_ahead_m, want", [(3.0, "front"), (1.2, "left")])
def test_youbot1_hands_over_at_the_front_code_unless_it_cannot_reach_the_point_before_it(
        wall_ahead_m, want):
    """youBot_2 at (1, 0) facing +y: with the wall 3 m ahead of it youBot_1 goes to its front
    code; with the wall 1.2 m ahead (no room before the front code) to the side it can reach
    first (youBot_1 stands at the origin, on youBot_2's left)."""
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    ctx.mem.grid = _room_grid(-2.0, 3.0, -2.5, wall_ahead_m)
    ctx.mem.partner_centre_odom, ctx.mem.partner_yaw_odom = np.array([1.5, 0.0]), math.pi / 2
    youbot1.choose_partner_side(ctx)
    assert ctx.mem.partner_side == want
    assert youbot1.partner_code(ctx) == PARTNER_CODE_TEXTS[want]
    stand, heading = youbot1.stand_before(ctx.mem.partner_centre_odom, math.pi / 2, want,
                                          C.partner_front_look_m)
    if want == "front":
        assert stand[1] > 1.5 and heading == pytest.approx(-math.pi / 2)
    else:
        assert stand[0] < 1.5 - C.partner_front_look_m and abs(stand[1]) < 0.3  # its left: -x
        assert abs(heading) < 1e-9  # facing +x, the code


def test_youbot1_keeps_a_reachable_side_and_changes_one_it_can_no_longer_reach():
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    ctx.mem.grid = _room_grid(-2.0, 4.5, -2.5, 3.0)
    ctx.mem.partner_centre_odom, ctx.mem.partner_yaw_odom = np.array([1.5, 0.0]), math.pi / 2
    ctx.now = 0.0
    youbot1.choose_partner_side(ctx)
    assert ctx.mem.partner_side == "front"
    ctx.mem.grid = _room_grid(-2.0, 4.5, -2.5, 1.2)  # the front's point now beyond a wall
    ctx.now = 0.5
    youbot1.choose_partner_side(ctx)
    assert ctx.mem.partner_side == "front"  # not checked again yet
    ctx.now = 0.5 + youbot1.SIDE_CHECK_S
    youbot1.choose_partner_side(ctx)
    assert ctx.mem.partner_side in ("left", "right", "back")


def test_observe_takes_the_median_of_youbot2s_pose_estimates(monkeypatch):
    """One estimate far off (a code misread from afar) does not move youBot_2's pose."""
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    estimates = iter([(np.array([2.0, 0.0]), 0.1)] * 4 + [(np.array([2.6, 0.5]), 1.2)])
    monkeypatch.setattr(youbot1, "partner_pose_from_code", lambda x: next(estimates))
    for _ in range(5):
        youbot1.observe(ctx)
    assert ctx.mem.partner_centre_odom == pytest.approx([2.0, 0.0])
    assert ctx.mem.partner_yaw_odom == pytest.approx(0.3, abs=0.05)  # the circular mean
    assert ctx.mem.partner_front_odom is not None and ctx.mem.partner_side == "front"


def test_youbot1_looks_from_nearer_before_the_code_where_the_room_is_short():
    """The wall 2.3 m before youBot_2's front (at y = 0): no room 1.8 m before its front code,
    room nearer: youBot_1 still hands over at the front, from nearer."""
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    ctx.mem.grid = _room_grid(-2.0, 3.0, -2.5, 2.3)
    ctx.mem.partner_centre_odom, ctx.mem.partner_yaw_odom = np.array([1.5, 0.0]), math.pi / 2
    youbot1.choose_partner_side(ctx)
    assert ctx.mem.partner_side == "front"
    assert C.partner_distance_m <= ctx.mem.partner_stand_m < C.partner_front_look_m
    stand, _ = youbot1.stand_before(ctx.mem.partner_centre_odom, math.pi / 2, "front",
                                    ctx.mem.partner_stand_m)
    assert stand[1] < 2.3 - C.plan_clearance_m  # room about it for the alignment


def test_youbot1_faces_the_code_from_where_it_stands_not_along_the_codes_normal():
    """Its stand a little off the code's normal (youBot_2's pose estimate moved since): the
    turn points youBot_1 at the code's centre, so the code is in its view."""
    ctx = make_ctx()
    ctx.s.on_odom(odom(0.5, -2.0, 0.0))
    ctx.mem.partner_centre_odom, ctx.mem.partner_yaw_odom = np.array([0.0, 0.0]), -math.pi / 2
    ctx.mem.partner_side = "front"
    code = _rot2(T_PEDESTAL_QR_BOARDS["front"][:2, 3], -math.pi / 2)
    want = math.atan2(code[1] + 2.0, code[0] - 0.5)
    assert youbot1._facing_code(ctx) == pytest.approx(want)
    assert abs(want - math.pi / 2) > 0.1  # not the normal's reverse


def _rot2(v, a):
    c, s = math.cos(a), math.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def test_youbot1_does_not_hand_over_where_a_box_stands_between_it_and_youbot2():
    """A box in the way from youBot_2's front code to the point before it (youBot_2 would run
    into it on its approach, under the object held out above it): another side."""
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    grid = _room_grid(-2.0, 4.5, -2.5, 3.5)
    box = grid.mark_disc(np.array([1.5, 1.2]), 0.15)
    grid.logodds[box] = 3.0
    ctx.mem.grid = grid
    ctx.mem.partner_centre_odom, ctx.mem.partner_yaw_odom = np.array([1.5, 0.0]), math.pi / 2
    youbot1.choose_partner_side(ctx)
    assert ctx.mem.partner_side != "front"
    grid.logodds[box] = -2.0  # the box gone: the front again
    ctx.mem.partner_side = None
    youbot1.choose_partner_side(ctx)
    assert ctx.mem.partner_side == "front"


def test_youbot1_drives_on_only_with_the_held_objects_reach_free_ahead():
    """However near the point it drives to (a path's next point 0.3 m ahead), the way must be
    free for ``way_free_min_m`` ahead of the laser: the object held out reaches beyond it."""
    ctx = make_ctx()
    ctx.s.on_laser(scan({0.0: C.way_free_min_m - 0.05}, fill=4.0))
    assert not youbot1._way_free(ctx, 0.3)
    ctx.s.on_laser(scan({0.0: C.way_free_min_m + 0.05}, fill=4.0))
    assert youbot1._way_free(ctx, 0.3) and not youbot1._way_free(ctx, C.explore_free_m)


def test_youbot1_object_search_elsewhere_gives_up_with_nothing_new_to_look_from():
    """No narrow return not looked at and no free space away from where it looked: the search
    from elsewhere fails ("unseen") after its attempts instead of turning on for ever."""
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    ctx.mem.arm_pose = "search"
    ctx.mem.grid = _room_grid(-0.6, 0.6, -0.6, 0.6)  # nowhere 0.8 m from here
    node = next(n for n, _ in walk(youbot1.build(ctx)) if n.name == "look from elsewhere")
    arm = next(n for n, _ in walk(node) if n.name == "arm to search pose")
    statuses = []
    for k in range(4 * (C.explore_steps + 2)):
        if arm.status == Status.RUNNING and arm.goal_id is not None:
            ctx.s.on_arm_status(arm_status(arm.goal_id, "done"))
        statuses.append(tick(node, ctx, 0.1 * k))
        if statuses[-1] != Status.RUNNING:
            break
    assert statuses[-1] == Status.FAILURE
    assert ctx.failure is not None and ctx.failure.kind == "unseen"
    assert ctx.cmd.twist == (0.0, 0.0, 0.0)  # never turned nor drove


def test_youbot1_object_search_drives_to_a_vantage_point_and_looks_there():
    """With free space away from where it looked, the search from elsewhere drives there (the
    planned way), notes the place and turns to look."""
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    ctx.mem.arm_pose = "search"
    ctx.mem.looked_from_odom = [np.array([0.0, 0.0])]
    ctx.mem.grid = _room_grid(-2.0, 2.0, -2.0, 2.0)
    ctx.s.on_laser(scan(fill=3.0))
    node = next(n for n, _ in walk(youbot1.build(ctx)) if n.name == "look from elsewhere")
    arm = next(n for n, _ in walk(node) if n.name == "arm to search pose")
    x = y = yaw = 0.0
    t, dt = 0.0, 0.05
    turning_at = None
    while t < 60.0:
        ctx.s.on_odom(odom(x, y, yaw))
        if arm.status == Status.RUNNING and arm.goal_id is not None:
            ctx.s.on_arm_status(arm_status(arm.goal_id, "done"))
        assert tick(node, ctx, t, dt) == Status.RUNNING, ctx.failure
        running = [n.name for n, _ in walk(node) if n.status == Status.RUNNING]
        if "look there" in running:
            turning_at = (x, y)
            break
        v_l, v_t, w = ctx.cmd.twist
        x += (math.cos(yaw) * v_l - math.sin(yaw) * v_t) * dt
        y += (math.sin(yaw) * v_l + math.cos(yaw) * v_t) * dt
        yaw += w * dt
        t += dt
    assert turning_at is not None, "it never got to look from a new place"
    assert float(np.hypot(*turning_at)) >= 0.8 - C.point_tol_m
    assert len(ctx.mem.looked_from_odom) == 2
    assert ctx.mem.looked_from_odom[-1] == pytest.approx(np.array(turning_at), abs=1e-6)


def test_wait_until_succeeds_when_it_holds_and_fails_after_its_time():
    ctx = make_ctx()
    seen = {"now": False}
    leaf = WaitUntil("glance", ctx, lambda x: seen["now"], 2.0, "nothing there")
    assert tick(leaf, ctx, 0.0) == Status.RUNNING
    assert tick(leaf, ctx, 1.9) == Status.RUNNING
    assert ctx.cmd.twist == (0.0, 0.0, 0.0)  # stands still
    assert tick(leaf, ctx, 2.0) == Status.FAILURE
    assert ctx.failure.kind == "unseen" and ctx.failure.text == "nothing there"
    leaf = WaitUntil("glance", ctx, lambda x: seen["now"], 2.0, "nothing there")
    tick(leaf, ctx, 5.0)
    seen["now"] = True
    assert tick(leaf, ctx, 5.5) == Status.SUCCESS


def test_youbot1_glances_at_each_partner_sized_thing_before_turning():
    """Two partner-sized things 2.2 m away (boxes, no code on them): youBot_1 faces each for
    the glance only, then turns for a code once none is left."""
    ctx = make_ctx()
    ctx.mem.laser_objects_odom = [np.array([C.partner_look_m, 0.0]),
                                  np.array([0.0, C.partner_look_m])]
    node = next(n for n, _ in walk(youbot1.build(ctx))
                if n.name == "at each partner-sized thing, else turning")
    yaw, t, dt = 0.0, 0.0, 0.05
    while t < 30.0:
        ctx.s.on_odom(odom(0.0, 0.0, yaw))
        assert tick(node, ctx, t, dt) == Status.RUNNING, ctx.failure
        if any(n.name == "turn for a code with its pose" and n.status == Status.RUNNING
               for n, _ in walk(node)):
            break
        yaw += ctx.cmd.twist[2] * dt
        t += dt
    assert len(ctx.mem.looked_at_odom) == 2
    assert t < 2 * C.partner_glance_s + (math.pi / 2) / C.search_omega_radps + 3.0


@pytest.mark.parametrize(("u_px", "near"), [
    (INFO.cx_px, True), (0.55 * INFO.cx_px, True), (1.6 * INFO.cx_px, False), (5.0, False)])
def test_code_near_centre_wants_the_code_well_inside_the_image(u_px, near):
    ctx = make_ctx("youbot2")
    ctx.s.on_camera_info(INFO)
    assert not feats.code_near_centre(ctx, C.place_marker)  # no frame
    mk = m.Marker(text=C.place_marker, corners_px=((0, 0),) * 4, centroid_px=(u_px, 100.0),
                  area_px=400.0, orientation_rad=0.0, corner_depth_m=(1.5,) * 4)
    ctx.s.on_markers(m.PerceptionMarkers(stamp=0.0, frame_seq=0, tick=0, latency_s=0.0,
                                         markers=[mk]))
    assert feats.code_near_centre(ctx, C.place_marker) is near


def test_youbot2_place_search_turns_on_until_the_code_is_near_the_centre():
    ctx = make_ctx("youbot2")
    ctx.s.on_camera_info(INFO)
    ctx.s.on_odom(odom())
    search = next(n for n, _ in walk(youbot2.build(ctx)) if n.name == "turn for the place code")
    edge = m.Marker(text=C.place_marker, corners_px=((0, 0),) * 4, centroid_px=(8.0, 100.0),
                    area_px=400.0, orientation_rad=0.0, corner_depth_m=(1.5,) * 4)
    frame = m.PerceptionMarkers(stamp=0.0, frame_seq=0, tick=0, latency_s=0.0, markers=[edge])
    ctx.s.on_markers(frame)
    for k in range(4):
        assert tick(search, ctx, 0.1 * k) == Status.RUNNING
    assert ctx.cmd.twist[2] > 0.0  # turning on, the code at the image's edge
    centred = edge.model_copy(update={"centroid_px": (INFO.cx_px + 10.0, 100.0)})
    ctx.s.on_markers(frame.model_copy(update={"markers": [centred]}))
    tick(search, ctx, 0.5)
    assert tick(search, ctx, 0.6) == Status.SUCCESS


def test_with_youbot2_on_the_way_to_the_object_youbot1_goes_round_to_another_side():
    """youBot_2 where the survey saw it (2, 0), between youBot_1 (origin) and the object (4, 0):
    youBot_1 picks the point far_handover_x_m from the object with the way to it free and the
    shortest path, off the line through youBot_2; with youBot_2 elsewhere it stays."""
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    ctx.mem.grid = _room_grid(-1.5, 6.0, -3.0, 3.0)
    ctx.mem.object_odom = np.array([4.0, 0.0])
    ctx.mem.partner_centre_odom = np.array([2.0, 0.0])
    assert youbot1._way_to_object_blocked(ctx, np.zeros(2))
    assert youbot1._pick_round_to_object(ctx)
    p = ctx.mem.round_to_object_odom
    assert math.dist(p, (4.0, 0.0)) == pytest.approx(C.far_handover_x_m)
    assert math.dist(p, (2.0, 0.0)) >= C.partner_clear_m
    assert not youbot1._way_to_object_blocked(ctx, p)
    assert p[0] < 4.0 and abs(p[1]) > 0.5  # this side of the object, beside the line
    ctx.mem.partner_centre_odom = np.array([2.0, 2.2])  # off the way: nothing to go round
    assert not youbot1._way_to_object_blocked(ctx, np.zeros(2))
    assert not youbot1._pick_round_to_object(ctx) and ctx.mem.round_to_object_odom is None


def test_a_box_the_grid_shows_on_the_way_to_the_object_blocks_it_too():
    ctx = make_ctx()
    ctx.s.on_odom(odom())
    grid = _room_grid(-1.5, 6.0, -3.0, 3.0)
    for y in np.arange(-0.3, 0.31, 0.05):  # a box's face across the way at x = 2
        r, c = grid.cell((2.0, float(y)))
        grid.logodds[r, c] = 3.0
    ctx.mem.grid = grid
    ctx.mem.object_odom = np.array([4.0, 0.0])
    assert youbot1._way_to_object_blocked(ctx, np.zeros(2))
    assert youbot1._pick_round_to_object(ctx)
    assert not youbot1._way_to_object_blocked(ctx, ctx.mem.round_to_object_odom)
    ctx.mem.object_odom = np.array([1.5, 0.0])  # this side of the box: the way is free
    assert not youbot1._pick_round_to_object(ctx)


def test_youbot1_remembers_the_object_on_the_floor_while_it_looks_for_it():
    from _support import camera_info, joints

    ctx = make_ctx()
    ctx.s.on_odom(odom(1.0, 0.0, math.pi / 2))
    ctx.s.on_camera_info(camera_info("youbot1"))
    ctx.s.on_joints(joints())
    ctx.mem.arm_pose = "stow"
    ctx.s.on_object(m.PerceptionObject(stamp=0.0, frame_seq=0, tick=0, latency_s=0.0,
                                       blob=m.BlobDetection(centroid_px=(159.5, 200.0),
                                                            area_px=200.0,
                                                            bbox_px=(150, 180, 20, 40),
                                                            depth_m=None)))
    ctx.begin_tick(0.0, DT)
    youbot1.observe(ctx)
    assert ctx.mem.object_odom is None  # not looking for it
    ctx.mem.arm_pose = "search"
    youbot1.observe(ctx)
    base = ctx.s.object_on_floor(0.015, 0.045)
    assert base is not None
    np.testing.assert_allclose(ctx.mem.object_odom, (1.0 - base[1], base[0]), atol=1e-9)
