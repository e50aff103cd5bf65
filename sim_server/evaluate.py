"""``handover eval --seeds A-B --json FILE``: headless lockstep episodes, judged from truth.

Every episode runs in processes of its own (:func:`run_episode`): an embedded router on a free
loopback port, the sim (lockstep, paused, with the episode's seed) and the six robot services,
all stopped when the episode ends, so nothing carries over between episodes; ``--jobs N`` runs
N such episodes at once and ``--ray ADDRESS`` runs them as Ray tasks (:mod:`.cluster`), the
results in seed order either way. :class:`Judge` decides
from ground truth (``coop/sim/truth/world``) and from the words on the two link keys
(``coop/link/youbot1/youbot2``, ``coop/link/youbot2/youbot1``), never from what the services
claim about themselves. Milestones, in order (each the sim time it was first reached):

- ``grasped_by_youbot1``: the cylinder is off the floor (its centre more than ``LIFT_MIN_M``
  above its resting height) and touched by youBot_1's fingers and nothing else;
- ``view_sent``: "view" said on ``coop/link/youbot1/youbot2`` (its ``said_s``; judged when it
  arrives, below);
- ``grasped_by_youbot2``: the cylinder is off the floor (lifted, not touching it) and touched by
  both of youBot_2's finger links (youBot_1's fingers may touch it too);
- ``grasped_sent``: "grasped" said on ``coop/link/youbot2/youbot1`` (its ``said_s``);
- ``left_sent``: "left" said on ``coop/link/youbot1/youbot2`` (its ``said_s``);
- ``placed``: after the set-down (below), the cylinder touches only the floor (or the place
  mark), no robot, standing on its end (tilt at most ``STANDING_MAX_DEG``, 18.4 deg, beyond
  which it cannot stand), for ``PLACED_HOLD_S`` (1 s) of sim time; the milestone is the start
  of that second, the episode's outcome comes at its end.

Only a word's first occurrence counts (words are resent until acknowledged); acknowledgements
(``kind == "ack"``) are ignored, and so are words and agent states stamped more than
``STALE_S`` past the newest truth (a previous episode's, arriving after the reset). A word is
judged when it *arrives*: the judge's own subscription sees the router deliver it, and the
judge gets truths and words on one queue in arrival order, so the world a word is checked
against is the newest truth seen before it; its ``said_s`` is the sender's claim (it only
stamps the milestone). The *set-down* is the first truth after ``grasped_by_youbot2`` in which
youBot_2's fingers touch the cylinder while it touches the floor or the place mark. A robot's
fingers are *open* when the gap between their pads (``CLOSED_GAP_M`` plus both fingers' travel
in the truth's ``finger_position_m``) is wider than ``OPENED_GAP_M``, 36.5 mm: half way from
the cylinder's 30 mm, where a grip holds them, to a fully open gripper's 43 mm.

An episode succeeds when the cylinder is placed upright (axis within ``UPRIGHT_TOLERANCE_DEG``
of vertical) with its centre within ``PLACE_TOLERANCE_M`` (horizontal) of the place spot, all
three words were said before it, in the order view, grasped, left, and none of the rules below
was broken. It fails, and the episode ends, when:

- a service reports a failure in its ``AgentState`` ("<robot> <phase>: <reason>");
- from ``grasped_by_youbot1`` until the set-down the cylinder touches anything but a robot's
  finger pads (the ``FINGER_LINKS``, each one pad): another robot link (a chassis, the arm, the
  palm ``tcp``), a wall, the floor ... ("object touched <what> at <t> s"); or the floor while no
  robot grips it with both fingers ("object dropped at <t> s"); after the set-down anything but
  a robot, the floor or the mark;
- "view" arrives while youBot_1 does not hold the cylinder (lifted, touched by its fingers
  only) ("view_sent: 'view' arrived at <t> s (said at <s> s) while youbot1 was not holding
  ...");
- "grasped" arrives before ``grasped_by_youbot2`` ("'grasped' said before youbot2 grasped the
  cylinder ...");
- "left" arrives before youBot_1's fingers opened since ``grasped_by_youbot1`` ("'left' said
  before youbot1 opened its fingers ...");
- from ``grasped_by_youbot1`` until "grasped" arrives, youBot_1's fingers open or no longer
  both touch the cylinder ("released in the air before grasped: at <t> s ...");
- from ``grasped_by_youbot2`` (a "grasped" arriving earlier already failed) until "left"
  arrives, youBot_2's base (truth x, y, yaw) moves more than ``BASE_STILL_M`` (5 mm) or
  ``BASE_STILL_DEG`` (0.5 deg) from where it stood at that grasp ("youbot2 moved its base
  before 'left' arrived (by <d> mm, <a> deg at <t> s ...");
- a word comes out of order, or on the wrong link;
- the cylinder lies on the floor for ``PLACED_HOLD_S`` after the set-down ("object fell over
  ..."), or is placed tilted, too far from the spot or before a word ("placed at <t> s but
  ...");
- ``--max-sim-time`` (default 300 s) passes ("timeout: ..." with the robots' phases).

``--link-loss P`` and ``--link-delay S`` go to both servos, when not zero (a lossy, slow link
between the robots). Each episode records ``seed``, ``success``, ``sim_time_s``, ``wall_time_s``,
``failure``, ``milestones``, ``words`` (each word and its first ``said_s``, in order) and
``final_distance_m`` / ``final_tilt_deg`` (once placed). A progress line shows each episode's
phases as it runs; the children's output goes to ``--log FILE``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import queue
import re
import signal
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import zenoh

from handover.access import credentials, identity_env, write_users_file
from handover.launcher import (
    TOPOLOGIES,
    Children,
    RestartPolicy,
    Supervisor,
    child_env,
    open_robot_routers,
)
from handover.processes import HEADLESS_TABLE, ProcessSpec
from handover.relay import LinkRelay
from handover.router import RouterError, free_loopback_endpoint, open_router
from protocol import codec
from protocol import messages as m
from protocol.handover import add_link_arguments, link_fault_args
from protocol.keys import ROBOTS, Keys
from protocol.robot import OPEN_GAP_M, finger_positions_to_opening_m
from protocol.session import (
    ENV,
    RouterUnreachable,
    ZenohSettings,
    open_session,
    wait_matching,
)
from protocol.task import WORKPIECE_LENGTH_M, WORKPIECE_RADIUS_M

from .faults import Fault, link_outage_args, parse_fault, process_faults
from .results import FORMAT
from .results import phase_durations as results_phase_durations

CYLINDER_RADIUS_M = WORKPIECE_RADIUS_M
CYLINDER_HEIGHT_M = WORKPIECE_LENGTH_M
"""The workpiece's size (the task contract, :mod:`protocol.task`, from which the sim builds it)."""
REST_HEIGHT_M = CYLINDER_HEIGHT_M / 2
"""The cylinder's centre height standing on the floor."""
LIFT_MIN_M = 0.02
"""Lifted: the centre this much above its resting height."""
FINGER_LINKS = ("gripper_finger_link_l", "gripper_finger_link_r")
"""The finger links of the generated URDF (tests/test_eval.py checks them against it). Each is
one collision box, the finger pad (:mod:`protocol.robot.urdf`): the pads are these links."""
OPENED_GAP_M = (2 * CYLINDER_RADIUS_M + OPEN_GAP_M) / 2
"""Opened: the gap between a robot's finger pads (``CLOSED_GAP_M`` + the two fingers' travel
in ``finger_position_m``) wider than this, 36.5 mm: half way from the cylinder's 30 mm, where a
grip holds the pads, to a fully open gripper's ``OPEN_GAP_M`` (43 mm); 3.25 mm of clearance on
each side."""
BASE_STILL_M = 0.005
BASE_STILL_DEG = 0.5
"""youBot_2's base counts as still while within this distance and yaw of where it stood at
its grasp (a standing base's physics jitter is far below)."""
FLOOR_CONTACTS = ("floor", "place_mark")
"""What the cylinder may stand on once set down."""
PLACE_TOLERANCE_M = 0.10
"""Success: the cylinder's centre at most this far (horizontally) from the place spot."""
UPRIGHT_TOLERANCE_DEG = 10.0
"""Success: the cylinder's axis at most this far from vertical."""
STANDING_MAX_DEG = math.degrees(math.atan2(CYLINDER_RADIUS_M, CYLINDER_HEIGHT_M / 2))
"""18.4 deg: beyond this tilt a free cylinder's centre of mass leaves its base and it tips; a
resting cylinder tilted more lies on the floor."""
PLACED_HOLD_S = 1.0
"""Placed: resting on the floor, no robot touching it, for this long (sim s)."""
STALE_S = 1.0
"""A word or agent state stamped this far past the newest truth is from a previous episode."""
STALL_WALL_S = 180.0
"""An episode whose sim clock stands this long (wall s) fails as stalled."""
DEFAULT_MAX_SIM_TIME_S = 300.0

