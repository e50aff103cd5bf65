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
(+x). Four QR boards on the same pedestal above the camera, one facing each side
(``youbot2/front``, ``/left``, ``/back``, ``/right``: ``T_PEDESTAL_QR_BOARDS``), high enough that
youbot2's own arm does not hide the front one (see ``Q_TUCKED`` in :mod:`protocol.robot.arm`).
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


# --- sensor errors ------------------------------------------------------------------------------
# What the real devices get wrong, with the source of every figure. The sim applies them with
# ``--sensor-noise on`` (the default; sim_server/noise.py holds the math, seeded by the episode's
# seed); off, every sensor is exact (the depth rounded to mm, the laser as cast, the finger
# positions unrounded) and only the sim's independent per-step wheel-speed noise
# (``--odom-noise``, 1 % per wheel and 240 Hz step, which averages out) remains, as it does on top
# of the errors below when on.


@dataclass(frozen=True)
class DepthNoiseSpec:
    """Depth errors of a structured-light camera (Asus Xtion Pro = PrimeSense, as the Kinect v1).

    The true depth z becomes the disparity ``d = fx_px * baseline_m / z`` at the configured
    image size (fx_px of that size), plus Gaussian noise of constant std
    ``axial_sigma_per_m * fx_px * baseline_m`` [px], which is, to first order, a depth noise of
    std ``sigma_z = axial_sigma_per_m * z^2``; ``d`` is rounded to ``disparity_step_px``, turned
    back into depth and rounded to mm. Pixels outside the camera's depth range
    (``CameraSpec.depth_min_m`` .. ``depth_max_m``, judged on the measured depth) and along depth
    edges read 0. At 320 x 240 (fx = 290 px) one disparity step is 5.7e-3 * z^2 m (5.7 mm at
    1 m, 1.3 cm at 1.5 m, 5.2 cm at 3 m), four times sigma_z: the depth comes in layers (a
    median over a window is one of them; a mean resolves finer).
    """

    axial_sigma_per_m: float = 1.425e-3
    """Random error along the optical axis, sigma_z = axial_sigma_per_m * z^2 [m] (z in m):
    1.4 mm at 1 m, 5.7 mm at 2 m, 12.8 mm at 3 m (Khoshelham & Elberink 2012, "Accuracy and
    resolution of Kinect depth data for indoor mapping applications", Sensors 12(2):1437)."""
    baseline_m: float = 0.075
    """Projector-to-IR-camera baseline (Khoshelham & Elberink 2012: about 7.5 cm)."""
    disparity_step_px: float = 1.0 / 8.0
    """Disparity resolution: the PrimeSense disparity comes in 1/8 px sub-pixel steps
    (Konolige & Mihelich, "Technical description of Kinect calibration", ROS wiki,
    kinect_calibration/technical), applied here at the configured image size (the device
    matches at its native 640 x 480: at 320 x 240 the steps in depth are twice the device's)."""
    edge_jump_fraction: float = 0.05
    """Depth edges: a pixel whose (true) depth differs from one of its 4 neighbours' by more
    than this fraction of the nearer of the two reads 0, on both sides of the jump (structured
    light loses the projected pattern at discontinuities: the projector's shadow behind an
    edge and mixed pixels on it). Chosen so that planes stay whole: a surface seen at 80 deg
    from its normal changes by about tan(80 deg) / fx = 2 % per pixel at 320 x 240, the floor
    under youbot2's camera (0.55 m up) by z / (fx * 0.55 m) = 2.2 % per row at 3.5 m."""


@dataclass(frozen=True)
class RgbNoiseSpec:
    """Colour-image errors of the Xtion's RGB camera. Not in the data sheet: chosen as a
    consumer CMOS camera indoors (a few grey levels of temporal noise, auto exposure and auto
    white balance that settle differently every time)."""

    pixel_sigma_levels: float = 2.0
    """Per-pixel, per-channel Gaussian noise std in grey levels (of 0..255), independent per
    frame."""
    brightness_fraction: float = 0.15
    """Exposure: each camera's brightness factor per episode, 1 + U(-0.15, 0.15)."""
    white_balance_fraction: float = 0.03
    """White balance: each channel's factor per episode and camera, 1 + U(-0.03, 0.03), on top
    of the brightness."""


@dataclass(frozen=True)
class LaserNoiseSpec:
    """Range errors of the Hokuyo URG-04LX (data sheet: accuracy +/-10 mm for 0.06-1 m, +/-1 %
    of the measurement beyond; resolution 1 mm). The data sheet's accuracy is taken as ONE
    SIGMA of a Gaussian error, independent per beam and scan (the pessimistic reading: as
    3-sigma bounds the spread would be a third of this). Beams without a return read 0,
    without noise."""

    near_sigma_m: float = 0.010
    """Range error std up to ``near_range_m`` [m]: 10 mm."""
    near_range_m: float = 1.0
    far_sigma_fraction: float = 0.01
    """Range error std beyond ``near_range_m``, as a fraction of the range: 1 %."""
    resolution_m: float = 0.001
    """Reported ranges are whole millimetres (data sheet: 1 mm resolution)."""


