"""The leaves both robots' trees are built from: small, parametrised, ticked without Zenoh.

Each leaf reads the robot's senses and memory through its :class:`~.core.Context` and writes the
tick's command (twist, arm goal, words, errors). What a leaf measures is passed in as a
function of the context (a *feature*, see :mod:`.features`), so one leaf serves every use:
e.g. :class:`Servo` is youBot_1's approach to the cylinder, its alignment with youBot_2's code,
youBot_2's approach to the held object and its alignment with the place code.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from py_trees.common import Status

from protocol.task import PARTNER_HALF_DIAGONAL_M

from ..laws import ServoTask
from ..mapping import nearest_on_segment, plan_path
from ..senses import Twist
from .core import Condition, Context, FailureKind, Leaf


@dataclass
class Measurement:
    """One tick's errors of a :class:`Servo` feature (``None`` entries: not measured)."""

    errors: dict[str, float | None]
    stamp_s: float
    """The sim time the errors were measured at (the frame's), for the derivative."""
    ref_px: tuple[float | None, float | None] = (None, None)
    feedforward: Twist = (0.0, 0.0, 0.0)
    """A twist added to the task's (e.g. an open-loop push where a depth is missing)."""
    extra: dict[str, float | None] = field(default_factory=dict)
    """Errors reported, not servoed on."""
    orbit_x_m: float | None = None
    """The target's distance ahead of the base's rotation axis (m, base_link x), when known:
    the twist's turn is then paired with a sideways move of -omega * orbit_x_m, so the base
    turns about the target and the target keeps its bearing (in view) while the base turns;
    the turn is slowed so that move stays within ``orbit_speed_max_mps``."""


Feature = Callable[[Context], Measurement | None]
"""Measures a target in the latest sensor data; None when the target is not in view."""
TwistFilter = Callable[[Context, Twist], Twist]
"""Changes a leaf's twist before it is commanded (e.g. no driving on into a near return)."""


class ArmGoal(Leaf):
    """Send the arm goal ``goal`` (with the base_link target ``target(ctx)`` when given) and
    wait for the arm's verdict: SUCCESS when done, FAILURE (``kind``) when the arm fails it or
    when the target is not known (``no_target`` says why). Without a status of it for
    ``arm_goal_resend_s`` the goal is sent again, same id (a restarted arm never had it)."""

    def __init__(self, name: str, ctx: Context, goal: str,
                 target: Callable[[Context], np.ndarray | None] | None = None,
                 no_target: str = "its target is not known", kind: FailureKind = "arm") -> None:
        super().__init__(name, ctx)
        self.goal, self.target, self.no_target, self.kind = goal, target, no_target, kind
        self.goal_id: int | None = None
        self.sent_s = 0.0

    def initialise(self) -> None:
        self.goal_id = None
        self.feedback_message = ""

    def update(self) -> Status:
        ctx = self.ctx
        if self.goal_id is None:
            target = None
            if self.target is not None:
                target = self.target(ctx)
                if target is None:
                    self.feedback_message = self.no_target
                    return ctx.fail("unseen", self.no_target)
            self.goal_id = ctx.send_goal(self.goal, target)
            self.sent_s = ctx.now
            self.feedback_message = f"goal {self.goal_id} sent"
            return Status.RUNNING
        status_s = ctx.goal_heard_s(self.goal_id)
        heard = self.sent_s if status_s is None else max(self.sent_s, status_s)
        if ctx.now - heard > ctx.c.arm_goal_resend_s:
            ctx.resend_goal(self.goal_id)
            self.sent_s = ctx.now
        state, reason = ctx.goal_state(self.goal_id)
        if state == "done":
            return Status.SUCCESS
        if state == "failed":
            self.feedback_message = f"failed: {reason}"
            return ctx.fail(self.kind, f"arm goal {self.goal} failed: {reason}", str(reason))
        self.feedback_message = state or "sent"
        return Status.RUNNING


