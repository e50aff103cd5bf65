"""Guards that hold over a stretch of the task, checked every tick the stretch runs.

- :class:`SweepClear` (youBot_1 turning with the object held out): before its child runs, the
  circle the held object sweeps must be free of laser returns and of what the occupancy grid
  holds occupied; it steps away first. Round the alignment (``small_turns``) only what a
  small turn can hit counts.
- :class:`KeepClear` (youBot_2 after "left"): never drives closer to where youBot_1 stands;
  held back for long, it turns to look whether youBot_1 is still there.
- :func:`bump_guard`: a twist filter, no driving on into a laser return near ahead, and no
  sideways move into something beside the chassis (the grid's): the base turns instead.
- :func:`back_guard`: a twist filter, no backing into what the grid shows behind the chassis.
"""

from __future__ import annotations

import math

import numpy as np
import py_trees
from py_trees.common import Status

from protocol.robot import CHASSIS_SIZE_M

from ..senses import Twist
from .core import Context
from .leaves import turn_rate

SIDE_GUARD_M = 0.08
"""Something the grid shows this near a side of the chassis blocks a sideways move that way."""


def side_blocked(ctx: Context, sign: float) -> bool:
    """Whether youBot_1's occupancy grid shows something within ``SIDE_GUARD_M`` of the
    chassis's left side (``sign`` > 0) or right side, along the chassis's length. (The laser
    sees beside only the chassis's front; the grid keeps what it saw there before.)"""
    hx, hy = float(CHASSIS_SIZE_M[0]) / 2.0, float(CHASSIS_SIZE_M[1]) / 2.0
    xs, ys = np.meshgrid(np.arange(-hx, hx + 1e-9, 0.02),
                         math.copysign(1.0, sign) * (hy + np.arange(0.01, SIDE_GUARD_M + 1e-9,
                                                                    0.02)))
    return _grid_occupied_at(ctx, xs, ys)


def move_blocked(ctx: Context, direction_xy) -> bool:
    """Whether youBot_1's occupancy grid shows something the chassis would touch moving
    ``SIDE_GUARD_M`` or less along ``direction_xy`` (base_link, a unit vector): its outline,
    corners included, shifted along it. (The laser sees nothing behind; the grid keeps what it
    saw there.)"""
    hx, hy = float(CHASSIS_SIZE_M[0]) / 2.0, float(CHASSIS_SIZE_M[1]) / 2.0
    xs, ys = np.arange(-hx, hx + 1e-9, 0.02), np.arange(-hy, hy + 1e-9, 0.02)
    outline = np.vstack([np.c_[xs, np.full_like(xs, -hy)], np.c_[xs, np.full_like(xs, hy)],
                         np.c_[np.full_like(ys, -hx), ys], np.c_[np.full_like(ys, hx), ys]])
    u = np.asarray(direction_xy, dtype=float)
    pts = np.vstack([outline + d * u for d in np.arange(0.01, SIDE_GUARD_M + 1e-9, 0.02)])
    pts = pts[(np.abs(pts[:, 0]) > hx) | (np.abs(pts[:, 1]) > hy)]  # off the chassis
    return _grid_occupied_at(ctx, pts[:, 0], pts[:, 1])


def rear_blocked(ctx: Context) -> bool:
    """Whether the grid shows something the chassis would touch backing (:func:`move_blocked`
    straight back)."""
    return move_blocked(ctx, (-1.0, 0.0))


def _grid_occupied_at(ctx: Context, xs: np.ndarray, ys: np.ndarray) -> bool:
    """Whether the grid holds any of these base_link points (m) occupied."""
    grid, pose = ctx.mem.grid, ctx.s.pose_xy_yaw()
    if grid is None or pose is None:
        return False
    c, s = math.cos(pose[2]), math.sin(pose[2])
    x = pose[0] + c * xs - s * ys
    y = pose[1] + s * xs + c * ys
    return grid.any_occupied(x, y)


