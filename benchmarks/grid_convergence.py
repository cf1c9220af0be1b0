"""The convergence table: the standard networks, with PV scaled, on both engines (issue 17).

Run: ``python benchmarks/grid_convergence.py [--quick] [--engine pandapower|power-grid-model]
[--step-size 0.5] [--tol 1e-6] [--max-steps 1500] [--timeout 300] [--workers 2]
[--render]``.

Rows: every SimBench LV, MV and MVLV code (with switches) in scenarios 0, 1 and 2, and
every distribution net of ``pandapower.networks`` that the coverage walk has
(``tests/grid_nets.py``), each with its PV (``sgen.p_mw`` and ``sn_mva``) times 1, 2 and 3,
``sgen.scaling`` folded into ``p_mw`` first. ``--quick``: the 30 runs of issue 17 (the
SimBench LV and MV codes, scenarios 0-2, PV x 3).

Each row builds ``GridPlant(net, engine=...)`` with the engine's defaults (each line limited
at both ends; ``--no-line-ends`` limits max(from, to) instead), the problem
``grid_problem(plant, v_min=0.95, v_max=1.05, max_loading=1.0)`` and the controller
``ProjectedGradient(problem)`` with its defaults (``--step-size`` passes a constant step
instead), and runs :func:`feedbackopt.simulate` from ``plant.initial_input()`` for at most
``--max-steps`` steps (``--tol`` passed only when given). Columns: status, steps, final
output violation, the cost gap ``(cost - ref) / |ref|`` to the AC OPF of
:func:`feedbackopt.grid.opf.reference_optimum` (SLSQP from the initial set-points on the same
engine, computed once per row and engine and kept in the table ``reference``; nets with more
than ``--reference-max-inputs`` inputs have none), and the mean wall time per step over the
whole run (the first step, with its set-ups, included).

Every row runs in a child process (``--workers`` at a time, at most 2 on this machine);
a run still going after ``--timeout`` seconds stops there (status ``timeout``, its steps and
violation so far kept), a child still alive after twice that plus 2 minutes (the build and
the reference included) is killed. Results go to
``benchmarks/results/grid_convergence.json`` after every row, in the table ``defaults``
(no ``--step-size``) or ``step_size_<value>``; a rerun skips the rows a table already has
(``--redo`` runs them again), with the counts per status in ``counts_<table>``.
``--render`` runs ``benchmarks/render.py`` (docs/convergence.md shows the tables).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[0] / "tests"))
sys.path.insert(0, str(HERE))

NAME = "grid_convergence"
ENGINES = ("pandapower", "power-grid-model")
PV_FACTORS = (1, 2, 3)
SCENARIOS = (0, 1, 2)
#: the problem of every row
LIMITS = {"v_min": 0.95, "v_max": 1.05, "max_loading": 1.0}
#: a reference whose own violation exceeds this is not a feasible optimum (gap left out)
REFERENCE_FEASIBLE = 1e-6


@dataclass(frozen=True)
class RowSpec:
    """One network of the table: the net's name, its SimBench scenario and the PV factor."""

    net: str
    scenario: int | None
    pv: int

    @property
    def key(self) -> str:
        scen = "-" if self.scenario is None else str(self.scenario)
        return f"{self.net}|{scen}|x{self.pv}"


def simbench_code(code0: str, scenario: int) -> str:
    """The SimBench code of ``code0`` (a scenario-0 code) in ``scenario``."""
    parts = code0.split("-")
    parts[-2] = str(scenario)
    return "-".join(parts)


def row_specs(*, quick: bool = False) -> list[RowSpec]:
    """The rows of the table: issue 17's 30 runs first (the SimBench LV and MV codes,
    scenarios 0-2, PV x 3), then the other small nets, the large ones (the MVLV ``all``
    nets, lv_schutterwald) last."""
    from grid_nets import INFO, net_names, simbench_codes

    first: list[RowSpec] = []
    rows: list[RowSpec] = []
    large: list[RowSpec] = []
    for code in simbench_codes():
        family = code.split("-")[1]
        for scenario in SCENARIOS:
            for pv in PV_FACTORS:
                spec = RowSpec(simbench_code(code, scenario), scenario, pv)
                if family in ("LV", "MV") and pv == 3:
                    first.append(spec)
                else:
                    (large if INFO[code].large else rows).append(spec)
    for name in net_names():
        if INFO[name].family == "pandapower":
            for pv in PV_FACTORS:
                (large if INFO[name].large else rows).append(RowSpec(name, None, pv))
    return first if quick else first + rows + large


