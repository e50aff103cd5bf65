"""URDF generated from the robot description: primitive shapes only (boxes, cylinders), no meshes.

One file serves pybullet (the sim) and yourdfpy (the dashboard). Links:

- ``base_link`` (on the floor under the chassis centre; inertial origin = link origin): the
  collision is one box from the floor to the chassis top, frictionless in the sim, which moves the
  base by setting its velocity from eq. 1. Wheels ``wheel_link_{fl,fr,rl,rr}`` on continuous joints
  ``wheel_joint_*`` (axis +y) are visual only.
- ``arm_link_0`` (= DH frame 0, fixed at T_BASE_ARM0), ``arm_link_1..5`` on revolute joints
  ``arm_joint_1..5``. Link i's frame is DH frame i-1 turned by theta_i about its z, so joint i's
  axis is the link's z and ``tcp`` (fixed on arm_link_5) is exactly DH frame 5 = fk(q).
- ``gripper_finger_link_l/_r`` on prismatic joints ``gripper_finger_joint_l/_r`` (travel from the
  closed stop), children of ``tcp``, with box collision pads. The palm is on ``tcp``.
- ``camera_optical`` (optical axes; youbot1: on ``tcp``, youbot2: on ``pedestal``), ``laser_link``
  (youbot1), ``pedestal`` and ``qr_board`` (youbot2; the board's +x face carries the code, the
  link origin is the centre of that face).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from . import arm, base, gripper, sensors

_COLORS = {
    "chassis": (0.15, 0.15, 0.15, 1.0),
    "orange": (1.0, 0.45, 0.05, 1.0),
    "grey": (0.55, 0.55, 0.58, 1.0),
    "black": (0.05, 0.05, 0.05, 1.0),
    "white": (0.97, 0.97, 0.97, 1.0),
    "marker": (0.9, 0.9, 0.2, 1.0),
}


def rpy_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (fixed axes x, y, z: R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation."""
    R = np.asarray(R, dtype=float)
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    if abs(R[2, 0]) < 1.0 - 1e-9:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything into yaw
        roll = 0.0
        yaw = math.atan2(-R[0, 1], R[1, 1])
    return roll, pitch, yaw


def _fmt(values) -> str:
    return " ".join(f"{float(v):.12g}" for v in values)


def _origin(parent: ET.Element, T: np.ndarray | None = None, xyz=None, rpy=None) -> None:
    if T is not None:
        xyz, rpy = T[:3, 3], rpy_from_matrix(T[:3, :3])
    xyz = (0, 0, 0) if xyz is None else xyz
    rpy = (0, 0, 0) if rpy is None else rpy
    ET.SubElement(parent, "origin", xyz=_fmt(xyz), rpy=_fmt(rpy))


def _geometry(parent: ET.Element, shape: str, size) -> None:
    geom = ET.SubElement(parent, "geometry")
    if shape == "box":
        ET.SubElement(geom, "box", size=_fmt(size))
    else:  # cylinder along its local z: (radius, length)
        ET.SubElement(geom, "cylinder", radius=f"{size[0]:.12g}", length=f"{size[1]:.12g}")


def _box_inertia(m: float, size) -> tuple[float, float, float]:
    x, y, z = size
    return m * (y * y + z * z) / 12, m * (x * x + z * z) / 12, m * (x * x + y * y) / 12


def _cyl_inertia(m: float, radius: float, length: float) -> tuple[float, float, float]:
    ixx = m * (3 * radius**2 + length**2) / 12
    return ixx, ixx, m * radius**2 / 2


