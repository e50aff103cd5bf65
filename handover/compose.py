"""``docker-compose.yml`` generated from the process table (one source for up and compose)."""

from __future__ import annotations

import json

from protocol.keys import ROBOTS

from .access import identity_env, router_json5, users_text
from .processes import PROCESS_TABLE

ZENOH_IMAGE = "eclipse/zenoh:1.10.2"
"""Router image, pinned to the eclipse-zenoh version the project is tested with."""
PROJECT_IMAGE = "youbot-handover:latest"
ROUTER_ENDPOINT = "tcp/router:7447"
ROUTER_PORT = 7447
ROUTER_PUBLISH = f"127.0.0.1:{ROUTER_PORT}:{ROUTER_PORT}"
"""The router's port on the host: its loopback only, by default (the committed credentials
are demonstration ones; README, "Deployment", says how to open it to other hosts)."""
LOCAL_ROUTER_FILE = "docker-compose.local-router.yml"
"""The override that runs the router from the project image instead of eclipse/zenoh."""
DEPLOY_DIR = "deploy"
"""The router's config files, next to docker-compose.yml (mounted read-only)."""
ROUTER_CONFIG = "zenoh-router.json5"
USERS_FILE = "zenoh-users.txt"
ROUTER_CONFIG_DIR = "/etc/zenoh"
DASHBOARD_PORT = 8080
SITE_ROUTER_ZID = "5173"
"""The site router's fixed Zenoh id (hex): the robot routers' ACL knows their link to it by
this id (per-robot override)."""
PER_ROBOT_FILE = "docker-compose.per-robot.yml"
"""The override of the per-robot topology: a router per robot, linked to the site's."""
PER_ROBOT_LOCAL_ROUTER_FILE = "docker-compose.per-robot.local-router.yml"
"""With :data:`PER_ROBOT_FILE`: the robot routers from the project image, as
:data:`LOCAL_ROUTER_FILE` does for the site's."""
SITE_NETWORK = "default"
"""Compose's network of the site (the site router, the sim, the dashboard)."""


def robot_router(robot: str) -> str:
    """Compose's name of ``robot``'s router service (and the stem of its config file)."""
    return f"router-{robot}"


def robot_network(robot: str) -> str:
    """Compose's name of ``robot``'s own network (its services and its router: the robot's
    computer); its router is on the site's network too."""
    return robot


def compose_dict() -> dict:
    """The compose file as a dict: the router, then one service per process of the table."""
    services: dict[str, dict] = {
        "router": {
            "image": ZENOH_IMAGE,
            # zenohd with the repository's config: listen, no scouting, access control.
            "command": ["-c", f"{ROUTER_CONFIG_DIR}/{ROUTER_CONFIG}"],
            "volumes": [f"./{DEPLOY_DIR}:{ROUTER_CONFIG_DIR}:ro"],
            "ports": [ROUTER_PUBLISH],
            "restart": "unless-stopped",
        }
    }
    for i, spec in enumerate(PROCESS_TABLE):
        svc: dict = {
            "image": PROJECT_IMAGE,
            "command": ["handover", *spec.argv],
            "environment": {
                "HANDOVER_ZENOH_MODE": "client",
                "HANDOVER_ZENOH_CONNECT": ROUTER_ENDPOINT,
                # The router may start after us: keep retrying instead of failing at once.
                "HANDOVER_ZENOH_CONNECT_TIMEOUT_S": "60",
                **identity_env(spec.identity),
            },
            "depends_on": ["router"],
            "restart": "on-failure",
        }
        if spec.name == "dashboard":
            # In its container the page must listen on every interface to be published; the
            # host publishes it on its loopback only, as `handover up` serves it.
            svc["environment"]["HANDOVER_DASHBOARD_HOST"] = "0.0.0.0"
            svc["ports"] = [f"127.0.0.1:{DASHBOARD_PORT}:{DASHBOARD_PORT}"]
        if i == 0:
            svc["build"] = {"context": ".", "dockerfile": "Dockerfile"}
        services[spec.name] = svc
    # No top-level `name:`: Debian's docker-compose (1.29) refuses it; the project is named
    # after the directory, or -p.
    return {"services": services}


def local_router_dict() -> dict:
    """The override of :data:`LOCAL_ROUTER_FILE`: the router is the project image's
    ``handover router`` with the same mounted ``deploy/zenoh-router.json5`` (its listen
    endpoint, users and access control), for a machine that cannot pull ``eclipse/zenoh``.
    Its health check (the image's) asks for the router's own token as an observer."""
    return {"services": {"router": {
        "image": PROJECT_IMAGE,
        "command": ["handover", "router", "--config", f"{ROUTER_CONFIG_DIR}/{ROUTER_CONFIG}"],
        "environment": identity_env("observer"),
    }}}


