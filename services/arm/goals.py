"""Named arm goals -> plans: gripper steps and joint waypoints through protocol.robot's IK.

Pure functions, no I/O. :func:`plan_goal` turns an :class:`~protocol.messages.ArmGoal` and the
measured arm state into a :class:`Plan` (every IK solved, every path checked for clearance, all
up front) or raises :class:`GoalRefused` with the reason; nothing is commanded for a refused
goal. Frames: targets are in base_link (m); joint angles are DH angles (rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol import messages as m
from protocol.robot import (
    CLOSED_GAP_M,
    OPEN_GAP_M,
    UnreachableError,
    fk,
    ik_closest,
    limit_violations,
    tool_pitch_roll,
)

from .config import ArmConfig
from .geometry import (
    TAKE_INSERTION_M,
    T_base_tcp,
    held_object_span_m,
    path_clearance,
    tcp_for_camera,
    tcp_target_arm0,
)

YOUBOT2_GOALS = frozenset({"search", "take", "carry", "place", "release", "stow"})
"""The goals youbot2's arm has: it takes the object from youbot1 and sets it down."""
YOUBOT1_GOALS = frozenset({"search", "survey", "approach", "pre_grasp", "grasp", "lift",
                           "present", "release", "stow"})
"""youbot1's: camera poses, the pick-up from the floor, presenting and letting go."""

TARGET_GOALS = frozenset({"pre_grasp", "grasp", "take", "place"})
"""Goals that need ``target_base_m``; every other goal takes none."""
HOLDING_GOALS = frozenset({"grasp", "lift", "present", "stow", "take", "carry"})
"""Goals after which a held object stays monitored (a later loss fails the goal)."""
_PRE_GRASP_MATCH_M = 0.02  # a grasp starting this close to its pre-grasp point descends at once
_CLEARANCE_SLACK_M = 0.001


