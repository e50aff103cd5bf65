"""Render processes give the images the sim's own render gives, and follow its resets."""

from __future__ import annotations

import math

import numpy as np

from protocol import messages as m
from protocol.keys import ROBOTS
from protocol.robot.arm import Q_TUCKED
from sim_server import render
from sim_server.config import SimConfig
from sim_server.simulation import Simulation


def in_process(sim: Simulation, robot: str) -> tuple[np.ndarray, np.ndarray]:
    position, R = sim.robots[robot].camera_pose()
    return render.render_camera(sim.client, sim.renderer, position, R, sim.camera_specs[robot])


def test_render_processes_give_the_sims_own_images_through_a_reset():
    sim = Simulation(SimConfig(seed=4, mode="lockstep", laser_hz=0.0, render_processes=True))
    try:
        compared = 0
        worst = 0.0
        for seed in (4, 9):
            if seed != sim.seed:
                sim.reset(seed)
            for k in range(40):  # both robots turn and drive, youBot_1's arm swings
                for robot in ROBOTS:
                    w = 4.0 * math.sin(0.1 * k)
                    sim.apply_command(robot, m.BaseCommand(
                        stamp=sim.time_s, wheel_speeds_radps=(w, -w, w, -w)))
                if k == 5:
                    sim.apply_command("youbot1", m.ArmCommand(
                        stamp=sim.time_s, q_rad=(0.4, 0.5, -0.9, 0.3, 0.2)))
                sim.step_tick()
                if k % 13 == 0:
                    sim.request_frames()
                    for robot in ROBOTS:
                        rgb, depth = (img.pixels for img in sim.render_camera(robot))
                        want_rgb, want_depth = in_process(sim, robot)
                        differ = np.any(rgb != want_rgb, axis=2) | (depth != want_depth)
                        worst = max(worst, float(differ.mean()))
                        compared += 1
            # the cameras see something: the room is not one colour
            assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 5
        assert compared == 2 * 2 * 4
        assert worst < 0.005  # the same poses: edge pixels may differ by the transforms' last bits
        assert not np.array_equal(Q_TUCKED, sim.robots["youbot1"].joint_state().q_rad)
    finally:
        sim.close()