class Search(Leaf):
    """Turn about z until ``seen`` holds in ``frames`` ticks in a row (SUCCESS); after
    ``turns`` full turns (by odometry) without it, FAILURE ("unseen"). ``direction(ctx)``
    picks the turn's sign (+1 CCW) at the start."""

    def __init__(self, name: str, ctx: Context, seen: Callable[[Context], bool],
                 turns: float = 1.0, frames: int = 2,
                 direction: Callable[[Context], float] | None = None) -> None:
        super().__init__(name, ctx)
        self.seen, self.turns, self.frames, self.direction = seen, turns, frames, direction
        self.count = 0
        self.turned_rad = 0.0
        self._yaw: float | None = None
        self.sign = 1.0

    def initialise(self) -> None:
        self.count, self.turned_rad, self._yaw = 0, 0.0, None
        self.sign = 1.0 if self.direction is None else (
            1.0 if self.direction(self.ctx) >= 0.0 else -1.0)
        self.feedback_message = ""

    def update(self) -> Status:
        ctx = self.ctx
        self.count = self.count + 1 if self.seen(ctx) else 0
        if self.count >= self.frames:
            self.feedback_message = "seen"
            return Status.SUCCESS
        pose = ctx.s.pose_xy_yaw()
        if pose is not None:
            if self._yaw is not None:
                self.turned_rad += abs(math.remainder(pose[2] - self._yaw, 2 * math.pi))
            self._yaw = pose[2]
        if self.turned_rad >= self.turns * 2.0 * math.pi:
            self.feedback_message = f"not seen in {self.turns:g} turn(s)"
            return ctx.fail("unseen", self.feedback_message)
        self.feedback_message = f"turned {math.degrees(self.turned_rad):.0f} deg"
        ctx.drive(0.0, 0.0, self.sign * ctx.c.search_omega_radps)
        return Status.RUNNING


def orbit(twist: Twist, x_m: float, speed_max_mps: float) -> Twist:
    """``twist`` with its turn made about a point ``x_m`` ahead (base_link x): a sideways
    ``-omega * x_m`` added, the turn scaled down so that it stays within ``speed_max_mps``.
    A point at (x, 0) seen from a base moving at (v_l, v_t, omega) moves sideways at
    ``-v_t - omega * x``: the added move cancels the turn's share."""
    v_l, v_t, omega = twist
    x = max(float(x_m), 0.0)
    if omega * x > speed_max_mps:
        omega = speed_max_mps / x
    elif omega * x < -speed_max_mps:
        omega = -speed_max_mps / x
    return v_l, v_t - omega * x, omega


