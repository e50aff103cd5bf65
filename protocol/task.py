"""The task contract: what every process may assume about the task, each defined once here.

The sim builds its world from these numbers and the services plan with them; nothing in
``services/`` copies a number from ``sim_server/`` (tests/test_rules.py checks it). What a
robot cannot assume it must sense: where the object, the partner and the place are, and how
the room looks.

- The workpiece: a cylinder of known size (the paper's blue cylinder).
- The handover: youBot_1 holds the object out with its axis level at a known height.
- The place: the set-down spot lies a known distance in front of the place code's face, on
  the floor, on the code's centre line.
- The partner: a youBot (:data:`protocol.robot.CHASSIS_SIZE_M`), whose footprint a robot may
  assume when it keeps clear of it.
"""

from __future__ import annotations

import math

from protocol.robot.base import CHASSIS_SIZE_M

WORKPIECE_RADIUS_M = 0.015
"""The workpiece's radius (30 mm diameter)."""
WORKPIECE_LENGTH_M = 0.09
"""The workpiece's length along its axis (it stands 0.09 m high on the floor)."""
HANDOVER_HEIGHT_M = 0.45
"""youBot_1 holds the object out at this height (its axis, m above the floor); youBot_2
measures the height it sees and uses this only until it has a measurement."""
PLACE_SPOT_FROM_BOARD_M = 0.58
"""The set-down spot: this far in front of the place code's face (m, on the floor)."""
PARTNER_FOOTPRINT_M = (float(CHASSIS_SIZE_M[0]), float(CHASSIS_SIZE_M[1]))
"""A partner's base footprint (length, width; m): a youBot's, wheels included."""
PARTNER_HALF_DIAGONAL_M = math.hypot(*PARTNER_FOOTPRINT_M) / 2.0
"""Half the footprint's diagonal (0.347 m): a circle about the partner's base centre that
holds its base whatever its heading."""

__all__ = ["HANDOVER_HEIGHT_M", "PARTNER_FOOTPRINT_M", "PARTNER_HALF_DIAGONAL_M",
           "PLACE_SPOT_FROM_BOARD_M", "WORKPIECE_LENGTH_M", "WORKPIECE_RADIUS_M"]
