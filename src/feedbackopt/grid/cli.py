"""``feedbackopt grid NETWORK``: feedback optimization on a distribution grid.

The only module of :mod:`feedbackopt.grid` that prints. The controllers and the
power-flow engines it offers are read from their registries
(:func:`feedbackopt.controllers.controller_names`,
:func:`feedbackopt.grid.engines.engine_names`); a controller's options reach the
command line when its constructor takes them (``--dual-step-size``,
``--penalty-weight``, ``--on-infeasible``, ``--solver``). Every value is checked
where it enters and named by its flag; errors become one line on stderr with exit
status 2, 1 for a run that failed (:func:`feedbackopt.cli.main`). The runs themselves
(:func:`run_network`, :func:`run_day`) live in :mod:`feedbackopt.grid.runs`.

Units: set-points in kW and kvar, so the cost is the one :meth:`Result.summary
<feedbackopt.Result.summary>` prints (grid-feedback-optimizer's cost in W^2 divided
by 1e6); the JSON output adds the peer's W^2 number, labelled, for comparisons.
"""


from __future__ import annotations

import argparse
import json
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from .._text import plural
from ..cli import (
    check_output_file,
    plot_formats,
    positive_float,
    positive_int,
)
from ..errors import InvalidArgumentError
from .runs import (
    DEFAULT_DUAL_STEP_SIZE,
    DEFAULT_PENALTY_WEIGHT,
    _as_flag,
    _controller_names,
    _day,
    _engine_names,
    _execute,
    _prepare,
    run_day,
    run_network,
)

__all__ = ["add_arguments", "run", "run_network", "run_day"]

