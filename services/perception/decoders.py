"""QR decoder back ends behind one signature: grey image -> decoded texts with their corners.

Every back end returns the corners of the code symbol (the outer edge of its dark modules, not
the quiet zone) in the code's own order: top-left, top-right, bottom-right, bottom-left as the
code is printed (top-left = the finder pattern diagonal to the corner without one), in
pixel-index coordinates (the centre of pixel (0, 0) is (0, 0)). zxing-cpp and zbar report
pixel-edge coordinates (a corner at the boundary of pixel 56 reads 56): they are shifted by
-0.5 px here. zbar orders its polygon by the image, not the code: it is put in code order from
the orientation zbar reports.

The optional back ends (``zxing-cpp``, ``pyzbar`` with the system's ``libzbar0``) are imported
on first use; :func:`available` tells which ones load.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from .config import DecoderName

DECODERS: tuple[DecoderName, ...] = ("zxing", "opencv", "opencv_aruco", "zbar")


@dataclass(frozen=True)
class Decoded:
    """One decoded QR code: its text and corners (4, 2) px, code order TL, TR, BR, BL."""

    text: str
    corners_px: np.ndarray


class DecoderUnavailable(RuntimeError):
    """The back end's package (or system library) is not installed."""


DecodeFn = Callable[[np.ndarray], list[Decoded]]


def _opencv(detector_cls: Callable[[], object]) -> DecodeFn:
    detector = detector_cls()

    def decode(gray: np.ndarray) -> list[Decoded]:
        ok, texts, points, _ = detector.detectAndDecodeMulti(gray)
        if not ok or points is None:
            return []
        # Detected but undecoded codes come back with an empty text: not a marker.
        return [Decoded(t, np.asarray(c, np.float64).reshape(4, 2))
                for t, c in zip(texts, points, strict=True) if t]

    return decode


def _zxing() -> DecodeFn:
    try:
        import zxingcpp
    except ImportError as exc:
        raise DecoderUnavailable(f"zxing: pip install zxing-cpp ({exc})") from None
    formats = zxingcpp.BarcodeFormat.QRCode

    def decode(gray: np.ndarray) -> list[Decoded]:
        out = []
        # Our boards are black on white (contract): no inverted-code pass.
        for r in zxingcpp.read_barcodes(gray, formats=formats, try_invert=False):
            if not r.valid or not r.text:
                continue
            pos = r.position
            c = np.array([(q.x, q.y) for q in (pos.top_left, pos.top_right, pos.bottom_right,
                                               pos.bottom_left)], np.float64) - 0.5
            out.append(Decoded(r.text, c))
        return out

    return decode


# zbar's orientation: where the code's top points in the image (x right, y down).
_ZBAR_UP = {"UP": (0.0, -1.0), "RIGHT": (1.0, 0.0), "DOWN": (0.0, 1.0), "LEFT": (-1.0, 0.0)}


def _code_order(polygon: np.ndarray, up: tuple[float, float]) -> np.ndarray:
    """Order four corners TL, TR, BR, BL of a code whose top points along ``up`` in the image."""
    centre = polygon.mean(axis=0)
    rel = polygon - centre
    # Clockwise on screen (y down) is increasing atan2(y, x).
    cyc = polygon[np.argsort(np.arctan2(rel[:, 1], rel[:, 0]))]
    left = (up[1], -up[0])  # the code's left: up turned 90 deg counter-clockwise on screen
    first = int(np.argmax((cyc - centre) @ (np.array(up) + np.array(left))))
    return np.roll(cyc, -first, axis=0)


def _zbar() -> DecodeFn:
    try:
        from pyzbar import pyzbar
    except ImportError as exc:  # the package, or libzbar0 that it loads
        raise DecoderUnavailable(
            f"zbar: pip install pyzbar and apt-get install libzbar0 ({exc})") from None
    symbols = [pyzbar.ZBarSymbol.QRCODE]

    def decode(gray: np.ndarray) -> list[Decoded]:
        out = []
        for r in pyzbar.decode(gray, symbols=symbols):
            if len(r.polygon) != 4:
                continue  # zbar gives 4 corners for a QR code; anything else is not usable
            poly = np.array([(q.x, q.y) for q in r.polygon], np.float64) - 0.5
            up = _ZBAR_UP.get(getattr(r, "orientation", None) or "UP", (0.0, -1.0))
            out.append(Decoded(r.data.decode("utf-8", "replace"), _code_order(poly, up)))
        return out

    return decode


_FACTORIES: dict[str, Callable[[], DecodeFn]] = {
    "zxing": _zxing,
    "opencv": lambda: _opencv(cv2.QRCodeDetector),
    "opencv_aruco": lambda: _opencv(cv2.QRCodeDetectorAruco),
    "zbar": _zbar,
}


@functools.cache
def decoder(name: DecoderName) -> DecodeFn:
    """The decode function of back end ``name``; :class:`DecoderUnavailable` if not installed.

    One instance per process and name; not thread-safe (OpenCV detectors keep state): call it
    from one thread.
    """
    if name not in _FACTORIES:
        raise ValueError(f"unknown QR decoder {name!r}: expected one of {', '.join(DECODERS)}")
    return _FACTORIES[name]()


def available() -> dict[DecoderName, str | None]:
    """Each back end mapped to None when it loads, else to why not (what to install)."""
    out: dict[DecoderName, str | None] = {}
    for name in DECODERS:
        try:
            decoder(name)
            out[name] = None
        except DecoderUnavailable as exc:
            out[name] = str(exc)
    return out