def bump_guard(ctx: Context, twist: Twist) -> Twist:
    """No driving on while the laser shows anything within ``bump_guard_m`` ahead; no sideways
    move towards something within ``SIDE_GUARD_M`` of that side (:func:`side_blocked`): the
    move becomes a turn of ``v_t / far_handover_x_m`` (a target that far ahead keeps the
    bearing change the move would have given it, so a servo centring it goes on by turning)."""
    ahead = ctx.s.laser_ahead_m()
    v_l, v_t, w = twist
    if ahead is not None and ahead < ctx.c.bump_guard_m:
        v_l = min(v_l, 0.0)
    if abs(v_t) > 1e-6 and side_blocked(ctx, v_t):
        w, v_t = w + v_t / ctx.c.far_handover_x_m, 0.0
        ctx.held_back = (ctx.now, "something beside the chassis: turning instead")
    return (v_l, v_t, w)


def back_guard(ctx: Context, twist: Twist) -> Twist:
    """No backing while the grid shows something within ``SIDE_GUARD_M`` behind the chassis
    (:func:`rear_blocked`); the rest of the twist passes."""
    v_l, v_t, w = twist
    if v_l < 0.0 and rear_blocked(ctx):
        ctx.held_back = (ctx.now, "something behind the chassis: not backing")
        return (0.0, v_t, w)
    return twist


SPOT_TURN_RADPS = 0.05
"""A twist turns on the spot when its yaw rate is above this ..."""
SPOT_TURN_MAX_MPS = 0.02
"""... and its speed below this."""
TURNING_RADPS = 0.01
"""A child's yaw rate above this gives :class:`SweepClear` the direction it turns."""
HELD_HALF_WIDTH_M = 0.06
"""Half the width of what youBot_1 holds out ahead (the open fingers about the object)."""
SMALL_TURN_LOOKAHEAD_RAD = 0.3
"""How far (rad) a small turn's look ahead reaches past the held object's line (an
alignment turns at 0.4 rad/s at the most: the guard looks most of a second ahead)."""


class SweepClear(py_trees.decorators.Decorator):
    """youBot_1 with the object held out: while a laser return, or a cell its occupancy grid
    holds occupied, lies inside the circle the object sweeps when the base turns on the spot
    (``sweep_radius_m`` about the base centre; out to ``sweep_radius_m + sweep_margin_m`` once
    stepping), the child pauses and the base steps straight away from the nearest one. (The
    laser sees 240 degrees ahead; the grid keeps what it saw of the wall behind: backed
    against one, a turn on the spot pressed the chassis into it and stalled there while the
    laser showed nothing near.) With ``drives_pass``, a child that
    drives on (its latest twist not a turn on the spot) passes: driving ahead is the laser's
    way check's, and a wall beside the way is no danger to the object held out ahead.

    With ``small_turns`` (the alignment, which turns only by the corrections its corner
    depths ask for) only what a small turn can hit counts: a return within the chassis's own
    turning circle (its half diagonal and ``sweep_margin_m``), or one inside the sweep that
    lies before the held object (within ``HELD_HALF_WIDTH_M`` and the margin of its line
    straight ahead), that line widened by ``SMALL_TURN_LOOKAHEAD_RAD`` in the direction the
    child last turned (both ways before it has). A wall behind or beside the base, out of the
    chassis's circle, no longer holds the alignment back."""

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, ctx: Context,
                 drives_pass: bool = False, small_turns: bool = False) -> None:
        super().__init__(name=name, child=child)
        self.ctx = ctx
        self.drives_pass = drives_pass
        self.small_turns = small_turns
        self.stepping = False
        self.child_turns = True
        """Whether the child's latest twist turned on the spot (so at first)."""
        self.turn_sign = 0.0
        """The sign of the child's latest yaw rate (0: not known, or not turning)."""

    def initialise(self) -> None:
        self.stepping = False
        self.child_turns = True
        self.turn_sign = 0.0

    def _in_danger(self, pts: np.ndarray, dist: np.ndarray, radius_m: float) -> np.ndarray:
        """Which of these base_link points (m) a turn can bring the chassis or the held object
        into (see the class docstring)."""
        inside = dist < radius_m
        if not self.small_turns:
            return inside
        margin = self.ctx.c.sweep_margin_m * (2.0 if self.stepping else 1.0)
        chassis = dist < float(np.hypot(*CHASSIS_SIZE_M[:2])) / 2.0 + margin
        bearing = np.arctan2(pts[:, 1], pts[:, 0])
        lo = -SMALL_TURN_LOOKAHEAD_RAD if self.turn_sign <= 0.0 else 0.0
        hi = SMALL_TURN_LOOKAHEAD_RAD if self.turn_sign >= 0.0 else 0.0
        with np.errstate(divide="ignore"):
            half = np.arcsin(np.clip((HELD_HALF_WIDTH_M + margin) / dist, 0.0, 1.0))
        ahead = (pts[:, 0] > 0.0) & (bearing >= lo - half) & (bearing <= hi + half)
        return chassis | (inside & ahead)

    def away(self) -> Twist | None:
        c, s = self.ctx.c, self.ctx.s
        if s.laser is None:
            return None
        _, _, pts = s.laser_returns()
        radius = c.sweep_radius_m + (c.sweep_margin_m if self.stepping else 0.0)
        grid, pose = self.ctx.mem.grid, s.pose_xy_yaw()
        if grid is not None and pose is not None:
            pts = np.vstack([pts, s.to_base(grid.occupied_within(pose[:2], radius))])
        dist = np.linalg.norm(pts, axis=1)
        danger = self._in_danger(pts, dist, radius) if dist.size else dist.astype(bool)
        if not danger.any():
            self.stepping = False
            return None
        self.stepping = True
        pts, dist = pts[danger], dist[danger]
        nearest = pts[int(np.argmin(dist))]
        v = -c.back_off_speed_mps * nearest / float(np.linalg.norm(nearest))
        return (float(v[0]), float(v[1]), 0.0)

    def tick(self):
        if self.status != Status.RUNNING:
            self.initialise()
        twist = self.away() if self.child_turns else None
        if twist is None:
            self.feedback_message = ""
            self.stepping = self.stepping and self.child_turns
            yield from super().tick()
            v_l, v_t, w = self.ctx.cmd.twist
            self.child_turns = not self.drives_pass or (
                abs(w) > SPOT_TURN_RADPS and math.hypot(v_l, v_t) < SPOT_TURN_MAX_MPS)
            self.turn_sign = math.copysign(1.0, w) if abs(w) > TURNING_RADPS else 0.0
            return
        self.ctx.drive(*twist)
        self.feedback_message = "stepping away from a return inside the held object's sweep"
        self.status = Status.RUNNING
        yield self

    def update(self) -> Status:
        return self.decorated.status


