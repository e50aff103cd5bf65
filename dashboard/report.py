"""``handover report FILE.mcap --out DIR``: the paper's Figures 7-16 from a recording.

Reads a ``handover record`` file (:func:`handover.record.read_recording`), picks one episode
and draws, with matplotlib (Agg, no display), each figure whose data the recording holds as a
PNG, plus ``index.html``: the figures with their captions, the episode's facts (seed, sim
time, the words on the link and when they were said, each robot's phases), and which figures
were not drawn and why. Nothing is drawn from data that is not in the file.

Figures (Mirelez-Delgado et al., section 4; phases: the trees' phase nodes, services/servo/tasks):

====  =========  ==============================  =========================================
Fig.  robot      what                            from
====  =========  ==============================  =========================================
7     youBot_1   orientation error e_d (m)       ``ServoError.e_d_m`` in ``align_wall``
8     youBot_1   lateral error e_x (px)          ``e_x_px`` in approach_far, look_down,
                                                 approach_near
9     youBot_1   longitudinal error e_y (px)     ``e_y_px``, the same phases
10    youBot_1   orientation error e_d (m)       ``e_d_m`` in ``align_partner``
11    youBot_1   trajectory on the floor (m)     ``TruthWorld`` base pose and ``Odometry``
12    youBot_2   lateral error e_x (px)          ``e_x_px`` in ``approach_object``
13    youBot_2   longitudinal error e_y (px)     ``e_y_px`` in ``approach_object``
14    youBot_2   orientation error e_d (m)       ``e_d_m`` in ``align_place``
15    youBot_2   longitudinal error e_z (m)      ``e_z_m`` in ``approach_place``
16    youBot_2   trajectory on the floor (m)     as Figure 11
====  =========  ==============================  =========================================

Error figures plot over sim time (the message stamps), with a dashed line at every phase
boundary of the robot (``AgentState``) and the figure's phases shaded. A ``ServoError`` carries
the phase *after* the control tick that measured it, so the tick that ends a phase is labelled
with the next one: a sample counts for a phase when its label is that phase or the previous
sample's label was and the phase changed on it.

Keys are those of the recording's root (its ``handover.recording`` metadata).
Episodes: a message belongs to the episode of the latest ``Clock``, ``SimStatus`` or
``TruthWorld`` before it (before any: the first one seen); one whose stamp lies more than
:data:`STALE_S` outside the episode's clock is a straggler of a neighbour and dropped. The
report uses the last episode whose start and end are both in the file (a later episode follows
it, or both robots ended ``done``/``failed``), else the last one with servo errors (the page
says it is partial), or ``--episode N``.

Trajectories are drawn in the robot's initial frame: its ground-truth pose at the first
``TruthWorld`` of the episode (x forward, y to the left). Odometry is in the robot's pose at the
episode start already; it is re-based on its own pose at that first truth message, which at the
episode start moves it by less than one tick, and keeps both lines in one frame when the
recording began later.
"""

from __future__ import annotations

import argparse
import html
import math
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from handover.record import (
    Recorded,
    RecordingError,
    TruncatedRecording,
    read_recording,
    recording_root,
)
from protocol import messages as m
from protocol.keys import ROBOTS, Keys

STALE_S = 1.0
"""Sim seconds a message may lie outside its episode's clock before it counts as a straggler
(the sim sends a tick's sensor data before its clock, one tick ahead)."""
START_TOLERANCE_S = 1.0
"""An episode whose first clock in the file is at most this sim time was recorded from its
start."""
GAP_S = 0.5
"""A line breaks where consecutive samples are further apart than this (sim s)."""
TERMINAL = frozenset({"done", "failed"})
ROBOT_LABEL = {"youbot1": "youBot_1", "youbot2": "youBot_2"}
DPI = 120
FIGSIZE_IN = (7.0, 4.0)


@dataclass(frozen=True)
class FigureSpec:
    """One of the paper's figures and where its data comes from."""

    number: int
    robot: str
    caption: str
    """The paper's caption."""
    slug: str
    error: str | None = None
    """The ``ServoError`` field plotted; None for a trajectory."""
    phases: tuple[str, ...] = ()
    """The robot's phases the error is taken in."""

    @property
    def filename(self) -> str:
        return f"fig{self.number:02d}_{self.robot}_{self.slug}.png"


