"""The grid runs behind ``feedbackopt grid``: :func:`run_network` and :func:`run_day`.

The library half of the command (:mod:`feedbackopt.grid.cli` parses, prints and saves;
this module loads the network, checks every value where it enters, naming it by its flag
on the command line and by its argument name otherwise, builds the plant, the problem and
the controller from their registries, runs the loop and returns the numbers). Nothing
here prints.
"""

from __future__ import annotations

import inspect
import math
import re
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import FeedbackOptError, InvalidArgumentError

__all__ = ["run_network", "run_day"]


#: defaults of the options that only some controllers or engines take
DEFAULT_DUAL_STEP_SIZE = 2000.0


DEFAULT_PENALTY_WEIGHT = 100.0


#: parameter of run_network / run_day -> its flag
FLAGS: dict[str, str] = {
    "network": "NETWORK", "algorithm": "--algorithm", "step_size": "--step-size",
    "dual_step_size": "--dual-step-size", "penalty_weight": "--penalty-weight",
    "v_min": "--v-min", "v_max": "--v-max", "max_loading": "--max-loading",
    "engine": "--engine", "transformer_loading": "--transformer-loading",
    "max_iter": "--max-iter", "tol": "--tol", "facets": "--facets",
    "sensitivity_update": "--sensitivity-update", "on_infeasible": "--on-infeasible",
    "solver": "--solver", "intervals": "--intervals", "profile": "--profile",
    "steps_per_interval": "--steps-per-interval", "plot": "--plot",
}


#: controller constructor parameter -> the run_network option that sets it
_CONTROLLER_OPTIONS = {"dual_step_size": "dual_step_size", "weight": "penalty_weight",
                       "on_infeasible": "on_infeasible", "solver": "solver"}


Say = Callable[[str], str]


def _as_argument(name: str) -> str:
    return name


def _as_flag(name: str) -> str:
    return FLAGS.get(name, name)


_KEYWORD_ADVICE = re.compile(r"\b(engine|on_infeasible|solver)\s*=\s*'([^']*)'")


def _flag_words(text: str) -> str:
    """The library's advice in the CLI's words: ``on_infeasible='relax'`` -> ``--on-infeasible relax``."""
    return _KEYWORD_ADVICE.sub(lambda m: f"{FLAGS[m.group(1)]} {m.group(2)}", text)


def _controller_names() -> list[str]:
    from ..controllers import controller_names

    return list(controller_names())


def _controller_class(name: str) -> type:
    from ..controllers import controller_class

    return controller_class(name)


def _engine_names() -> tuple[list[str], str]:
    from .engines import DEFAULT_ENGINE, engine_names

    return list(engine_names()), str(DEFAULT_ENGINE)


@dataclass
class _Prepared:
    network: Any
    label: str
    engine: str
    algorithm: str
    plant: Any
    sensitivity: Any
    controller: Any
    max_iter: int
    tol: float


def _load(network: Any, say: Say) -> Any:
    """load_network, with the source named in every message."""
    from ..errors import MissingDependencyError
    from .io import load_network

    try:
        return load_network(network)
    except MissingDependencyError:
        raise
    except (FeedbackOptError, OSError) as exc:
        text = str(exc) if not isinstance(exc, OSError) else (exc.strerror or str(exc))
        if isinstance(network, str) and network in text:
            raise
        label = network if isinstance(network, str) else say("network")
        raise InvalidArgumentError(f"{label}: {text}") from exc


def _check_step_size(value: Any, say: Say) -> None:
    if value != "auto":
        _check_number(value, "step_size", say)


def _check_number(value: Any, name: str, say: Say, *, integer: bool = False,
                  low: float = 0.0) -> None:
    ok = (not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))
          and math.isfinite(value) and value > low
          and (not integer or float(value).is_integer()))
    if not ok:
        kind = "an integer" if integer else "a finite number"
        raise InvalidArgumentError(f"{say(name)} must be {kind} > {low:g}, got {value!r}")


