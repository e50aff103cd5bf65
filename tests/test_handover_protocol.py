"""The three-word handover protocol (protocol/handover.py) without Zenoh.

A small lockstep harness ticks two :class:`LinkEnd` at 30 Hz of sim time, carries each end's
``send`` to the other's ``receive`` through a scripted channel (drop, duplicate, hold back or
swap chosen messages), and plays simple robots: youbot1 says ``view`` at 1 s; youbot2 says
``grasped`` 2 s after it heard ``view``; youbot1 opens its gripper once ``may_open()`` and says
``left`` 1 s later; youbot2 moves away once ``may_move_away()``. Every scenario checks the
safety invariants against the ground truth of who said what when.
"""

from __future__ import annotations

import copy
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import pytest
from pydantic import ValidationError

from protocol.handover import LinkConfig, LinkEnd, ProtocolError, StepResult
from protocol.messages import LinkLog, LinkWord, SaidWord

TICK_HZ = 30
DT_S = 1.0 / TICK_HZ
VIEW_AT_S = 1.0
"""youbot1 says 'view' at this sim time."""
GRASP_AFTER_S = 2.0
"""youbot2 says 'grasped' this long after it heard 'view' (its take motion)."""
OPEN_FOR_S = 1.0
"""youbot1 says 'left' this long after it opened its gripper (open and back off)."""
TAIL_S = 3.0
"""Keep ticking this long after the handover completed, so late duplicates arrive."""
EPS_S = 1e-9

Y1, Y2 = "youbot1", "youbot2"
CLEAN = LinkConfig()


def tick_s(k: int) -> float:
    return k / TICK_HZ


def reached(t_s: float, at_s: float) -> bool:
    return t_s >= at_s - EPS_S


# -- harness ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Fault:
    """A scripted channel fault on the messages it matches.

    ``index`` matches the n-th message sent overall (0-based); otherwise ``sender``, ``kind``,
    ``word`` filter (None: any) and ``nth`` picks the nth (1-based) message of that sender, kind
    and word. ``hold`` delivers it ``hold_s`` later; ``swap`` after the next message of the same
    direction."""

    action: Literal["drop", "dup", "hold", "swap"]
    index: int | None = None
    sender: str | None = None
    kind: str | None = None
    word: str | None = None
    nth: int | None = None
    hold_s: float = 0.0

    def matches(self, index: int, sender: str, msg: LinkWord, nth: int) -> bool:
        if self.index is not None:
            return index == self.index
        return ((self.sender in (None, sender)) and (self.kind in (None, msg.kind))
                and (self.word in (None, msg.word)) and (self.nth in (None, nth)))


@dataclass
class Sent:
    t_s: float
    sender: str
    msg: LinkWord


class Channel:
    """Carries messages between the two ends, with scripted faults."""

    def __init__(self, faults: tuple[Fault, ...]) -> None:
        self.faults = faults
        self.sent: list[Sent] = []
        self._counts: Counter[tuple[str, str, str]] = Counter()
        self._held: list[tuple[float, int, str, LinkWord]] = []
        self._swap: dict[str, list[LinkWord]] = {Y1: [], Y2: []}

    def send(self, sender: str, msg: LinkWord, t_s: float, ends: dict[str, LinkEnd]) -> None:
        index = len(self.sent)
        self.sent.append(Sent(t_s, sender, msg))
        key = (sender, msg.kind, msg.word)
        self._counts[key] += 1
        dest = Y2 if sender == Y1 else Y1
        fault = next((f for f in self.faults
                      if f.matches(index, sender, msg, self._counts[key])), None)
        swapped, self._swap[dest] = self._swap[dest], []
        if fault is None:
            ends[dest].receive(msg, t_s)
        elif fault.action == "dup":
            ends[dest].receive(msg, t_s)
            ends[dest].receive(msg, t_s)
        elif fault.action == "hold":
            self._held.append((t_s + fault.hold_s, index, dest, msg))
        elif fault.action == "swap":
            self._swap[dest].append(msg)
        for late in swapped:  # the message swapped with this one comes right after it
            ends[dest].receive(late, t_s)

    def release(self, t_s: float, ends: dict[str, LinkEnd]) -> None:
        due = sorted(h for h in self._held if reached(t_s, h[0]))
        self._held = [h for h in self._held if not reached(t_s, h[0])]
        for _, _, dest, msg in due:
            ends[dest].receive(msg, t_s)

    def words(self, sender: str | None = None, kind: str = "word",
              word: str | None = None) -> list[Sent]:
        return [s for s in self.sent if s.msg.kind == kind
                and sender in (None, s.sender) and word in (None, s.msg.word)]


@dataclass(frozen=True)
class Restart:
    """Replace ``robot``'s LinkEnd by a fresh one ``after_s`` after it first reached
    ``state``; it syncs from the partner's log ``sync_delay_s`` later and acts only then."""

    robot: str
    state: str
    after_s: float = 0.5
    sync_delay_s: float = 0.0


