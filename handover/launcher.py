"""``handover up``: an embedded router and every process of the table as children.

Each child's output is prefixed with its name. Everything stops on Ctrl-C (SIGINT), SIGTERM,
after ``--duration`` seconds, or when the sim exits: the children get SIGTERM, then SIGKILL
after a grace period, and the router closes last. Any other child that dies (an exit code
other than 0, or a signal) is restarted after a back-off, at most ``max_restarts`` times
(:class:`Supervisor`, as compose's ``restart: on-failure``); each restart is logged and
counted on the progress line. One more death of it stops everything.

``--link-loss P`` and ``--link-delay S`` (:func:`add_link_arguments`; also taken by
``handover eval``) make the link between the robots lossy and slow: they go to the two servo
processes only, as ``--link-loss P --link-delay S``, and only when one of them is not zero.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from protocol import codec
from protocol import messages as m
from protocol.handover import link_fault_args
from protocol.keys import ROBOTS, Keys
from protocol.session import ENV

from .access import identity_env, write_users_file
from .processes import PROCESS_TABLE, ProcessSpec
from .relay import LinkRelay
from .router import Uplink, free_loopback_endpoint, open_router

GRACE_S = 5.0


@dataclass(frozen=True)
class RestartPolicy:
    """How `up` restarts a child that died: after ``first_backoff_s``, doubling each time up
    to ``max_backoff_s``, at most ``max_restarts`` times per child in a run."""

    max_restarts: int = 5
    first_backoff_s: float = 1.0
    max_backoff_s: float = 10.0

    def __post_init__(self) -> None:
        if self.max_restarts < 0 or not 0.0 <= self.first_backoff_s <= self.max_backoff_s:
            raise ValueError(f"invalid restart policy {self}")

    def backoff_s(self, restarts_so_far: int) -> float:
        """The wait before restart number ``restarts_so_far + 1``."""
        return min(self.max_backoff_s, self.first_backoff_s * 2.0 ** restarts_so_far)


ESSENTIAL = ("sim",)
"""Children whose exit ends the run: the sim owns the episode (its death ends it)."""


@dataclass(frozen=True)
class Verdict:
    """What :meth:`Supervisor.on_exit` decided for a child that exited."""

    action: str
    """"restart" (after ``delay_s``), "stop" (everything) or "done" (a clean exit: left out)."""
    message: str
    delay_s: float = 0.0


class Supervisor:
    """The restart decisions of `handover up` (pure logic; :func:`run_up` does the I/O)."""

    def __init__(self, policy: RestartPolicy | None = None) -> None:
        self.policy = policy if policy is not None else RestartPolicy()
        self.restarts: dict[str, int] = {}
        self._due: list[tuple[float, ProcessSpec]] = []  # restarts waiting for their back-off

    def exited(self, spec: ProcessSpec, returncode: int, now_s: float) -> Verdict:
        """:meth:`on_exit` for ``spec``, its restart (if any) due at monotonic ``now_s`` plus
        the back-off (:meth:`due`)."""
        verdict = self.on_exit(spec.name, returncode)
        if verdict.action == "restart":
            self._due.append((now_s + verdict.delay_s, spec))
        return verdict

    def due(self, now_s: float) -> list[ProcessSpec]:
        """The children whose back-off has run out by ``now_s``, to start again (each once)."""
        ready = [d for d in self._due if d[0] <= now_s]
        self._due = [d for d in self._due if d[0] > now_s]
        return [spec for _, spec in ready]

    def on_exit(self, name: str, returncode: int) -> Verdict:
        how = f"was killed by signal {-returncode}" if returncode < 0 else \
            f"exited with code {returncode}"
        if name in ESSENTIAL:
            return Verdict("stop", f"{name} {how}: the episode ends; stopping everything")
        if returncode == 0:
            return Verdict("done", f"{name} {how}")
        n = self.restarts.get(name, 0)
        if n >= self.policy.max_restarts:
            return Verdict("stop", f"{name} {how} after {n} restart(s) (at most "
                                   f"{self.policy.max_restarts}): stopping everything")
        self.restarts[name] = n + 1
        delay = self.policy.backoff_s(n)
        return Verdict("restart", f"{name} {how}: restart {n + 1}/{self.policy.max_restarts} "
                                  f"in {delay:g} s", delay)

    def summary(self) -> str:
        """" · restarts: name n, ..." for the progress line ("" before any)."""
        if not self.restarts:
            return ""
        return " · restarts: " + ", ".join(f"{k} {v}" for k, v in sorted(self.restarts.items()))


@dataclass(frozen=True)
class UpConfig:
    """Everything `handover up` needs, built once from the command line."""

    listen: tuple[str, ...]
    config_file: str | None = None
    root: str = "coop"
    duration_s: float | None = None
    headless: bool = False
    child_args: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Extra arguments per process name, e.g. {"sim": ("--seed", "3")}."""
    link_loss: float = 0.0
    """Probability that a message on the robots' link is lost, 0 <= P < 1 (to the servos)."""
    link_delay_s: float = 0.0
    """Delay of every message on the robots' link, s >= 0 (to the servos)."""
    link_seed: int = 0
    """Seeds the link's impairment (to the servos)."""
    dashboard_port: int = 8080
    """The dashboard's web port (it binds to 127.0.0.1 and allows the controls)."""
    sim_mode: str = "realtime"
    """The sim's clock: "realtime", or "lockstep" (the sim then awaits the servos' and arms'
    acks every tick, and every robot service runs with ``--lockstep``)."""
    access_control: bool = True
    """The embedded router authenticates every session and applies the access-control list
    of :mod:`handover.access`; each child gets its identity's credentials."""
    record_path: str | None = None
    """Also run ``handover record <record_path>`` (every message to MCAP)."""
    restart: RestartPolicy = field(default_factory=RestartPolicy)
    """How a child that dies is restarted (:class:`Supervisor`)."""
    topology: str = "single"
    """"single": every process is a client of the one router. "per-robot": each robot's
    services are clients of a router of the robot's own, which links to the site router (the
    sim's, the dashboard's) as a router, through a loopback relay (:class:`LinkRelay`)."""
    cut_uplink: tuple[str, float] | None = None
    """(robot, seconds): on SIGUSR1, cut that robot's router's link to the site router for
    that long (per-robot topology only)."""

    def __post_init__(self) -> None:
        if self.topology not in TOPOLOGIES:
            raise ValueError(f"--topology must be one of {', '.join(TOPOLOGIES)}, "
                             f"got {self.topology!r}")
        if self.cut_uplink is not None:
            robot, seconds = self.cut_uplink
            if self.topology != "per-robot":
                raise ValueError("--cut-uplink needs --topology per-robot")
            if robot not in ROBOTS or not seconds > 0:
                raise ValueError(f"--cut-uplink must be ROBOT=SECONDS with ROBOT one of "
                                 f"{', '.join(ROBOTS)} and SECONDS > 0, got "
                                 f"{robot}={seconds}")
        link_fault_args(self.link_loss, self.link_delay_s, self.link_seed)  # ValueError if bad
        if self.sim_mode not in ("realtime", "lockstep"):
            raise ValueError(f"--sim-mode must be realtime or lockstep, got {self.sim_mode!r}")
        if not 1 <= self.dashboard_port <= 65535:
            raise ValueError(f"--dashboard-port must be in 1..65535, got {self.dashboard_port}")

    @property
    def dashboard_url(self) -> str:
        return f"http://127.0.0.1:{self.dashboard_port}"