class Servo(Leaf):
    """The paper's visual servoing: the task's twist from ``feature``'s errors each tick (eq.
    4-5) until every error named in ``tolerances`` stays within it for ``hold_s`` (SUCCESS).
    The target unseen for ``lost_s``: FAILURE ("lost"). ``post`` filters the twist.

    With ``room_tolerances``: an error beyond its tolerance but within its room tolerance
    counts as converged once it has stopped shrinking while the servo drives (over the last
    ``stuck_s`` of measurements, the newest quarter's mean came less than ``STUCK_PROGRESS``
    of its tolerance nearer zero than the oldest quarter's): the image shows that the move
    which would reduce it does not happen (a chassis stalled against a wall it cannot sense
    there), and the servo ends at the best pose the room allows."""

    def __init__(self, name: str, ctx: Context, task: ServoTask, feature: Feature,
                 tolerances: dict[str, float], hold_s: float, lost_s: float,
                 post: TwistFilter | None = None,
                 room_tolerances: dict[str, float] | None = None, stuck_s: float = 3.0) -> None:
        super().__init__(name, ctx)
        self.task, self.feature, self.tolerances = task, feature, tolerances
        self.hold_s, self.lost_s, self.post = hold_s, lost_s, post
        self.room_tolerances, self.stuck_s = room_tolerances or {}, stuck_s
        self._history: dict[str, list[tuple[float, float]]] = {}
        self._held_since: float | None = None
        self._last_seen_s = 0.0

    def initialise(self) -> None:
        self.task.reset()
        self._held_since = None
        self._last_seen_s = self.ctx.now
        self._history = {}
        self.feedback_message = ""

    def update(self) -> Status:
        ctx = self.ctx
        meas = self.feature(ctx)
        if meas is None:
            ctx.cmd.error = {name: None for name in self.tolerances}
            self._held_since = None
            self._history = {}
            unseen = ctx.now - self._last_seen_s
            if unseen > self.lost_s:
                self.feedback_message = f"lost: not seen for {unseen:.1f} s"
                return ctx.fail("lost", f"lost the target: not seen for {unseen:.1f} s")
            self.feedback_message = "target not in view"
            return Status.RUNNING
        self._last_seen_s = ctx.now
        ctx.cmd.error = {**meas.errors, **meas.extra}
        ctx.cmd.ref_px = meas.ref_px
        stuck = [k for k in self.tolerances if self._stuck(k, meas.errors.get(k), meas.stamp_s)]
        ok = all(meas.errors.get(k) is not None and abs(meas.errors[k]) < tol
                 or k in stuck for k, tol in self.tolerances.items())
        if ok:
            self._held_since = ctx.now if self._held_since is None else self._held_since
            if ctx.now - self._held_since >= self.hold_s:
                self.feedback_message = "converged"
                return Status.SUCCESS
        else:
            self._held_since = None
        v = self.task.twist(meas.errors, meas.stamp_s)
        if meas.orbit_x_m is not None:
            v = orbit(v, meas.orbit_x_m, ctx.c.orbit_speed_max_mps)
        twist = tuple(a + b for a, b in zip(v, meas.feedforward, strict=True))
        if self.post is not None:
            twist = self.post(ctx, twist)
        ctx.drive(*twist)
        self.feedback_message = ", ".join(
            f"{k} {v:+.3g}" for k, v in meas.errors.items() if v is not None) + (
            f" ({', '.join(stuck)}: as far as the room allows)" if stuck else "")
        return Status.RUNNING

    def _stuck(self, name: str, error: float | None, stamp_s: float) -> bool:
        """Whether ``name``'s error, beyond its tolerance and within its room tolerance, has
        stopped shrinking (see the class docstring)."""
        room = self.room_tolerances.get(name)
        if room is None or error is None or not self.tolerances[name] <= abs(error) < room:
            self._history.pop(name, None)
            return False
        hist = self._history.setdefault(name, [])
        if not hist or stamp_s > hist[-1][0]:
            hist.append((stamp_s, abs(error)))
        while len(hist) > 1 and hist[1][0] <= stamp_s - self.stuck_s:
            hist.pop(0)
        if stamp_s - hist[0][0] < self.stuck_s or len(hist) < 4:
            return False
        quarter = len(hist) // 4  # the oldest and newest quarters' means: noise averages out
        progress = (sum(e for _, e in hist[:quarter]) - sum(e for _, e in hist[-quarter:])) \
            / quarter
        return progress < STUCK_PROGRESS * self.tolerances[name]


STUCK_PROGRESS = 0.25
"""A servo error that came less than this share of its tolerance nearer zero over
``stuck_s`` has stopped shrinking (:class:`Servo`)."""


class DriveByOdometry(Leaf):
    """Drive at ``velocity`` (v_l, v_t m/s, base_link) until odometry shows ``distance_m``
    moved (SUCCESS), or ``until(ctx)`` holds (SUCCESS); with ``fail_at_distance``, reaching
    the distance fails instead (kind "lost", that text). ``post`` filters the twist;
    ``stop_when`` ends it early (SUCCESS, as far as it got) when it returns a reason."""

    def __init__(self, name: str, ctx: Context, distance_m: float,
                 velocity: tuple[float, float] | Callable[[Context], tuple[float, float]],
                 until: Callable[[Context], bool] | None = None,
                 fail_at_distance: str | None = None, post: TwistFilter | None = None,
                 stop_when: Callable[[Context], str | None] | None = None) -> None:
        super().__init__(name, ctx)
        self.distance_m, self.velocity, self.until = distance_m, velocity, until
        self.fail_at_distance, self.post, self.stop_when = fail_at_distance, post, stop_when
        self._start: np.ndarray | None = None
        self._v: tuple[float, float] = (0.0, 0.0)

    def initialise(self) -> None:
        pose = self.ctx.s.pose_xy_yaw()
        self._start = None if pose is None else np.array(pose[:2])
        self._v = self.velocity(self.ctx) if callable(self.velocity) else self.velocity
        self.feedback_message = ""

    def moved_m(self) -> float:
        pose = self.ctx.s.pose_xy_yaw()
        if pose is None:
            return 0.0
        if self._start is None:
            self._start = np.array(pose[:2])
        return float(np.hypot(pose[0] - self._start[0], pose[1] - self._start[1]))

    def update(self) -> Status:
        ctx = self.ctx
        if self.until is not None and self.until(ctx):
            self.feedback_message = "there"
            return Status.SUCCESS
        moved = self.moved_m()
        if moved >= self.distance_m:
            if self.fail_at_distance is not None:
                self.feedback_message = self.fail_at_distance
                return ctx.fail("lost", self.fail_at_distance)
            self.feedback_message = f"{moved:.2f} m moved"
            return Status.SUCCESS
        why = self.stop_when(ctx) if self.stop_when is not None else None
        if why is not None:
            self.feedback_message = f"stopped after {moved:.2f} m: {why}"
            return Status.SUCCESS
        twist = (self._v[0], self._v[1], 0.0)
        if self.post is not None:
            twist = self.post(ctx, twist)
        ctx.drive(*twist)
        self.feedback_message = f"{moved:.2f} of {self.distance_m:.2f} m"
        return Status.RUNNING


