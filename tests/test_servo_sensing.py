"""youBot_2's check that youBot_1 has left the place where it stood, on depth images the sim
renders (one process, no Zenoh)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol import messages as m
from services.arm.config import ArmConfig
from services.servo.agent import Agent
from services.servo.config import ServoConfig
from sim_server import world
from sim_server.config import SimConfig
from sim_server.simulation import Simulation

C = ServoConfig()
REMEMBERED_XY_M = (0.4, 0.0)
"""Where youBot_2 remembers youBot_1 (its odometry given in the room frame here)."""


@pytest.fixture(scope="module")
def sim():
    s = Simulation(SimConfig(seed=1, fixed_room=True, sensor_noise=False))  # the logic, clean
    world.place_cylinder(s.client, s.world.cylinder_id, (-1.5, -1.5))
    yield s
    s.close()


def youbot2_after_left(sim: Simulation, youbot1_xy_m, youbot2_yaw_rad: float = 0.0,
                       youbot2_x_m: float = -1.0, youbot1_yaw_rad: float = math.pi) -> Agent:
    """youBot_2 carrying at (``youbot2_x_m``, 0) and youBot_1 stowed at ``youbot1_xy_m``
    (room frame); youBot_2's agent in search_place, remembering youBot_1 at
    ``REMEMBERED_XY_M``."""
    sim.robots["youbot2"].reset((youbot2_x_m, 0.0, youbot2_yaw_rad),
                                q_arm_rad=ArmConfig().carry_q_youbot2_rad)
    sim.robots["youbot1"].reset((*youbot1_xy_m, youbot1_yaw_rad))
    sim.step_tick()
    agent = Agent("youbot2", C)
    agent._pending_goal = None
    agent._enter("search_place", 0.0)
    odom = sim.odometry("youbot2")
    room = m.Pose2D(x_m=youbot2_x_m, y_m=0.0, yaw_rad=youbot2_yaw_rad)
    agent.on_odom(odom.model_copy(update={"pose": room}))
    agent.on_joints(sim.joint_state("youbot2"))
    agent.on_camera_info(sim.camera_info("youbot2"))
    agent.partner_xy_m = np.array(REMEMBERED_XY_M)
    return agent


def depth_mm(sim: Simulation) -> np.ndarray:
    return sim.render_camera("youbot2")[1].pixels


@pytest.mark.parametrize("distance_m,youbot1_yaw_rad",
                         [(1.4, math.pi), (C.keep_clear_m, math.pi), (1.9, math.pi / 2),
                          (2.0, 2.5)])
def test_youbot1_still_there_is_seen(sim, distance_m, youbot1_yaw_rad):
    agent = youbot2_after_left(sim, REMEMBERED_XY_M, youbot2_x_m=REMEMBERED_XY_M[0] - distance_m,
                               youbot1_yaw_rad=youbot1_yaw_rad)
    assert agent._partner_place_empty(depth_mm(sim)) is False
    for _ in range(5):
        agent.on_depth(depth_mm(sim))
    assert agent.partner_xy_m is not None  # it keeps clear


@pytest.mark.parametrize("off_xy_m", [(0.0, 1.0), (0.0, -1.0), (0.15, 1.1)])
def test_youbot1_gone_sideways_frees_its_place(sim, off_xy_m):
    agent = youbot2_after_left(sim, np.add(REMEMBERED_XY_M, off_xy_m))
    assert agent._partner_place_empty(depth_mm(sim)) is True
    for i in range(C.partner_gone_frames):
        assert agent.partner_xy_m is not None
        agent.now = float(i)
        agent.on_depth(depth_mm(sim))
    assert agent.partner_xy_m is None and agent.partner_gone_s == C.partner_gone_frames - 1
    assert agent._keep_clear((0.2, 0.0, 0.0)) == (0.2, 0.0, 0.0)


def test_a_place_out_of_view_tells_nothing(sim):
    agent = youbot2_after_left(sim, (0.4, 1.5), youbot2_yaw_rad=math.pi)  # looking away
    assert agent._partner_place_empty(depth_mm(sim)) is None
    agent = youbot2_after_left(sim, (0.4, 1.5), youbot2_yaw_rad=1.2)  # 69 deg off: outside
    assert agent._partner_place_empty(depth_mm(sim)) is None
    # 40 deg off, at the image's edge: the part of the box in view is free, but youBot_1
    # could stand in the rest of it.
    agent = youbot2_after_left(sim, (0.4, 1.5), youbot2_yaw_rad=-0.70)
    assert agent._partner_place_empty(depth_mm(sim)) is None


def test_a_place_half_hidden_by_youbot1_is_not_empty(sim):
    agent = youbot2_after_left(sim, np.add(REMEMBERED_XY_M, (0.0, 0.45)))
    assert agent._partner_place_empty(depth_mm(sim)) is False


def youbot1_scan(sim: Simulation, pose) -> Agent:
    """youBot_1's agent with one real scan from ``pose`` (room frame; youBot_2 parked in a
    corner)."""
    sim.robots["youbot2"].reset((1.5, -1.5, 0.0))
    sim.robots["youbot1"].reset(pose)
    sim.step_tick()
    agent = Agent("youbot1", C)
    agent.on_laser(sim.laser_scan("youbot1"))
    return agent


def test_youbot1s_laser_sees_past_its_own_chassis(sim):
    agent = youbot1_scan(sim, (0.0, 0.0, 0.0))  # mid-room: the walls are 2 m away each side
    for side in (math.pi / 2, -math.pi / 2):
        assert agent._laser_ahead_m(side) == pytest.approx(2.0, abs=0.05)
    assert agent._sweep_guard() is None


def test_youbot1_near_a_wall_steps_away_from_it_before_turning(sim):
    agent = youbot1_scan(sim, (0.0, 1.45, 0.0))  # the wall at y = 2 m, 0.55 m to its left
    v_l, v_t, w = agent._sweep_guard()
    assert v_t < 0.0 and abs(v_l) < 0.5 * abs(v_t) and w == 0.0
