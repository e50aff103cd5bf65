"""docker-compose.yml: valid Compose, generated from the one process table `handover up` runs."""

from __future__ import annotations

import json

import jsonschema
import yaml
from _support import ROOT

from handover.compose import compose_yaml
from handover.launcher import UpConfig, child_command, selected
from handover.processes import PROCESS_TABLE

SPEC = ROOT.parent / "shared" / "compose-spec.json"


def load_compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_committed_compose_file_is_generated_from_the_table():
    assert (ROOT / "docker-compose.yml").read_text() == compose_yaml(), (
        "docker-compose.yml is stale: run `handover compose --write .`")


def test_compose_validates_against_the_compose_spec():
    assert SPEC.exists(), f"the Compose Specification schema is expected at {SPEC}"
    schema = json.loads(SPEC.read_text())
    jsonschema.Draft7Validator(schema).validate(load_compose())


def test_compose_declares_exactly_the_process_table():
    services = load_compose()["services"]
    assert set(services) == {"router"} | {p.name for p in PROCESS_TABLE}
    for spec in PROCESS_TABLE:
        assert services[spec.name]["command"] == ["handover", *spec.argv]
        assert services[spec.name]["environment"]["HANDOVER_ZENOH_CONNECT"] == "tcp/router:7447"
    # `handover up` runs the same table, with the same arguments.
    up = selected(UpConfig(listen=("tcp/127.0.0.1:7447",)))
    assert [p.name for p in up] == [p.name for p in PROCESS_TABLE]
    for spec in up:
        cmd = child_command(spec, UpConfig(listen=()))[3:]
        if spec.name == "dashboard":  # up adds its port and the controls after the command
            assert cmd == [*spec.argv, "--allow-control", "--port", "8080"]
        elif spec.name == "sim":  # ... and the sim's clock mode
            assert cmd == [*spec.argv, "--mode", "realtime"]
        else:
            assert cmd == list(spec.argv)
    # The dashboard is published on the host's loopback only, and listens in its container.
    dash = services["dashboard"]
    assert dash["ports"] == ["127.0.0.1:8080:8080"]
    assert dash["environment"]["HANDOVER_DASHBOARD_HOST"] == "0.0.0.0"
    # So is the router (the committed credentials are demonstration ones).
    assert services["router"]["ports"] == ["127.0.0.1:7447:7447"]
    # Debian's docker-compose (1.29) refuses a top-level `name`; services only.
    assert set(load_compose()) == {"services"}


def dockerfile_lines() -> list[str]:
    """The Dockerfile's instructions, continuation lines joined."""
    text = (ROOT / "Dockerfile").read_text().replace("\\\n", " ")
    return [" ".join(ln.split()) for ln in text.splitlines()
            if ln.strip() and not ln.lstrip().startswith("#")]


def test_dockerfile_installs_what_pyproject_lists():
    """The Dockerfile parsed against pyproject.toml (its packages, its readme), setup.sh (the
    EGL libraries) and .dockerignore (what the build context holds); tests/test_docker.py
    builds it and runs it."""
    import re

    import tomllib

    text = (ROOT / "Dockerfile").read_text()
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    lines = dockerfile_lines()
    # The base is a build argument; users get python:3.11-slim.
    assert lines[:2] == ["ARG BASE=python:3.11-slim", "FROM ${BASE}"]
    copied = {part for ln in lines if ln.startswith("COPY ") for part in ln.split()[1:-1]}
    packages = {p.rstrip("*") for p in project["tool"]["setuptools"]["packages"]["find"]["include"]}
    assert packages <= copied, f"not copied into the image: {packages - copied}"
    assert {"pyproject.toml", project["project"]["readme"], "constraints.txt"} <= copied
    # The build context is only what is copied (no .venv, no .git): .dockerignore lets
    # exactly those in.
    ignore = (ROOT / ".dockerignore").read_text().split()
    assert "*" in ignore and {f"!{c}" for c in copied} <= set(ignore)
    # `pip install .` installs the project with every dependency pyproject.toml lists, at the
    # versions of the lock (the same file setup.sh and CI install with), from the index or
    # from a base's wheelhouse (PIP_WHEELS), and pip check finds them consistent.
    install = [ln for ln in lines if ln.startswith("RUN pip install")]
    assert install == ['RUN pip install --no-cache-dir ${PIP_WHEELS:+--no-index --find-links '
                       '"$PIP_WHEELS"} -c constraints.txt . && pip check'], install
    assert "-c constraints.txt" in (ROOT / "scripts" / "setup.sh").read_text()
    setup = (ROOT / "scripts" / "setup.sh").read_text()
    egl = re.search(r"SYSTEM_PACKAGES=\(([^)]*)\)", setup).group(1).split()
    wanted = [p for p in egl if p.startswith(("libegl", "libgl"))]
    assert wanted and all(p in text for p in wanted), wanted