TOPOLOGIES = ("single", "per-robot")
"""What `handover up --topology` takes (:attr:`UpConfig.topology`)."""

DASHBOARD = "dashboard"
"""The dashboard's process name: `up` gives it ``--allow-control --port <dashboard_port>``."""
LINK_SERVICE = "servo"
"""The service that owns the link between the robots and takes the link-fault flags."""


def selected(config: UpConfig, table: Sequence[ProcessSpec] = PROCESS_TABLE) -> list[ProcessSpec]:
    """The processes `up` starts under ``config``."""
    return [p for p in table if not (config.headless and p.gui)]


def handover_command(argv: Sequence[str]) -> list[str]:
    """``handover ARGV...`` as this interpreter runs it (no need for the script on PATH)."""
    return [sys.executable, "-m", "handover", *argv]


def child_extra_args(spec: ProcessSpec, config: UpConfig) -> tuple[str, ...]:
    """The arguments `up` adds to ``spec.argv``: its ``child_args``, the servos' link faults."""
    extra = tuple(config.child_args.get(spec.name, ()))
    if spec.name == "sim":
        extra = ("--mode", config.sim_mode, *extra)
        if config.sim_mode == "lockstep":
            for p in PROCESS_TABLE:
                if p.lockstep_responder:
                    extra += ("--lockstep-responder", p.lockstep_responder)
    elif config.sim_mode == "lockstep" and spec.robot in ROBOTS:
        extra += ("--lockstep",)
    if spec.service == LINK_SERVICE:
        extra += link_fault_args(config.link_loss, config.link_delay_s, config.link_seed)
    if spec.name == DASHBOARD:
        extra += ("--allow-control", "--port", str(config.dashboard_port))
    return extra