class DriveToPoint(Leaf):
    """Go to ``goal(ctx)`` (x, y in the odometry frame, m; re-read every tick, so a moving
    estimate is followed): turn on the spot towards it until heading within
    ``heading_tol_rad``, then drive ahead (at ``speed_mps``, else ``travel_speed_mps``, at most
    the distance left per second), steering on, while ``way_free(ctx, distance)`` says
    the way is free; SUCCESS within ``tol_m`` of it, or with the way blocked within
    ``NEAR_ENOUGH_M`` of it. FAILURE ("unseen") without a goal, ("blocked") when the way stays
    blocked for ``blocked_s``; SUCCESS early once ``until`` holds. With ``plan``, it heads
    for the next waypoint of a path planned on youBot_1's occupancy grid
    (:func:`..mapping.plan_path`: round what the laser has shown and the circle
    ``avoid(ctx)``, keeping ``plan_clearance_m``) while the goal is farther than
    ``STRAIGHT_NEAR_M``, planned anew every ``replan_s``; when
    a new plan finds no path, the last path found is followed on for up to ``PATH_KEPT_S``
    (a goal estimate wobbling at a wall's clearance must not switch the drive between the path
    and the straight line every replan).
    Without a grid or a path (or without ``plan``), the path is the straight line, or, when
    it passes within the circle ``avoid(ctx)`` ((centre in the odometry frame, radius m):
    something to go round), round the ``DETOUR_MARGIN`` wider circle first, re-aimed every
    tick on the side chosen the first time (:func:`detour`): chosen anew every tick, the side
    flipped as the base crossed the line to the centre, and the base turned back and forth
    beside the circle. FAILURE ("blocked") too when the base has neither come ``PROGRESS_M``
    nearer the goal nor moved that far for ``STUCK_S`` (stuck: turning back and forth on the
    spot, or held back by a guard): the recovery
    that follows looks from elsewhere and comes back, where the drive alone would wait for
    its phase's timeout."""

    def __init__(self, name: str, ctx: Context,
                 goal: Callable[[Context], np.ndarray | None], tol_m: float,
                 way_free: Callable[[Context, float], bool], blocked_s: float = 3.0,
                 speed_mps: float | None = None,
                 until: Callable[[Context], bool] | None = None,
                 avoid: Callable[[Context], tuple[np.ndarray, float] | None] | None = None,
                 plan: bool = False) -> None:
        super().__init__(name, ctx)
        self.goal, self.tol_m, self.way_free = goal, tol_m, way_free
        self.blocked_s, self.speed_mps = blocked_s, speed_mps
        self.until, self.avoid, self.plan = until, avoid, plan
        self._blocked_since: float | None = None
        self.path: list[np.ndarray] | None = None
        """The latest planned path (odometry frame), start first; None without one."""
        self._planned_s = -math.inf
        self._path_found_s = -math.inf
        self._detour_side: float | None = None
        self._progress: tuple[float, np.ndarray, float] | None = None
        """The goal's distance (m) and the base's position (odometry frame) at the latest
        progress, and when it came (sim s)."""

    def initialise(self) -> None:
        self._blocked_since = None
        self.path, self._planned_s, self._path_found_s = None, -math.inf, -math.inf
        self._detour_side = None
        self._progress = None
        self.feedback_message = ""

    def _stuck(self, goal_m: float) -> bool:
        """Whether the base has neither come ``PROGRESS_M`` nearer the goal nor moved that far
        for ``STUCK_S`` (going round something, the goal's distance grows for a while)."""
        now, pose = self.ctx.now, self.ctx.s.pose_xy_yaw()
        here = np.zeros(2) if pose is None else np.array(pose[:2])
        p = self._progress
        if p is None or goal_m < p[0] - PROGRESS_M or float(np.linalg.norm(here - p[1])) > \
                PROGRESS_M:
            self._progress = (goal_m, here, now)
            return False
        return now - p[2] > STUCK_S

    def _waypoint(self, goal: np.ndarray, circle: tuple[np.ndarray, float] | None
                  ) -> np.ndarray | None:
        """The next waypoint (odometry frame) of a path to ``goal`` on the occupancy grid,
        planned anew every ``replan_s``; None without a grid, a pose or a path."""
        ctx, c = self.ctx, self.ctx.c
        grid, pose = ctx.mem.grid, ctx.s.pose_xy_yaw()
        if grid is None or pose is None:
            return None
        here = np.array(pose[:2])
        if ctx.now - self._planned_s >= c.replan_s:
            extra = None if circle is None else grid.mark_disc(
                circle[0], max(0.0, circle[1] - c.plan_clearance_m))
            path = plan_path(grid, here, np.asarray(goal, float), c.plan_clearance_m, extra,
                             goal_clearance_m=GOAL_CLEARANCE_M)
            if path is not None or self.path is None or ctx.now - self._path_found_s > \
                    PATH_KEPT_S:
                self.path = path
            if path is not None:
                self._path_found_s = ctx.now
            self._planned_s = ctx.now
        if not self.path:
            return None
        return pursuit_point(self.path, here, PURSUIT_LOOKAHEAD_M)

    def update(self) -> Status:
        ctx, c = self.ctx, self.ctx.c
        if self.until is not None and self.until(ctx):
            self.feedback_message = "found on the way"
            return Status.SUCCESS
        goal = self.goal(ctx)
        rel = None if goal is None else ctx.s.to_base(goal)
        if rel is None:
            self.feedback_message = "no goal"
            return ctx.fail("unseen", "no goal to drive to")
        dist = goal_m = float(np.hypot(*rel))
        if dist < self.tol_m:
            self.feedback_message = "there"
            return Status.SUCCESS
        if self._stuck(goal_m):
            return ctx.fail("blocked", f"stuck: {goal_m:.2f} m from the goal, neither nearer "
                                       f"nor {PROGRESS_M:g} m on for {STUCK_S:g} s")
        speed = self.speed_mps or max(c.back_off_speed_mps,
                                        min(c.travel_speed_mps, dist - self.tol_m))
        circle = self.avoid(ctx) if self.avoid is not None else None
        via = self._waypoint(goal, circle) if self.plan and dist > STRAIGHT_NEAR_M else None
        if via is not None:
            rel = ctx.s.to_base(via)
            dist = float(np.hypot(*rel))
        elif circle is not None:
            centre = ctx.s.to_base(circle[0])
            via = detour(np.zeros(2), rel, centre, circle[1], self._detour_side, DETOUR_MARGIN)
            if via is not None:
                rel = via
                dist = float(np.hypot(*rel))
                turn = float(centre[0] * via[1] - centre[1] * via[0])
                if self._detour_side is None and abs(turn) > 1e-9:
                    self._detour_side = math.copysign(1.0, turn)
        bearing = math.atan2(rel[1], rel[0])
        omega = turn_rate(ctx, bearing)
        self.feedback_message = f"{dist:.2f} m to go, bearing {math.degrees(bearing):+.0f} deg" + (
            f" (path of {len(self.path)} points)" if via is not None and self.path else "")
        if abs(bearing) > c.heading_tol_rad:
            ctx.drive(0.0, 0.0, omega)
            return Status.RUNNING
        if not self.way_free(ctx, dist):
            if goal_m < NEAR_ENOUGH_M:
                self.feedback_message = f"as near as the way lets it: {goal_m:.2f} m"
                return Status.SUCCESS
            self._blocked_since = ctx.now if self._blocked_since is None else \
                self._blocked_since
            if ctx.now - self._blocked_since > self.blocked_s:
                return ctx.fail("blocked", f"the way is blocked {dist:.2f} m from the goal")
            ctx.drive(0.0, 0.0, 0.0)
            return Status.RUNNING
        self._blocked_since = None
        ctx.drive(speed, 0.0, omega)
        return Status.RUNNING


