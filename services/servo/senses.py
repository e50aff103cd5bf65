"""What one robot knows of the world: its latest sensor-derived messages and the geometry on them.

Pure: no I/O and no decisions. The servo service feeds it (``on_*``); the behaviour trees'
leaves read it. Everything is in the robot's own frames: ``base_link`` (x ahead, y left, z up,
on the floor under the chassis centre), the camera from the joint angles and the mounts of
:mod:`protocol.robot`, and the odometry frame (where the robot started, by dead reckoning; on
youBot_1 corrected by matching each laser scan against its map, :func:`.mapping.match_scan`).
"""

from __future__ import annotations

import math

import numpy as np

from protocol import messages as m
from protocol.robot import CHASSIS_SIZE_M, T_base_camera, mounts

from .geometry import object_on_floor, pixel_ray_base, ray_plane_z

FRONT_X_M = float(CHASSIS_SIZE_M[0]) / 2.0
"""The front bumper's x in base_link (the 0.58 m long chassis is centred)."""
LASER_XY_M = mounts("youbot1").T_base_laser[:2, 3].copy()
"""youBot_1's laser in base_link (m)."""
LASER_SELF_M = 0.08
"""Laser returns nearer than this are the robot's own chassis."""
SELF_MARGIN_M = 0.03
"""Laser returns within the chassis footprint (wheels included) and this margin are the
robot's own body."""

Twist = tuple[float, float, float]
"""v_long (m/s), v_trans (m/s), omega (rad/s) in base_link."""


