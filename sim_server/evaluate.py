"""``handover eval --seeds A-B --json FILE``: headless lockstep episodes, judged from truth.

Starts an embedded router, the sim (lockstep, paused) and the six robot services as child
processes, then for each seed resets the sim and watches the episode. :class:`Judge` decides
from ground truth (``coop/sim/truth/world``) and from the words on the two link keys
(``coop/link/youbot1/youbot2``, ``coop/link/youbot2/youbot1``), never from what the services
claim about themselves. Milestones, in order (each the sim time it was first reached):

- ``grasped_by_youbot1``: the cylinder is off the floor (its centre more than ``LIFT_MIN_M``
  above its resting height) and touched by youBot_1's fingers and nothing else;
- ``view_sent``: "view" said on ``coop/link/youbot1/youbot2`` (its ``said_s``);
- ``grasped_by_youbot2``: the cylinder is off the floor (lifted, not touching it) and touched by
  both of youBot_2's finger links (youBot_1's fingers may touch it too);
- ``grasped_sent``: "grasped" said on ``coop/link/youbot2/youbot1``;
- ``left_sent``: "left" said on ``coop/link/youbot1/youbot2``;
- ``placed``: after the set-down (below), the cylinder touches only the floor (or the place
  mark), no robot, standing on its end (tilt at most ``STANDING_MAX_DEG``, 18.4 deg, beyond
  which it cannot stand), for ``PLACED_HOLD_S`` (1 s) of sim time; the milestone is the start
  of that second, the episode's outcome comes at its end.

Only a word's first occurrence counts (words are resent until acknowledged); acknowledgements
(``kind == "ack"``) are ignored, and so are words and agent states stamped more than
``STALE_S`` past the newest truth (a previous episode's, arriving after the reset). The
*set-down* is the first truth after ``grasped_by_youbot2`` in which youBot_2's fingers touch
the cylinder while it touches the floor or the place mark.

An episode succeeds when the cylinder is placed upright (axis within ``UPRIGHT_TOLERANCE_DEG``
of vertical) with its centre within ``PLACE_TOLERANCE_M`` (horizontal) of the place spot, all
three words were said before it, in the order view, grasped, left, and "view" was said while
youBot_1 held the cylinder (judged at the first truth at or after its ``said_s``). It fails,
and the episode ends, when:

- a service reports a failure in its ``AgentState`` ("<robot> <phase>: <reason>");
- from ``grasped_by_youbot1`` until the set-down the cylinder touches anything but a robot
  ("object touched <what> at <t> s"), or the floor while no robot grips it with both fingers
  ("object dropped at <t> s"); after the set-down anything but a robot, the floor or the mark;
- "view" was said while youBot_1 did not hold the cylinder;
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
import json
import math
import os
import queue
import re
import signal
import statistics
import sys
import tempfile
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import zenoh

from protocol import codec
from protocol import messages as m
from protocol.access import credentials, identity_env, write_users_file
from protocol.keys import ROBOTS, Keys
from protocol.launcher import Children, add_link_arguments, child_env, link_fault_args
from protocol.processes import HEADLESS_TABLE, ProcessSpec
from protocol.router import free_loopback_endpoint, open_router
from protocol.session import ZenohSettings, open_session, wait_matching

CYLINDER_RADIUS_M = 0.015
CYLINDER_HEIGHT_M = 0.09
"""The workpiece's size, as in :mod:`sim_server.world` (tests/test_eval.py checks them against
it); copied so that the evaluator does not load pybullet."""
REST_HEIGHT_M = CYLINDER_HEIGHT_M / 2
"""The cylinder's centre height standing on the floor."""
LIFT_MIN_M = 0.02
"""Lifted: the centre this much above its resting height."""
FINGER_LINKS = ("gripper_finger_link_l", "gripper_finger_link_r")
"""The finger links of the generated URDF (tests/test_eval.py checks them against it)."""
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
HISTORY_LEN = 3000
"""Truths remembered (100 s at 30 Hz) to judge a late-arriving word at the time it was said."""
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


@dataclass(frozen=True)
class _Seen:
    stamp: float
    held_by_youbot1: bool
    z_m: float
    contacts: tuple[str, ...]