MILESTONES = ("grasped_by_youbot1", "view_sent", "grasped_by_youbot2", "grasped_sent",
              "left_sent", "placed")
WORDS = ("view", "grasped", "left")
"""The handover words, in the order they must run."""
WORD_LINKS: dict[str, tuple[str, str]] = {
    "view": ("youbot1", "youbot2"), "grasped": ("youbot2", "youbot1"),
    "left": ("youbot1", "youbot2")}
"""Each word's (sender, receiver)."""
WORD_MILESTONES = {"view": "view_sent", "grasped": "grasped_sent", "left": "left_sent"}


def parse_seeds(text: str) -> list[int]:
    """'1-10', '3', '1,4,7' or '1-3,9' -> the seeds, in order."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not re.fullmatch(r"\d+(-\d+)?", part):
            raise ValueError(f"bad seed range {part!r}: use A-B, N or a comma list")
        a, _, b = part.partition("-")
        lo, hi = int(a), int(b or a)
        if hi < lo:
            raise ValueError(f"empty seed range {part!r}")
        seeds.extend(range(lo, hi + 1))
    return seeds


def lifted(truth: m.TruthWorld) -> bool:
    """The cylinder's centre is above its standing height by more than ``LIFT_MIN_M``."""
    return truth.workpiece.position_m[2] > REST_HEIGHT_M + LIFT_MIN_M


def is_robot_contact(contact: str) -> bool:
    """``contact`` is a link of a robot ('<robot>/<link>')."""
    robot, sep, _ = contact.partition("/")
    return bool(sep) and robot in ROBOTS


def is_finger_contact(contact: str) -> bool:
    """``contact`` is a finger pad of a robot ('<robot>/<finger link>')."""
    robot, sep, link = contact.partition("/")
    return bool(sep) and robot in ROBOTS and link in FINGER_LINKS


def finger_contacts(truth: m.TruthWorld, robot: str) -> set[str]:
    """The finger links of ``robot`` that touch the cylinder."""
    out = set()
    for c in truth.workpiece_contacts:
        who, _, link = c.partition("/")
        if who == robot and link in FINGER_LINKS:
            out.add(link)
    return out


def grips(truth: m.TruthWorld, robot: str) -> bool:
    """Both of ``robot``'s fingers touch the cylinder (others may touch it too)."""
    return finger_contacts(truth, robot) == set(FINGER_LINKS)


def held_by(truth: m.TruthWorld, robot: str) -> bool:
    """The cylinder is lifted and touched only by ``robot``'s fingers."""
    contacts = truth.workpiece_contacts
    return lifted(truth) and bool(contacts) and all(
        c.startswith(f"{robot}/") and c.split("/", 1)[1] in FINGER_LINKS for c in contacts)


def finger_gap_m(truth: m.TruthWorld, robot: str) -> float:
    """The gap between ``robot``'s finger pads, m (from its fingers' travel from closed)."""
    return finger_positions_to_opening_m(*truth.robots[robot].finger_position_m)


def opened(truth: m.TruthWorld, robot: str) -> bool:
    """``robot``'s fingers are open wider than the cylinder (``OPENED_GAP_M``)."""
    return finger_gap_m(truth, robot) > OPENED_GAP_M


def base_offset(a: m.Pose2D, b: m.Pose2D) -> tuple[float, float]:
    """How far base pose ``b`` is from ``a``: (distance m, yaw difference deg, 0..180)."""
    turn = math.remainder(b.yaw_rad - a.yaw_rad, math.tau)
    return math.hypot(b.x_m - a.x_m, b.y_m - a.y_m), abs(math.degrees(turn))


def tilt_deg(orientation_xyzw: Sequence[float]) -> float:
    """Angle between the cylinder's axis (the body's z axis) and the vertical, 0..90 deg: the
    cylinder is the same both ways up (youBot_2 sets it down on the end that was its top)."""
    x, y, z, w = orientation_xyzw
    n2 = x * x + y * y + z * z + w * w
    cos_tilt = 1.0 - 2.0 * (x * x + y * y) / n2  # z component of R @ (0, 0, 1)
    return math.degrees(math.acos(min(1.0, abs(cos_tilt))))


def distance_to_spot_m(truth: m.TruthWorld) -> float:
    """Horizontal distance of the cylinder's centre from the place spot, m."""
    x, y, _ = truth.workpiece.position_m
    return math.hypot(x - truth.place_spot_m[0], y - truth.place_spot_m[1])


@dataclass
class Episode:
    """The judged outcome of one episode (written to ``--json`` as is)."""

    seed: int
    success: bool = False
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    failure: str | None = None
    milestones: dict[str, float | None] = field(
        default_factory=lambda: {k: None for k in MILESTONES})
    words: list[tuple[str, float]] = field(default_factory=list)
    """Each word's first occurrence and its ``said_s``, in the order they came."""
    final_distance_m: float | None = None
    """Once placed: the centre's horizontal distance from the place spot, m."""
    final_tilt_deg: float | None = None
    """Once placed: the axis's angle from vertical, deg."""
    phases: dict[str, list[tuple[str, float]]] = field(default_factory=dict)
    """Per robot, each phase it entered and when (sim s), in order."""
    trace_file: str | None = None
    """With ``--html DIR``: a failed episode's trace, relative to DIR."""
    world: dict | None = None
    """What the seed drew (room, place board, boxes, light, start poses), as the sim reported
    it in coop/sim/status."""
    faults: list[str] = field(default_factory=list)
    """With ``--fault``: each kill or stop done, "<fault> at tick <n> (<t> s)", in order."""
    restarts: dict[str, int] = field(default_factory=dict)
    """Per process, how often the eval's supervisor restarted it."""


