"""A simulated fleet of SunSpec inverters: a pymodbus server on 127.0.0.1, a power flow behind it.

Each inverter is one Modbus unit id with its own SunSpec map at 40000: ``SunS``, model 1
(common), 701 (DER AC measurement), 702 (DER capacity), 704 (DER AC controls), end model.
A write to model 704 (the active power limit ``WMaxLimPct`` and the reactive power set-point
``VarSet``, with their enables) changes the unit's injection, and 704's revert timers
(``WMaxLimPctRvrtTms``, ``VarSetRvrtTms``) return a unit to its revert values when no new
set-point came in time; the server then runs the
:class:`~feedbackopt.grid.GridPlant`'s power flow and publishes every unit's W, Var, VA, PF,
A and phase voltages in model 701. For tests and demos it can drop and delay replies and fail
register writes on request (:meth:`InverterFleetServer.inject`).
"""

from __future__ import annotations

import asyncio
import ipaddress
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InvalidArgumentError, MissingDependencyError
from ._map import BASE_ADDRESS, END_MODEL, SUNS, ModelLayout, encode, layout, unscaled

FloatArray = NDArray[np.float64]

__all__ = ["InverterFleetServer", "Faults", "MODELS", "check_loopback"]

#: the models of every simulated inverter, in map order
MODELS = (1, 701, 702, 704)

# the scale factors the simulated inverters publish (SunSpec: value = register * 10**sf)
_SF_701 = {"A_SF": -1, "V_SF": -2, "Hz_SF": -2, "W_SF": 1, "PF_SF": -3, "VA_SF": 1, "Var_SF": 1,
           "TotWh_SF": 0, "TotVarh_SF": 0, "Tmp_SF": 0}
_SF_702 = {"W_SF": 1, "PF_SF": -3, "VA_SF": 1, "Var_SF": 1, "V_SF": -1, "A_SF": -1, "S_SF": 0}
_SF_704 = {"PF_SF": -3, "WMaxLimPct_SF": -2, "WSet_SF": 0, "WSetPct_SF": -2, "VarSet_SF": 0,
           "VarSetPct_SF": -2}
_VARS_MODE = 4  # VarSetMod = VARS: VarSet is in var


def check_loopback(host: str, name: str = "host") -> str:
    """``host`` if it is a loopback address (127.0.0.0/8, ::1, "localhost"), else an error.

    Parameters
    ----------
    host : str
        The address to bind.
    name : str
        The argument's name in the error.

    Returns
    -------
    str
        ``host``.

    Raises
    ------
    InvalidArgumentError
        If ``host`` is not a loopback address.
    """
    if host == "localhost":
        return host
    try:
        ok = ipaddress.ip_address(host).is_loopback
    except ValueError:
        ok = False
    if not ok:
        raise InvalidArgumentError(f"{name} must be a loopback address such as '127.0.0.1' (a "
                                   f"simulated device stays on this machine), got {host!r}")
    return host


@dataclass
class Faults:
    """Faults waiting to be injected: each counter is used up one request at a time.

    Attributes
    ----------
    drop : int
        Replies not sent (the request is served; the client times out).
    delay : int
        Replies sent ``delay_seconds`` late.
    delay_seconds : float
    fail_writes : int
        Register writes answered with the exception "device failure" (nothing written).
    units : set of int or None
        The unit ids the faults hit (None: any).
    injected : dict of str to int
        How many of each were injected so far.
    """

    drop: int = 0
    delay: int = 0
    delay_seconds: float = 0.0
    fail_writes: int = 0
    units: set[int] | None = None
    injected: dict[str, int] = field(default_factory=lambda: {"drop": 0, "delay": 0,
                                                               "fail_writes": 0})

    def hits(self, unit: int) -> bool:
        """True if the faults apply to ``unit``."""
        return self.units is None or unit in self.units