class Judge:
    """Follows one episode from the bus and decides its milestones and outcome (pure).

    Feed it every :class:`~protocol.messages.TruthWorld`, every ``LinkWord`` with the link it
    came on, and every ``AgentState``, in the order they arrive; ``done`` turns true at the
    outcome, and ``result`` holds it.
    """

    def __init__(self, seed: int, episode: int, max_sim_time_s: float) -> None:
        self.result = Episode(seed)
        self.episode = episode
        self.max_sim_time_s = max_sim_time_s
        self.phase: dict[str, str] = {}
        self.done = False
        self._latest_s = 0.0
        self._history: deque[_Seen] = deque(maxlen=HISTORY_LEN)
        self._view_unchecked: float | None = None  # said_s of "view" until judged
        self._set_down_s: float | None = None
        self._last_grip: tuple[float, list[str]] | None = None
        self._rest: tuple[float, bool] | None = None  # (since, standing) while resting

    # -- inputs ---------------------------------------------------------------------------
    def on_truth(self, t: m.TruthWorld) -> None:
        if t.episode != self.episode or self.done:
            return
        r, ms = self.result, self.result.milestones
        r.sim_time_s = self._latest_s = t.stamp
        held1 = held_by(t, "youbot1")
        self._history.append(_Seen(t.stamp, held1, t.workpiece.position_m[2],
                                   tuple(t.workpiece_contacts)))
        if held1 and ms["grasped_by_youbot1"] is None:
            ms["grasped_by_youbot1"] = t.stamp
        self._check_view()
        if not self.done and ms["grasped_by_youbot1"] is not None:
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
        if w.word == "view":
            self._view_unchecked = w.said_s
            self._check_view()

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

    def _check_view(self) -> None:
        """Judge "view" at the first truth at or after the time it was said."""
        said_s = self._view_unchecked
        if said_s is None:
            return
        seen = next((h for h in self._history if h.stamp >= said_s - 1e-9), None)
        if seen is None:
            return  # said after the newest truth: judge it when that tick's truth comes
        self._view_unchecked = None
        if not seen.held_by_youbot1:
            self._fail("view_sent: 'view' sent while youbot1 was not holding the cylinder "
                       f"(centre {seen.z_m:.3f} m up, touching "
                       f"{', '.join(seen.contacts) or 'nothing'})", self._latest_s)

    def _watch_object(self, t: m.TruthWorld) -> None:
        """From youBot_1's grasp on: the handover, the set-down and the placing."""
        ms = self.result.milestones
        contacts = t.workpiece_contacts
        on_floor = any(c in FLOOR_CONTACTS for c in contacts)
        if ms["grasped_by_youbot2"] is None and lifted(t) and not on_floor and grips(t, "youbot2"):
            ms["grasped_by_youbot2"] = t.stamp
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
            allowed: tuple[str, ...] = ()
        else:
            allowed = FLOOR_CONTACTS
        foreign = [c for c in contacts if not is_robot_contact(c) and c not in allowed]
        if foreign:
            self._fail(f"object touched {', '.join(foreign)} at {t.stamp:.2f} s "
                       f"({self._phases()})", t.stamp)
            return
        if self._set_down_s is not None:
            self._watch_rest(t)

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
        if self._view_unchecked is not None:
            problems.append("'view' not yet judged")
        if problems:
            self._fail(f"placed at {since:.2f} s but {'; '.join(problems)}", t.stamp)
            return
        r.success = True
        self.done = True

    def _fail(self, reason: str, stamp: float) -> None:
        self.result.failure = reason
        self.result.sim_time_s = stamp
        self.done = True

    def _phases(self) -> str:
        return ", ".join(f"{k} in {v}" for k, v in sorted(self.phase.items())) or "no phases"


# -- command line -------------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", required=True, help="seeds to run: A-B, N, or a comma list")
    p.add_argument("--json", dest="json_path", metavar="FILE", help="write the episodes here")
    p.add_argument("--max-sim-time", type=float, default=DEFAULT_MAX_SIM_TIME_S, metavar="S",
                   help="give an episode up after S of sim time (default %(default)s)")
    p.add_argument("--camera-size", default="320x240", metavar="WxH")
    p.add_argument("--trace", metavar="FILE",
                   help="write every tick's ground truth and the phases as JSON lines (to see "
                        "how an episode went, e.g. where an object fell)")
    p.add_argument("--log", metavar="FILE",
                   help="children's output (default: a temporary file, named at the start)")
    p.add_argument("--root", default="coop")
    add_link_arguments(p)