def _check_limits(plant: Any, v_min: float | None, v_max: float | None,
                  max_loading: float | None, say: Say) -> None:
    for name, value in (("v_min", v_min), ("v_max", v_max), ("max_loading", max_loading)):
        if value is not None:
            _check_number(value, name, say)
    lo = np.full(plant.n_buses, v_min) if v_min is not None else np.asarray(plant.v_min, float)
    hi = np.full(plant.n_buses, v_max) if v_max is not None else np.asarray(plant.v_max, float)
    bad = np.flatnonzero(lo >= hi)
    if bad.size:
        i = int(bad[0])
        bus = plant.bus_labels[i]
        if v_min is not None and v_max is not None:
            text = f"{say('v_min')} {v_min:g} must be below {say('v_max')} {v_max:g}"
        elif v_min is not None:
            text = (f"{say('v_min')} {v_min:g} is not below the network's upper voltage limit "
                    f"{hi[i]:g} pu at bus {bus} (give {say('v_max')} too)")
        elif v_max is not None:
            text = (f"{say('v_max')} {v_max:g} is not above the network's lower voltage limit "
                    f"{lo[i]:g} pu at bus {bus} (give {say('v_min')} too)")
        else:
            text = f"the network's voltage band at bus {bus} is empty ({lo[i]:g} .. {hi[i]:g})"
        raise InvalidArgumentError(text)


def _check_solver(solver: Any, say: Say) -> None:
    if not isinstance(solver, str):
        raise InvalidArgumentError(f"{say('solver')} must be a string, got {solver!r}")
    from .._qp import check_solver_name

    try:
        check_solver_name(solver)
    except FeedbackOptError as exc:
        text = _flag_words(str(exc)) if say is _as_flag else str(exc)
        text = text.removeprefix("solver ")  # "--solver: 'scs' is not installed: pip ..."
        raise type(exc)(f"{say('solver')}: {text}") from exc


def _make_controller(algorithm: str, problem: Any, step_size: float | str, sensitivity: Any,
                     given: dict[str, Any], say: Say) -> Any:
    """The registered controller, with the options its constructor takes."""
    from ..controllers import controller_options

    cls = _controller_class(algorithm)
    params, takes_any = controller_options(cls)  # what it takes, **options forwarded or not
    defaults = {"dual_step_size": DEFAULT_DUAL_STEP_SIZE, "penalty_weight": DEFAULT_PENALTY_WEIGHT,
                "on_infeasible": "raise", "solver": "auto"}
    kwargs: dict[str, Any] = {"sensitivity": sensitivity}
    for param, option in _CONTROLLER_OPTIONS.items():
        value = given.get(option)
        if option == "solver" and value == "auto":
            value = None  # "auto" is the default: a controller without it keeps its own
        if param in params or takes_any:
            if value is None:
                value = defaults[option]
                if param == "solver" and param in params and params[param].default != "auto":
                    continue  # a controller without "auto": its own default solver
            kwargs[param] = value
        elif value is not None:
            raise InvalidArgumentError(
                f"{say(option)} does not apply to {say('algorithm')} {algorithm}")
    missing = [n for n, p in params.items()
               if p.default is inspect.Parameter.empty and n not in kwargs]
    if missing:
        raise InvalidArgumentError(
            f"{say('algorithm')} {algorithm} needs the option {missing[0]!r}, which this "
            "command does not set")
    if step_size == "auto" and not hasattr(cls, "safeguard") and algorithm != "projected-gradient":
        step_size = 0.5  # a controller without the safeguard: the former default
    return cls(problem, step_size, **kwargs)