def scale_pv(net: Any, factor: float) -> Any:
    """``sgen.p_mw`` and ``sn_mva`` times ``factor``, with ``scaling`` folded in (set to 1)."""
    sgen = net.sgen
    if len(sgen):
        sgen["p_mw"] = sgen["p_mw"] * sgen["scaling"] * factor
        sgen["q_mvar"] = sgen["q_mvar"] * sgen["scaling"]
        sgen["sn_mva"] = sgen["sn_mva"] * factor
        sgen["scaling"] = 1.0
    return net


def build(spec: RowSpec) -> Any:
    """The pandapower net of a row, PV scaled."""
    from grid_nets import build_net, build_simbench

    net = build_net(spec.net) if spec.scenario is None else build_simbench(spec.net)
    return scale_pv(net, spec.pv)


def _reference(plant: Any, problem: Any, u_final: Any, first: str = "initial") -> dict[str, Any]:
    """The OPF reference: SLSQP from the initial set-points, then (if that fails) from the
    run's final ones (``first="final"``: the other way round); the feasible result of lower
    cost."""
    from feedbackopt.grid.opf import reference_optimum

    best: dict[str, Any] | None = None
    t0 = time.perf_counter()
    for start in (("initial", "final") if first == "initial" else ("final", "initial")):
        u0 = plant.initial_input() if start == "initial" else u_final
        try:
            ref = reference_optimum(plant, problem, u0)
        except Exception as exc:  # the row says so
            cand = {"ref_cost": None, "ref_success": False, "ref_violation": None,
                    "ref_message": f"{type(exc).__name__}: {exc}"[:200], "ref_start": start}
        else:
            cand = {"ref_cost": ref.cost, "ref_success": ref.success,
                    "ref_violation": ref.violation, "ref_message": ref.message[:200],
                    "ref_start": start}
        # SLSQP's "positive directional derivative": its line search found no descent at the
        # cost's rounding floor (see reference_optimum); a feasible point there counts
        done = cand["ref_success"] or str(cand["ref_message"]).startswith("Positive directional")
        ok = bool(done) and cand["ref_violation"] is not None and (
            cand["ref_violation"] <= REFERENCE_FEASIBLE)
        if best is None or (ok and (not best["ref_ok"] or cand["ref_cost"] < best["ref_cost"])):
            best = {**cand, "ref_ok": bool(ok)}
        if ok:
            break
    assert best is not None
    best["ref_seconds"] = time.perf_counter() - t0
    return best


