"""The process table: one source for `handover up`, eval and compose.

``docker-compose.yml`` is generated from this table by ``handover compose`` and a test checks
that the committed file matches it, so the local launcher and compose always run the same
processes with the same commands (docs/architecture.md, "Processes").
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.keys import ROBOTS


@dataclass(frozen=True)
class ProcessSpec:
    """One child process of the system."""

    name: str
    """Unique name, used as output prefix and compose service name."""
    argv: tuple[str, ...]
    """Arguments after ``handover``."""
    gui: bool = False
    """True for processes `handover up --headless` leaves out."""
    robot: str | None = None
    service: str | None = None
    """For robot services: the liveliness key is ``alive/<robot>/<service>``."""

    @property
    def identity(self) -> str:
        """Who it is to the router's access control (:mod:`handover.access`): the sim, a
        robot's services, the dashboard; anything else is an observer."""
        return self.robot if self.robot in ("sim", *ROBOTS, "dashboard") else "observer"

    @property
    def lockstep_responder(self) -> str | None:
        """``robot/service`` if the sim awaits this process's ack in lockstep."""
        if self.robot and self.service in ("servo", "arm"):
            return f"{self.robot}/{self.service}"
        return None


def _robot_services() -> tuple[ProcessSpec, ...]:
    return tuple(
        ProcessSpec(f"{service}-{robot}", (service, "--robot", robot), robot=robot,
                    service=service)
        for robot in ROBOTS for service in ("perception", "servo", "arm"))


PROCESS_TABLE: tuple[ProcessSpec, ...] = (
    ProcessSpec("sim", ("sim",), robot="sim", service="sim"),
    *_robot_services(),
    ProcessSpec("dashboard", ("dashboard",), gui=True, robot="dashboard", service="dashboard"),
)
"""Every process but the router, in start order."""

HEADLESS_TABLE: tuple[ProcessSpec, ...] = tuple(p for p in PROCESS_TABLE if not p.gui)
"""The processes without a GUI: what eval and `handover up --headless` run."""
