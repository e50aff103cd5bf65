"""The servo's link on Zenoh: words out with acks and resends, the queryable a restarted partner
asks, and the release guard (an in-process router, real sessions)."""

from __future__ import annotations

import threading
import time

import pytest
import zenoh

from protocol import codec
from protocol import messages as m
from protocol.handover import LinkConfig, LinkEnd
from protocol.robot import CLOSED_GAP_M
from protocol.session import open_session, wait_matching
from services.runtime import Node
from services.servo.config import ServoConfig
from services.servo.service import ServoService, link_config_from_args


def clock(tick: int, episode: int = 1) -> m.Clock:
    return m.Clock(stamp=tick / 30.0, tick=tick, dt_s=1 / 30.0, episode=episode)


def joints(opening_m: float, stalled: bool, tick: int = 0) -> m.JointState:
    travel = (opening_m - CLOSED_GAP_M) / 2
    return m.JointState(stamp=tick / 30.0, tick=tick, arm_q_rad=(0.0,) * 5,
                        arm_dq_radps=(0.0,) * 5, finger_position_m=(travel, travel),
                        finger_stalled=(stalled, stalled))


def spin_until(node: Node, cond, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        node.poll(0.05)
        if cond():
            return True
    return False


def test_a_restarted_youbot2_servo_learns_the_handover_from_youbot1s_queryable(
        client_settings, session):
    # youBot_1's end of the link, as its servo holds it: "view" said, nothing heard yet.
    y1 = LinkEnd("youbot1", LinkConfig(), seed=0)
    y1.say("view", 70.0)
    y1.step(70.0)
    keys = client_settings.keys
    queryable = session.declare_queryable(keys.link("youbot1", "youbot2"))
    stop = threading.Event()

    def answer():  # what ServoService.answer_queries does, on youBot_1's side
        while not stop.is_set():
            q = queryable.try_recv()
            if q is None:
                time.sleep(0.01)
                continue
            q.reply(q.key_expr, codec.encode(y1.log(71.0)), encoding=codec.JSON)

    t = threading.Thread(target=answer, daemon=True)
    t.start()
    try:
        with open_session(client_settings) as s2:
            node = Node(s2, keys, "youbot2", "servo")
            svc = ServoService(node, ServoConfig(), lockstep=False)
            svc.declare_link(s2)
            assert svc.link.state == "view_heard" and svc.joined
            assert svc.agent.senses.words == ["view"]  # what the link learnt, heard
            # Its first clock resumes the agent (not back to wait_view) and does not reset
            # what the link learnt, though no episode was known before it.
            svc.agent.senses.on_joints(joints(0.043, False, 2200))  # open
            svc.on_clock(clock(2200))
            assert svc.link.state == "view_heard" and svc.agent.phase == "rejoin"
            assert svc.agent.phase_since == pytest.approx(2200 / 30.0)
    finally:
        stop.set()
        t.join(2.0)


def test_the_servo_resends_until_acked_and_answers_queries(client_settings, session):
    keys = client_settings.keys
    got: list[m.LinkWord] = []
    session.declare_subscriber(keys.link("youbot1", "youbot2"),
                               lambda s: got.append(codec.decode_sample(m.LinkWord, s)))
    with open_session(client_settings) as s1:
        node = Node(s1, keys, "youbot1", "servo")
        svc = ServoService(node, ServoConfig(), lockstep=False)
        svc.declare_link(s1)  # no partner up: nothing learnt, still idle
        assert svc.link.state == "idle" and not svc.joined
        node.declare()
        svc.agent.senses.on_joints(joints(0.043, False, 1))  # open
        svc.on_clock(clock(1))
        svc.link.say("view", 1 / 30.0)  # as the agent's output would make it say
        for tick in range(2, 70):  # 2.3 s: the first transmission and two resends
            svc.on_clock(clock(tick))
        assert spin_until(node, lambda: len(got) >= 3, 3.0)
        views = [w for w in got if w.kind == "word" and w.word == "view"]
        assert len(views) >= 3 and {w.seq for w in views} == {1}
        assert views[1].stamp - views[0].stamp == pytest.approx(1.0, abs=0.05)
        assert all(w.said_s == views[0].said_s for w in views)
        # youBot_2 acks it: the resends stop.
        ack = m.LinkWord(stamp=2.3, kind="ack", seq=1, word="view", said_s=views[0].said_s)
        pub = session.declare_publisher(keys.link("youbot2", "youbot1"), encoding=codec.JSON)
        assert wait_matching([pub], 5.0)
        pub.put(codec.encode(ack))
        tick = 70
        while not svc.link.acked("view") and tick < 100:  # delivered at the next ticks
            node.poll(0.05)
            svc.on_clock(clock(tick))
            tick += 1
        assert svc.link.acked("view")
        time.sleep(0.2)
        n = len(got)
        for later in range(tick, tick + 70):
            svc.on_clock(clock(later))
        time.sleep(0.3)
        assert len(got) == n
        # A partner restarting asks youBot_1's queryable: it answers its log.
        replies = []
        t = threading.Thread(target=lambda: replies.extend(
            session.get(keys.link("youbot1", "youbot2"), timeout=3.0)))
        t.start()
        deadline = time.monotonic() + 3.0
        while t.is_alive() and time.monotonic() < deadline:
            svc.answer_queries()
            time.sleep(0.01)
        t.join(1.0)
        logs = [codec.decode_json(m.LinkLog, r.ok.payload.to_bytes(), str(r.ok.encoding))
                for r in replies if r.ok is not None]
        assert logs and [w.word for w in logs[0].said] == ["view"] and logs[0].heard == []


def test_youbot1s_servo_never_sends_a_release_before_grasped(client_settings, session):
    keys = client_settings.keys
    goals: list[m.ArmGoal] = []
    session.declare_subscriber(keys.arm_goal("youbot1"),
                               lambda s: goals.append(codec.decode_sample(m.ArmGoal, s)))
    with open_session(client_settings) as s1:
        node = Node(s1, keys, "youbot1", "servo")
        svc = ServoService(node, ServoConfig(), lockstep=False)
        svc.agent.senses.on_joints(joints(0.043, False, 1))  # open
        svc.on_clock(clock(1))
        # An agent that would open now (its tree cannot before "grasped", but): started at
        # the release, as if "grasped" had been heard, which the link has not.
        svc.agent.skip_to("release", 1.0)
        svc.on_clock(clock(2))
        time.sleep(0.3)
        assert svc.agent.phase == "release" and svc.agent.ctx.mem.arm_pose == "release"
        assert svc.blocked_goals == 1 and not [g for g in goals if g.name == "release"]


@pytest.mark.parametrize(("opening_m", "stalled", "phase"), [
    (0.030, True, "present"),   # closed on the object: hold it out again, find youbot2
    (0.020, True, "init"),      # closed on nothing
    (0.043, False, "init"),     # open
])
def test_a_restarted_youbot1_servo_goes_on_from_its_own_grip(client_settings, opening_m,
                                                             stalled, phase):
    with open_session(client_settings) as s1:  # no partner answers: the link learns nothing
        node = Node(s1, client_settings.keys, "youbot1", "servo")
        svc = ServoService(node, ServoConfig(), lockstep=False)
        svc.on_clock(clock(1499))  # a clock before any joint state: the grip is not known
        assert svc.episode is None and svc.last_tick == (-1, -1)  # not acted on, not acked
        svc.agent.senses.on_joints(joints(opening_m, stalled, 1500))
        svc.on_clock(clock(1500))  # its first clock with one, in the middle of the episode
        assert svc.link.state == "idle" and not svc.joined
        assert svc.agent.phase == phase


def test_a_lockstep_servo_acks_every_repeat_of_a_tick_it_answered_and_acts_once(
        client_settings):
    """The sim repeats a tick while an ack is missing (a lost one, or an arm restarted after
    the servo's ack, which acts only at that ack): the servo acks it again without acting."""
    with open_session(client_settings) as s1:
        node = Node(s1, client_settings.keys, "youbot2", "servo")
        svc = ServoService(node, ServoConfig(), lockstep=True)
        acks: list[tuple[int, int]] = []
        sent: list[str] = []
        node.ack = lambda tick, episode, stamp: acks.append((episode, tick))
        publish = node.publish
        node.publish = lambda key, msg: (sent.append(key), publish(key, msg))
        svc.agent.senses.on_joints(joints(0.043, False, 0))
        svc.on_clock(clock(0))
        acted = len(sent)
        assert acks == [(1, 0)] and acted > 0 and svc.agent.phase == "init"
        svc.on_clock(clock(0))  # the repeat
        assert acks == [(1, 0), (1, 0)] and len(sent) == acted  # acked again, nothing sent
        svc.agent.senses.on_joints(joints(0.043, False, 1))
        svc.on_clock(clock(1))
        assert acks[-1] == (1, 1) and len(sent) > acted
        svc.on_clock(clock(0))  # an older tick: neither acted on nor acked
        assert acks[-1] == (1, 1) and len(acks) == 3


def test_bad_link_flags_exit_with_the_reason():
    import argparse

    def ns(loss=0.0, delay=0.0, outage=()):
        return argparse.Namespace(link_loss=loss, link_delay=delay, link_seed=0,
                                  link_outage=list(outage))

    for loss, delay in ((1.0, 0.0), (-0.1, 0.0), (0.1, -1.0)):
        with pytest.raises(SystemExit, match="bad link flags: --link-(loss|delay)"):
            link_config_from_args(ns(loss, delay))
    for outage in ("50", "50+0", "-1+5", "x+5", "50+inf"):
        with pytest.raises(SystemExit, match="bad link flags: --link-outage"):
            link_config_from_args(ns(outage=[outage]))
    ok = link_config_from_args(argparse.Namespace(link_loss=0.3, link_delay=0.2, link_seed=5,
                                                  link_outage=["40+5", "90.5+2"]))
    assert ok == LinkConfig(loss=0.3, delay_s=0.2, seed=5, outages=((40.0, 45.0), (90.5, 92.5)))


def test_a_word_the_partner_cannot_say_is_counted_invalid_and_changes_nothing(client_settings,
                                                                             session):
    keys = client_settings.keys
    with open_session(client_settings) as s2:
        node = Node(s2, keys, "youbot2", "servo")
        svc = ServoService(node, ServoConfig(), lockstep=False)
        node.declare()
        svc.agent.senses.on_joints(joints(0.043, False, 1))  # open
        svc.on_clock(clock(1))
        bogus = m.LinkWord(stamp=0.0, kind="word", seq=1, word="grasped", said_s=0.0)
        key = keys.link("youbot1", "youbot2")
        pub = session.declare_publisher(key, encoding=codec.JSON)
        assert wait_matching([pub], 5.0)  # the servo's subscriber is known to the router
        pub.put(codec.encode(bogus))
        assert spin_until(node, lambda: node.invalid.get(key, 0) == 1, 3.0)
        for tick in range(2, 10):
            svc.on_clock(clock(tick))
        assert svc.link.state == "idle" and svc.agent.senses.words == []
        assert svc.agent.phase == "init"


def test_the_watchdog_stops_the_base_on_old_inputs_and_lets_it_go_on_when_fresh(
        client_settings, session):
    """youBot_1 searching (turning): with odometry that stopped coming (a stopped or slow
    producer), its base is commanded to stand once the latest odometry is older than
    ``input_max_age_s``; fresh odometry, and it turns again."""
    keys = client_settings.keys
    cmds: list[m.BaseCommand] = []
    session.declare_subscriber(keys.base_cmd("youbot1"),
                               lambda s: cmds.append(codec.decode_sample(m.BaseCommand, s)))
    with open_session(client_settings) as s1:
        node = Node(s1, keys, "youbot1", "servo")
        c = ServoConfig()
        svc = ServoService(node, c, lockstep=False)
        assert wait_matching([node.publisher(keys.base_cmd("youbot1"))], 5.0)
        svc.agent.senses.on_joints(joints(0.043, False, 1))  # open
        svc.on_clock(clock(1))
        svc.agent.skip_to("search_object", 1 / 30.0)

        def odom(tick: int) -> m.Odometry:
            return m.Odometry(stamp=tick / 30.0, tick=tick,
                              pose=m.Pose2D(x_m=0.0, y_m=0.0, yaw_rad=0.0), v_long_mps=0.0,
                              v_trans_mps=0.0, omega_radps=0.0, wheel_speeds_radps=(0.0,) * 4)

        def turning(tick: int) -> bool:
            n = len(cmds)
            svc.on_clock(clock(tick))
            assert spin_until(node, lambda: len(cmds) > n, 3.0)
            return any(abs(w) > 1e-6 for w in cmds[-1].wheel_speeds_radps)

        svc.agent.senses.on_odom(odom(2))
        assert turning(3) and svc.stale == []
        old = 2 + int(c.input_max_age_s * 30) + 2  # the odometry of tick 2 is too old here
        assert not turning(old) and svc.stale == ["odometry"]
        svc.agent.senses.on_odom(odom(old))
        assert turning(old + 1) and svc.stale == []


@pytest.mark.parametrize("lockstep", [False, True])
def test_streams_drop_in_realtime_and_commands_never(client_settings, lockstep):
    """A stream (perception results, the servo's error, phase and tree) in realtime drops a
    sample a full queue cannot take, at data priority, so a slow or stopped consumer cannot
    stall its publisher; commands, goals, statuses, words and acks block at interactive
    priority; in lockstep every key blocks at the sim's priority (every sample delivered, in
    order: an ack at a higher priority overtook the sim's joint state of its tick)."""
    keys = client_settings.keys
    with open_session(client_settings) as s1:
        node = Node(s1, keys, "youbot1", "servo", lockstep=lockstep)
        streams = [keys.perception_object("youbot1"), keys.perception_markers("youbot1"),
                   keys.servo_error("youbot1"), keys.agent_state("youbot1"),
                   keys.agent_tree("youbot1")]
        assert keys.streams("youbot1") == frozenset(streams)
        must = [keys.base_cmd("youbot1"), keys.arm_goal("youbot1"), keys.arm_status("youbot1"),
                keys.link("youbot1", "youbot2"), keys.ack("youbot1", "servo")]
        for key in streams + must:
            pub = node.publisher(key)
            drop = key in streams and not lockstep
            assert pub.congestion_control == (zenoh.CongestionControl.DROP if drop else
                                              zenoh.CongestionControl.BLOCK), key
            high = key in must and not lockstep  # lockstep: one priority (the order kept)
            assert pub.priority == (zenoh.Priority.INTERACTIVE_HIGH if high else
                                    zenoh.Priority.DATA), key