def run_row(spec: RowSpec, engine: str, options: dict[str, Any],
            reference: dict[str, Any] | None) -> tuple[dict[str, Any], Any]:
    """One row on one engine: the closed loop's row, and (plant, problem, final input) when
    the row still needs its reference (none is known yet and the net is small enough)."""
    import numpy as np

    import feedbackopt as fo
    from feedbackopt import grid
    from feedbackopt.errors import FeedbackOptError

    row: dict[str, Any] = {"net": spec.net, "scenario": spec.scenario, "pv": spec.pv,
                           "engine": engine}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        net = build(spec)
        row["buses"] = len(net.bus)
        t0 = time.perf_counter()
        try:
            plant = grid.GridPlant(net, engine=engine,
                                   **({} if options.get("line_ends", True) else {"line_ends": False}))
        except FeedbackOptError as exc:
            return {**row, "status": "refused", "message": str(exc)[:300]}, None
        problem = grid.grid_problem(plant, **LIMITS)
        step = options.get("step_size")
        ctrl = fo.ProjectedGradient(problem) if step is None else fo.ProjectedGradient(
            problem, step)
        t1 = time.perf_counter()
        kwargs = {"tol": options["tol"]} if options.get("tol") is not None else {}
        deadline = t1 + options["timeout"]

        def out_of_time(*_: Any) -> bool:
            return time.perf_counter() > deadline

        res = fo.simulate(plant, ctrl, plant.initial_input(), options["max_steps"],
                          callback=out_of_time, **kwargs)
        t2 = time.perf_counter()
    steps = int(res.n_steps)
    cost = float(res.cost[-1]) if np.isfinite(res.cost[-1]) else None
    row.update({
        "units": plant.n_units, "inputs": plant.n_inputs, "status": res.status, "steps": steps,
        "violation": float(res.violation[-1]), "max_violation": float(np.nanmax(res.violation)),
        "cost": cost, "ms_per_step": 1e3 * (t2 - t1) / max(steps, 1),
        "build_s": t1 - t0, "message": " ".join(str(res.message).split())[:300],
        "max_steps": options["max_steps"], "timeout_s": options["timeout"],
    })
    if res.status == "stopped":  # the time budget, not a callback of the user's
        row["status"] = "timeout"
        row["message"] = (f"stopped after {options['timeout']:.0f} s at step {steps} "
                          f"(violation {row['violation']:.2e})")
    if reference is None and plant.n_inputs <= options["reference_max_inputs"]:
        return row, (plant, problem, res.u_final)
    return row, None


# -- the results file ------------------------------------------------------------------------
def table_name(step_size: float | None) -> str:
    """``defaults``, or ``step_size_<value>`` for a constant step."""
    return "defaults" if step_size is None else f"step_size_{step_size:g}"


def _key(row: dict[str, Any]) -> str:
    return RowSpec(row["net"], row["scenario"], row["pv"]).key + "@" + row["engine"]


def _commit() -> str:
    """The checkout's commit (``+`` when the working tree differs from it)."""
    import subprocess

    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, check=True,
                              capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               check=True, capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+" if dirty else "")


def load() -> dict[str, Any]:
    """The results file's contents (empty tables when there is none yet)."""
    path = HERE / "results" / f"{NAME}.json"
    if path.exists():
        return json.loads(path.read_text(encoding="utf-8"))
    return {"tables": {}, "figures": {}}


def with_gap(row: dict[str, Any], refs: dict[str, dict[str, Any]], *,
             current: bool = True) -> dict[str, Any]:
    """The row with its cost gap to the reference (None without a feasible reference) and a
    note: the message of a run that did not converge, or where the reference started;
    ``current``: the table of the code as it is (a row from before a68b3e2, when rows began
    to record their commit, says so)."""
    ref = reference_of(refs, RowSpec(row["net"], row["scenario"], row["pv"]).key, row["engine"])
    gap = None
    if ref and ref.get("ref_ok") and row.get("cost") is not None:
        gap = (row["cost"] - ref["ref_cost"]) / max(abs(ref["ref_cost"]), 1e-300)
    start = ref.get("ref_start") if ref else None
    note = "" if row["status"] == "converged" else " ".join(str(row.get("message", "")).split())
    if len(note) > 160:
        note = note[:159] + "…"
    if row.get("max_steps", 3000) > 3000 or row.get("timeout_s", 300) > 300:
        note = (f"run with up to {row['max_steps']} steps and {row['timeout_s']:.0f} s; "
                + note).rstrip("; ")
    if current and "commit" not in row:  # rows record their commit from a68b3e2 on
        why = " (the source of 1e12 VA)" if row["engine"] == "power-grid-model" else ""
        note = (f"run before a68b3e2{why}; " + note).rstrip("; ")
    if gap is not None and start == "final":
        note = ("reference: SLSQP from the run's final set-points; " + note).rstrip("; ")
    if gap is not None and ref and ref.get("ref_engine"):
        note = (f"reference on {ref['ref_engine']}; " + note).rstrip("; ")
    return {**row, "cost_gap": gap, "ref_start": start, "note": note,
            "scenario_label": "–" if row["scenario"] is None else str(row["scenario"]),
            "pv_label": f"x{row['pv']}"}


