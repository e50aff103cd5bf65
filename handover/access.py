"""Zenoh access control for the router (`handover up`'s embedded one and compose's zenohd).

Every process authenticates to the router with a user name and password (Zenoh's ``usrpwd``
authentication); the router refuses a session without valid credentials and applies an
access-control list by user name. The identities:

- ``sim``: the only one that publishes the clock, the status, ground truth and every sensor
  key (cameras, laser, joint states, odometry);
- ``youbot1``, ``youbot2``: a robot's three services. They publish under their own robot's
  keys only (commands, arm goal and status, perception, servo error, phase), the words from
  their own robot (``link/<robot>/*``) and their own lockstep acks; they may not subscribe to
  ``<root>/sim/truth/**``;
- ``dashboard`` and ``observer`` (tools: ``zenoh`` CLI, ``handover record``, tests): of the
  system's keys they may publish only ``<root>/sim/control`` (no robot, link, ack, sensor or
  truth key), and may read everything.

The default permission is "allow"; the list denies what the rules above forbid (Zenoh applies a
matching deny before the default). Liveliness tokens and queries are left to the default.

The credentials are demonstration ones (:data:`DEMO_CREDENTIALS`), the same in ``up`` and in
compose (``deploy/zenoh-users.txt``): replace them for anything but a lab machine.
"""

from __future__ import annotations

import json
import os

from protocol.keys import ROBOTS, Keys

IDENTITIES: tuple[str, ...] = ("sim", *ROBOTS, "dashboard", "observer")
DEMO_CREDENTIALS: dict[str, str] = {name: f"{name}-demo" for name in IDENTITIES}
"""User name -> password. Demonstration values, committed to the repository."""
USER_ENV = "HANDOVER_ZENOH_USER"
PASSWORD_ENV = "HANDOVER_ZENOH_PASSWORD"

_WRITES = ["put", "delete"]


def sim_only_keys(keys: Keys) -> list[str]:
    """What only the sim may publish: clock, status, truth and every sensor key."""
    k = keys
    return [k.clock, k.status, k.truth_all,
            *(f"{k.root}/*/{s}" for s in ("camera/**", "laser/**", "joints/**", "base/odom"))]


def _robot_denied(keys: Keys, robot: str) -> list[str]:
    """What ``robot``'s services may not publish: the other robot's keys and words, its
    acks, the sim's control."""
    k, others = keys, [r for r in ROBOTS if r != robot]
    out = [k.control]
    for o in others:
        out += [f"{k.root}/{o}/**", f"{k.root}/link/{o}/**", f"{k.root}/sim/ack/{o}/**"]
    return out


def _reader_denied(keys: Keys) -> list[str]:
    """What the dashboard and tools may not publish: every robot and link key, the acks."""
    k = keys
    return [f"{k.root}/{r}/**" for r in ROBOTS] + [f"{k.root}/link/**", k.ack_all]


def access_control(keys: Keys | None = None) -> dict:
    """The router's ``access_control`` section for the key root of ``keys``."""
    k = keys or Keys()
    sim_only = sim_only_keys(k)
    rules = [
        {"id": "sim-only-writes", "permission": "deny", "flows": ["ingress"],
         "messages": _WRITES, "key_exprs": sim_only},
        {"id": "no-truth-for-services", "permission": "deny", "flows": ["ingress", "egress"],
         "messages": ["declare_subscriber"], "key_exprs": [k.truth_all]},
        {"id": "readers-write-control-only", "permission": "deny", "flows": ["ingress"],
         "messages": _WRITES, "key_exprs": _reader_denied(k)},
    ]
    for r in ROBOTS:
        rules.append({"id": f"{r}-own-keys-only", "permission": "deny", "flows": ["ingress"],
                      "messages": [*_WRITES, "declare_queryable"],
                      "key_exprs": _robot_denied(k, r)})
    subjects = [{"id": name, "usernames": [name]} for name in IDENTITIES]
    not_sim = [n for n in IDENTITIES if n != "sim"]
    policies = [
        {"id": "only-the-sim-writes-sensors", "rules": ["sim-only-writes"], "subjects": not_sim},
        {"id": "services-see-no-truth", "rules": ["no-truth-for-services"],
         "subjects": list(ROBOTS)},
        {"id": "readers", "rules": ["readers-write-control-only"],
         "subjects": ["dashboard", "observer"]},
        *({"id": f"{r}-services", "rules": [f"{r}-own-keys-only"], "subjects": [r]}
          for r in ROBOTS),
    ]
    return {"enabled": True, "default_permission": "allow", "rules": rules,
            "subjects": subjects, "policies": policies}


def users_text(credentials: dict[str, str] | None = None) -> str:
    """The router's ``usrpwd`` dictionary file: ``user:password`` per line."""
    creds = DEMO_CREDENTIALS if credentials is None else credentials
    return "".join(f"{u}:{p}\n" for u, p in creds.items())


def write_users_file(directory: str) -> str:
    """Write the demonstration users file into ``directory``; return its path (for a router
    started in this process: ``up``'s, ``eval``'s)."""
    path = os.path.join(directory, "zenoh-users.txt")
    with open(path, "w") as f:
        f.write(users_text())
    return path


def router_settings(users_file: str, keys: Keys | None = None) -> dict[str, object]:
    """Config entries (path -> value) that turn access control on in a router:
    authentication against ``users_file`` and the access-control list."""
    return {"transport/auth/usrpwd/dictionary_file": users_file,
            "access_control": access_control(keys)}


def router_json5(users_file: str, listen: str = "tcp/0.0.0.0:7447",
                 keys: Keys | None = None) -> str:
    """A whole zenohd config (compose's router): listen, no multicast scouting, access
    control with ``users_file``."""
    conf = {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": users_file}}},
        "access_control": access_control(keys),
    }
    head = ("// Generated by `handover compose --write .` from handover/access.py: do not edit.\n"
            "// tests/test_access.py checks that this file matches it.\n")
    return head + json.dumps(conf, indent=2) + "\n"


def credentials(identity: str) -> dict[str, str]:
    """``user`` and ``password`` of ``identity``, as :class:`~protocol.session.ZenohSettings`
    takes them: ``ZenohSettings(connect=..., **credentials("observer"))``."""
    env = identity_env(identity)
    return {"user": env[USER_ENV], "password": env[PASSWORD_ENV]}


def identity_env(identity: str) -> dict[str, str]:
    """The environment that makes a process authenticate as ``identity``."""
    if identity not in DEMO_CREDENTIALS:
        raise ValueError(f"unknown identity {identity!r}: expected one of {', '.join(IDENTITIES)}")
    return {USER_ENV: identity, PASSWORD_ENV: DEMO_CREDENTIALS[identity]}


__all__ = ["IDENTITIES", "DEMO_CREDENTIALS", "USER_ENV", "PASSWORD_ENV", "access_control",
           "users_text", "router_settings", "router_json5", "identity_env", "credentials",
           "sim_only_keys"]