class _Builder:
    def __init__(self, name: str) -> None:
        self.robot = ET.Element("robot", name=name)
        for color, rgba in _COLORS.items():
            mat = ET.SubElement(self.robot, "material", name=color)
            ET.SubElement(mat, "color", rgba=_fmt(rgba))

    def link(
        self,
        name: str,
        *,
        mass_kg: float,
        inertia_diag: tuple[float, float, float],
        com_xyz=(0.0, 0.0, 0.0),
        com_rpy=(0.0, 0.0, 0.0),
        shapes: list[tuple] = (),
    ) -> None:
        """shapes: (kind, size, xyz, rpy, color, use): kind "box" or "cylinder"; use "visual",
        "collision" or "both"."""
        link = ET.SubElement(self.robot, "link", name=name)
        inertial = ET.SubElement(link, "inertial")
        _origin(inertial, xyz=com_xyz, rpy=com_rpy)
        ET.SubElement(inertial, "mass", value=f"{mass_kg:.12g}")
        ixx, iyy, izz = (max(v, 1e-7) for v in inertia_diag)
        ET.SubElement(
            inertial,
            "inertia",
            ixx=f"{ixx:.12g}",
            ixy="0",
            ixz="0",
            iyy=f"{iyy:.12g}",
            iyz="0",
            izz=f"{izz:.12g}",
        )
        for kind, size, xyz, rpy, color, use in shapes:
            if use in ("visual", "both"):
                vis = ET.SubElement(link, "visual")
                _origin(vis, xyz=xyz, rpy=rpy)
                _geometry(vis, kind, size)
                ET.SubElement(vis, "material", name=color)
            if use in ("collision", "both"):
                col = ET.SubElement(link, "collision")
                _origin(col, xyz=xyz, rpy=rpy)
                _geometry(col, kind, size)

    def joint(
        self,
        name: str,
        kind: str,
        parent: str,
        child: str,
        T: np.ndarray,
        *,
        axis=(0.0, 0.0, 1.0),
        lower: float | None = None,
        upper: float | None = None,
        effort: float | None = None,
        velocity: float | None = None,
    ) -> None:
        joint = ET.SubElement(self.robot, "joint", name=name, type=kind)
        _origin(joint, T)
        ET.SubElement(joint, "parent", link=parent)
        ET.SubElement(joint, "child", link=child)
        if kind != "fixed":
            ET.SubElement(joint, "axis", xyz=_fmt(axis))
            attrs = {"effort": f"{effort:.12g}", "velocity": f"{velocity:.12g}"}
            if lower is not None:
                attrs.update(lower=f"{lower:.12g}", upper=f"{upper:.12g}")
            ET.SubElement(joint, "limit", **attrs)

    def xml(self) -> str:
        ET.indent(self.robot)
        return '<?xml version="1.0"?>\n' + ET.tostring(self.robot, encoding="unicode") + "\n"


def _translation(xyz) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = xyz
    return T


_ALONG_X = (0.0, math.pi / 2, 0.0)  # turns a z-cylinder onto x
_ALONG_Y = (math.pi / 2, 0.0, 0.0)  # turns a z-cylinder onto -y (same axis)
_SENSOR_MASS_KG = 0.05


def _add_base(b: _Builder) -> None:
    size = base.CHASSIS_SIZE_M
    # Visual body: between the wheels (their inner faces), from 5 cm above the floor.
    body = (size[0], 2 * (base.WHEEL_HALF_TRACK_M - base.WHEEL_WIDTH_M / 2), size[2] - 0.05)
    b.link(
        "base_link",
        mass_kg=base.CHASSIS_MASS_KG,
        inertia_diag=_box_inertia(base.CHASSIS_MASS_KG, size),
        shapes=[
            # One collision box, floor to top plate, over the wheels too (see module docstring).
            ("box", size, (0, 0, size[2] / 2), (0, 0, 0), "chassis", "collision"),
            # What the eye sees: the body between the wheels, above the floor.
            ("box", body, (0, 0, size[2] - body[2] / 2), (0, 0, 0), "chassis", "visual"),
        ],
    )
    r, w = base.WHEEL_RADIUS_M, base.WHEEL_WIDTH_M
    for name, pos in zip(base.WHEEL_NAMES, base.WHEEL_POSITIONS_M, strict=True):
        b.link(
            f"wheel_link_{name}",
            mass_kg=0.4,
            inertia_diag=_cyl_inertia(0.4, r, w),
            shapes=[
                ("cylinder", (r, w), (0, 0, 0), _ALONG_Y, "grey", "visual"),
                # A marker across the hub so the spin is visible.
                ("box", (1.6 * r, w + 0.004, 0.012), (0, 0, 0), (0, 0, 0), "marker", "visual"),
            ],
        )
        b.joint(
            f"wheel_joint_{name}",
            "continuous",
            "base_link",
            f"wheel_link_{name}",
            _translation(pos),
            axis=(0, 1, 0),
            effort=10.0,
            velocity=base.WHEEL_MAX_SPEED_RADPS,
        )


