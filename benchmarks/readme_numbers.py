"""Measure the numbers README states about the Quickstart and print them.

Run from the repository root of a fresh clone, in an environment where
``pip install -e ".[test,grid]"`` was run (the Quickstart's second command):

    python benchmarks/readme_numbers.py            # the study's time, the suite's count and time
    python benchmarks/readme_numbers.py --no-tests # only the study

The suite runs as README says, ``python -m pytest``; its count is what pytest reports
(passed, skipped, failed), its time the wall time of the whole command.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import subprocess
import sys
import tempfile
import time

from _results import write_results


def _timed(cmd: list[str]) -> tuple[float, float, str]:
    """Wall time, CPU time (user + system of the child) and output of ``cmd``."""
    env = dict(os.environ, MPLBACKEND="Agg")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    elapsed = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode not in (0, 1):
        sys.exit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    return elapsed, cpu, proc.stdout + proc.stderr


def study_seconds(tuning: bool) -> tuple[float, float]:
    """Wall and CPU time of ``feedbackopt reproduce haberle2021 --out DIR [--tuning] --quiet``."""
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "feedbackopt.cli", "reproduce", "haberle2021", "--out", out,
               "--quiet"] + (["--tuning"] if tuning else [])
        wall, cpu, _ = _timed(cmd)
        return wall, cpu


def suite() -> tuple[dict[str, int], float, float]:
    """Outcome counts, wall and CPU time of ``python -m pytest``."""
    elapsed, cpu, text = _timed([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-rfE",
                            "-o", "addopts="])
    summary = text.strip().splitlines()[-1]
    counts = {k: int(n) for n, k in re.findall(r"(\d+) (passed|skipped|failed|errors?)", summary)}
    for line in text.splitlines():
        if line.startswith(("FAILED ", "ERROR ")):
            print(line)
    return counts, elapsed, cpu


def main() -> int:
    """Print the measured numbers, one per line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-tests", action="store_true", help="skip the test suite")
    args = parser.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    figures: dict[str, float] = {}
    for tuning in (False, True):
        wall, cpu = study_seconds(tuning)
        key = "reproduce" + ("_tuning" if tuning else "")
        figures.update({f"{key}_wall_s": wall, f"{key}_cpu_s": cpu})
        print(f"reproduce haberle2021{' --tuning' if tuning else ''}: {wall:.1f} s wall, "
              f"{cpu:.1f} s CPU")
    if not args.no_tests:
        counts, wall, cpu = suite()
        figures.update({"tests": sum(counts.values()), "suite_wall_s": wall, "suite_cpu_s": cpu,
                        **{f"tests_{k}": n for k, n in counts.items()}})
        print(f"python -m pytest: {sum(counts.values())} tests ({counts}), {wall:.0f} s wall, "
              f"{cpu:.0f} s CPU")
    write_results("readme_numbers" + ("_study" if args.no_tests else ""), figures=figures,
                  command="python benchmarks/readme_numbers.py"
                          + (" --no-tests" if args.no_tests else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
