"""What the dashboard costs the running system: `handover up` (realtime) without it, with it and
no page open, and with a headless Chromium showing its page, side by side in one run.

For each run: the sim's real-time factor (median of `coop/sim/status` over the last half of the
run), the sim time reached, and the CPU (% of one core) of the sim, the six services together,
the dashboard, and the browser. On a 2-core machine the browser's software rendering competes
with the system for CPU; the dashboard's own share is what it adds by itself.

    python bench/bench_dashboard.py --seconds 60 --seed 6
"""

from __future__ import annotations

import argparse
import os
import pathlib
import signal
import statistics
import subprocess
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from handover.access import credentials  # noqa: E402
from handover.router import free_loopback_endpoint  # noqa: E402
from protocol import codec  # noqa: E402
from protocol import messages as m  # noqa: E402
from protocol.session import ZenohSettings, open_session  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
TICK_S = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process and its reaped children so far (0 when gone)."""
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return sum(int(fields[i]) for i in (11, 12, 13, 14)) / TICK_S


def processes() -> dict[int, str]:
    """pid -> a group name: sim, services, dashboard, browser, up."""
    out: dict[int, str] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            cmd = open(f"/proc/{d}/cmdline", "rb").read().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if "-m handover sim" in cmd:
            out[int(d)] = "sim"
        elif any(f"-m handover {s}" in cmd for s in ("perception", "servo", "arm")):
            out[int(d)] = "services"
        elif "-m handover dashboard" in cmd:
            out[int(d)] = "dashboard"
        elif "chromium" in cmd or "chrome" in cmd:
            out[int(d)] = "browser"
    return out


def run(seconds: float, seed: int, dashboard: bool, browse: bool) -> dict:
    endpoint = free_loopback_endpoint()
    port = 18000 + os.getpid() % 1000
    argv = [sys.executable, "-m", "handover", "up", "--listen", endpoint, "--seed", str(seed),
            "--dashboard-port", str(port)]
    if not dashboard:
        argv.append("--headless")
    up = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))
    pw = browser = None
    rtf: list[tuple[float, float]] = []
    stamp = 0.0
    try:
        with open_session(ZenohSettings(connect=(endpoint,), connect_timeout_s=30,
                                        **credentials("observer"))) as s:
            sub = s.declare_subscriber("coop/sim/status")
            if browse:
                from playwright.sync_api import sync_playwright

                pw = sync_playwright().start()
                browser = pw.chromium.launch(
                    executable_path="/usr/bin/chromium", headless=True,
                    args=["--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader"])
                page = browser.new_page(viewport={"width": 1400, "height": 1000})
                deadline = time.monotonic() + 60
                while True:
                    try:
                        page.goto(f"http://127.0.0.1:{port}/", wait_until="domcontentloaded")
                        break
                    except Exception:
                        if time.monotonic() > deadline:
                            raise
                        time.sleep(0.5)
            t0 = time.monotonic()
            start = {pid: (g, cpu_s(pid)) for pid, g in processes().items()}
            while time.monotonic() - t0 < seconds:
                sample = sub.recv()
                st = codec.decode_sample(m.SimStatus, sample)
                rtf.append((time.monotonic() - t0, st.real_time_factor))
                stamp = st.stamp
            wall = time.monotonic() - t0
            cpu: dict[str, float] = {}
            for pid, g in processes().items():
                before = start.get(pid, (g, 0.0))[1]
                cpu[g] = cpu.get(g, 0.0) + (cpu_s(pid) - before)
    finally:
        if browser is not None:
            browser.close()
        if pw is not None:
            pw.stop()
        up.send_signal(signal.SIGINT)
        up.wait(30)
    late = [r for t, r in rtf if t > seconds / 2] or [0.0]
    return {"rtf": statistics.median(late), "sim_s": stamp,
            **{g: 100.0 * c / wall for g, c in cpu.items()}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="wall seconds per run")
    ap.add_argument("--seed", type=int, default=6)
    args = ap.parse_args()
    rows = [("headless", run(args.seconds, args.seed, dashboard=False, browse=False)),
            ("dashboard, no browser", run(args.seconds, args.seed, dashboard=True, browse=False)),
            ("dashboard + browser", run(args.seconds, args.seed, dashboard=True, browse=True))]
    print(f"{args.seconds:g} s of `handover up --seed {args.seed}` (realtime), {os.cpu_count()} "
          "cores; CPU in % of one core")
    print(f"{'run':<22}{'RTF':>6}{'sim s':>8}{'sim':>7}{'services':>10}{'dashboard':>11}"
          f"{'browser':>9}")
    for name, r in rows:
        print(f"{name:<22}{r['rtf']:>6.2f}{r['sim_s']:>8.1f}{r.get('sim', 0):>7.0f}"
              f"{r.get('services', 0):>10.0f}{r.get('dashboard', 0):>11.0f}"
              f"{r.get('browser', 0):>9.0f}")


if __name__ == "__main__":
    main()
