"""The arm service's one typed config: every pose parameter, speed, force, tolerance and timeout.

Frames: ``base_link`` (on the floor under the chassis centre, x forward, y left, z up). A camera
pose is the optical centre of youbot1's wrist camera in base_link and the pitch of its optical
axis (= the gripper's approach axis) below the horizontal, straight ahead. Joint angles are DH
angles of :mod:`protocol.robot.arm`. Times are sim seconds.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from protocol.robot import (
    CLOSED_GAP_M,
    GRIP_FORCE_MAX_N,
    HELD_MIN_OPENING_M,
    OPEN_GAP_M,
    Q_TUCKED,
    limit_violations,
)
from protocol.task import HANDOVER_HEIGHT_M

Q5 = tuple[float, float, float, float, float]

Q_SEARCH_YOUBOT2_RAD: Q5 = (
    math.radians(120.0), math.radians(6.0), math.radians(-70.0), math.radians(90.0), 0.0)
"""youbot2's search pose: the arm swung 120 deg to the left (back over its left side) and laid
low, the gripper pointing up and out. Its pedestal camera (0.55 m high, 0.31 m behind joint 1)
sees none of it, with 3-5 deg to spare on every joint: the upper arm stays under the image's
lower edge, everything further out is beyond the 29 deg half field of view. (Q_TUCKED puts the
upper arm, at shoulder height in front of the camera, into the bottom rows.) Everything stays
below 0.33 m, under youbot2's QR board (0.59 m up), and 18 mm clear of the chassis."""


