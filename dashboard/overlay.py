"""The perception results drawn on a camera image (pure: numpy and OpenCV only).

:func:`draw_overlay` takes one RGB frame and what the robot's perception and servo last said
about it, and returns a copy with:

- the blob's contour (green) and its centroid (green cross), its area and depth;
- the servo's reference point (C_xd, C_yd) (magenta circle; a vertical magenta line where
  the phase has only C_xd, as while aligning with a QR code);
- every QR marker's corners (yellow quadrilateral, the first corner marked) and its text.

Results of another frame than the image's are drawn all the same (the dashboard shows the
latest of each) but their age is written in the corner, in sim seconds.
"""

from __future__ import annotations

import cv2
import numpy as np

from protocol import messages as m

GREEN = (40, 220, 60)
MAGENTA = (235, 60, 235)
YELLOW = (250, 220, 30)
WHITE = (255, 255, 255)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _pt(u: float, v: float) -> tuple[int, int]:
    return int(round(u)), int(round(v))


def _text(img: np.ndarray, text: str, org: tuple[int, int], color, scale: float = 0.4) -> None:
    cv2.putText(img, text, org, _FONT, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, org, _FONT, scale, color, 1, cv2.LINE_AA)


def draw_overlay(rgb: np.ndarray, stamp_s: float, obj: m.PerceptionObject | None = None,
                 markers: m.PerceptionMarkers | None = None,
                 error: m.ServoError | None = None) -> np.ndarray:
    """A copy of the ``HxWx3 uint8`` RGB frame taken at sim time ``stamp_s`` with the
    perception results and the servo's reference drawn on it."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected an HxWx3 uint8 RGB image, got {rgb.shape} {rgb.dtype}")
    img = np.ascontiguousarray(rgb).copy()
    h, w = img.shape[:2]
    ages = []
    if obj is not None:
        ages.append(stamp_s - obj.stamp)
        b = obj.blob
        if b is not None:
            if len(b.contour_px) >= 2:
                pts = np.array([_pt(u, v) for u, v in b.contour_px], np.int32)
                cv2.polylines(img, [pts], True, GREEN, 1)
            else:
                x, y, bw, bh = b.bbox_px
                cv2.rectangle(img, (x, y), (x + bw - 1, y + bh - 1), GREEN, 1)
            c = _pt(*b.centroid_px)
            cv2.drawMarker(img, c, GREEN, cv2.MARKER_CROSS, 9, 1)
            depth = "" if b.depth_m is None else f" {b.depth_m:.2f} m"
            _text(img, f"{b.area_px:.0f} px{depth}", (c[0] + 6, c[1] - 6), GREEN)
    if markers is not None:
        ages.append(stamp_s - markers.stamp)
        for mk in markers.markers:
            pts = np.array([_pt(u, v) for u, v in mk.corners_px], np.int32)
            cv2.polylines(img, [pts], True, YELLOW, 1)
            cv2.circle(img, (int(pts[0][0]), int(pts[0][1])), 3, YELLOW, -1)
            top = pts[np.argmin(pts[:, 1])]
            _text(img, mk.text, (int(top[0]), max(10, int(top[1]) - 5)), YELLOW)
    if error is not None and error.ref_u_px is not None:
        u = int(round(error.ref_u_px))
        if error.ref_v_px is not None:
            cv2.circle(img, (u, int(round(error.ref_v_px))), 5, MAGENTA, 1)
            cv2.drawMarker(img, (u, int(round(error.ref_v_px))), MAGENTA, cv2.MARKER_CROSS,
                           5, 1)
        elif 0 <= u < w:
            cv2.line(img, (u, 0), (u, h - 1), MAGENTA, 1)
    if ages and max(ages) > 0.2:
        _text(img, f"results {max(ages):.1f} s old", (4, h - 6), WHITE, 0.35)
    return img


__all__ = ["draw_overlay"]
