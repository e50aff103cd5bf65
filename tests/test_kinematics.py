"""Arm FK/IK (the paper's Table 1, eq. 2-3) and Mecanum kinematics (eq. 1) of protocol.robot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.robot import (
    NAMED_POSES,
    Q_CANDLE,
    Q_MAX_RAD,
    Q_MIN_RAD,
    Q_TUCKED,
    T_BASE_ARM0,
    WHEEL_RADIUS_M,
    UnreachableError,
    arm,
    base,
    closest_solution,
    fk,
    fk_frames,
    ik,
    ik_closest,
    limit_violations,
    tool_pitch_roll,
    tool_pose,
    twist_from_wheels,
    wheels_from_twist,
    within_limits,
)

# Table 1 lengths, spelled out so the expected poses below are computed by hand.
D1, A1, A2, A3, D5 = 0.147, 0.033, 0.155, 0.135, 0.2175


def _pose(x5, y5, z5, p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x5, y5, z5, p
    return T


HAND_COMPUTED = [
    # q = 0: stretched horizontally forward at shoulder height. Frame 4's x (theta4 = pi/2 turns
    # it off the forearm) points up, alpha4 = pi/2 turns z onto the forearm: approach +x,
    # x5 up, y5 = -y0.
    ((0, 0, 0, 0, 0), _pose((0, 0, 1), (0, -1, 0), (1, 0, 0), (A1 + A2 + A3 + D5, 0, D1))),
    # Candle: everything straight up above the shoulder; x5 now points backwards.
    (
        (0, math.pi / 2, 0, 0, 0),
        _pose((-1, 0, 0), (0, -1, 0), (0, 0, 1), (A1, 0, D1 + A2 + A3 + D5)),
    ),
    # q1 = 90 deg: the stretched arm along +y0; y5 (right of the approach) is +x0.
    (
        (math.pi / 2, 0, 0, 0, 0),
        _pose((0, 0, 1), (1, 0, 0), (0, 1, 0), (0, A1 + A2 + A3 + D5, D1)),
    ),
    # Elbow bent down 90 deg: forearm and tool hang straight down from the elbow.
    (
        (0, 0, -math.pi / 2, 0, 0),
        _pose((1, 0, 0), (0, -1, 0), (0, 0, -1), (A1 + A2, 0, D1 - A3 - D5)),
    ),
    # Wrist up 90 deg from the stretched arm: tool points up from the wrist.
    (
        (0, 0, 0, math.pi / 2, 0),
        _pose((-1, 0, 0), (0, -1, 0), (0, 0, 1), (A1 + A2 + A3, 0, D1 + D5)),
    ),
    # Roll 90 deg on the stretched arm: x5 -> old y5 (-y0), y5 -> old -x5 (down).
    (
        (0, 0, 0, 0, math.pi / 2),
        _pose((0, -1, 0), (0, 0, -1), (1, 0, 0), (A1 + A2 + A3 + D5, 0, D1)),
    ),
]


@pytest.mark.parametrize(("q", "expected"), HAND_COMPUTED)
def test_fk_matches_hand_computed_poses(q, expected):
    np.testing.assert_allclose(fk(q), expected, atol=1e-12)


def test_fk_frames_place_every_joint_on_the_table_lengths():
    frames = fk_frames(np.zeros(5))
    assert len(frames) == 6
    origins = np.array([f[:3, 3] for f in frames])
    expected = [
        (0, 0, 0),
        (A1, 0, D1),  # joint 2 axis (shoulder)
        (A1 + A2, 0, D1),  # elbow
        (A1 + A2 + A3, 0, D1),  # wrist (joint 4 axis)
        (A1 + A2 + A3, 0, D1),  # frame 4 shares the wrist point (a4 = d4 = 0)
        (A1 + A2 + A3 + D5, 0, D1),  # tcp
    ]
    np.testing.assert_allclose(origins, expected, atol=1e-12)


def test_joint_limits_are_the_datasheet_ranges_about_candle():
    np.testing.assert_allclose(
        np.degrees(Q_MIN_RAD), [-169.0, 0.0, -146.0, -102.5, -167.5], atol=1e-9
    )
    np.testing.assert_allclose(
        np.degrees(Q_MAX_RAD), [169.0, 155.0, 151.0, 102.5, 167.5], atol=1e-9
    )
    # Candle +90 deg of joint 2 (forward) lands on the stretched horizontal arm (q2 = 0).
    np.testing.assert_allclose(Q_MIN_RAD[1], Q_CANDLE[1] - math.pi / 2, atol=1e-12)
    for name, q in NAMED_POSES.items():
        assert within_limits(q), name
    bad = limit_violations([0, -0.1, 0, 0, 0])
    assert len(bad) == 1 and "joint 2" in bad[0] and "5.7 deg" in bad[0]


def test_tucked_pose_stays_low_and_above_the_floor():
    # youbot2's pedestal camera (0.45 m) and QR board (from 0.49 m) must see over this pose.
    points = [(T_BASE_ARM0 @ f)[:3, 3] for f in fk_frames(Q_TUCKED)]
    heights = np.array([p[2] for p in points])
    assert heights.max() < 0.30 and heights.min() > 0.05


def _random_q(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(Q_MIN_RAD, Q_MAX_RAD)


def _pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    cos_angle = (np.trace(T_a[:3, :3].T @ T_b[:3, :3]) - 1.0) / 2.0
    return dp, math.degrees(math.acos(min(1.0, max(-1.0, cos_angle))))


def test_ik_round_trip_on_1000_random_poses():
    rng = np.random.default_rng(1234)
    counts = []
    for _ in range(1000):
        q = _random_q(rng)
        T = fk(q)
        pitch, roll = tool_pitch_roll(T)
        np.testing.assert_allclose(tool_pose(T[:3, 3], pitch, roll), T, atol=1e-9)
        solutions = ik(T[:3, 3], pitch, roll)
        counts.append(len(solutions))
        errors = [_pose_error(fk(s), T) for s in solutions]
        assert any(dp < 1e-3 and da < 0.5 for dp, da in errors)
        for s, (dp, da) in zip(solutions, errors, strict=True):
            assert within_limits(s)
            assert dp < 1e-6 and da < 1e-4, (q, s)
        # The sampled configuration itself is one of the solutions.
        assert min(float(np.max(np.abs(s - q))) for s in solutions) < 1e-7
    assert max(counts) >= 3  # flipped-over solutions exist somewhere in the workspace


def test_ik_floor_grasp_points_down_elbow_up():
    # 0.30 m ahead of joint 1, 0.06 m above the floor, gripper straight down: only elbow up is
    # possible (elbow down would put the upper arm below the horizontal, past joint 2's stop).
    p_arm0 = np.array([0.30, 0.0, 0.06 - T_BASE_ARM0[2, 3]])
    (q,) = ik(p_arm0, math.pi / 2)
    T = fk(q)
    np.testing.assert_allclose(T[:3, 3], p_arm0, atol=1e-9)
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-9)  # approach down
    assert q[0] == 0.0 and q[2] < 0.0


def test_ik_elbow_up_and_down_and_closest():
    # Wrist point 0.20 m straight above the shoulder, tool pointing up (pitch -90 deg): the
    # elbow bends either way (q3 = -/+ acos(...)) and the upper arm leans back or forward.
    wrist = np.array([A1, 0.0, D1 + 0.20])
    p = wrist + np.array([0.0, 0.0, D5])
    solutions = ik(p, -math.pi / 2)
    assert len(solutions) == 2
    cos_q3 = (0.20**2 - A2**2 - A3**2) / (2 * A2 * A3)
    np.testing.assert_allclose(
        sorted(s[2] for s in solutions), [-math.acos(cos_q3), math.acos(cos_q3)]
    )
    for s in solutions:
        np.testing.assert_allclose(fk(s)[:3, 3], p, atol=1e-9)
        np.testing.assert_allclose(s[1] + s[2] + s[3], math.pi / 2, atol=1e-12)  # approach up
    q_ref = solutions[1] + 0.01
    np.testing.assert_allclose(closest_solution(solutions, q_ref), solutions[1])
    np.testing.assert_allclose(ik_closest(p, -math.pi / 2, q_ref), solutions[1])
    np.testing.assert_allclose(ik_closest(p, -math.pi / 2, solutions[0] - 0.01), solutions[0])


def test_ik_roll_turns_only_joint_5():
    p = np.array([0.25, 0.1, 0.05])
    azimuth = math.atan2(p[1], p[0])
    (normal,) = [s for s in ik(p, 1.2) if math.isclose(s[0], azimuth)]
    rolled = ik(p, 1.2, roll_rad=0.7)
    (normal_rolled,) = [s for s in rolled if math.isclose(s[0], azimuth)]
    np.testing.assert_allclose(normal_rolled[:4], normal[:4], atol=1e-12)
    assert math.isclose(normal_rolled[4], 0.7, abs_tol=1e-12)
    # The flipped-over solution reaches the same pose with the wrist turned half a turn.
    (flipped,) = [s for s in rolled if not math.isclose(s[0], azimuth)]
    assert math.isclose(flipped[4], 0.7 - math.pi, abs_tol=1e-12)
    np.testing.assert_allclose(fk(flipped), fk(normal_rolled), atol=1e-9)


def test_unreachable_targets_raise_with_reason():
    with pytest.raises(UnreachableError, match=r"out of reach.*m from the shoulder.*0\.290 m"):
        ik([1.0, 0.0, 0.2], 0.0)
    assert issubclass(UnreachableError, ValueError)
    # Straight down at the arm's own joint-1 axis, low: the wrist point is right above the
    # shoulder, but q2 or q4 would leave their ranges in every solution.
    with pytest.raises(UnreachableError, match=r"joint limits.*joint \d.*by \d+\.\d deg"):
        ik([0.0, 0.0, 0.10], math.pi / 2)
    # Behind the arm, pointing down: joint 1 cannot turn round (169 deg), and the flipped-over
    # solution (q1 = 0, leaning back) is just out of reach.
    with pytest.raises(
        UnreachableError, match=r"joint 1 = 180.0 deg is above its maximum 169.0 deg by 11.0 deg"
    ):
        ik([-0.25, 0.0, 0.0], math.pi / 2)
    with pytest.raises(ValueError, match="finite"):
        ik([math.nan, 0.0, 0.2], 0.0)


def test_mecanum_inverse_then_forward_is_identity():
    rng = np.random.default_rng(7)
    for _ in range(200):
        twist = rng.uniform([-0.8, -0.8, -2.0], [0.8, 0.8, 2.0])
        np.testing.assert_allclose(twist_from_wheels(wheels_from_twist(*twist)), twist, atol=1e-12)


def test_mecanum_wheel_patterns():
    r = WHEEL_RADIUS_M
    # Forward: all four wheels roll forward at v / r.
    np.testing.assert_allclose(wheels_from_twist(0.5, 0.0, 0.0), np.full(4, 0.5 / r))
    # Strafe left (+y): fl and rr backwards, fr and rl forwards (tan 45 deg = 1).
    np.testing.assert_allclose(wheels_from_twist(0.0, 0.3, 0.0), np.array([-1, 1, 1, -1]) * 0.3 / r)
    # Turn counter-clockwise: left wheels back, right wheels forward, at omega (lx + ly) / r.
    lever = 0.2355 + 0.15
    np.testing.assert_allclose(
        wheels_from_twist(0.0, 0.0, 1.0), np.array([-1, 1, -1, 1]) * lever / r
    )
    # Forward eq. 1 on those patterns.
    np.testing.assert_allclose(twist_from_wheels([1, 1, 1, 1]), (r, 0.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(twist_from_wheels([-1, 1, 1, -1]), (0.0, r, 0.0), atol=1e-15)
    np.testing.assert_allclose(twist_from_wheels([-1, 1, -1, 1]), (0.0, 0.0, r / lever), atol=1e-15)
    assert math.isclose(base.WHEEL_MAX_SPEED_RADPS * r, base.BASE_MAX_SPEED_MPS)
    with pytest.raises(ValueError):
        twist_from_wheels([1.0, 2.0, 3.0])


def test_ik_rejects_bad_shapes():
    with pytest.raises(ValueError):
        ik([0.1, 0.2], 0.0)
    with pytest.raises(ValueError):
        fk([0.0] * 4)
    assert arm.N_JOINTS == 5
