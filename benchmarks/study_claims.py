"""The paper study's measured claims and its runs' summary, as data for docs/reproduce.md.

Runs ``feedbackopt.reproduce.run_study`` (the full study with the tuning sweeps, as
``feedbackopt reproduce haberle2021 --out DIR --tuning`` does) and writes
``benchmarks/results/study_claims.json``: every claim with the numbers measured for it and
its verdict (the study's ``claims.md``), one row per run of ``summary.md``, and the wall and
CPU time of the whole study::

    python benchmarks/study_claims.py

All seeds are fixed: the claims come out the same on every run; only the times move.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from typing import Any

from _results import write_results

COMMAND = "python benchmarks/study_claims.py"


def _plain(value: Any) -> Any:
    """A JSON-ready cell: numbers as floats (NaN as None), everything else as text."""
    if hasattr(value, "item"):
        value = value.item()
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, (int, float)):
        return None if isinstance(value, float) and not math.isfinite(value) else value
    return str(value)


def main() -> int:
    """Run the study, write the results file, print where it went."""
    from feedbackopt.reproduce.haberle2021.study import run_study

    cpu0, wall0 = time.process_time(), time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        study = run_study(out, tuning=True, progress=False)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    claims = [{"claim": c.claim, "source": c.source, "measured": c.measured,
               "verdict": c.verdict} for c in study["claims"]]
    runs = [{k: _plain(v) for k, v in row.items()}
            for row in study["summary"].to_dict(orient="records")]
    path = write_results(
        "study_claims", command=COMMAND,
        figures={"study_wall_s": wall, "study_cpu_s": cpu, "runs": len(runs),
                 "claims": len(claims)},
        tables={"claims": claims, "runs": runs},
        notes="the full study with the tuning sweeps, seeds fixed; wall and CPU time of the "
              "whole study in one process (imports excluded)")
    print(f"wrote {path}: {len(claims)} claims, {len(runs)} runs, {wall:.1f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
