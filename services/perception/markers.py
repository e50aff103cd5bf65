"""QR markers in one RGB-D frame: text, corners, centroid, area, orientation, corner depths.

Pixel-index coordinates (u right, v down, centre of pixel (0, 0) at (0, 0)). Corners are those
of the code symbol (the outer edge of its dark modules, inside the quiet zone) in the code's own
order TL, TR, BR, BL (see :mod:`.decoders`): TL-TR is the code's top edge whatever the view.
The three finder-pattern corners TL, TR, BL are located by every decoder from the patterns
themselves; BR has none and is extrapolated, so it is the least accurate (zxing-cpp: within
1-2 px mostly, up to ~4 px at 320 x 240 on oblique views).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .blob import median_depth_m, window
from .config import PerceptionConfig
from .decoders import decoder


@dataclass(frozen=True)
class QrMarker:
    """One decoded QR code (see the module docstring for the conventions).

    ``centroid_px``: the image of the code's centre, the intersection of the diagonals (exact
    under perspective, where the mean of the corners is not). ``area_px``: area of the corner
    quadrilateral, px^2. ``orientation_rad``: direction of the top edge TL -> TR in the image,
    atan2(dv, du): 0 for an upright code, positive when it is turned clockwise on screen.
    ``corner_depth_m``: per corner, the depth along the optical axis (m) at a point
    ``config.corner_inset`` of the way from the corner towards the centre, None when invalid.
    """

    text: str
    corners_px: np.ndarray
    centroid_px: tuple[float, float]
    area_px: float
    orientation_rad: float
    corner_depth_m: tuple[float | None, float | None, float | None, float | None]


def quad_centre(corners: np.ndarray) -> np.ndarray:
    """Intersection of the diagonals TL-BR and TR-BL of a (4, 2) quad (mean if degenerate)."""
    tl, tr, br, bl = corners
    d1, d2 = br - tl, bl - tr
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-9:
        return corners.mean(axis=0)
    r = tr - tl
    t = (r[0] * d2[1] - r[1] * d2[0]) / den
    return tl + t * d1


def quad_area(corners: np.ndarray) -> float:
    """Area of a (4, 2) polygon, px^2 (shoelace)."""
    x, y = corners[:, 0], corners[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def corner_depths(depth_mm: np.ndarray, corners: np.ndarray, centre: np.ndarray,
                  config: PerceptionConfig) -> tuple[float | None, ...]:
    """Depth (m or None) near each corner, sampled inside the code (see :class:`QrMarker`)."""
    out = []
    for c in corners:
        s = c + config.corner_inset * (centre - c)
        win = window(depth_mm.shape, float(s[0]), float(s[1]), config.corner_window_px)
        out.append(None if win is None else median_depth_m(depth_mm[win]))
    return tuple(out)


def decode_gray(gray: np.ndarray, config: PerceptionConfig) -> list[tuple[str, np.ndarray]]:
    """Texts and corners (4, 2) px of the codes in a grey image, with the configured decoder
    and upscaling; corners in the input image's pixel-index coordinates.

    With upscaling, the image as it is is decoded too, and a code only it decodes is added:
    the cubic upscale smears a small code seen obliquely (youbot2's board at 1.5 m and 30 deg
    in a TinyRenderer frame) that decodes at 1x."""
    s = config.qr_upscale
    decode = decoder(config.decoder)
    if s == 1:
        return [(d.text, d.corners_px) for d in decode(gray)]
    big = cv2.resize(gray, None, fx=s, fy=s, interpolation=cv2.INTER_CUBIC)
    # Pixel centres map as u_big = s (u + 0.5) - 0.5.
    out = [(d.text, (d.corners_px + 0.5) / s - 0.5) for d in decode(big)]
    texts = {t for t, _ in out}
    out += [(d.text, d.corners_px) for d in decode(gray) if d.text not in texts]
    return out


def detect_markers(rgb: np.ndarray, depth_mm: np.ndarray | None,
                   config: PerceptionConfig) -> list[QrMarker]:
    """Every QR code decoded in an ``HxWx3 uint8`` RGB frame, largest first.

    ``depth_mm``: the frame's uint16 depth (mm, 0 = invalid), same size, or None.
    """
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    out = []
    for text, corners in decode_gray(gray, config):
        centre = quad_centre(corners)
        tl, tr = corners[0], corners[1]
        depths = ((None,) * 4 if depth_mm is None
                  else corner_depths(depth_mm, corners, centre, config))
        out.append(QrMarker(
            text=text, corners_px=corners, centroid_px=(float(centre[0]), float(centre[1])),
            area_px=quad_area(corners),
            orientation_rad=math.atan2(float(tr[1] - tl[1]), float(tr[0] - tl[0])),
            corner_depth_m=depths))
    out.sort(key=lambda mk: -mk.area_px)
    return out
