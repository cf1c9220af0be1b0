"""Model-free against model-based feedback optimization (issue 20, item 1).

Run: ``python benchmarks/bench_zeroth_order.py [--quick]``.

Every run goes through ``reproduce.robustness.loop.run_loop`` for its whole budget (no stopping
rule of ``simulate`` in between). Cases: the example of section V (Phi~* = -1.625 at
(-0.5, 1), the multi-start SLSQP reference of ``reproduce.haberle2021``; absolute gap) and
``lv_97bus`` with ``grid_problem(v_max=1.05, max_loading=1.0, facets=32)`` from
``plant.initial_input()`` (reference: the model-based controller converged to a residual of
1e-10; relative gap ``|F - F*| / |F*|``).
Columns: plant evaluations until the gap stays below 1e-3 (every plant evaluation counts,
perturbed ones included), the largest output violation after the first step, the final gap
and violation. Zeroth-order rows on the example: mean and worst over 5 seeds.
Writes ``benchmarks/results/bench_zeroth_order.json``.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import feedbackopt as fo  # noqa: E402
from _results import write_results  # noqa: E402
from feedbackopt.controllers import make_controller  # noqa: E402
from feedbackopt.examples import haberle2021 as ex  # noqa: E402
from feedbackopt.reproduce.robustness.loop import LoopRecord, run_loop  # noqa: E402

GAP = 1e-3


def _evals_to_gap(gaps: np.ndarray) -> int | None:
    bad = np.nonzero(gaps > GAP)[0]
    k = 0 if bad.size == 0 else int(bad[-1]) + 1
    return k if k < gaps.size else None


def _row(case: str, method: str, runs: list[tuple[np.ndarray, LoopRecord]]) -> dict[str, Any]:
    evals = [_evals_to_gap(g) for g, _ in runs]
    reached = [e for e in evals if e is not None]
    return {
        "case": case, "method": method, "seeds": len(runs),
        "reached": f"{len(reached)}/{len(runs)}",
        "evals_to_1e-3_gap_mean": float(np.mean(reached)) if reached else None,
        "evals_to_1e-3_gap_worst": max(reached) if len(reached) == len(runs) else None,
        "max_transient_violation": max(float(r.violation[1:].max()) for _, r in runs),
        "final_gap_worst": max(float(g[-1]) for g, _ in runs),
        "final_violation_worst": max(float(r.violation[-1]) for _, r in runs),
    }


def paper_rows(n_seeds: int) -> list[dict[str, Any]]:
    example = ex.make()
    u0, star = [0.5, -0.5], -1.625

    def gaps(res: LoopRecord) -> np.ndarray:
        return np.abs(np.array([ex.reduced_cost(u) for u in res.u]) - star)

    rows = []
    res = run_loop(example.plant, fo.ProjectedGradient(example.problem, 0.1), u0, 500,
                   tol=1e-12)
    rows.append(_row("paper example", "projected-gradient (exact model), alpha 0.1",
                     [(gaps(res), res)]))
    variants = [
        ("zeroth-order two-point, m = p, alpha 0.1, delta 1e-4", 0.1,
         {"exploration": 1e-4}, 2000),
        ("zeroth-order two-point, m = 1, alpha 0.02, delta 1e-4", 0.02,
         {"exploration": 1e-4, "directions_per_step": 1}, 6000),
        ("zeroth-order residual, m = p, alpha 0.01, delta 1e-4", 0.01,
         {"exploration": 1e-4, "estimator": "residual"}, 6000),
        ("zeroth-order penalty (weight 1e3), two-point, alpha 0.002", 0.002,
         {"exploration": 1e-4, "constraints": "penalty", "weight": 1e3}, 6000),
    ]
    for label, alpha, opts, n in variants:
        runs = []
        for seed in range(n_seeds):
            ctrl = make_controller("zeroth-order", example.problem, step_size=alpha, seed=seed,
                                   **opts)
            res = run_loop(example.plant, ctrl, u0, n, tol=0.0)
            runs.append((gaps(res), res))
        rows.append(_row("paper example", label, runs))
    return rows


def lv_rows(quick: bool) -> list[dict[str, Any]]:
    from feedbackopt import grid

    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    problem = grid.grid_problem(plant, v_max=1.05, max_loading=1.0, facets=32)
    u0 = plant.initial_input()
    ref = run_loop(plant, fo.ProjectedGradient(problem, 0.5), u0, 2000, tol=1e-10)
    star = float(problem.cost.fun(ref.u[-1], ref.y[-1]))

    def gaps(res: LoopRecord) -> np.ndarray:
        cost = np.array([problem.cost.fun(u, y) for u, y in zip(res.u, res.y, strict=True)])
        return np.abs(cost - star) / abs(star)

    rows = [_row("lv_97bus", "projected-gradient (exact model), alpha 0.5", [(gaps(ref), ref)])]
    p = problem.n_inputs
    moves = 20 if quick else 60
    for label, opts, n in [
        ("zeroth-order two-point, m = p, alpha 0.5, delta 1e-3", {}, 2 * p * moves),
        ("zeroth-order residual, m = p, alpha 0.5, delta 1e-3", {"estimator": "residual"},
         (p + 1) * moves),
    ]:
        ctrl = make_controller("zeroth-order", problem, step_size=0.5, exploration=1e-3, seed=0,
                               **opts)
        res = run_loop(plant, ctrl, u0, n, tol=0.0)
        rows.append(_row("lv_97bus", label, [(gaps(res), res)]))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 seeds, 20 moves on lv_97bus")
    args = parser.parse_args()
    warnings.simplefilter("ignore", UserWarning)  # RLS excitation notes of the residual rows
    rows = paper_rows(2 if args.quick else 5) + lv_rows(args.quick)
    path = write_results("bench_zeroth_order", tables={"model_free": rows},
                         notes="plant evaluations count every perturbed input")
    print(path)


if __name__ == "__main__":
    main()