STRAIGHT_NEAR_M = 0.4
"""A goal this near is driven to in a straight line, not along a plan: near a wall, inside the
clearance, the planned way swung from one side to the other every replan, and the base turned
back and forth on the spot 0.1-0.25 m from its goal until the phase timed out."""
PROGRESS_M = 0.05
"""How much nearer a drive's goal must come, or how far the base must move, ..."""
STUCK_S = 12.0
"""... in this long (sim s), or the drive is stuck (turning half round on the spot takes 7 s
at ``search_omega_radps``)."""
NEAR_ENOUGH_M = 0.3
"""The way blocked this near the goal: the drive is there, as near as the way lets it (what
follows, an alignment or a look, closes the rest)."""
GOAL_CLEARANCE_M = PARTNER_HALF_DIAGONAL_M
"""A drive's goal nearer than ``plan_clearance_m`` to what the laser has shown is still planned
for while a youBot's base fits there (half its diagonal from it)."""
PATH_KEPT_S = 3.0
"""How long a drive follows its last path on while new plans find none (sim s)."""
PURSUIT_LOOKAHEAD_M = 0.3
"""A planned path is followed towards the point this far along it beyond the robot's nearest
point on it (pure pursuit): a corner is cut by less than a tenth of a metre."""


def pursuit_point(path: list[np.ndarray], here: np.ndarray, lookahead_m: float) -> np.ndarray:
    """The point ``lookahead_m`` along the polyline ``path`` beyond the point of it nearest
    ``here`` (the path's end at most)."""
    pts = [np.asarray(p, float) for p in path]
    if len(pts) == 1:
        return pts[0]
    best = (math.inf, 0, 0.0)
    for i in range(len(pts) - 1):
        a, d = pts[i], pts[i + 1] - pts[i]
        n2 = float(d @ d)
        t = 0.0 if n2 < 1e-12 else min(1.0, max(0.0, float((here - a) @ d) / n2))
        dist = float(np.linalg.norm(a + t * d - here))
        if dist < best[0]:
            best = (dist, i, t)
    _, i, t = best
    point, left = pts[i] + t * (pts[i + 1] - pts[i]), lookahead_m
    for j in range(i, len(pts) - 1):
        seg = float(np.linalg.norm(pts[j + 1] - point))
        if seg >= left:
            return point + left * (pts[j + 1] - point) / seg
        left -= seg
        point = pts[j + 1]
    return pts[-1]