@dataclass
class Handover:
    """Two robots handing over the cylinder, ticked in lockstep."""

    config: LinkConfig = CLEAN
    seed: int = 0
    faults: tuple[Fault, ...] = ()
    restart: Restart | None = None
    order: Literal["youbot1", "youbot2", "alternate"] = "youbot1"
    """Who acts first in each tick (alternate: youbot1 in even ticks)."""
    until_s: float = 40.0

    ends: dict[str, LinkEnd] = field(init=False)
    channel: Channel = field(init=False)
    said_log: list[tuple[float, str, str]] = field(default_factory=list)
    """Every say(): (t, robot, word), over all incarnations: the ground truth."""
    heard_log: list[tuple[float, str, int, str]] = field(default_factory=list)
    """Every word heard: (t, robot, incarnation, word), from step() and sync()."""
    opened_s: float | None = None
    moved_s: float | None = None
    view_heard_s: float | None = None
    done_s: float | None = None
    restarted_s: float | None = None
    old_end: LinkEnd | None = None
    violations: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.ends = {r: LinkEnd(r, self.config, self._seed(r, 0)) for r in (Y1, Y2)}
        self.channel = Channel(self.faults)
        self._incarnation = {Y1: 0, Y2: 0}
        self._state_since: dict[str, float] = {}
        self._sync_at_s: float | None = None

    def _seed(self, robot: str, incarnation: int) -> int:
        return self.seed * 10 + (1 if robot == Y1 else 2) + 3 * incarnation

    def _said(self, robot: str) -> set[str]:
        return {w.word for w in self.ends[robot].said}

    def _say(self, robot: str, word: str, t_s: float) -> None:
        self.ends[robot].say(word, t_s)
        self.said_log.append((t_s, robot, word))

    def _heard(self, robot: str, words: list[str], t_s: float) -> None:
        for w in words:
            self.heard_log.append((t_s, robot, self._incarnation[robot], w))
            if robot == Y2 and w == "view" and self.view_heard_s is None:
                self.view_heard_s = t_s

    def _behave(self, robot: str, t_s: float) -> None:
        end = self.ends[robot]
        if robot == Y1:
            if end.state == "idle" and reached(t_s, VIEW_AT_S):
                self._say(Y1, "view", t_s)
            if self.opened_s is None and end.may_open():
                self.opened_s = t_s
                if not self._truth_said(Y2, "grasped", before_s=t_s):
                    self.violations.append(f"youbot1 opened at {t_s:.3f} s before 'grasped'")
            if (self.opened_s is not None and end.may_open() and "left" not in self._said(Y1)
                    and reached(t_s, self.opened_s + OPEN_FOR_S)):
                self._say(Y1, "left", t_s)
        else:
            if (self.view_heard_s is not None and end.has_heard("view")
                    and "grasped" not in self._said(Y2)
                    and reached(t_s, self.view_heard_s + GRASP_AFTER_S)):
                self._say(Y2, "grasped", t_s)
            if self.moved_s is None and end.may_move_away():
                self.moved_s = t_s

    def _truth_said(self, robot: str, word: str, before_s: float) -> bool:
        return any(r == robot and w == word and t < before_s for t, r, w in self.said_log)

    def _maybe_restart(self, robot: str, t_s: float) -> None:
        rs = self.restart
        if rs is None or rs.robot != robot:
            return
        if self.restarted_s is None:
            if self.ends[robot].state == rs.state:
                self._state_since.setdefault(robot, t_s)
            if robot in self._state_since and reached(t_s, self._state_since[robot] + rs.after_s):
                self.old_end = self.ends[robot]
                self._incarnation[robot] += 1
                self.ends[robot] = LinkEnd(robot, self.config,
                                           self._seed(robot, self._incarnation[robot]))
                self.restarted_s = t_s
                self._sync_at_s = t_s + rs.sync_delay_s
        if self._sync_at_s is not None and reached(t_s, self._sync_at_s):
            partner = Y2 if robot == Y1 else Y1
            self._heard(robot, self.ends[robot].sync(self.ends[partner].log(t_s), t_s), t_s)
            self._sync_at_s = None

    def _acting(self, robot: str) -> bool:
        """A restarted robot acts only once it has synced."""
        return not (self.restart is not None and self.restart.robot == robot
                    and self.restarted_s is not None and self._sync_at_s is not None)

    def _complete(self) -> bool:
        return (self.moved_s is not None and not self.ends[Y1].pending
                and not self.ends[Y2].pending)

    def run(self) -> Handover:
        for k in range(round(self.until_s * TICK_HZ) + 1):
            t_s = tick_s(k)
            first = self.order if self.order != "alternate" else (Y1 if k % 2 == 0 else Y2)
            for robot in (first, Y2 if first == Y1 else Y1):
                self.channel.release(t_s, self.ends)
                self._maybe_restart(robot, t_s)
                if self._acting(robot):
                    self._behave(robot, t_s)
                res = self.ends[robot].step(t_s)
                self._heard(robot, res.heard, t_s)
                if robot == Y2 and "left" in res.heard and "grasped" not in self._said(Y2):
                    self.violations.append(f"youbot2 heard 'left' at {t_s:.3f} s before it "
                                           "said 'grasped'")
                for msg in res.send:
                    self.channel.send(robot, msg, t_s, self.ends)
            if self.done_s is None and self._complete() and (
                    self.restart is None or self.restarted_s is not None):
                self.done_s = t_s
            if self.done_s is not None and reached(t_s, self.done_s + TAIL_S):
                break
        return self

    # -- what the tests read ------------------------------------------------------------
    def said_at(self, robot: str, word: str) -> list[float]:
        return [t for t, r, w in self.said_log if r == robot and w == word]

    def heard_at(self, robot: str, word: str) -> list[float]:
        return [t for t, r, _, w in self.heard_log if r == robot and w == word]

    def trace(self) -> list[tuple[float, str, str]]:
        return [(s.t_s, s.sender, s.msg.model_dump_json()) for s in self.channel.sent]