def _add_arm(b: _Builder) -> None:
    b.link(
        "arm_link_0",
        mass_kg=0.5,
        inertia_diag=_box_inertia(0.5, (0.16, 0.16, 0.02)),
        com_xyz=(0, 0, -0.01),
        shapes=[("box", (0.16, 0.16, 0.02), (0, 0, -0.01), (0, 0, 0), "grey", "visual")],
    )
    b.joint("arm_joint_0", "fixed", "base_link", "arm_link_0", arm.T_BASE_ARM0)
    d, a, alpha, off = arm.DH_D_M, arm.DH_A_M, arm.DH_ALPHA_RAD, arm.DH_THETA_OFFSET_RAD
    # (shapes, centre of mass) per link, in the link's frame (DH frame i-1 turned by theta_i).
    wrist_body_m = 0.10  # joint 4 axis -> joint 5 bearing, along the approach axis
    palm_back_z = gripper.PAD_CENTER_Z_M - gripper.PAD_LENGTH_M / 2 - gripper.PALM_SIZE_M[2]
    link5_len = d[4] + palm_back_z - wrist_body_m
    bodies = [
        (
            [
                ("cylinder", (0.06, 0.10), (0, 0, 0.05), (0, 0, 0), "orange", "both"),
                (
                    "box",
                    (0.09, 0.08, 0.08),
                    (a[0] / 2, 0, d[0] - 0.03),
                    (0, 0, 0),
                    "orange",
                    "both",
                ),
            ],
            (0.01, 0.0, 0.07),
            (0.06, 0.147),
        ),
        (
            [("cylinder", (0.035, a[1]), (a[1] / 2, 0, 0), _ALONG_X, "orange", "both")],
            (a[1] / 2, 0, 0),
            (0.035, a[1]),
        ),
        (
            [("cylinder", (0.03, a[2]), (a[2] / 2, 0, 0), _ALONG_X, "orange", "both")],
            (a[2] / 2, 0, 0),
            (0.03, a[2]),
        ),
        (
            [
                (
                    "cylinder",
                    (0.03, wrist_body_m),
                    (0, -wrist_body_m / 2, 0),
                    _ALONG_Y,
                    "orange",
                    "both",
                )
            ],
            (0, -wrist_body_m / 2, 0),
            (0.03, wrist_body_m),
        ),
        (
            [
                (
                    "cylinder",
                    (0.028, link5_len),
                    (0, 0, wrist_body_m + link5_len / 2),
                    (0, 0, 0),
                    "black",
                    "both",
                )
            ],
            (0, 0, wrist_body_m + link5_len / 2),
            (0.028, link5_len),
        ),
    ]
    parent, T_parent_joint = "arm_link_0", np.eye(4)
    for i in range(arm.N_JOINTS):
        shapes, com, (radius, length) = bodies[i]
        m = float(arm.LINK_MASS_KG[i])
        b.link(
            f"arm_link_{i + 1}",
            mass_kg=m,
            inertia_diag=_cyl_inertia(m, radius, length),
            com_xyz=com,
            shapes=shapes,
        )
        rz = arm.dh_matrix(off[i], 0.0, 0.0, 0.0)  # theta offset goes into the joint origin
        b.joint(
            arm.ARM_JOINT_NAMES[i],
            "revolute",
            parent,
            f"arm_link_{i + 1}",
            T_parent_joint @ rz,
            lower=float(arm.Q_MIN_RAD[i]),
            upper=float(arm.Q_MAX_RAD[i]),
            effort=float(arm.EFFORT_MAX_NM[i]),
            velocity=float(arm.QD_MAX_RADPS[i]),
        )
        # The rest of A_i (Tz(d) Tx(a) Rx(alpha)) leads to the next joint.
        parent, T_parent_joint = f"arm_link_{i + 1}", arm.dh_matrix(0.0, d[i], a[i], alpha[i])

    palm = gripper.PALM_SIZE_M
    palm_z = palm_back_z + palm[2] / 2
    b.link(
        "tcp",
        mass_kg=gripper.PALM_MASS_KG,
        inertia_diag=_box_inertia(gripper.PALM_MASS_KG, palm),
        com_xyz=(0, 0, palm_z),
        shapes=[("box", palm, (0, 0, palm_z), (0, 0, 0), "black", "both")],
    )
    b.joint("tcp_joint", "fixed", parent, "tcp", T_parent_joint)
    pad = (gripper.PAD_WIDTH_M, gripper.PAD_THICKNESS_M, gripper.PAD_LENGTH_M)
    for side, sign in (("l", 1.0), ("r", -1.0)):
        centre = (0.0, sign * gripper.PAD_THICKNESS_M / 2, gripper.PAD_CENTER_Z_M)
        b.link(
            f"gripper_finger_link_{side}",
            mass_kg=gripper.FINGER_MASS_KG,
            inertia_diag=_box_inertia(gripper.FINGER_MASS_KG, pad),
            com_xyz=centre,
            shapes=[("box", pad, centre, (0, 0, 0), "grey", "both")],
        )
        b.joint(
            f"gripper_finger_joint_{side}",
            "prismatic",
            "tcp",
            f"gripper_finger_link_{side}",
            _translation((0.0, sign * gripper.CLOSED_GAP_M / 2, 0.0)),
            axis=(0.0, sign, 0.0),
            lower=0.0,
            upper=gripper.FINGER_TRAVEL_M,
            effort=gripper.GRIP_FORCE_MAX_N,
            velocity=gripper.FINGER_MAX_SPEED_MPS,
        )