DETOUR_MARGIN = 1.1
"""DriveToPoint goes round the circle to avoid along one this much wider (:func:`detour`):
the base re-aims every tick and drifts a little inside the circle it steers along."""


def detour(start: np.ndarray, goal: np.ndarray, centre: np.ndarray, radius_m: float,
           side: float | None = None, margin: float = 1.0) -> np.ndarray | None:
    """A point to head for first when the segment start-goal passes within ``radius_m`` of
    ``centre`` (all 2-D, one frame): the way goes round the circle ``margin`` x ``radius_m``
    wide, left of the line to the centre for ``side`` > 0, right of it for < 0; without
    ``side``, on the side of the segment's nearest point (the left of the way when it runs
    through the centre). From outside that wider circle it is the circle's tangent point seen
    from ``start``; on or inside it, the point ``DETOUR_STEP_M`` away along the circle
    (square to the line to the centre), turned outwards in proportion to how far inside the
    wider circle ``start`` is, straight out from within ``radius_m``. The heading it gives is
    continuous as ``start`` crosses the wider circle (a jump there, from the tangent to
    straight out, would turn the base back and forth on its edge). None when the segment is
    clear or the goal itself lies inside the circle."""
    if float(np.linalg.norm(goal - centre)) < radius_m:
        return None
    d = goal - start
    length2 = float(d @ d)
    off = nearest_on_segment(start, goal, centre) - centre
    if float(np.linalg.norm(off)) >= radius_m:
        return None
    v = centre - start
    dist = float(np.linalg.norm(v))
    if dist < 1e-6:
        out = np.array([-d[1], d[0]]) / max(math.sqrt(length2), 1e-9)
        return start + DETOUR_STEP_M * out
    u = v / dist
    if side is None:
        side = float(u[0] * off[1] - u[1] * off[0])
        if abs(float(np.linalg.norm(off))) < 1e-3 or abs(side) < 1e-9:
            side = 1.0  # through the centre: pass on the left of the way
    sign = 1.0 if side > 0 else -1.0
    aim_m = max(margin, 1.0) * radius_m
    if dist > aim_m:
        alpha = math.asin(aim_m / dist) * sign
        ca, sa = math.cos(alpha), math.sin(alpha)
        direction = np.array([ca * u[0] - sa * u[1], sa * u[0] + ca * u[1]])
        return start + math.sqrt(dist * dist - aim_m * aim_m) * direction
    along = sign * np.array([-u[1], u[0]])  # the tangent's direction on the circle
    depth = 1.0 if aim_m <= radius_m else min(1.0, (aim_m - dist) / (aim_m - radius_m))
    beta = depth * math.pi / 2.0
    return start + DETOUR_STEP_M * (math.cos(beta) * along - math.sin(beta) * u)