#: the statuses the count tables have a column for (the rest are counted under "other")
STATUS_COLUMNS = ("converged", "max_steps", "stalled", "oscillating", "infeasible", "timeout",
                  "refused", "error")


def counts(rows: list[dict[str, Any]]) -> dict[str, int]:
    """Rows per status."""
    out: dict[str, int] = {}
    for r in rows:
        out[r["status"]] = out.get(r["status"], 0) + 1
    return dict(sorted(out.items()))


def save(data: dict[str, Any], command: str) -> None:
    """Write the tables and their counts per engine (figures) to the results file."""
    from _results import write_results

    tables = data["tables"]
    refs = {r["key"] + "@" + r["engine"]: r for r in tables.get("reference", [])}
    figures: dict[str, Any] = {}
    for name in [n for n in tables if n not in ("reference", "runs")
                 and not n.startswith("counts_")]:
        order = {s.key: i for i, s in enumerate(row_specs())}
        rows = sorted((with_gap(r, refs, current=name == "defaults") for r in tables[name]), key=lambda r: (
            order.get(RowSpec(r["net"], r["scenario"], r["pv"]).key, 1 << 30), r["engine"]))
        tables[name] = rows
        summary = []
        for engine in ENGINES:
            mine = [r for r in rows if r["engine"] == engine]
            c = counts(mine)
            for status, n in c.items():
                figures[f"{name}.{engine}.{status}"] = n
            figures[f"{name}.{engine}.rows"] = len(mine)
            quick = {s.key for s in row_specs(quick=True)}
            cq = counts([r for r in mine if RowSpec(r["net"], r["scenario"], r["pv"]).key
                         in quick])
            for subset, cc in (("issue 17's 30 runs", cq), ("all rows run", c)):
                summary.append({"engine": engine, "rows": subset, "n": sum(cc.values()),
                                **{k: cc.get(k, 0) for k in STATUS_COLUMNS},
                                "other": sum(v for k, v in cc.items()
                                             if k not in STATUS_COLUMNS)})
        tables[f"counts_{name}"] = summary
    write_results(NAME, figures=figures, tables=tables, command=command,
                  notes="one child process per row; ms per step: wall time of simulate over "
                        "its steps (mean over the whole run)")


# -- the pool --------------------------------------------------------------------------------
def _child(send: Any, spec: RowSpec, engine: str, options: dict[str, Any],
           reference: dict[str, Any] | None) -> None:
    """Send the row, then (if it needs one) its reference: a reference that runs out of time
    leaves the row."""
    try:
        row, context = run_row(spec, engine, options, reference)
    except BaseException as exc:  # the row records it
        send.send({"net": spec.net, "scenario": spec.scenario, "pv": spec.pv, "engine": engine,
                   "status": "error", "message": f"{type(exc).__name__}: {exc}"[:300]})
        return
    send.send(row)
    if context is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = _reference(*context, first=options.get("reference_from", "initial"))
            send.send({"key": spec.key, "engine": engine, **ref})


