"""The feeder-scale step QP both ways: the structured reduced-space solver against DAQP.

The closed loop of ``ProjectedGradient`` on a SimBench net (default 1-MVLV-rural-all-0-sw,
PV x 3, the issue's problem: ``grid_problem(plant, v_min=0.95, v_max=1.05, max_loading=1.0)``,
32-facet capability polygons, alpha 0.5, factorized sensitivity) runs with the structured
QP (:mod:`feedbackopt._qp.structured`). Every QP the working-set strategy hands to it is
also solved, on the same data, by DAQP the way the strategy did before (dense rows: the
input facets of the working set and its output rows, warm-started from the last active
set), and the two answers are compared. On the first step, where the loop itself uses
DAQP (the structured solver has no faces yet), a cold structured solve of the same QP is
timed beside it. Per QP: the rows, both times (wall and CPU), and the largest difference of
the two directions relative to their size where the two QPs are the same (DAQP's holds the
facets of the working set only; where its answer keeps every other facet too, it is the
structured QP's, which holds them all). Both answers are verified by the library (each
solver checks the KKT conditions of the full working-set QP before returning).

Usage::

    python benchmarks/bench_qp_structured.py [--net CODE] [--pv-scale 3] [--steps 60]

Writes ``benchmarks/results/bench_qp_structured.json``. BLAS single-threaded.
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
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_results  # noqa: E402


def _timed(fn: Any) -> tuple[Any, float, float]:
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, 1e3 * (time.perf_counter() - t), 1e3 * (time.process_time() - c)


def run(code: str, pv_scale: float, steps: int) -> list[dict[str, Any]]:
    import scipy.sparse as sp

    import feedbackopt as fo
    from feedbackopt import grid
    from feedbackopt._qp import solve_dense_warm
    from feedbackopt._qp.structured import SeparableQP
    from feedbackopt.controllers.steps import working_set
    from feedbackopt.grid.day import load_simbench
    from feedbackopt.grid.peer import as_grid_network

    net = load_simbench(code)
    net.sgen[["p_mw", "sn_mva"]] *= pv_scale
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plant = grid.GridPlant(as_grid_network(net))
        problem = grid.grid_problem(plant, v_min=0.95, v_max=1.05, max_loading=1.0)
    records: list[dict[str, Any]] = []
    original = working_set.WorkingSetQP._structured_qp

    def both(self: Any, u: Any, gen_u: Any, f: Any, metric: Any, r_out: Any, lo_out: Any,
             hi_out: Any, w_out: Any, w_in: Any, alpha: float, vlo: Any, vhi: Any,
             sign_out: Any) -> Any:
        if self._step > 1 and (self.last_rounds > working_set.STRUCTURED_MAX_ROUNDS
                               or self._step < self._struct_next or self._last_relaxed):
            # not handed to the structured solver (the working set has not settled, or it
            # backs off): the loop's DAQP solves it
            return original(self, u, gen_u, f, metric, r_out, lo_out, hi_out, w_out, w_in,
                            alpha, vlo, vhi, sign_out)
        # DAQP on this QP as the strategy solves it without the structured solver
        p = self.n_inputs
        s_in = self._gen_scale[w_in]
        r_in = self._gen[w_in].toarray() * s_in[:, None] if w_in.size else np.zeros((0, p))
        lo_in = (self._gen_lo[w_in] - gen_u[w_in]) * (s_in / alpha)
        hi_in = (self._gen_hi[w_in] - gen_u[w_in]) * (s_in / alpha)
        start = np.concatenate((self._sign_bounds,
                                [self._sign_in.get(i, 0.0) for i in w_in.tolist()],
                                [sign_out.get(i, 0.0) for i in w_out.tolist()]))
        rows = np.vstack((r_in, r_out))
        ref, ms_d, cpu_d = _timed(lambda: solve_dense_warm(
            metric, f, rows, np.concatenate((vlo, lo_in, lo_out)),
            np.concatenate((vhi, hi_in, hi_out)), p, dual_start=start))
        rec: dict[str, Any] = {"step": self._step, "output_rows": int(w_out.size),
                               "input_rows_daqp": int(w_in.size), "ms_daqp": ms_d,
                               "cpu_ms_daqp": cpu_d, "daqp_status": ref.status}
        if self._step <= 1 and self._structured is not False and p >= working_set.STRUCTURED_MIN_INPUTS:
            # the loop uses DAQP here: time a cold structured solve of the same QP beside it
            cold = SeparableQP(p, sp.diags(self._gen_scale) @ self._gen)
            s_g = self._gen_scale
            sol, ms_s, cpu_s = _timed(lambda: cold.solve(
                f, vlo, vhi, (self._gen_lo - gen_u) * (s_g / alpha),
                (self._gen_hi - gen_u) * (s_g / alpha), r_out, lo_out, hi_out))
            got = None if sol is None else sol.x
            rec["structured"] = "cold (the loop used DAQP)"
            out = None
        else:
            out, ms_s, cpu_s = _timed(lambda: original(self, u, gen_u, f, metric, r_out, lo_out,
                                                       hi_out, w_out, w_in, alpha, vlo, vhi,
                                                       sign_out))
            got = None if out is None else out["w"]
            rec["structured"] = "warm (the loop's)" if out is not None else "fell back to DAQP"
        rec.update(ms_structured=ms_s, cpu_ms_structured=cpu_s)
        if got is not None and ref.x is not None:
            # DAQP's QP holds the facets of the working set only: the same QP as the
            # structured one (every facet) when its answer keeps every other facet
            gx = self._gen @ ref.x * alpha + self._gen @ u
            tol = 1e-9 * (1.0 + np.abs(gx))
            rec["same_qp"] = bool(np.all((gx <= self._gen_hi + tol) & (gx >= self._gen_lo - tol)))
            rec["rel_diff"] = float(np.abs(got - ref.x).max() / max(np.abs(ref.x).max(), 1e-300))
        records.append(rec)
        return out

    working_set.WorkingSetQP._structured_qp = both  # type: ignore[method-assign]
    try:
        ctrl = fo.ProjectedGradient(problem, 0.5, on_infeasible="relax")
        fo.simulate(plant, ctrl, problem.input_set.project(plant.initial_input()), steps,
                    tol=1e-6)
    finally:
        working_set.WorkingSetQP._structured_qp = original  # type: ignore[method-assign]
    return records


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--net", default="1-MVLV-rural-all-0-sw")
    parser.add_argument("--pv-scale", type=float, default=3.0)
    parser.add_argument("--steps", type=int, default=60)
    args = parser.parse_args()
    recs = run(args.net, args.pv_scale, args.steps)
    ok = [r for r in recs if "rel_diff" in r]
    same = [r for r in ok if r["same_qp"]]
    warm = [r for r in ok if r["structured"].startswith("warm")]
    groups = (("step 1", [r for r in ok if r["step"] <= 1]),
              ("steps 2-10", [r for r in warm if 2 <= r["step"] <= 10]),
              ("steps after 10", [r for r in warm if r["step"] > 10]))
    figures: dict[str, Any] = {
        "QPs timed": len(ok),
        "QPs identical for both (DAQP's answer keeps the facets it left out)": len(same),
        "largest relative difference of the directions on identical QPs": max(
            (r["rel_diff"] for r in same), default=None),
        "QPs where the structured solver fell back to DAQP": sum(
            r["structured"] == "fell back to DAQP" for r in recs),
    }
    for label, sel in groups:
        if sel:
            for who in ("daqp", "structured"):
                figures[f"{label}: mean ms per QP, {who}"] = float(np.mean([r[f"ms_{who}"]
                                                                           for r in sel]))
                figures[f"{label}: mean CPU ms per QP, {who}"] = float(
                    np.mean([r[f"cpu_ms_{who}"] for r in sel]))
    for k, v in figures.items():
        print(f"{k}: {v}")
    write_results("bench_qp_structured", command="python " + " ".join(
        ["benchmarks/bench_qp_structured.py", *sys.argv[1:]]), figures=figures,
        tables={"qps": recs},
        notes=f"{args.net}, PV x {args.pv_scale:g}, {args.steps} closed-loop steps; the same QPs "
              "solved by both, one after the other")
    return 0


if __name__ == "__main__":
    sys.exit(main())
