"""What the dashboard shows, kept from the messages it is fed (pure: no Zenoh, no viser).

:class:`DashboardState` takes the sim's clock and status, each robot's phase and servo errors,
the words and acks on the link, and the processes' liveliness, and keeps, per episode:

- each robot's phases with the sim time each began (the plots' phase boundaries);
- each robot's error series over sim time, as the paper plots them: the orientation error
  e_d (m; Figures 7, 10, 14), the lateral error e_x (px; Figures 8, 12) and the longitudinal
  error, e_y (px; Figures 9, 13) or e_z (m, from a QR code's depth; Figure 15);
- the protocol timeline: every word said, resent and acknowledged, with its sim times;
- the outcome (a robot's failure, or both done);
- which processes are alive;
- the latest ground truth, and each robot's path on the floor from it (Figures 11 and 16);
- each robot's latest perception results and servo error (drawn on its camera image);
- each robot's latest behaviour tree, every node's status (``AgentTree``).

A new episode (the clock's episode counter moves on) starts everything but liveliness afresh;
the first episode number seen is adopted without clearing what came before it. Messages
without an episode number (phases, errors, words) that overtake the clock of a new episode are
lost with the old one, but the servo republishes its phase and errors every tick.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from protocol import messages as m

ROBOTS = ("youbot1", "youbot2")
SERIES = ("e_d_m", "e_x_px", "e_y_px", "e_z_m")
"""The error channels kept per robot (``ServoError`` fields)."""


@dataclass(frozen=True)
class LinkEvent:
    """One message on the link as the dashboard saw it go by."""

    t_s: float
    """Sim time of this transmission (the sender's stamp)."""
    sender: str
    receiver: str
    kind: str
    """"said" (first transmission), "resent" (a later one of the same word) or "ack"."""
    word: str
    seq: int
    said_s: float
    """When the word was first said."""


@dataclass
class RobotView:
    """One robot's part of the dashboard."""

    phases: list[tuple[str, float]] = field(default_factory=list)
    """(phase, sim time it began), in order."""
    failure: str | None = None
    path_m: list[tuple[float, float]] = field(default_factory=list)
    """The base's positions on the floor (world frame, ground truth), one every
    ``path_step_m`` of travel."""
    obj: m.PerceptionObject | None = None
    markers: m.PerceptionMarkers | None = None
    error: m.ServoError | None = None
    """The latest perception results and servo error."""
    tree: m.AgentTree | None = None
    """The latest behaviour tree."""
    t_s: deque[float] = field(default_factory=deque)
    series: dict[str, deque[float]] = field(
        default_factory=lambda: {k: deque() for k in SERIES})
    """Each error channel at the times ``t_s``; NaN where it was not measured."""

    @property
    def phase(self) -> str | None:
        return self.phases[-1][0] if self.phases else None


class DashboardState:
    """The dashboard's model of the running system, fed message by message.

    ``max_points`` bounds each robot's error series and path (the oldest points go first);
    a path gains a point every ``path_step_m`` of travel.
    """

    def __init__(self, max_points: int = 20_000, path_step_m: float = 0.02) -> None:
        if max_points < 2:
            raise ValueError(f"max_points must be at least 2, got {max_points}")
        if not (math.isfinite(path_step_m) and path_step_m > 0.0):
            raise ValueError(f"path_step_m must be > 0, got {path_step_m}")
        self.max_points = max_points
        self.path_step_m = path_step_m
        self.truth: m.TruthWorld | None = None
        self.status: m.SimStatus | None = None
        self.sim_time_s: float | None = None
        self.episode: int | None = None
        self.seed: int | None = None
        self.alive: dict[str, bool] = {}
        self.returns: dict[str, int] = {}
        """Per process, how often its liveliness came back after it was gone: a restart
        (by ``handover up``'s supervisor, compose's restart policy or a person)."""
        self._new_episode(None)

    def _new_episode(self, episode: int | None) -> None:
        self.episode = episode
        self.seed = None  # the sim's status says it (the clock does not)
        self.truth = None
        self.robots = {r: RobotView() for r in ROBOTS}
        self.timeline: list[LinkEvent] = []
        self._said: set[tuple[str, int]] = set()

    def _episode(self, episode: int) -> None:
        if self.episode is None:
            # The first episode number seen (a dashboard started, or joining, mid-episode):
            # what came before it (from keys without an episode number, on other subscriber
            # threads) belongs to this episode.
            self.episode = episode
        elif episode != self.episode:
            self._new_episode(episode)

    # -- inputs ---------------------------------------------------------------------------
    def on_clock(self, clock: m.Clock) -> None:
        self._episode(clock.episode)
        self.sim_time_s = clock.stamp

    def on_status(self, status: m.SimStatus) -> None:
        self._episode(status.episode)
        self.status = status
        self.seed = status.seed
        for a in status.agents:  # a late joiner learns the phases from the status too
            view = self.robots[a.robot]
            if view.phase != a.phase:
                view.phases.append((a.phase, self.sim_time_s or status.stamp))
            view.failure = a.failure

    def on_agent(self, state: m.AgentState) -> None:
        view = self.robots[state.robot]
        if view.phase != state.phase:
            view.phases.append((state.phase, state.phase_since))
        view.failure = state.failure

    def on_tree(self, tree: m.AgentTree) -> None:
        view = self.robots[tree.robot]
        if view.tree is not None and tree.stamp < view.tree.stamp:
            return  # overtaken by a later one: the latest stays
        view.tree = tree

    def on_error(self, robot: str, err: m.ServoError) -> None:
        view = self.robots[robot]
        view.error = err
        if view.t_s and err.stamp < view.t_s[-1]:
            return  # an old sample (a repeated tick): the series stays in time order
        view.t_s.append(err.stamp)
        for k in SERIES:
            v = getattr(err, k)
            view.series[k].append(math.nan if v is None else float(v))
        if len(view.t_s) > self.max_points:
            view.t_s.popleft()
            for k in SERIES:
                view.series[k].popleft()

    def on_truth(self, truth: m.TruthWorld) -> None:
        self._episode(truth.episode)
        self.truth = truth
        for r, t in truth.robots.items():
            path = self.robots[r].path_m
            xy = (t.base.x_m, t.base.y_m)
            if not path or math.dist(path[-1], xy) >= self.path_step_m:
                path.append(xy)
                if len(path) > self.max_points:
                    del path[0]

    def on_object(self, robot: str, msg: m.PerceptionObject) -> None:
        self.robots[robot].obj = msg

    def on_markers(self, robot: str, msg: m.PerceptionMarkers) -> None:
        self.robots[robot].markers = msg

    def on_link(self, sender: str, receiver: str, msg: m.LinkWord) -> None:
        if msg.kind == "ack":
            kind = "ack"
        else:
            key = (sender, msg.seq)
            kind = "resent" if key in self._said else "said"
            self._said.add(key)
        self.timeline.append(LinkEvent(msg.stamp, sender, receiver, kind, msg.word, msg.seq,
                                       msg.said_s))

    def on_liveliness(self, process: str, alive: bool) -> None:
        if alive and self.alive.get(process) is False:
            self.returns[process] = self.returns.get(process, 0) + 1
        self.alive[process] = alive

    # -- views ----------------------------------------------------------------------------
    def words(self) -> list[LinkEvent]:
        """The words as first said, in order (resends and acks left out)."""
        return [e for e in self.timeline if e.kind == "said"]

    def acked(self, sender: str, seq: int) -> float | None:
        """Sim time of the first ack of ``sender``'s word ``seq``, None before one."""
        return next((e.t_s for e in self.timeline
                     if e.kind == "ack" and e.receiver == sender and e.seq == seq), None)

    def outcome(self) -> str:
        """"running", "failed: <robot> <phase>: <reason>" or "done" (both robots done)."""
        for r, view in self.robots.items():
            if view.failure:
                return f"failed: {r} {view.failure}"
        if all(v.phase == "done" for v in self.robots.values()):
            return "done"
        return "running"

    def longitudinal(self, robot: str) -> tuple[str, list[float]]:
        """The longitudinal error as the paper plots it for this robot: e_z (m) where a QR
        code's depth gave one, else e_y (px). Returns (channel name, values)."""
        view = self.robots[robot]
        ez = list(view.series["e_z_m"])
        if any(not math.isnan(v) for v in ez):
            return "e_z_m", ez
        return "e_y_px", list(view.series["e_y_px"])

    def phase_boundaries(self, robot: str) -> list[tuple[float, str]]:
        """(sim time, phase entered) of every phase change of ``robot``."""
        return [(t, p) for p, t in self.robots[robot].phases]

    def processes(self) -> list[tuple[str, bool]]:
        """Every process seen, with whether it is alive now, sorted by name."""
        return sorted(self.alive.items())


__all__ = ["DashboardState", "LinkEvent", "RobotView", "ROBOTS", "SERIES"]
