"""The three-word handover protocol: one pure state machine per robot's end of the link.

The words
    ``view``    youbot1 -> youbot2: "I hold the cylinder out where you can see it".
    ``grasped`` youbot2 -> youbot1: "I hold it too": only now may youbot1 open its gripper.
    ``left``    youbot1 -> youbot2: "I have let go and backed off": only now may youbot2 move away.
A robot may say only its own words, each in its turn: youbot2 says ``grasped`` after it heard
``view``; youbot1 says ``left`` after it heard ``grasped``. Each word is said once, except that
youbot1 may say ``view`` again (a new seq) as long as it has not heard ``grasped``: after a
recovery (it lost the cylinder or youbot2 and presents it anew). :meth:`LinkEnd.say` raises
:class:`ProtocolError` for anything else and changes nothing.

Sequence numbers, acknowledgements, resends
    Each robot numbers its own words 1, 2, ... (youbot1: ``view`` = 1, ``left`` = 2 normally).
    The receiver acknowledges every word it delivers, duplicates included (an ack echoes ``seq``
    and ``word``). The sender sends a word at the first step after it was said and again every
    ``resend_s`` of sim time until the ack comes; a resend keeps ``seq`` and ``said_s`` and
    carries a new ``stamp``. An ack for a seq never said is ignored.

Duplicates and reordering
    Words are delivered to the robot exactly once each, in the sender's seq order: a word
    whose seq lies beyond a gap waits until the gap fills; a word already delivered is dropped
    (and acked again). A word is also held back while its precondition at this end is unmet
    (youbot1 hears ``grasped`` only once it has said ``view``; youbot2 hears ``left`` only once
    it has said ``grasped``), which matters only for a restarted end that has not synced yet.
    An ack means "delivered", never merely "arrived": a buffered or held word is not acked, so
    the partner keeps resending it, and the heard list of :meth:`LinkEnd.log` is exactly the
    set of words acked. A word that reuses a delivered seq with a different word (a partner
    restarted without syncing) is neither delivered nor acked: the handover stalls visibly
    rather than lying.

Determinism rule
    In lockstep both robots act at the same sim tick, in either order. A message is delivered
    only at a step with ``now_s > msg.stamp`` (and not before its impaired due time), so a word
    said at tick k is handled at tick k + 1 at the earliest, whether it arrived before the
    receiver acted at tick k or after: the run does not depend on which robot acted first.

Impairment on receive
    Loss and delay (:class:`LinkConfig`) are applied when a message is received, as if in
    transit: it is dropped with probability ``loss``, else due at ``msg.stamp + delay_s +
    jitter`` with ``jitter`` uniform in [0, ``delay_s`` / 2] (so messages can overtake each
    other), or on arrival if it arrives later than that. The random draws come from
    ``random.Random(seed)``, two per received message in arrival order, so the same seed and
    the same arrivals give the same run.

Restart by query
    Each end answers queries with :meth:`LinkEnd.log`: what it said and what it heard. A
    restarted robot builds a fresh :class:`LinkEnd` and calls :meth:`LinkEnd.sync` with its
    partner's log before it says anything: the partner's words become heard (and are acked),
    and the words of mine the partner heard are restored as said and acknowledged, so they are
    not said again and my next seq continues after them. A word I said that the partner had
    not heard when I restarted is forgotten; the state then calls for saying it again.

Safety of the object
    youbot1 opens its gripper only when :meth:`LinkEnd.may_open` is True (``grasped`` heard);
    youbot2 moves away with the cylinder only when :meth:`LinkEnd.may_move_away` is True
    (``left`` heard). Since ``left`` needs ``grasped`` heard and youbot2 hears ``left`` only
    after it said ``grasped``, the cylinder is always held by at least one gripper.

The object does no I/O and reads no clock: the servo's adapter passes in the messages and the
sim time, and publishes what :meth:`LinkEnd.step` returns. In each tick the robot says what it
decided, then steps: the words said go out in that step, and the words heard inform the next
tick's decisions.
"""

from __future__ import annotations

import argparse
import math
import random
from dataclasses import dataclass, field
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from .keys import ROBOTS, check_robot
from .messages import LinkLog, LinkWord, SaidWord, Word

__all__ = ["LinkConfig", "LinkEnd", "LinkState", "ProtocolError", "StepResult",
           "add_link_arguments", "link_fault_args", "parse_outage"]

WORDS: tuple[Word, ...] = ("view", "grasped", "left")
"""Every handover word, in the order of the handover."""

