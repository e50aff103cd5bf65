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
    laser_angles,
    laser_scan,
    object_seen,
    odom,
    scan_with_post,
)
from py_trees.common import Status

from protocol import messages as m
from protocol.robot import Q_TUCKED, T_base_camera, ik_closest, mounts, twist_from_wheels
from services.servo.agent import Agent
from services.servo.config import ServoConfig
from services.servo.geometry import ray_plane_z
from services.servo.pd import PdChannel, PdGains, TwistLimiter, TwistLimits
from services.servo.senses import FRONT_X_M, LASER_XY_M
from services.servo.service import wheel_command
from services.servo.tasks.core import phases, walk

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
    q = look_down_q()
    agent = agent_in("approach_near", q)
    x, y, yaw = start
    obj = np.array([*obj_xy, 0.0])
    history = []
    T_base_cam = T_base_camera("youbot1", q)
    for tick in range(int(seconds / DT)):
        now = tick * DT
        if tick % 2 == 0:  # 15 Hz camera
            blob = synthetic_blob(planar(x, y, yaw) @ T_base_cam, obj)
            agent.senses.on_object(m.PerceptionObject(stamp=now, frame_seq=tick, tick=tick,
                                                      latency_s=0.0, blob=blob))
        out = agent.step(now, DT)
        v_l, v_t, w = out.twist
        x += (math.cos(yaw) * v_l - math.sin(yaw) * v_t) * DT
        y += (math.sin(yaw) * v_l + math.cos(yaw) * v_t) * DT
        yaw += w * DT
        history.append((now, agent.phase, out.error.get("e_x_px"), out.error.get("e_y_px"),
                        (x, y, yaw), out.ref_px, blob, out))
        if agent.phase != "approach_near":
            break
    return agent, history


def test_the_servo_reports_its_image_reference_with_the_errors():
    """The dashboard draws (C_xd, C_yd): each error is the reference minus the blob's
    centroid, and the reference is the same point from tick to tick of one approach."""
    _, hist = run_approach((0.75, 0.12), seconds=3.0)
    refs = set()
    for _, _, e_x, e_y, _, ref, blob, _ in hist:
        if e_x is None or blob is None:
            continue
        assert ref[0] - blob.centroid_px[0] == pytest.approx(e_x, abs=1e-6)
        assert ref[1] - blob.centroid_px[1] == pytest.approx(e_y, abs=1e-6)
        refs.add((round(ref[0], 6), round(ref[1], 6)))
    assert len(refs) == 1
    # A phase without an image reference reports none.
    agent = agent_in("search_object")
    assert agent.step(0.0, DT).ref_px == (None, None)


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
    # The grasp starts at once, at the object (its centre's height) in base_link.
    goal = hist[-1][-1].arm_goal
    assert goal is not None and goal.name == "pre_grasp"
    assert goal.target_base_m == pytest.approx((0.75 - x, 0.12 - y, 0.045), abs=0.01)


def test_lost_target_goes_back_to_search():
    agent = agent_in("search_object", look_down_q())
    agent.ctx.mem.arm_pose = "approach"  # found looking down: the near view follows
    blob = m.BlobDetection(centroid_px=(100.0, 150.0), area_px=200.0, bbox_px=(95, 140, 10, 20),
                           depth_m=None)
    t = 0.0
    for _ in range(2):
        agent.senses.on_object(object_seen(blob, t))
        out = agent.step(t, DT)
        t += DT
    assert agent.phase == "approach_near"
    seen_s = t - DT
    while out.arm_goal is None and t < 5.0:
        agent.senses.on_object(object_seen(None, t))
        out = agent.step(t, DT)
        assert agent.ctx.cmd.twist == (0.0, 0.0, 0.0)  # nothing seen: stand still ...
        t += DT
    # ... until lost: the arm back to the search pose ...
    assert out.arm_goal is not None and out.arm_goal.name == "search"
    assert t - DT - seen_s == pytest.approx(C.lost_s, abs=0.05)
    assert out.twist == pytest.approx((0.0, 0.0, 0.0))
    arm_answer(agent, t)
    for i in range(2):  # (a tick for the recovery's end, one for the search's start)
        out = agent.step(t + i * DT, DT)
    assert agent.phase == "search_object" and out.twist[2] > 0.0  # ... and search again


