"""The README's `zenoh subscribe` (the zenoh-cli package) against a live `handover up
--headless`: every non-image key shows up as one JSON line that validates against its model,
and the camera images, raw pixels, are only decode errors on zenoh-cli's stderr."""

from __future__ import annotations

import json
import os
import pathlib
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time

import pytest
from _support import ROOT, free_port

from handover.access import DEMO_CREDENTIALS
from protocol.catalog import model_for_key
from protocol.keys import ROBOTS, Keys

ZENOH = pathlib.Path(sys.executable).with_name("zenoh")
ZENOH_CLI = str(ZENOH) if ZENOH.exists() else shutil.which("zenoh")

PER_ROBOT = ("camera/info", "joints/state", "base/odom", "base/cmd", "arm/goal", "arm/status",
             "arm/cmd", "gripper/cmd", "perception/object", "perception/markers",
             "servo/error", "agent/state", "agent/tree")
"""What each robot's processes and the sim publish from the start. Not here: the link words
(only at the handover, after ~50 s) and the lockstep acks (only from services run with
--lockstep, as `handover eval` does; never under `up`)."""
IMAGE_ERROR = "Decoder (json) failed, skipping!"


def expected_keys(k: Keys) -> set[str]:
    keys = {k.clock, k.status, k.truth_world, k.laser_scan("youbot1")}
    return keys | {f"{k.root}/{r}/{suffix}" for r in ROBOTS for suffix in PER_ROBOT}


def stop(proc: subprocess.Popen, timeout: float) -> None:
    """Ctrl-C, then kill if it does not end in time."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(10)


@pytest.mark.skipif(ZENOH_CLI is None, reason="zenoh-cli (the `zenoh` command) not installed")
def test_zenoh_cli_subscribe_prints_every_non_image_key_as_json(tmp_path):
    k = Keys()
    want = expected_keys(k)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    # The README's command, with --line to see the key and the observer's credentials (`up`'s
    # router applies access control). Started before the router and retrying, so it listens
    # before the one-off first arm goals and gripper commands go.
    err_path, log_path = tmp_path / "cli.err", tmp_path / "up.log"
    seen: dict[str, int] = {}
    other: list[str] = []
    with err_path.open("w") as err, log_path.open("w") as log:
        cli = subprocess.Popen(
            [ZENOH_CLI, "--mode", "client", "--connect", endpoint,
             "--cfg", "transport/auth/usrpwd/user:observer",
             "--cfg", f"transport/auth/usrpwd/password:{DEMO_CREDENTIALS['observer']}",
             "--cfg", "connect/timeout_ms:-1",
             "--cfg", "connect/retry:{period_init_ms:100,period_max_ms:500}",
             "subscribe", "-k", k.everything, "--decoder", "json", "--line", "{key} {value}"],
            env=env, stdout=subprocess.PIPE, stderr=err, text=True)
        up = None
        lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=lambda: [lines.put(x) for x in cli.stdout], daemon=True).start()
        try:
            up = subprocess.Popen(
                [sys.executable, "-m", "handover", "up", "--headless", "--listen", endpoint,
                 "--duration", "150"], cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
            deadline = time.monotonic() + 120
            while not want <= seen.keys() and time.monotonic() < deadline:
                try:
                    line = lines.get(timeout=1)
                except queue.Empty:
                    assert cli.poll() is None, (other[-5:], err_path.read_text()[-2000:])
                    continue
                if not line.startswith(f"{k.root}/"):
                    other.append(line)  # zenoh's own log goes to stdout too
                    continue
                key, _, value = line.rstrip("\n").partition(" ")
                entry = model_for_key(key, k)
                assert entry is not None, line[:200]
                assert entry.encoding.startswith("application/json"), line[:200]  # no image
                entry.model.model_validate(json.loads(value))
                seen[key] = seen.get(key, 0) + 1
            while IMAGE_ERROR not in err_path.read_text() and time.monotonic() < deadline:
                time.sleep(0.5)
        finally:
            stop(cli, 15)
            if up is not None:
                stop(up, 40)
    assert want <= seen.keys(), (sorted(want - seen.keys()), log_path.read_text()[-3000:])
    # Images are raw pixels: zenoh-cli's json decoder logs a traceback for each, prints nothing.
    assert IMAGE_ERROR in err_path.read_text()
