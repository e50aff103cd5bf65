"""``handover servo --robot youbotN``: the thin adapter around :class:`~.agent.Agent`.

Subscribes only to its own robot's sensor and service keys and to the link addressed to it;
publishes the wheel speeds (inverse eq. 1), arm goals, words, the errors and the phase. In
lockstep it acts once per sim tick, at the clock that closes the tick, after the perception
results of that tick's frame have arrived; then it acks (see services/runtime.py). A repeat
of a tick it answered (the sim waits for a lost ack, or for an arm that missed it) is acked
again, not acted on.

The words go through a :class:`protocol.handover.LinkEnd` (sequence numbers, acks, resends,
``--link-loss`` / ``--link-delay`` impairment). A queryable on its own link key answers the
link's log, and at start-up the servo asks the partner's, so a restarted servo learns where the
handover stands. youBot_1's release goal is sent only when the link says "grasped" was heard.
"""

from __future__ import annotations

import argparse

import numpy as np
import zenoh

from protocol import codec
from protocol import messages as m
from protocol.handover import (
    LinkConfig,
    LinkEnd,
    ProtocolError,
    add_link_arguments,
    link_fault_args,
    parse_outage,
)
from protocol.robot import WHEEL_MAX_SPEED_RADPS, grips_something, wheels_from_twist
from services.runtime import IMAGE, Node, add_service_arguments, run_node
from services.settings import add_config_arguments, config_from_args

from .agent import Agent
from .config import ServoConfig

DEPTH_WINDOW_PX = 2
"""Half size of the window whose median valid depth is one wall point."""
FLOOR_ROWS_FRAC = 0.08
"""youBot_2's free-floor check: the lowest rows (this fraction of the height) ..."""
FLOOR_COLS_FRAC = 0.30
"""... of the centre columns (this fraction of the width)."""
TREE_REPEAT_S = 1.0
"""The tree goes out when a node's status changes and at least this often (sim s)."""


def pixel_depth_points(info: m.CameraInfo, c: ServoConfig) -> tuple[tuple[int, int], ...]:
    """The two depth-image points (u, v) of the wall alignment: left, right."""
    v = int(round(c.wall_row_frac * (info.height - 1)))
    return ((int(round(c.wall_col_frac * (info.width - 1))), v),
            (int(round((1.0 - c.wall_col_frac) * (info.width - 1))), v))


def wheel_command(twist: tuple[float, float, float], stamp: float) -> m.BaseCommand:
    """Inverse eq. 1, scaled down together if a wheel would exceed its speed limit."""
    w = wheels_from_twist(*twist)
    peak = float(np.max(np.abs(w)))
    if peak > WHEEL_MAX_SPEED_RADPS:
        w = w * (WHEEL_MAX_SPEED_RADPS / peak)
    return m.BaseCommand(stamp=stamp, wheel_speeds_radps=tuple(float(v) for v in w))


def floor_ahead_m(depth_mm: np.ndarray) -> float | None:
    """Nearest valid depth (m) in the centre of the lowest rows; None when none is valid (the
    floor there is within the depth range when nothing stands in front of the camera)."""
    h, w = depth_mm.shape
    rows = max(1, int(round(FLOOR_ROWS_FRAC * h)))
    c0 = int(round((0.5 - FLOOR_COLS_FRAC / 2) * w))
    win = depth_mm[h - rows:, c0:w - c0]
    valid = win[win > 0]
    if valid.size < 0.5 * win.size:
        return None
    return float(valid.min()) / 1000.0


def depth_at(depth_mm: np.ndarray, u: int, v: int) -> float | None:
    win = depth_mm[max(0, v - DEPTH_WINDOW_PX):v + DEPTH_WINDOW_PX + 1,
                   max(0, u - DEPTH_WINDOW_PX):u + DEPTH_WINDOW_PX + 1]
    valid = win[win > 0]
    return float(np.median(valid)) / 1000.0 if valid.size else None


