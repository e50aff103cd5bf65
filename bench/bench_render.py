"""Camera frame time (RGB + depth) of TinyRenderer against EGL, at 320 x 240 and 640 x 480.

Renders from a camera circling the room of `sim_server.world` with two robot-sized boxes in
it, and prints the median and 90th percentile of the wall time per `render_camera` call.

    python bench/bench_render.py --frames 50
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
import time

import numpy as np
import pybullet as p

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from sim_server import world  # noqa: E402
from sim_server.render import CameraSpec, Renderer, look_at, render_camera  # noqa: E402

ROBOT_BOX_HALF_EXTENTS_M = (0.29, 0.19, 0.3)
"""A youBot-sized block (580 x 380 mm base, with arm or pedestal up to 0.6 m)."""
SIZES = ((320, 240), (640, 480))


def _scene(renderer_mode: str) -> tuple[int, Renderer]:
    client = p.connect(p.DIRECT)
    renderer = Renderer(client, renderer_mode)  # before any body: EGL draws only later ones
    world.build_world(client, layout=world.sample_layout(0))
    # Robots are URDF primitives (boxes, cylinders), so the stand-ins are box primitives too.
    vis = p.createVisualShape(
        p.GEOM_BOX,
        halfExtents=ROBOT_BOX_HALF_EXTENTS_M,
        rgbaColor=(0.15, 0.15, 0.15, 1.0),
        physicsClientId=client,
    )
    col = p.createCollisionShape(
        p.GEOM_BOX, halfExtents=ROBOT_BOX_HALF_EXTENTS_M, physicsClientId=client
    )
    for xy, yaw in (((-0.8, -0.6), 0.4), ((0.7, 0.9), 2.0)):
        p.createMultiBody(
            0.0,
            col,
            vis,
            (xy[0], xy[1], ROBOT_BOX_HALF_EXTENTS_M[2]),
            p.getQuaternionFromEuler((0.0, 0.0, yaw)),
            physicsClientId=client,
        )
    return client, renderer


def frame_times_ms(renderer_mode: str, width_px: int, height_px: int, frames: int) -> np.ndarray:
    """Wall time per RGB-D frame (ms) from a camera circling the room at 0.45 m height."""
    client, renderer = _scene(renderer_mode)
    try:
        if renderer.name != renderer_mode:
            raise RuntimeError(f"asked for {renderer_mode}, got {renderer.name}")
        spec = CameraSpec(width_px=width_px, height_px=height_px)
        times = []
        for i in range(frames + 2):  # two warm-up frames (EGL compiles and uploads on the first)
            a = 2 * math.pi * i / max(frames, 1)
            cam = np.array([1.2 * math.cos(a), 1.2 * math.sin(a), 0.45])
            target = np.array([-1.5 * math.cos(a + 0.5), -1.5 * math.sin(a + 0.5), 0.2])
            t0 = time.perf_counter()
            render_camera(client, renderer, cam, look_at(cam, target), spec)
            times.append(time.perf_counter() - t0)
        return 1e3 * np.array(times[2:])
    finally:
        renderer.close()
        p.disconnect(client)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=50, help="frames per case (default 50)")
    args = parser.parse_args()
    rows = []
    for w, h in SIZES:
        row = [f"{w}x{h}"]
        for mode in ("tiny", "egl"):
            try:
                t = frame_times_ms(mode, w, h, args.frames)
                row += [f"{np.median(t):8.1f}", f"{np.percentile(t, 90):8.1f}"]
            except RuntimeError as exc:
                print(f"{mode}: {exc}", file=sys.stderr)
                row += ["     n/a", "     n/a"]
        rows.append(row)
    print(f"RGB + depth frame time, {args.frames} frames per case, ms")
    print(f"{'size':>9} | {'tiny med':>8} {'tiny p90':>8} | {'egl med':>8} {'egl p90':>8}")
    for r in rows:
        print(f"{r[0]:>9} | {r[1]} {r[2]} | {r[3]} {r[4]}")


if __name__ == "__main__":
    main()