def _plant(network: Any, engine: str, transformer_loading: str | None, say: Say,
           line_ends: bool = False) -> Any:
    """The GridPlant of the network on the engine; errors about the network name it."""
    from .plant import GridPlant

    net = _load(network, say)
    options: dict[str, Any] = ({"transformer_loading": transformer_loading}
                               if engine == "power-grid-model" and transformer_loading else {})
    try:
        try:
            # each line's loading at both ends: two smooth rows instead of the kink of
            # max(from, to), which can hold a violation (issue 17 item 5); the projected
            # gradient's rows only (a saddle-point scheme's duals on two nearly parallel rows
            # act twice as strongly)
            return GridPlant(net, engine=engine, line_ends=line_ends, **options)
        except InvalidArgumentError as exc:
            if "line_ends" not in str(exc):
                raise
            return GridPlant(net, engine=engine, **options)
    except InvalidArgumentError as exc:  # in the CLI's words
        text = _flag_words(str(exc)) if say is _as_flag else str(exc)
        if isinstance(network, str) and network not in text:
            text = f"{network}: {text}"
        if text == str(exc):
            raise
        raise InvalidArgumentError(text) from exc


def _prepare(network: Any, *, say: Say, algorithm: str = "projected-gradient",
             step_size: float | str = "auto", dual_step_size: float | None = None,
             penalty_weight: float | None = None, v_min: float | None = None,
             v_max: float | None = None, max_loading: float | None = None,
             engine: str | None = None, max_iter: int = 1000, tol: float = 1e-6,
             facets: int = 32, sensitivity_update: str | int = "every-step",
             transformer_loading: str | None = None, on_infeasible: str | None = None,
             solver: str = "auto") -> _Prepared:
    """Check every option (named by ``say``), load the network, build plant and controller."""
    from .plant import PowerFlowSensitivity
    from .problems import grid_problem

    names = _controller_names()
    if algorithm not in names:
        raise InvalidArgumentError(
            f"{say('algorithm')} must be one of {', '.join(names)}, got {algorithm!r}")
    engines, default_engine = _engine_names()
    if engine == "auto":
        warnings.warn("engine='auto' is deprecated: the default engine is "
                      f"{default_engine!r} for every network (as GridPlant's); pass "
                      "engine=None or a name", DeprecationWarning, stacklevel=3)
        engine = None
    engine = default_engine if engine is None else engine
    if engine not in engines:
        raise InvalidArgumentError(
            f"{say('engine')} must be one of {', '.join(engines)}, got {engine!r}")
    if transformer_loading is not None and engine != "power-grid-model":
        raise InvalidArgumentError(
            f"{say('transformer_loading')} applies to {say('engine')} power-grid-model only")
    _check_step_size(step_size, say)
    _check_number(max_iter, "max_iter", say, integer=True)
    _check_number(tol, "tol", say)
    for name, value in (("dual_step_size", dual_step_size), ("penalty_weight", penalty_weight)):
        if value is not None:
            _check_number(value, name, say)
    if isinstance(facets, bool) or not isinstance(facets, (int, np.integer)) or facets < 4:
        raise InvalidArgumentError(f"{say('facets')} must be an integer >= 4, got {facets!r}")
    if not (sensitivity_update in ("every-step", "fixed") or (
            isinstance(sensitivity_update, (int, np.integer))
            and not isinstance(sensitivity_update, bool) and sensitivity_update >= 1)):
        raise InvalidArgumentError(
            f"{say('sensitivity_update')} must be 'every-step', 'fixed' or an integer >= 1, "
            f"got {sensitivity_update!r}")
    if on_infeasible is not None and on_infeasible not in ("raise", "relax"):
        raise InvalidArgumentError(
            f"{say('on_infeasible')} must be 'raise' or 'relax', got {on_infeasible!r}")
    _check_solver(solver, say)
    plant = _plant(network, engine, transformer_loading, say,
                   line_ends=algorithm == "projected-gradient")
    _check_limits(plant, v_min, v_max, max_loading, say)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        problem = grid_problem(plant, v_min=v_min, v_max=v_max, max_loading=max_loading,
                               facets=int(facets))
    sens = PowerFlowSensitivity(plant, sensitivity_update)
    given = {"dual_step_size": dual_step_size, "penalty_weight": penalty_weight,
             "on_infeasible": on_infeasible, "solver": solver}
    ctrl = _make_controller(algorithm, problem, step_size, sens, given, say)
    label = network if isinstance(network, str) else str(getattr(network, "name", network))
    return _Prepared(network, str(label), engine, algorithm, plant, sens, ctrl,
                     int(max_iter), float(tol))


