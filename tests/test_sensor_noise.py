"""The sensors as noisy as their data sheets (protocol.robot.sensors), measured on the sim's own
output: depth, RGB, laser, odometry and the gripper's stall report; a function of the seed; off
with ``sensor_noise=False``.

Every scene is built in its own "spot" far outside the room (x >= 30 m): a floor slab, the robot
and the test's walls, nothing else within the camera's 10 m clip or the laser's 5.6 m.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import pybullet as p
import pytest

from protocol import messages as m
from protocol.robot import (
    CLOSED_GAP_M,
    OPEN_GAP_M,
    Q_FOLDED,
    T_BASE_ARM0,
    ik_closest,
    mounts,
    wheels_from_twist,
)
from protocol.robot.arm import Q_TUCKED
from protocol.robot.sensors import (
    GRIPPER_SENSING,
    ODOMETRY_ERRORS,
    URG_04LX_NOISE,
    XTION,
    XTION_DEPTH_NOISE,
    XTION_RGB_NOISE,
)
from sim_server import render
from sim_server.config import SimConfig, add_sim_arguments, config_from_args
from sim_server.noise import disparity_step_m
from sim_server.simulation import Simulation, camera_spec

ROBOT = "youbot1"
SEED = 5
CAMERA_HEIGHT_M = 0.5
GREY = (0.5, 0.5, 0.5, 1.0)
# Image rows and columns of the patches the camera tests measure: above the gripper (in the
# lower quarter of the image when the camera looks level) and clear of the image border.
ROWS = slice(100, 141)
COLS = slice(100, 221)


def _sim(seed: int = SEED, **kw) -> Simulation:
    # TinyRenderer: several sims live at once here, and the EGL plugin of one client stops
    # drawing the bodies another client creates after it (one sim per process is the rule).
    # The fixed room: the nominal light (a drawn room's light scales the colours too).
    settings = dict(mode="lockstep", camera_hz=15.0, laser_hz=10.0, renderer="tiny",
                    fixed_room=True) | kw
    return Simulation(SimConfig(seed=seed, **settings))


@pytest.fixture(scope="module")
def noisy():
    s = _sim()
    yield s
    s.close()


@pytest.fixture(scope="module")
def clean():
    s = _sim(sensor_noise=False)
    yield s
    s.close()


def _box(sim: Simulation, half_m, position_m, yaw_rad: float = 0.0, rgba=GREY) -> int:
    c = sim.client
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half_m, physicsClientId=c)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half_m, rgbaColor=rgba, physicsClientId=c)
    return p.createMultiBody(0.0, col, vis, basePosition=position_m,
                             baseOrientation=p.getQuaternionFromEuler((0.0, 0.0, yaw_rad)),
                             physicsClientId=c)


def _level_camera_q(height_m: float) -> np.ndarray:
    """youbot1's arm with the wrist camera looking straight ahead (+x) at ``height_m``."""
    T_tcp_cam = mounts(ROBOT).T_parent_camera
    return ik_closest((0.30, 0.0, height_m - T_BASE_ARM0[2, 3] - T_tcp_cam[0, 3]), 0.0, Q_TUCKED)


def _spot(sim: Simulation, x_m: float, q_arm=None, y_m: float = 0.0) -> None:
    """A floor slab (8 x 8 m) at (x_m, y_m), youbot1 on it facing +x."""
    _box(sim, (4.0, 4.0, 0.05), (x_m, y_m, -0.05))
    q = _level_camera_q(CAMERA_HEIGHT_M) if q_arm is None else q_arm
    sim.robots[ROBOT].reset((x_m, y_m, 0.0), q_arm_rad=q)
    sim.step_tick()


def _wall_ahead(sim: Simulation, origin_m, distance_m: float, yaw_rad: float = 0.0,
                half_width_m: float = 3.0) -> None:
    """A wall whose face passes through ``distance_m`` ahead (+x) of ``origin_m``, its normal
    turned by ``yaw_rad`` from the -x direction (6 m wide, 4 m high)."""
    n = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    face = np.array([origin_m[0] + distance_m, origin_m[1], origin_m[2]])
    _box(sim, (0.05, half_width_m, 2.0), face + 0.05 * n, yaw_rad)


def _truth(sim: Simulation) -> tuple[np.ndarray, np.ndarray]:
    """The exact render (rgb, depth Z in m) of youbot1's camera now."""
    position, R = sim.robots[ROBOT].camera_pose()
    return render.render_camera_m(sim.client, sim.renderer, position, R,
                                  camera_spec(mounts(ROBOT).camera, sim.config))


