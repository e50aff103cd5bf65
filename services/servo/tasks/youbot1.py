"""youBot_1's task as a behaviour tree: align to the wall, look round once for youBot_2 (the
camera looking up: its codes are above the search pose's view), find the cylinder, approach it
by visual servoing, grasp it, go to youBot_2's code (found again if the survey did not show
it), align with it, say "view", wait for "grasped", open, say "left", back off, stow and clear
the way.

:func:`build` returns the tree; :func:`observe` is what youBot_1 remembers from every frame
(youBot_2's front from any of its four codes, the set-down spot from the place code).
"""

from __future__ import annotations

import logging
import math

import numpy as np
import py_trees
from py_trees.common import Status

from protocol.robot.sensors import PARTNER_CODE_TEXTS, T_PEDESTAL_QR_BOARDS
from protocol.task import PARTNER_FOOTPRINT_M, WORKPIECE_LENGTH_M, WORKPIECE_RADIUS_M

from ..laws import Feature, ServoTask
from ..mapping import (
    OccupancyGrid,
    match_scan,
    nearest_on_segment,
    plan_path,
    vantage_point,
)
from ..senses import FRONT_X_M, LASER_SELF_M, LASER_XY_M
from . import features as f
from .core import Context, Leaf, Phase, Recover, guarded
from .guards import SweepClear, back_guard, bump_guard
from .leaves import (
    ArmGoal,
    ArmPoseIs,
    Do,
    DriveByOdometry,
    DriveToPoint,
    Fail,
    Holding,
    Known,
    SayWord,
    Search,
    Servo,
    TurnTo,
    WaitForWord,
    WaitUntil,
    turn_rate,
)

log = logging.getLogger(__name__)
Seq = py_trees.composites.Sequence
Sel = py_trees.composites.Selector


class AlignWall(Leaf):
    """The paper's first step: v_a = PD(e_d) with e_d the depth difference of two points on
    the wall (right - left), until |e_d| < ``align_tol_m`` for ``hold_s``. With no wall
    within the depth range, turn until one is; with one point valid and nearer than
    ``wall_near_m`` (the other closer than the depth minimum), that wall is too near: turn
    ``wall_turn_away_rad`` away before trying again."""

    def __init__(self, name: str, ctx: Context) -> None:
        super().__init__(name, ctx)
        c = ctx.c
        self.task = ServoTask(Feature("e_d_m", "omega", c.gains_d))
        self._turn_from: float | None = None
        self._held_since: float | None = None

    def initialise(self) -> None:
        self.task.reset()
        self._turn_from = self._held_since = None

    def update(self) -> Status:
        ctx, c, s = self.ctx, self.ctx.c, self.ctx.s
        valid = [d for d in s.wall_depth or () if d is not None]
        pose = s.pose_xy_yaw()
        if self._turn_from is None and len(valid) == 1 and valid[0] < c.wall_near_m \
                and pose is not None:
            self._turn_from = pose[2]
        if self._turn_from is not None and pose is not None:
            turned = abs(math.remainder(pose[2] - self._turn_from, 2 * math.pi))
            if turned < c.wall_turn_away_rad:
                self.feedback_message = "turning away from a wall too near"
                ctx.cmd.error = {"e_d_m": None}
                ctx.drive(0.0, 0.0, c.search_omega_radps)
                return Status.RUNNING
            self._turn_from = None
        if len(valid) < 2:
            self.feedback_message = "no wall in range: turning"
            ctx.cmd.error = {"e_d_m": None}
            ctx.drive(0.0, 0.0, c.search_omega_radps)
            return Status.RUNNING
        left, right = s.wall_depth
        e_d = right - left
        ctx.cmd.error = {"e_d_m": e_d}
        self.feedback_message = f"e_d_m {e_d:+.3f}"
        if abs(e_d) < c.align_tol_m:
            self._held_since = ctx.now if self._held_since is None else self._held_since
            if ctx.now - self._held_since >= c.hold_s:
                return Status.SUCCESS
        else:
            self._held_since = None
        ctx.drive(*self.task.twist({"e_d_m": e_d}, s.wall_depth_stamp))
        return Status.RUNNING


class ClearPlace(Leaf):
    """youBot_1, done: it moves sideways (youBot_2 is in front of it; the laser covers both
    sides), so that youBot_2 finds the way to the place free: ``clear_side_m`` at least, to
    the side that takes it further from the set-down spot if it saw the spot on the way (and
    on until it is ``clear_place_m`` from it), else to the freer side. It stops early where
    the laser shows less than ``explore_free_m`` free on that side."""

    def __init__(self, name: str, ctx: Context) -> None:
        super().__init__(name, ctx)
        self.side = 0.0
        self._start: np.ndarray | None = None

    def initialise(self) -> None:
        self.side, self._start = 0.0, None

    def update(self) -> Status:
        ctx, c, s = self.ctx, self.ctx.c, self.ctx.s
        pose = s.pose_xy_yaw()
        if pose is None:
            return Status.SUCCESS
        here = np.array(pose[:2])
        spot = ctx.mem.place_spot_odom
        if self._start is None:  # choose the side, once
            if spot is not None:
                left = np.array([-math.sin(pose[2]), math.cos(pose[2])])
                self.side = 1.0 if float(left @ (here - spot)) >= 0.0 else -1.0
            else:
                free_l = s.laser_ahead_m(math.pi / 2) or 0.0
                free_r = s.laser_ahead_m(-math.pi / 2) or 0.0
                self.side = 1.0 if free_l >= free_r else -1.0
            self._start = here
        moved = float(np.linalg.norm(here - self._start))
        far = moved >= c.clear_side_m and (
            spot is None or float(np.linalg.norm(here - spot)) >= c.clear_place_m)
        free = s.laser_ahead_m(self.side * math.pi / 2)
        if far or free is None or free < c.explore_free_m:
            self.feedback_message = f"{moved:.2f} m aside"
            return Status.SUCCESS  # clear, or blocked: as far as it goes
        self.feedback_message = f"{moved:.2f} m aside, going on"
        ctx.drive(0.0, self.side * c.back_off_speed_mps, 0.0)
        return Status.RUNNING


