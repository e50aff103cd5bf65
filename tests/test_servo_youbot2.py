"""youBot_2's phases and their exit conditions, and youBot_1's after "view" (pure, no Zenoh)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol import messages as m
from protocol.robot import T_base_camera, ik_closest
from services.servo.agent import Agent
from services.servo.config import ServoConfig

C = ServoConfig()
DT = 1.0 / 30.0
INFO = m.CameraInfo(stamp=0.0, seq=0, tick=0, frame="youbot2/camera_optical", width=320,
                    height=240, fx_px=289.7056274847714, fy_px=289.7056274847714, cx_px=159.5,
                    cy_px=119.5, hfov_deg=57.8, vfov_deg=45.0, depth_min_m=0.8, depth_max_m=3.5,
                    rate_hz=15.0)
T_CAM = T_base_camera("youbot2", np.zeros(5))
HELD_HEIGHT_M = 0.451  # where youBot_1 holds the end face out (a little off the agreed 0.45)


def agent_in(robot: str, phase: str) -> Agent:
    agent = Agent(robot, C)
    agent._pending_goal = None
    agent._enter(phase, 0.0)
    agent.on_camera_info(INFO)
    agent.on_joints(joints())
    return agent


def joints(stalled: bool = False) -> m.JointState:
    return m.JointState(stamp=0.0, tick=0, arm_q_rad=(0.0,) * 5, arm_dq_radps=(0.0,) * 5,
                        finger_position_m=(0.005, 0.005), finger_stalled=(stalled, stalled))


def odom(x: float, y: float = 0.0, yaw: float = 0.0) -> m.Odometry:
    return m.Odometry(stamp=0.0, tick=0, pose=m.Pose2D(x_m=x, y_m=y, yaw_rad=yaw), v_long_mps=0.0,
                      v_trans_mps=0.0, omega_radps=0.0, wheel_speeds_radps=(0.0,) * 4)


def end_face_blob(end_base: np.ndarray) -> m.BlobDetection:
    """The blob of the held object seen from youBot_2's pedestal camera: its end face (a disc
    facing the camera) and the first 5 cm of its side, pointing away along +x."""
    pts = []
    for a in np.linspace(0.0, 2.0 * math.pi, 24, endpoint=False):
        for s in np.linspace(0.0, 0.05, 6):
            pts.append(end_base + [s, 0.015 * math.cos(a), 0.015 * math.sin(a)])
    pc = (np.linalg.inv(T_CAM) @ np.c_[np.array(pts), np.ones(len(pts))].T)[:3]
    u = INFO.fx_px * pc[0] / pc[2] + INFO.cx_px
    v = INFO.fy_px * pc[1] / pc[2] + INFO.cy_px
    x0, y0 = int(math.floor(u.min())), int(math.floor(v.min()))
    w, h = int(math.ceil(u.max())) - x0, int(math.ceil(v.max())) - y0
    c = np.linalg.inv(T_CAM) @ np.array([*end_base, 1.0])
    depth = float(c[2]) if c[2] >= INFO.depth_min_m else None
    return m.BlobDetection(centroid_px=(float(INFO.fx_px * c[0] / c[2] + INFO.cx_px),
                                        float(INFO.fy_px * c[1] / c[2] + INFO.cy_px)),
                           area_px=float(w * h), bbox_px=(x0, y0, w, h), depth_m=depth)


def done(agent: Agent, now: float, state: str = "done", reason: str | None = None) -> None:
    g = agent._goal
    agent.on_arm_status(m.ArmStatus(stamp=now, goal_id=g.goal_id, name=g.name, state=state,
                                    reason=reason))


# -- youBot_2 ---------------------------------------------------------------------------------
def test_youbot2_stays_put_until_it_hears_view():
    agent = Agent("youbot2", C)
    assert agent.step(0.0, DT).arm_goal.name == "search"
    done(agent, 0.1)
    for i in range(60):
        out = agent.step(0.1 + i * DT, DT)
        assert out.twist == (0.0, 0.0, 0.0) and agent.phase == "wait_view"
    agent.on_word("view")
    agent.step(2.5, DT)
    assert agent.phase == "approach_object"


def run_approach(start_gap_m: float, lateral_m: float, seconds: float = 60.0):
    """youBot_2 in approach_object against a kinematic base; the held end face at
    (start_gap_m, lateral_m) ahead of its base centre."""
    agent = agent_in("youbot2", "approach_object")
    end_w = np.array([start_gap_m, lateral_m, HELD_HEIGHT_M])
    x = y = 0.0
    out = None
    for tick in range(int(seconds / DT)):
        now = tick * DT
        if tick % 2 == 0:
            agent.on_object(m.PerceptionObject(
                stamp=now, tick=tick, frame_seq=tick, latency_s=0.0,
                blob=end_face_blob(end_w - [x, y, 0.0])))
        out = agent.step(now, DT)
        v_l, v_t, w = out.twist
        assert w == 0.0 and v_l >= -1e-9  # it approaches, never backs into a near miss
        x, y = x + v_l * DT, y + v_t * DT
        if agent.phase != "approach_object":
            break
    return agent, out, end_w - [x, y, 0.0]


def test_approach_object_stops_at_the_take_point_and_targets_the_measured_end_face():
    agent, out, end_base = run_approach(1.40, 0.06)
    assert agent.phase == "take"
    assert end_base[0] == pytest.approx(C.take_end_x_m, abs=0.03)  # 2 px: 1.4 cm a pixel
    assert abs(end_base[1]) < 0.005
    # The height came from depth while the face was beyond 0.8 m, not from the agreed 0.45 m.
    assert agent.obj_height_m == pytest.approx(HELD_HEIGHT_M, abs=0.002)
    out = agent.step(agent.phase_since + DT, DT)
    assert out.arm_goal.name == "take"
    np.testing.assert_allclose(out.arm_goal.target_base_m, end_base, atol=0.006)


def test_approach_object_errors_point_the_way():
    agent = agent_in("youbot2", "approach_object")
    agent.on_object(m.PerceptionObject(stamp=0.0, tick=0, frame_seq=0, latency_s=0.0,
                                       blob=end_face_blob(np.array([1.2, -0.1, 0.45]))))
    out = agent.step(0.0, DT)
    assert out.error["e_y_px"] > 0 and out.twist[0] > 0  # far: forward
    assert out.error["e_x_px"] < 0 and out.twist[1] < 0  # to the right (-y): sideways right


def in_take_stage(force_n: float = 0.0) -> Agent:
    agent = agent_in("youbot2", "take")
    agent.obj_height_m = HELD_HEIGHT_M
    agent.on_object(m.PerceptionObject(stamp=0.0, tick=0, frame_seq=0, latency_s=0.0,
                                       blob=end_face_blob(np.array([0.48, 0.0, 0.451]))))
    out = agent.step(0.0, DT)
    assert out.arm_goal.name == "take"
    return agent


def test_grasped_only_after_the_fingers_held_for_the_settling_time():
    agent = in_take_stage()
    done(agent, 0.5)
    t = 0.5
    agent.on_joints(joints(stalled=True))
    for _ in range(int(0.8 * C.grasped_settle_s / DT)):  # most of the settling time ...
        t += DT
        assert agent.step(t, DT).words == []
    agent.on_joints(joints(stalled=False))  # ... then a slip: it starts over
    t += DT
    assert agent.step(t, DT).words == []
    agent.on_joints(joints(stalled=True))
    words, start = [], t
    while not words and t < start + 3.0:
        t += DT
        words = agent.step(t, DT).words
    assert words == ["grasped"] and agent.phase == "wait_left"
    assert t - start >= C.grasped_settle_s


def test_a_missed_take_backs_off_and_approaches_again_then_fails():
    agent = in_take_stage()
    x, t = 0.0, 1.0
    agent.on_odom(odom(x))
    for attempt in range(C.take_retries + 1):
        done(agent, t, "failed", "missed: a finger touched something during the insertion")
        out = agent.step(t, DT)
        if attempt == C.take_retries:
            break
        assert out.arm_goal.name == "search"  # open and out of the way; youBot_1 still holds
        done(agent, t + 0.5)
        assert agent.step(t + 0.5, DT).twist[0] < 0  # backing off
        x -= C.take_back_off_m + 0.01
        agent.on_odom(odom(x))
        agent.step(t + 1.0, DT)
        assert agent.phase == "approach_object"
        agent._enter("take", t + 1.0)
        agent.on_object(m.PerceptionObject(stamp=t + 1.0, tick=0, frame_seq=0, latency_s=0.0,
                                           blob=end_face_blob(np.array([0.48, 0.0, 0.451]))))
        assert agent.step(t + 1.0, DT).arm_goal.name == "take"
        t += 2.0
    assert agent.phase == "failed" and "take failed 3 times" in agent.failure


def test_wait_left_holds_still_and_times_out_holding():
    agent = agent_in("youbot2", "wait_left")
    for i in range(100):
        assert agent.step(i * DT, DT).twist == (0.0, 0.0, 0.0)
    agent.step(C.wait_left_timeout_s + 1.0, DT)
    assert agent.phase == "failed" and "still holding" in agent.failure


def test_left_lets_youbot2_back_away_then_carry():
    agent = agent_in("youbot2", "wait_left")
    agent.on_odom(odom(0.0))
    agent.on_word("left")
    agent.step(0.0, DT)
    assert agent.phase == "back_away"
    assert agent.step(0.1, DT).twist[0] < 0
    agent.on_odom(odom(-C.back_off2_m - 0.01))
    out = agent.step(0.2, DT)
    assert agent.phase == "carry" and out.arm_goal.name == "carry"


def place_marker(t: float, depth_m: float, d_left: float | None = None,
                 cx: float = 159.5) -> m.PerceptionMarkers:
    """The place code straight ahead of the camera at ``depth_m`` (its centre at camera height).
    """
    dl = depth_m if d_left is None else d_left
    mk = m.Marker(text="place", corners_px=((cx - 60, 60), (cx + 60, 60), (cx + 60, 180),
                                            (cx - 60, 180)),
                  centroid_px=(cx, 119.5), area_px=14400.0, orientation_rad=0.0,
                  corner_depth_m=(dl, depth_m, depth_m, dl))
    return m.PerceptionMarkers(stamp=t, frame_seq=0, tick=0, latency_s=0.0, markers=[mk])


def test_search_place_spins_until_the_code_then_aligns():
    agent = agent_in("youbot2", "search_place")
    assert agent.step(0.0, DT).twist[2] > 0
    agent.on_markers(place_marker(0.1, 1.6))
    agent.step(0.1, DT)
    agent.step(0.2, DT)
    assert agent.phase == "align_place"


def test_align_place_turns_to_square_up_then_approaches_to_the_arms_reach():
    agent = agent_in("youbot2", "align_place")
    agent.on_markers(place_marker(0.0, 1.60, d_left=1.55))  # left side nearer: turn right
    out = agent.step(0.0, DT)
    assert out.error["e_d_m"] == pytest.approx(0.05) and out.twist[2] > 0 or out.twist[2] < 0
    t = 0.0
    while agent.phase == "align_place" and t < 3.0:
        t += DT
        agent.on_markers(place_marker(t, 1.60))
        agent.step(t, DT)
    assert agent.phase == "approach_place"
    cam_x = float(T_CAM[0, 3])
    # The spot lies place_spot_from_board_m in front of the code: at the reach it is done.
    stop_depth = C.place_reach_x_m + C.place_spot_from_board_m - cam_x
    agent.on_markers(place_marker(t, stop_depth + 0.3))
    out = agent.step(t + DT, DT)
    assert out.twist[0] > 0 and abs(out.twist[1]) < 1e-3  # longitudinal (Figure 15)
    assert out.error["e_z_m"] == pytest.approx(0.3, abs=1e-6)
    t += DT
    while agent.phase == "approach_place" and t < 10.0:
        t += DT
        agent.on_markers(place_marker(t, stop_depth))
        agent.step(t, DT)
    assert agent.phase == "place"
    out = agent.step(t + DT, DT)
    assert out.arm_goal.name == "place"
    np.testing.assert_allclose(out.arm_goal.target_base_m, (C.place_reach_x_m, 0.0, 0.0),
                               atol=0.01)


def test_approach_place_corrects_a_lateral_offset_of_the_spot():
    agent = agent_in("youbot2", "approach_place")
    cam_x = float(T_CAM[0, 3])
    stop_depth = C.place_reach_x_m + C.place_spot_from_board_m - cam_x
    t = 0.0
    for _ in range(60):  # the code (and the spot) 58 px right of the centre at the reach
        t += DT
        agent.on_markers(place_marker(t, stop_depth, cx=217.5))
        out = agent.step(t, DT)
    assert agent.phase == "approach_place"  # not at the spot yet: it is off to the right
    assert out.twist[1] < 0.0 and out.error["e_z_m"] == pytest.approx(0.0, abs=0.01)
    while agent.phase == "approach_place" and t < 5.0:
        t += DT
        agent.on_markers(place_marker(t, stop_depth))
        agent.step(t, DT)
    assert agent.phase == "place"


def test_after_the_place_youbot2_leaves_and_stows():
    agent = agent_in("youbot2", "place")
    agent.on_odom(odom(0.0))
    agent.on_markers(place_marker(0.0, 1.2))
    assert agent.step(0.0, DT).arm_goal.name == "place"
    done(agent, 5.0)
    agent.step(5.0, DT)
    assert agent.phase == "leave" and agent.step(5.1, DT).twist[0] < 0
    agent.on_odom(odom(-C.retreat_m - 0.01))
    assert agent.step(5.2, DT).arm_goal.name == "stow"
    done(agent, 6.0)
    agent.step(6.0, DT)
    assert agent.phase == "done"


# -- youBot_1 after "view" --------------------------------------------------------------------
def test_youbot1_opens_only_after_grasped_then_says_left_backs_off_and_stows():
    agent = agent_in("youbot1", "wait_grasped")
    agent.on_odom(odom(0.0))
    for word in ("view", "left"):  # not its cue (a stray or repeated word)
        agent.on_word(word)
    for i in range(60):
        out = agent.step(i * DT, DT)
        assert out.arm_goal is None and agent.phase == "wait_grasped"
    agent.on_word("grasped")
    out = agent.step(2.0, DT)
    assert agent.phase == "release" and out.arm_goal.name == "release"
    assert agent.step(2.1, DT).words == []  # "left" only once the gripper is open
    done(agent, 2.5)
    out = agent.step(2.5, DT)
    assert out.words == ["left"] and agent.phase == "retreat"
    assert agent.step(2.6, DT).twist[0] < 0
    agent.on_odom(odom(-C.retreat_m - 0.01))
    out = agent.step(2.7, DT)
    assert agent.phase == "stow" and out.arm_goal.name == "stow"
    done(agent, 3.0)
    agent.step(3.0, DT)
    assert agent.phase == "clear_place"
    agent.step(3.1, DT)  # without a laser scan it does not move blind
    assert agent.phase == "done"


def laser(ahead_m: float) -> m.LaserScan:
    n = 683
    return m.LaserScan(stamp=0.0, seq=0, tick=0, frame="youbot1/laser", angle_min_rad=-2.0944,
                       angle_max_rad=2.0944, angle_increment_rad=4.1888 / (n - 1),
                       range_min_m=0.02, range_max_m=5.6, ranges_m=[ahead_m] * n)


def test_youbot1_gets_out_of_the_way_of_the_place_spot_it_saw():
    from services.arm.geometry import tcp_target_arm0

    agent = agent_in("youbot1", "search_partner")
    q = ik_closest(tcp_target_arm0((0.45, 0.0, 0.45)), 0.0, np.zeros(5))  # present: level
    agent.on_joints(m.JointState(stamp=0.0, tick=0, arm_q_rad=tuple(float(v) for v in q),
                                 arm_dq_radps=(0.0,) * 5, finger_position_m=(0.005, 0.005),
                                 finger_stalled=(True, True)))
    agent.on_odom(odom(0.5, 0.0, math.pi / 2))  # facing +y; the code 1.6 m ahead of the camera
    mk = place_marker(0.0, 1.6).markers[0]
    agent.on_markers(m.PerceptionMarkers(stamp=0.0, frame_seq=0, tick=0, latency_s=0.0,
                                         markers=[mk]))
    cam_x = float(T_base_camera("youbot1", q)[0, 3])
    # The code's centre 1.6 m ahead of the camera, the spot 0.58 m back towards the robot.
    np.testing.assert_allclose(agent.place_spot_odom,
                               (0.5, cam_x + 1.6 - C.place_spot_from_board_m), atol=0.02)
    spot = agent.place_spot_odom.copy()
    agent._enter("clear_place", 1.0)
    agent.on_laser(laser(3.0))
    x, y, yaw = 0.5, 0.0, math.pi / 2
    t = 1.0
    while agent.phase == "clear_place" and t < 40.0:
        agent.on_odom(odom(x, y, yaw))
        v_l, v_t, w = agent.step(t, DT).twist
        x += (math.cos(yaw) * v_l - math.sin(yaw) * v_t) * DT
        y += (math.sin(yaw) * v_l + math.cos(yaw) * v_t) * DT
        yaw += w * DT
        t += DT
    assert agent.phase == "done"
    # 1 m sideways at least; with the spot 1.3 m ahead that leaves it over 1.5 m from it.
    assert 0.5 - x == pytest.approx(C.clear_side_m, abs=0.01)
    assert math.dist((x, y), spot) > C.clear_place_m
    assert yaw == math.pi / 2 and y == pytest.approx(0.0, abs=1e-9)  # sideways, no turn
    assert x < 0.5  # to its left (-x here): the spot is straight ahead, a tie goes left
    # Blocked by the laser: it does not drive.
    agent._enter("clear_place", 50.0)
    agent.on_odom(odom(*(spot + np.array([0.3, 0.0]))))
    agent.on_laser(laser(0.3))
    for i in range(300):
        out = agent.step(50.0 + i * DT, DT)
        if agent.phase == "done":
            break
        assert out.twist[0] == 0.0
    assert agent.phase == "done"


def drive(agent: Agent, pose, t: float, until_s: float):
    """Step ``agent`` on a kinematic base from ``pose`` (x, y, yaw) until its phase changes
    or ``until_s``; returns the final pose, time and the last twist."""
    x, y, yaw = pose
    phase, twist = agent.phase, (0.0, 0.0, 0.0)
    while agent.phase == phase and t < until_s:
        agent.on_odom(odom(x, y, yaw))
        twist = agent.step(t, DT).twist
        v_l, v_t, w = twist
        x += (math.cos(yaw) * v_l - math.sin(yaw) * v_t) * DT
        y += (math.sin(yaw) * v_l + math.cos(yaw) * v_t) * DT
        yaw += w * DT
        t += DT
    return (x, y, yaw), t, twist


def test_youbot1_that_never_saw_the_place_clears_to_its_freer_side():
    agent = agent_in("youbot1", "clear_place")
    ranges = np.array(laser(3.0).ranges_m)
    ranges[np.linspace(-2.0944, 2.0944, len(ranges)) > 0.5] = 1.0  # its left: 1 m to a wall
    agent.on_laser(laser(3.0).model_copy(update={"ranges_m": ranges.tolist()}))
    (x, y, yaw), _, _ = drive(agent, (0.0, 0.0, 0.0), 0.0, 30.0)
    assert agent.phase == "done"
    assert x == pytest.approx(0.0, abs=1e-9) and yaw == 0.0  # sideways, no turn
    assert y == pytest.approx(-C.clear_side_m, abs=0.02)  # to the right, the freer side


def scan_with_wall(left_m: float) -> m.LaserScan:
    """youBot_1's scan with a wall along its left, ``left_m`` from the base centre."""
    scan = laser(5.0)
    ang = scan.angle_min_rad + np.arange(len(scan.ranges_m)) * scan.angle_increment_rad
    with np.errstate(divide="ignore"):
        r = np.where(np.sin(ang) > 0.05, left_m / np.sin(ang), 5.0)
    return scan.model_copy(update={"ranges_m": np.minimum(r, 5.0).tolist()})


