"""A source and a sink for a fleet of SunSpec inverters over Modbus TCP (pymodbus).

:class:`SunSpecFleet` talks to the inverters (one Modbus unit id each, behind one TCP
endpoint such as a gateway or :class:`~feedbackopt.devices.server.InverterFleetServer`): it
scans each unit's SunSpec map (``SunS``, then models by ID and length) and reads and writes
points by name, with the layouts of pysunspec2's model definitions.
:class:`SunSpecSource` reads model 701 (DER AC measurement: W, Var, phase voltages) and gives
the controller the voltages in pu; :class:`SunSpecSink` writes model 704 (DER AC controls:
the active power limit ``WMaxLimPct`` and the reactive power set-point ``VarSet``) and
enforces its own limits, rate limit and fallback (see :mod:`feedbackopt.devices.safety`).
Both meet :mod:`feedbackopt.online.protocols`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InvalidArgumentError, MissingDependencyError, PlantError
from ._map import (
    BASE_ADDRESS,
    END_MODEL,
    SUNS,
    ModelLayout,
    decode,
    encode,
    layout,
    scaled,
    unscaled,
)
from .safety import SetpointGuard

FloatArray = NDArray[np.float64]

__all__ = ["SunSpecFleet", "SunSpecSource", "SunSpecSink", "DeviceError", "read_ratings",
           "SINK_POINTS", "REVERT_POINTS"]

#: the only points of model 704 the sink ever writes
SINK_POINTS = ("WMaxLimPctEna", "WMaxLimPct", "VarSetEna", "VarSetMod", "VarSet")
#: and, with ``revert_after``, the revert values and timers of the same controls
REVERT_POINTS = ("WMaxLimPctRvrt", "WMaxLimPctEnaRvrt", "WMaxLimPctRvrtTms", "VarSetRvrt",
                 "VarSetEnaRvrt", "VarSetRvrtTms")
_READ_BACK = ("WMaxLimPctEna", "WMaxLimPct", "VarSetEna", "VarSetMod", "VarSet",
              "WMaxLimPct_SF", "VarSet_SF")
_VARS_MODE = 4

_log = logging.getLogger(__name__)


class DeviceError(PlantError):
    """A device did not answer, answered with a Modbus exception, or has no such model."""


class SunSpecFleet:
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
    """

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
        self._lock = threading.RLock()  # a watchdog thread may write beside the loop

    # -- connection --------------------------------------------------------------------------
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
        for uid in self.unit_ids:
            self.models[uid] = self.scan(uid)
            missing = [m for m in (701, 702, 704) if m not in self.models[uid]]
            if missing:
                raise DeviceError(f"unit {uid} has no SunSpec model {missing} (found "
                                  f"{sorted(self.models[uid])})")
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

    # -- registers ---------------------------------------------------------------------------
    def read_registers(self, unit: int, address: int, count: int) -> list[int]:
        """Read ``count`` holding registers; :class:`DeviceError` when no good reply comes."""
        if self._client is None:
            raise DeviceError("not connected: call connect() first")
        self.n_requests += 1
        try:
            with self._lock:
                rr = self._client.read_holding_registers(address, count=count, device_id=unit)
        except Exception as exc:  # noqa: BLE001 - pymodbus raises its own IO errors on timeouts
            self.n_failed += 1
            raise DeviceError(f"unit {unit}: reading {count} registers at {address} failed: "
                              f"{exc}") from exc
        if rr.isError():
            self.n_failed += 1
            raise DeviceError(f"unit {unit}: reading {count} registers at {address}: {rr}")
        regs = list(rr.registers)
        if len(regs) != count:  # never decode a reply that is not the one asked for
            self.n_failed += 1
            raise DeviceError(f"unit {unit}: asked for {count} registers at {address}, got "
                              f"{len(regs)}")
        return regs

    def write_registers(self, unit: int, address: int, values: Sequence[int]) -> None:
        """Write holding registers; :class:`DeviceError` when the device does not confirm."""
        if self._client is None:
            raise DeviceError("not connected: call connect() first")
        self.n_requests += 1
        try:
            with self._lock:
                rr = self._client.write_registers(address, list(values), device_id=unit)
        except Exception as exc:  # noqa: BLE001
            self.n_failed += 1
            raise DeviceError(f"unit {unit}: writing {len(values)} registers at {address} "
                              f"failed: {exc}") from exc
        if rr.isError():
            self.n_failed += 1
            raise DeviceError(f"unit {unit}: writing registers at {address}: {rr}")

    def scan(self, unit: int) -> dict[int, int]:
        """The models of a unit's map: ``{model id: address of its ID register}``."""
        head = self.read_registers(unit, self.base_address, 2)
        if tuple(head) != SUNS:
            raise DeviceError(f"unit {unit}: no SunSpec marker 'SunS' at {self.base_address}")
        found: dict[int, int] = {}
        addr = self.base_address + 2
        for _ in range(256):
            mid, length = self.read_registers(unit, addr, 2)
            if mid == END_MODEL:
                return found
            found.setdefault(mid, addr)
            addr += 2 + length
        raise DeviceError(f"unit {unit}: no end model within 256 models")

    # -- points ------------------------------------------------------------------------------
    def _where(self, unit: int, model: int) -> tuple[ModelLayout, int]:
        try:
            return layout(model), self.models[unit][model]
        except KeyError:
            raise DeviceError(f"unit {unit} has no scanned model {model}") from None

    def read_points(self, unit: int, model: int, names: Sequence[str]) -> dict[str, Any]:
        """Raw values of points of a model, read in one request spanning them."""
        lay, start = self._where(unit, model)
        pts = [lay.point(n) for n in names]
        lo = min(p.offset for p in pts)
        hi = max(p.offset + p.size for p in pts)
        regs = self.read_registers(unit, start + lo, hi - lo)
        return {p.name: decode(p, regs[p.offset - lo:p.offset - lo + p.size]) for p in pts}

    def write_point(self, unit: int, model: int, name: str, raw: int) -> None:
        """Write one point's raw value."""
        lay, start = self._where(unit, model)
        p = lay.point(name)
        if p.access != "RW":
            raise InvalidArgumentError(f"{name} of model {model} is read-only")
        self.write_registers(unit, start + p.offset, encode(p, raw))

    def address(self, unit: int, model: int, name: str) -> tuple[int, int]:
        """``(address, count)`` of a point on a unit."""
        lay, start = self._where(unit, model)
        p = lay.point(name)
        return start + p.offset, p.size