class KeepClear(py_trees.decorators.Decorator):
    """youBot_2 after the handover: never drive closer to where youBot_1 stands.

    youBot_2 has no laser and its depth camera is blind below 0.8 m, but it knows where
    youBot_1 stood at the take (``mem.partner_xy_odom``) and follows itself by odometry.
    Within ``keep_clear_m`` of that point (``keep_clear_rear_m`` with the point behind it: the
    carried object sticks out in front only) the part of the child's twist towards it is
    removed (turning stays allowed). Held back for ``glance_after_s``, it turns to face the
    point so that the depth image shows whether youBot_1 is still there (stepping straight
    back from it first where it is too near for the depth image to show it), for at most
    ``glance_timeout_s`` (or until the place is seen occupied), and not again for
    ``glance_pause_s``. Once the depth image shows the place empty in ``partner_gone_frames``
    frames in a row, the point is forgotten."""

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, ctx: Context) -> None:
        super().__init__(name=name, child=child)
        self.ctx = ctx
        self._blocked_since: float | None = None
        self._glancing_since: float | None = None
        self._no_glance_until = -math.inf
        self._empty_frames = 0
        self._occupied_s = -math.inf
        self._depth_stamp = -1.0

    def tick(self):
        self._watch_partner()
        yield from super().tick()

    def update(self) -> Status:
        st = self.decorated.status
        if st == Status.RUNNING:
            self.ctx.cmd.twist = self._glance(self._keep_clear(self.ctx.cmd.twist))
        return st

    def _watch_partner(self) -> None:
        ctx, c, mem = self.ctx, self.ctx.c, self.ctx.mem
        s = ctx.s
        if mem.partner_xy_odom is None or s.depth_stamp == self._depth_stamp:
            return
        self._depth_stamp = s.depth_stamp
        empty = s.partner_box_empty(mem.partner_xy_odom, c.partner_box_half_m,
                                    c.partner_box_heights_m, c.partner_occupied_margin_m,
                                    c.partner_in_frame_frac, c.partner_min_samples,
                                    c.partner_box_beyond_m)
        if empty is None:
            return  # not in view: no news
        self._empty_frames = self._empty_frames + 1 if empty else 0
        if empty is False:
            self._occupied_s = ctx.now
        if self._empty_frames >= c.partner_gone_frames:
            mem.partner_xy_odom = None
            mem.partner_gone_s = ctx.now
            self.feedback_message = f"youbot1 seen gone at {ctx.now:.1f} s"

    def _keep_clear(self, want: Twist) -> Twist:
        ctx, c = self.ctx, self.ctx.c
        pose = ctx.s.pose_xy_yaw()
        if ctx.mem.partner_xy_odom is None or pose is None:
            return want
        d = np.array(pose[:2]) - ctx.mem.partner_xy_odom
        dist = float(np.linalg.norm(d))
        cy, sy = math.cos(pose[2]), math.sin(pose[2])
        behind = float(cy * d[0] + sy * d[1]) > 0.0  # the point is in the rear half-plane
        if dist >= (c.keep_clear_rear_m if behind else c.keep_clear_m) or dist < 1e-6:
            return want
        v_l, v_t, w = want
        v = np.array([cy * v_l - sy * v_t, sy * v_l + cy * v_t])  # odometry frame
        away = d / dist
        toward = -float(v @ away)
        if toward <= 0.0:
            return want
        v = v + toward * away
        ctx.held_back = (ctx.now, "youbot1 is in the way (kept clear of where it stands)")
        self.feedback_message = f"kept clear of youbot1 ({dist:.2f} m)"
        return (float(cy * v[0] + sy * v[1]), float(-sy * v[0] + cy * v[1]), w)

    def _glance(self, want: Twist) -> Twist:
        ctx, c, now = self.ctx, self.ctx.c, self.ctx.now
        if ctx.mem.partner_xy_odom is None:
            self._blocked_since = self._glancing_since = None
            return want
        if self._glancing_since is None:
            if ctx.held_back is None or ctx.held_back[0] != now:
                self._blocked_since = None
                return want
            if self._blocked_since is None:
                self._blocked_since = now
            if now - self._blocked_since < c.glance_after_s or now < self._no_glance_until:
                return want
            self._glancing_since = now
        if now - self._glancing_since > c.glance_timeout_s or \
                self._occupied_s >= self._glancing_since:
            self._glancing_since = self._blocked_since = None
            self._no_glance_until = now + c.glance_pause_s
            return want
        bearing = ctx.s.bearing_to(ctx.mem.partner_xy_odom)
        self.feedback_message = "glancing at where youbot1 stood"
        v_l, v_t = self._step_back(ctx.mem.partner_xy_odom)
        return (v_l, v_t, turn_rate(ctx, bearing or 0.0))

    def _step_back(self, point_odom: np.ndarray) -> tuple[float, float]:
        """The move (v_l, v_t, m/s) straight away from ``point_odom`` at ``back_off_speed_mps``
        while the box the depth check looks at about it may reach within the depth minimum
        (the point nearer the camera than ``depth_min_m`` plus the box's half diagonal and
        ``GLANCE_MARGIN_M``): from nearer, the check cannot tell the place empty. (0, 0) from
        far enough."""
        c, s = self.ctx.c, self.ctx.s
        rel, T = s.to_base(point_odom), s.T_base_camera()
        if rel is None or T is None or s.info is None:
            return 0.0, 0.0
        dist = float(np.linalg.norm(rel))
        need = s.info.depth_min_m + math.sqrt(2.0) * c.partner_box_half_m + GLANCE_MARGIN_M
        if dist < 1e-6 or float(np.linalg.norm(rel - T[:2, 3])) >= need:
            return 0.0, 0.0
        self.feedback_message = "stepping back to see where youbot1 stood"
        away = -rel / dist * c.back_off_speed_mps
        return float(away[0]), float(away[1])


GLANCE_MARGIN_M = 0.05
"""The glance steps back until the depth check's box about youBot_1's place lies this much
beyond the depth minimum."""


__all__ = ["KeepClear", "SweepClear", "back_guard", "bump_guard", "move_blocked",
           "rear_blocked"]
