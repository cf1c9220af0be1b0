"""The verdicts of docs/beyond.md, computed from the issue-20 benchmark files (issue 20, item 5).

Run: ``python benchmarks/beyond_verdicts.py`` after ``bench_zeroth_order.py``,
``bench_robustness.py``, ``bench_fast_sampling.py`` and ``bench_tracking.py``; writes
``benchmarks/results/beyond_verdicts.json`` (table ``verdicts``: claim, measured, verdict).
A benchmark whose file is missing gives the row "not measured".
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import RESULTS_DIR, read_results, write_results  # noqa: E402


def _load(name: str) -> dict[str, Any] | None:
    return read_results(name) if (RESULTS_DIR / f"{name}.json").exists() else None


def zeroth_order() -> list[dict[str, str]]:
    data = _load("bench_zeroth_order")
    claim = "A model-free (zeroth-order) controller reaches the optimum the model-based one does"
    if data is None:
        return [{"claim": claim, "measured": "not measured", "verdict": "-"}]
    out = []
    rows = data["tables"]["model_free"]
    for case in sorted({r["case"] for r in rows}):
        mine = [r for r in rows if r["case"] == case]
        base = next(r for r in mine if r["method"].startswith("projected-gradient"))
        best = next(r for r in mine if "two-point, m = p" in r["method"])
        if best["evals_to_1e-3_gap_worst"] is not None:
            ratio = best["evals_to_1e-3_gap_worst"] / max(base["evals_to_1e-3_gap_worst"], 1)
            measured = (f"{case}: two-point over full frames reaches a 1e-3 gap after "
                        f"{best['evals_to_1e-3_gap_worst']} plant evaluations against "
                        f"{base['evals_to_1e-3_gap_worst']} ({ratio:.0f}x); largest transient "
                        f"violation {best['max_transient_violation']:.3g} against "
                        f"{base['max_transient_violation']:.3g}")
            verdict = "holds, at a cost in plant evaluations and in transient violation"
        else:
            measured = f"{case}: the two-point scheme did not reach a 1e-3 gap in its budget"
            verdict = "does not hold in the budget"
        out.append({"claim": claim, "measured": measured, "verdict": verdict})
    noisy = [r for r in rows if "m = 1" in r["method"] or "residual" in r["method"]]
    failed = [r for r in noisy if r["evals_to_1e-3_gap_worst"] is None]
    out.append({"claim": "One random direction per step (two-point m = 1, or residual feedback) "
                         "converges to a 1e-3 gap",
                "measured": f"{len(failed)} of {len(noisy)} such configurations do not reach it "
                            "for every seed in their budget",
                "verdict": "does not hold at a constrained optimum with a constant step: the "
                           "estimate's variance does not vanish there" if failed else "holds"})
    return out


def robustness() -> list[dict[str, str]]:
    data = _load("bench_robustness")
    if data is None:
        return [{"claim": "Feedback makes the controller robust to model errors",
                 "measured": "not measured", "verdict": "-"}]
    runs = data["tables"]["runs"]
    conv = [r for r in runs if r["converged"]]
    feas = [r for r in conv if r["final_violation"] <= 1e-6]
    far = [r for r in conv if r["model_error"] >= 0.3]
    off = [r for r in far if r["kkt_residual_true"] > 1e-6]
    out = [{"claim": "Feedback makes the controller robust to model errors: feasibility",
            "measured": f"{len(feas)} of {len(conv)} converged runs (of {len(runs)}) end "
                        "feasible to 1e-6 with a wrong sensitivity",
            "verdict": "holds" if len(feas) == len(conv) else "holds in most runs"},
           {"claim": "Feedback makes the controller robust to model errors: optimality",
            "measured": f"{len(off)} of {len(far)} converged runs with a model error >= 0.3 end "
                        "off the KKT point (true-sensitivity KKT residual > 1e-6)",
            "verdict": "does not hold: the fixed point moves with the model error"
            if off else "holds on this grid"}]
    meas = {(r["case"], r["scheme"], r["family"]): r for r in data["tables"]["safe_measured"]}
    for pred in data["tables"]["safe_predicted"]:
        key = (pred["case"], pred["scheme"], pred["family"])
        if key[2] != "scaled" or key not in meas:
            continue
        m = meas[key]
        out.append({"claim": f"{key[0]}, {key[1]}, scaled model: the local prediction "
                             "gives the safe range",
                    "measured": f"measured safe for factors {m['low']:g} .. {m['high']:g}; "
                                f"predicted {pred['low']:g} .. {pred['high']:g}",
                    "verdict": "agrees" if (m["low"], m["high"]) == (pred["low"], pred["high"])
                    else "differs (see the runs)"})
    return out


def fast_sampling() -> list[dict[str, str]]:
    data = _load("bench_fast_sampling")
    claim = ("Eq. (7) sampled after every plant step fails on a dynamic plant whatever alpha; "
             "the damped step stays stable")
    if data is None:
        return [{"claim": claim, "measured": "not measured", "verdict": "-"}]
    bounds = data["tables"]["boundary"]

    def first_stable(kappa: float) -> Any:
        ok = [b["steps_per_sample"] for b in bounds
              if b["damping"] == kappa and b["largest_stable_alpha"] is not None]
        return min(ok) if ok else None

    undamped, damped = first_stable(1.0), first_stable(min(b["damping"] for b in bounds))
    kappa = min(b["damping"] for b in bounds)
    return [{"claim": claim,
             "measured": f"eq. (7): some alpha of the grid stable from {undamped} plant steps "
                         f"per sample on; damped (kappa = {kappa:g}): from {damped}",
             "verdict": "holds on this plant" if (undamped or 99) > (damped or 99) else
             "does not hold on this plant"}]


def tracking() -> list[dict[str, str]]:
    data = _load("bench_tracking")
    if data is None:
        return [{"claim": "More controller steps per interval track a moving optimum better",
                 "measured": "not measured", "verdict": "-"}]
    rows = data["tables"]["tracking"]
    out = []
    for strategy in sorted({r["strategy"] for r in rows}):
        mine = sorted((r for r in rows if r["strategy"] == strategy),
                      key=lambda r: r["steps_per_interval"])
        lo, hi = mine[0], mine[-1]
        out.append({"claim": f"{strategy}: more steps per interval track the drifting optimum "
                             "better",
                    "measured": f"regret per interval {lo['regret_per_interval']:.3g} at "
                                f"{lo['steps_per_interval']} step(s), "
                                f"{hi['regret_per_interval']:.3g} at "
                                f"{hi['steps_per_interval']}",
                    "verdict": "holds" if hi["regret_per_interval"] < lo["regret_per_interval"]
                    else "does not hold"})
    return out


def day_tracking() -> list[dict[str, str]]:
    data = _load("bench_day_tracking")
    claim = "On the day of operation, more steps per interval track the per-interval AC OPF better"
    if data is None:
        return [{"claim": claim, "measured": "not measured", "verdict": "-"}]
    rows = data["tables"]["day_tracking"]
    out = []
    for strategy in sorted({r["strategy"] for r in rows}):
        mine = sorted((r for r in rows if r["strategy"] == strategy),
                      key=lambda r: r["steps_per_interval"])
        lo, hi = mine[0], mine[-1]
        out.append({"claim": f"{strategy}: {claim[0].lower()}{claim[1:]}",
                    "measured": f"mean relative tracking error "
                                f"{lo['mean_relative_tracking_error']:.3g} at "
                                f"{lo['steps_per_interval']} step(s), "
                                f"{hi['mean_relative_tracking_error']:.3g} at "
                                f"{hi['steps_per_interval']}; largest violation "
                                f"{lo['max_violation']:.3g} and {hi['max_violation']:.3g}",
                    "verdict": "holds" if hi["mean_relative_tracking_error"]
                    < lo["mean_relative_tracking_error"] else "does not hold"})
    return out


def main() -> None:
    rows = zeroth_order() + robustness() + fast_sampling() + tracking() + day_tracking()
    print(write_results("beyond_verdicts", tables={"verdicts": rows}))


if __name__ == "__main__":
    main()