def _finite(x: Any) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _execute(prep: _Prepared, say: Say) -> dict[str, Any]:
    """Run the closed loop; the summary dict (see :func:`run_network`)."""
    import feedbackopt as fo

    plant = prep.plant
    start = time.perf_counter()
    res = fo.simulate(plant, prep.controller, plant.initial_input(), prep.max_iter, tol=prep.tol)
    elapsed = time.perf_counter() - start
    y = np.asarray(res.y_final, dtype=float)
    ok = bool(np.all(np.isfinite(y)))
    m = plant.n_units
    u = np.asarray(res.u_final, dtype=float)
    p_avail = plant.units["p_max"].to_numpy() / plant.unit_scale
    unit = getattr(plant, "power_unit", "kW")
    cost = _finite(res.cost[-1]) if len(res.cost) else None
    message = " ".join(str(res.message).split())  # one line (an engine's error may have more)
    message = _flag_words(message) if say is _as_flag else message
    return {
        "network": prep.label,
        "engine": prep.engine,
        "algorithm": prep.algorithm,
        "status": res.status,
        "message": message,
        "iterations": res.n_steps,
        "cost": cost,
        "cost_units": (f"{unit}^2: set-points in {unit} and {unit[:-1]}var, as "
                       "Result.summary(); the peer's W^2 cost is cost_peer_w2"),
        "cost_peer_w2": None if cost is None else cost * plant.unit_scale ** 2,
        "v_min": _finite(np.min(y[plant.voltage_slice])) if ok else None,
        "v_max": _finite(np.max(y[plant.voltage_slice])) if ok else None,
        "max_line_loading": _finite(np.max(y[plant.line_slice], initial=0.0)) if ok else None,
        "max_trafo_loading": (_finite(np.max(y[plant.transformer_slice], initial=0.0))
                              if ok else None),
        "max_violation": _finite(res.violation[-1]) if ok and len(res.violation) else None,
        "max_transient_violation": _finite(res.max_transient_violation),
        "ms_per_iteration": 1e3 * elapsed / res.n_steps if res.n_steps else None,
        "power_flows": plant.n_power_flows,
        "sensitivity_updates": prep.sensitivity.n_updates,
        "n_units": m,
        "curtailed_kw": _finite(np.sum(p_avail - u[:m])),
        "reactive_kvar_abs": _finite(np.sum(np.abs(u[m:]))),
        "_result": res,
        "_plant": plant,
    }


