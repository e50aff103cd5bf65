"""youBot_1's and youBot_2's task sequences as explicit state machines (pure, no I/O).

Each phase has an entry action, a control law, an exit condition and a timeout; the table is
:data:`YOUBOT1_PHASES`. The agent is fed the robot's own sensor-derived messages (perception,
depth, joint states, odometry, arm status, the partner's words) and, once per control tick,
:meth:`Agent.step` returns what to send: the base twist, an arm goal, words, and the errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from protocol import messages as m
from protocol.robot import CHASSIS_SIZE_M, T_base_camera, mounts

from .config import ServoConfig
from .geometry import object_on_floor, pixel_ray_base, ray_plane_z
from .pd import PdChannel, TwistLimiter

FRONT_X_M = float(CHASSIS_SIZE_M[0]) / 2.0
"""The front bumper's x in base_link (the 0.58 m long chassis is centred)."""
LASER_XY_M = mounts("youbot1").T_base_laser[:2, 3].copy()
"""youBot_1's laser in base_link (m)."""


TRACKING = frozenset({"approach_far", "approach_near", "approach_object", "align_partner",
                      "align_place", "approach_place"})
"""Phases that servo on a target in view: a timeout there says whether it was lost."""
AFTER_LEFT = frozenset({"back_away", "carry", "search_place", "align_place", "approach_place",
                        "place", "leave", "stow"})
"""youBot_2's phases after "left": it keeps clear of youBot_1 in them."""


@dataclass(frozen=True)
class PhaseSpec:
    name: str
    entry: str
    control: str
    exit: str
    timeout_s: float | None
    on_timeout: str


def _phases(c: ServoConfig) -> dict[str, PhaseSpec]:
    P = PhaseSpec
    return {p.name: p for p in (
        P("init", "arm goal 'search'", "base still", "arm goal done", c.arm_timeout_s,
          "failed"),
        P("align_wall", "search pose", "v_a = PD(e_d) from the depth of two points on the wall "
          "(turning away from one too near for both points)",
          "|e_d| < tol for hold_s", c.align_wall_timeout_s, "search_object (go on unaligned)"),
        P("search_object", "search pose (then approach pose for the 2nd turn)",
          "rotate about z (direction from the laser's nearest narrow return); after two "
          "turns drive at that return in the search pose",
          "blob seen in 2 frames", c.search_timeout_s, "failed"),
        P("approach_far", "blob seen (search pose)",
          "v_t = PD(e_x), v_l = PD(e_y) (no driving on into a laser return near ahead)",
          "object within handover range of the approach pose", c.approach_timeout_s, "failed"),
        P("look_down", "arm goal 'approach'", "base still, then creep ahead (odometry)",
          "arm goal done and the blob in view", c.arm_timeout_s, "failed"),
        P("approach_near", "approach pose", "v_t = PD(e_x), v_l = PD(e_y)",
          f"|e_x| < {c.stop_ex_px} px and |e_y| < {c.stop_ey_px} px (object {c.stop_gap_m} m "
          "ahead of the front)", c.approach_timeout_s, "failed"),
        P("grasp", "target from the camera geometry", "arm goals pre_grasp, grasp, lift",
          "lift done", c.grasp_timeout_s, "failed"),
        P("back_off", "holding", "v_l = -back_off speed", f"{c.back_off_m} m by odometry",
          c.back_off_timeout_s, "failed"),
        P("present", "arm goal 'present'", "base still", "arm goal done", c.arm_timeout_s,
          "failed"),
        P("search_partner", "present pose",
          "rotate about z (first stepping away from anything within the held object's sweep); "
          "after the first full turn go back to the start (odometry), after later ones step "
          "ahead where the laser sees free space",
          "'youbot2' marker in 2 frames", c.search_partner_timeout_s, "failed"),
        P("align_partner", "marker seen", "v_a = PD(e_d) of two QR corner depths, v_t = PD(e_x)",
          "|e_d| < tol and |e_x| < tol for hold_s", c.align_partner_timeout_s, "failed"),
        P("wait_grasped", "word 'view' said", "base still, holding",
          "word 'grasped' heard", c.wait_grasped_timeout_s, "failed, still holding"),
        P("release", "arm goal 'release' (only after 'grasped')", "base still",
          "gripper open: say 'left'", c.release_timeout_s, "failed"),
        P("retreat", "word 'left' said", "v_l = -back_off speed",
          f"{c.retreat_m} m by odometry, then arm goal 'stow'", c.retreat_timeout_s, "failed"),
        P("stow", "arm goal 'stow'", "base still", "arm goal done", c.arm_timeout_s, "failed"),
        P("clear_place", "stowed (youBot_1)",
          "sideways: away from the set-down spot if the place code was seen, else to the "
          "freer side", f"{c.clear_side_m} m moved (and {c.clear_place_m} m from the spot), "
          f"or the laser sees < {c.explore_free_m} m free",
          c.clear_place_timeout_s, "done"),
        # youBot_2
        P("wait_view", "arm goal 'search'", "base still", "word 'view' heard", None, "-"),
        P("approach_object", "word 'view' heard (or a take retried)",
          "v_t = PD(e_x), v_l = PD(e_y) of the held object's end face",
          f"|e_x|, |e_y| < {c.take_tol_px} px for {c.stop_hold_s} s", c.approach_object_timeout_s,
          "failed"),
        P("take", "target: the end face from the camera geometry",
          "arm goal 'take'; then both fingers held stalled on it",
          f"for {c.grasped_settle_s} s: say 'grasped'",
          c.take_timeout_s, "failed (a miss: open, back off, approach again)"),
        P("wait_left", "word 'grasped' said", "base still, holding", "word 'left' heard",
          c.wait_left_timeout_s, "failed, still holding, not moving"),
        P("back_away", "word 'left' heard", "v_l = -back_off speed",
          f"{c.back_off2_m} m by odometry", c.back_off_timeout_s, "failed"),
        P("carry", "arm goal 'carry'", "base still", "arm goal done", c.arm_timeout_s, "failed"),
        P("search_place", "carry pose",
          "rotate about z; after each full turn step ahead where the depth image shows floor",
          "'place' marker in 2 frames", c.search_place_timeout_s, "failed"),
        P("align_place", "marker seen", "v_a = PD(e_d) of two QR corner depths, v_t = PD(e_x)",
          "|e_d| < tol and |e_x| < tol for hold_s", c.align_place_timeout_s, "failed"),
        P("approach_place", "aligned",
          "v_l = PD(e_z), e_z: the spot's distance (from the code's depth) - the arm's reach; "
          "v_t = P(the spot's lateral offset); v_a = PD(e_d)",
          f"|e_z| < {c.place_depth_tol_m} m and the offset < {c.place_lateral_tol_m} m for "
          "hold_s",
          c.approach_place_timeout_s, "failed"),
        P("place", "target: the spot from the code's pose", "arm goal 'place'",
          "arm goal done (object down, gripper open, raised)", c.place_timeout_s, "failed"),
        P("leave", "object placed", "v_l = -back_off speed", f"{c.retreat_m} m, then stow",
          c.retreat_timeout_s, "failed"),
        P("done", "task over", "base still", "(terminal)", None, "-"),
        P("failed", "a phase failed", "base still", "(terminal)", None, "-"),
    )}