ERROR_AXIS = {
    "e_d_m": "orientation error e_d (m)",
    "e_x_px": "lateral error e_x (px)",
    "e_y_px": "longitudinal error e_y (px)",
    "e_z_m": "longitudinal error e_z (m)",
}
_APPROACH1 = ("approach_far", "look_down", "approach_near")
FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec(7, "youbot1", "Orientation error for youBot_1.", "e_d", "e_d_m", ("align_wall",)),
    FigureSpec(8, "youbot1", "Lateral error for youBot_1.", "e_x", "e_x_px", _APPROACH1),
    FigureSpec(9, "youbot1", "Longitudinal error for youBot_1.", "e_y", "e_y_px", _APPROACH1),
    FigureSpec(10, "youbot1", "Orientation error for youBot_1 when searching for youBot_2.",
               "e_d_partner", "e_d_m", ("align_partner",)),
    FigureSpec(11, "youbot1", "Trajectory of youBot_1 on the Cartesian plane.", "trajectory"),
    FigureSpec(12, "youbot2", "Lateral error for youBot_2.", "e_x", "e_x_px",
               ("approach_object",)),
    FigureSpec(13, "youbot2", "Longitudinal error for youBot_2.", "e_y", "e_y_px",
               ("approach_object",)),
    FigureSpec(14, "youbot2", "Orientation error for youBot_2.", "e_d", "e_d_m",
               ("align_place",)),
    FigureSpec(15, "youbot2", "Longitudinal error for youBot_2.", "e_z", "e_z_m",
               ("approach_place",)),
    FigureSpec(16, "youbot2", "Trajectory of youBot_2 on the Cartesian plane.", "trajectory"),
)


# -- what an episode holds ----------------------------------------------------------------------
@dataclass(frozen=True)
class WordEvent:
    """One handover word as seen on the link."""

    sender: str
    receiver: str
    seq: int
    word: str
    said_s: float
    """Sim time it was first said."""
    transmissions: int
    acked_s: float | None
    """Sender's sim time of the first acknowledgement heard, None if none was recorded."""


@dataclass
class Episode:
    """The messages of one episode the report uses, in the order they were received."""

    number: int
    seed: int | None = None
    clocks: list[m.Clock] = field(default_factory=list)
    status: m.SimStatus | None = None
    """The last status of the episode."""
    truth: list[m.TruthWorld] = field(default_factory=list)
    errors: dict[str, list[m.ServoError]] = field(
        default_factory=lambda: {r: [] for r in ROBOTS})
    states: dict[str, list[m.AgentState]] = field(
        default_factory=lambda: {r: [] for r in ROBOTS})
    odometry: dict[str, list[m.Odometry]] = field(
        default_factory=lambda: {r: [] for r in ROBOTS})
    link: list[tuple[str, str, m.LinkWord]] = field(default_factory=list)
    """(sender, receiver, message) of every word and ack."""
    log_times_ns: list[int] = field(default_factory=list)
    followed: bool = False
    """A later episode follows it in the file."""

    @property
    def sim_span_s(self) -> tuple[float, float] | None:
        """First and last clock (or truth) stamp of the episode, sim s."""
        stamps = [c.stamp for c in self.clocks] or [t.stamp for t in self.truth]
        return (min(stamps), max(stamps)) if stamps else None

    @property
    def has_errors(self) -> bool:
        return any(self.errors[r] for r in ROBOTS)

    @property
    def started_in_file(self) -> bool:
        span = self.sim_span_s
        return span is not None and span[0] <= START_TOLERANCE_S

    @property
    def ended_in_file(self) -> bool:
        return self.followed or all(
            self.states[r] and self.states[r][-1].phase in TERMINAL for r in ROBOTS)

    @property
    def complete(self) -> bool:
        return self.started_in_file and self.ended_in_file

    def words(self) -> list[WordEvent]:
        """Every word said (kind "word"), once, with its transmissions and first ack."""
        said: dict[tuple[str, str, int], list[m.LinkWord]] = {}
        acks: dict[tuple[str, str, int], float] = {}
        for sender, receiver, w in self.link:
            if w.kind == "word":
                said.setdefault((sender, receiver, w.seq), []).append(w)
            else:  # an ack goes back from the receiver to the sender
                acks.setdefault((receiver, sender, w.seq), w.stamp)
        out = [WordEvent(s, r, seq, ws[0].word, min(w.said_s for w in ws), len(ws),
                         acks.get((s, r, seq)))
               for (s, r, seq), ws in said.items()]
        return sorted(out, key=lambda e: e.said_s)


