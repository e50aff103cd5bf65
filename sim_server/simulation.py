"""The simulated world of one episode: pybullet physics, both youBots, sensors, ground truth.

Pure pybullet, no Zenoh: :mod:`sim_server.server` is the thin adapter that feeds it commands and
publishes what it returns. Time advances only through :meth:`Simulation.step_tick`, a fixed
number of physics steps, so a run is a function of the seed and the commands applied between
ticks.
"""

from __future__ import annotations

import logging
import math
import tempfile
from pathlib import Path

import numpy as np
import pybullet as p

from protocol import messages as m
from protocol.codec import Image
from protocol.keys import ROBOTS
from protocol.robot import OPEN_GAP_M, Q_TUCKED, mounts, urdf_xml
from protocol.robot.sensors import GRIPPER_SENSING, PARTNER_CODE_TEXTS, qr_board_link
from protocol.robot.sensors import CameraSpec as DeviceCameraSpec

from . import laser, noise, render, world
from .config import SimConfig
from .robot import SimRobot, configure_physics

log = logging.getLogger("sim")

GRAVITY_MPS2 = 9.81
INITIAL_ARM_Q_RAD = Q_TUCKED
"""Both arms start tucked: low, in front, clear of youbot2's board and camera."""


def camera_spec(device: DeviceCameraSpec, config: SimConfig) -> render.CameraSpec:
    """The render settings of a device camera at the configured resolution."""
    return render.CameraSpec(width_px=config.camera_width_px, height_px=config.camera_height_px,
                             vfov_deg=math.degrees(device.vfov_rad),
                             depth_min_m=device.depth_min_m, depth_max_m=device.depth_max_m)


