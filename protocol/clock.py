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

    def check(self, clock: Clock) -> str | None:
        """None (and ``clock`` becomes the latest) when it follows the latest: the same
        episode with the tick at most ``MAX_TICK_STEP`` ahead (a repeat or an older tick
        is let through for the caller to ignore), or the next episode from a tick at most
        ``MAX_TICK_STEP``; the reason it cannot be the sim's else. The first clock is taken
        as it comes (a process started while the sim runs)."""
        last = self.latest
        if last is not None:
            if clock.episode == last.episode:
                if clock.tick - last.tick > MAX_TICK_STEP:
                    return (f"tick {clock.tick} jumps {clock.tick - last.tick} ticks ahead of "
                            f"{last.tick} (at most {MAX_TICK_STEP})")
                if clock.tick < last.tick:
                    return None  # late: the caller ignores a tick it has answered
            elif clock.episode == last.episode + 1:
                if clock.tick > MAX_TICK_STEP:
                    return (f"episode {clock.episode} starts at tick {clock.tick} (a reset "
                            f"starts at 0)")
            else:
                return (f"episode {clock.episode} after {last.episode} (only the next episode "
                        f"may follow)")
        self.latest = clock
        return None


__all__ = ["MAX_TICK_STEP", "ClockFollower"]