def assert_safe(h: Handover) -> None:
    """The invariants of every scenario, against the ground truth of the say() calls."""
    assert not h.violations, h.violations
    grasped_s = min(h.said_at(Y2, "grasped"), default=math.inf)
    if h.opened_s is not None:
        assert h.opened_s > grasped_s, "youbot1 opened before youbot2 said 'grasped'"
    for t in h.heard_at(Y1, "grasped"):
        assert t > grasped_s
    for t in h.said_at(Y1, "left"):
        assert h.opened_s is not None and t > h.opened_s > grasped_s
    for t in h.heard_at(Y2, "left"):
        assert t > grasped_s, "youbot2 heard 'left' before it said 'grasped'"
    if h.moved_s is not None:
        assert h.moved_s > min(h.said_at(Y1, "left"), default=math.inf)
    # a word is delivered only after a transmission of it, never in the tick it was stamped
    for t, robot, _, word in h.heard_log:
        sender = Y2 if robot == Y1 else Y1
        stamps = [s.msg.stamp for s in h.channel.words(sender, "word", word)]
        restored = h.restart is not None and h.restart.robot == robot
        assert restored or (stamps and min(stamps) < t), (robot, word, t)


def assert_complete(h: Handover) -> None:
    assert h.done_s is not None, "the handover did not complete"
    e1, e2 = h.ends[Y1], h.ends[Y2]
    assert e1.state == "left_said" and e2.state == "left_heard"
    assert [w.word for w in e1.said] == ["view"] * (len(e1.said) - 1) + ["left"]
    assert [w.word for w in e2.said] == ["grasped"]
    assert e1.acked("view") and e1.acked("left") and e2.acked("grasped")
    assert e1.pending == [] and e2.pending == []
    assert [w.word for w in e2.heard_words] == [w.word for w in e1.said]
    assert [w.word for w in e1.heard_words] == ["grasped"]


def assert_heard_once(h: Handover) -> None:
    """Each incarnation of each end hears each seq of its partner exactly once."""
    counts = Counter((r, inc, w) for _, r, inc, w in h.heard_log)
    views = sum(w.word == "view" for w in h.ends[Y1].said)  # distinct seqs
    for (_, _, word), n in counts.items():
        assert n == (views if word == "view" else 1), counts


def first_stamp(h: Handover, sender: str, word: str) -> float:
    return h.channel.words(sender, "word", word)[0].msg.stamp


# -- the clean run ----------------------------------------------------------------------------
CLEAN_SHAPE = [(Y1, "word", "view"), (Y2, "ack", "view"), (Y2, "word", "grasped"),
               (Y1, "ack", "grasped"), (Y1, "word", "left"), (Y2, "ack", "left")]


