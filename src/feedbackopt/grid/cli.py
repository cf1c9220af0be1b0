"""``feedbackopt grid NETWORK``: feedback optimization on a distribution grid.

The only module of :mod:`feedbackopt.grid` that prints.
"""

from __future__ import annotations

import argparse
import json
import math
import time
import warnings
from typing import Any

import numpy as np

__all__ = ["add_arguments", "run", "run_network", "run_day"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``feedbackopt grid``."""
    parser.add_argument(
        "network",
        help="a network file (grid-feedback-optimizer JSON or XLSX, pandapower JSON), the name "
             "of a shipped example (lv_97bus, simple_example, simple_example_with_transformer) "
             "or of a pandapower.networks function")
    parser.add_argument("--algorithm", choices=["projected-gradient", "primal-dual"],
                        default="projected-gradient")
    parser.add_argument("--step-size", type=float, default=0.5, metavar="A",
                        help="alpha (default 0.5: with the peer's c2 = 1 a Newton step)")
    parser.add_argument("--dual-step-size", type=float, default=2000.0, metavar="G",
                        help="gamma of primal-dual (default 2000)")
    parser.add_argument("--v-min", type=float, default=None, metavar="V",
                        help="lower voltage limit in pu (default: the file's)")
    parser.add_argument("--v-max", type=float, default=None, metavar="V",
                        help="upper voltage limit in pu (default: the file's)")
    parser.add_argument("--max-loading", type=float, default=None, metavar="L",
                        help="largest line and transformer loading, 1.0 = 100 %% "
                             "(default: the file's)")
    parser.add_argument("--engine", choices=["auto", "power-grid-model", "pandapower"],
                        default="auto",
                        help="power-flow engine (auto: power-grid-model for the peer's files, "
                             "pandapower for pandapower nets)")
    parser.add_argument("--transformer-loading", choices=["engine", "current"], default="engine",
                        help="power-grid-model's transformer loading: its own s / sn (engine) "
                             "or current based like pandapower (current)")
    parser.add_argument("--max-iter", type=int, default=1000, metavar="N")
    parser.add_argument("--tol", type=float, default=1e-6,
                        help="stop when ||u+ - u|| / alpha (kW) and the violation are below it")
    parser.add_argument("--facets", type=int, default=32,
                        help="facets of the polygon replacing each inverter's S circle")
    parser.add_argument("--sensitivity-update", default="every-step",
                        help="every-step (default), fixed, or an int N: every N steps")
    parser.add_argument("--day", action="store_true",
                        help="instead of one run: a day of operation (synthetic load and PV "
                             "profiles), comparing no control, Volt/VAr droop (IEEE 1547), "
                             "primal-dual and projected gradient")
    parser.add_argument("--intervals", type=int, default=96,
                        help="intervals of the day (default 96: 15 minutes)")
    parser.add_argument("--profile", default="synthetic", metavar="SOURCE",
                        help="profiles of the day: 'synthetic' (default, shipped) or "
                             "'simbench[:GRID_CODE[:DAY]]' (needs simbench; default "
                             "1-LV-rural1--0-sw, day 172; always 96 intervals)")
    parser.add_argument("--steps-per-interval", type=int, default=5, metavar="K",
                        help="controller steps per interval of the day (default 5)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--plot", default=None, metavar="FILE", help="save a figure of the run")


def _update(value: str) -> str | int:
    if value in ("every-step", "fixed"):
        return value
    try:
        return int(value)
    except ValueError:
        return value  # PowerFlowSensitivity names the problem


def run_network(network: Any, *, algorithm: str = "projected-gradient", step_size: float = 0.5,
                dual_step_size: float = 2000.0, v_min: float | None = None,
                v_max: float | None = None, max_loading: float | None = None,
                engine: str = "auto", max_iter: int = 1000, tol: float = 1e-6,
                facets: int = 32, sensitivity_update: str | int = "every-step",
                transformer_loading: str = "engine") -> dict[str, Any]:
    """Run the closed loop on a network and summarize it (what the CLI prints).

    Parameters
    ----------
    network : str, path, GridNetwork or pandapowerNet
        See :func:`feedbackopt.grid.load_network`.
    algorithm : {"projected-gradient", "primal-dual"}
        The paper's controller or the saddle-point scheme.
    step_size, dual_step_size : float
        alpha, and gamma of the primal-dual scheme.
    v_min, v_max, max_loading : float, optional
        Limits overriding the network's.
    engine : {"auto", "power-grid-model", "pandapower"}
        Power-flow engine.
    max_iter : int
        Largest number of steps.
    tol : float
        Convergence tolerance of :func:`feedbackopt.simulate`.
    facets : int
        Facets of the capability polygons.
    sensitivity_update : "every-step", "fixed" or int
        See :class:`~feedbackopt.grid.PowerFlowSensitivity`.
    transformer_loading : {"engine", "current"}
        On power-grid-model: its own transformer loading or a current-based one.

    Returns
    -------
    dict
        status, iterations, cost, v_min, v_max, max_line_loading, max_trafo_loading,
        max_violation, ms_per_iteration and more; ``"_result"`` and ``"_plant"`` hold
        the :class:`~feedbackopt.Result` and the plant.
    """
    import feedbackopt as fo

    from .io import load_network
    from .plant import GridPlant, PowerFlowSensitivity
    from .problems import grid_problem

    net = load_network(network)
    if engine == "auto":
        engine = "pandapower" if type(net).__name__ == "pandapowerNet" else "power-grid-model"
    options = {"transformer_loading": transformer_loading} if engine == "power-grid-model" else {}
    plant = GridPlant(net, engine=engine, **options)  # type: ignore[arg-type]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        problem = grid_problem(plant, v_min=v_min, v_max=v_max, max_loading=max_loading,
                               facets=facets)
    sens = PowerFlowSensitivity(plant, sensitivity_update)
    if algorithm == "projected-gradient":
        ctrl: fo.Controller = fo.ProjectedGradient(problem, step_size, sensitivity=sens)
    elif algorithm == "primal-dual":
        ctrl = fo.PrimalDual(problem, step_size, dual_step_size, sensitivity=sens)
    else:
        raise fo.errors.InvalidArgumentError(
            f"algorithm must be 'projected-gradient' or 'primal-dual', got {algorithm!r}"
        )
    u0 = plant.initial_input()
    start = time.perf_counter()
    res = fo.simulate(plant, ctrl, u0, max_iter, tol=tol)
    elapsed = time.perf_counter() - start
    y = res.y_final
    ok = bool(np.all(np.isfinite(y)))
    m = plant.n_units
    u = res.u_final
    p_avail = plant.units["p_max"].to_numpy() / plant.unit_scale

    def _f(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    summary: dict[str, Any] = {
        "network": str(network) if not hasattr(network, "name") else str(network.name),
        "engine": engine,
        "algorithm": algorithm,
        "status": res.status,
        "message": res.message,
        "iterations": res.n_steps,
        "cost": _f(res.cost[-1] * plant.unit_scale**2),
        "cost_units": "the peer's: W^2 with its coefficients",
        "v_min": _f(np.min(y[plant.voltage_slice])) if ok else None,
        "v_max": _f(np.max(y[plant.voltage_slice])) if ok else None,
        "max_line_loading": _f(np.max(y[plant.line_slice], initial=0.0)) if ok else None,
        "max_trafo_loading": (_f(np.max(y[plant.transformer_slice], initial=0.0))
                              if ok else None),
        "max_violation": _f(res.violation[-1]) if ok else None,
        "max_transient_violation": _f(res.max_transient_violation),
        "ms_per_iteration": 1e3 * elapsed / max(res.n_steps, 1),
        "power_flows": plant.n_power_flows,
        "sensitivity_updates": sens.n_updates,
        "n_units": m,
        "curtailed_kw": _f(float(np.sum(p_avail - u[:m]))),
        "reactive_kvar_abs": _f(float(np.sum(np.abs(u[m:])))),
        "_result": res,
        "_plant": plant,
    }
    return summary


def run_day(network: Any, *, intervals: int = 96, steps_per_interval: int = 5,
            step_size: float = 0.5, dual_step_size: float = 2000.0, facets: int = 16,
            v_min: float | None = None, v_max: float | None = None,
            max_loading: float | None = None, profile: str = "synthetic") -> dict[str, Any]:
    """A day of operation with the four strategies (what ``feedbackopt grid --day`` prints).

    Parameters
    ----------
    network : str, path or GridNetwork
        See :func:`feedbackopt.grid.load_network` (a pandapower net is converted).
    intervals : int
        Intervals of the day.
    steps_per_interval : int
        Controller steps per interval.
    step_size, dual_step_size : float
        alpha and gamma.
    facets : int
        Facets of the capability polygons.
    v_min, v_max, max_loading : float, optional
        Limits overriding the network's.
    profile : str
        "synthetic" (:func:`~feedbackopt.grid.day.synthetic_day`) or
        "simbench[:GRID_CODE[:DAY]]" (:func:`~feedbackopt.grid.day.simbench_day`).

    Returns
    -------
    dict
        ``strategies``: metrics per strategy; ``"_results"``: the
        :class:`~feedbackopt.grid.day.DayResult` list; ``"_plant"``.
    """
    from ..errors import InvalidArgumentError
    from .day import STRATEGIES, simbench_day, simulate_day, synthetic_day
    from .io import load_network
    from .plant import GridPlant

    plant = GridPlant(load_network(network))
    source, *rest = profile.split(":")
    if source == "synthetic" and not rest:
        prof = synthetic_day(intervals)
    elif source == "simbench" and len(rest) <= 2:
        code = rest[0] if rest and rest[0] else "1-LV-rural1--0-sw"
        try:
            day_of_year = int(rest[1]) if len(rest) == 2 else 172
        except ValueError as exc:
            raise InvalidArgumentError(f"--profile: DAY must be an int, got {rest[1]!r}") from exc
        prof = simbench_day(code, day_of_year)
        intervals = len(prof)
    else:
        raise InvalidArgumentError(
            f"--profile must be 'synthetic' or 'simbench[:GRID_CODE[:DAY]]', got {profile!r}")
    results = [simulate_day(plant, s, profile=prof, steps_per_interval=steps_per_interval,
                            step_size=step_size, dual_step_size=dual_step_size, facets=facets,
                            v_min=v_min, v_max=v_max, max_loading=max_loading)
               for s in STRATEGIES]
    return {"network": str(getattr(network, "name", network)), "intervals": intervals,
            "profile": profile, "steps_per_interval": steps_per_interval,
            "strategies": {r.strategy: r.metrics() for r in results},
            "_results": results, "_plant": plant}


def _print_day(out: dict[str, Any]) -> None:
    print(f"{out['network']}: a day in {out['intervals']} intervals, "
          f"{out['steps_per_interval']} steps per interval")
    print("| strategy | voltage violation (h) | loading violation (h) | max violation "
          "| curtailed (kWh) | reactive (kvarh) |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, r in out["strategies"].items():
        print(f"| {name} | {r['voltage_violation_h']:.2f} | {r['loading_violation_h']:.2f} | "
              f"{r['max_violation']:.3g} | {r['curtailed_kwh']:.1f} | "
              f"{r['reactive_kvarh']:.1f} |")


def run(args: argparse.Namespace) -> int:
    """Run ``feedbackopt grid`` with parsed arguments; print; return the exit code."""
    from ..errors import FeedbackOptError

    if args.day:
        try:
            out = run_day(args.network, intervals=args.intervals,
                          steps_per_interval=args.steps_per_interval, step_size=args.step_size,
                          dual_step_size=args.dual_step_size, facets=args.facets,
                          v_min=args.v_min, v_max=args.v_max, max_loading=args.max_loading,
                          profile=args.profile)
        except (FeedbackOptError, ValueError, TypeError, ImportError) as exc:
            print(json.dumps({"status": "error", "message": str(exc)}) if args.json
                  else f"error: {exc}")
            return 2
        results = out.pop("_results")
        out.pop("_plant")
        if args.plot:
            from .day import plot_day

            plot_day(results, v_max=args.v_max, title=f"{out['network']}: a day of operation"
                     ).savefig(args.plot, dpi=120)
            out["plot"] = args.plot
        if args.json:
            print(json.dumps(out))
        else:
            _print_day(out)
        return 0

    try:
        out = run_network(
            args.network, algorithm=args.algorithm, step_size=args.step_size,
            dual_step_size=args.dual_step_size, v_min=args.v_min, v_max=args.v_max,
            max_loading=args.max_loading, engine=args.engine, max_iter=args.max_iter,
            tol=args.tol, facets=args.facets, sensitivity_update=_update(args.sensitivity_update),
            transformer_loading=args.transformer_loading)
    except (FeedbackOptError, ValueError, TypeError) as exc:
        message = str(exc)
        if args.json:
            print(json.dumps({"status": "error", "message": message}))
        else:
            print(f"error: {message}")
        return 2
    res = out.pop("_result")
    plant = out.pop("_plant")
    if args.plot:
        from .plotting import plot_grid_run

        fig = plot_grid_run(res, plant, title=f"{out['network']}: {out['algorithm']}")
        fig.savefig(args.plot, dpi=120)
        out["plot"] = args.plot
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{out['network']} on {out['engine']}, {out['algorithm']}: {out['status']} after "
              f"{out['iterations']} iterations ({out['ms_per_iteration']:.2f} ms per iteration)")
        print(f"  cost {out['cost']:.8g}; voltage {out['v_min']:.4f} .. {out['v_max']:.4f} pu; "
              f"max line loading {out['max_line_loading']:.4f}, max transformer loading "
              f"{out['max_trafo_loading']:.4f}; violation {out['max_violation']:.3g}")
        print(f"  {out['message']}")
    return 0 if res.status in ("converged", "max_steps") else 1
