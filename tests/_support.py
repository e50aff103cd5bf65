"""Test helpers shared by the test modules (importable because pytest puts tests/ on sys.path)."""

from __future__ import annotations

import pathlib
import socket
import sys

import cv2
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def qr_texts(rgb: np.ndarray) -> set[str]:
    """Every QR text in ``rgb`` by the perception's decoder (several codes in view)."""
    from services.perception.config import PerceptionConfig
    from services.perception.markers import detect_markers

    return {mk.text for mk in detect_markers(rgb, None, PerceptionConfig())}


def decode_qr(rgb: np.ndarray) -> str:
    """The text of a QR code in ``rgb`` by OpenCV's two detectors (an independent check of
    the sim's boards, apart from the perception service's decoder); "" if none decodes."""
    for detector in (cv2.QRCodeDetector(), cv2.QRCodeDetectorAruco()):
        text, _, _ = detector.detectAndDecode(rgb)
        if text:
            return text
    return ""