@pytest.mark.parametrize("order", [Y1, Y2, "alternate"])
def test_clean_run_in_order_acked_no_resends_at_exact_ticks(order):
    h = Handover(order=order).run()
    assert_complete(h)
    assert_safe(h)
    assert_heard_once(h)
    assert [(s.sender, s.msg.kind, s.msg.word) for s in h.channel.sent] == CLEAN_SHAPE
    e1, e2 = h.ends[Y1], h.ends[Y2]
    assert [(w.seq, w.word) for w in e1.said] == [(1, "view"), (2, "left")]
    assert [(w.seq, w.word) for w in e2.said] == [(1, "grasped")]
    # each word is handled exactly one tick after it was sent, whoever acts first
    assert h.said_at(Y1, "view") == [tick_s(30)]
    assert h.heard_at(Y2, "view") == [tick_s(31)]
    assert h.said_at(Y2, "grasped") == [tick_s(91)]  # 2 s after hearing 'view'
    assert h.heard_at(Y1, "grasped") == [tick_s(92)]
    assert h.opened_s == tick_s(93)  # the tick after 'grasped' was delivered
    assert h.said_at(Y1, "left") == [tick_s(123)]
    assert h.heard_at(Y2, "left") == [tick_s(124)]
    assert h.moved_s == tick_s(125)
    for s in h.channel.sent:
        assert s.msg.stamp == s.t_s
        if s.msg.kind == "ack":
            word = h.channel.words(None, "word", s.msg.word)[0].msg
            assert (s.msg.seq, s.msg.said_s) == (word.seq, word.said_s)
            assert s.msg.stamp == pytest.approx(word.stamp + DT_S)


def test_clean_run_identical_whoever_acts_first():
    traces = {o: Handover(order=o).run().trace() for o in (Y1, Y2, "alternate")}
    assert traces[Y1] == traces[Y2] == traces["alternate"]


# -- loss -------------------------------------------------------------------------------------
@pytest.mark.parametrize("index", range(len(CLEAN_SHAPE)))
def test_each_message_lost_once_is_recovered_by_a_resend(index):
    h = Handover(faults=(Fault("drop", index=index),)).run()
    assert_complete(h)
    assert_safe(h)
    assert_heard_once(h)
    lost = h.channel.sent[index]
    assert (lost.sender, lost.msg.kind, lost.msg.word) == CLEAN_SHAPE[index]
    # the word concerned: the lost one itself, or the one whose ack was lost
    word_sender = lost.sender if lost.msg.kind == "word" else (Y2 if lost.sender == Y1 else Y1)
    tx = h.channel.words(word_sender, "word", lost.msg.word)
    assert len(tx) == 2, "exactly one resend"
    assert tx[1].msg.stamp - tx[0].msg.stamp == pytest.approx(CLEAN.resend_s, abs=EPS_S)
    assert (tx[1].msg.seq, tx[1].msg.said_s) == (tx[0].msg.seq, tx[0].msg.said_s)
    acks = h.channel.words(None, "ack", lost.msg.word)
    assert len(acks) == (1 if lost.msg.kind == "word" else 2)  # a duplicate is acked too


def test_resend_every_resend_s_counted_in_ticks():
    """Sim time is k / 30 s: a resend period of 3 ticks must not slip to 4 by rounding."""
    y1 = LinkEnd(Y1, LinkConfig(resend_s=0.1), 1)
    y1.say("view", tick_s(0))
    sent = [k for k in range(3000) if y1.step(tick_s(k)).send]
    assert sent == list(range(0, 3000, 3))


def test_word_lost_every_time_for_a_while_is_resent_every_resend_s():
    cfg = LinkConfig(resend_s=0.5)
    faults = tuple(Fault("drop", sender=Y1, kind="word", word="view", nth=n) for n in (1, 2, 3))
    h = Handover(config=cfg, faults=faults).run()
    assert_complete(h)
    assert_safe(h)
    stamps = [s.msg.stamp for s in h.channel.words(Y1, "word", "view")]
    assert stamps == pytest.approx([1.0, 1.5, 2.0, 2.5])
    assert h.heard_at(Y2, "view") == [pytest.approx(2.5 + DT_S)]


# -- duplicates -------------------------------------------------------------------------------
def test_every_message_duplicated_each_word_heard_once():
    h = Handover(faults=(Fault("dup"),)).run()
    assert_complete(h)
    assert_safe(h)
    assert_heard_once(h)
    assert len(h.channel.words(kind="word")) == 3, "acks of duplicates stop no resend early"
    assert len(h.channel.words(kind="ack")) == 6, "every duplicate is acked"


# -- reordering -------------------------------------------------------------------------------
@pytest.mark.parametrize("index", range(len(CLEAN_SHAPE)))
def test_message_swapped_with_the_next_one_in_its_direction(index):
    h = Handover(faults=(Fault("swap", index=index),)).run()
    assert_complete(h)
    assert_safe(h)
    assert_heard_once(h)


def test_resend_overtakes_the_delayed_original():
    h = Handover(faults=(Fault("hold", sender=Y1, kind="word", word="view", nth=1,
                               hold_s=1.5),)).run()
    assert_complete(h)
    assert_safe(h)
    assert_heard_once(h)
    assert h.heard_at(Y2, "view") == [pytest.approx(2.0 + DT_S)]  # the resend at 2.0 s
    assert h.ends[Y2].heard_words[0].said_s == 1.0  # said_s survives the resend
    view_acks = h.channel.words(Y2, "ack", "view")
    assert [a.msg.stamp for a in view_acks] == pytest.approx([2.0 + DT_S, 2.5])