def test_a_lost_target_whose_search_pose_never_comes_times_out():
    agent = agent_in("search_object", look_down_q())
    agent.ctx.mem.arm_pose = "approach"
    blob = m.BlobDetection(centroid_px=(100.0, 150.0), area_px=200.0, bbox_px=(95, 140, 10, 20),
                           depth_m=None)
    for i in range(2):
        agent.senses.on_object(object_seen(blob, i * DT))
        agent.step(i * DT, DT)
    agent.senses.on_object(object_seen(None, 1.0))
    for t in np.arange(1.0, 400.0, 0.5):  # the arm never answers the search goal
        agent.step(float(t), DT)
    longest = max(p.timeout_s or 0.0 for p in phases(agent.root))
    assert 400.0 > longest + C.lost_s
    assert agent.phase == "failed" and "timeout" in agent.failure


# -- the tree's phases ------------------------------------------------------------------------
def test_init_waits_for_the_search_pose_then_aligns_to_the_wall():
    agent = Agent("youbot1", C)
    out = agent.step(0.0, DT)
    assert out.arm_goal.name == "search" and agent.phase == "init"
    assert agent.step(0.05, DT).arm_goal is None and agent.phase == "init"  # sent once
    arm_answer(agent, 0.1)
    agent.step(0.1, DT)
    assert agent.phase == "align_wall"
    # No valid depth: it turns to find a wall.
    assert agent.step(0.2, DT).twist[2] > 0
    # Right point farther than the left: turn left (CCW) ... e_d = right - left > 0.
    agent.senses.on_wall_depth(0.3, 1.50, 1.60)
    for i in range(20):
        out = agent.step(0.3 + i * DT, DT)
    assert out.twist[2] > 0 and out.error["e_d_m"] == pytest.approx(0.10)
    agent.senses.on_wall_depth(1.0, 1.60, 1.50)
    for i in range(60):
        out = agent.step(1.0 + i * DT, DT)
    assert out.twist[2] < 0
    agent.senses.on_wall_depth(3.0, 1.500, 1.505)
    for i in range(30):
        out = agent.step(3.0 + i * DT, DT)
        if out.arm_goal is not None:
            break
    assert agent.phase == "survey" and out.arm_goal.name == "survey"  # looking up, for codes


def survey_agent(q) -> Agent:
    agent = agent_in("survey", q)
    agent.senses.on_odom(odom(0.0))
    out = agent.step(0.0, DT)
    assert out.arm_goal.name == "survey"
    arm_answer(agent, 0.05)
    return agent


def test_the_survey_turns_until_youbot2s_pose_rests_on_its_codes_then_takes_the_search_pose():
    from services.servo.tasks.youbot1 import SURVEY_POSE_SAMPLES

    agent = survey_agent(look_down_q())
    assert agent.step(0.1, DT).twist[2] > 0  # turning
    agent.senses.on_markers(front_code(0.2, 2.0, 2.1))
    t = 0.2
    for _ in range(SURVEY_POSE_SAMPLES + 2):
        out = agent.step(t, DT)
        t += DT
        if agent.phase != "survey":
            break
    assert agent.phase == "to_search_pose" and out.arm_goal.name == "search"
    assert agent.ctx.mem.partner_centre_odom is not None  # remembered for the partner search
    assert len(agent.ctx.mem.partner_poses) >= SURVEY_POSE_SAMPLES
    arm_answer(agent, t)
    agent.step(t + DT, DT)
    assert agent.phase == "search_object"


def test_a_survey_that_sees_no_code_goes_on_after_one_turn():
    agent = survey_agent(look_down_q())
    t, yaw = 0.1, 0.0
    while agent.phase == "survey" and t < 20.0:
        agent.senses.on_odom(odom(0.0, yaw=yaw, stamp=t))
        out = agent.step(t, DT)
        yaw += out.twist[2] * DT
        t += DT
    assert agent.phase == "to_search_pose" and yaw >= 2 * math.pi - 0.1
    assert agent.ctx.mem.partner_centre_odom is None


def front_code(t: float, d_left: float, d_right: float, cx: float = 159.5,
               text: str = "youbot2/front") -> m.PerceptionMarkers:
    """youBot_2's code, 40 px across, its top corners at these depths (m)."""
    mk = m.Marker(text=text,
                  corners_px=((cx - 20, 100), (cx + 20, 100), (cx + 20, 140), (cx - 20, 140)),
                  centroid_px=(cx, 120.0), area_px=1600.0, orientation_rad=0.0,
                  corner_depth_m=(d_left, d_right, d_right, d_left))
    return m.PerceptionMarkers(stamp=t, frame_seq=0, tick=0, latency_s=0.0, markers=[mk])


