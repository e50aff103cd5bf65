"""Sensor figures (data sheets) and where each robot carries its sensors.

Transforms are 4x4 homogeneous matrices ``T_parent_child`` (child frame expressed in the parent).
Camera frames are OPTICAL (ROS convention): z along the optical axis, x right in the image, y down.

youbot1: Asus Xtion on the wrist ("Asus in hand"), looking along the gripper's approach axis from
just above the gripper (offset along +x5 of the tcp frame), so the object between and ahead of the
fingers appears in the lower half of the image, the finger opening axis horizontal in the image.
Hokuyo URG-04LX on the front of the base, its scan plane 6 cm above the floor (below the 9 cm
workpiece's top, so the scan sees it); beams beyond about +/-90 deg hit the chassis front, as on
the real robot.

youbot2: Asus Xtion on a pedestal at the rear of the base, 0.55 m above the floor, looking forward
(+x). The QR board reading "youbot2" is on the same pedestal above the camera, facing +x, high
enough that youbot2's own arm does not hide it (see ``Q_TUCKED`` in :mod:`protocol.robot.arm`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .arm import T_BASE_ARM0, fk
from .base import CHASSIS_SIZE_M

ROBOT_NAMES = ("youbot1", "youbot2")


class Intrinsics(NamedTuple):
    """Pinhole intrinsics [px], pixel-index coordinates (the centre of pixel (0, 0) is (0, 0))."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float

    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0, 0, 1]])


@dataclass(frozen=True)
class CameraSpec:
    """An RGB-D camera. Defaults: Asus Xtion Pro (58 x 45 deg FOV, depth 0.8-3.5 m), run at
    320 x 240 @ 15 Hz here for speed (the device does up to 640 x 480 @ 30 Hz)."""

    width_px: int = 320
    height_px: int = 240
    vfov_rad: float = math.radians(45.0)
    rate_hz: float = 15.0
    depth_min_m: float = 0.8
    depth_max_m: float = 3.5

    def intrinsics(self) -> Intrinsics:
        """Square pixels from the vertical FOV: fx = fy = (h/2)/tan(vfov/2), cx = w/2 - 0.5."""
        f = (self.height_px / 2.0) / math.tan(self.vfov_rad / 2.0)
        return Intrinsics(f, f, self.width_px / 2.0 - 0.5, self.height_px / 2.0 - 0.5)

    @property
    def hfov_rad(self) -> float:
        """Horizontal FOV implied by square pixels (57.8 deg at 4:3 with the 45 deg vertical)."""
        return 2.0 * math.atan(self.width_px / self.height_px * math.tan(self.vfov_rad / 2.0))


@dataclass(frozen=True)
class LaserSpec:
    """A planar laser scanner. Defaults: Hokuyo URG-04LX data sheet (240 deg, 683 beams,
    0.02-5.6 m, 10 Hz). Beam i points at ``angle_min_rad + i * angle_increment_rad``, counter-
    clockwise about the laser link's z, 0 = its +x; out-of-range beams read 0.0 (device error code).
    """

    beams: int = 683
    angle_min_rad: float = math.radians(-120.0)
    angle_max_rad: float = math.radians(120.0)
    range_min_m: float = 0.02
    range_max_m: float = 5.6
    rate_hz: float = 10.0

    @property
    def angle_increment_rad(self) -> float:
        return (self.angle_max_rad - self.angle_min_rad) / (self.beams - 1)

    def angles_rad(self) -> np.ndarray:
        """Beam angles [rad], shape (beams,)."""
        return np.linspace(self.angle_min_rad, self.angle_max_rad, self.beams)


XTION = CameraSpec()
URG_04LX = LaserSpec()


def _transform(xyz_m: tuple[float, float, float], rot: np.ndarray | None = None) -> np.ndarray:
    T = np.eye(4)
    if rot is not None:
        T[:3, :3] = rot
    T[:3, 3] = xyz_m
    return T


# Optical frame looking along the parent's +x: optical x = -y (right), y = -z (down), z = +x.
R_FORWARD_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
# Optical frame looking along the tcp's z5: optical x = y5, y = -x5, z = z5 (a rotation about z5).
R_TCP_OPTICAL = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

CHASSIS_TOP_M = float(CHASSIS_SIZE_M[2])

