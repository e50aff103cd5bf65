"""youBot_2's tree and its phases' exit conditions, and youBot_1's after "view" (pure, no Zenoh:
the senses filled by hand, the trees ticked)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _support import (
    agent_at,
    arm_answer,
    camera_info,
    joints,
    kept_clear,
    kinematic_base,
    laser_scan,
    object_seen,
    odom,
)
from py_trees.common import Status

from protocol import messages as m
from protocol.robot import T_base_camera, ik_closest
from protocol.task import PLACE_SPOT_FROM_BOARD_M
from services.servo.agent import RESUME_HOLDING_YOUBOT1, RESUME_PHASES, Agent
from services.servo.config import ServoConfig
from services.servo.tasks.core import phases

C = ServoConfig()
DT = 1.0 / 30.0
INFO = camera_info("youbot2")
T_CAM = T_base_camera("youbot2", np.zeros(5))
CAM_XY = T_CAM[:2, 3]
HALF_FOV = math.atan2(INFO.width / 2, INFO.fx_px)
HELD_HEIGHT_M = 0.451  # where youBot_1 holds the end face out (a little off the agreed 0.45)


def agent_in(robot: str, phase: str, config: ServoConfig = C, now: float = 0.0) -> Agent:
    """``robot``'s agent started at ``phase``, with the camera info and joints."""
    agent = agent_at(robot, phase, config, now)
    agent.senses.on_camera_info(camera_info(robot))
    agent.senses.on_joints(joints())
    return agent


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


# -- youBot_2 ---------------------------------------------------------------------------------
def test_youbot2_stays_put_until_it_hears_view():
    agent = Agent("youbot2", C)
    assert agent.step(0.0, DT).arm_goal.name == "search"
    arm_answer(agent, 0.1)
    for i in range(60):
        out = agent.step(0.1 + i * DT, DT)
        assert out.twist == (0.0, 0.0, 0.0) and agent.phase == "wait_view"
    agent.senses.on_word("left")  # not its cue
    agent.step(2.4, DT)
    assert agent.phase == "wait_view"
    agent.senses.on_word("view")
    agent.step(2.5, DT)
    assert agent.phase == "face_object"


def test_after_view_youbot2_turns_to_face_the_object_held_out_at_its_side():
    """youBot_1 stood at youBot_2's left code (its front had no room): the held object is
    1.5 m to youBot_2's left, out of its camera's view. youBot_2 turns towards it, centres
    its blob, then approaches it."""
    agent = agent_in("youbot2", "face_object")
    end_w = np.array([-0.2, 1.5, HELD_HEIGHT_M])
    yaw, t, first = 0.0, 0.0, None
    while t < 30.0 and agent.phase == "face_object":
        agent.senses.on_odom(odom(0.0, 0.0, yaw, t))
        c, s_ = math.cos(yaw), math.sin(yaw)
        end_base = np.array([c * end_w[0] + s_ * end_w[1], -s_ * end_w[0] + c * end_w[1],
                             end_w[2]])
        visible = abs(math.atan2(end_base[1] - CAM_XY[1], end_base[0] - CAM_XY[0])) < HALF_FOV
        agent.senses.on_object(object_seen(end_face_blob(end_base) if visible else None, t))
        out = agent.step(t, DT)
        if agent.phase == "face_object":
            assert out.twist[:2] == (0.0, 0.0)  # on the spot
        first = out.twist[2] if first is None else first
        yaw += out.twist[2] * DT
        t += DT
    assert agent.phase == "approach_object" and first > 0.0  # turned CCW, then approached
    # Facing it: its blob centred, i.e. the camera's axis through it.
    c, s_ = math.cos(yaw), math.sin(yaw)
    end_base = np.array([c * end_w[0] + s_ * end_w[1], -s_ * end_w[0] + c * end_w[1]])
    off = math.atan2(end_base[1] - CAM_XY[1], end_base[0] - CAM_XY[0])
    assert abs(off) < math.atan2(C.face_tol_px + 2.0, INFO.fx_px)


def run_approach(start_gap_m: float, lateral_m: float, seconds: float = 60.0):
    """youBot_2 in approach_object against a kinematic base; the held end face at
    (start_gap_m, lateral_m) ahead of its base centre."""
    agent = agent_in("youbot2", "approach_object")
    end_w = np.array([start_gap_m, lateral_m, HELD_HEIGHT_M])
    x = y = 0.0
    out = None
    for tick in range(int(seconds / DT)):
        now = tick * DT
        agent.senses.on_odom(odom(x, y, 0.0, now))
        if tick % 2 == 0:
            agent.senses.on_object(m.PerceptionObject(
                stamp=now, tick=tick, frame_seq=tick, latency_s=0.0,
                blob=end_face_blob(end_w - [x, y, 0.0])))
        out = agent.step(now, DT)
        v_l, v_t, w = out.twist
        assert w == 0.0 and v_l >= -1e-9  # it approaches, never backs into a near miss
        x, y = x + v_l * DT, y + v_t * DT
        if agent.phase != "approach_object":
            break
    return agent, out, end_w - [x, y, 0.0]


