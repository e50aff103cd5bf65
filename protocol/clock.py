"""How the sim clock may move, as every process that follows it checks.

The sim's clock (``coop/sim/clock``, :class:`protocol.messages.Clock`) moves forward one tick
at a time; a process may miss a few (realtime, a slow consumer), and a reset starts the next
episode at tick 0. A clock that jumps further (a tick far ahead, an episode skipped or gone
back) is not the sim's: :class:`ClockFollower` refuses it, and the process counts it as an
invalid message and goes on with the clock it had.
"""

from __future__ import annotations

from protocol.messages import Clock

MAX_TICK_STEP = 300
"""The most ticks a clock may move forward at once (10 s at 30 Hz: missed clocks)."""


class ClockFollower:
    """The latest accepted clock; :meth:`check` says why a new one cannot be the sim's."""

    def __init__(self) -> None:
        self.latest: Clock | None = None
        self._refused: Clock | None = None

    def check(self, clock: Clock) -> str | None:
        """None (and ``clock`` becomes the latest) when it follows the latest: the same
        episode with the tick at most ``MAX_TICK_STEP`` ahead (a repeat or an older tick
        is let through for the caller to ignore), or the next episode from a tick at most
        ``MAX_TICK_STEP``; the reason it cannot be the sim's else. The first clock is taken
        as it comes (a process started while the sim runs), and so is one that follows the
        clock refused just before it: two in a row that agree are the sim's, moved on while
        this process was stopped longer than ``MAX_TICK_STEP`` ticks."""
        reason = None if self.latest is None else _jump(self.latest, clock)
        if reason is not None and self._refused is not None and \
                _jump(self._refused, clock) is None and clock.tick > self._refused.tick:
            reason = None
        if reason is not None:
            self._refused = clock
            return reason
        self._refused = None
        if self.latest is None or (clock.episode, clock.tick) > (self.latest.episode,
                                                                 self.latest.tick):
            self.latest = clock
        return None


def _jump(last: Clock, clock: Clock) -> str | None:
    if clock.episode == last.episode:
        if clock.tick - last.tick > MAX_TICK_STEP:
            return (f"tick {clock.tick} jumps {clock.tick - last.tick} ticks ahead of "
                    f"{last.tick} (at most {MAX_TICK_STEP})")
        return None  # ahead by a few, or a late one the caller ignores
    if clock.episode == last.episode + 1:
        if clock.tick > MAX_TICK_STEP:
            return f"episode {clock.episode} starts at tick {clock.tick} (a reset starts at 0)"
        return None
    return f"episode {clock.episode} after {last.episode} (only the next episode may follow)"


__all__ = ["MAX_TICK_STEP", "ClockFollower"]
