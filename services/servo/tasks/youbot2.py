"""youBot_2's task as a behaviour tree: wait for "view", approach the object youBot_1 holds out,
take it, say "grasped", wait for "left", back away, find the place code, align with it,
approach the spot, set the object down and leave.

:func:`build` returns the tree.
"""

from __future__ import annotations

import math

import numpy as np
import py_trees
from py_trees.common import Status

from ..laws import Feature, ServoTask
from . import features as f
from .core import Context, Leaf, Phase, Recover, guarded
from .guards import KeepClear
from .leaves import (
    ArmGoal,
    ArmPoseIs,
    Do,
    DriveByOdometry,
    HeldFor,
    Holding,
    SayWord,
    Search,
    Servo,
    WaitForWord,
)

Seq = py_trees.composites.Sequence
Sel = py_trees.composites.Selector


def note_partner(ctx: Context) -> None:
    """At the take: where youBot_1's base will stand after its retreat (odometry frame). By
    the handover convention its base centre is ``partner_base_behind_end_m`` behind the end
    face it holds out, and it backs off ``retreat_m`` along the same line."""
    end = ctx.mem.take_target_m
    if end is None:
        return
    ahead = float(end[0]) + ctx.c.partner_base_behind_end_m + ctx.c.retreat_m
    ctx.mem.partner_xy_odom = ctx.s.to_odom(np.array([ahead, float(end[1])]))


def observe(ctx: Context) -> None:
    """What youBot_2 remembers of this tick's frame: the place code's centre (odometry
    frame) whenever a new frame shows it, at the code's measured depth or, beyond the depth
    range, on its ray at the range's end (where it is at the least)."""
    s, mem = ctx.s, ctx.mem
    mk = s.marker(ctx.c.place_marker)
    if mk is None or s.info is None or s.markers.stamp == mem.place_code_seen_s:
        return
    depth = s.marker_depth_m(mk)
    p = s.camera_point(*mk.centroid_px, s.info.depth_max_m if depth is None else depth)
    xy = None if p is None else s.to_odom(p)
    if xy is None:
        return
    mem.place_code_odom = np.array([xy[0], xy[1], p[2]])
    mem.place_code_ranged = depth is not None
    mem.place_code_seen_s = s.markers.stamp


def towards_place_code(ctx: Context) -> float:
    """The search's turn direction (+1 CCW): the short way to where the place code was last
    seen, CCW without a sighting."""
    code = ctx.mem.place_code_odom
    bearing = None if code is None else ctx.s.bearing_to(code[:2])
    return 1.0 if bearing is None else math.copysign(1.0, bearing)


def fingers_pressing(ctx: Context) -> bool:
    """Both fingers stalled closing (the gripper reports no force): on the object, since the
    take's grasp judgement (the arm's) found it between the pads."""
    j = ctx.s.joints
    return j is not None and all(j.finger_stalled)


class StepForFloor(Leaf):
    """youBot_2's move to a new vantage point: ``explore_step_m`` ahead (odometry) while the
    depth image's lowest rows show free floor at least ``explore_free_depth_m`` ahead; blocked
    at once, a quarter turn instead."""

    def __init__(self, name: str, ctx: Context) -> None:
        super().__init__(name, ctx)
        self._start: np.ndarray | None = None
        self._yaw0: float | None = None

    def initialise(self) -> None:
        pose = self.ctx.s.pose_xy_yaw()
        self._start = None if pose is None else np.array(pose[:2])
        self._yaw0 = None

    def update(self) -> Status:
        ctx, c, s = self.ctx, self.ctx.c, self.ctx.s
        pose = s.pose_xy_yaw()
        if pose is None or self._start is None:
            return Status.SUCCESS
        if self._yaw0 is not None:  # blocked: turning a quarter
            if abs(math.remainder(pose[2] - self._yaw0, 2 * math.pi)) >= math.pi / 2:
                return Status.SUCCESS
            ctx.drive(0.0, 0.0, c.search_omega_radps)
            return Status.RUNNING
        moved = float(np.hypot(pose[0] - self._start[0], pose[1] - self._start[1]))
        free = s.floor_ahead_m is not None and s.floor_ahead_m >= c.explore_free_depth_m
        if moved >= c.explore_step_m:
            return Status.SUCCESS
        if not free:
            if moved > 0.05:
                return Status.SUCCESS
            self._yaw0 = pose[2]
            self.feedback_message = "no free floor ahead: a quarter turn"
            ctx.drive(0.0, 0.0, c.search_omega_radps)
            return Status.RUNNING
        self.feedback_message = f"{moved:.2f} m ahead"
        ctx.drive(c.back_off_speed_mps, 0.0, 0.0)
        return Status.RUNNING


