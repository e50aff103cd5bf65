"""The blue workpiece in one RGB-D frame: HSV threshold, largest blob, centroid, area, depth.

Pixel-index coordinates throughout: u right, v down, the centre of pixel (0, 0) at (0, 0).
The blob is the largest 8-connected region of the thresholded mask (after the optional
morphological opening and closing). Its ``area_px`` is the number of its pixels, and its
centroid the mean of their coordinates (the mask's image moments m10/m00, m01/m00), so both
are unbiased for a region whose edge cuts pixels anywhere (a contour through the boundary
pixels' centres would miss half a pixel all round). Holes inside the blob (e.g. where a finger
hides it) are not counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from protocol.messages import MAX_CONTOUR_POINTS

from .config import PerceptionConfig

MM_PER_M = 1000.0


@dataclass(frozen=True)
class Blob:
    """The workpiece as seen: centroid (u, v) px, area px, bbox (u0, v0, width, height) px,
    depth along the optical axis at the centroid (m, None when no valid depth)."""

    centroid_px: tuple[float, float]
    area_px: int
    bbox_px: tuple[int, int, int, int]
    depth_m: float | None
    contour_px: tuple[tuple[float, float], ...] = ()
    """The outer contour (u, v), simplified to within 1 px and to at most
    ``MAX_CONTOUR_POINTS`` points: for display only."""


def _hsv_bounds(c: PerceptionConfig) -> tuple[np.ndarray, np.ndarray]:
    # OpenCV 8-bit HSV: hue 0-179 (degrees / 2), saturation and value 0-255.
    lo = np.array([np.floor(c.hue_min_deg / 2.0), np.ceil(c.saturation_min * 255.0),
                   np.ceil(c.value_min * 255.0)])
    hi = np.array([min(179.0, np.ceil(c.hue_max_deg / 2.0)), 255.0, 255.0])
    return lo.astype(np.uint8), hi.astype(np.uint8)


def blue_mask(rgb: np.ndarray, config: PerceptionConfig) -> np.ndarray:
    """uint8 mask (255 = workpiece blue) of an ``HxWx3 uint8`` RGB image, cleaned as configured."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    lo, hi = _hsv_bounds(config)
    mask = cv2.inRange(hsv, lo, hi)
    if config.open_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((config.open_px,) * 2, np.uint8))
    if config.close_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((config.close_px,) * 2, np.uint8))
    return mask


def window(shape: tuple[int, ...], u: float, v: float, side_px: int
           ) -> tuple[slice, slice] | None:
    """Row and column slices of the ``side_px`` window centred on pixel (u, v), clipped to the
    image; None when it lies wholly outside."""
    h, w = shape[:2]
    half = side_px // 2
    ui, vi = int(round(u)), int(round(v))
    u0, u1 = max(0, ui - half), min(w, ui + half + 1)
    v0, v1 = max(0, vi - half), min(h, vi + half + 1)
    if u0 >= u1 or v0 >= v1:
        return None
    return slice(v0, v1), slice(u0, u1)


def median_depth_m(depth_mm: np.ndarray, keep: np.ndarray | None = None) -> float | None:
    """Median of the valid (non-zero) pixels of a depth patch (mm), among ``keep`` when given;
    metres, None when there are none."""
    valid = depth_mm > 0
    if keep is not None:
        valid &= keep
    if not valid.any():
        return None
    return float(np.median(depth_mm[valid])) / MM_PER_M


def detect_blob(rgb: np.ndarray, depth_mm: np.ndarray | None,
                config: PerceptionConfig) -> Blob | None:
    """The largest blue region of at least ``config.min_area_px`` pixels, or None.

    ``depth_mm``: the frame's uint16 depth (mm, 0 = invalid), same size, or None.
    """
    mask = blue_mask(rgb, config)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n < 2:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    best = 1 + int(np.argmax(areas))
    area = int(stats[best, cv2.CC_STAT_AREA])
    if area < config.min_area_px:
        return None
    u, v = (float(x) for x in centroids[best])
    x0, y0, bw, bh = (int(stats[best, k]) for k in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP,
                                                      cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
    depth = None
    win = window(mask.shape, u, v, config.depth_window_px) if depth_mm is not None else None
    if win is not None:
        depth = median_depth_m(depth_mm[win], labels[win] == best)
    return Blob((u, v), area, (x0, y0, bw, bh), depth,
                contour(labels[y0:y0 + bh, x0:x0 + bw] == best, (x0, y0)))


def contour(region: np.ndarray, offset_px: tuple[int, int] = (0, 0),
            max_points: int = MAX_CONTOUR_POINTS) -> tuple[tuple[float, float], ...]:
    """The outer contour of the largest region of a boolean mask, through its boundary pixels'
    centres, simplified (Douglas-Peucker, from 1 px up) to at most ``max_points`` points,
    shifted by ``offset_px``."""
    found, _ = cv2.findContours(region.astype(np.uint8), cv2.RETR_EXTERNAL,
                                cv2.CHAIN_APPROX_SIMPLE)
    if not found:
        return ()
    c = max(found, key=cv2.contourArea)
    eps = 1.0
    simple = cv2.approxPolyDP(c, eps, True)
    while len(simple) > max_points:
        eps *= 1.5
        simple = cv2.approxPolyDP(c, eps, True)
    ox, oy = offset_px
    return tuple((float(u + ox), float(v + oy)) for u, v in simple[:, 0, :])
