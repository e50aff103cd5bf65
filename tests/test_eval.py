"""The evaluator: seed parsing, milestone judging from truth, the summary, the flags, and the
integration run."""

from __future__ import annotations

import argparse
import json
import math
import re
from dataclasses import asdict

import pytest

from handover.processes import HEADLESS_TABLE, PROCESS_TABLE
from protocol import messages as m
from protocol.robot import CLOSED_GAP_M, FINGER_TRAVEL_M, OPEN_GAP_M, urdf_xml
from sim_server.evaluate import (
    FINGER_LINKS,
    MILESTONES,
    OPENED_GAP_M,
    PLACED_HOLD_S,
    Episode,
    Judge,
    add_arguments,
    base_offset,
    child_args,
    evaluate,
    finger_gap_m,
    held_by,
    is_finger_contact,
    opened,
    parse_seeds,
    report,
    run,
    summary,
    tilt_deg,
)

SPOT = (1.4, 0.0)
HOLD = (0.005, 0.005)
"""Finger positions (travel from closed) of a grip on the 30 mm cylinder: a 30 mm gap."""
OPEN = (FINGER_TRAVEL_M, FINGER_TRAVEL_M)
"""Fully open: a 43 mm gap."""


def truth(stamp: float, z: float, contacts: list[str], episode: int = 1, *,
          xy: tuple[float, float] = (0.0, 0.0), tilt: float = 0.0,
          fingers1: tuple[float, float] = HOLD,
          base2: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> m.TruthWorld:
    """A truth with the cylinder's centre at (xy, z), its axis ``tilt`` deg from vertical,
    youbot1's fingers at ``fingers1`` (youbot2's at ``HOLD``), youbot2's base at ``base2``
    (x, y, yaw; youbot1's at the origin)."""
    def robot(fingers, base) -> m.RobotTruth:
        return m.RobotTruth(base=m.Pose2D(x_m=base[0], y_m=base[1], yaw_rad=base[2]),
                            arm_q_rad=(0.0,) * 5, finger_position_m=fingers)

    half = math.radians(tilt) / 2
    return m.TruthWorld(stamp=stamp, tick=int(stamp * 30), episode=episode,
                        robots={"youbot1": robot(fingers1, (0.0, 0.0, 0.0)),
                                "youbot2": robot(HOLD, base2)},
                        workpiece=m.BodyPose(position_m=(*xy, z),
                                             orientation_xyzw=(math.sin(half), 0, 0,
                                                               math.cos(half))),
                        workpiece_contacts=contacts, place_spot_m=SPOT)


FINGERS = [f"youbot1/{link}" for link in FINGER_LINKS]
FINGERS2 = [f"youbot2/{link}" for link in FINGER_LINKS]


def test_seed_ranges():
    assert parse_seeds("1-3") == [1, 2, 3]
    assert parse_seeds("5") == [5]
    assert parse_seeds("1-2,7") == [1, 2, 7]
    for bad in ("3-1", "a", "1-", ""):
        with pytest.raises(ValueError):
            parse_seeds(bad)


def test_finger_links_are_the_urdfs():
    for robot in ("youbot1", "youbot2"):
        links = set(re.findall(r'<link name="([^"]+)"', urdf_xml(robot)))
        assert set(FINGER_LINKS) <= links


def test_workpiece_size_is_the_worlds():
    from sim_server import evaluate, world

    assert (evaluate.CYLINDER_RADIUS_M, evaluate.CYLINDER_HEIGHT_M) == (
        world.CYLINDER_RADIUS_M, world.CYLINDER_HEIGHT_M)
    assert evaluate.STANDING_MAX_DEG == pytest.approx(18.43, abs=0.01)


def test_held_by_needs_lifted_and_only_that_robots_fingers():
    assert held_by(truth(1.0, 0.10, FINGERS), "youbot1")
    assert not held_by(truth(1.0, 0.045, FINGERS), "youbot1")  # still on the floor
    assert not held_by(truth(1.0, 0.10, [*FINGERS, "wall"]), "youbot1")
    assert not held_by(truth(1.0, 0.10, ["youbot1/arm_link_5"]), "youbot1")
    assert not held_by(truth(1.0, 0.10, []), "youbot1")  # flying? not held
    assert not held_by(truth(1.0, 0.10, FINGERS), "youbot2")


PLACE_XY = (1.38, 0.03)
"""A set-down 0.036 m from the spot."""
UP, DOWN = ("youbot1", "youbot2"), ("youbot2", "youbot1")


def word(w: str, said_s: float, *, stamp: float | None = None, seq: int = 1,
         kind: str = "word") -> m.LinkWord:
    return m.LinkWord(stamp=said_s if stamp is None else stamp, kind=kind, seq=seq, word=w,
                      said_s=said_s)


def agent(stamp: float, robot: str, phase: str, failure: str | None = None) -> m.AgentState:
    return m.AgentState(stamp=stamp, robot=robot, phase=phase, phase_since=stamp,
                        failure=failure)


def handover(*, place_xy=PLACE_XY, place_tilt: float = 0.0) -> list[tuple]:
    """A whole successful episode as the evaluator sees it, in arrival order: events
    ("truth", TruthWorld), ("word", LinkWord, (sender, receiver)), ("agent", AgentState).
    It keeps every rule: each word arrives after what it claims (youbot1 holding it, youbot2
    gripping it, youbot1's fingers open), youbot1 opens only after "grasped" arrived, youbot2's
    base stands still (but for jitter) from its grasp until "left" arrived, and only finger
    pads touch the cylinder until the set-down."""
    hold = dict(xy=(0.5, 0.0))
    away = dict(xy=place_xy, tilt=place_tilt, base2=(0.6, 0.05, 0.1))  # after "left"
    return [
        ("agent", agent(0.0, "youbot1", "init")),
        ("truth", truth(1.0, 0.045, ["floor"])),
        ("truth", truth(39.0, 0.05, [*FINGERS, "floor"])),  # closing on it, before the lift
        ("truth", truth(40.0, 0.07, FINGERS)),  # grasped_by_youbot1
        ("truth", truth(55.0, 0.30, FINGERS, **hold)),
        ("word", word("view", 55.0), UP),
        ("truth", truth(56.0, 0.30, FINGERS, **hold)),
        ("word", word("view", 55.0, stamp=56.0), UP),  # a resend: not a new word
        ("word", word("view", 55.0, stamp=56.1, kind="ack"), DOWN),  # the ack: ignored
        ("truth", truth(69.0, 0.30, [*FINGERS, FINGERS2[0]], **hold)),  # one finger: not yet
        ("truth", truth(70.0, 0.30, [*FINGERS, *FINGERS2], **hold)),  # grasped_by_youbot2
        ("truth", truth(71.0, 0.30, [*FINGERS, *FINGERS2], **hold,
                        base2=(0.002, -0.001, math.radians(0.2)))),  # jitter: still
        ("word", word("grasped", 71.0), DOWN),
        ("truth", truth(72.0, 0.30, FINGERS2, **hold, fingers1=OPEN)),  # youbot1 opened
        ("word", word("left", 72.0), UP),
        ("word", word("grasped", 71.0, stamp=72.0, kind="ack"), UP),
        ("word", word("view", 73.0, seq=3), UP),  # said again later: only the first counts
        ("truth", truth(79.0, 0.10, FINGERS2, **away)),  # youbot1 closed its fingers again
        ("agent", agent(79.0, "youbot2", "place")),
        ("truth", truth(80.0, 0.045, [*FINGERS2, "floor"], **away)),
        ("truth", truth(80.5, 0.045, [FINGERS2[1], "floor"], **away)),
        ("truth", truth(81.0, 0.045, ["floor", "place_mark"], **away)),
        ("truth", truth(81.5, 0.045, ["floor"], **away)),
        ("truth", truth(82.0, 0.045, ["floor"], **away)),
        ("truth", truth(83.0, 0.045, ["floor"], **away)),
    ]


def play(events: list[tuple], *, max_sim_time_s: float = 300.0, episode: int = 1) -> Judge:
    j = Judge(seed=3, episode=episode, max_sim_time_s=max_sim_time_s)
    for kind, msg, *link in events:
        if kind == "truth":
            j.on_truth(msg)
        elif kind == "word":
            j.on_word(msg, episode, sender=link[0][0], receiver=link[0][1])
        else:
            j.on_agent(msg, episode)
    return j


def replace(events: list[tuple], stamp: float, *new: tuple) -> list[tuple]:
    """``events`` with the truth at ``stamp`` replaced by ``new``."""
    i = next(i for i, e in enumerate(events) if e[0] == "truth" and e[1].stamp == stamp)
    return [*events[:i], *new, *events[i + 1:]]


def test_tilt_from_quaternion():
    assert tilt_deg((0, 0, 0, 1)) == pytest.approx(0.0)
    assert tilt_deg((0, 0, math.sin(0.6), math.cos(0.6))) == pytest.approx(0.0, abs=1e-6)  # yaw
    assert tilt_deg(truth(0, 0, [], tilt=30).workpiece.orientation_xyzw) == pytest.approx(30)
    assert tilt_deg((0, 2 * math.sin(math.pi / 4), 0, 2 * math.cos(math.pi / 4))) == \
        pytest.approx(90)  # not normalised
    # Upside down is upright: youBot_2 sets the cylinder down on the end that was its top.
    assert tilt_deg((1, 0, 0, 0)) == pytest.approx(0.0)
    assert tilt_deg((math.sin(math.radians(85)), 0, 0, math.cos(math.radians(85)))) == \
        pytest.approx(10.0)


def test_judge_whole_handover_succeeds():
    j = play(handover())
    r = j.result
    assert j.done and r.success and r.failure is None, r.failure
    assert r.milestones == {"grasped_by_youbot1": 40.0, "view_sent": 55.0,
                            "grasped_by_youbot2": 70.0, "grasped_sent": 71.0,
                            "left_sent": 72.0, "placed": 81.0}
    assert list(r.milestones) == list(MILESTONES)
    # Resends, acks and the later "view" did not count as words.
    assert r.words == [("view", 55.0), ("grasped", 71.0), ("left", 72.0)]
    # The outcome comes PLACED_HOLD_S after the placing began; the truth after it is ignored.
    assert r.sim_time_s == 81.0 + PLACED_HOLD_S
    assert r.final_distance_m == pytest.approx(math.hypot(0.02, 0.03))
    assert r.final_tilt_deg == pytest.approx(0.0, abs=1e-9)
    assert j.phase == {"youbot1": "init", "youbot2": "place"}
    json.dumps(asdict(r))  # what --json writes


def test_placed_needs_a_full_second_of_rest():
    events = handover()
    # youbot2's finger brushes it again at 81.5: the second starts anew at 82.0.
    events = replace(events, 81.5, ("truth", truth(81.5, 0.045, [FINGERS2[0], "floor"],
                                                   xy=PLACE_XY)))
    j = play(events[:-1])
    assert not j.done and j.result.milestones["placed"] is None
    j.on_truth(events[-1][1])
    assert j.done and j.result.success and j.result.milestones["placed"] == 82.0
    assert j.result.sim_time_s == 83.0


def test_fails_when_the_object_touches_the_floor_while_youbot1_holds_it():
    events = replace(handover(), 55.0, ("truth", truth(55.0, 0.045, [*FINGERS, "floor"])))
    j = play(events)
    assert j.done and not j.result.success
    assert j.result.failure.startswith("object touched floor at 55.00 s"), j.result.failure
    assert j.result.sim_time_s == 55.0


def test_fails_when_the_object_touches_a_wall_or_the_place_stand_in_the_handover():
    for what in ("wall", "place_stand", "body12"):
        events = replace(handover(), 71.0, ("truth", truth(71.0, 0.3, [*FINGERS2, what])))
        j = play(events)
        assert j.done and not j.result.success
        assert j.result.failure.startswith(f"object touched {what} at 71.00 s"), j.result.failure
    # Nor may robot links other than the finger pads: youbot2's palm (its tcp link).
    events = replace(handover(), 71.0, ("truth", truth(71.0, 0.3, [
        *FINGERS, *FINGERS2, "youbot2/tcp"])))
    assert play(events).result.failure.startswith("object touched youbot2/tcp at 71.00 s")


def test_fails_when_the_object_is_dropped():
    # youbot2 has it (grasped_by_youbot2 at 70), then it falls before the set-down.
    events = replace(handover(), 79.0, ("truth", truth(78.0, 0.2, [FINGERS2[0]])),
                     ("truth", truth(79.0, 0.045, ["floor"], xy=PLACE_XY)))
    j = play(events)
    assert j.done and not j.result.success
    assert j.result.failure.startswith("object dropped at 79.00 s"), j.result.failure
    # What it touched, who held it last, and the phases, as known then.
    assert j.result.failure.endswith(
        "(touching floor; last gripped by youbot2 at 72.00 s; youbot1 in init)")
    # youbot1 drops it before youbot2 ever held it.
    events = replace(handover(), 56.0, ("truth", truth(56.0, 0.045, ["floor"])))
    assert play(events).result.failure.startswith("object dropped at 56.00 s")


def test_fails_when_placed_too_far_or_tilted_or_lying():
    j = play(handover(place_xy=(1.2, 0.1)))
    assert j.done and not j.result.success
    assert "0.224 m from the place spot (limit 0.10 m)" in j.result.failure, j.result.failure
    assert j.result.milestones["placed"] == 81.0
    assert j.result.final_distance_m == pytest.approx(math.hypot(0.2, 0.1))

    j = play(handover(place_tilt=14.0))
    assert j.done and not j.result.success
    assert "tilted 14.0 deg from vertical (limit 10 deg)" in j.result.failure, j.result.failure
    assert j.result.final_tilt_deg == pytest.approx(14.0)

    j = play(handover(place_tilt=9.0))
    assert j.result.success, j.result.failure

    j = play(handover(place_tilt=90.0))  # knocked over on release: lying on its side
    assert j.done and not j.result.success and j.result.milestones["placed"] is None
    assert j.result.failure.startswith("object fell over after the set-down at 80.00 s")
    assert j.result.final_tilt_deg is None and j.result.final_distance_m is None


def test_fails_when_words_are_out_of_order_or_on_the_wrong_link():
    # "grasped" before "view".
    events = [e for e in handover() if not (e[0] == "word" and e[1].word == "view")]
    events.insert(5, ("word", word("grasped", 55.0), DOWN))
    j = play(events)
    assert j.done and not j.result.success
    assert j.result.failure.startswith("words out of order: grasped (expected view -> grasped "
                                       "-> left)"), j.result.failure
    # "left" before "grasped".
    events = handover()
    i = next(i for i, e in enumerate(events) if e[0] == "word" and e[1].word == "grasped")
    events.insert(i, ("word", word("left", 70.5), UP))
    j = play(events)
    assert "words out of order: view -> left" in j.result.failure, j.result.failure
    assert j.result.words == [("view", 55.0), ("left", 70.5)]
    # "view" from youbot2.
    events = [(k, msg, DOWN) if k == "word" and msg.word == "view" and msg.kind == "word"
              else (k, msg, *rest) for k, msg, *rest in handover()]
    j = play(events)
    assert j.result.failure == "'view' said by youbot2 to youbot1 at 55.00 s (it goes " \
        "youbot1 -> youbot2)"


def test_fails_when_view_is_said_while_youbot1_does_not_hold_it():
    j = Judge(seed=4, episode=2, max_sim_time_s=100.0)
    j.on_truth(truth(9.9, 0.045, ["floor"], episode=2))
    j.on_word(word("view", 10.0), episode=2, sender="youbot1", receiver="youbot2")
    # Judged as it arrives, at the newest truth (9.9 s), not at a truth of its said_s.
    assert j.done and not j.result.success
    assert j.result.failure == ("view_sent: 'view' arrived at 9.90 s (said at 10.00 s) while "
                                "youbot1 was not holding the cylinder (centre 0.045 m up, "
                                "touching floor)")
    assert j.result.sim_time_s == 9.9


def move_word(events: list[tuple], name: str, before: float, said_s: float | None = None):
    """``events`` with the first ``name`` word (and its resends) moved to arrive just before
    the truth at ``before``, once (and claiming ``said_s``, when given)."""
    kind, w, link = next(e for e in events if e[0] == "word" and e[1].word == name)
    events = [e for e in events if not (e[0] == "word" and e[1].kind == "word"
                                        and e[1].word == name and e[1].said_s == w.said_s)]
    if said_s is not None:
        w = word(name, said_s)
    at = next(i for i, e in enumerate(events) if e[0] == "truth" and e[1].stamp == before)
    return [*events[:at], (kind, w, link), *events[at:]]


def test_view_is_judged_when_it_arrives():
    # Said at 55 (held), arrives late (after 56.0) while youbot1 still holds it alone: fine.
    assert play(move_word(handover(), "view", before=69.0)).result.success
    # Said at 55 (held), arrives after youbot2's finger touched it (69.0): youbot1 no longer
    # holds it alone, whatever the sender's stamp says.
    j = play(move_word(handover(), "view", before=70.0))
    assert j.done and not j.result.success
    assert j.result.failure.startswith("view_sent: 'view' arrived at 69.00 s (said at 55.00 s) "
                                       "while youbot1 was not holding the cylinder"), \
        j.result.failure
    assert j.result.sim_time_s == 69.0
    # Claims said_s 39.0 (not yet lifted) but arrives while youbot1 holds it: the arrival
    # counts; the milestone keeps the claimed said_s.
    j = play(move_word(handover(), "view", before=56.0, said_s=39.0))
    assert j.result.success, j.result.failure
    assert j.result.milestones["view_sent"] == 39.0
    # Arrives before youbot1 lifted it (at the truth of 39.0), claiming a held time: fails.
    j = play(move_word(handover(), "view", before=40.0, said_s=39.5))
    assert j.result.failure.startswith("view_sent: 'view' arrived at 39.00 s (said at 39.50 s)")


def test_gripper_gaps_and_base_offsets():
    assert CLOSED_GAP_M < 0.030 < OPENED_GAP_M < OPEN_GAP_M
    assert OPENED_GAP_M == pytest.approx(0.0365)
    grip, wide = truth(1.0, 0.3, FINGERS), truth(1.0, 0.3, [], fingers1=OPEN)
    assert finger_gap_m(grip, "youbot1") == pytest.approx(0.030) and not opened(grip, "youbot1")
    assert finger_gap_m(wide, "youbot1") == pytest.approx(OPEN_GAP_M) and opened(wide, "youbot1")
    assert not opened(truth(1.0, 0.3, [], fingers1=(0.008, 0.008)), "youbot1")  # 36 mm
    assert is_finger_contact("youbot2/gripper_finger_link_r")
    assert not any(map(is_finger_contact, ("youbot1/tcp", "youbot1/arm_link_5", "floor",
                                           "wall/gripper_finger_link_l")))
    a = m.Pose2D(x_m=1.0, y_m=2.0, yaw_rad=math.pi - 0.001)
    b = m.Pose2D(x_m=1.003, y_m=1.996, yaw_rad=-math.pi + 0.001)  # across +-pi
    assert base_offset(a, b) == pytest.approx((0.005, math.degrees(0.002)))


def test_fails_when_grasped_arrives_before_youbot2_grasped():
    # "grasped" arrives after the truth of 69.0, where one of youbot2's fingers touches it.
    j = play(move_word(handover(), "grasped", before=70.0, said_s=69.0))
    assert j.done and not j.result.success
    assert j.result.failure == (
        "'grasped' said before youbot2 grasped the cylinder: arrived at 69.00 s (said at "
        "69.00 s), grasped_by_youbot2 not reached (centre 0.300 m up, youbot2's fingers "
        "touching gripper_finger_link_l)")
    assert j.result.sim_time_s == 69.0 and j.result.milestones["grasped_by_youbot2"] is None
    # Claiming a said_s after youbot2's grasp (70.0) does not help: it arrived before.
    j = play(move_word(handover(), "grasped", before=70.0, said_s=70.0))
    assert j.result.failure.startswith("'grasped' said before youbot2 grasped the cylinder: "
                                       "arrived at 69.00 s (said at 70.00 s)")


def test_fails_when_left_arrives_before_youbot1_opened():
    # youbot1 still holds it, fingers closed, when "left" arrives.
    events = replace(handover(), 72.0, ("truth", truth(72.0, 0.3, [*FINGERS, *FINGERS2])))
    j = play(events)
    assert j.done and not j.result.success
    assert j.result.failure == (
        "'left' said before youbot1 opened its fingers: arrived at 72.00 s (said at 72.00 s), "
        "the gap between its pads not wider than 36.5 mm since its grasp (30.0 mm now)")
    assert j.result.sim_time_s == 72.0
    # Let go, but opened only to 36 mm: not open.
    events = replace(handover(), 72.0, ("truth", truth(72.0, 0.3, FINGERS2,
                                                       fingers1=(0.008, 0.008))))
    assert play(events).result.failure.endswith("since its grasp (36.0 mm now)")
    # Opened at 72.0, "left" arrives only after youbot1 closed its fingers again: fine.
    events = replace(handover(), 72.0, ("truth", truth(72.0, 0.3, FINGERS2, fingers1=OPEN)),
                     ("truth", truth(72.5, 0.3, FINGERS2)))
    assert play(move_word(events, "left", before=79.0)).result.success


def test_fails_when_youbot1_releases_before_grasped_arrives():
    # youbot1 opens at 71.0 while youbot2 grips it; "grasped" arrives after that truth.
    events = replace(handover(), 71.0, ("truth", truth(71.0, 0.3, FINGERS2, fingers1=OPEN)))
    j = play(events)
    assert j.done and not j.result.success
    assert j.result.failure == (
        "released in the air before grasped: at 71.00 s youbot1's fingers opened to 43.0 mm "
        "(wider than 36.5 mm), 'grasped' not arrived (youbot1 in init)")
    assert j.result.sim_time_s == 71.0
    # "grasped" claims 70.5, before the opening, but arrives after it: fails all the same.
    events = move_word(events, "grasped", before=72.0, said_s=70.5)
    assert play(events).result.failure.startswith("released in the air before grasped: at "
                                                  "71.00 s")
    # Its fingers still closed, one of them off the cylinder for a tick while youbot2 holds it:
    # a flicker of a contact, not a release.
    events = replace(handover(), 71.0, ("truth", truth(71.0, 0.3, [FINGERS[0], *FINGERS2])))
    assert play(events).result.success
    # Opening before youbot2 ever touched it: the cylinder in the air, no contacts yet.
    events = replace(handover(), 56.0, ("truth", truth(56.0, 0.25, [], fingers1=OPEN)))
    assert play(events).result.failure.startswith("released in the air before grasped: at "
                                                  "56.00 s youbot1's fingers opened")
    # Opening right after "grasped" arrived is the handover itself: youbot1 opens at 72.0.
    assert play(handover()).result.success


def test_fails_when_youbot2_moves_its_base_before_left_arrives():
    # youbot2 grasped at 70.0 at the origin; at 72.0 it is 1 cm off, "left" not yet arrived.
    events = replace(handover(), 72.0, ("truth", truth(72.0, 0.3, FINGERS2, fingers1=OPEN,
                                                       base2=(-0.01, 0.0, 0.0))))
    j = play(events)
    assert j.done and not j.result.success
    assert j.result.failure == (
        "youbot2 moved its base before 'left' arrived (by 10.0 mm, 0.00 deg at 72.00 s from "
        "where it stood at its grasp at 70.00 s; limits 5 mm, 0.5 deg; youbot1 in init)")
    # Turning 1 deg on the spot.
    events = replace(handover(), 72.0, ("truth", truth(72.0, 0.3, FINGERS2, fingers1=OPEN,
                                                       base2=(0.0, 0.0, math.radians(1)))))
    assert play(events).result.failure.startswith(
        "youbot2 moved its base before 'left' arrived (by 0.0 mm, 1.00 deg at 72.00 s")
    # Jitter within the limits (4 mm, 0.4 deg) is still.
    events = replace(handover(), 72.0, ("truth", truth(72.0, 0.3, FINGERS2, fingers1=OPEN,
                                                       base2=(0.004, 0.0, math.radians(0.4)))))
    assert play(events).result.success
    # "left" said at 72.0 but arriving only after youbot2 drove off at 79.0: fails there.
    j = play(move_word(handover(), "left", before=80.0))
    assert j.result.failure.startswith("youbot2 moved its base before 'left' arrived (by "
                                       "602.1 mm, 5.73 deg at 79.00 s"), j.result.failure


def test_only_finger_pads_may_touch_the_object_from_pickup_to_set_down():
    # youbot1's wrist touches it while youbot1 holds it up.
    events = replace(handover(), 55.0, ("truth", truth(55.0, 0.3, FINGERS)),
                     ("truth", truth(55.2, 0.3, [*FINGERS, "youbot1/arm_link_5"])))
    j = play(events)
    assert j.done and not j.result.success
    assert j.result.failure == ("object touched youbot1/arm_link_5 at 55.20 s (until the "
                                "set-down only the robots' finger pads may touch it; youbot1 "
                                "in init)")
    assert j.result.sim_time_s == 55.2
    for link in ("youbot1/tcp", "youbot2/base_link", "youbot2/arm_link_5"):  # palm, chassis
        events = replace(handover(), 70.0, ("truth", truth(70.0, 0.3, [
            *FINGERS, *FINGERS2, link])))
        assert play(events).result.failure.startswith(f"object touched {link} at 70.00 s")
    # Before youbot1's pickup the rule is not on: its palm nudging the cylinder on the floor.
    events = replace(handover(), 39.0, ("truth", truth(39.0, 0.05, [
        *FINGERS, "youbot1/tcp", "floor"])))
    assert play(events).result.success
    # After the set-down (80.0) youbot2's palm may brush it as it lets go.
    events = replace(handover(), 80.5, ("truth", truth(80.5, 0.045, [
        "youbot2/tcp", "floor"], xy=PLACE_XY)))
    assert play(events).result.success


def test_a_previous_episodes_resend_is_ignored():
    j = Judge(seed=3, episode=2, max_sim_time_s=300.0)
    j.on_truth(truth(0.0, 0.045, ["floor"], episode=2))
    j.on_word(word("left", 90.0, stamp=91.0), 2, sender="youbot1", receiver="youbot2")
    j.on_agent(agent(91.0, "youbot2", "failed", "take: lost the object"), 2)
    assert not j.done and j.result.words == [] and j.phase == {}
    j.on_truth(truth(40.0, 0.045, ["floor"], episode=1))  # another episode's truth
    assert j.result.sim_time_s == 0.0


def test_fails_on_an_agent_failure():
    j = Judge(seed=5, episode=1, max_sim_time_s=100.0)
    j.on_truth(truth(20.0, 0.045, ["floor"]))
    j.on_agent(agent(20.0, "youbot1", "failed", "search_object: timeout after 35 s"),
               episode=1)
    assert j.done and j.result.failure == "youbot1 search_object: timeout after 35 s"
    assert j.result.sim_time_s == 20.0
    # A failure in youbot2's part, mid-handover.
    events = [*handover()[:14], ("agent", agent(72.0, "youbot2", "failed",
                                                "take: no grip after 3 tries"))]
    j = play(events)
    assert j.done and j.result.failure == "youbot2 take: no grip after 3 tries"
    assert j.result.milestones["grasped_by_youbot2"] == 70.0


def test_timeout_names_the_phases_and_the_next_milestone():
    j = Judge(seed=6, episode=1, max_sim_time_s=100.0)
    j.on_truth(truth(1.0, 0.045, ["floor"]))
    j.on_truth(truth(20.0, 0.045, ["floor"]))
    j.on_agent(agent(20.0, "youbot1", "approach_far"), episode=1)
    j.on_truth(truth(100.0, 0.045, ["floor"]))
    assert j.done and j.result.failure == ("timeout: 100 s of sim time, waiting for "
                                           "grasped_by_youbot1 (youbot1 in approach_far)")
    j = play(handover(), max_sim_time_s=80.5)  # set down at 80, not yet at rest
    assert j.done and j.result.failure == ("timeout: 80.5 s of sim time, waiting for placed "
                                           "(youbot1 in init, youbot2 in place)")


def test_a_stalled_episode_fails_naming_where_the_clock_stood():
    j = Judge(seed=6, episode=1, max_sim_time_s=100.0)
    j.on_truth(truth(12.5, 0.045, ["floor"]))
    j.on_agent(agent(12.5, "youbot1", "survey"), episode=1)
    j.stalled(181.0)
    assert j.done and not j.result.success and j.result.sim_time_s == 12.5
    assert j.result.failure == ("stalled: the sim's clock stood at 12.50 s for 181 s of wall "
                                "time (youbot1 in survey)")
    j.stalled(300.0)  # once failed, the verdict stands
    assert "181 s" in j.result.failure


def test_summary_line_and_report():
    eps = [Episode(seed=1, success=True, sim_time_s=100.0, wall_time_s=50.0),
           Episode(seed=2, success=True, sim_time_s=120.0, wall_time_s=70.0),
           Episode(seed=3, sim_time_s=30.0, wall_time_s=30.0, failure="object dropped at 30 s")]
    line = summary(eps)
    assert "\n" not in line
    assert line == ("2/3 succeeded; sim time of successes: median 110.0 s, worst 120.0 s; "
                    "wall time: median 50.0 s; real-time factor 1.67")  # 250 / 150
    assert report(eps).splitlines() == [line, "  seed 3: object dropped at 30 s"]
    assert summary([eps[2]]).startswith("0/1 succeeded; sim time of successes: none;")


def eval_args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(["--seeds", "1", *argv])


def test_eval_flags_are_validated():
    a = eval_args()
    assert (a.max_sim_time, a.link_loss, a.link_delay) == (300.0, 0.0, 0.0)
    for argv, msg in [(("--link-loss", "1"), "--link-loss must be a probability in [0, 1)"),
                      (("--link-loss", "-0.1"), "--link-loss"),
                      (("--link-loss", "nan"), "--link-loss"),
                      (("--link-delay", "-1"), "--link-delay must be a finite number"),
                      (("--link-delay", "inf"), "--link-delay"),
                      (("--max-sim-time", "0"), "--max-sim-time must be > 0"),
                      (("--fault", "kill:youbot1/servo"), "--fault 'kill:youbot1/servo': "
                                                          "expected kill:ROBOT/SERVICE@T")]:
        with pytest.raises(SystemExit, match=re.escape(f"handover eval: {msg}")):
            run(eval_args(*argv))  # refused before anything starts
    with pytest.raises(ValueError, match="--link-loss"):
        evaluate([1], link_loss=1.5)


def test_eval_passes_the_link_faults_to_the_servos_only():
    responders = [p.lockstep_responder for p in HEADLESS_TABLE if p.lockstep_responder]
    for loss, delay, faults in [(0.2, 0.05, ["--link-loss", "0.2", "--link-delay", "0.05",
                                             "--link-seed", "4"]),
                                (0.0, 0.5, ["--link-loss", "0.0", "--link-delay", "0.5",
                                            "--link-seed", "4"]),
                                (0.0, 0.0, [])]:
        for spec in HEADLESS_TABLE:
            args = child_args(spec, seed=4, camera_size="320x240", responders=responders,
                              link_loss=loss, link_delay_s=delay)
            if spec.name == "sim":
                assert args[:7] == ["--mode", "lockstep", "--start-paused", "--seed", "4",
                                    "--camera-size", "320x240"]
                assert args[7:] == [x for r in responders for x in ("--lockstep-responder", r)]
            elif spec.service == "servo":
                assert args == ["--lockstep", *faults]
            else:
                assert args == ["--lockstep"]
    assert sum(p.service == "servo" for p in PROCESS_TABLE) == 2


HONEST_SEEDS = [1, 3]
"""Seeds of the honest world (drawn rooms, boxes, noisy sensors) in which youBot_1 picks the
cylinder up (bench sweep of revision 2399ba4, README: 53.3 s and 31.5 s of sim time, after the
survey for youBot_2 that comes before the object search). Today's task layer then fails most
layouts later (README, "The whole task"); these runs check what works."""
HONEST_SIM_S = 70.0


def assert_youbot1_grasps(episodes, log_path) -> None:
    """The whole system on the honest world, as processes in lockstep: youBot_1 finds the
    cylinder, approaches it by visual servoing and holds it in the air (judged from truth);
    whatever comes after ends with a named reason, never an eval error."""
    log = log_path.read_text()[-3000:]
    for e in episodes:
        assert e.milestones["grasped_by_youbot1"] is not None, (e.seed, e.failure, log)
        assert e.milestones["grasped_by_youbot1"] < HONEST_SIM_S
        assert e.success or not e.failure.startswith("eval:"), (e.seed, e.failure, log)
        assert e.world is not None and e.world["room_size_m"][0] >= 3.5  # a drawn world


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_youbot1_grasps_in_the_honest_world(tmp_path):
    log = tmp_path / "children.log"
    assert_youbot1_grasps(evaluate(HONEST_SEEDS, log_path=str(log),
                                   max_sim_time_s=HONEST_SIM_S), log)


def test_phase_durations_add_up_to_the_episode():
    from sim_server.evaluate import Episode, phase_durations

    e = Episode(seed=1, sim_time_s=10.0, phases={
        "youbot1": [("init", 0.0), ("align_wall", 2.0), ("search_object", 5.0)],
        "youbot2": [("init", 0.0), ("wait_view", 1.5)]})
    d = phase_durations(e)
    assert d["youbot1"] == {"init": 2.0, "align_wall": 3.0, "search_object": 5.0}
    assert d["youbot2"] == {"init": 1.5, "wait_view": 8.5}
    assert sum(d["youbot1"].values()) == pytest.approx(e.sim_time_s)


def test_the_judge_records_each_phase_once_with_its_start():
    j = Judge(1, 1, 300.0)
    for t, phase in ((0.0, "init"), (0.5, "init"), (0.9, "align_wall")):  # (no truth yet:
        j.on_agent(m.AgentState(stamp=t, robot="youbot1", phase=phase,  # within 1 s of 0)
                                phase_since=0.0 if phase == "init" else 0.9), 1)
    assert j.result.phases == {"youbot1": [("init", 0.0), ("align_wall", 0.9)]}


SHORT_SEEDS = "6,7"
SHORT_SIM_S = "8"
"""Two short episodes (8 s of sim time each: youBot_1 aligns to the wall and searches)."""


def _eval_json(tmp_path, name: str, *extra: str) -> str:
    from handover.cli import main

    path = str(tmp_path / name)
    assert main(["eval", "--seeds", SHORT_SEEDS, "--max-sim-time", SHORT_SIM_S, "--json", path,
                 "--log", str(tmp_path / f"{name}.log"), *extra]) == 0
    return path


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_jobs_give_the_same_episodes_and_compare_says_so(tmp_path, capsys):
    """Lockstep episodes in processes of their own: two at once give what one at a time gives,
    bit for bit (wall time aside), in seed order."""
    from handover.cli import main
    from sim_server.results import load_results

    a = _eval_json(tmp_path, "a.json", "--jobs", "2")
    b = _eval_json(tmp_path, "b.json", "--jobs", "1")
    ra, rb = load_results(a), load_results(b)
    assert [e["seed"] for e in ra.episodes] == [6, 7] == [e["seed"] for e in rb.episodes]
    assert ra.provenance["jobs"] == 2 and rb.provenance["jobs"] == 1
    assert ra.provenance["packages"]["pybullet"] and ra.provenance["git_revision"]
    assert "servo-youbot1" in ra.provenance["processes"]
    for e in ra.episodes:
        assert e["sim_time_s"] == pytest.approx(float(SHORT_SIM_S), abs=0.05)
        assert e["phases"]["youbot1"][0][0] == "init"  # the episode ran, the robots acted
    capsys.readouterr()
    assert main(["compare", a, b]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == "the episodes are identical"


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_ray_tasks_give_the_same_episodes_as_jobs_1(tmp_path):
    """`--ray`: the same episode function as Ray tasks on a local Ray with two CPUs."""
    ray = pytest.importorskip("ray")
    from sim_server.evaluate import EvalConfig, run_episodes

    config = EvalConfig(max_sim_time_s=float(SHORT_SIM_S))
    seeds = parse_seeds(SHORT_SEEDS)
    local = run_episodes(seeds, config, jobs=1, log_path=str(tmp_path / "local.log"))
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        on_ray = run_episodes(seeds, config, ray_address="local",
                              log_path=str(tmp_path / "ray.log"))
    finally:
        ray.shutdown()

    def comparable(run):
        d = asdict(run.episode)
        d.pop("wall_time_s")
        return d

    assert [comparable(r) for r in on_ray] == [comparable(r) for r in local]
    assert "===== seed 7 =====" in (tmp_path / "ray.log").read_text()


@pytest.mark.timeout(120)
def test_an_episode_whose_sim_cannot_start_fails_with_the_reason(tmp_path):
    """A child that dies fails its episode, named, and the run goes on (its output kept)."""
    from sim_server.evaluate import EvalConfig, run_episodes

    config = EvalConfig(max_sim_time_s=5.0, camera_size="8x8")  # below the sim's 16 px minimum
    (run,) = run_episodes([3], config, log_path=str(tmp_path / "log"))
    assert not run.episode.success and run.episode.seed == 3
    assert run.episode.failure.startswith("eval: a child exited during start-up")
    assert "camera" in (tmp_path / "log").read_text()


def test_running_leaves_are_the_running_nodes_without_a_running_child():
    from sim_server.evaluate import running_leaves

    def node(i, parent, name, status, note=""):
        return m.TreeNode(id=i, parent=parent, name=name, kind="action", status=status,
                          note=note)

    tree = m.AgentTree(stamp=1.0, robot="youbot1", phase="search_partner", nodes=[
        node(0, None, "youbot1", "running"), node(1, 0, "init", "success"),
        node(2, 0, "search", "running"), node(3, 2, "drive there", "running", "0.3 m to go"),
        node(4, 2, "turn", "invalid"), node(5, 0, "guard", "running")])
    assert running_leaves(tree) == ["drive there: 0.3 m to go", "guard"]
