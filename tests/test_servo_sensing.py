"""youBot_2's check that youBot_1 has left the place where it stood, on depth images the sim
renders (one process, no Zenoh), and youBot_1's laser geometry on a real scan."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _support import agent_at, kept_clear, odom

from services.arm.config import ArmConfig
from services.servo.agent import Agent
from services.servo.config import ServoConfig
from services.servo.tasks.core import walk
from services.servo.tasks.guards import SweepClear
from sim_server import world
from sim_server.config import SimConfig
from sim_server.simulation import Simulation

C = ServoConfig()
DT = 1.0 / 30.0
REMEMBERED_XY_M = (0.4, 0.0)
"""Where youBot_2 remembers youBot_1 (its odometry given in the room frame here)."""


@pytest.fixture(scope="module")
def sim():
    s = Simulation(SimConfig(seed=1, fixed_room=True, sensor_noise=False))  # the logic, clean
    world.place_cylinder(s.client, s.world.cylinder_id, (-1.5, -1.5))
    yield s
    s.close()


def youbot2_after_left(sim: Simulation, youbot1_xy_m, youbot2_yaw_rad: float = 0.0,
                       youbot2_x_m: float = -1.0, youbot1_yaw_rad: float = math.pi,
                       remembered_xy_m=REMEMBERED_XY_M, youbot2_y_m: float = 0.0) -> Agent:
    """youBot_2 carrying at (``youbot2_x_m``, ``youbot2_y_m``) and youBot_1 stowed at
    ``youbot1_xy_m`` (room frame); youBot_2's agent in search_place, remembering youBot_1 at
    ``remembered_xy_m``, with one depth image of that scene."""
    sim.robots["youbot2"].reset((youbot2_x_m, youbot2_y_m, youbot2_yaw_rad),
                                q_arm_rad=ArmConfig().carry_q_youbot2_rad)
    sim.robots["youbot1"].reset((*youbot1_xy_m, youbot1_yaw_rad))
    sim.step_tick()
    agent = agent_at("youbot2", "search_place")
    s = agent.senses
    s.on_odom(odom(youbot2_x_m, youbot2_y_m, youbot2_yaw_rad))
    s.on_joints(sim.joint_state("youbot2"))
    s.on_camera_info(sim.camera_info("youbot2"))
    s.on_depth(sim.render_camera("youbot2")[1].pixels, 0.0)
    agent.ctx.mem.partner_xy_odom = np.array(remembered_xy_m)
    return agent


def box_empty(agent: Agent) -> bool | None:
    """Senses.partner_box_empty on youBot_1's remembered place, with the servo's settings."""
    return agent.senses.partner_box_empty(
        agent.ctx.mem.partner_xy_odom, C.partner_box_half_m, C.partner_box_heights_m,
        C.partner_occupied_margin_m, C.partner_in_frame_frac, C.partner_min_samples,
        C.partner_box_beyond_m)


def test_a_wall_behind_youbot1s_place_is_not_youbot1(sim):
    # The place 0.41 m before the +x wall (its inner face at x = 2 m): the box about it
    # (0.45 m each way) reaches 4 cm into the wall, whose surface is nearer than the box's
    # far samples. youBot_1 gone sideways: the place is free; youBot_1 back there: it is not.
    place = (world.ROOM_HALF_SIZE_M - 0.41, 1.0)
    gone = youbot2_after_left(sim, (0.5, -1.0), youbot2_x_m=place[0] - 1.4, youbot2_y_m=1.0,
                              remembered_xy_m=place)
    assert box_empty(gone) is True
    assert gone.senses.partner_box_empty(  # judging the whole box, the wall would count
        np.array(place), C.partner_box_half_m, C.partner_box_heights_m,
        C.partner_occupied_margin_m, C.partner_in_frame_frac, C.partner_min_samples) is False
    there = youbot2_after_left(sim, place, youbot2_x_m=place[0] - 1.4, youbot2_y_m=1.0,
                               remembered_xy_m=place, youbot1_yaw_rad=math.pi / 2)
    assert box_empty(there) is False


def frames(agent: Agent, n: int) -> None:
    """The tree ticked on ``n`` new depth frames (the same image, one a sim second)."""
    depth = agent.senses.depth_mm
    for i in range(n):
        agent.senses.on_depth(depth, float(i))
        agent.step(float(i), DT)


@pytest.mark.parametrize("distance_m,youbot1_yaw_rad",
                         [(1.4, math.pi), (C.keep_clear_m, math.pi), (1.9, math.pi / 2),
                          (2.0, 2.5)])
def test_youbot1_still_there_is_seen(sim, distance_m, youbot1_yaw_rad):
    agent = youbot2_after_left(sim, REMEMBERED_XY_M, youbot2_x_m=REMEMBERED_XY_M[0] - distance_m,
                               youbot1_yaw_rad=youbot1_yaw_rad)
    assert box_empty(agent) is False
    frames(agent, 5)
    assert agent.ctx.mem.partner_xy_odom is not None  # it keeps clear
    assert agent.ctx.mem.partner_gone_s is None and agent.phase == "search_place"


@pytest.mark.parametrize("off_xy_m", [(0.0, 1.0), (0.0, -1.0), (0.15, 1.1)])
def test_youbot1_gone_sideways_frees_its_place(sim, off_xy_m):
    agent = youbot2_after_left(sim, np.add(REMEMBERED_XY_M, off_xy_m))
    assert box_empty(agent) is True
    pose = agent.senses.odom
    agent.senses.on_odom(odom(REMEMBERED_XY_M[0] - 1.0))  # (1 m from the place: held back)
    assert kept_clear(agent.ctx, (0.2, 0.0, 0.0)) == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)
    agent.senses.on_odom(pose)
    depth = agent.senses.depth_mm
    for i in range(C.partner_gone_frames):
        assert agent.ctx.mem.partner_xy_odom is not None
        agent.senses.on_depth(depth, float(i))
        agent.step(float(i), DT)
    assert agent.ctx.mem.partner_xy_odom is None
    assert agent.ctx.mem.partner_gone_s == C.partner_gone_frames - 1
    agent.senses.on_odom(odom(REMEMBERED_XY_M[0] - 1.0))  # nothing holds it back any more
    assert kept_clear(agent.ctx, (0.2, 0.0, 0.0)) == (0.2, 0.0, 0.0)


def test_the_same_depth_frame_counts_once(sim):
    agent = youbot2_after_left(sim, np.add(REMEMBERED_XY_M, (0.0, 1.0)))
    for i in range(2 * C.partner_gone_frames):  # ticks, but no new frame
        agent.step(i * DT, DT)
    assert agent.ctx.mem.partner_xy_odom is not None


def test_a_place_out_of_view_tells_nothing(sim):
    agent = youbot2_after_left(sim, (0.4, 1.5), youbot2_yaw_rad=math.pi)  # looking away
    assert box_empty(agent) is None
    frames(agent, C.partner_gone_frames)
    assert agent.ctx.mem.partner_xy_odom is not None  # no news: it keeps clear
    agent = youbot2_after_left(sim, (0.4, 1.5), youbot2_yaw_rad=1.2)  # 69 deg off: outside
    assert box_empty(agent) is None
    # 40 deg off, at the image's edge: the part of the box in view is free, but youBot_1
    # could stand in the rest of it.
    agent = youbot2_after_left(sim, (0.4, 1.5), youbot2_yaw_rad=-0.70)
    assert box_empty(agent) is None


def test_a_place_half_hidden_by_youbot1_is_not_empty(sim):
    agent = youbot2_after_left(sim, np.add(REMEMBERED_XY_M, (0.0, 0.45)))
    assert box_empty(agent) is False


def youbot1_scan(sim: Simulation, pose) -> Agent:
    """youBot_1's agent (in search_partner, holding the object out) with one real scan from
    ``pose`` (room frame; youBot_2 parked in a corner)."""
    sim.robots["youbot2"].reset((1.5, -1.5, 0.0))
    sim.robots["youbot1"].reset(pose)
    sim.step_tick()
    agent = agent_at("youbot1", "search_partner")
    agent.senses.on_laser(sim.laser_scan("youbot1"))
    return agent


def sweep_guard(agent: Agent) -> SweepClear:
    """The sweep guard round youBot_1's partner search, from its tree."""
    return next(n for n, _ in walk(agent.root)
                if isinstance(n, SweepClear) and "search_partner" in _ancestors(agent, n))


