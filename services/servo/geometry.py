"""Camera geometry from the robot's own state: where a pixel ray meets the floor.

The servo knows the camera pose only from the joint angles (``joints/state``), the DH forward
kinematics and the mount in ``protocol.robot``: no ground truth.
"""

from __future__ import annotations

import numpy as np

from protocol import messages as m


def pixel_ray_base(T_base_cam: np.ndarray, info: m.CameraInfo, u_px: float,
                   v_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(origin, unit direction) in the base frame of the ray through pixel (u, v)."""
    d_cam = np.array([(u_px - info.cx_px) / info.fx_px, (v_px - info.cy_px) / info.fy_px, 1.0])
    d = T_base_cam[:3, :3] @ d_cam
    return T_base_cam[:3, 3].copy(), d / np.linalg.norm(d)


def ray_plane_z(origin: np.ndarray, direction: np.ndarray, z_m: float) -> np.ndarray | None:
    """Where the ray meets the horizontal plane z = ``z_m`` (None if it points away)."""
    if abs(direction[2]) < 1e-9:
        return None
    s = (z_m - origin[2]) / direction[2]
    if s <= 0.0:
        return None
    return origin + s * direction


def object_on_floor(T_base_cam: np.ndarray, info: m.CameraInfo, blob: m.BlobDetection,
                    radius_m: float, centre_height_m: float) -> np.ndarray | None:
    """Centre of an upright cylinder standing on the floor, in the base frame, from its blob.

    The lowest row of the blob is the cylinder's front edge on the floor (z = 0): its ray gives
    that point, and the centre lies ``radius_m`` further along the horizontal viewing direction.
    """
    x, y, w, h = blob.bbox_px
    u = x + (w - 1) / 2.0
    v = y + h - 1.0
    origin, direction = pixel_ray_base(T_base_cam, info, u, v)
    hit = ray_plane_z(origin, direction, 0.0)
    if hit is None:
        return None
    horizontal = np.array([direction[0], direction[1], 0.0])
    norm = np.linalg.norm(horizontal)
    if norm < 1e-9:
        return None
    centre = hit + radius_m * horizontal / norm
    centre[2] = centre_height_m
    return centre
