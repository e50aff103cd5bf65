"""``handover sim``: the Zenoh adapter around :class:`~sim_server.simulation.Simulation`.

All Zenoh I/O of the sim lives here. Subscriber callbacks only copy the sample into one inbox
queue (no Zenoh calls in callbacks); the main loop drains it, validates every message, applies
valid ones and counts invalid ones per key, steps the physics and publishes the sensors.

Lockstep: after publishing tick ``k`` the sim waits until every configured responder has sent a
:class:`~protocol.messages.LockstepAck` for tick ``k`` of this episode; a responder publishes
its commands before its ack on the same session, so they arrive first. Realtime: ticks are paced
to the wall clock and commands apply when they arrive.

The status (``coop/sim/status``) also reports each robot's latest phase and failure from its
``coop/<robot>/agent/state``; a failure is logged once ("youbot2 failed in take: ..."). A reset
forgets them, and a state stamped later than the sim's clock (a previous episode's, arriving
after the reset) is dropped.
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass

import zenoh

from protocol import codec
from protocol import messages as m
from protocol.keys import ROBOTS, Keys
from protocol.session import (
    ZenohSettings,
    add_zenoh_args,
    declare_alive,
    open_session,
    settings_from_args,
    stop_on_signals,
)

from .config import SimConfig, add_sim_arguments, config_from_args

log = logging.getLogger("sim")

AGENT_STALE_S = 1e-6
"""An agent state stamped later than the sim's time by more than this (s) predates a reset: the
servos stamp with the sim's clock, so a current one is never ahead of it."""


@dataclass(frozen=True)
class Inbound:
    kind: str
    """'control', 'ack', 'cmd' or 'agent'."""
    key: str
    payload: bytes
    encoding: str


class InvalidLog:
    """Counts invalid messages per key and logs them (first few, then every 100th). At most
    ``MAX_KEYS`` keys are counted on their own; invalid messages on further keys (a flood of
    distinct ack keys, say) are counted together under ``OTHER_KEYS``, so the status stays
    small."""

    MAX_KEYS = 64
    OTHER_KEYS = "(other keys)"

    def __init__(self) -> None:
        self.counts: dict[str, tuple[int, str]] = {}

    def add(self, key: str, reason: str) -> None:
        if key not in self.counts and len(self.counts) >= self.MAX_KEYS - 1:
            reason, key = f"{key}: {reason}", self.OTHER_KEYS
        n = self.counts.get(key, (0, ""))[0] + 1
        self.counts[key] = (n, reason)
        if n <= 5 or n % 100 == 0:
            log.warning("invalid message #%d on %s: %s", n, key, reason)

    @property
    def total(self) -> int:
        return sum(n for n, _ in self.counts.values())

    def report(self) -> list[m.InvalidCounter]:
        return [m.InvalidCounter(key=k, count=n, last_reason=r)
                for k, (n, r) in sorted(self.counts.items())]


