"""``handover eval --seeds A-B --json FILE``: headless lockstep episodes, judged from truth.

Starts an embedded router, the sim (lockstep, paused) and the six robot services as child
processes, then for each seed resets the sim and watches the episode. Milestones are judged by
this evaluator from ground truth (``coop/sim/truth/world``) and from the words on the link, never
from what the services claim about themselves:

- ``grasped_by_youbot1``: the cylinder is off the floor (its centre more than
  ``LIFT_MIN_M`` above its resting height) and touched by youBot_1's fingers and nothing else;
- ``view_sent``: the word "view" passed on ``coop/link/youbot1/youbot2``.

An episode succeeds when "view" is sent while youBot_1 holds the cylinder. It fails when a
service reports a failure (its phase and reason are recorded), or at ``--max-sim-time``.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import re
import signal
import statistics
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field

import zenoh

from protocol import codec
from protocol import messages as m
from protocol.keys import Keys
from protocol.launcher import Children, child_env
from protocol.processes import PROCESS_TABLE
from protocol.router import free_loopback_endpoint, open_router
from protocol.session import ZenohSettings, open_session, wait_matching

REST_HEIGHT_M = 0.045
"""The cylinder's centre height standing on the floor (half its 90 mm)."""
LIFT_MIN_M = 0.02
FINGER_LINKS = ("gripper_finger_link_l", "gripper_finger_link_r")
"""The finger links of the generated URDF (tests/test_eval.py checks them against it)."""
MILESTONES = ("grasped_by_youbot1", "view_sent")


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


def held_by(truth: m.TruthWorld, robot: str) -> bool:
    """The cylinder is lifted and touched only by ``robot``'s fingers."""
    contacts = truth.workpiece_contacts
    lifted = truth.workpiece.position_m[2] > REST_HEIGHT_M + LIFT_MIN_M
    return lifted and bool(contacts) and all(
        c.startswith(f"{robot}/") and c.split("/", 1)[1] in FINGER_LINKS for c in contacts)


@dataclass
class Episode:
    seed: int
    success: bool = False
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    failure: str | None = None
    milestones: dict[str, float | None] = field(
        default_factory=lambda: {k: None for k in MILESTONES})


class Judge:
    """Follows one episode from the bus and decides its milestones and outcome (pure)."""

    def __init__(self, seed: int, episode: int, max_sim_time_s: float) -> None:
        self.result = Episode(seed)
        self.episode = episode
        self.max_sim_time_s = max_sim_time_s
        self.phase: dict[str, str] = {}
        self.done = False
        self._view_stamp: float | None = None

    def on_truth(self, t: m.TruthWorld) -> None:
        if t.episode != self.episode or self.done:
            return
        r = self.result
        r.sim_time_s = t.stamp
        held = held_by(t, "youbot1")
        if held and r.milestones["grasped_by_youbot1"] is None:
            r.milestones["grasped_by_youbot1"] = t.stamp
        if self._view_stamp is not None and t.stamp >= self._view_stamp:
            r.success = held
            if not held:
                r.failure = ("view_sent: 'view' sent while youbot1 was not holding the cylinder "
                             f"(centre {t.workpiece.position_m[2]:.3f} m up, touching "
                             f"{', '.join(t.workpiece_contacts) or 'nothing'})")
            self.done = True
        elif t.stamp >= self.max_sim_time_s:
            who = ", ".join(f"{k} in {v}" for k, v in sorted(self.phase.items()))
            r.failure = f"timeout: {self.max_sim_time_s:g} s of sim time ({who})"
            self.done = True

    def on_word(self, w: m.LinkWord, episode: int) -> None:
        if episode != self.episode or self.done or w.kind != "word" or w.word != "view":
            return
        if self.result.milestones["view_sent"] is None:
            self.result.milestones["view_sent"] = w.stamp
            self._view_stamp = w.stamp

    def on_agent(self, a: m.AgentState, episode: int) -> None:
        if episode != self.episode or self.done:
            return
        self.phase[a.robot] = a.phase
        if a.failure:
            self.result.failure = f"{a.robot} {a.failure}"
            self.result.sim_time_s = a.stamp
            self.done = True


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", required=True, help="seeds to run: A-B, N, or a comma list")
    p.add_argument("--json", dest="json_path", metavar="FILE", help="write the episodes here")
    p.add_argument("--max-sim-time", type=float, default=150.0, metavar="S",
                   help="give an episode up after S of sim time (default %(default)s)")
    p.add_argument("--camera-size", default="320x240", metavar="WxH")
    p.add_argument("--log", metavar="FILE",
                   help="children's output (default: a temporary file, named at the start)")
    p.add_argument("--root", default="coop")


