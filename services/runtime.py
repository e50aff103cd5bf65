"""The thin I/O adapter every robot service shares: one ordered inbox, validation, publishing.

A service registers a handler per key; the runtime declares ONE subscriber on the root (remote
origin only) and queues the samples of registered keys in arrival order: zenoh-python runs
each subscriber's callback on its own thread, so separate subscribers would reorder samples
(a sensor message overtaking the clock that closes its tick). Handlers run in the main thread,
with the decoded, validated message; invalid ones are counted per key, logged, and never
reach a handler, nor does a clock that jumps (:class:`protocol.clock.ClockFollower`).

Lockstep (``--lockstep``): the sim publishes every sensor message of tick k and then the clock
of tick k. The servo acts at the clock (after waiting for its perception's results of that
tick's frame), sends its commands and acks; the arm acts at the servo's ack and then acks. The
sim waits for both acks before stepping, so every run is a function of the seed.
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh
from pydantic import BaseModel

from protocol import codec
from protocol import messages as m
from protocol.clock import ClockFollower
from protocol.keys import Keys
from protocol.session import (
    ZenohSettings,
    add_zenoh_args,
    declare_alive,
    open_session,
    settings_from_args,
    stop_on_signals,
    wait_matching,
)

IMAGE = "image"
"""Pass as the model of a raw image key: the handler gets a :class:`protocol.codec.Image`."""


MAX_INBOX = 512
"""Samples a node queues for its main thread at most; in realtime one more is dropped (and
counted in ``Node.dropped``), in lockstep the Zenoh thread waits for room."""
MAX_INBOX_BYTES = 64 * 1024 * 1024
"""... and bytes: in realtime a sample that would take the queued payloads past this is
dropped (a few full-size frames; a stopped main thread cannot make the process grow)."""
MAX_IMAGE_BYTES = m.MAX_IMAGE_SIDE_PX ** 2 * 3
"""The largest image payload the protocol allows; a larger one is refused before it is
copied."""


@dataclass(frozen=True)
class _Sample:
    key: str
    payload: bytes
    encoding: str
    attachment: bytes | None
    refused: str | None = None
    """Why the sample was refused on arrival (too large: its payload was not copied)."""

    @property
    def size(self) -> int:
        """Bytes it holds (payload and attachment), as the inbox counts them."""
        return len(self.payload) + (len(self.attachment) if self.attachment else 0)


class Node:
    """One service process on one Zenoh session (see the module docstring)."""

    def __init__(self, session: zenoh.Session, keys: Keys, robot: str, service: str,
                 lockstep: bool = False) -> None:
        self.session = session
        self.lockstep = lockstep
        """Lockstep: every sample is delivered (a full queue waits); realtime drops a stream's
        stale sample rather than stall (:meth:`publisher`)."""
        self.keys = keys
        self.robot = robot
        self.service = service
        self.log = logging.getLogger(f"{robot}.{service}")
        self._handlers: dict[str, tuple[Any, Callable[[Any], None]]] = {}
        self._prefix_handlers: list[tuple[str, Any, Callable[[str, Any], None]]] = []
        self._inbox: queue.Queue[_Sample] = queue.Queue(maxsize=MAX_INBOX)
        self._inbox_lock = threading.Lock()
        self._inbox_bytes = 0
        self.dropped: dict[str, int] = {}
        """Per key, samples dropped in realtime because the inbox was full."""
        self._publishers: dict[str, zenoh.Publisher] = {}
        self.invalid: dict[str, int] = {}
        self.failed: dict[str, int] = {}
        """Per key (one a handler is registered for), how many valid messages its handler
        failed on: the failure is logged and counted, and the process goes on."""
        self.clock = ClockFollower()
        """The sim clock as followed: a clock that jumps is refused (:mod:`protocol.clock`)."""
        self._sub = None

    # -- registration ---------------------------------------------------------------------
    def on(self, key: str, model: type[BaseModel] | str, handler: Callable[[Any], None]) -> None:
        """Call ``handler(message)`` for every valid message on ``key`` (exact key)."""
        self._handlers[key] = (model, handler)

    def on_prefix(self, prefix: str, model: type[BaseModel],
                  handler: Callable[[str, Any], None]) -> None:
        """Call ``handler(key, message)`` for valid messages on keys starting with ``prefix``."""
        self._prefix_handlers.append((prefix, model, handler))

    def publisher(self, key: str) -> zenoh.Publisher:
        """The publisher of ``key`` (declared at its first use). Commands, goals, statuses,
        words and acks must not be lost: congestion control BLOCK, in realtime at interactive
        priority. A stream (:meth:`protocol.keys.Keys.streams`: perception results, the
        servo's error, phase and tree) in realtime drops a sample a full queue cannot take, at
        data priority, so that a slow or stopped consumer never stalls this process. In
        lockstep every key blocks, at data priority (every sample delivered, in order)."""
        if key not in self._publishers:
            drop = key in self.keys.streams(self.robot) and not self.lockstep
            # Lockstep: one priority for every process (the sim's, Zenoh's default), or a
            # servo's ack could overtake the sim's joint state of the same tick on its way to
            # the arm (a router sends the higher priority first), and the run would depend on
            # timing.
            high = not drop and not self.lockstep
            self._publishers[key] = self.session.declare_publisher(
                key, encoding=codec.JSON,
                congestion_control=zenoh.CongestionControl.DROP if drop else
                zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.INTERACTIVE_HIGH if high else zenoh.Priority.DATA)
        return self._publishers[key]

    def publish(self, key: str, msg: BaseModel) -> None:
        codec.put_json(self.publisher(key), None, msg)

    def ack(self, tick: int, episode: int, stamp: float) -> None:
        """Lockstep: tell the sim (and the next responder) this tick is answered."""
        self.publish(self.keys.ack(self.robot, self.service),
                     m.LockstepAck(stamp=stamp, tick=tick, episode=episode))

    def wait_ready(self, keys: list[str], timeout_s: float = 30.0) -> bool:
        """Wait until someone subscribes to each of ``keys`` (lockstep: nothing gets lost)."""
        return wait_matching([self.publisher(k) for k in keys], timeout_s)

    # -- receiving ------------------------------------------------------------------------
    def _model(self, key: str):
        """The model registered for ``key`` (exact, else by prefix); None: not wanted."""
        if key in self._handlers:
            return self._handlers[key][0]
        return next((model for p, model, _ in self._prefix_handlers if key.startswith(p)), None)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Zenoh thread: size checks before any copy, then queue; no decoding here.
        key = str(sample.key_expr)
        model = self._model(key)
        if model is None:
            return
        att = sample.attachment
        limit = MAX_IMAGE_BYTES if model == IMAGE else codec.MAX_JSON_BYTES
        n, n_att = len(sample.payload), 0 if att is None else len(att)
        if n > limit or n_att > codec.MAX_JSON_BYTES:
            item = _Sample(key, b"", str(sample.encoding), None,
                           f"payload of {n} bytes (limit {limit}), attachment of {n_att} "
                           f"(limit {codec.MAX_JSON_BYTES}): refused before it was copied")
        else:
            item = _Sample(key, sample.payload.to_bytes(), str(sample.encoding),
                           att.to_bytes() if att is not None else None)
        size = item.size
        if self.lockstep:
            self._inbox.put(item)  # every sample delivered: wait for room
            with self._inbox_lock:
                self._inbox_bytes += size
            return
        with self._inbox_lock:
            room = self._inbox_bytes + size <= MAX_INBOX_BYTES
            if room:
                try:
                    self._inbox.put_nowait(item)
                    self._inbox_bytes += size
                except queue.Full:
                    room = False
            if not room:
                self.dropped[key] = self.dropped.get(key, 0) + 1

    def declare(self) -> None:
        """Declare the one ordered subscriber (after registering every handler)."""
        self._sub = self.session.declare_subscriber(
            self.keys.everything, self._on_sample, allowed_origin=zenoh.Locality.REMOTE)

    def count_invalid(self, key: str, reason: str) -> None:
        """Count and log (the first few, then every 100th) an invalid message on ``key``."""
        n = self.invalid.get(key, 0) + 1
        self.invalid[key] = n
        if n <= 5 or n % 100 == 0:
            self.log.warning("invalid message #%d on %s: %s", n, key, reason)

    def _dispatch(self, s: _Sample) -> None:
        if s.refused is not None:
            self.count_invalid(s.key, s.refused)
            return
        if s.key in self._handlers:
            model, handler = self._handlers[s.key]
            args: tuple = ()
        else:
            prefix, model, handler = next(h for h in self._prefix_handlers
                                          if s.key.startswith(h[0]))
            args = (s.key,)
        try:
            if model == IMAGE:
                msg = codec.decode_image(s.payload, s.attachment)
            else:
                msg = codec.decode_json(model, s.payload, s.encoding)
        except codec.DecodeError as exc:
            self.count_invalid(s.key, exc.reason)
            return
        if s.key == self.keys.clock:
            reason = self.clock.check(msg)
            if reason is not None:
                self.count_invalid(s.key, f"not the sim's clock: {reason}")
                return
        try:
            handler(*args, msg)
        except Exception:  # noqa: BLE001 - no message may kill the process
            n = self.failed.get(s.key, 0) + 1
            self.failed[s.key] = n
            if n <= 5 or n % 100 == 0:
                self.log.exception("the handler of %s failed (#%d); going on", s.key, n)

    def poll(self, timeout_s: float, max_samples: int = MAX_INBOX) -> bool:
        """Handle the queued samples, at most ``max_samples`` (so that the caller's loop, and
        its stop flag, come round even under a flood), waiting up to ``timeout_s`` for the
        first."""
        try:
            s = self._inbox.get(timeout=timeout_s)
        except queue.Empty:
            return False
        handled = 0
        while True:
            with self._inbox_lock:
                self._inbox_bytes -= s.size
            self._dispatch(s)
            handled += 1
            if handled >= max_samples:
                return True  # the rest stay queued, in order, for the next poll
            try:
                s = self._inbox.get_nowait()
            except queue.Empty:
                return True

    def spin(self, stop: threading.Event, idle: Callable[[], None] | None = None) -> None:
        """Dispatch until ``stop`` is set; ``idle`` runs after every batch and timeout."""
        while not stop.is_set():
            self.poll(0.05)
            if idle is not None:
                idle()


def add_service_arguments(p: argparse.ArgumentParser) -> None:
    """Flags every robot service takes: the robot, lockstep, and the Zenoh flags."""
    p.add_argument("--robot", required=True, choices=["youbot1", "youbot2"],
                   help="which robot this process serves")
    p.add_argument("--lockstep", action="store_true",
                   help="answer every sim tick (the sim runs with --mode lockstep and awaits "
                        "this service's ack)")
    add_zenoh_args(p)


def run_node(args: argparse.Namespace, service: str,
             build: Callable[[Node, argparse.Namespace], Callable[[], None] | None]) -> int:
    """Open the session, build the service on a :class:`Node`, and spin until SIGINT/SIGTERM.

    ``build`` registers handlers and returns an optional idle callback.
    """
    settings: ZenohSettings = settings_from_args(args)
    stop = stop_on_signals()
    with open_session(settings) as session:
        node = Node(session, settings.keys, args.robot, service,
                    lockstep=bool(getattr(args, "lockstep", False)))
        idle = build(node, args)
        node.declare()
        with declare_alive(session, settings.keys, args.robot, service):
            node.log.info("%s up for %s%s", service, args.robot,
                          " (lockstep)" if args.lockstep else "")
            node.spin(stop, idle)
    return 0