def _step_size_arg(text: str) -> float | str:
    """An argparse ``type`` for --step-size: ``auto`` or a finite number > 0."""
    if text == "auto":
        return "auto"
    try:
        return positive_float(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected 'auto' or a finite number > 0, got {text!r}") from None


def _sensitivity_update(text: str) -> str | int:
    """An argparse ``type`` for ``--sensitivity-update``."""
    if text in ("every-step", "fixed"):
        return text
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(
            f"expected every-step, fixed or an integer N >= 1 (every N steps), got {text!r}")
    return n


def _facets(text: str) -> int:
    """An argparse ``type`` for ``--facets``."""
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 4:
        raise argparse.ArgumentTypeError(f"expected an integer >= 4, got {text!r}")
    return n


def _algorithm(text: str) -> str:
    """An argparse ``type`` for ``--algorithm``: an alias becomes the registered name."""
    from ..controllers.registry import resolve_controller_name

    return resolve_controller_name(text)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``feedbackopt grid``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The subcommand's parser.
    """
    algorithms = _controller_names()
    engines, default_engine = _engine_names()
    parser.add_argument(
        "network",
        help="a network file (grid-feedback-optimizer JSON or XLSX, pandapower JSON), the name "
             "of a shipped example (lv_97bus, simple_example, simple_example_with_transformer), "
             "of a pandapower.networks function (e.g. mv_oberrhein) or a SimBench grid code "
             "(e.g. 1-MV-rural--2-sw; needs simbench); one run and --day take each of them")
    run = parser.add_argument_group("one closed-loop run")
    run.add_argument("--algorithm", choices=algorithms, default=None, type=_algorithm,
                     help="the controller (default projected-gradient: the paper's; "
                          "saddle-point is primal-dual)")
    run.add_argument("--penalty-weight", type=positive_float, default=None, metavar="W",
                     help=f"weight of the penalty method (default {DEFAULT_PENALTY_WEIGHT:g})")
    run.add_argument("--on-infeasible", choices=["raise", "relax"], default=None,
                     help="when a step QP of projected-gradient is infeasible: end the run "
                          "with status infeasible (raise, default) or relax the output rows "
                          "as little as possible and go on (relax)")
    run.add_argument("--solver", default="auto", metavar="NAME",
                     help="QP solver of the controller's step (default auto: DAQP for small "
                          "dense problems, a sparse solver for large ones); any installed "
                          "backend, e.g. daqp, piqp, osqp, clarabel")
    run.add_argument("--engine", choices=engines, default=None,
                     help=f"power-flow engine (default {default_engine}, the same as "
                          "GridPlant's; a pandapower net is converted to it)")
    run.add_argument("--transformer-loading", choices=["engine", "current"], default=None,
                     help="power-grid-model's transformer loading: its own s / sn (engine; "
                          "the default for the peer's files) or current based like pandapower "
                          "(current; the default for a pandapower net)")
    run.add_argument("--max-iter", type=positive_int, default=None, metavar="N",
                     help="largest number of controller steps (default 1000)")
    run.add_argument("--tol", type=positive_float, default=None, metavar="T",
                     help="stop when the step residual ||u+ - u|| / alpha and the output "
                          "violation are below T times the problem's scale (relative; "
                          "default 1e-6)")
    run.add_argument("--sensitivity-update", type=_sensitivity_update, default=None,
                     metavar="WHEN",
                     help="when the power-flow sensitivity is recomputed: every-step (default), "
                          "fixed (once, at the start), or an integer N (every N steps)")
    limits = parser.add_argument_group("tuning and limits (one run and --day)")
    limits.add_argument("--step-size", type=_step_size_arg, default="auto", metavar="A",
                        help="alpha, or auto (default: projected-gradient's safeguarded step "
                             "size; 0.5 for the other algorithms)")
    limits.add_argument("--dual-step-size", type=positive_float, default=None, metavar="G",
                        help=f"gamma of primal-dual, in one run and in --day (default "
                             f"{DEFAULT_DUAL_STEP_SIZE:g})")
    limits.add_argument("--v-min", type=positive_float, default=None, metavar="V",
                        help="lower voltage limit in pu for every bus (default: the file's)")
    limits.add_argument("--v-max", type=positive_float, default=None, metavar="V",
                        help="upper voltage limit in pu for every bus (default: the file's)")
    limits.add_argument("--max-loading", type=positive_float, default=None, metavar="L",
                        help="largest line and transformer loading, 1.0 = 100 %% "
                             "(default: the file's)")
    limits.add_argument("--facets", type=_facets, default=None, metavar="N",
                        help="facets of the polygon replacing each inverter's S circle "
                             "(default 32; 16 for --day)")
    day = parser.add_argument_group("a day of operation")
    day.add_argument("--day", action="store_true",
                     help="instead of one run: a day of operation (synthetic load and PV "
                          "profiles), comparing no control, Volt/VAr droop (IEEE 1547), "
                          "primal-dual and projected gradient")
    day.add_argument("--intervals", type=positive_int, default=None, metavar="N",
                     help="intervals of the day (default 96: 15 minutes)")
    day.add_argument("--profile", default=None, metavar="SOURCE",
                     help="profiles of the day: 'synthetic' (default, shipped) or "
                          "'simbench[:GRID_CODE[:DAY]]' (needs simbench; default "
                          "1-LV-rural1--0-sw, day 172; always 96 intervals)")
    day.add_argument("--steps-per-interval", type=positive_int, default=None, metavar="K",
                     help="controller steps per interval of the day (default 5)")
    out = parser.add_argument_group("output")
    out.add_argument("--json", action="store_true",
                     help="print one JSON object (an error too: status 'error' and message)")
    out.add_argument("--plot", default=None, metavar="FILE",
                     help="save a figure of the run; the extension gives the format "
                          "(png, pdf, svg, ...); the path is checked before the run")


#: flags of one run, not of a day (default None: "not given")
_RUN_ONLY = ("algorithm", "penalty_weight", "on_infeasible", "engine",
             "transformer_loading", "max_iter", "tol", "sensitivity_update")


#: flags of a day, not of one run
_DAY_ONLY = ("intervals", "profile", "steps_per_interval")


#: flags of both
_COMMON = ("step_size", "dual_step_size", "v_min", "v_max", "max_loading", "facets")


def run(args: argparse.Namespace) -> int:
    """Run ``feedbackopt grid`` with parsed arguments; print; return the exit code.

    Parameters
    ----------
    args : argparse.Namespace
        As parsed by the parser :func:`add_arguments` filled.

    Returns
    -------
    int
        0 when the run converged or used its steps (or the day ran), 1 when it
        ended with another status. Errors are raised (:func:`feedbackopt.cli.main`
        prints them as one line, exit status 2).
    """
    wrong = [k for k in (_RUN_ONLY if args.day else _DAY_ONLY) if getattr(args, k) is not None]
    if args.solver != "auto" and args.day:
        wrong.append("solver")
    if wrong:
        mode = "one run (without --day)" if args.day else "--day"
        raise InvalidArgumentError(f"{_as_flag(wrong[0])} applies to {mode} only")
    if args.plot is not None:
        check_output_file(args.plot, flag="--plot", formats=plot_formats())
    return _run_day(args) if args.day else _run_once(args)


def _run_once(args: argparse.Namespace) -> int:
    options = {k: getattr(args, k) for k in _RUN_ONLY + _COMMON + ("solver",)}
    options = {k: v for k, v in options.items() if v is not None}
    prepared = _prepare(args.network, say=_as_flag, **options)
    out = _execute(prepared, say=_as_flag)
    res = out.pop("_result")
    plant = out.pop("_plant")
    failed = None
    if args.plot:  # the limits drawn are the problem's (--v-min, --v-max, --max-loading)
        problem = prepared.controller.problem
        failed = _save_plot(args.plot, out, lambda: _grid_figure(res, plant, problem, out))
    if args.json:
        print(json.dumps(out))
    else:
        _print_run(out)
    if failed is not None:
        raise failed
    return 0 if res.status in ("converged", "max_steps") else 1


def _grid_figure(res: Any, plant: Any, problem: Any, out: dict[str, Any]) -> Any:
    from .plotting import plot_grid_run

    return plot_grid_run(res, plant, problem=problem,
                         title=f"{out['network']} on {out['engine']}")


def _save_plot(path: str, out: dict[str, Any], figure: Callable[[], Any]) -> Exception | None:
    """Draw and save; on failure keep the run's output and return the error to raise."""
    import matplotlib

    matplotlib.use("Agg")
    try:
        with warnings.catch_warnings():  # a failed run's NaN: gaps in the figure, said once
            warnings.simplefilter("ignore", RuntimeWarning)
            figure().savefig(path, dpi=120)
    except Exception as exc:  # noqa: BLE001 - the run's numbers are printed all the same
        out["plot_error"] = f"{type(exc).__name__}: {exc}"
        return InvalidArgumentError(f"--plot {path!r}: the figure could not be saved: "
                                    f"{type(exc).__name__}: {exc}")
    out["plot"] = path
    return None


def _fmt(value: float | None, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def _print_run(out: dict[str, Any]) -> None:
    speed = ("" if out["ms_per_iteration"] is None
             else f" ({out['ms_per_iteration']:.2f} ms per iteration)")
    print(f"{out['network']} on {out['engine']}, {out['algorithm']}: {out['status']} after "
          f"{plural(out['iterations'], 'iteration')}{speed}")
    unit = out["cost_units"].split(":")[0]
    print(f"  cost {_fmt(out['cost'], '.8g')} {unit}; voltage "
          f"{_fmt(out['v_min'], '.4f')} .. {_fmt(out['v_max'], '.4f')} pu; max line loading "
          f"{_fmt(out['max_line_loading'], '.4f')}, max transformer loading "
          f"{_fmt(out['max_trafo_loading'], '.4f')}; violation "
          f"{_fmt(out['max_violation'], '.3g')}")
    print(f"  {out['message']}")


def _run_day(args: argparse.Namespace) -> int:
    from .three_phase.cli import run_three_phase_day, three_phase_network

    three_phase = three_phase_network(args.network)  # an unbalanced net: the three-phase day
    if three_phase is not None:
        return run_three_phase_day(three_phase, args)
    options = {k: getattr(args, k) for k in _DAY_ONLY + _COMMON}
    options = {k: v for k, v in options.items() if v is not None}
    out = _day(args.network, say=_as_flag, **options)
    results = out.pop("_results")
    plant = out.pop("_plant")
    failed = None
    if args.plot:
        from .day import plot_day

        # the voltage limit the controllers held: --v-max, else the network's tightest
        v_limit = args.v_max if args.v_max is not None else float(np.min(plant.v_max))
        failed = _save_plot(args.plot, out, lambda: plot_day(
            results, v_max=v_limit, title=f"{out['network']}: a day of operation"))
    if args.json:
        print(json.dumps(out))
    else:
        _print_day(out)
    if failed is not None:
        raise failed
    return 0


def _print_day(out: dict[str, Any]) -> None:
    print(f"{out['network']}: a day in {plural(out['intervals'], 'interval')}, "
          f"{plural(out['steps_per_interval'], 'step')} per interval")
    print("| strategy | voltage violation (h) | loading violation (h) | max violation "
          "| curtailed (kWh) | reactive (kvarh) | failed intervals |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, r in out["strategies"].items():
        print(f"| {name} | {r['voltage_violation_h']:.2f} | {r['loading_violation_h']:.2f} | "
              f"{r['max_violation']:.3g} | {r['curtailed_kwh']:.1f} | "
              f"{r['reactive_kvarh']:.1f} | {r['failed_intervals']:.0f} |")
    for name, failures in out.get("failures", {}).items():
        for message, count in failures.items():
            print(f"  {name}: {plural(count, 'interval')} ended {message}")
