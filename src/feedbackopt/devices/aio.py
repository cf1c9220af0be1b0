"""The asyncio twins of the SunSpec source and sink: ``await read()``, ``await write(u)``.

:class:`AsyncSunSpecSource` and :class:`AsyncSunSpecSink` run the register plans of
:class:`~feedbackopt.devices.sunspec.SunSpecSource` and
:class:`~feedbackopt.devices.sunspec.SunSpecSink` (the same reads, writes, limits, rate
limit and fallbacks) over an :class:`~feedbackopt.devices.fleet.AsyncSunSpecFleet`, so that
:class:`~feedbackopt.online.Runner` awaits them in its event loop: on a real clock a read
still waiting at ``read_timeout`` is cancelled (no thread left hanging), and other tasks of
the program go on while the inverters answer.

The fleet connects in the loop that first uses it; what the synchronous classes read at
construction (the ratings of model 702, what model 704 holds) is read at the first
:meth:`AsyncSunSpecSource.read` / :meth:`AsyncSunSpecSink.write` (or :meth:`setup`).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InvalidArgumentError
from .fleet import AsyncSunSpecFleet, drive_async
from .sunspec import SinkCore, SourceCore

FloatArray = NDArray[np.float64]

__all__ = ["AsyncSunSpecFleet", "AsyncSunSpecSink", "AsyncSunSpecSource"]

_log = logging.getLogger(__name__)


class AsyncSunSpecSource(SourceCore):
    """Measurements from model 701 of each inverter: ``await read() -> y``, voltages in pu.

    Parameters
    ----------
    fleet : AsyncSunSpecFleet
        Connected or not (it connects in the loop of the first read).
    v_nominal : float or array_like, optional
        Volts that 1 pu stands for, per unit (default: each unit's ``VNomRtg`` of model 702,
        read at the first :meth:`read`).
    phases : bool
        One output per phase and unit, as :class:`~feedbackopt.devices.sunspec.SunSpecSource`.
    clock : callable, optional
        ``clock() -> seconds`` (default ``time.monotonic``).

    Notes
    -----
    Everything else is :class:`~feedbackopt.devices.sunspec.SunSpecSource`'s: NaN for a unit
    that does not answer, ``TimeoutError`` if none does, :attr:`last` and :meth:`age`.
    """

    def __init__(self, fleet: AsyncSunSpecFleet, *, v_nominal: Any = None, phases: bool = False,
                 clock: Callable[[], float] | None = None) -> None:
        if not isinstance(fleet, AsyncSunSpecFleet):
            raise InvalidArgumentError(f"fleet must be an AsyncSunSpecFleet, got "
                                       f"{type(fleet).__name__} (SunSpecSource takes a SunSpecFleet)")
        super().__init__(fleet, v_nominal=v_nominal, phases=phases, clock=clock)

    async def read(self) -> FloatArray:
        """The voltages (pu) at the inverters, NaN for a unit that did not answer."""
        return await drive_async(self.fleet, self._read_plan())


class AsyncSunSpecSink(SinkCore):
    """Set-points to model 704 of each inverter: ``await write(u) -> applied u``, guarded.

    The parameters and what the sink enforces are
    :class:`~feedbackopt.devices.sunspec.SunSpecSink`'s (limits intersected with the ratings,
    the rate limit, only its own registers, the safe set-point on stale measurements, model
    704's revert timers), over an :class:`~feedbackopt.devices.fleet.AsyncSunSpecFleet`. It
    has no watchdog thread: a sink that lives in the controller's event loop cannot guard
    against that loop stalling; ``revert_after`` (the inverters' own timers) can, and
    outlives the process too.

    Parameters
    ----------
    fleet : AsyncSunSpecFleet
        Connected or not.
    unit_scale, p_min, p_max, q_min, q_max, max_rate, safe_setpoint, stale_after, \
revert_after, read_back, clock
        As :class:`~feedbackopt.devices.sunspec.SunSpecSink`.
    source : AsyncSunSpecSource, optional
        Whose measurement age counts (with ``stale_after``).
    """

    def __init__(self, fleet: AsyncSunSpecFleet, *, unit_scale: float = 1e3, p_min: Any = None,
                 p_max: Any = None, q_min: Any = None, q_max: Any = None,
                 max_rate: Any = None, safe_setpoint: Any = None,
                 stale_after: float | None = None, source: AsyncSunSpecSource | None = None,
                 revert_after: float | None = None, read_back: bool = True,
                 clock: Callable[[], float] | None = None) -> None:
        if not isinstance(fleet, AsyncSunSpecFleet):
            raise InvalidArgumentError(f"fleet must be an AsyncSunSpecFleet, got "
                                       f"{type(fleet).__name__} (SunSpecSink takes a SunSpecFleet)")
        super().__init__(fleet, unit_scale=unit_scale, p_min=p_min, p_max=p_max, q_min=q_min,
                         q_max=q_max, max_rate=max_rate, safe_setpoint=safe_setpoint,
                         stale_after=stale_after, source=source, revert_after=revert_after,
                         read_back=read_back, clock=clock)

        self._busy: asyncio.Lock | None = None
        self._busy_loop: asyncio.AbstractEventLoop | None = None
        self._watch_timeout: float | None = None
        self._watch_task: asyncio.Task[None] | None = None

    def _lock(self) -> asyncio.Lock:
        loop = asyncio.get_running_loop()
        if self._busy is None or self._busy_loop is not loop:
            self._busy, self._busy_loop = asyncio.Lock(), loop
        return self._busy

    def start_watchdog(self, timeout: float) -> None:
        """Write the safe set-point when no :meth:`write` came for ``timeout`` seconds, or
        when the measurements turn stale between writes: a task started with the next write,
        in its event loop (where a stalled loop stalls it too)."""
        self._watch_timeout = self._check_timeout(timeout)
        self._last_write_wall = time.monotonic()

    def stop_watchdog(self) -> None:
        """Stop the watchdog task."""
        self._watch_timeout = None
        if self._watch_task is not None:
            self._watch_task.cancel()
            self._watch_task = None

    def _arm(self) -> None:
        task = self._watch_task
        if self._watch_timeout is None or (task is not None and not task.done()
                                           and task.get_loop() is asyncio.get_running_loop()):
            return
        self._watch_task = asyncio.get_running_loop().create_task(self._watch())

    async def _watch(self) -> None:
        state: dict[str, Any] = {}
        while self._watch_timeout is not None:
            await asyncio.sleep(self._watch_interval(self._watch_timeout))
            why = self._watch_due(self._watch_timeout, state)
            if why is None:
                continue
            _log.warning("watchdog: %s; safe set-point written", why)
            try:
                await self.fallback()
            except Exception as exc:  # noqa: BLE001 - keep watching
                _log.error("watchdog could not write the safe set-point: %s", exc)

    async def setup(self) -> None:
        """Read the ratings and what the inverters hold (done by the first write if not)."""
        await drive_async(self.fleet, self._setup_plan())

    async def write(self, u: Any) -> FloatArray:
        """Send ``u`` through the guard; return what the inverters applied."""
        async with self._lock():
            if self.guard is None:
                await self.setup()
            self._arm()
            return await drive_async(self.fleet, self._write_plan(u))

    async def fallback(self) -> FloatArray:
        """Write the safe set-point now (not rate-limited); return what was applied."""
        async with self._lock():
            if self.guard is None:
                await self.setup()
            return await drive_async(self.fleet, self._fallback_plan())

    async def aclose(self, *, fallback: bool | None = None) -> None:
        """Leave the inverters at the safe set-point (``fallback``; None:
        :attr:`fallback_on_close`, True unless changed), then close the fleet."""
        self.stop_watchdog()
        try:
            if self.fallback_on_close if fallback is None else fallback:
                await self.fallback()
        finally:
            self.fleet.close()
