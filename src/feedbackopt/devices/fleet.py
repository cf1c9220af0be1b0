"""Modbus TCP connections to a fleet of SunSpec inverters, plain and asyncio (pymodbus).

:class:`SunSpecFleet` (pymodbus' ``ModbusTcpClient``) and :class:`AsyncSunSpecFleet`
(``AsyncModbusTcpClient``) talk to the inverters behind one TCP endpoint (a gateway, or
:class:`~feedbackopt.devices.server.InverterFleetServer`), one Modbus unit id each: they scan
each unit's SunSpec map (``SunS``, then models by ID and length) and read and write points by
name, with the layouts of pysunspec2's model definitions.

What the source and the sink do with the registers is written once, as *plans*: generators
that yield requests (:class:`ReadRegisters`, :class:`ReadPoints`, :class:`WritePoint`) and
receive the answers. :func:`drive` runs a plan on a :class:`SunSpecFleet`, :func:`drive_async`
on an :class:`AsyncSunSpecFleet`; a request that fails is thrown into the plan as a
:class:`DeviceError` at the ``yield``, so a plan handles a failed unit where it asked.
"""

from __future__ import annotations

import asyncio
import math
import threading
from collections.abc import Generator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from ..errors import InvalidArgumentError, MissingDependencyError, PlantError
from ._map import BASE_ADDRESS, END_MODEL, SUNS, ModelLayout, decode, encode, layout, scaled

__all__ = ["AsyncSunSpecFleet", "DeviceError", "ReadPoints", "ReadRegisters", "SunSpecFleet",
           "WritePoint", "WriteRegisters", "drive", "drive_async", "ratings_plan", "read_ratings"]

T = TypeVar("T")


class DeviceError(PlantError):
    """A device did not answer, answered with a Modbus exception, or has no such model."""


@dataclass(frozen=True)
class ReadRegisters:
    """Read ``count`` holding registers of ``unit`` from ``address``; answer: list of int.

    Attributes
    ----------
    unit : int
        Modbus unit id.
    address : int
        The first register.
    count : int
        How many registers.
    """

    unit: int
    address: int
    count: int


@dataclass(frozen=True)
class WriteRegisters:
    """Write raw holding registers of ``unit`` from ``address``; answer: None.

    Attributes
    ----------
    unit : int
        Modbus unit id.
    address : int
        The first register.
    values : tuple of int
        The registers' new contents.
    """

    unit: int
    address: int
    values: tuple[int, ...]


@dataclass(frozen=True)
class ReadPoints:
    """Read points of a model in one request spanning them; answer: ``{name: raw value}``.

    Attributes
    ----------
    unit : int
        Modbus unit id.
    model : int
        SunSpec model id (scanned on the unit).
    names : tuple of str
        The points' names.
    """

    unit: int
    model: int
    names: tuple[str, ...]


@dataclass(frozen=True)
class WritePoint:
    """Write one point's raw value; answer: None.

    Attributes
    ----------
    unit : int
        Modbus unit id.
    model : int
        SunSpec model id.
    name : str
        The point (read-write).
    raw : int
        Its raw (unscaled) value.
    """

    unit: int
    model: int
    name: str
    raw: int


Request = ReadRegisters | WriteRegisters | ReadPoints | WritePoint
#: a plan: yields requests, receives their answers, returns its result
Plan = Generator[Request, Any, T]


def drive(fleet: SunSpecFleet, plan: Plan[T]) -> T:
    """Run a plan on a connected :class:`SunSpecFleet`; returns what the plan returns.

    Parameters
    ----------
    fleet : SunSpecFleet
        Connected.
    plan : generator
        Yields requests; a failed request is thrown into it as :class:`DeviceError`.

    Returns
    -------
    object
        The plan's return value.
    """
    try:
        request = next(plan)
        while True:
            try:
                answer = fleet.perform(request)
            except DeviceError as exc:
                request = plan.throw(exc)
            else:
                request = plan.send(answer)
    except StopIteration as stop:
        return stop.value  # type: ignore[no-any-return]


