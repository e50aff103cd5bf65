"""``handover servo --robot youbotN``: the thin adapter around :class:`~.agent.Agent`.

Subscribes only to its own robot's sensor and service keys and to the words addressed to it;
publishes the wheel speeds (inverse eq. 1), arm goals, words, the errors and the phase. In
lockstep it acts once per sim tick, at the clock that closes the tick, after the perception
results of that tick's frame have arrived; then it acks (see services/runtime.py).
"""

from __future__ import annotations

import argparse

import numpy as np

from protocol import messages as m
from protocol.robot import WHEEL_MAX_SPEED_RADPS, wheels_from_twist
from services.runtime import IMAGE, Node, add_service_arguments, run_node

from .agent import Agent, pixel_depth_points
from .config import ServoConfig

DEPTH_WINDOW_PX = 2
"""Half size of the window whose median valid depth is one wall point."""


def wheel_command(twist: tuple[float, float, float], stamp: float) -> m.BaseCommand:
    """Inverse eq. 1, scaled down together if a wheel would exceed its speed limit."""
    w = wheels_from_twist(*twist)
    peak = float(np.max(np.abs(w)))
    if peak > WHEEL_MAX_SPEED_RADPS:
        w = w * (WHEEL_MAX_SPEED_RADPS / peak)
    return m.BaseCommand(stamp=stamp, wheel_speeds_radps=tuple(float(v) for v in w))


def depth_at(depth_mm: np.ndarray, u: int, v: int) -> float | None:
    win = depth_mm[max(0, v - DEPTH_WINDOW_PX):v + DEPTH_WINDOW_PX + 1,
                   max(0, u - DEPTH_WINDOW_PX):u + DEPTH_WINDOW_PX + 1]
    valid = win[win > 0]
    return float(np.median(valid)) / 1000.0 if valid.size else None


class ServoService:
    """State and handlers of one servo process (I/O through the :class:`Node`)."""

    def __init__(self, node: Node, config: ServoConfig, lockstep: bool) -> None:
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
        self.word_seq = 0
        r = self.robot
        node.on(k.clock, m.Clock, self.on_clock)
        node.on(k.perception_object(r), m.PerceptionObject, self.agent_call("on_object"))
        node.on(k.perception_markers(r), m.PerceptionMarkers, self.agent_call("on_markers"))
        node.on(k.camera_info(r), m.CameraInfo, self.on_info)
        node.on(k.joints_state(r), m.JointState, self.agent_call("on_joints"))
        node.on(k.base_odom(r), m.Odometry, self.agent_call("on_odom"))
        node.on(k.arm_status(r), m.ArmStatus, self.agent_call("on_arm_status"))
        node.on(k.link(self.partner, r), m.LinkWord, self.on_word)
        if r == "youbot1":
            node.on(k.camera_depth(r), IMAGE, self.on_depth)
            node.on(k.laser_scan(r), m.LaserScan, self.agent_call("on_laser"))

    def agent_call(self, name: str):
        return lambda msg: getattr(self.agent, name)(msg)

    def on_info(self, info: m.CameraInfo) -> None:
        self.agent.on_camera_info(info)
        self.frame_tick = info.tick

    def on_depth(self, img) -> None:
        info = self.agent.info
        if info is None or (img.header.width, img.header.height) != (info.width, info.height):
            return
        (ul, vl), (ur, vr) = pixel_depth_points(info, self.c)
        self.agent.on_wall_depth(img.header.stamp, depth_at(img.pixels, ul, vl),
                                 depth_at(img.pixels, ur, vr))

    def on_word(self, word: m.LinkWord) -> None:
        if word.kind == "word":
            self.agent.on_word(word.word)

    def on_clock(self, clock: m.Clock) -> None:
        if clock.episode != self.episode:
            self.episode = clock.episode
            self.agent = Agent(self.robot, self.c)
            self.last_tick = (clock.episode, -1)
            self.frame_tick = None
            self.word_seq = 0
        if (clock.episode, clock.tick) <= self.last_tick:
            return  # a repeat of a tick already answered
        self.pending = clock
        self.try_act()

    def _perception_ready(self, clock: m.Clock) -> bool:
        if not self.lockstep or self.frame_tick != clock.tick:
            return True
        a = self.agent
        return (a.obj is not None and a.obj.tick == clock.tick and a.markers is not None
                and a.markers.tick == clock.tick)

    def try_act(self) -> None:
        clock = self.pending
        if clock is None or not self._perception_ready(clock):
            return
        self.pending = None
        self.last_tick = (clock.episode, clock.tick)
        out = self.agent.step(clock.stamp, clock.dt_s)
        node, k, r = self.node, self.k, self.robot
        node.publish(k.base_cmd(r), wheel_command(out.twist, clock.stamp))
        if out.arm_goal is not None:
            node.publish(k.arm_goal(r), out.arm_goal)
        for word in out.words:
            self.word_seq += 1
            node.publish(k.link(r, self.partner), m.LinkWord(
                stamp=clock.stamp, kind="word", seq=self.word_seq, word=word))
            node.log.info("said %r at %.2f s", word, clock.stamp)
        a = self.agent
        node.publish(k.servo_error(r), m.ServoError(
            stamp=clock.stamp, phase=a.phase, e_x_px=out.error.get("e_x_px"),
            e_y_px=out.error.get("e_y_px"), e_z_px2=out.error.get("e_z_px2"),
            e_d_m=out.error.get("e_d_m")))
        node.publish(k.agent_state(r), m.AgentState(
            stamp=clock.stamp, robot=r, phase=a.phase, phase_since=a.phase_since,
            failure=a.failure))
        if self.lockstep:
            node.ack(clock.tick, clock.episode, clock.stamp)

    def ready_keys(self) -> list[str]:
        k, r = self.k, self.robot
        return [k.base_cmd(r), k.arm_goal(r), k.ack(r, "servo")]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p)


def build(node: Node, args: argparse.Namespace):
    svc = ServoService(node, ServoConfig(), args.lockstep)
    if args.lockstep and not node.wait_ready(svc.ready_keys()):
        node.log.warning("no subscriber for %s yet; going on", svc.ready_keys())
    return svc.try_act


def run(args: argparse.Namespace) -> int:
    return run_node(args, "servo", build)
