"""Cost of one controller step on the paper's example, side by side in one run.

Three implementations of the same step (eq. sigma_hat, G = I) on the same 2000 states:

* ``feedbackopt``: ``ProjectedGradient.step(u, y)`` -- which also checks the sensitivity and the
  gradients at every step (shape, finite) and verifies DAQP's answer (feasibility, multiplier
  signs, stationarity) before it is used;
* ``bare DAQP``: a hand-written loop calling ``daqp.Model`` directly with the same matrices
  (no validation, no multiplier mapping, no step record);
* ``cvxpy``: the same QP written with cvxpy parameters (DPP, compiled once) and solved by Clarabel.

Targets: feedbackopt within ~1.5x of bare DAQP (issue 9; it was 3x in issue 2), and >= 50x
faster than cvxpy (the cvxpy column is left out when cvxpy is not installed).

Run: ``PYTHONPATH=src python benchmarks/bench_step.py`` (``--parts``: the pieces of the step,
each timed on its own)
"""

from __future__ import annotations

import math
import statistics
import sys
import time

import numpy as np

import feedbackopt as fo
from _results import write_results
from feedbackopt.examples import haberle2021 as ex

ALPHA = 0.1
N_STATES = 2000
REPEATS = 5

try:
    import cvxpy  # noqa: F401

    HAVE_CVXPY = True
except ImportError:  # the cvxpy column is left out
    HAVE_CVXPY = False


def states() -> list[tuple[np.ndarray, np.ndarray]]:
    """States (u, h(u)) where the step QP is feasible."""
    rng = np.random.default_rng(0)
    out = []
    probe = fo.ProjectedGradient(ex.make().problem, ALPHA, sensitivity=ex.jacobian)
    while len(out) < N_STATES:
        u = rng.uniform(-1, 1, size=2)
        y = ex.h(u)
        try:
            probe.step(u, y)
        except fo.errors.InfeasibleStepError:
            continue
        out.append((u, y))
    return out


def run_feedbackopt(points):  # noqa: ANN001, ANN201
    ctrl = fo.ProjectedGradient(ex.make().problem, ALPHA, sensitivity=ex.jacobian)
    step = ctrl.step
    t0 = time.perf_counter()
    for u, y in points:
        step(u, y)
    return (time.perf_counter() - t0) / len(points), ctrl


def run_bare_daqp(points):  # noqa: ANN001, ANN201
    import daqp

    model = daqp.Model()
    lo_u, hi_u = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    lo_y, hi_y = 0.0, 1.0
    H = np.eye(2)
    ready = False
    grad_u, grad_y = ex._grad_u, ex._grad_y
    t0 = time.perf_counter()
    for u, y in points:
        jac = ex.jacobian(u)
        f = grad_u(u, y) + jac.T @ grad_y(u, y)
        bu = np.concatenate(((hi_u - u) / ALPHA, (hi_y - y) / ALPHA))
        bl = np.concatenate(((lo_u - u) / ALPHA, (lo_y - y) / ALPHA))
        if not ready:
            model.setup(H, f, jac, bu, bl)
            ready = True
        else:
            model.update(f=f, A=jac, bupper=bu, blower=bl)
        w, _, flag, info = model.solve()
        np.clip(u + ALPHA * np.asarray(w), lo_u, hi_u)
    return (time.perf_counter() - t0) / len(points)


def run_cvxpy(points):  # noqa: ANN001, ANN201
    import cvxpy as cp

    w = cp.Variable(2)
    f = cp.Parameter(2)
    jac = cp.Parameter((1, 2))
    lo_w, hi_w = cp.Parameter(2), cp.Parameter(2)
    lo_r, hi_r = cp.Parameter(1), cp.Parameter(1)
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(w) + f @ w),
                      [w >= lo_w, w <= hi_w, jac @ w >= lo_r, jac @ w <= hi_r])
    t0 = time.perf_counter()
    for u, y in points:
        j = ex.jacobian(u)
        f.value = ex._grad_u(u, y) + j.T @ ex._grad_y(u, y)
        jac.value = j
        lo_w.value, hi_w.value = (-1 - u) / ALPHA, (1 - u) / ALPHA
        lo_r.value, hi_r.value = (0 - y) / ALPHA, (1 - y) / ALPHA
        prob.solve(solver=cp.CLARABEL)
        np.clip(u + ALPHA * w.value, -1, 1)
    return (time.perf_counter() - t0) / len(points)


def check_same_steps(points) -> float:  # noqa: ANN001
    """Largest difference between feedbackopt's step and the bare DAQP step (must be ~0)."""
    import daqp

    ctrl = fo.ProjectedGradient(ex.make().problem, ALPHA, sensitivity=ex.jacobian)
    worst = 0.0
    for u, y in points[:200]:
        jac = ex.jacobian(u)
        f = ex._grad_u(u, y) + jac.T @ ex._grad_y(u, y)
        bu = np.concatenate(((1 - u) / ALPHA, (1 - y) / ALPHA))
        bl = np.concatenate(((-1 - u) / ALPHA, (0 - y) / ALPHA))
        w_ref = daqp.solve(np.eye(2), f, jac, bu, bl)[0]
        worst = max(worst, float(np.abs(ctrl.step(u, y).direction - w_ref).max()))
    return worst


