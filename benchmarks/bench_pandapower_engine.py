"""ms per power flow of the pandapower engine: numba on/off, warm start on/off, side by side.

Run: ``PYTHONPATH=src python benchmarks/bench_pandapower_engine.py [--repeats 40]``.

Each configuration solves the same sequence of set-points (the initial input with
every unit's P moved by +-1 %), after one warm-up power flow (numba compiles in the
first one of a process). The configurations alternate round by round so that a busy
machine slows them alike; the table gives the median ms per power flow.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _results import write_results  # noqa: E402

CONFIGS = {
    "numba off, flat start": {"numba": False, "warm_start": False},
    "numba off, warm start": {"numba": False, "warm_start": True},
    "numba on, flat start": {"numba": True, "warm_start": False},
    "numba on, warm start (default)": {"numba": True, "warm_start": True},
}
BEFORE = "before: runpp(init='results', numba=False), set-points by .loc"


def _old_engine(net: Any, units: list[tuple[str, int]]) -> Callable[[np.ndarray], None]:
    """The engine's power flow as it was before numba and recycle (for the 'before' column)."""
    import pandapower as pp

    net = copy.deepcopy(net)
    idx = [i for _, i in units]

    def solve(u: np.ndarray) -> None:
        m = len(idx)
        net.sgen.loc[idx, "p_mw"] = u[:m] / 1e3
        net.sgen.loc[idx, "q_mvar"] = u[m:] / 1e3
        net.sgen.loc[idx, "scaling"] = 1.0
        pp.runpp(net, algorithm="nr", tolerance_mva=1e-9, max_iteration=30, init="results",
                 numba=False)

    return solve


def main(argv: list[str] | None = None) -> None:
    """Print the table."""
    from feedbackopt import grid
    from grid_nets import build_net

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument("--nets", nargs="*", default=["1-LV-rural1--0-sw", "1-MV-rural--0-sw"])
    args = parser.parse_args(argv)
    labels = [BEFORE, *CONFIGS]
    print("ms per power flow (median)")
    print("| net | buses | units | " + " | ".join(labels) + " |")
    print("|---|---:|---:|" + "---:|" * len(labels))
    rows: list[dict[str, Any]] = []
    for name in args.nets:
        net = build_net(name)
        plants = {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for label, options in CONFIGS.items():
                plants[label] = grid.GridPlant(net, engine="pandapower", **options)
        some = next(iter(plants.values()))
        u0 = some.initial_input()
        m = some.n_units
        solvers: dict[str, Callable[[np.ndarray], Any]] = {
            BEFORE: _old_engine(some.engine.net, some.engine.units),
            **{label: plant.apply for label, plant in plants.items()}}
        times: dict[str, list[float]] = {label: [] for label in labels}
        for solve in solvers.values():
            solve(u0)
        for k in range(args.repeats):
            u = u0.copy()
            u[:m] *= 1.0 + 0.01 * (-1) ** k
            for label, solve in solvers.items():
                t = time.perf_counter()
                solve(u)
                times[label].append(time.perf_counter() - t)
        cells = [f"{1e3 * float(np.median(times[label])):.1f}" for label in labels]
        print(f"| {name} | {len(net.bus)} | {m} | " + " | ".join(cells) + " |")
        rows.append({"net": name, "buses": len(net.bus), "units": m,
                     **{label: 1e3 * float(np.median(times[label])) for label in labels}})
    write_results("bench_pandapower_engine", tables={"ms_per_power_flow": rows},
                  command="python " + " ".join(["benchmarks/bench_pandapower_engine.py",
                                                *(argv if argv is not None else sys.argv[1:])]),
                  notes=f"median ms per power flow over {args.repeats} alternating rounds")


if __name__ == "__main__":
    main()