_GLOBAL = (m.Clock, m.SimStatus, m.TruthWorld)


class _Routes:
    """Which robot (or link ends) each key the report reads belongs to, from :class:`Keys`."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        self.errors = {keys.servo_error(r): r for r in ROBOTS}
        self.odometry = {keys.base_odom(r): r for r in ROBOTS}
        self.link = {keys.link(a, b): (a, b) for a in ROBOTS for b in ROBOTS if a != b}
        self.wanted = {keys.clock, keys.status, keys.truth_world, *self.errors, *self.odometry,
                       *self.link, *(keys.agent_state(r) for r in ROBOTS)}


def split_episodes(records: Iterable[tuple[str, int, object]], keys: Keys | None = None
                   ) -> list[Episode]:
    """Group ``(key, log_time_ns, message)`` records (as :func:`read_recording` yields them,
    in file order; keys under the root of ``keys``) into episodes, in the order they appear
    (see the module docstring)."""
    routes = _Routes(keys or Keys())
    episodes: dict[int, Episode] = {}
    order: list[int] = []
    pending: list[tuple[str, int, object]] = []
    current: Episode | None = None

    def add(ep: Episode, key: str, log_ns: int, msg: object) -> None:
        ep.log_times_ns.append(log_ns)
        if isinstance(msg, m.Clock):
            ep.clocks.append(msg)
        elif isinstance(msg, m.SimStatus):
            ep.status = msg
            ep.seed = msg.seed
        elif isinstance(msg, m.TruthWorld):
            ep.truth.append(msg)
        elif isinstance(msg, m.ServoError):
            if (r := routes.errors.get(key)) is not None:
                ep.errors[r].append(msg)
        elif isinstance(msg, m.AgentState):
            ep.states[msg.robot].append(msg)
        elif isinstance(msg, m.Odometry):
            if (r := routes.odometry.get(key)) is not None:
                ep.odometry[r].append(msg)
        elif isinstance(msg, m.LinkWord):
            if (ends := routes.link.get(key)) is not None:
                ep.link.append((*ends, msg))

    for key, log_ns, msg in records:
        if isinstance(msg, _GLOBAL):
            n = msg.episode
            if current is None or n != current.number:
                if current is not None:
                    current.followed = True
                if n not in episodes:
                    episodes[n] = Episode(n)
                    order.append(n)
                current = episodes[n]
                for p in pending:
                    add(current, *p)
                pending.clear()
            add(current, key, log_ns, msg)
        elif current is None:
            pending.append((key, log_ns, msg))
        else:
            add(current, key, log_ns, msg)
    for ep in episodes.values():
        _drop_stragglers(ep)
    return [episodes[n] for n in order]


def _drop_stragglers(ep: Episode) -> None:
    span = ep.sim_span_s
    if span is None:
        return
    lo, hi = span[0] - STALE_S, span[1] + STALE_S

    def keep(msgs: list) -> list:
        return [x for x in msgs if lo <= x.stamp <= hi]

    for r in ROBOTS:
        ep.errors[r] = keep(ep.errors[r])
        ep.states[r] = keep(ep.states[r])
        ep.odometry[r] = keep(ep.odometry[r])
    ep.link = [x for x in ep.link if lo <= x[2].stamp <= hi]


def select_episode(episodes: Sequence[Episode], number: int | None = None
                   ) -> tuple[Episode | None, str]:
    """The episode to report on and a sentence on why; (None, reason) if there is none.

    ``number`` picks one; otherwise the last complete episode with servo errors, else the last
    one with servo errors."""
    if number is not None:
        chosen = [e for e in episodes if e.number == number]
        if not chosen:
            have = ", ".join(str(e.number) for e in episodes) or "none"
            return None, f"episode {number} is not in the recording (episodes: {have})"
        ep = chosen[0]
        return ep, f"episode {number}, as asked" + ("" if ep.complete else " (partial)")
    with_errors = [e for e in episodes if e.has_errors]
    if not with_errors:
        return None, "the recording holds no servo errors (coop/<robot>/servo/error)"
    complete = [e for e in with_errors if e.complete]
    if complete:
        return complete[-1], "the last episode recorded from its start to its end"
    ep = with_errors[-1]
    span = ep.sim_span_s
    why = []
    if not ep.started_in_file:
        why.append(f"the recording begins at sim time {span[0]:.1f} s" if span
                   else "no clock recorded")
    if not ep.ended_in_file:
        why.append(f"it ends at sim time {span[1]:.1f} s, before the episode ended" if span
                   else "the episode's end is not recorded")
    return ep, "partial: " + "; ".join(why) + " (no episode of the file is complete)"


# -- the pure parts of the figures --------------------------------------------------------------
@dataclass(frozen=True)
class PhaseSegment:
    """A stretch of one phase: [start_s, end_s) in sim time."""

    phase: str
    start_s: float
    end_s: float


def phase_segments(states: Sequence[m.AgentState]) -> list[PhaseSegment]:
    """The robot's phases in order from its ``AgentState`` messages: a new segment where the
    phase (or, re-entered, its ``phase_since``) changes. A segment starts at ``phase_since``
    and ends where the next begins (the last, at the last state's stamp)."""
    segs: list[PhaseSegment] = []
    for s in sorted(states, key=lambda s: s.stamp):
        last = segs[-1] if segs else None
        if last is None or s.phase != last.phase or abs(s.phase_since - last.start_s) > 1e-9:
            if last is not None:
                segs[-1] = PhaseSegment(last.phase, last.start_s, s.phase_since)
            segs.append(PhaseSegment(s.phase, s.phase_since, s.stamp))
        else:
            segs[-1] = PhaseSegment(last.phase, last.start_s, s.stamp)
    return segs


def error_samples(errors: Sequence[m.ServoError], error: str, phases: Iterable[str]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, value) of the ``error`` field of ``ServoError`` messages measured in ``phases``,
    by stamp; samples where it was not measured (None) are left out. A sample counts for a
    phase when labelled with it, or when the previous one was and the phase changed on this
    one (the label is the phase after the tick)."""
    want = frozenset(phases)
    t, v = [], []
    prev: str | None = None
    for e in sorted(errors, key=lambda e: e.stamp):
        value = getattr(e, error)
        if value is not None and (e.phase in want or (prev in want and e.phase != prev)):
            t.append(e.stamp)
            v.append(value)
        prev = e.phase
    return np.asarray(t, float), np.asarray(v, float)


def to_initial_frame(poses: Sequence[m.Pose2D], origin: m.Pose2D) -> np.ndarray:
    """``poses`` as (N, 3) rows of x_m, y_m, yaw_rad in the frame of ``origin`` (x along its
    heading, y to its left, yaw relative to it in (-pi, pi])."""
    if not poses:
        return np.zeros((0, 3))
    p = np.array([(q.x_m, q.y_m, q.yaw_rad) for q in poses], float)
    c, s = math.cos(origin.yaw_rad), math.sin(origin.yaw_rad)
    dx, dy = p[:, 0] - origin.x_m, p[:, 1] - origin.y_m
    yaw = np.arctan2(np.sin(p[:, 2] - origin.yaw_rad), np.cos(p[:, 2] - origin.yaw_rad))
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, yaw])


def _break_gaps(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Insert NaN where samples are more than GAP_S apart, so the line breaks there."""
    if len(t) < 2:
        return t, v
    cut = np.flatnonzero(np.diff(t) > GAP_S) + 1
    return np.insert(t, cut, np.nan), np.insert(v, cut, np.nan)


# -- drawing ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FigureOutcome:
    """A figure drawn (``path``) or not (``missing``: why)."""

    spec: FigureSpec
    path: Path | None
    detail: str
    """What it shows (drawn) or why it is not there."""

    @property
    def drawn(self) -> bool:
        return self.path is not None


def _phases_seen(ep: Episode, robot: str) -> str:
    segs = phase_segments(ep.states[robot])
    names = list(dict.fromkeys(s.phase for s in segs))
    return ", ".join(names) if names else "no phase recorded"


def _draw_error(spec: FigureSpec, ep: Episode, out: Path) -> FigureOutcome:
    assert spec.error is not None
    t, v = error_samples(ep.errors[spec.robot], spec.error, spec.phases)
    who = ROBOT_LABEL[spec.robot]
    if len(t) == 0:
        span = ep.sim_span_s
        covered = f"sim {span[0]:.1f}-{span[1]:.1f} s" if span else "no clock"
        return FigureOutcome(spec, None, (
            f"no {spec.error} measured in {', '.join(spec.phases)} in episode {ep.number} "
            f"({covered}); {who}'s phases in the recording: {_phases_seen(ep, spec.robot)}"))
    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI)
    ax = fig.add_subplot()
    margin = max(0.5, 0.05 * (t[-1] - t[0]))
    lo, hi = t[0] - margin, t[-1] + margin
    segs = phase_segments(ep.states[spec.robot])
    for seg in segs:
        if seg.phase in spec.phases and seg.end_s >= lo and seg.start_s <= hi:
            ax.axvspan(max(seg.start_s, lo), min(seg.end_s, hi), color="tab:blue", alpha=0.07,
                       lw=0)
    for seg in segs[1:]:  # a boundary where each later phase begins, named by it
        if lo <= seg.start_s <= hi:
            ax.axvline(seg.start_s, color="0.45", ls="--", lw=0.8)
            ax.text(seg.start_s, 1.0, f" {seg.phase}", rotation=90, va="top", ha="right",
                    fontsize=7, color="0.3", transform=ax.get_xaxis_transform())
    ax.axhline(0.0, color="0.2", lw=0.6)
    tg, vg = _break_gaps(t, v)
    ax.plot(tg, vg, "-", color="tab:blue", lw=1.2, marker=".", ms=2.5)
    ax.set_xlim(lo, hi)
    ax.set_xlabel("sim time (s)")
    ax.set_ylabel(ERROR_AXIS[spec.error])
    ax.set_title(f"Fig. {spec.number}. {spec.caption}", fontsize=10)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = out / spec.filename
    fig.savefig(path)
    return FigureOutcome(spec, path, (
        f"{spec.error} of {who} in {', '.join(spec.phases)}: {len(t)} samples, sim "
        f"{t[0]:.1f}-{t[-1]:.1f} s, from {v[0]:+.3g} to {v[-1]:+.3g} "
        f"(largest |{spec.error}| {np.max(np.abs(v)):.3g})"))


