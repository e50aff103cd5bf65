"""docker-compose.yml: valid Compose, generated from the one process table `handover up` runs."""

from __future__ import annotations

import json

import jsonschema
import yaml
from _support import ROOT

from protocol.compose import compose_yaml
from protocol.launcher import UpConfig, child_command, selected
from protocol.processes import PROCESS_TABLE

SPEC = ROOT.parent / "shared" / "compose-spec.json"


def load_compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_committed_compose_file_is_generated_from_the_table():
    assert (ROOT / "docker-compose.yml").read_text() == compose_yaml(), (
        "docker-compose.yml is stale: run `handover compose > docker-compose.yml`")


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
        else:
            assert cmd == list(spec.argv)
    # The dashboard is published on the host's loopback only, and listens in its container.
    dash = services["dashboard"]
    assert dash["ports"] == ["127.0.0.1:8080:8080"]
    assert dash["environment"]["HANDOVER_DASHBOARD_HOST"] == "0.0.0.0"


def test_dockerfile_installs_the_project():
    text = (ROOT / "Dockerfile").read_text()
    assert text.startswith("# ") and "FROM python:3.11-slim" in text
    for pkg in ("protocol", "services", "sim_server", "dashboard"):
        assert f"COPY {pkg} ./{pkg}" in text
    assert "pip install --no-cache-dir ." in text and "libegl1" in text
