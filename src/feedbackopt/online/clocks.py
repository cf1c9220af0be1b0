"""Clocks of the online runner: real time, or simulated time for tests and studies.

The runner asks a clock for ``now()`` (seconds) and awaits ``sleep_until(t)``. Both clocks go
through the same runner code: a :class:`SimulatedClock` only makes the waiting instant, so a
test runs hours of periods in seconds, with late measurements and slow steps modelled by
:meth:`SimulatedClock.advance`.
"""

from __future__ import annotations

import asyncio
import time
from typing import Protocol, runtime_checkable

from .._validation import check_positive
from ..errors import InvalidArgumentError

__all__ = ["Clock", "SimulatedClock", "WallClock"]


@runtime_checkable
class Clock(Protocol):
    """What the runner needs from a clock.

    Attributes
    ----------
    real : bool
        True if time passes by itself (the runner then also cuts off an asyncio read at its
        timeout and wakes from a wait when it is stopped).
    """

    real: bool

    def now(self) -> float:
        """The current time in seconds."""
        ...

    async def sleep_until(self, t: float) -> None:
        """Return once ``now() >= t``."""
        ...


class WallClock:
    """Real time: seconds since the epoch, advancing monotonically.

    ``now()`` is the epoch time at construction plus the monotonic clock's progress since, so a
    log's times read as dates and a step of the system clock (NTP) does not shift the schedule.
    """

    real = True

    def __init__(self) -> None:
        self._epoch0 = time.time()
        self._mono0 = time.monotonic()

    def now(self) -> float:
        """Seconds since the epoch (monotonic)."""
        return self._epoch0 + (time.monotonic() - self._mono0)

    async def sleep_until(self, t: float) -> None:
        """Sleep until ``now() >= t`` (at most 0.1 s at a time, so a stop is seen soon)."""
        while (left := t - self.now()) > 0:
            await asyncio.sleep(min(left, 0.1))


class SimulatedClock:
    """Simulated time: waiting is instant, time moves only when the loop waits or is told to.

    Parameters
    ----------
    start : float
        The time at construction, in seconds.

    Examples
    --------
    A source that answers 3 s late (past a 1 s ``read_timeout``) in a test::

        clock = SimulatedClock()

        class SlowSource:
            def read(self):
                clock.advance(3.0)
                return y
    """

    real = False

    def __init__(self, start: float = 0.0) -> None:
        try:
            self._t = float(start)
        except (TypeError, ValueError):
            raise InvalidArgumentError(f"start must be a number of seconds, got {start!r}") from None

    def now(self) -> float:
        """The simulated time in seconds."""
        return self._t

    def advance(self, seconds: float) -> None:
        """Let ``seconds`` (>= 0) of simulated time pass: a slow read, write or step."""
        self._t += check_positive(seconds, "seconds", allow_zero=True)

    async def sleep_until(self, t: float) -> None:
        """Jump to ``t`` (if it is later than now) and yield to the event loop once."""
        self._t = max(self._t, float(t))
        await asyncio.sleep(0)
