"""The features the leaves servo on: errors of eq. 4 measured in the latest sensor data.

Each function takes the :class:`~.core.Context` (and the feature's reference) and returns a
:class:`~.leaves.Measurement`, or None when the target is not in view. Errors are reference
minus measurement, in the units of their names.
"""

from __future__ import annotations

import numpy as np

from protocol.task import (
    HANDOVER_HEIGHT_M,
    PLACE_SPOT_FROM_BOARD_M,
    WORKPIECE_LENGTH_M,
    WORKPIECE_RADIUS_M,
)

from .core import Context
from .leaves import Measurement


def blob_seen(ctx: Context) -> bool:
    """The blob of the latest frame is large enough to count."""
    blob = ctx.s.blob()
    return blob is not None and blob.area_px >= ctx.c.min_blob_area_px


def code_near_centre(ctx: Context, text: str) -> bool:
    """The code ``text`` is in the latest frame, its centroid within ``code_centre_frac`` of
    the image's half width from the centre: a search that stops there hands the alignment a
    code well in view (one stopped at the image's edge left it at the first move)."""
    mk, ref_u = ctx.s.marker(text), ctx.s.image_centre_u_px()
    return mk is not None and ref_u is not None and \
        abs(ref_u - mk.centroid_px[0]) <= ctx.c.code_centre_frac * ref_u


def object_centroid(ctx: Context, target_x_m: float) -> Measurement | None:
    """e_x, e_y (px): where the cylinder standing ``target_x_m`` ahead of the base centre
    would show (its centre's height) minus the blob's centroid."""
    c, s = ctx.c, ctx.s
    blob = s.blob()
    if blob is None or blob.area_px < c.min_blob_area_px:
        return None
    ref = s.project(np.array([target_x_m, 0.0, WORKPIECE_LENGTH_M / 2]))
    if ref is None:
        return None
    cx, cy = blob.centroid_px
    return Measurement({"e_x_px": ref[0] - cx, "e_y_px": ref[1] - cy}, s.obj.stamp,
                       (float(ref[0]), float(ref[1])))


END_FACE_SAMPLES = 15
"""The end face's height and position are the medians of this many latest measurements."""
END_FACE_HEIGHT_TOL_M = 0.15
"""A measured end face more than this off the handover height is not the held object's."""


def blob_centring(ctx: Context) -> Measurement | None:
    """e_x (px): the image centre's column minus the blob's centroid (turning on it faces the
    object); None without a blob of ``min_blob_area_px``."""
    s = ctx.s
    blob, ref_u = s.blob(), s.image_centre_u_px()
    if blob is None or blob.area_px < ctx.c.min_blob_area_px or ref_u is None:
        return None
    return Measurement({"e_x_px": ref_u - blob.centroid_px[0]}, s.obj.stamp, (ref_u, None))


