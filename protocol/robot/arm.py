"""The KUKA youBot arm as data: DH table, joint limits, named poses, FK (eq. 2-3), closed-form IK.

Frames
------
Arm frame 0 (``arm0``) is DH frame 0: on the joint-1 axis, on the arm's mounting surface on top of
the base, x forward, z up (same axes as ``base_link``; its pose in ``base_link`` is
:data:`T_BASE_ARM0`). Frame 5 (``tcp``) is the tool centre point: the centre of the finger pads,
between the fingers. Its axes:

- z5: the approach axis (from the wrist out through the fingertips),
- y5: the finger opening axis (the left finger moves along +y5),
- x5: the "top" of the gripper (up when the arm is stretched horizontally with q5 = 0).

Joint zero and signs (the paper's Table 1, standard DH, ``A_i = Rz(theta) Tz(d) Tx(a) Rx(alpha)``)
------------------------------------------------------------------------------------------------
``q = 0`` is the arm stretched horizontally forward (tcp at x = 0.5405 m, z = 0.147 m in arm0,
approach along +x). Every joint turns positively about its DH z axis:

- q1: about arm0 z (up), counter-clockwise seen from above.
- q2, q3, q4: about the horizontal axis ``-y`` of the arm plane (for q1 = 0: about -y0), so a
  positive angle RAISES a link pointing forward (and tilts an upright link backwards). The
  approach axis is elevated ``q2 + q3 + q4`` above the horizontal, inside the arm plane.
- q5: about the approach axis z5 (wrist roll).

The candle pose (arm straight up, where the data sheet states the joint ranges) is
``Q_CANDLE = (0, pi/2, 0, 0, 0)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# --- DH table: the paper's Table 1 (standard DH, metres / radians) ---
DH_D_M = np.array([0.147, 0.0, 0.0, 0.0, 0.2175])
DH_A_M = np.array([0.033, 0.155, 0.135, 0.0, 0.0])
DH_ALPHA_RAD = np.array([math.pi / 2, 0.0, 0.0, math.pi / 2, 0.0])
# theta_i = q_i + offset_i (Table 1: body 4 is "q_4 + pi/2").
DH_THETA_OFFSET_RAD = np.array([0.0, 0.0, 0.0, math.pi / 2, 0.0])

N_JOINTS = 5
ARM_JOINT_NAMES = tuple(f"arm_joint_{i}" for i in range(1, N_JOINTS + 1))

# Link lengths used by the planar IK (aliases of Table 1 entries, for readability).
SHOULDER_HEIGHT_M = float(DH_D_M[0])  # arm0 -> joint 2 axis, vertical
SHOULDER_OFFSET_M = float(DH_A_M[0])  # joint 1 axis -> joint 2 axis, in the arm plane
UPPER_ARM_M = float(DH_A_M[1])  # joint 2 -> joint 3
FOREARM_M = float(DH_A_M[2])  # joint 3 -> joint 4
WRIST_TO_TCP_M = float(DH_D_M[4])  # joint 4 axis -> tcp, along the approach axis

# Where DH frame 0 sits on the base (base_link: on the floor under the chassis centre).
# x: youbot_description mounts arm_link_0 0.143 m ahead of the base centre and joint 1 is a further
# 0.024 m forward (= the paper's Table 2, "Joint 1 / Base": 2.4 cm). z: the top of the 0.14 m high
# chassis (youBot platform data sheet), where the arm's mounting plate is; d1 = 0.147 m is measured
# from there (data sheet arm drawing: 147 + 155 + 135 + 218 = 655 mm candle height).
ARM0_IN_BASE_M = np.array([0.167, 0.0, 0.14])
T_BASE_ARM0 = np.eye(4)
T_BASE_ARM0[:3, 3] = ARM0_IN_BASE_M

# --- Joint limits ---
# KUKA youBot arm data sheet: ranges about the candle pose, +/- in the data sheet's sense. We read
# the data sheet's "+" as tilting the arm FORWARD for joints 2-4 (joint 2 leans forward by up to 90
# deg, i.e. down to horizontal, and back by 65 deg: the youBot driver's joint-2 range 0.01..2.62 rad
# with the candle at 1.13 rad). Joints 1 and 5 are symmetric, so their sign does not matter.
LIMITS_ABOUT_CANDLE_DEG = np.array(
    [
        [-169.0, 169.0],
        [-65.0, 90.0],
        [-151.0, 146.0],
        [-102.5, 102.5],
        [-167.5, 167.5],
    ]
)
# DH angle = candle DH angle + sign * data-sheet angle. Forward tilt is a negative DH angle for
# joints 2-4 (DH turns them about -y, which raises a forward link).
_DATASHEET_SIGN = np.array([1.0, -1.0, -1.0, -1.0, 1.0])

Q_CANDLE = np.array([0.0, math.pi / 2, 0.0, 0.0, 0.0])
"""Arm straight up (approach axis up): the pose about which the data sheet gives the ranges."""


def _limits_dh() -> tuple[np.ndarray, np.ndarray]:
    ends = Q_CANDLE[:, None] + _DATASHEET_SIGN[:, None] * np.radians(LIMITS_ABOUT_CANDLE_DEG)
    return ends.min(axis=1), ends.max(axis=1)


Q_MIN_RAD, Q_MAX_RAD = _limits_dh()
"""DH joint limits [rad]. In degrees: q1 +/-169, q2 0..155, q3 -146..151, q4 +/-102.5,
q5 +/-167.5."""

# KUKA youBot arm data sheet: "joint speed 90 deg/s" (all joints).
QD_MAX_RADPS = np.full(N_JOINTS, math.radians(90.0))
# Joint torque limits [N m], from the youbot_description URDF (effort of arm_joint_1..5).
EFFORT_MAX_NM = np.array([9.5, 9.5, 6.0, 2.0, 1.0])
# Link masses [kg] of arm_link_1..5, youbot_description URDF.
LINK_MASS_KG = np.array([1.390, 1.318, 0.821, 0.769, 0.687])

# --- Named poses (DH angles, rad) ---
Q_ZERO = np.zeros(N_JOINTS)
"""DH zero: arm stretched horizontally forward at shoulder height (q2 at its forward limit)."""

_MARGIN_RAD = math.radians(5.0)
Q_FOLDED = np.array(
    [0.0, Q_MAX_RAD[1] - _MARGIN_RAD, Q_MIN_RAD[2] + _MARGIN_RAD, Q_MAX_RAD[3] - _MARGIN_RAD, 0.0]
)
"""The youBot's rest pose (its driver's "home" near the mechanical stops, 5 deg inside them):
upper arm leaning back, forearm folded forward over it, gripper pointing up and slightly back.
Joint 1 at 0 so the arm stays in the x-z plane of the base."""

Q_TUCKED = np.array([0.0, 0.0, math.radians(-105.0), math.radians(85.0), 0.0])
"""Compact and LOW, in front of the base: upper arm horizontal forward, forearm folded back and
down (the wrist just clear of the chassis front), gripper pointing 20 deg below the horizontal
(tcp about 0.52 m ahead of the base centre and 0.08 m above the floor, fingers above youbot1's
laser plane). Nothing rises above the shoulder (0.29 m + link radius), so youbot2's pedestal
camera sees over the arm and its QR board is not hidden; youbot1's wrist camera looks 20 deg
down at the floor ahead, a natural search pose."""

for _a in (Q_MIN_RAD, Q_MAX_RAD, QD_MAX_RADPS, Q_ZERO, Q_CANDLE, Q_FOLDED, Q_TUCKED, T_BASE_ARM0):
    _a.setflags(write=False)  # shared constants: read-only

NAMED_POSES: dict[str, np.ndarray] = {
    "zero": Q_ZERO,
    "candle": Q_CANDLE,
    "folded": Q_FOLDED,
    "tucked": Q_TUCKED,
}


class UnreachableError(ValueError):
    """No joint solution within limits reaches the requested tool pose; the message says why."""


# --- Forward kinematics (eq. 2-3) ---
def dh_matrix(theta_rad: float, d_m: float, a_m: float, alpha_rad: float) -> np.ndarray:
    """Eq. 2: homogeneous transform from DH frame i-1 to frame i."""
    ct, st = math.cos(theta_rad), math.sin(theta_rad)
    ca, sa = math.cos(alpha_rad), math.sin(alpha_rad)
    return np.array(
        [
            [ct, -st * ca, st * sa, a_m * ct],
            [st, ct * ca, -ct * sa, a_m * st],
            [0.0, sa, ca, d_m],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _as_q(q_rad: Sequence[float] | np.ndarray) -> np.ndarray:
    q = np.asarray(q_rad, dtype=float)
    if q.shape != (N_JOINTS,):
        raise ValueError(f"expected {N_JOINTS} joint angles, got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"joint angles must be finite, got {q}")
    return q


def fk_frames(q_rad: Sequence[float] | np.ndarray) -> list[np.ndarray]:
    """Eq. 3 for every frame: ``[T_arm0_0 (= I), T_arm0_1, ..., T_arm0_5 (= tcp)]``, 4x4 each."""
    q = _as_q(q_rad)
    frames = [np.eye(4)]
    for i in range(N_JOINTS):
        a_i = dh_matrix(q[i] + DH_THETA_OFFSET_RAD[i], DH_D_M[i], DH_A_M[i], DH_ALPHA_RAD[i])
        frames.append(frames[-1] @ a_i)
    return frames


def fk(q_rad: Sequence[float] | np.ndarray) -> np.ndarray:
    """Eq. 3: ``T_arm0_tcp`` (4x4, metres) for DH joint angles ``q_rad`` (5,)."""
    return fk_frames(q_rad)[-1]


# --- Limits ---
def limit_violations(q_rad: Sequence[float] | np.ndarray, *, tol_rad: float = 1e-9) -> list[str]:
    """Human-readable list of joint-limit violations of ``q_rad`` (empty when within limits)."""
    q = _as_q(q_rad)
    out = []
    for i in range(N_JOINTS):
        lo, hi = Q_MIN_RAD[i], Q_MAX_RAD[i]
        if q[i] < lo - tol_rad:
            out.append(
                f"joint {i + 1} = {math.degrees(q[i]):.1f} deg is below its minimum "
                f"{math.degrees(lo):.1f} deg by {math.degrees(lo - q[i]):.1f} deg"
            )
        elif q[i] > hi + tol_rad:
            out.append(
                f"joint {i + 1} = {math.degrees(q[i]):.1f} deg is above its maximum "
                f"{math.degrees(hi):.1f} deg by {math.degrees(q[i] - hi):.1f} deg"
            )
    return out


def within_limits(q_rad: Sequence[float] | np.ndarray, *, tol_rad: float = 1e-9) -> bool:
    """True when every joint of ``q_rad`` lies inside [Q_MIN_RAD, Q_MAX_RAD] (+/- tol_rad)."""
    return not limit_violations(q_rad, tol_rad=tol_rad)


# --- Tool pose parameters ---
def _wrap(angle_rad: float) -> float:
    """Wrap to (-pi, pi]."""
    w = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


def _azimuth(p_arm0_m: np.ndarray) -> float:
    # On the joint-1 axis the arm plane is undefined; 0 (forward) is the documented choice.
    rho = math.hypot(p_arm0_m[0], p_arm0_m[1])
    return 0.0 if rho < 1e-9 else math.atan2(p_arm0_m[1], p_arm0_m[0])


def tool_pitch_roll(T_arm0_tcp: np.ndarray) -> tuple[float, float]:
    """(pitch_rad, roll_rad) of a tool pose, as :func:`ik` defines them (inverse of ik's inputs)."""
    T = np.asarray(T_arm0_tcp, dtype=float)
    p, y5, z5 = T[:3, 3], T[:3, 1], T[:3, 2]
    az = _azimuth(p)
    radial = np.array([math.cos(az), math.sin(az), 0.0])
    pitch = math.atan2(-z5[2], float(z5 @ radial))
    y_ref = np.array([math.sin(az), -math.cos(az), 0.0])
    x_ref = np.cross(y_ref, z5)
    roll = math.atan2(-float(y5 @ x_ref), float(y5 @ y_ref))
    return pitch, roll


def tool_pose(p_arm0_m: Sequence[float], pitch_rad: float, roll_rad: float = 0.0) -> np.ndarray:
    """The 4x4 ``T_arm0_tcp`` that :func:`ik` is asked to reach for these inputs."""
    p = np.asarray(p_arm0_m, dtype=float)
    az = _azimuth(p)
    radial = np.array([math.cos(az), math.sin(az), 0.0])
    z5 = math.cos(pitch_rad) * radial + np.array([0.0, 0.0, -math.sin(pitch_rad)])
    y_ref = np.array([math.sin(az), -math.cos(az), 0.0])
    x_ref = np.cross(y_ref, z5)
    y5 = math.cos(roll_rad) * y_ref - math.sin(roll_rad) * x_ref
    x5 = np.cross(y5, z5)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x5, y5, z5, p
    return T


# --- Inverse kinematics ---
def ik(
    p_arm0_m: Sequence[float] | np.ndarray, pitch_rad: float, roll_rad: float = 0.0
) -> list[np.ndarray]:
    """All joint solutions within limits that put the tcp at ``p_arm0_m`` [m] at these angles.

    Closed form in the geometric style of Sharma et al. (2012). The 5-DOF arm can only point its
    approach axis inside the vertical plane through the joint-1 axis and the target, so the tool
    orientation is given by two angles:

    - ``pitch_rad``: angle of the approach axis (z5) BELOW the horizontal, in that vertical plane,
      with 0 = horizontal pointing away from the joint-1 axis, +pi/2 = straight down,
      -pi/2 = straight up, beyond +/-pi/2 = tilted back towards the joint-1 axis.
    - ``roll_rad``: rotation of the gripper about its approach axis (right-handed about z5),
      0 when the finger opening axis y5 is horizontal and points to the right as seen from the
      joint-1 axis looking out at the target (the q5 = 0 orientation of the normal solution).

    Solutions: q1 = azimuth of the target (normal) or azimuth + pi (flipped over, the chain bent
    backwards), each with elbow up and elbow down; q4 completes the pitch, q5 the roll. Returns 1 to
    4 arrays (5,) [rad], deduplicated. A target on the joint-1 axis is taken at azimuth 0.

    Raises :class:`UnreachableError` when the wrist point is out of reach or every geometric
    solution violates a joint limit (the message names the joint and by how much).
    """
    p = np.asarray(p_arm0_m, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"target position must be 3 finite numbers [m], got {p_arm0_m!r}")
    if not (math.isfinite(pitch_rad) and math.isfinite(roll_rad)):
        raise ValueError(f"pitch and roll must be finite, got {pitch_rad!r}, {roll_rad!r}")

    az = _azimuth(p)
    rho = math.hypot(p[0], p[1])
    reach_max = UPPER_ARM_M + FOREARM_M
    reach_min = abs(UPPER_ARM_M - FOREARM_M)
    candidates: list[tuple[str, np.ndarray]] = []
    reach_msgs: list[str] = []
    for flipped in (False, True):
        q1 = _wrap(az + (math.pi if flipped else 0.0))
        r = -rho if flipped else rho  # target coordinate along the arm plane's forward axis
        phi = _wrap(math.pi + pitch_rad) if flipped else -pitch_rad  # approach elevation
        # Wrist point (joint 4 axis) relative to the shoulder (joint 2 axis), in the arm plane.
        dr = r - WRIST_TO_TCP_M * math.cos(phi) - SHOULDER_OFFSET_M
        dz = p[2] - WRIST_TO_TCP_M * math.sin(phi) - SHOULDER_HEIGHT_M
        dist = math.hypot(dr, dz)
        label = "flipped" if flipped else "normal"
        if dist > reach_max + 1e-9 or dist < reach_min - 1e-9:
            reach_msgs.append(
                f"{label} (q1 = {math.degrees(q1):.1f} deg): wrist point {dist:.4f} m from the "
                f"shoulder, the arm reaches {reach_min:.3f}..{reach_max:.3f} m"
            )
            continue
        cos_q3 = (dist**2 - UPPER_ARM_M**2 - FOREARM_M**2) / (2.0 * UPPER_ARM_M * FOREARM_M)
        q3_abs = math.acos(min(1.0, max(-1.0, cos_q3)))
        q5 = _wrap(roll_rad + (math.pi if flipped else 0.0))
        for elbow, q3 in (("elbow up", -q3_abs), ("elbow down", q3_abs)):
            q2 = math.atan2(dz, dr) - math.atan2(
                FOREARM_M * math.sin(q3), UPPER_ARM_M + FOREARM_M * math.cos(q3)
            )
            q2 = _wrap(q2)
            q4 = _wrap(phi - q2 - q3)
            candidates.append((f"{label}, {elbow}", np.array([q1, q2, q3, q4, q5])))

    if not candidates:
        raise UnreachableError(
            f"target {np.round(p, 4).tolist()} m, pitch {math.degrees(pitch_rad):.1f} deg is out "
            "of reach: " + "; ".join(reach_msgs)
        )
    solutions: list[np.ndarray] = []
    limit_msgs: list[str] = []
    for label, q in candidates:
        bad = limit_violations(q)
        if bad:
            limit_msgs.append(f"{label}: " + ", ".join(bad))
        elif not any(np.allclose(q, s, atol=1e-9) for s in solutions):
            solutions.append(q)
    if not solutions:
        raise UnreachableError(
            f"target {np.round(p, 4).tolist()} m, pitch {math.degrees(pitch_rad):.1f} deg, roll "
            f"{math.degrees(roll_rad):.1f} deg violates joint limits in every solution: "
            + "; ".join(limit_msgs + reach_msgs)
        )
    return solutions


def closest_solution(
    solutions: Sequence[np.ndarray], q_ref_rad: Sequence[float] | np.ndarray
) -> np.ndarray:
    """The solution with the smallest largest-joint move from ``q_ref_rad`` (ties: smallest sum).

    The largest single-joint move sets the motion time when every joint has the same speed limit.
    """
    if len(solutions) == 0:
        raise ValueError("no solutions to choose from")
    q_ref = _as_q(q_ref_rad)
    return min(
        solutions,
        key=lambda s: (float(np.max(np.abs(s - q_ref))), float(np.sum(np.abs(s - q_ref)))),
    )


def ik_closest(
    p_arm0_m: Sequence[float] | np.ndarray,
    pitch_rad: float,
    q_ref_rad: Sequence[float] | np.ndarray,
    roll_rad: float = 0.0,
) -> np.ndarray:
    """:func:`ik`, then :func:`closest_solution` to ``q_ref_rad`` (typically the current q)."""
    return closest_solution(ik(p_arm0_m, pitch_rad, roll_rad), q_ref_rad)
