"""Feeder scale: ms per closed-loop step and peak memory against the size of the net.

Per SimBench net (PV tripled: ``sgen.p_mw`` and ``sn_mva`` x 3, so that limits bind), on
power-grid-model, :class:`feedbackopt.ProjectedGradient` (alpha 0.5, 16-facet capability
polygons, ``on_infeasible="relax"``) in the closed loop, sensitivity updated every step,
each path in its own process (its own peak memory, max RSS; the nets are converted
beforehand, in another process):

* **factorized** (``PowerFlowSensitivity(plant, factorized=True)``, the default at feeder
  scale): per step one power flow, one sparse LU of the power-flow Jacobian, the adjoint
  rows of the output rows in the QP's working set, forward products (one per
  constraint-generation round) and the QP on the working set. ms per step split into
  those, and the ratio to one power flow of the same engine (the floor); on nets up to 200
  buses the first direction is compared with the dense controller's (the QP over all rows);
* **dense** (``factorized=False``): the whole ``dy/du`` every step, the QP over the rows
  that screening keeps (what the controllers did before the factorized path).

The factorized path runs the issue's problem (``grid_problem(plant, v_min=0.95,
v_max=1.05, max_loading=1.0)``, 32 facets) from the start state until ``--tol``: the
headline is the **mean per step over the whole run** (first step included), with the
**median of steady steps** (all after the first) and the mean CPU time per step beside it;
each net twice, the working-set QP accelerated (the polygon dual of
:mod:`feedbackopt._qp.polygon_dual`, the structured QP of :mod:`feedbackopt._qp.structured`
and the active-set LDP, as the controller picks them) and DAQP on the working set as it
is, in separate processes. The dense path: medians over the steps
after the first. The results go to ``benchmarks/results/bench_grid_scale.json`` with the
load average before and after each run.

Usage::

    python benchmarks/bench_grid_scale.py [--nets CODE ...] [--steps 2000] [--tol 1e-6]
        [--qp both|structured|daqp] [--dense-steps 10] [--plot FILE] [--json FILE]
        [--timeout 3600] [--dense-max-buses N]

BLAS single-threaded (set before numpy is imported). Needs simbench.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import pickle  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from _results import write_results  # noqa: E402

NETS = ["1-LV-rural1--0-sw", "1-MV-rural--0-sw", "1-MV-urban--0-sw", "1-MVLV-rural-all-0-sw",
        "1-MVLV-urban-all-0-sw"]


def prepare(code: str, pv_scale: float, path: Path) -> None:
    """Build the SimBench net, scale its PV and pickle its GridNetwork."""
    from feedbackopt.grid.day import load_simbench
    from feedbackopt.grid.peer import as_grid_network

    net = load_simbench(code)
    net.sgen[["p_mw", "sn_mva"]] *= pv_scale
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        network = as_grid_network(net)
    network.name = code
    path.write_bytes(pickle.dumps(network))


def _median_ms(fn: Any, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def measure(path: Path, steps: int) -> dict[str, Any]:
    """Everything for one net (run in its own process, for its peak memory)."""
    import feedbackopt as fo
    from feedbackopt import grid

    network = pickle.loads(path.read_bytes())
    plant = grid.GridPlant(network)
    u0 = plant.initial_input()
    rng = np.random.default_rng(0)
    y0 = plant.apply(u0)
    out: dict[str, Any] = {"net": network.name, "buses": plant.n_buses, "inputs": plant.n_inputs,
                           "outputs": plant.n_outputs}
    out["ms_power_flow"] = _median_ms(
        lambda: plant.apply(u0 * rng.uniform(0.99, 1.0, u0.size)), 10)
    big = plant.n_outputs > 5000
    out["ms_dense_sensitivity"] = _median_ms(
        lambda: (plant.apply(u0 * rng.uniform(0.99, 1.0, u0.size)),
                 plant.output_jacobian(plant._u)), 1 if big else 3) - out["ms_power_flow"]
    plant.apply(u0)
    fl = plant.factorized_linearization(u0)
    out["ms_factorize"] = _median_ms(lambda: plant.factorized_linearization(u0), 5)
    k = min(100, plant.n_outputs)
    idx = rng.choice(plant.n_outputs, size=k, replace=False)
    out["ms_per_adjoint_row"] = _median_ms(lambda: fl.rows(idx), 3) / k
    w = rng.normal(size=plant.n_inputs)
    out["ms_forward_all_rows"] = _median_ms(lambda: fl.matvec(w), 5)
    v = y0[plant.voltage_slice]
    out["start_v_max"] = float(v.max())
    out["start_max_loading"] = float(np.max(y0[plant.n_buses:], initial=0.0))
    # the closed loop with the controllers' dense path, timed piece by piece
    timers: dict[str, float] = {"power_flow": 0.0, "sensitivity": 0.0, "step": 0.0}
    apply, jac = plant.apply, plant.output_jacobian

    def timed_apply(u: Any) -> Any:
        t = time.perf_counter()
        try:
            return apply(u)
        finally:
            timers["power_flow"] += time.perf_counter() - t

    def timed_jac(u: Any) -> Any:
        t = time.perf_counter()
        try:
            return jac(u)
        finally:
            timers["sensitivity"] += time.perf_counter() - t

    plant.apply = timed_apply  # type: ignore[method-assign]
    plant.output_jacobian = timed_jac  # type: ignore[method-assign]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = grid.grid_problem(plant, facets=16)
    ctrl = fo.ProjectedGradient(problem, 0.5,
                                sensitivity=grid.PowerFlowSensitivity(plant, factorized=False),
                                on_infeasible="relax")
    inner_step = ctrl.step

    def timed_step(u: Any, y: Any) -> Any:
        t = time.perf_counter()
        try:
            return inner_step(u, y)
        finally:
            timers["step"] += time.perf_counter() - t

    ctrl.step = timed_step  # type: ignore[method-assign]
    u_start = problem.input_set.project(u0)
    marks: list[tuple[float, float, float, float]] = []

    def mark(*_: Any) -> bool:
        marks.append((time.perf_counter(), timers["power_flow"], timers["sensitivity"],
                      timers["step"]))
        return False

    mark()
    res = fo.simulate(plant, ctrl, u_start, steps, tol=1e-9, callback=mark)
    if len(marks) == res.n_steps:  # no callback after the step that converged
        mark()
    # per step: medians over the steps after the first (whose set-up is counted apart)
    d = np.diff(np.array(marks), axis=0)
    later = d[1:] if len(d) > 1 else d
    med = np.median(later, axis=0)
    out["steps"] = res.n_steps
    out["status"] = res.status
    out["ms_first_step"] = 1e3 * float(d[0, 0]) if len(d) else float("nan")
    out["ms_step"] = 1e3 * float(med[0])
    out["ms_step_power_flow"] = 1e3 * float(med[1])
    out["ms_step_sensitivity"] = 1e3 * float(med[2])
    out["ms_step_qp"] = 1e3 * float(med[3] - med[2])
    out["ms_step_rest"] = (out["ms_step"] - out["ms_step_power_flow"]
                           - out["ms_step_sensitivity"] - out["ms_step_qp"])
    out["step_over_power_flow"] = out["ms_step"] / out["ms_power_flow"]
    kept = getattr(res, "n_kept_rows", None)
    out["kept_rows_last"] = int(np.asarray(kept)[-1]) if kept is not None and len(kept) else None
    out["final_violation"] = float(res.violation[-1])
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def measure_factorized(path: Path, steps: int, tol: float = 1e-6, facets: int = 32,
                       structured: bool = True, defaults: bool = False) -> dict[str, Any]:
    """The closed loop on the factorized path from the start state, in its own process.

    The issue's problem (``grid_problem(plant, v_min=0.95, v_max=1.05, max_loading=1.0,
    facets=facets)``), run from the start state until ``tol`` or ``steps``. The headline is
    the mean per step over the whole run (first step included); the median of the steady
    steps (all after the first) is given beside it, and so is the mean CPU time per step
    (``time.process_time``: what a loaded machine inflates least). ``structured``: the
    accelerated working-set QP (the polygon dual, the structured QP and the LDP, as the
    controller picks them), or DAQP on the working set as it is.
    ``defaults``: ``ProjectedGradient(problem)`` as a user writes it (the step-size
    safeguard, the plant's own factorized sensitivity, an infeasible step an error)
    instead of alpha 0.5 with ``on_infeasible="relax"``.

    ``ProjectedGradient`` with ``PowerFlowSensitivity(plant, factorized=True)``: per step
    one power flow, one sparse LU (the sensitivity), the adjoint rows of the working set,
    forward products (one per generation round) and the QP on the working set. Timed
    piece by piece; on nets up to 200 buses the first direction is compared with the
    dense controller's (the QP over all rows).
    """
    import feedbackopt as fo
    from feedbackopt import grid
    from feedbackopt.controllers.steps import working_set

    working_set.STRUCTURED = structured
    working_set.LDP = structured  # DAQP on the working set as it is, or the accelerated QP
    working_set.POLYGON_DUAL = structured
    load_before = os.getloadavg()[0]
    network = pickle.loads(path.read_bytes())
    plant = grid.GridPlant(network)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = time.perf_counter()
        problem = grid.grid_problem(plant, v_min=0.95, v_max=1.05, max_loading=1.0,
                                    facets=facets)
        ms_problem = 1e3 * (time.perf_counter() - t)
    timers = {"power_flow": 0.0, "factorize": 0.0, "rows": 0.0, "products": 0.0, "step": 0.0}
    n_rows_asked = [0]

    def timed(key: str, fn: Any) -> Any:
        def run(*a: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*a)
            finally:
                timers[key] += time.perf_counter() - t0
        return run

    class TimedOperator:
        """The factorized linearization with its rows and products timed."""

        def __init__(self, fl: Any) -> None:
            self.shape = fl.shape
            self._rows = timed("rows", fl.rows)
            self.matvec = timed("products", fl.matvec)
            self.rmatvec = timed("products", fl.rmatvec)

        def rows(self, index: Any) -> Any:
            n_rows_asked[0] += len(index)
            return self._rows(index)

    sens = grid.PowerFlowSensitivity(plant, factorized=True)
    factorize = timed("factorize", sens)
    plant_apply = plant.apply
    plant.apply = timed("power_flow", plant_apply)  # type: ignore[method-assign]
    if defaults:  # (the plant's own sensitivity is this factorized one, timed here)
        ctrl = fo.ProjectedGradient(problem, sensitivity=lambda u: TimedOperator(factorize(u)))
    else:
        ctrl = fo.ProjectedGradient(problem, 0.5,
                                    sensitivity=lambda u: TimedOperator(factorize(u)),
                                    on_infeasible="relax")
    ctrl.step = timed("step", ctrl.step)  # type: ignore[method-assign]
    u_start = problem.input_set.project(plant.initial_input())
    marks: list[tuple[float, ...]] = []

    def mark(*_: Any) -> bool:
        marks.append((time.perf_counter(), time.process_time(),
                      *(timers[k] for k in ("power_flow", "factorize", "rows", "products",
                                            "step"))))
        return False

    mark()
    res = fo.simulate(plant, ctrl, u_start, steps, tol=tol, callback=mark)
    if len(marks) == res.n_steps:
        mark()
    d = 1e3 * np.diff(np.array(marks), axis=0)
    mean = d.mean(axis=0)
    steady = np.median(d[1:] if len(d) > 1 else d, axis=0)
    out: dict[str, Any] = {
        "buses": plant.n_buses, "inputs": plant.n_inputs, "outputs": plant.n_outputs,
        "input_rows": problem.input_set.n_rows, "ms_problem": ms_problem,
        "structured": structured, "defaults": defaults, "steps": res.n_steps,
        "status": res.status,
        "ms_step_mean": float(mean[0]), "ms_step_median_steady": float(steady[0]),
        "cpu_ms_step_mean": float(mean[1]), "cpu_ms_step_median_steady": float(steady[1]),
        "ms_first_step": float(d[0, 0]) if len(d) else float("nan"),
        "ms_first_10_steps": [round(float(v), 1) for v in d[:10, 0]],
        "ms_power_flow": float(mean[2]), "ms_factorize": float(mean[3]),
        "ms_rows": float(mean[4]), "ms_products": float(mean[5]),
        "ms_qp_rest": float(mean[6] - mean[3] - mean[4] - mean[5]),
        "kept_rows_first": int(res.n_kept_rows[0]), "kept_rows_last": int(res.n_kept_rows[-1]),
        "rows_per_step": n_rows_asked[0] / max(res.n_steps, 1),
        "final_violation": float(res.violation[-1]),
        "start_violation": float(res.violation[0]),
        "final_cost": float(res.cost[-1]),
    }
    out["ms_step"] = out["ms_step_mean"]  # the headline (the mean over the whole run)
    # one power flow alone (the floor), the same engine, median of 10
    u_last = res.u[-1]
    rng = np.random.default_rng(0)
    pf = []
    for _ in range(10):
        t0 = time.perf_counter()
        plant_apply(u_last * rng.uniform(0.999, 1.0, u_last.size))
        pf.append(time.perf_counter() - t0)
    out["ms_power_flow_alone"] = 1e3 * float(np.median(pf))
    out["step_over_power_flow"] = out["ms_step"] / out["ms_power_flow_alone"]
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    out["peak_mb"] = out["peak_rss_mb"]
    out["load"] = {"before": round(load_before, 2), "after": round(os.getloadavg()[0], 2)}
    if plant.n_buses <= 200:  # the first direction against the dense controller's
        dense = fo.ProjectedGradient(problem, 0.5,
                                     sensitivity=grid.PowerFlowSensitivity(plant, factorized=False),
                                     screening=False, on_infeasible="relax")
        fact = fo.ProjectedGradient(problem, 0.5,
                                    sensitivity=grid.PowerFlowSensitivity(plant, factorized=True),
                                    on_infeasible="relax")
        y = plant_apply(u_start)
        wd, wf = dense.step(u_start, y).direction, fact.step(u_start, y).direction
        out["first_direction_rel_diff"] = float(np.abs(wf - wd).max()
                                                / max(np.abs(wd).max(), 1e-300))
    return out


def _plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dense = [r["dense"] for r in rows if "ms_step" in r.get("dense", {})]
    fact = [r["factorized"] for r in rows if "ms_step" in r.get("factorized", {})]
    fig, ax = plt.subplots(figsize=(6.5, 4.2), layout="constrained")
    if dense:
        ax.loglog([r["buses"] for r in dense], [r["ms_step"] for r in dense], "o-",
                  label="step, dense dy/du (factorized=False)")
    if fact:
        ax.loglog([r["buses"] for r in fact], [r["ms_step"] for r in fact], "^-",
                  label="step, factorized: LU + working-set rows + QP")
        ax.loglog([r["buses"] for r in fact], [r["ms_power_flow_alone"] for r in fact], "s--",
                  label="one power flow (the floor)")
    ax.axhline(100.0, color="grey", lw=0.8, ls="--")
    ax.text(min(r["buses"] for r in fact or dense), 110.0, "100 ms target", color="grey",
            fontsize="small")
    for r in rows:
        f = r.get("factorized", {})
        if "ms_step" in f:
            ax.annotate(r["net"], (f["buses"], f["ms_step"]), fontsize=6,
                        textcoords="offset points", xytext=(4, -8))
    ax.set_xlabel("buses")
    ax.set_ylabel("ms per closed-loop step (mean over the run)")
    ax.set_title("ProjectedGradient on SimBench nets (PV x 3), power-grid-model")
    ax.legend(fontsize="small")
    fig.savefig(path, dpi=130)


def _run(args: list[str], timeout: float) -> dict[str, Any]:
    env = dict(os.environ, MPLBACKEND="Agg")
    try:
        run = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True,
                             env=env, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"no result within {timeout:g} s"}
    if run.returncode != 0:
        lines = run.stderr.strip().splitlines()
        return {"error": lines[-1] if lines else "failed"}
    return json.loads(run.stdout.strip().splitlines()[-1])


def _fact_line(net: str, f: dict[str, Any], label: str) -> str:
    if "error" in f or not f:
        return f"| {net} | {label} | | | | | | | | | {f.get('error', 'not run')[:120]} |"
    return (f"| {net} | {label} | {f['inputs']} | {f['outputs']} | **{f['ms_step_mean']:.1f}** | "
            f"{f['ms_step_median_steady']:.1f} | {f['cpu_ms_step_mean']:.1f} | "
            f"{f['ms_power_flow']:.1f} / {f['ms_factorize']:.1f} / {f['ms_rows']:.1f} / "
            f"{f['ms_products']:.1f} / {f['ms_qp_rest']:.1f} | {f['ms_first_step']:.0f} | "
            f"{f['peak_rss_mb']:.0f} | {f['status']} after {f['steps']}, violation "
            f"{f['start_violation']:.2g} -> {f['final_violation']:.1e} |")


def _tables(rows: list[dict[str, Any]], args: argparse.Namespace) -> None:
    print(f"SimBench nets, PV x {args.pv_scale:g}, power-grid-model, BLAS threads 1, "
          f"grid_problem(v 0.95-1.05, loading 1.0, {args.facets}-facet capability polygons), "
          f"ProjectedGradient({'its defaults' if args.defaults else 'alpha 0.5'}) from the "
          f"start state until tol {args.tol:g} (at most "
          f"{args.steps} steps), sensitivity updated every step\n")
    print("**Factorized** (`PowerFlowSensitivity(plant, factorized=True)`): the mean per step "
          "over the whole run (first step included) is the headline; beside it the median of "
          "steady steps (all after the first) and the mean CPU time per step; the parts are "
          "means per step. QP: the accelerated QP (the polygon dual, the structured QP, the LDP) "
          "or DAQP on the working set as it is, each in its own process:\n")
    print("| net | QP | inputs | output rows | mean ms / step | median of steady steps (ms) | "
          "mean CPU ms / step | power flow / LU / rows / products / QP + rest (ms) | first "
          "step (ms) | peak memory (MB) | status |")
    print("|---|---|---:|---:|---:|---:|---:|---|---:|---:|---|")
    for r in rows:
        print(_fact_line(r["net"], r.get("factorized", {}), "structured"))
        if "factorized_daqp" in r:
            print(_fact_line(r["net"], r["factorized_daqp"], "DAQP"))
    print(f"\n**Dense** (`factorized=False`: the whole dy/du every step, the QP over the rows "
          f"that screening keeps; {args.dense_steps} steps, 16-facet polygons; median over the "
          "steps after the first):\n")
    print("| net | step (ms) | power flow / sensitivity / QP / rest (ms) | step / power flow "
          "| kept rows (last) | peak memory (MB) | status |")
    print("|---|---:|---|---:|---:|---:|---|")
    for r in rows:
        d = r.get("dense", {})
        if "error" in d or not d:
            print(f"| {r['net']} | | | | | | {d.get('error', 'not run')[:120]} |")
            continue
        print(f"| {r['net']} | {d['ms_step']:.1f} | {d['ms_step_power_flow']:.1f} / "
              f"{d['ms_step_sensitivity']:.1f} / {d['ms_step_qp']:.1f} / "
              f"{d['ms_step_rest']:.1f} | {d['step_over_power_flow']:.1f} | "
              f"{d['kept_rows_last']} | {d['peak_rss_mb']:.0f} | {d['status']} after "
              f"{d['steps']} |")


def _figures(rows: list[dict[str, Any]]) -> dict[str, Any]:
    figures: dict[str, Any] = {}
    for r in rows:
        for key, label in (("factorized", "accelerated QP"), ("factorized_daqp", "DAQP QP")):
            f = r.get(key, {})
            if "ms_step_mean" not in f:
                continue
            figures[f"{r['net']}: mean ms/step ({label})"] = f["ms_step_mean"]
            figures[f"{r['net']}: median of steady steps, ms ({label})"] = f["ms_step_median_steady"]
            figures[f"{r['net']}: peak MB ({label})"] = f["peak_rss_mb"]
    return figures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nets", nargs="+", default=NETS, metavar="GRID_CODE")
    parser.add_argument("--pv-scale", type=float, default=3.0)
    parser.add_argument("--steps", type=int, default=2000,
                        help="most closed-loop steps per net (the run stops at --tol)")
    parser.add_argument("--tol", type=float, default=1e-6, help="simulate's tol")
    parser.add_argument("--facets", type=int, default=32, help="capability polygon facets")
    parser.add_argument("--qp", choices=("both", "structured", "daqp"), default="both",
                        help="the working-set QP: accelerated ('structured': the polygon dual, the "
                             "structured QP and the LDP), DAQP as it is, or both side by side")
    parser.add_argument("--defaults", action="store_true",
                        help="ProjectedGradient(problem) with its defaults (step-size safeguard, "
                             "infeasible steps raise) instead of alpha 0.5 and relax")
    parser.add_argument("--dense-steps", type=int, default=10, help="steps of the dense path")
    parser.add_argument("--timeout", type=float, default=3600.0, help="seconds per net and path")
    parser.add_argument("--dense-max-buses", type=int, default=10**9,
                        help="run the dense path only on nets up to this many buses")
    parser.add_argument("--plot", type=Path, default=None)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--results-name", default="bench_grid_scale",
                        help="benchmarks/results/NAME.json")
    parser.add_argument("--_prepare", nargs=2, help=argparse.SUPPRESS)
    parser.add_argument("--_measure", help=argparse.SUPPRESS)
    parser.add_argument("--_factorized", help=argparse.SUPPRESS)
    parser.add_argument("--_structured", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args._prepare:
        prepare(args._prepare[0], args.pv_scale, Path(args._prepare[1]))
        return 0
    if args._measure:
        print(json.dumps(measure(Path(args._measure), args.dense_steps)))
        return 0
    if args._factorized:
        print(json.dumps(measure_factorized(Path(args._factorized), args.steps, args.tol,
                                            args.facets, bool(args._structured),
                                            args.defaults)))
        return 0
    rows: list[dict[str, Any]] = []
    opts = ["--steps", str(args.steps), "--tol", str(args.tol), "--facets", str(args.facets),
            *(["--defaults"] if args.defaults else [])]
    with tempfile.TemporaryDirectory() as tmp:
        for code in args.nets:
            path = Path(tmp) / f"{code}.pkl"
            row: dict[str, Any] = {"net": code}
            rows.append(row)
            env = dict(os.environ, MPLBACKEND="Agg")
            done = subprocess.run([sys.executable, __file__, "--pv-scale", str(args.pv_scale),
                                   "--_prepare", code, str(path)], capture_output=True,
                                  text=True, env=env)
            if done.returncode != 0:
                row["factorized"] = {"error": done.stderr.strip().splitlines()[-1]}
                continue
            if args.qp in ("both", "structured"):
                row["factorized"] = _run([*opts, "--_factorized", str(path)], args.timeout)
            if args.qp in ("both", "daqp"):
                row["factorized_daqp"] = _run([*opts, "--_structured", "0", "--_factorized",
                                               str(path)], args.timeout)
            buses = (row.get("factorized") or row.get("factorized_daqp") or {}).get("buses", 0)
            if buses <= args.dense_max_buses:
                row["dense"] = _run(["--dense-steps", str(args.dense_steps), "--_measure",
                                     str(path)], args.timeout)
            else:
                row["dense"] = {"error": f"not run (--dense-max-buses {args.dense_max_buses})"}
            print(json.dumps(row), file=sys.stderr)
    _tables(rows, args)
    if args.plot:
        _plot(rows, args.plot)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    write_results(args.results_name, command="python " + " ".join(
                      ["benchmarks/bench_grid_scale.py", *sys.argv[1:]]),
                  figures=_figures(rows),
                  tables={"factorized": [{"net": r["net"], **r.get("factorized", {})} for r in rows],
                          "factorized_daqp": [{"net": r["net"], **r.get("factorized_daqp", {})}
                                              for r in rows],
                          "dense": [{"net": r["net"], **r.get("dense", {})} for r in rows]},
                  notes=f"PV x {args.pv_scale:g}, power-grid-model, BLAS threads 1, "
                        f"ProjectedGradient("
                        f"{'problem) with its defaults' if args.defaults else 'alpha 0.5, relax)'}"
                        ", from the "
                        f"start state until tol {args.tol:g} (at most {args.steps} steps); ms "
                        "per step: the mean over the whole run (ms_step_mean, the headline), "
                        "the median of steady steps beside it (ms_step_median_steady)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
