"""One arm goal at a time: accepted -> moving -> done | failed(reason). Pure, no I/O.

Feed it goals (:meth:`ArmExecutor.submit`) and, once per control tick, the latest joint state
and the sim time (:meth:`ArmExecutor.update`); it returns the arm and gripper commands to send
and the statuses to publish.

- A new goal preempts the running one (failed "preempted by goal N (name)").
- A goal that cannot be planned fails at once ("unreachable: ..." or "invalid: ...") with no
  command sent (a preempted motion stops at the waypoint it was heading to).
- A goal equal to the latest one (same id, name and target) is a repeat: answered with the
  latest status, not run again.
- A goal that overruns its timeout fails ("timeout after N s (...)") and the arm is told to
  stay where it is.
- While an object is held (after a successful grasp) the grip is checked every update; if it
  goes, the running goal, or the last one if it ended holding the object, fails with
  "object lost: ...".

The gripper reports no force (the youBot has no such sensor), only finger positions and whether
each finger stalled (stopped short of its drive's position, its force limit reached). An object
is held while both fingers stall closing, the opening at least ``grasp_min_opening_m``
(something between the pads) and, after a close command, at least ``grasp_min_close_m``
nearer than it was then (a close that did not close is no grip). A finger that stalls on its
open target during a grasp descent was pushed off it: it touched something.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from protocol import messages as m
from protocol.robot import (
    CLOSED_GAP_M,
    Q_MAX_RAD,
    Q_MIN_RAD,
    QD_MAX_RADPS,
    finger_positions_to_opening_m,
)

from .config import ArmConfig
from .goals import (
    HOLDING_GOALS,
    ArmState,
    GoalRefused,
    JudgeGrasp,
    Move,
    Plan,
    SetGripper,
    WaitOpen,
    plan_goal,
)


@dataclass
class Output:
    """What one update asks the adapter to publish (commands first, then the statuses)."""

    arm: m.ArmCommand | None = None
    gripper: m.GripperCommand | None = None
    statuses: list[m.ArmStatus] = field(default_factory=list)
    """Every status change of this update, in order."""
    repeat: m.ArmStatus | None = None
    """The latest status again, restamped, when ``status_period_s`` passed without a change."""


@dataclass
class _Run:
    """A goal being executed."""

    plan: Plan
    accepted_s: float
    step: int = 0
    waypoint: int = -1  # index of the waypoint last sent in the current Move
    waypoint_sent_s: float = -math.inf
    close_sent_s: float | None = None
    close_gap_m: float | None = None
    """The opening when the close command went out."""


def opening_m(state: m.JointState) -> float:
    """Gap between the finger pads [m] of a joint state."""
    return finger_positions_to_opening_m(*state.finger_position_m)


class ArmExecutor:
    """The goal state machine of one robot's arm (see the module docstring)."""

    def __init__(self, robot: str, config: ArmConfig) -> None:
        self.robot = robot
        self.c = config
        self.reset()

    def reset(self) -> None:
        """Forget every goal and the held object (new episode); the first joint state after
        it tells whether the fingers hold something (a restart in the middle of a grip)."""
        self._pending: list[m.ArmGoal] = []
        self._run: _Run | None = None
        self._last: m.ArmStatus | None = None  # latest status of the latest goal
        self._last_goal: m.ArmGoal | None = None
        self._answer_repeat = False
        self._last_emit_s = -math.inf
        self.holding = False
        self._grip_bad_since: float | None = None
        self._first_state = True
        self._started_s = -math.inf

    # -- inputs ---------------------------------------------------------------------------
    def submit(self, goal: m.ArmGoal) -> None:
        """Queue a goal; it is planned at the next :meth:`update` (the latest one wins)."""
        self._pending.append(goal)

    @property
    def status(self) -> m.ArmStatus | None:
        """The latest status of the latest goal (None before the first goal)."""
        return self._last

    @property
    def busy(self) -> bool:
        """A goal is running."""
        return self._run is not None

    # -- the tick -------------------------------------------------------------------------
    def update(self, now_s: float, state: m.JointState | None) -> Output:
        """Advance at sim time ``now_s`` with the latest joint state (None: none yet)."""
        out = Output()
        if state is None:
            return out  # nothing can be planned or judged without the arm's state
        if self._first_state:  # a restarted service: a grip the gripper still has is held
            self._first_state = False
            self.holding = self._held(state)[0]
        self._monitor_grip(now_s, state, out)
        self._take_pending(now_s, state, out)
        run = self._run
        if run is not None:
            if now_s - run.accepted_s > self.c.timeout_s(run.plan.goal.name):
                self._finish(now_s, "failed", self._timeout_reason(run, state), out)
                out.arm = self._arm_cmd(now_s, state.arm_q_rad)  # stay where it is
            else:
                self._advance(now_s, state, out)
        due = now_s - self._last_emit_s >= self.c.status_period_s or self._answer_repeat
        self._answer_repeat = False
        if not out.statuses and self._last is not None and due:
            out.repeat = self._last.model_copy(update={"stamp": now_s})
            self._last_emit_s = now_s
        return out

    # -- goals ----------------------------------------------------------------------------
    def _take_pending(self, now_s: float, state: m.JointState, out: Output) -> None:
        if not self._pending or now_s - self._started_s < self.c.min_goal_interval_s - 1e-9:
            return  # a goal planned this recently: the next waits (a flood costs no more)
        pending, self._pending = self._pending, []
        fresh = [g for g in pending
                 if self._last_goal is None or not _same_goal(self._last_goal, g)]
        if len(fresh) < len(pending):
            self._answer_repeat = True  # a repeat: answered with the latest status
        # Only the latest new goal is planned: the ones before it in the same update are
        # superseded before they start (a flood of goals costs one plan per update).
        for goal in fresh[:-1]:
            if _same_goal(goal, fresh[-1]):
                continue  # the same goal twice: it runs once
            self._status(now_s, goal, "failed",
                         f"superseded by goal {fresh[-1].goal_id} ({fresh[-1].name}) before it "
                         "started", out)
        if not fresh:
            return
        goal = fresh[-1]
        self._last_goal = goal
        if self._run is not None:
            self._finish(now_s, "failed", f"preempted by goal {goal.goal_id} ({goal.name})", out)
        self._started_s = now_s
        self._start(now_s, goal, state, out)

    def _start(self, now_s: float, goal: m.ArmGoal, state: m.JointState, out: Output) -> None:
        arm = ArmState(np.asarray(state.arm_q_rad, float), self.holding)
        try:
            plan = plan_goal(self.robot, goal, arm, self.c)
        except GoalRefused as exc:
            self._status(now_s, goal, "failed", exc.reason, out)
            return
        self._run = _Run(plan, now_s)
        # Both at once: the first commands go out in this same update.
        self._status(now_s, goal, "accepted", None, out)
        self._status(now_s, goal, "moving", None, out)
        self._advance(now_s, state, out)

    def _advance(self, now_s: float, state: m.JointState, out: Output) -> None:
        """Run the plan's steps until one has to wait."""
        run = self._run
        assert run is not None
        steps = run.plan.steps
        while run.step < len(steps):
            step = steps[run.step]
            if isinstance(step, SetGripper):
                if step.opening_m > CLOSED_GAP_M + 1e-9:
                    self.holding = False  # opening lets go of whatever was held
                else:
                    run.close_sent_s, run.close_gap_m = now_s, opening_m(state)
                out.gripper = m.GripperCommand(stamp=now_s, opening_m=step.opening_m,
                                               max_force_n=step.force_n)
            elif isinstance(step, Move):
                # A finger pushed off its open target stalls: it touched something.
                if step.stop_on_stall and any(state.finger_stalled):
                    self._finish(now_s, "failed", f"missed: a finger touched something during "
                                 f"the {step.label} (stalled {_stalls(state)})", out)
                    out.arm = self._arm_cmd(now_s, state.arm_q_rad)  # stay where it is
                    return
                if not self._move(now_s, state, run, step, out):
                    return
            elif isinstance(step, WaitOpen):
                if opening_m(state) < step.opening_m - self.c.open_tolerance_m:
                    return
            elif isinstance(step, JudgeGrasp):
                assert run.close_sent_s is not None
                if now_s - run.close_sent_s < step.settle_s:
                    return
                held, why = self._held(state, run.close_gap_m)
                if not held:
                    on_something = opening_m(state) >= self.c.grasp_min_opening_m
                    if on_something and now_s - run.close_sent_s < step.settle_s + \
                            step.window_s:
                        return
                    self._finish(now_s, "failed", f"missed: {why}", out)
                    return
            run.step += 1
            run.waypoint, run.waypoint_sent_s = -1, -math.inf
        if run.plan.holding_after is not None:
            self.holding = run.plan.holding_after
            self._grip_bad_since = None
        self._finish(now_s, "done", None, out)

    def _move(self, now_s: float, state: m.JointState, run: _Run, step: Move,
              out: Output) -> bool:
        """Send the next waypoint when the current one is reached; True when the last is."""
        q = np.asarray(state.arm_q_rad, float)
        last = len(step.waypoints) - 1
        if run.waypoint >= 0:
            err = float(np.max(np.abs(q - step.waypoints[run.waypoint])))
            if run.waypoint == last:
                still = float(np.max(np.abs(state.arm_dq_radps))) <= self.c.settled_speed_radps
                return err <= self.c.goal_tolerance_rad and still
            tol = self.c.waypoint_tolerance_rad if step.tolerance_rad is None else \
                step.tolerance_rad
            if step.tolerance_rad is None and step.min_interval_s == 0.0 and \
                    _in_line(step.waypoints, run.waypoint):
                tol = max(tol, self.c.stream_lookahead_s * float(np.min(QD_MAX_RADPS)))
            if err > tol or \
                    now_s - run.waypoint_sent_s < step.min_interval_s - 1e-9:
                return False
        run.waypoint += 1
        run.waypoint_sent_s = now_s
        out.arm = self._arm_cmd(now_s, step.waypoints[run.waypoint])
        return False

    def _finish(self, now_s: float, state: str, reason: str | None, out: Output) -> None:
        run = self._run
        assert run is not None
        self._run = None
        self._status(now_s, run.plan.goal, state, reason, out)

    def _timeout_reason(self, run: _Run, state: m.JointState) -> str:
        step = run.plan.steps[min(run.step, len(run.plan.steps) - 1)]
        where = type(step).__name__
        if isinstance(step, Move) and run.waypoint >= 0:
            err = np.max(np.abs(np.asarray(state.arm_q_rad) - step.waypoints[run.waypoint]))
            where = (f"{step.label}, waypoint {run.waypoint + 1}/{len(step.waypoints)}, "
                     f"joint error {math.degrees(float(err)):.1f} deg")
        elif isinstance(step, WaitOpen):
            where = f"opening the gripper ({opening_m(state) * 1000:.1f} mm)"
        return f"timeout after {self.c.timeout_s(run.plan.goal.name):g} s ({where})"

    # -- the grip -------------------------------------------------------------------------
    def _held(self, state: m.JointState, closed_from_m: float | None = None
              ) -> tuple[bool, str]:
        """Held: both fingers stalled (closing on something), the opening at least the
        minimum and, judged after a close command that went out at the opening
        ``closed_from_m``, at least ``grasp_min_close_m`` below it (the fingers closed on
        it). Called only after a close command (a grasp, or while holding)."""
        gap = opening_m(state)
        c = self.c
        ok = all(state.finger_stalled) and gap >= c.grasp_min_opening_m
        why = (f"fingers stalled {_stalls(state)} (need both), "
               f"opening {gap * 1000:.1f} mm (need {c.grasp_min_opening_m * 1000:.1f})")
        if ok and closed_from_m is not None and gap > closed_from_m - c.grasp_min_close_m:
            ok = False
            why = (f"the fingers did not close on it: opening {gap * 1000:.1f} mm, "
                   f"{closed_from_m * 1000:.1f} mm at the close command (need "
                   f"{c.grasp_min_close_m * 1000:.1f} mm closer)")
        return ok, why

    def _still_held(self, state: m.JointState) -> tuple[bool, str]:
        """While holding (closed on the object): the fingers still stand apart by at least the
        minimum opening. The stall flags are not asked here: a finger the held object jostles
        (the base turning, the arm moving) moves for a moment and is not "stalled" then,
        though nothing slipped; an object that slips out lets the fingers close to 20 mm."""
        gap = opening_m(state)
        c = self.c
        return gap >= c.grasp_min_opening_m, (
            f"opening {gap * 1000:.1f} mm (need {c.grasp_min_opening_m * 1000:.1f}): the "
            f"fingers closed on nothing")

    def _monitor_grip(self, now_s: float, state: m.JointState, out: Output) -> None:
        if not self.holding:
            return
        held, why = self._still_held(state)
        if held:
            self._grip_bad_since = None
            return
        if self._grip_bad_since is None:
            self._grip_bad_since = now_s
        if now_s - self._grip_bad_since < self.c.lost_after_s:
            return
        self.holding = False
        self._grip_bad_since = None
        reason = f"object lost: {why}"
        if self._run is not None:
            self._finish(now_s, "failed", reason, out)
        elif self._last is not None and self._last.state == "done" and \
                self._last.name in HOLDING_GOALS:
            self._status(now_s, self._last, "failed", reason, out)

    # -- messages -------------------------------------------------------------------------
    def _arm_cmd(self, now_s: float, q) -> m.ArmCommand:
        q = np.clip(np.asarray(q, float), Q_MIN_RAD, Q_MAX_RAD)  # a measured q may overshoot
        return m.ArmCommand(stamp=now_s, q_rad=tuple(float(v) for v in q))

    def _status(self, now_s: float, goal: m.ArmGoal | m.ArmStatus, state: str,
                reason: str | None, out: Output) -> None:
        st = m.ArmStatus(stamp=now_s, goal_id=goal.goal_id, name=goal.name, state=state,
                         reason=reason)
        self._last = st
        out.statuses.append(st)
        self._last_emit_s = now_s


def _stalls(state: m.JointState) -> str:
    """'yes/no': whether the left/right finger stalled."""
    return "/".join("yes" if s else "no" for s in state.finger_stalled)


def _in_line(waypoints: tuple[tuple[float, ...], ...], k: int, cos_min: float = 0.999) -> bool:
    """Waypoint ``k`` lies on a straight stretch: the joint-space steps into it and out of it
    point the same way (the first and the last waypoint never do)."""
    if not 0 < k < len(waypoints) - 1:
        return False
    a = np.subtract(waypoints[k], waypoints[k - 1])
    b = np.subtract(waypoints[k + 1], waypoints[k])
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    return na > 0.0 and nb > 0.0 and float(a @ b) >= cos_min * na * nb


def _same_goal(a: m.ArmGoal, b: m.ArmGoal) -> bool:
    return (a.goal_id, a.name, a.target_base_m) == (b.goal_id, b.name, b.target_base_m)
