"""`handover up --topology per-robot` as a real process: a router per robot, linked to the site
router, access control on each; and one robot's router cut off the site for 5 s."""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time

import pytest
from _support import ROOT, free_port, handover_children

from handover.access import credentials
from handover.processes import HEADLESS_TABLE
from protocol import codec
from protocol import messages as m
from protocol.keys import ROBOTS, Keys
from protocol.session import RouterUnreachable, ZenohSettings, open_session

K = Keys()
CUT_S = 5.0



def session(endpoint: str, who: str | None):
    creds = credentials(who) if who else {}
    return open_session(ZenohSettings(connect=(endpoint,), connect_timeout_s=20, **creds))


class Up:
    """`handover up --headless --topology per-robot --cut-uplink youbot1=5`; its output lines
    are kept, and the robot routers' endpoints read from them."""

    def __init__(self) -> None:
        self.site = f"tcp/127.0.0.1:{free_port()}"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "handover", "up", "--headless", "--topology", "per-robot",
             "--cut-uplink", f"youbot1={CUT_S:g}", "--listen", self.site, "--duration", "400"],
            cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self.log: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        self.routers: dict[str, str] = {}
        deadline = time.monotonic() + 30
        while len(self.routers) < len(ROBOTS) and time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=1)
            except queue.Empty:
                continue
            if found := re.search(r"(youbot\d)'s router listening on (tcp/\S+)", line):
                self.routers[found[1]] = found[2]
        assert set(self.routers) == set(ROBOTS), self.log

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.log.append(line.rstrip())
            self.lines.put(line)

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=40)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture(scope="module")
def up():
    u = Up()
    try:
        yield u
    finally:
        u.stop()
    assert u.proc.returncode == 0, "\n".join(u.log[-40:])


def alive_now(s) -> set[str]:
    return {str(r.ok.key_expr) for r in s.liveliness().get(K.alive_all, timeout=2) if r.ok}


def test_per_robot_routers_carry_the_task_with_access_control(up):
    want = {K.alive("router", "router")} | {K.alive(r, "router") for r in ROBOTS} | {
        K.alive(p.robot, p.service) for p in HEADLESS_TABLE}
    clocks, joints, phases = 0, set(), []
    with session(up.site, "observer") as obs:
        subs = {k: obs.declare_subscriber(k) for k in (K.clock, "coop/*/joints/state",
                                                         K.agent_state("youbot1"))}
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and not (
                clocks >= 10 and joints == set(ROBOTS) and len(set(phases)) >= 2):
            if subs[K.clock].try_recv() is not None:
                clocks += 1
            if (j := subs["coop/*/joints/state"].try_recv()) is not None:
                codec.decode_sample(m.JointState, j)
                joints.add(str(j.key_expr).split("/")[1])
            if (a := subs[K.agent_state("youbot1")].try_recv()) is not None:
                phase = codec.decode_sample(m.AgentState, a).phase
                if not phases or phases[-1] != phase:
                    phases.append(phase)
            time.sleep(0.005)
        deadline = time.monotonic() + 30
        while (alive := alive_now(obs)) < want and time.monotonic() < deadline:
            time.sleep(0.2)

        # Access control on youBot_1's own router: youbot1 publishes its own keys only, and
        # what passes reaches the site; no credentials, no session.
        got: list[str] = []
        marker = b"test_topology: not a tree"  # the servos publish real trees on these keys
        tree_sub = obs.declare_subscriber("coop/*/agent/tree", lambda s: got.append(
            str(s.key_expr)) if s.payload.to_bytes() == marker else None)
        with session(up.routers["youbot1"], "youbot1") as y1:
            time.sleep(1.0)  # the subscription reaches youBot_1's router
            for _ in range(3):
                for robot in ROBOTS:  # agent/tree: read by the dashboard only (not running)
                    y1.put(K.agent_tree(robot), marker)
                time.sleep(0.1)
            time.sleep(1.0)
        tree_sub.undeclare()
        with pytest.raises(RouterUnreachable):
            open_session(ZenohSettings(connect=(up.routers["youbot1"],),
                                       connect_timeout_s=0.5))
    assert clocks >= 10 and joints == set(ROBOTS)
    assert alive == want, (want - alive, alive - want)
    assert len(set(phases)) >= 2, f"youBot_1's servo stayed in its first phase: {phases}"
    assert set(got) == {K.agent_tree("youbot1")}, got


