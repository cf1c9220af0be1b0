"""The closed loop on a busy machine: ms per step idle and beside a CPU-bound process.

For each case the same :func:`feedbackopt.simulate` run is timed

* idle, and beside ``python -c "while True: pass"`` (one per ``--busy`` process, started
  before and killed after each loaded measurement);
* with the BLAS thread limit (``blas_threads=1``, the default) and without it
  (``blas_threads=None``: OpenBLAS' default of one thread per core).

Idle and loaded measurements alternate (``--repeats`` pairs, median of each), so a drift
in the machine's load hits both. The figure of merit is loaded / idle; target <= 1.5 with
the limit (issue 8 item 3).

Cases: the paper's example (``feedbackopt.examples.haberle2021.make()``, ProjectedGradient,
alpha = 0.1) and lv_97bus (``grid.GridPlant(grid.example_network("lv_97bus"))``,
``grid_problem(plant, v_max=1.05, max_loading=1.0, facets=32)``, ProjectedGradient,
alpha = 0.5).

It also prints simulate's own cost per step (:func:`loop_overhead`).

Run: ``python benchmarks/bench_busy.py [--repeats 5] [--busy 1] [--json out.json] [--overhead-only]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

import feedbackopt as fo
from _results import write_results

Case = Callable[[int | None], tuple[float, float]]


def paper_case(n_steps: int) -> Case:
    """ms per step of the paper's example (alpha = 0.1) from several starts in U."""
    from feedbackopt.examples import haberle2021 as ex

    example = ex.make()
    starts = np.random.default_rng(0).uniform(-1, 1, size=(40, 2))

    def run(blas_threads: int | None) -> float:
        steps = 0
        t0, c0 = time.perf_counter(), time.process_time()
        for u0 in starts:
            ctrl = fo.ProjectedGradient(example.problem, 0.1)
            res = fo.simulate(example.plant, ctrl, u0, n_steps, tol=0.0, blas_threads=blas_threads)
            steps += max(res.n_steps, 1)
        return ((time.perf_counter() - t0) / steps * 1e3, (time.process_time() - c0) / steps * 1e3)

    return run


def grid_case(n_steps: int) -> Case:
    """ms per step of lv_97bus (alpha = 0.5) from the units' initial set-points."""
    from feedbackopt import grid

    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    problem = grid.grid_problem(plant, v_max=1.05, max_loading=1.0, facets=32)
    u0 = plant.initial_input()

    def run(blas_threads: int | None) -> float:
        ctrl = fo.ProjectedGradient(problem, step_size=0.5)
        t0, c0 = time.perf_counter(), time.process_time()
        res = fo.simulate(plant, ctrl, u0, n_steps, tol=0.0, blas_threads=blas_threads)
        k = max(res.n_steps, 1)
        return (time.perf_counter() - t0) / k * 1e3, (time.process_time() - c0) / k * 1e3

    return run


def loop_overhead(n_steps: int = 20000, repeats: int = 7) -> dict[str, float]:
    """simulate's own cost per step: a controller that returns a ready step, a constant plant.

    The difference between a ``simulate`` run and the bare ``step`` + ``apply`` calls it
    makes is what the loop adds (checks, record, output rows, cost at the end); best of
    ``repeats`` runs, in microseconds of CPU time (less sensitive than wall time to
    other processes on the machine).
    """
    import dataclasses

    from feedbackopt.examples import haberle2021 as ex

    example = ex.make()
    y0 = ex.h(np.zeros(2))
    ready = fo.ProjectedGradient(example.problem, 0.1, sensitivity=ex.jacobian).step(np.zeros(2), y0)
    ready = dataclasses.replace(ready, u_next=np.zeros(2), residual=1.0)

    class Ready(fo.ProjectedGradient):
        def step(self, u: Any, y: Any) -> fo.StepInfo:
            return ready

    class Constant:
        n_inputs, n_outputs, jacobian = 2, 1, None

        def apply(self, u: Any) -> Any:
            return y0

        def reset(self) -> None:
            pass

    ctrl, plant = Ready(example.problem, 0.1, sensitivity=ex.jacobian), Constant()
    loop, bare = [], []
    for _ in range(repeats):
        t0 = time.process_time()
        fo.simulate(plant, ctrl, np.zeros(2), n_steps)
        loop.append((time.process_time() - t0) / n_steps * 1e6)
        t0 = time.process_time()
        u = np.zeros(2)
        for _ in range(n_steps):
            plant.apply(ctrl.step(u, y0).u_next)
        bare.append((time.process_time() - t0) / n_steps * 1e6)
    return {"simulate_us": min(loop), "bare_us": min(bare), "overhead_us": min(loop) - min(bare)}


def _busy(n: int) -> list[subprocess.Popen[bytes]]:
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    time.sleep(0.3)  # let them take their cores
    return procs


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for proc in procs:
        proc.kill()
    for proc in procs:
        proc.wait()