def run(args: argparse.Namespace) -> int:
    try:
        seeds = parse_seeds(args.seeds)
        link_fault_args(args.link_loss, args.link_delay)
    except ValueError as exc:
        raise SystemExit(f"handover eval: {exc}") from None
    if not args.max_sim_time > 0:
        raise SystemExit("handover eval: --max-sim-time must be > 0")

    def interrupted(signum, _frame):  # unwind, so the children are stopped on the way out
        for sig in (signal.SIGINT, signal.SIGTERM):  # a second signal must not cut that short
            signal.signal(sig, signal.SIG_IGN)
        raise SystemExit(128 + signum)

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, interrupted)
    episodes = evaluate(seeds, max_sim_time_s=args.max_sim_time, camera_size=args.camera_size,
                        log_path=args.log, root=args.root, link_loss=args.link_loss,
                        link_delay_s=args.link_delay, trace_path=args.trace)
    if args.json_path:
        with open(args.json_path, "w") as f:
            json.dump([asdict(e) for e in episodes], f, indent=2)
    print(report(episodes))
    return 0


def phase_durations(episode: Episode) -> dict[str, dict[str, float]]:
    """Per robot, the sim time spent in each phase (s) until the episode's end."""
    out: dict[str, dict[str, float]] = {}
    for robot, entered in episode.phases.items():
        ends = [t for _, t in entered[1:]] + [episode.sim_time_s]
        d = out.setdefault(robot, {})
        for (phase, start), end in zip(entered, ends, strict=True):
            d[phase] = d.get(phase, 0.0) + max(0.0, end - start)
    return out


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


# -- the run ------------------------------------------------------------------------------------
def child_args(spec: ProcessSpec, *, seed: int, camera_size: str, responders: Sequence[str],
               link_loss: float = 0.0, link_delay_s: float = 0.0) -> list[str]:
    """The arguments after ``spec.argv`` that eval gives the child ``spec``: the sim in
    lockstep, paused, awaiting ``responders``; every service in lockstep; the servos also the
    link faults."""
    if spec.name == "sim":
        extra = ["--mode", "lockstep", "--start-paused", "--seed", str(seed),
                 "--camera-size", camera_size]
        for r in responders:
            extra += ["--lockstep-responder", r]
        return extra
    extra = ["--lockstep"]
    if spec.service == "servo":
        extra += link_fault_args(link_loss, link_delay_s)
    return extra


def evaluate(seeds: list[int], *, max_sim_time_s: float = DEFAULT_MAX_SIM_TIME_S,
             camera_size: str = "320x240", log_path: str | None = None, root: str = "coop",
             link_loss: float = 0.0, link_delay_s: float = 0.0, trace_path: str | None = None,
             progress=sys.stderr) -> list[Episode]:
    """Run one lockstep episode per seed; return the judged episodes.

    ``link_loss`` and ``link_delay_s`` are given to both servos (``--link-loss``,
    ``--link-delay``); ``ValueError`` when out of range."""
    link_fault_args(link_loss, link_delay_s)
    keys = Keys(root)
    endpoint = free_loopback_endpoint()
    responders = [p.lockstep_responder for p in HEADLESS_TABLE if p.lockstep_responder]
    if log_path is None:
        fd, log_path = tempfile.mkstemp(prefix="handover-eval-", suffix=".log")
        os.close(fd)
    progress.write(f"eval: children's output in {log_path}\n")
    results: list[Episode] = []
    # The router applies the same access control as `handover up`'s: the whole task runs
    # under it, and eval itself reads and resets as an observer.
    with tempfile.TemporaryDirectory(prefix="handover-eval-") as tmp, \
            open(log_path, "w") as log, \
            open_router([endpoint], users_file=write_users_file(tmp), keys=keys), \
            open(trace_path or os.devnull, "w") as trace, \
            Children(child_env([endpoint], root), sink=log) as children:
        for spec in HEADLESS_TABLE:
            children.start(spec, child_args(spec, seed=seeds[0], camera_size=camera_size,
                                            responders=responders, link_loss=link_loss,
                                            link_delay_s=link_delay_s),
                           identity_env(spec.identity))
        settings = ZenohSettings(connect=(endpoint,), root=root, connect_timeout_s=30,
                                 **credentials("observer"))
        with open_session(settings) as session:
            inbox: queue.Queue[zenoh.Sample] = queue.Queue()
            wanted = {keys.clock, keys.truth_world, *_links(keys), *_agent_keys(keys)}

            def keep(sample: zenoh.Sample) -> None:  # one ordered subscriber, filtered
                if str(sample.key_expr) in wanted:
                    inbox.put(sample)

            session.declare_subscriber(keys.everything, keep)
            control = session.declare_publisher(keys.control, encoding=codec.JSON)
            _wait_alive(session, keys, children, progress)
            wait_matching([control], 30)
            for i, seed in enumerate(seeds):
                results.append(_episode(control, inbox, keys, seed, i, len(seeds),
                                        max_sim_time_s, children, progress,
                                        trace if trace_path else None))
    progress.write("\n")
    return results