def test_left_arrives_before_a_delayed_view_retransmission():
    faults = (Fault("drop", sender=Y2, kind="ack", word="view", nth=1),
              Fault("hold", sender=Y1, kind="word", word="view", nth=2, hold_s=4.0))
    h = Handover(faults=faults).run()
    assert_complete(h)
    assert_safe(h)
    assert_heard_once(h)
    (left_s,) = h.heard_at(Y2, "left")
    assert left_s < 6.0
    late_acks = [a for a in h.channel.words(Y2, "ack", "view") if a.t_s >= 6.0]
    assert len(late_acks) == 1, "the stale view is acked, not heard"
    assert [w.word for w in h.ends[Y2].heard_words] == ["view", "left"]


def test_word_beyond_a_gap_waits_for_it_and_is_acked_only_when_delivered():
    y1, y2 = LinkEnd(Y1, CLEAN, 1), LinkEnd(Y2, CLEAN, 2)
    y1.say("view", 1.0)
    first = y1.step(1.0).send
    y1.say("view", 1.5)  # a recovery: presented anew before 'grasped' was heard
    second = [m for m in y1.step(1.5).send if m.seq == 2]
    assert [(m.seq, m.word) for m in first + second] == [(1, "view"), (2, "view")]
    y2.receive(second[0], 1.5)
    res = y2.step(1.6)
    assert res == StepResult(send=[], heard=[]), "seq 2 waits for seq 1, unacked"
    y2.receive(first[0], 1.6)
    res = y2.step(1.7)
    assert res.heard == ["view", "view"]
    assert [(m.kind, m.seq) for m in res.send] == [("ack", 1), ("ack", 2)]
    assert [w.seq for w in y2.heard_words] == [1, 2]


# -- delay past the resend timeout ------------------------------------------------------------
def test_word_held_past_the_timeout_arrives_as_a_duplicate():
    h = Handover(faults=(Fault("hold", sender=Y2, kind="word", word="grasped", nth=1,
                               hold_s=2.5),)).run()
    assert_complete(h)
    assert_safe(h)
    assert_heard_once(h)
    g0 = first_stamp(h, Y2, "grasped")
    assert h.heard_at(Y1, "grasped") == [pytest.approx(g0 + 1.0 + DT_S)]
    assert len(h.channel.words(Y1, "ack", "grasped")) == 2


def test_link_delay_longer_than_resend_s_duplicates_heard_once():
    cfg = LinkConfig(delay_s=1.5)
    h = Handover(config=cfg, seed=3).run()
    assert_complete(h)
    assert_safe(h)
    assert_heard_once(h)
    views = h.channel.words(Y1, "word", "view")
    assert len(views) >= 3, "resent while the ack was still in transit"
    assert len(h.channel.words(Y2, "ack", "view")) == len(views), "every copy acked"
    (heard_s,) = h.heard_at(Y2, "view")
    assert 1.0 + 1.5 <= heard_s <= 1.0 + 1.5 * 1.5 + DT_S


# -- random impairment ------------------------------------------------------------------------
RANDOM = LinkConfig(loss=0.3, delay_s=0.2)
RANDOM_BOUND_S = 30.0
"""With loss 0.3 a word needs k transmissions with probability 0.7 * 0.3**(k-1): three words
on a 4.1 s timeline passing within 30 s is all but certain, and the seeds are fixed."""


def test_random_impairment_completes_safely_over_many_seeds():
    worst_s, resends = 0.0, 0
    for seed in range(200):
        h = Handover(config=RANDOM, seed=seed).run()
        assert_complete(h)
        assert_safe(h)
        assert_heard_once(h)
        worst_s = max(worst_s, h.done_s)
        resends += len(h.channel.words(kind="word")) - 3
    assert worst_s <= RANDOM_BOUND_S
    assert resends > 100, "the impairment did drop messages"


def test_link_outage_loses_everything_in_its_window_then_the_handover_completes():
    # "view" at 1 s falls into the outage (0.9 to 6 s): every transmission of it, and every
    # other message arriving then, is lost; the resends after the outage get through.
    h = Handover(config=LinkConfig(outages=((0.9, 6.0),))).run()
    assert_complete(h)
    assert_safe(h)
    assert_heard_once(h)
    assert h.heard_at(Y2, "view") and min(h.heard_at(Y2, "view")) >= 6.0
    assert len(h.channel.words(Y1, word="view")) >= 5  # resent every resend_s meanwhile
    for bad in (((5.0, 5.0),), ((-1.0, 2.0),), ((1.0, math.inf),)):
        with pytest.raises(ValidationError):
            LinkConfig(outages=bad)