def test_youbot1_steps_away_from_a_wall_before_it_turns_with_the_object():
    agent = agent_in("youbot1", "search_partner")
    agent.on_laser(scan_with_wall(0.45))  # the held object would hit it turning
    for i in range(30):
        agent.on_odom(odom(0.0))
        v_l, v_t, w = agent.step(i * DT, DT).twist
    # Away from the wall's nearest point the laser sees (just ahead of the base centre).
    assert w == 0.0 and v_t < 0.0 and abs(v_l) < 0.2 * abs(v_t)
    agent.on_laser(scan_with_wall(C.sweep_radius_m + 0.01))  # inside the hysteresis: on
    assert agent.step(1.0, DT).twist[1] < 0.0
    agent.on_laser(scan_with_wall(C.sweep_radius_m + C.sweep_margin_m + 0.01))
    for i in range(30):
        v_l, v_t, w = agent.step(1.0 + (i + 1) * DT, DT).twist
    assert w > 0.0 and v_t == pytest.approx(0.0, abs=1e-9)  # then turns
    assert agent.phase == "search_partner"


def test_youbot1_waiting_for_grasped_times_out_still_holding():
    agent = agent_in("youbot1", "wait_grasped")
    out = agent.step(C.wait_grasped_timeout_s + 1.0, DT)
    assert agent.phase == "failed" and "still holding" in agent.failure
    assert out.arm_goal is None  # no release on the way out


