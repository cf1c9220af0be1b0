"""SunSpec sources and sinks from the ``[source]`` and ``[sink]`` tables of ``feedbackopt online``.

::

    [source]
    type = "sunspec"
    host = "127.0.0.1"
    port = 1502
    unit_ids = [1, 2, 3, 4]        # one inverter each; y = their voltages (pu)
    timeout = 1.0                  # seconds per reply
    retries = 1
    # asyncio = true               # pymodbus' asyncio client, awaited in the runner's loop
    # v_nominal = 230.0            # default: each inverter's VNomRtg (model 702)
    # phases = true                # one voltage per phase and inverter

    [sink]
    type = "sunspec"               # the same connection when host, port and unit_ids agree
    host = "127.0.0.1"
    port = 1502
    unit_ids = [1, 2, 3, 4]        # u = [p per unit..., q per unit...]
    unit_scale = 1000.0            # W per input unit (kW)
    p_max = [15.0, 30.0, 8.0, 10.0]
    max_rate = 1.0                 # input units per second
    stale_after = 30.0             # seconds; the safe set-point when measurements are older
    safe_setpoint = [20.9, 41.29, 9.57, 12.02, 0.0, 0.0, 0.0, 0.0]
    watchdog = 10.0                # seconds without a write (or stale between writes): the safe
                                   # set-point (with asyncio: a task in the runner's loop)
    revert_after = 60              # the inverters' own revert timers (model 704), seconds
    on_exit = "safe"               # when the run ends: the safe set-point, or "hold" the last

A plain Modbus device (no SunSpec map) names its holding registers instead::

    [source]
    type = "modbus"
    host = "127.0.0.1"
    port = 1502
    unit_id = 1                    # or one per entry
    addresses = [100, 101]         # one register (or two, for 32-bit types) per output
    data_type = "uint16"           # int16, uint16, int32, uint32, float32; or one per entry
    scale = 0.0001                 # value = raw * scale + offset; or one per entry
    offset = 0.0

    [sink]
    type = "modbus"
    host = "127.0.0.1"
    port = 1502
    unit_id = 1
    addresses = [200, 202]
    data_type = "int32"
    scale = 0.001
    lower = [-5.0, -5.0]           # hard limits, required
    upper = [5.0, 5.0]
    max_rate = 1.0
    init = [[1, 199, 1]]           # [unit, address, value] written once before the first set-point

An error names the key (``sink.max_rate must be a number > 0 or a list of numbers``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from ..errors import InvalidArgumentError

__all__ = ["from_config", "SOURCE_KEYS", "SINK_KEYS", "MODBUS_SOURCE_KEYS", "MODBUS_SINK_KEYS"]

_CONNECTION = {"type", "host", "port", "unit_ids", "timeout", "retries", "asyncio"}
#: the keys of a ``[source]`` table of type "sunspec"
SOURCE_KEYS = _CONNECTION | {"v_nominal", "phases"}
#: the keys of a ``[source]`` table of type "modbus"
MODBUS_SOURCE_KEYS = {"type", "host", "port", "timeout", "retries", "asyncio", "unit_id",
                      "addresses", "data_type", "scale", "offset", "labels"}
#: the keys of a ``[sink]`` table of type "modbus"
MODBUS_SINK_KEYS = MODBUS_SOURCE_KEYS | {"lower", "upper", "max_rate", "safe_setpoint",
                                         "stale_after", "init", "read_back", "on_exit"}
#: the keys of a ``[sink]`` table of type "sunspec"
SINK_KEYS = _CONNECTION | {"unit_scale", "p_min", "p_max", "q_min", "q_max", "max_rate",
                           "safe_setpoint", "stale_after", "read_back", "watchdog",
                           "revert_after", "on_exit"}


def _number(table: Mapping[str, Any], role: str, key: str, *, positive: bool = True,
            default: float | None = None) -> float | None:
    if key not in table:
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or (positive and value <= 0):
        raise InvalidArgumentError(f"{role}.{key} must be a number{' > 0' if positive else ''}, "
                                   f"got {value!r}")
    return float(value)


def _numbers(table: Mapping[str, Any], role: str, key: str, size: int) -> Any:
    if key not in table:
        return None
    value = table[key]
    ok_scalar = isinstance(value, (int, float)) and not isinstance(value, bool)
    ok_list = (isinstance(value, list) and len(value) == size
               and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value))
    if not (ok_scalar or ok_list):
        raise InvalidArgumentError(f"{role}.{key} must be a number or a list of {size} numbers, "
                                   f"got {value!r}")
    return value


def _connection(table: Mapping[str, Any], role: str,
                ids: list[int] | None = None) -> tuple[str, int, list[int], float, int]:
    host = table.get("host", "127.0.0.1")
    if not isinstance(host, str) or not host:
        raise InvalidArgumentError(f"{role}.host must be a host name or address, got {host!r}")
    if "port" not in table:
        raise InvalidArgumentError(f"{role}.port is required (the Modbus TCP port)")
    port = table["port"]
    if isinstance(port, bool) or not isinstance(port, int) or not 0 < port <= 65535:
        raise InvalidArgumentError(f"{role}.port must be an int in 1..65535, got {port!r}")
    ids = table.get("unit_ids") if ids is None else ids
    if not (isinstance(ids, list) and ids and all(isinstance(u, int) and not isinstance(u, bool)
                                                  and 1 <= u <= 247 for u in ids)
            and len(set(ids)) == len(ids)):
        raise InvalidArgumentError(f"{role}.unit_ids must be a list of distinct Modbus unit ids "
                                   f"in 1..247, got {ids!r}")
    timeout = _number(table, role, "timeout", default=1.0)
    retries = table.get("retries", 1)
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise InvalidArgumentError(f"{role}.retries must be an int >= 0, got {retries!r}")
    assert timeout is not None
    return host, port, list(ids), timeout, retries


def from_config(table: Mapping[str, Any], *, role: str, problem: Any,
                shared: dict[str, Any]) -> Any:
    """A :class:`~feedbackopt.devices.sunspec.SunSpecSource` or ``SunSpecSink`` from a table.

    Parameters
    ----------
    table : mapping
        The ``[source]`` or ``[sink]`` table (``type = "sunspec"``; keys in
        :data:`SOURCE_KEYS` / :data:`SINK_KEYS`).
    role : {"source", "sink"}
        Which one to build.
    problem : Problem
        The configured problem: a source gives ``problem.n_outputs`` voltages (one per unit),
        a sink takes ``problem.n_inputs = 2 * units`` set-points.
    shared : dict
        State shared by the source and the sink of one run (one connection per fleet);
        ``shared["clock"]``, if given, is the run's ``clock() -> seconds`` (the rate limit
        and the staleness are timed on it).

    Returns
    -------
    SunSpecSource or SunSpecSink
        Connected (the sink with its watchdog started when ``watchdog`` is given).
    """
    from .sunspec import SunSpecFleet

    if role not in ("source", "sink"):
        raise InvalidArgumentError(f"role must be 'source' or 'sink', got {role!r}")
    kind = table.get("type")
    if kind == "modbus":
        return _modbus(table, role, problem, shared)
    if kind != "sunspec":
        raise InvalidArgumentError(f"{role}.type must be 'plant', 'sunspec' or 'modbus', got {kind!r}")
    keys = SOURCE_KEYS if role == "source" else SINK_KEYS
    extra = sorted(set(table) - keys)
    if extra:
        raise InvalidArgumentError(f"{role}.{extra[0]} is not a key of {role}.type = 'sunspec' "
                                   f"(keys: {', '.join(sorted(keys - {'type'}))})")
    host, port, ids, timeout, retries = _connection(table, role)
    m = len(ids)
    phases = table.get("phases", False)
    if not isinstance(phases, bool):
        raise InvalidArgumentError(f"{role}.phases must be true or false, got {phases!r}")
    n_y = 3 * m if phases else m
    if role == "source" and problem.n_outputs != n_y:
        raise InvalidArgumentError(f"source.unit_ids: {m} inverters give {n_y} voltages"
                                   f"{' (3 phases each)' if phases else ''}, the problem has "
                                   f"{problem.n_outputs} outputs (problem.outputs = 'units' "
                                   "keeps the voltages at the units' buses)")
    if role == "sink" and problem.n_inputs != 2 * m:
        raise InvalidArgumentError(f"sink.unit_ids: {m} inverters take {2 * m} set-points (P and "
                                   f"Q each), the problem has {problem.n_inputs} inputs")
    use_async = table.get("asyncio", False)
    if not isinstance(use_async, bool):
        raise InvalidArgumentError(f"{role}.asyncio must be true or false, got {use_async!r}")
    key = f"sunspec{'+asyncio' if use_async else ''}://{host}:{port}/{','.join(map(str, ids))}"
    fleet: Any = shared.get(key)
    if fleet is None:
        if use_async:
            fleet = _async_fleet(host, port, ids, timeout, retries)
        else:
            fleet = SunSpecFleet(host, port, ids, timeout=timeout, retries=retries).connect()
        shared[key] = fleet
    Source: Any
    Sink: Any
    if use_async:
        from .aio import AsyncSunSpecSink as Sink
        from .aio import AsyncSunSpecSource as Source
    else:
        from .sunspec import SunSpecSink as Sink
        from .sunspec import SunSpecSource as Source
    if role == "source":
        v_nominal = _numbers(table, role, "v_nominal", m)
        made = Source(fleet, v_nominal=v_nominal, phases=phases, clock=shared.get("clock"))
        shared[key + "#source"] = made
        return made
    return _sunspec_sink(table, m, fleet, Sink, shared.get(key + "#source"), shared.get("clock"))


def _sunspec_sink(table: Mapping[str, Any], m: int, fleet: Any, sink_cls: Any, source: Any,
                  clock: Any) -> Any:
    """The SunSpec sink of a ``[sink]`` table (its keys checked, named)."""
    role = "sink"
    stale_after = _number(table, role, "stale_after")
    if stale_after is not None and source is None:
        raise InvalidArgumentError("sink.stale_after needs a [source] of type 'sunspec' on the same "
                                   "host, port and unit_ids (and the same asyncio)")
    read_back = table.get("read_back", True)
    if not isinstance(read_back, bool):
        raise InvalidArgumentError(f"sink.read_back must be true or false, got {read_back!r}")
    limits = {k: _numbers(table, role, k, m) for k in ("p_min", "p_max", "q_min", "q_max")}
    max_rate = _numbers(table, role, "max_rate", 2 * m)
    safe = table.get("safe_setpoint")
    if safe is not None:
        safe = _numbers(table, role, "safe_setpoint", 2 * m)
        if not isinstance(safe, list):
            raise InvalidArgumentError(f"sink.safe_setpoint must be a list of {2 * m} numbers")
    try:
        sink = sink_cls(fleet, unit_scale=_number(table, role, "unit_scale", default=1e3) or 1e3,
                        max_rate=max_rate, safe_setpoint=safe, stale_after=stale_after,
                        source=source if stale_after is not None else None,
                        revert_after=_number(table, role, "revert_after"),
                        read_back=read_back, clock=clock, **limits)
    except InvalidArgumentError as exc:
        raise InvalidArgumentError(f"[sink]: {exc}") from exc
    on_exit = table.get("on_exit", "safe")
    if on_exit not in ("safe", "hold"):
        raise InvalidArgumentError(f"sink.on_exit must be 'safe' or 'hold', got {on_exit!r}")
    sink.fallback_on_close = on_exit == "safe"
    watchdog = _number(table, role, "watchdog")
    if watchdog is not None:
        sink.start_watchdog(watchdog)
    return sink


def _async_fleet(host: str, port: int, ids: list[int], timeout: float, retries: int, *,
                 cls: Any = None) -> Any:
    """An :class:`~feedbackopt.devices.fleet.AsyncSunSpecFleet`, checked now: connected and
    scanned in a loop of its own (outside a running loop) and closed again; the runner's
    loop connects it for the run."""
    import asyncio

    from .fleet import AsyncSunSpecFleet

    fleet = (cls or AsyncSunSpecFleet)(host, port, ids, timeout=timeout, retries=retries)
    try:
        asyncio.get_running_loop()
    except RuntimeError:
        async def probe() -> None:
            try:
                await fleet.connect()
            finally:
                fleet.close()

        asyncio.run(probe())
    return fleet


def _modbus(table: Mapping[str, Any], role: str, problem: Any, shared: dict[str, Any]) -> Any:
    """A :class:`~feedbackopt.devices.modbus.ModbusSource` or ``ModbusSink`` (or asyncio)."""
    from . import modbus as mb

    keys = MODBUS_SOURCE_KEYS if role == "source" else MODBUS_SINK_KEYS
    extra = sorted(set(table) - keys)
    if extra:
        raise InvalidArgumentError(f"{role}.{extra[0]} is not a key of {role}.type = 'modbus' "
                                   f"(keys: {', '.join(sorted(keys - {'type'}))})")
    size = problem.n_outputs if role == "source" else problem.n_inputs
    what = "outputs" if role == "source" else "inputs"
    addresses = table.get("addresses")
    if not isinstance(addresses, list) or len(addresses) != size:
        raise InvalidArgumentError(f"{role}.addresses must list one register per {what[:-1]}: the "
                                   f"problem has {size} {what}, got {addresses!r}")
    if "unit_id" not in table:
        raise InvalidArgumentError(f"{role}.unit_id is required (a Modbus unit id, or one per entry)")
    points = mb.registers(size, unit=table["unit_id"], addresses=addresses,
                          data_type=table.get("data_type", "int16"), scale=table.get("scale", 1.0),
                          offset=table.get("offset", 0.0), name=role)
    labels = table.get("labels")
    if labels is not None and not (isinstance(labels, list) and len(labels) == size
                                   and all(isinstance(v, str) for v in labels)):
        raise InvalidArgumentError(f"{role}.labels must be a list of {size} names, got {labels!r}")
    ids = sorted({q.unit for q in points})
    host, port, ids, timeout, retries = _connection(table, role, ids)
    use_async = table.get("asyncio", False)
    if not isinstance(use_async, bool):
        raise InvalidArgumentError(f"{role}.asyncio must be true or false, got {use_async!r}")
    key = f"modbus{'+asyncio' if use_async else ''}://{host}:{port}"
    fleet: Any = shared.get(key)
    if fleet is None:
        if use_async:
            fleet = _async_fleet(host, port, ids, timeout, retries, cls=mb.AsyncModbusTcp)
        else:
            fleet = mb.ModbusTcp(host, port, ids, timeout=timeout, retries=retries).connect()
        shared[key] = fleet
    clock = shared.get("clock")
    if role == "source":
        cls: Any = mb.AsyncModbusSource if use_async else mb.ModbusSource
        made = cls(fleet, points, labels=labels, clock=clock)
        shared[key + "#source"] = made
        return made
    for k in ("lower", "upper"):
        if k not in table:
            raise InvalidArgumentError(f"sink.{k} is required: the hard limits of the set-points")
    limits = {k: _numbers(table, role, k, size) for k in ("lower", "upper", "max_rate")}
    safe = _numbers(table, role, "safe_setpoint", size)
    stale_after = _number(table, role, "stale_after")
    source = shared.get(key + "#source")
    if stale_after is not None and source is None:
        raise InvalidArgumentError("sink.stale_after needs a [source] of type 'modbus' on the same "
                                   "host and port (and the same asyncio)")
    init = table.get("init", [])
    if not (isinstance(init, list) and all(
            isinstance(w, list) and len(w) == 3 and all(isinstance(v, int) and not isinstance(v, bool)
                                                        for v in w) for w in init)):
        raise InvalidArgumentError(f"sink.init must be a list of [unit, address, value], got {init!r}")
    read_back = table.get("read_back", True)
    on_exit = table.get("on_exit", "safe")
    if not isinstance(read_back, bool) or on_exit not in ("safe", "hold"):
        raise InvalidArgumentError("sink.read_back must be true or false and sink.on_exit 'safe' or "
                                   f"'hold', got {read_back!r} and {on_exit!r}")
    cls = mb.AsyncModbusSink if use_async else mb.ModbusSink
    try:
        sink = cls(fleet, points, safe_setpoint=safe, stale_after=stale_after,
                   source=source if stale_after is not None else None,
                   init=[tuple(w) for w in init], read_back=read_back, labels=labels,
                   clock=clock, **limits)
    except InvalidArgumentError as exc:
        raise InvalidArgumentError(f"[sink]: {exc}") from exc
    sink.fallback_on_close = on_exit == "safe"
    return sink