def build(ctx: Context) -> py_trees.behaviour.Behaviour:
    """youBot_2's tree."""
    c = ctx.c
    take_approach = ServoTask(Feature("e_x_px", "v_t", c.gains_x),
                              Feature("e_y_px", "v_l", c.gains_y))
    align = ServoTask(Feature("e_x_px", "v_t", c.gains_x_partner),
                      Feature("e_d_m", "omega", c.gains_d_partner),
                      Feature("e_z_m", "v_l", c.gains_z_partner))
    place = ServoTask(Feature("e_z_m", "v_l", c.gains_z_partner),
                      Feature("e_lat_m", "v_t", c.gains_lat_place),
                      Feature("e_d_m", "omega", c.gains_d_partner))

    def fix_take_target(x: Context) -> None:
        x.mem.take_target_m = f.end_face_point(x)
        note_partner(x)

    take = Recover("take it", Seq("approach and take", memory=True, children=[
        Phase("approach_object", Servo(
            "servo to the take point", ctx, take_approach, f.end_face,
            {"e_x_px": c.take_tol_px, "e_y_px": c.take_tol_px}, c.stop_hold_s, math.inf),
            ctx, c.approach_object_timeout_s),
        Phase("take", Seq("take", memory=True, children=[
            Do("fix the end face", ctx, fix_take_target),
            ArmGoal("grip the end face", ctx, "take", lambda x: x.mem.take_target_m,
                    "the held object is not in view for the take", kind="missed"),
            HeldFor("fingers held on it", ctx, fingers_pressing, c.grasped_settle_s,
                    c.grasped_break_s)]),
            ctx, c.take_timeout_s)]),
        ctx, on={"missed"}, attempts=c.take_retries,
        reason="a missed take: open, back off, approach again",
        recovery=Phase("take", Seq("open and back off", memory=True, children=[
            ArmGoal("open out of the way", ctx, "search"),
            DriveByOdometry("back off", ctx, c.take_back_off_m, (-c.back_off_speed_mps, 0.0))]),
            ctx, c.take_timeout_s),
        too_many=lambda n, why: f"arm goal take failed {n} times: {why}")

    place_code = lambda x: f.code_near_centre(x, c.place_marker)  # noqa: E731
    find_place = Recover("look from elsewhere", Search("turn for the place code", ctx,
                                                       place_code,
                                                       direction=towards_place_code),
                         ctx, on={"unseen"}, attempts=c.explore_steps,
                         reason="the place code not in view from here",
                         recovery=StepForFloor("step to free floor", ctx))
    to_place = Recover("find the place again", Seq("find and approach the place", memory=True,
                                                   children=[
        Phase("search_place", find_place, ctx, c.search_place_timeout_s),
        Phase("align_place", Servo(
            "align with the place code", ctx, align, f.place_alignment,
            {"e_d_m": c.align_tol_m, "e_x_px": c.partner_ex_tol_px}, c.hold_s, c.lost_s),
            ctx, c.align_place_timeout_s),
        Phase("approach_place", Servo(
            "servo to the arm's reach of the spot", ctx, place, f.place_approach,
            {"e_z_m": c.place_depth_tol_m, "e_lat_m": c.place_lateral_tol_m}, c.hold_s,
            c.lost_s), ctx, c.approach_place_timeout_s)]),
        ctx, on={"lost"}, attempts=c.lost_retries, reason="lost the place code: search again")

    after_left = KeepClear("keep clear of youbot1", Seq("carry and place", memory=True,
                                                        children=[
        guarded("holding the object", Holding("still holding", ctx),
                Phase("back_away", DriveByOdometry(
                    "back away", ctx, c.back_off2_m, (-c.back_off_speed_mps, 0.0)), ctx,
                    c.back_off_timeout_s),
                Phase("carry", ArmGoal("arm to carry pose", ctx, "carry"), ctx,
                      c.arm_timeout_s),
                to_place),
        Phase("place", Seq("set it down", memory=True, children=[
            Do("fix the spot", ctx, lambda x: setattr(x.mem, "place_spot_m", f.place_spot(x))),
            ArmGoal("set down", ctx, "place", lambda x: x.mem.place_spot_m,
                    "the place code's depth is not known for the place")]),
            ctx, c.place_timeout_s),
        Phase("leave", DriveByOdometry("back off", ctx, c.retreat_m,
                                       (-c.back_off_speed_mps, 0.0)), ctx, c.retreat_timeout_s),
        Phase("stow", ArmGoal("arm to stow pose", ctx, "stow"), ctx, c.arm_timeout_s)]),
        ctx)

    rejoin = Phase("rejoin", Sel("the arm out of the way", memory=True, children=[
        ArmPoseIs("sent to its search pose", ctx, "search"),
        Seq("open, back off, arm out of the way", memory=True, children=[
            ArmGoal("open where it is", ctx, "release"),
            DriveByOdometry("back off", ctx, c.take_back_off_m, (-c.back_off_speed_mps, 0.0)),
            ArmGoal("arm to search pose", ctx, "search")])]), ctx, c.take_timeout_s)

    face = ServoTask(Feature("e_x_px", "omega", c.gains_face_object))
    face_object = Phase("face_object", Seq("face the held object", memory=True, children=[
        Search("turn for the held object", ctx, f.blob_seen),
        Servo("turn to centre it", ctx, face, f.blob_centring, {"e_x_px": c.face_tol_px},
              c.stop_hold_s, c.lost_s)]), ctx, c.face_object_timeout_s)

    return Seq("youbot2", memory=True, children=[
        Phase("init", ArmGoal("arm to search pose", ctx, "search"), ctx, c.arm_timeout_s),
        Phase("wait_view", WaitForWord("wait for view", ctx, "view"), ctx, None),
        rejoin,
        face_object,
        take,
        SayWord("say grasped", ctx, "grasped"),
        guarded("holding it, youbot1 too", Holding("still holding", ctx),
                Phase("wait_left", WaitForWord("wait for left", ctx, "left"), ctx,
                      c.wait_left_timeout_s)),
        after_left,
    ])


__all__ = ["StepForFloor", "build", "fingers_pressing", "note_partner", "observe",
           "towards_place_code"]