def _links(keys: Keys) -> dict[str, tuple[str, str]]:
    """Both link keys -> (sender, receiver)."""
    a, b = ROBOTS
    return {keys.link(a, b): (a, b), keys.link(b, a): (b, a)}


def _agent_keys(keys: Keys) -> dict[str, str]:
    return {keys.agent_state(r): r for r in ROBOTS}


def _wait_alive(session, keys: Keys, children: Children, progress, timeout_s: float = 90.0):
    want = {keys.alive(p.robot, p.service) for p in HEADLESS_TABLE if p.robot}
    deadline = time.monotonic() + timeout_s
    while True:
        alive = {str(r.ok.key_expr) for r in session.liveliness().get(keys.alive_all, timeout=2)
                 if r.ok is not None}
        if want <= alive:
            return
        if children.exited():
            raise RuntimeError(f"a child exited during start-up: {children.exited()}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"processes not alive after {timeout_s:g} s: {want - alive}")
        progress.write(f"\reval: waiting for {len(want - alive)} processes ...")
        progress.flush()
        time.sleep(0.5)


def _trace_line(seed: int, t: m.TruthWorld, phases: dict[str, str]) -> str:
    return json.dumps({"seed": seed, "t": t.stamp, "phases": phases,
                       "workpiece_m": t.workpiece.position_m,
                       "workpiece_xyzw": t.workpiece.orientation_xyzw,
                       "contacts": t.workpiece_contacts,
                       "bases": {r: (b.base.x_m, b.base.y_m, b.base.yaw_rad)
                                 for r, b in t.robots.items()}}) + "\n"


def _episode(control, inbox, keys: Keys, seed: int, index: int, total: int,
             max_sim_time_s: float, children: Children, progress, trace=None) -> Episode:
    codec.put_json(control, None, m.SimControl(command="reset", seed=seed))
    codec.put_json(control, None, m.SimControl(command="resume"))
    t0 = time.monotonic()
    episode: int | None = None
    judge: Judge | None = None
    last_print = 0.0
    links, agents = _links(keys), _agent_keys(keys)
    while judge is None or not judge.done:
        try:
            s = inbox.get(timeout=1.0)
        except queue.Empty:
            if children.exited():
                raise RuntimeError(f"a child exited: {children.exited()}") from None
            continue
        key = str(s.key_expr)
        try:
            if key == keys.clock:
                c = codec.decode_sample(m.Clock, s)
                # The sim starts in episode 0 (paused); reset number i opens episode i + 1.
                if episode is None and c.episode == index + 1 and c.seed == seed:
                    episode = c.episode
                    judge = Judge(seed, episode, max_sim_time_s)
            elif judge is None or episode is None:
                continue
            elif key == keys.truth_world:
                truth = codec.decode_sample(m.TruthWorld, s)
                judge.on_truth(truth)
                if trace is not None:
                    trace.write(_trace_line(seed, truth, judge.phase))
            elif key in links:
                sender, receiver = links[key]
                judge.on_word(codec.decode_sample(m.LinkWord, s), episode, sender=sender,
                              receiver=receiver)
            elif key in agents:
                judge.on_agent(codec.decode_sample(m.AgentState, s), episode)
        except codec.DecodeError:
            continue
        now = time.monotonic()
        if judge is not None and now - last_print > 0.5:
            last_print = now
            phases = " ".join(f"{k}:{v}" for k, v in sorted(judge.phase.items()))
            progress.write(f"\r\x1b[Keval {index + 1}/{total} seed {seed}: "
                           f"sim {judge.result.sim_time_s:6.1f} s  wall {now - t0:6.1f} s  "
                           f"{phases}")
            progress.flush()
    codec.put_json(control, None, m.SimControl(command="pause"))
    judge.result.wall_time_s = time.monotonic() - t0
    r = judge.result
    progress.write(f"\r\x1b[Keval {index + 1}/{total} seed {seed}: "
                   f"{'success' if r.success else 'FAILED'} at sim {r.sim_time_s:.1f} s, "
                   f"wall {r.wall_time_s:.1f} s{'' if r.success else ': ' + str(r.failure)}\n")
    return r
