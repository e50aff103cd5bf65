"""What the dashboard's panels say, built from a :class:`DashboardState` (pure: strings and
numpy arrays, no viser): the connection banner, the episode summary, each robot's phases, the
protocol timeline, the health table and the plots' data."""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass

import numpy as np

from .state import DashboardState

CHANNELS = {
    "e_d_m": ("e_d", "m", "orientation error e_d (Figures 7, 10, 14)"),
    "e_x_px": ("e_x", "px", "lateral error e_x (Figures 8, 12)"),
    "e_y_px": ("e_y", "px", "longitudinal error e_y (Figures 9, 13)"),
    "e_z_m": ("e_z", "m", "longitudinal error e_z (Figure 15)"),
}
"""Per error channel: short name, unit, what the paper calls it."""


@dataclass(frozen=True)
class Connection:
    """How the dashboard stands with the system (wall-clock facts the server measured)."""

    router: str
    """The endpoint(s) it connects to, for the messages."""
    connected: bool
    attempts: int = 0
    """Connection attempts so far (while not connected)."""
    sim_silent_s: float | None = None
    """Wall seconds since the sim's last clock or status; None before any."""
    stale_after_s: float = 3.0


def banner(c: Connection) -> str:
    """One line on top of the page: is there a system to show?"""
    if not c.connected:
        return (f"**No system running**: no Zenoh router answers at `{c.router}` "
                f"({c.attempts} tries; a router with access control also turns away unknown "
                "credentials). Waiting for one; start it with `handover up`.")
    if c.sim_silent_s is None:
        return (f"**No system running**: connected to `{c.router}`, but no simulation publishes "
                "(no `sim/clock` yet). Waiting for `handover sim`.")
    if c.sim_silent_s > c.stale_after_s:
        return (f"**The simulation is silent**: its last message came {c.sim_silent_s:.0f} s "
                "ago (paused in lockstep, stopped, or gone). Waiting.")
    return f"Live: connected to `{c.router}`."


def summary(s: DashboardState) -> str:
    """Episode, seed, sim time, mode, real-time factor, renderer, outcome."""
    st = s.status
    t = "-" if s.sim_time_s is None else f"{s.sim_time_s:.1f} s"
    lines = [f"**Episode** {s.episode if s.episode is not None else '-'} · **seed** "
             f"{s.seed if s.seed is not None else '-'} · **sim time** {t}"]
    if st is not None:
        paused = " · **paused**" if st.paused else ""
        lines.append(f"{st.mode} · RTF {st.real_time_factor:.2f} · {st.renderer} renderer · "
                     f"camera {st.camera_width_px}×{st.camera_height_px} @ {st.camera_hz:g} Hz"
                     f"{paused}")
        bad = sum(c.count for c in st.invalid_messages)
        if bad:
            lines.append(f"sim refused {bad} invalid messages")
    lines.append(f"**Outcome**: {s.outcome()}")
    return "  \n".join(lines)


def robot_phases(s: DashboardState, robot: str) -> str:
    """The robot's current phase (with its start) and every phase so far with its start time."""
    view = s.robots[robot]
    if not view.phases:
        return f"**{robot}**: no phase yet"
    phase, since = view.phases[-1]
    head = f"**{robot}**: `{phase}` since {since:.1f} s"
    if view.failure:
        head += f"  \n**failed**: {view.failure}"
    trail = " → ".join(f"{p} {t:.1f}" for p, t in view.phases[-12:])
    more = "… → " if len(view.phases) > 12 else ""
    return f"{head}  \n<small>{more}{trail}</small>"


def timeline(s: DashboardState) -> str:
    """The words in order, each with who said it, when, its resends and its acknowledgement;
    then the last link events."""
    words = s.words()
    if not words:
        return "No word said yet (youBot_1 says **view**, youBot_2 **grasped**, youBot_1 **left**)."
    rows = ["| word | from → to | said (s) | resent | acked (s) |", "|---|---|---|---|---|"]
    for w in words:
        resent = sum(1 for e in s.timeline
                     if e.kind == "resent" and e.sender == w.sender and e.seq == w.seq)
        ack = s.acked(w.sender, w.seq)
        rows.append(f"| **{w.word}** | {w.sender} → {w.receiver} | {w.t_s:.2f} | {resent} | "
                    f"{'—' if ack is None else f'{ack:.2f}'} |")
    return "\n".join(rows)


def health(s: DashboardState, expected: list[str]) -> str:
    """Every expected process (and any other seen) with its liveliness and how often it came
    back after it was gone (restarts)."""
    alive = dict(s.processes())
    names = list(expected) + sorted(set(alive) - set(expected))
    rows = ["| process | alive | restarts |", "|---|---|---|"]
    for n in names:
        state = alive.get(n)
        mark = "🟢 alive" if state else ("🔴 **gone**" if state is False else "⚪ not seen")
        back = s.returns.get(n, 0)
        rows.append(f"| {n} | {mark} | {f'**{back}**' if back else 0} |")
    return "\n".join(rows)


def plot_data(s: DashboardState, robot: str, channel: str, max_points: int = 1500
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sim time s, the channel's values, phase number) of the samples where the channel was
    measured, thinned evenly to at most ``max_points``. The phase number (1 = the first phase
    seen) steps at every phase boundary; the plot draws it on its own axis. Both are drawn as
    dots, so a stretch where the channel was not measured is a gap (uPlot takes no NaN)."""
    view = s.robots[robot]
    t = np.fromiter(view.t_s, float, len(view.t_s))
    v = np.fromiter(view.series[channel], float, len(view.series[channel]))
    keep = ~np.isnan(v)
    t, v = t[keep], v[keep]
    if len(t) > max_points:
        idx = np.linspace(0, len(t) - 1, max_points).round().astype(int)
        t, v = t[idx], v[idx]
    starts = [since for _, since in view.phases]
    phase = np.array([max(1, bisect_right(starts, x)) for x in t], float)
    return t, v, phase


def phase_legend(s: DashboardState, robot: str) -> str:
    """Phase numbers of the plots' phase axis: "1 align_wall 0.0 s · 2 ..."."""
    view = s.robots[robot]
    return " · ".join(f"{i} {p} {t:.1f} s" for i, (p, t) in enumerate(view.phases, 1)) or \
        "no phase yet"


__all__ = ["CHANNELS", "Connection", "banner", "summary", "robot_phases", "timeline", "health",
           "plot_data", "phase_legend"]
