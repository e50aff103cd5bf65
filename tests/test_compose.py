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


def test_dockerfile_installs_what_pyproject_lists():
    """Docker cannot run here: the Dockerfile is checked by parsing it against pyproject.toml
    (its packages, its readme) and setup.sh (the EGL libraries)."""
    import re

    import tomllib

    text = (ROOT / "Dockerfile").read_text()
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    assert lines[0] == "FROM python:3.11-slim"
    copied = {part for ln in lines if ln.startswith("COPY ") for part in ln.split()[1:-1]}
    packages = {p.rstrip("*") for p in project["tool"]["setuptools"]["packages"]["find"]["include"]}
    assert packages <= copied, f"not copied into the image: {packages - copied}"
    assert {"pyproject.toml", project["project"]["readme"], "constraints.txt"} <= copied
    # `pip install .` installs the project with every dependency pyproject.toml lists, at the
    # versions of the lock (the same file setup.sh and CI install with).
    assert any(re.fullmatch(r"RUN pip install --no-cache-dir -c constraints\.txt \.", ln)
               for ln in lines)
    assert "-c constraints.txt" in (ROOT / "scripts" / "setup.sh").read_text()
    setup = (ROOT / "scripts" / "setup.sh").read_text()
    egl = re.search(r"SYSTEM_PACKAGES=\(([^)]*)\)", setup).group(1).split()
    wanted = [p for p in egl if p.startswith(("libegl", "libgl"))]
    assert wanted and all(p in text for p in wanted), wanted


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