# --- youbot1 ---
# 5 cm above the approach axis and 15 cm behind the tcp (on the wrist, clear of the palm): the
# object held at the tcp is seen 18 deg below the image centre, i.e. at v = cy + fy * 0.05/0.15.
T_TCP_CAMERA1 = _transform((0.05, 0.0, -0.15), R_TCP_OPTICAL)
# Hokuyo body (50 x 50 x 70 mm) in front of the chassis front face (x = 0.29 m).
LASER_BODY_SIZE_M = np.array([0.05, 0.05, 0.07])
T_BASE_LASER = _transform((float(CHASSIS_SIZE_M[0]) / 2.0 + 0.025, 0.0, 0.06))

# --- youbot2 ---
# Side chosen by measurement: OpenCV decodes from about 3 px per module, and 0.45 m decodes from
# rendered 320 x 240 frames at 1.5 m in 91-100 % of poses within ±25° (0.30 m: 27-73 %).
# Everything below follows from it.
QR_BOARD_SIDE_M = 0.45  # square panel, incl. the 4-module quiet zone
QR_BOARD_THICKNESS_M = 0.005
PEDESTAL_SECTION_M = 0.06  # square column
PEDESTAL_X_M = -0.20  # column axis in base_link: at the rear, clear of the folded arm
CAMERA2_HEIGHT_M = 0.55  # optical centre above the floor, 0.10 m over the handover height
CAMERA_BODY_SIZE_M = np.array([0.12, 0.03, 0.035])  # Xtion-like box (across, deep, high), visual
QR_BOARD_BOTTOM_M = 0.59  # lower edge above the floor, just over the camera body
PEDESTAL_TOP_M = QR_BOARD_BOTTOM_M + QR_BOARD_SIDE_M + 0.01
# Pedestal link frame: at the column's foot on the chassis top, axes of base_link.
T_BASE_PEDESTAL = _transform((PEDESTAL_X_M, 0.0, CHASSIS_TOP_M))
_PEDESTAL_FRONT_X_M = PEDESTAL_SECTION_M / 2.0
T_PEDESTAL_CAMERA2 = _transform(
    (_PEDESTAL_FRONT_X_M + float(CAMERA_BODY_SIZE_M[1]), 0.0, CAMERA2_HEIGHT_M - CHASSIS_TOP_M),
    R_FORWARD_OPTICAL,
)
# qr_board link frame: centre of the board's front (+x) face, x out of the face, y left, z up.
T_PEDESTAL_QR_BOARD = _transform(
    (
        _PEDESTAL_FRONT_X_M + QR_BOARD_THICKNESS_M,
        0.0,
        QR_BOARD_BOTTOM_M + QR_BOARD_SIDE_M / 2.0 - CHASSIS_TOP_M,
    )
)
T_BASE_CAMERA2 = T_BASE_PEDESTAL @ T_PEDESTAL_CAMERA2
T_BASE_QR_BOARD = T_BASE_PEDESTAL @ T_PEDESTAL_QR_BOARD


@dataclass(frozen=True, eq=False)
class Mounts:
    """Where one robot carries its sensors (URDF link names in brackets)."""

    camera_parent: str  # link that carries [camera_optical]: "tcp" or "pedestal"
    T_parent_camera: np.ndarray
    T_base_laser: np.ndarray | None  # [laser_link], None without a laser
    T_base_pedestal: np.ndarray | None  # [pedestal], None without one
    T_pedestal_qr_board: np.ndarray | None  # [qr_board]
    camera: CameraSpec = XTION
    laser: LaserSpec | None = None


def mounts(robot: str) -> Mounts:
    """The sensor layout of ``robot`` ("youbot1" or "youbot2")."""
    if robot == "youbot1":
        return Mounts("tcp", T_TCP_CAMERA1, T_BASE_LASER, None, None, XTION, URG_04LX)
    if robot == "youbot2":
        return Mounts("pedestal", T_PEDESTAL_CAMERA2, None, T_BASE_PEDESTAL, T_PEDESTAL_QR_BOARD)
    raise ValueError(f"unknown robot {robot!r}, expected one of {ROBOT_NAMES}")


def T_base_camera(robot: str, arm_q_rad) -> np.ndarray:
    """4x4 pose of ``camera_optical`` (z forward, x right, y down) in base_link.

    youbot1: on the wrist, ``T_BASE_ARM0 @ fk(q) @ T_TCP_CAMERA1``, from the DH joint angles
    ``arm_q_rad`` (5,); youbot2: fixed on the pedestal (``arm_q_rad`` unused).
    """
    mnt = mounts(robot)
    if mnt.camera_parent == "tcp":
        return T_BASE_ARM0 @ fk(arm_q_rad) @ mnt.T_parent_camera
    assert mnt.T_base_pedestal is not None
    return mnt.T_base_pedestal @ mnt.T_parent_camera
