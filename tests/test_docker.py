"""docker-compose.yml run by Docker Compose, as README's Deployment section says to (issue 17).

No container registry is needed: scripts/docker_images.sh builds the project image on the
Debian 12 root of scripts/docker_base.sh (debootstrap + `docker import`), installing from its
wheelhouse (scripts/test.sh starts that build in the background as the suite begins), and
the router is the project image's `handover router` with the same deploy/zenoh-router.json5
(docker-compose.local-router.yml) in place of eclipse/zenoh. Then, in order: every service
healthy (the image's HEALTHCHECK, `handover health`); the `zenoh` CLI on the host, as the
observer, reads the clock and both robots' joint states; the dashboard on 127.0.0.1:8080
serves its page and Chromium sees both robots; youBot_1's task leaves its first phase (not
as far as "view": see below); a crashed robot service is restarted by its restart policy and
its task goes on; `docker-compose kill` is a manual stop Docker never restarts (README says
so); `down` leaves nothing behind.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest
from _support import ROOT

from handover.access import DEMO_CREDENTIALS
from handover.compose import DASHBOARD_PORT, LOCAL_ROUTER_FILE, ROUTER_PORT
from handover.processes import PROCESS_TABLE
from protocol.keys import ROBOTS, Keys

pytestmark = [pytest.mark.docker, pytest.mark.slow, pytest.mark.timeout(2400)]

PROJECT = "youbot-handover-test"
"""The compose project of the test (its containers and network are named after it)."""
SERVICES = {"router", *(p.name for p in PROCESS_TABLE)}
ZENOH = Path(sys.executable).with_name("zenoh")
K = Keys()


def _ok(cmd: list[str]) -> bool:
    try:
        return subprocess.run(cmd, capture_output=True, timeout=60).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def compose_command() -> list[str] | None:
    """`docker compose` (v2) where it exists, else Debian's `docker-compose` (1.29)."""
    if _ok(["docker", "compose", "version"]):
        return ["docker", "compose"]
    if _ok(["docker-compose", "version"]):
        return ["docker-compose"]
    return None


def why_no_docker() -> str | None:
    if not _ok(["docker", "version"]):
        return "no Docker here (`docker version` fails: no client, or no daemon it may use)"
    if compose_command() is None:
        return "neither `docker compose` nor `docker-compose` runs here"
    return None


def run(cmd: list[str], timeout_s: float = 600, check: bool = True) -> str:
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} exited {proc.returncode}:\n"
                             f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc.stdout


def wait_until(predicate, timeout_s: float, what: str, diagnose=lambda: "",
               step_s: float = 1.0):
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}\n"
                                 f"{diagnose()}")
        time.sleep(step_s)


def containers(project: str = PROJECT) -> dict[str, dict]:
    """`docker inspect` of every container of the project (running or not), by service."""
    ids = run(["docker", "ps", "-aq", "--filter",
               f"label=com.docker.compose.project={project}"]).split()
    if not ids:
        return {}
    return {c["Config"]["Labels"]["com.docker.compose.service"]: c
            for c in json.loads(run(["docker", "inspect", *ids]))}


def health(c: dict) -> str:
    return (c["State"].get("Health") or {}).get("Status", "none")


def summary(cs: dict[str, dict]) -> str:
    def last_check(c: dict) -> str:
        log = (c["State"].get("Health") or {}).get("Log") or [{}]
        return "" if health(c) == "healthy" else f" ({log[-1].get('Output', '').strip()[:300]})"

    return ", ".join(f"{name}: {c['State']['Status']}/{health(c)}/restarts {c['RestartCount']}"
                     f"{last_check(c)}" for name, c in sorted(cs.items()))