_MEASURED = ("W", "Var", "VL1", "VL2", "VL3", "LNV", "W_SF", "Var_SF", "V_SF")
_RATINGS = ("WMaxRtg", "VAMaxRtg", "VarMaxInjRtg", "VarMaxAbsRtg", "VNomRtg", "WMax",
            "W_SF", "VA_SF", "Var_SF", "V_SF")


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
    raw = fleet.read_points(unit, 702, _RATINGS)
    sf = {"W": raw["W_SF"], "VA": raw["VA_SF"], "Var": raw["Var_SF"], "V": raw["V_SF"]}
    kind = {"WMaxRtg": "W", "WMax": "W", "VAMaxRtg": "VA", "VarMaxInjRtg": "Var",
            "VarMaxAbsRtg": "Var", "VNomRtg": "V"}
    return {name: scaled(raw[name], sf[k]) for name, k in kind.items()}


class SunSpecSource:
    """Measurements from model 701 of each inverter: ``read() -> y``, voltages in pu.

    Parameters
    ----------
    fleet : SunSpecFleet
        Connected.
    v_nominal : float or array_like, optional
        Volts that 1 pu stands for, per unit (default: each unit's ``VNomRtg`` of model 702).
    phases : bool
        One output per phase and unit (``y`` of shape (3 m,), unit k's ``VL1, VL2, VL3`` at
        ``3k .. 3k + 2``) instead of one per unit (their mean), for a three-phase model.
    clock : callable, optional
        ``clock() -> seconds`` (default ``time.monotonic``; pass ``SimulatedClock().now`` to
        run with the runner's simulated time).

    Notes
    -----
    ``y[k]`` is the mean of the implemented phase voltages ``VL1, VL2, VL3`` of unit k
    (``LNV`` if none), divided by its nominal voltage (with ``phases``: each phase, NaN where
    not implemented). A unit that does not answer gives NaN
    (the runner's ``missing`` policy decides); if no unit answers, ``read`` raises
    ``TimeoutError`` (a late measurement). :attr:`last` keeps each unit's newest W, Var and
    phase voltages; :meth:`age` says how old the newest complete measurement is.
    """

    def __init__(self, fleet: SunSpecFleet, *, v_nominal: Any = None, phases: bool = False,
                 clock: Callable[[], float] | None = None) -> None:
        self.fleet = fleet
        self.phases = bool(phases)
        m = len(fleet.unit_ids)
        if v_nominal is None:
            v = np.array([read_ratings(fleet, u)["VNomRtg"] for u in fleet.unit_ids])
        else:
            v = np.broadcast_to(np.asarray(v_nominal, dtype=float), (m,)).copy()
        if not np.all(np.isfinite(v) & (v > 0)):
            raise InvalidArgumentError(f"v_nominal must be > 0 V per unit (model 702 VNomRtg or "
                                       f"given), got {v.tolist()}")
        self.v_nominal = v
        self.clock = clock or time.monotonic
        self.labels = ([f"v[{u}].L{ph}" for u in fleet.unit_ids for ph in (1, 2, 3)] if phases
                       else [f"v[{u}]" for u in fleet.unit_ids])
        self.last: dict[int, dict[str, float]] = {}
        self.last_complete: float | None = None
        self.n_unit_failures = 0

    def read_unit(self, unit: int) -> dict[str, float]:
        """W, Var, VL1..VL3 and LNV of a unit, scaled (NaN where not implemented)."""
        raw = self.fleet.read_points(unit, 701, _MEASURED)
        out = {"W": scaled(raw["W"], raw["W_SF"]), "Var": scaled(raw["Var"], raw["Var_SF"])}
        for name in ("VL1", "VL2", "VL3", "LNV"):
            out[name] = scaled(raw[name], raw["V_SF"])
        return out

    def read(self) -> FloatArray:
        """The voltages (pu) at the inverters, NaN for a unit that did not answer."""
        y = np.full(len(self.labels), np.nan)
        answered = 0
        for k, uid in enumerate(self.fleet.unit_ids):
            try:
                values = self.read_unit(uid)
            except DeviceError as exc:
                self.n_unit_failures += 1
                _log.info("measurement of unit %s missing: %s", uid, exc)
                continue
            self.last[uid] = values
            answered += 1
            volts = [values[n] for n in ("VL1", "VL2", "VL3")]
            if self.phases:
                y[3 * k:3 * k + 3] = np.asarray(volts) / self.v_nominal[k]
                continue
            known = [v for v in volts if math.isfinite(v)]
            y[k] = (float(np.mean(known)) if known else values["LNV"]) / self.v_nominal[k]
        if answered == 0:
            raise TimeoutError("no inverter answered")
        if answered == len(self.fleet.unit_ids):
            self.last_complete = self.clock()
        return y

    def age(self) -> float:
        """Seconds since the newest complete measurement (inf before the first)."""
        if self.last_complete is None:
            return math.inf
        return self.clock() - self.last_complete