class ArmConfig(BaseModel):
    """Settings of one arm service. Defaults were chosen by measurement in the sim (README).

    Loaded by :mod:`services.settings` (``--arm-config FILE``, then one flag per field); the
    attribute docstrings are the flags' help.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    # -- youbot1 camera poses ---------------------------------------------------------------
    search_camera_x_m: float = Field(0.30, ge=0.1, le=0.6)
    """search: optical centre x in base_link (right above the front bumper)."""
    search_camera_height_m: float = Field(0.50, ge=0.3, le=0.7)
    search_camera_pitch_rad: float = Field(math.radians(20.0), ge=0.0, le=math.radians(60.0))
    """search: optical axis below the horizontal (the floor from 0.74 m ahead of the camera to
    the horizon lies above the gripper in the image)."""
    survey_camera_x_m: float = Field(0.30, ge=0.1, le=0.6)
    """survey: optical centre x in base_link ..."""
    survey_camera_height_m: float = Field(0.50, ge=0.3, le=0.7)
    survey_camera_pitch_rad: float = Field(math.radians(-15.0), ge=math.radians(-30.0), le=0.0)
    """survey: optical axis below the horizontal (negative: above): looking 15 deg up from
    0.50 m, youbot2's QR boards (0.59-1.04 m above the floor) are whole in the image from 0.8 m
    (the depth's near limit) on; level, as in the present pose, only from about 1.3 m on."""
    approach_camera_x_m: float = Field(0.26, ge=0.1, le=0.6)
    approach_camera_height_m: float = Field(0.415, ge=0.25, le=0.7)
    approach_camera_pitch_rad: float = Field(math.radians(60.0), ge=math.radians(20.0),
                                             le=math.radians(80.0))
    """approach: looking down at the floor ahead. The centre column sees the floor at x = 0.37
    to 0.79 m (base_link); the cylinder at the grasp point (x = 0.405 m, 0.10 m ahead of the
    bumper) shows whole, its foot 12 deg below the image centre, above the gripper (whose palm
    fills the image from 14 deg below the centre). Joint 4's limit (102.5 deg) bounds the pitch
    for a camera this high: looking further ahead costs the view of the grasp point's foot."""

    # -- joint-space poses -------------------------------------------------------------------
    search_q_youbot2_rad: Q5 = Q_SEARCH_YOUBOT2_RAD
    """youbot2's search pose (DH angles): out of its own camera's view."""
    stow_q_youbot1_rad: Q5 = tuple(float(v) for v in Q_TUCKED)
    """youbot1's travel pose: Q_TUCKED (low in front, above the laser plane)."""
    stow_q_youbot2_rad: Q5 = Q_SEARCH_YOUBOT2_RAD
    """youbot2's travel pose: its search pose (out of its camera's view)."""
    transit_q234_rad: tuple[float, float, float] = (math.pi / 2, 0.0, 0.0)
    """Joints 2-4 of the raised pose a joint-space move passes through when its direct path is
    not clear (the arm straight up: e.g. swinging youbot2's arm round over its chassis)."""

    # -- grasp geometry, relative to the target (the object's centre, base_link) ------------
    grasp_pitch_rad: float = Field(math.pi / 2, ge=0.0, le=math.pi / 2)
    """Approach axis below the horizontal for pre_grasp, grasp and lift: pi/2 = from above."""
    pre_grasp_tcp_above_target_m: float = Field(0.115, ge=0.05, le=0.4)
    """tcp above the target's centre at pre_grasp: for the 0.09 m cylinder (centre 0.045 m up)
    the tcp is 0.16 m up and the fingertips (1 cm beyond it) 6 cm above its top."""
    grasp_tcp_above_target_m: float = Field(0.015, ge=-0.05, le=0.1)
    """tcp above the target's centre at grasp: 0.06 m up for the cylinder, so the palm (4 cm
    above the tcp) clears its top by 1 cm and the pads hold its upper 4 cm."""
    min_tcp_height_m: float = Field(0.03, ge=0.0, le=0.3)
    """No grasp tcp below this height (fingertips 2 cm above the floor)."""
    lift_height_m: float = Field(0.10, ge=0.0, le=0.4)
    """lift: tcp rise, straight up, keeping the pitch."""
    present_tcp_x_m: float = Field(0.45, ge=0.2, le=0.6)
    present_tcp_height_m: float = Field(HANDOVER_HEIGHT_M, ge=0.2, le=0.7)
    present_pitch_rad: float = Field(0.0, ge=-math.radians(30.0), le=math.radians(30.0))
    """present: tcp ahead of the base centre and height (by default the task contract's
    handover height, :mod:`protocol.task`), approach axis pitch (0 = horizontal):
    an object gripped from above then points forward, and youbot1's wrist camera, 5 cm above
    the approach axis, looks level ahead over it from 0.50 m (it reads youbot2's QR board,
    0.59-1.04 m up, from about 1.3 m on). youbot2's pedestal camera is 0.10 m above this
    handover height, so the object's image row tells youbot2 its distance.
    The tcp at (0.40, 0.40) m is beyond joint 2's limit at pitch 0."""

    # -- youbot2: taking the object from youbot1, carrying and placing it ---------------------
    take_standoff_m: float = Field(0.08, ge=0.03, le=0.2)
    """take: the open gripper first stops this far short of its closing point, on the object's
    axis (base +x), then moves straight in."""
    take_clear_m: float = Field(0.10, ge=0.0, le=0.2)
    """take: the joint move from where the arm is ends this much farther back on the axis than
    the pre-take point (a joint move's arc swings the fingers up to 3.5 cm past its end, into
    the held object's end); a straight line goes on from there."""
    take_roll_rad: float = Field(math.pi / 2, ge=-math.pi, le=math.pi)
    """take: tool roll. pi/2 closes the fingers from above and below the horizontal object,
    across youbot1's fingers, which hold it from the sides: the two grippers cannot collide."""
    carry_q_youbot2_rad: Q5 = (
        math.radians(115.0), math.radians(45.0), math.radians(-36.0), math.radians(-99.0), 0.0)
    """youbot2's carry pose: the tool pointing straight down at (0.05, 0.25, 0.20) m in
    base_link, beside the chassis's left side and out of its camera's view, the object hanging
    under the grip. Hanging, gravity has no lever about the line through the two pads; held out
    sideways (pointing 26 deg up, as the search pose with the take's roll did), its torque about
    that line turned the object 18 deg in the grip during the base's turns to the place (the
    physics rig measured it), and it fell over when set down. The place's roll (0)."""
    insertion_step_m: float = Field(0.002, gt=0.0, le=0.02)
    """take: waypoint spacing of the straight insertion ..."""
    insertion_tolerance_rad: float = Field(0.008, gt=0.0, le=0.1)
    """... and how close each counts as reached. The open fingers have 6.5 mm to spare around
    the object; between 1 cm waypoints the joints, each rate-limited on its own, lagged
    apart enough (joint 4 by 0.05 rad) to dip the fingertips 1.6 cm in the sim."""
    place_above_m: float = Field(0.08, ge=0.02, le=0.3)
    """place: the held object's lower end first stops this far above the floor point ..."""
    place_gap_m: float = Field(0.004, ge=0.0, le=0.03)
    """... then goes straight down until its lower end is this far above the floor, and the
    gripper opens (the object stands after a drop this small)."""

    # -- motion ------------------------------------------------------------------------------
    cartesian_step_m: float = Field(0.01, gt=0.0, le=0.05)
    """Spacing of the IK waypoints of straight moves (grasp descent, lift)."""
    cartesian_speed_mps: float = Field(0.10, gt=0.0, le=1.0)
    """Straight moves send a waypoint at most every cartesian_step_m / cartesian_speed_mps."""
    joint_step_rad: float = Field(0.15, gt=0.0, le=1.0)
    """Largest joint change between two waypoints of a joint-space move."""
    max_joint_jump_rad: float = Field(0.35, gt=0.0, le=2.0)
    """A straight move whose IK changes a joint by more than this between two waypoints needs a
    configuration change on the way: refused as unreachable."""
    waypoint_tolerance_rad: float = Field(0.05, gt=0.0, le=0.5)
    """An intermediate waypoint counts as reached when every joint is this close."""
    stream_lookahead_s: float = Field(0.2, ge=0.0, le=1.0)
    """Joint-space moves stream their waypoints: inside a straight stretch of the path (the
    waypoints before and after in line) the next one is sent once the arm is within this much
    travel at full joint speed (QD_MAX_RADPS) of the current one, so the arm keeps moving while
    a command is on its way and a move takes as long in sim time whatever the loop's latency
    (a realtime run that falls behind the wall clock). At the path's corners and at its end
    the waypoint must be reached (``waypoint_tolerance_rad``, ``goal_tolerance_rad``).
    0: every waypoint is reached before the next is sent."""
    goal_tolerance_rad: float = Field(0.01, gt=0.0, le=0.2)
    """The last waypoint counts as reached when every joint is this close ..."""
    settled_speed_radps: float = Field(0.05, gt=0.0, le=1.0)
    """... and every joint moves slower than this."""
    clearance_m: float = Field(0.005, ge=0.0, le=0.05)
    """Least distance a planned arm path keeps from the chassis, the sensors and the floor."""

    # -- gripper -----------------------------------------------------------------------------
    grip_force_n: float = Field(GRIP_FORCE_MAX_N, gt=0.0, le=GRIP_FORCE_MAX_N)
    """Force limit per finger when closing on the object."""
    open_force_n: float = Field(GRIP_FORCE_MAX_N, gt=0.0, le=GRIP_FORCE_MAX_N)
    open_tolerance_m: float = Field(0.001, gt=0.0, le=0.01)
    """The gripper counts as open within this of OPEN_GAP_M."""
    grasp_settle_s: float = Field(0.6, ge=0.0, le=5.0)
    """Time from the close command to the grasp judgement (a full close takes 0.46 s)."""
    grasp_judge_window_s: float = Field(1.0, ge=0.0, le=5.0)
    """After the settle time, how long a grip with something between the pads may go on
    short of both stall flags (a finger moving for a moment) before it is judged missed."""
    grasp_min_opening_m: float = Field(HELD_MIN_OPENING_M, gt=CLOSED_GAP_M, lt=OPEN_GAP_M)
    """Held: both fingers stalled while closing (the gripper reports no force: its drives
    stopped short of the closed stop, at their force limit) and the opening at least this
    (something between the pads, not the fingers on each other; the 0.03 m cylinder holds
    them at 0.030 m, an empty grip closes to 0.020 m). The grasp descent and the take's
    insertion fail as missed when a finger stalls on its open target (pushed off it)."""
    grasp_min_close_m: float = Field(0.0005, ge=0.0, le=0.01)
    """... and, judged after a close command, the opening at least this below what it was
    when the command went out: fingers that did not close did not grip (the object wedged
    across the open pads pushed both from 43.0 to 43.4 mm, both "stalled" on it, and it was
    judged held; a good take closes from 43.0 to 41.5 mm while youBot_1 holds the cylinder
    askew, a grasp to 30 mm)."""
    lost_after_s: float = Field(0.2, ge=0.0, le=5.0)
    """The grip counts as lost when the held test fails for this long."""

    min_goal_interval_s: float = Field(0.1, ge=0.0, le=2.0)
    """At most one new goal is planned per this much sim time (a plan costs up to 0.2 s of
    CPU); goals that come faster wait, and of those waiting only the latest is planned (the
    others are answered "superseded"), so a flood of goals cannot starve the service."""

    # -- timeouts (sim s, from acceptance) ------------------------------------------------------
    search_timeout_s: float = Field(8.0, gt=0.0)
    survey_timeout_s: float = Field(8.0, gt=0.0)
    approach_timeout_s: float = Field(8.0, gt=0.0)
    pre_grasp_timeout_s: float = Field(8.0, gt=0.0)
    grasp_timeout_s: float = Field(12.0, gt=0.0)
    lift_timeout_s: float = Field(6.0, gt=0.0)
    present_timeout_s: float = Field(8.0, gt=0.0)
    release_timeout_s: float = Field(3.0, gt=0.0)
    stow_timeout_s: float = Field(8.0, gt=0.0)
    take_timeout_s: float = Field(15.0, gt=0.0)
    carry_timeout_s: float = Field(10.0, gt=0.0)
    place_timeout_s: float = Field(20.0, gt=0.0)

    status_period_s: float = Field(1.0, gt=0.0)
    """The current goal's status is repeated this often (sim time) besides every change."""

    @field_validator("search_q_youbot2_rad", "stow_q_youbot1_rad", "stow_q_youbot2_rad",
                     "carry_q_youbot2_rad", "transit_q234_rad")
    @classmethod
    def _within_limits(cls, q: tuple[float, ...]) -> tuple[float, ...]:
        full = q if len(q) == 5 else (0.0, *q, 0.0)
        bad = limit_violations(np.asarray(full, dtype=float))
        if bad:
            raise ValueError("; ".join(bad))
        return q

    def timeout_s(self, goal_name: str) -> float:
        """The timeout of a named goal (sim s)."""
        return float(getattr(self, f"{goal_name}_timeout_s"))