@dataclass(frozen=True)
class OdometryErrorSpec:
    """Systematic wheel-odometry errors of a Mecanum base, drawn once per episode from the
    seed (Borenstein & Feng 1996, "Measurement and correction of systematic odometry errors in
    mobile robots", IEEE T-RA 12(6): unequal effective wheel radii and an uncertain effective
    wheelbase dominate dead-reckoning drift; Mecanum rollers add slip when turning). The
    figures are not from a data sheet: chosen so that a 2 m x 2 m square driven on wheel
    commands ends some centimetres and degrees off, as a real youBot's does."""

    wheel_radius_fraction: float = 0.015
    """Each wheel's effective radius differs from the nominal one the odometry uses by a
    factor 1 + U(-0.015, 0.015): the odometry reports that wheel's travel that much off."""
    yaw_slip_fraction: float = 0.03
    """The odometry's rotation rate is the wheels' eq. 1 rate times yaw_scale =
    1 + U(-0.03, 0.03): the rollers slip by a few percent of every rotation."""


@dataclass(frozen=True)
class GripperSensingSpec:
    """What the youBot gripper's driver reports: finger positions and whether each finger
    stalled. It has no force or tactile sensor (KUKA youBot gripper: two stepper-driven fingers,
    11.5 mm stroke each); a finger's position comes from its drive, and a finger that meets
    resistance stops where its drive's force limit is reached, short of its commanded target."""

    position_resolution_m: float = 1e-4
    """Finger positions are reported in 0.1 mm steps (chosen: well under the 11.5 mm stroke,
    a coarse step count of the drive)."""
    stall_tolerance_m: float = 5e-4
    """A finger is STALLED when its drive's position (the rate-limited commanded position on
    its way to the target) is ahead of the finger by more than this ..."""
    stall_speed_mps: float = 2e-3
    """... while the finger moves slower than this (8 % of the 25 mm/s finger speed). A finger
    closing on nothing reaches its target (not stalled); one closing on the workpiece, or one
    pushed off its open target, stops short of it (stalled)."""


XTION_DEPTH_NOISE = DepthNoiseSpec()
XTION_RGB_NOISE = RgbNoiseSpec()
URG_04LX_NOISE = LaserNoiseSpec()
ODOMETRY_ERRORS = OdometryErrorSpec()
GRIPPER_SENSING = GripperSensingSpec()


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
# youbot2 shows a code on each of its four sides, so that a robot that sees any side knows where
# its front is. Seen from above the boards form an H round the column: the front board (above)
# and the back board back to back across the column, a side board beyond each of their ends,
# as wide along x as the others are along y. Each board's +x face carries its code; the side
# boards reach 0.225 m forward of the column, at 54 deg off the camera's axis from its optical
# centre (its horizontal half FOV is 29 deg): out of its view.
_SIDE_BOARD_FACE_Y_M = QR_BOARD_SIDE_M / 2.0 + 0.005 + QR_BOARD_THICKNESS_M
SIDE_BOARD_CENTRE_X_M = -0.20
"""The side boards' centres behind the column (pedestal frame): their front edges 1 cm behind
the front board's face (nothing stands in front of the front code, even seen obliquely), clear
of the arm as it turns upright to its parking poses at youbot2's sides."""
_BOARD_FACE_Z_M = QR_BOARD_BOTTOM_M + QR_BOARD_SIDE_M / 2.0 - CHASSIS_TOP_M
T_PEDESTAL_QR_BOARDS: dict[str, np.ndarray] = {
    "front": T_PEDESTAL_QR_BOARD,
    "left": _transform((SIDE_BOARD_CENTRE_X_M, _SIDE_BOARD_FACE_Y_M, _BOARD_FACE_Z_M),
                       np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])),
    "back": _transform((-(_PEDESTAL_FRONT_X_M + QR_BOARD_THICKNESS_M), 0.0, _BOARD_FACE_Z_M),
                       np.diag([-1.0, -1.0, 1.0])),
    "right": _transform((SIDE_BOARD_CENTRE_X_M, -_SIDE_BOARD_FACE_Y_M, _BOARD_FACE_Z_M),
                        np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])),
}
"""youbot2's four code boards by the side they face: frame at the centre of the code's face,
x out of the face, z up (URDF links ``qr_board`` for the front, ``qr_board_<side>`` else)."""
PARTNER_CODE_TEXTS: dict[str, str] = {side: f"youbot2/{side}" for side in T_PEDESTAL_QR_BOARDS}
"""What each of youbot2's boards reads: ``youbot2/front``, ``youbot2/left``, ..."""


def qr_board_link(side: str) -> str:
    """The URDF link of youbot2's board facing ``side``."""
    return "qr_board" if side == "front" else f"qr_board_{side}"


@dataclass(frozen=True, eq=False)
class Mounts:
    """Where one robot carries its sensors (URDF link names in brackets)."""

    camera_parent: str  # link that carries [camera_optical]: "tcp" or "pedestal"
    T_parent_camera: np.ndarray
    T_base_laser: np.ndarray | None  # [laser_link], None without a laser
    T_base_pedestal: np.ndarray | None  # [pedestal], None without one
    T_pedestal_qr_board: np.ndarray | None  # [qr_board], the front one
    camera: CameraSpec = XTION
    laser: LaserSpec | None = None
    T_pedestal_qr_boards: dict[str, np.ndarray] | None = None  # [qr_board*], by side


def mounts(robot: str) -> Mounts:
    """The sensor layout of ``robot`` ("youbot1" or "youbot2")."""
    if robot == "youbot1":
        return Mounts("tcp", T_TCP_CAMERA1, T_BASE_LASER, None, None, XTION, URG_04LX)
    if robot == "youbot2":
        return Mounts("pedestal", T_PEDESTAL_CAMERA2, None, T_BASE_PEDESTAL, T_PEDESTAL_QR_BOARD,
                      T_pedestal_qr_boards=T_PEDESTAL_QR_BOARDS)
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