def run(args: argparse.Namespace) -> int:
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as exc:
        raise SystemExit(f"handover eval: {exc}") from None
    if args.max_sim_time <= 0:
        raise SystemExit("handover eval: --max-sim-time must be > 0")
    def interrupted(signum, _frame):  # unwind, so the children are stopped on the way out
        raise SystemExit(128 + signum)

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, interrupted)
    episodes = evaluate(seeds, max_sim_time_s=args.max_sim_time, camera_size=args.camera_size,
                        log_path=args.log, root=args.root)
    if args.json_path:
        with open(args.json_path, "w") as f:
            json.dump([asdict(e) for e in episodes], f, indent=2)
    print(summary(episodes))
    return 0


def summary(episodes: list[Episode]) -> str:
    ok = [e for e in episodes if e.success]
    sims = [e.sim_time_s for e in ok] or [float("nan")]
    walls = [e.wall_time_s for e in episodes] or [float("nan")]
    return (f"{len(ok)}/{len(episodes)} succeeded; sim time of successes: median "
            f"{statistics.median(sims):.1f} s, worst {max(sims):.1f} s; wall time median "
            f"{statistics.median(walls):.1f} s")


def evaluate(seeds: list[int], *, max_sim_time_s: float = 150.0, camera_size: str = "320x240",
             log_path: str | None = None, root: str = "coop", progress=sys.stderr) -> list[Episode]:
    """Run one lockstep episode per seed; return the judged episodes."""
    keys = Keys(root)
    endpoint = free_loopback_endpoint()
    responders = [p.lockstep_responder for p in PROCESS_TABLE if p.lockstep_responder]
    if log_path is None:
        fd, log_path = tempfile.mkstemp(prefix="handover-eval-", suffix=".log")
        os.close(fd)
    progress.write(f"eval: children's output in {log_path}\n")
    results: list[Episode] = []
    with open(log_path, "w") as log, open_router([endpoint]), \
            Children(child_env([endpoint], root), sink=log) as children:
        for spec in PROCESS_TABLE:
            if spec.name == "sim":
                extra = ["--mode", "lockstep", "--start-paused", "--seed", str(seeds[0]),
                         "--camera-size", camera_size]
                for r in responders:
                    extra += ["--lockstep-responder", r]
            else:
                extra = ["--lockstep"]
            children.start(spec, extra)
        settings = ZenohSettings(connect=(endpoint,), root=root, connect_timeout_s=30)
        with open_session(settings) as session:
            inbox: queue.Queue[zenoh.Sample] = queue.Queue()
            wanted = (keys.clock, keys.truth_world, keys.link("youbot1", "youbot2"))

            def keep(sample: zenoh.Sample) -> None:  # one ordered subscriber, filtered
                key = str(sample.key_expr)
                if key in wanted or key.endswith("/agent/state"):
                    inbox.put(sample)

            session.declare_subscriber(keys.everything, keep)
            control = session.declare_publisher(keys.control, encoding=codec.JSON)
            _wait_alive(session, keys, children, progress)
            wait_matching([control], 30)
            for i, seed in enumerate(seeds):
                results.append(_episode(session, control, inbox, keys, seed, i, len(seeds),
                                        max_sim_time_s, children, progress))
    progress.write("\n")
    return results


def _wait_alive(session, keys: Keys, children: Children, progress, timeout_s: float = 90.0):
    want = {keys.alive(p.robot, p.service) for p in PROCESS_TABLE if p.robot}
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


def _episode(session, control, inbox, keys: Keys, seed: int, index: int, total: int,
             max_sim_time_s: float, children: Children, progress) -> Episode:
    codec.put_json(control, None, m.SimControl(command="reset", seed=seed))
    codec.put_json(control, None, m.SimControl(command="resume"))
    t0 = time.monotonic()
    episode: int | None = None
    judge: Judge | None = None
    last_print = 0.0
    link_key = keys.link("youbot1", "youbot2")
    agent_prefix = keys.agent_state("youbot1").rsplit("/", 3)[0]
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
            elif judge is None:
                continue
            elif key == keys.truth_world:
                judge.on_truth(codec.decode_sample(m.TruthWorld, s))
            elif key == link_key:
                judge.on_word(codec.decode_sample(m.LinkWord, s), episode)
            elif key.endswith("/agent/state") and key.startswith(agent_prefix):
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