async def drive_async(fleet: AsyncSunSpecFleet, plan: Plan[T]) -> T:
    """Run a plan on an :class:`AsyncSunSpecFleet` (connected in this event loop on demand).

    Parameters
    ----------
    fleet : AsyncSunSpecFleet
        The fleet; :meth:`AsyncSunSpecFleet.ensure_connected` is awaited first.
    plan : generator
        As for :func:`drive`.

    Returns
    -------
    object
        The plan's return value.
    """
    await fleet.ensure_connected()
    return await fleet._drive_connected(plan)


def scan_plan(unit: int, base_address: int) -> Plan[dict[int, int]]:
    """The models of a unit's map: ``{model id: address of its ID register}``."""
    head = yield ReadRegisters(unit, base_address, 2)
    if tuple(head) != SUNS:
        raise DeviceError(f"unit {unit}: no SunSpec marker 'SunS' at {base_address}")
    found: dict[int, int] = {}
    addr = base_address + 2
    for _ in range(256):
        mid, length = yield ReadRegisters(unit, addr, 2)
        if mid == END_MODEL:
            return found
        found.setdefault(mid, addr)
        addr += 2 + length
    raise DeviceError(f"unit {unit}: no end model within 256 models")


_RATINGS = ("WMaxRtg", "VAMaxRtg", "VarMaxInjRtg", "VarMaxAbsRtg", "VNomRtg", "WMax",
            "W_SF", "VA_SF", "Var_SF", "V_SF")


def ratings_plan(unit: int) -> Plan[dict[str, float]]:
    """Model 702 (DER capacity) of a unit, scaled (the plan of :func:`read_ratings`).

    Parameters
    ----------
    unit : int
        The unit id.

    Returns
    -------
    generator
        A plan returning what :func:`read_ratings` returns.
    """
    raw = yield ReadPoints(unit, 702, _RATINGS)
    sf = {"W": raw["W_SF"], "VA": raw["VA_SF"], "Var": raw["Var_SF"], "V": raw["V_SF"]}
    kind = {"WMaxRtg": "W", "WMax": "W", "VAMaxRtg": "VA", "VarMaxInjRtg": "Var",
            "VarMaxAbsRtg": "Var", "VNomRtg": "V"}
    return {name: scaled(raw[name], sf[k]) for name, k in kind.items()}


def read_ratings(fleet: SunSpecFleet, unit: int) -> dict[str, float]:
    """Model 702 (DER capacity) of a unit, scaled.

    Parameters
    ----------
    fleet : SunSpecFleet
        Connected.
    unit : int
        The unit id.

    Returns
    -------
    dict of str to float
        ``WMaxRtg``, ``VAMaxRtg``, ``VarMaxInjRtg``, ``VarMaxAbsRtg``, ``VNomRtg``, ``WMax``
        (W, VA, var, V; NaN where not implemented).
    """
    return drive(fleet, ratings_plan(unit))