class ServoService:
    """State and handlers of one servo process (I/O through the :class:`Node`)."""

    def __init__(self, node: Node, config: ServoConfig, lockstep: bool,
                 link: LinkConfig | None = None) -> None:
        self.node, self.c, self.lockstep = node, config, lockstep
        self.robot = node.robot
        self.partner = "youbot2" if self.robot == "youbot1" else "youbot1"
        k = node.keys
        self.k = k
        self.episode: int | None = None
        self.agent = Agent(self.robot, config)
        self.last_tick: tuple[int, int] = (-1, -1)
        self.pending: m.Clock | None = None
        self.frame_tick: int | None = None
        self.link_config = link or LinkConfig()
        self.link = self._new_link()
        self._refused = 0
        self._link_stamp = 0.0
        self.blocked_goals = 0
        self.stale: list[str] = []
        """The inputs the watchdog found too old at the latest tick (the base stopped)."""
        self._tree_sig: tuple | None = None
        self._tree_sent_s = -1.0
        r = self.robot
        node.on(k.clock, m.Clock, self.on_clock)
        node.on(k.perception_object(r), m.PerceptionObject, self.senses_call("on_object"))
        node.on(k.perception_markers(r), m.PerceptionMarkers, self.senses_call("on_markers"))
        node.on(k.camera_info(r), m.CameraInfo, self.on_info)
        node.on(k.joints_state(r), m.JointState, self.senses_call("on_joints"))
        node.on(k.base_odom(r), m.Odometry, self.senses_call("on_odom"))
        node.on(k.arm_status(r), m.ArmStatus, self.senses_call("on_arm_status"))
        node.on(k.link(self.partner, r), m.LinkWord, self.on_word)
        node.on(k.camera_depth(r), IMAGE, self.on_depth)
        if r == "youbot1":
            node.on(k.laser_scan(r), m.LaserScan, self.senses_call("on_laser"))
        self.queryable = None
        self.joined = False

    def _new_link(self) -> LinkEnd:
        """A fresh link end; its impairment is seeded by ``--link-seed`` and the robot (each end
        draws its own), so a run with the same link seed is impaired alike."""
        seed = self.link_config.seed * 2 + (0 if self.robot == "youbot1" else 1)
        return LinkEnd(self.robot, self.link_config, seed)

    def declare_link(self, session: zenoh.Session) -> None:
        """The queryable answering this end's log, and the partner's log asked once."""
        key = self.k.link(self.robot, self.partner)
        self.queryable = session.declare_queryable(key)
        try:
            replies = list(session.get(self.k.link(self.partner, self.robot), timeout=2.0))
        except zenoh.ZError as exc:  # pragma: no cover - a session error, not a silent peer
            self.node.log.warning("link log query failed: %s", exc)
            return
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                log = codec.decode_json(m.LinkLog, reply.ok.payload.to_bytes(),
                                        str(reply.ok.encoding))
                heard = self.link.sync(log, log.stamp)
            except (codec.DecodeError, ValueError) as exc:
                self.node.log.warning("bad link log from %s: %s", self.partner, exc)
                continue
            for word in heard:
                self.agent.senses.on_word(word)
            if self.link.state != "idle":
                self.joined = True  # the agent resumes at the first clock (its phase timer)
            self.node.log.info("joined the handover: %s (partner said %s)", self.link.state,
                               [w.word for w in log.said])

    def answer_queries(self) -> None:
        """Reply to queries on this end's link key (polled: no Zenoh call in a callback)."""
        if self.queryable is None:
            return
        while True:
            q = self.queryable.try_recv()
            if q is None:
                return
            log = self.link.log(self._link_stamp)
            q.reply(q.key_expr, codec.encode(log), encoding=codec.JSON)

    def senses_call(self, name: str):
        return lambda msg: getattr(self.agent.senses, name)(msg)

    def on_info(self, info: m.CameraInfo) -> None:
        self.agent.senses.on_camera_info(info)
        self.frame_tick = info.tick

    def on_depth(self, img) -> None:
        s = self.agent.senses
        info = s.info
        if info is None or (img.header.width, img.header.height) != (info.width, info.height):
            return
        s.on_depth(img.pixels, img.header.stamp)
        if self.robot == "youbot2":
            s.on_floor_ahead(floor_ahead_m(img.pixels))
            return
        (ul, vl), (ur, vr) = pixel_depth_points(info, self.c)
        s.on_wall_depth(img.header.stamp, depth_at(img.pixels, ul, vl),
                        depth_at(img.pixels, ur, vr))

    def on_word(self, msg: m.LinkWord) -> None:
        try:
            self.link.receive(msg, self._link_stamp)
        except ProtocolError as exc:  # valid JSON, but not a message the partner can send
            self.node.count_invalid(self.k.link(self.partner, self.robot), str(exc))

    def on_clock(self, clock: m.Clock) -> None:
        if self.episode is None:  # the first clock of this process: a restart?
            j = self.agent.senses.joints  # this tick's: the sim sends them before the clock
            if j is None:  # (a subscription begun between them): the grip is not known, and
                return  # a restart holding the object must not start over: the next clock
            holding = grips_something(j.finger_position_m, j.finger_stalled)
            if self.joined or holding:  # joined a running handover: keep what it learnt
                self.episode = clock.episode
                self.last_tick = (clock.episode, -1)
                if holding:
                    self.node.log.info("joined holding the object (both fingers closed on it)")
                self.agent.resume(self.link.state, clock.stamp, holding)
        if clock.episode != self.episode:
            self.episode = clock.episode
            self.agent = Agent(self.robot, self.c)
            self._tree_sig = None
            self.last_tick = (clock.episode, -1)
            self.frame_tick = None
            self.link = self._new_link()
            self._refused = 0
        if (clock.episode, clock.tick) <= self.last_tick:
            if self.lockstep and (clock.episode, clock.tick) == self.last_tick:
                # The sim repeats a tick while an ack is missing: ours may have been lost, or
                # the arm (restarted) missed it and acts only on our ack. Ack again; act once.
                self.node.ack(clock.tick, clock.episode, clock.stamp)
            return
        self.pending = clock
        self.try_act()

    def _perception_ready(self, clock: m.Clock) -> bool:
        if not self.lockstep or self.frame_tick != clock.tick:
            return True
        s = self.agent.senses
        return (s.obj is not None and s.obj.tick == clock.tick and s.markers is not None
                and s.markers.tick == clock.tick)

    def try_act(self) -> None:
        clock = self.pending
        if clock is None or not self._perception_ready(clock):
            return
        self.pending = None
        self.last_tick = (clock.episode, clock.tick)
        self._link_stamp = clock.stamp
        node, k, r = self.node, self.k, self.robot
        first = self.link.step(clock.stamp)
        for word in first.heard:
            self.agent.senses.on_word(word)
            node.log.info("heard %r at %.2f s", word, clock.stamp)
        out = self.agent.step(clock.stamp, clock.dt_s)
        stale = self.agent.senses.stale_inputs(clock.stamp, self.c.input_max_age_s)
        if stale != self.stale:
            if stale:
                node.log.warning("%.2f s: stopping the base: %s older than %g s", clock.stamp,
                                 ", ".join(stale), self.c.input_max_age_s)
            else:
                node.log.warning("%.2f s: inputs fresh again: the base goes on", clock.stamp)
            self.stale = stale
        twist = (0.0, 0.0, 0.0) if stale else out.twist  # the watchdog
        node.publish(k.base_cmd(r), wheel_command(twist, clock.stamp))
        goal = out.arm_goal
        if goal is not None and goal.name == "release" and r == "youbot1" and \
                not self.link.may_open():
            self.blocked_goals += 1  # never reached by the agent's phases: a last guard
            node.log.error("release blocked: 'grasped' not heard")
            goal = None
        if goal is not None:
            node.publish(k.arm_goal(r), goal)
        for word in out.words:
            try:
                self.link.say(word, clock.stamp)
            except ProtocolError as exc:
                node.log.error("not saying %r: %s", word, exc)
                continue
            node.log.info("said %r at %.2f s", word, clock.stamp)
        second = self.link.step(clock.stamp)  # sends what was said; may deliver a held word
        for word in second.heard:
            self.agent.senses.on_word(word)
            node.log.info("heard %r at %.2f s", word, clock.stamp)
        if self.link.refused > self._refused:
            node.count_invalid(k.link(self.partner, r), "a word said before the word of "
                                                        "this robot it answers: not true")
            self._refused = self.link.refused
        for msg in [*first.send, *second.send]:
            node.publish(k.link(r, self.partner), msg)
        a = self.agent
        node.publish(k.servo_error(r), m.ServoError(
            stamp=clock.stamp, phase=a.phase, e_x_px=out.error.get("e_x_px"),
            e_y_px=out.error.get("e_y_px"), e_z_px2=out.error.get("e_z_px2"),
            e_d_m=out.error.get("e_d_m"), e_z_m=out.error.get("e_z_m"),
            ref_u_px=out.ref_px[0], ref_v_px=out.ref_px[1]))
        node.publish(k.agent_state(r), m.AgentState(
            stamp=clock.stamp, robot=r, phase=a.phase, phase_since=a.phase_since,
            failure=a.failure))
        self.publish_tree(clock.stamp)
        if self.lockstep:
            node.ack(clock.tick, clock.episode, clock.stamp)

    def publish_tree(self, stamp: float) -> None:
        """The tree on ``agent/tree`` when a node's status changed, and once a sim second."""
        sig = self.agent.tree_signature()
        if sig == self._tree_sig and stamp - self._tree_sent_s < TREE_REPEAT_S:
            return
        self._tree_sig, self._tree_sent_s = sig, stamp
        self.node.publish(self.k.agent_tree(self.robot), self.agent.tree(stamp))

    def ready_keys(self) -> list[str]:
        k, r = self.k, self.robot
        return [k.base_cmd(r), k.arm_goal(r), k.ack(r, "servo")]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p)
    add_link_arguments(p.add_argument_group("link"), to_servos=False)
    add_config_arguments(p, ServoConfig, "servo")