def _ancestors(agent: Agent, node) -> list[str]:
    parents = {id(n): p for n, p in walk(agent.root)}
    names, p = [], parents[id(node)]
    while p is not None:
        names.append(p.name)
        p = parents[id(p)]
    return names


def test_youbot1s_laser_sees_past_its_own_chassis(sim):
    agent = youbot1_scan(sim, (0.0, 0.0, 0.0))  # mid-room: the walls are 2 m away each side
    for side in (math.pi / 2, -math.pi / 2):
        assert agent.senses.laser_ahead_m(side) == pytest.approx(2.0, abs=0.05)
    assert sweep_guard(agent).away() is None
    out = agent.step(0.0, DT)
    assert out.twist[:2] == (0.0, 0.0) and out.twist[2] > 0.0  # free to turn


def test_youbot1_near_a_wall_steps_away_from_it_before_turning(sim):
    agent = youbot1_scan(sim, (0.0, 1.45, 0.0))  # the wall at y = 2 m, 0.55 m to its left
    v_l, v_t, w = sweep_guard(agent).away()
    assert v_t < 0.0 and abs(v_l) < 0.5 * abs(v_t) and w == 0.0
    out = agent.step(0.0, DT)  # the tree: the step away, the search paused
    assert out.twist[1] < 0.0 and out.twist[2] == 0.0 and agent.phase == "search_partner"