DETOUR_STEP_M = 0.3
"""On or inside the circle a detour goes round, the point it heads for lies this far away."""


def turn_rate(ctx: Context, bearing_rad: float) -> float:
    """The yaw rate (rad/s) that turns towards ``bearing_rad`` (CCW from ahead): proportional,
    within the search turn rate."""
    c = ctx.c
    return max(-c.search_omega_radps, min(c.search_omega_radps,
                                          c.heading_gain_per_s * bearing_rad))


class TurnTo(Leaf):
    """Turn on the spot to the odometry-frame heading ``heading(ctx)`` (rad), SUCCESS within
    ``tol_rad``; FAILURE ("unseen") without one."""

    def __init__(self, name: str, ctx: Context, heading: Callable[[Context], float | None],
                 tol_rad: float) -> None:
        super().__init__(name, ctx)
        self.heading, self.tol_rad = heading, tol_rad

    def update(self) -> Status:
        ctx = self.ctx
        want, pose = self.heading(ctx), ctx.s.pose_xy_yaw()
        if want is None or pose is None:
            return ctx.fail("unseen", "no heading to turn to")
        err = math.remainder(want - pose[2], 2 * math.pi)
        if abs(err) < self.tol_rad:
            return Status.SUCCESS
        self.feedback_message = f"{math.degrees(err):+.0f} deg to turn"
        ctx.drive(0.0, 0.0, turn_rate(ctx, err))
        return Status.RUNNING


class WaitForWord(Leaf):
    """Stand still until the partner's ``word`` has been heard (SUCCESS)."""

    def __init__(self, name: str, ctx: Context, word: str) -> None:
        super().__init__(name, ctx)
        self.word = word

    def update(self) -> Status:
        if self.word in self.ctx.s.words:
            self.feedback_message = f"heard {self.word!r}"
            return Status.SUCCESS
        self.feedback_message = f"waiting for {self.word!r}"
        return Status.RUNNING


class SayWord(Leaf):
    """Say ``word`` to the partner, once (SUCCESS at once; the link delivers it). A word
    already said (a restarted servo resuming) is not said again."""

    def __init__(self, name: str, ctx: Context, word: str) -> None:
        super().__init__(name, ctx)
        self.word = word
        self.said = False

    def update(self) -> Status:
        if not self.said:
            self.ctx.say(self.word)
            self.said = True
        self.feedback_message = f"said {self.word!r}"
        return Status.SUCCESS


