"""Arm geometry in base_link: tool and camera poses from joint angles, and path clearance.

The sim does not collide a robot with itself (pybullet skips self-collision unless asked), so
the planner keeps every pose it commands clear of the robot's own chassis, sensors and the
floor: the arm is modelled as capsules around its links (sizes of the generated URDF, slightly
rounded up), the obstacles as boxes in base_link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.robot import (
    CHASSIS_SIZE_M,
    T_BASE_ARM0,
    fk,
    fk_frames,
    mounts,
    sensors,
    tool_pose,
)
from protocol.robot import gripper as grip
from protocol.task import WORKPIECE_LENGTH_M, WORKPIECE_RADIUS_M

_T_TCP_CAMERA1 = mounts("youbot1").T_parent_camera


def T_base_tcp(q_rad) -> np.ndarray:
    """4x4 pose of the tcp (DH frame 5) in base_link for DH joint angles ``q_rad`` (5,)."""
    return T_BASE_ARM0 @ fk(q_rad)


def tcp_for_camera(camera_x_m: float, camera_height_m: float, pitch_rad: float) -> np.ndarray:
    """Where youbot1's tcp must be (base_link, m) for its wrist camera's optical centre to sit at
    ``(camera_x_m, 0, camera_height_m)`` looking straight ahead ``pitch_rad`` below the horizon.

    The optical axis is the approach axis, so the camera pitch is the tool pitch of :func:`ik`.
    """
    R = tool_pose((1.0, 0.0, 0.0), pitch_rad)[:3, :3]  # azimuth 0: straight ahead
    return np.array([camera_x_m, 0.0, camera_height_m]) - R @ _T_TCP_CAMERA1[:3, 3]


def tcp_target_arm0(p_base_m) -> np.ndarray:
    """A base_link point in DH frame 0 (the frame :func:`protocol.robot.ik` takes)."""
    return np.asarray(p_base_m, dtype=float) - T_BASE_ARM0[:3, 3]


# -- clearance ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Box:
    """Axis-aligned box in base_link [m]."""

    name: str
    lo: np.ndarray
    hi: np.ndarray

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance [m] of each point (N, 3) from the box (0 inside)."""
        d = np.maximum(np.maximum(self.lo - points, points - self.hi), 0.0)
        return np.linalg.norm(d, axis=1)


def _box(name: str, centre, size) -> Box:
    c, s = np.asarray(centre, float), np.asarray(size, float) / 2.0
    return Box(name, c - s, c + s)


def obstacles(robot: str) -> tuple[Box, ...]:
    """The robot's own bodies the arm must not touch (base_link boxes); the floor is z = 0."""
    chassis = Box("chassis", np.array([-CHASSIS_SIZE_M[0] / 2, -CHASSIS_SIZE_M[1] / 2, 0.0]),
                  np.array([CHASSIS_SIZE_M[0] / 2, CHASSIS_SIZE_M[1] / 2, CHASSIS_SIZE_M[2]]))
    out = [chassis]
    if robot == "youbot1":
        size = sensors.LASER_BODY_SIZE_M
        centre = sensors.T_BASE_LASER[:3, 3] + np.array([0.0, 0.0, -size[2] / 2 + 0.018])
        out.append(_box("laser", centre, size))
    else:
        s = sensors.PEDESTAL_SECTION_M
        top = sensors.PEDESTAL_TOP_M
        px = sensors.T_BASE_PEDESTAL[0, 3]
        out.append(Box("pedestal", np.array([px - s / 2, -s / 2, sensors.CHASSIS_TOP_M]),
                       np.array([px + s / 2, s / 2, top])))
        cam = sensors.T_BASE_CAMERA2[:3, 3]
        across, deep, high = sensors.CAMERA_BODY_SIZE_M
        out.append(_box("camera", cam - np.array([deep / 2, 0.0, 0.0]), (deep, across, high)))
        t, side = sensors.QR_BOARD_THICKNESS_M, sensors.QR_BOARD_SIDE_M
        for facing, T in sensors.T_PEDESTAL_QR_BOARDS.items():
            T_base_board = sensors.T_BASE_PEDESTAL @ T
            normal = T_base_board[:3, 0]  # out of the code's face
            size = np.abs(T_base_board[:3, :3] @ np.array([t, side, side]))
            centre = T_base_board[:3, 3] - normal * t / 2
            out.append(_box(sensors.qr_board_link(facing), centre, tuple(size)))
    return tuple(out)


OBJECT_RADIUS_M = WORKPIECE_RADIUS_M
OBJECT_LENGTH_M = WORKPIECE_LENGTH_M
"""The workpiece: a 30 mm x 90 mm cylinder (the task contract's known object)."""
GRASP_TCP_ABOVE_CENTRE_M = 0.015
"""youbot1 grips it from above with the tcp this far above its centre (ArmConfig default)."""
TAKE_INSERTION_M = 0.025
"""youbot2 closes with its tcp this far beyond the end face it takes the object by, along the
object's axis: the pads (from 40 mm behind to 10 mm beyond the tcp) hold its last 35 mm and
stop 15 mm short of youbot1's fingertips, 50 mm from that end face, and the palm (40 mm
behind the tcp) stays 15 mm short of the face: an error of the end face's estimate up to
15 mm either way touches neither (both margins are 40 mm less the insertion). (The two
grippers close crosswise, so an overshoot slides the pads past each other.)"""