def run_network(network: Any, *, algorithm: str = "projected-gradient",
                step_size: float | str = "auto",
                dual_step_size: float | None = None, penalty_weight: float | None = None,
                v_min: float | None = None, v_max: float | None = None,
                max_loading: float | None = None, engine: str | None = None,
                max_iter: int = 1000, tol: float = 1e-6, facets: int = 32,
                sensitivity_update: str | int = "every-step",
                transformer_loading: str | None = None, on_infeasible: str | None = None,
                solver: str = "auto") -> dict[str, Any]:
    """Run the closed loop on a network and summarize it (what the CLI prints).

    Parameters
    ----------
    network : str, path, GridNetwork or pandapowerNet
        See :func:`feedbackopt.grid.load_network`.
    algorithm : str
        A registered controller (:func:`feedbackopt.controllers.controller_names`):
        "projected-gradient" (the paper's), "primal-dual", "penalty".
    step_size : float or "auto"
        alpha; ``"auto"`` (default) is projected-gradient's safeguarded step size
        (:class:`~feedbackopt.controllers.step_size.AdaptiveStepSize`), 0.5 for the others.
    dual_step_size : float, optional
        gamma, for a controller that takes ``dual_step_size`` (default 2000).
    penalty_weight : float, optional
        For a controller that takes ``weight`` (the penalty method; default 100).
    v_min, v_max, max_loading : float, optional
        Limits overriding the network's.
    engine : str, optional
        A registered power-flow engine (:func:`feedbackopt.grid.engines.engine_names`);
        default the same as :class:`~feedbackopt.grid.GridPlant`'s, for pandapower nets
        too. ``"auto"`` is deprecated.
    max_iter : int
        Largest number of steps.
    tol : float
        Convergence tolerance of :func:`feedbackopt.simulate`.
    facets : int
        Facets of the capability polygons.
    sensitivity_update : "every-step", "fixed" or int
        See :class:`~feedbackopt.grid.PowerFlowSensitivity`.
    transformer_loading : {"engine", "current"}, optional
        On power-grid-model: its own transformer loading (default) or a current-based one.
    on_infeasible : {"raise", "relax"}, optional
        For a controller that takes it (projected-gradient; default "raise").
    solver : str
        QP solver of the controller's step ("auto" or an installed backend).

    Returns
    -------
    dict
        status, message, iterations, cost (in the set-point units of
        :meth:`Result.summary <feedbackopt.Result.summary>`, kW-based), cost_units,
        cost_peer_w2 (grid-feedback-optimizer's W^2 number of the same cost), v_min,
        v_max, max_line_loading, max_trafo_loading, max_violation, ms_per_iteration (the
        loop's wall time over its iterations, one-off costs of the first step included) and
        more (None where a run ended without a finite measurement); ``"_result"`` and
        ``"_plant"`` hold the :class:`~feedbackopt.Result` and the plant.

    Raises
    ------
    InvalidArgumentError
        Naming the argument, or the network's element and field.
    """
    prep = _prepare(network, say=_as_argument, algorithm=algorithm, step_size=step_size,
                    dual_step_size=dual_step_size, penalty_weight=penalty_weight, v_min=v_min,
                    v_max=v_max, max_loading=max_loading, engine=engine, max_iter=max_iter,
                    tol=tol, facets=facets, sensitivity_update=sensitivity_update,
                    transformer_loading=transformer_loading, on_infeasible=on_infeasible,
                    solver=solver)
    return _execute(prep, say=_as_argument)


def run_day(network: Any, *, intervals: int = 96, steps_per_interval: int = 5,
            step_size: float = 0.5, dual_step_size: float = 2000.0, facets: int = 16,
            v_min: float | None = None, v_max: float | None = None,
            max_loading: float | None = None, profile: str = "synthetic") -> dict[str, Any]:
    """A day of operation with the four strategies (what ``feedbackopt grid --day`` prints).

    Parameters
    ----------
    network : str, path, GridNetwork or pandapowerNet
        See :func:`feedbackopt.grid.load_network` (files, shipped examples,
        ``pandapower.networks`` names, pandapower nets), or a SimBench grid code such as
        ``"1-MV-rural--2-sw"`` (:func:`~feedbackopt.grid.day.simbench_plant`).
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
        "simbench[:GRID_CODE[:DAY]]" (:func:`~feedbackopt.grid.day.simbench_day`; on a
        SimBench net without GRID_CODE, or with its own, the net's element profiles,
        :func:`~feedbackopt.grid.day.simbench_profiles`).

    Returns
    -------
    dict
        ``strategies``: metrics per strategy (``failed_intervals`` among them);
        ``failures``: per strategy whose closed loop failed in some interval, each message
        and how many intervals ended with it; ``"_results"``: the
        :class:`~feedbackopt.grid.day.DayResult` list; ``"_plant"``.
    """
    return _day(network, say=_as_argument, intervals=intervals,
                steps_per_interval=steps_per_interval, step_size=step_size,
                dual_step_size=dual_step_size, facets=facets, v_min=v_min, v_max=v_max,
                max_loading=max_loading, profile=profile)


