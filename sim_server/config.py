"""The sim's one typed config, built once from the command line (``handover sim --help``)."""

from __future__ import annotations

import argparse
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .robot import DEADMAN_S


class SimConfig(BaseModel):
    """Settings of the simulation server. Rates in Hz of sim time, durations in sim seconds."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: Literal["lockstep", "realtime"] = "realtime"
    seed: int = Field(0, ge=0, le=2**31 - 1)
    physics_hz: float = Field(240.0, ge=60.0, le=2000.0)
    tick_hz: float = Field(30.0, gt=0.0, le=240.0,
                           description="clock, joint states, odometry and truth rate")
    camera_width_px: int = Field(320, ge=16, le=1280)
    camera_height_px: int = Field(240, ge=12, le=960)
    camera_hz: float = Field(15.0, ge=0.0, le=60.0, description="0 turns the cameras off")
    laser_hz: float = Field(10.0, ge=0.0, le=40.0, description="0 turns the laser off")
    renderer: Literal["auto", "egl", "tiny"] = "auto"
    fixed_room: bool = Field(False, description="the default 4 x 4 m room (place board on +x, "
                                                "no boxes, nominal light) instead of a drawn one")
    odom_noise: float = Field(0.01, ge=0.0, le=0.5,
                              description="wheel-speed noise std, as a fraction of the speed")
    sensor_noise: bool = Field(
        True, description="sensors as noisy as their data sheets (protocol.robot.sensors): depth "
        "noise, disparity steps and edge dropouts, RGB noise and exposure, laser range error, "
        "odometry calibration errors, finger positions in drive steps; off: exact sensors "
        "(odom_noise still applies)")
    deadman_s: float = Field(DEADMAN_S, gt=0.0, le=10.0,
                             description="a base stops when its last command is older")
    lockstep_responders: tuple[str, ...] = Field(
        (), description="'<robot>/<service>' names whose ack the sim awaits every tick")
    lockstep_warn_s: float = Field(5.0, gt=0.0, description="warn when waiting longer (wall s)")
    lockstep_repeat_s: float = Field(
        1.0, gt=0.0, description="resend the current tick when waiting longer (wall s), for "
        "responders that joined after it was sent")
    status_period_s: float = Field(1.0, gt=0.0, description="status period, wall s")
    realtime_factor: float = Field(1.0, gt=0.0, le=100.0,
                                   description="realtime mode: target sim s per wall s")
    max_sim_time_s: float | None = Field(None, gt=0.0, description="stop after this sim time")
    start_paused: bool = Field(False, description="start paused (resume on coop/sim/control)")

    @model_validator(mode="after")
    def _rates_fit(self) -> SimConfig:
        if self.tick_hz > self.physics_hz:
            raise ValueError("tick_hz must not exceed physics_hz")
        for name in ("camera_hz", "laser_hz"):
            if getattr(self, name) > self.tick_hz:
                raise ValueError(f"{name} must not exceed tick_hz ({self.tick_hz})")
        for r in self.lockstep_responders:
            robot, _, service = r.partition("/")
            if robot not in ("youbot1", "youbot2") or not service:
                raise ValueError(f"lockstep responder {r!r} is not '<youbot1|youbot2>/<service>'")
        return self

    @property
    def substeps(self) -> int:
        """Physics steps per tick."""
        return max(1, round(self.physics_hz / self.tick_hz))

    @property
    def dt_tick_s(self) -> float:
        return self.substeps / self.physics_hz


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    d = SimConfig()
    p.add_argument("--mode", dest="sim_mode", choices=["lockstep", "realtime"], default=d.mode,
                   help="lockstep: deterministic, waits for the responders; realtime: paced to "
                        "the wall clock (default %(default)s)")
    p.add_argument("--seed", type=int, default=d.seed,
                   help="draws the initial poses of both robots and the workpiece "
                        "(default %(default)s)")
    p.add_argument("--physics-hz", type=float, default=d.physics_hz)
    p.add_argument("--tick-hz", type=float, default=d.tick_hz,
                   help="clock/joint states/odometry rate (default %(default)s)")
    p.add_argument("--camera-size", default=f"{d.camera_width_px}x{d.camera_height_px}",
                   metavar="WxH", help="camera resolution (default %(default)s)")
    p.add_argument("--camera-hz", type=float, default=d.camera_hz,
                   help="camera rate, 0 = off (default %(default)s)")
    p.add_argument("--laser-hz", type=float, default=d.laser_hz,
                   help="laser rate, 0 = off (default %(default)s)")
    p.add_argument("--renderer", choices=["auto", "egl", "tiny"], default=d.renderer,
                   help="auto: EGL where it works, TinyRenderer otherwise (default %(default)s)")
    p.add_argument("--fixed-room", action="store_true",
                   help="the default 4 x 4 m room (the place board centred on the +x wall, no "
                        "boxes, the nominal light) instead of the one the seed draws; the "
                        "poses are still drawn (for demonstrations and tests)")
    p.add_argument("--odom-noise", type=float, default=d.odom_noise,
                   help="wheel-speed noise std as a fraction of speed (default %(default)s)")
    p.add_argument("--sensor-noise", choices=["on", "off"],
                   default="on" if d.sensor_noise else "off",
                   help="on: cameras, laser, odometry and gripper as noisy as their data sheets "
                        "(seeded by --seed); off: exact sensors (default %(default)s)")
    p.add_argument("--deadman", type=float, default=d.deadman_s, metavar="S",
                   help="stop a base whose last command is older than S (default %(default)s)")
    p.add_argument("--lockstep-responder", action="append", default=[], metavar="ROBOT/SERVICE",
                   help="lockstep: await this responder's ack every tick (repeatable)")
    p.add_argument("--realtime-factor", type=float, default=d.realtime_factor,
                   help="realtime mode: sim seconds per wall second (default %(default)s)")
    p.add_argument("--max-sim-time", type=float, default=None, metavar="S",
                   help="exit after S seconds of sim time")
    p.add_argument("--start-paused", action="store_true",
                   help="start paused; resume (or reset) on coop/sim/control")


def config_from_args(args: argparse.Namespace) -> SimConfig:
    """Build the :class:`SimConfig`; exits with a clear message on a bad value."""
    try:
        w, h = (int(v) for v in args.camera_size.lower().split("x"))
    except ValueError:
        raise SystemExit(
            f"--camera-size must look like 320x240, got {args.camera_size!r}") from None
    try:
        return SimConfig(
            mode=args.sim_mode, seed=args.seed, physics_hz=args.physics_hz, tick_hz=args.tick_hz,
            camera_width_px=w, camera_height_px=h, camera_hz=args.camera_hz,
            laser_hz=args.laser_hz, renderer=args.renderer, odom_noise=args.odom_noise,
            sensor_noise=args.sensor_noise == "on",
            fixed_room=args.fixed_room,
            deadman_s=args.deadman, lockstep_responders=tuple(args.lockstep_responder),
            realtime_factor=args.realtime_factor, max_sim_time_s=args.max_sim_time,
            start_paused=args.start_paused,
        )
    except ValueError as exc:
        raise SystemExit(f"handover sim: invalid settings: {exc}") from None