def test_the_map_takes_no_return_on_youbot1s_own_body():
    """A return off the chassis' side (a wheel, 0.1 m from the laser) is left out of what the
    map takes in (NaN); one beyond the footprint stays."""
    import math

    import numpy as np

    from protocol import messages as m
    from services.servo.senses import LASER_XY_M, Senses

    s = Senses("youbot1")
    n = 241
    inc = math.radians(1.0)
    ranges = [3.0] * n
    # beam at -110 deg (the right side, backwards): a point 0.1 m away lies on the chassis
    k = 10
    ranges[k] = 0.1
    s.on_laser(m.LaserScan(stamp=0.0, seq=0, tick=0, frame="youbot1/laser_link",
                           angle_min_rad=-math.radians(120.0),
                           angle_max_rad=math.radians(120.0), angle_increment_rad=inc,
                           range_min_m=0.02, range_max_m=5.6, ranges_m=ranges))
    ang, r = s.laser_ranges_off_body()
    assert len(ang) == n and math.isnan(r[k])
    p = LASER_XY_M + 0.1 * np.array([math.cos(ang[k]), math.sin(ang[k])])
    assert abs(p[1]) < 0.25  # on the chassis, not beyond it
    assert np.isfinite(np.delete(r, k)).all() and r[n // 2] == 3.0


def test_a_corrected_pose_moves_on_with_odometry():
    """After the scan matching's correction, odometry's later steps move the corrected pose as
    they move odometry's (in the corrected heading)."""
    import math

    import pytest

    from services.servo.senses import Senses

    s = Senses("youbot1")
    s.on_odom(odom(1.0, 0.0, 0.0))
    s.correct_pose((1.1, 0.2, 0.1))
    assert s.pose_xy_yaw() == pytest.approx((1.1, 0.2, 0.1))
    s.on_odom(odom(2.0, 0.0, 0.0))  # 1 m ahead by odometry
    assert s.pose_xy_yaw() == pytest.approx((1.1 + math.cos(0.1), 0.2 + math.sin(0.1), 0.1))
    assert s.to_base((1.1 + math.cos(0.1), 0.2 + math.sin(0.1))) == pytest.approx([0.0, 0.0],
                                                                                 abs=1e-9)