@pytest.mark.parametrize("state,phase", sorted(Agent.RESUME_PHASES.items()))
def test_a_restarted_servo_resumes_from_the_link_state(state, phase):
    robot = "youbot1" if state in ("view_said", "grasped_heard", "left_said") else "youbot2"
    agent = Agent(robot, C)
    agent.resume(state, 80.0)
    assert agent.phase == phase and agent.phase_since == 80.0


def test_after_the_handover_youbot2_never_drives_into_youbot1():
    agent = agent_in("youbot2", "take")  # the take at x = 0.48 m: youBot_1 stands
    agent.obj_height_m = HELD_HEIGHT_M  # 0.99 m ahead, and then backs off 0.30 m
    agent.on_odom(odom(0.0))
    agent.on_object(m.PerceptionObject(stamp=0.0, tick=0, frame_seq=0, latency_s=0.0,
                                       blob=end_face_blob(np.array([0.48, 0.0, 0.451]))))
    assert agent.step(0.0, DT).arm_goal.name == "take"
    expected = 0.48 + C.partner_base_behind_end_m + C.retreat_m
    np.testing.assert_allclose(agent.partner_xy_m, (expected, 0.0), atol=0.01)
    agent._enter("search_place", 1.0)
    agent.on_odom(odom(expected - 1.0, 0.0, 0.0))  # 1 m from it, facing it
    assert agent._keep_clear((0.2, 0.0, 0.3)) == pytest.approx((0.0, 0.0, 0.3), abs=1e-3)
    v_l, v_t, _ = agent._keep_clear((0.2, 0.1, 0.0))  # sideways stays
    assert v_l == pytest.approx(0.0, abs=1e-3) and v_t == pytest.approx(0.1, abs=1e-3)
    assert agent._keep_clear((-0.2, 0.0, 0.0)) == pytest.approx((-0.2, 0.0, 0.0))  # away
    agent.on_odom(odom(expected - 2.0))  # far enough: anything goes
    assert agent._keep_clear((0.2, 0.0, 0.0)) == (0.2, 0.0, 0.0)
    agent.on_odom(odom(expected + 1.0))  # youBot_1 1 m behind it: its rear is clear of it
    assert agent._keep_clear((-0.2, 0.0, 0.0)) == (-0.2, 0.0, 0.0)
    agent.on_odom(odom(expected + C.keep_clear_rear_m - 0.05))  # nearer: no backing into it
    assert agent._keep_clear((-0.2, 0.0, 0.0)) == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)
    agent.on_odom(odom(expected - 1.0))
    agent._enter("approach_object", 2.0)  # a retried take must get close again
    assert agent._keep_clear((0.2, 0.0, 0.0)) == (0.2, 0.0, 0.0)


