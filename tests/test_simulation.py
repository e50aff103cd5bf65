"""The assembled Simulation: both robots' own sensors see what the models say."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _support import decode_qr, qr_texts

from protocol.robot import T_BASE_ARM0, ik_closest, mounts
from protocol.robot.arm import Q_TUCKED
from sim_server.config import SimConfig
from sim_server.simulation import Simulation

CAMERA_HEIGHT_M = 0.62


@pytest.fixture(scope="module")
def sim():
    s = Simulation(SimConfig(seed=11, mode="lockstep", camera_hz=15.0, fixed_room=True))
    yield s
    s.close()


def level_camera_q(height_m: float) -> np.ndarray:
    """youbot1's arm with the wrist camera looking straight ahead (pitch 0) at ``height_m``."""
    T_tcp_cam = mounts("youbot1").T_parent_camera
    # At pitch 0 the tool's x5 axis points up, and the camera sits T_tcp_cam[0, 3] along it.
    z_arm0 = height_m - T_BASE_ARM0[2, 3] - T_tcp_cam[0, 3]
    return ik_closest((0.30, 0.0, z_arm0), 0.0, Q_TUCKED)


def put_board_ahead(sim: Simulation, distance_m: float) -> None:
    """Stand youbot2 facing -x with its QR board ``distance_m`` ahead of youbot1's camera."""
    cam, _ = sim.robots["youbot1"].camera_pose()
    bot2 = sim.robots["youbot2"]
    bot2.reset((0.0, 0.0, math.pi), q_arm_rad=Q_TUCKED)
    board_x = bot2.link_pose("qr_board")[0][0]  # board face x when the base is at the origin
    bot2.reset((cam[0] + distance_m - board_x, cam[1], math.pi), q_arm_rad=Q_TUCKED)


