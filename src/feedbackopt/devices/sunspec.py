"""A source and a sink for a fleet of SunSpec inverters over Modbus TCP (pymodbus).

:class:`SunSpecSource` reads model 701 (DER AC measurement: W, Var, phase voltages) and gives
the controller the voltages in pu; :class:`SunSpecSink` writes model 704 (DER AC controls:
the active power limit ``WMaxLimPct`` and the reactive power set-point ``VarSet``) and
enforces its own limits, rate limit and fallback (see :mod:`feedbackopt.devices.safety`).
Both meet :mod:`feedbackopt.online.protocols` over a :class:`~feedbackopt.devices.fleet.
SunSpecFleet`; their asyncio twins (:mod:`feedbackopt.devices.aio`) run the same register
plans (:mod:`feedbackopt.devices.fleet`) over pymodbus' asyncio client.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InvalidArgumentError
from ._map import scaled, unscaled
from .fleet import (
    DeviceError,
    Plan,
    ReadPoints,
    SunSpecFleet,
    WritePoint,
    drive,
    ratings_plan,
    read_ratings,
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
_MEASURED = ("W", "Var", "VL1", "VL2", "VL3", "LNV", "W_SF", "Var_SF", "V_SF")

_log = logging.getLogger(__name__)


class SourceCore:
    """What :class:`SunSpecSource` and its asyncio twin share: the register plans of a read."""

    def __init__(self, fleet: Any, *, v_nominal: Any = None, phases: bool = False,
                 clock: Callable[[], float] | None = None) -> None:
        self.fleet = fleet
        self.phases = bool(phases)
        m = len(fleet.unit_ids)
        self.v_nominal: FloatArray | None = None
        if v_nominal is not None:
            self._set_nominal(np.broadcast_to(np.asarray(v_nominal, dtype=float), (m,)).copy())
        self.clock = clock or time.monotonic
        self.labels = ([f"v[{u}].L{ph}" for u in fleet.unit_ids for ph in (1, 2, 3)] if phases
                       else [f"v[{u}]" for u in fleet.unit_ids])
        self.last: dict[int, dict[str, float]] = {}
        self.last_complete: float | None = None
        self.n_unit_failures = 0

    def _set_nominal(self, v: FloatArray) -> None:
        if not np.all(np.isfinite(v) & (v > 0)):
            raise InvalidArgumentError(f"v_nominal must be > 0 V per unit (model 702 VNomRtg or "
                                       f"given), got {v.tolist()}")
        self.v_nominal = v

    def _nominal_plan(self) -> Plan[None]:
        """Read each unit's VNomRtg (model 702) unless v_nominal was given."""
        if self.v_nominal is not None:
            return
        v = []
        for u in self.fleet.unit_ids:
            v.append((yield from ratings_plan(u))["VNomRtg"])
        self._set_nominal(np.array(v, dtype=float))

    def _unit(self, raw: dict[str, Any]) -> dict[str, float]:
        out = {"W": scaled(raw["W"], raw["W_SF"]), "Var": scaled(raw["Var"], raw["Var_SF"])}
        for name in ("VL1", "VL2", "VL3", "LNV"):
            out[name] = scaled(raw[name], raw["V_SF"])
        return out

    def _read_plan(self) -> Plan[FloatArray]:
        """The voltages (pu) at the inverters, NaN for a unit that did not answer."""
        yield from self._nominal_plan()
        assert self.v_nominal is not None
        y = np.full(len(self.labels), np.nan)
        answered = 0
        for k, uid in enumerate(self.fleet.unit_ids):
            try:
                values = self._unit((yield ReadPoints(uid, 701, _MEASURED)))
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


class SunSpecSource(SourceCore):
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
        super().__init__(fleet, v_nominal=v_nominal, phases=phases, clock=clock)
        drive(fleet, self._nominal_plan())

    def read_unit(self, unit: int) -> dict[str, float]:
        """W, Var, VL1..VL3 and LNV of a unit, scaled (NaN where not implemented)."""
        return self._unit(self.fleet.read_points(unit, 701, _MEASURED))

    def read(self) -> FloatArray:
        """The voltages (pu) at the inverters, NaN for a unit that did not answer."""
        return drive(self.fleet, self._read_plan())


