"""Faults an eval injects, reproducibly: ``handover eval --fault SPEC`` (repeatable).

- ``kill:ROBOT/SERVICE@T``: SIGKILL of that robot service (e.g. ``youbot1/servo``) at sim
  time T s; the eval's supervisor restarts it, as ``handover up`` does.
- ``stop:ROBOT/SERVICE@T+D``: SIGSTOP at sim time T, SIGCONT D seconds of *wall* time later.
  In lockstep the sim waits for the stopped process (a servo or an arm acks every tick; a
  perception's results are what its servo waits for), so no sim time passes meanwhile.
- ``drop-link@T+D``: every message on the link between the robots that arrives from sim time T
  to T + D is lost (both servos take it as ``--link-outage T+D``).
- ``cut:ROBOT@T+D`` (with ``--topology per-robot``): ROBOT's router is cut off the site router
  at sim time T for D seconds of *wall* time (its relay drops every connection and refuses new
  ones, as a network cable pulled; ``handover up --cut-uplink`` does the same on a signal).
  Everything between the robot's services and the sim or the other robot waits meanwhile; in
  lockstep the sim waits for the robot's acks, so no sim time passes either.

A kill, a stop or a cut happens with the world paused at the first tick at or after T, once every
responder has acknowledged that tick (``SimControl(command="resume", pause_at_tick=N)``): so
the same seed with the same faults gives the same episode. Pure parsing here; the eval does
the I/O (:mod:`.evaluate`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from protocol.keys import ROBOTS

SERVICES = ("perception", "servo", "arm")
"""The robot services a fault may hit (the sim's death ends an episode: not a fault)."""

_PATTERN = re.compile(
    r"(?P<kind>kill|stop):(?P<robot>[a-z0-9]+)/(?P<service>[a-z]+)@(?P<at>[^+]+)"
    r"(?:\+(?P<d>.+))?|(?P<link>drop-link)@(?P<lat>[^+]+)\+(?P<ld>.+)"
    r"|cut:(?P<crobot>[a-z0-9]+)@(?P<cat>[^+]+)(?:\+(?P<cd>.+))?")


@dataclass(frozen=True)
class Fault:
    """One fault: what, on which process (``robot/service``; None for the link), when."""

    kind: str
    """"kill", "stop", "drop-link" or "cut"."""
    target: str | None
    """``robot/service`` (kill, stop), the robot (cut), None (drop-link)."""
    at_s: float
    """Sim time it starts, s."""
    duration_s: float = 0.0
    """stop: wall seconds the process stays stopped; drop-link: sim seconds of the outage;
    cut: wall seconds the robot's router is cut off."""

    @property
    def process(self) -> str | None:
        """The process-table name of the target (``servo-youbot1``), None for the link and a
        cut (a router, not a process)."""
        if self.target is None or self.kind == "cut":
            return None
        robot, service = self.target.split("/")
        return f"{service}-{robot}"

    def __str__(self) -> str:
        if self.kind == "kill":
            return f"kill:{self.target}@{self.at_s:g}"
        if self.kind == "stop":
            return f"stop:{self.target}@{self.at_s:g}+{self.duration_s:g}"
        if self.kind == "cut":
            return f"cut:{self.target}@{self.at_s:g}+{self.duration_s:g}"
        return f"drop-link@{self.at_s:g}+{self.duration_s:g}"


def _seconds(text: str, what: str, spec: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"--fault {spec!r}: {what} must be a number of seconds >= 0, "
                         f"got {text!r}")
    return value


def parse_fault(spec: str) -> Fault:
    """``kill:youbot1/servo@40``, ``stop:youbot2/arm@60+5``, ``drop-link@50+5`` or
    ``cut:youbot1@45+5`` -> Fault; ValueError naming what is wrong otherwise."""
    m_ = _PATTERN.fullmatch(spec.strip())
    if m_ is None:
        raise ValueError(f"--fault {spec!r}: expected kill:ROBOT/SERVICE@T, "
                         "stop:ROBOT/SERVICE@T+D, drop-link@T+D or cut:ROBOT@T+D (T, D in s)")
    if m_.group("crobot"):
        robot = m_.group("crobot")
        if robot not in ROBOTS:
            raise ValueError(f"--fault {spec!r}: robot must be one of {', '.join(ROBOTS)}, "
                             f"got {robot!r}")
        if m_.group("cd") is None:
            raise ValueError(f"--fault {spec!r}: a cut needs its duration: cut:{robot}@T+D")
        duration = _seconds(m_.group("cd"), "D", spec)
        if duration <= 0.0:
            raise ValueError(f"--fault {spec!r}: the cut's D must be > 0 s")
        return Fault("cut", robot, _seconds(m_.group("cat"), "T", spec), duration)
    if m_.group("link"):
        duration = _seconds(m_.group("ld"), "the outage D", spec)
        if duration <= 0.0:
            raise ValueError(f"--fault {spec!r}: the outage D must be > 0 s")
        return Fault("drop-link", None, _seconds(m_.group("lat"), "T", spec), duration)
    kind, robot, service = m_.group("kind"), m_.group("robot"), m_.group("service")
    if robot not in ROBOTS:
        raise ValueError(f"--fault {spec!r}: robot must be one of {', '.join(ROBOTS)}, "
                         f"got {robot!r}")
    if service not in SERVICES:
        raise ValueError(f"--fault {spec!r}: service must be one of {', '.join(SERVICES)}, "
                         f"got {service!r}")
    at = _seconds(m_.group("at"), "T", spec)
    if kind == "kill":
        if m_.group("d") is not None:
            raise ValueError(f"--fault {spec!r}: a kill takes no duration (kill:{robot}/"
                             f"{service}@T)")
        return Fault("kill", f"{robot}/{service}", at)
    if m_.group("d") is None:
        raise ValueError(f"--fault {spec!r}: a stop needs its duration: stop:{robot}/"
                         f"{service}@T+D")
    duration = _seconds(m_.group("d"), "D", spec)
    if duration <= 0.0:
        raise ValueError(f"--fault {spec!r}: the stop's D must be > 0 s")
    return Fault("stop", f"{robot}/{service}", at, duration)


def link_outage_args(faults: tuple[Fault, ...] | list[Fault]) -> tuple[str, ...]:
    """``--link-outage T+D`` for each drop-link fault (what both servos take)."""
    out: list[str] = []
    for f in faults:
        if f.kind == "drop-link":
            out += ["--link-outage", f"{f.at_s!r}+{f.duration_s!r}"]
    return tuple(out)


def process_faults(faults: tuple[Fault, ...] | list[Fault]) -> list[Fault]:
    """The kills, stops and cuts (what the eval does with the sim paused), in the order they
    happen (by sim time)."""
    return sorted((f for f in faults if f.kind != "drop-link"), key=lambda f: f.at_s)


__all__ = ["SERVICES", "Fault", "link_outage_args", "parse_fault", "process_faults"]