class _Fleet:
    """What both fleets share: arguments, the scanned maps, the points' addresses."""

    #: whether :meth:`connect` scans each unit's SunSpec map (a plain Modbus device has none)
    scans = True

    def __init__(self, host: str, port: int, unit_ids: Sequence[int], *, timeout: float = 1.0,
                 retries: int = 1, base_address: int = BASE_ADDRESS) -> None:
        ids = [int(u) for u in unit_ids]
        if not ids or len(set(ids)) != len(ids) or not all(1 <= u <= 247 for u in ids):
            raise InvalidArgumentError(f"unit_ids must be distinct ids in 1..247, got {list(unit_ids)}")
        if not (isinstance(port, int) and 0 < port <= 65535):
            raise InvalidArgumentError(f"port must be an int in 1..65535, got {port!r}")
        if not (math.isfinite(timeout) and timeout > 0):
            raise InvalidArgumentError(f"timeout must be > 0 seconds, got {timeout!r}")
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise InvalidArgumentError(f"retries must be an int >= 0, got {retries!r}")
        self.host, self.port, self.unit_ids = host, port, ids
        self.timeout, self.retries, self.base_address = float(timeout), retries, int(base_address)
        self.models: dict[int, dict[int, int]] = {}
        self.n_requests = 0
        self.n_failed = 0
        self._client: Any = None

    def _check_models(self, uid: int) -> None:
        missing = [m for m in (701, 702, 704) if m not in self.models[uid]]
        if missing:
            raise DeviceError(f"unit {uid} has no SunSpec model {missing} (found "
                              f"{sorted(self.models[uid])})")

    def _where(self, unit: int, model: int) -> tuple[ModelLayout, int]:
        try:
            return layout(model), self.models[unit][model]
        except KeyError:
            raise DeviceError(f"unit {unit} has no scanned model {model}") from None

    def address(self, unit: int, model: int, name: str) -> tuple[int, int]:
        """``(address, count)`` of a point on a unit."""
        lay, start = self._where(unit, model)
        p = lay.point(name)
        return start + p.offset, p.size

    def _span(self, req: ReadPoints) -> tuple[int, int, Any]:
        """(address, count, decode registers -> {name: raw}) of a points request."""
        lay, start = self._where(req.unit, req.model)
        pts = [lay.point(n) for n in req.names]
        lo = min(p.offset for p in pts)
        hi = max(p.offset + p.size for p in pts)

        def decoded(regs: list[int]) -> dict[str, Any]:
            return {p.name: decode(p, regs[p.offset - lo:p.offset - lo + p.size]) for p in pts}

        return start + lo, hi - lo, decoded

    def _encoded(self, req: WritePoint) -> tuple[int, list[int]]:
        lay, start = self._where(req.unit, req.model)
        p = lay.point(req.name)
        if p.access != "RW":
            raise InvalidArgumentError(f"{req.name} of model {req.model} is read-only")
        return start + p.offset, encode(p, req.raw)

    def _reply(self, unit: int, rr: Any, what: str, count: int | None) -> list[int]:
        """The registers of a reply, or :class:`DeviceError` for an error or a wrong size."""
        if rr.isError():
            self.n_failed += 1
            raise DeviceError(f"unit {unit}: {what}: {rr}")
        if count is None:
            return []
        regs = list(rr.registers)
        if len(regs) != count:  # never decode a reply that is not the one asked for
            self.n_failed += 1
            raise DeviceError(f"unit {unit}: {what}: asked for {count} registers, got {len(regs)}")
        return regs

    def _failed(self, unit: int, what: str, exc: BaseException) -> DeviceError:
        self.n_failed += 1
        return DeviceError(f"unit {unit}: {what} failed: {type(exc).__name__}: {exc}")


