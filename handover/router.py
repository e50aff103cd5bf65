"""The Zenoh router, embedded in a Python process (``handover router``, ``handover up``)."""

from __future__ import annotations

import json
import logging
import socket
from dataclasses import dataclass

import zenoh

from protocol.keys import Keys
from protocol.session import DEFAULT_ENDPOINT

from .access import credentials, router_settings

log = logging.getLogger(__name__)


class RouterError(RuntimeError):
    """The router could not start (port in use, bad config)."""


@dataclass(frozen=True)
class Uplink:
    """A robot's router's link to the site router (``handover up --topology per-robot``):
    it connects to ``connect`` and authenticates there as ``robot``; ``site_zid`` (the site
    router's Zenoh id) names that link in the robot router's own access control."""

    robot: str
    connect: str
    site_zid: str | None = None
    retry_max_s: float = 1.0
    """The longest wait between two tries to (re)connect (Zenoh's default is 4 s)."""


def router_config(listen: list[str] | tuple[str, ...] | None = (DEFAULT_ENDPOINT,), *,
                  config_file: str | None = None, users_file: str | None = None,
                  keys: Keys | None = None, uplink: Uplink | None = None) -> zenoh.Config:
    """Router config: the file first, then the listen endpoints (None: the file's), multicast
    scouting off, and, with ``users_file``, access control (:mod:`handover.access`) for the
    root of ``keys``. With ``uplink`` it is a robot's router: it also connects, as a router,
    to the site router with the robot's credentials, and keeps trying when that link is
    lost."""
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", '"router"')
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if uplink is not None:
        conf.insert_json5("connect/endpoints", json.dumps([uplink.connect]))
        retry_ms = max(1, round(uplink.retry_max_s * 1000))
        conf.insert_json5("connect/retry", json.dumps({
            "period_init_ms": min(250, retry_ms), "period_max_ms": retry_ms,
            "period_increase_factor": 2}))
        creds = credentials(uplink.robot)
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(creds["user"]))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(creds["password"]))
    if users_file is not None:
        robot_acl = {} if uplink is None else {"uplink_robot": uplink.robot,
                                               "site_zid": uplink.site_zid}
        for path, value in router_settings(users_file, keys, **robot_acl).items():
            conf.insert_json5(path, json.dumps(value))
    return conf


def open_router(listen: list[str] | tuple[str, ...] | None = (DEFAULT_ENDPOINT,), *,
                config_file: str | None = None, users_file: str | None = None,
                keys: Keys | None = None, uplink: Uplink | None = None) -> zenoh.Session:
    """Start a router session listening on ``listen`` (None: the endpoints of
    ``config_file``); close it to stop the router. With ``users_file`` (``user:password``
    lines) it applies the project's access control."""
    try:
        return zenoh.open(router_config(listen, config_file=config_file,
                                        users_file=users_file, keys=keys, uplink=uplink))
    except zenoh.ZError as exc:
        where = ", ".join(listen) if listen is not None else f"the endpoints of {config_file}"
        raise RouterError(f"cannot start the Zenoh router on {where}: {exc}") from None


def free_loopback_endpoint() -> str:
    """``tcp/127.0.0.1:PORT`` with a port nothing listens on right now (for a private router)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"
