"""QR decoders side by side on frames rendered by our own sim: detection rate, time, corner error.

Two scenes, as the task meets them: youbot1's wrist camera (level, 0.60 m high) looking at the
"youbot2/front" board on youbot2's pedestal, and youbot2's pedestal camera looking at the "place"
board on the +x wall. Each at distances 1.0-3.0 m and board angles -30..+30 deg (the board
turned about its vertical axis, seen at the image centre), at 320 x 240 and 640 x 480, with EGL
and TinyRenderer. A frame counts as detected when the decoder returns the right text; the corner
error is the largest distance of the four corners (code order TL, TR, BR, BL) from the pinhole
projection of the code's true corners. Time is per frame: grey conversion plus decoding.

    python bench/bench_qr_decoders.py            # all decoders, both renderers
    python bench/bench_qr_decoders.py --renderer egl --repeat 3

A decoder whose package is missing is listed as such, with what to install.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import cv2
import numpy as np
import pybullet as p

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from protocol.robot import QR_BOARD_SIDE_M, T_BASE_ARM0, ik_closest, mounts  # noqa: E402
from protocol.robot.arm import Q_TUCKED  # noqa: E402
from services.perception import decoders  # noqa: E402
from services.perception.config import PerceptionConfig  # noqa: E402
from services.perception.markers import decode_gray  # noqa: E402
from sim_server import qr, render  # noqa: E402
from sim_server.config import SimConfig  # noqa: E402
from sim_server.simulation import Simulation  # noqa: E402

DISTANCES_M = (1.0, 1.5, 2.0, 2.5, 3.0)
ANGLES_DEG = (-30.0, -15.0, 0.0, 15.0, 30.0)
SIZES = ((320, 240), (640, 480))
YOUBOT1_CAMERA_HEIGHT_M = 0.62
"""Level wrist camera height for the youbot2 scene: the board (0.59-1.04 m) is in view from 1 m."""


@dataclass(frozen=True)
class Frame:
    """One rendered frame and the true code corners (4, 2) px, code order TL, TR, BR, BL."""

    scene: str
    text: str
    distance_m: float
    angle_deg: float
    rgb: np.ndarray
    depth_mm: np.ndarray
    corners_px: np.ndarray
    corner_depth_m: np.ndarray


def level_camera_q(height_m: float) -> np.ndarray:
    """youbot1's arm with the wrist camera looking straight ahead (pitch 0) at ``height_m``."""
    T_tcp_cam = mounts("youbot1").T_parent_camera
    # At pitch 0 the tool's x5 axis points up, and the camera sits T_tcp_cam[0, 3] along it.
    z_arm0 = height_m - T_BASE_ARM0[2, 3] - T_tcp_cam[0, 3]
    return ik_closest((0.30, 0.0, z_arm0), 0.0, Q_TUCKED)


def code_corners_local(text: str, board_side_m: float) -> np.ndarray:
    """The symbol's corners TL, TR, BR, BL on a board face (board frame: x out, y left, z up).

    Seen from the front (+x) the viewer's right is +y, so TL is (-y, +z).
    """
    code = qr.encode(text)
    h = 0.5 * board_side_m * code.symbol_modules / code.modules
    return np.array([(0.0, -h, h), (0.0, h, h), (0.0, h, -h), (0.0, -h, -h)])


