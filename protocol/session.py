"""The one Zenoh session helper every process uses.

Flags ``--mode``, ``--connect``, ``--listen``, ``--config`` and ``--root`` (as in zenoh-python's
examples), each with an environment variable (``HANDOVER_ZENOH_MODE`` ... ``HANDOVER_KEY_ROOT``)
so ``docker-compose.yml`` can set them. A config file is loaded first, then the flags override
it. Multicast scouting is off unless asked for: processes find the router by its endpoint.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Literal

import zenoh

from .keys import Keys

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
ENV = {
    "mode": "HANDOVER_ZENOH_MODE",
    "connect": "HANDOVER_ZENOH_CONNECT",
    "listen": "HANDOVER_ZENOH_LISTEN",
    "config": "HANDOVER_ZENOH_CONFIG",
    "root": "HANDOVER_KEY_ROOT",
    "scouting": "HANDOVER_ZENOH_MULTICAST_SCOUTING",
    "connect_timeout": "HANDOVER_ZENOH_CONNECT_TIMEOUT_S",
    "user": "HANDOVER_ZENOH_USER",
    "password": "HANDOVER_ZENOH_PASSWORD",
}

Mode = Literal["client", "peer", "router"]


class RouterUnreachable(ConnectionError):
    """No Zenoh router answered at the endpoints asked for."""


@dataclass(frozen=True)
class ZenohSettings:
    """How a process joins the Zenoh network."""

    mode: Mode = "client"
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    root: str = "coop"
    multicast_scouting: bool = False
    connect_timeout_s: float = 10.0
    user: str | None = None
    """User name for the router's access control (``usrpwd`` authentication), with
    ``password``; None: connect without credentials."""
    password: str | None = None
    extra: dict[str, object] = field(default_factory=dict)

    @property
    def keys(self) -> Keys:
        return Keys(self.root)

    def to_config(self) -> zenoh.Config:
        """Build the zenoh.Config: the file first, then these settings on top."""
        conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        if self.connect and self.mode != "router":
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if self.user is not None:
            conf.insert_json5("transport/auth/usrpwd/user", json.dumps(self.user))
            conf.insert_json5("transport/auth/usrpwd/password", json.dumps(self.password or ""))
        for key, value in self.extra.items():
            conf.insert_json5(key, json.dumps(value))
        return conf


def _split(value: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in value.split(",") if v.strip())


def add_zenoh_args(parser: argparse.ArgumentParser, *, default_mode: Mode = "client",
                   mode_flag: str = "--mode") -> None:
    """Add the common Zenoh flags; defaults come from the environment when set.

    ``mode_flag`` renames ``--mode`` for a process whose own ``--mode`` means something else
    (the sim's clock mode): it then reads ``--zenoh-mode``.
    """
    env = os.environ
    g = parser.add_argument_group("zenoh")
    g.add_argument(mode_flag, dest="zenoh_mode", choices=["client", "peer", "router"],
                   default=env.get(ENV["mode"], default_mode),
                   help=f"zenoh session mode [{ENV['mode']}] (default %(default)s)")
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to connect to, repeatable [{ENV['connect']}, comma-separated]"
                        f" (default {DEFAULT_ENDPOINT})")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable [{ENV['listen']}]")
    g.add_argument("--config", default=env.get(ENV["config"]), metavar="FILE",
                   help=f"zenoh JSON5 config file, loaded before the flags [{ENV['config']}]")
    g.add_argument("--root", default=env.get(ENV["root"], "coop"),
                   help=f"key expression root [{ENV['root']}] (default %(default)s)")
    g.add_argument("--multicast-scouting", action=argparse.BooleanOptionalAction,
                   default=env.get(ENV["scouting"], "false").lower() in ("1", "true", "yes"),
                   help=f"zenoh multicast scouting [{ENV['scouting']}] (default off)")
    g.add_argument("--user", default=env.get(ENV["user"]),
                   help=f"user name for the router's access control [{ENV['user']}]; the "
                        f"password comes from {ENV['password']} (default: no credentials)")
    g.add_argument("--connect-timeout", type=float,
                   default=float(env.get(ENV["connect_timeout"], "10")), metavar="S",
                   help="seconds to keep trying to reach the router (default %(default)s)")


def settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    """The :class:`ZenohSettings` the common flags describe (flags > environment > defaults)."""
    env = os.environ
    connect = tuple(args.connect) if args.connect else _split(env.get(ENV["connect"], ""))
    listen = tuple(args.listen) if args.listen else _split(env.get(ENV["listen"], ""))
    if not connect and args.zenoh_mode == "client":
        connect = (DEFAULT_ENDPOINT,)
    if args.connect_timeout < 0:
        raise SystemExit("--connect-timeout must be >= 0")
    return ZenohSettings(
        mode=args.zenoh_mode, connect=connect, listen=listen, config_file=args.config,
        root=args.root, multicast_scouting=args.multicast_scouting,
        connect_timeout_s=args.connect_timeout, user=args.user or None,
        password=env.get(ENV["password"]) if args.user else None,
    )


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a session, retrying until ``connect_timeout_s``; raise :class:`RouterUnreachable`.

    Use it as ``with open_session(s) as session:`` so the session is always closed.
    """
    conf = settings.to_config()
    deadline = time.monotonic() + settings.connect_timeout_s
    attempt = 0
    while True:
        attempt += 1
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                who = f" as {settings.user!r}" if settings.user else " without credentials"
                raise RouterUnreachable(
                    f"no Zenoh router answered at {', '.join(settings.connect) or '(none)'} "
                    f"after {attempt} attempts in {settings.connect_timeout_s:.0f} s "
                    f"(start one with `handover up`; a router with access control also "
                    f"refuses a session{who} it does not know): {exc}"
                ) from None
            if attempt == 1:
                log.info("waiting for a Zenoh router at %s ...", ", ".join(settings.connect))
            time.sleep(0.25)


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT (Ctrl-C) or SIGTERM: a process's main loop runs until it is set.
    Call it from the main thread (Python delivers signals there)."""
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    return stop


def declare_alive(session: zenoh.Session, keys: Keys, robot_or_role: str,
                  service: str) -> zenoh.LivelinessToken:
    """Declare the liveliness token ``<root>/alive/<robot_or_role>/<service>``."""
    return session.liveliness().declare_token(keys.alive(robot_or_role, service))



def wait_matching(publishers: list[zenoh.Publisher], timeout_s: float) -> bool:
    """Wait until every publisher has a matching subscriber; False on timeout.

    A client session drops a put for which it knows no subscriber yet, and subscriptions
    propagate asynchronously: a lockstep responder waits here before its first command so
    that no command of the first ticks is lost.
    """
    deadline = time.monotonic() + timeout_s
    while not all(pub.matching_status.matching for pub in publishers):
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True