def child_command(spec: ProcessSpec, config: UpConfig) -> list[str]:
    """The command `up` runs for ``spec``."""
    return handover_command([*spec.argv, *child_extra_args(spec, config)])


class Console:
    """The terminal of `handover up`: the children's prefixed lines, and below them one
    progress line (:meth:`progress`) that is redrawn in place on a terminal; elsewhere (a pipe,
    a log file) the progress is printed as an ordinary line when the phases change, and at
    most every ``every_s`` seconds otherwise."""

    def __init__(self, sink=None, *, tty: bool | None = None, every_s: float = 10.0) -> None:
        self.sink = sink if sink is not None else sys.stdout
        self.tty = bool(getattr(self.sink, "isatty", lambda: False)()) if tty is None else tty
        self.every_s = every_s
        self.lock = threading.Lock()
        self._status = ""
        self._printed: tuple[str, float] = ("", -math.inf)

    def line(self, text: str) -> None:
        with self.lock:
            if self.tty and self._status:
                self.sink.write("\r\x1b[K")
            self.sink.write(text + "\n")
            if self.tty and self._status:
                self.sink.write(self._status)
            self.sink.flush()

    def progress(self, text: str, key: str = "") -> None:
        """Show ``text`` as the progress line; ``key`` (e.g. the phases) marks a change that
        is printed at once off a terminal."""
        with self.lock:
            self._status = text
            if self.tty:
                self.sink.write("\r\x1b[K" + text)
                self.sink.flush()
                return
            now = time.monotonic()
            if key != self._printed[0] or now - self._printed[1] >= self.every_s:
                self._printed = (key, now)
                self.sink.write(text + "\n")
                self.sink.flush()

    def close(self) -> None:
        with self.lock:
            if self.tty and self._status:
                self.sink.write("\n")
                self.sink.flush()
            self._status = ""


def progress_line(status: m.SimStatus) -> tuple[str, str]:
    """(the progress line, its phases key) of a sim status: each robot's phase, sim time,
    real-time factor."""
    phases = " · ".join(f"{a.robot} {a.phase}" + (" (failed)" if a.failure else "")
                        for a in status.agents) or "no robot phase yet"
    paused = " · paused" if status.paused else ""
    return (f"progress | {phases} · sim {status.stamp:.1f} s · RTF "
            f"{status.real_time_factor:.2f} · episode {status.episode} seed {status.seed}"
            f"{paused}", phases)


def _pump(name: str, stream, width: int, console: Console) -> None:
    for raw in iter(stream.readline, b""):
        line = raw.decode(errors="replace").rstrip("\n")
        console.line(f"{name:<{width}} | {line}")
    stream.close()