def _add_camera(b: _Builder, parent: str, T_parent_camera: np.ndarray) -> None:
    across, deep, high = sensors.CAMERA_BODY_SIZE_M
    # Optical frame: the body (x across, y high, z deep) lies behind the optical centre (z <= 0),
    # so a renderer at camera_optical with a small near plane does not see it.
    b.link(
        "camera_optical",
        mass_kg=_SENSOR_MASS_KG,
        inertia_diag=_box_inertia(_SENSOR_MASS_KG, (across, high, deep)),
        shapes=[("box", (across, high, deep), (0, 0, -deep / 2), (0, 0, 0), "black", "visual")],
    )
    b.joint("camera_joint", "fixed", parent, "camera_optical", T_parent_camera)


def _add_laser(b: _Builder, T_base_laser: np.ndarray) -> None:
    size = sensors.LASER_BODY_SIZE_M
    b.link(
        "laser_link",
        mass_kg=0.16,  # URG-04LX data sheet: 160 g
        inertia_diag=_box_inertia(0.16, size),
        shapes=[("box", size, (0, 0, -size[2] / 2 + 0.018), (0, 0, 0), "black", "visual")],
    )
    b.joint("laser_joint", "fixed", "base_link", "laser_link", T_base_laser)


def _add_pedestal(b: _Builder, T_base_pedestal: np.ndarray,
                  T_pedestal_boards: dict[str, np.ndarray]) -> None:
    s = sensors.PEDESTAL_SECTION_M
    h = sensors.PEDESTAL_TOP_M - sensors.CHASSIS_TOP_M
    b.link(
        "pedestal",
        mass_kg=0.8,
        inertia_diag=_box_inertia(0.8, (s, s, h)),
        com_xyz=(0, 0, h / 2),
        shapes=[("box", (s, s, h), (0, 0, h / 2), (0, 0, 0), "grey", "both")],
    )
    b.joint("pedestal_joint", "fixed", "base_link", "pedestal", T_base_pedestal)
    t, side = sensors.QR_BOARD_THICKNESS_M, sensors.QR_BOARD_SIDE_M
    for facing, T in T_pedestal_boards.items():
        link = sensors.qr_board_link(facing)
        b.link(
            link,
            mass_kg=0.2,
            inertia_diag=_box_inertia(0.2, (t, side, side)),
            com_xyz=(-t / 2, 0, 0),
            shapes=[("box", (t, side, side), (-t / 2, 0, 0), (0, 0, 0), "white", "both")],
        )
        b.joint(f"{link}_joint", "fixed", "pedestal", link, T)


def urdf_xml(robot: str) -> str:
    """The URDF of ``robot`` ("youbot1" or "youbot2") as an XML string."""
    m = sensors.mounts(robot)
    b = _Builder(robot)
    _add_base(b)
    _add_arm(b)
    if m.T_base_pedestal is not None:
        _add_pedestal(b, m.T_base_pedestal, m.T_pedestal_qr_boards)
    _add_camera(b, m.camera_parent, m.T_parent_camera)
    if m.T_base_laser is not None:
        _add_laser(b, m.T_base_laser)
    return b.xml()


def write_urdf(robot: str, directory: str | Path) -> Path:
    """Write ``<directory>/<robot>.urdf`` and return its path."""
    path = Path(directory) / f"{robot}.urdf"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(urdf_xml(robot))
    return path