class SimServer:
    """Runs a :class:`Simulation` on a Zenoh session until ``stop`` is set."""

    def __init__(self, sim, session: zenoh.Session, keys: Keys, config: SimConfig) -> None:
        self.sim = sim
        self.session = session
        self.keys = keys
        self.config = config
        self.inbox: queue.Queue[Inbound] = queue.Queue()
        self.invalid = InvalidLog()
        self.paused = config.start_paused
        self.pause_at_tick: int | None = None  # resume(pause_at_tick=N): pause again there
        self.acked: dict[str, tuple[int, int]] = {}  # responder -> (episode, tick)
        self._cmd_routes: dict[str, tuple[str, str]] = {}
        for robot in ROBOTS:
            self._cmd_routes[keys.base_cmd(robot)] = (robot, "base")
            self._cmd_routes[keys.arm_cmd(robot)] = (robot, "arm")
            self._cmd_routes[keys.gripper_cmd(robot)] = (robot, "gripper")
        self._agent_routes = {keys.agent_state(robot): robot for robot in ROBOTS}
        self.agents: dict[str, m.AgentState] = {}
        """Each robot's latest agent state this episode."""
        self._wall_window: deque[tuple[float, float]] = deque(maxlen=120)
        self._last_status_wall = 0.0
        self._subs: list = []
        self._tick_samples: list = []
        self._last_publish_wall = 0.0

    # -- inbound --------------------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Zenoh thread: classify by key and queue; no Zenoh calls and no decoding here.
        key = str(sample.key_expr)
        if key in self._cmd_routes:
            kind = "cmd"
        elif key == self.keys.control:
            kind = "control"
        elif key.startswith(self._ack_prefix):
            kind = "ack"
        elif key in self._agent_routes:
            kind = "agent"
        else:
            return  # other processes' traffic: not for the sim
        self.inbox.put(Inbound(kind, key, sample.payload.to_bytes(), str(sample.encoding)))

    def declare(self) -> None:
        """Declare the sim's one subscriber and its publishers.

        One subscriber on the whole root, not one per key: zenoh-python runs each subscriber's
        callback on its own thread, so samples of two subscribers can be queued out of order
        (measured: a command overtaken by the ack sent after it in a quarter of the tries),
        which would break lockstep's "commands before the ack". One callback sees each link's
        samples in the order they were sent. Own publications are excluded (remote origin).
        """
        s, k = self.session, self.keys
        self._ack_prefix = k.ack_all.removesuffix("**")
        self._subs.append(s.declare_subscriber(k.everything, self._on_sample,
                                               allowed_origin=zenoh.Locality.REMOTE))

    def handle(self, item: Inbound) -> None:
        """Validate and apply one inbound message; invalid ones are counted, never applied."""
        try:
            if item.kind == "control":
                self._control(codec.decode_json(m.SimControl, item.payload, item.encoding))
            elif item.kind == "ack":
                ack = codec.decode_json(m.LockstepAck, item.payload, item.encoding)
                parts = item.key.split("/")
                responder = "/".join(parts[-2:])
                self.acked[responder] = max(self.acked.get(responder, (-1, -1)),
                                            (ack.episode, ack.tick))
            elif item.kind == "agent":
                self._agent(self._agent_routes[item.key],
                            codec.decode_json(m.AgentState, item.payload, item.encoding))
            else:
                robot, what = self._cmd_routes[item.key]
                model = {"base": m.BaseCommand, "arm": m.ArmCommand,
                         "gripper": m.GripperCommand}[what]
                self.sim.apply_command(robot, codec.decode_json(model, item.payload, item.encoding))
        except (codec.DecodeError, ValueError) as exc:
            self.invalid.add(item.key, getattr(exc, "reason", str(exc)))

    def _agent(self, robot: str, state: m.AgentState) -> None:
        if state.robot != robot:
            raise ValueError(f"state of {state.robot} on {robot}'s key")
        if state.stamp > self.sim.time_s + AGENT_STALE_S:
            return  # stamped ahead of the clock: sent in an episode before the last reset
        last = self.agents.get(robot)
        self.agents[robot] = state
        if last is not None and (last.phase, last.failure) == (state.phase, state.failure):
            return
        if state.failure and (last is None or last.failure != state.failure):
            log.warning("%s failed in %s", robot, state.failure)
        self.publish_status(force=True)

    def agent_summaries(self) -> list[m.AgentSummary]:
        """The latest phase and failure of each robot heard from this episode, by robot."""
        return [m.AgentSummary(robot=a.robot, phase=a.phase, failure=a.failure)
                for _, a in sorted(self.agents.items())]

    def _control(self, ctl: m.SimControl) -> None:
        self.pause_at_tick = ctl.pause_at_tick
        if ctl.command == "pause":
            self.paused = True
        elif ctl.command == "resume":
            self.paused = False
        else:
            assert ctl.seed is not None
            log.info("reset to seed %d", ctl.seed)
            self.sim.reset(ctl.seed)
            self.agents.clear()
            self._wall_window.clear()
            self.publish_tick()
        log.info("control: %s", ctl.command)
        self.publish_status(force=True)

    def drain(self, timeout_s: float = 0.0) -> bool:
        """Handle queued messages; wait up to ``timeout_s`` for the first. True if any."""
        got = False
        try:
            item = self.inbox.get(timeout=timeout_s) if timeout_s > 0 else self.inbox.get_nowait()
            while True:
                self.handle(item)
                got = True
                item = self.inbox.get_nowait()
        except queue.Empty:
            return got

    # -- lockstep -------------------------------------------------------------------------
    def waiting_for(self) -> list[str]:
        want = (self.sim.episode, self.sim.tick)
        return [r for r in self.config.lockstep_responders if self.acked.get(r, (-1, -1)) < want]

    # -- outbound -------------------------------------------------------------------------
    def publish_tick(self) -> None:
        """Everything the sim publishes for the current tick, the clock last (closing the tick).

        The samples are kept so that :meth:`republish_tick` can send the very same ones again.
        """
        sim, k = self.sim, self.keys
        out: list[tuple[str, bytes, zenoh.Encoding, bytes | None]] = []

        def json(key: str, msg) -> None:
            out.append((key, codec.encode(msg), codec.JSON, None))

        for robot in ROBOTS:
            json(k.joints_state(robot), sim.joint_state(robot))
            json(k.base_odom(robot), sim.odometry(robot))
        json(k.truth_world, sim.truth())
        if sim.camera_due():
            for robot in ROBOTS:
                for img, key, enc in zip(sim.render_camera(robot),
                                         (k.camera_rgb(robot), k.camera_depth(robot)),
                                         (codec.RGB8, codec.MONO16), strict=True):
                    payload, attachment = codec.encode_image(img.header, img.pixels)
                    out.append((key, payload, enc, attachment))
                json(k.camera_info(robot), sim.camera_info(robot))
        if sim.laser_due():
            json(k.laser_scan("youbot1"), sim.laser_scan("youbot1"))
        # Last: a process with one ordered subscriber knows at the clock that it has every
        # sensor message of this tick.
        json(k.clock, sim.clock())
        self._tick_samples = out
        self._last_publish_wall = time.monotonic()
        self._send(out)

    def republish_tick(self) -> None:
        """Lockstep: send the current tick again, for responders that joined after it."""
        self._last_publish_wall = time.monotonic()
        self._send(self._tick_samples)

    def _send(self, samples) -> None:
        # Lockstep delivers everything (a full queue waits); realtime drops a stale sample
        # rather than fall behind the clock (Zenoh's default).
        cc = zenoh.CongestionControl.BLOCK if self.config.mode == "lockstep" else \
            zenoh.CongestionControl.DROP
        for key, payload, enc, attachment in samples:
            self.session.put(key, payload, encoding=enc, attachment=attachment,
                             congestion_control=cc)

    def real_time_factor(self) -> float:
        w = self._wall_window
        if len(w) < 2 or w[-1][0] <= w[0][0]:
            return 0.0
        return (w[-1][1] - w[0][1]) / (w[-1][0] - w[0][0])

    def publish_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_status_wall < self.config.status_period_s:
            return
        self._last_status_wall = now
        c, sim = self.config, self.sim
        status = m.SimStatus(
            stamp=sim.time_s, mode=c.mode, seed=sim.seed, episode=sim.episode, tick=sim.tick,
            paused=self.paused, renderer=sim.renderer_name,
            real_time_factor=self.real_time_factor(), physics_hz=c.physics_hz,
            tick_hz=1.0 / c.dt_tick_s, camera_hz=sim.camera_hz, camera_width_px=c.camera_width_px,
            camera_height_px=c.camera_height_px, laser_hz=sim.laser_hz,
            waiting_for=self.waiting_for() if c.mode == "lockstep" else [],
            invalid_messages=self.invalid.report(), agents=self.agent_summaries(),
            world=sim.world_info(),
        )
        codec.put_json(self.session, self.keys.status, status)

    # -- main loop ------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        c = self.config
        self.publish_tick()
        self.publish_status(force=True)
        next_wall = time.monotonic()
        wait_since = time.monotonic()
        warned = False
        while not stop.is_set():
            self.drain()
            self.publish_status()
            if c.max_sim_time_s is not None and self.sim.time_s >= c.max_sim_time_s:
                log.info("max sim time %.1f s reached", c.max_sim_time_s)
                break
            if self.paused:
                self.drain(timeout_s=0.05)
                next_wall = time.monotonic()
                continue
            if c.mode == "lockstep":
                missing = self.waiting_for()
                if missing:
                    if time.monotonic() - self._last_publish_wall > c.lockstep_repeat_s:
                        self.republish_tick()
                    if not warned and time.monotonic() - wait_since > c.lockstep_warn_s:
                        log.warning("lockstep: tick %d waits for %s", self.sim.tick,
                                    ", ".join(missing))
                        warned = True
                    self.drain(timeout_s=0.05)
                    continue
                self.drain()  # commands that came with the acks
            else:
                delay = next_wall - time.monotonic()
                if delay > 0:
                    self.drain(timeout_s=delay)
                    continue
                next_wall = max(next_wall + c.dt_tick_s / c.realtime_factor,
                                time.monotonic() - 0.5)
            if self.pause_at_tick is not None and self.sim.tick >= self.pause_at_tick:
                log.info("paused at tick %d, as the resume asked", self.sim.tick)
                self.paused, self.pause_at_tick = True, None
                self.publish_status(force=True)
                continue
            self.sim.step_tick()
            self._wall_window.append((time.monotonic(), self.sim.time_s))
            self.publish_tick()
            wait_since = time.monotonic()
            warned = False


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_sim_arguments(p)
    add_zenoh_args(p, mode_flag="--zenoh-mode")


def serve(config: SimConfig, settings: ZenohSettings, stop: threading.Event) -> None:
    """Build the simulation and serve it on Zenoh until ``stop`` is set."""
    keys = settings.keys
    with open_session(settings) as session:
        from .simulation import Simulation  # after the session: a missing router fails fast

        sim = Simulation(config)
        try:
            server = SimServer(sim, session, keys, config)
            server.declare()
            with declare_alive(session, keys, "sim", "sim"):
                log.info("sim up: mode %s, seed %d, renderer %s, %dx%d cameras at %g Hz",
                         config.mode, config.seed, sim.renderer_name, config.camera_width_px,
                         config.camera_height_px, config.camera_hz)
                server.run(stop)
        finally:
            sim.close()


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    settings = settings_from_args(args)
    serve(config, settings, stop_on_signals())
    return 0
