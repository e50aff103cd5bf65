"""Zenoh access control for the router (`handover up`'s embedded one and compose's zenohd).

Every process authenticates to the router with a user name and password (Zenoh's ``usrpwd``
authentication); the router refuses a session without valid credentials and applies an
access-control list by user name. The identities:

- ``sim``: the only one that publishes the clock, the status, ground truth and every sensor
  key (cameras, laser, joint states, odometry);
- ``youbot1``, ``youbot2``: a robot's three services. They publish under their own robot's
  keys only (commands, arm goal and status, perception, servo error, phase, tree), the words
  from their own robot (``link/<robot>/<partner>``) and their own lockstep acks, and receive
  only the clock, their own robot's keys, the partner's words to them and their acks: never
  ground truth, whatever they subscribe to;
- ``dashboard`` and ``observer`` (tools: ``zenoh`` CLI, ``handover record``, tests): of the
  system's keys they may publish only ``<root>/sim/control`` (no robot, link, ack, sensor or
  truth key), and may read everything.

The default permission is "deny": each identity has an allow-list (:func:`allowed`) for puts,
what it receives, queryables, queries and liveliness tokens (its own ``alive/<identity>/**``).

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


ROBOT_OWN_KEYS = ("base/cmd", "arm/cmd", "gripper/cmd", "arm/goal", "arm/status",
                  "perception/object", "perception/markers", "servo/error", "agent/state",
                  "agent/tree")
"""What a robot's services publish under ``<root>/<robot>/`` (its sensors there are the
sim's)."""


