"""A seed gives the same episode whatever ran before it (issue: episodes leaked into each
other through pybullet's solver and contact state when a reset only re-posed the bodies)."""

from __future__ import annotations

import math

from protocol import messages as m
from protocol.robot import CLOSED_GAP_M, OPEN_GAP_M
from protocol.robot.arm import Q_TUCKED
from sim_server.config import SimConfig
from sim_server.simulation import Simulation

TICKS = 600  # 20 s of sim time at 30 Hz


def drive(sim: Simulation, ticks: int) -> list[str]:
    """Scripted wheel speeds for both robots (they turn and drive, touching the floor all the
    while); every tick's ground truth as JSON, bit for bit."""
    out = []
    for k in range(ticks):
        w = 3.0 * math.sin(0.05 * k)
        for robot, sign in (("youbot1", 1.0), ("youbot2", -1.0)):
            sim.apply_command(robot, m.BaseCommand(
                stamp=sim.time_s, wheel_speeds_radps=(w, sign * w, 2.0, -sign * 2.0)))
        if k % 60 == 0:  # the arms swing out and back, the grippers close and open
            q = Q_TUCKED if k % 120 else (0.5, 0.6, -1.0, 0.4, 0.0)
            for robot in ("youbot1", "youbot2"):
                sim.apply_command(robot, m.ArmCommand(stamp=sim.time_s, q_rad=q))
                gap = CLOSED_GAP_M if k % 120 else OPEN_GAP_M
                sim.apply_command(robot, m.GripperCommand(stamp=sim.time_s, opening_m=gap,
                                                          max_force_n=10.0))
        sim.step_tick()
        out.append(sim.truth().model_dump_json())
    return out


def config(seed: int) -> SimConfig:
    return SimConfig(seed=seed, mode="lockstep", camera_hz=0.0, laser_hz=0.0, renderer="tiny")


def test_a_seed_after_another_is_the_seed_alone():
    alone = Simulation(config(7))
    try:
        want = drive(alone, TICKS)
    finally:
        alone.close()
    after = Simulation(config(6))
    try:
        drive(after, TICKS)
        after.reset(7)
        got = drive(after, TICKS)
    finally:
        after.close()
    # The truth carries the episode number: the second episode of `after` is number 1.
    want = [t.replace('"episode":0', '"episode":1') for t in want]
    first = next((i for i, (a, b) in enumerate(zip(want, got, strict=True)) if a != b), None)
    assert first is None, f"truth differs from tick {first + 1}: {want[first]} != {got[first]}"