def servo_config_from_args(args: argparse.Namespace) -> ServoConfig:
    """The :class:`ServoConfig` of ``--servo-config`` and the flags (SystemExit when bad)."""
    return config_from_args(args, ServoConfig, "servo")


def link_config_from_args(args: argparse.Namespace) -> LinkConfig:
    """The link settings of the flags; SystemExit with the reason when they are invalid."""
    try:
        # the range checks, with their words
        link_fault_args(args.link_loss, args.link_delay, args.link_seed)
        outages = tuple(parse_outage(t) for t in args.link_outage)
        return LinkConfig(loss=args.link_loss, delay_s=args.link_delay, seed=args.link_seed,
                          outages=outages)
    except ValueError as exc:
        raise SystemExit(f"handover servo: bad link flags: {exc}") from None


def build(node: Node, args: argparse.Namespace):
    svc = ServoService(node, servo_config_from_args(args), args.lockstep,
                       link_config_from_args(args))
    svc.declare_link(node.session)
    if args.lockstep and not node.wait_ready(svc.ready_keys()):
        node.log.warning("no subscriber for %s yet; going on", svc.ready_keys())

    def idle() -> None:
        svc.answer_queries()
        svc.try_act()
    return idle


def run(args: argparse.Namespace) -> int:
    link_config_from_args(args)  # bad flags: exit with the reason before any session opens
    servo_config_from_args(args)
    return run_node(args, "servo", build)