def measure_end_face(ctx: Context) -> None:
    """youBot_2, while the held object's end face is beyond the depth minimum: the face's
    lowest point from the blob's lower edge at the face's depth; the face's centre is the
    radius above it. The medians of the last ``END_FACE_SAMPLES`` are remembered: its height,
    and its position in the odometry frame (odometry then follows it as youBot_2 drives on,
    closer than the depth sees). The face's depth is the nearest surface in the lower half of
    the blob's box (the camera looks down on the object: the blob's upper part is its side,
    deeper, and the blob's centroid depth lies behind the face); the blob's depth without a
    depth image."""
    s, mem = ctx.s, ctx.mem
    blob = s.blob()
    if blob is None or blob.depth_m is None or s.info is None:
        return
    x, y, w, h = blob.bbox_px
    face = s.near_depth_m((x + w // 4, y + h // 2, max(1, w // 2), max(1, (h + 1) // 2)))
    depth = face if face is not None and face >= s.info.depth_min_m else blob.depth_m
    p = s.camera_point(x + (w - 1) / 2.0, y + h - 0.5, depth)
    if p is None or abs(float(p[2]) + WORKPIECE_RADIUS_M - HANDOVER_HEIGHT_M) > \
            END_FACE_HEIGHT_TOL_M:
        return
    odom = s.to_odom(p[:2])
    mem.end_face_heights = (mem.end_face_heights + [float(p[2]) + WORKPIECE_RADIUS_M])[
        -END_FACE_SAMPLES:]
    mem.end_face_height_m = float(np.median(mem.end_face_heights))
    if odom is not None:
        mem.end_face_odoms = (mem.end_face_odoms + [odom])[-END_FACE_SAMPLES:]
        mem.end_face_odom = np.median(np.asarray(mem.end_face_odoms), axis=0)


def end_face_height_m(ctx: Context) -> float:
    """The held object's end-face height: measured, or the agreed handover height."""
    h = ctx.mem.end_face_height_m
    return h if h is not None else HANDOVER_HEIGHT_M


def end_face(ctx: Context) -> Measurement | None:
    """youBot_2's approach to the object youBot_1 holds out: e_x, e_y (px) of the end face's
    lower edge against where it shows with the face ``take_end_x_m`` ahead at its height."""
    c, s = ctx.c, ctx.s
    blob = s.blob()
    if blob is None or blob.area_px < c.min_blob_area_px:
        return None
    measure_end_face(ctx)
    h = end_face_height_m(ctx)
    ref = s.project(np.array([c.take_end_x_m, 0.0, h - WORKPIECE_RADIUS_M]))
    if ref is None:
        return None
    x, y, w, hgt = blob.bbox_px
    return Measurement({"e_x_px": ref[0] - (x + (w - 1) / 2.0), "e_y_px": ref[1] - (y + hgt - 0.5)},
                       s.obj.stamp, (float(ref[0]), float(ref[1])))


def end_face_point(ctx: Context) -> np.ndarray | None:
    """The held object's end-face centre in base_link (m) at its measured height: where depth
    measured it (followed by odometry); without a measurement, from its blob's lower edge (a
    disc of the known radius at that height: at the take, where a pixel row is about 1.4 cm
    of distance, the poorer estimate). None with the object out of view."""
    blob = ctx.s.blob()
    if blob is None:
        return None
    h = end_face_height_m(ctx)
    if ctx.mem.end_face_odom is not None:
        xy = ctx.s.to_base(ctx.mem.end_face_odom)
        if xy is not None:
            return np.array([xy[0], xy[1], h])
    hit = ctx.s.blob_foot_at_height(blob, h - WORKPIECE_RADIUS_M)
    return None if hit is None else np.array([hit[0], hit[1], h])


def code_alignment(ctx: Context, text: str, distance_m: float, top_depths: bool
                   ) -> Measurement | None:
    """Eq. 4 on a QR code: e_x (px) of its centroid against the image centre, e_d (m) the
    depth difference of its top corners (TR - TL, the decoder's most precise), e_z (m) its
    depth minus ``distance_m`` (from the top corners' depths with ``top_depths``, else every
    valid corner). Without a depth, a push of ``back_off_speed_mps`` away when the code is
    larger than ``partner_close_area_px`` (closer than the depth range), towards it else.
    The base turns about the code (:func:`~.leaves.orbit`) where its depth is known."""
    c, s = ctx.c, ctx.s
    mk = s.marker(text)
    ref_u = s.image_centre_u_px()
    if mk is None or ref_u is None:
        return None
    left, right = mk.corner_depth_m[0], mk.corner_depth_m[1]
    e_d = None if left is None or right is None else float(right - left)
    corners = mk.corner_depth_m[:2] if top_depths else mk.corner_depth_m
    depths = [d for d in corners if d is not None]
    e_z = float(np.mean(depths)) - distance_m if depths else None
    push = 0.0
    if e_z is None:
        push = -c.back_off_speed_mps if mk.area_px > c.partner_close_area_px else \
            c.back_off_speed_mps
    pose = s.marker_pose(mk)
    return Measurement({"e_x_px": ref_u - mk.centroid_px[0], "e_d_m": e_d, "e_z_m": e_z},
                       s.markers.stamp, (ref_u, None), feedforward=(push, 0.0, 0.0),
                       orbit_x_m=None if pose is None else float(pose[0][0]))


def place_alignment(ctx: Context) -> Measurement | None:
    """:func:`code_alignment` on the place code; with the code out of the latest frame, from
    where it was last seen (``mem.place_code_odom``, followed by odometry) for up to
    ``place_code_kept_s``: e_x (px) where that point shows in the image, e_z (m) its depth
    minus the alignment distance where the sighting had a depth (else the push towards it),
    no e_d (the turn squaring up waits for the code itself). None once it would be out of
    the image."""
    c, s, mem = ctx.c, ctx.s, ctx.mem
    meas = code_alignment(ctx, c.place_marker, c.place_align_distance_m, False)
    if meas is not None or mem.place_code_odom is None or mem.place_code_seen_s is None or \
            ctx.now - mem.place_code_seen_s > c.place_code_kept_s:
        return meas
    xy = s.to_base(mem.place_code_odom[:2])
    ref_u = s.image_centre_u_px()
    if xy is None or ref_u is None or s.info is None:
        return None
    p = np.array([xy[0], xy[1], mem.place_code_odom[2]])
    cam, uv = s.in_camera(p), s.project(p)
    if cam is None or uv is None or not 0.0 <= uv[0] <= s.info.width - 1:
        return None
    e_z = float(cam[2]) - c.place_align_distance_m if mem.place_code_ranged else None
    push = 0.0 if mem.place_code_ranged else c.back_off_speed_mps
    return Measurement({"e_x_px": ref_u - uv[0], "e_d_m": None, "e_z_m": e_z}, ctx.now,
                       (ref_u, None), feedforward=(push, 0.0, 0.0),
                       orbit_x_m=float(xy[0]) if mem.place_code_ranged else None)


def place_spot(ctx: Context) -> np.ndarray | None:
    """The set-down spot in base_link (m): ``PLACE_SPOT_FROM_BOARD_M`` (the task contract) in
    front of the place code, on the floor, from the latest frame's code."""
    mk = ctx.s.marker(ctx.c.place_marker)
    return None if mk is None else ctx.s.spot_before_marker(mk, PLACE_SPOT_FROM_BOARD_M)


def place_approach(ctx: Context) -> Measurement | None:
    """youBot_2's approach to the place (Figure 15, and a lateral law not in the paper): e_z
    (m) the spot's distance ahead minus the arm's reach for a straight-down set-down, e_lat
    (m) its lateral offset, e_d (m) of the code's top corners."""
    c, s = ctx.c, ctx.s
    mk = s.marker(c.place_marker)
    spot = place_spot(ctx)
    if mk is None or spot is None:
        return None
    left, right = mk.corner_depth_m[0], mk.corner_depth_m[1]
    e_d = None if left is None or right is None else float(right - left)
    ref_u = s.image_centre_u_px()
    return Measurement({"e_z_m": float(spot[0]) - c.place_reach_x_m, "e_lat_m": float(spot[1]),
                        "e_d_m": e_d}, s.markers.stamp, (ref_u, None),
                       extra={"e_x_px": None if ref_u is None else ref_u - mk.centroid_px[0]})


__all__ = ["blob_centring", "blob_seen", "code_alignment", "end_face", "end_face_height_m",
           "end_face_point", "measure_end_face", "object_centroid", "place_alignment",
           "place_approach", "place_spot"]
