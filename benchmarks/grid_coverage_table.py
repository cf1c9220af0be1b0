"""The coverage table of docs/grid.md: every net of ``tests/grid_nets.py`` on each engine.

Run: ``PYTHONPATH=src python benchmarks/grid_coverage_table.py [--engines pandapower
power-grid-model] [--nets NAME ...] [--small | --large] [--fd]``.

Per net: its buses (``len(net.bus)``, out-of-service and fused ones included) and the
controllable units the plant found; per engine: the steps of the closed loop (the coverage
walk's: the CLI's defaults, at most 200 steps, 2 on the large nets), the final status, ms
per step (power flow, sensitivity, QP and bookkeeping; wall time of one run over its steps,
so a run that converges in its first step is one step with its set-ups) and the build time
of the plant (its first power flow included; numba's compilation is paid before the table,
on a small net). With ``--fd``: the walk's finite-difference
check at the final set-points (``grid_nets.fd_check``): the largest relative error over the
blocks, and how many line entries had ``max(from, to)`` switch end inside the step and how
many loading entries needed a cut step. A net an engine refuses gets the first words of the
refusal; a run that raises gets the exception; with ``--timeout`` each net and engine runs
in a child process, killed after that many seconds (the row says so). The last line gives
the wall time and the load average.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _results import write_results  # noqa: E402


def _cell(text: str, limit: int = 70) -> str:
    """One table cell: one line, no pipes, at most ``limit`` characters."""
    text = " ".join(str(text).split()).replace("|", "/")
    return text if len(text) <= limit else text[:limit - 1] + "…"


def _engine_cell(name: str, engine: str, fd: bool, empty: str) -> tuple[str, str]:
    """The number of units (empty when refused) and the cells of one net on one engine."""
    from feedbackopt.errors import FeedbackOptError
    from grid_nets import INFO, closed_loop, fd_check, fd_columns

    rest = empty[len(" – | – |"):]
    try:
        run = closed_loop(name, engine)
    except FeedbackOptError as exc:
        return "", f" – | refused: {_cell(exc)} |" + rest
    except Exception as exc:  # the table says what happened, it does not stop
        return "", f" – | {_cell(f'{type(exc).__name__}: {exc}')} |" + rest
    res = run.result
    cell = f" {res.n_steps} | {res.status} | {run.ms_per_step:.0f} | {run.build_seconds:.1f} |"
    if fd:
        u = res.u_final if res.status != "plant_error" else res.u[0]
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                report = fd_check(run, u, fd_columns(run.plant.n_inputs, INFO[name].large))
            cell += f" {report.worst:.1e} | {report.switched}/{report.cut} |"
        except Exception as exc:
            cell += f" {_cell(f'{type(exc).__name__}: {exc}', 40)} | – |"
    return str(run.plant.n_units), cell


def _in_child(func: Any, args: tuple[Any, ...], timeout: float) -> tuple[str, str]:
    """``func(*args)`` in a forked child process, given up after ``timeout`` seconds."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    def target() -> None:
        send.send(func(*args))

    t0 = time.perf_counter()
    child = ctx.Process(target=target)
    child.start()
    out = None
    timed_out = False
    while True:
        if recv.poll(1.0):
            out = recv.recv()
            break
        if not child.is_alive():  # died without an answer (killed for memory, a crash)
            break
        if time.perf_counter() - t0 >= timeout:
            timed_out = True
            break
    if child.is_alive():
        child.kill()
    child.join()
    if out is None:
        what = (f"did not finish in {timeout:.0f} s (killed)" if timed_out
                else f"the child process died (exit code {child.exitcode})")
        return "", f" – | {what} |" + args[-1][len(" – | – |"):]
    return out


def _value(text: str) -> Any:
    """A table cell as a number where it is one, else its text (None for '–')."""
    text = text.strip()
    if text in ("–", ""):
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _row(label: str, buses: int, units: str, engines: list[str], cells: list[str],
         columns: list[str]) -> dict[str, Any]:
    """One net's row as a dict: net, buses, units, then '<engine>: <column>' per engine."""
    row: dict[str, Any] = {"net": label, "buses": buses, "units": _value(units)}
    for engine, cell in zip(engines, cells, strict=True):
        values = [c for c in cell.split("|")][: len(columns)]
        row.update({f"{engine}: {col}": _value(v) for col, v in zip(columns, values, strict=False)})
    return row


def main(argv: list[str] | None = None) -> None:
    """Print the markdown table, one row per net."""
    from feedbackopt.grid.engines import DEFAULT_ENGINE
    from grid_nets import INFO, build_net, closed_loop, net_names

    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--engines", nargs="*",
                        default=list(dict.fromkeys(["pandapower", DEFAULT_ENGINE])))
    parser.add_argument("--nets", nargs="*", default=None)
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--small", action="store_true", help="leave out the large nets")
    size.add_argument("--large", action="store_true", help="only the large nets")
    parser.add_argument("--fd", action="store_true",
                        help="add the finite-difference check at the final set-points")
    parser.add_argument("--timeout", type=float, default=None,
                        help="seconds per net and engine (each run in a child process)")
    args = parser.parse_args(argv)
    unknown = [n for n in args.nets or [] if n not in INFO]
    if unknown:
        parser.error(f"unknown nets {unknown}; known: {', '.join(net_names())}")
    large = False if args.small else (True if args.large else None)
    names = args.nets or net_names(large=large)
    for engine in args.engines:  # warm-up, untimed: numba compiles pandapower's Newton once
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                closed_loop("simple_four_bus_system", engine, n_steps=0)
        except Exception:
            pass
    t_start = time.perf_counter()
    per_engine = " steps | status | ms/step | build s |" + (" FD err | switched/cut |"
                                                           if args.fd else "")
    align = "---:|---|---:|---:|" + ("---:|---:|" if args.fd else "")
    print("| net | buses | units |" + "".join(f" {e}:{per_engine}" for e in args.engines))
    print("|---|---:|---:|" + align * len(args.engines), flush=True)
    empty = " – |" * (per_engine.count("|"))
    columns = [c.strip() for c in per_engine.split("|") if c.strip()]
    rows: list[dict[str, Any]] = []
    for name in names:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            buses = len(build_net(name).bus)
        units = ""
        cells = []
        for engine in args.engines:
            if args.timeout:
                found, cell = _in_child(_engine_cell, (name, engine, args.fd, empty),
                                        args.timeout)
            else:
                found, cell = _engine_cell(name, engine, args.fd, empty)
            units = found or units
            cells.append(cell)
        label = name + (" (slow)" if INFO[name].large else "")
        print(f"| {label} | {buses} | {units} |" + "".join(cells), flush=True)
        rows.append(_row(label, buses, units, args.engines, cells, columns))
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"\n{len(names)} nets in {time.perf_counter() - t_start:.0f} s; load average at the "
          f"end {load}", flush=True)
    suffix = "_large" if args.large else ("_small" if args.small else "")
    write_results(f"grid_coverage{'_fd' if args.fd else ''}{suffix}", tables={"coverage": rows},
                  figures={"nets": len(names), "seconds": time.perf_counter() - t_start},
                  command="python " + " ".join(["benchmarks/grid_coverage_table.py",
                                                *(argv if argv is not None else sys.argv[1:])]),
                  notes="ms per step: wall time of one closed-loop run over its steps")


if __name__ == "__main__":
    main()
