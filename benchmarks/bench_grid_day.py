"""Days of operation on the grids docs/grid.md shows, as data.

Runs ``feedbackopt grid NETWORK --day --json`` (the four strategies: no control, Volt/VAr
droop, primal-dual, projected gradient) on each case below and writes
``benchmarks/results/bench_grid_day.json``: one table per case, one row per strategy
(violation hours, largest violation, curtailed and reactive energy, available PV, the
intervals whose closed loop failed), and the wall time of each command::

    python benchmarks/bench_grid_day.py                 # every case
    python benchmarks/bench_grid_day.py --cases lv_97bus mv_oberrhein

Violations are counted at the end of each interval, above 1e-3 (``day.DayResult``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from _results import write_results

#: case -> the command line after ``feedbackopt grid``
CASES: dict[str, list[str]] = {
    "lv_97bus": ["lv_97bus", "--day"],
    "mv_rural_2_simbench": ["1-MV-rural--2-sw", "--day", "--profile", "simbench",
                            "--dual-step-size", "3e7"],
    "mv_oberrhein": ["mv_oberrhein", "--day"],
}

COLUMNS = ("voltage_violation_h", "loading_violation_h", "max_violation", "curtailed_kwh",
           "reactive_kvarh", "pv_kwh", "failed_intervals")


def run_case(argv: list[str]) -> tuple[dict, float]:
    """The JSON object ``feedbackopt grid ARGV --json`` prints, and the command's wall time."""
    cmd = [sys.executable, "-m", "feedbackopt.cli", "grid", *argv, "--json"]
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False,
                          env=dict(os.environ, MPLBACKEND="Agg"))
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stdout[-1000:]}"
                 f"{proc.stderr[-1000:]}")
    return json.loads(proc.stdout), wall


def main() -> int:
    """Run the cases, write the results file."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", choices=sorted(CASES), default=list(CASES))
    args = parser.parse_args()
    tables: dict[str, list[dict]] = {}
    figures: dict[str, float] = {}
    for case in args.cases:
        out, wall = run_case(CASES[case])
        rows = []
        for strategy, metrics in out["strategies"].items():
            row = {"strategy": strategy, **{k: metrics.get(k) for k in COLUMNS}}
            row["failed_intervals"] = int(row["failed_intervals"] or 0)
            messages = out.get("failures", {}).get(strategy) or {}
            row["failures"] = "; ".join(f"{n} x {m}" for m, n in messages.items()) \
                if isinstance(messages, dict) else str(messages)
            rows.append(row)
        tables[case] = rows
        figures[f"{case}: wall s of the command"] = wall
        figures[f"{case}: intervals"] = out["intervals"]
        print(f"{case}: {wall:.0f} s, "
              + ", ".join(f"{r['strategy']} {r['failed_intervals']} failed" for r in rows),
              flush=True)
    commands = "; ".join(f"{case}: feedbackopt grid {' '.join(CASES[case])}"
                         for case in args.cases)
    write_results("bench_grid_day", figures=figures, tables=tables,
                  command="python benchmarks/bench_grid_day.py"
                          + ("" if args.cases == list(CASES) else " --cases "
                             + " ".join(args.cases)),
                  notes=f"each case one run of {commands}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
