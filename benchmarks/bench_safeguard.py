"""What the step-size safeguard costs: steps and the largest transient violation, against constant alpha.

Cases: the paper's example (from its four starts) and lv_97bus (the network's limits). For each
controller setting: the status, the steps to convergence, the largest transient output violation
(Lemma 4's quantity), the final cost, and its gap to a long run (3000 steps of the safeguard with
tol = 0, the reference the stopping rule must not stop far from: issue 17 item 4)::

    python benchmarks/bench_safeguard.py

writes ``benchmarks/results/bench_safeguard.json`` (rendered into docs/step_size.md).
"""

from __future__ import annotations

import time
import warnings

import numpy as np

import feedbackopt as fo
from _results import write_results
from feedbackopt.examples import haberle2021

PAPER_STARTS = ((0.5, -0.5), (-1.0, -1.0), (1.0, 1.0), (-1.0, 0.0))


def _run(plant, problem, u0, step_size, sensitivity, n_steps=1500, tol=1e-8):
    ctrl = fo.ProjectedGradient(problem, step_size, sensitivity=sensitivity)
    t0 = time.perf_counter()
    res = fo.simulate(plant, ctrl, u0, n_steps, tol=tol)
    return res, (time.perf_counter() - t0) / max(res.n_steps, 1) * 1e3


def _row(case, start, setting, res, ms, ref):
    gap = abs(float(res.cost[-1]) - ref) / max(abs(ref), 1e-300)
    return {"case": case, "start": start, "step_size": setting, "status": res.status,
            "steps": int(res.n_steps), "max_transient_violation": float(res.max_transient_violation),
            "final_violation": float(res.violation[-1]), "final_cost": float(res.cost[-1]),
            "gap_to_long_run": gap, "ms_per_step": ms,
            "min_alpha": float(np.min(res.step_sizes)) if res.n_steps else None}


def paper_rows() -> list[dict]:
    ex = haberle2021.make()
    rows = []
    for u0 in PAPER_STARTS:
        ref_res, _ = _run(ex.plant, ex.problem, u0, "auto", ex.sensitivity, 3000, tol=0.0)
        ref = float(ref_res.cost[-1])
        for setting in ("auto", 0.1, 0.2, 0.5):
            res, ms = _run(ex.plant, ex.problem, u0, setting, ex.sensitivity)
            rows.append(_row("paper example", str(u0), str(setting), res, ms, ref))
    return rows


def grid_rows() -> list[dict]:
    from feedbackopt.grid import GridPlant, grid_problem, load_network
    from feedbackopt.grid.plant import PowerFlowSensitivity

    plant = GridPlant(load_network("lv_97bus"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        problem = grid_problem(plant)
    u0 = plant.initial_input()
    ref_res, _ = _run(plant, problem, u0, "auto", PowerFlowSensitivity(plant), 3000, tol=0.0)
    ref = float(ref_res.cost[-1])
    rows = []
    for setting in ("auto", 0.1, 0.2, 0.5):
        res, ms = _run(plant, problem, u0, setting, PowerFlowSensitivity(plant), tol=1e-6)
        rows.append(_row("lv_97bus", "initial_input()", str(setting), res, ms, ref))
    return rows


def main() -> None:
    rows = paper_rows() + grid_rows()
    auto = [r for r in rows if r["step_size"] == "auto"]
    figures = {
        "auto_converged": sum(r["status"] == "converged" for r in auto),
        "auto_runs": len(auto),
        "auto_max_gap_to_long_run": max(r["gap_to_long_run"] for r in auto),
    }
    write_results("bench_safeguard", figures=figures, tables={"safeguard": rows},
                  command="python benchmarks/bench_safeguard.py")


if __name__ == "__main__":
    main()