def held_object_span_m(robot: str) -> tuple[float, float]:
    """Where a held object lies along z5 (the approach axis) from the tcp: (near end, far end)
    in m. youbot1 holds it from above by the top; youbot2 by the end youbot1 held out."""
    if robot == "youbot1":
        lo = -(OBJECT_LENGTH_M / 2 - GRASP_TCP_ABOVE_CENTRE_M)
    else:
        lo = -TAKE_INSERTION_M
    return lo, lo + OBJECT_LENGTH_M


# Link capsules: (name, radius [m]); see _capsules for the segments. Radii from the URDF
# (protocol/robot/urdf.py): upper arm 0.035, forearm and wrist 0.03, the gripper (palm 70 mm
# wide, open fingers 59 mm over the pads) 0.035 around the approach axis.
_WRIST_LEN_M = 0.2175 + grip.PAD_CENTER_Z_M - grip.PAD_LENGTH_M / 2 - grip.PALM_SIZE_M[2]
_PALM_BACK_M = grip.PAD_CENTER_Z_M - grip.PAD_LENGTH_M / 2 - grip.PALM_SIZE_M[2]  # along z5
_FINGERTIP_M = grip.PAD_CENTER_Z_M + grip.PAD_LENGTH_M / 2
_SAMPLE_M = 0.01


def _capsules(robot: str, q_rad, payload: bool) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
    F = [T_BASE_ARM0 @ T for T in fk_frames(q_rad)]
    tcp = F[5]
    z5, p5 = tcp[:3, 2], tcp[:3, 3]
    out = [
        ("upper arm", F[1][:3, 3], F[2][:3, 3], 0.035),
        ("forearm", F[2][:3, 3], F[3][:3, 3], 0.03),
        ("wrist", F[4][:3, 3], F[4][:3, 3] + _WRIST_LEN_M * F[4][:3, 2], 0.03),
        ("gripper", p5 + _PALM_BACK_M * z5, p5 + _FINGERTIP_M * z5, 0.035),
    ]
    if robot == "youbot1":  # the Xtion body on the wrist, behind its optical centre
        T_cam = tcp @ _T_TCP_CAMERA1
        across, deep, high = sensors.CAMERA_BODY_SIZE_M
        centre = T_cam[:3, 3] - deep / 2 * T_cam[:3, 2]
        half = (across - high) / 2 * T_cam[:3, 0]
        out.append(("camera", centre - half, centre + half, high / 2))
    if payload:  # the 0.03 x 0.09 m cylinder along z5, where this robot grips it
        r = OBJECT_RADIUS_M
        lo, hi = held_object_span_m(robot)
        out.append(("object", p5 + (lo + r) * z5, p5 + (hi - r) * z5, r))
    return out


def clearance(robot: str, q_rad, *, payload: bool = False) -> tuple[float, str]:
    """Least distance [m] between the arm (and a held object) and the robot's own bodies or the
    floor at ``q_rad``, negative when they overlap, with a description of the closest pair.

    Links are not tested against each other (the joint limits keep neighbours apart), nor
    joint 1's housing, which stands on the chassis top.
    """
    boxes = obstacles(robot)
    best, what = math.inf, ""
    for name, a, b, r in _capsules(robot, q_rad, payload):
        n = max(2, int(math.ceil(np.linalg.norm(b - a) / _SAMPLE_M)) + 1)
        pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        floor = float(np.min(pts[:, 2])) - r
        if floor < best:
            best, what = floor, f"{name} - floor"
        for box in boxes:
            d = float(np.min(box.distance(pts))) - r
            if d < best:
                best, what = d, f"{name} - {box.name}"
    return best, what


def path_clearance(robot: str, qs, *, payload: bool = False,
                   step_rad: float = math.radians(2.0)) -> tuple[float, str, int]:
    """:func:`clearance` along the straight joint-space path through the waypoints ``qs``
    (sampled every ``step_rad`` of the largest joint): (least distance, pair, segment index)."""
    best, what, where = math.inf, "", -1
    for i in range(len(qs) - 1):
        a, b = np.asarray(qs[i], float), np.asarray(qs[i + 1], float)
        n = max(1, int(math.ceil(float(np.max(np.abs(b - a))) / step_rad)))
        for s in np.linspace(0.0, 1.0, n + 1)[(0 if i == 0 else 1):]:
            d, pair = clearance(robot, a + s * (b - a), payload=payload)
            if d < best:
                best, what, where = d, pair, i
    if len(qs) == 1:
        best, what = clearance(robot, qs[0], payload=payload)
        where = 0
    return best, what, where