class SunSpecSink:
    """Set-points to model 704 of each inverter: ``write(u) -> applied u``, guarded.

    ``u = [p_1 .. p_m, q_1 .. q_m]`` in the controller's input unit (``unit_scale`` W per
    unit: 1e3 for kW, a :class:`~feedbackopt.grid.GridPlant`'s default). ``p_k`` becomes the
    active power limit ``WMaxLimPct`` (percent of model 702's ``WMax``), ``q_k`` the reactive
    power set-point ``VarSet`` in var (``VarSetMod = VARS``), both enabled at the first write.

    Parameters
    ----------
    fleet : SunSpecFleet
        Connected.
    unit_scale : float
        W (and var) per input unit.
    p_min, p_max, q_min, q_max : float or array_like (m,), optional
        Set-point limits in input units; they are intersected with the ratings of model
        702 (``[0, WMax]`` and ``[-VarMaxAbsRtg, VarMaxInjRtg]``), so that no limit given
        here can command an inverter beyond its capability.
    max_rate : float or array_like (2 m,), optional
        Largest change per second of each entry (input units per second).
    safe_setpoint : array_like (2 m,), optional
        What the inverters get when the controller stops (:meth:`close`, the watchdog) or
        the measurements are stale (default: no curtailment, ``p = WMax``, and ``q = 0``).
    stale_after : float, optional
        With ``source``: when its newest complete measurement is older than this (s; before
        the first one: the time since the sink was made), the sink writes the safe
        set-point instead of ``u``.
    source : SunSpecSource, optional
        Whose measurement age counts.
    revert_after : float, optional
        Seconds (whole, >= 1) after which each inverter itself returns to the safe set-point
        when no new set-point arrives: model 704's revert timers (``WMaxLimPctRvrtTms``,
        ``VarSetRvrtTms``) with the safe set-point as revert values, written at the first
        write. Unlike the watchdog, this outlives the controller's process.
    read_back : bool
        Read model 704 back after writing and return what the inverters hold.
    clock : callable, optional
        ``clock() -> seconds`` for the rate limit and staleness (default ``time.monotonic``).

    Notes
    -----
    The sink writes only the points :data:`SINK_POINTS` of model 704 (their addresses are
    fixed at construction and every write is checked against them). A unit whose write
    fails keeps its last applied set-point (counted in :attr:`n_write_failures`); if every
    unit fails, :meth:`write` raises :class:`~feedbackopt.online.SetpointRejected`. A
    non-finite ``u`` is rejected without writing anything.
    """

    def __init__(self, fleet: SunSpecFleet, *, unit_scale: float = 1e3, p_min: Any = None,
                 p_max: Any = None, q_min: Any = None, q_max: Any = None,
                 max_rate: Any = None, safe_setpoint: Any = None,
                 stale_after: float | None = None, source: SunSpecSource | None = None,
                 revert_after: float | None = None, read_back: bool = True,
                 clock: Callable[[], float] | None = None) -> None:
        if not (math.isfinite(unit_scale) and unit_scale > 0):
            raise InvalidArgumentError(f"unit_scale must be > 0 (W per input unit), got {unit_scale!r}")
        if stale_after is not None and source is None:
            raise InvalidArgumentError("stale_after needs source= (whose measurements go stale)")
        if revert_after is not None and not (math.isfinite(revert_after) and revert_after >= 1):
            raise InvalidArgumentError(f"revert_after must be >= 1 second, got {revert_after!r}")
        self.revert_after = None if revert_after is None else int(math.ceil(revert_after))
        self.fleet, self.unit_scale, self.source = fleet, float(unit_scale), source
        self.read_back = bool(read_back)
        self.clock = clock or time.monotonic
        ids = fleet.unit_ids
        m = len(ids)
        ratings = [read_ratings(fleet, u) for u in ids]
        self.w_max = np.array([r["WMax"] if math.isfinite(r["WMax"]) else r["WMaxRtg"]
                               for r in ratings])
        if not np.all(np.isfinite(self.w_max) & (self.w_max > 0)):
            raise DeviceError(f"model 702 gives no WMax or WMaxRtg for some unit: {self.w_max}")
        var_inj = np.array([r["VarMaxInjRtg"] for r in ratings])
        var_abs = np.array([r["VarMaxAbsRtg"] for r in ratings])
        var_inj = np.where(np.isfinite(var_inj), var_inj, 0.0)  # no rating: no Q at all
        var_abs = np.where(np.isfinite(var_abs), var_abs, 0.0)
        sc = self.unit_scale

        def limit(value: Any, rating: np.ndarray, name: str, upper: bool) -> np.ndarray:
            if value is None:
                return rating
            arr = np.broadcast_to(np.asarray(value, dtype=float), (m,))
            if np.any(np.isnan(arr)):
                raise InvalidArgumentError(f"{name} must be numbers, got {np.asarray(value).tolist()}")
            return np.minimum(arr, rating) if upper else np.maximum(arr, rating)

        lower = np.concatenate([limit(p_min, np.zeros(m), "p_min", False),
                                limit(q_min, -var_abs / sc, "q_min", False)])
        upper = np.concatenate([limit(p_max, self.w_max / sc, "p_max", True),
                                limit(q_max, var_inj / sc, "q_max", True)])
        if safe_setpoint is None:
            safe_setpoint = np.concatenate([np.clip(self.w_max / sc, lower[:m], upper[:m]),
                                            np.clip(np.zeros(m), lower[m:], upper[m:])])
        self.guard = SetpointGuard(lower, upper, safe_setpoint=safe_setpoint, max_rate=max_rate,
                                   stale_after=stale_after)
        points = SINK_POINTS + (REVERT_POINTS if self.revert_after is not None else ())
        self.allowed = {(u, *fleet.address(u, 704, name)) for u in ids for name in points}
        self.labels = [f"p[{u}]" for u in ids] + [f"q[{u}]" for u in ids]
        self._enabled: set[int] = set()
        self.n_writes = self.n_write_failures = self.n_fallbacks = 0
        self.n_clipped = self.n_rate_limited = self.n_rejected = 0
        self.applied = self._read_applied(np.concatenate([self.w_max / sc, np.zeros(m)]))
        self._created = self.clock()
        self.guard.commit(self.applied, self._created)
        self._watchdog: threading.Thread | None = None
        self._watchdog_stop = threading.Event()
        self._last_write_wall = time.monotonic()

    # -- registers ---------------------------------------------------------------------------
    def _write(self, unit: int, name: str, raw: int) -> None:
        address, count = self.fleet.address(unit, 704, name)
        if (unit, address, count) not in self.allowed:  # never anything else
            raise InvalidArgumentError(f"the sink is not configured to write {name} of unit {unit}")
        self.fleet.write_point(unit, 704, name, raw)

    def _read_applied(self, default: FloatArray) -> FloatArray:
        """What each unit's model 704 holds, in input units (``default`` where unreadable)."""
        m = len(self.fleet.unit_ids)
        out = np.asarray(default, dtype=float).copy()
        for k, uid in enumerate(self.fleet.unit_ids):
            try:
                raw = self.fleet.read_points(uid, 704, _READ_BACK)
            except DeviceError:
                continue
            if raw["WMaxLimPctEna"] == 1 and raw["WMaxLimPct"] is not None:
                out[k] = scaled(raw["WMaxLimPct"], raw["WMaxLimPct_SF"]) / 100 * self.w_max[k]
            else:
                out[k] = self.w_max[k]
            out[k] /= self.unit_scale
            if raw["VarSetEna"] == 1 and raw["VarSetMod"] == _VARS_MODE:
                out[m + k] = scaled(raw["VarSet"], raw["VarSet_SF"]) / self.unit_scale
            else:
                out[m + k] = 0.0
        return out

    def _arm_revert(self, uid: int, k: int, sfs: dict[str, Any]) -> None:
        """Write the safe set-point as the unit's revert values and start its timers."""
        m = len(self.fleet.unit_ids)
        safe = self.guard.safe_setpoint
        self._write(uid, "WMaxLimPctRvrt", max(unscaled(
            100.0 * safe[k] * self.unit_scale / self.w_max[k], sfs["WMaxLimPct_SF"]), 0))
        self._write(uid, "VarSetRvrt", unscaled(safe[m + k] * self.unit_scale, sfs["VarSet_SF"]))
        for name in ("WMaxLimPctEnaRvrt", "VarSetEnaRvrt"):
            self._write(uid, name, 1)
        for name in ("WMaxLimPctRvrtTms", "VarSetRvrtTms"):
            self._write(uid, name, int(self.revert_after or 0))

    def _send(self, target: FloatArray) -> tuple[FloatArray, int]:
        """Write ``target`` to every unit; returns what they hold and how many failed."""
        m = len(self.fleet.unit_ids)
        applied = self.applied.copy()
        failed = 0
        for k, uid in enumerate(self.fleet.unit_ids):
            try:
                sfs = self.fleet.read_points(uid, 704, ("WMaxLimPct_SF", "VarSet_SF"))
                pct = unscaled(100.0 * target[k] * self.unit_scale / self.w_max[k],
                               sfs["WMaxLimPct_SF"])
                var = unscaled(target[m + k] * self.unit_scale, sfs["VarSet_SF"])
                if uid not in self._enabled:
                    self._write(uid, "VarSetMod", _VARS_MODE)
                    if self.revert_after is not None:
                        self._arm_revert(uid, k, sfs)
                self._write(uid, "WMaxLimPct", max(pct, 0))
                self._write(uid, "VarSet", var)
                if uid not in self._enabled:
                    self._write(uid, "WMaxLimPctEna", 1)
                    self._write(uid, "VarSetEna", 1)
                    self._enabled.add(uid)
            except DeviceError as exc:
                failed += 1
                self.n_write_failures += 1
                _log.warning("set-point of unit %s not written, it keeps its last: %s", uid, exc)
                continue
            applied[k] = scaled(pct, sfs["WMaxLimPct_SF"]) / 100 * self.w_max[k] / self.unit_scale
            applied[m + k] = scaled(var, sfs["VarSet_SF"]) / self.unit_scale
        if self.read_back:
            applied = self._read_applied(applied)
        return applied, failed

    # -- the sink protocol -------------------------------------------------------------------
    def write(self, u: Any) -> FloatArray:
        """Send ``u`` through the guard; return what the inverters applied."""
        from ..online.protocols import SetpointRejected

        now = self.clock()
        self._last_write_wall = time.monotonic()
        age = 0.0
        if self.source is not None:  # before the first measurement: since the sink started
            age = min(self.source.age(), now - self._created)
        try:
            decision = self.guard.decide(u, now=now, measurement_age=age)
        except InvalidArgumentError as exc:
            self.n_rejected += 1
            raise SetpointRejected(str(exc)) from exc
        self.n_clipped += int(decision.clipped)
        self.n_rate_limited += int(decision.rate_limited)
        self.n_fallbacks += int(decision.fallback)
        if decision.fallback:
            _log.warning("measurements %.3g s old (> %s s): safe set-point written", age,
                         self.guard.stale_after)
        applied, failed = self._send(decision.u)
        self.n_writes += 1
        self.applied = applied
        self.guard.commit(applied, now)
        if failed == len(self.fleet.unit_ids):
            raise SetpointRejected(f"no inverter accepted the set-point ({failed} writes failed)")
        return applied.copy()

    def fallback(self) -> FloatArray:
        """Write the safe set-point now (not rate-limited); return what was applied."""
        applied, _ = self._send(self.guard.safe_setpoint.copy())
        self.n_fallbacks += 1
        self.applied = applied
        self.guard.commit(applied, self.clock())
        return applied.copy()

    def start_watchdog(self, timeout: float) -> None:
        """Write the safe set-point when no :meth:`write` came for ``timeout`` wall seconds
        (a stopped or hung controller); again after each later silence."""
        if not (math.isfinite(timeout) and timeout > 0):
            raise InvalidArgumentError(f"timeout must be > 0 seconds, got {timeout!r}")
        if self._watchdog is not None:
            raise InvalidArgumentError("the watchdog is already running")
        self._watchdog_stop.clear()
        self._last_write_wall = time.monotonic()

        def watch() -> None:
            fired_for = None
            while not self._watchdog_stop.wait(min(timeout / 4, 0.5)):
                last = self._last_write_wall
                if time.monotonic() - last > timeout and fired_for != last:
                    fired_for = last
                    try:
                        self.fallback()
                    except Exception as exc:  # noqa: BLE001 - keep watching
                        _log.error("watchdog could not write the safe set-point: %s", exc)

        self._watchdog = threading.Thread(target=watch, name="sunspec-watchdog", daemon=True)
        self._watchdog.start()

    def stop_watchdog(self) -> None:
        """Stop the watchdog thread."""
        self._watchdog_stop.set()
        if self._watchdog is not None:
            self._watchdog.join(timeout=5)
        self._watchdog = None

    def close(self, *, fallback: bool = True) -> None:
        """Stop the watchdog and, by default, leave the inverters at the safe set-point."""
        self.stop_watchdog()
        if fallback:
            self.fallback()