class Judge:
    """Follows one episode from the bus and decides its milestones and outcome (pure).

    Feed it every :class:`~protocol.messages.TruthWorld`, every ``LinkWord`` with the link it
    came on, and every ``AgentState``, in the order they arrive (one queue): a word is judged
    at the newest truth fed before it, whatever ``said_s`` it claims. ``done`` turns true at
    the outcome, and ``result`` holds it.
    """

    def __init__(self, seed: int, episode: int, max_sim_time_s: float) -> None:
        self.result = Episode(seed)
        self.episode = episode
        self.max_sim_time_s = max_sim_time_s
        self.phase: dict[str, str] = {}
        self.done = False
        self._latest_s = 0.0
        self._truth: m.TruthWorld | None = None  # the newest truth
        self._arrived: dict[str, float] = {}  # word -> the newest truth's stamp when it came
        self._opened1_s: float | None = None  # youBot_1's fingers first opened after its grasp
        self._base2: tuple[float, m.Pose2D] | None = None  # youBot_2's base at its grasp
        self._set_down_s: float | None = None
        self._last_grip: tuple[float, list[str]] | None = None
        self._rest: tuple[float, bool] | None = None  # (since, standing) while resting

    # -- inputs ---------------------------------------------------------------------------
    def on_truth(self, t: m.TruthWorld) -> None:
        if t.episode != self.episode or self.done:
            return
        r, ms = self.result, self.result.milestones
        r.sim_time_s = self._latest_s = t.stamp
        self._truth = t
        if ms["grasped_by_youbot1"] is None and held_by(t, "youbot1"):
            ms["grasped_by_youbot1"] = t.stamp
        if ms["grasped_by_youbot1"] is not None:
            self._watch_object(t)
        if not self.done and t.stamp >= self.max_sim_time_s:
            waiting = next((k for k in MILESTONES if ms[k] is None), "the outcome")
            self._fail(f"timeout: {self.max_sim_time_s:g} s of sim time, waiting for {waiting} "
                       f"({self._phases()})", t.stamp)

    def on_word(self, w: m.LinkWord, episode: int, *, sender: str, receiver: str) -> None:
        """A message on ``coop/link/<sender>/<receiver>``."""
        if episode != self.episode or self.done or w.kind != "word" or self._stale(w.said_s):
            return
        r = self.result
        if any(word == w.word for word, _ in r.words):
            return  # a resend, or the word said again: only the first occurrence counts
        if (sender, receiver) != WORD_LINKS[w.word]:
            want = " -> ".join(WORD_LINKS[w.word])
            self._fail(f"{w.word!r} said by {sender} to {receiver} at {w.said_s:.2f} s "
                       f"(it goes {want})", self._latest_s)
            return
        r.words.append((w.word, w.said_s))
        r.milestones[WORD_MILESTONES[w.word]] = w.said_s
        said = [word for word, _ in r.words]
        if said != list(WORDS[:len(said)]):
            self._fail(f"words out of order: {' -> '.join(said)} (expected "
                       f"{' -> '.join(WORDS)}), {w.word!r} at {w.said_s:.2f} s", self._latest_s)
            return
        self._arrived[w.word] = self._latest_s
        self._check_arrival(w)

    def on_agent(self, a: m.AgentState, episode: int) -> None:
        if episode != self.episode or self.done or self._stale(a.stamp):
            return
        self.phase[a.robot] = a.phase
        entered = self.result.phases.setdefault(a.robot, [])
        if not entered or entered[-1][0] != a.phase:
            entered.append((a.phase, a.phase_since))
        if a.failure:
            self._fail(f"{a.robot} {a.failure}", a.stamp)

    # -- rules ----------------------------------------------------------------------------
    def _stale(self, stamp: float) -> bool:
        # The sim owns the clock: nothing of this episode is stamped ahead of its newest truth
        # (beyond transit); later stamps are a previous episode's resends.
        return stamp > self._latest_s + STALE_S

    def _check_arrival(self, w: m.LinkWord) -> None:
        """Judge a word's first occurrence as it arrives, at the newest truth: the judge's own
        subscription sees the router deliver it; its ``said_s`` is the sender's claim."""
        t, ms, now = self._truth, self.result.milestones, self._latest_s
        at = f"arrived at {now:.2f} s (said at {w.said_s:.2f} s)"
        if w.word == "view" and (t is None or not held_by(t, "youbot1")):
            what = "no truth yet" if t is None else (
                f"centre {t.workpiece.position_m[2]:.3f} m up, touching "
                f"{', '.join(t.workpiece_contacts) or 'nothing'}")
            self._fail(f"view_sent: 'view' {at} while youbot1 was not holding the cylinder "
                       f"({what})", now)
        elif w.word == "grasped" and ms["grasped_by_youbot2"] is None:
            what = "no truth yet" if t is None else (
                f"centre {t.workpiece.position_m[2]:.3f} m up, youbot2's fingers touching "
                f"{', '.join(sorted(finger_contacts(t, 'youbot2'))) or 'nothing'}")
            self._fail(f"'grasped' said before youbot2 grasped the cylinder: {at}, "
                       f"grasped_by_youbot2 not reached ({what})", now)
        elif w.word == "left" and self._opened1_s is None:
            what = "no truth yet" if t is None else \
                f"{finger_gap_m(t, 'youbot1') * 1000:.1f} mm now"
            self._fail(f"'left' said before youbot1 opened its fingers: {at}, the gap between "
                       f"its pads not wider than {OPENED_GAP_M * 1000:.1f} mm since its grasp "
                       f"({what})", now)

    def _watch_object(self, t: m.TruthWorld) -> None:
        """From youBot_1's grasp on: the handover, the set-down and the placing."""
        ms = self.result.milestones
        contacts = t.workpiece_contacts
        on_floor = any(c in FLOOR_CONTACTS for c in contacts)
        if ms["grasped_by_youbot2"] is None and lifted(t) and not on_floor and grips(t, "youbot2"):
            ms["grasped_by_youbot2"] = t.stamp
            self._base2 = (t.stamp, t.robots["youbot2"].base)
        if (self._set_down_s is None and ms["grasped_by_youbot2"] is not None and on_floor
                and finger_contacts(t, "youbot2")):
            self._set_down_s = t.stamp
        if self._set_down_s is None:
            holders = [robot for robot in ROBOTS if grips(t, robot)]
            if holders:
                self._last_grip = (t.stamp, holders)
            elif on_floor:
                last = self._last_grip
                when = "" if last is None else \
                    f"; last gripped by {' and '.join(last[1])} at {last[0]:.2f} s"
                self._fail(f"object dropped at {t.stamp:.2f} s (touching "
                           f"{', '.join(contacts)}{when}; {self._phases()})", t.stamp)
                return
            foreign = [c for c in contacts if not is_finger_contact(c)]
            rule = "until the set-down only the robots' finger pads may touch it; "
        else:
            foreign = [c for c in contacts if not is_robot_contact(c) and c not in FLOOR_CONTACTS]
            rule = ""
        if foreign:
            self._fail(f"object touched {', '.join(foreign)} at {t.stamp:.2f} s "
                       f"({rule}{self._phases()})", t.stamp)
            return
        self._watch_handover(t)
        if not self.done and self._set_down_s is not None:
            self._watch_rest(t)

    def _watch_handover(self, t: m.TruthWorld) -> None:
        """youBot_1 keeps its grip until "grasped" has arrived; youBot_2 keeps its base still
        from its grasp until "left" has arrived; when youBot_1's fingers first open."""
        open1 = opened(t, "youbot1")
        if self._opened1_s is None and open1:
            self._opened1_s = t.stamp
        # The opening is the release (a contact that flickers for a tick while youBot_2 takes
        # hold is not; a slip that ends on the floor is "dropped").
        if "grasped" not in self._arrived and open1:
            how = (f"youbot1's fingers opened to {finger_gap_m(t, 'youbot1') * 1000:.1f} mm "
                   f"(wider than {OPENED_GAP_M * 1000:.1f} mm)")
            self._fail(f"released in the air before grasped: at {t.stamp:.2f} s {how}, "
                       f"'grasped' not arrived ({self._phases()})", t.stamp)
            return
        if self._base2 is not None and "left" not in self._arrived:
            since, base = self._base2
            moved_m, turned_deg = base_offset(base, t.robots["youbot2"].base)
            if moved_m > BASE_STILL_M or turned_deg > BASE_STILL_DEG:
                self._fail(f"youbot2 moved its base before 'left' arrived (by "
                           f"{moved_m * 1000:.1f} mm, {turned_deg:.2f} deg at {t.stamp:.2f} s "
                           f"from where it stood at its grasp at {since:.2f} s; limits "
                           f"{BASE_STILL_M * 1000:g} mm, {BASE_STILL_DEG:g} deg; "
                           f"{self._phases()})", t.stamp)

    def _watch_rest(self, t: m.TruthWorld) -> None:
        """After the set-down: placed once it rests for ``PLACED_HOLD_S``, standing or not."""
        contacts = t.workpiece_contacts
        if not contacts or not all(c in FLOOR_CONTACTS for c in contacts):
            self._rest = None  # held, touched by a robot, or in the air
            return
        tilt = tilt_deg(t.workpiece.orientation_xyzw)
        standing = tilt <= STANDING_MAX_DEG
        if self._rest is None or self._rest[1] != standing:
            self._rest = (t.stamp, standing)
        since = self._rest[0]
        if t.stamp - since < PLACED_HOLD_S - 1e-6:
            return
        if not standing:
            self._fail(f"object fell over after the set-down at {self._set_down_s:.2f} s: "
                       f"lying on the floor since {since:.2f} s, axis {tilt:.0f} deg from "
                       f"vertical ({self._phases()})", t.stamp)
            return
        r = self.result
        r.milestones["placed"] = since
        r.final_tilt_deg = tilt
        r.final_distance_m = distance = distance_to_spot_m(t)
        problems = []
        if tilt > UPRIGHT_TOLERANCE_DEG:
            problems.append(f"tilted {tilt:.1f} deg from vertical "
                            f"(limit {UPRIGHT_TOLERANCE_DEG:g} deg)")
        if distance > PLACE_TOLERANCE_M:
            problems.append(f"{distance:.3f} m from the place spot "
                            f"(limit {PLACE_TOLERANCE_M:.2f} m)")
        missing = [w for w in WORDS if r.milestones[WORD_MILESTONES[w]] is None]
        if missing:
            problems.append(f"before {', '.join(repr(w) for w in missing)} was said")
        if problems:
            self._fail(f"placed at {since:.2f} s but {'; '.join(problems)}", t.stamp)
            return
        r.success = True
        self.done = True

    def stalled(self, wall_s: float) -> None:
        """The sim's clock has not moved for ``wall_s`` of wall time: the episode fails (a
        lockstep responder that no longer answers would otherwise hold the eval forever)."""
        if not self.done:
            self._fail(f"stalled: the sim's clock stood at {self._latest_s:.2f} s for "
                       f"{wall_s:.0f} s of wall time ({self._phases()})", self._latest_s)

    def _fail(self, reason: str, stamp: float) -> None:
        self.result.failure = reason
        self.result.sim_time_s = stamp
        self.done = True

    def _phases(self) -> str:
        return ", ".join(f"{k} in {v}" for k, v in sorted(self.phase.items())) or "no phases"


