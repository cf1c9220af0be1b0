"""Real inverter protocols: SunSpec over Modbus TCP (``pip install 'feedbackopt[devices]'``).

* :class:`~feedbackopt.devices.sunspec.SunSpecFleet`: a pymodbus client for inverters with
  SunSpec maps (one Modbus unit id each), scanned at connect;
* :class:`~feedbackopt.devices.sunspec.SunSpecSource`: ``read() -> y``, the voltages at the
  inverters from model 701 (DER AC measurement);
* :class:`~feedbackopt.devices.sunspec.SunSpecSink`: ``write(u) -> applied u``, active power
  limits and reactive power set-points to model 704 (DER AC controls), guarded by a
  :class:`~feedbackopt.devices.safety.SetpointGuard` (limits from model 702's ratings, a rate
  limit, a safe set-point on stale measurements or a stopped controller);
* :class:`~feedbackopt.devices.aio.AsyncSunSpecSource`,
  :class:`~feedbackopt.devices.aio.AsyncSunSpecSink`: the same over pymodbus' asyncio client
  (:class:`~feedbackopt.devices.fleet.AsyncSunSpecFleet`), awaited in the runner's event loop;
* :class:`~feedbackopt.devices.modbus.ModbusSource`, :class:`~feedbackopt.devices.modbus.
  ModbusSink` (and their asyncio twins): plain Modbus devices, holding registers by address
  with a scale, the sink guarded as the SunSpec one;
* :class:`~feedbackopt.devices.server.InverterFleetServer`: a simulated fleet (a pymodbus server
  on 127.0.0.1 with a SunSpec map per unit id) with a grid power flow behind it.

Source and sink meet :mod:`feedbackopt.online.protocols`: run them with
:class:`feedbackopt.online.Runner`, or name them in the ``[source]`` and ``[sink]`` tables of
``feedbackopt online`` (:func:`~feedbackopt.devices.config.from_config`). pymodbus and
pysunspec2 are imported on first use.
"""

from __future__ import annotations

from typing import Any

_NAMES = {
    "SunSpecFleet": "sunspec", "SunSpecSource": "sunspec", "SunSpecSink": "sunspec",
    "DeviceError": "sunspec", "read_ratings": "sunspec", "SetpointGuard": "safety",
    "InverterFleetServer": "server", "demo_plant": "demo", "from_config": "config",
    "AsyncSunSpecFleet": "fleet", "AsyncSunSpecSource": "aio", "AsyncSunSpecSink": "aio",
    "ModbusTcp": "modbus", "AsyncModbusTcp": "modbus", "ModbusSource": "modbus",
    "ModbusSink": "modbus", "AsyncModbusSource": "modbus", "AsyncModbusSink": "modbus",
    "Register": "modbus",
}

__all__ = sorted(_NAMES)


def __getattr__(name: str) -> Any:
    if name in _NAMES:
        import importlib

        return getattr(importlib.import_module(f".{_NAMES[name]}", __name__), name)
    raise AttributeError(f"module 'feedbackopt.devices' has no attribute {name!r}")
