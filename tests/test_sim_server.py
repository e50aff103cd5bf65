"""The sim server on Zenoh: lockstep determinism, bad input, control, the robots' phases in
the status, and `handover up`."""

from __future__ import annotations

import logging
import math
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time

import pytest
import zenoh
from _support import ROOT, free_port, handover_children

from handover.access import PASSWORD_ENV, USER_ENV, identity_env
from handover.launcher import (
    RestartPolicy,
    Supervisor,
    UpConfig,
    child_command,
    child_extra_args,
)
from handover.processes import HEADLESS_TABLE, PROCESS_TABLE
from protocol import codec
from protocol import messages as m
from protocol.keys import ROBOTS
from protocol.session import RouterUnreachable, ZenohSettings, open_session, wait_matching
from sim_server.config import SimConfig
from sim_server.server import serve

RESPONDER = "youbot1/script"


class SimThread:
    """A sim server in a thread of this process, stopped on exit."""

    def __init__(self, settings: ZenohSettings, config: SimConfig) -> None:
        self.stop = threading.Event()
        self.error: BaseException | None = None

        def target():
            try:
                serve(config, settings, self.stop)
            except BaseException as exc:  # surfaced in the test thread
                self.error = exc

        self.thread = threading.Thread(target=target, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(30)
        assert not self.thread.is_alive(), "sim did not stop"
        if self.error:
            raise self.error


class Driver:
    """Plays the lockstep responder: sees each tick's truth, sends commands, acks the tick."""

    def __init__(self, session: zenoh.Session, keys) -> None:
        self.s, self.k = session, keys
        robot, service = RESPONDER.split("/")
        self.pubs = {key: session.declare_publisher(key, encoding=codec.JSON) for key in (
            keys.ack(robot, service), *keys.command_keys("youbot1"), *keys.command_keys("youbot2"),
            keys.control)}
        self.truth: queue.Queue[m.TruthWorld] = queue.Queue()
        self.status: queue.Queue[m.SimStatus] = queue.Queue()
        self._subs = [
            session.declare_subscriber(keys.truth_world, lambda s: self.truth.put(
                codec.decode_sample(m.TruthWorld, s))),
            session.declare_subscriber(keys.status, lambda s: self.status.put(
                codec.decode_sample(m.SimStatus, s))),
        ]

    def next_truth(self, timeout: float = 20.0) -> m.TruthWorld:
        return self.truth.get(timeout=timeout)

    def ready(self) -> None:
        """Wait until the sim subscribes to everything this driver sends."""
        assert wait_matching(list(self.pubs.values()), 10.0), "the sim never subscribed"

    def send(self, key: str, msg) -> None:
        codec.put_json(self.pubs[key], None, msg)

    def ack(self, t: m.TruthWorld) -> None:
        robot, service = RESPONDER.split("/")
        self.send(self.k.ack(robot, service),
                  m.LockstepAck(stamp=t.stamp, tick=t.tick, episode=t.episode))

    def status_where(self, predicate, timeout: float = 5.0) -> m.SimStatus:
        """The first status (oldest first) for which ``predicate`` holds."""
        deadline = time.monotonic() + timeout
        while True:
            st = self.status.get(timeout=max(0.01, deadline - time.monotonic()))
            if predicate(st):
                return st


def script(tick: int) -> list[tuple[str, m.Message]]:
    """A fixed command script: drive, strafe and turn youbot1; move youbot2's arm."""
    patterns = [(4.0, 4.0, 4.0, 4.0), (-3.0, 3.0, 3.0, -3.0), (-2.0, 2.0, -2.0, 2.0)]
    pattern = patterns[(tick // 20) % 3]
    # A new speed every tick, so a command applied one tick late changes the run.
    w = tuple(v * (1.0 + 0.5 * math.sin(tick)) for v in pattern)
    out: list[tuple[str, m.Message]] = [("youbot1/base", m.BaseCommand(
        stamp=tick / 30, wheel_speeds_radps=w))]
    if tick == 3:
        out.append(("youbot2/arm", m.ArmCommand(stamp=0.1, q_rad=(0.3, 0.2, -0.3, 0.2, 0.0))))
    return out


def run_episode(settings, config, ticks: int, *, bad_input_at: int | None = None):
    """Drive a lockstep sim through ``ticks`` ticks; return the truth of every tick."""
    keys = settings.keys
    truths = []
    with open_session(settings) as s:
        d = Driver(s, keys)
        time.sleep(0.3)
        with SimThread(settings, config):
            d.ready()
            for _ in range(ticks):
                t = d.next_truth()
                truths.append(t)
                if bad_input_at is not None and t.tick == bad_input_at:
                    send_bad_input(s, keys)
                for target, cmd in script(t.tick):
                    robot, what = target.split("/")
                    key = {"base": keys.base_cmd, "arm": keys.arm_cmd}[what](robot)
                    d.send(key, cmd)
                d.ack(t)
            status = d.status_where(lambda st: st.tick >= ticks)
    return truths, status


BAD_PAYLOADS = {
    "malformed": (b"{this is not json", codec.JSON),
    "wrong schema": (b'{"stamp": 0.0, "speeds": [1, 2, 3, 4]}', codec.JSON),
    "huge": (b"x" * (10 * 1024 * 1024), codec.JSON),
    "not json encoding": (b'{"stamp": 0.0}', zenoh.Encoding.TEXT_PLAIN),
}
OUT_OF_RANGE = {
    "base/cmd": b'{"stamp": 0.0, "wheel_speeds_radps": [1e9, 0, 0, 0]}',
    "arm/cmd": b'{"stamp": 0.0, "q_rad": [0.0, 0.0, 0.0, 7.0, 0.0]}',
    "gripper/cmd": b'{"stamp": 0.0, "opening_m": 0.5, "max_force_n": 5.0}',
}


def send_bad_input(s: zenoh.Session, keys) -> None:
    block = zenoh.CongestionControl.BLOCK  # the 10 MB payloads must not be dropped in transit
    for robot in ROBOTS:
        for key in keys.command_keys(robot):
            for payload, enc in BAD_PAYLOADS.values():
                s.put(key, payload, encoding=enc, congestion_control=block)
            s.put(key, OUT_OF_RANGE[key.split("/", 2)[2]], encoding=codec.JSON,
                  congestion_control=block)
    s.put(keys.control, b'{"command": "reset"}', encoding=codec.JSON)  # reset needs a seed
    s.put(keys.control, b'{"command": "explode"}', encoding=codec.JSON)


def lockstep_config(**kw) -> SimConfig:
    base = dict(mode="lockstep", seed=7, camera_hz=0.0, laser_hz=0.0,
                lockstep_responders=(RESPONDER,), status_period_s=0.2)
    base.update(kw)
    return SimConfig(**base)


def poses(t: m.TruthWorld):
    return (t.tick, {r: (v.base, v.arm_q_rad) for r, v in t.robots.items()},
            t.workpiece.position_m)


def test_lockstep_is_deterministic_and_bad_input_changes_nothing(client_settings):
    cfg = lockstep_config()
    a, status_a = run_episode(client_settings, cfg, 70)
    b, status_b = run_episode(client_settings, cfg, 70, bad_input_at=10)
    assert [t.tick for t in a] == list(range(70))
    # The script moved things: youbot1 drove, youbot2's arm turned.
    assert abs(a[-1].robots["youbot1"].base.x_m - a[0].robots["youbot1"].base.x_m) > 0.05 or \
        abs(a[-1].robots["youbot1"].base.y_m - a[0].robots["youbot1"].base.y_m) > 0.05
    assert abs(a[-1].robots["youbot2"].arm_q_rad[0] - 0.3) < 0.02
    # Same seed + same script -> the same truth, tick for tick; the bad input changed nothing.
    assert [poses(t) for t in a] == [poses(t) for t in b]
    assert status_a.invalid_messages == []
    counted = {c.key: c.count for c in status_b.invalid_messages}
    keys = client_settings.keys
    for robot in ROBOTS:
        for key in keys.command_keys(robot):
            assert counted.get(key) == len(BAD_PAYLOADS) + 1, (key, counted)
    assert counted[keys.control] == 2


def test_control_pause_resume_reset(client_settings):
    keys = client_settings.keys
    cfg = lockstep_config(seed=1)
    with open_session(client_settings) as s:
        d = Driver(s, keys)
        time.sleep(0.3)
        with SimThread(client_settings, cfg):
            d.ready()
            first = d.next_truth()
            for _ in range(5):
                t = d.next_truth() if _ else first
                d.ack(t)
            d.send(keys.control, m.SimControl(command="pause"))
            time.sleep(0.5)
            while not d.truth.empty():
                t = d.truth.get_nowait()
                d.ack(t)
            assert d.status_where(lambda st: st.paused).paused
            time.sleep(0.5)
            assert d.truth.empty(), "the sim stepped while paused"
            d.send(keys.control, m.SimControl(command="resume"))
            t = d.next_truth()
            assert t.tick >= 5
            d.send(keys.control, m.SimControl(command="reset", seed=99))
            d.ack(t)
            deadline = time.monotonic() + 10
            while True:
                t = d.next_truth()
                if t.episode != first.episode:
                    break
                d.ack(t)
                assert time.monotonic() < deadline
            assert t.tick == 0 and t.robots["youbot1"].base != first.robots["youbot1"].base
            st = d.status_where(lambda st: st.episode == t.episode)
            assert st.seed == 99 and not st.paused


def test_resume_until_a_tick_pauses_exactly_there_once_it_is_acked(client_settings):
    keys = client_settings.keys
    with open_session(client_settings) as s:
        d = Driver(s, keys)
        time.sleep(0.3)
        with SimThread(client_settings, lockstep_config(seed=1, start_paused=True)):
            d.ready()
            d.send(keys.control, m.SimControl(command="resume", pause_at_tick=12))
            t = d.next_truth()
            while t.tick < 12:
                d.ack(t)
                t = d.next_truth()
            assert t.tick == 12
            time.sleep(0.5)
            assert d.status_where(lambda st: st.tick == 12).paused is False  # awaits the ack
            d.ack(t)
            assert d.status_where(lambda st: st.paused).tick == 12
            time.sleep(0.5)
            assert d.truth.empty() or all(x.tick == 12 for x in list(d.truth.queue)), \
                "the sim stepped past the tick it was to pause at"
            d.send(keys.control, m.SimControl(command="resume"))
            while t.tick <= 12:
                t = d.next_truth()
            assert t.tick == 13
    for bad in ({"command": "pause", "pause_at_tick": 3}, {"command": "resume",
                                                            "pause_at_tick": True}):
        with pytest.raises(ValueError):
            m.SimControl(**bad)


def test_status_reports_the_robots_phases_and_failures(client_settings, caplog):
    caplog.set_level(logging.WARNING, logger="sim")
    keys = client_settings.keys
    cfg = lockstep_config(seed=2)  # nobody acks: the sim stays at tick 0, time 0
    with open_session(client_settings) as s:
        d = Driver(s, keys)
        agents = {r: s.declare_publisher(keys.agent_state(r), encoding=codec.JSON)
                  for r in ROBOTS}

        def state(robot, phase, failure=None, stamp=0.0, key_robot=None):
            codec.put_json(agents[key_robot or robot], None, m.AgentState(
                stamp=stamp, robot=robot, phase=phase, phase_since=stamp, failure=failure))

        time.sleep(0.3)
        with SimThread(client_settings, cfg):
            d.ready()
            assert wait_matching(list(agents.values()), 10.0)
            first = d.status_where(lambda st: True)
            assert first.agents == []
            state("youbot1", "wait_grasped")
            for _ in range(3):  # published every tick: logged once
                state("youbot2", "failed", "take: no grip after 3 tries")
            state("youbot1", "present", key_robot="youbot2")  # on the other robot's key
            st = d.status_where(lambda st: len(st.agents) == 2 and st.invalid_messages)
            assert st.agents == [
                m.AgentSummary(robot="youbot1", phase="wait_grasped"),
                m.AgentSummary(robot="youbot2", phase="failed",
                               failure="take: no grip after 3 tries")]
            assert {c.key: c.count for c in st.invalid_messages} == {keys.agent_state("youbot2"): 1}
            # A reset forgets them; a state stamped after the new clock predates the reset.
            d.send(keys.control, m.SimControl(command="reset", seed=3))
            st = d.status_where(lambda st: st.episode == first.episode + 1)
            assert st.agents == []
            state("youbot2", "failed", "take: no grip after 3 tries", stamp=42.0)
            state("youbot1", "init")
            st = d.status_where(lambda st: st.episode == first.episode + 1 and st.agents)
            assert st.agents == [m.AgentSummary(robot="youbot1", phase="init")]
    logged = [r.getMessage() for r in caplog.records if r.name == "sim" and "failed" in
              r.getMessage()]
    assert logged == ["youbot2 failed in take: no grip after 3 tries"]


def test_up_passes_the_link_faults_to_the_servos_only():
    cfg = UpConfig(listen=(), child_args={"sim": ("--seed", "3")}, link_loss=0.25,
                   link_delay_s=0.1, link_seed=8)
    servos = [p for p in PROCESS_TABLE if p.service == "servo"]
    assert [p.robot for p in servos] == ["youbot1", "youbot2"]
    for spec in PROCESS_TABLE:
        cmd = child_command(spec, cfg)[3:]  # after `python -m handover`
        if spec in servos:
            assert cmd == [*spec.argv, "--link-loss", "0.25", "--link-delay", "0.1",
                           "--link-seed", "8"]
        elif spec.name == "sim":
            assert cmd == ["sim", "--mode", "realtime", "--seed", "3"]
        elif spec.name == "dashboard":
            assert cmd == [*spec.argv, "--allow-control", "--port", "8080"]
        else:
            assert cmd == list(spec.argv)
    # In lockstep the sim awaits every servo's and arm's ack, and every robot service acks.
    lock = UpConfig(listen=(), sim_mode="lockstep")
    for spec in PROCESS_TABLE:
        cmd = child_command(spec, lock)[3:]
        if spec.name == "sim":
            assert cmd == ["sim", "--mode", "lockstep", *[
                x for r in ("youbot1/servo", "youbot1/arm", "youbot2/servo", "youbot2/arm")
                for x in ("--lockstep-responder", r)]]
        elif spec.robot in ROBOTS:
            assert cmd == [*spec.argv, "--lockstep"]
    with pytest.raises(ValueError, match="--sim-mode"):
        UpConfig(listen=(), sim_mode="fast")
    # A perfect link (the default) adds nothing.
    assert all(child_extra_args(p, UpConfig(listen=())) == () for p in HEADLESS_TABLE
               if p.name != "sim")
    for loss, delay, what in [(1.0, 0.0, "--link-loss"), (-0.5, 0.0, "--link-loss"),
                              (math.nan, 0.0, "--link-loss"), (0.0, -1.0, "--link-delay"),
                              (0.0, math.inf, "--link-delay")]:
        with pytest.raises(ValueError, match=what):
            UpConfig(listen=(), link_loss=loss, link_delay_s=delay)


def test_the_sims_invalid_counters_stay_bounded_whatever_keys_arrive():
    """300 invalid messages on distinct ack keys (they grew coop/sim/status past its 256 KiB
    limit before): at most MAX_KEYS counters, every message still counted."""
    from sim_server.server import InvalidLog

    inv = InvalidLog()
    inv.add("coop/youbot1/base/cmd", "not JSON")
    for i in range(300):
        inv.add(f"coop/sim/ack/x{i}/servo", "bad ack")
    report = inv.report()
    assert len(report) == InvalidLog.MAX_KEYS and inv.total == 301
    other = next(c for c in report if c.key == InvalidLog.OTHER_KEYS)
    assert other.count == 301 - (InvalidLog.MAX_KEYS - 1)
    assert other.last_reason == "coop/sim/ack/x299/servo: bad ack"
    assert sum(len(c.model_dump_json()) for c in report) < 16 * 1024


def test_supervisor_restarts_a_dead_service_with_back_off_and_a_bound():
    sup = Supervisor(RestartPolicy(max_restarts=3, first_backoff_s=0.5, max_backoff_s=1.5))
    verdicts = [sup.on_exit("servo-youbot1", -9) for _ in range(4)]
    assert [v.action for v in verdicts] == ["restart", "restart", "restart", "stop"]
    assert [v.delay_s for v in verdicts[:3]] == [0.5, 1.0, 1.5]
    assert verdicts[0].message == "servo-youbot1 was killed by signal 9: restart 1/3 in 0.5 s"
    assert "after 3 restart(s)" in verdicts[3].message
    assert sup.on_exit("arm-youbot2", 1).action == "restart"  # counted per child
    assert sup.summary() == " · restarts: arm-youbot2 1, servo-youbot1 3"
    sim = sup.on_exit("sim", -9)  # the sim owns the episode: its death ends the run
    assert sim.action == "stop" and "the episode ends" in sim.message
    assert sup.on_exit("record", 0).action == "done"  # a clean exit is not restarted
    assert Supervisor().summary() == ""
    timed = Supervisor(RestartPolicy(first_backoff_s=1.0))  # restarts due after the back-off
    spec = next(p for p in HEADLESS_TABLE if p.name == "arm-youbot1")
    assert timed.exited(spec, -9, now_s=10.0).action == "restart"
    assert timed.due(10.5) == [] and timed.due(11.0) == [spec] and timed.due(12.0) == []
    with pytest.raises(ValueError):
        RestartPolicy(max_restarts=-1)
    with pytest.raises(ValueError):
        RestartPolicy(first_backoff_s=5.0, max_backoff_s=1.0)


def _child_pid(parent_pid: int, *argv: str) -> int | None:
    """The pid of ``parent_pid``'s child running ``handover ARGV...``."""
    return next((pid for args, pid in handover_children(parent_pid)
                 if args[:len(argv)] == list(argv)), None)


def test_handover_up_headless_runs_the_sim(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "handover", "up", "--headless", "--listen", endpoint,
         "--duration", "90", "--record", str(tmp_path / "run.mcap")], cwd=ROOT, env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    try:
        seen: dict[str, list] = {"clock": [], "joints": set(), "odom": set()}
        observer = identity_env("observer")
        with open_session(ZenohSettings(connect=(endpoint,), connect_timeout_s=20,
                                        user=observer[USER_ENV],
                                        password=observer[PASSWORD_ENV])) as s:
            subs = [s.declare_subscriber(k) for k in ("coop/sim/clock", "coop/*/joints/state",
                                                       "coop/*/base/odom")]
            deadline = time.monotonic() + 90
            while time.monotonic() < deadline and not (
                    len(seen["clock"]) >= 10 and len(seen["joints"]) == 2
                    and len(seen["odom"]) == 2):
                if (c := subs[0].try_recv()) is not None:
                    seen["clock"].append(codec.decode_sample(m.Clock, c).stamp)
                if (j := subs[1].try_recv()) is not None:
                    codec.decode_sample(m.JointState, j)
                    seen["joints"].add(str(j.key_expr).split("/")[1])
                if (o := subs[2].try_recv()) is not None:
                    codec.decode_sample(m.Odometry, o)
                    seen["odom"].add(str(o.key_expr).split("/")[1])
                time.sleep(0.005)
            for sub in subs:  # read no more: a full, unread FIFO would hold the session up
                sub.undeclare()
            want = {"coop/alive/router/router", "coop/alive/observer/record"} | {
                f"coop/alive/{p.robot}/{p.service}" for p in HEADLESS_TABLE}
            deadline = time.monotonic() + 30
            while True:  # every child declares its token once it is up
                alive = {str(r.ok.key_expr)
                         for r in s.liveliness().get("coop/alive/**", timeout=2)}
                if alive >= want or time.monotonic() > deadline:
                    break
                time.sleep(0.2)
            # The embedded router applies access control: no credentials, no session.
            with pytest.raises(RouterUnreachable):
                open_session(ZenohSettings(connect=(endpoint,), connect_timeout_s=0.5))
            # kill -9 of a robot service: `up` restarts it, and it comes back on the bus.
            victim = _child_pid(proc.pid, "arm", "--robot", "youbot1")
            assert victim is not None
            os.kill(victim, 9)
            token, back = "coop/alive/youbot1/arm", None
            deadline, gone = time.monotonic() + 40, False
            while time.monotonic() < deadline:
                now = {str(r.ok.key_expr) for r in s.liveliness().get(token, timeout=2)}
                gone = gone or token not in now
                back = _child_pid(proc.pid, "arm", "--robot", "youbot1")
                if gone and token in now and back not in (None, victim):
                    break
                time.sleep(0.2)
            # SIGSTOP of a consumer (youBot_1's perception, which takes both image streams):
            # the producer goes on, and the clock still reaches the observer.
            stopped = _child_pid(proc.pid, "perception", "--robot", "youbot1")
            assert stopped is not None
            clock = s.declare_subscriber("coop/sim/clock")
            os.kill(stopped, signal.SIGSTOP)
            try:
                during, t_stop = [], time.monotonic()
                while time.monotonic() - t_stop < 6.0:
                    if (c := clock.try_recv()) is not None:
                        during.append(time.monotonic())
                    else:
                        time.sleep(0.005)
            finally:
                os.kill(stopped, signal.SIGCONT)
            clock.undeclare()
            ends = [*during, time.monotonic()]
            gaps = [b - a for a, b in zip([t_stop, *during], ends, strict=True)]
        assert alive == want
        assert len(during) >= 30 and max(gaps) < 2.0, (len(during), max(gaps))
        assert gone and back not in (None, victim), "the killed arm service did not come back"
        assert len(seen["clock"]) >= 10, seen
        assert seen["clock"] == sorted(seen["clock"]) and seen["clock"][-1] > seen["clock"][0]
        assert seen["joints"] == {"youbot1", "youbot2"} and seen["odom"] == seen["joints"]
    finally:
        proc.send_signal(2)  # Ctrl-C
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    assert "sim " in out and "router listening" in out and "stopping" in out
    assert "arm-youbot1 was killed by signal 9: restart 1/5 in 1 s" in out, out[-3000:]
    assert "restarts: arm-youbot1 1" in out, out[-3000:]
    # --record: one more child, recording as an observer; the file is finished on Ctrl-C.
    from handover.record import read_recording

    recorded = {key for key, _, _ in read_recording(tmp_path / "run.mcap")}
    assert {"coop/sim/clock", "coop/youbot1/joints/state", "coop/youbot2/base/odom"} <= recorded


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_handover_up_beside_busy_processes_gets_both_robots_past_their_first_arm_goal():
    """A realtime run that falls behind the wall clock is a slower run, not a broken one: with
    two busy processes taking the machine's cores, both robots' first arm goal (youBot_2's goes
    via the transit pose, 38 waypoints) is done, not timed out."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    burners = [subprocess.Popen([sys.executable, "-c", "import time\nend = time.time() + 200\n"
                                 "while time.time() < end: pass"])
               for _ in range(2)]
    try:
        out = subprocess.run(
            [sys.executable, "-m", "handover", "up", "--headless", "--listen", endpoint,
             "--seed", "3", "--duration", "45"], cwd=ROOT, env=env, capture_output=True,
            text=True, timeout=200).stdout
    finally:
        for b in burners:
            b.kill()
            b.wait()
    for robot in ("youbot1", "youbot2"):
        assert re.search(rf"{robot}\.arm: goal 1 search: done at", out), out[-4000:]
    assert "failed in init" not in out, out[-4000:]