# -- command line -------------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", required=True, help="seeds to run: A-B, N, or a comma list")
    p.add_argument("--json", dest="json_path", metavar="FILE",
                   help="write the episodes and what produced them (results.py) here")
    p.add_argument("--max-sim-time", type=float, default=DEFAULT_MAX_SIM_TIME_S, metavar="S",
                   help="give an episode up after S of sim time (default %(default)s)")
    p.add_argument("--camera-size", default="320x240", metavar="WxH")
    p.add_argument("--jobs", default="1", metavar="N",
                   help="episodes at once, each with its own router, sim and services; 'auto': "
                        f"one per {CORES_PER_EPISODE:g} cores (default %(default)s)")
    p.add_argument("--ray", metavar="ADDRESS",
                   help="run the episodes as Ray tasks on the cluster at ADDRESS ('auto': the "
                        "one this machine belongs to, 'local': start one here); needs the "
                        "[cluster] extra")
    p.add_argument("--html", metavar="DIR",
                   help="also write a results page (and each failed episode's trace) to DIR")
    p.add_argument("--trace", metavar="FILE",
                   help="write every tick's ground truth, the phases and the running tree "
                        "leaves as JSON lines (to see how an episode went, e.g. where an "
                        "object fell)")
    p.add_argument("--log", metavar="FILE",
                   help="children's output (default: a temporary file, named at the start)")
    p.add_argument("--root", default="coop")
    add_link_arguments(p, seed_flag=False)  # each episode's link is seeded by its seed
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, reproducibly (repeatable): kill:ROBOT/SERVICE@T "
                        "(SIGKILL at sim time T s; restarted as `up` does), "
                        "stop:ROBOT/SERVICE@T+D (SIGSTOP for D s of wall time), "
                        "drop-link@T+D (the robots' link down for D s of sim time), "
                        "cut:ROBOT@T+D (with --topology per-robot: ROBOT's router cut off "
                        "the site router for D s of wall time)")
    p.add_argument("--topology", choices=TOPOLOGIES, default="single",
                   help="single: every process a client of the episode's router; per-robot: "
                        "each robot's services clients of a router of the robot's own, linked "
                        "to the site router (the sim's) through a relay, as `handover up "
                        "--topology per-robot` (default %(default)s)")


CORES_PER_EPISODE = 1.5
"""CPU cores one headless lockstep episode keeps busy (bench/profile_episode.py measured 1.46
at 320 x 240 on the 2-core development machine): ``--jobs auto`` runs cores / this at once."""