def _speed(o: m.Odometry) -> float:
    return abs(o.v_long_mps) + abs(o.v_trans_mps) + abs(o.omega_radps) * 0.3


def test_cutting_a_robot_router_off_for_5_s_stops_its_base_and_the_system_goes_on(up):
    # youBot_1's services stay up through the cut (no restart), so their pids do not change.
    before = _children(up.proc.pid)
    y1_services = {f"coop/alive/youbot1/{s}" for s in ("perception", "servo", "arm", "router")}
    with session(up.site, "observer") as obs, session(up.routers["youbot1"], "youbot1") as y1:
        odom = obs.declare_subscriber(K.base_odom("youbot1"))
        states = obs.declare_subscriber(K.agent_state("youbot1"))
        y1_clock = y1.declare_subscriber(K.clock)
        # Wait for youBot_1's base to move, so that "it stops" means something.
        deadline, moving = time.monotonic() + 120, 0.0
        while time.monotonic() < deadline and moving < 0.02:
            if (o := odom.try_recv()) is not None:
                moving = _speed(codec.decode_sample(m.Odometry, o))
            else:
                time.sleep(0.005)
        assert moving >= 0.02, "youBot_1's base never moved"
        alive_before = alive_now(obs)
        os.kill(up.proc.pid, signal.SIGUSR1)
        t_cut = time.monotonic()
        speeds, clock_during, states_during = [], 0, 0
        alive_during: set[str] = set()
        while time.monotonic() - t_cut < CUT_S - 0.5:
            while (o := odom.try_recv()) is not None:
                if time.monotonic() - t_cut > 1.5:  # deadman 0.3 s, then the base decelerates
                    speeds.append(_speed(codec.decode_sample(m.Odometry, o)))
            while y1_clock.try_recv() is not None:
                if time.monotonic() - t_cut > 0.5:
                    clock_during += 1
            while states.try_recv() is not None:
                if time.monotonic() - t_cut > 0.5:
                    states_during += 1
            if 2.0 < time.monotonic() - t_cut < 2.5 and not alive_during:
                alive_during = alive_now(obs) or {"(none)"}
            time.sleep(0.01)
        # After the cut: the clock reaches youBot_1's services again, their tokens come back.
        deadline, clock_after, alive_after = time.monotonic() + 30, 0, set()
        while time.monotonic() < deadline and not (clock_after >= 10
                                                   and alive_after >= y1_services):
            while y1_clock.try_recv() is not None:
                clock_after += 1
            alive_after = alive_now(obs)
            time.sleep(0.2)
        t_back = time.monotonic() - t_cut
        got_state = states.recv() is not None  # youBot_1's servo reaches the site again
    after = _children(up.proc.pid)
    assert any("cut off from the site router" in line for line in up.log), up.log[-20:]
    assert alive_before >= y1_services
    assert speeds and max(speeds) < 0.01, max(speeds, default=None)
    assert clock_during == 0 and states_during == 0, (clock_during, states_during)
    assert not alive_during & y1_services, alive_during
    assert clock_after >= 10 and alive_after >= y1_services, (clock_after, alive_after)
    assert got_state
    assert {k: v for k, v in after.items() if "youbot1" in k} == \
        {k: v for k, v in before.items() if "youbot1" in k}
    print(f"youBot_1 moving at {moving:.3f} before the cut; back after {t_back:.1f} s")


def _children(parent_pid: int) -> dict[str, int]:
    """``handover`` command line -> pid of each child of ``parent_pid``."""
    return {" ".join(args): pid for args, pid in handover_children(parent_pid)}


