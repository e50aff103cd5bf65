"""``handover up``: an embedded router and every process of the table as children.

Each child's output is prefixed with its name. Everything stops on Ctrl-C (SIGINT), SIGTERM,
after ``--duration`` seconds, or when a child exits with an error: the children get SIGTERM,
then SIGKILL after a grace period, and the router closes last.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from .keys import Keys
from .processes import PROCESS_TABLE, ProcessSpec
from .router import open_router
from .session import ENV

GRACE_S = 5.0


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


def selected(config: UpConfig, table: Sequence[ProcessSpec] = PROCESS_TABLE) -> list[ProcessSpec]:
    """The processes `up` starts under ``config``."""
    return [p for p in table if not (config.headless and p.gui)]


def child_command(spec: ProcessSpec, config: UpConfig) -> list[str]:
    return [sys.executable, "-m", "protocol", *spec.argv, *config.child_args.get(spec.name, ())]


def _pump(name: str, stream, width: int, lock: threading.Lock) -> None:
    for raw in iter(stream.readline, b""):
        line = raw.decode(errors="replace").rstrip("\n")
        with lock:
            sys.stdout.write(f"{name:<{width}} | {line}\n")
            sys.stdout.flush()
    stream.close()


def run_up(config: UpConfig) -> int:
    """Run the system until stopped; return the exit code (0 unless a child failed)."""
    specs = selected(config)
    width = max(len(s.name) for s in [*specs, ProcessSpec("up", ())])
    lock = threading.Lock()
    stop = threading.Event()

    def on_signal(signum, _frame):
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    env = dict(os.environ)
    env[ENV["mode"]] = "client"
    env[ENV["connect"]] = ",".join(e.replace("0.0.0.0", "127.0.0.1") for e in config.listen)
    env[ENV["root"]] = config.root
    env.pop(ENV["listen"], None)
    env.setdefault("PYTHONUNBUFFERED", "1")

    def say(msg: str) -> None:
        with lock:
            print(f"{'up':<{width}} | {msg}", flush=True)

    children: list[tuple[ProcessSpec, subprocess.Popen]] = []
    code = 0
    try:
        with open_router(config.listen, config_file=config.config_file) as router, \
                router.liveliness().declare_token(Keys(config.root).alive("router", "router")):
            say(f"router listening on {', '.join(config.listen)}")
            for spec in specs:
                proc = subprocess.Popen(
                    child_command(spec, config), env=env, stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
                threading.Thread(target=_pump, args=(spec.name, proc.stdout, width, lock),
                                 daemon=True).start()
                children.append((spec, proc))
                say(f"started {spec.name} (pid {proc.pid}): handover {' '.join(spec.argv)}")
            deadline = None if config.duration_s is None else time.monotonic() + config.duration_s
            while not stop.is_set():
                if deadline is not None and time.monotonic() >= deadline:
                    say(f"--duration {config.duration_s:g} s reached")
                    break
                for spec, proc in children:
                    rc = proc.poll()
                    if rc is not None:
                        say(f"{spec.name} exited with code {rc}; stopping everything")
                        code = rc or 1
                        stop.set()
                stop.wait(0.2)
            say("stopping")
            _stop_children(children, say)
    finally:
        _stop_children(children, say)
        for s, handler in previous.items():
            signal.signal(s, handler)
    return code


def _stop_children(children, say) -> None:
    alive = [(s, p) for s, p in children if p.poll() is None]
    for _, proc in alive:
        proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + GRACE_S
    for spec, proc in alive:
        try:
            proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            say(f"{spec.name} ignored SIGTERM for {GRACE_S:g} s: killing it")
            proc.kill()
            proc.wait()
