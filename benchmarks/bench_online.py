"""What the online runner costs per tick, against simulate, on the paper's example.

The same controller and plant, side by side in one run: ``fo.simulate``; the Runner with a
PlantIO and a SimulatedClock (the same loop with the world outside: the tick's screening, the
record, asyncio); the same with the Arrow IPC log written every tick; and with the log fsynced.
Means over whole runs of N_TICKS ticks, the least of REPEATS runs each (the machine is shared).
Results: benchmarks/results/bench_online.json, rendered into docs/online.md.

    python benchmarks/bench_online.py
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import feedbackopt as fo  # noqa: E402
from feedbackopt import online  # noqa: E402
from feedbackopt.examples import haberle2021 as ex  # noqa: E402

N_TICKS = 2000
REPEATS = 5
U0 = np.array([0.9, -0.9])


def _controller(example: ex.Example) -> fo.PrimalDual:
    # the saddle-point scheme does not stop early at the plant's accuracy: every run has N_TICKS steps
    return fo.PrimalDual(example.problem, 0.1, dual_step_size=0.5)


def _time_simulate(example: ex.Example) -> float:
    t = time.perf_counter()
    res = fo.simulate(example.plant, _controller(example), U0, N_TICKS, tol=0)
    took = time.perf_counter() - t
    assert res.n_steps == N_TICKS, res.message
    return took / N_TICKS


def _time_runner(example: ex.Example, *, log: bool, fsync: bool = False) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        io = online.PlantIO(example.plant)
        runner = online.Runner(_controller(example), io, io, period=1.0, u0=U0,
                               clock=online.SimulatedClock(), log=Path(tmp) / "log" if log else None,
                               fsync=fsync)
        t = time.perf_counter()
        res = runner.run(N_TICKS)
        took = time.perf_counter() - t
    assert res.n_steps == N_TICKS
    return took / (N_TICKS + 1)


def main() -> None:
    from _results import write_results

    example = ex.make()
    _time_runner(example, log=True)  # imports pyarrow, warms up
    cases = {"simulate": lambda: _time_simulate(example),
             "Runner, SimulatedClock, no log": lambda: _time_runner(example, log=False),
             "Runner, SimulatedClock, Arrow IPC log": lambda: _time_runner(example, log=True),
             "Runner, SimulatedClock, log with fsync": lambda: _time_runner(example, log=True, fsync=True)}
    best = {name: min(case() for _ in range(REPEATS)) for name, case in cases.items()}
    base = best["simulate"]
    rows = [{"loop": name, "us_per_tick": round(1e6 * v, 1), "ratio_to_simulate": round(v / base, 2)}
            for name, v in best.items()]
    write_results("bench_online", tables={"per_tick": rows},
                  figures={"runner_overhead_us": round(1e6 * (best["Runner, SimulatedClock, no log"] - base), 1),
                           "log_us_per_tick": round(1e6 * (best["Runner, SimulatedClock, Arrow IPC log"]
                                                           - best["Runner, SimulatedClock, no log"]), 1)},
                  command="python benchmarks/bench_online.py",
                  notes=f"{N_TICKS} ticks of the paper's example with PrimalDual; the least of {REPEATS} "
                        "runs each; means over whole runs")
    render(rows)


def render(rows: list[dict[str, object]]) -> None:
    """The table into docs/online.md between its bench_online markers."""
    lines = ["| loop | us per tick | ratio to simulate |", "|---|---|---|"]
    lines += [f"| {r['loop']} | {r['us_per_tick']} | {r['ratio_to_simulate']} |" for r in rows]
    page = Path(__file__).resolve().parents[1] / "docs" / "online.md"
    text = page.read_text(encoding="utf-8")
    begin, end = "<!-- BEGIN bench_online -->", "<!-- END bench_online -->"
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    page.write_text(head + begin + "\n" + "\n".join(lines) + "\n" + end + tail, encoding="utf-8")


if __name__ == "__main__":
    main()