def run_pool(jobs: list[tuple[RowSpec, str]], options: dict[str, Any], workers: int,
             timeout: float, on_row: Any, refs: dict[str, dict[str, Any]]) -> None:
    """Run ``jobs`` in forked children, ``workers`` at a time; a child still alive after
    ``2 timeout + 120`` s is killed (its row kept if it sent one)."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    pending = list(jobs)
    running: list[dict[str, Any]] = []
    limit = 2 * timeout + 120
    while pending or running:
        while pending and len(running) < workers:
            spec, engine = pending.pop(0)
            recv, send = ctx.Pipe(duplex=False)
            ref = reference_of(refs, spec.key, engine)
            proc = ctx.Process(target=_child, args=(send, spec, engine, options, ref))
            proc.start()
            send.close()
            running.append({"proc": proc, "recv": recv, "spec": spec, "engine": engine,
                            "started": time.perf_counter(), "row": None, "needs_ref": False})
        time.sleep(0.2)
        for job in list(running):
            proc, recv = job["proc"], job["recv"]
            finished = False
            try:
                while recv.poll():
                    msg = recv.recv()
                    if job["row"] is None:
                        job["row"] = msg
                        job["needs_ref"] = msg.get("inputs", 1 << 30) <= options[
                            "reference_max_inputs"] and msg["status"] not in ("refused", "error")
                        job["needs_ref"] &= ref_missing(refs, msg)
                        finished = not job["needs_ref"]
                    else:
                        job["row"]["_reference"] = msg
                        finished = True
            except EOFError:
                finished = True
            elapsed = time.perf_counter() - job["started"]
            if not finished and proc.is_alive() and elapsed < limit:
                continue
            if proc.is_alive():
                proc.kill()
            proc.join()
            row = job["row"]
            spec, engine = job["spec"], job["engine"]
            if row is None:
                late = elapsed >= limit
                what = (f"killed after {elapsed:.0f} s (build and run)" if late
                        else f"child died (exit code {proc.exitcode})")
                row = {"net": spec.net, "scenario": spec.scenario, "pv": spec.pv,
                       "engine": engine, "status": "timeout" if late else "error",
                       "message": what}
            elif job["needs_ref"] and "_reference" not in row:
                row["_reference"] = {"key": spec.key, "engine": engine, "ref_cost": None,
                                     "ref_ok": False, "ref_success": False,
                                     "ref_message": f"no reference in {elapsed:.0f} s"}
            running.remove(job)
            on_row(row)


def reference_of(refs: dict[str, dict[str, Any]], key: str, engine: str) -> dict[str, Any] | None:
    """The reference of a row on ``engine``, else the other engine's feasible one, marked
    ``ref_engine`` (the same AC OPF on another model of the net: the engines' models differ on
    some nets, so such a gap is no certificate)."""
    own = refs.get(key + "@" + engine)
    if own is not None:
        return own
    for other in ENGINES:
        ref = refs.get(key + "@" + other)
        if other != engine and ref is not None and ref.get("ref_ok"):
            return {**ref, "ref_engine": other}
    return None


def ref_missing(refs: dict[str, dict[str, Any]], row: dict[str, Any]) -> bool:
    """Whether the row's reference is still to be computed."""
    return reference_of(refs, RowSpec(row["net"], row["scenario"], row["pv"]).key,
                        row["engine"]) is None


def warm_up(engines: list[str]) -> None:
    """One small power flow per engine in the parent, so the children inherit compiled code."""
    from feedbackopt import grid
    from grid_nets import build_net

    for engine in engines:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                grid.GridPlant(build_net("simple_four_bus_system"), engine=engine)
            except Exception:
                pass