class StepToFreeSpace(Leaf):
    """youBot_1's move to a new vantage point after a fruitless turn: towards the laser's
    freest direction within its field of view (the largest nearest-return range within +-15
    deg, favouring the way it
    stepped last so that it does not shuttle), turning first, then ``explore_step_m`` ahead
    while the laser shows ``explore_free_m`` free (SUCCESS as far as it got)."""

    def __init__(self, name: str, ctx: Context) -> None:
        super().__init__(name, ctx)
        self.heading: float | None = None
        self.last_heading: float | None = None
        self._start: np.ndarray | None = None

    def initialise(self) -> None:
        self.heading, self._start = None, None
        pose = self.ctx.s.pose_xy_yaw()
        if pose is None or self.ctx.s.laser is None:
            return
        best, best_score = None, -math.inf
        scan = self.ctx.s.laser
        lo = scan.angle_min_rad + math.radians(15.0)
        hi = scan.angle_min_rad + (len(scan.ranges_m) - 1) * scan.angle_increment_rad \
            - math.radians(15.0)
        for bearing in np.arange(lo, hi + 1e-9, math.radians(15.0)):  # what the laser sees
            free = self.ctx.s.laser_ahead_m(float(bearing)) or 0.0
            heading = pose[2] + float(bearing)
            score = min(free, 3.0)
            if self.last_heading is not None:
                score += 0.5 * math.cos(heading - self.last_heading)
            if score > best_score:
                best, best_score = heading, score
        self.heading = self.last_heading = best

    def update(self) -> Status:
        ctx, c, s = self.ctx, self.ctx.c, self.ctx.s
        pose = s.pose_xy_yaw()
        if self.heading is None or pose is None:
            return Status.SUCCESS
        err = math.remainder(self.heading - pose[2], 2 * math.pi)
        if self._start is None:
            if abs(err) > c.heading_tol_rad:
                self.feedback_message = f"turning to the freest way ({math.degrees(err):+.0f} deg)"
                ctx.drive(0.0, 0.0, turn_rate(ctx, err))
                return Status.RUNNING
            self._start = np.array(pose[:2])
        moved = float(np.hypot(pose[0] - self._start[0], pose[1] - self._start[1]))
        if moved >= c.explore_step_m or not _way_free(ctx, c.explore_free_m):
            self.feedback_message = f"{moved:.2f} m stepped"
            return Status.SUCCESS
        self.feedback_message = f"{moved:.2f} m towards free space"
        ctx.drive(c.back_off_speed_mps, 0.0, turn_rate(ctx, err))
        return Status.RUNNING


def laser_objects(ctx: Context) -> list[np.ndarray]:
    """Things the laser sees that could be youBot_2 (base_link, m), nearest first: runs of
    returns without a jump over 0.15 m, 0.25-0.9 m end to end (a chassis seen from any
    side; walls and the room's corners are longer), standing out (both neighbouring runs
    farther), their centre pushed back by a quarter of their span (the far side of a box)."""
    r, ang, pts = ctx.s.laser_returns()
    if len(r) < 3:
        return []
    order = np.argsort(ang)
    r, ang, pts = r[order], ang[order], pts[order]
    inc = ctx.s.laser.angle_increment_rad
    jump = (np.linalg.norm(np.diff(pts, axis=0), axis=1) > 0.15) | (np.diff(ang) > 3.0 * inc)
    breaks = [0, *(np.flatnonzero(jump) + 1).tolist(), len(r)]
    runs = [(breaks[k], breaks[k + 1]) for k in range(len(breaks) - 1)]
    out: list[tuple[float, np.ndarray]] = []
    for k, (a, b) in enumerate(runs):
        span = float(np.linalg.norm(pts[b - 1] - pts[a]))
        if not 0.25 <= span <= 0.9 or b - a < 3:
            continue
        near = float(r[a:b].min())
        neighbours = [runs[j] for j in (k - 1, k + 1) if 0 <= j < len(runs)]
        if any(float(r[x:y].min()) < near + 0.3 for x, y in neighbours):
            continue  # part of something wider (a wall behind, a box beside)
        centre = pts[a:b].mean(axis=0)
        centre = centre + 0.25 * span * centre / max(float(np.linalg.norm(centre)), 1e-6)
        out.append((float(np.linalg.norm(centre)), centre))
    return [c for _, c in sorted(out, key=lambda t: t[0])]


REMEMBERED_OBJECTS = 30
"""How many partner-sized laser objects youBot_1 keeps (the latest)."""
SAME_OBJECT_M = 0.5
"""Two sightings this close (odometry frame) are one object."""


def remember_sighting(kept: list[np.ndarray], xy: np.ndarray, same_m: float
                      ) -> list[np.ndarray]:
    """``kept`` (odometry points, the latest first) with the sighting ``xy`` first, a kept one
    within ``same_m`` of it dropped (the same thing seen again)."""
    return [xy, *(o for o in kept if float(np.linalg.norm(o - xy)) > same_m)]