def test_bad_topology_arguments_are_refused():
    from handover.access import access_control
    from handover.launcher import UpConfig

    with pytest.raises(ValueError, match="--topology must be one of single, per-robot"):
        UpConfig(listen=("tcp/127.0.0.1:7447",), topology="mesh")
    with pytest.raises(ValueError, match="needs --topology per-robot"):
        UpConfig(listen=("tcp/127.0.0.1:7447",), cut_uplink=("youbot1", 5.0))
    with pytest.raises(ValueError, match="ROBOT=SECONDS"):
        UpConfig(listen=("tcp/127.0.0.1:7447",), topology="per-robot",
                 cut_uplink=("youbot3", 5.0))
    with pytest.raises(ValueError, match="both uplink_robot and site_zid"):
        access_control(K, uplink_robot="youbot1")
    with pytest.raises(ValueError, match="uplink_robot must be one of"):
        access_control(K, uplink_robot="sim", site_zid="1234")
    out = subprocess.run([sys.executable, "-m", "handover", "up", "--cut-uplink", "youbot1"],
                         cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "expected ROBOT=SECONDS" in out.stderr


def test_the_relay_cut_drops_connections_and_refuses_new_ones_until_it_ends():
    import socket

    from handover.relay import LinkRelay

    with socket.create_server(("127.0.0.1", 0)) as server, \
            LinkRelay("127.0.0.1", server.getsockname()[1]) as relay:
        client = socket.create_connection(("127.0.0.1", relay.port), timeout=2)
        peer, _ = server.accept()
        client.sendall(b"ping")
        assert peer.recv(4) == b"ping"
        relay.cut(1.0)
        peer.settimeout(2)
        assert peer.recv(4) == b""  # the site side sees the link drop
        again = socket.create_connection(("127.0.0.1", relay.port), timeout=2)
        again.settimeout(2)
        assert again.recv(4) == b""  # refused while cut
        time.sleep(1.1)
        back = socket.create_connection(("127.0.0.1", relay.port), timeout=2)
        peer2, _ = server.accept()
        back.sendall(b"pong")
        peer2.settimeout(2)
        assert peer2.recv(4) == b"pong"
        for s in (client, peer, again, back, peer2):
            s.close()


WHOLE_TASK_SEED = 2
"""A layout where the whole task succeeds (186.7 s of sim time with the single router, README
"The whole task"); youBot_1 says "view" at 105.3 s and hears "grasped" at 144.5 s."""
CUT_AT_S = 115.0
"""youBot_1 holds the cylinder out and waits for "grasped" (youBot_2 on its way to it)."""


@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_the_whole_task_runs_per_robot_through_a_5_s_cut_of_a_robot_router(tmp_path):
    """`handover eval --topology per-robot --fault cut:youbot1@115+5`: the sim, the judge
    and the site router in the eval, each robot's services behind a router of its own, in
    lockstep; youBot_1's router is cut off the site for 5 s in the middle of the handover, and
    the task goes on to the set-down once the link is back (nothing restarted)."""
    from sim_server.evaluate import EvalConfig, run_episodes
    from sim_server.faults import parse_fault

    config = EvalConfig(topology="per-robot",
                        faults=(parse_fault(f"cut:youbot1@{CUT_AT_S:g}+{CUT_S:g}"),))
    log = tmp_path / "children.log"
    (run,) = run_episodes([WHOLE_TASK_SEED], config, log_path=str(log))
    e = run.episode
    assert e.success, (e.failure, e.phases, log.read_text()[-3000:])
    assert e.faults == [f"cut:youbot1@{CUT_AT_S:g}+{CUT_S:g} at tick 3450 (115.00 s)"]
    assert e.restarts == {}
    # The cut came between youBot_1's "view" and youBot_2's "grasped": the words waited.
    assert e.milestones["view_sent"] < CUT_AT_S < e.milestones["grasped_sent"], e.milestones