def test_the_image_runs_as_a_user_with_a_health_check():
    lines = dockerfile_lines()
    users = [ln.split()[1] for ln in lines if ln.startswith("USER ")]
    assert users and users[-1] not in ("root", "0"), users
    # The install happens as root, before the switch; the processes run as the user.
    last_user = max(i for i, ln in enumerate(lines) if ln.startswith("USER "))
    assert max(i for i, ln in enumerate(lines) if ln.startswith("RUN pip install")) < last_user
    checks = [ln for ln in lines if ln.startswith("HEALTHCHECK ")]
    assert len(checks) == 1 and checks[0].endswith('CMD ["handover", "health"]'), checks


def test_compose_router_uses_the_repository_config_and_every_process_its_identity():
    from handover.access import DEMO_CREDENTIALS

    services = load_compose()["services"]
    router = services["router"]
    assert router["image"].startswith("eclipse/zenoh:1.")  # pinned, never :latest
    assert router["command"] == ["-c", "/etc/zenoh/zenoh-router.json5"]
    assert router["volumes"] == ["./deploy:/etc/zenoh:ro"]
    assert (ROOT / "deploy" / "zenoh-router.json5").exists()
    for spec in PROCESS_TABLE:
        env = services[spec.name]["environment"]
        assert env["HANDOVER_ZENOH_USER"] == spec.identity
        assert env["HANDOVER_ZENOH_PASSWORD"] == DEMO_CREDENTIALS[spec.identity]
        assert env["HANDOVER_ZENOH_CONNECT_TIMEOUT_S"] == "60"  # retries while the router starts
        assert services[spec.name]["restart"] == "on-failure"
    assert {p.name: p.identity for p in PROCESS_TABLE}["servo-youbot2"] == "youbot2"


def test_the_local_router_override_runs_handover_router_on_the_same_config():
    """docker-compose.local-router.yml swaps eclipse/zenoh for the project image's `handover
    router` and changes nothing else: the same mounted config, port and restart policy."""
    from handover.compose import LOCAL_ROUTER_FILE, PROJECT_IMAGE, local_router_yaml

    text = (ROOT / LOCAL_ROUTER_FILE).read_text()
    assert text == local_router_yaml(), (
        f"{LOCAL_ROUTER_FILE} is stale: run `handover compose --write .`")
    override = yaml.safe_load(text)
    assert set(override["services"]) == {"router"}
    router = override["services"]["router"]
    assert set(router) == {"image", "command", "environment"}
    assert router["image"] == PROJECT_IMAGE
    base = load_compose()["services"]["router"]
    config = base["command"][-1]
    assert router["command"] == ["handover", "router", "--config", config]
    mount, target = base["volumes"][0].split(":")[:2]
    assert config.startswith(target + "/") and (ROOT / mount / config.rsplit("/", 1)[1]).exists()
    # Its health check asks for the router's own token as an observer.
    assert router["environment"]["HANDOVER_ZENOH_USER"] == "observer"
    schema = json.loads(SPEC.read_text())
    jsonschema.Draft7Validator(schema).validate(override)


