"""The closed loop against pandapower's AC OPF (``pandapower.runopp``) of the same problem.

Issue 17 item 7: on a SimBench MV net with limits binding (1-MV-rural--0-sw, PV x3), the
steady state of ``ProjectedGradient(problem)`` with its defaults against pandapower's own
interior-point AC OPF of the same problem (same input box, voltage band, current limits at
both line ends, linear curtailment cost, ext_grid's power free and its voltage fixed; the
problem is set up in ``tests/opf_reference_case.py``). The objective is runopp's,
``-sum p`` (MW); the curtailment is that plus the available power (the stricter relative
figure). Also measured, to show what each piece of "the same problem" is worth:

* the loop with the safeguard's scale capped at 1 as before (``--variants``): the crawl
  along a face of a linear cost;
* the loop on power-grid-model, whose model differs from pandapower's;
* runopp with ``ext_grid.controllable = True``, which frees the slack voltage::

    python benchmarks/bench_opf_reference.py [--variants]

writes ``benchmarks/results/bench_opf_reference.json`` (rendered into docs/opf_reference.md).
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _results import write_results  # noqa: E402
from feedbackopt.controllers.step_size import AdaptiveStepSize  # noqa: E402
from opf_reference_case import (  # noqa: E402
    CODE,
    PV,
    active_rows,
    independent_power_flow,
    limit_violation,
    reference_net,
    run_loop,
    solve_runopp,
)


class _CappedScale(AdaptiveStepSize):
    """The safeguard as it was before the flat-cost rule: its scale never grows past 1."""

    def start(self, **kwargs: Any) -> float:
        alpha0 = super().start(**kwargs)
        self._scale_limit = 1.0
        return alpha0


def _loop_row(label: str, net: Any, opf: Any, *, engine: str, step_size: Any,
              n_steps: int) -> dict[str, Any]:
    t0 = time.perf_counter()
    _plant, _problem, res = run_loop(net, n_steps, engine=engine, step_size=step_size)
    ms = (time.perf_counter() - t0) / max(res.n_steps, 1) * 1e3
    check = independent_power_flow(net, res.u_final)  # pandapower's runpp at the set-points
    return {"variant": label, "engine": engine, "status": res.status, "steps": int(res.n_steps),
            "objective": check.objective, "curtailment_mw": check.curtailment,
            "objective_gap": (check.objective - opf.objective) / abs(opf.objective),
            "curtailment_gap": (check.curtailment - opf.curtailment) / abs(opf.curtailment),
            "final_violation": float(res.violation[-1]),
            "runpp_violation": limit_violation(check),
            "largest_alpha": float(max(res.step_sizes)) if res.n_steps else None,
            "active_rows": len(active_rows(check, 1e-5)), "ms_per_step": ms,
            "_result": res, "_check": check}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", action="store_true",
                        help="also the capped scale and power-grid-model (3000 steps each)")
    args = parser.parse_args(argv)
    net = reference_net()
    t0 = time.perf_counter()
    opf = solve_runopp(net)
    opf_s = time.perf_counter() - t0
    opf_rows = active_rows(opf, 1e-5)
    rows = [_loop_row("defaults", net, opf, engine="pandapower", step_size="auto", n_steps=3000)]
    if args.variants:
        rows.append(_loop_row("scale capped at 1 (before)", net, opf, engine="pandapower",
                              step_size=_CappedScale(), n_steps=3000))
        rows.append(_loop_row("defaults", net, opf, engine="power-grid-model", step_size="auto",
                              n_steps=3000))
    free = copy.deepcopy(net)
    free.ext_grid["controllable"] = True
    opf_free = solve_runopp(free)
    main_row = rows[0]
    loop_rows = active_rows(main_row["_check"], 1e-5)
    # runopp started at the loop's steady state: the AC OPF is not convex, its interior point
    # ends where its start leads it
    opf_warm = solve_runopp(net, start=main_row["_result"].u_final)
    comparison = [
        {"solution": "pandapower.runopp (interior point)", "objective": opf.objective,
         "curtailment_mw": opf.curtailment, "active_rows": len(opf_rows),
         "max_vm_pu": float(opf.vm.max()), "max_line_loading": float(opf.line_loading.max()),
         "max_trafo_loading": float(opf.trafo_loading.max())},
        {"solution": "closed loop, defaults (runpp at its set-points)",
         "objective": main_row["objective"], "curtailment_mw": main_row["curtailment_mw"],
         "active_rows": main_row["active_rows"],
         "max_vm_pu": float(main_row["_check"].vm.max()),
         "max_line_loading": float(main_row["_check"].line_loading.max()),
         "max_trafo_loading": float(main_row["_check"].trafo_loading.max())},
        {"solution": "runopp started at the loop's set-points", "objective": opf_warm.objective,
         "curtailment_mw": opf_warm.curtailment, "active_rows": len(active_rows(opf_warm, 1e-5)),
         "max_vm_pu": float(opf_warm.vm.max()),
         "max_line_loading": float(opf_warm.line_loading.max()),
         "max_trafo_loading": float(opf_warm.trafo_loading.max())},
        {"solution": "runopp with the slack voltage free (ext_grid.controllable)",
         "objective": opf_free.objective, "curtailment_mw": opf_free.curtailment,
         "active_rows": len(active_rows(opf_free, 1e-5)),
         "max_vm_pu": float(opf_free.vm.max()),
         "max_line_loading": float(opf_free.line_loading.max()),
         "max_trafo_loading": float(opf_free.trafo_loading.max())},
    ]
    figures = {
        "objective_runopp": opf.objective, "objective_loop": main_row["objective"],
        "objective_gap": main_row["objective_gap"],
        "curtailment_runopp_mw": opf.curtailment, "curtailment_loop_mw": main_row["curtailment_mw"],
        "curtailment_gap": main_row["curtailment_gap"], "steps": main_row["steps"],
        "converged": int(main_row["status"] == "converged"),
        "active_rows_runopp": len(opf_rows), "active_rows_loop": len(loop_rows),
        "active_rows_shared": len(set(opf_rows) & set(loop_rows)),
        "slack_voltage_free_curtailment_gap": (opf_free.curtailment - opf.curtailment)
        / opf.curtailment,
        "warm_runopp_curtailment_gap": (opf_warm.curtailment - opf.curtailment) / opf.curtailment,
        "runopp_s": opf_s, "loop_ms_per_step": main_row["ms_per_step"],
    }
    runs = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
    command = "python benchmarks/bench_opf_reference.py" + (" --variants" if args.variants else "")
    write_results("bench_opf_reference", figures=figures,
                  tables={"comparison": comparison, "runs": runs}, command=command,
                  notes=f"{CODE}, PV x{PV:g}; gaps relative to runopp; the loop's outputs "
                        "from an independent pandapower.runpp at its final set-points")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