class SinkCore:
    """What :class:`SunSpecSink` and its asyncio twin share: checks, the guard and the plans."""

    def __init__(self, fleet: Any, *, unit_scale: float = 1e3, p_min: Any = None,
                 p_max: Any = None, q_min: Any = None, q_max: Any = None,
                 max_rate: Any = None, safe_setpoint: Any = None,
                 stale_after: float | None = None, source: SourceCore | None = None,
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
        self._options = {"p_min": p_min, "p_max": p_max, "q_min": q_min, "q_max": q_max,
                         "max_rate": max_rate, "safe_setpoint": safe_setpoint,
                         "stale_after": stale_after}
        ids = fleet.unit_ids
        self.labels = [f"p[{u}]" for u in ids] + [f"q[{u}]" for u in ids]
        self._enabled: set[int] = set()
        self.n_writes = self.n_write_failures = self.n_fallbacks = 0
        self.n_clipped = self.n_rate_limited = self.n_rejected = 0
        #: whether :meth:`close` writes the safe set-point by default
        self.fallback_on_close = True
        self.guard: SetpointGuard | None = None
        self._last_write_wall = time.monotonic()
        self.allowed: set[tuple[int, int, int]] = set()
        self.applied = np.zeros(2 * len(ids))
        self.w_max = np.zeros(len(ids))
        self._created = self.clock()

    # -- setup: ratings, limits, the guard, what the inverters hold ------------------------------
    def _setup_plan(self) -> Plan[None]:
        ids = self.fleet.unit_ids
        ratings = []
        for u in ids:
            ratings.append((yield from ratings_plan(u)))
        self._configure(ratings)
        points = SINK_POINTS + (REVERT_POINTS if self.revert_after is not None else ())
        self.allowed = {(u, *self.fleet.address(u, 704, name)) for u in ids for name in points}
        m, sc = len(ids), self.unit_scale
        self.applied = yield from self._read_applied_plan(np.concatenate([self.w_max / sc,
                                                                          np.zeros(m)]))
        self._created = self.clock()
        self._guard().commit(self.applied, self._created)

    def _configure(self, ratings: list[dict[str, float]]) -> None:
        m, sc, o = len(ratings), self.unit_scale, self._options
        self.w_max = np.array([r["WMax"] if math.isfinite(r["WMax"]) else r["WMaxRtg"]
                               for r in ratings])
        if not np.all(np.isfinite(self.w_max) & (self.w_max > 0)):
            raise DeviceError(f"model 702 gives no WMax or WMaxRtg for some unit: {self.w_max}")
        var_inj = np.array([r["VarMaxInjRtg"] for r in ratings])
        var_abs = np.array([r["VarMaxAbsRtg"] for r in ratings])
        var_inj = np.where(np.isfinite(var_inj), var_inj, 0.0)  # no rating: no Q at all
        var_abs = np.where(np.isfinite(var_abs), var_abs, 0.0)

        def limit(value: Any, rating: np.ndarray, name: str, upper: bool) -> np.ndarray:
            if value is None:
                return rating
            arr = np.broadcast_to(np.asarray(value, dtype=float), (m,))
            if np.any(np.isnan(arr)):
                raise InvalidArgumentError(f"{name} must be numbers, got {np.asarray(value).tolist()}")
            return np.minimum(arr, rating) if upper else np.maximum(arr, rating)

        lower = np.concatenate([limit(o["p_min"], np.zeros(m), "p_min", False),
                                limit(o["q_min"], -var_abs / sc, "q_min", False)])
        upper = np.concatenate([limit(o["p_max"], self.w_max / sc, "p_max", True),
                                limit(o["q_max"], var_inj / sc, "q_max", True)])
        safe = o["safe_setpoint"]
        if safe is None:
            safe = np.concatenate([np.clip(self.w_max / sc, lower[:m], upper[:m]),
                                   np.clip(np.zeros(m), lower[m:], upper[m:])])
        self.guard = SetpointGuard(lower, upper, safe_setpoint=safe, max_rate=o["max_rate"],
                                   stale_after=o["stale_after"])

    def _guard(self) -> SetpointGuard:
        if self.guard is None:
            raise InvalidArgumentError("the sink is not set up yet (its first write reads the "
                                       "ratings)")
        return self.guard

    # -- registers ---------------------------------------------------------------------------
    def _write(self, unit: int, name: str, raw: int) -> WritePoint:
        """The request writing ``name`` of model 704; anything not configured is refused."""
        address, count = self.fleet.address(unit, 704, name)
        if (unit, address, count) not in self.allowed:  # never anything else
            raise InvalidArgumentError(f"the sink is not configured to write {name} of unit {unit}")
        return WritePoint(unit, 704, name, raw)

    def _read_applied_plan(self, default: FloatArray) -> Plan[FloatArray]:
        """What each unit's model 704 holds, in input units (``default`` where unreadable)."""
        m = len(self.fleet.unit_ids)
        out = np.asarray(default, dtype=float).copy()
        for k, uid in enumerate(self.fleet.unit_ids):
            try:
                raw = yield ReadPoints(uid, 704, _READ_BACK)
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

    def _arm_revert_plan(self, uid: int, k: int, sfs: dict[str, Any]) -> Plan[None]:
        """Write the safe set-point as the unit's revert values and start its timers."""
        m = len(self.fleet.unit_ids)
        safe = self._guard().safe_setpoint
        yield self._write(uid, "WMaxLimPctRvrt", max(unscaled(
            100.0 * safe[k] * self.unit_scale / self.w_max[k], sfs["WMaxLimPct_SF"]), 0))
        yield self._write(uid, "VarSetRvrt", unscaled(safe[m + k] * self.unit_scale,
                                                       sfs["VarSet_SF"]))
        for name in ("WMaxLimPctEnaRvrt", "VarSetEnaRvrt"):
            yield self._write(uid, name, 1)
        for name in ("WMaxLimPctRvrtTms", "VarSetRvrtTms"):
            yield self._write(uid, name, int(self.revert_after or 0))

    def _unit_plan(self, uid: int, k: int, target: FloatArray) -> Plan[tuple[float, float]]:
        """Write unit k's set-point; returns the (p, q) it was given, in input units."""
        m = len(self.fleet.unit_ids)
        sfs = yield ReadPoints(uid, 704, ("WMaxLimPct_SF", "VarSet_SF"))
        pct = unscaled(100.0 * target[k] * self.unit_scale / self.w_max[k], sfs["WMaxLimPct_SF"])
        var = unscaled(target[m + k] * self.unit_scale, sfs["VarSet_SF"])
        if uid not in self._enabled:
            yield self._write(uid, "VarSetMod", _VARS_MODE)
            if self.revert_after is not None:
                yield from self._arm_revert_plan(uid, k, sfs)
        yield self._write(uid, "WMaxLimPct", max(pct, 0))
        yield self._write(uid, "VarSet", var)
        if uid not in self._enabled:
            yield self._write(uid, "WMaxLimPctEna", 1)
            yield self._write(uid, "VarSetEna", 1)
            self._enabled.add(uid)
        return (scaled(max(pct, 0), sfs["WMaxLimPct_SF"]) / 100 * self.w_max[k] / self.unit_scale,
                scaled(var, sfs["VarSet_SF"]) / self.unit_scale)

    def _send_plan(self, target: FloatArray) -> Plan[tuple[FloatArray, int]]:
        """Write ``target`` to every unit; returns what they hold and how many failed."""
        m = len(self.fleet.unit_ids)
        applied = self.applied.copy()
        failed = 0
        for k, uid in enumerate(self.fleet.unit_ids):
            try:
                applied[k], applied[m + k] = yield from self._unit_plan(uid, k, target)
            except DeviceError as exc:
                failed += 1
                self.n_write_failures += 1
                _log.warning("set-point of unit %s not written, it keeps its last: %s", uid, exc)
        if self.read_back:
            applied = yield from self._read_applied_plan(applied)
        return applied, failed

    # -- the sink protocol, as plans ---------------------------------------------------------
    def _write_plan(self, u: Any) -> Plan[FloatArray]:
        """Send ``u`` through the guard; returns what the inverters applied."""
        from ..online.protocols import SetpointRejected

        guard = self._guard()
        now = self.clock()
        self._last_write_wall = time.monotonic()
        age = 0.0
        if self.source is not None:  # before the first measurement: since the sink started
            age = min(self.source.age(), now - self._created)
        try:
            decision = guard.decide(u, now=now, measurement_age=age)
        except InvalidArgumentError as exc:
            self.n_rejected += 1
            raise SetpointRejected(str(exc)) from exc
        self.n_clipped += int(decision.clipped)
        self.n_rate_limited += int(decision.rate_limited)
        self.n_fallbacks += int(decision.fallback)
        if decision.fallback:
            _log.warning("measurements %.3g s old (> %s s): safe set-point written", age,
                         guard.stale_after)
        applied, failed = yield from self._send_plan(decision.u)
        self.n_writes += 1
        self.applied = applied
        guard.commit(applied, now)
        if failed == len(self.fleet.unit_ids):
            raise SetpointRejected(f"no inverter accepted the set-point ({failed} writes failed)")
        return applied.copy()

    def _stale(self) -> bool:
        """True if the source's measurements are older than ``stale_after``."""
        if self.source is None or self.guard is None or self.guard.stale_after is None:
            return False
        return min(self.source.age(), self.clock() - self._created) > self.guard.stale_after

    def _watch_due(self, timeout: float, state: dict[str, Any]) -> str | None:
        """Why the watchdog writes the safe set-point now, once per episode (None: no)."""
        last = self._last_write_wall
        if time.monotonic() - last > timeout and state.get("fired_for") != last:
            state["fired_for"] = last
            return f"no set-point for {timeout:g} s"
        stale = self._stale()
        if stale and not state.get("stale"):
            state["stale"] = True
            return f"measurements older than {self.guard.stale_after if self.guard else 0:g} s"
        if not stale:
            state["stale"] = False
        return None

    def _watch_interval(self, timeout: float) -> float:
        """How often the watchdog looks: a quarter of its timeout or of ``stale_after``."""
        stale = self.guard.stale_after if self.guard is not None else None
        return min(timeout / 4, 0.5, math.inf if stale is None else stale / 4)

    @staticmethod
    def _check_timeout(timeout: float) -> float:
        if not (math.isfinite(timeout) and timeout > 0):
            raise InvalidArgumentError(f"timeout must be > 0 seconds, got {timeout!r}")
        return float(timeout)

    def _fallback_plan(self) -> Plan[FloatArray]:
        """Write the safe set-point now (not rate-limited); returns what was applied."""
        guard = self._guard()
        applied, failed = yield from self._send_plan(guard.safe_setpoint.copy())
        self.n_fallbacks += 1
        self.applied = applied
        guard.commit(applied, self.clock())
        if failed == len(self.fleet.unit_ids):
            raise DeviceError(f"no inverter took the safe set-point ({failed} writes failed)")
        return applied.copy()


class SunSpecSink(SinkCore):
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
        super().__init__(fleet, unit_scale=unit_scale, p_min=p_min, p_max=p_max, q_min=q_min,
                         q_max=q_max, max_rate=max_rate, safe_setpoint=safe_setpoint,
                         stale_after=stale_after, source=source, revert_after=revert_after,
                         read_back=read_back, clock=clock)
        drive(fleet, self._setup_plan())
        self._busy = threading.RLock()  # a write and the watchdog's fallback, one at a time
        self._watchdog: threading.Thread | None = None
        self._watchdog_stop = threading.Event()

    def write(self, u: Any) -> FloatArray:
        """Send ``u`` through the guard; return what the inverters applied."""
        with self._busy:
            return drive(self.fleet, self._write_plan(u))

    def fallback(self) -> FloatArray:
        """Write the safe set-point now (not rate-limited); return what was applied
        (:class:`~feedbackopt.devices.fleet.DeviceError` if no inverter took it)."""
        with self._busy:
            return drive(self.fleet, self._fallback_plan())

    def start_watchdog(self, timeout: float) -> None:
        """Write the safe set-point from a thread of its own when no :meth:`write` came for
        ``timeout`` wall seconds (a stopped or hung controller), again after each later
        silence, and when the source's measurements turn stale (``stale_after``) between
        writes (a runner holding its set-point through late measurements does not write)."""
        timeout = self._check_timeout(timeout)
        if self._watchdog is not None:
            raise InvalidArgumentError("the watchdog is already running")
        self._watchdog_stop.clear()
        self._last_write_wall = time.monotonic()

        def watch() -> None:
            state: dict[str, Any] = {}
            while not self._watchdog_stop.wait(self._watch_interval(timeout)):
                why = self._watch_due(timeout, state)
                if why is None:
                    continue
                _log.warning("watchdog: %s; safe set-point written", why)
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

    def close(self, *, fallback: bool | None = None) -> None:
        """Stop the watchdog and leave the inverters at the safe set-point (``fallback``;
        None: :attr:`fallback_on_close`, True unless changed)."""
        self.stop_watchdog()
        if self.fallback_on_close if fallback is None else fallback:
            self.fallback()