def child_env(connect: Sequence[str], root: str) -> dict[str, str]:
    """The environment of a child: connect to the router as a client under ``root``."""
    env = dict(os.environ)
    env[ENV["mode"]] = "client"
    env[ENV["connect"]] = ",".join(e.replace("0.0.0.0", "127.0.0.1") for e in connect)
    env[ENV["root"]] = root
    env.pop(ENV["listen"], None)
    # Each child's identity is given by `up` (or none): never the caller's own credentials.
    env.pop(ENV["user"], None)
    env.pop(ENV["password"], None)
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


class Children:
    """Child processes with prefixed output; stopped (SIGTERM, then SIGKILL) on exit."""

    def __init__(self, env: dict[str, str], *, sink=None, width: int = 16,
                 console: Console | None = None) -> None:
        self.env = env
        self.console = console if console is not None else Console(sink, tty=False)
        self.width = width
        self.procs: list[tuple[ProcessSpec, subprocess.Popen]] = []

    def say(self, msg: str) -> None:
        self.console.line(f"{'up':<{self.width}} | {msg}")

    def start(self, spec: ProcessSpec, extra: Sequence[str] = (),
              env: dict[str, str] | None = None) -> subprocess.Popen:
        """Start ``spec`` with ``extra`` arguments; ``env`` adds to the children's env."""
        cmd = handover_command([*spec.argv, *extra])
        proc = subprocess.Popen(cmd, env={**self.env, **(env or {})}, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)
        threading.Thread(target=_pump, args=(spec.name, proc.stdout, self.width, self.console),
                         daemon=True).start()
        self.procs.append((spec, proc))
        self.say(f"started {spec.name} (pid {proc.pid}): handover {' '.join(cmd[3:])}")
        return proc

    def exited(self) -> list[tuple[ProcessSpec, int]]:
        """The children that have exited, with their codes."""
        return [(s, p.returncode) for s, p in self.procs if p.poll() is not None]

    def reap(self) -> list[tuple[ProcessSpec, int]]:
        """The children that have exited since the last call, with their codes; they are
        forgotten (a restart starts them again)."""
        gone = [(s, p) for s, p in self.procs if p.poll() is not None]
        self.procs = [sp for sp in self.procs if sp not in gone]
        return [(s, p.returncode) for s, p in gone]

    def stop(self) -> None:
        alive = [(s, p) for s, p in self.procs if p.poll() is None]
        for _, proc in alive:
            proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + GRACE_S
        for spec, proc in alive:
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.say(f"{spec.name} ignored SIGTERM for {GRACE_S:g} s: killing it")
                proc.kill()
                proc.wait()

    def __enter__(self) -> Children:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def open_robot_routers(stack: contextlib.ExitStack, site_router, site_endpoint: str,
                       users_file: str | None, keys: Keys
                       ) -> tuple[dict[str, str], dict[str, LinkRelay]]:
    """The per-robot topology's routers, entered on ``stack``: for each robot a router on a
    free loopback port (with the access control of ``users_file``, if any) that links, as a
    router, to ``site_router`` (listening on ``site_endpoint``) through a :class:`LinkRelay`,
    and holds the liveliness token ``<root>/alive/<robot>/router``. Returns each robot's
    router endpoint (what its services connect to) and its relay (what cuts the link)."""
    site_zid = str(site_router.info.zid())
    connect: dict[str, str] = {}
    relays: dict[str, LinkRelay] = {}
    for robot in ROBOTS:
        relay = stack.enter_context(LinkRelay.to_endpoint(site_endpoint))
        endpoint = free_loopback_endpoint()
        r = stack.enter_context(open_router([endpoint], users_file=users_file, keys=keys,
                                            uplink=Uplink(robot, relay.endpoint, site_zid)))
        stack.enter_context(r.liveliness().declare_token(keys.alive(robot, "router")))
        connect[robot], relays[robot] = endpoint, relay
    return connect, relays