class Senses:
    """One robot's latest inputs (``None`` until the first arrives) and geometry on them."""

    def __init__(self, robot: str) -> None:
        self.robot = robot
        self.obj: m.PerceptionObject | None = None
        self.markers: m.PerceptionMarkers | None = None
        self.joints: m.JointState | None = None
        self.odom: m.Odometry | None = None
        self.odom_correction: tuple[float, float, float] = (0.0, 0.0, 0.0)
        """The correction applied to odometry's pose (x m, y m, yaw rad: the corrected pose is
        this transform composed with odometry's): kept by the scan matching, identity without."""
        self.info: m.CameraInfo | None = None
        self.laser: m.LaserScan | None = None
        self.depth_mm: np.ndarray | None = None
        """The latest depth image (mm, 0 = no return), None before one of the camera's size."""
        self.depth_stamp = -1.0
        self.wall_depth: tuple[float | None, float | None] | None = None
        """Depth (m, None if invalid) at the wall alignment's two image points: left, right."""
        self.wall_depth_stamp = -1.0
        self.floor_ahead_m: float | None = None
        """The nearest valid depth in the lowest image rows' centre (m), None if invalid."""
        self.arm_status: dict[int, m.ArmStatus] = {}
        self.words: list[str] = []
        """The partner's words heard so far, in order."""

    # -- inputs -------------------------------------------------------------------------------
    def on_object(self, msg: m.PerceptionObject) -> None:
        self.obj = msg

    def on_markers(self, msg: m.PerceptionMarkers) -> None:
        self.markers = msg

    def on_joints(self, msg: m.JointState) -> None:
        self.joints = msg

    def on_odom(self, msg: m.Odometry) -> None:
        self.odom = msg

    def on_camera_info(self, msg: m.CameraInfo) -> None:
        self.info = msg

    def on_laser(self, msg: m.LaserScan) -> None:
        self.laser = msg

    def on_arm_status(self, msg: m.ArmStatus) -> None:
        self.arm_status[msg.goal_id] = msg

    def on_word(self, word: str) -> None:
        self.words.append(word)

    def on_wall_depth(self, stamp: float, left_m: float | None, right_m: float | None) -> None:
        self.wall_depth = (left_m, right_m)
        self.wall_depth_stamp = stamp

    def on_floor_ahead(self, depth_m: float | None) -> None:
        self.floor_ahead_m = depth_m

    def on_depth(self, depth_mm: np.ndarray, stamp: float) -> None:
        self.depth_mm, self.depth_stamp = depth_mm, stamp

    def stale_inputs(self, now_s: float, max_age_s: float) -> list[str]:
        """The streams the base's motion acts on that have come and are now older than
        ``max_age_s`` at sim time ``now_s``: odometry, the camera's perception results (blob
        and codes), and youBot_1's laser. (One that never came is not listed: the leaves that
        need it wait for it.)"""
        streams = {"odometry": self.odom, "perception object": self.obj,
                   "perception markers": self.markers}
        if self.robot == "youbot1":
            streams["laser"] = self.laser
        return [name for name, msg in streams.items()
                if msg is not None and now_s - msg.stamp > max_age_s]

    # -- the camera -----------------------------------------------------------------------------
    def T_base_camera(self) -> np.ndarray | None:
        if self.joints is None:
            return None
        return T_base_camera(self.robot, self.joints.arm_q_rad)

    def blob(self) -> m.BlobDetection | None:
        """The blob of the latest frame, or None."""
        return self.obj.blob if self.obj is not None else None

    def marker(self, text: str) -> m.Marker | None:
        """The code reading ``text`` in the latest frame, or None."""
        if self.markers is None:
            return None
        return next((mk for mk in self.markers.markers if mk.text == text), None)

    def camera_point(self, u_px: float, v_px: float, depth_m: float) -> np.ndarray | None:
        """Base-frame point (m) of pixel (u, v) at z-depth ``depth_m`` (camera frame)."""
        T = self.T_base_camera()
        if T is None or self.info is None:
            return None
        i = self.info
        p_cam = np.array([(u_px - i.cx_px) / i.fx_px, (v_px - i.cy_px) / i.fy_px, 1.0]) * depth_m
        return (T @ np.array([*p_cam, 1.0]))[:3]

    def in_camera(self, p_base: np.ndarray) -> np.ndarray | None:
        """A base-frame point (m) in the camera's optical frame (z = its depth, m), None
        before the camera pose is known."""
        T = self.T_base_camera()
        if T is None:
            return None
        return (np.linalg.inv(T) @ np.array([*p_base, 1.0]))[:3]

    def project(self, p_base: np.ndarray) -> tuple[float, float] | None:
        """Pixel (u, v) of a base-frame point in the current camera pose (None behind it)."""
        p = self.in_camera(p_base)
        if p is None or self.info is None or p[2] <= 1e-3:
            return None
        i = self.info
        return i.fx_px * p[0] / p[2] + i.cx_px, i.fy_px * p[1] / p[2] + i.cy_px

    def image_centre_u_px(self) -> float | None:
        """The principal point's column (px), None before the camera info."""
        return None if self.info is None else float(self.info.cx_px)

    def object_on_floor(self, radius_m: float, centre_height_m: float) -> np.ndarray | None:
        """The upright cylinder's centre in base_link from the latest blob (None unseen)."""
        blob, T = self.blob(), self.T_base_camera()
        if blob is None or T is None or self.info is None:
            return None
        return object_on_floor(T, self.info, blob, radius_m, centre_height_m)

    def blob_foot_at_height(self, blob: m.BlobDetection, z_m: float) -> np.ndarray | None:
        """Where the ray through the middle of the blob's lower edge meets z = ``z_m`` (m)."""
        T = self.T_base_camera()
        if T is None or self.info is None:
            return None
        x, y, w, h = blob.bbox_px
        origin, direction = pixel_ray_base(T, self.info, x + (w - 1) / 2.0, y + h - 0.5)
        return ray_plane_z(origin, direction, z_m)

    # -- codes --------------------------------------------------------------------------------
    @staticmethod
    def marker_depth_m(mk: m.Marker) -> float | None:
        """The mean of the code's valid corner depths (m), None without one."""
        depths = [d for d in mk.corner_depth_m if d is not None]
        return float(np.mean(depths)) if depths else None

    def marker_pose(self, mk: m.Marker) -> tuple[np.ndarray, np.ndarray] | None:
        """(centre (3,), unit normal (2,) pointing out of the code towards the robot) in
        base_link, from the centroid and corner depths; the normal from the top corners'
        depths (straight back towards the robot without them). None without a depth."""
        depth = self.marker_depth_m(mk)
        centre = None if depth is None else self.camera_point(*mk.centroid_px, depth)
        if centre is None:
            return None
        normal = np.array([-1.0, 0.0])
        d_tl, d_tr = mk.corner_depth_m[0], mk.corner_depth_m[1]
        if d_tl is not None and d_tr is not None:
            tl = self.camera_point(*mk.corners_px[0], d_tl)
            tr = self.camera_point(*mk.corners_px[1], d_tr)
            along = (tr - tl)[:2]
            length = float(np.linalg.norm(along))
            if length > 0.05:
                normal = np.array([-along[1], along[0]]) / length
                if normal @ centre[:2] > 0.0:  # the side the robot is on
                    normal = -normal
        return centre, normal

    def spot_before_marker(self, mk: m.Marker, distance_m: float) -> np.ndarray | None:
        """The floor point ``distance_m`` in front of a code (base_link, m), None unknown."""
        pose = self.marker_pose(mk)
        if pose is None:
            return None
        centre, normal = pose
        xy = centre[:2] + distance_m * normal
        return np.array([xy[0], xy[1], 0.0])

    # -- the laser ----------------------------------------------------------------------------
    def laser_ranges_off_body(self) -> tuple[np.ndarray, np.ndarray]:
        """The latest scan's beam angles (rad, CCW from ahead) and ranges (m), every beam, with
        NaN for a return on the robot's own body (within the chassis footprint, wheels
        included, and ``SELF_MARGIN_M``): what the map may take in. (A return that moves with
        the robot would pin the scan matching to where it was.) Empty without a scan."""
        if self.laser is None:
            return np.zeros(0), np.zeros(0)
        scan = self.laser
        r = np.asarray(scan.ranges_m, dtype=float)
        ang = scan.angle_min_rad + np.arange(len(r)) * scan.angle_increment_rad
        pts = LASER_XY_M + np.c_[r * np.cos(ang), r * np.sin(ang)]
        with np.errstate(invalid="ignore"):
            own = (r > 0.0) & np.all(np.abs(pts) <= CHASSIS_SIZE_M[:2] / 2.0 + SELF_MARGIN_M,
                                     axis=1)
        return ang, np.where(own, np.nan, r)

    def laser_returns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The latest scan's valid returns off the robot's own body: ranges (m), beam angles
        (rad, CCW from ahead) and the points in base_link (m, (N, 2)). Empty without a scan."""
        if self.laser is None:
            return np.zeros(0), np.zeros(0), np.zeros((0, 2))
        ang, r = self.laser_ranges_off_body()
        with np.errstate(invalid="ignore"):
            ok = (r > LASER_SELF_M) & (r < self.laser.range_max_m)  # NaN (own body) fails
        r, ang = r[ok], ang[ok]
        return r, ang, LASER_XY_M + np.c_[r * np.cos(ang), r * np.sin(ang)]

    def laser_ahead_m(self, bearing_rad: float = 0.0, half_width_rad: float = math.radians(15)
                      ) -> float | None:
        """Nearest laser return within ``half_width_rad`` of ``bearing_rad`` (CCW from ahead,
        m from the laser; the range maximum when there is none), None without a scan."""
        if self.laser is None:
            return None
        r, ang, _ = self.laser_returns()
        off = np.abs(np.remainder(ang - bearing_rad + math.pi, 2 * math.pi) - math.pi)
        sel = r[off < half_width_rad]
        return float(sel.min()) if sel.size else self.laser.range_max_m

    def narrow_returns(self, max_range_m: float) -> list[tuple[float, float]]:
        """(beam angle rad CCW from ahead, range m) of every narrow laser return within
        ``max_range_m`` (a thin upright object: much nearer than the beams a few either side),
        the nearest first; one per object (the nearest beam of a run of such beams)."""
        if self.laser is None:
            return []
        scan = self.laser
        r = np.asarray(scan.ranges_m)
        ang = scan.angle_min_rad + np.arange(len(r)) * scan.angle_increment_rad
        valid = (r > LASER_SELF_M) & (r < max_range_m)
        far = np.where(r > 0.0, r, np.inf)  # 0: no return within the range maximum
        hits = [i for i in np.flatnonzero(valid)
                if far[max(0, i - 6)] - r[i] > 0.15 and far[min(len(r) - 1, i + 6)] - r[i] > 0.15]
        out: list[int] = []
        for i in hits:  # neighbouring beams on one object: keep its nearest
            if out and i - out[-1] <= 6 and abs(r[i] - r[out[-1]]) < 0.15:
                if r[i] < r[out[-1]]:
                    out[-1] = i
                continue
            out.append(i)
        return sorted(((float(ang[i]), float(r[i])) for i in out), key=lambda t: t[1])

    def narrow_return(self, max_range_m: float) -> tuple[float, float] | None:
        """The nearest of :meth:`narrow_returns`, None if there is none."""
        found = self.narrow_returns(max_range_m)
        return found[0] if found else None

    # -- odometry -----------------------------------------------------------------------------
    def pose_xy_yaw(self) -> tuple[float, float, float] | None:
        """(x m, y m, yaw rad) in the odometry frame (odometry's pose, corrected), None before
        odometry."""
        if self.odom is None:
            return None
        p = self.odom.pose
        cx, cy, cyaw = self.odom_correction
        c, s = math.cos(cyaw), math.sin(cyaw)
        return (cx + c * p.x_m - s * p.y_m, cy + s * p.x_m + c * p.y_m,
                math.remainder(cyaw + p.yaw_rad, 2 * math.pi))

    def correct_pose(self, pose_xy_yaw: tuple[float, float, float]) -> None:
        """From now on odometry's latest pose is taken to be ``pose_xy_yaw`` (a scan match's), and
        every later one moved by the same correction."""
        if self.odom is None:
            return
        p = self.odom.pose
        cyaw = math.remainder(pose_xy_yaw[2] - p.yaw_rad, 2 * math.pi)
        c, s = math.cos(cyaw), math.sin(cyaw)
        self.odom_correction = (pose_xy_yaw[0] - (c * p.x_m - s * p.y_m),
                                pose_xy_yaw[1] - (s * p.x_m + c * p.y_m), cyaw)

    def to_odom(self, p_base) -> np.ndarray | None:
        """A base_link point's (x, y) in the odometry frame (m), None before odometry."""
        pose = self.pose_xy_yaw()
        if pose is None:
            return None
        x, y, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([x + c * p_base[0] - s * p_base[1], y + s * p_base[0] + c * p_base[1]])

    def to_base(self, xy_odom) -> np.ndarray | None:
        """An odometry-frame point (m), or an (N, 2) array of them, in base_link (m), None
        before odometry."""
        pose = self.pose_xy_yaw()
        if pose is None:
            return None
        x, y, yaw = pose
        rel = np.asarray(xy_odom, dtype=float)[..., :2] - np.array([x, y])
        c, s = math.cos(yaw), math.sin(yaw)
        return np.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]],
                        axis=-1)

    def bearing_to(self, xy_odom) -> float | None:
        """Bearing (rad, CCW from ahead, in (-pi, pi]) of an odometry-frame point."""
        b = self.to_base(xy_odom)
        return None if b is None else math.atan2(b[1], b[0])

    def near_depth_m(self, box_px: tuple[int, int, int, int], percentile: float = 20.0
                     ) -> float | None:
        """A low ``percentile`` of the latest depth image's valid depths in the pixel box
        ``(x, y, w, h)``: the nearest surface there (m along the optical axis), None without
        a depth image of the camera's size or a valid depth in the box."""
        i, depth = self.info, self.depth_mm
        if i is None or depth is None or depth.shape != (i.height, i.width):
            return None
        x, y, w, h = (int(v) for v in box_px)
        x0, y0 = max(0, x), max(0, y)
        x1, y1 = min(i.width, x + max(1, w)), min(i.height, y + max(1, h))
        if x1 <= x0 or y1 <= y0:
            return None
        patch = depth[y0:y1, x0:x1]
        valid = patch[patch > 0]
        return None if not valid.size else float(np.percentile(valid, percentile)) / 1000.0

    def partner_box_empty(self, centre_odom: np.ndarray, half_m: float,
                          heights_m: tuple[float, ...], occupied_margin_m: float,
                          in_frame_frac: float, min_samples: int,
                          beyond_m: float = math.inf) -> bool | None:
        """Whether a box of sample points about an odometry-frame point (``half_m`` each way,
        at ``heights_m``) is free in the latest depth image: True when at least
        ``min_samples`` of them are seen through (a valid depth beyond them) and none is at or
        behind a surface, False when one is (even with the box partly in view), None when the
        box is not in view (less than ``in_frame_frac`` of it within the image's columns and
        beyond the depth minimum) or too few samples have a return. Only samples at most
        ``beyond_m`` deeper than the point (along the optical axis) are judged: a body
        standing at the point shows its near side nearer than that, so a surface only
        beyond (a wall behind the place) is not it."""
        i, depth, T = self.info, self.depth_mm, self.T_base_camera()
        centre = self.to_base(centre_odom)
        if i is None or depth is None or T is None or centre is None:
            return None
        if depth.shape != (i.height, i.width):
            return None
        g = np.linspace(-half_m, half_m, 7)
        gx, gy, gz = np.meshgrid(g, g, np.asarray(heights_m), indexing="ij")
        pts = np.c_[gx.ravel() + centre[0], gy.ravel() + centre[1], gz.ravel(),
                    np.ones(gx.size)]
        T_inv = np.linalg.inv(T)
        pc = (T_inv @ pts.T)[:3]
        z = pc[2]
        z_centre = float(T_inv[2] @ np.array([centre[0], centre[1], np.mean(heights_m), 1.0]))
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.floor(i.fx_px * pc[0] / z + i.cx_px + 0.5)
            v = np.floor(i.fy_px * pc[1] / z + i.cy_px + 0.5)
        in_frame = (z > i.depth_min_m) & (u >= 0) & (u < i.width)
        seen = in_frame & (v >= 0) & (v < i.height)
        meas = np.zeros(z.shape)
        meas[seen] = depth[v[seen].astype(int), u[seen].astype(int)] / 1000.0
        seen &= (meas > 0.0) & (z <= z_centre + beyond_m)
        if np.any(seen & (meas < z + occupied_margin_m)):
            return False
        if in_frame.mean() < in_frame_frac:
            return None  # not all in view: the part outside may hold the partner
        return True if int(seen.sum()) >= min_samples else None


__all__ = ["FRONT_X_M", "LASER_XY_M", "Senses", "Twist"]
