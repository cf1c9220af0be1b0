"""Plain Modbus TCP sources and sinks: holding registers by address, for devices without a
SunSpec map (meters, battery and charger controllers, PLCs).

Each entry of ``y`` (a :class:`ModbusSource`) or ``u`` (a :class:`ModbusSink`) is one
:class:`Register`: a unit id, an address, a data type and a linear scale
(``value = raw * scale + offset``). The sink enforces its own limits, rate limit and safe
set-point (:class:`~feedbackopt.devices.safety.SetpointGuard`), writes only its registers
(and the ``init`` registers it is given, once, before its first set-point), and reads back what
the device holds. Both run register plans (:mod:`feedbackopt.devices.fleet`) over a
:class:`ModbusTcp` connection, or awaited over an :class:`AsyncModbusTcp` one
(:class:`AsyncModbusSource`, :class:`AsyncModbusSink`).
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InvalidArgumentError
from .fleet import (
    AsyncSunSpecFleet,
    DeviceError,
    Plan,
    ReadRegisters,
    SunSpecFleet,
    WriteRegisters,
    drive,
    drive_async,
)
from .safety import SetpointGuard

FloatArray = NDArray[np.float64]

__all__ = ["AsyncModbusSink", "AsyncModbusSource", "AsyncModbusTcp", "DATA_TYPES", "ModbusSink",
           "ModbusSource", "ModbusTcp", "Register", "registers"]

#: data type -> (registers, struct format), big-endian, high word first
DATA_TYPES: dict[str, tuple[int, str]] = {"int16": (1, ">h"), "uint16": (1, ">H"),
                                          "int32": (2, ">i"), "uint32": (2, ">I"),
                                          "float32": (2, ">f")}
_log = logging.getLogger(__name__)


class ModbusTcp(SunSpecFleet):
    """A Modbus TCP connection to plain devices (no SunSpec map is scanned).

    Parameters
    ----------
    host, port, unit_ids, timeout, retries, base_address
        As :class:`~feedbackopt.devices.fleet.SunSpecFleet` (``unit_ids``: the unit ids the
        registers use; ``base_address`` is not used).
    """

    scans = False


class AsyncModbusTcp(AsyncSunSpecFleet):
    """:class:`ModbusTcp` over pymodbus' asyncio client (connected in the running loop).

    Parameters
    ----------
    host, port, unit_ids, timeout, retries, base_address
        As :class:`ModbusTcp`.
    """

    scans = False


@dataclass(frozen=True)
class Register:
    """One value in holding registers: ``value = raw * scale + offset``.

    Attributes
    ----------
    unit : int
        Modbus unit id (1..247).
    address : int
        The first register (0..65535).
    data_type : str
        One of :data:`DATA_TYPES`.
    scale, offset : float
        The linear map from the raw number to the value (scale != 0).
    """

    unit: int
    address: int
    data_type: str = "int16"
    scale: float = 1.0
    offset: float = 0.0

    @property
    def count(self) -> int:
        """Registers it spans."""
        return DATA_TYPES[self.data_type][0]

    def decode(self, regs: Sequence[int]) -> float:
        """The value of the raw registers."""
        n, fmt = DATA_TYPES[self.data_type]
        raw = struct.unpack(fmt, struct.pack(f">{n}H", *regs))[0]
        return float(raw) * self.scale + self.offset

    def encode(self, value: float) -> tuple[int, ...]:
        """The registers holding ``value`` (rounded to the register's resolution)."""
        n, fmt = DATA_TYPES[self.data_type]
        raw: float | int = (value - self.offset) / self.scale
        if self.data_type != "float32":
            raw = int(round(raw))
            bits = 8 * struct.calcsize(fmt)
            lo, hi = (0, 2 ** bits - 1) if fmt[1].isupper() else (-2 ** (bits - 1), 2 ** (bits - 1) - 1)
            if not lo <= raw <= hi:
                raise InvalidArgumentError(f"{value!r} does not fit {self.data_type} at register "
                                           f"{self.address} of unit {self.unit} (scale {self.scale:g})")
        return tuple(struct.unpack(f">{n}H", struct.pack(fmt, raw)))


def registers(size: int, *, unit: Any, addresses: Any, data_type: Any = "int16",
              scale: Any = 1.0, offset: Any = 0.0, name: str = "registers") -> list[Register]:
    """``size`` :class:`Register` from scalars or lists (one entry per value), checked.

    Parameters
    ----------
    size : int
        How many values.
    unit, addresses, data_type, scale, offset
        A scalar for every value or a list of ``size`` (``addresses`` always a list).
    name : str
        The table's name in errors (``source``, ``sink``).

    Returns
    -------
    list of Register
    """
    def each(value: Any, key: str) -> list[Any]:
        if isinstance(value, (list, tuple)):
            if len(value) != size:
                raise InvalidArgumentError(f"{name}.{key} must have {size} entries, got {len(value)}")
            return list(value)
        return [value] * size

    if not isinstance(addresses, (list, tuple)):
        raise InvalidArgumentError(f"{name}.addresses must be a list of {size} register addresses")
    out = []
    for u, a, t, s, o in zip(each(unit, "unit_id"), each(addresses, "addresses"),
                             each(data_type, "data_type"), each(scale, "scale"),
                             each(offset, "offset"), strict=True):
        if isinstance(u, bool) or not isinstance(u, int) or not 1 <= u <= 247:
            raise InvalidArgumentError(f"{name}.unit_id must be Modbus unit ids in 1..247, got {u!r}")
        if isinstance(a, bool) or not isinstance(a, int) or not 0 <= a <= 65535:
            raise InvalidArgumentError(f"{name}.addresses must be ints in 0..65535, got {a!r}")
        if t not in DATA_TYPES:
            raise InvalidArgumentError(f"{name}.data_type must be one of {', '.join(DATA_TYPES)}, "
                                       f"got {t!r}")
        for key, v in (("scale", s), ("offset", o)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or (key == "scale" and v == 0):
                raise InvalidArgumentError(f"{name}.{key} must be finite numbers"
                                           f"{' != 0' if key == 'scale' else ''}, got {v!r}")
        out.append(Register(u, a, t, float(s), float(o)))
    return out


class _SourceCore:
    def __init__(self, fleet: Any, points: Sequence[Register], *,
                 labels: Sequence[str] | None = None,
                 clock: Callable[[], float] | None = None) -> None:
        self.fleet, self.points = fleet, list(points)
        if not self.points:
            raise InvalidArgumentError("points must name at least one register")
        self.labels = (list(labels) if labels is not None
                       else [f"r[{p.unit}:{p.address}]" for p in self.points])
        if len(self.labels) != len(self.points):
            raise InvalidArgumentError(f"labels must have {len(self.points)} entries")
        self.clock = clock or time.monotonic
        self.last_complete: float | None = None
        self.n_failures = 0

    def _read_plan(self) -> Plan[FloatArray]:
        y = np.full(len(self.points), np.nan)
        for i, p in enumerate(self.points):
            try:
                y[i] = p.decode((yield ReadRegisters(p.unit, p.address, p.count)))
            except DeviceError as exc:
                self.n_failures += 1
                _log.info("register %s of unit %s missing: %s", p.address, p.unit, exc)
        if np.all(np.isnan(y)):
            raise TimeoutError("no register was read")
        if not np.any(np.isnan(y)):
            self.last_complete = self.clock()
        return y

    def age(self) -> float:
        """Seconds since the newest complete measurement (inf before the first)."""
        return math.inf if self.last_complete is None else self.clock() - self.last_complete


class ModbusSource(_SourceCore):
    """``read() -> y``: one holding-register value per output, NaN where a read failed.

    Parameters
    ----------
    fleet : ModbusTcp
        Connected.
    points : sequence of Register
        One per entry of ``y``, in the problem's order (see :func:`registers`).
    labels : sequence of str, optional
        Names of y's entries (default ``r[unit:address]``).
    clock : callable, optional
        ``clock() -> seconds`` for :meth:`age` (default ``time.monotonic``).

    Notes
    -----
    If no register can be read, ``read`` raises ``TimeoutError`` (a late measurement).
    """

    def read(self) -> FloatArray:
        """The outputs, NaN where a register did not answer."""
        return drive(self.fleet, self._read_plan())


class AsyncModbusSource(_SourceCore):
    """:class:`ModbusSource` over an :class:`AsyncModbusTcp`: ``await read() -> y``.

    Parameters
    ----------
    fleet : AsyncModbusTcp
        Connected or not (it connects in the loop of the first read).
    points, labels, clock
        As :class:`ModbusSource`.
    """

    async def read(self) -> FloatArray:
        """The outputs, NaN where a register did not answer."""
        return await drive_async(self.fleet, self._read_plan())


class _SinkCore:
    def __init__(self, fleet: Any, points: Sequence[Register], *, lower: Any, upper: Any,
                 max_rate: Any = None, safe_setpoint: Any = None, stale_after: float | None = None,
                 source: _SourceCore | None = None, init: Sequence[tuple[int, int, int]] = (),
                 read_back: bool = True, labels: Sequence[str] | None = None,
                 clock: Callable[[], float] | None = None) -> None:
        self.fleet, self.points = fleet, list(points)
        p = len(self.points)
        if stale_after is not None and source is None:
            raise InvalidArgumentError("stale_after needs source= (whose measurements go stale)")
        lo = np.broadcast_to(np.asarray(lower, dtype=float), (p,))
        hi = np.broadcast_to(np.asarray(upper, dtype=float), (p,))
        if safe_setpoint is None:
            safe_setpoint = np.clip(np.zeros(p), lo, hi)
        self.guard = SetpointGuard(lo, hi, safe_setpoint=safe_setpoint, max_rate=max_rate,
                                   stale_after=stale_after)
        self.init = [(int(u), int(a), int(v)) for u, a, v in init]
        self.source, self.read_back = source, bool(read_back)
        self.labels = (list(labels) if labels is not None
                       else [f"w[{q.unit}:{q.address}]" for q in self.points])
        self.clock = clock or time.monotonic
        #: whether :meth:`close` writes the safe set-point by default
        self.fallback_on_close = True
        self.applied: FloatArray | None = None
        self.n_writes = self.n_write_failures = self.n_fallbacks = 0
        self.n_clipped = self.n_rate_limited = self.n_rejected = 0
        self._created = self.clock()
        self._initialized = False

    def _send_plan(self, target: FloatArray) -> Plan[tuple[FloatArray, int]]:
        if not self._initialized:
            for unit, address, value in self.init:
                yield WriteRegisters(unit, address, (value,))
            self._initialized = True
        applied = (target if self.applied is None else self.applied).copy()
        failed = 0
        for i, q in enumerate(self.points):
            regs = q.encode(float(target[i]))
            try:
                yield WriteRegisters(q.unit, q.address, regs)
            except DeviceError as exc:
                failed += 1
                self.n_write_failures += 1
                _log.warning("register %s of unit %s not written: %s", q.address, q.unit, exc)
                continue
            applied[i] = q.decode(regs)
            if self.read_back:
                try:
                    applied[i] = q.decode((yield ReadRegisters(q.unit, q.address, q.count)))
                except DeviceError:
                    pass
        return applied, failed

    def _write_plan(self, u: Any) -> Plan[FloatArray]:
        from ..online.protocols import SetpointRejected

        now = self.clock()
        age = 0.0 if self.source is None else min(self.source.age(), now - self._created)
        try:
            decision = self.guard.decide(u, now=now, measurement_age=age)
        except InvalidArgumentError as exc:
            self.n_rejected += 1
            raise SetpointRejected(str(exc)) from exc
        self.n_clipped += int(decision.clipped)
        self.n_rate_limited += int(decision.rate_limited)
        self.n_fallbacks += int(decision.fallback)
        applied, failed = yield from self._send_plan(decision.u)
        self.n_writes += 1
        self.applied = applied
        self.guard.commit(applied, now)
        if failed == len(self.points):
            raise SetpointRejected(f"no register accepted the set-point ({failed} writes failed)")
        return applied.copy()

    def _fallback_plan(self) -> Plan[FloatArray]:
        applied, failed = yield from self._send_plan(self.guard.safe_setpoint.copy())
        self.n_fallbacks += 1
        self.applied = applied
        self.guard.commit(applied, self.clock())
        if failed == len(self.points):
            raise DeviceError(f"no register took the safe set-point ({failed} writes failed)")
        return applied.copy()


class ModbusSink(_SinkCore):
    """``write(u) -> applied u``: one holding-register value per input, guarded.

    Parameters
    ----------
    fleet : ModbusTcp
        Connected.
    points : sequence of Register
        One per entry of ``u`` (see :func:`registers`).
    lower, upper : float or array_like (p,)
        Hard limits of the set-points (finite): nothing outside them is written.
    max_rate : float or array_like (p,), optional
        Largest change per second of each entry.
    safe_setpoint : array_like (p,), optional
        Written on stale measurements and on :meth:`close` (default: 0 clipped to the limits).
    stale_after : float, optional
        With ``source``: seconds after its last complete measurement at which the sink
        writes the safe set-point instead of ``u``.
    source : ModbusSource, optional
        Whose measurement age counts.
    init : sequence of (unit, address, value), optional
        Registers written once, before the first set-point (enable flags, a control mode);
        the sink writes nothing else.
    read_back : bool
        Read each register back after writing it and return what the device holds.
    labels : sequence of str, optional
        Names of u's entries (default ``w[unit:address]``).
    clock : callable, optional
        ``clock() -> seconds`` for the rate limit and staleness (default ``time.monotonic``).

    Notes
    -----
    A register whose write fails keeps its last value (counted in
    :attr:`n_write_failures`); if all fail, :meth:`write` raises
    :class:`~feedbackopt.online.SetpointRejected`, as it does for a non-finite ``u``.
    """

    def write(self, u: Any) -> FloatArray:
        """Send ``u`` through the guard; return what the device applied."""
        return drive(self.fleet, self._write_plan(u))

    def fallback(self) -> FloatArray:
        """Write the safe set-point now; return what was applied."""
        return drive(self.fleet, self._fallback_plan())

    def close(self, *, fallback: bool | None = None) -> None:
        """Write the safe set-point (``fallback``; None: :attr:`fallback_on_close`)."""
        if self.fallback_on_close if fallback is None else fallback:
            self.fallback()


class AsyncModbusSink(_SinkCore):
    """:class:`ModbusSink` over an :class:`AsyncModbusTcp`: ``await write(u) -> applied u``.

    Parameters
    ----------
    fleet : AsyncModbusTcp
        Connected or not (it connects in the loop of the first write).
    points, lower, upper, max_rate, safe_setpoint, stale_after, source, init, read_back, \
labels, clock
        As :class:`ModbusSink`.
    """

    async def write(self, u: Any) -> FloatArray:
        """Send ``u`` through the guard; return what the device applied."""
        return await drive_async(self.fleet, self._write_plan(u))

    async def fallback(self) -> FloatArray:
        """Write the safe set-point now; return what was applied."""
        return await drive_async(self.fleet, self._fallback_plan())

    async def aclose(self, *, fallback: bool | None = None) -> None:
        """Write the safe set-point (``fallback``; None: :attr:`fallback_on_close`), then
        close the connection."""
        try:
            if self.fallback_on_close if fallback is None else fallback:
                await self.fallback()
        finally:
            self.fleet.close()