class SunSpecFleet(_Fleet):
    """Modbus TCP connection to SunSpec inverters, one unit id each.

    Parameters
    ----------
    host : str
        The endpoint's address.
    port : int
        Its TCP port.
    unit_ids : sequence of int
        The inverters' Modbus unit ids, in the order of the controller's units.
    timeout : float
        Seconds to wait for one reply.
    retries : int
        Extra attempts of a request whose reply does not come (pymodbus retries it).
    base_address : int
        Where the maps start (40000, the SunSpec default).

    Notes
    -----
    :meth:`connect` scans every unit; :attr:`models` then holds, per unit, the address of
    each model found. A unit without models 701, 702 and 704 is an error naming it.
    Requests are serialized by a lock (a watchdog thread may write beside the loop).
    """

    def __init__(self, host: str, port: int, unit_ids: Sequence[int], *, timeout: float = 1.0,
                 retries: int = 1, base_address: int = BASE_ADDRESS) -> None:
        super().__init__(host, port, unit_ids, timeout=timeout, retries=retries,
                         base_address=base_address)
        self._lock = threading.RLock()

    def connect(self) -> SunSpecFleet:
        """Open the connection and scan every unit's SunSpec map."""
        try:
            from pymodbus.client import ModbusTcpClient
        except ImportError as exc:
            raise MissingDependencyError("SunSpec devices need pymodbus: pip install "
                                         "'feedbackopt[devices]'") from exc
        self._client = ModbusTcpClient(self.host, port=self.port, timeout=self.timeout,
                                       retries=self.retries)
        if not self._client.connect():
            raise DeviceError(f"cannot connect to {self.host}:{self.port}")
        for uid in self.unit_ids if self.scans else ():
            self.models[uid] = self.scan(uid)
            self._check_models(uid)
        return self

    def close(self) -> None:
        """Close the connection."""
        if self._client is not None:
            self._client.close()
            self._client = None

    def __enter__(self) -> SunSpecFleet:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def read_registers(self, unit: int, address: int, count: int) -> list[int]:
        """Read ``count`` holding registers; :class:`DeviceError` when no good reply comes."""
        if self._client is None:
            raise DeviceError("not connected: call connect() first")
        self.n_requests += 1
        what = f"reading {count} registers at {address}"
        try:
            with self._lock:
                rr = self._client.read_holding_registers(address, count=count, device_id=unit)
        except Exception as exc:  # noqa: BLE001 - pymodbus raises its own IO errors on timeouts
            raise self._failed(unit, what, exc) from exc
        return self._reply(unit, rr, what, count)

    def write_registers(self, unit: int, address: int, values: Sequence[int]) -> None:
        """Write holding registers; :class:`DeviceError` when the device does not confirm."""
        if self._client is None:
            raise DeviceError("not connected: call connect() first")
        self.n_requests += 1
        what = f"writing {len(values)} registers at {address}"
        try:
            with self._lock:
                rr = self._client.write_registers(address, list(values), device_id=unit)
        except Exception as exc:  # noqa: BLE001
            raise self._failed(unit, what, exc) from exc
        self._reply(unit, rr, what, None)

    def perform(self, request: Request) -> Any:
        """Carry out one request of a plan (see :func:`drive`)."""
        if isinstance(request, ReadRegisters):
            return self.read_registers(request.unit, request.address, request.count)
        if isinstance(request, WriteRegisters):
            return self.write_registers(request.unit, request.address, request.values)
        if isinstance(request, ReadPoints):
            address, count, decoded = self._span(request)
            return decoded(self.read_registers(request.unit, address, count))
        address, values = self._encoded(request)
        self.write_registers(request.unit, address, values)
        return None

    def scan(self, unit: int) -> dict[int, int]:
        """The models of a unit's map: ``{model id: address of its ID register}``."""
        return drive(self, scan_plan(unit, self.base_address))

    def read_points(self, unit: int, model: int, names: Sequence[str]) -> dict[str, Any]:
        """Raw values of points of a model, read in one request spanning them."""
        return self.perform(ReadPoints(unit, model, tuple(names)))  # type: ignore[no-any-return]

    def write_point(self, unit: int, model: int, name: str, raw: int) -> None:
        """Write one point's raw value."""
        self.perform(WritePoint(unit, model, name, raw))


