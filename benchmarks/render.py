"""Render the benchmarks' result files into README and the docs pages.

Every measured number in README.md and docs/*.md sits between two markers::

    <!-- BEGIN bench_step:step -->
    ... (written by this script) ...
    <!-- END bench_step:step -->

The name is ``<results file>:<table>`` (a table of ``benchmarks/results/<file>.json``),
``<results file>:figures`` (its headline figures as a two-column table) or ``<results file>``
alone (every table of the file; its figures when it has no table). Run::

    python benchmarks/render.py            # rewrite every block from benchmarks/results/*.json
    python benchmarks/render.py --check    # exit 1 and name the blocks that are out of date

Each block ends with a line naming the file, the command that produced it, the commit it was
measured at and the machine (cores, CPU, load average before and after the run). Dates and clock
times are not rendered: the file keeps them, git keeps the history.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS_DIR = ROOT / "benchmarks" / "results"
BLOCK = re.compile(r"(<!-- BEGIN (?P<name>[\w.:-]+) -->\n)(?P<body>.*?)(<!-- END (?P=name) -->)",
                   re.S)

Column = tuple[str, str, str | None]  # key in the row, header, format spec (None: as text)

#: how a table is shown: its columns (key, header, format); a table without an entry shows every
#: column with numbers to 4 significant digits
TABLES: dict[str, list[Column]] = {
    "bench_step:step": [("implementation", "implementation", None),
                        ("us_per_step", "µs / step", ".1f"),
                        ("ratio", "ratio to bare DAQP", ".2f")],
    "bench_step_parts:parts": [("piece", "piece of one step", None), ("us", "µs", ".2f")],
    "bench_scale:scale": [("kind", "problem", None), ("p", "p", "d"), ("solver", "solver", None),
                          ("ms_step", "ms / step", ".3f"), ("ms_floor", "floor (bare solver)", ".3f"),
                          ("ratio", "step / floor", ".2f"), ("kept_rows", "kept rows", ".0f")],
    "bench_scale_quick:scale": [("kind", "problem", None), ("p", "p", "d"),
                                ("solver", "solver", None), ("ms_step", "ms / step", ".3f"),
                                ("ms_floor", "floor (bare solver)", ".3f"),
                                ("ratio", "step / floor", ".2f"),
                                ("kept_rows", "kept rows", ".0f")],
    "bench_busy:busy": [("case", "case", None), ("limit", "BLAS threads", None),
                        ("idle_ms", "idle ms / step", ".3f"),
                        ("loaded_ms", "loaded ms / step", ".3f"),
                        ("ratio", "loaded / idle", ".2f")],
    "bench_grid_peer:lv_97bus": [("implementation", "implementation", None),
                                 ("iterations", "iterations", "d"),
                                 ("ms_per_iteration", "ms / iteration", ".2f"),
                                 ("speedup_vs_peer", "speed-up vs peer", ".1f"),
                                 ("final_cost", "final cost (W^2)", ".6e"),
                                 ("cost_vs_peer_percent", "cost vs peer (%)", "+.3f"),
                                 ("max_voltage_violation", "max voltage viol. (pu)", ".1e"),
                                 ("max_loading_violation", "max loading viol.", ".1e"),
                                 ("status", "status", None)],
    "bench_grid_scale:factorized": [("net", "net", None), ("buses", "buses", "d"),
                                    ("inputs", "inputs", "d"), ("outputs", "output rows", "d"),
                                    ("ms_step", "ms / step", ".1f"),
                                    ("peak_mb", "peak MB", ".0f")],
    "grid_coverage_small:coverage": [("net", "net", None), ("buses", "buses", "d"),
                                     ("units", "units", "d"),
                                     ("power-grid-model: steps", "steps", "d"),
                                     ("power-grid-model: status", "status", None),
                                     ("power-grid-model: ms/step", "ms / step", ".0f"),
                                     ("power-grid-model: build s", "build (s)", ".1f")],
    "bench_online:per_tick": [("loop", "loop", None), ("us_per_tick", "µs per tick", ".1f"),
                              ("ratio_to_simulate", "ratio to simulate", ".2f")],
}
# the peer at MV scale and the problem that cannot be solved (docs/grid.md)
for _code in ("1-MV-rural--0-sw", "1-MV-rural--2-sw"):
    TABLES[f"bench_grid_peer:{_code}"] = TABLES["bench_grid_peer:lv_97bus"]
TABLES["bench_grid_peer:impossible"] = [("implementation", "implementation", None),
                                        ("status", "status reported", None),
                                        ("iterations", "iterations", "d"),
                                        ("message", "message", None)]
# days of operation (benchmarks/bench_grid_day.py, docs/grid.md)
for _case in ("lv_97bus", "mv_rural_2_simbench", "mv_oberrhein"):
    TABLES[f"bench_grid_day:{_case}"] = [
        ("strategy", "strategy", None), ("voltage_violation_h", "voltage violation (h)", ".2f"),
        ("loading_violation_h", "loading violation (h)", ".2f"),
        ("max_violation", "max violation", ".3g"), ("curtailed_kwh", "curtailed (kWh)", ".1f"),
        ("reactive_kvarh", "reactive (kvarh)", ".1f"), ("pv_kwh", "PV available (kWh)", ".0f"),
        ("failed_intervals", "failed intervals", "d"), ("failures", "failures", None)]
TABLES["study_claims:claims"] = [("claim", "claim", None), ("source", "where", None),
                                 ("measured", "measured", None), ("verdict", "verdict", None)]
# feeder speed (docs/feeder_speed.md): the mean over a whole run first, the median of steady
# steps beside it (issue 17 item 6)
_RUN_COLUMNS: list[Column] = [
    ("net", "net", None), ("inputs", "inputs", "d"), ("outputs", "output rows", "d"),
    ("steps", "steps", "d"), ("status", "status", None),
    ("ms_step_mean", "mean ms / step (whole run)", ".1f"),
    ("ms_step_median_steady", "median of steady steps (ms)", ".1f"),
    ("cpu_ms_step_mean", "mean CPU ms / step", ".1f"),
    ("cpu_ms_step_median_steady", "CPU median of steady steps (ms)", ".1f"),
    ("ms_first_step", "first step (ms)", ".0f"), ("peak_mb", "peak MB", ".0f")]
for _name in ("bench_grid_scale", "bench_grid_scale_urban_pv8", "bench_grid_scale_urban_pv1"):
    TABLES[f"{_name}:factorized"] = _RUN_COLUMNS  # the accelerated step QP
    TABLES[f"{_name}:factorized_daqp"] = _RUN_COLUMNS  # DAQP on the working set as it is
TABLES["bench_scale_runs:runs"] = [
    ("kind", "problem", None), ("p", "p", "d"), ("rows", "output rows", "d"),
    ("run_steps", "steps", "d"), ("ms_run_mean", "mean ms / step (whole run)", ".2f"),
    ("ms_run_median_steady", "median of steady steps (ms)", ".3f"),
    ("cpu_ms_run_mean", "mean CPU ms / step", ".2f"), ("ms_run_first", "first step (ms)", ".1f"),
    ("daqp_ms_run_mean", "DAQP only: mean ms / step", ".2f"),
    ("daqp_cpu_ms_run_mean", "DAQP only: mean CPU ms / step", ".2f"),
    ("daqp_ms_run_first", "DAQP only: first step (ms)", ".1f")]

TABLES["bench_safeguard:safeguard"] = [
    ("case", "case", None), ("start", "start", None), ("step_size", "step size", None),
    ("status", "status", None), ("steps", "steps", "d"),
    ("max_transient_violation", "largest transient violation", ".3g"),
    ("gap_to_long_run", "cost gap to a long run (relative)", ".1e"),
    ("min_alpha", "smallest alpha", ".3g")]

# the closed loop against pandapower.runopp (benchmarks/bench_opf_reference.py, docs/opf_reference.md)
TABLES["bench_opf_reference:comparison"] = [
    ("solution", "solution", None), ("objective", "objective -sum p (MW)", ".6f"),
    ("curtailment_mw", "curtailment (MW)", ".6f"), ("active_rows", "limits active", "d"),
    ("max_vm_pu", "max abs(V) (pu)", ".6f"), ("max_line_loading", "max line loading", ".6f"),
    ("max_trafo_loading", "max transformer loading", ".6f")]
TABLES["bench_opf_reference:runs"] = [
    ("variant", "step size", None), ("engine", "engine", None), ("status", "status", None),
    ("steps", "steps", "d"), ("objective_gap", "objective gap", ".2e"),
    ("curtailment_gap", "curtailment gap", ".2e"),
    ("runpp_violation", "limit violation in runpp", ".1e"),
    ("largest_alpha", "largest alpha", ".3g"), ("active_rows", "limits active", "d"),
    ("ms_per_step", "mean ms / step (whole run)", ".0f")]

# the convergence table of issue 17 (benchmarks/grid_convergence.py, docs/convergence.md)
_CONVERGENCE_ROWS: list[Column] = [
    ("net", "net", None), ("scenario_label", "scenario", None), ("pv_label", "PV", None),
    ("engine", "engine", None), ("status", "status", None), ("steps", "steps", "d"),
    ("violation", "final violation", ".1e"), ("cost_gap", "cost gap to the OPF", ".1e"),
    ("ms_per_step", "mean ms / step (whole run)", ".0f"), ("note", "note", None)]
_CONVERGENCE_COUNTS: list[Column] = [
    ("engine", "engine", None), ("rows", "rows", None), ("n", "runs", "d"),
    *[(k, k, "d") for k in ("converged", "max_steps", "stalled", "oscillating", "infeasible",
                            "timeout", "refused", "error", "other")]]
for _table in ("defaults", "before_step_size_0.5", "step_size_0.5", "defaults_no_line_ends"):
    TABLES[f"grid_convergence:{_table}"] = _CONVERGENCE_ROWS
    TABLES[f"grid_convergence:counts_{_table}"] = _CONVERGENCE_COUNTS

#: a second view of a table under another block name: the table it shows (its columns and row
#: filter are the view's own entries in TABLES and ROW_FILTERS)
VIEWS: dict[str, str] = {"bench_scale_quick:scale_all": "scale"}
# where a feeder-scale step's time goes (docs/feeder_speed.md): the same runs, their parts
_PARTS: list[Column] = [
    ("net", "net", None), ("structured", "accelerated QP", None),
    ("ms_step_mean", "mean ms / step", ".1f"), ("ms_power_flow", "power flow", ".1f"),
    ("ms_factorize", "LU", ".1f"), ("ms_rows", "adjoint rows", ".1f"),
    ("ms_products", "forward products", ".1f"), ("ms_qp_rest", "QP and the rest", ".1f"),
    ("rows_per_step", "rows per step", ".0f"), ("kept_rows_first", "rows kept, first step", "d")]
for _table in ("factorized", "factorized_daqp"):
    for _name in ("bench_grid_scale_urban_pv8", "bench_grid_scale_urban_pv1"):
        VIEWS[f"{_name}:parts_{_table}"] = _table
        TABLES[f"{_name}:parts_{_table}"] = _PARTS
TABLES["bench_scale_quick:scale_all"] = [
    ("kind", "problem", None), ("p", "p", "d"), ("nnz", "nnz(J)", "d"), ("solver", "solver", None),
    ("auto", "auto picks it", None), ("ms_step", "ms / step (default)", ".3f"),
    ("ms_step_unscreened", "unscreened", ".3f"), ("ms_floor", "floor (bare solver)", ".3f"),
    ("ratio", "step / floor", ".2f"), ("ratio_unscreened", "unscreened / floor", ".2f"),
    ("kept_rows", "kept rows (of 2p)", ".0f"), ("peak_mb", "peak MB", ".1f"),
    ("step_vs_floor_answer", "max abs(w - floor's)", ".0e")]

#: the rows a table shows (default: all): a predicate on the row
ROW_FILTERS: dict[str, Callable[[dict[str, Any]], bool]] = {
    "bench_scale_quick:scale": lambda r: bool(r.get("auto")) and not r.get("skipped"),
    "bench_scale:scale": lambda r: bool(r.get("auto")) and not r.get("skipped"),
    "bench_scale_quick:scale_all": lambda r: not r.get("skipped"),
}


def _cell(value: Any, spec: str | None) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        if spec is None:
            spec = "d" if isinstance(value, int) else ".4g"
        if spec == "d" and isinstance(value, float):
            spec = ".0f" if value.is_integer() else ".4g"
        return format(value, spec)
    # one line, no cell separator, no markdown link ("Π[...](u)" in a formula)
    return " ".join(str(value).split()).replace("|", "/").replace("](", "]\\(")


def _provenance(name: str, data: dict[str, Any]) -> str:
    machine = data.get("machine", {})
    load = machine.get("load") or {}
    commit = (data.get("commit") or "unknown")
    short = commit[:10] + ("+dirty" if commit.endswith("+dirty") else "")
    loads = (f", load average {load.get('before')} before and {load.get('after')} after"
             if load else "")
    note = (data.get("notes") or "").strip().rstrip(".")
    notes = f" {note[:1].upper()}{note[1:]}." if note else ""
    return (f"_From `benchmarks/results/{name}.json`: `{data.get('command')}` at commit "
            f"{short} on {machine.get('cores')} cores ({machine.get('cpu')}, Python "
            f"{machine.get('python')}){loads}.{notes}_")


def render_table(rows: Sequence[dict[str, Any]], columns: Sequence[Column] | None) -> str:
    """A markdown table of ``rows`` (every key of the first row when ``columns`` is empty)."""
    if not rows:
        return "_(no rows)_"
    if not columns:
        keys = list(dict.fromkeys(k for r in rows for k in r))
        columns = [(k, k, None) for k in keys]
    head = "| " + " | ".join(h for _, h, _ in columns) + " |"
    align = "|" + "|".join("---" if spec is None else "---:" for _, _, spec in columns) + "|"
    body = ["| " + " | ".join(_cell(r.get(k), spec) for k, _, spec in columns) + " |"
            for r in rows]
    return "\n".join([head, align, *body])


def render_block(name: str, *, results_dir: Path = RESULTS_DIR) -> str:
    """The text of the block ``name`` (``file:table`` or ``file:figures``), provenance last."""
    stem, _, table = name.partition(":")
    path = results_dir / f"{stem}.json"
    if not path.is_file():
        return (f"_Not measured yet: `benchmarks/results/{stem}.json` is missing; run the "
                f"benchmark, then `python benchmarks/render.py`._\n")
    data = json.loads(path.read_text(encoding="utf-8"))
    if table == "" and data.get("tables"):  # a bare name: every table, then the provenance
        text = "\n\n".join(render_table(rows, TABLES.get(f"{stem}:{name_}"))
                            for name_, rows in data["tables"].items())
        return f"{text}\n\n{_provenance(stem, data)}\n"
    if table in ("", "figures"):
        figures = data.get("figures", {})
        rows = [{"figure": k, "value": v} for k, v in figures.items()]
        text = render_table(rows, [("figure", "figure", None), ("value", "value", ".4g")])
    else:
        rows = data.get("tables", {}).get(VIEWS.get(name, table))
        if rows is None:
            raise KeyError(f"{path.name} has no table {table!r} (it has "
                           f"{sorted(data.get('tables', {}))})")
        keep = ROW_FILTERS.get(name)
        rows = [r for r in rows if keep is None or keep(r)]
        text = render_table(rows, TABLES.get(name))
    return f"{text}\n\n{_provenance(stem, data)}\n"


def render_text(text: str, *, results_dir: Path = RESULTS_DIR) -> str:
    """``text`` with every block re-rendered."""
    def replace(m: re.Match[str]) -> str:
        return m.group(1) + render_block(m.group("name"), results_dir=results_dir) + m.group(4)

    return BLOCK.sub(replace, text)


def pages() -> list[Path]:
    """README.md and every docs page."""
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def block_names(text: str) -> list[str]:
    """The names of the blocks in ``text``."""
    return [m.group("name") for m in BLOCK.finditer(text)]


def main(argv: list[str] | None = None) -> int:
    """Rewrite (or, with --check, compare) every page's blocks; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="only say which blocks are out of date (exit 1 if any)")
    args = parser.parse_args(argv)
    stale = []
    for page in pages():
        text = page.read_text(encoding="utf-8")
        new = render_text(text)
        if new != text:
            stale.append(f"{page.relative_to(ROOT)}: {', '.join(block_names(text))}")
            if not args.check:
                page.write_text(new, encoding="utf-8")
    verb = "out of date" if args.check else "rendered"
    for line in stale:
        print(f"{verb}: {line}")
    return 1 if (args.check and stale) else 0


if __name__ == "__main__":
    sys.exit(main())