def test_a_timeout_with_the_target_out_of_view_says_it_was_lost():
    agent = agent_in("youbot2", "approach_object")
    agent.on_object(m.PerceptionObject(stamp=0.0, tick=0, frame_seq=0, latency_s=0.0,
                                       blob=end_face_blob(np.array([1.2, 0.0, 0.45]))))
    agent.step(0.0, DT)
    agent.on_object(m.PerceptionObject(stamp=1.0, tick=1, frame_seq=1, latency_s=0.0, blob=None))
    agent.step(1.0, DT)
    agent.step(C.approach_object_timeout_s + 0.1, DT)
    assert agent.phase == "failed"
    assert agent.failure.startswith("approach_object: lost the target: not seen for")


def test_youbot2_held_back_turns_to_look_at_youbot1s_place():
    agent = agent_in("youbot2", "back_away")
    agent.partner_xy_m = np.array([-0.8, -0.25])  # behind it, a little right, 0.84 m away
    agent.on_odom(odom(0.0))
    t, omegas = 0.0, []
    while t < C.glance_after_s + 1.0:
        out = agent.step(t, DT)
        omegas.append(out.twist[2])
        t += DT
    assert all(w == 0.0 for w in omegas[:int(C.glance_after_s / DT) - 1])  # held back
    assert omegas[-1] < 0.0  # then turns (clockwise: the place is behind it to the right)
    assert out.twist[0] == 0.0 and out.twist[1] == 0.0  # on the spot
    while t < C.glance_after_s + C.glance_timeout_s + 0.5:
        out = agent.step(t, DT)
        t += DT
    for _ in range(30):  # no news within the timeout: the phase's own control again
        out = agent.step(t, DT)
        t += DT
    assert out.twist[2] == pytest.approx(0.0, abs=1e-6) and out.twist[0] > -0.02
    agent.partner_xy_m = None  # seen empty: nothing holds it back any more
    agent._enter("back_away", t)  # (its 10 s timeout has run out meanwhile)
    for _ in range(30):
        out = agent.step(t, DT)
        t += DT
    assert out.twist[0] < 0.0 and agent.phase == "back_away"
