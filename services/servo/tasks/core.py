"""What every leaf of the robots' behaviour trees shares: the tick's context and a few node kinds.

- :class:`Context`: the robot's :class:`~services.servo.senses.Senses`, its configuration, the
  sim time of the tick, what the tick commands (:class:`Command`) and what the robot remembers
  across phases (:class:`Memory`). Leaves read the senses and write the command; nothing here
  does I/O, so a leaf is ticked in a test by filling the senses by hand.
- :class:`Leaf` and :class:`Condition`: py_trees behaviours with the context.
- :class:`Phase`: a named stretch of the task with its sim-time timeout (the phase names the
  dashboard, the evaluation and the recorder show are these nodes' names).
- :class:`Recover`: retries its child after the failures it names, a counted number of times,
  running a recovery in between.
- :func:`tree_message`: the tree as an :class:`~protocol.messages.AgentTree`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
import py_trees
from py_trees.common import Status

from protocol import messages as m

from ..config import ServoConfig
from ..mapping import OccupancyGrid
from ..senses import Senses, Twist

FailureKind = str
"""Why a leaf failed, for :class:`Recover`: "lost" (a target out of view), "missed" (an arm
goal that did not grip), "arm" (an arm goal failed), "timeout", "blocked", "unseen" (a target
needed for a goal not in view), "dropped" (the held object lost)."""


@dataclass
class Command:
    """What one tick asks for: the twist before the limiter, an arm goal, words, the errors."""

    twist: Twist = (0.0, 0.0, 0.0)
    arm_goal: m.ArmGoal | None = None
    words: list[str] = field(default_factory=list)
    error: dict[str, float | None] = field(default_factory=dict)
    ref_px: tuple[float | None, float | None] = (None, None)
    """The image reference (C_xd, C_yd) px the errors were taken against, None where none."""


@dataclass
class Memory:
    """What the robot keeps across phases (odometry frame, m)."""

    arm_pose: str | None = None
    """The latest named arm goal sent (the pose the arm is in or going to)."""
    last_goal_id: int = 0
    grasp_target_m: np.ndarray | None = None
    """youBot_1: the object's centre in base_link, fixed at the start of the grasp."""
    end_face_height_m: float | None = None
    """youBot_2: the held object's end-face height, measured by depth (median)."""
    end_face_heights: list[float] = field(default_factory=list)
    end_face_odom: np.ndarray | None = None
    """youBot_2: the held end face's centre (x, y in the odometry frame), measured by depth
    while it was beyond the depth minimum (median), followed by odometry from there on."""
    end_face_odoms: list[np.ndarray] = field(default_factory=list)
    take_target_m: np.ndarray | None = None
    place_spot_m: np.ndarray | None = None
    """youBot_2: the set-down spot in base_link, fixed at the start of the place."""
    place_spot_odom: np.ndarray | None = None
    """The set-down spot (odometry frame), whenever the place code was seen."""
    place_code_odom: np.ndarray | None = None
    """youBot_2: the place code's centre at its latest sighting (x, y in the odometry frame,
    height in base_link; m): at its measured depth, or beyond the depth range on its ray at
    the range's end ..."""
    place_code_ranged: bool = False
    """... whether that sighting had a depth ..."""
    place_code_seen_s: float | None = None
    """... and its frame's stamp (sim s)."""
    partner_xy_odom: np.ndarray | None = None
    """youBot_2: where youBot_1 stands after its retreat, known from the take; None once the
    depth image showed that place empty."""
    partner_gone_s: float | None = None
    partner_front_odom: np.ndarray | None = None
    """youBot_1: the point (x, y) before the code of youBot_2 it hands over at (its front's,
    or a side's: :func:`.youbot1.choose_partner_side`)."""
    partner_front_heading_rad: float | None = None
    """... and the heading (odometry frame) that faces that code from there ..."""
    partner_centre_odom: np.ndarray | None = None
    """... and youBot_2's pedestal centre ..."""
    partner_yaw_odom: float | None = None
    """... and its heading ..."""
    partner_poses: list[tuple[float, float, float]] = field(default_factory=list)
    """... from these latest estimates (x, y, yaw) ..."""
    partner_side: str | None = None
    """... and the side of it youBot_1 hands over at ("front", "left", ...; None: not chosen
    yet, the front) ..."""
    partner_stand_m: float | None = None
    """... the distance from that code youBot_1 goes to look for it from (None: not chosen
    yet, ``partner_front_look_m``) ..."""
    partner_side_checked_s: float = -1.0
    """... last checked reachable at this sim time."""
    laser_objects_odom: list[np.ndarray] = field(default_factory=list)
    """youBot_1: partner-sized things the laser has shown (odometry frame), latest first."""
    looked_at_odom: list[np.ndarray] = field(default_factory=list)
    """youBot_1: the partner-sized laser objects it has looked at from a distance."""
    candidate_odom: np.ndarray | None = None
    """... and the one it goes to look at now."""
    thin_returns_odom: list[np.ndarray] = field(default_factory=list)
    """youBot_1: narrow laser returns (thin upright things) from every scan, latest first ..."""
    thin_visited_odom: list[np.ndarray] = field(default_factory=list)
    """... the ones it drove to look at ..."""
    thin_target_odom: np.ndarray | None = None
    """... and the one it drives to now."""
    looked_from_odom: list[np.ndarray] = field(default_factory=list)
    """youBot_1: where it looked round for the object from ..."""
    vantage_odom: np.ndarray | None = None
    """... and where it goes to look from next."""
    object_odom: np.ndarray | None = None
    """youBot_1: the cylinder on the floor (x, y), from the latest frame that showed it while
    the arm looked for it ..."""
    round_to_object_odom: np.ndarray | None = None
    """... and the point youBot_1 goes round to, to see it with nothing in the way."""
    grid: OccupancyGrid | None = None
    """youBot_1: its laser's occupancy grid (odometry frame), every scan integrated."""
    grid_stamp_s: float = -1.0
    """... the stamp of the latest scan in it."""


