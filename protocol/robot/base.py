"""The youBot's omnidirectional base: chassis geometry and Mecanum kinematics (the paper's eq. 1).

Frame ``base_link``: on the floor under the chassis centre, x forward, y left, z up.

Wheels, always in the order ``WHEEL_NAMES = (fl, fr, rl, rr)`` = front-left, front-right, rear-left,
rear-right (the paper's d_b1..d_b4). Wheel speeds are angular [rad/s]; a POSITIVE speed turns the
wheel so that, on its own, its contact point pushes the robot FORWARD (+x), i.e. every wheel spins
positively about +y (its axle, pointing left). The rollers are at alpha_b = 45 deg and arranged
so that the standard Mecanum pattern below holds (seen from above, the rollers of the four wheels
form an X): strafing left turns fl and rr backwards and fr and rl forwards.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

WHEEL_NAMES = ("fl", "fr", "rl", "rr")
WHEEL_JOINT_NAMES = tuple(f"wheel_joint_{n}" for n in WHEEL_NAMES)

# youBot driver configuration (youbot_driver, base kinematics config): wheel radius 0.0475 m,
# LengthBetweenFrontAndRearWheels = 0.471 m, LengthBetweenFrontWheels = 0.300 m.
WHEEL_RADIUS_M = 0.0475
WHEEL_HALF_BASE_M = 0.471 / 2.0  # longitudinal: wheel axles at x = +/-0.2355 m
WHEEL_HALF_TRACK_M = 0.300 / 2.0  # lateral: wheel centres at y = +/-0.15 m
WHEEL_WIDTH_M = 0.05  # visual only
ROLLER_ANGLE_RAD = math.radians(45.0)  # alpha_b in eq. 1

# Wheel centres in base_link [m], order fl, fr, rl, rr.
WHEEL_POSITIONS_M = np.array(
    [
        [WHEEL_HALF_BASE_M, WHEEL_HALF_TRACK_M, WHEEL_RADIUS_M],
        [WHEEL_HALF_BASE_M, -WHEEL_HALF_TRACK_M, WHEEL_RADIUS_M],
        [-WHEEL_HALF_BASE_M, WHEEL_HALF_TRACK_M, WHEEL_RADIUS_M],
        [-WHEEL_HALF_BASE_M, -WHEEL_HALF_TRACK_M, WHEEL_RADIUS_M],
    ]
)

# KUKA youBot platform data sheet: 580 x 380 x 140 mm, 20 kg, max speed 0.8 m/s.
CHASSIS_SIZE_M = np.array([0.58, 0.38, 0.14])  # full envelope incl. wheels, floor to top plate
CHASSIS_MASS_KG = 20.0
BASE_MAX_SPEED_MPS = 0.8
# A wheel spinning at this speed rolls at the base's top speed.
WHEEL_MAX_SPEED_RADPS = BASE_MAX_SPEED_MPS / WHEEL_RADIUS_M  # about 16.8 rad/s

# eq. 1's beta: omega = beta * (wheel-speed combination) / 4, with beta = 1 / (l_x + l_y) for a
# Mecanum base whose rollers are at 45 deg (Nagatani et al. 2000's geometry, youBot driver).
BETA_PER_M = 1.0 / (WHEEL_HALF_BASE_M + WHEEL_HALF_TRACK_M)
BASE_MAX_OMEGA_RADPS = BASE_MAX_SPEED_MPS * BETA_PER_M  # all wheels at top speed: about 2.1 rad/s

# Rows: v_long, v_trans, omega; columns: fl, fr, rl, rr; applied to LINEAR wheel speeds r * w.
# The paper's eq. 1 prints the third line with the same all-plus sum as the first (a typo: that
# would make omega proportional to v_long). The standard Mecanum pattern is used here: a
# counter-clockwise turn runs the left wheels backwards and the right wheels forwards.
_FORWARD = (
    np.array(
        [
            [1.0, 1.0, 1.0, 1.0],
            [-1.0, 1.0, 1.0, -1.0],
            [-1.0, 1.0, -1.0, 1.0],
        ]
    )
    / 4.0
)
_FORWARD[1] *= math.tan(ROLLER_ANGLE_RAD)
_FORWARD[2] *= BETA_PER_M


def twist_from_wheels(
    wheel_speeds_radps: Sequence[float] | np.ndarray,
) -> tuple[float, float, float]:
    """Eq. 1, forward: ``(v_long_mps, v_trans_mps, omega_radps)`` in base_link.

    ``wheel_speeds_radps``: (fl, fr, rl, rr) [rad/s], positive = rolling forward.
    """
    w = np.asarray(wheel_speeds_radps, dtype=float)
    if w.shape != (4,):
        raise ValueError(f"expected 4 wheel speeds (fl, fr, rl, rr), got shape {w.shape}")
    v = _FORWARD @ (WHEEL_RADIUS_M * w)
    return float(v[0]), float(v[1]), float(v[2])


def wheels_from_twist(v_long_mps: float, v_trans_mps: float, omega_radps: float) -> np.ndarray:
    """Eq. 1, inverse: wheel speeds (fl, fr, rl, rr) [rad/s] for a base_link twist.

    ``v_long_mps`` along x (forward), ``v_trans_mps`` along y (left), ``omega_radps`` about z (CCW).
    """
    vx = v_long_mps
    vy = v_trans_mps / math.tan(ROLLER_ANGLE_RAD)
    wz = omega_radps / BETA_PER_M
    linear = np.array([vx - vy - wz, vx + vy + wz, vx + vy - wz, vx - vy + wz])
    return linear / WHEEL_RADIUS_M