def trajectory(ep: Episode, robot: str) -> tuple[np.ndarray, np.ndarray, float] | None:
    """(truth, odometry) as (N, 3) x_m, y_m, yaw_rad in the robot's initial frame, and the
    sim time of that frame; None without ground truth."""
    truth = [t for t in ep.truth if robot in t.robots]
    if not truth:
        return None
    origin = truth[0].robots[robot].base
    t0 = truth[0].stamp
    xy_truth = to_initial_frame([t.robots[robot].base for t in truth], origin)
    odom = sorted(ep.odometry[robot], key=lambda o: o.stamp)
    if odom:
        base = min(odom, key=lambda o: abs(o.stamp - t0)).pose
        xy_odom = to_initial_frame([o.pose for o in odom], base)
    else:
        xy_odom = np.zeros((0, 3))
    return xy_truth, xy_odom, t0


def _draw_trajectory(spec: FigureSpec, ep: Episode, out: Path) -> FigureOutcome:
    traj = trajectory(ep, spec.robot)
    who = ROBOT_LABEL[spec.robot]
    if traj is None:
        return FigureOutcome(spec, None,
                             f"no ground truth (coop/sim/truth/world) in episode {ep.number}")
    truth, odom, t0 = traj
    fig = Figure(figsize=(6.0, 5.5), dpi=DPI)
    ax = fig.add_subplot()
    ax.plot(truth[:, 0], truth[:, 1], "-", color="tab:blue", lw=1.6, label="ground truth")
    if len(odom):
        ax.plot(odom[:, 0], odom[:, 1], "--", color="tab:orange", lw=1.2,
                label="wheel odometry")
    ax.plot([0.0], [0.0], "o", color="k", ms=5, label="start")
    ax.plot(truth[-1, 0], truth[-1, 1], "s", color="tab:blue", ms=5, label="end")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m), the robot's heading at the start")
    ax.set_ylabel("y (m), to its left")
    ax.set_title(f"Fig. {spec.number}. {spec.caption}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    path = out / spec.filename
    fig.savefig(path)
    travel = float(np.sum(np.hypot(np.diff(truth[:, 0]), np.diff(truth[:, 1]))))
    end = truth[-1]
    if len(odom):
        gap_mm = 1000.0 * math.hypot(*(odom[-1, :2] - end[:2]))
        odo = f"; odometry ends {gap_mm:.1f} mm from the truth ({len(odom)} poses)"
    else:
        odo = "; no odometry recorded"
    return FigureOutcome(spec, path, (
        f"{who}'s base from ground truth ({len(truth)} poses from sim {t0:.1f} s, the initial "
        f"frame) and odometry: {travel:.2f} m travelled, ending at x {end[0]:+.2f} m, "
        f"y {end[1]:+.2f} m, heading {math.degrees(end[2]):+.0f} deg{odo}"))


def draw_figures(ep: Episode, out: Path) -> list[FigureOutcome]:
    """Draw every figure that ``ep`` has data for into ``out``; one outcome per figure."""
    outcomes = []
    for spec in FIGURES:
        stale = out / spec.filename
        if stale.exists():
            stale.unlink()  # an earlier report's figure must not pass for this one's
        draw = _draw_error if spec.error is not None else _draw_trajectory
        outcomes.append(draw(spec, ep, out))
    return outcomes


# -- the page -----------------------------------------------------------------------------------
def _e(text: object) -> str:
    return html.escape(str(text))


def _sim_s(t_s: float | None, none: str) -> str:
    return none if t_s is None else f"{t_s:.2f} s"


def index_html(ep: Episode, why: str, outcomes: Sequence[FigureOutcome], *, source: Path,
               episodes: Sequence[Episode]) -> str:
    """The report's page: facts, words, phases, figures, and the figures not drawn."""
    span = ep.sim_span_s
    facts = [("recording", source.name), ("episode", f"{ep.number} ({why})"),
             ("seed", ep.seed if ep.seed is not None else "not recorded")]
    if span:
        facts += [("sim time", f"{span[0]:.2f} s to {span[1]:.2f} s "
                               f"({span[1] - span[0]:.1f} s of sim time)")]
    if ep.log_times_ns:
        wall = (max(ep.log_times_ns) - min(ep.log_times_ns)) / 1e9
        facts += [("wall time", f"{wall:.1f} s")]
        if span and wall > 0:
            facts += [("real-time factor", f"{(span[1] - span[0]) / wall:.2f}")]
    if ep.status is not None:
        s = ep.status
        facts += [("sim", f"{s.mode}, renderer {s.renderer}, physics {s.physics_hz:g} Hz, "
                          f"cameras {s.camera_width_px} x {s.camera_height_px} at "
                          f"{s.camera_hz:g} Hz")]
    if len(episodes) > 1:
        facts += [("episodes in the file", ", ".join(
            f"{e.number}{'' if e.complete else ' (partial)'}" for e in episodes))]
    rows = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in facts)

    words = ep.words()
    if words:
        wrows = "".join(
            f"<tr><td>{_e(w.word)}</td><td>{_e(w.sender)} &rarr; {_e(w.receiver)}</td>"
            f"<td>{w.said_s:.2f} s</td><td>{w.transmissions}</td>"
            f"<td>{_sim_s(w.acked_s, 'not recorded')}</td></tr>"
            for w in words)
        words_html = ("<table><tr><th>word</th><th>from &rarr; to</th><th>said at</th>"
                      "<th>transmissions</th><th>acknowledged at</th></tr>" + wrows + "</table>")
    else:
        words_html = "<p>No word was said on the link in this episode's recording.</p>"

    phase_html = ""
    for r in ROBOTS:
        segs = phase_segments(ep.states[r])
        items = ", ".join(f"{_e(s.phase)} ({s.start_s:.1f} s)" for s in segs) or "none recorded"
        phase_html += f"<p><b>{ROBOT_LABEL[r]}</b>: {items}</p>"

    figs = "".join(
        f'<figure><img src="{_e(o.path.name)}" alt="Figure {o.spec.number}">'
        f"<figcaption><b>Fig. {o.spec.number}.</b> {_e(o.spec.caption)} "
        f"<span class=d>{_e(o.detail)}</span></figcaption></figure>"
        for o in outcomes if o.path is not None)
    missing = [o for o in outcomes if o.path is None]
    missing_html = ("<h2>Not drawn</h2><ul>" + "".join(
        f"<li><b>Fig. {o.spec.number}</b> ({_e(o.spec.caption)}): no data: {_e(o.detail)}</li>"
        for o in missing) + "</ul>") if missing else "<p>Every figure was drawn.</p>"
    drawn = ", ".join(str(o.spec.number) for o in outcomes if o.path is not None) or "none"
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<title>Handover report: {_e(source.name)}, episode {ep.number}</title>
<style>
body {{ font-family: sans-serif; max-width: 60em; margin: 2em auto; color: #222; }}
th {{ text-align: left; padding-right: 1em; vertical-align: top; }}
td {{ padding-right: 1em; }}
figure {{ margin: 1.5em 0; }} img {{ max-width: 100%; border: 1px solid #ddd; }}
.d {{ color: #555; font-size: 90%; }}
</style></head><body>
<h1>Handover report: episode {ep.number}, seed {_e(ep.seed)}</h1>
<p>The paper's Figures 7-16 (Mirelez-Delgado et al.) from <code>{_e(source.name)}</code>;
drawn: {drawn}.</p>
<table>{rows}</table>
<h2>Words on the link</h2>{words_html}
<h2>Phases (sim time entered)</h2>{phase_html}
<h2>Figures</h2>{figs}
{missing_html}
</body></html>
"""


# -- the command --------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReportConfig:
    """What ``handover report`` does, built once from the command line."""

    recording: Path
    """The MCAP file of ``handover record``."""
    out_dir: Path
    """Where the PNG files and index.html go (created if missing)."""
    episode: int | None = None
    """The episode to draw; None: the last complete one (see the module docstring)."""


@dataclass(frozen=True)
class Report:
    """What :func:`build_report` wrote."""

    episode: Episode
    why: str
    figures: list[FigureOutcome]
    index: Path


class NoServoErrors(RecordingError):
    """The recording holds no servo errors to draw (or not the episode asked for)."""


def build_report(config: ReportConfig) -> Report:
    """Read the recording, pick the episode and write the figures and index.html.

    Raises :class:`~handover.record.RecordingError` for an unreadable file and
    :class:`NoServoErrors` when there is nothing to draw."""
    routes = _Routes(Keys(recording_root(config.recording)))
    records: list[Recorded] = []
    cut_off = None
    try:
        records.extend(read_recording(config.recording, include_raw=False,
                                      wanted=routes.wanted.__contains__))
    except TruncatedRecording as exc:
        if exc.messages == 0:
            raise
        cut_off = str(exc)  # a recorder that was killed: report what it wrote
    episodes = split_episodes(records, routes.keys)
    ep, why = select_episode(episodes, config.episode)
    if cut_off is not None:
        why += f"; {cut_off}"
    if ep is None or not ep.has_errors:
        raise NoServoErrors(why if ep is None else
                            f"episode {ep.number} holds no servo errors")
    config.out_dir.mkdir(parents=True, exist_ok=True)
    outcomes = draw_figures(ep, config.out_dir)
    index = config.out_dir / "index.html"
    index.write_text(index_html(ep, why, outcomes, source=config.recording,
                                episodes=episodes))
    return Report(ep, why, outcomes, index)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE.mcap", help="a recording of `handover record`")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="directory for the PNG files and index.html (default: FILE_report/ "
                        "next to FILE)")
    p.add_argument("--episode", type=int, default=None, metavar="N",
                   help="the episode to draw (default: the last complete one)")


def run(args: argparse.Namespace) -> int:
    src = Path(args.file)
    out = Path(args.out) if args.out else src.with_name(src.stem + "_report")
    if out.exists() and not out.is_dir():
        print(f"handover report: --out {out} is not a directory", file=sys.stderr)
        return 2
    try:
        report = build_report(ReportConfig(src, out, args.episode))
    except NoServoErrors as exc:
        print(f"handover report: {src}: nothing to draw: {exc}", file=sys.stderr)
        return 1
    except RecordingError as exc:
        print(f"handover report: {exc}", file=sys.stderr)
        return 2
    drawn = [o for o in report.figures if o.drawn]
    print(f"episode {report.episode.number} (seed {report.episode.seed}; {report.why}): "
          f"{len(drawn)} of {len(report.figures)} figures in {report.index}")
    for o in report.figures:
        print(f"  Fig. {o.spec.number:>2}: {o.path.name if o.path else 'not drawn'}: {o.detail}")
    return 0


__all__ = ["FIGURES", "FigureSpec", "FigureOutcome", "Episode", "WordEvent", "PhaseSegment",
           "split_episodes", "select_episode", "phase_segments", "error_samples",
           "to_initial_frame", "trajectory", "draw_figures", "index_html", "ReportConfig",
           "Report", "NoServoErrors", "build_report", "add_arguments", "run"]
