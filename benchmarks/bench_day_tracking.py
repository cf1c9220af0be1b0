"""Tracking on the day of operation: the grid strategies against the per-interval AC OPF.

Run: ``python benchmarks/bench_day_tracking.py [--quick]`` (issue 20, item 3).

``lv_97bus`` through :func:`feedbackopt.grid.day.simulate_day` on ``synthetic_day(24)`` (hourly
intervals) with its defaults (``grid_problem(plant, facets=16)`` per interval, alpha 0.5, gamma
2000), for ``k`` controller steps per interval. The per-interval optimum is
:func:`feedbackopt.grid.opf.reference_optimum` (SLSQP) on the same interval's problem, started
from the previous interval's optimum; intervals where it does not end feasible (violation
> 1e-6) are left out and counted. The input held at the end of interval t is the day's
``(p_t, q_t)``; the tracking error is ``||u_t - u*_t||`` divided by the day's largest
``||u*_t||`` (:func:`feedbackopt.analysis.tracking_error`; at night ``u*_t = 0``), the regret per interval is
:func:`feedbackopt.analysis.dynamic_regret` over the kept intervals divided by their number,
relative to the mean optimal cost. Writes ``benchmarks/results/bench_day_tracking.json`` and
``docs/img/day_tracking.png``.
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

ROOT = Path(__file__).resolve().parents[1]
STRATEGIES = ("projected-gradient", "primal-dual")


def _set_interval(plant: Any, prof: Any, t: int, base: tuple[Any, Any, Any]) -> None:
    """The interval's loads and available PV, as ``simulate_day`` sets them."""
    load_p, load_q, p_rated = base
    pv, ld = float(prof["pv"].iloc[t]), float(prof["load"].iloc[t])
    plant.set_loads(load_p * ld, load_q * ld)
    avail = p_rated * pv
    plant.units["p_max"] = avail
    plant.units["p_norm"] = avail


def optima(plant: Any, prof: Any) -> list[tuple[Any, Any, float | None]]:
    """Per interval: the problem, the OPF optimum (or None) and its cost."""
    from feedbackopt import grid
    from feedbackopt.grid import day, opf

    load_p, load_q = day._nominal_loads(plant)
    base = (load_p, load_q, day.rated_power(plant))
    units = plant.units.copy()
    out: list[tuple[Any, Any, float | None]] = []
    start = plant.initial_input()
    try:
        for t in range(len(prof)):
            _set_interval(plant, prof, t, base)
            problem = grid.grid_problem(plant, facets=16)
            start = problem.input_set.project(start)
            try:
                ref = opf.reference_optimum(plant, problem, start)
            except Exception:  # noqa: BLE001 - an interval without a reference is counted
                out.append((problem, None, None))
                continue
            if ref.violation > 1e-6:
                out.append((problem, None, None))
                continue
            start = ref.u
            out.append((problem, ref.u, float(ref.cost)))
    finally:
        plant.units = units
        plant.set_loads(load_p, load_q)
    return out


def measure(plant: Any, prof: Any, refs: list[Any], strategy: str, k: int) -> dict[str, Any]:
    from feedbackopt.grid import day

    res = day.simulate_day(plant, strategy, profile=prof, steps_per_interval=k)
    load_p, load_q = day._nominal_loads(plant)
    base = (load_p, load_q, day.rated_power(plant))
    units = plant.units.copy()
    u_t, u_opt, c_t, c_opt = [], [], [], []
    try:
        for t, (problem, u_star, c_star) in enumerate(refs):
            if u_star is None:
                continue
            _set_interval(plant, prof, t, base)
            u = np.concatenate([res.p[t], res.q[t]])
            u_t.append(u)
            u_opt.append(u_star)
            c_t.append(float(problem.cost.fun(u, plant.apply(u))))
            c_opt.append(c_star)
    finally:
        plant.units = units
        plant.set_loads(load_p, load_q)
    opt = np.array(u_opt)
    # relative to the day's largest optimum (at night u*_t = 0: a per-interval ratio explodes)
    err = fo.analysis.tracking_error(np.array(u_t), opt) / float(np.linalg.norm(opt, axis=1).max())
    regret = fo.analysis.dynamic_regret(np.array(c_t), np.array(c_opt))
    scale = max(float(np.mean(np.abs(c_opt))), 1e-12)
    return {"strategy": strategy, "steps_per_interval": k, "intervals_with_reference": len(u_t),
            "mean_relative_tracking_error": float(err.mean()),
            "relative_regret_per_interval": float(regret[-1] / len(u_t) / scale),
            "max_violation": float(np.max(res.violation))}


def figure(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.0))
    for strategy in STRATEGIES:
        mine = [r for r in rows if r["strategy"] == strategy]
        ks = [r["steps_per_interval"] for r in mine]
        axes[0].semilogx(ks, [r["mean_relative_tracking_error"] for r in mine], "o-",
                         label=strategy)
        axes[1].semilogx(ks, [r["relative_regret_per_interval"] for r in mine], "o-",
                         label=strategy)
    axes[0].set_ylabel("mean ||u_t - u*_t|| / max_t ||u*_t||")
    axes[1].set_ylabel("regret per interval / mean optimal cost")
    for ax in axes:
        ax.set_xlabel("controller steps per interval")
        ax.legend()
    fig.suptitle("lv_97bus, synthetic day (24 intervals): tracking the per-interval AC OPF")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    from feedbackopt import grid
    from feedbackopt.grid import day

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="6 intervals, k in (1, 5)")
    args = parser.parse_args()
    warnings.simplefilter("ignore", UserWarning)
    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    prof = day.synthetic_day(24)
    if args.quick:
        prof = prof.iloc[9:15].reset_index(drop=True)
    refs = optima(plant, prof)
    ks = (1, 5) if args.quick else (1, 2, 5, 10, 20)
    rows = [measure(plant, prof, refs, s, k) for s in STRATEGIES for k in ks]
    figure(rows, ROOT / "docs" / "img" / "day_tracking.png")
    path = write_results("bench_day_tracking", tables={"day_tracking": rows},
                         figures={"intervals": len(prof),
                                  "intervals_without_reference":
                                  sum(1 for r in refs if r[1] is None)})
    print(path)


if __name__ == "__main__":
    main()