@dataclass
class Output:
    """What the agent sends after one control tick."""

    twist: tuple[float, float, float]
    """v_long (m/s), v_trans (m/s), omega (rad/s) in base_link."""
    arm_goal: m.ArmGoal | None = None
    words: list[str] = field(default_factory=list)
    error: dict[str, float | None] = field(default_factory=dict)
    ref_px: tuple[float | None, float | None] = (None, None)
    """The image reference (C_xd, C_yd) px the errors were taken against this tick, None
    where the phase has none."""


class Agent:
    """One robot's task sequence. ``robot`` selects youBot_1's or youBot_2's sequence."""

    def __init__(self, robot: str, config: ServoConfig) -> None:
        self.robot = robot
        self.c = config
        self.phases = _phases(config)
        self.limiter = TwistLimiter(config.limits)
        self.ch_x = PdChannel(config.gains_x)
        self.ch_y = PdChannel(config.gains_y)
        self.ch_d = PdChannel(config.gains_d)
        self.ch_dp = PdChannel(config.gains_d_partner)
        self.ch_xp = PdChannel(config.gains_x_partner)
        self.ch_zp = PdChannel(config.gains_z_partner)
        self.obj: m.PerceptionObject | None = None
        self.markers: m.PerceptionMarkers | None = None
        self.joints: m.JointState | None = None
        self.odom: m.Odometry | None = None
        self.info: m.CameraInfo | None = None
        self.laser: m.LaserScan | None = None
        self.floor_ahead_m: float | None = None
        """youBot_2: the nearest depth in the lowest image rows' centre (m), None if invalid."""
        self.wall_depth: tuple[float | None, float | None] | None = None
        self.wall_depth_stamp = -1.0
        self.arm_status: dict[int, m.ArmStatus] = {}
        self.words_in: list[str] = []
        self._words_out: list[str] = []
        self.obj_height_m: float | None = None
        """youBot_2: the held object's end-face height, measured by depth (median)."""
        self._heights: list[float] = []
        self._take_tries = 0
        self.place_spot_odom: np.ndarray | None = None
        """youBot_1: the set-down spot (odometry frame, m), from the place code when seen."""
        self._kept_clear_s = -math.inf
        self._went_home = False
        self._homing = False
        self.partner_xy_m: np.ndarray | None = None
        """youBot_2: where youBot_1 stands (odometry frame, m), known from the take; None
        again once the depth image showed that place empty."""
        self._partner_empty_frames = 0
        self._partner_occupied_s = -math.inf
        self._blocked_since: float | None = None
        self._glancing_since: float | None = None
        self._no_glance_until = -math.inf
        self.partner_gone_s: float | None = None
        """youBot_2: when it saw youBot_1's place empty (sim s)."""
        self._goal_id = 0
        self._last_goal_id = 0
        self._pending_goal: m.ArmGoal | None = None
        self.failure: str | None = None
        self._dt_s = 0.0
        self.phase = ""
        self.phase_since = 0.0
        self.now = 0.0
        self._enter("init", 0.0)

    # -- inputs ---------------------------------------------------------------------------
    def on_object(self, msg: m.PerceptionObject) -> None:
        self.obj = msg

    def on_markers(self, msg: m.PerceptionMarkers) -> None:
        self.markers = msg
        if self.robot == "youbot1":
            self._remember_place()

    def on_joints(self, msg: m.JointState) -> None:
        self.joints = msg

    def on_odom(self, msg: m.Odometry) -> None:
        self.odom = msg

    def on_camera_info(self, msg: m.CameraInfo) -> None:
        self.info = msg

    def on_laser(self, msg: m.LaserScan) -> None:
        self.laser = msg

    def on_wall_depth(self, stamp: float, left_m: float | None, right_m: float | None) -> None:
        """Depth (m, None if invalid) at the two wall points of the depth image."""
        self.wall_depth = (left_m, right_m)
        self.wall_depth_stamp = stamp

    def on_floor_ahead(self, depth_m: float | None) -> None:
        """youBot_2: nearest valid depth (m) in the centre of the lowest image rows."""
        self.floor_ahead_m = depth_m

    def on_depth(self, depth_mm: np.ndarray) -> None:
        """youBot_2: the latest depth image (mm, 0 = no return). After "left", once it has
        shown the place where youBot_1 stood empty in ``partner_gone_frames`` frames in a
        row, youBot_2 stops keeping clear of it."""
        if self.partner_xy_m is None or self.phase not in AFTER_LEFT:
            return
        empty = self._partner_place_empty(depth_mm)
        if empty is None:
            return  # not in view: no news
        self._partner_empty_frames = self._partner_empty_frames + 1 if empty else 0
        if empty is False:
            self._partner_occupied_s = self.now
        if self._partner_empty_frames >= self.c.partner_gone_frames:
            self.partner_xy_m = None
            self.partner_gone_s = self.now

    def _partner_place_empty(self, depth_mm: np.ndarray) -> bool | None:
        """Whether a box of sample points about youBot_1's remembered place (``partner_box_
        half_m`` across each way, ``partner_box_heights_m`` high) is free in this depth image:
        True when at least ``partner_min_samples`` of them are seen through (a valid depth
        beyond them) and none is at or behind a surface, False when one is (even with the box
        partly in view), None when the box is not in view (less than ``partner_in_frame_frac``
        of it within the image's columns and beyond the depth minimum) or too few samples
        have a return."""
        if self.odom is None or self.info is None or self.joints is None:
            return None
        c, i = self.c, self.info
        if depth_mm.shape != (i.height, i.width):
            return None
        centre = self._in_base(self.partner_xy_m)
        g = np.linspace(-c.partner_box_half_m, c.partner_box_half_m, 7)
        gx, gy, gz = np.meshgrid(g, g, np.asarray(c.partner_box_heights_m), indexing="ij")
        pts = np.c_[gx.ravel() + centre[0], gy.ravel() + centre[1], gz.ravel(),
                    np.ones(gx.size)]
        pc = (np.linalg.inv(T_base_camera(self.robot, self.joints.arm_q_rad)) @ pts.T)[:3]
        z = pc[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.floor(i.fx_px * pc[0] / z + i.cx_px + 0.5)
            v = np.floor(i.fy_px * pc[1] / z + i.cy_px + 0.5)
        in_frame = (z > i.depth_min_m) & (u >= 0) & (u < i.width)
        seen = in_frame & (v >= 0) & (v < i.height)
        meas = np.zeros(z.shape)
        meas[seen] = depth_mm[v[seen].astype(int), u[seen].astype(int)] / 1000.0
        seen &= meas > 0.0
        if np.any(seen & (meas < z + c.partner_occupied_margin_m)):
            return False
        if in_frame.mean() < c.partner_in_frame_frac:
            return None  # not all in view: the part outside may hold youBot_1
        return True if int(seen.sum()) >= c.partner_min_samples else None

    def on_arm_status(self, msg: m.ArmStatus) -> None:
        self.arm_status[msg.goal_id] = msg

    def on_word(self, word: str) -> None:
        self.words_in.append(word)

    RESUME_PHASES = {"view_said": "wait_grasped", "grasped_heard": "release",
                     "left_said": "retreat", "view_heard": "approach_object",
                     "grasped_said": "wait_left", "left_heard": "back_away"}
    """Where a restarted servo goes on, from the handover state its link learnt."""

    def resume(self, link_state: str, now: float) -> None:
        """Go on at sim time ``now`` from the handover state a restarted servo's link learnt
        from the partner (the arm service keeps its grip meanwhile): e.g. "grasped_heard" ->
        release."""
        if link_state in self.RESUME_PHASES:
            self.now = now
            self._enter(self.RESUME_PHASES[link_state], now)

    # -- helpers --------------------------------------------------------------------------
    def _enter(self, phase: str, now: float) -> None:
        self.phase = phase
        self.phase_since = now
        self._hold_since: float | None = None
        self._seen = 0
        self._last_seen_t = now
        self._goal: m.ArmGoal | None = None
        self._stage = 0
        self._turn_start = None
        self._stepping_away = False
        self._odom_start = self.odom.pose if self.odom else None
        for ch in (self.ch_x, self.ch_y, self.ch_d, self.ch_dp, self.ch_xp, self.ch_zp):
            ch.reset()
        entry = {"init": "search", "look_down": "approach", "present": "present",
                 "release": "release", "stow": "stow", "carry": "carry"}
        if phase in entry:
            self._send_goal(entry[phase], None, now)

    def _fail(self, reason: str, now: float) -> None:
        self.failure = f"{self.phase}: {reason}"
        self._enter("failed", now)

    def _send_goal(self, name: str, target, now: float) -> None:
        self._goal_id += 1
        self._last_goal_id = self._goal_id
        self._goal = m.ArmGoal(stamp=now, goal_id=self._goal_id, name=name,
                               target_base_m=None if target is None else tuple(
                                   float(v) for v in target))
        self._pending_goal = self._goal

    def _goal_state(self) -> tuple[str | None, str | None]:
        if self._goal is None:
            return None, None
        st = self.arm_status.get(self._goal.goal_id)
        return (st.state, st.reason) if st else (None, None)

    def _blob(self):
        """The blob of the latest frame, or None."""
        return self.obj.blob if self.obj is not None else None

    def _held_for(self, ok: bool, now: float, hold_s: float) -> bool:
        """True once ``ok`` has held without a break for ``hold_s`` (an exit condition)."""
        if not ok:
            self._hold_since = None
            return False
        if self._hold_since is None:
            self._hold_since = now
        return now - self._hold_since >= hold_s

    def _seen_update(self, seen: bool, now: float) -> None:
        if seen:
            self._seen += 1
            self._last_seen_t = now
        else:
            self._seen = 0

    def _moved_m(self) -> float | None:
        """Distance driven since ``_odom_start`` by odometry (None before both are known)."""
        if self.odom is None or self._odom_start is None:
            return None
        return math.hypot(self.odom.pose.x_m - self._odom_start.x_m,
                          self.odom.pose.y_m - self._odom_start.y_m)

    def _in_base(self, xy_odom) -> np.ndarray:
        """An odometry-frame point (m) in base_link (m), by the latest odometry."""
        pose = self.odom.pose
        rel = np.asarray(xy_odom, dtype=float) - np.array([pose.x_m, pose.y_m])
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        return np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])

    def _bearing_to(self, xy_odom) -> float:
        """Bearing (rad, CCW from ahead, in (-pi, pi]) of an odometry-frame point."""
        pose = self.odom.pose
        return math.remainder(math.atan2(xy_odom[1] - pose.y_m, xy_odom[0] - pose.x_m)
                              - pose.yaw_rad, 2 * math.pi)

    def _turn_rate(self, bearing_rad: float) -> float:
        """The yaw rate (rad/s) that turns the base towards ``bearing_rad`` (CCW from ahead):
        proportional, within the search turn rate."""
        c = self.c
        return max(-c.search_omega_radps,
                   min(c.search_omega_radps, c.heading_gain_per_s * bearing_rad))

    def _turn_then_drive(self, bearing_rad: float, way_free: bool
                         ) -> tuple[float, float, float] | None:
        """Turn on the spot towards ``bearing_rad`` until heading within
        ``home_heading_tol_rad``, then drive ahead (steering on) while ``way_free``; None when
        facing it and the way is not free."""
        omega = self._turn_rate(bearing_rad)
        if abs(bearing_rad) > self.c.home_heading_tol_rad:
            return (0.0, 0.0, omega)
        return (self.c.back_off_speed_mps, 0.0, omega) if way_free else None

    def _project_base(self, p_base: np.ndarray) -> tuple[float, float] | None:
        """Pixel (u, v) of a base-frame point in the current camera pose."""
        if self.joints is None or self.info is None:
            return None
        T = T_base_camera(self.robot, self.joints.arm_q_rad)
        p = np.linalg.inv(T) @ np.array([*p_base, 1.0])
        if p[2] <= 1e-3:
            return None
        i = self.info
        return i.fx_px * p[0] / p[2] + i.cx_px, i.fy_px * p[1] / p[2] + i.cy_px

    def _object_base(self) -> np.ndarray | None:
        blob = self._blob()
        if blob is None or self.joints is None or self.info is None:
            return None
        T = T_base_camera(self.robot, self.joints.arm_q_rad)
        return object_on_floor(T, self.info, blob, self.c.object_radius_m,
                               self.c.object_centre_height_m)

    def _scan_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The latest scan's ranges (m) and beam angles (rad, CCW from ahead)."""
        scan = self.laser
        r = np.asarray(scan.ranges_m)
        return r, scan.angle_min_rad + np.arange(len(r)) * scan.angle_increment_rad

    def _narrow_return(self) -> tuple[float, float] | None:
        """(beam angle rad CCW from ahead, range m) of the nearest narrow laser return within
        ``laser_search_max_m`` (a thin upright object, much nearer than the beams a few
        either side), None if there is none."""
        if self.laser is None:
            return None
        r, ang = self._scan_arrays()
        valid = (r > self.c.laser_self_m) & (r < self.c.laser_search_max_m)
        best = None
        for i in np.flatnonzero(valid):
            lo, hi = max(0, i - 6), min(len(r) - 1, i + 6)
            if r[lo] - r[i] > 0.15 and r[hi] - r[i] > 0.15 and (best is None or r[i] < r[best]):
                best = i
        return None if best is None else (float(ang[best]), float(r[best]))

    def _laser_turn_sign(self) -> float:
        """+1 (CCW) or -1: towards the nearest narrow laser return, CCW if there is none."""
        n = self._narrow_return()
        return 1.0 if n is None or n[0] >= 0.0 else -1.0

    # -- the control tick -----------------------------------------------------------------
    def step(self, now: float, dt_s: float) -> Output:
        """One control tick at sim time ``now``."""
        self._dt_s = dt_s
        self.now = now
        spec = self.phases[self.phase]
        if spec.timeout_s is not None and now - self.phase_since > spec.timeout_s:
            self._timeout(now)
        self._ref_px: tuple[float | None, float | None] = (None, None)
        want, err = getattr(self, f"_run_{self.phase}")(now)
        want = self._glance(self._keep_clear(want))
        twist = self.limiter(*want, dt_s)
        out = Output(twist=twist, error=err, ref_px=self._ref_px)
        if self._pending_goal is not None:
            out.arm_goal, self._pending_goal = self._pending_goal, None
        if self._words_out:
            out.words, self._words_out = self._words_out, []
        return out

    def _keep_clear(self, want: tuple[float, float, float]) -> tuple[float, float, float]:
        """youBot_2 after the handover: never drive closer to where youBot_1 stands.

        youBot_2 has no laser and its depth camera is blind below 0.8 m, but it knows where
        youBot_1 was at the take (the end face it took is ``partner_base_behind_end_m`` in
        front of youBot_1's base centre, which then backs off ``retreat_m`` along the same
        line) and follows itself by odometry. Within ``keep_clear_m`` of that point (or
        ``keep_clear_rear_m`` with the point behind it: the carried object sticks out in front
        only) the part of the commanded velocity towards it is removed (turning stays
        allowed)."""
        if self.partner_xy_m is None or self.odom is None or self.phase not in AFTER_LEFT:
            return want
        pose = self.odom.pose
        d = np.array([pose.x_m, pose.y_m]) - self.partner_xy_m
        dist = float(np.linalg.norm(d))
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        behind = float(c * d[0] + s * d[1]) > 0.0  # the point is in the rear half-plane
        if dist >= (self.c.keep_clear_rear_m if behind else self.c.keep_clear_m) or dist < 1e-6:
            return want
        v_l, v_t, w = want
        v = np.array([c * v_l - s * v_t, s * v_l + c * v_t])  # odometry frame
        away = d / dist
        toward = -float(v @ away)
        if toward <= 0.0:
            return want
        v = v + toward * away
        self._kept_clear_s = self.now
        return (float(c * v[0] + s * v[1]), float(-s * v[0] + c * v[1]), w)

    def _glance(self, want: tuple[float, float, float]) -> tuple[float, float, float]:
        """youBot_2 held back by :meth:`_keep_clear` for ``glance_after_s``: turn to face the
        place where youBot_1 stood, so that the depth image can show whether it is still
        there (:meth:`on_depth`); the phase's own control resumes once the place is seen
        empty, seen occupied, or after ``glance_timeout_s``. No new glance for
        ``glance_pause_s`` after one that did not free the place."""
        c, now = self.c, self.now
        if self.partner_xy_m is None or self.odom is None or self.phase not in AFTER_LEFT:
            self._blocked_since = self._glancing_since = None
            return want
        if self._glancing_since is None:
            if self._kept_clear_s != now:
                self._blocked_since = None
                return want
            if self._blocked_since is None:
                self._blocked_since = now
            if now - self._blocked_since < c.glance_after_s or now < self._no_glance_until:
                return want
            self._glancing_since = now
        if now - self._glancing_since > c.glance_timeout_s or \
                self._partner_occupied_s >= self._glancing_since:
            self._glancing_since = self._blocked_since = None
            self._no_glance_until = now + c.glance_pause_s
            return want
        return (0.0, 0.0, self._turn_rate(self._bearing_to(self.partner_xy_m)))

    def _note_partner(self, end_base: np.ndarray) -> None:
        """At the take: youBot_1's base in the odometry frame, after its retreat."""
        if self.odom is None:
            return
        pose = self.odom.pose
        ahead = float(end_base[0]) + self.c.partner_base_behind_end_m + self.c.retreat_m
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        self.partner_xy_m = np.array([pose.x_m + c * ahead - s * float(end_base[1]),
                                      pose.y_m + s * ahead + c * float(end_base[1])])

    def _timeout(self, now: float) -> None:
        if self.phase == "align_wall":
            self._enter("search_object", now)
        elif self.phase == "clear_place":
            self._enter("done", now)  # as far as it got: a courtesy, not part of the task
        elif self.phase in ("wait_grasped", "wait_left"):
            self._fail(f"timeout after {self.phases[self.phase].timeout_s:g} s, still holding "
                       "the object", now)
        elif self.phase in TRACKING and self._seen == 0 and now - self._last_seen_t > self.c.lost_s:
            self._fail(f"lost the target: not seen for {now - self._last_seen_t:.1f} s "
                       f"(timeout after {self.phases[self.phase].timeout_s:g} s)", now)
        elif now - self._kept_clear_s < 1.0:
            self._fail(f"timeout after {self.phases[self.phase].timeout_s:g} s: youbot1 is in "
                       "the way (kept clear of where it stands)", now)
        else:
            self._fail(f"timeout after {self.phases[self.phase].timeout_s:g} s", now)

    def _arm_wait(self, now: float, then: str):
        state, reason = self._goal_state()
        if state == "done":
            self._enter(then, now)
        elif state == "failed":
            self._fail(f"arm goal {self._goal.name} failed: {reason}", now)
        return (0.0, 0.0, 0.0), {}

    # youBot_1 ----------------------------------------------------------------------------
    def _run_init(self, now):
        return self._arm_wait(now, "align_wall" if self.robot == "youbot1" else "wait_view")

    def _run_align_wall(self, now):
        c = self.c
        valid = [d for d in self.wall_depth or () if d is not None]
        if self._stage == 0 and len(valid) == 1 and valid[0] < c.wall_near_m \
                and self.odom is not None:
            # One point on a near wall, the other closer than the depth minimum: this wall is
            # too near to align with. Turn away from it, then look for another.
            self._stage, self._turn_from = 1, self.odom.pose.yaw_rad
        if self._stage == 1:
            turned = abs(math.remainder(self.odom.pose.yaw_rad - self._turn_from, 2 * math.pi))
            if turned < c.wall_turn_away_rad:
                return (0.0, 0.0, c.search_omega_radps), {"e_d_m": None}
            self._stage = 0
        if len(valid) < 2:
            # No wall within the depth range here: turn until one is.
            return (0.0, 0.0, c.search_omega_radps), {"e_d_m": None}
        left, right = self.wall_depth
        e_d = right - left
        omega = self.ch_d.update(e_d, self.wall_depth_stamp)
        if self._held_for(abs(e_d) < c.align_tol_m, now, c.hold_s):
            self._enter("search_object", now)
        return (0.0, 0.0, omega), {"e_d_m": e_d}

    def _run_search_object(self, now):
        c = self.c
        blob = self._blob()
        self._seen_update(blob is not None and blob.area_px >= c.min_blob_area_px, now)
        if self._seen >= 2:
            pose = self._goal.name if self._goal else "search"
            self._enter("approach_far" if pose == "search" else "approach_near", now)
            return (0.0, 0.0, 0.0), {}
        turn_s = 2.0 * math.pi / c.search_omega_radps
        if self._stage == 0:
            self._turn_sign = self._laser_turn_sign()
            self._stage = 1
        if self._stage == 1 and now - self.phase_since > turn_s:
            self._send_goal("approach", None, now)  # second turn: look at the near floor
            self._stage = 2
        if self._stage == 2 and now - self.phase_since > 2.0 * turn_s:
            self._send_goal("search", None, now)  # too far to see: drive towards the laser's
            self._stage = 3  # narrow return, looking ahead
        if self._stage == 3:
            twist = self._towards_narrow_return()
            if twist is not None:
                return twist, {}
        return (0.0, 0.0, self._turn_sign * c.search_omega_radps), {}

    def _towards_narrow_return(self) -> tuple[float, float, float] | None:
        """Turn to the laser's nearest narrow return, then drive at it while it is farther
        than ``object_drive_stop_m`` and nothing else is nearer ahead; None without one (or
        once there)."""
        c = self.c
        n = self._narrow_return()
        if n is None or n[1] < c.object_drive_stop_m:
            return None
        bearing, rng = n
        ahead = self._laser_ahead_m()  # nothing else nearer in the way
        return self._turn_then_drive(bearing, ahead is not None and ahead >= rng - 0.05)

    def _approach(self, now, target_x_m: float, next_phase: str, stop_px: tuple[float, float]):
        c = self.c
        blob = self._blob()
        self._seen_update(blob is not None and blob.area_px >= c.min_blob_area_px, now)
        if blob is None:
            if now - self._last_seen_t > c.lost_s:
                self._send_goal("search", None, now)
                self._enter("search_object", now)
            return (0.0, 0.0, 0.0), {"e_x_px": None, "e_y_px": None}
        ref = self._project_base(np.array([target_x_m, 0.0, c.object_centre_height_m]))
        if ref is None:
            return (0.0, 0.0, 0.0), {}
        cx, cy = blob.centroid_px
        self._ref_px = (float(ref[0]), float(ref[1]))
        e_x, e_y = ref[0] - cx, ref[1] - cy
        t = self.obj.stamp
        v_t = self.ch_x.update(e_x, t)
        v_l = self.ch_y.update(e_y, t)
        if self._held_for(abs(e_x) < stop_px[0] and abs(e_y) < stop_px[1], now, c.stop_hold_s):
            self._enter(next_phase, now)
            return (0.0, 0.0, 0.0), {"e_x_px": e_x, "e_y_px": e_y}
        return (v_l, v_t, 0.0), {"e_x_px": e_x, "e_y_px": e_y}

    def _run_approach_far(self, now):
        c = self.c
        (v_l, v_t, w), err = self._approach(now, c.far_handover_x_m, "look_down",
                                            (c.far_tol_px, c.far_tol_px))
        return (self._bump_guard(v_l), v_t, w), err

    def _bump_guard(self, v_l: float) -> float:
        """youBot_1 on its way to the object (still over 0.8 m ahead): no driving on while
        the laser shows anything within ``bump_guard_m`` ahead (youBot_2, a wall)."""
        ahead = self._laser_ahead_m()
        return min(v_l, 0.0) if ahead is not None and ahead < self.c.bump_guard_m else v_l

    def _run_look_down(self, now):
        """Arm to the approach pose; then creep straight on (odometry) until the blob shows.

        The search pose sees the floor from about 1 m ahead, the approach pose up to about
        0.8 m: approach_far leaves the object centred (|e_x| small) at the handover distance,
        and the creep covers the gap in between, open loop but short.
        """
        c = self.c
        if self._stage == 0:
            state, reason = self._goal_state()
            if state == "failed":
                self._fail(f"arm goal approach failed: {reason}", now)
            elif state == "done":
                self._stage = 1
                self._odom_start = self.odom.pose if self.odom else None
            return (0.0, 0.0, 0.0), {}
        blob = self._blob()
        self._seen_update(blob is not None and blob.area_px >= c.min_blob_area_px, now)
        if self._seen >= 2:
            self._enter("approach_near", now)
            return (0.0, 0.0, 0.0), {}
        crept = self._moved_m()
        if crept is not None and crept > c.creep_max_m:
            self._send_goal("search", None, now)
            self._enter("search_object", now)
            return (0.0, 0.0, 0.0), {}
        return (self._bump_guard(c.creep_speed_mps), 0.0, 0.0), {}

    def _run_approach_near(self, now):
        c = self.c
        target_x = FRONT_X_M + c.stop_gap_m + c.object_radius_m
        return self._approach(now, target_x, "grasp", (c.stop_ex_px, c.stop_ey_px))

    def _run_grasp(self, now):
        c = self.c
        if self._stage == 0:
            target = self._object_base()
            if target is None:
                self._fail("object not in view for the grasp", now)
                return (0.0, 0.0, 0.0), {}
            self._target = target
            self._send_goal("pre_grasp", target, now)
            self._stage = 1
        state, reason = self._goal_state()
        if state == "failed":
            self._fail(f"arm goal {self._goal.name} failed: {reason}", now)
        elif state == "done":
            if self._stage == 1:
                self._send_goal("grasp", self._target, now)
                self._stage = 2
            elif self._stage == 2:
                self._send_goal("lift", None, now)
                self._stage = 3
            else:
                self._enter("back_off", now)
        del c
        return (0.0, 0.0, 0.0), {}

    def _run_back_off(self, now):
        c = self.c
        if self.odom is not None and self._odom_start is None:
            self._odom_start = self.odom.pose
        d = self._moved_m()
        if d is not None and d >= c.back_off_m:
            self._enter("present", now)
            return (0.0, 0.0, 0.0), {}
        return (-c.back_off_speed_mps, 0.0, 0.0), {}

    def _run_present(self, now):
        return self._arm_wait(now, "search_partner")

    def _track_marker(self, text: str, now: float, lost_phase: str) -> m.Marker | None:
        """The marker ``text`` of the latest frame; unseen for ``lost_s``: to ``lost_phase``."""
        mk = self._marker(text)
        self._seen_update(mk is not None, now)
        if mk is None and now - self._last_seen_t > self.c.lost_s:
            self._enter(lost_phase, now)
        return mk

    def _run_search_partner(self, now):
        """Turn about z; after the first full turn without the code, go back to where it
        started and turn there; after each full turn after that, move to a new vantage
        point: ahead by ``explore_step_m`` (odometry) if the laser shows free space there."""
        self._check_holding(now)
        self._seen_update(self._marker(self.c.partner_marker) is not None, now)
        if self._seen >= 2:
            self._enter("align_partner", now)
            return (0.0, 0.0, 0.0), {}
        away = self._sweep_guard()
        if away is not None:  # the held object would swing into something: step away first
            if self._turn_start is not None:
                self._turn_start += self._dt_s  # the turn pauses
            return away, {}
        ahead = self._laser_ahead_m()
        if not self._homing:
            twist = self._turn_and_step(now, ahead is not None and ahead > self.c.explore_free_m,
                                        1.0)
            if self._stage != 1 or self._went_home:
                return twist, {}
            self._went_home = self._homing = True  # the first full turn found nothing
        home = self._go_home(ahead)
        if home is not None:
            return home, {}
        self._homing, self._stage, self._turn_start = False, 0, now  # turn again there
        return (0.0, 0.0, self.c.search_omega_radps), {}

    def _go_home(self, ahead_m: float | None) -> tuple[float, float, float] | None:
        """youBot_1's twist back to where it started (the odometry origin: youBot_2 faces that
        place, the task's set-up), turning towards it first; None once there (within
        ``home_tol_m``) or when the laser shows less than ``explore_free_m`` ahead on the
        way."""
        c = self.c
        if self.odom is None:
            return None
        dist = math.hypot(self.odom.pose.x_m, self.odom.pose.y_m)
        if dist < c.home_tol_m:
            return None
        return self._turn_then_drive(self._bearing_to((0.0, 0.0)),
                                     ahead_m is not None and ahead_m >= min(dist, c.explore_free_m))

    def _sweep_guard(self) -> tuple[float, float, float] | None:
        """youBot_1 turning with the object held out: the twist that steps straight away from
        the nearest laser return inside the circle the object sweeps (``sweep_radius_m`` about
        the base centre; out to ``sweep_radius_m + sweep_margin_m`` once stepping), or None
        when that circle is free."""
        if self.laser is None:
            return None
        c = self.c
        _, _, pts = self._laser_returns()
        dist = np.linalg.norm(pts, axis=1)
        radius = c.sweep_radius_m + (c.sweep_margin_m if self._stepping_away else 0.0)
        if not dist.size or dist.min() >= radius:
            self._stepping_away = False
            return None
        self._stepping_away = True
        nearest = pts[int(np.argmin(dist))]
        v = -c.back_off_speed_mps * nearest / float(np.linalg.norm(nearest))
        return (float(v[0]), float(v[1]), 0.0)

    def _turn_and_step(self, now, free_ahead: bool, blocked_turn: float):
        """The search pattern: a full turn about z, then ``explore_step_m`` ahead (odometry)
        while ``free_ahead``; when blocked at once, ``blocked_turn`` of a turn before the next
        try. Returns the twist."""
        c = self.c
        turn_s = 2.0 * math.pi / c.search_omega_radps
        if self._stage == 0:  # turning
            if self._turn_start is None:
                self._turn_start = now
            if now - self._turn_start < turn_s:
                return (0.0, 0.0, c.search_omega_radps)
            self._stage = 1
            self._odom_start = self.odom.pose if self.odom else None
        if self._stage == 1:  # stepping ahead while it is free
            moved = self._moved_m() or 0.0
            if moved < c.explore_step_m and free_ahead:
                return (c.back_off_speed_mps, 0.0, 0.0)
            self._stage = 0
            self._turn_start = now if moved >= c.explore_step_m else \
                now - turn_s * (1.0 - blocked_turn)
        return (0.0, 0.0, c.search_omega_radps)

    def _laser_returns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The latest scan's valid returns off youBot_1's own body: ranges (m), beam angles
        (rad, CCW from ahead) and the points in base_link (m, (N, 2)). The widest beams see
        the chassis and its wheels: returns within the footprint and ``self_margin_m`` are
        dropped."""
        c = self.c
        r, ang = self._scan_arrays()
        ok = (r > c.laser_self_m) & (r < self.laser.range_max_m)
        r, ang = r[ok], ang[ok]
        pts = LASER_XY_M + np.c_[r * np.cos(ang), r * np.sin(ang)]
        own = np.all(np.abs(pts) <= CHASSIS_SIZE_M[:2] / 2.0 + c.self_margin_m, axis=1)
        return r[~own], ang[~own], pts[~own]

    def _laser_ahead_m(self, bearing_rad: float = 0.0) -> float | None:
        """Nearest laser return within +-15 deg of ``bearing_rad`` (CCW from straight ahead,
        m), None without a scan."""
        if self.laser is None:
            return None
        r, ang, _ = self._laser_returns()
        off = np.abs(np.remainder(ang - bearing_rad + math.pi, 2 * math.pi) - math.pi)
        sel = r[off < math.radians(15.0)]
        return float(sel.min()) if sel.size else self.laser.range_max_m

    def _check_holding(self, now) -> None:
        """Fail when the arm reports the held object lost: the arm fails the latest goal
        (here `present`, sent in an earlier phase) when the grip goes."""
        st = self.arm_status.get(self._last_goal_id)
        if st is not None and st.state == "failed":
            self._fail(f"arm: {st.reason}", now)

    def _run_align_partner(self, now):
        c = self.c
        self._check_holding(now)
        mk = self._track_marker(c.partner_marker, now, "search_partner")
        if mk is None:
            return (0.0, 0.0, 0.0), {"e_x_px": None, "e_d_m": None}
        t = self.markers.stamp
        e_x, e_d, _ = self._marker_errors(mk)
        v_t = self.ch_xp.update(e_x, t)
        omega = self.ch_dp.update(e_d, t) if e_d is not None else 0.0
        # The distance from the top edge's two corners, the decoder's most precise.
        depths = [d for d in mk.corner_depth_m[:2] if d is not None]
        if depths:
            v_l = self.ch_zp.update(float(np.mean(depths)) - c.partner_distance_m, t)
        else:  # closer than the depth range (or beyond it): the code's size tells which
            v_l = -c.back_off_speed_mps if mk.area_px > c.partner_close_area_px else \
                c.back_off_speed_mps
        ok = e_d is not None and abs(e_d) < c.align_tol_m and abs(e_x) < c.partner_ex_tol_px
        if self._held_for(ok, now, c.hold_s):
            self._words_out.append("view")
            self._enter("wait_grasped", now)
            return (0.0, 0.0, 0.0), {"e_x_px": e_x, "e_d_m": e_d}
        return (v_l, v_t, omega), {"e_x_px": e_x, "e_d_m": e_d}

    def _run_wait_grasped(self, now):
        self._check_holding(now)
        if "grasped" in self.words_in:
            self._enter("release", now)  # the only way to the release: after "grasped"
        return (0.0, 0.0, 0.0), {}

    def _run_release(self, now):
        state, reason = self._goal_state()
        if state == "done":
            self._words_out.append("left")
            self._enter("retreat", now)
        elif state == "failed":
            self._fail(f"arm goal release failed: {reason}", now)
        return (0.0, 0.0, 0.0), {}

    def _drive_back(self, now, distance_m: float, then: str):
        if self.odom is not None and self._odom_start is None:
            self._odom_start = self.odom.pose
        d = self._moved_m()
        if d is not None and d >= distance_m:
            self._enter(then, now)
            return (0.0, 0.0, 0.0), {}
        return (-self.c.back_off_speed_mps, 0.0, 0.0), {}

    def _run_retreat(self, now):
        return self._drive_back(now, self.c.retreat_m, "stow")

    def _run_stow(self, now):
        return self._arm_wait(now, "clear_place" if self.robot == "youbot1" else "done")

    def _run_done(self, now):
        return (0.0, 0.0, 0.0), {}

    # youBot_2 ----------------------------------------------------------------------------
    def _run_wait_view(self, now):
        if "view" in self.words_in:
            self._enter("approach_object", now)
        return (0.0, 0.0, 0.0), {}

    def _camera_point(self, u_px: float, v_px: float, depth_m: float) -> np.ndarray | None:
        """Base-frame point of pixel (u, v) at z-depth ``depth_m`` (camera frame)."""
        if self.joints is None or self.info is None:
            return None
        i = self.info
        p_cam = np.array([(u_px - i.cx_px) / i.fx_px, (v_px - i.cy_px) / i.fy_px, 1.0]) * depth_m
        return (T_base_camera(self.robot, self.joints.arm_q_rad) @ np.array([*p_cam, 1.0]))[:3]

    def _measure_height(self, blob) -> None:
        """While the end face is beyond the depth minimum: its centre's height, from the
        blob's lower edge (the face's lowest point) at the blob's depth, plus the radius."""
        if blob.depth_m is None:
            return
        x, y, w, hgt = blob.bbox_px
        p = self._camera_point(x + (w - 1) / 2.0, y + hgt - 0.5, blob.depth_m)
        if p is not None:
            self._heights = (self._heights + [float(p[2]) + self.c.object_radius_m])[-15:]
            self.obj_height_m = float(np.median(self._heights))

    def _end_face(self, blob) -> np.ndarray | None:
        """The held object's end-face centre in base_link, from its blob's lower edge (the face
        is a disc of the known radius, at the measured height)."""
        if self.joints is None or self.info is None:
            return None
        h = self.obj_height_m if self.obj_height_m is not None else self.c.handover_height_m
        x, y, w, hgt = blob.bbox_px
        T = T_base_camera(self.robot, self.joints.arm_q_rad)
        origin, direction = pixel_ray_base(T, self.info, x + (w - 1) / 2.0, y + hgt - 0.5)
        hit = ray_plane_z(origin, direction, h - self.c.object_radius_m)
        if hit is None:
            return None
        return np.array([hit[0], hit[1], h])

    def _run_approach_object(self, now):
        c = self.c
        blob = self._blob()
        self._seen_update(blob is not None and blob.area_px >= c.min_blob_area_px, now)
        if blob is None:
            return (0.0, 0.0, 0.0), {"e_x_px": None, "e_y_px": None}
        self._measure_height(blob)
        h = self.obj_height_m if self.obj_height_m is not None else c.handover_height_m
        ref = self._project_base(np.array([c.take_end_x_m, 0.0, h - c.object_radius_m]))
        if ref is None:
            return (0.0, 0.0, 0.0), {}
        x, y, w, hgt = blob.bbox_px
        self._ref_px = (float(ref[0]), float(ref[1]))
        e_x = ref[0] - (x + (w - 1) / 2.0)
        e_y = ref[1] - (y + hgt - 0.5)
        t = self.obj.stamp
        v_t = self.ch_x.update(e_x, t)
        v_l = self.ch_y.update(e_y, t)
        near = abs(e_x) < c.take_tol_px and abs(e_y) < c.take_tol_px
        if self._held_for(near, now, c.stop_hold_s):
            self._enter("take", now)
            return (0.0, 0.0, 0.0), {"e_x_px": e_x, "e_y_px": e_y}
        return (v_l, v_t, 0.0), {"e_x_px": e_x, "e_y_px": e_y}

    def _fingers_pressing(self) -> bool:
        """Both fingers stalled closing (the gripper reports no force): on the object, since
        the take's grasp judgement (the arm's) found it between the pads."""
        return self.joints is not None and all(self.joints.finger_stalled)

    def _run_take(self, now):
        c = self.c
        if self._stage == 0:
            blob = self._blob()
            end = self._end_face(blob) if blob is not None else None
            if end is None:
                self._fail("the held object is not in view for the take", now)
                return (0.0, 0.0, 0.0), {}
            self._send_goal("take", end, now)
            self._note_partner(end)
            self._stage = 1
        state, reason = self._goal_state()
        if self._stage == 1:
            if state == "failed":
                self._take_tries += 1
                if self._take_tries > c.take_retries:
                    self._fail(f"arm goal take failed {self._take_tries} times: {reason}", now)
                else:  # a miss: youBot_1 still holds it; open, back off, approach again
                    self._send_goal("search", None, now)
                    self._stage = 3
                    self._odom_start = self.odom.pose if self.odom else None
                    return (0.0, 0.0, 0.0), {}
            elif state == "done":
                self._stage = 2
                self._hold_since = None
        if self._stage == 2:  # "grasped" only after the fingers held for the settling time
            if self._held_for(self._fingers_pressing(), now, c.grasped_settle_s):
                self._words_out.append("grasped")
                self._enter("wait_left", now)
        if self._stage == 3:  # retrying: arm out of the way first, then back off
            if state == "failed":
                self._fail(f"arm goal search failed after a missed take: {reason}", now)
            elif state == "done":
                moved = self._moved_m() or 0.0
                if moved < c.take_back_off_m:
                    return (-c.back_off_speed_mps, 0.0, 0.0), {}
                self._enter("approach_object", now)
        return (0.0, 0.0, 0.0), {}

    def _run_wait_left(self, now):
        self._check_holding(now)
        if "left" in self.words_in:  # youBot_2 moves away only after "left"
            self._enter("back_away", now)
        return (0.0, 0.0, 0.0), {}

    def _run_back_away(self, now):
        self._check_holding(now)
        return self._drive_back(now, self.c.back_off2_m, "carry")

    def _run_carry(self, now):
        return self._arm_wait(now, "search_place")

    def _marker(self, text: str) -> m.Marker | None:
        if self.markers is None:
            return None
        return next((mk for mk in self.markers.markers if mk.text == text), None)

    def _run_search_place(self, now):
        """Turn about z; after each full turn without the code, step ahead by
        ``explore_step_m`` where the depth image shows free floor (else a quarter turn)."""
        c = self.c
        self._check_holding(now)
        self._seen_update(self._marker(c.place_marker) is not None, now)
        if self._seen >= 2:
            self._enter("align_place", now)
            return (0.0, 0.0, 0.0), {}
        free = self.floor_ahead_m is not None and self.floor_ahead_m >= c.explore_free_depth_m
        return self._turn_and_step(now, free, 0.25), {}

    def _marker_errors(self, mk: m.Marker):
        """(e_x px, e_d m or None, mean corner depth m or None) of a marker. Corners are TL,
        TR, BR, BL: e_d = depth(TR) - depth(TL), p2 - p1 of eq. 4, the top edge's two
        corners being the decoder's most precise (finder patterns)."""
        left, right = mk.corner_depth_m[0], mk.corner_depth_m[1]
        ref_u = self.info.width / 2.0 - 0.5 if self.info else 159.5
        self._ref_px = (ref_u, None)
        e_x = ref_u - mk.centroid_px[0]
        e_d = None if left is None or right is None else float(right - left)
        depths = [d for d in mk.corner_depth_m if d is not None]
        return e_x, e_d, (float(np.mean(depths)) if depths else None)

    def _run_align_place(self, now):
        c = self.c
        self._check_holding(now)
        mk = self._track_marker(c.place_marker, now, "search_place")
        if mk is None:
            return (0.0, 0.0, 0.0), {"e_x_px": None, "e_d_m": None}
        t = self.markers.stamp
        e_x, e_d, depth = self._marker_errors(mk)
        v_t = self.ch_xp.update(e_x, t)
        omega = self.ch_dp.update(e_d, t) if e_d is not None else 0.0
        v_l = self.ch_zp.update(depth - c.place_align_distance_m, t) if depth is not None \
            else 0.0
        ok = e_d is not None and abs(e_d) < c.align_tol_m and abs(e_x) < c.partner_ex_tol_px
        if self._held_for(ok, now, c.hold_s):
            self._enter("approach_place", now)
            return (0.0, 0.0, 0.0), {"e_x_px": e_x, "e_d_m": e_d}
        return (v_l, v_t, omega), {"e_x_px": e_x, "e_d_m": e_d}

    def _run_approach_place(self, now):
        """The longitudinal law on the code's depth (Figure 15), and (not in the paper) a
        lateral one on the spot's offset, which the arm's reach for a straight-down set-down
        does not allow beyond a few cm (the alignment leaves up to 12 px of e_x)."""
        c = self.c
        self._check_holding(now)
        mk = self._track_marker(c.place_marker, now, "search_place")
        if mk is None:
            return (0.0, 0.0, 0.0), {"e_z_m": None}
        t = self.markers.stamp
        e_x, e_d, depth = self._marker_errors(mk)
        spot = self.place_spot_base(mk)
        if spot is None:
            return (0.0, 0.0, 0.0), {"e_x_px": e_x, "e_d_m": e_d}
        e_z = float(spot[0]) - c.place_reach_x_m
        e_lat = float(spot[1])
        v_l = self.ch_zp.update(e_z, t)
        v_t = max(-c.place_lateral_max_mps, min(c.place_lateral_max_mps,
                                                c.place_lateral_kp * e_lat))
        omega = self.ch_dp.update(e_d, t) if e_d is not None else 0.0
        ok = abs(e_z) < c.place_depth_tol_m and abs(e_lat) < c.place_lateral_tol_m
        if self._held_for(ok, now, c.hold_s):
            self._place_marker = mk
            self._enter("place", now)
            return (0.0, 0.0, 0.0), {"e_x_px": e_x, "e_d_m": e_d, "e_z_m": e_z}
        return (v_l, v_t, omega), {"e_x_px": e_x, "e_d_m": e_d, "e_z_m": e_z}

    def place_spot_base(self, mk: m.Marker) -> np.ndarray | None:
        """The set-down spot in base_link: ``place_spot_from_board_m`` in front of the code's
        centre (from its centroid and corner depths) along the code's normal (from its top
        corners' depths; straight back towards the robot without them), on the floor."""
        _, _, depth = self._marker_errors(mk)
        centre = None if depth is None else self._camera_point(*mk.centroid_px, depth)
        if centre is None:
            return None
        normal = np.array([-1.0, 0.0])
        d_tl, d_tr = mk.corner_depth_m[0], mk.corner_depth_m[1]
        if d_tl is not None and d_tr is not None:
            tl = self._camera_point(*mk.corners_px[0], d_tl)
            tr = self._camera_point(*mk.corners_px[1], d_tr)
            along = (tr - tl)[:2]
            length = float(np.linalg.norm(along))
            if length > 0.05:
                normal = np.array([-along[1], along[0]]) / length
                if normal @ centre[:2] > 0.0:  # the side the robot is on
                    normal = -normal
        xy = centre[:2] + self.c.place_spot_from_board_m * normal
        return np.array([xy[0], xy[1], 0.0])

    def _remember_place(self) -> None:
        """youBot_1: where the set-down spot is (odometry frame), whenever the code shows."""
        mk = self._marker(self.c.place_marker)
        if mk is None or self.odom is None:
            return
        spot = self.place_spot_base(mk)
        if spot is None:
            return
        pose = self.odom.pose
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        self.place_spot_odom = np.array([pose.x_m + c * spot[0] - s * spot[1],
                                         pose.y_m + s * spot[0] + c * spot[1]])

    def _run_clear_place(self, now):
        """youBot_1, done: it moves sideways (youBot_2 is in front of it; the laser covers
        both sides), so that youBot_2 finds the way to the place free: ``clear_side_m`` at
        least, to the side that takes it further from the set-down spot if it saw the spot on
        the way (and on until it is ``clear_place_m`` from it), else to the freer side. It
        stops early where the laser shows less than ``explore_free_m`` free on that side."""
        c = self.c
        if self.odom is None:
            self._enter("done", now)
            return (0.0, 0.0, 0.0), {}
        pose = self.odom.pose
        here = np.array([pose.x_m, pose.y_m])
        spot = self.place_spot_odom
        if self._stage == 0:  # choose the side, once
            if spot is not None:
                left = np.array([-math.sin(pose.yaw_rad), math.cos(pose.yaw_rad)])
                self._side = 1.0 if float(left @ (here - spot)) >= 0.0 else -1.0
            else:
                free_l = self._laser_ahead_m(math.pi / 2) or 0.0
                free_r = self._laser_ahead_m(-math.pi / 2) or 0.0
                self._side = 1.0 if free_l >= free_r else -1.0
            self._odom_start = pose
            self._stage = 1
        far = (self._moved_m() or 0.0) >= c.clear_side_m and (
            spot is None or float(np.linalg.norm(here - spot)) >= c.clear_place_m)
        free = self._laser_ahead_m(self._side * math.pi / 2)
        if far or free is None or free < c.explore_free_m:
            self._enter("done", now)  # clear, or blocked: as far as it goes
            return (0.0, 0.0, 0.0), {}
        return (0.0, self._side * c.back_off_speed_mps, 0.0), {}

    def _run_place(self, now):
        if self._stage == 0:
            mk = self._marker(self.c.place_marker) or getattr(self, "_place_marker", None)
            spot = self.place_spot_base(mk) if mk is not None else None
            if spot is None:
                self._fail("the place code's depth is not known for the place", now)
                return (0.0, 0.0, 0.0), {}
            self._send_goal("place", spot, now)
            self._stage = 1
        return self._arm_wait(now, "leave")

    def _run_leave(self, now):
        return self._drive_back(now, self.c.retreat_m, "stow")

    def _run_failed(self, now):
        return (0.0, 0.0, 0.0), {}


def pixel_depth_points(info: m.CameraInfo, c: ServoConfig) -> tuple[tuple[int, int], ...]:
    """The two depth-image points (u, v) of the wall alignment: left, right."""
    v = int(round(c.wall_row_frac * (info.height - 1)))
    return ((int(round(c.wall_col_frac * (info.width - 1))), v),
            (int(round((1.0 - c.wall_col_frac) * (info.width - 1))), v))


__all__ = ["Agent", "Output", "PhaseSpec", "pixel_depth_points", "pixel_ray_base"]