# -- restart by query -------------------------------------------------------------------------
STATES = [(Y1, s) for s in ("idle", "view_said", "grasped_heard", "left_said")] + [
    (Y2, s) for s in ("idle", "view_heard", "grasped_said", "left_heard")]


@pytest.mark.parametrize("sync_delay_s", [0.0, 0.4])
@pytest.mark.parametrize(("robot", "state"), STATES)
def test_peer_restarted_in_each_state_continues_without_repeating(robot, state, sync_delay_s):
    h = Handover(restart=Restart(robot, state, sync_delay_s=sync_delay_s)).run()
    assert h.restarted_s is not None
    assert_complete(h)
    assert_safe(h)
    assert_heard_once(h)
    for r, words in ((Y1, ["view", "left"]), (Y2, ["grasped"])):
        assert sorted(w for _, s, w in h.said_log if s == r) == sorted(words), "no repeat"
    assert h.ends[robot] is not h.old_end
    # the new end took over the old one's record: same seqs, same said_s
    assert h.ends[robot].said[: len(h.old_end.said)] == h.old_end.said
    assert h.ends[robot].heard_words[: len(h.old_end.heard_words)] == h.old_end.heard_words
    # no word of the restarted robot was transmitted twice
    words = [(s.msg.seq, s.msg.word) for s in h.channel.words(robot)]
    assert len(words) == len(set(words))


@pytest.mark.parametrize(("robot", "state"), STATES)
def test_restart_under_random_impairment_completes_safely(robot, state):
    for seed in range(15):
        h = Handover(config=RANDOM, seed=seed,
                     restart=Restart(robot, state, after_s=0.3, sync_delay_s=0.4)).run()
        assert h.restarted_s is not None
        assert_complete(h)
        assert_safe(h)
        assert_heard_once(h)
        assert h.done_s <= RANDOM_BOUND_S


def test_sync_restores_a_restarted_youbot2():
    log = LinkLog(stamp=5.0, robot=Y1,
                  said=[SaidWord(seq=1, word="view", said_s=1.0),
                        SaidWord(seq=2, word="left", said_s=4.1)],
                  heard=[SaidWord(seq=1, word="grasped", said_s=3.0)])
    y2 = LinkEnd(Y2, CLEAN, 2)
    assert y2.sync(log, 5.0) == ["view", "left"]
    assert y2.state == "left_heard" and y2.may_move_away()
    assert y2.said == [SaidWord(seq=1, word="grasped", said_s=3.0)] and y2.pending == []
    res = y2.step(5.0 + DT_S)
    assert res.heard == []
    assert [(m.kind, m.seq, m.word) for m in res.send] == [("ack", 1, "view"), ("ack", 2, "left")]
    assert y2.step(9.0).send == [], "grasped is not said again"
    with pytest.raises(ProtocolError):
        y2.say("grasped", 9.0)


def test_sync_restores_a_restarted_youbot1_and_its_seq_continues():
    log = LinkLog(stamp=3.5, robot=Y2, said=[SaidWord(seq=1, word="grasped", said_s=3.0)],
                  heard=[SaidWord(seq=1, word="view", said_s=1.0)])
    y1 = LinkEnd(Y1, CLEAN, 1)
    assert y1.sync(log, 3.5) == ["grasped"]
    assert y1.state == "grasped_heard" and y1.may_open() and y1.acked("view")
    y1.say("left", 4.0)
    sent = y1.step(4.0).send
    assert [(m.kind, m.seq, m.word) for m in sent] == [("ack", 1, "grasped"), ("word", 2, "left")]
    assert y1.log(4.0).said == [SaidWord(seq=1, word="view", said_s=1.0),
                                SaidWord(seq=2, word="left", said_s=4.0)]


def test_unsynced_restart_holds_words_out_of_turn():
    """A restarted youbot2 that has not synced gets 'left' before it knows it said 'grasped':
    the word waits, unacked, and is delivered after sync."""
    y2 = LinkEnd(Y2, CLEAN, 2)
    y2.receive(LinkWord(stamp=4.0, kind="word", seq=1, word="view", said_s=1.0), 4.0)
    y2.receive(LinkWord(stamp=4.0, kind="word", seq=2, word="left", said_s=4.0), 4.0)
    res = y2.step(4.1)
    assert res.heard == ["view"] and [m.seq for m in res.send] == [1]
    assert not y2.may_move_away()
    log = LinkLog(stamp=4.2, robot=Y1, said=[], heard=[SaidWord(seq=1, word="grasped",
                                                               said_s=3.0)])
    assert y2.sync(log, 4.2) == ["left"]
    assert y2.may_move_away()