class _Unit:
    """One inverter's register image (a list of registers from the base address)."""

    def __init__(self, unit_id: int, base: int, ratings: dict[str, float]) -> None:
        self.unit_id = unit_id
        self.base = base
        self.models: dict[int, tuple[ModelLayout, int]] = {}  # id -> (layout, address of ID)
        regs: list[int] = list(SUNS)
        for mid in MODELS:
            lay = layout(mid)
            start = base + len(regs)
            self.models[mid] = (lay, start)
            block = [0] * (lay.length + 2)
            for p in lay.points.values():
                block[p.offset:p.offset + p.size] = encode(p, None)
            block[0], block[1] = mid, lay.length
            regs += block
        regs += [END_MODEL, 0]
        self.registers = regs
        self.ratings = ratings
        self.last_set = {"WMaxLimPct": 0.0, "VarSet": 0.0}  # monotonic time of the last write
        self.reverted = {"WMaxLimPct": False, "VarSet": False}
        self._init_points()

    def address(self, model: int, point: str) -> int:
        """The Modbus address of a point."""
        lay, start = self.models[model]
        return start + lay.point(point).offset

    def set(self, model: int, point: str, value: Any) -> None:
        """Write a raw value into the image."""
        lay, start = self.models[model]
        p = lay.point(point)
        i = start - self.base + p.offset
        self.registers[i:i + p.size] = encode(p, value)

    def get(self, model: int, point: str) -> Any:
        """A raw value of the image."""
        from ._map import decode

        lay, start = self.models[model]
        p = lay.point(point)
        i = start - self.base + p.offset
        return decode(p, self.registers[i:i + p.size])

    def _init_points(self) -> None:
        r = self.ratings
        common: tuple[tuple[str, Any], ...] = (
            ("Mn", "feedbackopt"), ("Md", "simulated DER"), ("Vr", "1"),
            ("SN", f"FO-{self.unit_id:04d}"), ("DA", self.unit_id), ("Opt", None))
        for name, text in common:
            self.set(1, name, text)
        for name, sf in _SF_701.items():
            self.set(701, name, sf)
        self.set(701, "ACType", 2)
        for name, value in (("St", 1), ("InvSt", 1), ("ConnSt", 1), ("Alrm", 0)):
            self.set(701, name, value)
        for name, sf in _SF_702.items():
            self.set(702, name, sf)
        w, va, var = r["w_max"], r["va_max"], r["var_max"]
        ratings: tuple[tuple[str, float, int], ...] = (
                                ("WMaxRtg", w, 1), ("VAMaxRtg", va, 1), ("VarMaxInjRtg", var, 1),
                                ("VarMaxAbsRtg", var, 1), ("WMax", w, 1), ("VAMax", va, 1),
                                ("VarMaxInj", var, 1), ("VarMaxAbs", var, 1),
                                ("VNomRtg", r["v_nom"], -1), ("VNom", r["v_nom"], -1))
        for name, rating, sf in ratings:
            self.set(702, name, unscaled(rating, sf))
        for name, sf in _SF_704.items():
            self.set(704, name, sf)
        for name, value in (("WMaxLimPctEna", 0), ("WMaxLimPct", unscaled(100.0, -2)),
                            ("VarSetEna", 0), ("VarSetMod", _VARS_MODE), ("VarSet", 0),
                            ("WSetEna", 0), ("PFWInjEna", 0), ("PFWAbsEna", 0),
                            ("WMaxLimPctRvrtTms", 0), ("VarSetRvrtTms", 0),
                            ("WMaxLimPctRvrtRem", 0), ("VarSetRvrtRem", 0)):
            self.set(704, name, value)

    def touch(self, address: int, count: int, now: float) -> None:
        """Restart the revert timer of a set-point written in ``[address, address + count)``."""
        for name in self.last_set:
            a = self.address(704, name)
            if address <= a < address + count:
                self.last_set[name] = now
                self.reverted[name] = False

    def revert(self, now: float) -> bool:
        """Apply the revert values of model 704 whose timer ran out; True if one did.

        SunSpec 704: after ``<ctl>RvrtTms`` seconds (0: never) without a new ``<ctl>``
        write, the unit takes ``<ctl>Rvrt`` and ``<ctl>EnaRvrt``; ``<ctl>RvrtRem`` counts down.
        """
        changed = False
        for ctl in ("WMaxLimPct", "VarSet"):
            tms = self.get(704, f"{ctl}RvrtTms") or 0
            if tms <= 0:
                continue
            left = tms - (now - self.last_set[ctl])
            self.set(704, f"{ctl}RvrtRem", max(int(math.ceil(left)), 0))
            if left <= 0 and not self.reverted[ctl]:
                self.reverted[ctl] = True
                for point in (ctl, f"{ctl}Ena"):
                    value = self.get(704, f"{ctl}Rvrt" if point == ctl else f"{ctl}EnaRvrt")
                    if value is not None and value != self.get(704, point):
                        self.set(704, point, value)
                        changed = True
        return changed

    def writable(self, address: int, count: int) -> bool:
        """True if every register in ``[address, address + count)`` belongs to an RW point."""
        for a in range(address, address + count):
            ok = False
            for lay, start in self.models.values():
                off = a - start
                if 0 <= off < lay.length + 2:
                    ok = any(p.access == "RW" and p.offset <= off < p.offset + p.size
                             for p in lay.points.values())
                    break
            if not ok:
                return False
        return True

    def setpoint(self) -> tuple[float, float]:
        """The unit's commanded (P limit in W or None, Q in var) from model 704."""
        w_max = float(self.get(702, "WMax")) * 10.0
        p_lim = math.inf
        if self.get(704, "WMaxLimPctEna") == 1:
            p_lim = float(self.get(704, "WMaxLimPct")) * 10.0 ** _SF_704["WMaxLimPct_SF"] / 100 * w_max
        q = 0.0
        if self.get(704, "VarSetEna") == 1 and self.get(704, "VarSetMod") == _VARS_MODE:
            q = float(self.get(704, "VarSet")) * 10.0 ** _SF_704["VarSet_SF"]
        return p_lim, q


