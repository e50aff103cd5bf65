"""The servo's pure parts: the PD law, the camera geometry, and youBot_1's state machine."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol import messages as m
from protocol.robot import Q_TUCKED, T_base_camera, ik_closest, mounts, twist_from_wheels
from services.servo.agent import FRONT_X_M, TRACKING, Agent
from services.servo.config import ServoConfig
from services.servo.geometry import ray_plane_z
from services.servo.pd import PdChannel, PdGains, TwistLimiter, TwistLimits
from services.servo.service import wheel_command

INFO = m.CameraInfo(stamp=0.0, seq=0, tick=0, frame="youbot1/camera_optical", width=320,
                    height=240, fx_px=289.7056274847714, fy_px=289.7056274847714, cx_px=159.5,
                    cy_px=119.5, hfov_deg=57.8, vfov_deg=45.0, depth_min_m=0.8, depth_max_m=3.5,
                    rate_hz=15.0)


def look_down_q() -> np.ndarray:
    """An arm pose whose wrist camera looks 40 deg down from 0.35 m, over the front bumper:
    it sees the object from 0.1 m ahead of the bumper (row 176, above the gripper) to 1.1 m."""
    q = ik_closest((0.075, 0.0, 0.075), math.radians(40.0), Q_TUCKED)
    assert T_base_camera("youbot1", q)[2, 3] == pytest.approx(0.35, abs=0.01)
    return q


def agent_in(phase: str) -> Agent:
    """A youBot_1 agent put straight into ``phase`` (its init goal dropped)."""
    agent = Agent("youbot1", ServoConfig())
    agent._pending_goal = None
    agent._enter(phase, 0.0)
    return agent


def joints(q) -> m.JointState:
    return m.JointState(stamp=0.0, tick=0, arm_q_rad=tuple(float(v) for v in q),
                        arm_dq_radps=(0.0,) * 5, finger_position_m=(0.0115, 0.0115),
                        finger_stalled=(False, False))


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


# -- closed loop against a kinematic base ---------------------------------------------------
def synthetic_blob(T_world_cam: np.ndarray, obj_w: np.ndarray) -> m.BlobDetection | None:
    """Project an upright 30 x 90 mm cylinder: centroid of its axis, bbox of its outline."""
    pts = []
    for z in np.linspace(0.0, 0.09, 10):
        for a in np.linspace(0, 2 * math.pi, 16, endpoint=False):
            pts.append(obj_w + np.array([0.015 * math.cos(a), 0.015 * math.sin(a), z]))
    pc = (np.linalg.inv(T_world_cam) @ np.c_[np.array(pts), np.ones(len(pts))].T)[:3]
    if np.any(pc[2] <= 0.05):
        return None
    u = INFO.fx_px * pc[0] / pc[2] + INFO.cx_px
    v = INFO.fy_px * pc[1] / pc[2] + INFO.cy_px
    if u.min() < 0 or u.max() > 319 or v.min() < 0 or v.max() > 239:
        return None
    x0, y0 = int(math.floor(u.min())), int(math.floor(v.min()))
    w, h = int(math.ceil(u.max())) - x0 + 1, int(math.ceil(v.max())) - y0 + 1
    centre = np.linalg.inv(T_world_cam) @ np.array([*(obj_w + [0, 0, 0.045]), 1.0])
    cu = INFO.fx_px * centre[0] / centre[2] + INFO.cx_px
    cv = INFO.fy_px * centre[1] / centre[2] + INFO.cy_px
    return m.BlobDetection(centroid_px=(float(cu), float(cv)), area_px=float(w * h),
                           bbox_px=(x0, y0, w, h), depth_m=None)


def planar(x, y, yaw) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    T[:2, 3] = (x, y)
    return T


def run_approach(obj_xy, start=(0.0, 0.0, 0.0), seconds: float = 40.0):
    """youBot_1 in approach_near with a look-down camera, against a kinematic base."""
    agent = agent_in("approach_near")
    q = look_down_q()
    agent.on_joints(joints(q))
    agent.on_camera_info(INFO)
    x, y, yaw = start
    obj = np.array([*obj_xy, 0.0])
    dt = 1.0 / 30.0
    history = []
    T_base_cam = T_base_camera("youbot1", q)
    for tick in range(int(seconds / dt)):
        now = tick * dt
        if tick % 2 == 0:  # 15 Hz camera
            blob = synthetic_blob(planar(x, y, yaw) @ T_base_cam, obj)
            agent.on_object(m.PerceptionObject(stamp=now, frame_seq=tick, tick=tick,
                                               latency_s=0.0, blob=blob))
        out = agent.step(now, dt)
        v_l, v_t, w = out.twist
        x += (math.cos(yaw) * v_l - math.sin(yaw) * v_t) * dt
        y += (math.sin(yaw) * v_l + math.cos(yaw) * v_t) * dt
        yaw += w * dt
        history.append((now, agent.phase, out.error.get("e_x_px"), out.error.get("e_y_px"),
                        (x, y, yaw), out.ref_px, blob))
        if agent.phase != "approach_near":
            break
    return agent, history


def test_the_servo_reports_its_image_reference_with_the_errors():
    """The dashboard draws (C_xd, C_yd): each error is the reference minus the blob's
    centroid, and the reference is the same point from tick to tick of one approach."""
    _, hist = run_approach((0.75, 0.12), seconds=3.0)
    refs = set()
    for _, _, e_x, e_y, _, ref, blob in hist:
        if e_x is None or blob is None:
            continue
        assert ref[0] - blob.centroid_px[0] == pytest.approx(e_x, abs=1e-6)
        assert ref[1] - blob.centroid_px[1] == pytest.approx(e_y, abs=1e-6)
        refs.add((round(ref[0], 6), round(ref[1], 6)))
    assert len(refs) == 1
    # A phase without an image reference reports none.
    agent = agent_in("search_object")
    assert agent.step(0.0, 1 / 30).ref_px == (None, None)


def test_approach_converges_to_the_paper_stop_without_overshoot():
    agent, hist = run_approach((0.75, 0.12))
    assert agent.phase == "grasp", (agent.phase, agent.failure, hist[-1])
    x, y, _ = hist[-1][4]
    # The object ends 0.1 m ahead of the front bumper, centred (|e_x| < 5 px).
    assert 0.75 - 0.015 - (x + FRONT_X_M) == pytest.approx(0.10, abs=0.01)
    assert abs(0.12 - y) < 0.01
    e_y = [h[3] for h in hist if h[3] is not None]
    e_x = [h[2] for h in hist if h[2] is not None]
    # Stated bound: overshoot past the reference (against the initial error's sign) under 5 px.
    for errors in (e_x, e_y):
        assert abs(errors[0]) > 40.0  # it started far off
        overshoot = max(-math.copysign(1.0, errors[0]) * e for e in errors)
        assert overshoot < 5.0


def test_lost_target_goes_back_to_search():
    cfg = ServoConfig()
    agent = agent_in("approach_near")
    agent.on_joints(joints(look_down_q()))
    agent.on_camera_info(INFO)
    t = 0.0
    while agent.phase == "approach_near":
        agent.on_object(m.PerceptionObject(stamp=t, frame_seq=0, tick=0, latency_s=0.0,
                                           blob=None))
        out = agent.step(t, 1 / 30)
        assert out.twist == (0.0, 0.0, 0.0)  # nothing seen: stand still ...
        t += 1 / 30
    assert agent.phase == "search_object"  # ... until lost, then search again
    assert t == pytest.approx(cfg.lost_s, abs=0.05)
    assert out.arm_goal is not None and out.arm_goal.name == "search"


# -- the state machine ----------------------------------------------------------------------
def done(agent: Agent, now: float) -> None:
    g = agent._goal
    agent.on_arm_status(m.ArmStatus(stamp=now, goal_id=g.goal_id, name=g.name, state="done"))


def test_init_waits_for_the_search_pose_then_aligns_to_the_wall():
    agent = Agent("youbot1", ServoConfig())
    out = agent.step(0.0, 1 / 30)
    assert out.arm_goal.name == "search" and agent.phase == "init"
    done(agent, 0.1)
    agent.step(0.1, 1 / 30)
    assert agent.phase == "align_wall"
    # No valid depth: it turns to find a wall.
    assert agent.step(0.2, 1 / 30).twist[2] > 0
    # Right point farther than the left: turn left (CCW) ... e_d = right - left > 0.
    agent.on_wall_depth(0.3, 1.50, 1.60)
    for i in range(20):
        out = agent.step(0.3 + i / 30, 1 / 30)
    assert out.twist[2] > 0 and out.error["e_d_m"] == pytest.approx(0.10)
    agent.on_wall_depth(1.0, 1.60, 1.50)
    for i in range(60):
        out = agent.step(1.0 + i / 30, 1 / 30)
    assert out.twist[2] < 0
    agent.on_wall_depth(3.0, 1.500, 1.505)
    for i in range(30):
        agent.step(3.0 + i / 30, 1 / 30)
    assert agent.phase == "search_object"


def test_every_timeout_is_defined():
    c = ServoConfig()
    for phase, spec in Agent("youbot1", c).phases.items():
        agent = Agent("youbot1", c)
        agent._enter(phase, 0.0)
        if spec.timeout_s is None:
            continue
        agent.step(spec.timeout_s + 0.1, 1 / 30)
        if phase == "align_wall":
            assert agent.phase == "search_object"  # go on unaligned
        elif phase == "clear_place":
            assert agent.phase == "done"  # as far as it got
        elif phase in TRACKING:  # nothing was ever in view here
            assert agent.phase == "failed" and agent.failure.startswith(
                f"{phase}: lost the target: not seen for"), agent.failure
            assert f"timeout after {spec.timeout_s:g} s" in agent.failure
        else:
            assert agent.phase == "failed" and agent.failure.startswith(f"{phase}: timeout")


def test_search_turns_then_switches_to_the_near_view_and_finds_the_blob():
    c = ServoConfig()
    agent = agent_in("search_object")
    out = agent.step(0.0, 1 / 30)
    assert out.twist[2] != 0.0
    turn_s = 2 * math.pi / c.search_omega_radps
    out = agent.step(turn_s + 0.1, 1 / 30)
    assert out.arm_goal is not None and out.arm_goal.name == "approach"
    blob = m.BlobDetection(centroid_px=(100.0, 150.0), area_px=200.0, bbox_px=(95, 140, 10, 20),
                           depth_m=None)
    for i in range(2):
        agent.on_object(m.PerceptionObject(stamp=turn_s + 0.2 + i, frame_seq=i, tick=i,
                                           latency_s=0.0, blob=blob))
        agent.step(turn_s + 0.2 + i, 1 / 30)
    assert agent.phase == "approach_near"


def scan_with_post(bearing_rad: float, range_m: float, background_m: float = 3.5):
    """A laser scan of open space with one thin post (a few beams wide) at ``bearing_rad``."""
    n = 683
    ang = -math.radians(120) + np.arange(n) * math.radians(240) / (n - 1)
    r = np.full(n, background_m)
    r[np.abs(ang - bearing_rad) < math.radians(0.5)] = range_m
    return m.LaserScan(stamp=0.0, seq=1, tick=0, frame="youbot1/laser_link",
                       angle_min_rad=-math.radians(120), angle_max_rad=math.radians(120),
                       angle_increment_rad=math.radians(240) / (n - 1), range_min_m=0.02,
                       range_max_m=5.6, ranges_m=r.tolist())


def test_search_drives_at_the_lasers_thin_return_after_two_turns():
    c = ServoConfig()
    agent = agent_in("search_object")
    agent.on_laser(scan_with_post(0.6, 2.5))
    turn_s = 2 * math.pi / c.search_omega_radps
    assert agent.step(0.0, 1 / 30).twist[2] > 0  # turns towards it (CCW)
    out = agent.step(2 * turn_s + 0.1, 1 / 30)
    assert out.arm_goal is not None and out.arm_goal.name == "search"  # looks ahead again
    for i in range(30):
        out = agent.step(2 * turn_s + 0.2 + i / 30, 1 / 30)
    assert out.twist[0] == 0.0 and out.twist[2] > 0  # turns to face it first
    agent.on_laser(scan_with_post(0.02, 2.5))
    for i in range(60):
        out = agent.step(2 * turn_s + 1.2 + i / 30, 1 / 30)
    assert out.twist[0] > 0.0  # then drives at it
    agent.on_laser(scan_with_post(0.02, c.object_drive_stop_m - 0.05))
    for i in range(60):
        out = agent.step(2 * turn_s + 3.2 + i / 30, 1 / 30)
    assert out.twist[0] == pytest.approx(0.0) and out.twist[2] > 0  # near: turns to look
    assert agent.phase == "search_object"


def test_grasp_sequence_and_arm_failure():
    agent = agent_in("grasp")
    q = look_down_q()
    agent.on_joints(joints(q))
    agent.on_camera_info(INFO)
    blob = synthetic_blob(T_base_camera("youbot1", q), np.array([0.42, 0.0, 0.0]))
    agent.on_object(m.PerceptionObject(stamp=0.0, frame_seq=0, tick=0, latency_s=0.0, blob=blob))
    out = agent.step(0.0, 1 / 30)
    assert out.arm_goal.name == "pre_grasp"
    assert out.arm_goal.target_base_m == pytest.approx((0.42, 0.0, 0.045), abs=0.005)
    for name in ("grasp", "lift"):
        done(agent, 0.1)
        out = agent.step(0.1, 1 / 30)
        assert out.arm_goal.name == name
    g = agent._goal
    agent.on_arm_status(m.ArmStatus(stamp=0.2, goal_id=g.goal_id, name=g.name, state="failed",
                                    reason="object lost"))
    agent.step(0.2, 1 / 30)
    assert agent.phase == "failed" and "object lost" in agent.failure


def test_align_partner_sends_view_once_aligned():
    agent = agent_in("align_partner")
    agent.on_camera_info(INFO)

    def markers(t, d_left, d_right, cx=159.5):
        mk = m.Marker(text="youbot2/front",
                      corners_px=((cx - 20, 100), (cx + 20, 100), (cx + 20, 140), (cx - 20, 140)),
                      centroid_px=(cx, 120.0), area_px=1600.0, orientation_rad=0.0,
                      corner_depth_m=(d_left, d_right, d_right, d_left))
        return m.PerceptionMarkers(stamp=t, frame_seq=0, tick=0, latency_s=0.0, markers=[mk])

    agent.on_markers(markers(0.0, 1.40, 1.50))
    out = agent.step(0.0, 1 / 30)
    assert out.error["e_d_m"] == pytest.approx(0.10) and not out.words
    t = 0.0
    words = []
    while t < 2.0 and not words:
        t += 1 / 30
        agent.on_markers(markers(t, 1.40, 1.401))
        words = agent.step(t, 1 / 30).words
    assert words == ["view"] and agent.phase == "wait_grasped"
    assert agent.step(t + 0.1, 1 / 30).words == []  # said once


def test_search_partner_steps_to_a_new_vantage_point_after_a_full_turn():
    c = ServoConfig()
    agent = agent_in("search_partner")
    free = m.LaserScan(stamp=0.0, seq=1, tick=0, frame="youbot1/laser_link",
                       angle_min_rad=-math.radians(120), angle_max_rad=math.radians(120),
                       angle_increment_rad=math.radians(240) / 682, range_min_m=0.02,
                       range_max_m=5.6, ranges_m=[3.0] * 683)
    agent.on_laser(free)

    def odom(x):
        return m.Odometry(stamp=0.0, tick=0, pose=m.Pose2D(x_m=x, y_m=0.0, yaw_rad=0.0),
                          v_long_mps=0.0, v_trans_mps=0.0, omega_radps=0.0,
                          wheel_speeds_radps=(0.0,) * 4)

    agent.on_odom(odom(0.0))
    turn_s = 2 * math.pi / c.search_omega_radps
    t = 0.0
    while t < turn_s:
        out = agent.step(t, 1 / 30)
        t += 1 / 30
    assert out.twist[2] > 0  # turned a full turn
    while t < 2 * turn_s + 0.2:  # already at its start: another full turn there
        out = agent.step(t, 1 / 30)
        t += 1 / 30
    assert out.twist[2] > 0
    for _ in range(60):  # then steps ahead (the twist limiter ramps the speeds)
        out = agent.step(t, 1 / 30)
        t += 1 / 30
    assert out.twist[0] > 0 and abs(out.twist[2]) < 1e-9
    agent.on_odom(odom(c.explore_step_m + 0.01))
    for _ in range(60):
        out = agent.step(t, 1 / 30)
        t += 1 / 30
    assert out.twist[2] > 0 and abs(out.twist[0]) < 1e-9  # and turns again
    assert agent.phase == "search_partner"


def test_search_partner_goes_back_to_its_start_after_the_first_full_turn():
    c = ServoConfig()
    agent = agent_in("search_partner")
    agent.on_laser(m.LaserScan(stamp=0.0, seq=1, tick=0, frame="youbot1/laser_link",
                               angle_min_rad=-math.radians(120),
                               angle_max_rad=math.radians(120),
                               angle_increment_rad=math.radians(240) / 682, range_min_m=0.02,
                               range_max_m=5.6, ranges_m=[3.0] * 683))
    x, y, yaw = 1.0, 0.5, 0.0  # 1.1 m from its start, facing away from it
    t, turn_s = 0.0, 2 * math.pi / c.search_omega_radps
    moved_at = None
    while not (agent._went_home and not agent._homing) and t < turn_s + 40.0:
        agent.on_odom(m.Odometry(stamp=t, tick=0, pose=m.Pose2D(x_m=x, y_m=y, yaw_rad=yaw),
                                 v_long_mps=0.0, v_trans_mps=0.0, omega_radps=0.0,
                                 wheel_speeds_radps=(0.0,) * 4))
        v_l, v_t, w = agent.step(t, 1 / 30).twist
        if t < turn_s:
            assert v_l == 0.0 and v_t == 0.0  # the first turn, on the spot
        else:
            yaw += w / 30
        if v_l > 0.0 and moved_at is None:
            moved_at = (x, y, yaw)
        x += math.cos(yaw) * v_l / 30
        y += math.sin(yaw) * v_l / 30
        t += 1 / 30
    # It turned towards its start before driving, then drove there, and turns again.
    assert moved_at is not None
    assert abs(math.remainder(moved_at[2] - math.atan2(-0.5, -1.0), 2 * math.pi)) < 0.25
    assert math.hypot(x, y) < c.home_tol_m + 0.01
    out = agent.step(t, 1 / 30)
    assert out.twist[0] < v_l and out.twist[2] > w and agent.phase == "search_partner"


def test_losing_the_object_after_present_fails_the_later_phases():
    agent = agent_in("present")
    out = agent.step(0.0, 1 / 30)
    assert out.arm_goal.name == "present"
    present_id = out.arm_goal.goal_id
    agent.on_arm_status(m.ArmStatus(stamp=0.1, goal_id=present_id, name="present",
                                    state="done"))
    agent.step(0.1, 1 / 30)
    assert agent.phase == "search_partner"
    agent.step(0.2, 1 / 30)
    agent.on_arm_status(m.ArmStatus(stamp=0.3, goal_id=present_id, name="present",
                                    state="failed", reason="object lost: grip gone"))
    agent.step(0.3, 1 / 30)
    assert agent.phase == "failed" and "object lost" in agent.failure
    assert agent.failure.startswith("search_partner:")


def test_the_approach_does_not_drive_into_something_near_ahead():
    c = ServoConfig()
    agent = agent_in("look_down")
    agent._stage = 1  # the approach pose reached: creeping on
    agent.on_laser(scan_with_post(0.0, 3.0, background_m=3.0))
    for i in range(30):
        out = agent.step(i / 30, 1 / 30)
    assert out.twist[0] > 0.0
    agent.on_laser(scan_with_post(0.0, 3.0, background_m=c.bump_guard_m - 0.05))  # a wall
    for i in range(30):
        out = agent.step(1.0 + i / 30, 1 / 30)
    assert out.twist[0] == pytest.approx(0.0, abs=1e-9)