@dataclass
class Failure:
    kind: FailureKind
    text: str
    detail: str = ""
    """The underlying reason without the leaf's wording (e.g. the arm's reason)."""


class Context:
    """One robot's tick context, shared by every node of its tree."""

    def __init__(self, robot: str, config: ServoConfig, senses: Senses | None = None) -> None:
        self.robot = robot
        self.c = config
        self.s = senses or Senses(robot)
        self.mem = Memory()
        self.now = 0.0
        self.dt_s = 0.0
        self.cmd = Command()
        self.failure: Failure | None = None
        self.held_back: tuple[float, str] | None = None
        """(sim s, why) the latest tick a guard held the robot back from where it drove."""
        self._goal_id = 0
        self._goal: m.ArmGoal | None = None
        self._goal_names: dict[int, str] = {}

    def begin_tick(self, now: float, dt_s: float) -> None:
        self.now, self.dt_s = now, dt_s
        self.cmd = Command()

    def drive(self, v_l: float, v_t: float, omega: float) -> None:
        self.cmd.twist = (float(v_l), float(v_t), float(omega))

    def send_goal(self, name: str, target_m=None) -> int:
        """Queue the arm goal ``name`` (with its base_link target, m); its goal id: after
        every id this servo sent or heard of (the arm's statuses of a goal sent before a
        restart keep coming, and must not answer a new goal)."""
        self._goal_id = max(self._goal_id, max(self.s.arm_status, default=0)) + 1
        self._goal_names[self._goal_id] = name
        self.cmd.arm_goal = self._goal = m.ArmGoal(
            stamp=self.now, goal_id=self._goal_id, name=name,
            target_base_m=None if target_m is None else tuple(float(v) for v in target_m[:3]))
        self.mem.arm_pose, self.mem.last_goal_id = name, self._goal_id
        return self._goal_id

    def resend_goal(self, goal_id: int) -> None:
        """Queue goal ``goal_id`` again if it is the latest, with the same id (an arm that
        knows it answers with its status; a restarted one runs it)."""
        if self._goal is not None and self._goal.goal_id == goal_id:
            self.cmd.arm_goal = self._goal.model_copy(update={"stamp": self.now})

    def goal_status(self, goal_id: int) -> m.ArmStatus | None:
        """The latest status of goal ``goal_id`` as this servo sent it (by id and name; None:
        none heard)."""
        st = self.s.arm_status.get(goal_id)
        return st if st is not None and self._goal_names.get(goal_id) == st.name else None

    def goal_heard_s(self, goal_id: int) -> float | None:
        """The stamp of the latest status of ``goal_id`` (None: none heard)."""
        st = self.goal_status(goal_id)
        return None if st is None else st.stamp

    def goal_state(self, goal_id: int) -> tuple[str | None, str | None]:
        st = self.goal_status(goal_id)
        return (st.state, st.reason) if st else (None, None)

    def say(self, word: str) -> None:
        self.cmd.words.append(word)

    def fail(self, kind: FailureKind, text: str, detail: str = "") -> Status:
        """Record why the tick's failing leaf failed; FAILURE, to return."""
        self.failure = Failure(kind, text, detail or text)
        return Status.FAILURE