def _frames(sim: Simulation, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` frames (rgb, depth mm) one tick apart."""
    out = []
    for _ in range(n):
        sim.step_tick()
        rgb, depth = sim.render_camera(ROBOT)
        out.append((rgb.pixels.copy(), depth.pixels.copy()))
    return out


def _fx(sim: Simulation) -> float:
    s = camera_spec(mounts(ROBOT).camera, sim.config)
    return render.intrinsics(s.width_px, s.height_px, s.vfov_deg).fx


# -- depth -------------------------------------------------------------------------------------
@pytest.mark.parametrize("z0_m", [1.0, 2.0, 3.0])
def test_depth_noise_on_a_flat_wall_follows_the_quadratic_law(noisy, z0_m):
    """A wall turned 20 deg from the optical axis, so the patch's depths cover several
    disparity steps (their rounding error is then uniform, of variance q^2 / 12): the error
    variance over 4 frames is sigma_z^2 + q^2 / 12 (+ mm rounding), sigma_z = 1.425e-3 z^2."""
    _spot(noisy, 30.0 + 20.0 * z0_m)
    cam, _ = noisy.robots[ROBOT].camera_pose()
    _wall_ahead(noisy, cam, z0_m, yaw_rad=math.radians(20.0))
    noisy.step_tick()
    _, z_true = _truth(noisy)
    z = z_true[ROWS, COLS].astype(float)
    assert np.all(np.abs(z / z0_m - 1.0) < 0.1)  # the patch is all wall
    depths = np.stack([d[ROWS, COLS] for _, d in _frames(noisy, 4)]).astype(float) / 1000.0
    assert np.mean(depths > 0) > 0.995  # inside the range, no edges: (almost) all valid
    ok = depths > 0
    e = (depths - z)[ok]
    zz = np.broadcast_to(z, depths.shape)[ok]
    sigma = XTION_DEPTH_NOISE.axial_sigma_per_m * zz**2
    q = disparity_step_m(zz, _fx(noisy))
    assert q.mean() > 2.0 * sigma.mean()  # the steps are coarser than the noise ...
    rounding = q**2 / 12.0 + 1e-6 / 12.0
    ratio = math.sqrt(np.mean(e**2 / (sigma**2 + rounding)))
    assert 0.9 < ratio < 1.1, ratio  # ... and both show: steps alone would give 0.6-0.8
    sigma_measured = math.sqrt(np.mean((e**2 - rounding) / sigma**2))
    assert 0.8 < sigma_measured < 1.2, sigma_measured  # sigma_z over its 1.425e-3 z^2
    assert abs(e.mean()) < 0.15 * math.sqrt(np.mean(sigma**2 + rounding))  # no bias
    # Frames differ (the noise is drawn per frame) but every depth is a disparity step.
    assert np.mean(depths[0] != depths[1]) > 0.05
    fb_steps = _fx(noisy) * XTION_DEPTH_NOISE.baseline_m / XTION_DEPTH_NOISE.disparity_step_px
    steps = fb_steps / depths[ok]
    mm_rounding = fb_steps * 0.0005 / depths[ok] ** 2  # in steps
    assert np.all(np.abs(steps - np.rint(steps)) <= mm_rounding + 1e-3)


@pytest.mark.parametrize("z0_m", [0.7, 3.7])
def test_depth_outside_the_xtion_range_reads_zero(noisy, z0_m):
    _spot(noisy, 30.0 + 40.0 * z0_m, y_m=20.0)
    cam, _ = noisy.robots[ROBOT].camera_pose()
    _wall_ahead(noisy, cam, z0_m)
    _, z_true = _truth(noisy)
    assert np.all(np.abs(z_true[ROWS, COLS] - z0_m) < 0.01)
    for _, depth in _frames(noisy, 2):
        assert np.all(depth[ROWS, COLS] == 0)
    assert not XTION.depth_min_m < z0_m < XTION.depth_max_m


def _box_in_front_of_a_wall(sim: Simulation) -> np.ndarray:
    """A 0.3 m wide post 1.5 m ahead of youbot1's camera, a wall 2.5 m ahead; the columns of
    the patch rows where the true depth jumps (either side), bool (rows, cols)."""
    _spot(sim, 200.0)
    cam, _ = sim.robots[ROBOT].camera_pose()
    _wall_ahead(sim, cam, 2.5)
    _box(sim, (0.05, 0.15, 2.0), (cam[0] + 1.5 + 0.05, cam[1], cam[2]))
    sim.step_tick()
    _, z = _truth(sim)
    z = z[ROWS, :]
    jump = np.abs(np.diff(z, axis=1)) > 0.5
    edge = np.zeros(z.shape, bool)
    edge[:, 1:] |= jump
    edge[:, :-1] |= jump
    assert 2 * z.shape[0] <= jump.sum() <= 2 * z.shape[0] + 4  # two vertical edges
    return edge


def test_depth_is_lost_along_depth_edges(noisy, clean):
    edge = _box_in_front_of_a_wall(noisy)
    near = np.zeros_like(edge)  # within 2 px of an edge
    for k in range(-2, 3):
        near |= np.roll(edge, k, axis=1)
    for _, depth in _frames(noisy, 2):
        d = depth[ROWS, :]
        assert np.all(d[edge] == 0)  # both sides of both jumps
        assert np.mean(d[~near] > 0) > 0.99  # everything else (in range) is there
    # Without noise the same pixels read their depth.
    assert np.all(_box_in_front_of_a_wall(clean) == edge)
    _, depth = _frames(clean, 1)[0]
    assert np.all(depth[ROWS, :][edge] > 0)


def test_without_noise_the_depth_is_exact(clean):
    _spot(clean, 30.0)
    cam, _ = clean.robots[ROBOT].camera_pose()
    _wall_ahead(clean, cam, 2.0)
    frames = _frames(clean, 3)
    _, z = _truth(clean)
    exact = np.rint(z[ROWS, COLS] * 1000.0)
    for rgb, depth in frames:
        np.testing.assert_array_equal(depth[ROWS, COLS], exact)  # sigma 0 on the wall
        np.testing.assert_array_equal(rgb, frames[0][0])
    assert np.all(np.abs(exact / 1000.0 - 2.0) < 0.003)


# -- rgb ---------------------------------------------------------------------------------------
def _grey_wall_frames(sim: Simulation) -> list[tuple[np.ndarray, np.ndarray]]:
    """Two frames of a grey wall 1.5 m ahead."""
    _spot(sim, 400.0)
    cam, _ = sim.robots[ROBOT].camera_pose()
    _wall_ahead(sim, cam, 1.5)
    return _frames(sim, 2)


def _gains(sim: Simulation) -> tuple[np.ndarray, float]:
    """(per-channel gain of the sim's frame over the exact render, per-pixel noise std in grey
    levels from two frames' difference) on a grey wall 1.5 m ahead."""
    (f1, _), (f2, _) = _grey_wall_frames(sim)
    rgb, _ = _truth(sim)
    exact = rgb[ROWS, COLS].reshape(-1, 3).astype(float)
    assert np.all((exact > 40) & (exact < 200))  # no clipping in the patch
    a = f1[ROWS, COLS].reshape(-1, 3).astype(float)
    b = f2[ROWS, COLS].reshape(-1, 3).astype(float)
    return a.mean(axis=0) / exact.mean(axis=0), float(np.std(a - b) / math.sqrt(2.0))


def test_rgb_noise_and_exposure_differ_by_seed_and_repeat_for_the_same(noisy, clean):
    spec = XTION_RGB_NOISE
    gains, sigma = _gains(noisy)
    assert 0.8 * spec.pixel_sigma_levels < sigma < 1.2 * spec.pixel_sigma_levels
    lo = (1 - spec.brightness_fraction) * (1 - spec.white_balance_fraction) - 0.01
    hi = (1 + spec.brightness_fraction) * (1 + spec.white_balance_fraction) + 0.01
    assert np.all((lo < gains) & (gains < hi))
    clean_gains, clean_sigma = _gains(clean)
    np.testing.assert_allclose(clean_gains, 1.0, atol=1e-9)
    assert clean_sigma == 0.0
    other = _sim(seed=SEED + 1)
    try:
        other_gains, _ = _gains(other)
        # Another seed, another exposure: brightness and white balance.
        assert abs(other_gains.mean() - gains.mean()) > 0.02
        assert np.ptp(other_gains / other_gains.mean() - gains / gains.mean()) > 0.005
        # The same seed again (a fresh episode, the same scene at the same ticks): the very
        # same frames; the other seed's differ.
        other.reset(SEED + 1)
        a = _grey_wall_frames(other)
        other.reset(SEED + 1)
        b = _grey_wall_frames(other)
        for (rgb_a, d_a), (rgb_b, d_b) in zip(a, b, strict=True):
            np.testing.assert_array_equal(rgb_a, rgb_b)
            np.testing.assert_array_equal(d_a, d_b)
        other.reset(SEED)
        c = _grey_wall_frames(other)
        assert np.mean(c[0][0] != a[0][0]) > 0.5 and np.mean(c[0][1] != a[0][1]) > 0.05
    finally:
        other.close()


# -- laser -------------------------------------------------------------------------------------
@pytest.mark.parametrize("distance_m", [0.5, 3.0])
def test_laser_range_error_is_the_data_sheets(noisy, distance_m):
    """+-10 mm up to 1 m, +-1 % beyond, as 1 sigma, over 10 scans of the beams within 20 deg
    of a wall ahead; beams that miss it read 0."""
    _spot(noisy, 30.0 + 30.0 * distance_m, y_m=-20.0)
    laser_pos, _ = noisy.robots[ROBOT].laser_pose()
    _wall_ahead(noisy, laser_pos, distance_m)
    spec = mounts(ROBOT).laser
    angles = spec.angles_rad()
    central = np.abs(angles) < math.radians(20.0)
    truth = distance_m / np.cos(angles[central])
    errors, missed, mm = [], [], []
    for _ in range(10):
        noisy.step_tick()
        scan = np.array(noisy.laser_scan(ROBOT).ranges_m)
        errors.append(scan[central] - truth)
        mm.append(scan[central] * 1000.0)
        missed.append(scan[(np.abs(angles) > math.radians(50.0)) &
                           (np.abs(angles) < math.radians(85.0))])
    e = np.concatenate(errors)
    n = URG_04LX_NOISE
    if distance_m <= n.near_range_m:
        assert 0.85 * n.near_sigma_m < e.std() < 1.15 * n.near_sigma_m, e.std()
    else:
        r = np.tile(truth, 10)
        normalised = e / (n.far_sigma_fraction * r)
        assert 0.85 < normalised.std() < 1.15, normalised.std()
        assert e.std() > 2.5 * n.near_sigma_m  # the 1 % law, not the near one
        assert np.all(np.concatenate(missed) == 0.0)  # past the wall's ends: no return
    assert abs(e.mean()) < 0.2 * e.std()
    assert n.resolution_m == 0.001
    assert np.all(np.abs(np.concatenate(mm) - np.rint(np.concatenate(mm))) < 1e-3)  # whole mm


# -- odometry ----------------------------------------------------------------------------------
SIDE_S, TURN_S = 4.0, 2.0  # 2 m at 0.5 m/s, 90 deg at pi/4 rad/s


def _drive_square(sim: Simulation, sides: int = 4) -> list[tuple[float, float, float]]:
    """Drive youbot1 a 2 m x 2 m square (counter-clockwise) by wheel commands from a spot's
    corner; the odometry pose after every tick."""
    _spot(sim, 599.0, q_arm=Q_TUCKED, y_m=-1.0)
    dt = sim.config.dt_tick_s
    plan = []
    for _ in range(sides):
        plan += [(0.5, 0.0)] * round(SIDE_S / dt) + [(0.0, math.pi / 4)] * round(TURN_S / dt)
    plan += [(0.0, 0.0)] * 15
    poses = []
    for v, omega in plan:
        w = wheels_from_twist(v, 0.0, omega)
        sim.apply_command(ROBOT, m.BaseCommand(stamp=sim.time_s,
                                               wheel_speeds_radps=tuple(float(x) for x in w)))
        sim.step_tick()
        o = sim.odometry(ROBOT).pose
        poses.append((o.x_m, o.y_m, o.yaw_rad))
    return poses


def _odometry_error(sim: Simulation, odom) -> tuple[float, float]:
    """(position error m, yaw error rad) of the odometry against the truth (odom frame = the
    start pose (599, -1, 0))."""
    x, y, yaw = sim.robots[ROBOT].base_pose()
    ox, oy, oyaw = odom
    return math.hypot(x - 599.0 - ox, y + 1.0 - oy), abs(math.remainder(yaw - oyaw, 2 * math.pi))


def test_odometry_drifts_over_a_square_and_repeats_for_the_seed():
    sim = _sim(camera_hz=0.0, laser_hz=0.0)
    try:
        poses = _drive_square(sim)
        x, y, yaw = sim.robots[ROBOT].base_pose()
        # The truth drove the commanded square (back at the corner, facing +x).
        assert math.hypot(x - 599.0, y + 1.0) < 0.02 and abs(math.remainder(yaw, 2 * math.pi)) \
            < math.radians(1.0)
        pos_err, yaw_err = _odometry_error(sim, poses[-1])
        print(f"odometry error over the square: {pos_err * 100:.1f} cm, "
              f"{math.degrees(yaw_err):.1f} deg")
        assert 0.03 < pos_err < 1.0, pos_err  # centimetres to decimetres ...
        assert math.radians(1.0) < yaw_err < math.radians(30.0), math.degrees(yaw_err)  # degrees
        # The same seed drives the same odometry, to the last bit.
        sim.reset(SEED)
        again = _drive_square(sim, sides=1)
        n = len(again) - 15  # the first side and turn
        assert again[:n] == poses[:n] and again[n - 1] != (0.0, 0.0, 0.0)
    finally:
        sim.close()
    off = _sim(camera_hz=0.0, laser_hz=0.0, sensor_noise=False)
    try:
        poses = _drive_square(off)
        pos_err, yaw_err = _odometry_error(off, poses[-1])
        print(f"without sensor noise: {pos_err * 1000:.1f} mm, {math.degrees(yaw_err):.2f} deg")
        assert pos_err < 0.01 and yaw_err < math.radians(0.5)  # only the per-step noise
    finally:
        off.close()
    assert ODOMETRY_ERRORS.wheel_radius_fraction > 0 and ODOMETRY_ERRORS.yaw_slip_fraction > 0


# -- gripper -----------------------------------------------------------------------------------
def test_fingers_stall_on_the_cylinder_and_not_on_nothing(noisy):
    target_base = np.array([0.45, 0.0, 0.06])  # tcp 6 cm up, gripper pointing down
    q = ik_closest(target_base - T_BASE_ARM0[:3, 3], math.pi / 2, Q_FOLDED)
    _spot(noisy, 800.0, q_arm=q)
    bot = noisy.robots[ROBOT]
    tcp, _ = bot.tcp_pose()
    cylinder = noisy.world.cylinder_id
    p.resetBasePositionAndOrientation(cylinder, (tcp[0], tcp[1], 0.045), (0, 0, 0, 1),
                                      physicsClientId=noisy.client)

    def gripper(opening_m: float, ticks: int) -> m.JointState:
        noisy.apply_command(ROBOT, m.GripperCommand(stamp=noisy.time_s, opening_m=opening_m,
                                                    max_force_n=10.0))
        for _ in range(ticks):
            noisy.step_tick()
        return noisy.joint_state(ROBOT)

    def opening(js: m.JointState) -> float:
        return CLOSED_GAP_M + sum(js.finger_position_m)

    assert noisy.joint_state(ROBOT).finger_stalled == (False, False)  # open, at its target
    assert gripper(CLOSED_GAP_M, 3).finger_stalled == (False, False)  # closing: moving
    js = gripper(CLOSED_GAP_M, 30)
    assert js.finger_stalled == (True, True)  # on the 30 mm cylinder
    assert opening(js) == pytest.approx(0.030, abs=0.001)
    step = GRIPPER_SENSING.position_resolution_m
    for v in js.finger_position_m:  # in the drive's steps
        assert abs(v / step - round(v / step)) < 1e-6
    assert gripper(OPEN_GAP_M, 30).finger_stalled == (False, False)  # opened fully
    p.resetBasePositionAndOrientation(cylinder, (tcp[0] + 2.0, tcp[1] + 2.0, 0.045),
                                      (0, 0, 0, 1), physicsClientId=noisy.client)
    js = gripper(CLOSED_GAP_M, 30)
    assert js.finger_stalled == (False, False)  # closed on nothing: reached the stop
    assert opening(js) == pytest.approx(CLOSED_GAP_M, abs=0.0005)


# -- the switch --------------------------------------------------------------------------------
def test_the_sensor_noise_flag():
    parser = argparse.ArgumentParser()
    add_sim_arguments(parser)
    assert config_from_args(parser.parse_args([])).sensor_noise is True
    assert SimConfig().sensor_noise is True
    assert config_from_args(parser.parse_args(["--sensor-noise", "off"])).sensor_noise is False
    with pytest.raises(SystemExit):
        parser.parse_args(["--sensor-noise", "maybe"])