def test_the_end_face_height_comes_from_the_faces_depth_not_the_blobs_centroid_depth():
    """Perception's blob depth is the median about the centroid, on a thin object partly the
    object's side behind the face and returns from behind it: back-projecting the face's
    lower edge at that depth puts the face too low. The nearest surface in the blob box's
    lower half is the face."""
    from services.servo.tasks.features import measure_end_face

    end_base = np.array([1.2, 0.0, HELD_HEIGHT_M])
    blob = end_face_blob(end_base)
    face_z = float((np.linalg.inv(T_CAM) @ np.array([*end_base, 1.0]))[2])
    behind = blob.model_copy(update={"depth_m": face_z + 0.3})
    agent = agent_in("youbot2", "approach_object")
    agent.senses.on_object(m.PerceptionObject(stamp=0.0, tick=0, frame_seq=0, latency_s=0.0,
                                              blob=behind))
    measure_end_face(agent.ctx)
    assert abs(agent.ctx.mem.end_face_height_m - HELD_HEIGHT_M) > 0.01  # without depth: low
    depth = np.zeros((INFO.height, INFO.width), np.uint16)
    x, y, w, h = blob.bbox_px
    depth[y:y + h, x:x + w] = round((face_z + 0.04) * 1000)  # the side, deeper
    depth[y + h // 2:y + h, x:x + w] = round(face_z * 1000)  # the face ...
    depth[y + h // 2:y + h, x] = depth[y + h // 2:y + h, x + w - 1] = 3000  # ... edges: the wall
    agent = agent_in("youbot2", "approach_object")
    agent.senses.on_depth(depth, 0.0)
    agent.senses.on_object(m.PerceptionObject(stamp=0.0, tick=0, frame_seq=0, latency_s=0.0,
                                              blob=behind))
    measure_end_face(agent.ctx)
    assert agent.ctx.mem.end_face_height_m == pytest.approx(HELD_HEIGHT_M, abs=0.003)


def test_approach_object_stops_at_the_take_point_and_targets_the_measured_end_face():
    agent, out, end_base = run_approach(1.40, 0.06)
    assert agent.phase == "take"
    assert end_base[0] == pytest.approx(C.take_end_x_m, abs=0.03)  # 2 px: 1.4 cm a pixel
    assert abs(end_base[1]) < 0.005
    # The height came from depth while the face was beyond 0.8 m, not from the agreed 0.45 m.
    assert agent.ctx.mem.end_face_height_m == pytest.approx(HELD_HEIGHT_M, abs=0.002)
    assert out.arm_goal.name == "take"  # at once
    np.testing.assert_allclose(out.arm_goal.target_base_m, end_base, atol=0.006)


def test_the_take_target_is_where_depth_measured_the_end_face_followed_by_odometry():
    """Beyond the depth minimum the face's position is measured (odometry frame); at the take,
    nearer, the target is that point in base_link, not the pixel row's poorer estimate: a
    blob one row off at the take (1.4 cm of distance there) leaves the target where depth
    put it."""
    agent, out, end_base = run_approach(1.40, 0.06)
    assert agent.ctx.mem.end_face_odom is not None
    np.testing.assert_allclose(agent.ctx.mem.end_face_odom, [1.40, 0.06], atol=0.004)
    from services.servo.tasks.features import end_face_point

    blob = end_face_blob(end_base)
    x0, y0, w, h = blob.bbox_px
    agent.senses.on_object(object_seen(blob.model_copy(update={"bbox_px": (x0, y0 + 1, w, h)}),
                                       99.0))
    np.testing.assert_allclose(end_face_point(agent.ctx), end_base, atol=0.005)
    agent.ctx.mem.end_face_odom = None  # without the measurement: the pixel row's estimate
    assert abs(end_face_point(agent.ctx)[0] - end_base[0]) > 0.008


def test_approach_object_errors_point_the_way():
    agent = agent_in("youbot2", "approach_object")
    agent.senses.on_object(object_seen(end_face_blob(np.array([1.2, -0.1, 0.45])), 0.0))
    out = agent.step(0.0, DT)
    assert out.error["e_y_px"] > 0 and out.twist[0] > 0  # far: forward
    assert out.error["e_x_px"] < 0 and out.twist[1] < 0  # to the right (-y): sideways right


def in_take_stage() -> Agent:
    agent = agent_in("youbot2", "take")
    agent.ctx.mem.end_face_height_m = HELD_HEIGHT_M
    agent.senses.on_object(object_seen(end_face_blob(np.array([0.48, 0.0, 0.451])), 0.0))
    out = agent.step(0.0, DT)
    assert out.arm_goal.name == "take"
    return agent


def test_grasped_only_after_the_fingers_held_for_the_settling_time():
    agent = in_take_stage()
    arm_answer(agent, 0.5)
    t = 0.5
    agent.senses.on_joints(joints(stalled=True))
    for _ in range(int(0.8 * C.grasped_settle_s / DT)):  # most of the settling time ...
        t += DT
        assert agent.step(t, DT).words == []
    agent.senses.on_joints(joints(stalled=False))  # ... then a slip: it starts over
    for _ in range(int(C.grasped_break_s / DT) + 2):  # (a flicker up to grasped_break_s not)
        t += DT
        assert agent.step(t, DT).words == []
    agent.senses.on_joints(joints(stalled=True))
    words, start = [], t
    while not words and t < start + 3.0:
        t += DT
        words = agent.step(t, DT).words
    assert words == ["grasped"] and agent.phase == "wait_left"
    assert t - start >= C.grasped_settle_s
    assert agent.step(t + DT, DT).words == []  # said once


AT_TAKE = np.array([C.take_end_x_m, 0.0, HELD_HEIGHT_M])
"""The held end face where youBot_2's approach ends."""


def step_until(agent: Agent, t: float, until, blob=None, limit_s: float = 5.0):
    """Step ``agent`` (the blob ``blob`` in view each tick, given one) until ``until(out)``;
    returns the time after it and the output."""
    end = t + limit_s
    while t < end:
        if blob is not None:
            agent.senses.on_object(object_seen(blob, t))
        out = agent.step(t, DT)
        t += DT
        if until(out):
            return t, out
    raise AssertionError(f"not within {limit_s} s: {agent.phase} {agent.failure}")


def test_a_missed_take_backs_off_and_approaches_again_then_fails():
    agent = agent_in("youbot2", "approach_object")
    agent.ctx.mem.end_face_height_m = HELD_HEIGHT_M
    blob = end_face_blob(AT_TAKE)
    x, t = 0.0, 0.0
    agent.senses.on_odom(odom(x))
    for attempt in range(C.take_retries + 1):
        # The approach ends at once (the face at the take point), then the take.
        t, out = step_until(agent, t, lambda out: out.arm_goal is not None, blob)
        assert out.arm_goal.name == "take" and agent.phase == "take"
        arm_answer(agent, t, "failed", "missed: a finger touched something during the insertion")
        if attempt == C.take_retries:
            agent.step(t, DT)
            break
        # Open and out of the way; youBot_1 still holds it.
        t, out = step_until(agent, t, lambda out: out.arm_goal is not None, blob, 0.2)
        assert out.arm_goal.name == "search"
        arm_answer(agent, t)
        t, out = step_until(agent, t, lambda out: out.twist[0] < 0.0, blob, 0.2)  # backing off
        assert agent.phase == "take"  # (the failed phase's name until the next one runs)
        x -= C.take_back_off_m + 0.01
        agent.senses.on_odom(odom(x))
        t, _ = step_until(agent, t, lambda out: agent.phase == "approach_object", blob, 0.2)
    assert agent.phase == "failed" and "take failed 3 times" in agent.failure
    assert agent.failure.startswith("take: arm goal take failed 3 times: missed")


def test_a_missed_take_whose_back_off_never_ends_times_out():
    agent = in_take_stage()
    arm_answer(agent, 0.5, "failed", "missed: no grip")
    for t in np.arange(0.5, 300.0, 0.5):  # the arm never answers the search goal
        agent.step(float(t), DT)
    assert 300.0 > C.take_timeout_s + C.approach_object_timeout_s
    assert agent.phase == "failed" and "timeout" in agent.failure


def test_wait_left_holds_still_and_times_out_holding():
    agent = agent_in("youbot2", "wait_left")
    for i in range(100):
        out = agent.step(i * DT, DT)
        assert out.twist == (0.0, 0.0, 0.0) and out.arm_goal is None
    assert agent.phase == "wait_left"
    out = agent.step(C.wait_left_timeout_s + 1.0, DT)
    assert agent.phase == "failed"
    assert agent.failure == f"wait_left: timeout after {C.wait_left_timeout_s:g} s " \
                            "(waiting for 'left')"
    assert out.arm_goal is None and out.twist == (0.0, 0.0, 0.0)  # holding it, not moving


def test_left_lets_youbot2_back_away_then_carry():
    agent = agent_in("youbot2", "wait_left")
    agent.senses.on_odom(odom(0.0))
    agent.step(0.0, DT)
    assert agent.phase == "wait_left"
    agent.senses.on_word("left")
    agent.step(0.05, DT)
    assert agent.phase == "back_away"
    assert agent.step(0.1, DT).twist[0] < 0
    agent.senses.on_odom(odom(-C.back_off2_m - 0.01))
    out = agent.step(0.2, DT)
    assert agent.phase == "carry" and out.arm_goal.name == "carry"


def test_losing_the_object_while_backing_away_fails_it():
    agent = agent_in("youbot2", "wait_left")
    agent.senses.on_odom(odom(0.0))
    agent.senses.on_word("left")
    agent.step(0.0, DT)
    assert agent.phase == "back_away"
    take = agent.ctx.send_goal("take", np.array([0.48, 0.0, 0.45]))  # the arm fails the take
    agent.senses.on_arm_status(m.ArmStatus(  # when the grip goes
        stamp=0.1, goal_id=take, name="take", state="failed", reason="object lost: grip gone"))
    agent.step(0.1, DT)
    assert agent.phase == "failed" and agent.failure.startswith("back_away: arm: object lost")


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
    agent.senses.on_markers(place_marker(0.1, 1.6))
    agent.step(0.1, DT)
    assert agent.phase == "search_place"  # one frame is not enough
    agent.step(0.2, DT)
    assert agent.phase == "align_place"


def test_align_place_turns_to_square_up_then_approaches_to_the_arms_reach():
    agent = agent_in("youbot2", "align_place")
    # The right corner farther (e_d = right - left > 0): turn left (CCW), as the paper's v_a.
    agent.senses.on_markers(place_marker(0.0, 1.60, d_left=1.55))
    out = agent.step(0.0, DT)
    assert out.error["e_d_m"] == pytest.approx(0.05) and out.twist[2] > 0
    t = 0.0
    while agent.phase == "align_place" and t < 3.0:
        t += DT
        agent.senses.on_markers(place_marker(t, 1.60))
        agent.step(t, DT)
    assert agent.phase == "approach_place"
    cam_x = float(T_CAM[0, 3])
    # The spot lies PLACE_SPOT_FROM_BOARD_M in front of the code: at the reach it is done.
    stop_depth = C.place_reach_x_m + PLACE_SPOT_FROM_BOARD_M - cam_x
    agent.senses.on_markers(place_marker(t, stop_depth + 0.3))
    out = agent.step(t + DT, DT)
    assert out.twist[0] > 0 and abs(out.twist[1]) < 1e-3  # longitudinal (Figure 15)
    assert out.error["e_z_m"] == pytest.approx(0.3, abs=1e-6)
    t += DT
    goal = None
    while agent.phase == "approach_place" and t < 10.0:
        t += DT
        agent.senses.on_markers(place_marker(t, stop_depth))
        goal = agent.step(t, DT).arm_goal
    assert agent.phase == "place"
    assert goal is not None and goal.name == "place"  # at once
    np.testing.assert_allclose(goal.target_base_m, (C.place_reach_x_m, 0.0, 0.0), atol=0.01)


def test_losing_the_place_code_while_aligning_searches_again():
    agent = agent_in("youbot2", "search_place")
    t = 0.0
    while agent.phase == "search_place" and t < 1.0:
        agent.senses.on_markers(place_marker(t, 1.6, d_left=1.55))
        agent.step(t, DT)
        t += DT
    assert agent.phase == "align_place"
    seen_s = t - DT
    agent.senses.on_markers(m.PerceptionMarkers(stamp=t, frame_seq=0, tick=0, latency_s=0.0,
                                                markers=[]))
    while agent.phase == "align_place" and t < 5.0:
        agent.step(t, DT)
        if agent.phase == "align_place":
            assert agent.ctx.cmd.twist == (0.0, 0.0, 0.0)  # out of view: standing
        t += DT
    assert agent.phase == "search_place" and agent.failure is None  # the search again
    assert t - seen_s == pytest.approx(C.lost_s, abs=0.1)
    assert agent.step(t, DT).twist[2] > 0.0


def no_markers(t: float) -> m.PerceptionMarkers:
    return m.PerceptionMarkers(stamp=t, frame_seq=0, tick=0, latency_s=0.0, markers=[])


def far_place_marker(t: float, cx: float) -> m.PerceptionMarkers:
    """The place code beyond the depth range (no corner depths), its centroid at column cx."""
    mk = m.Marker(text="place", corners_px=((cx - 8, 112), (cx + 8, 112), (cx + 8, 128),
                                            (cx - 8, 128)),
                  centroid_px=(cx, 119.5), area_px=256.0, orientation_rad=0.0,
                  corner_depth_m=(None, None, None, None))
    return m.PerceptionMarkers(stamp=t, frame_seq=0, tick=0, latency_s=0.0, markers=[mk])


def aligning_on_place_code(cx: float, depth_m: float) -> tuple[Agent, float]:
    """youBot_2 standing at the odometry origin, its search stopped on the place code at
    column ``cx`` and ``depth_m``: the agent in align_place and the sim time."""
    agent, t = agent_in("youbot2", "search_place"), 0.0
    while agent.phase == "search_place" and t < 1.0:
        agent.senses.on_odom(odom(0.0, 0.0, 0.0, t))
        agent.senses.on_markers(place_marker(t, depth_m, cx=cx))
        agent.step(t, DT)
        t += DT
    assert agent.phase == "align_place"
    return agent, t - DT


def test_a_place_code_out_of_the_frame_is_aligned_with_where_it_was_last_seen():
    # Far away the code decodes in some frames only: between them the alignment goes on
    # towards where it was seen (odometry), and only after place_code_kept_s does the wait
    # for it to count as lost begin.
    agent, t = aligning_on_place_code(200.0, 2.6)  # ahead, a little right
    seen = agent.step(t, DT)
    assert seen.error["e_z_m"] == pytest.approx(1.0)
    t, outs = t + DT, []
    while agent.phase == "align_place" and t < 10.0:
        agent.senses.on_odom(odom(0.0, 0.0, 0.0, t))  # standing (the twist not applied)
        agent.senses.on_markers(no_markers(t))
        outs.append((t, agent.step(t, DT)))
        t += DT
    kept = [o for tt, o in outs if tt <= C.place_code_kept_s - DT]
    assert kept and all(o.twist[0] > 0.0 for o in kept)  # on towards it
    # e_x from the remembered centre: the same as the frame's (the base stood still).
    assert kept[-1].error["e_x_px"] == pytest.approx(seen.error["e_x_px"], abs=0.5)
    assert kept[-1].error["e_d_m"] is None  # no squaring up without the code's corners
    assert agent.phase == "search_place" and agent.failure is None
    assert t - 2 * DT == pytest.approx(C.place_code_kept_s + C.lost_s, abs=0.15)


def test_a_far_place_code_without_depth_is_pushed_towards_on_its_ray():
    agent = agent_in("youbot2", "align_place")
    agent.senses.on_odom(odom(0.0, 0.0, 0.0, 0.0))
    agent.senses.on_markers(far_place_marker(0.0, 159.5))
    agent.step(0.0, DT)
    code = agent.ctx.mem.place_code_odom
    assert code is not None and not agent.ctx.mem.place_code_ranged
    # On its ray at the end of the depth range: straight ahead of the camera.
    assert float(code[0]) == pytest.approx(CAM_XY[0] + INFO.depth_max_m, abs=0.05)
    agent.senses.on_odom(odom(0.0, 0.0, 0.0, DT))
    agent.senses.on_markers(no_markers(DT))
    out = agent.step(DT, DT)
    assert out.error["e_z_m"] is None
    assert agent.ctx.cmd.twist[0] == pytest.approx(C.back_off_speed_mps)  # before the limiter


@pytest.mark.parametrize("cx, sign", [(100.0, 1.0), (220.0, -1.0)])
def test_the_place_search_turns_the_short_way_to_where_the_code_was_last_seen(cx, sign):
    agent, t = aligning_on_place_code(cx, 2.0)  # left or right of the image's centre
    t += DT
    while agent.phase == "align_place" and t < 10.0:
        # The base has turned away from it: the code is now behind its side.
        agent.senses.on_odom(odom(0.0, 0.0, -sign * 1.2, t))
        agent.senses.on_markers(no_markers(t))
        agent.step(t, DT)
        t += DT
    assert agent.phase == "search_place"
    assert math.copysign(1.0, agent.step(t, DT).twist[2]) == sign


def test_approach_place_corrects_a_lateral_offset_of_the_spot():
    agent = agent_in("youbot2", "approach_place")
    cam_x = float(T_CAM[0, 3])
    stop_depth = C.place_reach_x_m + PLACE_SPOT_FROM_BOARD_M - cam_x
    t = 0.0
    for _ in range(60):  # the code (and the spot) 58 px right of the centre at the reach
        t += DT
        agent.senses.on_markers(place_marker(t, stop_depth, cx=217.5))
        out = agent.step(t, DT)
    assert agent.phase == "approach_place"  # not at the spot yet: it is off to the right
    assert out.twist[1] < 0.0 and out.error["e_z_m"] == pytest.approx(0.0, abs=0.01)
    while agent.phase == "approach_place" and t < 5.0:
        t += DT
        agent.senses.on_markers(place_marker(t, stop_depth))
        agent.step(t, DT)
    assert agent.phase == "place"


def test_after_the_place_youbot2_leaves_and_stows():
    agent = agent_in("youbot2", "place")
    agent.senses.on_odom(odom(0.0))
    agent.senses.on_markers(place_marker(0.0, 1.2))
    assert agent.step(0.0, DT).arm_goal.name == "place"
    arm_answer(agent, 5.0)
    agent.step(5.0, DT)
    assert agent.phase == "leave" and agent.step(5.1, DT).twist[0] < 0
    agent.senses.on_odom(odom(-C.retreat_m - 0.01))
    assert agent.step(5.2, DT).arm_goal.name == "stow"
    arm_answer(agent, 6.0)
    agent.step(6.0, DT)
    assert agent.phase == "done"
    assert agent.step(6.1, DT).twist == (0.0, 0.0, 0.0) and agent.phase == "done"


def stalled_inputs(agent: Agent, phase: str) -> None:
    """What keeps youBot_2's ``phase`` running without ending it: the arm never answers, the
    base never moves, a target in view that the servo never reaches."""
    if phase in ("approach_object", "take"):
        agent.senses.on_object(object_seen(end_face_blob(np.array([1.2, -0.1, 0.45])), 0.0))
    if phase in ("align_place", "approach_place", "place"):
        agent.senses.on_markers(place_marker(0.0, 1.6, d_left=1.55))


def test_every_timeout_of_youbot2_is_defined():
    names = Agent("youbot2", C).phase_names
    assert names == ["init", "wait_view", "rejoin", "face_object", "approach_object", "take",
                     "wait_left", "back_away", "carry", "search_place", "align_place",
                     "approach_place", "place", "leave", "stow"]
    for node in phases(Agent("youbot2", C).root):
        phase, timeout_s = node.name, node.timeout_s
        if phase == "wait_view":  # youBot_2 waits for youBot_1 as long as it takes
            assert timeout_s is None
            continue
        assert timeout_s is not None and not node.timeout_ok, phase
        agent = agent_in("youbot2", phase)
        stalled_inputs(agent, phase)
        agent.step(0.0, DT)
        agent.step(timeout_s - 0.1, DT)
        assert agent.phase == phase, (phase, agent.failure)  # running until its timeout
        out = agent.step(timeout_s + 0.1, DT)
        assert agent.phase == "failed", phase
        assert agent.failure.startswith(f"{phase}: timeout after {timeout_s:g} s"), agent.failure
        assert out.arm_goal is None


# -- youBot_1 after "view" --------------------------------------------------------------------
def test_youbot1_opens_only_after_grasped_then_says_left_backs_off_and_stows():
    agent = agent_in("youbot1", "wait_grasped")
    agent.senses.on_odom(odom(0.0))
    for word in ("view", "left"):  # not its cue (a stray or repeated word)
        agent.senses.on_word(word)
    for i in range(60):
        out = agent.step(i * DT, DT)
        assert out.arm_goal is None and agent.phase == "wait_grasped" and not out.words
    agent.senses.on_word("grasped")
    out = agent.step(2.0, DT)
    assert agent.phase == "release" and out.arm_goal.name == "release"
    assert agent.step(2.1, DT).words == []  # "left" only once the gripper is open
    arm_answer(agent, 2.5)
    out = agent.step(2.5, DT)
    assert out.words == ["left"] and agent.phase == "retreat"
    assert agent.step(2.6, DT).twist[0] < 0
    agent.senses.on_odom(odom(-C.retreat_m - 0.01))
    out = agent.step(2.7, DT)
    assert agent.phase == "stow" and out.arm_goal.name == "stow"
    arm_answer(agent, 3.0)
    out = agent.step(3.0, DT)  # clear_place: without a laser scan it does not move blind
    clear = next(p for p in phases(agent.root) if p.name == "clear_place")
    assert clear.status == Status.SUCCESS and clear.since == 3.0
    assert agent.phase == "done" and out.twist[1] == 0.0


def present_joints() -> m.JointState:
    from services.arm.geometry import tcp_target_arm0

    q = ik_closest(tcp_target_arm0((0.45, 0.0, 0.45)), 0.0, np.zeros(5))  # present: level
    return joints(q, stalled=True)


def test_youbot1_gets_out_of_the_way_of_the_place_spot_it_saw():
    seer = agent_in("youbot1", "search_partner")
    seer.senses.on_joints(present_joints())
    seer.senses.on_odom(odom(0.5, 0.0, math.pi / 2))  # facing +y; the code 1.6 m ahead
    seer.step(0.0, DT)
    assert seer.ctx.mem.place_spot_odom is None  # not seen yet
    seer.senses.on_markers(place_marker(0.0, 1.6))
    seer.step(DT, DT)
    cam_x = float(T_base_camera("youbot1", seer.senses.joints.arm_q_rad)[0, 3])
    # The code's centre 1.6 m ahead of the camera, the spot 0.58 m back towards the robot.
    spot = seer.ctx.mem.place_spot_odom
    np.testing.assert_allclose(spot, (0.5, cam_x + 1.6 - PLACE_SPOT_FROM_BOARD_M), atol=0.02)
    agent = agent_in("youbot1", "clear_place", now=1.0)  # the same memory, later in the task
    agent.ctx.mem.place_spot_odom = spot.copy()
    (x, y, yaw), _, _ = kinematic_base(agent, (0.5, 0.0, math.pi / 2), 1.0, DT,
                                       lambda t, out: agent.phase != "clear_place" or t > 40.0,
                                       laser=lambda pose: laser_scan(3.0))
    assert agent.phase == "done"
    # 1 m sideways at least; with the spot 1.3 m ahead that leaves it over 1.5 m from it.
    assert 0.5 - x == pytest.approx(C.clear_side_m, abs=0.01)
    assert math.dist((x, y), spot) > C.clear_place_m
    assert yaw == math.pi / 2 and y == pytest.approx(0.0, abs=1e-9)  # sideways, no turn
    assert x < 0.5  # to its left (-x here): the spot is straight ahead, a tie goes left
    # Blocked by the laser: it does not drive.
    agent = agent_in("youbot1", "clear_place", now=50.0)
    agent.ctx.mem.place_spot_odom = spot.copy()
    agent.senses.on_odom(odom(*(spot + np.array([0.3, 0.0]))))
    agent.senses.on_laser(laser_scan(0.3))
    for i in range(300):
        out = agent.step(50.0 + i * DT, DT)
        if agent.phase == "done":
            break
        assert out.twist[0] == 0.0 and out.twist[1] == 0.0
    assert agent.phase == "done"


def test_youbot1_that_never_saw_the_place_clears_to_its_freer_side():
    agent = agent_in("youbot1", "clear_place")
    ranges = np.full(683, 3.0)
    ranges[np.linspace(-2.0944, 2.0944, len(ranges)) > 0.5] = 1.0  # its left: 1 m to a wall
    (x, y, yaw), _, _ = kinematic_base(agent, (0.0, 0.0, 0.0), 0.0, DT,
                                       lambda t, out: agent.phase != "clear_place" or t > 30.0,
                                       laser=lambda pose: laser_scan(ranges))
    assert agent.phase == "done"
    assert x == pytest.approx(0.0, abs=1e-9) and yaw == 0.0  # sideways, no turn
    assert y == pytest.approx(-C.clear_side_m, abs=0.02)  # to the right, the freer side


def scan_with_wall(left_m: float) -> m.LaserScan:
    """youBot_1's scan with a wall along its left, ``left_m`` from the base centre."""
    scan = laser_scan(5.0)
    ang = scan.angle_min_rad + np.arange(len(scan.ranges_m)) * scan.angle_increment_rad
    with np.errstate(divide="ignore"):
        r = np.where(np.sin(ang) > 0.05, left_m / np.sin(ang), 5.0)
    return laser_scan(np.minimum(r, 5.0))


def test_youbot1_steps_away_from_a_wall_before_it_turns_with_the_object():
    agent = agent_in("youbot1", "search_partner")
    agent.senses.on_laser(scan_with_wall(0.45))  # the held object would hit it turning
    for i in range(30):
        agent.senses.on_odom(odom(0.0))
        v_l, v_t, w = agent.step(i * DT, DT).twist
    # Away from the wall's nearest point the laser sees (just ahead of the base centre).
    assert w == 0.0 and v_t < 0.0 and abs(v_l) < 0.2 * abs(v_t)
    # It stepped right: the wall (at y = 0.45 m in the odometry frame) is farther, for the
    # laser and for the occupancy grid the scans went into.
    left_m = C.sweep_radius_m + 0.01  # inside the hysteresis: on
    agent.senses.on_odom(odom(0.0, 0.45 - left_m))
    agent.senses.on_laser(scan_with_wall(left_m))
    assert agent.step(1.0, DT).twist[1] < 0.0
    left_m = C.sweep_radius_m + C.sweep_margin_m + 0.01
    agent.senses.on_odom(odom(0.0, 0.45 - left_m))
    agent.senses.on_laser(scan_with_wall(left_m))
    for i in range(30):
        v_l, v_t, w = agent.step(1.0 + (i + 1) * DT, DT).twist
    assert w > 0.0 and v_t == pytest.approx(0.0, abs=1e-9)  # then turns
    assert agent.phase == "search_partner"


def test_youbot1_aligning_with_youbot2_steps_away_only_from_what_a_small_turn_can_hit():
    """align_partner is wrapped in the sweep guard with ``small_turns``: a wall along the
    base's side, out of the chassis's turning circle and not before the held object, does not
    hold the alignment back; one 0.3 m beside the base centre (inside the chassis's circle)
    does: the base steps away from it first."""
    agent = agent_in("youbot1", "align_partner")
    mk = m.Marker(text="youbot2/front", corners_px=((140, 100), (180, 100), (180, 140), (140, 140)),
                  centroid_px=(160.0, 120.0), area_px=1600.0, orientation_rad=0.0,
                  corner_depth_m=(1.40, 1.50, 1.50, 1.40))
    agent.senses.on_markers(m.PerceptionMarkers(stamp=0.0, frame_seq=0, tick=0, latency_s=0.0,
                                                markers=[mk]))
    agent.senses.on_laser(scan_with_wall(0.45))
    out = agent.step(0.0, DT)
    assert out.error["e_d_m"] == pytest.approx(0.10) and agent.phase == "align_partner"
    agent.senses.on_laser(scan_with_wall(0.30))
    for i in range(30):
        v_l, v_t, w = agent.step((i + 1) * DT, DT).twist
    assert w == 0.0 and v_t < 0.0 and agent.ctx.cmd.error == {}  # not aligning meanwhile
    assert agent.phase == "align_partner"


def test_youbot1_waiting_for_grasped_times_out_still_holding():
    agent = agent_in("youbot1", "wait_grasped")
    agent.step(0.0, DT)
    out = agent.step(C.wait_grasped_timeout_s + 1.0, DT)
    assert agent.phase == "failed"
    assert agent.failure == "wait_grasped: timeout after 150 s (waiting for 'grasped')"
    assert out.arm_goal is None  # no release on the way out
    assert agent.step(C.wait_grasped_timeout_s + 2.0, DT).arm_goal is None


@pytest.mark.parametrize("state,phase", sorted(RESUME_PHASES.items()))
def test_a_restarted_servo_resumes_from_the_link_state(state, phase):
    robot = "youbot1" if state in ("view_said", "grasped_heard", "left_said") else "youbot2"
    agent = Agent(robot, C)
    agent.resume(state, 80.0)
    assert agent.phase == phase and agent.phase_since == 80.0
    out = agent.step(80.0, DT)  # it goes on there: nothing before it again, no word again
    assert agent.phase == phase and agent.phase_since == 80.0 and out.words == []
    assert (out.arm_goal and out.arm_goal.name) == (
        "release" if phase in ("release", "rejoin") else None)


def test_a_restarted_youbot2_after_view_frees_its_arm_before_it_faces_the_object():
    agent = Agent("youbot2", C)  # killed in its take: the arm may be reaching into the object
    agent.senses.on_odom(odom(0.0))
    agent.resume("view_heard", 80.0)
    t = 80.0
    goal = agent.step(t, DT).arm_goal
    assert agent.phase == "rejoin" and goal.name == "release"  # open where it is, first
    agent.senses.on_arm_status(m.ArmStatus(stamp=t, goal_id=goal.goal_id, name="release",
                                           state="done"))
    x = 0.0
    while True:  # then straight back, the arm where it is
        t += DT
        out = agent.step(t, DT)
        if out.arm_goal is not None:
            break
        assert out.twist[0] <= 0.0 and out.twist[1] == 0.0 and out.twist[2] == 0.0
        x += out.twist[0] * DT
        agent.senses.on_odom(odom(x))
        assert t < 90.0
    assert x == pytest.approx(-C.take_back_off_m, abs=0.02)
    assert out.arm_goal.name == "search" and agent.phase == "rejoin"  # then out of the way
    agent.senses.on_arm_status(m.ArmStatus(stamp=t, goal_id=out.arm_goal.goal_id,
                                           name="search", state="done"))
    agent.step(t + DT, DT)
    assert agent.phase == "face_object"
    fresh = Agent("youbot2", C)  # without a restart the arm went to its search pose first,
    fresh.senses.on_joints(joints())  # so "view" goes on to face the object at once
    goal = fresh.step(0.0, DT).arm_goal
    assert goal.name == "search"
    fresh.senses.on_arm_status(m.ArmStatus(stamp=0.0, goal_id=goal.goal_id, name="search",
                                           state="done"))
    fresh.step(DT, DT)
    assert fresh.phase == "wait_view"
    fresh.senses.on_word("view")
    out = fresh.step(2 * DT, DT)
    assert fresh.phase == "face_object" and out.arm_goal is None


def test_a_restarted_youbot1_holding_the_object_holds_it_out_and_finds_youbot2():
    agent = Agent("youbot1", C)
    agent.resume("idle", 60.0, holding=True)  # no word yet, the gripper closed on it
    assert agent.phase == RESUME_HOLDING_YOUBOT1 == "present"
    out = agent.step(60.0, DT)
    assert out.arm_goal.name == "present" and out.words == []  # never the opening search pose
    for robot in ("youbot1", "youbot2"):  # not holding (or youBot_2 before any word): start
        fresh = Agent(robot, C)
        fresh.resume("idle", 60.0, holding=robot == "youbot2")
        assert fresh.phase == "init"
    late = Agent("youbot1", C)  # a word decides over the grip: "view" said -> wait for grasped
    late.resume("view_said", 60.0, holding=True)
    assert late.phase == "wait_grasped"


def test_an_unknown_phase_cannot_be_skipped_to():
    with pytest.raises(ValueError, match="no phase 'approach_object'"):
        Agent("youbot1", C).skip_to("approach_object", 0.0)


def test_after_the_handover_youbot2_never_drives_into_youbot1():
    agent = agent_in("youbot2", "take")  # the take at x = 0.48 m: youBot_1 stands
    agent.ctx.mem.end_face_height_m = HELD_HEIGHT_M  # 0.99 m ahead, then backs off 0.30 m
    agent.senses.on_odom(odom(0.0))
    agent.senses.on_object(object_seen(end_face_blob(np.array([0.48, 0.0, 0.451])), 0.0))
    assert agent.step(0.0, DT).arm_goal.name == "take"
    expected = 0.48 + C.partner_base_behind_end_m + C.retreat_m
    np.testing.assert_allclose(agent.ctx.mem.partner_xy_odom, (expected, 0.0), atol=0.01)
    agent.senses.on_odom(odom(expected - 1.0, 0.0, 0.0))  # 1 m from it, facing it
    assert kept_clear(agent.ctx, (0.2, 0.0, 0.3)) == pytest.approx((0.0, 0.0, 0.3), abs=1e-3)
    v_l, v_t, _ = kept_clear(agent.ctx, (0.2, 0.1, 0.0))  # sideways stays
    assert v_l == pytest.approx(0.0, abs=1e-3) and v_t == pytest.approx(0.1, abs=1e-3)
    assert kept_clear(agent.ctx, (-0.2, 0.0, 0.0)) == pytest.approx((-0.2, 0.0, 0.0))  # away
    agent.senses.on_odom(odom(expected - 2.0))  # far enough: anything goes
    assert kept_clear(agent.ctx, (0.2, 0.0, 0.0)) == (0.2, 0.0, 0.0)
    agent.senses.on_odom(odom(expected + 1.0))  # youBot_1 1 m behind it: its rear is clear of it
    assert kept_clear(agent.ctx, (-0.2, 0.0, 0.0)) == (-0.2, 0.0, 0.0)
    agent.senses.on_odom(odom(expected + C.keep_clear_rear_m - 0.05))  # nearer: no backing in
    assert kept_clear(agent.ctx, (-0.2, 0.0, 0.0)) == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)
    # A retried take must get close again: the approach is not kept clear.
    retry = agent_in("youbot2", "approach_object")
    retry.ctx.mem.partner_xy_odom = np.array([1.0, 0.0])
    retry.senses.on_odom(odom(0.0))
    retry.senses.on_object(object_seen(end_face_blob(np.array([1.2, 0.0, 0.45])), 0.0))
    assert retry.step(0.0, DT).twist[0] > 0.0


def test_after_left_the_tree_keeps_youbot2_clear_of_youbot1():
    agent = agent_in("youbot2", "approach_place")  # the spot far ahead: it would drive on
    agent.senses.on_odom(odom(0.0))
    t = 0.0
    for _ in range(30):
        agent.senses.on_markers(place_marker(t, 2.0))
        out = agent.step(t, DT)
        t += DT
    assert out.twist[0] > 0.05
    agent.ctx.mem.partner_xy_odom = np.array([1.0, 0.0])  # youBot_1 1 m ahead
    for _ in range(30):
        agent.senses.on_markers(place_marker(t, 2.0))
        out = agent.step(t, DT)
        t += DT
    assert out.twist[0] == pytest.approx(0.0, abs=1e-3) and agent.phase == "approach_place"


def test_a_timeout_with_the_target_out_of_view_says_it_was_not_in_view():
    agent = agent_in("youbot2", "approach_object")
    agent.senses.on_object(object_seen(end_face_blob(np.array([1.2, 0.0, 0.45])), 0.0))
    agent.step(0.0, DT)
    agent.senses.on_object(m.PerceptionObject(stamp=1.0, tick=1, frame_seq=1, latency_s=0.0,
                                              blob=None))
    agent.step(1.0, DT)
    assert agent.phase == "approach_object"
    agent.step(C.approach_object_timeout_s + 0.1, DT)
    assert agent.phase == "failed"
    assert agent.failure == (f"approach_object: timeout after {C.approach_object_timeout_s:g} s "
                             "(target not in view)")


def test_youbot2_held_back_turns_to_look_at_youbot1s_place():
    agent = agent_in("youbot2", "back_away", ServoConfig(back_off_timeout_s=60.0))
    agent.ctx.mem.partner_xy_odom = np.array([-0.8, -0.25])  # behind, a little right, 0.84 m
    agent.senses.on_odom(odom(0.0))
    t, omegas = 0.0, []
    while t < C.glance_after_s + 1.0:
        out = agent.step(t, DT)
        omegas.append(out.twist[2])
        t += DT
    assert all(w == 0.0 for w in omegas[:int(C.glance_after_s / DT) - 1])  # held back
    assert omegas[-1] < 0.0  # then turns (clockwise: the place is behind it to the right)
    # ... stepping straight away from it: at 0.84 m the depth image cannot show it empty.
    assert out.twist[0] > 0.0 and out.twist[1] > 0.0
    assert out.twist[1] / out.twist[0] == pytest.approx(0.25 / 0.8, abs=0.05)
    while t < C.glance_after_s + C.glance_timeout_s + 0.5:
        out = agent.step(t, DT)
        t += DT
    for _ in range(30):  # no news within the timeout: the phase's own control again
        out = agent.step(t, DT)
        t += DT
    assert out.twist[2] == pytest.approx(0.0, abs=1e-6) and out.twist[0] > -0.02
    assert agent.phase == "back_away"
    agent.ctx.mem.partner_xy_odom = None  # seen empty: nothing holds it back any more
    for _ in range(30):
        out = agent.step(t, DT)
        t += DT
    assert out.twist[0] < 0.0 and agent.phase == "back_away"


def test_youbot2_held_back_until_its_timeout_says_youbot1_is_in_the_way():
    agent = agent_in("youbot2", "back_away")
    agent.ctx.mem.partner_xy_odom = np.array([-0.8, -0.25])
    agent.senses.on_odom(odom(0.0))
    t = 0.0
    while agent.phase == "back_away" and t < C.back_off_timeout_s + 1.0:
        agent.step(t, DT)
        t += DT
    assert agent.phase == "failed"
    assert agent.failure.startswith(f"back_away: timeout after {C.back_off_timeout_s:g} s")
    assert agent.failure.endswith("youbot1 is in the way (kept clear of where it stands)")