def test_handover_router_keeps_a_config_files_listen_endpoints(tmp_path):
    """`handover router --config FILE` listens where FILE says (the override runs it with
    deploy/zenoh-router.json5: tcp/0.0.0.0:7447), unless --listen is given."""
    from _support import free_port

    from handover.router import router_config

    port = free_port()
    conf = tmp_path / "router.json5"
    conf.write_text(json.dumps({"mode": "router",
                                "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]}}))
    assert json.loads(router_config(None, config_file=str(conf)).get_json(
        "listen/endpoints")) == [f"tcp/127.0.0.1:{port}"]
    assert json.loads(router_config(["tcp/127.0.0.1:1"], config_file=str(conf)).get_json(
        "listen/endpoints")) == ["tcp/127.0.0.1:1"]


def test_health_finds_the_token_of_each_process_from_its_command_line():
    from handover.health import token_of

    for spec in PROCESS_TABLE:  # as /proc/1/cmdline has them in the image
        argv = ["/opt/venv/bin/python3", "/opt/venv/bin/handover", *spec.argv]
        assert token_of(argv) == (spec.robot, spec.service), argv
    assert token_of(["python", "-m", "handover", "-v", "servo", "--robot=youbot2"]) == (
        "youbot2", "servo")
    assert token_of(["/opt/venv/bin/handover", "router", "--config", "x"]) == ("router", "router")
    assert token_of(["/opt/venv/bin/handover", "router", "--config", "x", "--robot", "youbot1"]
                    ) == ("youbot1", "router")  # a robot's router (the per-robot topology)
    assert token_of(["/opt/venv/bin/handover", "eval"]) is None
    assert token_of(["/usr/bin/sleep", "100"]) is None
    assert token_of(["/opt/venv/bin/handover", "servo", "--robot", "youbot3"]) is None


def test_health_says_whether_the_router_holds_the_token(router_endpoint):
    """`handover health --alive WHO/SERVICE`: 0 while the token is declared, 1 after."""
    import os
    import subprocess
    import sys
    import time

    from protocol.keys import Keys
    from protocol.session import ZenohSettings, open_session

    def health(who: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "handover", "health", "--alive", who, "--connect",
             router_endpoint, "--timeout", "5"], cwd=ROOT, capture_output=True, text=True,
            env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=60)

    with open_session(ZenohSettings(connect=(router_endpoint,))) as s:
        token = s.liveliness().declare_token(Keys().alive("youbot1", "servo"))
        up = health("youbot1/servo")
        other = health("youbot2/servo")
        token.undeclare()
        time.sleep(0.5)
        gone = health("youbot1/servo")
    assert up.returncode == 0 and "coop/alive/youbot1/servo is alive" in up.stdout, up
    assert other.returncode == 1 and "holds no coop/alive/youbot2/servo" in other.stderr, other
    assert gone.returncode == 1, gone


def test_the_lock_pins_every_dependency_pyproject_lists():
    """constraints.txt pins (==) every package the project and its test and cluster extras
    name, so setup.sh, CI and the image install the same versions."""
    import re

    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = [*project["dependencies"], *project["optional-dependencies"]["test"],
              *project["optional-dependencies"]["cluster"]]

    def norm(name: str) -> str:
        return re.sub(r"[-_.]+", "-", name).lower()

    pins = {}
    for ln in (ROOT / "constraints.txt").read_text().splitlines():
        if ln.strip() and not ln.startswith("#"):
            name, sep, ver = ln.partition("==")
            assert sep and ver, f"not a pin: {ln!r}"
            pins[norm(name)] = ver
    for req in wanted:
        name = norm(re.match(r"[A-Za-z0-9_.\-]+", req).group(0))
        assert name in pins, f"{req} is not pinned in constraints.txt"


def test_the_per_robot_override_gives_each_robot_a_router_linked_to_the_site():
    """docker-compose.per-robot.yml: a zenohd per robot on its own deploy/ config, each robot
    service connected to its robot's router, on the robot's own network (the router on it and
    on the site's); valid Compose, alone and over the base file."""
    from handover.compose import PER_ROBOT_FILE, ZENOH_IMAGE, per_robot_yaml, robot_router
    from protocol.keys import ROBOTS

    text = (ROOT / PER_ROBOT_FILE).read_text()
    assert text == per_robot_yaml(), f"{PER_ROBOT_FILE} is stale: run `handover compose --write .`"
    assert yaml.safe_load(text)["networks"] == {r: {} for r in ROBOTS}
    override = yaml.safe_load(text)["services"]
    base = load_compose()["services"]
    routers = {robot_router(r) for r in ROBOTS}
    robot_services = {p.name: p.robot for p in PROCESS_TABLE if p.robot in ROBOTS}
    assert set(override) == routers | set(robot_services)
    for robot in ROBOTS:
        svc = override[robot_router(robot)]
        assert svc["image"] == ZENOH_IMAGE and svc["depends_on"] == ["router"]
        assert svc["networks"] == ["default", robot]
        assert svc["volumes"] == base["router"]["volumes"]
        config = svc["command"][-1].rsplit("/", 1)[1]
        assert json.loads(_strip_comments((ROOT / "deploy" / config).read_text()))[
            "connect"]["endpoints"] == [base[next(iter(robot_services))]["environment"][
                "HANDOVER_ZENOH_CONNECT"]]  # the site router, as the base file names it
    for name, robot in robot_services.items():
        assert override[name] == {
            "environment": {"HANDOVER_ZENOH_CONNECT": f"tcp/{robot_router(robot)}:7447"},
            "networks": [robot],
            "depends_on": [robot_router(robot)]}
    merged = {k: {**base.get(k, {}), **v} for k, v in override.items()}
    networks = {r: {} for r in ROBOTS}
    schema = json.loads(SPEC.read_text())
    for doc in ({"services": override, "networks": networks},
                {"services": {**base, **merged}, "networks": networks}):
        jsonschema.Draft7Validator(schema).validate(doc)


def test_the_per_robot_local_router_override_runs_handover_router_per_robot():
    """docker-compose.per-robot.local-router.yml: each robot router is the project image's
    `handover router --robot ROBOT` on the same deploy/ config the zenohd of the per-robot
    override gets; it declares the token that `handover health` there asks for."""
    from handover.compose import (
        PER_ROBOT_FILE,
        PER_ROBOT_LOCAL_ROUTER_FILE,
        PROJECT_IMAGE,
        per_robot_local_router_yaml,
        robot_router,
    )
    from handover.health import token_of
    from protocol.keys import ROBOTS

    text = (ROOT / PER_ROBOT_LOCAL_ROUTER_FILE).read_text()
    assert text == per_robot_local_router_yaml(), (
        f"{PER_ROBOT_LOCAL_ROUTER_FILE} is stale: run `handover compose --write .`")
    override = yaml.safe_load(text)["services"]
    zenohd = yaml.safe_load((ROOT / PER_ROBOT_FILE).read_text())["services"]
    assert set(override) == {robot_router(r) for r in ROBOTS}
    for robot in ROBOTS:
        svc = override[robot_router(robot)]
        assert svc["image"] == PROJECT_IMAGE
        assert svc["command"][:4] == ["handover", "router", "--config",
                                      zenohd[robot_router(robot)]["command"][-1]]
        assert token_of(svc["command"]) == (robot, "router")


def _strip_comments(text: str) -> str:
    return "\n".join(line for line in text.splitlines() if not line.startswith("//"))


def test_the_committed_per_robot_router_configs_work_on_loopback(tmp_path):
    """deploy/zenoh-router.json5 and deploy/router-youbot1.json5 as zenohd would load them,
    only their endpoints and the users file's path moved to this machine: youBot_1's router
    links to the site router as youbot1, the clock goes down and youBot_1's keys go up, the
    other robot's keys do not, and a session without credentials is refused there."""
    import time

    import pytest
    import zenoh
    from _support import free_port

    from handover.access import credentials, users_text
    from protocol.session import RouterUnreachable, ZenohSettings, open_session

    users = tmp_path / "users.txt"
    users.write_text(users_text())
    site, robot = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))

    def load(name: str, listen: str, connect: str | None = None) -> zenoh.Config:
        conf = zenoh.Config.from_file(str(ROOT / "deploy" / name))
        conf.insert_json5("listen/endpoints", json.dumps([listen]))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps([connect]))
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(users)))
        return conf

    def client(endpoint: str, who: str):
        return open_session(ZenohSettings(connect=(endpoint,), connect_timeout_s=5,
                                          **credentials(who)))

    with zenoh.open(load("zenoh-router.json5", site)), \
            zenoh.open(load("router-youbot1.json5", robot, site)):
        time.sleep(1.0)  # the robot router links to the site
        got_site, got_robot = [], []
        with client(site, "observer") as obs, client(site, "sim") as sim, \
                client(robot, "youbot1") as y1:
            obs.declare_subscriber("coop/**", lambda s: got_site.append(str(s.key_expr)))
            y1.declare_subscriber("coop/**", lambda s: got_robot.append(str(s.key_expr)))
            time.sleep(1.0)
            for _ in range(3):
                sim.put("coop/sim/clock", b"c")
                sim.put("coop/sim/truth/object", b"t")
                y1.put("coop/youbot1/agent/tree", b"x")
                y1.put("coop/youbot2/agent/tree", b"x")
                time.sleep(0.1)
            time.sleep(0.5)
        with pytest.raises(RouterUnreachable):
            open_session(ZenohSettings(connect=(robot,), connect_timeout_s=0.5))
    assert "coop/sim/clock" in got_robot and "coop/sim/truth/object" not in got_robot
    assert "coop/youbot1/agent/tree" in got_site
    assert "coop/youbot2/agent/tree" not in got_site