def parse_jobs(text: str, cores: int | None = None) -> int:
    """``--jobs``: a whole number >= 1, or 'auto' (one episode per ``CORES_PER_EPISODE``)."""
    if text == "auto":
        return max(1, int((cores or os.cpu_count() or 1) / CORES_PER_EPISODE))
    if not re.fullmatch(r"[1-9]\d*", text):
        raise ValueError(f"--jobs must be a whole number >= 1 or 'auto', got {text!r}")
    return int(text)


def run(args: argparse.Namespace) -> int:
    try:
        seeds = parse_seeds(args.seeds)
        link_fault_args(args.link_loss, args.link_delay)
        jobs = parse_jobs(args.jobs)
        parse_camera_size(args.camera_size)
        faults = tuple(parse_fault(f) for f in args.fault)
    except ValueError as exc:
        raise SystemExit(f"handover eval: {exc}") from None
    if not args.max_sim_time > 0:
        raise SystemExit("handover eval: --max-sim-time must be > 0")
    if args.ray is not None and args.jobs != "1":
        raise SystemExit("handover eval: --ray and --jobs exclude each other (Ray schedules "
                         "by the cluster's CPUs)")
    if args.html is not None and os.path.isfile(args.html):
        raise SystemExit(f"handover eval: --html {args.html}: is a file, not a directory")
    try:
        config = EvalConfig(max_sim_time_s=args.max_sim_time, camera_size=args.camera_size,
                            root=args.root, link_loss=args.link_loss,
                            link_delay_s=args.link_delay,
                            trace=args.trace is not None or args.html is not None,
                            faults=faults, topology=args.topology)
    except ValueError as exc:
        raise SystemExit(f"handover eval: {exc}") from None
    stop = threading.Event()

    def interrupted(signum, _frame):  # stop every episode; the finished ones are still written
        for sig in (signal.SIGINT, signal.SIGTERM):  # a second signal must not cut that short
            signal.signal(sig, signal.SIG_IGN)
        stop.set()

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, interrupted)
    runs = run_episodes(seeds, config, jobs=jobs, ray_address=args.ray, log_path=args.log,
                        stop=stop)
    episodes = [r.episode for r in runs]
    if args.trace:
        with open(args.trace, "w") as f:
            f.writelines(r.trace for r in runs)
    prov = provenance(config, jobs=jobs if args.ray is None else None, ray=args.ray)
    if args.html is not None:
        from .results import Results, write_html


        os.makedirs(os.path.join(args.html, "traces"), exist_ok=True)
        for r in runs:
            if not r.episode.success:
                r.episode.trace_file = f"traces/seed-{r.episode.seed}.jsonl"
                with open(os.path.join(args.html, r.episode.trace_file), "w") as f:
                    f.write(r.trace)
        page = write_html(Results(prov, [asdict(e) for e in episodes]), args.html)
        print(f"eval: results page {page}", file=sys.stderr)
    if args.json_path:
        write_results(args.json_path, episodes, prov)
    print(report(episodes))
    if stop.is_set():
        print(f"eval: interrupted; {len(episodes)} of {len(seeds)} episodes finished",
              file=sys.stderr)
        return 130
    return 0


def phase_durations(episode: Episode) -> dict[str, dict[str, float]]:
    """Per robot, the sim time spent in each phase (s) until the episode's end
    (:func:`sim_server.results.phase_durations` of the episode's record)."""
    return results_phase_durations(asdict(episode))


def summary(episodes: list[Episode]) -> str:
    """One line: successes, sim time of the successes, wall time, real-time factor."""
    ok = [e for e in episodes if e.success]
    parts = [f"{len(ok)}/{len(episodes)} succeeded"]
    if ok:
        sims = [e.sim_time_s for e in ok]
        parts.append(f"sim time of successes: median {statistics.median(sims):.1f} s, "
                     f"worst {max(sims):.1f} s")
    else:
        parts.append("sim time of successes: none")
    walls = [e.wall_time_s for e in episodes]
    parts.append(f"wall time: median {statistics.median(walls):.1f} s" if walls
                 else "wall time: none")
    wall_total = sum(walls)
    rtf = (f"{sum(e.sim_time_s for e in episodes) / wall_total:.2f}" if wall_total > 0
           else "n/a")
    parts.append(f"real-time factor {rtf}")
    return "; ".join(parts)


def report(episodes: list[Episode]) -> str:
    """The summary line, then one line per failed episode with its reason."""
    lines = [summary(episodes)]
    lines += [f"  seed {e.seed}: {e.failure}" for e in episodes if not e.success]
    return "\n".join(lines)


# -- what produced a result ---------------------------------------------------------------------
LOCKED_PACKAGES = ("eclipse-zenoh", "pybullet", "numpy", "opencv-python-headless", "pydantic",
                   "zxing-cpp", "viser", "ray")
"""Packages whose versions go into every result (what the lock pins and the run depends on)."""


def effective_configs(config: EvalConfig) -> dict[str, dict]:
    """Every child's effective configuration, parsed from the very arguments eval gives it by
    the child's own parser and config builder (so it is what the child runs with)."""
    from handover.cli import build_parser

    responders = [p.lockstep_responder for p in HEADLESS_TABLE if p.lockstep_responder]
    out: dict[str, dict] = {}
    for spec in HEADLESS_TABLE:
        argv = [*spec.argv, *child_args(spec, seed=0, camera_size=config.camera_size,
                                        responders=responders, link_loss=config.link_loss,
                                        link_delay_s=config.link_delay_s,
                                        faults=config.faults)]
        args = build_parser(argv).parse_args(argv)
        if spec.name == "sim":
            from .config import config_from_args
            out["sim"] = config_from_args(args).model_dump(mode="json", exclude={"seed"})
        elif spec.service == "perception":
            from services.perception.config import PerceptionConfig
            from services.settings import config_from_args as settings_from
            out[spec.name] = settings_from(args, PerceptionConfig, "perception").model_dump(
                mode="json")
        elif spec.service == "arm":
            from services.arm.config import ArmConfig
            from services.settings import config_from_args as settings_from
            out[spec.name] = settings_from(args, ArmConfig, "arm").model_dump(mode="json")
        elif spec.service == "servo":
            from services.servo.service import link_config_from_args, servo_config_from_args
            out[spec.name] = {"servo": servo_config_from_args(args).model_dump(mode="json"),
                              "link": link_config_from_args(args).model_dump(mode="json")}
    return out


def _git(*argv: str) -> str | None:
    import subprocess

    here = os.path.dirname(os.path.abspath(__file__))
    try:
        return subprocess.run(["git", *argv], cwd=here, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def provenance(config: EvalConfig, *, jobs: int | None = 1, ray: str | None = None) -> dict:
    """What produced a result: the revision, every process's configuration, the link, the
    machine and the package versions, so that two result files can be compared."""
    import platform
    from datetime import datetime, timezone
    from importlib.metadata import PackageNotFoundError, version

    packages = {}
    for name in LOCKED_PACKAGES:
        try:
            packages[name] = version(name)
        except PackageNotFoundError:
            continue
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "git_revision": _git("rev-parse", "HEAD"),
        "git_dirty": None if status is None else bool(status),
        "created": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "command": " ".join(["handover", *sys.argv[1:]]) if sys.argv else None,
        "machine": {"cores": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version()},
        "packages": packages,
        "link": {"loss": config.link_loss, "delay_s": config.link_delay_s},
        "faults": [str(f) for f in config.faults],
        "topology": config.topology,
        "max_sim_time_s": config.max_sim_time_s,
        "camera_size": config.camera_size,
        "jobs": jobs,
        "ray": ray,
        "processes": effective_configs(config),
    }