def measure(case: Case, blas_threads: int | None, repeats: int, n_busy: int) -> dict[str, float]:
    """Median wall and CPU ms/step idle and loaded, measured in alternation.

    The CPU time (``time.process_time``, all threads of this process) separates the two
    effects of a busy machine: a smaller share of the cores (wall time up, CPU time not)
    and BLAS threads spinning for cores they do not get (CPU time up as well).
    """
    case(blas_threads)  # warm up (imports, DAQP workspace, power-flow model)
    idle, loaded = [], []
    for _ in range(repeats):
        idle.append(case(blas_threads))
        procs = _busy(n_busy)
        try:
            loaded.append(case(blas_threads))
        finally:
            _stop(procs)
    w_idle, w_loaded = (statistics.median(t[0] for t in x) for x in (idle, loaded))
    c_idle, c_loaded = (statistics.median(t[1] for t in x) for x in (idle, loaded))
    return {"idle_ms": w_idle, "loaded_ms": w_loaded, "ratio": w_loaded / w_idle,
            "idle_cpu_ms": c_idle, "loaded_cpu_ms": c_loaded, "cpu_ratio": c_loaded / c_idle}


def blas_info() -> str:
    """The BLAS libraries threadpoolctl sees, with their default thread counts."""
    from threadpoolctl import threadpool_info

    libs = [f"{i['internal_api']} {i.get('version')} ({i['num_threads']} threads)"
            for i in threadpool_info() if i["user_api"] == "blas"]
    return ", ".join(libs) or "none found"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="idle/loaded pairs per figure")
    parser.add_argument("--busy", type=int, default=1, help="CPU-bound processes beside the loop")
    parser.add_argument("--steps", type=int, default=200, help="steps per grid run")
    parser.add_argument("--json", help="also write the figures to this file")
    parser.add_argument("--overhead-only", action="store_true",
                        help="only measure simulate's own cost per step")
    args = parser.parse_args(argv)
    over = loop_overhead()
    print(f"simulate's own CPU cost per step (ready steps, constant plant): "
          f"{over['overhead_us']:.2f} us ({over['simulate_us']:.2f} us per simulate step, "
          f"{over['bare_us']:.2f} us for the bare step + apply calls); load average "
          f"{os.getloadavg()[0]:.1f}")
    if args.overhead_only:
        write_results("bench_busy_overhead", figures=over,
                      command="python benchmarks/bench_busy.py --overhead-only")
        return {"overhead": over}
    cases = {"paper example": paper_case(30), "lv_97bus": grid_case(args.steps)}
    env = {k: os.environ[k] for k in sorted(os.environ) if k.startswith(("OPENBLAS", "OMP", "MKL"))}
    out: dict[str, Any] = {
        "cores": os.cpu_count(), "busy_processes": args.busy, "repeats": args.repeats,
        "load_average_before": os.getloadavg()[0], "blas": blas_info(), "env": env, "rows": [],
        "overhead": over,
    }
    for name, case in cases.items():
        for label, threads in (("blas_threads=1", 1), ("blas_threads=None", None)):
            row = {"case": name, "limit": label, **measure(case, threads, args.repeats, args.busy)}
            out["rows"].append(row)
    out["load_average_after"] = os.getloadavg()[0]
    print(f"{out['cores']} cores, {args.busy} CPU-bound process(es) beside the loop when loaded, "
          f"median of {args.repeats} alternating idle/loaded runs; BLAS: {out['blas']}; "
          f"load average {out['load_average_before']:.1f} before, "
          f"{out['load_average_after']:.1f} after")
    if env:
        print("environment: " + ", ".join(f"{k}={v}" for k, v in env.items()))
    print()
    print("| case | BLAS threads | idle ms/step | loaded ms/step | loaded / idle "
          "| idle CPU ms/step | loaded CPU ms/step | CPU loaded / idle |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for r in out["rows"]:
        print(f"| {r['case']} | {r['limit']} | {r['idle_ms']:.3f} | {r['loaded_ms']:.3f} "
              f"| {r['ratio']:.2f} | {r['idle_cpu_ms']:.3f} | {r['loaded_cpu_ms']:.3f} "
              f"| {r['cpu_ratio']:.2f} |")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=2)
    figures = {f"{r['case']}, {r['limit']}: loaded / idle": r["ratio"] for r in out["rows"]}
    figures.update({f"simulate overhead {k}": v for k, v in over.items()})
    write_results("bench_busy", figures=figures, tables={"busy": out["rows"]},
                  command="python " + " ".join(["benchmarks/bench_busy.py", *(argv or sys.argv[1:])]),
                  notes=f"{args.busy} CPU-bound process(es) beside the loop when loaded, median "
                        f"of {args.repeats} alternating idle/loaded runs; BLAS: {out['blas']}")
    return out


if __name__ == "__main__":
    main()
