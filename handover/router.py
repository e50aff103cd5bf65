"""The Zenoh router, embedded in a Python process (``handover router``, ``handover up``)."""

from __future__ import annotations

import json
import logging
import socket

import zenoh

from protocol.keys import Keys
from protocol.session import DEFAULT_ENDPOINT

from .access import router_settings

log = logging.getLogger(__name__)


class RouterError(RuntimeError):
    """The router could not start (port in use, bad config)."""


def router_config(listen: list[str] | tuple[str, ...] | None = (DEFAULT_ENDPOINT,), *,
                  config_file: str | None = None, users_file: str | None = None,
                  keys: Keys | None = None) -> zenoh.Config:
    """Router config: the file first, then the listen endpoints (None: the file's), multicast
    scouting off, and, with ``users_file``, access control (:mod:`handover.access`) for the
    root of ``keys``."""
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", '"router"')
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if users_file is not None:
        for path, value in router_settings(users_file, keys).items():
            conf.insert_json5(path, json.dumps(value))
    return conf


def open_router(listen: list[str] | tuple[str, ...] | None = (DEFAULT_ENDPOINT,), *,
                config_file: str | None = None, users_file: str | None = None,
                keys: Keys | None = None) -> zenoh.Session:
    """Start a router session listening on ``listen`` (None: the endpoints of
    ``config_file``); close it to stop the router. With ``users_file`` (``user:password``
    lines) it applies the project's access control."""
    try:
        return zenoh.open(router_config(listen, config_file=config_file,
                                        users_file=users_file, keys=keys))
    except zenoh.ZError as exc:
        where = ", ".join(listen) if listen is not None else f"the endpoints of {config_file}"
        raise RouterError(f"cannot start the Zenoh router on {where}: {exc}") from None


def free_loopback_endpoint() -> str:
    """``tcp/127.0.0.1:PORT`` with a port nothing listens on right now (for a private router)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"