def test_sync_rejects_the_wrong_robot_or_a_contradicting_log():
    y1 = LinkEnd(Y1, CLEAN, 1)
    own = LinkLog(stamp=0.0, robot=Y1, said=[], heard=[])
    with pytest.raises(ValueError, match="youbot2's log"):
        y1.sync(own, 0.0)
    y1.say("view", 1.0)
    before = copy.deepcopy(y1)
    bad = LinkLog(stamp=2.0, robot=Y2, said=[], heard=[SaidWord(seq=1, word="left", said_s=1.0)])
    with pytest.raises(ValueError):
        y1.sync(bad, 2.0)
    gap = LinkLog(stamp=2.0, robot=Y2, said=[SaidWord(seq=2, word="grasped", said_s=1.0)],
                  heard=[])
    with pytest.raises(ValueError, match="numbered"):
        y1.sync(gap, 2.0)
    assert_unchanged(before, y1, 2.0)


# -- rule violations --------------------------------------------------------------------------
def assert_unchanged(before: LinkEnd, after: LinkEnd, now_s: float) -> None:
    assert after.said == before.said and after.heard_words == before.heard_words
    assert after.pending == before.pending and after.state == before.state
    assert after.step(now_s) == before.step(now_s)


@pytest.mark.parametrize(("robot", "setup", "word"), [
    (Y1, [], "grasped"),  # the partner's word
    (Y2, [], "view"),
    (Y2, [], "left"),
    (Y1, [], "left"),  # before 'grasped' was heard
    (Y1, ["view"], "left"),
    (Y2, [], "grasped"),  # before 'view' was heard
    (Y2, ["<view"], "grasped!"),  # twice
    (Y1, ["view", "<grasped", "left"], "left"),
    (Y1, ["view", "<grasped"], "view"),  # 'view' again after 'grasped'
    (Y1, [], "hello"),
])
def test_rule_violations_raise_and_change_nothing(robot, setup, word):
    end = LinkEnd(robot, CLEAN, 7)
    t_s = 1.0
    for w in setup:  # "<w": hear w from the partner first
        if w.startswith("<"):
            end.receive(LinkWord(stamp=t_s, kind="word", seq=1, word=w[1:], said_s=t_s), t_s)
        else:
            end.say(w, t_s)
        t_s += DT_S
        end.step(t_s)
    if word.endswith("!"):
        word = word[:-1]
        end.say(word, t_s)
        end.step(t_s)
    before = copy.deepcopy(end)
    with pytest.raises(ProtocolError):
        end.say(word, t_s + DT_S)
    assert_unchanged(before, end, t_s + 2 * DT_S)


def test_view_may_be_said_again_until_grasped_is_heard():
    y1 = LinkEnd(Y1, CLEAN, 1)
    y1.say("view", 1.0)
    y1.say("view", 2.0)
    assert [(w.seq, w.word) for w in y1.said] == [(1, "view"), (2, "view")]
    assert y1.state == "view_said" and len(y1.pending) == 2


def test_received_messages_the_partner_cannot_send_raise_and_draw_nothing():
    cfg = LinkConfig(loss=0.5, delay_s=0.3)
    a, b = LinkEnd(Y2, cfg, 11), LinkEnd(Y2, cfg, 11)
    with pytest.raises(ProtocolError):
        a.receive(LinkWord(stamp=1.0, kind="word", seq=1, word="grasped", said_s=1.0), 1.0)
    with pytest.raises(ProtocolError):
        a.receive(LinkWord(stamp=1.0, kind="ack", seq=1, word="view", said_s=1.0), 1.0)
    for end in (a, b):
        for k in range(20):
            end.receive(LinkWord(stamp=1.0 + k, kind="word", seq=1, word="view", said_s=1.0),
                        1.0 + k)
    assert [a.step(tick_s(k)) for k in range(900)] == [b.step(tick_s(k)) for k in range(900)]


def test_acks_of_unknown_seqs_or_other_words_are_ignored():
    y1 = LinkEnd(Y1, CLEAN, 1)
    y1.say("view", 1.0)
    y1.step(1.0)
    y1.receive(LinkWord(stamp=1.0, kind="ack", seq=5, word="view", said_s=1.0), 1.0)
    y1.receive(LinkWord(stamp=1.0, kind="ack", seq=1, word="left", said_s=1.0), 1.0)
    assert y1.step(1.5).send == [] and not y1.acked("view")
    assert [m.seq for m in y1.step(2.0).send] == [1], "still resent"
    y1.receive(LinkWord(stamp=2.0, kind="ack", seq=1, word="view", said_s=1.0), 2.0)
    y1.step(2.1)
    assert y1.acked("view") and y1.pending == [] and y1.step(9.0).send == []


def test_safety_helpers_belong_to_one_robot_each():
    y1, y2 = LinkEnd(Y1, CLEAN, 1), LinkEnd(Y2, CLEAN, 2)
    assert not y1.may_open() and not y2.may_move_away()
    with pytest.raises(ProtocolError):
        y2.may_open()
    with pytest.raises(ProtocolError):
        y1.may_move_away()
    with pytest.raises(ValueError):
        LinkEnd("youbot3", CLEAN, 0)
    with pytest.raises(ValueError):
        y1.has_heard("hello")


