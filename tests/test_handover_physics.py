"""The handover in the air, in physics: youBot_2's own perception, agent and arm take the
cylinder out of youBot_1's gripper and set it down; friction holds it throughout.

One process, no Zenoh: the pure Simulation, the perception functions, youBot_2's Agent and both
ArmExecutors, wired tick by tick the way the services are. youBot_1's side is scripted with its
real arm goals (grasp from the floor, present; release on "grasped").
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from protocol import messages as m
from services.arm.config import ArmConfig
from services.arm.executor import ArmExecutor
from services.perception.blob import detect_blob
from services.perception.config import PerceptionConfig
from services.perception.frames import blob_detection, marker
from services.perception.markers import detect_markers
from services.servo.agent import Agent
from services.servo.config import ServoConfig
from services.servo.service import floor_ahead_m, wheel_command
from services.servo.tasks.core import phases
from sim_server import world
from sim_server.config import SimConfig
from sim_server.simulation import Simulation

FINGERS = {f"{r}/gripper_finger_link_{s}" for r in ("youbot1", "youbot2") for s in "lr"}


class Rig:
    """The sim with both arm executors and youBot_2's agent, stepped together."""

    def __init__(self) -> None:
        # The mechanism of the take with clean sensors (with the data-sheet noise on, today's
        # youBot_2 brushes the cylinder with its palm: the whole-task sweep measures that).
        self.sim = Simulation(SimConfig(seed=5, fixed_room=True, sensor_noise=False))
        self.arm = ArmConfig()
        self.ex = {r: ArmExecutor(r, self.arm) for r in ("youbot1", "youbot2")}
        self.agent = Agent("youbot2", ServoConfig())
        self.perception = PerceptionConfig()
        self.statuses: dict[str, list[m.ArmStatus]] = {}
        self.goal_id = 100
        self.contacts: list[tuple[float, list[str]]] = []

    def goal(self, robot: str, name: str, target=None) -> m.ArmStatus:
        """Run one of youBot_1's goals to its end (youBot_2 idle)."""
        self.goal_id += 1
        self.ex[robot].submit(m.ArmGoal(stamp=self.sim.time_s, goal_id=self.goal_id, name=name,
                                        target_base_m=target))
        for _ in range(30 * 30):
            self.tick(with_agent=False)
            for st in self.statuses.get(robot, []):
                if st.goal_id == self.goal_id and st.state in ("done", "failed"):
                    return st
        raise AssertionError(f"{robot} {name} never ended")

    def _feed_agent(self) -> m.ArmGoal | None:
        s, a = self.sim, self.agent
        senses = a.senses  # what the servo service feeds, message by message
        senses.on_joints(s.joint_state("youbot2"))
        senses.on_odom(s.odometry("youbot2"))
        if s.camera_due():
            info = s.camera_info("youbot2")
            senses.on_camera_info(info)
            rgb, depth = s.render_camera("youbot2")
            blob = detect_blob(rgb.pixels, depth.pixels, self.perception)
            senses.on_object(m.PerceptionObject(stamp=s.time_s, tick=s.tick, frame_seq=info.seq,
                                                latency_s=0.0, blob=blob_detection(blob)))
            found = detect_markers(rgb.pixels, depth.pixels, self.perception)
            senses.on_markers(m.PerceptionMarkers(stamp=s.time_s, tick=s.tick,
                                                  frame_seq=info.seq, latency_s=0.0,
                                                  markers=[marker(k) for k in found]))
            senses.on_floor_ahead(floor_ahead_m(depth.pixels))
            senses.on_depth(depth.pixels, s.time_s)
        for st in self.statuses.get("youbot2", []):
            senses.on_arm_status(st)
        out = a.step(s.time_s, s.config.dt_tick_s)
        s.apply_command("youbot2", wheel_command(out.twist, s.time_s))
        if out.arm_goal is not None:
            self.ex["youbot2"].submit(out.arm_goal)
        self.words = out.words
        return out.arm_goal

    def tick(self, with_agent: bool = True) -> None:
        if with_agent:
            self._feed_agent()
        self.statuses = {}
        for r, ex in self.ex.items():
            out = ex.update(self.sim.time_s, self.sim.joint_state(r))
            for cmd in (out.arm, out.gripper):
                if cmd is not None:
                    self.sim.apply_command(r, cmd)
            self.statuses[r] = list(out.statuses)
        self.sim.step_tick()
        self.contacts.append((self.sim.time_s, self.sim.workpiece_contacts()))