class GoalRefused(Exception):
    """The goal cannot be planned; ``reason`` starts with "unreachable:" or "invalid:"."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


# -- plan steps --------------------------------------------------------------------------
@dataclass(frozen=True)
class SetGripper:
    """Command the finger opening [m] with the force limit [N] per finger; takes no time."""

    opening_m: float
    force_n: float


@dataclass(frozen=True)
class Move:
    """Joint waypoints [rad], sent one by one; each counts as reached within the tolerance of
    the measured joints. ``min_interval_s`` paces straight moves (0: as fast as reached)."""

    waypoints: tuple[tuple[float, ...], ...]
    min_interval_s: float
    label: str
    stop_on_stall: bool = False
    """Fail ("missed") and stop when a finger stalls, i.e. something pushed it off its open
    target (grasp descent: the open fingers must pass either side of the object, touching
    nothing)."""
    tolerance_rad: float | None = None
    """Intermediate waypoints count as reached this close (None: the config's
    ``waypoint_tolerance_rad``): tight where the path between them matters."""


@dataclass(frozen=True)
class WaitOpen:
    """Wait until the measured opening is within the tolerance of ``opening_m``."""

    opening_m: float


@dataclass(frozen=True)
class JudgeGrasp:
    """From ``settle_s`` after the close command, judge the grasp from the stall flags and the
    opening: held at the first tick both hold; missed at once when the fingers closed on
    nothing; a finger still moving on something between the pads (jostled, say, by the other
    robot's grip on the same object) is waited for until ``window_s`` more have passed."""

    settle_s: float
    window_s: float = 0.0


Step = SetGripper | Move | WaitOpen | JudgeGrasp


@dataclass(frozen=True)
class Plan:
    """What the executor runs for one goal."""

    goal: m.ArmGoal
    steps: tuple[Step, ...]
    final_q_rad: tuple[float, ...]
    holding_after: bool | None
    """True: a successful end means the object is held; False: released; None: unchanged."""


@dataclass(frozen=True)
class ArmState:
    """The measured state a plan starts from (from ``joints/state``)."""

    q_rad: np.ndarray
    holding: bool
    """An object is held (from a successful grasp): moves keep it clear of the robot too."""


# -- helpers -----------------------------------------------------------------------------
def _ik(p_base_m, pitch_rad: float, q_ref: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    try:
        return ik_closest(tcp_target_arm0(p_base_m), pitch_rad, q_ref, roll_rad)
    except UnreachableError as exc:
        p = np.round(np.asarray(p_base_m, float), 4).tolist()
        raise GoalRefused(f"unreachable: tcp at {p} m in base_link (IK in arm0: {exc})") from exc


def joint_path(q_from, q_to, step_rad: float) -> list[np.ndarray]:
    """Waypoints on the straight joint-space line after ``q_from`` up to ``q_to`` (included),
    no joint changing by more than ``step_rad`` between two."""
    a, b = np.asarray(q_from, float), np.asarray(q_to, float)
    n = max(1, int(math.ceil(float(np.max(np.abs(b - a))) / step_rad - 1e-9)))
    return [a + (b - a) * k / n for k in range(1, n + 1)]


def straight_line(q_from, p_to_base_m, pitch_rad: float, roll_rad: float, c: ArmConfig,
                  step_m: float | None = None) -> list[np.ndarray]:
    """IK waypoints [rad] moving the tcp on a straight line from where ``q_from`` has it to
    ``p_to_base_m`` at a constant tool pitch and roll, every ``step_m`` (default
    ``cartesian_step_m``) or less."""
    step_m = c.cartesian_step_m if step_m is None else step_m
    q_prev = np.asarray(q_from, float)
    p0 = T_base_tcp(q_prev)[:3, 3]
    p1 = np.asarray(p_to_base_m, float)
    n = max(1, int(math.ceil(float(np.linalg.norm(p1 - p0)) / step_m - 1e-9)))
    out = []
    for k in range(1, n + 1):
        q = _ik(p0 + (p1 - p0) * k / n, pitch_rad, q_prev, roll_rad)
        jump = float(np.max(np.abs(q - q_prev)))
        if jump > c.max_joint_jump_rad:
            raise GoalRefused(
                f"unreachable: the straight line to {np.round(p1, 3).tolist()} m needs a "
                f"{math.degrees(jump):.0f} deg joint jump at waypoint {k}/{n} (IK branch change)")
        out.append(q)
        q_prev = q
    return out


def _check_clearance(robot: str, qs: list[np.ndarray], c: ArmConfig, payload: bool) -> None:
    d0, _, _ = path_clearance(robot, qs[:1], payload=payload)
    # A path may start in a tight pose (the sim's start pose is 4 mm from the chassis) but must
    # not get closer than that or the configured clearance.
    need = min(c.clearance_m, d0) - _CLEARANCE_SLACK_M
    d, pair, seg = path_clearance(robot, qs, payload=payload)
    if d < need:
        raise GoalRefused(f"unreachable: the path brings the {pair} to {d * 1000:.0f} mm "
                          f"(segment {seg + 1}/{len(qs) - 1}, needs {need * 1000:.0f} mm)")


def _joint_move(robot: str, q_from: np.ndarray, q_to: np.ndarray, c: ArmConfig, payload: bool,
                label: str) -> list[Move]:
    """Joint-space move, direct or, when that path is not clear, through a raised transit pose
    (arm straight up at the start's and the goal's joint 1 and joint 5)."""
    bad = limit_violations(q_to)
    if bad:
        raise GoalRefused("unreachable: " + "; ".join(bad))
    step, interval = c.joint_step_rad, 0.0
    direct = [q_from, *joint_path(q_from, q_to, step)]
    try:
        _check_clearance(robot, direct, c, payload)
        return [Move(_tuple(direct[1:]), interval, label)]
    except GoalRefused as first:
        t1 = np.array([q_from[0], *c.transit_q234_rad, q_from[4]])
        t2 = np.array([q_to[0], *c.transit_q234_rad, q_to[4]])
        vias = [q_from, *joint_path(q_from, t1, step)]
        vias += joint_path(t1, t2, step) + joint_path(t2, q_to, step)
        try:
            _check_clearance(robot, vias, c, payload)
        except GoalRefused:
            raise first from None
        return [Move(_tuple(vias[1:]), interval, f"{label} via the transit pose")]


def _in_and_close(path: list[np.ndarray], step_m: float, label: str, c: ArmConfig,
                  tolerance_rad: float | None = None) -> list[Step]:
    """The last stretch of a grasp: the open fingers along ``path`` (waypoints ``step_m``
    apart, at the cartesian speed), stopping as missed if a finger touches anything, then
    closing and judging the grip."""
    return [Move(_tuple(path), step_m / c.cartesian_speed_mps, label,
                 stop_on_stall=True, tolerance_rad=tolerance_rad),
            SetGripper(CLOSED_GAP_M, c.grip_force_n),
            JudgeGrasp(c.grasp_settle_s, c.grasp_judge_window_s)]


def _take_path(robot: str, q0: np.ndarray, tcp: np.ndarray, axis: np.ndarray,
               c: ArmConfig) -> tuple[list[Move], list[np.ndarray]]:
    """The take's way in: the moves of the open gripper to the pre-take point
    (``take_standoff_m`` short of the closing point ``tcp`` on the object's ``axis``) and the
    insertion's waypoints from there. The joint move ends up to ``take_clear_m`` farther back
    on the axis (a joint move's arc swings the fingers past its end: 3.5 cm from youbot2's
    search pose, into the held object's end) and a straight line goes on to the pre-take
    point: the farthest such point from which the whole way is reachable, in 1 cm steps down
    to the pre-take point itself."""
    pre = tcp - c.take_standoff_m * axis
    first: GoalRefused | None = None
    for back_m in np.arange(c.take_clear_m, -1e-9, -0.01):
        try:
            q_clear = _ik(pre - back_m * axis, 0.0, q0, c.take_roll_rad)
            moves = _joint_move(robot, q0, q_clear, c, False, "clear of the object")
            q_pre = q_clear
            if back_m > 1e-9:
                to_pre = straight_line(q_clear, pre, 0.0, c.take_roll_rad, c)
                _check_clearance(robot, [q_clear, *to_pre], c, False)
                moves.append(Move(_tuple(to_pre), c.cartesian_step_m / c.cartesian_speed_mps,
                                  "to the pre-take point"))
                q_pre = to_pre[-1]
            line = straight_line(q_pre, tcp, 0.0, c.take_roll_rad, c, c.insertion_step_m)
            _check_clearance(robot, [q_pre, *line], c, False)
            return moves, line
        except GoalRefused as exc:
            first = first or exc
    assert first is not None
    raise first


def _tuple(qs) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in q) for q in qs)