def per_robot_dict() -> dict:
    """The override of :data:`PER_ROBOT_FILE`: one zenohd per robot (``router-youbot1``,
    ``router-youbot2``), each with its own config in ``deploy/`` (listen, access control with
    the same users file, a router-to-router link to ``router`` as the robot), and each robot
    service connected to its robot's router instead of the site's. Each robot has a network
    of its own, its services on it alone; its router is on it and on the site's, so that
    taking the router off the site's network (``docker network disconnect``) cuts the robot
    off the site while its services keep their router."""
    services: dict[str, dict] = {}
    for robot in ROBOTS:
        services[robot_router(robot)] = {
            "image": ZENOH_IMAGE,
            "command": ["-c", f"{ROUTER_CONFIG_DIR}/{robot_router(robot)}.json5"],
            "volumes": [f"./{DEPLOY_DIR}:{ROUTER_CONFIG_DIR}:ro"],
            "networks": [SITE_NETWORK, robot_network(robot)],
            "depends_on": ["router"],
            "restart": "unless-stopped",
        }
    for spec in PROCESS_TABLE:
        if spec.robot in ROBOTS:
            services[spec.name] = {
                "environment": {"HANDOVER_ZENOH_CONNECT":
                                f"tcp/{robot_router(spec.robot)}:{ROUTER_PORT}"},
                "networks": [robot_network(spec.robot)],
                "depends_on": [robot_router(spec.robot)],
            }
    return {"services": services, "networks": {robot_network(r): {} for r in ROBOTS}}


def per_robot_local_router_dict() -> dict:
    """The override of :data:`PER_ROBOT_LOCAL_ROUTER_FILE`: each robot's router is the project
    image's ``handover router --robot ROBOT`` on the same mounted ``deploy/router-ROBOT.json5``
    (its health check asks for the robot router's token as an observer)."""
    return {"services": {robot_router(robot): {
        "image": PROJECT_IMAGE,
        "command": ["handover", "router", "--config",
                    f"{ROUTER_CONFIG_DIR}/{robot_router(robot)}.json5", "--robot", robot],
        "environment": identity_env("observer"),
    } for robot in ROBOTS}}


def _yaml(value, indent: int = 0) -> list[str]:
    pad = "  " * indent
    lines: list[str] = []
    if isinstance(value, dict):
        for k, v in value.items():
            if isinstance(v, (dict, list)) and v:
                lines.append(f"{pad}{k}:")
                lines.extend(_yaml(v, indent + 1))
            else:
                lines.append(f"{pad}{k}: {json.dumps(v)}")
    else:
        for v in value:
            if isinstance(v, (dict, list)):
                raise ValueError("nested lists are not used in the compose file")
            lines.append(f"{pad}- {json.dumps(v)}")
    return lines


def compose_yaml() -> str:
    """The compose file as YAML text (strings JSON-quoted, which YAML reads as is)."""
    header = [
        "# Generated by `handover compose` from handover/processes.py: do not edit by hand.",
        "# tests/test_compose.py checks that this file matches the process table.",
    ]
    return "\n".join([*header, *_yaml(compose_dict())]) + "\n"


def local_router_yaml() -> str:
    header = [
        "# Generated by `handover compose` from handover/compose.py: do not edit by hand.",
        "# An override of docker-compose.yml for a machine that cannot pull eclipse/zenoh: the",
        "# router is the project image's `handover router` with the same deploy/ config.",
        f"#   docker-compose -f docker-compose.yml -f {LOCAL_ROUTER_FILE} build",
        f"#   docker-compose -f docker-compose.yml -f {LOCAL_ROUTER_FILE} up -d",
    ]
    return "\n".join([*header, *_yaml(local_router_dict())]) + "\n"


def per_robot_yaml() -> str:
    header = [
        "# Generated by `handover compose` from handover/compose.py: do not edit by hand.",
        "# The per-robot topology: each robot's three services use a router of the robot's own,",
        "# which links to the site router (`router`: the sim's, the dashboard's) as the robot.",
        f"#   docker-compose -f docker-compose.yml -f {PER_ROBOT_FILE} up --build",
    ]
    return "\n".join([*header, *_yaml(per_robot_dict())]) + "\n"


def per_robot_local_router_yaml() -> str:
    header = [
        "# Generated by `handover compose` from handover/compose.py: do not edit by hand.",
        f"# With {PER_ROBOT_FILE}, for a machine that cannot pull eclipse/zenoh: each robot's",
        "# router is the project image's `handover router --robot` on the same deploy/ config.",
        f"#   docker-compose -f docker-compose.yml -f {LOCAL_ROUTER_FILE} -f {PER_ROBOT_FILE} \\",
        f"#     -f {PER_ROBOT_LOCAL_ROUTER_FILE} up -d",
    ]
    return "\n".join([*header, *_yaml(per_robot_local_router_dict())]) + "\n"


def deploy_files() -> dict[str, str]:
    """Every generated deployment file (path relative to the repository root -> text)."""
    users = f"{ROUTER_CONFIG_DIR}/{USERS_FILE}"
    files = {
        "docker-compose.yml": compose_yaml(),
        LOCAL_ROUTER_FILE: local_router_yaml(),
        PER_ROBOT_FILE: per_robot_yaml(),
        PER_ROBOT_LOCAL_ROUTER_FILE: per_robot_local_router_yaml(),
        f"{DEPLOY_DIR}/{ROUTER_CONFIG}": router_json5(users, zid=SITE_ROUTER_ZID),
        f"{DEPLOY_DIR}/{USERS_FILE}": users_text(),
    }
    for robot in ROBOTS:
        files[f"{DEPLOY_DIR}/{robot_router(robot)}.json5"] = router_json5(
            users, zid=None, uplink=(robot, ROUTER_ENDPOINT, SITE_ROUTER_ZID))
    return files