def stalled_inputs(agent: Agent, phase: str) -> None:
    """What keeps youBot_1's ``phase`` running without ending it: the arm never answers, the
    base never moves, a target in view that the servo never reaches."""
    q = look_down_q()
    agent.senses.on_joints(joints(q))
    if phase in ("approach_far", "approach_near", "grasp"):
        blob = synthetic_blob(T_base_camera("youbot1", q), np.array([0.42, 0.12, 0.0]))
        agent.senses.on_object(object_seen(blob, 0.0))
    if phase == "align_partner":
        agent.senses.on_markers(front_code(0.0, 1.40, 1.50))
    if phase == "clear_place":
        agent.senses.on_odom(odom(0.0))
        agent.senses.on_laser(laser_scan(3.0))


def test_every_timeout_is_defined():
    names = Agent("youbot1", C).phase_names
    assert names[0] == "init" and names[-1] == "clear_place" and len(names) == 18
    first = {}
    for node in phases(Agent("youbot1", C).root):  # a recovery's phase repeats a name
        first.setdefault(node.name, node)
    for node in first.values():
        phase, timeout_s = node.name, node.timeout_s
        assert timeout_s is not None, phase
        agent = agent_in(phase)
        stalled_inputs(agent, phase)
        agent.step(0.0, DT)
        agent.step(timeout_s - 0.1, DT)
        assert agent.phase == phase, (phase, agent.failure)  # running until its timeout
        out = agent.step(timeout_s + 0.1, DT)
        if phase == "align_wall":
            assert node.timeout_ok and agent.phase == "survey"  # go on unaligned
        elif phase == "survey":
            assert node.timeout_ok and agent.phase == "to_search_pose"  # with what it saw
        elif phase == "clear_place":
            assert node.timeout_ok and agent.phase == "done"  # as far as it got
        else:
            assert not node.timeout_ok
            assert agent.phase == "failed", phase
            assert agent.failure.startswith(f"{phase}: timeout after {timeout_s:g} s"), \
                agent.failure
            assert out.arm_goal is None
            for i in range(30):  # it stands (the limiter ramps the twist down)
                out = agent.step(timeout_s + 0.2 + i * DT, DT)
            assert out.twist == (0.0, 0.0, 0.0) and agent.phase == "failed"


def test_search_turns_then_switches_to_the_near_view_and_finds_the_blob():
    agent = agent_in("search_object")
    pose, t, outs = kinematic_base(agent, (0.0, 0.0, 0.0), 0.0, DT,
                                   lambda t, out: out.arm_goal is not None)
    assert outs[0].twist[2] > 0.0
    assert all(o.twist[:2] == (0.0, 0.0) for o in outs)  # on the spot
    # A full turn by odometry in the search pose, then the approach pose (the near floor).
    assert outs[-1].arm_goal.name == "approach"
    assert pose[2] == pytest.approx(2 * math.pi, abs=0.05)
    assert agent.phase == "search_object"
    arm_answer(agent, t)
    blob = m.BlobDetection(centroid_px=(100.0, 150.0), area_px=200.0, bbox_px=(95, 140, 10, 20),
                           depth_m=None)
    agent.senses.on_object(object_seen(blob, t))
    agent.step(t, DT)
    assert agent.phase == "search_object"  # one frame is not enough
    agent.senses.on_object(object_seen(blob, t + DT))
    agent.step(t + DT, DT)
    assert agent.phase == "approach_near"  # looking down already: no approach_far


def post_scan(post_xy: np.ndarray):
    """youBot_1's scan of open space with a thin post at ``post_xy`` (odometry frame), by its
    pose."""
    def scan(pose) -> m.LaserScan:
        x, y, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        laser = np.array([x, y]) + np.array([[c, -s], [s, c]]) @ LASER_XY_M
        d = post_xy - laser
        return scan_with_post(math.remainder(math.atan2(d[1], d[0]) - yaw, 2 * math.pi),
                              float(np.hypot(*d)))
    return scan


def laser_range(pose, post_xy) -> float:
    x, y, yaw = pose
    laser = np.array([x, y]) + LASER_XY_M[0] * np.array([math.cos(yaw), math.sin(yaw)])
    return float(np.hypot(*(post_xy - laser)))


def bearing(pose, xy) -> float:
    return math.remainder(math.atan2(xy[1] - pose[1], xy[0] - pose[0]) - pose[2], 2 * math.pi)


