"""The robustness study (issue 20, item 2) as benchmark data for docs/beyond.md.

Run: ``python benchmarks/bench_robustness.py [--quick]``.

Runs :func:`feedbackopt.reproduce.robustness.run_study` (the same as ``feedbackopt reproduce
robustness --out DIR``) into ``benchmarks/results/robustness/``, copies its figures to
``docs/img/`` and writes ``benchmarks/results/bench_robustness.json``: the measured and the
predicted safe ranges (tables ``safe_measured``, ``safe_predicted``) and every run (``runs``).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_results  # noqa: E402
from feedbackopt.reproduce.robustness import run_study, safe_ranges  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    out_dir = ROOT / "benchmarks" / "results" / "robustness"
    cmd = "feedbackopt reproduce robustness --out DIR" + (" --quick" if args.quick else "")
    out = run_study(out_dir, quick=args.quick, command=cmd)
    for name in out["files"]:
        if name.endswith(".png"):
            shutil.copy(out_dir / name, ROOT / "docs" / "img" / name)
    rows = out["rows"]
    path = write_results("bench_robustness",
                         tables={"safe_measured": safe_ranges(rows, "safe"),
                                 "safe_predicted": safe_ranges(rows, "predicted_safe"),
                                 "runs": rows},
                         figures={"runs": len(rows), "elapsed_s": out["elapsed_s"]})
    print(path)


if __name__ == "__main__":
    main()
