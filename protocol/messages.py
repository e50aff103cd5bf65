"""Pydantic v2 models of every message on the bus: the one schema source.

Conventions: SI units, carried in field names (``_m``, ``_rad``, ``_radps``, ``_n``, ``_s``);
``stamp`` is always the sim time in seconds that the message refers to (the sim owns the only
clock). Models are strict about shape (``extra="forbid"``) and reject non-finite numbers, so a
malformed or hostile message is refused before any process acts on it. Which model travels on
which key: docs/architecture.md, "Key expressions"; the conventions: "Encodings".
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .robot.arm import Q_MAX_RAD, Q_MIN_RAD
from .robot.base import WHEEL_MAX_SPEED_RADPS
from .robot.gripper import CLOSED_GAP_M, GRIP_FORCE_MAX_N, OPEN_GAP_M

# -- shared field types -----------------------------------------------------------------------
Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNegFinite = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
PosFinite = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
MAX_DEPTH_M = 20.0
"""No depth the robots' sensors report is beyond this (the Xtion reads to 3.5 m): a message
with a farther one is not a measurement."""
DepthM = Annotated[float, Field(ge=0.0, le=MAX_DEPTH_M, allow_inf_nan=False)]
MAX_IMAGE_SIDE_PX = 4096
Stamp = Annotated[float, Field(ge=0.0, allow_inf_nan=False, description="sim time, s")]
Tick = Annotated[int, Field(ge=0, description="sim tick counter since the episode reset")]
RobotField = Literal["youbot1", "youbot2"]
MAX_CONTOUR_POINTS = 64
"""Most points of a blob contour on the wire (the perception simplifies it to fit)."""



class Message(BaseModel):
    """Base of every message: frozen, no unknown fields, finite numbers."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    stamp: Stamp


# -- sim --------------------------------------------------------------------------------------
class Clock(Message):
    """One sim tick: published once per control tick, after that tick's sensor data (the clock
    closes the tick: a process with one ordered subscriber has every sensor message of it)."""

    tick: Tick
    dt_s: Annotated[float, Field(gt=0.0, allow_inf_nan=False, description="tick period, s")]
    episode: Annotated[int, Field(ge=0, description="episode counter, +1 at every reset")]
    # No seed: the whole layout could be recomputed from it (sim_server/world.py), and a robot
    # knows its world only through its sensors. The seed is in coop/sim/status (not read by
    # the robots' services) and in the eval's results.


