"""``handover perception --robot youbotN``: the thin adapter around the image processing.

In: ``<robot>/camera/rgb``, ``/camera/depth`` (raw images) and ``/camera/info``, its own robot's
only. Out, for every complete frame, stamped with the frame's ``stamp``, ``tick`` and
``frame_seq``: ``<robot>/perception/object`` (blob or None), then ``/perception/markers``
(possibly empty). ``latency_s`` is the wall time from the frame's completion (its last part
handled) to the message, so the markers' include the blob's processing.

Lockstep (``--lockstep``): every frame is processed as soon as it completes, in order, none
dropped; perception sends no ack (the servo waits for its results of the tick's frame).
Realtime: frames are processed after each batch of received samples; when several frames
completed in one batch only the newest is processed, the older ones are counted as skipped.
Frames that cannot be paired or are invalid are counted and logged, never processed.
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import dataclass

from protocol import messages as m
from protocol.codec import Image
from services.runtime import IMAGE, Node, add_service_arguments, run_node
from services.settings import add_config_arguments, config_from_args

from .blob import detect_blob
from .config import FLAG_ALIASES, PerceptionConfig
from .decoders import DecoderUnavailable, decoder
from .frames import Frame, FrameAssembler, FrameError, markers_message, object_message
from .markers import detect_markers

SERVICE = "perception"


@dataclass
class Counters:
    """What happened to the frames so far."""

    processed: int = 0
    invalid: int = 0
    """Parts wrong in themselves, or triples that disagree."""
    unpaired: int = 0
    """Frames given up incomplete."""
    skipped: int = 0
    """Realtime only: complete frames superseded by a newer one before processing."""


class PerceptionService:
    """State and handlers of one perception process (I/O through the :class:`Node`)."""

    def __init__(self, node: Node, config: PerceptionConfig, *, lockstep: bool) -> None:
        self.node, self.config, self.lockstep = node, config, lockstep
        decoder(config.decoder)  # fail now, not at the first frame, when it is not installed
        k, r = node.keys, node.robot
        self.key_object = k.perception_object(r)
        self.key_markers = k.perception_markers(r)
        self.counters = Counters()
        self.assembler = FrameAssembler(r, on_drop=self._on_drop)
        self._ready: Frame | None = None
        node.on(k.camera_rgb(r), IMAGE, lambda img: self.on_part("rgb", img))
        node.on(k.camera_depth(r), IMAGE, lambda img: self.on_part("depth", img))
        node.on(k.camera_info(r), m.CameraInfo, lambda info: self.on_part("info", info))

    @property
    def log(self) -> logging.Logger:
        return self.node.log

    def _warn(self, n: int, what: str, detail: str) -> None:
        if n <= 5 or n % 100 == 0:
            self.log.warning("%s frame #%d: %s", what, n, detail)

    def _on_drop(self, seq: int, reason: str) -> None:
        self.counters.unpaired += 1
        self._warn(self.counters.unpaired, "unpaired", f"seq {seq} {reason}")

    def on_part(self, part: str, msg: Image | m.CameraInfo) -> None:
        try:
            frame = self.assembler.add(part, msg)
        except FrameError as exc:
            self.counters.invalid += 1
            self._warn(self.counters.invalid, "invalid", str(exc))
            return
        if frame is None:
            return
        if self.lockstep:
            self.process(frame)
            return
        if self._ready is not None:
            self.counters.skipped += 1
        self._ready = frame

    def idle(self) -> None:
        """Realtime: process the newest frame completed since the last call."""
        frame, self._ready = self._ready, None
        if frame is not None:
            self.process(frame)

    def process(self, frame: Frame) -> None:
        """Blob, then markers, each published as soon as it is known."""
        c = self.config
        rgb, depth = frame.rgb.pixels, frame.depth.pixels
        blob = detect_blob(rgb, depth, c)
        self.node.publish(self.key_object,
                          object_message(frame, blob, time.perf_counter() - frame.received_s))
        found = detect_markers(rgb, depth, c)
        self.node.publish(self.key_markers,
                          markers_message(frame, found, time.perf_counter() - frame.received_s))
        self.counters.processed += 1


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``--robot``, ``--lockstep``, the Zenoh flags, ``--perception-config FILE`` and one flag
    per PerceptionConfig field, with the older flags as aliases (:mod:`services.settings`)."""
    add_service_arguments(p)
    add_config_arguments(p, PerceptionConfig, SERVICE, aliases=FLAG_ALIASES)


def build(node: Node, config: PerceptionConfig, *, lockstep: bool) -> PerceptionService:
    """Register perception's handlers on ``node`` (before ``node.declare()``); in lockstep
    wait (up to 30 s) for a subscriber to its results, so the first ones are not lost.

    Then ``node.declare()`` and ``node.spin(stop, service.idle)`` run it (``run`` does this
    through ``run_node``; tests do it in a thread on their own session).
    """
    try:
        svc = PerceptionService(node, config, lockstep=lockstep)
    except DecoderUnavailable as exc:
        raise SystemExit(f"handover perception: {exc}") from None
    keys = [svc.key_object, svc.key_markers]
    if lockstep and not node.wait_ready(keys):
        node.log.warning("no subscriber for %s yet; going on", keys)
    return svc


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args, PerceptionConfig, SERVICE)  # before any session
    return run_node(args, SERVICE, lambda node, a: build(node, config, lockstep=a.lockstep).idle)