def port_free(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


class CliSubscriber:
    """README's `zenoh subscribe` (zenoh-cli, on the host) as the observer on one key
    expression: every JSON sample it prints, with the host's monotonic time it came at."""

    def __init__(self, key: str, err_path: Path):
        self.key = key
        self.samples: list[tuple[float, str, dict]] = []
        self.err = err_path.open("w")
        self.proc = subprocess.Popen(
            [str(ZENOH), "--mode", "client", "--connect", f"tcp/127.0.0.1:{ROUTER_PORT}",
             "--cfg", "transport/auth/usrpwd/user:observer",
             "--cfg", f"transport/auth/usrpwd/password:{DEMO_CREDENTIALS['observer']}",
             "--cfg", "connect/timeout_ms:-1",
             "--cfg", "connect/retry:{period_init_ms:100,period_max_ms:1000}",
             "subscribe", "-k", key, "--decoder", "json", "--line", "{key} {value}"],
            stdout=subprocess.PIPE, stderr=self.err, text=True,
            env=dict(os.environ, PYTHONUNBUFFERED="1"))  # a rare word must not wait in a buffer
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            key, _, value = line.rstrip("\n").partition(" ")
            if key.startswith(f"{K.root}/"):
                self.samples.append((time.monotonic(), key, json.loads(value)))

    def on(self, key: str, since: float = 0.0) -> list[dict]:
        return [v for t, k, v in list(self.samples) if k == key and t >= since]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        self.thread.join(5)
        self.err.close()


def build_images() -> None:
    """The registry-free base and the project image on it (scripts/docker_images.sh: cached
    by Docker; waits for the build scripts/test.sh started in the background, if any)."""
    run(["bash", "scripts/docker_images.sh"], timeout_s=1500)


@pytest.mark.skipif(why_no_docker() is not None, reason=str(why_no_docker()))
@pytest.mark.skipif(not ZENOH.exists(), reason=f"zenoh-cli (the `zenoh` command) not at {ZENOH}")
def test_docker_compose_runs_the_whole_system(tmp_path):
    run_stack(PROJECT, ["docker-compose.yml", LOCAL_ROUTER_FILE], tmp_path,
              check_the_running_stack)


def run_stack(project: str, files: list[str], tmp_path: Path, check) -> None:
    """`up -d` of the compose ``files`` as ``project``, ``check(compose, tmp_path, subs)``,
    then (whatever happened) the logs to tmp_path/compose.log and `down -v`; and then nothing
    of the project is left, both ports free again."""
    compose = [*compose_command(), "-p", project]
    for f in files:
        compose += ["-f", f]
    for port in (ROUTER_PORT, DASHBOARD_PORT):
        assert port_free(port), (f"127.0.0.1:{port} is taken (a stack or `handover up` "
                                 f"running?): the test publishes the compose file's ports")
    build_images()
    subs: list[CliSubscriber] = []
    try:
        run([*compose, "up", "-d"], timeout_s=300)
        check(compose, tmp_path, subs)
    finally:
        for s in subs:
            s.close()
        logs = run([*compose, "logs", "--no-color"], check=False, timeout_s=120)
        (tmp_path / "compose.log").write_text(logs)
        run([*compose, "down", "-v", "--remove-orphans"], timeout_s=300)
    label = f"label=com.docker.compose.project={project}"
    assert run(["docker", "ps", "-aq", "--filter", label]).split() == []
    assert run(["docker", "network", "ls", "-q", "--filter", label]).split() == []
    assert run(["docker", "volume", "ls", "-q", "--filter", label]).split() == []
    assert port_free(ROUTER_PORT) and port_free(DASHBOARD_PORT)


def wait_healthy(compose: list[str], project: str, services: set[str],
                 timeout_s: float = 420) -> None:
    """Every one of ``services`` running and healthy (the image's HEALTHCHECK: the router holds
    the process's liveliness token); fails at once, with its logs, if one is not running."""
    def all_healthy() -> bool:
        cs = containers(project)
        bad = [n for n, c in cs.items() if c["State"]["Status"] != "running"]
        if bad:
            raise AssertionError(f"{bad} not running: {summary(cs)}\n" + "\n".join(
                run([*compose, "logs", "--no-color", n], check=False, timeout_s=60)[-2000:]
                for n in bad))
        return set(cs) == services and all(health(c) == "healthy" for c in cs.values())

    wait_until(all_healthy, timeout_s, "every service to be healthy",
               lambda: summary(containers(project)), step_s=2)


def check_the_running_stack(compose: list[str], tmp_path: Path,
                            subs: list[CliSubscriber]) -> None:
    def logs_of(service: str) -> str:
        return run([*compose, "logs", "--no-color", service], check=False, timeout_s=60)

    def states() -> str:
        return summary(containers())

    # -- every service healthy: the router holds each process's liveliness token -------------
    wait_healthy(compose, PROJECT, SERVICES)
    cs = containers()
    assert cs["router"]["Config"]["Cmd"][:2] == ["handover", "router"]
    for c in cs.values():
        assert c["Config"]["User"] == "handover", c["Config"]["User"]  # not root
    # The router and the dashboard are published on the host's loopback only.
    ports = {n: c["HostConfig"]["PortBindings"] for n, c in cs.items() if c["HostConfig"][
        "PortBindings"]}
    assert ports == {"router": {f"{ROUTER_PORT}/tcp": [{"HostIp": "127.0.0.1",
                                                        "HostPort": str(ROUTER_PORT)}]},
                     "dashboard": {f"{DASHBOARD_PORT}/tcp": [{"HostIp": "127.0.0.1",
                                                              "HostPort": str(DASHBOARD_PORT)}]}}

    # -- the zenoh CLI on the host, as the observer -----------------------------------------
    clock, joints, agents = (
        CliSubscriber(key, tmp_path / f"cli{i}.err") for i, key in enumerate(
            [K.clock, f"{K.root}/*/joints/state", f"{K.root}/*/agent/state"]))
    subs.extend([clock, joints, agents])
    wait_until(lambda: len(clock.on(K.clock)) >= 10, 60, "the clock on the CLI",
               lambda: (tmp_path / "cli0.err").read_text()[-2000:])
    ticks = [c["tick"] for c in clock.on(K.clock)]
    assert ticks == sorted(ticks) and ticks[-1] > ticks[0]
    for r in ROBOTS:
        wait_until(lambda r=r: joints.on(K.joints_state(r)), 30, f"{r}'s joint state on the CLI")
        assert len(joints.on(K.joints_state(r))[-1]["arm_q_rad"]) == 5

    # -- the dashboard: its page, and both robots in Chromium --------------------------------
    with urllib.request.urlopen(f"http://127.0.0.1:{DASHBOARD_PORT}/", timeout=10) as r:
        assert r.status == 200 and b"<html" in r.read().lower()
    from test_dashboard_live import browser_page, canvas_renders, running_path, wait_text

    with browser_page(f"http://127.0.0.1:{DASHBOARD_PORT}/") as page:
        wait_text(page, r"Live: connected", 60)
        for r in ROBOTS:
            wait_text(page, rf"{r}: (\w+) since", 60)
            wait_until(lambda r=r: running_path(page, r)[:1] == [(0, "running")], 60,
                       f"{r}'s behaviour tree on the page")
        wait_until(lambda: canvas_renders(page), 60, "the 3D view to render")

    # -- youBot_1's task runs: its behaviour tree leaves its first phase ---------------------
    # Not as far as "view": in realtime on CI's two shared cores the sim ran at about a third
    # of the wall clock, and youBot_1 gets to "view" on few layouts, minutes of sim time into
    # the task (README, "The whole task"; seeds 0 and 3 did not, here). Leaving "init" takes
    # the arm's first goal done: the servo's goal, the arm's commands, the sim's joint states.
    def phases(robot: str, since: float = 0.0) -> list[str]:
        out: list[str] = []
        for a in agents.on(K.agent_state(robot), since):
            if not out or out[-1] != a["phase"]:
                out.append(a["phase"])
        return out

    def progress() -> str:
        return (f"clock {(clock.on(K.clock) or [{}])[-1]}; youbot1 {phases('youbot1')}, "
                f"youbot2 {phases('youbot2')[-3:]}; {states()}")

    def left_init(p: list[str]) -> bool:
        """``init`` (the arm to its search pose) was left for a phase of the task."""
        return any(x not in ("init", "failed") for x in p)

    wait_until(lambda: left_init(phases("youbot1")), 300, "youBot_1 past init", progress,
               step_s=2)

    # -- a crash: youBot_1's servo dies; its restart policy brings it back and it starts its
    # task over (a servo that had got into the handover would ask its partner what was said
    # and join where it was: tests/test_servo_link.py) ---------------------------------------
    victim = "servo-youbot1"
    before = containers()[victim]
    assert logs_of(victim).count("servo up for youbot1") == 1
    try:
        os.kill(before["State"]["Pid"], signal.SIGKILL)  # as the kernel's OOM killer would
    except PermissionError:
        raise AssertionError("killing the container's process (uid 10001) from the host "
                             "needs root: run the Docker test as root, as CI does") from None
    crashed = time.monotonic()

    def restarted() -> bool:
        c = containers()[victim]
        return c["RestartCount"] > before["RestartCount"] and health(c) == "healthy"

    wait_until(restarted, 180, f"{victim} to be restarted and healthy", states, step_s=2)
    assert logs_of(victim).count("servo up for youbot1") == 2
    def over_again(p: list[str]) -> bool:  # the new servo: init, then the task's next phase
        return "init" in p and left_init(p[p.index("init"):])

    wait_until(lambda: over_again(phases("youbot1", since=crashed)), 300,
               "youBot_1's new servo from init into its task again", progress, step_s=2)
    t0 = clock.on(K.clock)[-1]["stamp"]
    wait_until(lambda: clock.on(K.clock)[-1]["stamp"] > t0 + 1, 60, "the clock to go on")

    # -- `docker-compose kill` is a manual stop: no restart policy applies to it ------------
    killed = "perception-youbot1"
    run([*compose, "kill", killed], timeout_s=60)
    time.sleep(10)
    c = containers()[killed]
    assert c["State"]["Status"] == "exited" and c["RestartCount"] == 0, summary({killed: c})
    run([*compose, "up", "-d", "--no-deps", killed], timeout_s=120)
    wait_until(lambda: health(containers()[killed]) == "healthy", 120,
               f"{killed} healthy after `up -d`", states, step_s=2)


PER_ROBOT_PROJECT = "youbot-handover-test-per-robot"
CUT_S = 5.0


@pytest.mark.skipif(why_no_docker() is not None, reason=str(why_no_docker()))
@pytest.mark.skipif(not ZENOH.exists(), reason=f"zenoh-cli (the `zenoh` command) not at {ZENOH}")
def test_docker_compose_per_robot_survives_a_5_s_cut_of_a_robot_router(tmp_path):
    """docker-compose.per-robot.yml (with the project image's routers: the two local-router
    overrides): every service and both robot routers healthy; youBot_1's router taken off the
    site's network for 5 s (`docker network disconnect`, its services keep their router on
    youBot_1's own network): youBot_1's agent state stops reaching the site and its base stops;
    once it is connected again, youBot_1's agent state reaches the site again, and no youBot_1
    service was restarted."""
    from handover.compose import (
        PER_ROBOT_FILE,
        PER_ROBOT_LOCAL_ROUTER_FILE,
        SITE_NETWORK,
        robot_router,
    )

    files = ["docker-compose.yml", LOCAL_ROUTER_FILE, PER_ROBOT_FILE, PER_ROBOT_LOCAL_ROUTER_FILE]
    services = SERVICES | {robot_router(r) for r in ROBOTS}

    def check(compose: list[str], tmp_path: Path, subs: list[CliSubscriber]) -> None:
        wait_healthy(compose, PER_ROBOT_PROJECT, services)
        cs = containers(PER_ROBOT_PROJECT)
        y1 = {n: c for n, c in cs.items() if n.endswith("-youbot1") and n != "router-youbot1"}
        assert all(set(c["NetworkSettings"]["Networks"]) == {f"{PER_ROBOT_PROJECT}_youbot1"}
                   for c in y1.values()), {n: list(c["NetworkSettings"]["Networks"])
                                           for n, c in y1.items()}
        router = cs["router-youbot1"]
        site_net = f"{PER_ROBOT_PROJECT}_{SITE_NETWORK}"
        assert set(router["NetworkSettings"]["Networks"]) == {site_net,
                                                              f"{PER_ROBOT_PROJECT}_youbot1"}
        odom, agent = (CliSubscriber(key, tmp_path / f"cli{i}.err") for i, key in enumerate(
            [K.base_odom("youbot1"), K.agent_state("youbot1")]))
        subs.extend([odom, agent])
        wait_until(lambda: len(agent.on(K.agent_state("youbot1"))) >= 3, 120,
                   "youBot_1's agent state at the site (the observer's CLI)",
                   lambda: (tmp_path / "cli1.err").read_text()[-2000:])
        # Wait for youBot_1's base to move, so that "it stops" means something.
        wait_until(lambda: any(_speed(o) >= 0.02 for o in odom.on(K.base_odom("youbot1"))),
                   180, "youBot_1's base to move", step_s=0.5)
        run(["docker", "network", "disconnect", site_net, router["Id"]], timeout_s=60)
        t_cut = time.monotonic()
        time.sleep(CUT_S)
        during = [o for o in odom.on(K.base_odom("youbot1"), since=t_cut + 1.5)]
        states_during = agent.on(K.agent_state("youbot1"), since=t_cut + 0.5)
        run(["docker", "network", "connect", "--alias", "router-youbot1", site_net,
             router["Id"]], timeout_s=60)
        t_back = time.monotonic()
        assert during, "no odometry of youBot_1 at the site during the cut (the sim's)"
        assert max(_speed(o) for o in during) < 0.01, [_speed(o) for o in during]
        assert states_during == [], states_during[:3]
        wait_until(lambda: agent.on(K.agent_state("youbot1"), since=t_back), 120,
                   "youBot_1's agent state at the site again after the cut",
                   lambda: summary(containers(PER_ROBOT_PROJECT)))
        after = containers(PER_ROBOT_PROJECT)
        assert {n: after[n]["RestartCount"] for n in y1} == {n: c["RestartCount"]
                                                            for n, c in y1.items()}

    run_stack(PER_ROBOT_PROJECT, files, tmp_path, check)


def _speed(odometry: dict) -> float:
    """How fast a base moves, from an odometry sample (m/s, with a turn of 1 rad/s as 0.3)."""
    return (abs(odometry["v_long_mps"]) + abs(odometry["v_trans_mps"])
            + abs(odometry["omega_radps"]) * 0.3)