class Leaf(py_trees.behaviour.Behaviour):
    """A behaviour with the robot's :class:`Context`."""

    def __init__(self, name: str, ctx: Context) -> None:
        super().__init__(name)
        self.ctx = ctx


class Condition(Leaf):
    """A leaf that only checks (SUCCESS or FAILURE, never RUNNING): :meth:`check` is the
    condition, its string the reason when false."""

    def check(self) -> str | None:
        """None when the condition holds, else why not."""
        raise NotImplementedError

    kind: FailureKind = "guard"
    """The failure kind recorded when the condition is false."""

    def update(self) -> Status:
        why = self.check()
        if why is None:
            self.feedback_message = ""
            return Status.SUCCESS
        self.feedback_message = why
        return self.ctx.fail(self.kind, why)


def running_leaf(node: py_trees.behaviour.Behaviour) -> py_trees.behaviour.Behaviour:
    """The deepest running node under ``node`` (along its running children; ``node`` itself
    when none of its children runs)."""
    while True:
        child = next((c for c in node.children if c.status == Status.RUNNING), None)
        if child is None:
            return node
        node = child


class Phase(py_trees.decorators.Decorator):
    """A named stretch of the task. Its child fails the phase, or succeeds it; after
    ``timeout_s`` of sim time the child is stopped and the phase fails ("timeout after ... s"),
    or, with ``timeout_ok``, succeeds (a courtesy phase that goes on as far as it got). A phase
    marked ``skip`` (a restarted servo resuming later in the task) succeeds at once."""

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, ctx: Context,
                 timeout_s: float | None = None, timeout_ok: bool = False) -> None:
        super().__init__(name=name, child=child)
        self.ctx = ctx
        self.timeout_s = timeout_s
        self.timeout_ok = timeout_ok
        self.since = 0.0
        self.skip = False

    def tick(self):
        if self.skip:
            if self.status != Status.SUCCESS:
                self.status = Status.SUCCESS
                self.feedback_message = "skipped (resumed later in the task)"
            yield self
            return
        yield from super().tick()

    def initialise(self) -> None:
        self.since = self.ctx.now
        self.feedback_message = ""

    def update(self) -> Status:
        st = self.decorated.status
        if st != Status.RUNNING or self.timeout_s is None:
            return st
        if self.ctx.now - self.since <= self.timeout_s:
            return Status.RUNNING
        leaf = running_leaf(self.decorated)
        self.decorated.stop(Status.INVALID)
        if self.timeout_ok:
            self.feedback_message = f"timed out after {self.timeout_s:g} s: going on"
            return Status.SUCCESS
        self.feedback_message = f"timeout after {self.timeout_s:g} s"
        text = self.feedback_message
        if leaf is self.decorated:
            if leaf.feedback_message:
                text += f" ({leaf.feedback_message})"
        else:  # the node the time ran out in, and what it was at
            text += f" (in {leaf.name!r}" + (
                f": {leaf.feedback_message})" if leaf.feedback_message else ")")
        held = self.ctx.held_back
        if held is not None and self.ctx.now - held[0] < 1.0:
            text += f": {held[1]}"
        self.ctx.fail("timeout", text)
        return Status.FAILURE