@pytest.mark.parametrize("bad", [
    {"resend_s": 0.0}, {"resend_s": -1.0}, {"resend_s": math.nan}, {"resend_s": math.inf},
    {"loss": -0.1}, {"loss": 1.0}, {"loss": math.nan},
    {"delay_s": -0.01}, {"delay_s": math.inf}, {"jitter_s": 0.1},
])
def test_bad_link_config_is_refused(bad):
    with pytest.raises(ValidationError) as err:
        LinkConfig(**bad)
    assert next(iter(bad)) in str(err.value)


def test_link_config_defaults_and_frozen():
    cfg = LinkConfig()
    assert (cfg.resend_s, cfg.loss, cfg.delay_s) == (1.0, 0.0, 0.0)
    with pytest.raises(ValidationError):
        cfg.loss = 0.5


# -- determinism ------------------------------------------------------------------------------
@pytest.mark.parametrize("order", [Y1, Y2, "alternate"])
def test_same_seed_same_trace_whoever_acts_first(order):
    ref = Handover(config=RANDOM, seed=7).run().trace()
    assert Handover(config=RANDOM, seed=7, order=order).run().trace() == ref
    assert Handover(config=RANDOM, seed=8).run().trace() != ref


def test_never_delivered_in_the_step_of_its_stamp():
    y2 = LinkEnd(Y2, CLEAN, 2)
    y2.receive(LinkWord(stamp=1.0, kind="word", seq=1, word="view", said_s=1.0), 1.0)
    assert y2.step(0.9) == StepResult()
    assert y2.step(1.0) == StepResult(), "not in the tick it was said in"
    res = y2.step(1.0 + DT_S)
    assert res.heard == ["view"]
    assert res.send == [LinkWord(stamp=1.0 + DT_S, kind="ack", seq=1, word="view", said_s=1.0)]


def test_delay_and_jitter_bound_the_delivery_time():
    cfg = LinkConfig(delay_s=0.3)
    seen: set[float] = set()
    for seed in range(20):
        y2 = LinkEnd(Y2, cfg, seed)
        y2.receive(LinkWord(stamp=1.0, kind="word", seq=1, word="view", said_s=1.0), 1.0)
        heard_s = next(tick_s(k) for k in range(200) if y2.step(tick_s(k)).heard)
        assert 1.3 <= heard_s < 1.45 + DT_S
        seen.add(heard_s)
    assert len(seen) >= 3, "the jitter spreads the delivery over several ticks"
    late = LinkEnd(Y2, cfg, 0)  # arrives after its due time: delivered on arrival
    late.receive(LinkWord(stamp=1.0, kind="word", seq=1, word="view", said_s=1.0), 2.0)
    assert late.step(2.0).heard == ["view"]


def test_word_arriving_before_the_restarted_end_synced_waits_for_the_sync():
    h = Handover(restart=Restart(Y2, "grasped_said", after_s=0.9, sync_delay_s=0.4)).run()
    assert_complete(h)
    assert_safe(h)
    assert_heard_once(h)
    sync_s = h.restarted_s + 0.4
    (left_said_s,) = h.said_at(Y1, "left")
    assert h.restarted_s < left_said_s < sync_s, "'left' reached the end before its sync"
    assert h.heard_at(Y2, "left") == [pytest.approx(sync_s)]
    assert len(h.channel.words(Y2, "ack", "left")) == 1, "acked only once heard"


def test_a_grasped_said_before_view_cannot_be_true_is_refused_and_the_real_one_heard():
    """A forged early ``grasped`` (seq 1, said before youbot1 said ``view``) reached youbot1: it
    used to be held, then consumed unheard once youbot1 said ``view``, so that youbot2's real
    ``grasped`` later counted as a duplicate and youbot1 never opened. It is refused (not
    acked, counted), and the real one, under the same seq, is heard."""
    y1 = LinkEnd("youbot1", CLEAN, seed=0)
    y1.receive(LinkWord(stamp=0.9, kind="word", seq=1, word="grasped", said_s=0.9), 1.0)
    assert y1.step(1.1).heard == []  # held: youbot1 has not said view
    y1.say("view", 2.0)
    r = y1.step(2.1)
    assert r.heard == [] and y1.refused == 1 and not y1.has_heard("grasped")
    assert [m.kind for m in r.send] == ["word"]  # its view goes out; no ack of the forgery
    y1.receive(LinkWord(stamp=3.0, kind="word", seq=1, word="grasped", said_s=3.0), 3.0)
    r = y1.step(3.1)
    assert r.heard == ["grasped"] and y1.may_open()
    assert [(m.kind, m.word) for m in r.send] == [("ack", "grasped"), ("word", "view")]
