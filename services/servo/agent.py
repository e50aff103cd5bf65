"""One robot's agent: its behaviour tree ticked once per control tick (pure, no I/O).

The servo service feeds :attr:`Agent.senses` with the robot's own sensor-derived messages and
calls :meth:`Agent.step` once per tick; the step returns what to send (the base twist after the
limiter, an arm goal, words, the errors). The trees are in :mod:`services.servo.tasks`; the
phase is the running :class:`~services.servo.tasks.core.Phase` node of the tree ("done" once
the tree succeeded, "failed" once it failed, with the phase and reason in :attr:`failure`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import py_trees
from py_trees.common import Status

from protocol import messages as m

from .config import ServoConfig
from .pd import TwistLimiter
from .senses import Senses, Twist
from .tasks import youbot1, youbot2
from .tasks.core import Context, Phase, phases, tree_message, walk
from .tasks.leaves import SayWord

RESUME_PHASES = {"view_said": "wait_grasped", "grasped_heard": "release",
                 "left_said": "retreat", "view_heard": "rejoin",
                 "grasped_said": "wait_left", "left_heard": "back_away"}
"""Where a restarted servo goes on, from the handover state its link learnt. youBot_2 after
"view" does not know where its take stood (its arm may be reaching into the held object):
``rejoin`` opens the gripper where it is, backs off and puts the arm out of the way before it
faces the object again; in a run without a restart the arm was sent to that pose at the start,
and the phase passes in the tick it begins."""
RESUME_HOLDING_YOUBOT1 = "present"
"""Where a restarted youBot_1 goes on before any word when its gripper holds the object."""


@dataclass
class Output:
    """What the agent sends after one control tick."""

    twist: Twist
    """v_long (m/s), v_trans (m/s), omega (rad/s) in base_link, within the limits."""
    arm_goal: m.ArmGoal | None = None
    words: list[str] = field(default_factory=list)
    error: dict[str, float | None] = field(default_factory=dict)
    ref_px: tuple[float | None, float | None] = (None, None)


def build_tree(ctx: Context) -> py_trees.behaviour.Behaviour:
    """The robot's tree (youBot_1's or youBot_2's by ``ctx.robot``)."""
    return (youbot1 if ctx.robot == "youbot1" else youbot2).build(ctx)


class Agent:
    """One robot's behaviour tree with its context."""

    def __init__(self, robot: str, config: ServoConfig) -> None:
        self.robot = robot
        self.c = config
        self.senses = Senses(robot)
        self.ctx = Context(robot, config, self.senses)
        self.root = build_tree(self.ctx)
        self.limiter = TwistLimiter(config.limits)
        self.phase = "init"
        self.phase_since = 0.0
        self.failure: str | None = None
        self._phase_nodes = phases(self.root)

    @property
    def phase_names(self) -> list[str]:
        """The tree's phases in the task's order."""
        return list(dict.fromkeys(p.name for p in self._phase_nodes))

    def resume(self, link_state: str, now: float, holding: bool = False) -> None:
        """Go on at sim time ``now`` from the handover state a restarted servo's link learnt
        from the partner (the arm service keeps its grip meanwhile): e.g. "grasped_heard" ->
        youBot_1's release (:data:`RESUME_PHASES`). Before any word, youBot_1 whose gripper
        ``holding`` the object (its own joint states: :func:`protocol.robot.grips_something`)
        had picked it up: it holds it out again and goes on to find youBot_2 (the arm's
        present, from wherever the arm is); from the start it would open the gripper."""
        target = RESUME_PHASES.get(link_state)
        if target is None and holding and self.robot == "youbot1":
            target = RESUME_HOLDING_YOUBOT1
        if target is not None:
            self.skip_to(target, now)

    def skip_to(self, phase: str, now: float) -> None:
        """Start the task at ``phase``: every phase and word before it in the tree counts as
        done (not run, not said again). ValueError for a phase the tree does not have."""
        if phase not in self.phase_names:
            raise ValueError(f"{self.robot} has no phase {phase!r}: {self.phase_names}")
        for node, _ in walk(self.root):
            if isinstance(node, Phase) and node.name == phase:
                break
            if isinstance(node, Phase):
                node.skip = True
            if isinstance(node, SayWord):
                node.said = True
        self.ctx.now = now
        self.phase, self.phase_since = phase, now

    def step(self, now: float, dt_s: float) -> Output:
        """One control tick at sim time ``now``."""
        ctx = self.ctx
        ctx.begin_tick(now, dt_s)
        (youbot1 if self.robot == "youbot1" else youbot2).observe(ctx)
        if self.root.status in (Status.INVALID, Status.RUNNING):
            self.root.tick_once()
        self._update_phase()
        cmd = ctx.cmd
        want = cmd.twist if self.root.status == Status.RUNNING else (0.0, 0.0, 0.0)
        twist = self.limiter(*want, dt_s)
        return Output(twist=twist, arm_goal=cmd.arm_goal, words=list(cmd.words),
                      error=dict(cmd.error), ref_px=cmd.ref_px)

    def _update_phase(self) -> None:
        st = self.root.status
        if st in (Status.SUCCESS, Status.FAILURE):
            if st == Status.FAILURE and self.failure is None:
                why = self.ctx.failure.text if self.ctx.failure else "the tree failed"
                self.failure = f"{self.phase}: {why}"
            name = "done" if st == Status.SUCCESS else "failed"
            if name != self.phase:
                self.phase, self.phase_since = name, self.ctx.now
            return
        running = [p for p in self._phase_nodes if p.status == Status.RUNNING]
        if running:
            self.phase, self.phase_since = running[-1].name, running[-1].since

    def tree_signature(self) -> tuple:
        """The phase and every node's status: what changes when the tree's message does (its
        notes aside), without building the message."""
        return (self.phase, tuple(node.status for node, _ in walk(self.root)))

    def tree(self, stamp: float) -> m.AgentTree:
        """The tree with every node's status, for ``coop/<robot>/agent/tree``."""
        return tree_message(self.root, self.robot, self.phase, stamp)


__all__ = ["RESUME_PHASES", "Agent", "Output", "build_tree"]
