"""Real-time factor of the sim: physics alone, with the sensors, and served on Zenoh.

Each row runs `--sim-seconds` of sim time as fast as the machine allows (lockstep with no
responders, so nothing waits) and prints sim seconds per wall second. The last row is the
whole `handover sim` path: both cameras at 15 Hz and the laser at 10 Hz rendered, encoded and
published through an in-process router to a subscriber that receives everything.

    python bench/bench_sim.py --sim-seconds 10
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import threading
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from handover.router import free_loopback_endpoint, open_router  # noqa: E402
from protocol.session import ZenohSettings, open_session  # noqa: E402
from sim_server.config import SimConfig  # noqa: E402
from sim_server.server import serve  # noqa: E402
from sim_server.simulation import Simulation  # noqa: E402


def run_direct(config: SimConfig, sim_s: float) -> tuple[float, str]:
    """Wall seconds to simulate ``sim_s`` with the sensors of ``config`` (no Zenoh)."""
    sim = Simulation(config)
    try:
        t0 = time.perf_counter()
        while sim.time_s < sim_s:
            sim.step_tick()
            sim.truth()
            for r in ("youbot1", "youbot2"):
                sim.joint_state(r)
                sim.odometry(r)
            if sim.camera_due():
                sim.render_camera("youbot1")
                sim.render_camera("youbot2")
            if sim.laser_due():
                sim.laser_scan("youbot1")
        return time.perf_counter() - t0, sim.renderer_name
    finally:
        sim.close()


def run_served(config: SimConfig, sim_s: float) -> tuple[float, int]:
    """Wall seconds for `handover sim`'s loop to publish ``sim_s``; samples received."""
    endpoint = free_loopback_endpoint()
    settings = ZenohSettings(connect=(endpoint,), connect_timeout_s=5)
    received = [0]
    with open_router([endpoint]), open_session(settings) as sub_session:
        sub_session.declare_subscriber("coop/**", lambda _s: received.__setitem__(0,
                                                                                  received[0] + 1))
        stop = threading.Event()
        cfg = config.model_copy(update={"max_sim_time_s": sim_s})
        t0 = time.perf_counter()
        serve(cfg, settings, stop)
        wall = time.perf_counter() - t0
        time.sleep(0.5)
    return wall, received[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-seconds", type=float, default=10.0)
    ap.add_argument("--renderer", choices=["auto", "egl", "tiny"], default="auto")
    args = ap.parse_args()
    sim_s = args.sim_seconds
    base = SimConfig(mode="lockstep", renderer=args.renderer)
    rows = [
        ("physics only (no cameras, no laser)",
         base.model_copy(update={"camera_hz": 0.0, "laser_hz": 0.0})),
        ("+ laser 10 Hz", base.model_copy(update={"camera_hz": 0.0})),
        ("+ 2 cameras 15 Hz 320x240 (defaults)", base),
        ("+ 2 cameras 15 Hz 640x480",
         base.model_copy(update={"camera_width_px": 640, "camera_height_px": 480})),
    ]
    print(f"sim real-time factor, {sim_s:g} s of sim time per row")
    print(f"{'configuration':<44} {'renderer':>8} {'wall s':>8} {'RTF':>6}")
    for name, cfg in rows:
        wall, renderer = run_direct(cfg, sim_s)
        print(f"{name:<44} {renderer:>8} {wall:8.2f} {sim_s / wall:6.2f}", flush=True)
    wall, n = run_served(base, sim_s)
    print(f"{'handover sim on Zenoh (defaults, 1 subscriber)':<44} {'':>8} {wall:8.2f} "
          f"{sim_s / wall:6.2f}   ({n} samples received)")


if __name__ == "__main__":
    main()
