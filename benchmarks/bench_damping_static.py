"""The damped step on static plants: does it keep the paper's fixed points and convergence?

Run: ``python benchmarks/bench_damping_static.py`` (issue 20, item 4).

``ProjectedGradient(problem, alpha, damping=kappa)`` for kappa in (1, 0.5, 0.3, 0.1) on the
example of section V (alpha 0.1, from the three starts (0.5, -0.5), (-1, -1), (1, 1)) and on
``lv_97bus`` (``grid_problem(v_max=1.05, max_loading=1.0, facets=32)``, alpha 0.5, from
``plant.initial_input()``, its start violating a loading limit), every run through
``reproduce.robustness.loop.run_loop`` (fixed point to 1e-10, at most 3000 steps). Columns:
converged, steps, the final cost's gap to the undamped run's (relative on the grid), the
largest transient violation (k >= 1) and the final violation. Writes
``benchmarks/results/bench_damping_static.json``.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import feedbackopt as fo  # noqa: E402
from _results import write_results  # noqa: E402
from feedbackopt.examples import haberle2021 as ex  # noqa: E402
from feedbackopt.reproduce.robustness.loop import run_loop  # noqa: E402

KAPPAS = (1.0, 0.5, 0.3, 0.1)


def _rows(case: str, plant: Any, problem: fo.Problem, alpha: float, u0: np.ndarray,
          relative: bool) -> list[dict[str, Any]]:
    rows, base = [], None
    for kappa in KAPPAS:
        rec = run_loop(plant, fo.ProjectedGradient(problem, alpha, damping=kappa), u0, 3000,
                       tol=1e-10)
        cost = float(problem.cost.fun(rec.u[-1], rec.y[-1]))
        base = cost if base is None else base
        gap = abs(cost - base) / (abs(base) if relative else 1.0)
        rows.append({"case": case, "start": np.array2string(np.asarray(u0)[:2], precision=2),
                     "damping": kappa, "converged": rec.converged,
                     "steps": int(rec.u.shape[0] - 1), "gap_to_undamped": gap,
                     "max_transient_violation": rec.max_transient_violation,
                     "final_violation": float(rec.violation[-1])})
    return rows


def main() -> None:
    from feedbackopt import grid

    warnings.simplefilter("ignore", UserWarning)
    example = ex.make()
    rows = []
    for u0 in ([0.5, -0.5], [-1.0, -1.0], [1.0, 1.0]):
        rows += _rows("paper example", example.plant, example.problem, 0.1, np.array(u0), False)
    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    problem = grid.grid_problem(plant, v_max=1.05, max_loading=1.0, facets=32)
    rows += _rows("lv_97bus", plant, problem, 0.5, plant.initial_input(), True)
    print(write_results("bench_damping_static", tables={"static": rows}))


if __name__ == "__main__":
    main()