def true_corners(sim: Simulation, robot: str, text: str, board_pos: np.ndarray,
                 board_R: np.ndarray, side_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of a board's code corners into ``robot``'s camera: (uv px, Z m)."""
    cam, R = sim.robots[robot].camera_pose()
    pts_w = board_pos + code_corners_local(text, side_m) @ board_R.T
    return render.project(pts_w, cam, R, intrinsics(sim, robot))


def intrinsics(sim: Simulation, robot: str) -> render.Intrinsics:
    """The pinhole intrinsics ``robot``'s camera publishes (camera/info)."""
    info = sim.camera_info(robot)
    return render.Intrinsics(info.fx_px, info.fy_px, info.cx_px, info.cy_px)


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def pose_youbot2_board(sim: Simulation, distance_m: float, angle_deg: float) -> None:
    """youbot1 looking level along the room diagonal; youbot2's board ``distance_m`` ahead of
    its camera, turned by ``angle_deg`` about the vertical from facing the camera."""
    heading = math.pi / 4  # the diagonal leaves room for 3 m plus youbot2 behind its board
    bot1, bot2 = sim.robots["youbot1"], sim.robots["youbot2"]
    bot1.reset((-1.45, -1.45, heading), q_arm_rad=level_camera_q(YOUBOT1_CAMERA_HEIGHT_M))
    cam, _ = bot1.camera_pose()
    target = cam[:2] + distance_m * np.array([math.cos(heading), math.sin(heading)])
    yaw2 = heading + math.pi + math.radians(angle_deg)
    bot2.reset((0.0, 0.0, yaw2), q_arm_rad=Q_TUCKED)
    board0, _ = bot2.link_pose("qr_board")
    bot2.reset((*(target - board0[:2]), yaw2), q_arm_rad=Q_TUCKED)


def pose_place_board(sim: Simulation, distance_m: float, angle_deg: float) -> None:
    """youbot2's camera ``distance_m`` from the place board's centre, ``angle_deg`` off its
    normal, looking at it; youbot1 parked out of view."""
    bx, by, _ = sim.world.place_board_centre_w
    a = math.radians(angle_deg)
    cam_xy = np.array([bx - distance_m * math.cos(a), by + distance_m * math.sin(a)])
    yaw = -a  # facing the board centre
    bot2 = sim.robots["youbot2"]
    cam_in_base = mounts("youbot2").T_base_pedestal @ mounts("youbot2").T_parent_camera
    base_xy = cam_xy - _rz(yaw) @ cam_in_base[:2, 3]
    bot2.reset((*base_xy, yaw), q_arm_rad=Q_TUCKED)
    sim.robots["youbot1"].reset((-1.5, -1.5, 0.0), q_arm_rad=Q_TUCKED)


def board_frames(sim: Simulation, *, distances_m=DISTANCES_M,
                 angles_deg=ANGLES_DEG) -> Iterator[Frame]:
    """Render both scenes over the grid of distances and angles."""
    for d in distances_m:
        for a in angles_deg:
            pose_youbot2_board(sim, d, a)
            pos, R = sim.robots["youbot2"].link_pose("qr_board")
            uv, z = true_corners(sim, "youbot1", "youbot2", pos, R, QR_BOARD_SIDE_M)
            rgb, depth = sim.render_camera("youbot1")
            yield Frame("youbot2 board <- youbot1", "youbot2/front", d, a, rgb.pixels, depth.pixels,
                        uv, z)
            pose_place_board(sim, d, a)
            pos, orn = p.getBasePositionAndOrientation(sim.world.place_board_id,
                                                       physicsClientId=sim.client)
            R = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
            uv, z = true_corners(sim, "youbot2", "place", np.array(pos), R,
                                 sim.world.place_board_side_m)
            rgb, depth = sim.render_camera("youbot2")
            yield Frame("place board <- youbot2", "place", d, a, rgb.pixels, depth.pixels, uv, z)


def render_set(renderer: str, width: int, height: int) -> tuple[str, list[Frame]]:
    sim = Simulation(SimConfig(seed=1, renderer=renderer, camera_width_px=width,
                               camera_height_px=height))
    try:
        return sim.renderer_name, list(board_frames(sim))
    finally:
        sim.close()


@dataclass
class Score:
    """One decoder on one set of frames."""

    detected: int = 0
    frames: int = 0
    wrong_text: int = 0
    times_ms: list[float] = field(default_factory=list)
    corner_err_px: list[float] = field(default_factory=list)


KNOWN_TEXTS = ("youbot2/front", "place")
"""Both boards may be in one view (the place board behind youbot2): either text is right."""


def score(config: PerceptionConfig, frames: list[Frame],
          repeat: int) -> tuple[Score, dict[float, list[int]]]:
    """Detection, time and corner error of the perception's decode step over ``frames``."""
    s = Score()
    by_distance: dict[float, list[int]] = {}
    for f in frames:
        best = math.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            found = decode_gray(cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY), config)
            best = min(best, time.perf_counter() - t0)
        s.times_ms.append(1000.0 * best)
        s.frames += 1
        hit = [corners for text, corners in found if text == f.text]
        s.wrong_text += sum(text not in KNOWN_TEXTS for text, _ in found)
        row = by_distance.setdefault(f.distance_m, [0, 0])
        row[1] += 1
        if hit:
            s.detected += 1
            row[0] += 1
            s.corner_err_px.append(float(np.linalg.norm(hit[0] - f.corners_px, axis=1).max()))
    return s, by_distance


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--renderer", choices=["both", "egl", "tiny"], default="both")
    ap.add_argument("--repeat", type=int, default=3,
                    help="decode each frame this many times and keep the fastest (default 3)")
    ap.add_argument("--upscale", type=int, nargs="+", default=[1, 2],
                    help="image upscale factors to try (config qr_upscale; default 1 2)")
    args = ap.parse_args()

    avail = decoders.available()
    print("decoders:")
    for name, why in avail.items():
        print(f"  {name:13s} {'installed' if why is None else 'NOT INSTALLED: ' + why}")
    renderers = ("egl", "tiny") if args.renderer == "both" else (args.renderer,)
    sets = []
    for r in renderers:
        for w, h in SIZES:
            used, frames = render_set(r, w, h)
            if used != r:
                print(f"renderer {r} not available here (got {used}): skipped")
                break
            sets.append((f"{r} {w}x{h}", frames))
    n = len(sets[0][1]) if sets else 0
    print(f"\n{n} frames per set: 2 scenes x {len(DISTANCES_M)} distances x "
          f"{len(ANGLES_DEG)} angles; time = fastest of {args.repeat}, median [p90] ms; "
          f"corner error = median [max] px of the worst corner per frame\n")

    variants = [(n, up) for up in args.upscale for n in decoders.DECODERS]
    results = {}
    for name, up in variants:
        if avail[name] is None:
            cfg = PerceptionConfig(decoder=name, qr_upscale=up)
            results[name, up] = [score(cfg, fr, args.repeat) for _, fr in sets]
    head = f"{'decoder':16s}" + "".join(f" | {label:^30s}" for label, _ in sets)
    print(head)
    print(f"{'':16s}" + " | {:>7s} {:>12s} {:>9s}".format("rate", "ms", "corner") * len(sets))
    print("-" * len(head))
    for name, up in variants:
        label = f"{name} x{up}"
        if avail[name] is not None:
            print(f"{label:16s} | not installed")
            continue
        cells = []
        for s, _ in results[name, up]:
            t = np.array(s.times_ms)
            e = np.array(s.corner_err_px) if s.corner_err_px else np.array([math.nan])
            cells.append(f"{s.detected:3d}/{s.frames:<3d} {np.median(t):5.1f} "
                         f"[{np.percentile(t, 90):4.1f}] {np.median(e):4.1f} [{np.max(e):4.1f}]")
        print(f"{label:16s} | " + " | ".join(f"{c:30s}" for c in cells))
    wrong = {v: sum(s.wrong_text for s, _ in r) for v, r in results.items()}
    if any(wrong.values()):
        print("texts that are on no board:", wrong)

    print("\ndetections by distance (all sets together):")
    print(f"{'decoder':16s}" + "".join(f" {d:>7.1f} m" for d in DISTANCES_M) + "     total")
    for (name, up), res in results.items():
        tot = {d: [0, 0] for d in DISTANCES_M}
        for _, by_d in res:
            for d, (k, m) in by_d.items():
                tot[d][0] += k
                tot[d][1] += m
        k, m = (sum(t[i] for t in tot.values()) for i in (0, 1))
        print(f"{name + ' x' + str(up):16s}"
              + "".join(f" {tot[d][0]:4d}/{tot[d][1]:<4d}" for d in DISTANCES_M)
              + f" {k:4d}/{m:<4d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