def _allow(rule_id: str, flows: list[str], messages: list[str], key_exprs: list[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": key_exprs}


def allowed(keys: Keys, identity: str) -> dict[str, list[str]]:
    """What ``identity`` may do, by operation: ``put`` (publish), ``receive`` (samples the
    router delivers to it), ``queryable`` (declare), ``query`` (ask), ``token`` (liveliness
    tokens it may declare). Everything else is denied."""
    k, r = keys, keys.root
    if identity == "sim":
        return {"put": sim_only_keys(k),
                "receive": [k.base_cmd(x) for x in ROBOTS] + [k.arm_cmd(x) for x in ROBOTS]
                + [k.gripper_cmd(x) for x in ROBOTS] + [k.agent_state(x) for x in ROBOTS]
                + [k.control, k.ack_all],
                "queryable": [], "query": [], "token": [f"{r}/alive/sim/**"]}
    if identity in ROBOTS:
        other = next(x for x in ROBOTS if x != identity)
        return {"put": [f"{r}/{identity}/{leaf}" for leaf in ROBOT_OWN_KEYS]
                + [k.link(identity, other), f"{r}/sim/ack/{identity}/*"],
                "receive": [k.clock, f"{r}/{identity}/**", k.link(other, identity),
                            f"{r}/sim/ack/{identity}/**"],
                "queryable": [k.link(identity, other)], "query": [k.link(other, identity)],
                "token": [f"{r}/alive/{identity}/**"]}
    if identity in ("dashboard", "observer"):
        return {"put": [k.control], "receive": [k.everything], "queryable": [], "query": [],
                "token": [f"{r}/alive/{identity}/**"]}
    raise ValueError(f"unknown identity {identity!r}: expected one of {', '.join(IDENTITIES)}")


UPLINK_SUBJECT = "site-router"
"""The ACL subject, in a robot's router, of its link to the site router
(``handover up --topology per-robot``)."""


def access_control(keys: Keys | None = None, *, uplink_robot: str | None = None,
                   site_zid: str | None = None) -> dict:
    """The router's ``access_control`` section for the key root of ``keys``: default deny, and
    per identity an allow-list (:func:`allowed`). A put, queryable, query or token is allowed
    only on a key expression inside the identity's list, so a put on a wildcard (``coop/**``,
    ``coop/*/base/cmd``) is refused; a sample reaches a session only on the keys its identity
    may receive (egress), whatever it subscribed to: no robot receives ground truth. Every
    identity may declare subscribers on the whole root (one ordered subscriber per process:
    docs/architecture.md) and watch the liveliness tokens.

    With ``uplink_robot`` and ``site_zid`` it is the ACL of that robot's own router, which
    connects to the site router (the one whose Zenoh id is ``site_zid``) and authenticates
    there as ``uplink_robot``: the site router applies that robot's allow-list to the whole
    link. Authentication is one-way (the site router presents no credentials), so here that
    link is known by the site router's id (subject ``site-router``) and may carry down only
    what the robot may receive (plus everyone's tokens, the queries its queryable answers
    and the replies to its queries), and up only what the robot may publish."""
    k = keys or Keys()
    alive = f"{k.root}/alive/**"
    rules = [
        _allow("subscribe-anything", ["ingress", "egress"], ["declare_subscriber"],
               [k.everything]),
        _allow("watch-liveliness", ["ingress", "egress"],
               ["declare_liveliness_subscriber", "liveliness_query"], [alive]),
        _allow("see-tokens", ["egress"], ["liveliness_token", "reply"], [alive]),
    ]
    policies = [{"id": "everyone", "rules": ["subscribe-anything", "watch-liveliness",
                                             "see-tokens"], "subjects": list(IDENTITIES)}]
    for who in IDENTITIES:
        a = allowed(k, who)
        mine = [_allow(f"{who}-put", ["ingress"], ["put"], a["put"]),
                _allow(f"{who}-receive", ["egress"], ["put"], a["receive"]),
                _allow(f"{who}-token", ["ingress"], ["liveliness_token"], a["token"])]
        if a["queryable"]:
            mine += [_allow(f"{who}-queryable", ["ingress"], ["declare_queryable", "reply"],
                            a["queryable"]),
                     _allow(f"{who}-answers", ["egress"], ["query"], a["queryable"])]
        if a["query"]:
            mine += [_allow(f"{who}-query", ["ingress"], ["query"], a["query"]),
                     _allow(f"{who}-replies", ["egress"], ["reply", "declare_queryable"],
                            a["query"])]
        rules += mine
        policies.append({"id": f"{who}-own", "rules": [r["id"] for r in mine],
                         "subjects": [who]})
    subjects = [{"id": name, "usernames": [name]} for name in IDENTITIES]
    if (uplink_robot is None) != (site_zid is None):
        raise ValueError("a robot router's ACL needs both uplink_robot and site_zid")
    if uplink_robot is not None:
        if uplink_robot not in ROBOTS:
            raise ValueError(f"uplink_robot must be one of {', '.join(ROBOTS)}, "
                             f"got {uplink_robot!r}")
        a = allowed(k, uplink_robot)
        down, up = ["ingress"], ["egress"]
        mine = [_allow("uplink-down", down, ["put"], a["receive"]),
                _allow("uplink-up", up, ["put"], a["put"]),
                _allow("uplink-tokens-down", down, ["liveliness_token"], [alive]),
                _allow("uplink-tokens-up", up, ["liveliness_token"], a["token"]),
                _allow("uplink-answers-down", down, ["query"], a["queryable"]),
                _allow("uplink-answers-up", up, ["declare_queryable", "reply"],
                       a["queryable"]),
                _allow("uplink-asks-up", up, ["query"], a["query"]),
                _allow("uplink-asks-down", down, ["declare_queryable", "reply"], a["query"])]
        rules += mine
        policies[0]["subjects"].append(UPLINK_SUBJECT)
        policies.append({"id": "uplink", "rules": [r["id"] for r in mine],
                         "subjects": [UPLINK_SUBJECT]})
        subjects.append({"id": UPLINK_SUBJECT, "zids": [site_zid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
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


def router_settings(users_file: str, keys: Keys | None = None, *,
                    uplink_robot: str | None = None,
                    site_zid: str | None = None) -> dict[str, object]:
    """Config entries (path -> value) that turn access control on in a router:
    authentication against ``users_file`` and the access-control list (a robot router's,
    with ``uplink_robot`` and ``site_zid``: :func:`access_control`)."""
    return {"transport/auth/usrpwd/dictionary_file": users_file,
            "access_control": access_control(keys, uplink_robot=uplink_robot,
                                             site_zid=site_zid)}


def router_json5(users_file: str, listen: str = "tcp/0.0.0.0:7447",
                 keys: Keys | None = None, *, zid: str | None = None,
                 uplink: tuple[str, str, str] | None = None) -> str:
    """A whole zenohd config (compose's router): listen, no multicast scouting, access
    control with ``users_file``; ``zid`` fixes the router's Zenoh id. With ``uplink``
    (robot, the site router's endpoint, its zid) it is that robot's router (compose's
    per-robot override): it connects to the site router as a router, authenticates there as
    the robot, and its ACL knows that link by the site router's id (:func:`access_control`)."""
    conf: dict[str, object] = {"mode": "router"}
    if zid is not None:
        conf["id"] = zid
    conf["listen"] = {"endpoints": [listen]}
    auth: dict[str, str] = {"dictionary_file": users_file}
    robot = site_zid = None
    if uplink is not None:
        robot, connect, site_zid = uplink
        conf["connect"] = {"endpoints": [connect],
                           "retry": {"period_init_ms": 250, "period_max_ms": 1000,
                                     "period_increase_factor": 2}}
        auth = {**credentials(robot), **auth}
    conf["scouting"] = {"multicast": {"enabled": False}}
    conf["transport"] = {"auth": {"usrpwd": auth}}
    conf["access_control"] = access_control(keys, uplink_robot=robot, site_zid=site_zid)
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
           "allowed", "users_text", "router_settings", "router_json5", "identity_env",
           "credentials", "sim_only_keys"]