class InvalidCounter(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    key: str
    count: int
    last_reason: str


class AgentSummary(BaseModel):
    """One robot's latest ``AgentState`` as the sim reports it in :class:`SimStatus`."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    robot: RobotField
    phase: str
    failure: str | None = Field(default=None, description="phase and reason, when failed")


class BoxInfo(BaseModel):
    """A static box on the floor: centre, footprint sides along its own axes, height, yaw."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    x_m: Finite
    y_m: Finite
    size_x_m: Finite
    size_y_m: Finite
    height_m: Finite
    yaw_rad: Finite


class WorldInfo(BaseModel):
    """What the episode's seed drew: the room, the place board, the boxes, the light and the
    start poses. The sim's own knowledge, for people and tools (the dashboard draws the room
    from it, eval records it); no robot service reads it."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    room_size_m: tuple[Finite, Finite] = Field(description="inner sides along x and y, m; "
                                                         "the room is centred on the origin")
    wall_height_m: PosFinite
    wall_thickness_m: PosFinite
    place_wall: Literal["+x", "-x", "+y", "-y"]
    place_board_centre_m: tuple[Finite, Finite, Finite] = Field(
        description="centre of the place code's face")
    place_board_yaw_rad: Finite = Field(description="the direction the place board faces")
    place_board_side_m: Finite
    place_board_thickness_m: PosFinite
    place_spot_m: tuple[Finite, Finite]
    place_mark_radius_m: PosFinite = Field(description="the orange disc drawn at the spot")
    obstacles: list[BoxInfo] = Field(default_factory=list)
    light_intensity: Finite = Field(description="the light relative to the nominal light")
    start: dict[str, Pose2D] = Field(default_factory=dict,
                                     description="each robot's base at the start")
    cylinder_start_m: tuple[Finite, Finite]
    cylinder_radius_m: PosFinite
    cylinder_height_m: PosFinite


class SimStatus(Message):
    """Sim status, published at about 1 Hz of wall time and on every state change (control,
    a robot's new phase or failure)."""

    mode: Literal["lockstep", "realtime"]
    seed: int
    episode: int
    tick: Tick
    paused: bool
    renderer: Literal["egl", "tiny"]
    real_time_factor: NonNegFinite = Field(description="sim seconds per wall second, recent")
    physics_hz: float
    tick_hz: float
    camera_hz: float
    camera_width_px: int
    camera_height_px: int
    laser_hz: float
    waiting_for: list[str] = Field(
        default_factory=list, description="lockstep responders not yet heard for this tick"
    )
    invalid_messages: list[InvalidCounter] = Field(default_factory=list)
    agents: list[AgentSummary] = Field(
        default_factory=list, description="each robot's latest phase this episode, by robot")
    world: WorldInfo | None = Field(default=None, description="what this episode's seed drew")


class SimControl(BaseModel):
    """A command to the sim: ``reset`` (to ``seed``), ``pause`` or ``resume`` (optionally until
    ``pause_at_tick``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    command: Literal["reset", "pause", "resume"]
    seed: Annotated[int, Field(ge=0, le=2**31 - 1, strict=True)] | None = None
    """(strictly an integer: ``true`` is not seed 1)"""
    pause_at_tick: Annotated[int, Field(ge=0, le=2**62, strict=True)] | None = None
    """resume only: run until this tick, then pause there (in lockstep once every responder
    has acknowledged it): eval's faults happen at an exact tick."""

    @model_validator(mode="after")
    def _seed_only_with_reset(self) -> SimControl:
        if self.command == "reset" and self.seed is None:
            raise ValueError("reset needs a seed")
        if self.command != "reset" and self.seed is not None:
            raise ValueError(f"{self.command} takes no seed")
        if self.command != "resume" and self.pause_at_tick is not None:
            raise ValueError(f"{self.command} takes no pause_at_tick")
        return self


class LockstepAck(Message):
    """Lockstep: the responder has handled the sensor data of ``tick`` and sent its commands."""

    tick: Tick
    episode: Annotated[int, Field(ge=0)]


class Pose2D(BaseModel):
    """Planar pose: position on the floor (m) and heading about +z (rad), world or odom frame."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    x_m: Finite
    y_m: Finite
    yaw_rad: Finite


class BodyPose(BaseModel):
    """3D pose in the world frame: position (m) and orientation quaternion (x, y, z, w)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    position_m: tuple[Finite, Finite, Finite]
    orientation_xyzw: tuple[Finite, Finite, Finite, Finite]


class RobotTruth(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    base: Pose2D
    arm_q_rad: tuple[Finite, Finite, Finite, Finite, Finite]
    finger_position_m: tuple[Finite, Finite]


class TruthWorld(Message):
    """Ground truth for the dashboard and evaluation only: services never read it."""

    tick: Tick
    episode: int
    robots: dict[RobotField, RobotTruth]
    workpiece: BodyPose
    workpiece_contacts: list[str] = Field(
        description="what touches the workpiece: 'floor', 'wall', '<robot>/<link>', ..."
    )
    place_spot_m: tuple[Finite, Finite]


# -- sensors ----------------------------------------------------------------------------------
class ImageHeader(Message):
    """Header of a raw image, sent as the sample's attachment; the payload is the pixels."""

    seq: Annotated[int, Field(ge=0)]
    tick: Tick
    width: Annotated[int, Field(gt=0, le=4096)]
    height: Annotated[int, Field(gt=0, le=4096)]
    encoding: Literal["rgb8", "mono16"]
    frame: str = Field(description="'<robot>/camera_optical': z forward, x right, y down")

    @property
    def nbytes(self) -> int:
        """Payload size this header implies."""
        return self.width * self.height * (3 if self.encoding == "rgb8" else 2)


class CameraInfo(Message):
    """Pinhole intrinsics (pixel-index coordinates, pixel (0,0) centre at (0,0)), published with
    every frame: ``seq`` and ``tick`` are those of the frame it comes with."""

    seq: Annotated[int, Field(ge=0)]
    tick: Tick
    frame: str
    width: Annotated[int, Field(ge=1, le=MAX_IMAGE_SIDE_PX)]
    height: Annotated[int, Field(ge=1, le=MAX_IMAGE_SIDE_PX)]
    fx_px: PosFinite
    fy_px: PosFinite
    cx_px: Finite
    cy_px: Finite
    hfov_deg: Annotated[float, Field(gt=0.0, lt=180.0, allow_inf_nan=False)]
    vfov_deg: Annotated[float, Field(gt=0.0, lt=180.0, allow_inf_nan=False)]
    depth_min_m: DepthM = Field(description="closer returns read 0, as the device reports")
    depth_max_m: DepthM
    rate_hz: PosFinite


class LaserScan(Message):
    """Hokuyo scan: ``ranges_m[i]`` at ``angle_min_rad + i * angle_increment_rad``, CCW about z
    of the laser frame (x forward); 0.0 marks no valid return, as the device reports errors."""

    seq: Annotated[int, Field(ge=0)]
    tick: Tick
    frame: str
    angle_min_rad: Finite
    angle_max_rad: Finite
    angle_increment_rad: Finite
    range_min_m: Finite
    range_max_m: Finite
    ranges_m: list[NonNegFinite]


class JointState(Message):
    """Arm joint angles (DH convention of ``protocol.robot``), finger positions and stalls: what
    the youBot's drivers report (the gripper has no force sensor)."""

    tick: Tick
    arm_q_rad: tuple[Finite, Finite, Finite, Finite, Finite]
    arm_dq_radps: tuple[Finite, Finite, Finite, Finite, Finite]
    finger_position_m: tuple[NonNegFinite, NonNegFinite] = Field(
        description="left, right finger travel from closed, m (in the drive's steps, "
                    "GRIPPER_SENSING.position_resolution_m)"
    )
    finger_stalled: tuple[bool, bool] = Field(
        description="left, right finger stopped short of its drive's commanded position (its "
                    "force limit reached: closed on something, or pushed off its target)"
    )


class Odometry(Message):
    """Wheel odometry: eq. 1 integrated from the measured wheel speeds, in the odom frame
    (the robot's pose at episode start); twist in the base frame."""

    tick: Tick
    pose: Pose2D
    v_long_mps: Finite
    v_trans_mps: Finite
    omega_radps: Finite
    wheel_speeds_radps: tuple[Finite, Finite, Finite, Finite] = Field(
        description="front-left, front-right, rear-left, rear-right"
    )


# -- commands to the sim ----------------------------------------------------------------------
WheelSpeed = Annotated[
    float, Field(ge=-WHEEL_MAX_SPEED_RADPS, le=WHEEL_MAX_SPEED_RADPS, allow_inf_nan=False,
                 description="rad/s, within the youBot's wheel speed limit")
]


class BaseCommand(Message):
    """Four wheel angular speeds (rad/s): front-left, front-right, rear-left, rear-right."""

    wheel_speeds_radps: tuple[WheelSpeed, WheelSpeed, WheelSpeed, WheelSpeed]


class ArmCommand(Message):
    """Arm joint position targets, rad, DH convention; each within the joint's limits."""

    q_rad: tuple[Finite, Finite, Finite, Finite, Finite]

    @model_validator(mode="after")
    def _within_limits(self) -> ArmCommand:
        lo, hi = Q_MIN_RAD, Q_MAX_RAD
        for i, q in enumerate(self.q_rad):
            if not (lo[i] - 1e-9 <= q <= hi[i] + 1e-9):
                raise ValueError(
                    f"joint {i + 1} target {math.degrees(q):.1f} deg outside "
                    f"[{math.degrees(lo[i]):.1f}, {math.degrees(hi[i]):.1f}] deg"
                )
        return self


class GripperCommand(Message):
    """Finger opening (gap between the pads, m) and the force limit per finger (N)."""

    opening_m: NonNegFinite
    max_force_n: Annotated[float, Field(gt=0.0, le=100.0, allow_inf_nan=False)]

    @model_validator(mode="after")
    def _within_travel(self) -> GripperCommand:
        lo, hi = CLOSED_GAP_M, OPEN_GAP_M
        if not (lo - 1e-9 <= self.opening_m <= hi + 1e-9):
            raise ValueError(
                f"opening {self.opening_m * 1000:.1f} mm outside "
                f"[{lo * 1000:.1f}, {hi * 1000:.1f}] mm"
            )
        if self.max_force_n > GRIP_FORCE_MAX_N:
            raise ValueError(f"force {self.max_force_n} N above the gripper's {GRIP_FORCE_MAX_N} N")
        return self


# -- services ---------------------------------------------------------------------------------
ArmGoalName = Literal[
    "search", "survey", "approach", "pre_grasp", "grasp", "lift", "present", "release", "stow",
    "take", "carry", "place",
]
"""youbot1: search, survey, approach (camera poses), pre_grasp, grasp (target: the object's
centre on the floor), lift, present, release, stow. youbot2: search, take (target: the centre
of the end face of the object held out by youbot1), carry, place (target: the floor point to
set the object down on), release, stow."""


class ArmGoal(Message):
    """A named arm goal; ``grasp`` and ``pre_grasp`` take a point in the base frame (m)."""

    goal_id: Annotated[int, Field(ge=0)]
    name: ArmGoalName
    target_base_m: tuple[Finite, Finite, Finite] | None = None


class ArmStatus(Message):
    """Progress of one arm goal."""

    goal_id: Annotated[int, Field(ge=0)]
    name: ArmGoalName
    state: Literal["accepted", "moving", "done", "failed"]
    reason: str | None = Field(default=None, description="why it failed: unreachable, timeout, ...")


class BlobDetection(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    centroid_px: tuple[Finite, Finite]
    area_px: NonNegFinite
    bbox_px: tuple[int, int, int, int] = Field(description="x, y, width, height")
    depth_m: DepthM | None = Field(description="depth at the centroid, None when invalid")
    contour_px: Annotated[list[tuple[Finite, Finite]], Field(max_length=MAX_CONTOUR_POINTS)] = \
        Field(default_factory=list, description="the blob's outer contour, simplified to within "
                                                "1 px (u, v), for display")


class PerceptionObject(Message):
    """The blue workpiece in one camera frame (``None`` when not seen); ``stamp`` and ``tick``
    are the frame's."""

    frame_seq: Annotated[int, Field(ge=0)]
    tick: Tick
    latency_s: NonNegFinite
    blob: BlobDetection | None


class Marker(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    text: str
    corners_px: tuple[
        tuple[Finite, Finite], tuple[Finite, Finite], tuple[Finite, Finite], tuple[Finite, Finite]
    ]
    centroid_px: tuple[Finite, Finite]
    area_px: NonNegFinite
    orientation_rad: Finite
    corner_depth_m: tuple[DepthM | None, DepthM | None, DepthM | None, DepthM | None]


class PerceptionMarkers(Message):
    """Every QR marker decoded in one camera frame; ``stamp`` and ``tick`` are the frame's."""

    frame_seq: Annotated[int, Field(ge=0)]
    tick: Tick
    latency_s: NonNegFinite
    markers: list[Marker]


class ServoError(Message):
    """The image errors of eq. 4 in the current phase (``None`` when not measured)."""

    phase: str
    e_x_px: Finite | None
    e_y_px: Finite | None
    e_z_px2: Finite | None = Field(description="area_d - area, px^2")
    e_d_m: Finite | None = Field(description="depth difference p2 - p1, m")
    e_z_m: Finite | None = Field(default=None,
                                 description="distance error from a QR code's depth, m")
    ref_u_px: Finite | None = Field(default=None,
                                    description="the image reference C_xd of e_x this tick, px")
    ref_v_px: Finite | None = Field(default=None,
                                    description="the image reference C_yd of e_y this tick, px")


class AgentState(Message):
    """The robot's phase in the cooperative task."""

    robot: RobotField
    phase: str
    phase_since: Stamp
    failure: str | None = Field(default=None, description="phase and reason, when failed")


MAX_TREE_NODES = 256
"""Most nodes of an :class:`AgentTree` on the wire."""
NodeStatus = Literal["invalid", "running", "success", "failure"]
NodeKind = Literal["sequence", "selector", "parallel", "decorator", "action", "condition"]


class TreeNode(BaseModel):
    """One node of a robot's behaviour tree, as it stood after the tick."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    id: Annotated[int, Field(ge=0, lt=MAX_TREE_NODES)]
    parent: Annotated[int, Field(ge=0, lt=MAX_TREE_NODES)] | None = Field(
        description="the parent's id; None for the root")
    name: Annotated[str, Field(min_length=1, max_length=64)]
    kind: NodeKind
    status: NodeStatus
    note: Annotated[str, Field(max_length=200)] = Field(
        default="", description="the node's latest feedback (why it runs, failed, ...)")


class AgentTree(Message):
    """A robot's behaviour tree with every node's status: published whenever a status changes
    (and once a second of sim time, for late subscribers). Nodes are in depth-first order,
    the root first; the running path is the chain of ``running`` nodes from the root."""

    robot: RobotField
    phase: str = Field(description="the running phase (the tree's phase node), as AgentState")
    nodes: Annotated[list[TreeNode], Field(min_length=1, max_length=MAX_TREE_NODES)]

    @model_validator(mode="after")
    def _a_tree(self) -> AgentTree:
        ids = [n.id for n in self.nodes]
        if ids != list(range(len(ids))):
            raise ValueError("node ids must be 0, 1, 2, ... in order")
        if self.nodes[0].parent is not None or any(
                n.parent is None or n.parent >= n.id for n in self.nodes[1:]):
            raise ValueError("node 0 is the root; every other node's parent comes before it")
        return self


Word = Literal["view", "grasped", "left"]


class LinkWord(Message):
    """A handover word or the acknowledgement of one (``kind == "ack"`` echoes ``seq`` and
    ``word``). ``stamp`` is the sender's sim time of this transmission (a resend has a later
    one); ``said_s`` the sim time the word was first said."""

    kind: Literal["word", "ack"]
    seq: Annotated[int, Field(ge=1)]
    word: Word
    said_s: Stamp


class SaidWord(BaseModel):
    """One word of a :class:`LinkLog`: its sequence number, the word, when it was first said."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    seq: Annotated[int, Field(ge=1)]
    word: Word
    said_s: Stamp


class LinkLog(Message):
    """A servo's answer to a query on its link key: what it said and what it heard, so a
    restarted partner learns the current state of the handover."""

    robot: RobotField
    said: list[SaidWord]
    """Every word this robot said on the link, in order (acknowledged or not)."""
    heard: list[SaidWord]
    """Every word it heard from the partner and delivered, in order."""
