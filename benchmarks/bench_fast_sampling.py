"""Fast sampling of a dynamic plant: the stability boundary of the paper's step and of the damped step.

Run: ``python benchmarks/bench_fast_sampling.py [--quick]`` (issue 20, item 4).

The plant: ``x+ = A x + B u``, ``y = C x`` with ``A = T diag(0.3, 0.5, 0.7, 0.9) T^-1``
(``T = I + 0.3 N``), B and C standard normal (seed :data:`SEED`), 3 inputs, 2 outputs, both
constrained (``y <= 0.5``); its
slowest pole 0.9 gives the time constant ``tau = -1 / ln 0.9 = 9.49`` plant steps. The cost
``||u - (1, 1, 1)||^2`` pulls both outputs past their limit, so both rows bind at the optimum.
:class:`feedbackopt.ProjectedGradient` uses the steady-state sensitivity (the DC gain) and
samples every ``s`` plant steps (``LTIPlant(steps_per_sample=s)``), i.e. ``tau / s`` samples per
time constant. Every run starts at ``u0 = (1, 1, 1)`` with the plant in its steady state
there (both outputs above their limit), so the loop must correct a violation through the
plant's dynamics. A run converges when it reaches a fixed point (the input stops moving to
1e-9 with no violation above 1e-9, judged by ``reproduce.robustness.loop.run_loop``) within
its budget of ``6000 / s`` samples, the test holding for 20 samples in a row. Writes
``benchmarks/results/bench_fast_sampling.json`` and ``docs/img/fast_sampling.png``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import feedbackopt as fo  # noqa: E402
from _results import write_results  # noqa: E402
from feedbackopt.reproduce.robustness.loop import run_loop  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
POLES = (0.3, 0.5, 0.7, 0.9)
TAU = -1.0 / np.log(max(POLES))


#: The plant of the figure: seed 4 of the family below, the first of seeds 0-5 whose undamped
#: loop fails at alpha = 0.05 when sampled after every plant step (the case of issue 20); the
#: table ``seeds`` gives all six.
SEED = 4


def plant_matrices(seed: int = SEED) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A, B, C: ``A = T diag(poles) T^-1``, ``T = I + 0.3 N``; B, C standard normal (seeded)."""
    rng = np.random.default_rng(seed)
    t = np.eye(4) + 0.3 * rng.standard_normal((4, 4))
    a = t @ np.diag(POLES) @ np.linalg.inv(t)
    return a, rng.standard_normal((4, 3)), rng.standard_normal((2, 4))


def problem_and_gain(seed: int = SEED) -> tuple[fo.Problem, np.ndarray]:
    a, b, c = plant_matrices(seed)
    gain = c @ np.linalg.solve(np.eye(4) - a, b)
    target = np.ones(3)
    cost = fo.Cost(lambda u, y: float((u - target) @ (u - target)),
                   lambda u, y: 2.0 * (u - target), lambda u, y: np.zeros(2))
    return fo.Problem(cost, fo.Box(-np.ones(3), np.ones(3)), fo.Box([-10.0, -10.0], [0.5, 0.5])), gain


def run(alpha: float, steps_per_sample: int, damping: float, seed: int = SEED
        ) -> dict[str, Any]:
    a, b, c = plant_matrices(seed)
    problem, gain = problem_and_gain(seed)
    u0 = np.ones(3)
    plant = fo.LTIPlant(a, b, c, steps_per_sample=steps_per_sample,
                        x0=np.linalg.solve(np.eye(4) - a, b @ u0))
    ctrl = fo.ProjectedGradient(problem, alpha, sensitivity=gain, damping=damping,
                                on_infeasible="relax")
    res = run_loop(plant, ctrl, u0, max(200, 6000 // steps_per_sample), tol=1e-9,
                   hold=20)
    tail = res.violation[len(res.violation) // 2:]
    return {"seed": seed, "alpha": alpha, "steps_per_sample": steps_per_sample,
            "samples_per_tau": TAU / steps_per_sample, "damping": damping,
            "status": res.status, "converged": res.converged,
            "samples": int(res.u.shape[0] - 1), "max_violation_late": float(tail.max()),
            "max_transient_violation": res.max_transient_violation}


def boundary(rows: list[dict[str, Any]], damping: float) -> list[dict[str, Any]]:
    """Per steps_per_sample: the largest alpha below which every alpha of the grid converged."""
    out = []
    for s in sorted({r["steps_per_sample"] for r in rows}):
        mine = sorted((r for r in rows if r["steps_per_sample"] == s and r["damping"] == damping),
                      key=lambda r: r["alpha"])
        stable = None
        for r in mine:
            if not r["converged"]:
                break
            stable = r["alpha"]
        out.append({"damping": damping, "steps_per_sample": s, "samples_per_tau": TAU / s,
                    "largest_stable_alpha": stable})
    return out


def figure(bounds: list[dict[str, Any]], alphas: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for damping, style in zip(sorted({b["damping"] for b in bounds}, reverse=True),
                              ("o-", "s--", "^-.", "d:"), strict=False):
        pts = [b for b in bounds if b["damping"] == damping]
        x = [b["samples_per_tau"] for b in pts]
        y = [b["largest_stable_alpha"] or alphas.min() / 2 for b in pts]
        label = "eq. (7) (damping 1)" if damping == 1.0 else f"damped, kappa = {damping:g}"
        ax.loglog(x, y, style, label=label)
    ax.axhline(alphas.min() / 2, color="grey", lw=0.5)
    ax.text(0.5, alphas.min() / 2 * 1.15, "on this line: no alpha of the grid converges",
            fontsize=8, color="grey")
    ax.set_xlabel("samples per plant time constant (tau / plant steps per sample)")
    ax.set_ylabel("largest stable alpha (grid)")
    ax.set_title("Stability boundary, 4-state LTI plant (stable below a curve)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--plot-only", action="store_true",
                        help="redraw the figure from benchmarks/results/bench_fast_sampling.json")
    args = parser.parse_args()
    if args.plot_only:
        from _results import read_results

        data = read_results("bench_fast_sampling")
        grid = np.array(sorted({r["alpha"] for r in data["tables"]["runs"]}))
        figure(data["tables"]["boundary"], grid, ROOT / "docs" / "img" / "fast_sampling.png")
        return
    alphas = np.geomspace(0.005, 10.0, 8 if args.quick else 14)
    spans = (1, 2, 5, 10) if args.quick else (1, 2, 3, 4, 5, 6, 8, 10, 15, 20)
    dampings = (1.0, 0.3, 0.1)
    rows = [run(float(al), s, k) for k in dampings for s in spans for al in alphas]
    bounds = [b for k in dampings for b in boundary(rows, k)]
    figure(bounds, alphas, ROOT / "docs" / "img" / "fast_sampling.png")
    seeds = [run(0.05, s, k, seed) for seed in range(6) for s in (1, 5) for k in (1.0, 0.3)]
    path = write_results("bench_fast_sampling",
                         tables={"boundary": bounds, "runs": rows, "seeds": seeds},
                         figures={"tau_plant_steps": TAU})
    print(path)


if __name__ == "__main__":
    main()