def parts(points) -> dict[str, float]:  # noqa: ANN001
    """Microseconds of the pieces of feedbackopt's step, each timed on its own over the states.

    The whole step; the bare loop's solver calls (``daqp.Model`` update with the new row and
    solve, warm); the verification of the answer (``_qp._verify_small``, the KKT check in
    plain Python); the checked sensitivity; the checked cost gradient; "rest" is the step
    besides (bounds, row scaling, multiplier maps, the clip into U, the residual, the record).
    """
    from feedbackopt import _qp

    ctrl = fo.ProjectedGradient(ex.make().problem, ALPHA, sensitivity=ex.jacobian)
    for u, y in points[:50]:
        ctrl.step(u, y)
    qp = ctrl._qp
    model = qp._model
    data = []
    for u, y in points[:200]:
        jac = ctrl.sensitivity(u)
        f = ctrl.cost_gradient(u, y, jac)
        lower, upper = ctrl._dense.qp_bounds(u, y, None)
        rows = ctrl._dense.qp_rows(ctrl._dense.output_rows(jac, y)[0], None)
        model.update(f=f, A=rows, bupper=upper, blower=lower)
        x, _, _, info = model.solve()
        data.append((u, y, jac, f, rows, lower, upper, np.array(x), info["lam"]))
    h_rows = np.eye(2).tolist()
    h = np.eye(2)

    def each(fn) -> float:  # noqa: ANN001
        best = math.inf
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            for d in data:
                fn(*d)
            best = min(best, (time.perf_counter() - t0) / len(data))
        return 1e6 * best

    out = {
        "step": each(lambda u, y, *_: ctrl.step(u, y)),
        "DAQP update + solve": each(lambda u, y, j, f, r, lo, hi, x, lam: (
            model.update(f=f, A=r, bupper=hi, blower=lo), model.solve())),
        "verification of the answer": each(lambda u, y, j, f, r, lo, hi, x, lam: _qp._verify_small(
            h, f, r, lo, hi, x, lam, 2, h_rows)),
        "sensitivity (checked)": each(lambda u, *_: ctrl.sensitivity(u)),
        "cost gradient (checked)": each(lambda u, y, j, *_: ctrl.cost_gradient(u, y, j)),
    }
    out["rest"] = out["step"] - sum(v for k, v in out.items() if k != "step")
    return out


def main() -> None:
    points = states()
    if "--parts" in sys.argv:
        got = parts(points)
        print("pieces of one feedbackopt step on the paper's example (us, least of "
              f"{REPEATS} runs over 200 states)")
        for k, v in got.items():
            print(f"  {k:<28} {v:8.2f}")
        write_results("bench_step_parts", figures={k: round(v, 3) for k, v in got.items()},
                      tables={"parts": [{"piece": k, "us": round(v, 3)} for k, v in got.items()]},
                      command="python benchmarks/bench_step.py --parts",
                      notes=f"least of {REPEATS} runs over 200 states, us per step")
        return
    mismatch = check_same_steps(points)
    cvx_points = points[:200]
    ours, bare, cvx = [], [], []
    for _ in range(REPEATS):
        ours.append(run_feedbackopt(points)[0])
        bare.append(run_bare_daqp(points))
        if HAVE_CVXPY:
            cvx.append(run_cvxpy(cvx_points))
    t_ours, t_bare = (statistics.median(x) for x in (ours, bare))
    t_cvx = statistics.median(cvx) if cvx else float("nan")
    print("one ProjectedGradient step on the paper's example (alpha = 0.1), median of "
          f"{REPEATS} runs over {len(points)} states ({len(cvx_points)} for cvxpy)")
    print(f"  largest |w_feedbackopt - w_daqp| over 200 states: {mismatch:.2e}")
    print(f"  {'implementation':<14} {'us/step':>10} {'ratio to bare DAQP':>20}")
    print(f"  {'bare DAQP':<14} {t_bare * 1e6:>10.1f} {1.0:>20.2f}")
    print(f"  {'feedbackopt':<14} {t_ours * 1e6:>10.1f} {t_ours / t_bare:>20.2f}")
    print(f"  {'cvxpy':<14} {t_cvx * 1e6:>10.1f} {t_cvx / t_bare:>20.2f}")
    print(f"  feedbackopt / bare DAQP = {t_ours / t_bare:.2f}  (target ~1.5)")
    print(f"  cvxpy / feedbackopt     = {t_cvx / t_ours:.0f}  (target >= 50)")
    rows = [{"implementation": "bare DAQP loop", "us_per_step": t_bare * 1e6, "ratio": 1.0},
            {"implementation": "feedbackopt ProjectedGradient.step", "us_per_step": t_ours * 1e6,
             "ratio": t_ours / t_bare}]
    if cvx:
        rows.append({"implementation": "cvxpy + Clarabel", "us_per_step": t_cvx * 1e6,
                     "ratio": t_cvx / t_bare})
    write_results("bench_step", command="python benchmarks/bench_step.py",
                  figures={"us_per_step": t_ours * 1e6, "us_per_step_bare_daqp": t_bare * 1e6,
                           "ratio_to_bare_daqp": t_ours / t_bare,
                           "cvxpy_over_feedbackopt": t_cvx / t_ours, "max_step_mismatch": mismatch},
                  tables={"step": rows},
                  notes=f"median of {REPEATS} runs, each the mean over {len(points)} states "
                        f"({len(cvx_points)} for cvxpy)")


if __name__ == "__main__":
    main()