def _day(network: Any, *, say: Say, intervals: int = 96, steps_per_interval: int = 5,
         step_size: float | str = 0.5, dual_step_size: float = 2000.0, facets: int = 16,
         v_min: float | None = None, v_max: float | None = None,
         max_loading: float | None = None, profile: str = "synthetic") -> dict[str, Any]:
    """run_day, with the options named by ``say``."""
    from .day import (
        STRATEGIES,
        is_simbench_code,
        load_simbench,
        simbench_day,
        simbench_plant,
        simbench_profiles,
        simulate_day,
        synthetic_day,
    )
    from .plant import GridPlant

    for name, value in (("intervals", intervals), ("steps_per_interval", steps_per_interval)):
        _check_number(value, name, say, integer=True)
    if step_size == "auto":
        step_size = 0.5  # the day keeps a constant alpha for every strategy (comparable)
    _check_number(step_size, "step_size", say)
    alpha = float(step_size)
    _check_number(dual_step_size, "dual_step_size", say)
    if isinstance(facets, bool) or not isinstance(facets, (int, np.integer)) or facets < 4:
        raise InvalidArgumentError(f"{say('facets')} must be an integer >= 4, got {facets!r}")
    if not isinstance(profile, str):
        raise InvalidArgumentError(f"{say('profile')} must be a string, got {profile!r}")
    source, *rest = profile.split(":")
    if not ((source == "synthetic" and not rest) or (source == "simbench" and len(rest) <= 2)):
        raise InvalidArgumentError(
            f"{say('profile')} must be 'synthetic' or 'simbench[:GRID_CODE[:DAY]]', "
            f"got {profile!r}")
    day_of_year = 172
    if source == "simbench" and len(rest) == 2:  # DAY checked before the (slow) loads
        try:
            day_of_year = int(rest[1])
        except ValueError as exc:
            raise InvalidArgumentError(
                f"{say('profile')}: DAY must be an integer, got {rest[1]!r}") from exc
        if not 0 <= day_of_year < 366:
            raise InvalidArgumentError(
                f"{say('profile')}: DAY must be in 0..365, got {day_of_year}")
    sb_net = load_simbench(network) if is_simbench_code(network) else None  # [MV]
    plant = simbench_plant(sb_net) if sb_net is not None else GridPlant(_load(network, say))
    _check_limits(plant, v_min, v_max, max_loading, say)
    prof: Any
    if source == "synthetic":
        prof = synthetic_day(int(intervals))
    else:
        default_code = network if sb_net is not None else "1-LV-rural1--0-sw"
        code = rest[0] if rest and rest[0] else default_code
        # a SimBench net runs on its own element profiles; other nets on summed fractions
        try:
            prof = (simbench_profiles(sb_net, day_of_year)
                    if sb_net is not None and code == network
                    else simbench_day(code, day_of_year))
        except InvalidArgumentError as exc:  # a GRID_CODE simbench does not know
            raise InvalidArgumentError(f"{say('profile')}: {exc}") from exc
        intervals = len(prof)
    results = [simulate_day(plant, s, profile=prof, steps_per_interval=int(steps_per_interval),
                            step_size=alpha, dual_step_size=dual_step_size,
                            facets=int(facets), v_min=v_min, v_max=v_max,
                            max_loading=max_loading)
               for s in STRATEGIES]
    return {"network": str(getattr(network, "name", network)), "intervals": intervals,
            "profile": profile, "steps_per_interval": steps_per_interval,
            "strategies": {r.strategy: r.metrics() for r in results},
            "failures": {r.strategy: r.failures() for r in results if r.failures()},
            "_results": results, "_plant": plant}