def test_youbot1_sees_youbot2s_qr_board_at_1_5_m(sim):
    q = level_camera_q(CAMERA_HEIGHT_M)
    bot1 = sim.robots["youbot1"]
    bot1.reset((-1.2, -0.6, 0.0), q_arm_rad=q)
    put_board_ahead(sim, 1.5)
    sim.step_tick()
    cam, R = bot1.camera_pose()
    assert R[:, 2] @ np.array([1.0, 0.0, 0.0]) > 0.99  # looking ahead along +x
    board, _ = sim.robots["youbot2"].link_pose("qr_board")
    assert board[0] - cam[0] == pytest.approx(1.5, abs=0.02)
    rgb, depth = sim.render_camera("youbot1")
    assert "youbot2/front" in qr_texts(rgb.pixels)  # (the big place board shows behind it)
    # Depth at the image centre is the board: 1.5 m away along the optical axis.
    h, w = depth.pixels.shape
    centre_mm = np.median(depth.pixels[h // 2 - 2:h // 2 + 3, w // 2 - 2:w // 2 + 3])
    assert centre_mm / 1000.0 == pytest.approx(board[0] - cam[0], abs=0.01)


def test_youbot2_sees_the_place_board_at_1_5_m(sim):
    bx, by, _ = sim.world.place_board_centre_w
    bot2 = sim.robots["youbot2"]
    bot2.reset((0.0, 0.0, 0.0), q_arm_rad=Q_TUCKED)
    cam, _ = bot2.camera_pose()
    bot2.reset((bx - 1.5 - cam[0], by, 0.0), q_arm_rad=Q_TUCKED)
    sim.robots["youbot1"].reset((-1.5, 1.5, 0.0), q_arm_rad=Q_TUCKED)
    sim.step_tick()
    cam, _ = bot2.camera_pose()
    assert bx - cam[0] == pytest.approx(1.5, abs=1e-3)
    rgb, _ = sim.render_camera("youbot2")
    assert decode_qr(rgb.pixels) == "place"


def test_camera_info_and_laser_match_the_device_figures(sim):
    info = sim.camera_info("youbot1")
    assert (info.width, info.height) == (320, 240)
    assert info.hfov_deg == pytest.approx(57.8, abs=0.1) and info.vfov_deg == 45.0
    assert info.fx_px == pytest.approx(120.0 / math.tan(math.radians(22.5)))
    assert (info.cx_px, info.cy_px) == (159.5, 119.5)
    # youbot1 squarely facing the -x wall from 1.0 m (laser origin to wall surface).
    bot1 = sim.robots["youbot1"]
    bot1.reset((0.0, 0.0, math.pi), q_arm_rad=Q_TUCKED)
    laser_pos, _ = bot1.laser_pose()
    bot1.reset((-2.0 + 1.0 + (0.0 - laser_pos[0]) * -1, 0.0, math.pi), q_arm_rad=Q_TUCKED)
    sim.robots["youbot2"].reset((1.0, 1.2, 0.0), q_arm_rad=Q_TUCKED)
    sim.step_tick()
    laser_pos, _ = bot1.laser_pose()
    scan = sim.laser_scan("youbot1")
    assert len(scan.ranges_m) == 683
    assert math.degrees(scan.angle_max_rad - scan.angle_min_rad) == pytest.approx(240.0)
    # The central 11 beams (+-1.8 deg): their median, as each has the laser's 10 mm error.
    centre = float(np.median(scan.ranges_m[336:347]))
    assert centre == pytest.approx(laser_pos[0] - (-2.0), abs=0.01)
    assert scan.range_max_m == 5.6 and all(0.0 <= r <= 5.6 for r in scan.ranges_m)


def test_layouts_are_free_headings_uniform_rooms_boxes_and_walls_vary():
    """No facing rule: youBot_2's heading relative to the bearing to youBot_1 spreads over the
    whole circle; rooms, place walls and box counts vary with the seed."""
    from sim_server.world import OBSTACLE_COUNT_MAX, ROOM_SIDE_RANGE_M, sample_layout

    rel, walls, boxes, sides = [], set(), set(), []
    for seed in range(200):
        lay = sample_layout(seed)
        a, b = lay.youbot1, lay.youbot2
        bearing = math.atan2(a.y_m - b.y_m, a.x_m - b.x_m)
        rel.append(abs(math.remainder(bearing - b.yaw_rad, 2 * math.pi)))
        walls.add(lay.place_wall)
        boxes.add(len(lay.obstacles))
        sides += list(lay.room_size_m)
        hx, hy = lay.room_size_m[0] / 2, lay.room_size_m[1] / 2
        for p in (a, b):
            assert abs(p.x_m) <= hx - 0.6 + 1e-9 and abs(p.y_m) <= hy - 0.6 + 1e-9
    assert max(rel) > math.radians(150) and sum(r > math.radians(90) for r in rel) > 60
    assert walls == {"+x", "-x", "+y", "-y"} and boxes == set(range(OBSTACLE_COUNT_MAX + 1))
    assert ROOM_SIDE_RANGE_M[0] <= min(sides) < 3.8 and 5.7 < max(sides) <= ROOM_SIDE_RANGE_M[1]


@pytest.mark.parametrize("side", ["front", "left", "back", "right"])
def test_each_side_of_youbot2_shows_its_own_code(sim, side):
    """youBot_1 looking at youBot_2 from 1.5 m reads the code of the side it faces."""
    from protocol.robot.sensors import (
        PARTNER_CODE_TEXTS,
        T_BASE_PEDESTAL,
        T_PEDESTAL_QR_BOARDS,
        qr_board_link,
    )

    q = level_camera_q(CAMERA_HEIGHT_M)
    bot1, bot2 = sim.robots["youbot1"], sim.robots["youbot2"]
    bot1.reset((-1.0, 0.0, 0.0), q_arm_rad=q)
    sim.step_tick()
    cam, _ = bot1.camera_pose()
    # youBot_2 turned so that its board of `side` faces -x (towards youBot_1), 1.5 m ahead.
    yaw = {"front": math.pi, "left": math.pi / 2, "back": 0.0, "right": -math.pi / 2}[side]
    face_base = (T_BASE_PEDESTAL @ T_PEDESTAL_QR_BOARDS[side])[:3, 3]
    c, s_ = math.cos(yaw), math.sin(yaw)
    face_xy = np.array([c * face_base[0] - s_ * face_base[1], s_ * face_base[0] + c * face_base[1]])
    bot2.reset((cam[0] + 1.5 - face_xy[0], cam[1] - face_xy[1], yaw), q_arm_rad=Q_TUCKED)
    for _ in range(3):
        sim.step_tick()
    assert sim.robots["youbot2"].link_pose(qr_board_link(side))[0][0] - cam[0] == \
        pytest.approx(1.5, abs=0.01)
    rgb, _ = sim.render_camera("youbot1")
    texts = qr_texts(rgb.pixels)
    assert PARTNER_CODE_TEXTS[side] in texts
    assert not {t for t in texts if t.startswith("youbot2/")} - {PARTNER_CODE_TEXTS[side]}


def test_workpiece_starts_upright_on_the_floor_touching_only_the_floor():
    # Last in the module: closing a second client's EGL renderer spoils the module's one.
    s = Simulation(SimConfig(seed=4, camera_hz=0.0, laser_hz=0.0))
    try:
        for _ in range(15):
            s.step_tick()
        t = s.truth()
        assert t.workpiece_contacts == ["floor"]
        assert t.workpiece.position_m[2] == pytest.approx(0.045, abs=1e-3)
        qx, qy, _, _ = t.workpiece.orientation_xyzw
        assert math.hypot(qx, qy) < 1e-3  # upright
    finally:
        s.close()
