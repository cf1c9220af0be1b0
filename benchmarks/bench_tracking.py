"""Tracking a moving optimum: the paper's example with a drifting disturbance (issue 20, item 3).

Run: ``python benchmarks/bench_tracking.py [--quick]``.

The plant is ``h_t(u) = h(u) + d_t`` with ``d_t = 0.3 sin(2 pi t / 60)`` over 120 intervals
(the example of section V; cost ``Phi(u, h_t(u))``, ``U = [-1, 1]^2``, ``0 <= y <= 1``); the
disturbance is constant within an interval. The per-interval optimum ``u*_t`` is SLSQP
(ftol 1e-12) from the previous optimum and from the four corners of U, the best feasible one.
Each strategy keeps its state across intervals and takes ``k`` steps (plant evaluations) per
interval from ``u0 = (0.5, -0.5)``. Measures, through :func:`feedbackopt.analysis.tracking_error`
and :func:`feedbackopt.analysis.dynamic_regret`, over the inputs applied in an interval: the
tracking error ``||u - u*_t||`` and the cost paid above ``Phi~_t(u*_t)``, averaged within each
interval; then the mean tracking error over the horizon (and over its second half, after the
start's transient), the regret per interval and the largest output violation (all, and in the
second half). Writes ``benchmarks/results/bench_tracking.json`` and
``docs/img/tracking.png``.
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

ROOT = Path(__file__).resolve().parents[1]
N_INTERVALS = 120
STRATEGIES: dict[str, tuple[str, dict[str, Any]]] = {
    "new scheme": ("projected-gradient", {"step_size": 0.1, "on_infeasible": "relax"}),
    "saddle point": ("primal-dual", {"step_size": 0.01, "dual_step_size": 1.0,
                                     "augmentation": 10.0}),
    "zeroth-order": ("zeroth-order", {"step_size": 0.1, "exploration": 1e-4, "seed": 0}),
}


class DriftingPlant:
    """``y = h(u) + d`` with a disturbance ``d`` set per interval; its jacobian is h's."""

    n_inputs, n_outputs = 2, 1

    def __init__(self) -> None:
        self.d = 0.0

    def apply(self, u: np.ndarray) -> np.ndarray:
        return ex.h(np.asarray(u)) + self.d

    def jacobian(self, u: np.ndarray) -> np.ndarray:
        return ex.jacobian(u)


def disturbance(t: int) -> float:
    return 0.3 * float(np.sin(2.0 * np.pi * t / 60.0))


def optimum_sequence() -> tuple[np.ndarray, np.ndarray]:
    """``u*_t`` and ``Phi~_t(u*_t)`` by SLSQP (see the module docstring)."""
    from scipy.optimize import minimize

    us, vals = [], []
    prev = np.array([-0.5, 1.0])
    for t in range(N_INTERVALS):
        d = disturbance(t)

        def f(u: np.ndarray, d: float = d) -> float:
            return ex._phi(u, ex.h(u) + d)

        cons = [{"type": "ineq", "fun": lambda u, d=d: ex.h(u) + d},
                {"type": "ineq", "fun": lambda u, d=d: 1.0 - ex.h(u) - d}]
        best = None
        for start in (prev, [-1, -1], [-1, 1], [1, -1], [1, 1]):
            res = minimize(f, np.asarray(start, dtype=float), method="SLSQP",
                           bounds=[(-1, 1)] * 2, constraints=cons,
                           options={"ftol": 1e-12, "maxiter": 500})
            feasible = -1e-9 <= ex.h(res.x)[0] + d <= 1 + 1e-9
            if res.success and feasible and (best is None or res.fun < best.fun):
                best = res
        assert best is not None, f"no feasible optimum at interval {t}"
        prev = best.x
        us.append(best.x)
        vals.append(float(best.fun))
    return np.array(us), np.array(vals)


def run(strategy: str, k: int, u_star: np.ndarray, c_star: np.ndarray) -> dict[str, Any]:
    name, opts = STRATEGIES[strategy]
    opts = dict(opts)
    alpha = opts.pop("step_size")
    plant = DriftingPlant()
    problem = ex.make().problem
    ctrl = make_controller(name, problem, step_size=alpha, **opts)
    if name != "zeroth-order":
        ctrl.bind(plant)
    u = np.array([0.5, -0.5])
    err, paid, worst, worst_late = np.zeros(N_INTERVALS), np.zeros(N_INTERVALS), 0.0, 0.0
    for t in range(N_INTERVALS):
        plant.d = disturbance(t)
        e_sum = c_sum = 0.0
        for _ in range(k):
            y = plant.apply(u)
            worst = max(worst, problem.output_violation(y))
            if t >= N_INTERVALS // 2:
                worst_late = max(worst_late, problem.output_violation(y))
            e_sum += float(fo.analysis.tracking_error(u[None, :], u_star[t][None, :])[0])
            c_sum += float(problem.cost.fun(u, y))
            u = np.asarray(ctrl.step(u, y).u_next)
        err[t], paid[t] = e_sum / k, c_sum / k
    regret = fo.analysis.dynamic_regret(paid, c_star)
    return {"strategy": strategy, "steps_per_interval": k, "mean_tracking_error": float(err.mean()),
            "final_half_tracking_error": float(err[N_INTERVALS // 2:].mean()),
            "regret_per_interval": float(regret[-1] / N_INTERVALS),
            "max_violation": worst, "max_violation_second_half": worst_late}


def figure(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.0))
    for strategy in STRATEGIES:
        mine = [r for r in rows if r["strategy"] == strategy]
        ks = [r["steps_per_interval"] for r in mine]
        axes[0].loglog(ks, [r["mean_tracking_error"] for r in mine], "o-", label=strategy)
        axes[1].loglog(ks, [max(abs(r["regret_per_interval"]), 1e-9) for r in mine], "o-",
                       label=strategy)
    axes[0].set_ylabel("mean tracking error ||u - u*_t||")
    axes[1].set_ylabel("|dynamic regret| per interval")
    for ax in axes:
        ax.set_xlabel("controller steps (plant evaluations) per interval")
        ax.legend()
    fig.suptitle("Tracking the drifting optimum of the paper's example (d_t = 0.3 sin(2 pi t/60))")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    warnings.simplefilter("ignore", UserWarning)
    u_star, c_star = optimum_sequence()
    ks = (1, 4, 20) if args.quick else (1, 2, 4, 10, 20, 50)
    rows = [run(s, k, u_star, c_star) for s in STRATEGIES for k in ks]
    figure(rows, ROOT / "docs" / "img" / "tracking.png")
    path = write_results("bench_tracking", tables={"tracking": rows},
                         figures={"intervals": N_INTERVALS})
    print(path)


if __name__ == "__main__":
    main()
