"""``handover arm --robot youbotN``: the thin adapter around :class:`~.executor.ArmExecutor`.

Subscribes only to its own robot's ``arm/goal`` and ``joints/state``, the sim clock and, in
lockstep, the servo's ack; publishes ``arm/cmd``, ``gripper/cmd`` and ``arm/status``.

Lockstep: the arm acts once per tick, when the servo's :class:`~protocol.messages.LockstepAck`
for tick k arrives (by then the tick's joint state and any goal the servo sent are in the
ordered inbox, before the ack), then acks tick k itself, and only then: an arm restarted after
the servo's ack of tick k gets it again when the sim repeats tick k (the servo acks every repeat
of a tick it answered), so what the arm does at a tick never depends on which process came up
first; a re-ack of the tick it answered is acked again (its own ack may have been lost), not
acted on. Realtime: it acts on every joint state. A new episode (``Clock.episode`` changes) resets
the executor.
"""

from __future__ import annotations

import argparse

from protocol import messages as m
from services.runtime import Node, add_service_arguments, run_node
from services.settings import add_config_arguments, config_from_args

from .config import ArmConfig
from .executor import ArmExecutor, Output


class ArmService:
    """State and handlers of one arm process (I/O through the :class:`Node`)."""

    def __init__(self, node: Node, config: ArmConfig, lockstep: bool) -> None:
        self.node, self.c, self.lockstep = node, config, lockstep
        self.robot = node.robot
        self.k = node.keys
        self.executor = ArmExecutor(self.robot, config)
        self.joints: m.JointState | None = None
        self.episode: int | None = None
        self.acked: tuple[int, int] = (-1, -1)  # (episode, tick) last acked
        self.stale_joints = 0
        k, r = self.k, self.robot
        node.on(k.clock, m.Clock, self.on_clock)
        node.on(k.joints_state(r), m.JointState, self.on_joints)
        node.on(k.arm_goal(r), m.ArmGoal, self.on_goal)
        if lockstep:
            node.on(k.ack(r, "servo"), m.LockstepAck, self.on_servo_ack)

    # -- handlers -------------------------------------------------------------------------
    def _episode(self, episode: int) -> bool:
        """Follow the episode counter; False for a message of an older episode (a servo ack
        can arrive after the sim's first clock of the next episode: it must not reset)."""
        if self.episode is not None and episode < self.episode:
            return False
        if episode != self.episode:
            if self.episode is not None:
                self.node.log.info("episode %d: arm reset", episode)
            self.episode = episode
            self.executor.reset()
            self.acked = (episode, -1)
        return True

    def on_clock(self, clock: m.Clock) -> None:
        self._episode(clock.episode)

    def on_joints(self, js: m.JointState) -> None:
        self.joints = js
        if not self.lockstep:
            self.act(js.stamp, None, None)

    def on_goal(self, goal: m.ArmGoal) -> None:
        self.node.log.info("goal %d: %s%s", goal.goal_id, goal.name,
                           "" if goal.target_base_m is None else f" at {goal.target_base_m}")
        self.executor.submit(goal)

    def on_servo_ack(self, ack: m.LockstepAck) -> None:
        if not self._episode(ack.episode):
            return
        if (ack.episode, ack.tick) <= self.acked:
            if (ack.episode, ack.tick) == self.acked:  # the servo's re-ack of a repeated tick:
                self.node.ack(ack.tick, ack.episode, ack.stamp)  # ours may have been lost
            return  # answered: not acted on again
        self.act(ack.stamp, ack.tick, ack.episode)

    # -- acting ---------------------------------------------------------------------------
    def act(self, now_s: float, tick: int | None, episode: int | None) -> Output:
        """Update the executor and publish its commands and statuses; lockstep: then ack."""
        if tick is not None and self.joints is not None and self.joints.tick != tick:
            self.stale_joints += 1  # the tick's joint state should precede the ack
            if self.stale_joints <= 5:
                self.node.log.warning("tick %d: latest joint state is of tick %d", tick,
                                      self.joints.tick)
        out = self.executor.update(now_s, self.joints)
        node, k, r = self.node, self.k, self.robot
        if out.arm is not None:
            node.publish(k.arm_cmd(r), out.arm)
        if out.gripper is not None:
            node.publish(k.gripper_cmd(r), out.gripper)
        for st in out.statuses:
            node.publish(k.arm_status(r), st)
            if st.state in ("done", "failed"):
                node.log.info("goal %d %s: %s at %.2f s%s", st.goal_id, st.name, st.state,
                              st.stamp, f" ({st.reason})" if st.reason else "")
        if out.repeat is not None:
            node.publish(k.arm_status(r), out.repeat)
        if tick is not None and episode is not None:
            node.ack(tick, episode, now_s)
            self.acked = (episode, tick)
        return out

    def ready_keys(self) -> list[str]:
        """Keys whose subscribers must be there before the first ack (lockstep)."""
        k, r = self.k, self.robot
        return [k.arm_cmd(r), k.gripper_cmd(r), k.ack(r, "arm")]


SERVICE = "arm"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``--robot``, ``--lockstep``, the Zenoh flags, ``--arm-config FILE`` and one flag per
    ArmConfig field (:mod:`services.settings`)."""
    add_service_arguments(p)
    add_config_arguments(p, ArmConfig, SERVICE)


def build(node: Node, config: ArmConfig, *, lockstep: bool) -> ArmService:
    """Register the arm's handlers on ``node``; in lockstep wait (up to 30 s) for subscribers
    to its commands and ack."""
    svc = ArmService(node, config, lockstep)
    if lockstep and not node.wait_ready(svc.ready_keys()):
        node.log.warning("no subscriber for %s yet; going on", svc.ready_keys())
    return svc


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args, ArmConfig, SERVICE)  # before any session: bad flags exit

    def start(node: Node, a: argparse.Namespace) -> None:
        build(node, config, lockstep=a.lockstep)  # acts in its handlers: no idle callback

    return run_node(args, SERVICE, start)