def write_results(path: str, episodes: Sequence[Episode], prov: dict) -> None:
    """The results file: its format, what produced it, the episodes in seed order."""
    with open(path, "w") as f:
        json.dump({"format": FORMAT, "provenance": prov,
                   "episodes": [asdict(e) for e in episodes]}, f, indent=2)


# -- the run ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EvalConfig:
    """How every episode of an eval runs (the same for each seed)."""

    max_sim_time_s: float = DEFAULT_MAX_SIM_TIME_S
    camera_size: str = "320x240"
    root: str = "coop"
    link_loss: float = 0.0
    link_delay_s: float = 0.0
    trace: bool = False
    """Keep every tick's ground truth and the phases (``EpisodeRun.trace``)."""
    faults: tuple[Fault, ...] = ()
    """Faults to inject in every episode (:mod:`.faults`)."""
    restart: RestartPolicy = field(default_factory=RestartPolicy)
    """How a robot service that dies is restarted (as in ``handover up``)."""
    topology: str = "single"
    """"single": every process a client of the episode's router. "per-robot": each robot's
    services are clients of a router of the robot's own, linked to the episode's (the site's:
    the sim's, the judge's) through a relay a ``cut`` fault cuts (``handover up --topology
    per-robot``)."""

    def __post_init__(self) -> None:
        if self.topology not in TOPOLOGIES:
            raise ValueError(f"--topology must be one of {', '.join(TOPOLOGIES)}, "
                             f"got {self.topology!r}")
        if self.topology != "per-robot" and any(f.kind == "cut" for f in self.faults):
            raise ValueError("a cut fault (cut:ROBOT@T+D) needs --topology per-robot: it "
                             "cuts a robot's router off the site router")
        link_fault_args(self.link_loss, self.link_delay_s)  # ValueError when out of range
        parse_camera_size(self.camera_size)
        if not self.max_sim_time_s > 0:
            raise ValueError(f"max_sim_time_s must be > 0, got {self.max_sim_time_s!r}")


def parse_camera_size(text: str) -> tuple[int, int]:
    """'320x240' -> (320, 240); ValueError otherwise."""
    m_ = re.fullmatch(r"(\d+)x(\d+)", text)
    if not m_:
        raise ValueError(f"--camera-size must be WxH (e.g. 320x240), got {text!r}")
    return int(m_.group(1)), int(m_.group(2))


@dataclass
class EpisodeRun:
    """One finished episode: the judged outcome, its trace (JSON lines, '' unless traced) and
    its children's output."""

    episode: Episode
    trace: str = ""
    log: str = ""


class Interrupted(Exception):
    """The eval was stopped (Ctrl-C) while this episode ran."""


def child_args(spec: ProcessSpec, *, seed: int, camera_size: str, responders: Sequence[str],
               link_loss: float = 0.0, link_delay_s: float = 0.0,
               faults: Sequence[Fault] = ()) -> list[str]:
    """The arguments after ``spec.argv`` that eval gives the child ``spec``: the sim in
    lockstep, paused, awaiting ``responders``; every service in lockstep; the servos also the
    link's impairment and outages."""
    if spec.name == "sim":
        extra = ["--mode", "lockstep", "--start-paused", "--seed", str(seed),
                 "--camera-size", camera_size]
        for r in responders:
            extra += ["--lockstep-responder", r]
        return extra
    extra = ["--lockstep"]
    if spec.service == "servo":
        extra += link_fault_args(link_loss, link_delay_s, seed)  # the seed also seeds the link
        extra += link_outage_args(faults)
    return extra


Progress = Callable[[int, str], None]
"""``progress(seed, text)``: what an episode is doing now (its sim time and phases)."""


def run_episode(seed: int, config: EvalConfig, *, progress: Progress | None = None,
                stop: threading.Event | None = None) -> EpisodeRun:
    """One whole episode in processes of its own: a router on a free loopback port (with the
    access control of ``handover up``), the sim in lockstep with ``seed`` and the six robot
    services, judged from ground truth; everything is stopped before it returns. Nothing
    carries over from any other episode, so the same seed gives the same episode wherever and
    beside whatever it runs. Raises :class:`Interrupted` when ``stop`` is set; a child that
    dies or a system that does not come up fails the episode ("eval: ...", its children's
    output in ``log``) instead of the whole run."""
    keys = Keys(config.root)
    responders = [p.lockstep_responder for p in HEADLESS_TABLE if p.lockstep_responder]
    stop = stop or threading.Event()
    with tempfile.TemporaryDirectory(prefix="handover-eval-") as tmp, \
            open(os.path.join(tmp, "children.log"), "w+") as log:
        users_file = write_users_file(tmp)
        router, endpoint = _open_private_router(users_file, keys)
        try:
            with router, contextlib.ExitStack() as robot_routers, \
                    Children(child_env([endpoint], config.root), sink=log) as children:
                connect: dict[str, str] = {}  # robot -> its router (per-robot topology)
                relays: dict[str, LinkRelay] = {}
                if config.topology == "per-robot":
                    connect, relays = open_robot_routers(robot_routers, router, endpoint,
                                                         users_file, keys)

                def start(spec: ProcessSpec) -> None:
                    env = identity_env(spec.identity)
                    if spec.robot in connect:
                        env = {**env, ENV["connect"]: connect[spec.robot]}
                    children.start(spec, child_args(
                        spec, seed=seed, camera_size=config.camera_size, responders=responders,
                        link_loss=config.link_loss, link_delay_s=config.link_delay_s,
                        faults=config.faults), env)

                for spec in HEADLESS_TABLE:
                    start(spec)
                settings = ZenohSettings(connect=(endpoint,), root=config.root,
                                         connect_timeout_s=30, **credentials("observer"))
                try:
                    with open_session(settings) as session:
                        episode, trace = _judge_episode(session, keys, seed, config,
                                                        children, start, progress, stop,
                                                        relays)
                except (RuntimeError, RouterUnreachable) as exc:
                    episode, trace = Episode(seed, failure=f"eval: {exc}"), ""
        finally:
            log.flush()
            log.seek(0)
            text = log.read()
    return EpisodeRun(episode, trace, text)


def _open_private_router(users_file: str, keys: Keys, tries: int = 5):
    """A router on a free loopback port (another episode may take a port between the probe
    and the bind: then another one)."""
    for attempt in range(tries):
        endpoint = free_loopback_endpoint()
        try:
            return open_router([endpoint], users_file=users_file, keys=keys), endpoint
        except RouterError:
            if attempt == tries - 1:
                raise
    raise AssertionError("unreachable")


