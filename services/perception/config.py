"""Perception's one typed config: the blue threshold, blob filters, QR decoder, depth sampling."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

DecoderName = Literal["zxing", "opencv", "opencv_aruco", "zbar"]
"""QR decoder back ends (see :mod:`services.perception.decoders`)."""

DEFAULT_DECODER: DecoderName = "zxing"
"""Chosen by measurement on frames rendered by our sim (``bench/bench_qr_decoders.py``, 200
frames: both boards, 1.0-3.0 m, +-30 deg, EGL and TinyRenderer, 320 x 240 and 640 x 480):
zxing-cpp decodes the most (177/200; zbar 167, OpenCV's Aruco detector 133, OpenCV's
QRCodeDetector 100) and is the fastest (0.2 ms at 320 x 240; zbar 1.2-1.9 ms, OpenCV 3-11 ms)."""
DEFAULT_QR_UPSCALE = 2
"""zxing-cpp on the image enlarged 2x decodes 185/200 of the same frames, in 0.5-0.7 ms at
320 x 240 (2.4 ms at 640 x 480), with smaller corner errors (median 0.8-1.5 px)."""


class PerceptionConfig(BaseModel):
    """Every threshold of the image processing, with its unit.

    HSV as in the usual definition (hue 0-360 deg, saturation and value 0-1), converted to
    OpenCV's 8-bit ranges inside. The workpiece's blue RGB (0.05, 0.15, 0.85) is hue 232 deg,
    saturation 0.94; rendered frames (EGL and TinyRenderer, lit and shaded sides) give hue
    230-233 deg, saturation 0.93-0.95, value 0.42-1.0. The window is wide around that, and the
    saturation floor sits far above the bluish grey of the background (0.13) and the robots'
    grey (0.05).

    Loaded by :mod:`services.settings` (``--perception-config FILE``, then one flag per field
    and the aliases in :data:`FLAG_ALIASES`); the attribute docstrings are the flags' help.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    hue_min_deg: float = Field(200.0, ge=0.0, le=360.0)
    """Blue hue window, lower end."""
    hue_max_deg: float = Field(260.0, ge=0.0, le=360.0)
    """Blue hue window, upper end (no wrap-around: not below ``hue_min_deg``)."""
    saturation_min: float = Field(0.45, ge=0.0, le=1.0)
    """Blue saturation floor, 0-1."""
    value_min: float = Field(0.15, ge=0.0, le=1.0)
    """Below this the pixel is too dark for its hue to mean anything (sensor noise)."""
    open_px: int = Field(0, ge=0, le=31)
    """Morphological opening kernel side (px, 0 = off): removes specks. Off by default because
    a 3 px opening erases the workpiece beyond ~2.5 m at 320 x 240 (it is 3-4 px wide there)."""
    close_px: int = Field(0, ge=0, le=31)
    """Morphological closing kernel side (px, 0 = off): fills pinholes and thin gaps."""
    min_area_px: int = Field(8, ge=1, le=1280 * 960)
    """Smallest blob that counts as the workpiece (pixels); the workpiece at 3.5 m, the end of
    the depth range, covers about 20 px at 320 x 240."""
    depth_window_px: int = Field(5, ge=1, le=51)
    """Side of the window around the blob centroid whose valid blob pixels give its depth."""

    decoder: DecoderName = DEFAULT_DECODER
    """QR decoder back end (chosen in ``bench/bench_qr_decoders.py``)."""
    qr_upscale: int = Field(DEFAULT_QR_UPSCALE, ge=1, le=4)
    """Enlarge the grey image by this factor (bicubic) before decoding: more pixels per module
    for small, distant codes, at the cost of decoding time."""
    corner_inset: float = Field(0.15, ge=0.0, lt=1.0)
    """Corner depth sample point: this fraction of the way from the corner to the code centre
    (inside the code, clear of the board edge)."""
    corner_window_px: int = Field(5, ge=1, le=51)
    """Side of the window around a corner sample point whose valid pixels give its depth."""

    @model_validator(mode="after")
    def _hue_window(self) -> PerceptionConfig:
        if self.hue_min_deg > self.hue_max_deg:
            raise ValueError("hue_min_deg must not exceed hue_max_deg (no wrap-around window)")
        return self


FLAG_ALIASES: dict[str, str | tuple[str, ...]] = {
    "--hue": ("hue_min_deg", "hue_max_deg"),
    "--open": "open_px",
    "--close": "close_px",
    "--min-area": "min_area_px",
}
"""The perception flags from before the generic loader, kept as aliases: ``--hue MIN MAX``
(deg) sets both ends of the window, ``--open``, ``--close`` and ``--min-area`` are
``--open-px``, ``--close-px`` and ``--min-area-px``."""