def pick_nearest_new(ctx: Context, kept: list[np.ndarray], looked_at: list[np.ndarray],
                     looked_m: float) -> np.ndarray | None:
    """The point of ``kept`` nearest the robot that is farther than ``looked_m`` from every
    point of ``looked_at`` (then added to it); None without one, or without a pose."""
    pose = ctx.s.pose_xy_yaw()
    if pose is None:
        return None
    here = np.array(pose[:2])
    for xy in sorted(kept, key=lambda o: float(np.linalg.norm(o - here))):
        if all(float(np.linalg.norm(xy - seen)) > looked_m for seen in looked_at):
            looked_at.append(xy)
            return xy
    return None


LOOKED_AT_OBJECT_M = 0.6
"""A partner-sized laser object this near one looked at from afar has been looked at."""


def remember_laser_objects(ctx: Context) -> None:
    """Keep this scan's partner-sized things (odometry frame), a sighting near a kept one
    replacing it, the latest first."""
    if ctx.s.laser is None or ctx.s.odom is None:
        return
    mem = ctx.mem
    for centre in laser_objects(ctx):
        mem.laser_objects_odom = remember_sighting(mem.laser_objects_odom, ctx.s.to_odom(centre),
                                                   SAME_OBJECT_M)
    del mem.laser_objects_odom[REMEMBERED_OBJECTS:]


def _pick_candidate(ctx: Context) -> bool:
    """The nearest partner-sized laser object remembered (from every scan so far, also the
    ones behind it now) and not looked at yet, as ``mem.candidate_odom``; False without
    one. (:func:`observe` keeps the objects, every tick before the tree.)"""
    mem = ctx.mem
    mem.candidate_odom = pick_nearest_new(ctx, mem.laser_objects_odom, mem.looked_at_odom,
                                          LOOKED_AT_OBJECT_M)
    return mem.candidate_odom is not None


def _standoff(ctx: Context) -> np.ndarray | None:
    """Where to look at the candidate from: ``partner_look_m`` from it, on the robot's side."""
    cand, pose = ctx.mem.candidate_odom, ctx.s.pose_xy_yaw()
    if cand is None or pose is None:
        return None
    away = np.array(pose[:2]) - cand
    n = float(np.linalg.norm(away))
    away = away / n if n > 1e-6 else np.array([math.cos(pose[2] + math.pi),
                                               math.sin(pose[2] + math.pi)])
    return cand + ctx.c.partner_look_m * away


def _facing_code(ctx: Context) -> float | None:
    """The heading (odometry frame) that points youBot_1 from where it stands at the centre of
    the code of youBot_2 it hands over at (by youBot_2's latest pose)."""
    mem, pose = ctx.mem, ctx.s.pose_xy_yaw()
    if mem.partner_centre_odom is None or mem.partner_yaw_odom is None or pose is None:
        return mem.partner_front_heading_rad
    code = code_centre(mem.partner_centre_odom, mem.partner_yaw_odom, mem.partner_side or "front")
    return math.atan2(code[1] - pose[1], code[0] - pose[0])


def _heading_to(ctx: Context, xy_odom: np.ndarray | None) -> float | None:
    """The odometry-frame heading from where youBot_1 stands to ``xy_odom`` (None unknown)."""
    pose = ctx.s.pose_xy_yaw()
    if xy_odom is None or pose is None:
        return None
    return math.atan2(float(xy_odom[1] - pose[1]), float(xy_odom[0] - pose[0]))


def _facing_candidate(ctx: Context) -> float | None:
    return _heading_to(ctx, ctx.mem.candidate_odom)