@pytest.fixture(scope="module")
def rig():
    r = Rig()
    s = r.sim
    # youBot_1 picks the cylinder up 0.47 m ahead and holds it out; youBot_2 stands 1.9 m
    # away facing it (as after youBot_1's alignment with its code), a little off to the side.
    s.robots["youbot1"].reset((-0.8, 0.0, 0.0), q_arm_rad=s.robots["youbot1"].joint_state().q_rad)
    s.robots["youbot2"].reset((1.1, 0.05, math.pi + 0.03),
                              q_arm_rad=r.arm.search_q_youbot2_rad)
    world.place_cylinder(s.client, s.world.cylinder_id, (1.5, 1.5))
    assert r.goal("youbot1", "search").state == "done"
    world.place_cylinder(s.client, s.world.cylinder_id, (-0.33, 0.0))
    for name, target in (("pre_grasp", (0.47, 0.0, 0.045)), ("grasp", (0.47, 0.0, 0.045)),
                         ("lift", None), ("present", None)):
        st = r.goal("youbot1", name, target)
        assert st.state == "done", (name, st.reason)
    r.contacts.clear()
    yield r
    s.close()


def test_youbot2_takes_the_cylinder_in_the_air_and_sets_it_down_upright(rig):
    s, a = rig.sim, rig.agent
    a.senses.on_word("view")
    release_at = None
    said_grasped_s = None
    for _ in range(int(150.0 / s.config.dt_tick_s)):
        rig.tick()
        if "grasped" in rig.words:  # youBot_1's side: open only now, then "left"
            said_grasped_s = s.time_s
            rig.goal_id += 1
            rig.ex["youbot1"].submit(m.ArmGoal(stamp=s.time_s, goal_id=rig.goal_id,
                                               name="release"))
            release_at = rig.goal_id
        if release_at is not None and any(st.goal_id == release_at and st.state == "done"
                                          for st in rig.statuses.get("youbot1", [])):
            a.senses.on_word("left")
            release_at = None
        if a.phase in ("done", "failed"):
            break
    assert a.phase == "done", (a.failure, a.phase)
    assert said_grasped_s is not None
    # Every phase of youBot_2's tree ran (from "view": nothing skipped, nothing resumed).
    assert [p.name for p in phases(a.root) if p.status.name == "SUCCESS"] == a.phase_names
    # From the moment youBot_2 closed until it set the cylinder down: always held by a gripper,
    # touching nothing else; handed from two fingers to four to two.
    placed_s = next(t for t, c in rig.contacts if "floor" in c)
    during = [(t, c) for t, c in rig.contacts if t < placed_s]
    assert all(c and set(c) <= FINGERS for _, c in during), \
        next((t, c) for t, c in during if not c or not set(c) <= FINGERS)
    both = [t for t, c in during if len(c) == 4]
    assert both and min(both) < said_grasped_s < max(both)  # both held it when "grasped" came
    # After that youBot_2 grips it with both fingers until the set-down; youBot_1's fingers
    # leave it (one may linger a tick or two after the other as they open).
    mine = {f for f in FINGERS if f.startswith("youbot2")}
    assert all(mine <= set(c) for t, c in during if t > max(both))
    last1 = max(t for t, c in during if any(f.startswith("youbot1") for f in c))
    assert last1 - max(both) < 0.5 and all(set(c) == mine for t, c in during if t > last1)
    # Upright on the place spot, resting on the floor only.
    pos, orn = p.getBasePositionAndOrientation(s.world.cylinder_id, physicsClientId=s.client)
    R = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
    assert math.degrees(math.acos(min(1.0, abs(R[2, 2])))) < 5.0
    assert math.dist(pos[:2], s.world.place_spot_xy_m) < 0.10
    assert s.workpiece_contacts() == ["floor"]
    assert p.getNumConstraints(physicsClientId=s.client) == 0
