"""The ``handover`` console script: one entry point for every process.

Each command's module provides ``add_arguments(parser)`` and ``run(args) -> int``; modules are
imported only when their command runs, so ``handover perception`` never imports the simulator.
The processes and tools it starts: docs/architecture.md, "Processes".
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import math
import os
import sys
from collections.abc import Sequence

from protocol.keys import ROBOTS
from protocol.session import DEFAULT_ENDPOINT, ENV, RouterUnreachable

COMMANDS: dict[str, tuple[str, str]] = {
    "router": ("handover.cli", "a Zenoh router (compose runs the eclipse/zenoh image, "
                               "docker-compose.local-router.yml this one)"),
    "sim": ("sim_server.server", "the simulation server: physics, world, clock, sensors, truth"),
    "perception": ("services.perception.service",
                   "a robot's perception: blue blob and QR markers with corner depths"),
    "servo": ("services.servo.service",
              "a robot's task as a behaviour tree, the PD law (eq. 4-5) and wheel speeds"),
    "arm": ("services.arm.service", "a robot's arm: named goals -> IK joint motions, gripper"),
    "dashboard": ("dashboard.server",
                  "the viser web page: both robots in 3D, cameras, error plots, protocol state"),
    "eval": ("sim_server.evaluate",
             "headless lockstep episodes per seed, milestones judged from ground truth"),
    "compare": ("sim_server.compare",
                "per seed, what changed between two `handover eval --json` result files"),
    "record": ("handover.record",
               "write every message on <root>/** to an MCAP file (Foxglove opens it)"),
    "report": ("dashboard.report",
               "the paper's Figures 7-16 from an MCAP recording, as PNG files and an index page"),
    "health": ("handover.health",
               "exit 0 if the router holds this container's process's liveliness token "
               "(the image's HEALTHCHECK)"),
    "up": ("handover.cli", "embedded router + every process of the table, until Ctrl-C"),
    "schema": ("handover.cli", "print the JSON Schema of every message with its key"),
    "compose": ("handover.cli", "print docker-compose.yml generated from the process table "
                                "(--write DIR: also the router's config)"),
}


# -- router -----------------------------------------------------------------------------------
def _router_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (default {DEFAULT_ENDPOINT})")
    p.add_argument("--config", default=None, metavar="FILE", help="zenoh JSON5 config file")
    p.add_argument("--root", default="coop", help="key expression root (default %(default)s)")


def _router_only_args(p: argparse.ArgumentParser) -> None:
    _router_args(p)
    p.add_argument("--users", default=None, metavar="FILE",
                   help="authenticate sessions against FILE (user:password lines, e.g. "
                        "deploy/zenoh-users.txt) and apply handover/access.py's access control "
                        "(default: none)")
    p.add_argument("--robot", default=None, choices=ROBOTS,
                   help="this is ROBOT's router (the per-robot topology, e.g. on "
                        "deploy/router-youbot1.json5): it declares <root>/alive/ROBOT/router, as "
                        "`handover up --topology per-robot`'s robot routers do, instead of "
                        "<root>/alive/router/router")


def _router_run(args: argparse.Namespace) -> int:
    import zenoh

    from protocol.keys import Keys
    from protocol.session import stop_on_signals

    from .router import open_router

    stop = stop_on_signals()
    # A config file's own listen endpoints stand unless --listen is given (compose's local
    # router runs deploy/zenoh-router.json5 as zenohd would).
    listen = tuple(args.listen) if args.listen else None if args.config else (DEFAULT_ENDPOINT,)
    if args.users is not None and not os.path.isfile(args.users):
        raise SystemExit(f"handover router: --users {args.users}: no such file")
    with open_router(listen, config_file=args.config, users_file=args.users,
                     keys=Keys(args.root)) as router, \
            router.liveliness().declare_token(Keys(args.root).alive(
                *((args.robot, "router") if args.robot else ("router", "router")))):
        logging.getLogger("router").info(
            "listening on %s", ", ".join(listen) if listen else
            f"{zenoh.Config.from_file(args.config).get_json('listen/endpoints')} ({args.config})")
        stop.wait()
    return 0


# -- up ---------------------------------------------------------------------------------------
def _up_args(p: argparse.ArgumentParser) -> None:
    _router_args(p)
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop everything after S seconds of wall time (default: run until Ctrl-C)")
    p.add_argument("--headless", action="store_true",
                   help="leave the GUI processes (the dashboard) out")
    p.add_argument("--seed", type=int, default=None, help="episode seed passed to the sim")
    p.add_argument("--sim-mode", choices=["lockstep", "realtime"], default="realtime",
                   help="sim clock mode (default %(default)s)")
    p.add_argument("--dashboard-port", type=int, default=8080, metavar="PORT",
                   help="the dashboard's web port on 127.0.0.1 (default %(default)s)")
    p.add_argument("--record", default=None, metavar="FILE",
                   help="also record every message to FILE (MCAP, `handover record`)")
    p.add_argument("--no-access-control", dest="access_control", action="store_false",
                   help="let any session in and do anything (default: the router authenticates "
                        "every process and applies handover/access.py's rules)")
    p.add_argument("--topology", choices=["single", "per-robot"], default="single",
                   help="single: every process is a client of the one router; per-robot: each "
                        "robot's three services use a router of the robot's own, linked to the "
                        "site router (sim, dashboard, record) (default %(default)s)")
    p.add_argument("--cut-uplink", type=_cut_uplink, default=None, metavar="ROBOT=SECONDS",
                   help="with --topology per-robot: on SIGUSR1, cut ROBOT's router off the site "
                        "router for SECONDS (e.g. youbot1=5)")
    from protocol.handover import add_link_arguments

    add_link_arguments(p)


def _cut_uplink(text: str) -> tuple[str, float]:
    robot, sep, seconds = text.partition("=")
    try:
        value = float(seconds)
    except ValueError:
        value = math.nan
    if not sep or not value > 0:
        raise argparse.ArgumentTypeError(f"expected ROBOT=SECONDS (SECONDS > 0), got {text!r}")
    return robot, value


def _up_run(args: argparse.Namespace) -> int:
    from .launcher import UpConfig, run_up

    if args.duration is not None and args.duration <= 0:
        raise SystemExit("--duration must be > 0")
    if args.record is not None:  # refused before anything starts, as `record` would
        from pathlib import Path

        from .record import check_path

        try:
            check_path(Path(args.record))
        except ValueError as exc:
            raise SystemExit(f"handover up: --record: {exc}") from None
    sim_args: tuple[str, ...] = ()
    if args.seed is not None:
        sim_args += ("--seed", str(args.seed))
    try:
        cfg = UpConfig(listen=tuple(args.listen or (DEFAULT_ENDPOINT,)),
                       config_file=args.config, root=args.root, duration_s=args.duration,
                       headless=args.headless, child_args={"sim": sim_args},
                       sim_mode=args.sim_mode,
                       link_loss=args.link_loss, link_delay_s=args.link_delay,
                       link_seed=args.link_seed,
                       dashboard_port=args.dashboard_port,
                       access_control=args.access_control, record_path=args.record,
                       topology=args.topology, cut_uplink=args.cut_uplink)
    except ValueError as exc:
        raise SystemExit(f"handover up: {exc}") from None
    return run_up(cfg)


# -- schema and compose -----------------------------------------------------------------------
def _schema_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--root", default="coop", help="key expression root (default %(default)s)")


def _schema_run(args: argparse.Namespace) -> int:
    from protocol.catalog import catalog
    from protocol.keys import Keys

    out = [
        {"key": e.key, "message": e.model.__name__, "encoding": e.encoding,
         "from": e.publisher, "to": e.subscribers, "schema": e.model.model_json_schema()}
        for e in catalog(Keys(args.root))
    ]
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


def _compose_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--write", default=None, metavar="DIR",
                   help="write docker-compose.yml and deploy/ (the router's config and users) "
                        "under DIR instead of printing the compose file")


def _compose_run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .compose import compose_yaml, deploy_files

    if args.write is None:
        sys.stdout.write(compose_yaml())
        return 0
    root = Path(args.write)
    if not root.is_dir():
        raise SystemExit(f"handover compose: --write {args.write}: not a directory")
    for rel, text in deploy_files().items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        print(f"wrote {path}")
    return 0


_LOCAL = {
    "router": (_router_only_args, _router_run),
    "up": (_up_args, _up_run),
    "schema": (_schema_args, _schema_run),
    "compose": (_compose_args, _compose_run),
}


def _chosen_command(argv: Sequence[str]) -> str | None:
    for arg in argv:
        if not arg.startswith("-"):
            return arg
    return None


def build_parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    """The parser; only the chosen command gets its arguments (its module imported for them),
    so a short command (`handover health`, every 20 s in each container) starts fast."""
    chosen = _chosen_command(argv)
    parser = argparse.ArgumentParser(
        prog="handover",
        description="Two youBots hand an object over on the fly: Zenoh services, pybullet sim.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name != chosen:
            continue
        if name in _LOCAL:
            _LOCAL[name][0](p)
        else:
            importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose > 1 else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s", datefmt="%H:%M:%S",
        stream=sys.stderr,
    )
    try:
        if args.command in _LOCAL:
            return _LOCAL[args.command][1](args)
        return importlib.import_module(COMMANDS[args.command][0]).run(args)
    except RouterUnreachable as exc:
        print(f"handover {args.command}: {exc}", file=sys.stderr)
        print(f"  set --connect or {ENV['connect']} to the router's endpoint", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
