"""The servo controller's one typed config: the gains of its control laws, references,
tolerances, limits and timeouts of its behaviour trees' leaves (sim seconds, SI units).

Loaded like every service's config (:mod:`services.settings`): ``--servo-config FILE`` and one
flag per field; every field is recorded in an eval's results."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

from .pd import PdGains, TwistLimits


class ServoConfig(BaseModel):
    """Every number of the task sequence, with its unit. Gains: output unit per error unit."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    # eq. 5 gains
    gains_x: PdGains = PdGains(kp=0.0025, kd=0.0004, u_max=0.20)
    """e_x (px) -> v_t (m/s): lateral."""
    gains_y: PdGains = PdGains(kp=0.0030, kd=0.0004, u_max=0.25)
    """e_y (px) -> v_l (m/s): longitudinal."""
    gains_d: PdGains = PdGains(kp=2.0, kd=0.2, u_max=0.5)
    """e_d (m) -> v_a (rad/s): wall alignment."""
    gains_d_partner: PdGains = PdGains(kp=2.0, kd=0.2, u_max=0.4)
    """e_d (m, QR corner depths) -> v_a (rad/s)."""
    gains_x_partner: PdGains = PdGains(kp=0.0015, kd=0.0, u_max=0.10)
    """e_x (px, QR centroid) -> v_t (m/s) while aligning with the partner."""
    gains_z_partner: PdGains = PdGains(kp=0.3, kd=0.0, u_max=0.10)
    """distance error (m, QR depth) -> v_l (m/s) while aligning with the partner."""
    gains_face_object: PdGains = PdGains(kp=0.003, kd=0.0, u_max=0.30)
    """e_x (px, the held object's blob) -> omega (rad/s): youBot_2 turning to face it."""
    limits: TwistLimits = TwistLimits()
    input_max_age_s: float = 0.3
    """The watchdog: the base stops while odometry, the perception results or the laser are
    older than this (sim s), and goes on when they are fresh again."""
    orbit_speed_max_mps: float = 0.15
    """A code alignment turns the base about the code: the sideways move that pairs with the
    turn stays within this (m/s), the turn slowed to fit (tasks/leaves.py: orbit)."""

    # references and tolerances
    wall_row_frac: float = 0.30
    """Wall alignment: image row of the two depth points, fraction of the height from the top."""
    wall_col_frac: float = 0.25
    """... their columns: this fraction from the left and from the right edge."""
    wall_near_m: float = 1.3
    """align_wall: with one wall point valid and nearer than this, the other one is taken to
    be closer than the depth minimum (not beyond the maximum): that wall is too near to align
    with, and the robot turns ``wall_turn_away_rad`` on before it tries again."""
    wall_turn_away_rad: float = 1.2
    align_tol_m: float = 0.01
    """|e_d| below which an alignment counts."""
    hold_s: float = 0.5
    """How long an exit condition must hold."""
    search_omega_radps: float = 0.45
    min_blob_area_px: float = 6.0
    lost_s: float = 1.5
    """A target unseen this long is lost: back to the search."""
    far_handover_x_m: float = 1.10
    """approach_far drives until the object is this far ahead of the base centre (m): near
    the bottom of the search pose's view."""
    creep_speed_mps: float = 0.08
    creep_max_m: float = 0.6
    """look_down creeps straight ahead at most this far for the blob to enter the near view."""
    far_tol_px: float = 10.0
    stop_gap_m: float = 0.10
    """The paper's stop: the object 0.1 m ahead of the front bumper."""
    stop_ex_px: float = 5.0
    """... with |e_x| under 5 px, as in the paper."""
    stop_ey_px: float = 5.0
    stop_hold_s: float = 0.3
    laser_search_max_m: float = 3.0
    bump_guard_m: float = 0.4
    """approach_far and look_down's creep stop driving on when the laser sees anything this
    near ahead (m from the laser; the object is farther there)."""
    object_drive_stop_m: float = 1.0
    """search_object, after two turns without the blob: drive at a narrow laser return not
    looked at yet until it is this near (m from the laser), where the search pose sees the
    floor."""
    thin_memory_max_m: float = 5.0
    """youBot_1 remembers the narrow laser returns (thin upright things: the object, perhaps)
    this near (m from the laser), from every scan, for the object search."""
    back_off_m: float = 0.35
    back_off_speed_mps: float = 0.12
    explore_step_m: float = 0.5
    """search_partner: step ahead this far after a full turn without the code."""
    explore_free_m: float = 0.8
    """... only while the laser sees at least this much free space ahead (m)."""
    way_free_min_m: float = 0.45
    """Driving on (to a point, to a waypoint) needs at least this free ahead of the laser (m),
    however near the point: the object held out reaches 0.25 m beyond the laser."""
    partner_marker: str = "youbot2/front"
    partner_distance_m: float = 1.4
    """Distance kept from the partner's QR board while aligning (m, within the depth range)."""
    partner_front_look_m: float = 1.8
    """youBot_1 goes to look for youBot_2's front code from this far in front of it (the codes
    read from about 1.7 m; the alignment then closes to ``partner_distance_m``) ..."""
    partner_back_away_m: float = 0.6
    """... and, facing it there without seeing it (youBot_2's pose, estimated from a code
    seen from afar, is a little off), backs away at most this far until it reads it."""
    partner_ex_tol_px: float = 12.0
    partner_ex_room_tol_px: float = 40.0
    """youBot_1's alignment with youBot_2's code also ends with the code this far off the
    image centre (about 0.2 m off the code's axis at 1.4 m) once the image shows it no longer
    nearing the centre (the sideways move blocked: a chassis stalled against a wall);
    youBot_2 servos on the held end face, not on that axis."""
    partner_close_area_px: float = 12000.0

    # youBot_1 after "view"
    retreat_m: float = 0.30
    """youBot_1 backs off this far (odometry) after saying "left", then stows its arm ..."""
    clear_side_m: float = 1.0
    """... and drives sideways at least this far (youBot_2 watches the place where youBot_1
    stood until it sees it empty): away from the set-down spot if it saw the place code, else
    to its freer side ..."""
    clear_place_m: float = 1.5
    """... and on until it is this far from the spot (youBot_2 needs the room around it)."""
    sweep_radius_m: float = 0.65
    """search_partner: the circle about youBot_1's base centre that the object held out in
    the present pose sweeps when it turns (its far end 0.51 m out, and a margin); a laser
    return inside it: step away from it before turning on ..."""
    sweep_margin_m: float = 0.05
    """... until the circle is this much wider free."""
    heading_gain_per_s: float = 1.5
    """Turning towards a bearing (home, the laser's thin return, youBot_1's place): yaw rate
    (rad/s) per rad of bearing, within ``search_omega_radps``."""
    travel_speed_mps: float = 0.25
    """Driving to a point (odometry): the speed ahead (at most the distance left per second, not
    under ``back_off_speed_mps``) ..."""
    plan_clearance_m: float = 0.5
    """... on a path planned on the laser's occupancy grid (youBot_1), keeping its base centre
    this far from what the laser has shown (the base's half diagonal 0.35 m and a margin; the
    held object's sweep when turning is the sweep guard's) ..."""
    replan_s: float = 0.5
    """... planned anew this often (sim s) ..."""
    point_tol_m: float = 0.15
    """... within this of it, it is there ..."""
    heading_tol_rad: float = 0.2
    """... it turns towards it until it heads there within this, before driving; and turning
    to a heading ends within this."""
    explore_steps: int = 8
    """A search that did not see its target in a full turn moves to a new vantage point (and
    turns again) at most this often."""
    lost_retries: int = 20
    """A target lost while servoing on it (unseen for ``lost_s``): the search again, at most
    this often."""
    partner_look_m: float = 2.2
    """A partner search that saw nothing in a full turn goes to look at the nearest
    partner-sized thing the laser shows from this far: youBot_2's codes read from about 1.7
    m (nearer, the camera, level at 0.45 m in the present pose, sees under them) to the
    depth's 3.5 m."""
    code_centre_frac: float = 0.5
    """youBot_2's search for the place code turns on until the code's centroid is within this
    share of the image's half width from the centre."""
    partner_glance_s: float = 2.0
    """search_partner: at a partner-sized thing it faces from afar, youBot_1 waits this long
    (sim s; 30 frames) for one of youBot_2's codes, then goes on to the next such thing (a box)
    instead of turning there; it turns once none is left."""
    partner_clear_m: float = 1.1
    """youBot_1 driving round youBot_2 with the object held out keeps its base centre this
    far from youBot_2's pedestal (youBot_2's half diagonal 0.35 m, the held object's sweep
    0.65 m, a margin)."""

    # youBot_2: the take
    face_tol_px: float = 8.0
    """youBot_2, after "view", turns until it sees the object youBot_1 holds out (youBot_1 may
    stand at any of its codes) and on until its blob is within this of the image centre."""
    take_end_x_m: float = 0.48
    """youBot_2 stops with the object's end face this far ahead of its base centre (m): the
    middle of the arm's reach for the take at the handover height (the end face from 0.445 to
    0.525 m), since a pixel of e_y is about 1.4 cm there ..."""
    take_tol_px: float = 2.0
    """... once |e_x| and |e_y| stay under this."""
    take_retries: int = 2
    """A missed take (a finger touched, or no grip) is retried this often: open, back off by
    ``take_back_off_m``, approach again. youBot_1 keeps holding meanwhile."""
    take_back_off_m: float = 0.15
    grasped_settle_s: float = 1.0
    """youBot_2 says "grasped" once both its fingers stalled on the object (the gripper's
    effort limit reached: it holds) for this long, without a break longer than
    ``grasped_break_s``."""
    grasped_break_s: float = 0.2
    """A stall flag off for at most this long (a finger jostled for a moment, both robots
    gripping the object) does not restart the count to "grasped"."""
    back_off2_m: float = 0.35
    """youBot_2 backs off this far with the object after "left"."""
    partner_base_behind_end_m: float = 0.51
    """The handover convention: youBot_1's base centre is this far behind the end face it
    holds out (its present pose: tcp 0.45 m ahead, the object's free end 0.06 m beyond)."""
    keep_clear_m: float = 1.3
    """After "left" youBot_2 does not drive closer than this to where youBot_1 stood after
    its retreat: half a chassis each, the carried object's reach (0.55 m) and a margin. (It
    cannot see youBot_1 there: no laser, and the depth is blind below 0.8 m; a bump in a
    measured run knocked the cylinder out of its gripper.)"""
    keep_clear_rear_m: float = 0.9
    """... or than this with the point behind it: its rear half-length (0.29 m), youBot_1's
    half-diagonal (0.35 m) and a margin; the object is carried in front."""

    partner_box_half_m: float = 0.45
    """youBot_2 checks youBot_1's remembered place in its depth image, a box this far each
    way about it (half a chassis diagonal, 0.35 m, and the estimate's error) ..."""
    partner_box_heights_m: tuple[float, ...] = (0.05, 0.15, 0.30, 0.45)
    """... sampled at these heights (the chassis, 0.1 m high, and the stowed arm above it);"""
    partner_occupied_margin_m: float = 0.05
    """a sample with a surface less than this behind it (or in front) is occupied;"""
    partner_in_frame_frac: float = 0.9
    """the box must lie this much within the image's columns (beyond the depth minimum) ..."""
    partner_min_samples: int = 20
    """the box counts as seen empty with at least this many samples seen through ..."""
    partner_box_beyond_m: float = 0.1
    """... of those at most this much deeper (along the camera's axis) than the place's
    centre: youBot_1 standing there (within 0.1 m) shows its near side at least 0.19 m (its
    half-width) before its centre, so a surface found only farther (a wall behind the place)
    is not youBot_1 ..."""
    partner_gone_frames: int = 3
    """... in this many frames in a row: then youBot_2 no longer keeps clear of it."""

    glance_after_s: float = 2.0
    """Held back by the keep-clear rule this long, youBot_2 turns to look at youBot_1's place
    (so that the depth check can see it) ..."""
    glance_timeout_s: float = 8.0
    """... for at most this long (or until it sees the place empty or occupied) ..."""
    glance_pause_s: float = 10.0
    """... and not again for this long after a glance that did not free the place."""

    # youBot_2: the place
    place_marker: str = "place"
    place_align_distance_m: float = 1.6
    """Distance kept from the place board while aligning (m, QR depth)."""
    place_code_kept_s: float = 3.0
    """A place code out of the latest frame is aligned with where it was last seen (followed
    by odometry) for this long (sim s) before it counts as unseen: far away, beyond the depth
    range, it decodes in some frames only."""
    place_reach_x_m: float = 0.45
    """approach_place ends with the set-down spot this far ahead of the base centre (m): where
    the arm sets an object down pointing straight down."""
    place_depth_tol_m: float = 0.01
    gains_lat_place: PdGains = PdGains(kp=0.8, kd=0.0, u_max=0.06)
    """approach_place: the spot's lateral offset e_lat (m) -> v_t (m/s) ..."""
    place_lateral_tol_m: float = 0.02
    """... until it is under this (the arm sets down straight ahead of its shoulder)."""
    explore_free_depth_m: float = 1.2
    """search_place steps ahead after a full turn when the lowest image rows show the floor
    at least this far (nothing closer ahead)."""

    # timeouts (sim s)
    arm_timeout_s: float = 20.0
    arm_goal_resend_s: float = 3.0
    """An arm goal whose status has not been heard for this long (the arm repeats its latest
    goal's status every second) is sent again, with the same id: a restarted arm service never
    got it, and the arm answers a repeat of a goal it knows with that goal's status."""
    align_wall_timeout_s: float = 25.0
    survey_timeout_s: float = 40.0
    """survey: youBot_1 looks round once for youBot_2's codes before the object search (and at
    the nearest partner-sized thing from afar when the turn showed none); at this timeout it
    goes on with what it saw."""
    search_timeout_s: float = 150.0
    """search_object: two turns, then looks from new vantage points (``explore_steps`` at
    most); a full turn takes 14 s at ``search_omega_radps``."""
    search_partner_timeout_s: float = 120.0
    approach_timeout_s: float = 45.0
    grasp_timeout_s: float = 40.0
    back_off_timeout_s: float = 10.0
    align_partner_timeout_s: float = 40.0
    wait_grasped_timeout_s: float = 150.0
    """youBot_1 waits this long for "grasped"; then it fails holding the object (never opens)."""
    release_timeout_s: float = 10.0
    retreat_timeout_s: float = 10.0
    approach_object_timeout_s: float = 60.0
    face_object_timeout_s: float = 30.0
    take_timeout_s: float = 40.0
    wait_left_timeout_s: float = 60.0
    """youBot_2 waits this long for "left"; then it fails holding the object, not moving."""
    search_place_timeout_s: float = 120.0
    align_place_timeout_s: float = 40.0
    approach_place_timeout_s: float = 40.0
    place_timeout_s: float = 40.0
    clear_place_timeout_s: float = 30.0
