"""Every Zenoh key expression of the system, in one place (docs/architecture.md, "Key expressions").

Nothing else in the project spells a key by hand: processes build their keys from a
:class:`Keys` instance, so the root (``coop`` by default) can be changed to let several robot
pairs share one Zenoh network.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

ROBOTS: tuple[str, ...] = ("youbot1", "youbot2")
"""The two robots: youbot1 carries the camera in hand and the laser, youbot2 the pedestal camera."""

SERVICES: tuple[str, ...] = ("perception", "servo", "arm")
"""The services each robot runs as separate processes."""

RobotName = Literal["youbot1", "youbot2"]

DEFAULT_ROOT = "coop"
_CHUNK = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_robot(robot: str) -> str:
    """Return ``robot`` if it is one of :data:`ROBOTS`, else raise ``ValueError``."""
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r}: expected one of {', '.join(ROBOTS)}")
    return robot


@dataclass(frozen=True)
class Keys:
    """Key expressions under one root. All methods return plain strings."""

    root: str = DEFAULT_ROOT

    def __post_init__(self) -> None:
        for chunk in self.root.split("/"):
            if not _CHUNK.match(chunk):
                raise ValueError(
                    f"invalid key root {self.root!r}: chunks may hold letters, digits, '_' and '-'"
                )

    # -- sim ------------------------------------------------------------------------------
    @property
    def clock(self) -> str:
        """Sim time and tick (sim -> all)."""
        return f"{self.root}/sim/clock"

    @property
    def status(self) -> str:
        """Mode, seed, real-time factor, renderer, invalid-message counters, the robots' phases
        and what the seed drew (sim -> tools; no robot service reads it)."""
        return f"{self.root}/sim/status"

    @property
    def control(self) -> str:
        """reset(seed), pause, resume (dashboard, tests -> sim)."""
        return f"{self.root}/sim/control"

    @property
    def truth_all(self) -> str:
        """Every ground-truth key (dashboard and evaluation only; never services)."""
        return f"{self.root}/sim/truth/**"

    @property
    def truth_world(self) -> str:
        """Ground-truth poses of both robots and the workpiece, one message per tick."""
        return f"{self.root}/sim/truth/world"

    @property
    def ack_all(self) -> str:
        """Every lockstep acknowledgement."""
        return f"{self.root}/sim/ack/**"

    def ack(self, robot: str, service: str) -> str:
        """Lockstep: a responder says it has answered a sensor tick (responder -> sim)."""
        return f"{self.root}/sim/ack/{check_robot(robot)}/{service}"

    # -- per robot ------------------------------------------------------------------------
    def _robot(self, robot: str, suffix: str) -> str:
        # "*" builds the pattern over both robots, for subscriptions and the schema listing.
        return f"{self.root}/{robot if robot == '*' else check_robot(robot)}/{suffix}"

    def camera_rgb(self, robot: str) -> str:
        return self._robot(robot, "camera/rgb")

    def camera_depth(self, robot: str) -> str:
        return self._robot(robot, "camera/depth")

    def camera_info(self, robot: str) -> str:
        return self._robot(robot, "camera/info")

    def laser_scan(self, robot: str) -> str:
        return self._robot(robot, "laser/scan")

    def joints_state(self, robot: str) -> str:
        return self._robot(robot, "joints/state")

    def base_odom(self, robot: str) -> str:
        return self._robot(robot, "base/odom")

    def base_cmd(self, robot: str) -> str:
        return self._robot(robot, "base/cmd")

    def arm_goal(self, robot: str) -> str:
        return self._robot(robot, "arm/goal")

    def arm_status(self, robot: str) -> str:
        return self._robot(robot, "arm/status")

    def arm_cmd(self, robot: str) -> str:
        return self._robot(robot, "arm/cmd")

    def gripper_cmd(self, robot: str) -> str:
        return self._robot(robot, "gripper/cmd")

    def perception_object(self, robot: str) -> str:
        return self._robot(robot, "perception/object")

    def perception_markers(self, robot: str) -> str:
        return self._robot(robot, "perception/markers")

    def servo_error(self, robot: str) -> str:
        return self._robot(robot, "servo/error")

    def agent_state(self, robot: str) -> str:
        return self._robot(robot, "agent/state")

    def agent_tree(self, robot: str) -> str:
        return self._robot(robot, "agent/tree")

    def streams(self, robot: str) -> frozenset[str]:
        """``robot``'s keys whose every sample is superseded by the next (perception results,
        the servo's error, phase and tree): a lost one costs nothing but its age, so in
        realtime they are dropped rather than stall their publisher. Commands, goals, statuses,
        words and acks are not streams."""
        return frozenset({self.perception_object(robot), self.perception_markers(robot),
                          self.servo_error(robot), self.agent_state(robot),
                          self.agent_tree(robot)})

    # -- between robots and liveliness -----------------------------------------------------
    def link(self, sender: str, receiver: str) -> str:
        """The handover words from ``sender`` to ``receiver``."""
        parts = [p if p == "*" else check_robot(p) for p in (sender, receiver)]
        return f"{self.root}/link/{parts[0]}/{parts[1]}"

    def alive(self, robot_or_role: str, service: str) -> str:
        """Liveliness key of one process, e.g. ``alive("youbot1", "servo")``."""
        for part in (robot_or_role, service):
            if not _CHUNK.match(part):
                raise ValueError(f"invalid liveliness key chunk {part!r}")
        return f"{self.root}/alive/{robot_or_role}/{service}"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/**"

    @property
    def everything(self) -> str:
        return f"{self.root}/**"

    def command_keys(self, robot: str) -> tuple[str, ...]:
        """The keys the sim accepts commands on for ``robot``."""
        return (self.base_cmd(robot), self.arm_cmd(robot), self.gripper_cmd(robot))