def run_up(config: UpConfig, sink=None) -> int:
    """Run the system until stopped; return the exit code (0 unless the sim failed, or a child
    died more often than the restart policy allows)."""
    specs = selected(config)
    width = max(len(s.name) for s in [*specs, ProcessSpec("record", ())])
    stop = threading.Event()

    def on_signal(signum, _frame):
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    code = 0
    keys = Keys(config.root)
    console = Console(sink)
    latest: list[bytes] = []  # the latest sim status, kept by the subscriber's callback

    def on_status(sample) -> None:  # no Zenoh calls here: keep the bytes for the loop
        latest[:] = [sample.payload.to_bytes()]

    tmp = tempfile.TemporaryDirectory(prefix="handover-up-")
    users_file = write_users_file(tmp.name) if config.access_control else None
    if config.record_path is not None:
        specs = [*specs, ProcessSpec("record", ("record", config.record_path))]
    cut_requests: list[int] = []  # SIGUSR1s not yet acted on (the loop cuts the uplink)
    if config.cut_uplink is not None:
        previous[signal.SIGUSR1] = signal.signal(
            signal.SIGUSR1, lambda _s, _f: cut_requests.append(1))
    try:
        with tmp, open_router(config.listen, config_file=config.config_file,
                              users_file=users_file, keys=keys) as router, \
                router.liveliness().declare_token(keys.alive("router", "router")), \
                router.declare_subscriber(keys.status, on_status), \
                contextlib.ExitStack() as robot_routers, \
                Children(child_env(config.listen, config.root), width=width,
                         console=console) as children:
            acl = "with access control" if users_file else "without access control"
            children.say(f"router listening on {', '.join(config.listen)} ({acl})")
            connect: dict[str, str] = {}  # robot -> its router's endpoint (per-robot)
            relays: dict[str, LinkRelay] = {}
            if config.topology == "per-robot":
                connect, relays = open_robot_routers(robot_routers, router, config.listen[0],
                                                     users_file, keys)
                for robot in ROBOTS:
                    children.say(f"{robot}'s router listening on {connect[robot]} ({acl}), "
                                 f"linked to the site router through {relays[robot].endpoint}")
            cuts_until: dict[str, float] = {}

            def start(spec: ProcessSpec) -> None:
                env = identity_env(spec.identity) if users_file else {}
                if spec.robot in connect:
                    env = {**env, ENV["connect"]: connect[spec.robot]}
                children.start(spec, child_extra_args(spec, config), env)

            for spec in specs:
                start(spec)
            supervisor = Supervisor(config.restart)
            if any(s.name == DASHBOARD for s in specs):
                children.say(f"dashboard: {config.dashboard_url}")
            deadline = None if config.duration_s is None else time.monotonic() + config.duration_s
            while not stop.is_set():
                if deadline is not None and time.monotonic() >= deadline:
                    children.say(f"--duration {config.duration_s:g} s reached")
                    break
                for spec, rc in children.reap():
                    verdict = supervisor.exited(spec, rc, time.monotonic())
                    children.say(verdict.message)
                    if verdict.action == "stop":
                        code = rc if rc >= 0 else 1
                        stop.set()
                for spec in supervisor.due(time.monotonic()):
                    if not stop.is_set():
                        start(spec)
                while cut_requests and config.cut_uplink is not None:
                    cut_requests.pop()
                    robot, seconds = config.cut_uplink
                    relays[robot].cut(seconds)
                    cuts_until[robot] = time.monotonic() + seconds
                    children.say(f"SIGUSR1: {robot}'s router cut off from the site router "
                                 f"for {seconds:g} s")
                for robot, until in list(cuts_until.items()):
                    if time.monotonic() >= until:
                        del cuts_until[robot]
                        children.say(f"{robot}'s link to the site router is back")
                if latest:
                    try:
                        line, key = progress_line(codec.decode(m.SimStatus, latest.pop()))
                        restarts = supervisor.summary()
                        console.progress(line + restarts, key + restarts)
                    except (codec.DecodeError, IndexError):
                        pass  # a bad status is the sim's problem; the progress line waits
                stop.wait(0.2)
            console.close()
            children.say("stopping")
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return code
