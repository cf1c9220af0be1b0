"""What a tick costs over SunSpec/Modbus TCP and over mosaik, beside ``simulate``'s step.

Run: ``python benchmarks/bench_devices.py`` (writes ``benchmarks/results/bench_devices.json``;
``python benchmarks/render.py`` renders it into ``docs/devices.md``).

- the simulated fleet of ``feedbackopt.devices.demo`` (4 inverters, SimBench 1-LV-rural1) on
  127.0.0.1: connect (scan 4 maps), one ``SunSpecSource.read()`` (model 701 of 4 units), one
  ``SunSpecSink.write(u)`` with and without the read-back of model 704, one tick of
  ``online.Runner`` (read, step, write) on a simulated clock; the same over pymodbus' asyncio
  client (``feedbackopt.devices.aio``), awaited in one event loop;
- the mosaik scenario of ``feedbackopt.cosim.scenario`` in-process: seconds per mosaik step
  (grid power flow, profiles, controller step, recorder) beside one ``simulate`` step on the
  controller's model (one pandapower power flow and one controller step).

Means over whole runs (``repeats`` calls each).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import feedbackopt as fo  # noqa: E402
from _results import write_results  # noqa: E402
from feedbackopt import online  # noqa: E402


def _mean_ms(fn, repeats: int) -> float:
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return 1e3 * (time.perf_counter() - t) / repeats


def devices_rows(repeats: int = 50) -> list[dict[str, object]]:
    from feedbackopt.devices.demo import demo_plant
    from feedbackopt.devices.server import InverterFleetServer
    from feedbackopt.devices.sunspec import SunSpecFleet, SunSpecSink, SunSpecSource
    from feedbackopt.grid.measured import measured_problem

    plant = demo_plant()
    model = demo_plant()
    view, problem = measured_problem(model, model.units["bus"].to_numpy())
    u0 = model.initial_input()
    jac = view.jacobian(u0)
    rows: list[dict[str, object]] = []
    with InverterFleetServer(plant) as server:
        ids = [1, 2, 3, 4]
        t = time.perf_counter()
        fleet = SunSpecFleet("127.0.0.1", server.port, ids, timeout=1.0).connect()
        rows.append({"operation": "connect: scan 4 SunSpec maps", "ms": 1e3 * (time.perf_counter() - t),
                     "requests": fleet.n_requests})
        try:
            source = SunSpecSource(fleet)
            n = fleet.n_requests
            ms = _mean_ms(source.read, repeats)
            rows.append({"operation": "source.read(): model 701 of 4 units", "ms": ms,
                         "requests": (fleet.n_requests - n) / repeats})
            for read_back in (False, True):
                sink = SunSpecSink(fleet, read_back=read_back)
                sink.write(u0)  # enables once
                n = fleet.n_requests
                ms = _mean_ms(lambda s=sink: s.write(u0), repeats)
                rows.append({"operation": "sink.write(u): model 704 of 4 units"
                             + (", read back" if read_back else ""), "ms": ms,
                             "requests": (fleet.n_requests - n) / repeats})
            # warm: the first step of a process compiles the step's kernels
            fo.ProjectedGradient(problem, 0.5, sensitivity=jac).step(u0, source.read())
            ctrl = fo.ProjectedGradient(problem, 0.5, sensitivity=jac)
            runner = online.Runner(ctrl, source, sink, period=1.0, u0=u0,
                                   clock=online.SimulatedClock(), handle_signals=False)
            n = fleet.n_requests
            t = time.perf_counter()
            runner.run(repeats)
            rows.append({"operation": "online.Runner tick: read, step, write (read back)",
                         "ms": 1e3 * (time.perf_counter() - t) / (repeats + 1),
                         "requests": (fleet.n_requests - n) / (repeats + 1)})
        finally:
            fleet.close()
    return rows


def async_rows(repeats: int = 50) -> list[dict[str, object]]:
    """The asyncio source and sink (``devices.aio``): the same operations, awaited."""
    import asyncio

    from feedbackopt.devices.aio import AsyncSunSpecFleet, AsyncSunSpecSink, AsyncSunSpecSource
    from feedbackopt.devices.demo import demo_plant
    from feedbackopt.devices.server import InverterFleetServer
    from feedbackopt.grid.measured import measured_problem

    plant = demo_plant()
    model = demo_plant()
    view, problem = measured_problem(model, model.units["bus"].to_numpy())
    u0 = model.initial_input()
    jac = view.jacobian(u0)
    rows: list[dict[str, object]] = []

    async def mean_ms(fn, repeats: int) -> float:
        t = time.perf_counter()
        for _ in range(repeats):
            await fn()
        return 1e3 * (time.perf_counter() - t) / repeats

    async def measure(port: int) -> None:
        fleet = AsyncSunSpecFleet("127.0.0.1", port, [1, 2, 3, 4], timeout=1.0)
        t = time.perf_counter()
        await fleet.connect()
        rows.append({"operation": "asyncio: connect, scan 4 SunSpec maps",
                     "ms": 1e3 * (time.perf_counter() - t), "requests": fleet.n_requests})
        try:
            source = AsyncSunSpecSource(fleet)
            await source.read()  # reads the ratings once
            n = fleet.n_requests
            ms = await mean_ms(source.read, repeats)
            rows.append({"operation": "asyncio: source.read(), model 701 of 4 units", "ms": ms,
                         "requests": (fleet.n_requests - n) / repeats})
            sink = AsyncSunSpecSink(fleet)
            await sink.write(u0)  # the ratings, enables once
            n = fleet.n_requests
            ms = await mean_ms(lambda: sink.write(u0), repeats)
            rows.append({"operation": "asyncio: sink.write(u), model 704 of 4 units, read back",
                         "ms": ms, "requests": (fleet.n_requests - n) / repeats})
            fo.ProjectedGradient(problem, 0.5, sensitivity=jac).step(u0, await source.read())
            ctrl = fo.ProjectedGradient(problem, 0.5, sensitivity=jac)
            runner = online.Runner(ctrl, source, sink, period=1.0, u0=u0,
                                   clock=online.SimulatedClock(), handle_signals=False)
            n = fleet.n_requests
            t = time.perf_counter()
            await runner.run_async(repeats)
            rows.append({"operation": "asyncio: online.Runner tick, read, step, write (read back)",
                         "ms": 1e3 * (time.perf_counter() - t) / (repeats + 1),
                         "requests": (fleet.n_requests - n) / (repeats + 1)})
        finally:
            fleet.close()

    with InverterFleetServer(plant) as server:
        asyncio.run(measure(server.port))
    return rows


def cosim_rows(steps: int = 30) -> list[dict[str, object]]:
    from feedbackopt.cosim import scenario as sc

    plant, view, problem, u0, jac = sc.scenario_problem(v_max=1.028)
    fo.simulate(view, fo.ProjectedGradient(problem, 0.5, sensitivity=jac), u0, 2)  # warm
    t = time.perf_counter()
    ref = fo.simulate(view, fo.ProjectedGradient(problem, 0.5, sensitivity=jac), u0, steps, tol=0)
    sim_ms = 1e3 * (time.perf_counter() - t) / (ref.n_steps + 1)
    t = time.perf_counter()
    run = sc.run_world(controller=fo.ProjectedGradient(problem, 0.5, sensitivity=jac), u0=u0,
                       view=view, net=sc.load_net(), until=60 * steps, period=60)
    world_ms = 1e3 * (time.perf_counter() - t) / len(run.history["time"])
    return [{"operation": "simulate step on the model (pandapower power flow + step)",
             "ms": sim_ms, "requests": float("nan")},
            {"operation": "mosaik step: grid, profiles, controller, recorder (in-process)",
             "ms": world_ms, "requests": float("nan")}]


def main() -> None:
    rows = devices_rows() + async_rows() + cosim_rows()
    figures = {"sunspec_tick_ms": float(next(r["ms"] for r in rows  # type: ignore[arg-type]
                                             if str(r["operation"]).startswith("online.Runner"))),
               "mosaik_step_ms": float(rows[-1]["ms"])}  # type: ignore[arg-type]
    write_results("bench_devices", figures=figures, tables={"tick": rows},
                  command="python benchmarks/bench_devices.py",
                  notes="means over 50 calls (SunSpec, 127.0.0.1) and 30 steps (mosaik, simulate), "
                        "after one warm-up step")


if __name__ == "__main__":
    main()
