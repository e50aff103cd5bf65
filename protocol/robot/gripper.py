"""The youBot's two-finger gripper, mounted to span the 3 cm workpiece.

Geometry in the ``tcp`` frame (DH frame 5, see :mod:`protocol.robot.arm`): the fingers slide along
y5, the left finger (``gripper_finger_joint_l``) towards +y5 and the right one towards -y5. A finger
position is its travel from the closed stop, 0 .. FINGER_TRAVEL_M. The opening (gap between the
finger pads) is ``CLOSED_GAP_M + pos_l + pos_r``. The pads are centred on the tcp along z5 and x5:
the tcp is the middle of the grasp.
"""

from __future__ import annotations

import math

import numpy as np

FINGER_JOINT_NAMES = ("gripper_finger_joint_l", "gripper_finger_joint_r")

# KUKA youBot gripper data sheet: 2 fingers, 11.5 mm stroke each (23 mm opening range).
FINGER_TRAVEL_M = 0.0115
# The fingers are mounted so the range spans the workpiece (contract: 0.03 m diameter): closed gap
# 20 mm, open 43 mm, i.e. 5 mm travel left on each side when open and centred on the cylinder.
CLOSED_GAP_M = 0.020
OPEN_GAP_M = CLOSED_GAP_M + 2.0 * FINGER_TRAVEL_M  # 0.043 m

# Finger pads (the collision boxes of the finger links). Along z5 the pad runs from 40 mm behind
# to 10 mm beyond the tcp, so the fingertips end 10 mm past the tcp; x5 is the pad width.
PAD_LENGTH_M = 0.050  # along z5 (approach)
PAD_WIDTH_M = 0.020  # along x5
PAD_THICKNESS_M = 0.008  # along y5
PAD_CENTER_Z_M = -0.015  # pad centre along z5, relative to the tcp
FINGER_MASS_KG = 0.02
# Palm: between the wrist and the fingers, its face at PAD_CENTER_Z_M - PAD_LENGTH_M / 2.
# Thin along x5 (30 mm, just over the 20 mm finger width) so the wrist camera above it sees past.
PALM_SIZE_M = np.array([0.030, 0.070, 0.030])  # along x5, y5, z5
PALM_MASS_KG = 0.20

# Friction of the pads (rubber-like). pybullet multiplies the two bodies' coefficients, so against
# the workpiece (1.0) the grip has mu = 1.2.
PAD_LATERAL_FRICTION = 1.2

# The youBot data sheet gives no finger force; the arm's payload is 0.5 kg. 10 N per finger holds
# 0.5 kg with mu >= 0.25 and the 0.05 kg workpiece with a safety factor of 40.
GRIP_FORCE_MAX_N = 10.0
# Not in the data sheet either: the youBot's stepper-driven fingers close the full stroke in
# about half a second.
FINGER_MAX_SPEED_MPS = 0.025


def opening_m_to_finger_positions(opening_m: float) -> tuple[float, float]:
    """Finger positions (pos_l_m, pos_r_m) for a symmetric opening [m] (gap between the pads).

    Raises ValueError outside [CLOSED_GAP_M, OPEN_GAP_M] or when not finite.
    """
    if not math.isfinite(opening_m):
        raise ValueError(f"opening must be finite, got {opening_m!r}")
    if not (CLOSED_GAP_M - 1e-12 <= opening_m <= OPEN_GAP_M + 1e-12):
        raise ValueError(
            f"opening {opening_m * 1000:.1f} mm outside the gripper's "
            f"{CLOSED_GAP_M * 1000:.1f}..{OPEN_GAP_M * 1000:.1f} mm"
        )
    travel = min(FINGER_TRAVEL_M, max(0.0, (opening_m - CLOSED_GAP_M) / 2.0))
    return travel, travel


def finger_positions_to_opening_m(pos_l_m: float, pos_r_m: float) -> float:
    """Gap between the pads [m] for finger positions (travel from the closed stop) [m]."""
    return CLOSED_GAP_M + pos_l_m + pos_r_m


HELD_MIN_OPENING_M = CLOSED_GAP_M + 0.005
"""Fingers closed on something stand at least this far apart (m); closed on nothing, they
meet at ``CLOSED_GAP_M``."""


def grips_something(finger_position_m: tuple[float, float],
                    finger_stalled: tuple[bool, bool]) -> bool:
    """What a joint state tells of the grip: both fingers stalled closing (on something) and
    the pads at least ``HELD_MIN_OPENING_M`` apart."""
    return all(finger_stalled) and \
        finger_positions_to_opening_m(*finger_position_m) >= HELD_MIN_OPENING_M