def _target(goal: m.ArmGoal) -> np.ndarray:
    if goal.target_base_m is None:
        raise GoalRefused(f"invalid: {goal.name} needs target_base_m (the object's centre in "
                          "base_link, m)")
    return np.asarray(goal.target_base_m, float)


def camera_pose_q(name: str, c: ArmConfig, q_ref) -> np.ndarray:
    """Joint angles of youbot1's named camera pose ("search", "survey" or "approach"), IK closest to
    ``q_ref``; raises :class:`GoalRefused` when unreachable."""
    x, h, pitch = (getattr(c, f"{name}_camera_{k}") for k in ("x_m", "height_m", "pitch_rad"))
    return _ik(tcp_for_camera(x, h, pitch), pitch, np.asarray(q_ref, float))


# -- the planner -------------------------------------------------------------------------
def plan_goal(robot: str, goal: m.ArmGoal, state: ArmState, c: ArmConfig) -> Plan:
    """The plan of ``goal`` for ``robot`` from the measured ``state``.

    Raises :class:`GoalRefused` ("invalid: ..." for a wrong target or a goal the robot does not
    have, "unreachable: ..." for IK or clearance failures).
    """
    name = goal.name
    q0 = np.asarray(state.q_rad, float)
    if name not in TARGET_GOALS and goal.target_base_m is not None:
        raise GoalRefused(f"invalid: {name} takes no target_base_m")
    if name not in (YOUBOT2_GOALS if robot == "youbot2" else YOUBOT1_GOALS):
        raise GoalRefused(f"invalid: {robot} has no goal {name!r}")
    open_ = SetGripper(OPEN_GAP_M, c.open_force_n)
    steps: list[Step] = []
    holding_after: bool | None = None
    payload = state.holding

    if name in ("search", "survey", "approach"):
        if robot == "youbot1":
            q = camera_pose_q(name, c, q0)
        else:
            q = np.asarray(c.search_q_youbot2_rad, float)
        moves = _joint_move(robot, q0, q, c, False, name)
        steps = [open_, *moves, WaitOpen(OPEN_GAP_M)]
        holding_after = False
    elif name == "pre_grasp":
        tcp = _target(goal) + np.array([0.0, 0.0, c.pre_grasp_tcp_above_target_m])
        q = _ik(tcp, c.grasp_pitch_rad, q0)
        steps = [open_, *_joint_move(robot, q0, q, c, False, name), WaitOpen(OPEN_GAP_M)]
        holding_after = False
    elif name == "grasp":
        target = _target(goal)
        low = target + np.array([0.0, 0.0, c.grasp_tcp_above_target_m])
        if low[2] < c.min_tcp_height_m:
            raise GoalRefused(f"unreachable: grasp tcp height {low[2]:.3f} m is below the "
                              f"{c.min_tcp_height_m:.3f} m floor clearance")
        pre = target + np.array([0.0, 0.0, c.pre_grasp_tcp_above_target_m])
        steps = [open_, WaitOpen(OPEN_GAP_M)]
        q_start = q0
        pitch_now = tool_pitch_roll(fk(q0))[0]
        near_pre = (np.linalg.norm(T_base_tcp(q0)[:3, 3] - pre) <= _PRE_GRASP_MATCH_M
                    and abs(pitch_now - c.grasp_pitch_rad) < math.radians(3.0))
        if not near_pre:
            q_start = _ik(pre, c.grasp_pitch_rad, q0)
            steps += _joint_move(robot, q0, q_start, c, False, "to the pre-grasp point")
        descent = straight_line(q_start, low, c.grasp_pitch_rad, 0.0, c)
        _check_clearance(robot, [q_start, *descent], c, False)
        steps += _in_and_close(descent, c.cartesian_step_m, "descent", c)
        q = descent[-1]
        holding_after = True
        payload = False
    elif name == "lift":
        T0 = T_base_tcp(q0)
        pitch, roll = tool_pitch_roll(fk(q0))  # fk: arm0 frame, as ik takes them
        top = T0[:3, 3] + np.array([0.0, 0.0, c.lift_height_m])
        rise = straight_line(q0, top, pitch, roll, c)
        _check_clearance(robot, [q0, *rise], c, payload)
        steps = [Move(_tuple(rise), c.cartesian_step_m / c.cartesian_speed_mps, "lift")]
        q = rise[-1]
    elif name == "present":
        tcp = np.array([c.present_tcp_x_m, 0.0, c.present_tcp_height_m])
        q = _ik(tcp, c.present_pitch_rad, q0)
        steps = _joint_move(robot, q0, q, c, payload, name)
    elif name == "take":
        # The object points at youbot2 along base -x; close on its last TAKE_INSERTION_M.
        end = _target(goal)
        axis = np.array([1.0, 0.0, 0.0])
        tcp = end + TAKE_INSERTION_M * axis
        approach, line = _take_path(robot, q0, tcp, axis, c)
        steps = [open_, *approach, WaitOpen(OPEN_GAP_M),
                 *_in_and_close(line, c.insertion_step_m, "insertion", c,
                                c.insertion_tolerance_rad)]
        q = line[-1]
        holding_after = True
        payload = False
    elif name == "carry":
        q = np.asarray(c.carry_q_youbot2_rad, float)
        steps = _joint_move(robot, q0, q, c, payload, name)
    elif name == "place":
        # Held along z5 with its far end hang_m beyond the tcp: pointing down, that end is
        # the object's foot. Above the floor point, straight down, open, straight back up.
        if not state.holding:
            raise GoalRefused("invalid: place needs a held object (take it first)")
        spot = _target(goal)
        hang_m = held_object_span_m(robot)[1]
        down = math.pi / 2
        above = np.array([spot[0], spot[1], hang_m + c.place_above_m])
        low = np.array([spot[0], spot[1], hang_m + c.place_gap_m])
        q_above = _ik(above, down, q0, 0.0)
        steps = list(_joint_move(robot, q0, q_above, c, True, "above the place point"))
        descent = straight_line(q_above, low, down, 0.0, c)
        _check_clearance(robot, [q_above, *descent], c, False)  # the object goes to the floor
        rise = straight_line(descent[-1], above, down, 0.0, c)
        steps += [Move(_tuple(descent), c.cartesian_step_m / c.cartesian_speed_mps, "descent"),
                  open_, WaitOpen(OPEN_GAP_M),
                  Move(_tuple(rise), c.cartesian_step_m / c.cartesian_speed_mps, "retreat")]
        q = rise[-1]
        holding_after = False
    elif name == "release":
        steps = [open_, WaitOpen(OPEN_GAP_M)]
        q = q0
        holding_after = False
    elif name == "stow":
        q = np.asarray(c.stow_q_youbot1_rad if robot == "youbot1" else c.stow_q_youbot2_rad)
        steps = _joint_move(robot, q0, q, c, payload, name)
    else:  # pragma: no cover - ArmGoalName is a closed Literal
        raise GoalRefused(f"invalid: unknown goal {name!r}")
    return Plan(goal, tuple(steps), tuple(float(v) for v in q), holding_after)