def test_search_turns_towards_the_lasers_thin_return():
    for post_bearing in (0.6, -0.6):
        agent = agent_in("search_object")
        agent.senses.on_laser(scan_with_post(post_bearing, 2.5))
        assert math.copysign(1.0, agent.step(0.0, DT).twist[2]) == math.copysign(1.0,
                                                                                post_bearing)


def two_turns_without_the_blob(agent: Agent, scan):
    """Step youBot_1 in search_object through its two turns (search pose, approach pose),
    answering its arm goals; returns the pose and time it looks ahead again at."""
    pose, t = (0.0, 0.0, 0.0), 0.0
    for name, turns in (("approach", 1), ("search", 2)):
        pose, t, outs = kinematic_base(agent, pose, t, DT,
                                       lambda t, out: out.arm_goal is not None, laser=scan)
        assert outs[-1].arm_goal.name == name
        assert pose[2] == pytest.approx(turns * 2 * math.pi, abs=0.05)
        arm_answer(agent, t)
    return pose, t


def test_search_drives_at_the_lasers_thin_return_after_two_turns():
    post = LASER_XY_M + 2.5 * np.array([math.cos(0.6), math.sin(0.6)])
    agent = agent_in("search_object")
    scan = post_scan(post)
    pose, t = two_turns_without_the_blob(agent, scan)  # then looks ahead again
    # Turns to face it first ...
    assert abs(bearing(pose, post)) > C.heading_tol_rad
    pose, t, outs = kinematic_base(agent, pose, t, DT, lambda t, out: out.twist[0] > 0.0,
                                   laser=scan)
    assert all(o.twist[0] == 0.0 for o in outs[:-1]) and outs[len(outs) // 2].twist[2] > 0.0
    assert abs(bearing(pose, post)) < C.heading_tol_rad + 0.05
    # ... then drives at it, straight ...
    start = pose
    pose, t, outs = kinematic_base(agent, pose, t, DT, lambda t, out: out.twist[0] == 0.0,
                                   laser=scan)
    assert math.dist(start[:2], pose[:2]) > 0.5
    assert abs(bearing(pose, post)) < 0.05
    # ... and near it, stops and turns on the spot to look.
    assert laser_range(pose, post) < C.object_drive_stop_m + 0.05
    pose, t, outs = kinematic_base(agent, pose, t, DT,
                                   lambda t, out: abs(out.twist[2]) > 0.2 or t > 60.0,
                                   laser=scan)
    assert all(o.twist[0] == 0.0 for o in outs) and abs(outs[-1].twist[2]) > 0.2
    assert agent.phase == "search_object"


def test_the_drive_at_the_thin_return_stops_where_the_search_pose_sees_it():
    """object_drive_stop_m is from the laser, and the return it drives at does not block its
    own way."""
    post = LASER_XY_M + 2.5 * np.array([math.cos(0.6), math.sin(0.6)])
    agent = agent_in("search_object")
    scan = post_scan(post)
    pose, t = two_turns_without_the_blob(agent, scan)
    pose, t, _ = kinematic_base(agent, pose, t, DT, lambda t, out: out.twist[0] > 0.0,
                                laser=scan)
    pose, t, _ = kinematic_base(agent, pose, t, DT,
                                lambda t, out: agent.ctx.cmd.twist[0] == 0.0, laser=scan)
    stopped_s = t
    # Where the laser shows it object_drive_stop_m away ...
    assert laser_range(pose, post) == pytest.approx(C.object_drive_stop_m, abs=0.05)
    # ... it turns to look at once.
    kinematic_base(agent, pose, t, DT,
                   lambda t, out: abs(agent.ctx.cmd.twist[2]) > 0.0 or t > stopped_s + 5.0,
                   laser=scan)
    assert abs(agent.ctx.cmd.twist[2]) > 0.0 and agent.ctx.now - stopped_s < 0.5


def test_grasp_sequence_and_arm_failure():
    q = look_down_q()
    agent = agent_in("grasp", q)
    blob = synthetic_blob(T_base_camera("youbot1", q), np.array([0.42, 0.0, 0.0]))
    agent.senses.on_object(object_seen(blob, 0.0))
    out = agent.step(0.0, DT)
    assert out.arm_goal.name == "pre_grasp"
    assert out.arm_goal.target_base_m == pytest.approx((0.42, 0.0, 0.045), abs=0.005)
    agent.senses.on_object(object_seen(None, 0.05))  # the target stays fixed from the start
    for name in ("grasp", "lift"):
        arm_answer(agent, 0.1)
        out = agent.step(0.1, DT)
        assert out.arm_goal.name == name
        if name == "grasp":
            assert out.arm_goal.target_base_m == pytest.approx((0.42, 0.0, 0.045), abs=0.005)
    arm_answer(agent, 0.2, "failed", "object lost")
    agent.step(0.2, DT)
    assert agent.phase == "failed" and "object lost" in agent.failure
    assert agent.failure.startswith("grasp: arm goal lift failed")


def test_align_partner_sends_view_once_aligned():
    agent = agent_in("align_partner")
    agent.senses.on_markers(front_code(0.0, 1.40, 1.50))
    out = agent.step(0.0, DT)
    assert out.error["e_d_m"] == pytest.approx(0.10) and not out.words
    assert out.twist[2] > 0.0  # the right corner farther: turn left (CCW)
    t = 0.0
    words = []
    while t < 2.0 and not words:
        t += DT
        agent.senses.on_markers(front_code(t, 1.40, 1.401))
        words = agent.step(t, DT).words
    assert words == ["view"] and agent.phase == "wait_grasped"
    assert t >= C.hold_s  # aligned for hold_s first
    assert agent.step(t + 0.1, DT).words == []  # said once


def test_losing_youbot2s_code_while_aligning_searches_again():
    agent = agent_in("search_partner")
    t = 0.0
    while agent.phase == "search_partner" and t < 1.0:  # the code in view at once
        agent.senses.on_markers(front_code(t, 1.40, 1.50))
        agent.step(t, DT)
        t += DT
    assert agent.phase == "align_partner"
    seen_s = t - DT
    empty = m.PerceptionMarkers(stamp=t, frame_seq=0, tick=0, latency_s=0.0, markers=[])
    agent.senses.on_markers(empty)
    while agent.phase == "align_partner" and t < 5.0:
        out = agent.step(t, DT)
        assert out.words == []
        if agent.phase == "align_partner":
            assert agent.ctx.cmd.twist == (0.0, 0.0, 0.0)  # out of view: standing
        t += DT
    assert agent.phase == "search_partner"  # lost it: the search again, no "view"
    assert t - seen_s == pytest.approx(C.lost_s, abs=0.1)
    assert agent.failure is None


def room_scan(x_min: float, x_max: float, y_min: float, y_max: float):
    """youBot_1's scan in an empty rectangular room (odometry frame, m), by its pose."""
    ang = laser_angles()

    def scan(pose) -> m.LaserScan:
        x, y, yaw = pose
        lx = x + LASER_XY_M[0] * math.cos(yaw)
        ly = y + LASER_XY_M[0] * math.sin(yaw)
        dx, dy = np.cos(yaw + ang), np.sin(yaw + ang)
        with np.errstate(divide="ignore"):
            tx = np.where(dx > 0, (x_max - lx) / dx, (x_min - lx) / dx)
            ty = np.where(dy > 0, (y_max - ly) / dy, (y_min - ly) / dy)
        return laser_scan(np.minimum(np.minimum(np.abs(tx), np.abs(ty)), 5.5))
    return scan


ROOM = (-1.0, 3.0, -1.0, 1.0)
"""A room with youBot_1 at the origin: free ahead (+x, 3 m), walls 1 m away elsewhere."""


def test_search_partner_steps_to_a_new_vantage_point_after_a_full_turn():
    agent = agent_in("search_partner")
    scan = room_scan(*ROOM)
    pose, t, outs = kinematic_base(agent, (0.0, 0.0, 0.0), 0.0, DT,
                                   lambda t, out: out.twist[0] > 0.0, laser=scan)
    assert all(o.twist[:2] == (0.0, 0.0) for o in outs[:-1]) and outs[0].twist[2] > 0
    assert pose[2] > 2 * math.pi - 0.05  # a full turn on the spot first (at least)
    assert math.hypot(*pose[:2]) < 0.002  # (the first tick of the step integrated)
    assert agent.phase == "search_partner"
    start = pose
    # Then ahead into free space (the twist limiter ramps the speeds) ...
    pose, t, outs = kinematic_base(agent, pose, t, DT,
                                   lambda t, out: agent.ctx.cmd.twist[:2] == (0.0, 0.0),
                                   laser=scan)
    assert math.dist(start[:2], pose[:2]) == pytest.approx(C.explore_step_m, abs=0.03)
    assert all(o.twist[0] >= 0.0 and o.twist[1] == 0.0 for o in outs)  # ahead, steering
    heading = math.atan2(pose[1] - start[1], pose[0] - start[0])
    assert abs(math.remainder(heading - start[2], 2 * math.pi)) < C.heading_tol_rad  # ahead
    assert ROOM[0] + 0.65 < pose[0] < ROOM[1] - 0.65 and ROOM[2] + 0.65 < pose[1] < ROOM[3] - 0.65
    # ... and turns there again.
    kinematic_base(agent, pose, t, DT, lambda t, out: agent.ctx.cmd.twist != (0.0, 0.0, 0.0),
                   laser=scan)
    assert agent.ctx.cmd.twist[:2] == (0.0, 0.0) and agent.ctx.cmd.twist[2] > 0.0
    assert agent.phase == "search_partner"


def test_search_partner_steps_towards_the_lasers_freest_way():
    agent = agent_in("search_partner")
    scan = room_scan(*ROOM)  # the freest way: straight ahead after the full turn
    pose, t, outs = kinematic_base(agent, (0.0, 0.0, 0.0), 0.0, DT,
                                   lambda t, out: out.twist[0] > 0.0 or t > 60.0, laser=scan)
    turned = pose[2] - 2 * math.pi
    assert abs(turned) < C.heading_tol_rad + 0.1, f"turned {math.degrees(turned):.0f} deg more"


def test_search_partner_does_not_step_into_something_near_ahead():
    agent = agent_in("search_partner")
    ranges = np.full(683, 3.0)
    # a wall near ahead (wider than youBot_2: no partner-sized thing to go and look at)
    ranges[np.abs(np.linspace(-120.0, 120.0, 683)) < 50.0] = C.explore_free_m - 0.1
    near = lambda pose: laser_scan(ranges)  # noqa: E731
    turn_s = 2 * math.pi / C.search_omega_radps
    pose, _, outs = kinematic_base(agent, (0.0, 0.0, 0.0), 0.0, DT,
                                   lambda t, out: t > 2.5 * turn_s, laser=near)
    assert all(o.twist[:2] == (0.0, 0.0) for o in outs)  # turns on, never steps
    assert pose[2] > 3.0 * math.pi and agent.phase == "search_partner"  # more than a turn


def test_a_code_of_youbot2s_side_remembered_takes_youbot1_round_to_its_front():
    """youbot1.observe remembers youBot_2's front from any of its codes: here youBot_2 stands
    2.5 m ahead facing left (+y), showing youBot_1 its left side. youBot_1 turns towards the
    point 1.4 m in front of its front code, drives there, turns to face the code, and aligns
    once the code is in view."""
    agent = agent_in("search_partner")
    centre = np.array([2.5, 0.0])
    front = centre + np.array([0.0, 0.035 + C.partner_distance_m])
    mem = agent.ctx.mem
    mem.partner_centre_odom = centre
    mem.partner_front_odom = front
    mem.partner_front_heading_rad = -math.pi / 2
    # Open space: no return within the laser's range (one range on every beam is a ring that
    # moves with the robot, which the occupancy grid keeps where the robot was).
    free = lambda pose: laser_scan(0.0)  # noqa: E731
    pose, t, outs = kinematic_base(agent, (0.0, 0.0, 0.0), 0.0, DT,
                                   lambda t, out: out.twist[0] > 0.0, laser=free)
    # Turning towards it first (CCW, on the spot) ...
    assert len(outs) > 10 and all(o.twist[:2] == (0.0, 0.0) for o in outs[:-1])
    assert outs[0].twist[2] > 0.0
    assert abs(bearing(pose, front)) < C.heading_tol_rad + 0.02
    # ... then there, clear of youBot_2 on the way ...
    path = [pose]
    pose, t, outs = kinematic_base(
        agent, pose, t, DT,
        lambda t, out: path.append(agent.senses.pose_xy_yaw()) or out.twist[:2] == (0.0, 0.0),
        laser=free)
    assert math.dist(pose[:2], front) < C.point_tol_m
    assert min(math.dist(p[:2], centre) for p in path) > C.partner_clear_m
    # ... turns to face its front code ...
    pose, t, outs = kinematic_base(
        agent, pose, t, DT,
        lambda t, out: agent.ctx.cmd.twist[2] > 0.0 and out.twist[2] > 0.0 or t > 60.0,
        laser=free)
    assert abs(math.remainder(pose[2] + math.pi / 2, 2 * math.pi)) < C.heading_tol_rad + 0.05
    assert agent.phase == "search_partner"
    # ... and aligns with it once it is in view.
    for i in range(2):
        agent.senses.on_markers(front_code(t + i * DT, 1.4, 1.45))
        agent.step(t + i * DT, DT)
    assert agent.phase == "align_partner"


def test_youbot1_behind_youbot2_goes_round_it_keeping_partner_clear_m():
    agent = agent_in("search_partner")
    centre = np.array([1.8, 0.0])  # youBot_2 facing away: youBot_1 saw its back code
    front = centre + np.array([0.035 + C.partner_distance_m, 0.0])
    mem = agent.ctx.mem
    mem.partner_centre_odom, mem.partner_front_odom = centre, front
    mem.partner_front_heading_rad = math.pi
    path = []
    pose, _, _ = kinematic_base(
        agent, (0.0, 0.0, 0.0), 0.0, DT,
        lambda t, out: path.append(agent.senses.pose_xy_yaw()) or (
            math.dist(path[-1][:2], front) < C.point_tol_m and out.twist[:2] == (0.0, 0.0)
        ) or t > 80.0,
        laser=lambda pose: laser_scan(0.0))  # open space (see above)
    assert math.dist(pose[:2], front) < C.point_tol_m
    assert max(abs(p[1]) for p in path) > 0.9  # round it, not through it
    assert min(math.dist(p[:2], centre) for p in path) >= C.partner_clear_m - 0.02


def box_room_scan(room: tuple[float, float, float, float], box: tuple[float, float, float]):
    """youBot_1's scan in a rectangular room (x_min, x_max, y_min, y_max; odometry frame, m)
    with a square box (centre x, y and side, m; axis-aligned) standing in it, by its pose."""
    ang = laser_angles()
    walls = room_scan(*room)
    bx, by, side = box

    def scan(pose) -> m.LaserScan:
        x, y, yaw = pose
        lx = x + LASER_XY_M[0] * math.cos(yaw)
        ly = y + LASER_XY_M[0] * math.sin(yaw)
        dx, dy = np.cos(yaw + ang), np.sin(yaw + ang)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1x, t2x = (bx - side / 2 - lx) / dx, (bx + side / 2 - lx) / dx
            t1y, t2y = (by - side / 2 - ly) / dy, (by + side / 2 - ly) / dy
        near = np.maximum(np.minimum(t1x, t2x), np.minimum(t1y, t2y))
        far = np.minimum(np.maximum(t1x, t2x), np.maximum(t1y, t2y))
        hit = (near <= far) & (near > 0.0)
        ranges = np.asarray(walls(pose).ranges_m)
        return laser_scan(np.where(hit, np.minimum(ranges, near), ranges))
    return scan


def run_until_node(agent: Agent, scan, name: str, status: Status, limit_s: float):
    """youBot_1 on a kinematic base from the origin, its laser ``scan(pose)``, until the tree's
    node ``name`` has ``status`` or ``limit_s``: the final pose, the time and the poses."""
    node = next(n for n, _ in walk(agent.root) if n.name == name)
    path = []
    pose, t, _ = kinematic_base(
        agent, (0.0, 0.0, 0.0), 0.0, DT,
        lambda t, out: path.append(agent.senses.pose_xy_yaw()) or t > limit_s or
        node.status == status, laser=scan)
    return pose, t, path


def test_search_partner_first_looks_at_a_partner_sized_thing_from_afar():
    """youBot_1 ends the pickup 1 m from a partner-sized box, too near to read codes: before
    any turn on the spot, it drives to ``partner_look_m`` from it and turns to face it."""
    agent = agent_in("search_partner")
    scan = box_room_scan((-3.5, 3.0, -3.0, 3.0), (1.2, 0.0, 0.5))
    pose, t, path = run_until_node(agent, scan, "turn for a code with its pose", Status.RUNNING,
                                   60.0)
    turned = sum(abs(math.remainder(b[2] - a[2], 2 * math.pi))
                 for a, b in zip(path, path[1:], strict=False))
    assert turned < 2 * math.pi + 0.4  # about to drive there, and back to face it: no more
    # (the box's near face at 0.95 m; the laser object's centre is pushed back into the box)
    assert math.dist(pose[:2], (1.07 - C.partner_look_m, 0.0)) < C.point_tol_m + 0.05
    assert abs(math.remainder(pose[2], 2 * math.pi)) < C.heading_tol_rad + 0.05  # facing it
    assert agent.phase == "search_partner" and t < 60.0


def test_youbot1_drives_round_a_box_the_laser_shows_on_a_planned_path():
    """youBot_2's front known behind a box: the drive there plans on the laser's occupancy
    grid and goes round the box, clear of it, where the straight way (and the blocked-way
    check) would stop."""
    agent = agent_in("search_partner")
    mem = agent.ctx.mem
    box = (1.4, 0.0, 0.6)
    mem.partner_front_odom, mem.partner_front_heading_rad = np.array([2.8, 0.0]), 0.0
    scan = box_room_scan((-2.0, 4.5, -2.5, 2.5), box)
    pose, t, path = run_until_node(agent, scan, "drive in front of youbot2", Status.SUCCESS,
                                   90.0)
    assert t < 90.0
    assert math.dist(pose[:2], mem.partner_front_odom) < C.point_tol_m + 0.05
    gap = min(math.hypot(max(abs(p[0] - box[0]) - box[2] / 2, 0.0),
                         max(abs(p[1] - box[1]) - box[2] / 2, 0.0)) for p in path)
    # Round it, clear of it: the plan keeps plan_clearance_m from what the laser has shown; the
    # box's far side, unseen until passed, is passed a little nearer.
    assert gap > 0.3
    assert max(abs(p[1]) for p in path) > box[2] / 2 + 0.35


def test_youbot1_in_front_of_youbot2_backs_away_until_it_reads_the_front_code():
    """Its front estimated a little near (from a code seen from afar): facing it there without
    reading it, youBot_1 backs away, and aligns once it reads it."""
    agent = agent_in("search_partner")
    mem = agent.ctx.mem
    mem.partner_centre_odom, mem.partner_front_odom = np.array([1.2, 0.0]), np.zeros(2)
    mem.partner_front_heading_rad = 0.0
    free = lambda pose: laser_scan(3.0)  # noqa: E731
    pose, t, outs = kinematic_base(agent, (0.0, 0.0, 0.0), 0.0, DT,
                                   lambda t, out: out.twist[0] < -0.05 or t > 10.0, laser=free)
    assert outs[-1].twist[1:] == pytest.approx((0.0, 0.0), abs=1e-9)  # straight back
    pose, t, outs = kinematic_base(agent, pose, t, DT,
                                   lambda t, out: pose_moved(agent) > 0.3, laser=free)
    agent.senses.on_markers(front_code(t, 1.8, 1.85))
    for i in range(3):
        agent.senses.on_markers(front_code(t + i * DT, 1.8, 1.85))
        agent.step(t + i * DT, DT)
    assert agent.phase == "align_partner"


def pose_moved(agent: Agent) -> float:
    x, y, _ = agent.senses.pose_xy_yaw()
    return math.hypot(x, y)


def test_losing_the_object_after_present_fails_the_later_phases():
    agent = agent_in("present")
    out = agent.step(0.0, DT)
    assert out.arm_goal.name == "present"
    present_id = out.arm_goal.goal_id
    arm_answer(agent, 0.1)
    agent.step(0.1, DT)
    assert agent.phase == "search_partner"
    agent.step(0.2, DT)
    agent.senses.on_arm_status(m.ArmStatus(stamp=0.3, goal_id=present_id, name="present",
                                           state="failed", reason="object lost: grip gone"))
    out = agent.step(0.3, DT)
    assert agent.phase == "failed" and "object lost" in agent.failure
    assert agent.failure.startswith("search_partner:")
    assert out.arm_goal is None and agent.step(0.4, DT).twist == pytest.approx((0.0, 0.0, 0.0),
                                                                                abs=0.02)


def test_the_approach_does_not_drive_into_something_near_ahead():
    agent = agent_in("look_down")
    assert agent.step(0.0, DT).arm_goal.name == "approach"
    arm_answer(agent, 0.0)  # the approach pose reached: creeping on
    agent.senses.on_laser(scan_with_post(0.0, 3.0, background_m=3.0))
    for i in range(30):
        out = agent.step(i * DT, DT)
    assert out.twist[0] == pytest.approx(C.creep_speed_mps)
    agent.senses.on_laser(scan_with_post(0.0, 3.0, background_m=C.bump_guard_m - 0.05))
    for i in range(30):
        out = agent.step(1.0 + i * DT, DT)
    assert out.twist[0] == pytest.approx(0.0, abs=1e-9)
    assert agent.phase == "look_down"
