"""Camera frames from their three parts, and the perception messages of a processed frame.

The sim sends each frame as ``camera/rgb``, ``camera/depth`` and ``camera/info`` with one
``seq`` (in that order, on one ordered subscriber). :class:`FrameAssembler` pairs them by
``seq``; a frame is complete when all three are in and agree (tick, stamp, size, optical frame).
Parts of a frame still incomplete when a frame that started after it completes are dropped as
unpaired; a part that is wrong in itself (encoding, frame id) or a triple that disagrees is
invalid. Both are reported, never processed. A repeated frame (the lockstep sim re-sends the
current tick for late joiners) is complete again and processed again: its results repeat.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from protocol import messages as m
from protocol.codec import Image

from .blob import Blob
from .markers import QrMarker

Part = Literal["rgb", "depth", "info"]
MAX_PENDING_FRAMES = 8
"""Incomplete frames kept at most; older ones are dropped as unpaired."""


class FrameError(ValueError):
    """A frame part or a complete triple is invalid; ``reason`` is short and loggable."""


@dataclass(frozen=True)
class Frame:
    """One complete RGB-D frame: rgb ``HxWx3 uint8``, depth ``HxW uint16`` mm, its info;
    ``received_s`` is the wall time (``time.perf_counter``) at which it became complete."""

    rgb: Image
    depth: Image
    info: m.CameraInfo
    received_s: float

    @property
    def seq(self) -> int:
        return self.rgb.header.seq

    @property
    def tick(self) -> int:
        return self.rgb.header.tick

    @property
    def stamp(self) -> float:
        return self.rgb.header.stamp


@dataclass
class _Pending:
    order: int
    parts: dict[str, object] = field(default_factory=dict)


class FrameAssembler:
    """Pairs the three parts of each frame of one robot's camera by ``seq``.

    ``on_drop(seq, reason)`` is called for every incomplete frame given up.
    """

    def __init__(self, robot: str, on_drop: Callable[[int, str], None] | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.optical_frame = f"{robot}/camera_optical"
        self._on_drop = on_drop or (lambda seq, reason: None)
        self._clock = clock
        self._pending: dict[int, _Pending] = {}
        self._arrivals = 0

    def add(self, part: Part, msg: Image | m.CameraInfo) -> Frame | None:
        """Add one part; return the frame it completes, else None. Raise :class:`FrameError`
        for an invalid part (which is not kept) or an inconsistent triple (dropped)."""
        self._check_part(part, msg)
        seq = msg.header.seq if isinstance(msg, Image) else msg.seq
        self._arrivals += 1
        slot = self._pending.get(seq)
        if slot is None:
            slot = self._pending[seq] = _Pending(self._arrivals)
        slot.parts[part] = msg  # a repeated part replaces the earlier one
        if len(slot.parts) < 3:
            self._bound()
            return None
        del self._pending[seq]
        for other, s in list(self._pending.items()):
            if s.order < slot.order:  # started before this one and never completed
                del self._pending[other]
                self._on_drop(other, f"incomplete (had {', '.join(sorted(s.parts))})")
        rgb, depth, info = slot.parts["rgb"], slot.parts["depth"], slot.parts["info"]
        self._check_triple(rgb, depth, info)
        return Frame(rgb, depth, info, self._clock())

    def _bound(self) -> None:
        while len(self._pending) > MAX_PENDING_FRAMES:
            oldest = min(self._pending, key=lambda k: self._pending[k].order)
            s = self._pending.pop(oldest)
            self._on_drop(oldest, f"incomplete (had {', '.join(sorted(s.parts))})")

    def _check_part(self, part: Part, msg: Image | m.CameraInfo) -> None:
        if part == "info":
            if not isinstance(msg, m.CameraInfo):
                raise FrameError(f"camera info is a {type(msg).__name__}")
            frame = msg.frame
        else:
            if not isinstance(msg, Image):
                raise FrameError(f"{part} image is a {type(msg).__name__}")
            want = "rgb8" if part == "rgb" else "mono16"
            if msg.header.encoding != want:
                raise FrameError(f"{part} image has encoding {msg.header.encoding}, not {want}")
            frame = msg.header.frame
        if frame != self.optical_frame:
            raise FrameError(f"{part} is in frame {frame!r}, not {self.optical_frame!r}")

    @staticmethod
    def _check_triple(rgb: Image, depth: Image, info: m.CameraInfo) -> None:
        a, b = rgb.header, depth.header
        seq = a.seq
        if (a.tick, a.stamp) != (b.tick, b.stamp) or (a.tick, a.stamp) != (info.tick, info.stamp):
            raise FrameError(f"frame {seq}: rgb, depth and info disagree on tick/stamp "
                             f"({a.tick}/{a.stamp}, {b.tick}/{b.stamp}, {info.tick}/{info.stamp})")
        sizes = {(a.width, a.height), (b.width, b.height), (info.width, info.height)}
        if len(sizes) != 1:
            raise FrameError(f"frame {seq}: rgb, depth and info disagree on size {sorted(sizes)}")


def blob_detection(blob: Blob | None) -> m.BlobDetection | None:
    """The wire form of a :class:`~.blob.Blob`."""
    if blob is None:
        return None
    return m.BlobDetection(centroid_px=blob.centroid_px, area_px=float(blob.area_px),
                           bbox_px=blob.bbox_px, depth_m=blob.depth_m,
                           contour_px=list(blob.contour_px))


def marker(mk: QrMarker) -> m.Marker:
    """The wire form of a :class:`~.markers.QrMarker`."""
    c = np.asarray(mk.corners_px, float)
    return m.Marker(text=mk.text, corners_px=tuple((float(u), float(v)) for u, v in c),
                    centroid_px=mk.centroid_px, area_px=mk.area_px,
                    orientation_rad=mk.orientation_rad, corner_depth_m=mk.corner_depth_m)


def object_message(frame: Frame, blob: Blob | None, latency_s: float) -> m.PerceptionObject:
    return m.PerceptionObject(stamp=frame.stamp, tick=frame.tick, frame_seq=frame.seq,
                              latency_s=max(0.0, latency_s), blob=blob_detection(blob))


def markers_message(frame: Frame, markers: list[QrMarker],
                    latency_s: float) -> m.PerceptionMarkers:
    return m.PerceptionMarkers(stamp=frame.stamp, tick=frame.tick, frame_seq=frame.seq,
                               latency_s=max(0.0, latency_s),
                               markers=[marker(mk) for mk in markers])