class HeldFor(Leaf):
    """Stand still until ``condition(ctx)`` has held for ``hold_s`` (SUCCESS); a break of at
    most ``break_s`` (a sensor flag flickering for a tick) does not restart the count."""

    def __init__(self, name: str, ctx: Context, condition: Callable[[Context], bool],
                 hold_s: float, break_s: float = 0.0) -> None:
        super().__init__(name, ctx)
        self.condition, self.hold_s, self.break_s = condition, hold_s, break_s
        self._since: float | None = None
        self._last_true_s: float | None = None

    def initialise(self) -> None:
        self._since = self._last_true_s = None

    def update(self) -> Status:
        ctx = self.ctx
        if not self.condition(ctx):
            if self._last_true_s is None or ctx.now - self._last_true_s > self.break_s:
                self._since = None
                self.feedback_message = "not yet"
            return Status.RUNNING
        self._last_true_s = ctx.now
        self._since = ctx.now if self._since is None else self._since
        held = ctx.now - self._since
        self.feedback_message = f"held {held:.1f} s"
        return Status.SUCCESS if held >= self.hold_s else Status.RUNNING


class WaitUntil(Leaf):
    """Stand still until ``condition(ctx)`` holds (SUCCESS); after ``timeout_s`` without it,
    FAILURE ("unseen", ``text``): a glance."""

    def __init__(self, name: str, ctx: Context, condition: Callable[[Context], bool],
                 timeout_s: float, text: str) -> None:
        super().__init__(name, ctx)
        self.condition, self.timeout_s, self.text = condition, timeout_s, text
        self._since = 0.0

    def initialise(self) -> None:
        self._since = self.ctx.now

    def update(self) -> Status:
        ctx = self.ctx
        if self.condition(ctx):
            self.feedback_message = "there"
            return Status.SUCCESS
        waited = ctx.now - self._since
        if waited >= self.timeout_s:
            self.feedback_message = self.text
            return ctx.fail("unseen", self.text)
        self.feedback_message = f"{waited:.1f} of {self.timeout_s:g} s"
        return Status.RUNNING


class Fail(Leaf):
    """Fail at once with the kind and reason given (to loop a :class:`~.core.Recover`)."""

    def __init__(self, name: str, ctx: Context, kind: FailureKind, text: str) -> None:
        super().__init__(name, ctx)
        self.kind, self.text = kind, text

    def update(self) -> Status:
        return self.ctx.fail(self.kind, self.text)


class Do(Leaf):
    """Run ``action(ctx)`` once and succeed (remembering a measurement, say)."""

    def __init__(self, name: str, ctx: Context, action: Callable[[Context], None]) -> None:
        super().__init__(name, ctx)
        self.action = action

    def update(self) -> Status:
        self.action(self.ctx)
        return Status.SUCCESS


# -- conditions -------------------------------------------------------------------------------
class Holding(Condition):
    """The arm still holds the object: it has not failed the latest goal (the arm fails the
    goal it works on, or the latest one, when the grip goes)."""

    kind: FailureKind = "dropped"

    def check(self) -> str | None:
        st = self.ctx.goal_status(self.ctx.mem.last_goal_id)
        if st is not None and st.state == "failed":
            return f"arm: {st.reason}"
        return None


class ArmPoseIs(Condition):
    """The arm's latest goal was ``pose``."""

    def __init__(self, name: str, ctx: Context, pose: str) -> None:
        super().__init__(name, ctx)
        self.pose = pose

    def check(self) -> str | None:
        p = self.ctx.mem.arm_pose
        return None if p == self.pose else f"the arm is in {p!r}, not {self.pose!r}"


class Known(Condition):
    """``value(ctx)`` is known (not None): a remembered landmark, say."""

    def __init__(self, name: str, ctx: Context, value: Callable[[Context], object]) -> None:
        super().__init__(name, ctx)
        self.value = value

    def check(self) -> str | None:
        return None if self.value(self.ctx) is not None else "not known"


__all__ = ["ArmGoal", "ArmPoseIs", "Do", "DriveByOdometry", "DriveToPoint", "Fail", "Feature",
           "HeldFor", "Holding", "Known", "Measurement", "Search", "SayWord", "Servo",
           "TurnTo", "TwistFilter", "WaitForWord", "WaitUntil", "detour", "pursuit_point",
           "turn_rate"]