class Recover(py_trees.composites.Composite):
    """Runs ``main`` again after a failure of one of the kinds ``on`` (at most ``attempts``
    times), running ``recovery`` first when one is given; any other failure, a failed recovery
    or one failure too many fails it (the recovery runs only after the kinds ``recover_on``,
    all of ``on`` by default). ``reason`` says in words why it fires; ``too_many`` words the
    last failure from the count and the failure's detail."""

    def __init__(self, name: str, main: py_trees.behaviour.Behaviour, ctx: Context,
                 on: Iterable[FailureKind], attempts: int, reason: str,
                 recovery: py_trees.behaviour.Behaviour | None = None,
                 too_many: Callable[[int, str], str] | None = None,
                 recover_on: Iterable[FailureKind] | None = None) -> None:
        super().__init__(name=name, children=[main] + ([recovery] if recovery else []))
        self.recover_on = frozenset(on if recover_on is None else recover_on)
        self.main, self.recovery, self.ctx = main, recovery, ctx
        self.on = frozenset(on)
        self.attempts = attempts
        self.reason = reason
        self.too_many = too_many
        self.failures = 0

    def tick(self):
        if self.status != Status.RUNNING:
            for child in self.children:
                if child.status != Status.INVALID:
                    child.stop(Status.INVALID)
            self.failures = 0
            self.current_child = self.main
            self.feedback_message = ""
            self.initialise()
        child = self.current_child
        yield from child.tick()
        st = child.status
        if st == Status.RUNNING:
            self.status = Status.RUNNING
        elif child is self.recovery:
            if st == Status.SUCCESS:
                self.current_child = self.main  # the recovery done: try again
                self.status = Status.RUNNING
            else:
                self.stop(Status.FAILURE)  # the recovery failed: its reason stands
        elif st == Status.SUCCESS:
            self.stop(Status.SUCCESS)
        else:
            self._main_failed()
        yield self

    def _main_failed(self) -> None:
        f = self.ctx.failure
        if f is None or f.kind not in self.on:
            self.stop(Status.FAILURE)
            return
        self.failures += 1
        if self.failures > self.attempts:
            if self.too_many is not None:
                self.ctx.fail(f.kind, self.too_many(self.failures, f.detail), f.detail)
            self.stop(Status.FAILURE)
            return
        self.feedback_message = f"{self.reason} ({self.failures}/{self.attempts}: {f.text})"
        self.ctx.failure = None
        recover = self.recovery is not None and f.kind in self.recover_on
        self.current_child = self.recovery if recover else self.main
        self.status = Status.RUNNING


def guarded(name: str, condition: Condition,
            *children: py_trees.behaviour.Behaviour) -> py_trees.composites.Sequence:
    """``children`` in order while ``condition`` holds, checked every tick (py_trees' eternal
    guard: a sequence without memory re-ticks the condition first and stops the running child
    once it fails, the condition's reason standing)."""
    body = children[0] if len(children) == 1 else py_trees.composites.Sequence(
        name=f"{name}: steps", memory=True, children=list(children))
    return py_trees.composites.Sequence(name=name, memory=False, children=[condition, body])


_KINDS: tuple[tuple[type, str], ...] = (
    (Recover, "selector"),  # it picks the child to run: the main one or the recovery
    (py_trees.composites.Sequence, "sequence"), (py_trees.composites.Selector, "selector"),
    (py_trees.composites.Parallel, "parallel"), (py_trees.decorators.Decorator, "decorator"),
    (Condition, "condition"))


def node_kind(node: py_trees.behaviour.Behaviour) -> str:
    for cls, kind in _KINDS:
        if isinstance(node, cls):
            return kind
    return "action"


def walk(root: py_trees.behaviour.Behaviour):
    """(node, parent) depth-first, root first."""
    stack: list[tuple[py_trees.behaviour.Behaviour, py_trees.behaviour.Behaviour | None]] = [
        (root, None)]
    while stack:
        node, parent = stack.pop()
        yield node, parent
        stack.extend((c, node) for c in reversed(node.children))


_STATUS = {Status.INVALID: "invalid", Status.RUNNING: "running", Status.SUCCESS: "success",
           Status.FAILURE: "failure"}


def tree_message(root: py_trees.behaviour.Behaviour, robot: str, phase: str,
                 stamp: float) -> m.AgentTree:
    """The tree with every node's status, as published on ``coop/<robot>/agent/tree``."""
    ids: dict[int, int] = {}
    nodes: list[m.TreeNode] = []
    for node, parent in walk(root):
        ids[id(node)] = len(nodes)
        nodes.append(m.TreeNode(
            id=len(nodes), parent=None if parent is None else ids[id(parent)],
            name=node.name[:64], kind=node_kind(node), status=_STATUS[node.status],
            note=(node.feedback_message or "")[:200]))
    return m.AgentTree(stamp=stamp, robot=robot, phase=phase, nodes=nodes)


def phases(root: py_trees.behaviour.Behaviour) -> list[Phase]:
    """Every :class:`Phase` of the tree, depth-first (the task's order)."""
    return [n for n, _ in walk(root) if isinstance(n, Phase)]


__all__ = ["Command", "Condition", "Context", "Failure", "Leaf", "Memory", "Phase", "Recover",
           "guarded", "node_kind", "phases", "tree_message", "walk"]
