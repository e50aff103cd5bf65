"""The process table (DESIGN.md, "Processes"): one source for `handover up` and compose.

``docker-compose.yml`` is generated from this table by ``handover compose`` and a test checks
that the committed file matches it, so the local launcher and compose always run the same
processes with the same commands.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ProcessSpec:
    """One child process of the system."""

    name: str
    """Unique name, used as output prefix and compose service name."""
    argv: tuple[str, ...]
    """Arguments after ``handover``."""
    gui: bool = False
    """True for processes `handover up --headless` leaves out."""


PROCESS_TABLE: tuple[ProcessSpec, ...] = (
    ProcessSpec("sim", ("sim",)),
)
"""Every process but the router, in start order."""
