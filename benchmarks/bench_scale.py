"""One ProjectedGradient step at scale, against the bare QP solver on the same QP, in one run.

For random dense and radial-feeder-like sparse problems (``benchmarks/scale_problems.py``) with
p inputs, p outputs and 2p output rows, and for each QP backend, this measures

* ``ms/step``: ``ProjectedGradient.step`` (solver=..., the default ``screening="auto"``,
  which screens from 32 output rows on, i.e. from p = 16) over a few steps of the closed
  loop, and the same with screening off;
* ``floor``: the bare solver call on the *full* step QP of the same states (DAQP: a warm
  ``daqp.Model`` with its default settings, updated in place; the others:
  ``qpsolvers.solve_problem`` with the settings feedbackopt passes) -- only the solver call is
  timed, the QP's data are formed outside the timer;
* the ratios ``step / floor`` (screened and unscreened), the rows the screening kept,
  the peak memory of the controller (``tracemalloc``, over its construction and two steps),
  and the growth exponent of ms/step in p (least squares on log-log, p >= 100).

Same states, same warm start: the closed loop's states are recorded first; then the screened
step, the unscreened step and the floor each start afresh, set up on the first state (untimed)
and run through the others in order, each warm-starting from its own last QP; for DAQP this is
repeated 15 times up to p = 300 and 3 times beyond (the order rotating), and a state's time is
the least over the repeats (a busy or noisy machine moves single microsecond timings by tens of
per cent), for all
three alike. The figures are medians over the states.

Targets (issue 8): step <= 1.5x the floor for p >= 100; the feeder-like p = 3000 under 50 ms
per step; memory linear in the nonzeros on the sparse path.

Run (about 30 s on 2 cores; ``--quick``: p = 10, 100, 300, about 20 s)::

    PYTHONPATH=src python benchmarks/bench_scale.py --out out/bench_scale

It writes ``bench_scale.json``, ``bench_scale.md`` (the table) and ``bench_scale.png``
(ms/step against p for each solver, headless) into ``--out``. BLAS runs on one thread
(threadpoolctl), for feedbackopt and for the floor alike.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
import tracemalloc
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parent))

import feedbackopt as fo  # noqa: E402
import scale_problems  # noqa: E402
from _results import write_results  # noqa: E402
from feedbackopt import _qp  # noqa: E402

ALPHA = 0.5
SOLVERS = ("daqp", "piqp", "osqp", "clarabel", "highs", "proxqp")
# beyond these sizes a backend takes seconds per step on 2 cores: not run (said in the table)
MAX_P = {("dense", "daqp"): 1000, ("dense", "piqp"): 300, ("dense", "osqp"): 300,
         ("dense", "clarabel"): 300, ("dense", "highs"): 300, ("dense", "proxqp"): 300,
         ("feeder", "daqp"): 1000, ("feeder", "highs"): 1000, ("feeder", "proxqp"): 1000}


class _Floor:
    """The bare solver on the full step QP (eq. (11)) of a state: what a hand-written loop pays.

    DAQP: one ``daqp.Model`` (its default settings), set up on the first state (untimed, like
    the controllers' first step) and then updated in place (``f`` and the bounds; H and the
    rows are constant) and solved, warm-started from its own last active set. The others:
    ``qpsolvers.solve_problem`` with the settings feedbackopt passes. Only the solver call is
    timed; the QP's data are formed outside the timer.
    """

    def __init__(self, pr: scale_problems.ScaleProblem, solver: str) -> None:
        self.pr, self.solver = pr, solver
        p = pr.u0.size
        self.inp, self.out = pr.problem.input_set, pr.problem.output_set
        jac = pr.jacobian
        self.model: Any = None
        self.ready = False
        if solver == "daqp":
            import daqp

            self.model = daqp.Model()
            self.a = jac.toarray() if sp.issparse(jac) else jac
            self.h_mat = np.eye(p)
        else:
            sparse = sp.issparse(jac)
            self.P = sp.identity(p, format="csc") if sparse else np.eye(p)  # noqa: N806
            self.G = sp.vstack([jac, -jac], format="csc") if sparse else np.vstack([jac, -jac])  # noqa: N806
            self.settings = _qp._BACKEND_SETTINGS.get(solver, {})

    def solve(self, u: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray | None]:
        """Seconds of the solver call at state (u, y), and its primal answer."""
        f = u - _u_ref(self.pr, u, y)
        inp, out = self.inp, self.out
        if self.solver == "daqp":
            bu = np.concatenate(((inp.upper_rows - u) / ALPHA, (out.upper_rows - y) / ALPHA))
            bl = np.concatenate(((inp.lower_rows - u) / ALPHA, (out.lower_rows - y) / ALPHA))
            t0 = time.perf_counter()
            if self.ready:
                self.model.update(f=f, bupper=bu, blower=bl)
            else:
                self.model.setup(self.h_mat, f, self.a, bu, bl)
                self.ready = True
            x = self.model.solve()[0]
            return time.perf_counter() - t0, np.array(x)
        import qpsolvers

        h = np.concatenate(((out.upper_rows - y) / ALPHA, -(out.lower_rows - y) / ALPHA))
        prob = qpsolvers.Problem(self.P, f, self.G, h, None, None, (inp.lower_rows - u) / ALPHA,
                                 (inp.upper_rows - u) / ALPHA)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = qpsolvers.solve_problem(prob, solver=self.solver, **self.settings)
        return time.perf_counter() - t0, sol.x


def _side_by_side(pr: scale_problems.ScaleProblem, solver: str, n_steps: int, repeats: int = 3
                  ) -> tuple[list[float], list[float], list[float], list[int], float, float]:
    """Time the screened step, the unscreened step and the floor on the same closed-loop states.

    The states are those of the screened controller's closed loop (recorded first, untimed).
    Then, ``repeats`` times (the order of the three rotating), each of the three starts afresh,
    is set up on the first state (untimed, as every controller's first step sets up its QP)
    and is timed on the others in order, each warm-starting from its own last QP, as in a
    loop; a state's time is the least over the repeats (the same for all three). Returns the
    three lists of seconds, the kept rows, the largest difference between the screened and
    unscreened inputs and the largest |w - the floor's answer|.
    """
    def make(screening: bool) -> fo.ProjectedGradient:  # True: the default ("auto")
        return fo.ProjectedGradient(pr.problem, ALPHA, sensitivity=pr.jacobian, solver=solver,
                                    screening="auto" if screening else False)

    ctrl = make(True)
    u = pr.u0.copy()
    states = []
    for _ in range(n_steps + 1):
        y = pr.h(u)
        states.append((u, y))
        u = ctrl.step(u, y).u_next
    best = {who: [math.inf] * n_steps for who in ("s", "u", "f")}
    answers: dict[str, list[Any]] = {}
    for rep in range(repeats):
        order = ("s", "u", "f")[rep % 3:] + ("s", "u", "f")[: rep % 3]
        for who in order:
            got = []
            if who == "f":
                floor = _Floor(pr, solver)
                for k, (u, y) in enumerate(states):
                    t, x = floor.solve(u, y)
                    if k:
                        best["f"][k - 1] = min(best["f"][k - 1], t)
                        got.append(x)
            else:
                c = make(who == "s")
                step = c.step
                for k, (u, y) in enumerate(states):
                    t0 = time.perf_counter()
                    info = step(u, y)
                    t = time.perf_counter() - t0
                    if k:
                        best[who][k - 1] = min(best[who][k - 1], t)
                        got.append(info)
            answers[who] = got
    kept = [info.n_kept_rows for info in answers["s"]]
    same = max(float(np.abs(a.u_next - b.u_next).max()) for a, b in zip(answers["s"], answers["u"],
                                                                         strict=True))
    dw = max((float(np.abs(b.direction - x).max()) for b, x in zip(answers["u"], answers["f"], strict=True)
              if x is not None), default=math.nan)
    return best["s"], best["u"], best["f"], kept, same, dw


def whole_run(pr: scale_problems.ScaleProblem, solver: str = "daqp", max_steps: int = 300,
              tol: float = 1e-9) -> dict[str, Any]:
    """A fresh controller's closed loop from the start state until the step's residual
    falls below ``tol``: every step timed, the first (with its set-up) included.

    The headline is the mean per step over the whole run; the median of steady steps (all
    after the first) beside it.
    """
    ctrl = fo.ProjectedGradient(pr.problem, ALPHA, sensitivity=pr.jacobian, solver=solver)
    u = pr.u0.copy()
    times, cpu = [], []
    for _ in range(max_steps):
        y = pr.h(u)
        t0, c0 = time.perf_counter(), time.process_time()
        info = ctrl.step(u, y)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        u = info.u_next
        if info.residual < tol:
            break
    ms = 1e3 * np.array(times)
    return {"ms_run_mean": float(ms.mean()),
            "ms_run_median_steady": float(np.median(ms[1:] if ms.size > 1 else ms)),
            "ms_run_first": float(ms[0]), "run_steps": int(ms.size),
            "cpu_ms_run_mean": 1e3 * float(np.mean(cpu))}


def _u_ref(pr: scale_problems.ScaleProblem, u: np.ndarray, y: np.ndarray) -> np.ndarray:
    return u - np.asarray(pr.problem.cost.grad_u(u, y))  # grad_u = u - u_ref


def _memory(pr: scale_problems.ScaleProblem, solver: str) -> float:
    """Peak MB allocated (tracemalloc) while building the controller and taking two steps."""
    tracemalloc.start()
    ctrl = fo.ProjectedGradient(pr.problem, ALPHA, sensitivity=pr.jacobian, solver=solver)
    u = pr.u0.copy()
    for _ in range(2):
        u = ctrl.step(u, pr.h(u)).u_next
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


def _exponent(ps: list[int], ms: list[float]) -> float | None:
    pts = [(math.log(p), math.log(t)) for p, t in zip(ps, ms, strict=True) if p >= 100 and t > 0]
    # (for the memory fit ps are nonzeros, all >= 100 from p = 10 on)
    if len(pts) < 2:
        return None
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def run(sizes: list[int], n_steps: int) -> list[dict[str, Any]]:
    rows = []
    installed = set(_qp.available_solvers())
    for kind in ("dense", "feeder"):
        for p in sizes:
            pr = scale_problems.make(kind, p)
            nnz = int(pr.jacobian.nnz) if sp.issparse(pr.jacobian) else p * p
            auto = _qp.resolve_solver("auto", n_vars=p, sparse=sp.issparse(pr.jacobian))
            for solver in SOLVERS:
                if solver not in installed:
                    continue
                if p > MAX_P.get((kind, solver), 10**9):
                    rows.append({"kind": kind, "p": p, "solver": solver, "skipped": True})
                    continue
                steps = n_steps if p <= 1000 else max(2, n_steps // 2)
                # DAQP's microseconds: the least of 15 repeats (3 from p = 1000 on, milliseconds);
                # the sparse backends' milliseconds: 1
                reps = (15 if p <= 300 else 3) if solver == "daqp" else 1
                t_s, t_u, t_f, kept, same, dw = _side_by_side(pr, solver, steps, repeats=reps)
                ms, ms_u, ms_f = (1e3 * statistics.median(t) for t in (t_s, t_u, t_f))
                rows.append({
                    "kind": kind, "p": p, "rows": 2 * p, "nnz": nnz, "solver": solver,
                    "auto": solver == auto, "ms_step": ms, "ms_step_unscreened": ms_u,
                    "ms_floor": ms_f, "ratio": ms / ms_f, "ratio_unscreened": ms_u / ms_f,
                    "kept_rows": float(np.mean(kept)), "peak_mb": _memory(pr, solver),
                    "screened_vs_unscreened": same, "step_vs_floor_answer": dw,
                    "skipped": False,
                    **(whole_run(pr, solver) if solver == "daqp" else {}),
                })
                print(f"{kind:6s} p={p:5d} {solver:8s} {ms:9.3f} ms/step (unscreened {ms_u:9.3f}), "
                      f"floor {ms_f:9.3f} ms, ratio {ms / ms_f:5.2f}, kept {np.mean(kept):7.1f} "
                      f"of {2 * p} rows", flush=True)
    for kind in ("dense", "feeder"):
        for solver in SOLVERS:
            sel = [r for r in rows if r["kind"] == kind and r["solver"] == solver and not r["skipped"]]
            exp = _exponent([r["p"] for r in sel], [r["ms_step"] for r in sel])
            mem = _exponent([r["nnz"] for r in sel], [r["peak_mb"] for r in sel])
            for r in sel:
                r["growth_exponent"] = exp
                r["memory_exponent_in_nnz"] = mem
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    head = ("| problem | p | nnz(J) | solver | ms/step (default) | unscreened | floor (bare solver) | "
            "step/floor | unscreened/floor | kept rows (of 2p) | peak MB | exponent in p | "
            "memory exponent in nnz | max abs(w - floor's) | mean ms/step over a run from the start "
            "(steps) | median of steady steps of that run (ms) |\n"
            "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    lines = []
    for r in rows:
        if r["skipped"]:
            lines.append(f"| {r['kind']} | {r['p']} | | {r['solver']} | not run (seconds per step) "
                         "| | | | | | | | | | | |")
            continue
        exp = "" if r.get("growth_exponent") is None else f"{r['growth_exponent']:.2f}"
        mem = "" if r.get("memory_exponent_in_nnz") is None else f"{r['memory_exponent_in_nnz']:.2f}"
        star = " (auto)" if r["auto"] else ""
        lines.append(
            f"| {r['kind']} | {r['p']} | {r['nnz']} | {r['solver']}{star} | {r['ms_step']:.3f} | "
            f"{r['ms_step_unscreened']:.3f} | {r['ms_floor']:.3f} | {r['ratio']:.2f} | "
            f"{r['ratio_unscreened']:.2f} | {r['kept_rows']:.0f} | {r['peak_mb']:.1f} | {exp} | {mem} | "
            f"{r['step_vs_floor_answer']:.0e} | " + (
                f"{r['ms_run_mean']:.3f} ({r['run_steps']}) | {r['ms_run_median_steady']:.3f} |"
                if "ms_run_mean" in r else " | |"))
    return head + "\n".join(lines) + "\n"


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, kind in zip(axes, ("dense", "feeder"), strict=True):
        for solver in SOLVERS:
            sel = [r for r in rows if r["kind"] == kind and r["solver"] == solver and not r["skipped"]]
            if sel:
                ax.loglog([r["p"] for r in sel], [r["ms_step"] for r in sel], "o-", label=solver)
        ax.set_title(f"{kind} problems (2p output rows)")
        ax.set_xlabel("p (inputs)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("ms per ProjectedGradient step")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def parts(p: int, n_steps: int = 30) -> dict[str, float]:
    """Microseconds of the pieces of one dense DAQP step with p inputs, each timed on its own.

    After ``n_steps`` closed-loop steps (DAQP then solves in one or two iterations), at one
    state: the whole ``ProjectedGradient.step``; the floor (a ``daqp.Model`` on the QP as
    written, eq. (11): ``update(f=..., bupper=..., blower=...)`` and ``solve()``); the step's
    own DAQP calls (its workspace holds the least-distance form, so the update only copies
    the bounds; with DAQP's C workspace timed here through ctypes, which the step calls from
    compiled code); the shift of the bounds into that form; the verification of the answer;
    the checked cost gradient and the QP bounds. With the lean step (one compiled call for
    the bounds, the shift, DAQP, the verification and the step end) also that call alone and
    the two gradient callables with their checks; "rest" is then the step less these two
    (the input checks, the step record, the calls between); without it, the step less the
    pieces. Least of 7 repeats.
    """
    import timeit

    from feedbackopt import _kernels

    pr = scale_problems.make("dense", p)
    ctrl = fo.ProjectedGradient(pr.problem, ALPHA, sensitivity=pr.jacobian, solver="daqp")
    u = pr.u0.copy()
    states = []
    for _ in range(n_steps):
        states.append((u, pr.h(u)))
        u = ctrl.step(u, pr.h(u)).u_next
    y = pr.h(u)
    ctrl.step(u, y)
    floor = _Floor(pr, "daqp")
    for us, ys in states:  # the floor's warm start: the same loop
        floor.solve(us, ys)
    floor.solve(u, y)
    f_model = floor.model
    f_grad = u - _u_ref(pr, u, y)
    inp, out = floor.inp, floor.out
    bu = np.concatenate(((inp.upper_rows - u) / ALPHA, (out.upper_rows - y) / ALPHA))
    bl = np.concatenate(((inp.lower_rows - u) / ALPHA, (out.lower_rows - y) / ALPHA))
    qp = ctrl._qp
    assert qp is not None
    model = qp._model
    lower, upper = ctrl._dense.qp_bounds(u, y, None)
    f = ctrl.cost_gradient(u, y, pr.jacobian)
    rows = ctrl._dense.qp_rows(ctrl._dense.output_rows(pr.jacobian, y)[0], None)
    sol = qp.solve(ctrl._metric, f, rows, lower, upper, update_H=False, update_R=False)
    x, lam = sol.x, sol.multipliers
    lo_s, hi_s = qp._lo_s, qp._hi_s

    def floor_solve() -> None:
        f_model.update(f=f_grad, bupper=bu, blower=bl)
        f_model.solve()

    ws = qp._ws

    def own_solve() -> None:
        if ws is not None:  # DAQP's C workspace (here through ctypes; the step calls it compiled)
            ws.update_bounds()
            ws.solve()
        else:
            model.update(bupper=hi_s, blower=lo_s)
            model.solve()

    if _kernels.available():
        def verify() -> None:
            _kernels.kkt_dense(x, f, rows, lower, upper, x, lam, p)

        def shift() -> None:
            _kernels.shift_bounds(lower, upper, rows, f, p, lo_s, hi_s)
    else:
        def verify() -> None:
            _qp._kkt_residuals(x, f, rows, lower, upper, x, lam, p, qp._bufs)

        def shift() -> None:
            es = np.concatenate((f, rows @ f))
            np.add(lower, es, out=lo_s)
            np.add(upper, es, out=hi_s)

    lean: dict[str, Any] = {}
    if ctrl._lean:
        from feedbackopt.controllers.base import _call_model

        cost = pr.problem.cost
        gu, gy = cost.grad_u(u, y), cost.grad_y(u, y)

        def lean_call() -> None:
            qp.lean_box_step(u, y, gu, gy, ctrl._compiled._lean_jac, ALPHA)

        def callables() -> None:
            _call_model(cost.grad_u, u, y, "cost.grad_u", ctrl._grad_u_shape, ctrl._where)
            _call_model(cost.grad_y, u, y, "cost.grad_y", ctrl._grad_y_shape, ctrl._where)

        lean = {"the lean step's compiled call": lean_call, "gradient callables (checked)": callables}
    pieces = {
        "step": lambda: ctrl.step(u, y),
        "floor: daqp update + solve": floor_solve,
        "the step's daqp update + solve": own_solve,
        "shift into least-distance form": shift,
        "verification of the answer": verify,
        "cost gradient (checked)": lambda: ctrl.cost_gradient(u, y, pr.jacobian),
        "QP bounds": lambda: ctrl._dense.qp_bounds(u, y, None),
    }
    pieces.update(lean)
    number = max(20, 200000 // (p * p))
    out = {k: 1e6 * min(timeit.repeat(fn, number=number, repeat=7)) / number for k, fn in pieces.items()}
    if lean:
        out["rest"] = out["step"] - sum(out[k] for k in lean)
    else:
        out["rest"] = out["step"] - sum(v for k, v in out.items()
                                        if k not in ("step", "floor: daqp update + solve"))
    return out


def _runs_only(sizes: list[int]) -> None:
    """``--runs``: the whole runs from the start state, with the load average beside them."""
    import os

    from threadpoolctl import threadpool_limits

    from feedbackopt.controllers.steps import dense as dense_step

    rows = []
    with threadpool_limits(limits=1):
        # one-time costs of the process (imports, compiled kernels loaded from numba's cache)
        # are not a step's: a small run first
        whole_run(scale_problems.make("dense", 300, seed=1), max_steps=3)
        for kind in ("dense", "feeder"):
            for p in sizes:
                load = os.getloadavg()[0]
                r = {"kind": kind, "p": p, "rows": 2 * p,
                     **whole_run(scale_problems.make(kind, p)), "load_before": round(load, 2)}
                # the same run with DAQP only (no active-set LDP on the dense step)
                lmin = dense_step.LDP_MIN_INPUTS
                dense_step.LDP_MIN_INPUTS = False
                try:
                    base = whole_run(scale_problems.make(kind, p))
                finally:
                    dense_step.LDP_MIN_INPUTS = lmin
                r.update({f"daqp_{k}": v for k, v in base.items()})
                rows.append(r)
                print(f"{kind:6s} p={p:5d}: mean {r['ms_run_mean']:8.3f} ms/step over "
                      f"{r['run_steps']} steps from the start (first {r['ms_run_first']:.1f} ms), "
                      f"median of steady steps {r['ms_run_median_steady']:.3f} ms, CPU mean "
                      f"{r['cpu_ms_run_mean']:.3f} ms; DAQP only: mean {r['daqp_ms_run_mean']:.3f}, "
                      f"CPU {r['daqp_cpu_ms_run_mean']:.3f} ms; load {load:.1f}",
                      flush=True)
    write_results("bench_scale_runs", command="python benchmarks/bench_scale.py --runs "
                  + " ".join(map(str, sizes)),
                  figures={**{f"{r['kind']} p={r['p']}: mean ms/step over a run from the start":
                              r["ms_run_mean"] for r in rows},
                           **{f"{r['kind']} p={r['p']}: the same, DAQP only":
                              r["daqp_ms_run_mean"] for r in rows}},
                  tables={"runs": rows},
                  notes="ProjectedGradient(alpha 0.5, solver='auto') from the start state until "
                        "the residual is below 1e-9 (at most 300 steps), every step timed, after a "
                        "small warm-up run in the same process; daqp_*: the same run with the "
                        "dense step's active-set LDP off (DAQP only); BLAS threads 1")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench_scale", help="output folder")
    parser.add_argument("--quick", action="store_true", help="p = 10, 100, 300 only")
    parser.add_argument("--steps", type=int, default=5, help="timed steps per case")
    parser.add_argument("--runs", type=int, nargs="+", metavar="P",
                        help="only the whole runs from the start state (DAQP, dense and feeder) "
                             "at these p, written to benchmarks/results/bench_scale_runs.json")
    parser.add_argument("--parts", type=int, nargs="+", metavar="P",
                        help="only time the pieces of one dense DAQP step at these p (see parts())")
    args = parser.parse_args(argv)
    if args.parts:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            for p in args.parts:
                got = parts(p)
                print(f"dense p = {p}, one DAQP step after 30 closed-loop steps (us, least of 7):")
                for k, v in got.items():
                    print(f"  {k:<28} {v:9.1f}  ({v / got['floor: daqp update + solve']:.2f}x the floor)")
        return
    if args.runs:
        _runs_only(args.runs)
        return
    sizes = [10, 100, 300] if args.quick else [10, 100, 1000, 3000]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):  # small BLAS calls: threads only add contention (issue 8)
        rows = run(sizes, args.steps)
    meta = {"command": "PYTHONPATH=src python benchmarks/bench_scale.py"
            + (" --quick" if args.quick else ""), "steps": args.steps, "alpha": ALPHA,
            "auto_dense_max_vars": _qp.AUTO_DENSE_MAX_VARS, "auto_sparse_solver": _qp.AUTO_SPARSE_SOLVER,
            "seconds": time.perf_counter() - t0}
    (out / "bench_scale.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    (out / "bench_scale.md").write_text(table(rows))
    plot(rows, out / "bench_scale.png")
    print(table(rows))
    print(f"wrote {out}/bench_scale.json, .md, .png in {meta['seconds']:.0f} s")
    done = [r for r in rows if not r["skipped"]]
    write_results("bench_scale" + ("_quick" if args.quick else ""), command=meta["command"],
                  figures={**{f"{r['kind']} p={r['p']}: step / floor": r["ratio"] for r in done},
                           **{f"{r['kind']} p={r['p']}: mean ms/step over a run from the start":
                              r["ms_run_mean"] for r in done if "ms_run_mean" in r},
                           **{f"{r['kind']} p={r['p']}: median of steady steps, ms":
                              r["ms_run_median_steady"] for r in done if "ms_run_mean" in r}},
                  tables={"scale": rows},
                  notes=f"{args.steps} timed steps per case, BLAS threads 1; solver='auto'")


if __name__ == "__main__":
    main()
