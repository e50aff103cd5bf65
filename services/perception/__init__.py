"""Perception: the blue workpiece and the QR markers in each camera frame (paper section 2.2).

Pure image processing in :mod:`.blob` and :mod:`.markers` (no transport), the QR back ends in
:mod:`.decoders`, frame pairing and the wire messages in :mod:`.frames`, the Zenoh adapter in
:mod:`.service` (``handover perception --robot youbotN``). Conventions: pixel-index
coordinates (u right, v down, centre of pixel (0, 0) at (0, 0)); depths along the optical axis
in metres; QR corners in the code's order TL, TR, BR, BL.
"""

from .blob import Blob, blue_mask, detect_blob
from .config import DEFAULT_DECODER, DecoderName, PerceptionConfig
from .decoders import DECODERS, DecoderUnavailable, available
from .frames import Frame, FrameAssembler, FrameError
from .markers import QrMarker, detect_markers

__all__ = [
    "DECODERS",
    "DEFAULT_DECODER",
    "Blob",
    "DecoderName",
    "DecoderUnavailable",
    "Frame",
    "FrameAssembler",
    "FrameError",
    "PerceptionConfig",
    "QrMarker",
    "available",
    "blue_mask",
    "detect_blob",
    "detect_markers",
]