def main(argv: list[str] | None = None) -> int:
    """Run the table (or render it)."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="issue 17's 30 runs only")
    parser.add_argument("--engine", choices=ENGINES, action="append",
                        help="run on this engine only (repeatable; default both)")
    parser.add_argument("--nets", nargs="*", help="only rows whose net name contains one of these")
    parser.add_argument("--step-size", type=float, default=None,
                        help="a constant step size (default: the controller's default)")
    parser.add_argument("--tol", type=float, default=None,
                        help="simulate's tol (default: simulate's default)")
    parser.add_argument("--max-steps", type=int, default=1500)
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds per row")
    parser.add_argument("--workers", type=int, default=2, choices=(1, 2))
    parser.add_argument("--reference-max-inputs", type=int, default=400)
    parser.add_argument("--no-line-ends", action="store_true",
                        help="GridPlant(line_ends=False): the limit on max(from, to) of each "
                             "line instead of on both ends (table <name>_no_line_ends)")
    parser.add_argument("--reference-from", choices=("initial", "final"), default="initial",
                        help="where SLSQP starts first: the initial set-points (default) or "
                             "the run's final ones (cheaper; a gap then shows only a descent "
                             "SLSQP finds from the loop's point)")
    parser.add_argument("--redo", action="store_true", help="rerun rows the table already has")
    parser.add_argument("--redo-references", action="store_true",
                        help="compute the OPF references of the rows run again (after a change "
                             "of an engine's model)")
    parser.add_argument("--redo-status", nargs="*", default=None, metavar="STATUS",
                        choices=(*STATUS_COLUMNS, "solver_error", "model_error", "stopped"),
                        help="rerun the rows the table has with one of these statuses (e.g. "
                             "timeout max_steps), with the other options given")
    parser.add_argument("--table", default=None,
                        help="the table's name (default: defaults or step_size_<value>)")
    parser.add_argument("--code-note", default=None,
                        help="what code the run measures, recorded in the table 'runs' (e.g. "
                             "'commit 992ee60 through PYTHONPATH')")
    parser.add_argument("--render", action="store_true",
                        help="only render the results into the docs (benchmarks/render.py)")
    args = parser.parse_args(argv)
    if args.render:
        from render import main as render_main

        return render_main([])
    if args.step_size is not None and not (math.isfinite(args.step_size) and args.step_size > 0):
        parser.error(f"--step-size must be a number > 0, got {args.step_size}")
    engines = list(args.engine or ENGINES)
    import feedbackopt

    table = args.table or table_name(args.step_size) + ("_no_line_ends" if args.no_line_ends else "")
    data = load()
    tables = data.setdefault("tables", {})
    tables.setdefault("runs", []).append({
        "table": table, "command": "python benchmarks/grid_convergence.py " + " ".join(
            argv if argv is not None else sys.argv[1:]),
        "feedbackopt": str(Path(feedbackopt.__file__).parent), "code": args.code_note,
        "commit": _commit(), "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
    rows = tables.setdefault(table, [])
    refs = {r["key"] + "@" + r["engine"]: r for r in tables.setdefault("reference", [])}
    done = {_key(r) for r in rows}
    specs = row_specs(quick=args.quick)
    if args.nets:
        specs = [s for s in specs if any(n in s.net for n in args.nets)]
    again = {_key(r) for r in rows if r["status"] in set(args.redo_status or ())}
    jobs = [(s, e) for s in specs for e in engines
            if args.redo or s.key + "@" + e not in done or s.key + "@" + e in again]
    if args.redo_references:  # dropped from the file too: the gaps are computed from it
        drop = {spec.key + "@" + engine for spec, engine in jobs}
        for key in drop:
            refs.pop(key, None)
        tables["reference"] = [r for r in tables["reference"]
                               if r["key"] + "@" + r["engine"] not in drop]
        save(data, "python benchmarks/grid_convergence.py " + " ".join(
            argv if argv is not None else sys.argv[1:]))
    options = {"step_size": args.step_size, "tol": args.tol, "max_steps": args.max_steps,
               "reference_max_inputs": args.reference_max_inputs, "timeout": args.timeout,
               "line_ends": not args.no_line_ends, "reference_from": args.reference_from}
    command = "python benchmarks/grid_convergence.py " + " ".join(argv if argv is not None
                                                                   else sys.argv[1:])
    print(f"{table}: {len(jobs)} runs ({len(done)} already in the table)", flush=True)
    warm_up(engines)

    def on_row(row: dict[str, Any]) -> None:
        # read the file again: another run (another table) may have written it meanwhile
        fresh = load()
        tabs = fresh.setdefault("tables", {})
        tabs["runs"] = tables["runs"] + [r for r in tabs.get("runs", [])
                                         if r not in tables["runs"]]
        row["commit"] = tables["runs"][-1]["commit"]  # the code that produced the row
        ref = row.pop("_reference", None)
        if ref is not None:
            tabs["reference"] = [r for r in tabs.get("reference", [])
                                 if r["key"] + "@" + r["engine"] != _key(row)] + [ref]
            refs[_key(row)] = ref
        tabs[table] = [r for r in tabs.get(table, []) if _key(r) != _key(row)] + [row]
        tables[table] = tabs[table]
        save(fresh, command)
        print(f"{row['net']} s{row['scenario']} x{row['pv']} {row['engine']}: {row['status']} "
              f"{row.get('steps', '-')} steps, viol {row.get('violation', float('nan')):.1e}, "
              f"{row.get('ms_per_step', float('nan')):.0f} ms/step", flush=True)

    run_pool(jobs, options, args.workers, args.timeout, on_row, refs)
    for engine in engines:
        print(engine, counts([r for r in tables[table] if r["engine"] == engine]), flush=True)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main())
