"""Three-phase grids on the IEEE European LV feeder with 24 single-phase PV (issue 18).

* **scale**: the paper's closed loop (ProjectedGradient, alpha 0.5) on
  :func:`feedbackopt.grid.three_phase.cases.european_lv_with_pv`, power-grid-model's
  unbalanced power flow, the sensitivity recomputed every step; ms per step over the
  whole run from its start (first step included), once in this fresh process (cold:
  numba's kernels loaded or compiled) and once more (warm); beside it the mean of one
  unbalanced power flow and of one linearization (sparse LU + dV/du), and the ratio of a
  step to a power flow;
* **opf**: the steady state's cost against SLSQP over the same engine;
* **day**: a day of operation (the package's synthetic day, 96 intervals, the
  on-peak loads as the day's peak) with no control, per-phase Volt/VAr (IEEE 1547 B)
  and the paper's loop: curtailment, reactive energy, time out of band per phase, VUF;
* the figure ``docs/img/three_phase_voltages.png``: the three phase voltages along the
  feeder before (no control, all PV at full power) and after (the loop's steady state).

Usage::

    python benchmarks/bench_three_phase.py [--intervals 96] [--no-day] [--no-figure]

BLAS single-threaded (set before numpy is imported).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import feedbackopt as fo  # noqa: E402
from _results import write_results  # noqa: E402
from feedbackopt.grid.day import synthetic_day  # noqa: E402
from feedbackopt.grid.opf import compare_with_reference, reference_optimum  # noqa: E402
from feedbackopt.grid.three_phase import ThreePhaseGridPlant  # noqa: E402
from feedbackopt.grid.three_phase.cases import european_lv_with_pv  # noqa: E402
from feedbackopt.grid.three_phase.day import (  # noqa: E402
    THREE_PHASE_STRATEGIES,
    day_table,
    simulate_three_phase_day,
)
from feedbackopt.grid.three_phase.problems import three_phase_problem  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FIGURE = ROOT / "docs" / "img" / "three_phase_voltages.png"


def _plant(**case: object) -> ThreePhaseGridPlant:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ThreePhaseGridPlant(european_lv_with_pv(**case))  # type: ignore[arg-type]


def _mean_ms(fn: object, reps: int) -> tuple[float, float]:
    """Mean wall and CPU ms of ``fn(k)`` over ``reps`` calls."""
    t, c = time.perf_counter(), time.process_time()
    for k in range(reps):
        fn(k)  # type: ignore[operator]
    return 1e3 * (time.perf_counter() - t) / reps, 1e3 * (time.process_time() - c) / reps


def scale(plant: ThreePhaseGridPlant) -> tuple[dict[str, float], list[dict[str, object]], object]:
    problem = three_phase_problem(plant, v_min=0.95, v_max=1.05, vuf_max=0.02)
    u0 = plant.initial_input()
    reps = 50
    pf_wall, pf_cpu = _mean_ms(lambda k: plant.apply(u0 * (1.0 - 1e-9 * k)), reps)

    def lin(k: int) -> None:
        plant.apply(u0 * (1.0 - 1e-9 * k))
        plant.factorized_linearization(u0 * (1.0 - 1e-9 * k)).voltage_derivative()

    rows = []
    res = None
    for label in ("cold (fresh process)", "warm"):
        t, c = time.perf_counter(), time.process_time()
        res = fo.simulate(plant, fo.ProjectedGradient(problem, 0.5), u0, 1000, tol=1e-8)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        n = len(res.u) - 1
        rows.append({"run": label, "steps": n, "status": str(res.status),
                     "ms_per_step": 1e3 * wall / n, "cpu_ms_per_step": 1e3 * cpu / n,
                     "ratio_to_power_flow": 1e3 * wall / n / pf_wall,
                     "cpu_ratio_to_power_flow": 1e3 * cpu / n / pf_cpu})
        if label.startswith("cold"):  # the pieces, after the kernels are loaded
            lin_wall, lin_cpu = _mean_ms(lin, reps)
    rows.append({"run": "one power flow", "ms_per_step": pf_wall, "cpu_ms_per_step": pf_cpu})
    rows.append({"run": "one linearization (LU + dV/du)", "ms_per_step": lin_wall - pf_wall,
                 "cpu_ms_per_step": lin_cpu - pf_cpu})
    figures = {"ms_per_step_cold": rows[0]["ms_per_step"], "ms_per_step_warm": rows[1]["ms_per_step"],
               "cpu_ms_per_step_cold": rows[0]["cpu_ms_per_step"],
               "cpu_ms_per_step_warm": rows[1]["cpu_ms_per_step"],
               "ms_per_power_flow": pf_wall, "cpu_ms_per_power_flow": pf_cpu,
               "ratio_cold": rows[0]["ratio_to_power_flow"],
               "cpu_ratio_cold": rows[0]["cpu_ratio_to_power_flow"],
               "n_buses": plant.n_buses, "n_inputs": plant.n_inputs,
               "n_outputs": plant.n_outputs}
    ref = reference_optimum(plant, problem, u0)
    cmp = compare_with_reference(res, ref)
    y = res.y[-1]  # type: ignore[union-attr]
    figures.update({"relative_cost_gap_to_opf": cmp["relative_gap"], "cost": cmp["cost"],
                    "opf_cost": cmp["reference_cost"],
                    "final_v_max": float(y[plant.voltage_slice].max()),
                    "final_vuf_max": float(y[plant.vuf_slice].max()),
                    "start_v_max": float(plant.apply(u0)[plant.voltage_slice].max()),
                    "start_vuf_max": float(plant.apply(u0)[plant.vuf_slice].max())})
    return figures, rows, res


def figure(plant: ThreePhaseGridPlant, u_after: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import networkx as nx
    import pandapower.topology as top

    graph = top.create_nxgraph(plant.network)
    dist = nx.single_source_dijkstra_path_length(graph, int(plant.network.ext_grid.bus.iloc[0]),
                                                 weight="weight")
    x = np.array([1e3 * dist.get(int(b), np.nan) for b in plant.bus_labels])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, u, title in ((axes[0], plant.initial_input(), "before: no control"),
                         (axes[1], u_after, "after: the paper's loop (steady state)")):
        vm = plant.phase_voltages(plant.apply(u))
        for k, (ph, color) in enumerate(zip("abc", ("tab:red", "tab:green", "tab:blue"),
                                            strict=True)):
            ax.scatter(x, vm[:, k], s=4, color=color, label=f"phase {ph}")
        ax.axhline(1.05, color="k", ls="--", lw=0.8)
        ax.axhline(0.95, color="k", ls="--", lw=0.8)
        ax.set_title(title)
        ax.set_xlabel("distance from the substation (m)")
    axes[0].set_ylabel("phase-to-neutral voltage (pu)")
    axes[0].legend(loc="upper left", markerscale=3)
    fig.tight_layout()
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--intervals", type=int, default=96)
    parser.add_argument("--no-day", action="store_true")
    parser.add_argument("--no-figure", action="store_true")
    args = parser.parse_args()
    plant = _plant()
    figures, scale_rows, res = scale(plant)
    tables: dict[str, list[dict[str, object]]] = {"scale": scale_rows}
    if not args.no_figure:
        figure(plant, res.u[-1])  # type: ignore[attr-defined]
    if not args.no_day:
        day_plant = _plant(scenario="on_peak_566")
        prof = synthetic_day(args.intervals)
        days = [simulate_three_phase_day(day_plant, s, profile=prof, steps_per_interval=5)
                for s in THREE_PHASE_STRATEGIES]
        tables["day"] = day_table(days)
        figures["day_intervals"] = args.intervals
        figures["day_failed_intervals"] = sum(
            st not in ("converged", "max_steps") for d in days for st in d.statuses)
    write_results("bench_three_phase", figures=figures, tables=tables,
                  notes="one run each; 'cold' includes numba's kernel load in a fresh process; "
                        "wall and CPU (process) time, the CPU time less affected by a busy "
                        "machine (see machine.load)")


if __name__ == "__main__":
    main()
