"""Perception time per frame: the blue blob, the QR markers with each decoder, the whole frame.

Frames are rendered by our sim (EGL where it loads): youbot1's search view of the cylinder at
0.7-1.6 m ahead, and both QR board scenes of ``bench_qr_decoders.py`` (1.0-3.0 m, +-30 deg).
Each stage runs on every frame; the table gives the median and 90th percentile of the wall time
per frame (ms) at 320 x 240 and 640 x 480. "markers" is everything ``detect_markers`` does (grey
conversion, the configured 2x upscale, decoding, geometry, corner depths); "frame" is blob plus
markers with the default config, what the service spends per frame.

    python bench/bench_perception.py --repeat 5
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import bench_qr_decoders as scenes  # noqa: E402

from protocol.robot.arm import Q_TUCKED  # noqa: E402
from services.perception import (  # noqa: E402
    DECODERS,
    PerceptionConfig,
    available,
    detect_blob,
    detect_markers,
)
from sim_server import world  # noqa: E402
from sim_server.config import SimConfig  # noqa: E402
from sim_server.simulation import Simulation  # noqa: E402

SIZES = ((320, 240), (640, 480))
CYLINDER_AHEAD_M = (0.7, 0.9, 1.2, 1.6)
CYLINDER_LEFT_M = (-0.15, 0.0, 0.15)


def frames(width: int, height: int) -> tuple[str, list[tuple[np.ndarray, np.ndarray]]]:
    """(renderer, [(rgb, depth_mm)]): the cylinder search views, then the board scenes."""
    sim = Simulation(SimConfig(seed=1, camera_width_px=width, camera_height_px=height))
    try:
        out = []
        bot1 = sim.robots["youbot1"]
        for ahead in CYLINDER_AHEAD_M:
            for left in CYLINDER_LEFT_M:
                bot1.reset((0.0, 0.0, 0.0), q_arm_rad=Q_TUCKED)
                sim.robots["youbot2"].reset((-1.5, 1.5, 0.0), q_arm_rad=Q_TUCKED)
                world.place_cylinder(sim.client, sim.world.cylinder_id, (ahead, left))
                rgb, depth = sim.render_camera("youbot1")
                out.append((rgb.pixels, depth.pixels))
        out += [(f.rgb, f.depth_mm) for f in scenes.board_frames(sim)]
        return sim.renderer_name, out
    finally:
        sim.close()


def times_ms(fn, data, repeat: int) -> np.ndarray:
    """Fastest of ``repeat`` runs of ``fn(rgb, depth)`` per frame, ms."""
    out = []
    for rgb, depth in data:
        best = np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn(rgb, depth)
            best = min(best, time.perf_counter() - t0)
        out.append(1000.0 * best)
    return np.array(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs per frame and stage, the fastest kept (default 3)")
    args = ap.parse_args()
    default = PerceptionConfig()
    avail = available()
    stages = [("blob", lambda rgb, d: detect_blob(rgb, d, default))]
    for name in DECODERS:
        if avail[name] is None:
            cfg = default.model_copy(update={"decoder": name})
            stages.append((f"markers {name}", lambda rgb, d, c=cfg: detect_markers(rgb, d, c)))
        else:
            stages.append((f"markers {name}", None))
    stages.append((f"frame ({default.decoder})",
                   lambda rgb, d: (detect_blob(rgb, d, default), detect_markers(rgb, d, default))))

    table: dict[str, list[str]] = {s: [] for s, _ in stages}
    header = []
    for w, h in SIZES:
        renderer, data = frames(w, h)
        header.append(f"{w}x{h} ({renderer}, {len(data)} frames)")
        for label, fn in stages:
            if fn is None:
                table[label].append("not installed")
                continue
            t = times_ms(fn, data, args.repeat)
            table[label].append(f"{np.median(t):6.2f} {np.percentile(t, 90):6.2f}")
    print(f"perception time per frame, ms (median p90), fastest of {args.repeat}; "
          f"QR upscale x{default.qr_upscale}\n")
    print(f"{'stage':22s}" + "".join(f" | {h:^28s}" for h in header))
    print("-" * (22 + 31 * len(header)))
    for label, cells in table.items():
        print(f"{label:22s}" + "".join(f" | {c:^28s}" for c in cells))
    for name, why in avail.items():
        if why is not None:
            print(f"{name}: {why}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
