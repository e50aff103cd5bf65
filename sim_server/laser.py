"""Hokuyo URG-04LX laser scanner emulation by batched ray casts.

A scan lies in the horizontal plane through the laser origin: beam i points at angle
`angle_min + i * increment` counter-clockwise about the world z axis from the laser's heading
`yaw_w`. Ranges are metres from the laser origin; a beam without a return in
[range_min, range_max] reads 0.0, the device's error value.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

# The device figures have one source, the robot description (Hokuyo URG-04LX data sheet).
from protocol.robot.sensors import URG_04LX, LaserSpec

MAX_HITS_PER_BEAM = 16
"""Surfaces collected per beam when the carrier is ignored (its links, then the room)."""


def scan(
    client: int,
    position_w: np.ndarray,
    yaw_w: float,
    spec: LaserSpec = URG_04LX,
    *,
    ignore_body_id: int | None = None,
) -> np.ndarray:
    """One scan from `position_w` (m) with heading `yaw_w` (rad about world z).

    Returns float32 (beams,) ranges in metres, 0.0 where nothing is hit within
    [range_min, range_max]. Surfaces of `ignore_body_id` (the robot carrying the scanner) are
    seen through; by default the carrier blocks beams like any body (as on the real robot).
    """
    origin = np.asarray(position_w, dtype=float)
    angles = yaw_w + spec.angles_rad()
    dirs = np.column_stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)])
    frm = np.broadcast_to(origin, dirs.shape)
    to = origin + dirs * spec.range_max_m
    if ignore_body_id is None:
        hits = p.rayTestBatch(frm.tolist(), to.tolist(), physicsClientId=client)
        frac = np.array([h[2] if h[0] >= 0 else np.inf for h in hits])
    else:
        frac = _nearest_fraction_ignoring(client, frm, to, ignore_body_id)
    ranges = frac * spec.range_max_m
    valid = (ranges >= spec.range_min_m) & (ranges <= spec.range_max_m)
    return np.where(valid, ranges, 0.0).astype(np.float32)


def _nearest_fraction_ignoring(
    client: int, frm: np.ndarray, to: np.ndarray, ignore_body_id: int
) -> np.ndarray:
    # Restarting a ray just behind the carrier's surface does not work: a ray that starts
    # within a shape's collision margin reports that shape at once. Instead collect every
    # surface along each beam (pybullet reports the n-th of them, unsorted) and keep the
    # nearest one that is not the carrier's.
    best = np.full(len(frm), np.inf)
    active = np.arange(len(frm))
    for n in range(MAX_HITS_PER_BEAM):
        hits = p.rayTestBatch(
            frm[active].tolist(), to[active].tolist(), reportHitNumber=n, physicsClientId=client
        )
        body = np.array([h[0] for h in hits])
        frac = np.array([h[2] for h in hits])
        other = (body >= 0) & (body != ignore_body_id)
        best[active[other]] = np.minimum(best[active[other]], frac[other])
        active = active[body >= 0]
        if active.size == 0:
            break
    return best
