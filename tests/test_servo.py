"""The servo's pure parts: the PD law, the camera geometry, and youBot_1's behaviour tree up to
"view" (its senses filled by hand, ticked without Zenoh)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _support import (
    agent_at,
    arm_answer,
    camera_info,
    joints,
    kinematic_base,
    laser_scan,
    odom,
    scan_with_post,
)

from protocol import messages as m
from protocol.robot import Q_TUCKED, T_base_camera, ik_closest, mounts, twist_from_wheels
from services.servo.agent import Agent
from services.servo.config import ServoConfig
from services.servo.geometry import ray_plane_z
from services.servo.pd import PdChannel, PdGains, TwistLimiter, TwistLimits
from services.servo.senses import FRONT_X_M, LASER_XY_M
from services.servo.service import wheel_command
from services.servo.tasks.core import phases

C = ServoConfig()
DT = 1.0 / 30.0
INFO = camera_info("youbot1")


def look_down_q() -> np.ndarray:
    """An arm pose whose wrist camera looks 40 deg down from 0.35 m, over the front bumper:
    it sees the object from 0.1 m ahead of the bumper (row 176, above the gripper) to 1.1 m."""
    q = ik_closest((0.075, 0.0, 0.075), math.radians(40.0), Q_TUCKED)
    assert T_base_camera("youbot1", q)[2, 3] == pytest.approx(0.35, abs=0.01)
    return q


def agent_in(phase: str, q=None) -> Agent:
    """A youBot_1 agent started at ``phase``, with the camera info and (given ``q``) joints."""
    agent = agent_at("youbot1", phase)
    agent.senses.on_camera_info(INFO)
    if q is not None:
        agent.senses.on_joints(joints(q, finger_m=0.0115))
    return agent


# -- PD law ---------------------------------------------------------------------------------
def test_pd_signs_and_magnitudes():
    ch = PdChannel(PdGains(kp=0.01, kd=0.001, u_max=0.2))
    assert ch.update(10.0, 0.0) == pytest.approx(0.1)  # no derivative on the first sample
    assert ch.update(-30.0, 0.0) == pytest.approx(-0.2)  # saturated; same stamp: no new slope
    ch.reset()
    ch.update(0.0, 0.0)
    u = ch.update(5.0, 0.1)  # rising error: derivative adds to the proportional term
    assert 0.05 < u < 0.05 + 0.001 * 50.0
    assert ch.derivative > 0


def test_twist_limiter_bounds_speed_and_acceleration():
    lim = TwistLimiter(TwistLimits(v_max_mps=0.3, omega_max_radps=0.8, a_max_mps2=0.6,
                                   alpha_max_radps2=2.0))
    out = lim(1.0, -1.0, 5.0, 0.1)
    assert out == pytest.approx((0.06, -0.06, 0.2))
    for _ in range(50):
        out = lim(1.0, -1.0, 5.0, 0.1)
    assert out == pytest.approx((0.3, -0.3, 0.8))


def test_wheel_command_is_inverse_eq1_and_respects_wheel_limits():
    cmd = wheel_command((0.2, -0.1, 0.3), 1.0)
    assert twist_from_wheels(cmd.wheel_speeds_radps) == pytest.approx((0.2, -0.1, 0.3))
    fast = wheel_command((5.0, 0.0, 0.0), 1.0)  # scaled into the wheel speed limit
    v, _, _ = twist_from_wheels(fast.wheel_speeds_radps)
    assert 0.0 < v < 5.0


# -- geometry -------------------------------------------------------------------------------
def test_ray_to_floor_recovers_a_projected_point():
    q = look_down_q()
    T = T_base_camera("youbot1", q)
    p = np.array([0.55, 0.03, 0.0])
    pc = np.linalg.inv(T) @ np.array([*p, 1.0])
    u = INFO.fx_px * pc[0] / pc[2] + INFO.cx_px
    v = INFO.fy_px * pc[1] / pc[2] + INFO.cy_px
    origin = T[:3, 3]
    d = T[:3, :3] @ np.array([(u - INFO.cx_px) / INFO.fx_px, (v - INFO.cy_px) / INFO.fy_px, 1])
    hit = ray_plane_z(origin, d / np.linalg.norm(d), 0.0)
    assert hit == pytest.approx(p, abs=1e-9)
    assert mounts("youbot1").camera_parent == "tcp"


