"""The message catalogue: which model travels on which key, with which encoding.

Derived from :mod:`protocol.keys` and :mod:`protocol.messages`; ``handover schema`` prints it,
and tests and tools use it to decode any sample by its key.
"""

from __future__ import annotations

from dataclasses import dataclass

import zenoh
from pydantic import BaseModel

from . import messages as m
from .keys import Keys


@dataclass(frozen=True)
class Entry:
    key: str
    """Key expression; ``*`` stands for a robot name."""
    model: type[BaseModel]
    """For images: the header model, sent as the attachment; the payload is raw pixels."""
    encoding: str
    publisher: str
    subscribers: str


def catalog(keys: Keys | None = None) -> tuple[Entry, ...]:
    """Every message of the system with its key expression."""
    k = keys or Keys()
    j = str(zenoh.Encoding.APPLICATION_JSON)
    raw = "application/octet-stream;rgb8|mono16 (header: attachment)"
    r = "*"
    return (
        Entry(k.clock, m.Clock, j, "sim", "all"),
        Entry(k.status, m.SimStatus, j, "sim", "all"),
        Entry(k.control, m.SimControl, j, "dashboard, tests", "sim"),
        Entry(k.ack_all, m.LockstepAck, j,
              "lockstep responders", "sim"),
        Entry(k.truth_world, m.TruthWorld, j, "sim", "dashboard, evaluation"),
        Entry(k.camera_rgb(r), m.ImageHeader, raw, "sim", "perception, dashboard"),
        Entry(k.camera_depth(r), m.ImageHeader, raw, "sim", "perception, dashboard"),
        Entry(k.camera_info(r), m.CameraInfo, j, "sim", "perception, servo, dashboard"),
        Entry(k.laser_scan(r), m.LaserScan, j, "sim", "servo"),
        Entry(k.joints_state(r), m.JointState, j, "sim", "arm, servo, dashboard"),
        Entry(k.base_odom(r), m.Odometry, j, "sim", "servo"),
        Entry(k.base_cmd(r), m.BaseCommand, j, "servo", "sim"),
        Entry(k.arm_goal(r), m.ArmGoal, j, "servo", "arm"),
        Entry(k.arm_status(r), m.ArmStatus, j, "arm", "servo"),
        Entry(k.arm_cmd(r), m.ArmCommand, j, "arm", "sim"),
        Entry(k.gripper_cmd(r), m.GripperCommand, j, "arm", "sim"),
        Entry(k.perception_object(r), m.PerceptionObject, j, "perception", "servo, dashboard"),
        Entry(k.perception_markers(r), m.PerceptionMarkers, j, "perception", "servo, dashboard"),
        Entry(k.servo_error(r), m.ServoError, j, "servo", "dashboard"),
        Entry(k.agent_state(r), m.AgentState, j, "servo", "all"),
        Entry(k.agent_tree(r), m.AgentTree, j, "servo", "dashboard, tools"),
        Entry(k.link(r, r), m.LinkWord, j, "servo", "servo"),
    )


def model_for_key(key: str, keys: Keys | None = None) -> Entry | None:
    """The catalogue entry whose key expression includes ``key``, if any."""
    for entry in catalog(keys):
        if zenoh.KeyExpr(entry.key).includes(zenoh.KeyExpr(key)):
            return entry
    return None