_OWN_WORDS: dict[str, tuple[Word, ...]] = {"youbot1": ("view", "left"), "youbot2": ("grasped",)}
"""The words each robot may say."""

_HEARD_AFTER_SAID: dict[Word, Word] = {"grasped": "view", "left": "grasped"}
"""A word is delivered only once the receiver has said the word it answers."""

JITTER_FRACTION = 0.5
"""Jitter is uniform in [0, JITTER_FRACTION * delay_s]."""

_TIME_EPS_S = 1e-9
"""Tolerance on resend intervals, so that 30 ticks of 1/30 s count as 1.0 s."""

LinkState = Literal[
    "idle", "view_said", "grasped_heard", "left_said",  # youbot1
    "view_heard", "grasped_said", "left_heard",  # youbot2
]


class ProtocolError(Exception):
    """A word said out of turn, twice, or by the wrong robot (or received from the wrong one)."""


class LinkConfig(BaseModel):
    """The link's timing and the impairment of the channel, in sim time."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    resend_s: float = Field(default=1.0, gt=0.0, allow_inf_nan=False)
    """Resend an unacknowledged word after this much sim time since its last transmission, s."""
    loss: float = Field(default=0.0, ge=0.0, lt=1.0, allow_inf_nan=False)
    """Probability that a message in transit is dropped, in [0, 1)."""
    delay_s: float = Field(default=0.0, ge=0.0, allow_inf_nan=False)
    """Transit delay of every message, s, plus a jitter uniform in [0, delay_s / 2]."""
    seed: int = Field(default=0, ge=0, le=2**31 - 1, strict=True)
    """Seeds the impairment's draws (with the robot: each end draws its own), so that a run
    with the same seed loses and delays the same messages."""
    outages: tuple[tuple[float, float], ...] = ()
    """Sim-time windows (start_s, end_s) in which every arriving message is lost: the link
    down (``--link-outage T+D``, eval's ``--fault drop-link@T+D``)."""

    @field_validator("outages")
    @classmethod
    def _windows(cls, v: tuple[tuple[float, float], ...]) -> tuple[tuple[float, float], ...]:
        for a, b in v:
            if not (math.isfinite(a) and math.isfinite(b) and 0.0 <= a < b):
                raise ValueError(f"a link outage must be 0 <= start < end (s), got ({a}, {b})")
        return v


@dataclass(frozen=True)
class StepResult:
    """What one :meth:`LinkEnd.step` gives the robot."""

    send: list[LinkWord] = field(default_factory=list)
    """Messages to publish now: acks first, then first transmissions and resends of words."""
    heard: list[str] = field(default_factory=list)
    """Words newly delivered to the robot, each once, in the partner's seq order."""


@dataclass
class _Said:
    seq: int
    word: Word
    said_s: float
    acked: bool = False
    last_sent_s: float | None = None
    """Stamp of the last transmission, None until the first one."""

    def public(self) -> SaidWord:
        return SaidWord(seq=self.seq, word=self.word, said_s=self.said_s)


@dataclass(frozen=True)
class _InTransit:
    due_s: float
    arrival: int
    msg: LinkWord


class LinkEnd:
    """One robot's end of the link: what it said, what it heard, what is still in transit."""

    def __init__(self, me: str, config: LinkConfig, seed: int) -> None:
        self._me = check_robot(me)
        self._partner = ROBOTS[1 - ROBOTS.index(me)]
        if not isinstance(config, LinkConfig):
            raise TypeError(f"config must be a LinkConfig, not {type(config).__name__}")
        self._config = config
        self._rng = random.Random(seed)
        self._said: list[_Said] = []
        self._heard: list[SaidWord] = []
        self._waiting: dict[int, SaidWord] = {}  # partner's words arrived, not yet delivered
        self._transit: list[_InTransit] = []
        self._arrivals = 0
        self._acks_due: list[SaidWord] = []  # heard by sync, acked at the next step
        self.refused: int = 0
        """Words dropped because they cannot be true: said (by their own ``said_s``) before
        the word of mine they answer (e.g. a ``grasped`` said before my ``view``)."""

    # -- identity -------------------------------------------------------------------------
    @property
    def me(self) -> str:
        return self._me

    @property
    def partner(self) -> str:
        return self._partner

    @property
    def config(self) -> LinkConfig:
        return self._config

    # -- saying ---------------------------------------------------------------------------
    def say(self, word: str, now_s: float) -> None:
        """Say ``word`` at sim time ``now_s``; it goes out at the next :meth:`step`.

        Raises :class:`ProtocolError`, changing nothing, when the word is not this robot's,
        is out of turn, or was said before (youbot1's ``view`` excepted until it hears
        ``grasped``: a recovery presents the cylinder anew, under a new seq).
        """
        if word not in WORDS:
            raise ProtocolError(f"unknown word {word!r}: expected one of {', '.join(WORDS)}")
        if word not in _OWN_WORDS[self._me]:
            raise ProtocolError(f"{self._me} may not say {word!r}: it is {self._partner}'s word")
        if not (math.isfinite(now_s) and now_s >= 0.0):
            raise ValueError(f"now_s must be a finite sim time >= 0, got {now_s}")
        said = {s.word for s in self._said}
        if word == "view":
            if self.has_heard("grasped"):
                raise ProtocolError("youbot1 may not say 'view' after it heard 'grasped'")
        elif word in said:
            raise ProtocolError(f"{self._me} already said {word!r}")
        elif word == "grasped" and not self.has_heard("view"):
            raise ProtocolError("youbot2 may say 'grasped' only after it heard 'view'")
        elif word == "left":
            if not self.has_heard("grasped"):
                raise ProtocolError("youbot1 may say 'left' only after it heard 'grasped'")
            if "view" not in said:
                raise ProtocolError("youbot1 has not said 'view' (a restarted end must sync first)")
        self._said.append(_Said(seq=len(self._said) + 1, word=word, said_s=float(now_s)))

    # -- receiving ------------------------------------------------------------------------
    def receive(self, msg: LinkWord, now_s: float) -> None:
        """A message from the partner arrived at sim time ``now_s``; it passes the channel's
        impairment and is delivered by a later :meth:`step`.

        Raises :class:`ProtocolError`, drawing nothing and changing nothing, for a word that
        is not the partner's or an ack of a word that is not mine.
        """
        if msg.kind == "word" and msg.word not in _OWN_WORDS[self._partner]:
            raise ProtocolError(f"{self._partner} cannot say {msg.word!r}")
        if msg.kind == "ack" and msg.word not in _OWN_WORDS[self._me]:
            raise ProtocolError(f"an ack of {msg.word!r}, which {self._me} never says")
        u_loss, u_jitter = self._rng.random(), self._rng.random()  # always two: a fixed stream
        self._arrivals += 1
        if u_loss < self._config.loss or any(a <= now_s < b for a, b in self._config.outages):
            return
        delay_s = self._config.delay_s * (1.0 + JITTER_FRACTION * u_jitter)
        due_s = max(msg.stamp + delay_s, now_s)
        self._transit.append(_InTransit(due_s=due_s, arrival=self._arrivals, msg=msg))

    def step(self, now_s: float) -> StepResult:
        """Advance to sim time ``now_s``: deliver what is due, and say what to publish."""
        send = [self._ack(w, now_s) for w in self._acks_due]
        self._acks_due = []
        heard: list[str] = []
        due: list[_InTransit] = []
        later: list[_InTransit] = []
        for t in self._transit:
            (due if now_s > t.msg.stamp and now_s >= t.due_s else later).append(t)
        self._transit = later
        for t in sorted(due, key=lambda t: (t.due_s, t.arrival)):
            msg = t.msg
            if msg.kind == "ack":
                mine = self._find_said(msg.seq)
                if mine is not None and mine.word == msg.word:
                    mine.acked = True
                continue
            word = SaidWord(seq=msg.seq, word=msg.word, said_s=msg.said_s)
            if word.seq <= len(self._heard):
                if self._heard[word.seq - 1].word == word.word:
                    send.append(self._ack(self._heard[word.seq - 1], now_s))  # duplicate
                continue  # else a conflicting seq: neither heard nor acked
            self._waiting.setdefault(word.seq, word)
            self._deliver_into(heard, send, now_s)  # so a copy in this step is a duplicate
        self._deliver_into(heard, send, now_s)  # words held until a word I said since
        resend_s = self._config.resend_s - _TIME_EPS_S
        for s in self._said:
            if s.acked:
                continue
            if s.last_sent_s is None or now_s - s.last_sent_s >= resend_s:
                send.append(LinkWord(stamp=now_s, kind="word", seq=s.seq, word=s.word,
                                     said_s=s.said_s))
                s.last_sent_s = now_s
        return StepResult(send=send, heard=heard)

    # -- what the robot knows -------------------------------------------------------------
    @property
    def said(self) -> list[SaidWord]:
        """Every word I said (or restored by :meth:`sync`), in seq order."""
        return [s.public() for s in self._said]

    @property
    def heard_words(self) -> list[SaidWord]:
        """Every word of the partner delivered to me, in seq order."""
        return list(self._heard)

    @property
    def pending(self) -> list[SaidWord]:
        """My words not yet acknowledged: they are resent every ``resend_s``."""
        return [s.public() for s in self._said if not s.acked]

    def acked(self, word: str) -> bool:
        """True iff I said ``word`` and its latest saying has been acknowledged."""
        _check_word(word)
        latest = [s for s in self._said if s.word == word]
        return bool(latest) and latest[-1].acked

    def has_heard(self, word: str) -> bool:
        """True iff ``word`` has been delivered to me."""
        _check_word(word)
        return any(w.word == word for w in self._heard)

    @property
    def state(self) -> LinkState:
        """youbot1: idle, view_said, grasped_heard, left_said; youbot2: idle, view_heard,
        grasped_said, left_heard."""
        said = {s.word for s in self._said}
        if self._me == "youbot1":
            if "left" in said:
                return "left_said"
            if self.has_heard("grasped"):
                return "grasped_heard"
            return "view_said" if "view" in said else "idle"
        if self.has_heard("left"):
            return "left_heard"
        if "grasped" in said:
            return "grasped_said"
        return "view_heard" if self.has_heard("view") else "idle"

    def may_open(self) -> bool:
        """youbot1 only: True iff ``grasped`` has been heard, so its gripper may open."""
        if self._me != "youbot1":
            raise ProtocolError("may_open is youbot1's question: youbot2 never hands over")
        return self.has_heard("grasped")

    def may_move_away(self) -> bool:
        """youbot2 only: True iff ``left`` has been heard, so it may carry the cylinder off."""
        if self._me != "youbot2":
            raise ProtocolError("may_move_away is youbot2's question")
        return self.has_heard("left")

    # -- restart by query -----------------------------------------------------------------
    def log(self, now_s: float) -> LinkLog:
        """My answer to a restarted partner's query: all I said and all I heard, in order."""
        return LinkLog(stamp=now_s, robot=self._me, said=self.said, heard=self.heard_words)

    def sync(self, partner_log: LinkLog, now_s: float) -> list[str]:
        """Learn the handover's state from the partner's :meth:`log`; for a restarted end.

        The words of mine the partner heard are restored as said and acknowledged; the
        partner's words are delivered now (returned, newly heard ones, in order) and acked at
        the next step. Raises ``ValueError``, changing nothing, for a log of the wrong robot or
        one that contradicts what this end already holds.
        """
        if partner_log.robot != self._partner:
            raise ValueError(f"{self._me} syncs from {self._partner}'s log, "
                             f"not {partner_log.robot}'s")
        _check_log_words(partner_log.heard, self._me, "heard")
        _check_log_words(partner_log.said, self._partner, "said")
        for w in partner_log.heard:
            if w.seq <= len(self._said) and self._said[w.seq - 1].word != w.word:
                raise ValueError(f"{self._partner} heard {w.word!r} as seq {w.seq}, but "
                                 f"{self._me} said {self._said[w.seq - 1].word!r} as it")
        for w in partner_log.said:
            if w.seq <= len(self._heard) and self._heard[w.seq - 1].word != w.word:
                raise ValueError(f"{self._partner} said {w.word!r} as seq {w.seq}, but "
                                 f"{self._me} heard {self._heard[w.seq - 1].word!r} as it")
        for w in partner_log.heard:
            if w.seq <= len(self._said):
                self._said[w.seq - 1].acked = True
            else:
                self._said.append(_Said(seq=w.seq, word=w.word, said_s=w.said_s, acked=True))
        for w in partner_log.said:
            if w.seq > len(self._heard):
                self._waiting[w.seq] = w
        heard = self._deliver()
        self._acks_due.extend(heard)
        return [w.word for w in heard]

    # -- internals ------------------------------------------------------------------------
    def _find_said(self, seq: int) -> _Said | None:
        return self._said[seq - 1] if 1 <= seq <= len(self._said) else None

    def _deliver_into(self, heard: list[str], send: list[LinkWord], now_s: float) -> None:
        for w in self._deliver():
            heard.append(w.word)
            send.append(self._ack(w, now_s))

    def _deliver(self) -> list[SaidWord]:
        """Move waiting words to heard while the next seq is there and its turn has come; drop
        (unacked, counted in :attr:`refused`) one said before the word of mine it answers: it
        cannot be true, and the partner's real word, under the same seq, still can be heard."""
        out: list[SaidWord] = []
        first_said = {}
        for s in self._said:
            first_said.setdefault(s.word, s.said_s)
        while (w := self._waiting.get(len(self._heard) + 1)) is not None:
            needs = _HEARD_AFTER_SAID.get(w.word)
            if needs is not None and needs not in first_said:
                break
            del self._waiting[w.seq]
            if needs is not None and w.said_s < first_said[needs] - _TIME_EPS_S:
                self.refused += 1
                continue
            self._heard.append(w)
            out.append(w)
        return out

    @staticmethod
    def _ack(w: SaidWord, now_s: float) -> LinkWord:
        return LinkWord(stamp=now_s, kind="ack", seq=w.seq, word=w.word, said_s=w.said_s)


def _check_word(word: str) -> None:
    if word not in WORDS:
        raise ValueError(f"unknown word {word!r}: expected one of {', '.join(WORDS)}")


def _check_log_words(words: list[SaidWord], sayer: str, what: str) -> None:
    for i, w in enumerate(words, start=1):
        if w.seq != i:
            raise ValueError(f"log's {what} list is not numbered 1, 2, ...: seq {w.seq} at {i}")
        if w.word not in _OWN_WORDS[sayer]:
            raise ValueError(f"log's {what} list holds {w.word!r}, which {sayer} never says")


# -- the link's impairment flags, as the launcher passes them and the servo takes them ---------
def link_fault_args(loss: float, delay_s: float, seed: int = 0) -> tuple[str, ...]:
    """``("--link-loss", P, "--link-delay", S, "--link-seed", N)`` for a servo, ``()`` when
    loss and delay are both zero.

    Raises ``ValueError`` unless ``0 <= loss < 1``, ``delay_s >= 0`` (finite) and ``seed`` is
    a whole number in [0, 2^31 - 1]."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= 2**31 - 1:
        raise ValueError(f"--link-seed must be a whole number in [0, 2^31 - 1], got {seed!r}")
    if not 0.0 <= loss < 1.0:
        raise ValueError(f"--link-loss must be a probability in [0, 1), got {loss!r}")
    if not (math.isfinite(delay_s) and delay_s >= 0.0):
        raise ValueError(f"--link-delay must be a finite number of seconds >= 0, got {delay_s!r}")
    if loss == 0.0 and delay_s == 0.0:
        return ()
    return ("--link-loss", repr(float(loss)), "--link-delay", repr(float(delay_s)),
            "--link-seed", str(seed))


def parse_outage(text: str) -> tuple[float, float]:
    """``T+D`` (s of sim time) -> the window (T, T + D); ValueError unless T >= 0, D > 0."""
    start, plus, length = text.partition("+")
    try:
        a, d = float(start), float(length) if plus else math.nan
    except ValueError:
        a = d = math.nan
    if not (math.isfinite(a) and math.isfinite(d) and a >= 0.0 and d > 0.0):
        raise ValueError(f"--link-outage must be T+D with T >= 0 and D > 0 s, got {text!r}")
    return a, a + d


def add_link_arguments(p: argparse._ActionsContainer, *, to_servos: bool = True,
                       seed_flag: bool = True) -> None:
    """``--link-loss P`` and ``--link-delay S`` on parser or group ``p``: passed on to the
    servos (``up``, ``eval``), or, ``to_servos=False``, the servo's own."""
    on = "; passed to the servos" if to_servos else ""
    p.add_argument("--link-loss", type=float, default=0.0, metavar="P",
                   help="probability that a message on the link between the robots is lost, "
                        f"0 <= P < 1{on} (default %(default)s)")
    p.add_argument("--link-delay", type=float, default=0.0, metavar="S",
                   help="delay of every message on the link between the robots, s >= 0 of sim "
                        f"time, plus up to S/2 of jitter{on} (default %(default)s)")
    if seed_flag:  # (eval seeds each episode's link with the episode's seed)
        p.add_argument("--link-seed", type=int, default=0, metavar="N",
                       help="seeds which messages the impaired link loses and how long each "
                            f"is delayed{on} (default %(default)s)")
    if not to_servos:  # (eval's --fault drop-link@T+D gives it to both servos)
        p.add_argument("--link-outage", action="append", default=[], metavar="T+D",
                       help="the link is down from sim time T for D s: every message arriving "
                            "then is lost (repeatable)")
