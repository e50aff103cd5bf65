"""``handover health``: is the process of this container up? (the image's ``HEALTHCHECK``)

Every process declares a liveliness token ``<root>/alive/<robot or role>/<service>`` once it
has joined the Zenoh network and built its service, and the router drops it when the process's
session ends. ``handover health`` finds the ``handover`` process it speaks for (the container's
main process, read from ``/proc``; or ``--alive WHO/SERVICE``), opens a short session with the
Zenoh settings of the environment (in compose: the process's own router and identity), and asks
the router for that token. Exit 0 when the router holds it; 1 (and why, on stderr) when it does
not, when no router answers, or when there is no ``handover`` process to speak for.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from protocol.keys import ROBOTS, Keys
from protocol.session import RouterUnreachable, add_zenoh_args, open_session, settings_from_args

from .processes import PROCESS_TABLE

ROUTER_TOKEN = ("router", "router")
"""What ``handover router`` (and ``handover up``'s embedded router) declares; a robot's router
(``handover router --robot ROBOT``) declares ``(ROBOT, "router")``."""


def token_of(argv: Sequence[str]) -> tuple[str, str] | None:
    """``(robot or role, service)`` of the liveliness token a ``handover`` command line
    declares (``argv`` as in ``/proc/PID/cmdline``, interpreter included), or None when it is
    no process of the table nor a router."""
    argv = list(argv)
    start = None
    for i, arg in enumerate(argv):
        if os.path.basename(arg) == "handover" or (arg == "-m" and argv[i + 1:i + 2] == [
                "handover"]):
            start = i + (2 if arg == "-m" else 1)
            break
    if start is None:
        return None
    rest = argv[start:]
    command = next((a for a in rest if not a.startswith("-")), None)
    robot = None
    for i, arg in enumerate(rest):
        if arg == "--robot" and i + 1 < len(rest):
            robot = rest[i + 1]
        elif arg.startswith("--robot="):
            robot = arg.partition("=")[2]
    if command == "router":  # a robot's router (--robot) holds its robot's router token
        return (robot, "router") if robot in ROBOTS else ROUTER_TOKEN
    for spec in PROCESS_TABLE:
        if spec.argv[0] != command:
            continue
        if spec.robot in ROBOTS and spec.robot != robot:
            continue
        return spec.robot, spec.service
    return None


def main_process_token(proc: Path = Path("/proc")) -> tuple[int, tuple[str, str]] | None:
    """The lowest pid running a ``handover`` process of the table or a router, with its
    token (the container's main process: pid 1, or the first child of an init)."""
    me = {os.getpid(), os.getppid()}
    found = []
    for entry in proc.iterdir():
        if not entry.name.isdigit() or int(entry.name) in me:
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:  # gone meanwhile, or not ours to read
            continue
        token = token_of([a.decode(errors="replace") for a in argv if a])
        if token is not None:
            found.append((int(entry.name), token))
    return min(found) if found else None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--alive", default=None, metavar="WHO/SERVICE",
                   help="the token to look for, e.g. youbot1/servo (default: the one of this "
                        "container's handover process, found in /proc)")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="seconds to reach the router and to wait for its answer; it "
                        "stands for --connect-timeout, which a process's environment sets "
                        "for its own start (default %(default)s)")
    add_zenoh_args(p)


def check(args: argparse.Namespace) -> tuple[bool, str]:
    """(healthy, what was found)."""
    if args.alive is not None:
        who, sep, service = args.alive.partition("/")
        if not sep:
            return False, f"--alive {args.alive!r}: expected WHO/SERVICE, e.g. youbot1/servo"
        token = (who, service)
    else:
        found = main_process_token()
        if found is None:
            return False, "no handover process of the table (nor a router) runs here"
        token = found[1]
    settings = dataclasses.replace(settings_from_args(args), connect_timeout_s=args.timeout)
    try:
        key = Keys(settings.root).alive(*token)
    except ValueError as exc:
        return False, str(exc)
    try:
        with open_session(settings) as session:
            replies = session.liveliness().get(key, timeout=args.timeout)
            held = [str(r.ok.key_expr) for r in replies if r.ok is not None]
    except RouterUnreachable as exc:
        return False, str(exc)
    if key in held:
        return True, f"{key} is alive"
    return False, f"the router at {', '.join(settings.connect)} holds no {key}"


def run(args: argparse.Namespace) -> int:
    healthy, why = check(args)
    print(f"handover health: {why}", file=sys.stderr if not healthy else sys.stdout)
    return 0 if healthy else 1