class AsyncSunSpecFleet(_Fleet):
    """:class:`SunSpecFleet` over pymodbus' ``AsyncModbusTcpClient``: every request awaited.

    Parameters
    ----------
    host, port, unit_ids, timeout, retries, base_address
        As :class:`SunSpecFleet`.

    Notes
    -----
    The connection belongs to the event loop
    that opened it: :meth:`ensure_connected` (awaited by :func:`drive_async` before each
    plan) connects and scans in the running loop if the fleet is not connected there yet,
    so a fleet made outside any loop (by ``feedbackopt online``) connects inside the
    runner's. Requests are serialized by an ``asyncio.Lock``; a request cancelled by a
    timeout of the caller (the runner's ``read_timeout``) leaves the connection usable, its
    late reply dropped by its transaction id.
    """

    def __init__(self, host: str, port: int, unit_ids: Sequence[int], *, timeout: float = 1.0,
                 retries: int = 1, base_address: int = BASE_ADDRESS) -> None:
        super().__init__(host, port, unit_ids, timeout=timeout, retries=retries,
                         base_address=base_address)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._alock: asyncio.Lock | None = None

    async def connect(self) -> AsyncSunSpecFleet:
        """Open the connection in the running loop and scan every unit's SunSpec map."""
        try:
            from pymodbus.client import AsyncModbusTcpClient
        except ImportError as exc:
            raise MissingDependencyError("SunSpec devices need pymodbus: pip install "
                                         "'feedbackopt[devices]'") from exc
        self.close()
        client = AsyncModbusTcpClient(self.host, port=self.port, timeout=self.timeout,
                                      retries=self.retries)
        if not await client.connect():
            client.close()
            raise DeviceError(f"cannot connect to {self.host}:{self.port}")
        self._client, self._loop, self._alock = client, asyncio.get_running_loop(), asyncio.Lock()
        for uid in self.unit_ids if self.scans else ():
            self.models[uid] = await self._drive_connected(scan_plan(uid, self.base_address))
            self._check_models(uid)
        return self

    async def ensure_connected(self) -> None:
        """Connect (and scan) if not connected in the running event loop."""
        if self._client is None or self._loop is not asyncio.get_running_loop():
            await self.connect()

    async def _drive_connected(self, plan: Plan[T]) -> T:
        try:
            request = next(plan)
            while True:
                try:
                    answer = await self.perform(request)
                except DeviceError as exc:
                    request = plan.throw(exc)
                else:
                    request = plan.send(answer)
        except StopIteration as stop:
            return stop.value  # type: ignore[no-any-return]

    def close(self) -> None:
        """Close the connection (a later request connects again)."""
        if self._client is not None:
            try:
                self._client.close()
            except RuntimeError:  # its event loop is gone already
                pass
            self._client = None
        self._loop = None

    async def __aenter__(self) -> AsyncSunSpecFleet:
        return await self.connect()

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    async def read_registers(self, unit: int, address: int, count: int) -> list[int]:
        """Read ``count`` holding registers; :class:`DeviceError` when no good reply comes."""
        if self._client is None or self._alock is None:
            raise DeviceError("not connected: await connect() first")
        self.n_requests += 1
        what = f"reading {count} registers at {address}"
        try:
            async with self._alock:
                rr = await self._client.read_holding_registers(address, count=count,
                                                               device_id=unit)
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # noqa: BLE001 - pymodbus raises ModbusIOException on timeouts
            raise self._failed(unit, what, exc) from exc
        return self._reply(unit, rr, what, count)

    async def write_registers(self, unit: int, address: int, values: Sequence[int]) -> None:
        """Write holding registers; :class:`DeviceError` when the device does not confirm."""
        if self._client is None or self._alock is None:
            raise DeviceError("not connected: await connect() first")
        self.n_requests += 1
        what = f"writing {len(values)} registers at {address}"
        try:
            async with self._alock:
                rr = await self._client.write_registers(address, list(values), device_id=unit)
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise self._failed(unit, what, exc) from exc
        self._reply(unit, rr, what, None)

    async def perform(self, request: Request) -> Any:
        """Carry out one request of a plan (see :func:`drive_async`)."""
        if isinstance(request, ReadRegisters):
            return await self.read_registers(request.unit, request.address, request.count)
        if isinstance(request, WriteRegisters):
            return await self.write_registers(request.unit, request.address, request.values)
        if isinstance(request, ReadPoints):
            address, count, decoded = self._span(request)
            return decoded(await self.read_registers(request.unit, address, count))
        address, values = self._encoded(request)
        await self.write_registers(request.unit, address, values)
        return None