class Simulation:
    """Both robots in the room, stepped tick by tick (``config.substeps`` physics steps each)."""

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        self.client: int | None = None
        self._assets: tempfile.TemporaryDirectory | None = None
        self._camera_specs = {r: camera_spec(mounts(r).camera, config) for r in ROBOTS}
        self._camera_every = self._every(config.camera_hz)
        self._laser_every = self._every(config.laser_hz)
        self.episode = -1
        self.reset(config.seed)

    def _build(self, seed: int) -> None:
        """A fresh pybullet client with the world and both robots of ``seed``'s layout.

        Every episode gets its own client: re-posing the bodies of the last one would carry
        its solver and contact caches over (a seed run after another diverged from the same
        seed run alone by 1e-11 m after 25 s, and chaos did the rest)."""
        config = self.config
        self.client = p.connect(p.DIRECT)
        # The renderer comes first: the EGL plugin draws only bodies created after it loads.
        self.renderer = render.Renderer(self.client, config.renderer)
        self._assets = tempfile.TemporaryDirectory(prefix="handover-sim-")
        assets = Path(self._assets.name)
        configure_physics(self.client, dt_s=1.0 / config.physics_hz)
        p.setGravity(0.0, 0.0, -GRAVITY_MPS2, physicsClientId=self.client)
        self.layout = world.sample_layout(seed, fixed_room=config.fixed_room)
        self.world = world.build_world(self.client, layout=self.layout, asset_dir=assets)
        rng = np.random.default_rng(seed)
        # The sensors' noise, all from the seed (its own generators: rng's draws stay as they were).
        self._noise = noise.EpisodeNoise(seed, ROBOTS) if config.sensor_noise else None
        self.robots: dict[str, SimRobot] = {}
        for name in ROBOTS:
            xml = urdf_xml(name)
            if name == "youbot2":
                for side, text in PARTNER_CODE_TEXTS.items():
                    xml = world.urdf_with_qr_board(xml, qr_board_link(side), text,
                                                   asset_dir=assets)
            pose = getattr(self.layout, name)
            self.robots[name] = SimRobot(
                self.client, name, (pose.x_m, pose.y_m, pose.yaw_rad), q_arm_rad=INITIAL_ARM_Q_RAD,
                opening_m=OPEN_GAP_M, rng=np.random.default_rng(rng.integers(2**63)),
                deadman_s=config.deadman_s, wheel_noise_fraction=config.odom_noise,
                odometry_errors=None if self._noise is None else self._noise.odometry[name],
                urdf_text=xml)
        bot2 = self.robots["youbot2"]
        for side, text in PARTNER_CODE_TEXTS.items():
            world.apply_qr_texture(self.client, bot2.body_id, bot2.link_index(qr_board_link(side)),
                                   text, asset_dir=assets)
        self._names = self._body_names()

    # -- episode --------------------------------------------------------------------------
    def _every(self, rate_hz: float) -> int | None:
        """Ticks between two samples of a sensor at ``rate_hz`` (None: off)."""
        if rate_hz <= 0.0:
            return None
        return max(1, round(self.config.tick_hz / rate_hz))

    def reset(self, seed: int) -> None:
        """Start a new episode: the layout of ``seed``, arms tucked, grippers open, time 0.

        The world is built anew in a fresh pybullet client (:meth:`_build`), so an episode is
        the same whatever ran before it in this process."""
        if not 0 <= seed <= 2**31 - 1:
            raise ValueError(f"seed {seed} outside [0, 2^31 - 1]")
        self._disconnect()
        self.seed = seed
        self._build(seed)
        self.episode += 1
        self.tick = 0
        self.time_s = 0.0
        self._frame_seq = {r: 0 for r in ROBOTS}
        self._scan_seq = 0

    # -- commands -------------------------------------------------------------------------
    def apply_command(self, robot: str, cmd: m.BaseCommand | m.ArmCommand | m.GripperCommand
                      ) -> None:
        """Apply a validated command now; ValueError (and no change) when the robot refuses it."""
        r = self.robots[robot]
        if isinstance(cmd, m.BaseCommand):
            r.set_wheel_speeds(cmd.wheel_speeds_radps, self.time_s)
        elif isinstance(cmd, m.ArmCommand):
            r.set_arm_targets(cmd.q_rad)
        elif isinstance(cmd, m.GripperCommand):
            r.set_gripper(cmd.opening_m, cmd.max_force_n)
        else:
            raise TypeError(f"not a command: {type(cmd).__name__}")

    def step_tick(self) -> None:
        """Advance one tick: ``substeps`` physics steps of ``1/physics_hz`` s."""
        dt = 1.0 / self.config.physics_hz
        for i in range(self.config.substeps):
            now = (self.tick * self.config.substeps + i) * dt
            for robot in self.robots.values():
                robot.apply(now, dt)
            p.stepSimulation(physicsClientId=self.client)
        self.tick += 1
        self.time_s = self.tick * self.config.substeps * dt

    # -- outputs --------------------------------------------------------------------------
    def clock(self) -> m.Clock:
        return m.Clock(stamp=self.time_s, tick=self.tick, dt_s=self.config.dt_tick_s,
                       episode=self.episode)

    def joint_state(self, robot: str) -> m.JointState:
        """Arm joints and what the gripper driver reports: finger positions (in the drive's
        steps with sensor noise on) and stalls; no finger force (the youBot has no sensor)."""
        js = self.robots[robot].joint_state()
        fingers = np.asarray(js.finger_pos_m, dtype=float)
        if self._noise is not None:
            fingers = noise.quantise(fingers, GRIPPER_SENSING.position_resolution_m)
        return m.JointState(
            stamp=self.time_s, tick=self.tick, arm_q_rad=tuple(float(q) for q in js.q_rad),
            arm_dq_radps=tuple(float(v) for v in js.dq_radps),
            finger_position_m=tuple(max(0.0, float(v)) for v in fingers),
            finger_stalled=js.finger_stalled)

    def odometry(self, robot: str) -> m.Odometry:
        o = self.robots[robot].odometry()
        return m.Odometry(
            stamp=self.time_s, tick=self.tick,
            pose=m.Pose2D(x_m=o.x_m, y_m=o.y_m, yaw_rad=o.yaw_rad), v_long_mps=o.v_long_mps,
            v_trans_mps=o.v_trans_mps, omega_radps=o.omega_radps,
            wheel_speeds_radps=o.wheel_speeds_radps)

    def _body_names(self) -> dict[int, str]:
        w = self.world
        names = {w.floor_id: "floor", w.place_stand_id: "place_stand",
                 w.place_board_id: "place_board", w.place_mark_id: "place_mark"}
        names.update({wid: "wall" for wid in w.wall_ids})
        names.update({oid: "obstacle" for oid in w.obstacle_ids})
        names.update({r.body_id: name for name, r in self.robots.items()})
        return names

    def workpiece_contacts(self) -> list[str]:
        """What touches the cylinder now: 'floor', 'wall', '<robot>/<link>', ... (sorted)."""
        out = set()
        for cp in p.getContactPoints(bodyA=self.world.cylinder_id, physicsClientId=self.client):
            body, link = cp[2], cp[4]
            name = self._names.get(body, f"body{body}")
            if name in self.robots:
                r = self.robots[name]
                link_name = next((n for n in r.link_names if r.link_index(n) == link), str(link))
                name = f"{name}/{link_name}"
            out.add(name)
        return sorted(out)

    def truth(self) -> m.TruthWorld:
        robots = {}
        for name, r in self.robots.items():
            x, y, yaw = r.base_pose()
            js = r.joint_state()
            robots[name] = m.RobotTruth(
                base=m.Pose2D(x_m=x, y_m=y, yaw_rad=yaw),
                arm_q_rad=tuple(float(q) for q in js.q_rad),
                finger_position_m=tuple(float(v) for v in js.finger_pos_m))
        pos, orn = p.getBasePositionAndOrientation(self.world.cylinder_id,
                                                   physicsClientId=self.client)
        return m.TruthWorld(
            stamp=self.time_s, tick=self.tick, episode=self.episode, robots=robots,
            workpiece=m.BodyPose(position_m=tuple(pos), orientation_xyzw=tuple(orn)),
            workpiece_contacts=self.workpiece_contacts(),
            place_spot_m=self.world.place_spot_xy_m)

    def world_info(self) -> m.WorldInfo:
        """What this episode's seed drew (for coop/sim/status; no robot service reads it)."""
        lay, w = self.layout, self.world
        _, _, yaw = world.place_frame(lay)
        return m.WorldInfo(
            room_size_m=lay.room_size_m, wall_height_m=world.WALL_HEIGHT_M,
            wall_thickness_m=world.WALL_THICKNESS_M, place_wall=lay.place_wall,
            place_board_centre_m=w.place_board_centre_w, place_board_yaw_rad=yaw,
            place_board_side_m=w.place_board_side_m,
            place_board_thickness_m=world.PLACE_BOARD_THICKNESS_M,
            place_spot_m=w.place_spot_xy_m, place_mark_radius_m=world.PLACE_MARK_RADIUS_M,
            obstacles=[m.BoxInfo(x_m=o.x_m, y_m=o.y_m, size_x_m=o.size_x_m,
                                 size_y_m=o.size_y_m, height_m=o.height_m, yaw_rad=o.yaw_rad)
                       for o in lay.obstacles],
            light_intensity=lay.light_intensity,
            start={r: m.Pose2D(x_m=getattr(lay, r).x_m, y_m=getattr(lay, r).y_m,
                               yaw_rad=getattr(lay, r).yaw_rad) for r in ROBOTS},
            cylinder_start_m=lay.cylinder_xy_m, cylinder_radius_m=world.CYLINDER_RADIUS_M,
            cylinder_height_m=world.CYLINDER_HEIGHT_M)

    def camera_due(self) -> bool:
        return self._camera_every is not None and self.tick % self._camera_every == 0

    def laser_due(self) -> bool:
        return self._laser_every is not None and self.tick % self._laser_every == 0

    @property
    def camera_hz(self) -> float:
        """The camera rate actually run (a whole number of ticks per frame)."""
        return 0.0 if self._camera_every is None else 1.0 / (self._camera_every
                                                              * self.config.dt_tick_s)

    @property
    def laser_hz(self) -> float:
        return 0.0 if self._laser_every is None else 1.0 / (self._laser_every
                                                             * self.config.dt_tick_s)

    @property
    def renderer_name(self) -> str:
        return self.renderer.name

    def render_camera(self, robot: str) -> tuple[Image, Image]:
        """One RGB-D frame of ``robot``'s camera: (rgb8, mono16 depth in mm).

        The room's light (``layout.light_intensity``) scales the colours. With sensor noise the
        Xtion's errors (:mod:`sim_server.noise`), a function of the seed, the robot and the
        tick; without, the exact render (depth rounded to mm)."""
        position, R = self.robots[robot].camera_pose()
        spec = self._camera_specs[robot]
        light = self.layout.light_intensity
        if self._noise is None:
            rgb, depth = render.render_camera(self.client, self.renderer, position, R, spec)
            if light != 1.0:
                rgb = np.clip(rgb * light + 0.5, 0, 255).astype(np.uint8)
        else:
            rgb, z_m = render.render_camera_m(self.client, self.renderer, position, R, spec)
            rng = self._noise.rng(noise.STREAM_CAMERA, robot, self.tick)
            fx = render.intrinsics(spec.width_px, spec.height_px, spec.vfov_deg).fx
            depth = noise.noisy_depth_mm(z_m, fx, rng, depth_min_m=spec.depth_min_m,
                                         depth_max_m=spec.depth_max_m)
            rgb = noise.noisy_rgb(rgb, self._noise.exposure[robot] * light, rng)
        self._frame_seq[robot] += 1
        common = dict(stamp=self.time_s, seq=self._frame_seq[robot], tick=self.tick,
                      width=spec.width_px, height=spec.height_px,
                      frame=f"{robot}/camera_optical")
        return (Image(m.ImageHeader(encoding="rgb8", **common), rgb),
                Image(m.ImageHeader(encoding="mono16", **common), depth))

    def camera_info(self, robot: str) -> m.CameraInfo:
        spec = self._camera_specs[robot]
        k = render.intrinsics(spec.width_px, spec.height_px, spec.vfov_deg)
        hfov = 2.0 * math.degrees(math.atan(spec.width_px / 2.0 / k.fx))
        return m.CameraInfo(
            stamp=self.time_s, seq=self._frame_seq[robot], tick=self.tick,
            frame=f"{robot}/camera_optical", width=spec.width_px, height=spec.height_px,
            fx_px=k.fx, fy_px=k.fy, cx_px=k.cx, cy_px=k.cy, hfov_deg=hfov,
            vfov_deg=spec.vfov_deg, depth_min_m=spec.depth_min_m, depth_max_m=spec.depth_max_m,
            rate_hz=self.camera_hz)

    def laser_scan(self, robot: str) -> m.LaserScan:
        spec = mounts(robot).laser
        if spec is None:
            raise ValueError(f"{robot} has no laser")
        r = self.robots[robot]
        position, R = r.laser_pose()
        yaw = math.atan2(R[1, 0], R[0, 0])
        ranges = laser.scan(self.client, position, yaw, spec)
        if self._noise is not None:  # the data sheet's accuracy, a function of seed and tick
            rng = self._noise.rng(noise.STREAM_LASER, robot, self.tick)
            ranges = noise.noisy_ranges(ranges, rng, range_min_m=spec.range_min_m,
                                        range_max_m=spec.range_max_m)
        self._scan_seq += 1
        return m.LaserScan(
            stamp=self.time_s, seq=self._scan_seq, tick=self.tick, frame=f"{robot}/laser_link",
            angle_min_rad=spec.angle_min_rad, angle_max_rad=spec.angle_max_rad,
            angle_increment_rad=spec.angle_increment_rad, range_min_m=spec.range_min_m,
            range_max_m=spec.range_max_m, ranges_m=[float(v) for v in ranges])

    def _disconnect(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            self.renderer.close()
            p.disconnect(self.client)
        self.client = None
        if self._assets is not None:
            self._assets.cleanup()
            self._assets = None

    def close(self) -> None:
        self._disconnect()