class InverterFleetServer:
    """A pymodbus TCP server simulating one SunSpec inverter per unit of a grid plant.

    Parameters
    ----------
    plant : GridPlant
        The grid behind the fleet; its unit k is the inverter with unit id ``unit_ids[k]``.
        Its input unit is ``plant.power_unit``; an inverter's available power is the unit's
        ``p_max`` and its rating the unit's ``s_inv``.
    unit_ids : sequence of int, optional
        Modbus unit ids (default 1 .. m).
    host : str
        A loopback address (default "127.0.0.1"); anything else is refused.
    port : int
        TCP port; 0 (the default) picks a free one (see :attr:`port` after :meth:`start`).
    v_nominal : float
        Line-to-neutral nominal voltage (V) that 1 pu stands for.

    Notes
    -----
    Use it as a context manager (``with InverterFleetServer(plant) as server: ...``) or call
    :meth:`start` and :meth:`stop`. The server runs in its own thread and event loop. Every
    register write is kept in :attr:`writes` as ``(unit_id, address, count)``.
    """

    def __init__(self, plant: Any, *, unit_ids: Sequence[int] | None = None,
                 host: str = "127.0.0.1", port: int = 0, v_nominal: float = 230.0) -> None:
        self.plant = plant
        m = int(plant.n_units)
        ids = list(range(1, m + 1)) if unit_ids is None else [int(i) for i in unit_ids]
        if len(ids) != m or len(set(ids)) != m or not all(1 <= i <= 247 for i in ids):
            raise InvalidArgumentError(f"unit_ids must be {m} distinct ids in 1..247, got {ids}")
        self.unit_ids = ids
        self.host = check_loopback(host)
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise InvalidArgumentError(f"port must be an int in 0..65535, got {port!r}")
        self._port = port
        self.v_nominal = float(v_nominal)
        sc = float(plant.unit_scale)
        g = plant.units
        self.p_available = g["p_max"].to_numpy(float)  # W
        s_inv = g["s_inv"].to_numpy(float)
        self.units: dict[int, _Unit] = {}
        for k, uid in enumerate(ids):
            s = s_inv[k] if np.isfinite(s_inv[k]) else self.p_available[k] / 0.9
            self.units[uid] = _Unit(uid, BASE_ADDRESS, {"w_max": self.p_available[k], "va_max": s,
                                                        "var_max": s, "v_nom": self.v_nominal})
        self._unit_scale = sc
        self.faults = Faults()
        self.writes: list[tuple[int, int, int]] = []
        self.n_power_flows = 0
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: Any = None
        self._error: BaseException | None = None
        self._update()

    # -- the physics -------------------------------------------------------------------------
    def injections(self) -> FloatArray:
        """The units' injections ``u = [p..., q...]`` in the plant's input unit, from model 704."""
        m = len(self.unit_ids)
        u = np.zeros(2 * m)
        for k, uid in enumerate(self.unit_ids):
            p_lim, q = self.units[uid].setpoint()
            u[k] = min(self.p_available[k], p_lim) / self._unit_scale
            u[m + k] = q / self._unit_scale
        return u

    def _update(self) -> None:
        """Run the power flow at the commanded injections and publish model 701.

        Called at start and when model 701 is read after a set-point changed (one power
        flow per new measurement, not per register write).
        """
        self._dirty = False
        u = self.injections()
        y = np.asarray(self.plant.apply(u), dtype=float)
        self.n_power_flows += 1
        vm = y[self.plant.voltage_slice]
        buses = self.plant.units["bus"].to_numpy()
        m = len(self.unit_ids)
        for k, uid in enumerate(self.unit_ids):
            unit = self.units[uid]
            p, q = u[k] * self._unit_scale, u[m + k] * self._unit_scale
            v = float(vm[int(buses[k])]) * self.v_nominal
            s = math.hypot(p, q)
            values = {"W": unscaled(p, 1), "Var": unscaled(q, 1), "VA": unscaled(s, 1),
                      "PF": unscaled(p / s if s > 0 else 1.0, -3), "A": unscaled(s / (3 * v), -1),
                      "LNV": unscaled(v, -2), "LLV": unscaled(v * math.sqrt(3), -2),
                      "Hz": unscaled(50.0, -2)}
            for ph, nxt in (("1", "2"), ("2", "3"), ("3", "1")):
                values[f"WL{ph}"] = unscaled(p / 3, 1)
                values[f"VarL{ph}"] = unscaled(q / 3, 1)
                values[f"VL{ph}"] = unscaled(v, -2)
                values[f"VL{ph}L{nxt}"] = unscaled(v * math.sqrt(3), -2)
            for name, value in values.items():
                unit.set(701, name, value)

    # -- the Modbus side ---------------------------------------------------------------------
    async def _action(self, unit_id: int, function_code: int, start_address: int, address: int,
                      count: int, registers: list[int], set_values: Any) -> Any:
        from pymodbus.constants import ExcCodes

        unit = self.units[unit_id]
        faults = self.faults
        if set_values is not None and function_code in (6, 16):
            if faults.fail_writes > 0 and faults.hits(unit_id):
                faults.fail_writes -= 1
                faults.injected["fail_writes"] += 1
                return ExcCodes.DEVICE_FAILURE
            if not unit.writable(address, count):
                return ExcCodes.ILLEGAL_ADDRESS
            with self._lock:
                self.writes.append((unit_id, address, count))
                i = address - unit.base
                unit.registers[i:i + count] = [int(v) for v in set_values]
                unit.touch(address, count, time.monotonic())
                self._dirty = True  # the power flow runs when a measurement is read
        elif self._dirty:
            lay, start = unit.models[701]
            if address < start + lay.length + 2 and start < address + count:
                with self._lock:
                    self._update()
        if faults.delay > 0 and faults.hits(unit_id):
            faults.delay -= 1
            faults.injected["delay"] += 1
            await asyncio.sleep(faults.delay_seconds)
        with self._lock:
            off = unit.base - start_address
            registers[off:off + len(unit.registers)] = unit.registers
        return None

    async def _revert_timers(self) -> None:
        """Run the units' revert timers (model 704) every 50 ms."""
        while True:
            await asyncio.sleep(0.05)
            with self._lock:
                now = time.monotonic()
                if any([u.revert(now) for u in self.units.values()]):
                    self._dirty = True

    def _trace_packet(self, sending: bool, data: bytes) -> bytes:
        if sending and self.faults.drop > 0 and len(data) > 6 and self.faults.hits(data[6]):
            self.faults.drop -= 1
            self.faults.injected["drop"] += 1
            return b""
        return data

    def inject(self, *, drop: int = 0, delay: int = 0, delay_seconds: float = 0.0,
               fail_writes: int = 0, units: Sequence[int] | None = None) -> None:
        """Queue faults: ``drop`` replies, ``delay`` replies by ``delay_seconds``, fail
        ``fail_writes`` register writes, on ``units`` (default any)."""
        for name, value in (("drop", drop), ("delay", delay), ("fail_writes", fail_writes)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise InvalidArgumentError(f"{name} must be an int >= 0, got {value!r}")
        if not (math.isfinite(delay_seconds) and delay_seconds >= 0):
            raise InvalidArgumentError(f"delay_seconds must be >= 0, got {delay_seconds!r}")
        f = self.faults
        f.drop += drop
        f.delay += delay
        f.delay_seconds = float(delay_seconds)
        f.fail_writes += fail_writes
        f.units = None if units is None else {int(u) for u in units}

    @property
    def port(self) -> int:
        """The TCP port the server listens on (known after :meth:`start`)."""
        return self._port

    def start(self, timeout: float = 10.0) -> InverterFleetServer:
        """Start serving in a background thread; returns when the port is bound."""
        try:
            from pymodbus.server import ModbusTcpServer
            from pymodbus.simulator import SimData, SimDevice
            from pymodbus.simulator.simutils import DataType
        except ImportError as exc:
            raise MissingDependencyError("the simulated fleet needs pymodbus >= 3.15: pip install "
                                         "'feedbackopt[devices]'") from exc
        if self._thread is not None:
            raise InvalidArgumentError("the server is already running")
        ready = threading.Event()

        async def serve() -> None:
            devices = [SimDevice(uid, simdata=[SimData(BASE_ADDRESS, values=list(u.registers),
                                                       datatype=DataType.REGISTERS)],
                                 action=partial(self._action, uid))
                       for uid, u in self.units.items()]
            self._server = ModbusTcpServer(devices, address=(self.host, self._port),
                                           trace_packet=self._trace_packet)
            try:
                await self._server.serve_forever(background=True)
                self._port = int(self._server.transport.sockets[0].getsockname()[1])
            except BaseException as exc:
                self._error = exc
                ready.set()
                return
            ready.set()
            watch = asyncio.ensure_future(self._revert_timers())
            try:
                await self._server.serving
            finally:
                watch.cancel()

        def run() -> None:
            loop = asyncio.new_event_loop()
            self._loop = loop
            try:
                loop.run_until_complete(serve())
            finally:
                loop.close()

        self._thread = threading.Thread(target=run, name="sunspec-fleet", daemon=True)
        self._thread.start()
        if not ready.wait(timeout) or self._error is not None:
            self.stop()
            raise RuntimeError(f"the simulated fleet did not start on {self.host}:{self._port}: "
                               f"{self._error!r}")
        return self

    def stop(self) -> None:
        """Stop serving and join the thread."""
        if self._loop is not None and self._server is not None and self._thread is not None:
            if self._thread.is_alive():
                fut = asyncio.run_coroutine_threadsafe(self._server.shutdown(), self._loop)
                try:
                    fut.result(timeout=5)
                except Exception:  # noqa: BLE001 - the loop may already be gone
                    pass
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._thread = None
        self._server = None
        self._loop = None

    def __enter__(self) -> InverterFleetServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