def _rot(v: np.ndarray, angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


_SIDE_BY_TEXT = {text: side for side, text in PARTNER_CODE_TEXTS.items()}
_FACE_YAW_RAD = {side: math.atan2(T[1, 0], T[0, 0]) for side, T in T_PEDESTAL_QR_BOARDS.items()}
"""Each board's outward normal as a yaw in youBot_2's pedestal frame (front 0, left +90 deg)."""


def partner_pose_from_code(ctx: Context) -> tuple[np.ndarray, float] | None:
    """youBot_2's pedestal origin and yaw (odometry frame) from any of its codes in the latest
    frame (the front one first): the code's pose (centre, normal) gives the pedestal's pose,
    the robot description where the code is on it. None without a code with its pose."""
    s = ctx.s
    pose = s.pose_xy_yaw()
    if s.markers is None or pose is None:
        return None
    seen = sorted((mk for mk in s.markers.markers if mk.text in _SIDE_BY_TEXT),
                  key=lambda mk: mk.text != ctx.c.partner_marker)
    for mk in seen:
        code = s.marker_pose(mk)
        if code is None:
            continue
        centre, normal = code
        side = _SIDE_BY_TEXT[mk.text]
        forward = _rot(normal, -_FACE_YAW_RAD[side])  # the pedestal's x axis, base_link
        yaw = math.atan2(forward[1], forward[0])
        origin = centre[:2] - _rot(T_PEDESTAL_QR_BOARDS[side][:2, 3], yaw)
        return s.to_odom(origin), math.remainder(pose[2] + yaw, 2 * math.pi)
    return None


def code_centre(origin_odom: np.ndarray, yaw_rad: float, side: str) -> np.ndarray:
    """The centre (x, y) of youBot_2's code on ``side``, its pedestal at ``origin_odom`` with
    yaw ``yaw_rad`` (odometry frame)."""
    return np.asarray(origin_odom, float) + _rot(T_PEDESTAL_QR_BOARDS[side][:2, 3], yaw_rad)


def stand_before(origin_odom: np.ndarray, yaw_rad: float, side: str, distance_m: float
                 ) -> tuple[np.ndarray, float]:
    """The point ``distance_m`` before youBot_2's code on ``side`` (its pedestal at
    ``origin_odom`` with yaw ``yaw_rad``, odometry frame) and the heading that faces it."""
    centre = code_centre(origin_odom, yaw_rad, side)
    normal = _rot(T_PEDESTAL_QR_BOARDS[side][:2, 0], yaw_rad)
    heading = math.atan2(-normal[1], -normal[0])
    return centre + distance_m * normal, heading


def partner_front_from_code(ctx: Context, side: str = "front"
                            ) -> tuple[np.ndarray, float, np.ndarray] | None:
    """From any of youBot_2's codes in the latest frame: the point ``partner_front_look_m``
    before its code on ``side``, the heading facing it and the pedestal's centre, in the
    odometry frame (None without a code with its pose)."""
    pose = partner_pose_from_code(ctx)
    if pose is None:
        return None
    stand, heading = stand_before(pose[0], pose[1], side, ctx.c.partner_front_look_m)
    return stand, heading, pose[0]


PARTNER_POSE_SAMPLES = 15
"""youBot_2's pose is the median (the circular mean for its yaw) of this many latest estimates
from its codes: one code seen from afar is a few degrees and centimetres off."""
SIDE_CHECK_S = 1.0
"""How often youBot_1 checks that it can reach the side of youBot_2 it chose (sim s)."""


def partner_code(ctx: Context) -> str:
    """The text of youBot_2's code youBot_1 goes to and aligns with: the side it chose."""
    side = ctx.mem.partner_side
    return ctx.c.partner_marker if side is None else PARTNER_CODE_TEXTS[side]


def _stand_distances(ctx: Context) -> list[float]:
    """The distances from a code youBot_1 may look for it from: ``partner_front_look_m`` first,
    nearer ones down to ``partner_distance_m`` (the alignment's) where the room is short."""
    c = ctx.c
    n = max(1, int(round((c.partner_front_look_m - c.partner_distance_m) / 0.1)) + 1)
    return list(np.linspace(c.partner_front_look_m, c.partner_distance_m, n))


APPROACH_HALF_WIDTH_M = 0.25
"""youBot_2 comes to the object youBot_1 holds out along the code's normal: nothing the laser
has shown may stand within this of that line (youBot_2's half width 0.19 m and a margin) ..."""
OWN_CHASSIS_M = 0.75
"""... from this far before the code (nearer lies youBot_2's own chassis: its front 0.46 m
before its front code, and the corridor's half width) ..."""
HELD_AHEAD_M = 0.6
"""... to this much short of youBot_1's point: youBot_1 holds the object out at most this far
ahead of its base centre (the arm's present pose: 0.45 m by default, at most 0.6), and youBot_2
comes no nearer than the object. (A wall behind or beside youBot_1's point is none of youBot_2's
business.)"""


def _unreachable(ctx: Context, side: str, distance_m: float, here: np.ndarray) -> str | None:
    """Why youBot_1 cannot hand over ``distance_m`` before youBot_2's code on ``side``
    (None: it can): no planned path reaches the point, or the way from the code to it is not
    free for youBot_2."""
    mem, c = ctx.mem, ctx.c
    if mem.grid is None:
        return None
    stand, _ = stand_before(mem.partner_centre_odom, mem.partner_yaw_odom, side, distance_m)
    near, _ = stand_before(mem.partner_centre_odom, mem.partner_yaw_odom, side, OWN_CHASSIS_M)
    held, _ = stand_before(mem.partner_centre_odom, mem.partner_yaw_odom, side,
                           max(OWN_CHASSIS_M, distance_m - HELD_AHEAD_M))
    if mem.grid.occupied_near_segment(near, held, APPROACH_HALF_WIDTH_M):
        return "something stands in youBot_2's way to it"
    extra = mem.grid.mark_disc(mem.partner_centre_odom,
                               max(0.0, c.partner_clear_m - c.plan_clearance_m))
    if plan_path(mem.grid, here, stand, c.plan_clearance_m, extra) is None:
        return "no path to it"  # (the full clearance: the alignment there moves about)
    return None


def choose_partner_side(ctx: Context) -> None:
    """youBot_1 hands over at youBot_2's front code when it can reach a point before it
    (``partner_front_look_m`` away, nearer where the room is short), else at the side whose
    point it can reach (the nearest first): youBot_2 turns to face the object it holds out
    when it hears "view". Checked every ``SIDE_CHECK_S``; a reachable choice is kept, and
    with none reachable the latest stands."""
    mem, pose = ctx.mem, ctx.s.pose_xy_yaw()
    if mem.partner_centre_odom is None or pose is None or (
            mem.partner_side is not None and ctx.now - mem.partner_side_checked_s < SIDE_CHECK_S):
        return
    mem.partner_side_checked_s = ctx.now
    here = np.array(pose[:2])
    if mem.partner_side is not None:
        stand_m = mem.partner_stand_m or ctx.c.partner_front_look_m
        why = _unreachable(ctx, mem.partner_side, stand_m, here)
        if why is None:
            return
        log.info("%.2f s: youbot2's %s side, %.2f m before its code: %s", ctx.now,
                 mem.partner_side, stand_m, why)

    def distance(side: str) -> float:
        stand, _ = stand_before(mem.partner_centre_odom, mem.partner_yaw_odom, side,
                                ctx.c.partner_front_look_m)
        return float(np.linalg.norm(stand - here))

    others = sorted((s for s in T_PEDESTAL_QR_BOARDS if s != "front"), key=distance)
    chosen = next(((s, d) for s in ["front", *others] for d in _stand_distances(ctx)
                   if _unreachable(ctx, s, d, here) is None), None)
    if chosen is not None:
        if chosen != (mem.partner_side, mem.partner_stand_m):
            log.info("%.2f s: handing over at youbot2's %s side, %.2f m before its code",
                     ctx.now, *chosen)
        mem.partner_side, mem.partner_stand_m = chosen
    elif mem.partner_side is None:
        mem.partner_side, mem.partner_stand_m = "front", ctx.c.partner_front_look_m


def observe(ctx: Context) -> None:
    """What youBot_1 remembers of this tick's frame and scan: youBot_2's pose (from any of its
    codes; the median of the latest estimates) and the point before the code it chose to hand
    over at, the set-down spot (from the place code) and the partner-sized things the laser
    shows, in the odometry frame; the scan goes into the occupancy grid."""
    mem = ctx.mem
    map_scan(ctx)
    pose = partner_pose_from_code(ctx)
    if pose is not None:
        mem.partner_poses = (mem.partner_poses + [(*pose[0], pose[1])])[-PARTNER_POSE_SAMPLES:]
        arr = np.asarray(mem.partner_poses)
        mem.partner_centre_odom = np.median(arr[:, :2], axis=0)
        mem.partner_yaw_odom = math.atan2(float(np.sin(arr[:, 2]).mean()),
                                          float(np.cos(arr[:, 2]).mean()))
        choose_partner_side(ctx)
        mem.partner_front_odom, mem.partner_front_heading_rad = stand_before(
            mem.partner_centre_odom, mem.partner_yaw_odom, mem.partner_side or "front",
            mem.partner_stand_m or ctx.c.partner_front_look_m)
    spot = f.place_spot(ctx)
    if spot is not None:
        ctx.mem.place_spot_odom = ctx.s.to_odom(spot)
    if mem.arm_pose in LOOKING_POSES and f.blob_seen(ctx):
        obj = ctx.s.object_on_floor(WORKPIECE_RADIUS_M, WORKPIECE_LENGTH_M / 2)
        if obj is not None:
            mem.object_odom = ctx.s.to_odom(obj)
    remember_laser_objects(ctx)
    remember_thin_returns(ctx)


LOOKING_POSES = ("search", "approach")
"""The arm's poses in which youBot_1 looks for the cylinder on the floor."""
ROUND_CANDIDATES = 12
"""Points round the object youBot_1 may go to, to see it from another side ..."""
OBJECT_OWN_M = 0.3
"""... the way from there to the object free of what the laser has shown, but for this much
before the object (its own return) ..."""
WAY_HALF_WIDTH_M = PARTNER_FOOTPRINT_M[1] / 2 + 0.05
"""... within youBot_1's half width and a margin of the line, and of youBot_2's circle
(``partner_clear_m``)."""


def _way_to_object_blocked(ctx: Context, start: np.ndarray) -> bool:
    """Something the grid shows, or youBot_2 where the survey saw it, stands on the way from
    ``start`` to the remembered object (odometry frame)."""
    mem, obj = ctx.mem, ctx.mem.object_odom
    d = obj - start
    length = float(np.linalg.norm(d))
    if length <= OBJECT_OWN_M:
        return False
    end = start + d * (length - OBJECT_OWN_M) / length
    if mem.grid is not None and mem.grid.occupied_near_segment(start, end, WAY_HALF_WIDTH_M):
        return True
    circle = _partner_circle(ctx)
    if circle is None:
        return False
    return float(np.linalg.norm(nearest_on_segment(start, obj, circle[0]) - circle[0])) < \
        circle[1]


def _pick_round_to_object(ctx: Context) -> bool:
    """With the way to the remembered object blocked: the point ``far_handover_x_m`` from it
    (``ROUND_CANDIDATES`` round it) from which the way to it is free, outside youBot_2's circle,
    with the shortest planned path from here, as ``mem.round_to_object_odom``; False without
    one (or with the way free)."""
    mem, c = ctx.mem, ctx.c
    mem.round_to_object_odom = None
    pose = ctx.s.pose_xy_yaw()
    if pose is None or mem.object_odom is None or mem.grid is None:
        return False
    here = np.array(pose[:2])
    if not _way_to_object_blocked(ctx, here):
        return False
    circle = _partner_circle(ctx)
    extra = None if circle is None else mem.grid.mark_disc(
        circle[0], max(0.0, circle[1] - c.plan_clearance_m))
    best: tuple[float, np.ndarray] | None = None
    for a in np.linspace(0.0, 2.0 * math.pi, ROUND_CANDIDATES, endpoint=False):
        p = mem.object_odom + c.far_handover_x_m * np.array([math.cos(a), math.sin(a)])
        if (circle is not None and float(np.linalg.norm(p - circle[0])) < circle[1]) or \
                _way_to_object_blocked(ctx, p):
            continue
        path = plan_path(mem.grid, here, p, c.plan_clearance_m, extra)
        if path is None:
            continue
        length = float(np.linalg.norm(np.diff(np.asarray(path), axis=0), axis=1).sum())
        if best is None or length < best[0]:
            best = (length, p)
    if best is None:
        return False
    mem.round_to_object_odom = best[1]
    log.info("%.2f s: the way to the object is blocked: going round to (%.2f, %.2f)",
             ctx.now, *best[1])
    return True


def _facing_object(ctx: Context) -> float | None:
    """The odometry-frame heading from here to the remembered object."""
    return _heading_to(ctx, ctx.mem.object_odom)


def map_scan(ctx: Context) -> None:
    """A scan not yet in youBot_1's occupancy grid goes in (the grid made with the first; the
    returns on youBot_1's own body left out), at the pose where it fits the grid best
    (:func:`..mapping.match_scan`; odometry's when it does not fit): that pose corrects
    odometry's from then on."""
    s, mem = ctx.s, ctx.mem
    pose = s.pose_xy_yaw()
    if s.laser is None or pose is None or s.laser.stamp == mem.grid_stamp_s:
        return
    if mem.grid is None:
        mem.grid = OccupancyGrid()
    scan = s.laser
    ang, r = s.laser_ranges_off_body()
    matched = match_scan(mem.grid, pose, LASER_XY_M, ang, r, scan.range_max_m, LASER_SELF_M)
    if matched is not None:
        s.correct_pose(matched)
        pose = matched
    mem.grid.integrate_scan(pose, LASER_XY_M, ang, r, scan.range_max_m, LASER_SELF_M)
    mem.grid_stamp_s = scan.stamp


def _laser_direction(ctx: Context) -> float:
    """+1 (CCW) or -1: towards the laser's nearest narrow return, CCW without one."""
    n = ctx.s.narrow_return(ctx.c.laser_search_max_m)
    return 1.0 if n is None or n[0] >= 0.0 else -1.0


REMEMBERED_THIN = 30
"""How many narrow laser returns youBot_1 keeps (the latest)."""
SAME_THIN_M = 0.3
"""Two narrow returns this close (odometry frame) are one thing."""
LOOKED_AT_THIN_M = 0.6
"""A narrow return this near one driven to has been looked at."""


def remember_thin_returns(ctx: Context) -> None:
    """Keep this scan's narrow returns within ``thin_memory_max_m`` (odometry frame), a
    sighting near a kept one replacing it, the latest first."""
    if ctx.s.laser is None or ctx.s.odom is None:
        return
    mem = ctx.mem
    for bearing, rng in ctx.s.narrow_returns(ctx.c.thin_memory_max_m):
        xy = ctx.s.to_odom(LASER_XY_M + rng * np.array([math.cos(bearing), math.sin(bearing)]))
        mem.thin_returns_odom = remember_sighting(mem.thin_returns_odom, xy, SAME_THIN_M)
    del mem.thin_returns_odom[REMEMBERED_THIN:]


def _pick_thin(ctx: Context) -> bool:
    """The nearest remembered narrow return not looked at yet, as ``mem.thin_target_odom``
    (marked looked at); False without one."""
    mem = ctx.mem
    mem.thin_target_odom = pick_nearest_new(ctx, mem.thin_returns_odom, mem.thin_visited_odom,
                                            LOOKED_AT_THIN_M)
    return mem.thin_target_odom is not None


def _pick_vantage(ctx: Context) -> bool:
    """Where to look round from next (:func:`..mapping.vantage_point` on youBot_1's grid:
    the least-seen free space, away from where it looked from), as ``mem.vantage_odom``;
    False without one."""
    mem, pose = ctx.mem, ctx.s.pose_xy_yaw()
    mem.vantage_odom = None
    if pose is None or mem.grid is None:
        return False
    mem.vantage_odom = vantage_point(mem.grid, pose[:2], mem.looked_from_odom,
                                     ctx.c.plan_clearance_m)
    return mem.vantage_odom is not None


def _note_looked_from(ctx: Context) -> None:
    pose = ctx.s.pose_xy_yaw()
    if pose is not None:
        ctx.mem.looked_from_odom.append(np.array(pose[:2]))


def _partner_circle(ctx: Context) -> tuple[np.ndarray, float] | None:
    """youBot_2's pedestal centre (odometry frame) and the distance to keep from it while
    driving round it with the object held out."""
    centre = ctx.mem.partner_centre_odom
    return None if centre is None else (centre, ctx.c.partner_clear_m)


def _nothing_nearer(ctx: Context, dist_m: float) -> bool:
    """Nothing ahead nearer than a target ``dist_m`` from the base centre (the target itself
    is the nearest return)."""
    ahead = ctx.s.laser_ahead_m()
    return ahead is not None and ahead >= dist_m - float(LASER_XY_M[0]) - 0.05


def _way_free(ctx: Context, dist_m: float) -> bool:
    """The laser shows the way ahead free for ``dist_m`` (at least ``way_free_min_m``, at
    most ``explore_free_m``)."""
    c = ctx.c
    ahead = ctx.s.laser_ahead_m()
    return ahead is not None and ahead >= min(max(dist_m, c.way_free_min_m), c.explore_free_m)


def _code_seen(text: str):
    return lambda ctx: ctx.s.marker(text) is not None


def _partner_pose_seen(ctx: Context) -> bool:
    """One of youBot_2's codes is in this frame with the depth that gives its pose (a code
    beyond the depth range tells no pose: turning on, the search looks for a nearer view)."""
    return partner_pose_from_code(ctx) is not None


def _partner_known(ctx: Context) -> bool:
    """One of youBot_2's codes gives its pose in this frame, or one gave it before."""
    return ctx.mem.partner_front_odom is not None or _partner_pose_seen(ctx)


SURVEY_POSE_SAMPLES = 8
"""The survey stops turning once youBot_2's pose rests on this many estimates from its codes."""


def _partner_pose_surveyed(ctx: Context) -> bool:
    """One of youBot_2's codes gives its pose in this frame, and its pose already rests on
    ``SURVEY_POSE_SAMPLES`` such estimates."""
    return _partner_pose_seen(ctx) and len(ctx.mem.partner_poses) >= SURVEY_POSE_SAMPLES


def _pose_or_on(ctx: Context, pose: str) -> py_trees.behaviour.Behaviour:
    """The arm to a camera pose for a search; a search goes on from where the arm is when the
    arm fails the goal (as the state machine before the trees did)."""
    return Sel(f"arm to {pose} pose, or on", memory=True, children=[
        ArmGoal(f"arm to {pose} pose", ctx, pose),
        Known("search from where the arm is", ctx, lambda x: x.mem.arm_pose)])


def build(ctx: Context) -> py_trees.behaviour.Behaviour:
    """youBot_1's tree."""
    c = ctx.c
    approach = ServoTask(Feature("e_x_px", "v_t", c.gains_x), Feature("e_y_px", "v_l", c.gains_y))
    align = ServoTask(Feature("e_x_px", "v_t", c.gains_x_partner),
                      Feature("e_d_m", "omega", c.gains_d_partner),
                      Feature("e_z_m", "v_l", c.gains_z_partner))
    near_x_m = FRONT_X_M + c.stop_gap_m + WORKPIECE_RADIUS_M

    look_elsewhere = Recover("look from elsewhere", Seq(
        "look from a new place", memory=True, children=[
            _pose_or_on(ctx, "search"),
            Sel("go to a new place", memory=True, children=[
                Seq("to a thin thing not looked at", memory=True, children=[
                    Known("a narrow laser return not looked at", ctx,
                          lambda x: True if _pick_thin(x) else None),
                    DriveToPoint("drive at it", ctx, lambda x: x.mem.thin_target_odom,
                                 c.object_drive_stop_m + float(LASER_XY_M[0]), _nothing_nearer,
                                 until=f.blob_seen, plan=True)]),
                Seq("to the least-seen free space", memory=True, children=[
                    Known("a vantage point away from where it looked", ctx,
                          lambda x: True if _pick_vantage(x) else None),
                    DriveToPoint("drive there", ctx, lambda x: x.mem.vantage_odom,
                                 c.point_tol_m, _way_free, until=f.blob_seen, plan=True)]),
                Fail("nothing new to look from", ctx, "unseen",
                     "no thin thing and no free space left to look from")]),
            Do("note where it looks from", ctx, _note_looked_from),
            Search("look there", ctx, f.blob_seen)]),
        ctx, on={"unseen", "blocked"}, attempts=c.explore_steps,
        reason="the object not in view from here")
    look_around = Seq("look around", memory=True, children=[
        Do("note where it looks from", ctx, _note_looked_from),
        Sel("from here, then elsewhere", memory=True, children=[
            Search("turn in the search pose", ctx, f.blob_seen, direction=_laser_direction),
            Seq("turn in the approach pose", memory=True, children=[
                _pose_or_on(ctx, "approach"),
                Search("turn looking down", ctx, f.blob_seen)]),
            look_elsewhere])])
    reach = Seq("find and reach the object", memory=True, children=[
        Phase("search_object", look_around, ctx, c.search_timeout_s),
        Sel("in the near view", memory=True, children=[
            ArmPoseIs("arm looking down", ctx, "approach"),
            Seq("from afar", memory=True, children=[
                Phase("approach_far", Servo(
                    "servo to the handover distance", ctx, approach,
                    lambda x: f.object_centroid(x, c.far_handover_x_m),
                    {"e_x_px": c.far_tol_px, "e_y_px": c.far_tol_px}, c.stop_hold_s, c.lost_s,
                    post=bump_guard), ctx, c.approach_timeout_s),
                Phase("look_down", Seq("look down", memory=True, children=[
                    ArmGoal("arm to approach pose", ctx, "approach"),
                    DriveByOdometry("creep ahead", ctx, c.creep_max_m, (c.creep_speed_mps, 0.0),
                                    until=f.blob_seen, post=bump_guard,
                                    fail_at_distance=f"crept {c.creep_max_m:g} m without "
                                                     "seeing the object")]),
                    ctx, c.arm_timeout_s)])]),
        Phase("approach_near", Servo(
            "servo to the paper's stop", ctx, approach,
            lambda x: f.object_centroid(x, near_x_m),
            {"e_x_px": c.stop_ex_px, "e_y_px": c.stop_ey_px}, c.stop_hold_s, c.lost_s),
            ctx, c.approach_timeout_s),
    ])
    target = lambda x: x.mem.grasp_target_m  # noqa: E731
    grasp = Seq("grasp", memory=True, children=[
        Do("fix the target", ctx, lambda x: setattr(
            x.mem, "grasp_target_m",
            x.s.object_on_floor(WORKPIECE_RADIUS_M, WORKPIECE_LENGTH_M / 2))),
        ArmGoal("pre-grasp", ctx, "pre_grasp", target, "object not in view for the grasp"),
        ArmGoal("close on it", ctx, "grasp", target, "object not in view for the grasp"),
        ArmGoal("lift", ctx, "lift")])

    code_seen = lambda x: x.s.marker(partner_code(x)) is not None  # noqa: E731

    def look_from_afar(name: str, glance: bool = False) -> py_trees.behaviour.Behaviour:
        return Seq(name, memory=True, children=[
            Known("a laser object not looked at", ctx,
                  lambda x: True if _pick_candidate(x) else None),
            DriveToPoint("to the distance codes read from", ctx, _standoff, c.point_tol_m,
                         _way_free, until=_partner_pose_seen, plan=True),
            TurnTo("face it", ctx, _facing_candidate, c.heading_tol_rad),
            *([WaitUntil("a code of youbot2 there", ctx, _partner_known, c.partner_glance_s,
                         "no code of youbot2 there")] if glance else [])])

    find_partner = Recover("look from elsewhere", Sel(
        "look for youbot2's code to hand over at", memory=True, children=[
        Known("its code in view", ctx, lambda x: x.s.marker(partner_code(x))),
        Seq("look for any of its codes", memory=True, children=[
            Known("youbot2's pose not known yet", ctx,
                  lambda x: True if x.mem.partner_front_odom is None else None),
            Sel("at each partner-sized thing, else turning", memory=True, children=[
                Recover("each partner-sized thing", look_from_afar("look at it from afar",
                                                                   glance=True),
                        ctx, on={"unseen", "blocked"}, attempts=REMEMBERED_OBJECTS,
                        reason="no code of youbot2 seen there: the next"),
                Search("turn for a code with its pose", ctx, _partner_pose_seen)]),
            Fail("a code seen: go round", ctx, "again", "a code seen")]),
        Seq("go round to that code", memory=True, children=[
            DriveToPoint("drive in front of youbot2", ctx, lambda x: x.mem.partner_front_odom,
                         c.point_tol_m, _way_free, avoid=_partner_circle, plan=True),
            TurnTo("face its code", ctx, _facing_code, c.heading_tol_rad),
            Sel("read its code", memory=True, children=[
                Known("its code read", ctx, lambda x: x.s.marker(partner_code(x))),
                DriveByOdometry("back away until it reads", ctx, c.partner_back_away_m,
                                (-c.back_off_speed_mps, 0.0), until=code_seen,
                                fail_at_distance="backed away without reading it"),
                Search("look for its code", ctx, code_seen)])])]),
        ctx, on={"unseen", "blocked", "again"}, attempts=c.explore_steps,
        reason="that code not in view from here",
        recovery=Sel("a new vantage point", memory=True, children=[
            look_from_afar("look at a partner-sized thing from afar"),
            StepToFreeSpace("step towards free space", ctx)]),
        recover_on={"unseen", "blocked"})
    partner = Recover("find youbot2 again", Seq("find and align", memory=True, children=[
        Phase("search_partner", SweepClear("keep the sweep clear", find_partner, ctx,
                                           drives_pass=True), ctx,
              c.search_partner_timeout_s),
        Phase("align_partner", SweepClear("keep the sweep clear", Servo(
            "align with youbot2's code", ctx, align,
            lambda x: f.code_alignment(x, partner_code(x), c.partner_distance_m, True),
            {"e_d_m": c.align_tol_m, "e_x_px": c.partner_ex_tol_px}, c.hold_s, c.lost_s,
            post=back_guard, room_tolerances={"e_x_px": c.partner_ex_room_tol_px}), ctx,
            small_turns=True),
            ctx, c.align_partner_timeout_s)]),
        ctx, on={"lost"}, attempts=c.lost_retries, reason="lost youbot2's code: search again")

    return Seq("youbot1", memory=True, children=[
        Phase("init", ArmGoal("arm to search pose", ctx, "search"), ctx, c.arm_timeout_s),
        Phase("align_wall", AlignWall("align to the wall", ctx), ctx, c.align_wall_timeout_s,
              timeout_ok=True),
        Phase("survey", Seq("look round for youbot2", memory=True, children=[
            ArmGoal("arm to survey pose", ctx, "survey"),
            Sel("its pose from its codes", memory=True, children=[
                Search("turn for its codes", ctx, _partner_pose_surveyed, frames=1),
                look_from_afar("look at the nearest partner-sized thing from afar"),
                Known("not seen: find it later", ctx, lambda x: True)])]),
            ctx, c.survey_timeout_s, timeout_ok=True),
        Phase("to_search_pose", ArmGoal("arm to search pose", ctx, "search"), ctx,
              c.arm_timeout_s),
        Recover("reach the object", reach, ctx, on={"lost"}, attempts=c.lost_retries,
                reason="lost the object: search again",
                recovery=Seq("search again", memory=True, children=[
                    Phase("search_object", Sel("back to the search pose", memory=True,
                                               children=[
                        ArmGoal("arm to search pose", ctx, "search"),
                        Known("or search from where the arm is", ctx,
                              lambda x: x.mem.arm_pose)]), ctx, c.arm_timeout_s),
                    Phase("search_object", Sel("from where nothing stands in the way",
                                               memory=True, children=[
                        Seq("go round to the object", memory=True, children=[
                            Known("the way to it blocked, a way round", ctx,
                                  lambda x: True if _pick_round_to_object(x) else None),
                            DriveToPoint("drive round", ctx,
                                         lambda x: x.mem.round_to_object_odom, c.point_tol_m,
                                         _way_free, avoid=_partner_circle, plan=True),
                            TurnTo("face the object", ctx, _facing_object,
                                   c.heading_tol_rad)]),
                        Known("from here", ctx, lambda x: True)]), ctx,
                          c.search_timeout_s)])),
        Phase("grasp", grasp, ctx, c.grasp_timeout_s),
        Phase("back_off", DriveByOdometry("back off", ctx, c.back_off_m,
                                          (-c.back_off_speed_mps, 0.0)), ctx,
              c.back_off_timeout_s),
        Phase("present", ArmGoal("arm to present pose", ctx, "present"), ctx, c.arm_timeout_s),
        guarded("holding the object", Holding("still holding", ctx),
                partner,
                SayWord("say view", ctx, "view"),
                Phase("wait_grasped", WaitForWord("wait for grasped", ctx, "grasped"), ctx,
                      c.wait_grasped_timeout_s)),
        Phase("release", ArmGoal("open", ctx, "release"), ctx, c.release_timeout_s),
        SayWord("say left", ctx, "left"),
        Phase("retreat", DriveByOdometry("back off", ctx, c.retreat_m,
                                         (-c.back_off_speed_mps, 0.0)), ctx,
              c.retreat_timeout_s),
        Phase("stow", ArmGoal("arm to stow pose", ctx, "stow"), ctx, c.arm_timeout_s),
        Phase("clear_place", ClearPlace("move aside", ctx), ctx, c.clear_place_timeout_s,
              timeout_ok=True),
    ])


__all__ = ["AlignWall", "ClearPlace", "StepToFreeSpace", "build", "laser_objects", "observe",
           "partner_front_from_code"]