class _Faults:
    """The kills, stops and cuts of an episode, each done with the sim paused at its tick, and
    the supervisor that restarts what dies (pure bookkeeping; the eval loop does the I/O)."""

    def __init__(self, config: EvalConfig, children: Children,
                 start: Callable[[ProcessSpec], None],
                 relays: dict[str, LinkRelay] | None = None) -> None:
        from .config import SimConfig

        tick_s = SimConfig().dt_tick_s  # eval runs the sim at its default tick rate
        self.pending = [(math.ceil(f.at_s / tick_s - 1e-9), f)
                        for f in process_faults(config.faults)]
        self.children, self.start = children, start
        self.relays = relays or {}  # robot -> the relay of its router's link (per-robot)
        self.supervisor = Supervisor(config.restart)
        self.resume_at: list[tuple[float, int]] = []  # (wall time, pid) of SIGCONTs to send
        self.done: list[str] = []

    def resume(self) -> m.SimControl:
        """The resume that runs the sim to the next fault's tick (or on)."""
        return m.SimControl(command="resume",
                            pause_at_tick=self.pending[0][0] if self.pending else None)

    def at_pause(self, status: m.SimStatus) -> bool:
        """The sim paused at the next fault's tick: do every fault of that tick; True if so
        (then resume)."""
        if not (self.pending and status.paused and status.episode == 0
                and status.tick >= self.pending[0][0] and not status.waiting_for):
            return False
        while self.pending and self.pending[0][0] <= status.tick:
            _, f = self.pending.pop(0)
            if f.kind == "cut":
                self.relays[f.target].cut(f.duration_s)
                self.done.append(f"{f} at tick {status.tick} ({status.stamp:.2f} s)")
                self.children.say(f"fault {self.done[-1]}")
                continue
            proc = next((p for s, p in self.children.procs if s.name == f.process), None)
            if proc is None or proc.poll() is not None:
                self.done.append(f"{f}: {f.process} not running at tick {status.tick}")
                continue
            if f.kind == "kill":
                proc.send_signal(signal.SIGKILL)
                proc.wait()
            else:
                proc.send_signal(signal.SIGSTOP)
                self.resume_at.append((time.monotonic() + f.duration_s, proc.pid))
            self.done.append(f"{f} at tick {status.tick} ({status.stamp:.2f} s)")
            self.children.say(f"fault {self.done[-1]}")
        return True

    def poll(self) -> None:
        """SIGCONT what has been stopped long enough; restart what died (RuntimeError when
        the policy says stop: the sim died, or a service more often than allowed)."""
        now = time.monotonic()
        self.release([pid for when, pid in self.resume_at if when <= now])
        for spec, rc in self.children.reap():
            verdict = self.supervisor.exited(spec, rc, now)
            self.children.say(verdict.message)
            if verdict.action != "restart":
                raise RuntimeError(f"a child exited: {verdict.message}")
        for spec in self.supervisor.due(now):
            self.start(spec)

    def release(self, pids: list[int]) -> None:
        """SIGCONT to the stopped ``pids`` (one that is gone meanwhile is left)."""
        self.resume_at = [r for r in self.resume_at if r[1] not in pids]
        for pid in pids:
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass


def _judge_episode(session, keys: Keys, seed: int, config: EvalConfig, children: Children,
                   start: Callable[[ProcessSpec], None], progress: Progress | None,
                   stop: threading.Event, relays: dict[str, LinkRelay] | None = None
                   ) -> tuple[Episode, str]:
    # One subscriber, so that the judge gets truths and words in the order the router
    # delivers them (it judges a word at its arrival, against the newest truth before it);
    # zenoh-python runs each subscriber's callback on its own thread, so two would reorder.
    # The callback keeps the judge's keys only (the cameras' samples are dropped at once).
    inbox: queue.Queue[zenoh.Sample] = queue.Queue()
    links, agents = _links(keys), _agent_keys(keys)
    trees = {keys.agent_tree(r): r for r in ROBOTS} if config.trace else {}
    wanted = {keys.truth_world, keys.status, *links, *agents, *trees}

    def keep(sample: zenoh.Sample) -> None:
        if str(sample.key_expr) in wanted:
            inbox.put(sample)

    subs = [session.declare_subscriber(keys.everything, keep)]
    control = session.declare_publisher(keys.control, encoding=codec.JSON)
    _wait_alive(session, keys, children, stop, seed, progress)
    if not wait_matching([control], 30):
        raise RuntimeError("the sim does not subscribe to the control key")
    # The sim starts paused in episode 0 with this seed; resume it (up to the first fault).
    faults = _Faults(config, children, start, relays)
    codec.put_json(control, None, faults.resume())
    t0 = time.monotonic()
    judge = Judge(seed, 0, config.max_sim_time_s)
    trace: list[str] = []
    running: dict[str, list[str]] = {}
    last_print = 0.0
    last_sim_s, moved_wall = -1.0, time.monotonic()
    while not judge.done:
        if stop.is_set():
            raise Interrupted(f"seed {seed} interrupted at sim {judge.result.sim_time_s:.1f} s")
        if judge.result.sim_time_s > last_sim_s:
            last_sim_s, moved_wall = judge.result.sim_time_s, time.monotonic()
        elif time.monotonic() - moved_wall > STALL_WALL_S:
            judge.stalled(time.monotonic() - moved_wall)
            break
        faults.poll()
        try:
            s = inbox.get(timeout=0.2)
        except queue.Empty:
            continue
        key = str(s.key_expr)
        try:
            if key == keys.truth_world:
                truth = codec.decode_sample(m.TruthWorld, s)
                judge.on_truth(truth)
                if config.trace:
                    trace.append(_trace_line(seed, truth, judge.phase, running))
            elif key in links:
                sender, receiver = links[key]
                judge.on_word(codec.decode_sample(m.LinkWord, s), 0, sender=sender,
                              receiver=receiver)
            elif key in agents:
                judge.on_agent(codec.decode_sample(m.AgentState, s), 0)
            elif key in trees:
                running[trees[key]] = running_leaves(codec.decode_sample(m.AgentTree, s))
            elif key == keys.status:
                status = codec.decode_sample(m.SimStatus, s)
                if judge.result.world is None and status.world is not None and \
                        status.episode == 0:
                    judge.result.world = status.world.model_dump(mode="json")
                if faults.at_pause(status):
                    codec.put_json(control, None, faults.resume())
        except codec.DecodeError:
            continue
        now = time.monotonic()
        if progress is not None and now - last_print > 0.5:
            last_print = now
            phases = " ".join(f"{k}:{v}" for k, v in sorted(judge.phase.items()))
            progress(seed, f"sim {judge.result.sim_time_s:5.1f} s {phases}")
    codec.put_json(control, None, m.SimControl(command="pause"))
    faults.release([pid for _, pid in faults.resume_at])  # a stop still in force: to end
    judge.result.wall_time_s = time.monotonic() - t0
    judge.result.faults = list(faults.done)
    judge.result.restarts = dict(faults.supervisor.restarts)
    for sub in subs:
        sub.undeclare()
    return judge.result, "".join(trace)


def _links(keys: Keys) -> dict[str, tuple[str, str]]:
    """Both link keys -> (sender, receiver)."""
    a, b = ROBOTS
    return {keys.link(a, b): (a, b), keys.link(b, a): (b, a)}


def _agent_keys(keys: Keys) -> dict[str, str]:
    return {keys.agent_state(r): r for r in ROBOTS}


def _wait_alive(session, keys: Keys, children: Children, stop: threading.Event, seed: int,
                progress: Progress | None, timeout_s: float = 90.0) -> None:
    want = {keys.alive(p.robot, p.service) for p in HEADLESS_TABLE if p.robot}
    deadline = time.monotonic() + timeout_s
    while True:
        alive = {str(r.ok.key_expr) for r in session.liveliness().get(keys.alive_all, timeout=2)
                 if r.ok is not None}
        if want <= alive:
            return
        if stop.is_set():
            raise Interrupted(f"seed {seed} interrupted while starting")
        if children.exited():
            raise RuntimeError(f"a child exited during start-up: {children.exited()}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"processes not alive after {timeout_s:g} s: {want - alive}")
        if progress is not None:
            progress(seed, f"starting, {len(want - alive)} processes to come")
        time.sleep(0.5)


def running_leaves(tree: m.AgentTree) -> list[str]:
    """The tree's running leaves (RUNNING nodes without a RUNNING child), each as "name: note"
    (the note left out when empty)."""
    parents = {n.parent for n in tree.nodes if n.status == "running"}
    return [f"{n.name}: {n.note}" if n.note else n.name for n in tree.nodes
            if n.status == "running" and n.id not in parents]


def _trace_line(seed: int, t: m.TruthWorld, phases: dict[str, str],
                running: dict[str, list[str]] | None = None) -> str:
    return json.dumps({"seed": seed, "t": t.stamp, "phases": phases,
                       "running": running or {},
                       "workpiece_m": t.workpiece.position_m,
                       "workpiece_xyzw": t.workpiece.orientation_xyzw,
                       "contacts": t.workpiece_contacts,
                       "bases": {r: (b.base.x_m, b.base.y_m, b.base.yaw_rad)
                                 for r, b in t.robots.items()},
                       "arms_q_rad": {r: b.arm_q_rad for r, b in t.robots.items()},
                       "fingers_m": {r: b.finger_position_m for r, b in t.robots.items()}}) + "\n"


class ProgressLine:
    """The one progress line of a run: finished and successful counts, then every running
    episode with what it is doing; on a terminal redrawn in place (``\\r``) at most every
    0.5 s, elsewhere (a pipe, a log) printed as a line at most every 10 s."""

    def __init__(self, total: int, stream=sys.stderr) -> None:
        self.total = total
        self.stream = stream
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.every_s = 0.5 if self.tty else 10.0
        self.running: dict[int, str] = {}
        self.finished = 0
        self.succeeded = 0
        self._lock = threading.Lock()
        self._last = 0.0

    def update(self, seed: int, text: str) -> None:
        with self._lock:
            self.running[seed] = text
            now = time.monotonic()
            if now - self._last >= self.every_s:
                self._last = now
                self._draw()

    def done(self, run: EpisodeRun) -> None:
        e = run.episode
        with self._lock:
            self.running.pop(e.seed, None)
            self.finished += 1
            self.succeeded += e.success
            self.stream.write(
                f"{self._clear}eval seed {e.seed}: {'success' if e.success else 'FAILED'} at "
                f"sim {e.sim_time_s:.1f} s, wall {e.wall_time_s:.1f} s"
                f"{'' if e.success else ': ' + str(e.failure)}\n")
            if self.tty:
                self._draw()

    @property
    def _clear(self) -> str:
        return "\r\x1b[K" if self.tty else ""

    def _draw(self) -> None:
        running = " | ".join(f"seed {s}: {t}" for s, t in sorted(self.running.items()))
        self.stream.write(f"{self._clear}eval {self.finished}/{self.total} done, "
                          f"{self.succeeded} ok" + (f" | {running}" if running else "")
                          + ("" if self.tty else "\n"))
        self.stream.flush()

    def close(self) -> None:
        with self._lock:
            if self.tty:
                self.stream.write("\n")
            self.stream.flush()


def run_episodes(seeds: Sequence[int], config: EvalConfig, *, jobs: int = 1,
                 ray_address: str | None = None, log_path: str | None = None,
                 stop: threading.Event | None = None, progress=sys.stderr) -> list[EpisodeRun]:
    """Every seed's episode, ``jobs`` at once (or as Ray tasks on the cluster at
    ``ray_address``), returned in seed order. The children's output of every episode goes to
    ``log_path`` (a temporary file when None, named on ``progress``), in seed order. When
    ``stop`` is set the running episodes are stopped and the finished ones returned."""
    if log_path is None:
        fd, log_path = tempfile.mkstemp(prefix="handover-eval-", suffix=".log")
        os.close(fd)
    progress.write(f"eval: children's output in {log_path}\n")
    stop = stop or threading.Event()
    line = ProgressLine(len(seeds), progress)
    if ray_address is not None:
        from .cluster import run_on_ray

        runs = run_on_ray(seeds, config, ray_address, line, stop)
    else:
        runs = _run_local(seeds, config, jobs, line, stop)
    line.close()
    runs.sort(key=lambda r: seeds.index(r.episode.seed))
    with open(log_path, "w") as log:
        for r in runs:
            log.write(f"===== seed {r.episode.seed} =====\n{r.log}")
    return runs


def _run_local(seeds: Sequence[int], config: EvalConfig, jobs: int, line: ProgressLine,
               stop: threading.Event) -> list[EpisodeRun]:
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    runs: list[EpisodeRun] = []
    todo = list(seeds)
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        running: set = set()
        while (todo and not stop.is_set()) or running:
            while todo and len(running) < jobs and not stop.is_set():
                running.add(pool.submit(run_episode, todo.pop(0), config,
                                        progress=line.update, stop=stop))
            finished, running = wait(running, timeout=0.5, return_when=FIRST_COMPLETED)
            for f in finished:
                try:
                    run = f.result()
                except Interrupted:
                    continue
                runs.append(run)
                line.done(run)
    return runs


def evaluate(seeds: list[int], *, max_sim_time_s: float = DEFAULT_MAX_SIM_TIME_S,
             camera_size: str = "320x240", log_path: str | None = None, root: str = "coop",
             link_loss: float = 0.0, link_delay_s: float = 0.0, trace_path: str | None = None,
             jobs: int = 1, progress=sys.stderr) -> list[Episode]:
    """Run one lockstep episode per seed (``jobs`` at once); return the judged episodes in
    seed order. ``link_loss`` and ``link_delay_s`` are given to both servos (``--link-loss``,
    ``--link-delay``); ``ValueError`` when out of range."""
    config = EvalConfig(max_sim_time_s=max_sim_time_s, camera_size=camera_size, root=root,
                        link_loss=link_loss, link_delay_s=link_delay_s,
                        trace=trace_path is not None)
    runs = run_episodes(seeds, config, jobs=jobs, log_path=log_path, progress=progress)
    if trace_path is not None:
        with open(trace_path, "w") as f:
            f.writelines(r.trace for r in runs)
    return [r.episode for r in runs]
