"""A configured online loop: a TOML file naming the problem, the source and sink, the period
and the log; errors name the key.

::

    [problem]
    example = "haberle2021"        # the paper's example (Häberle et al. 2021, section V),
    # example = "sunspec-demo"     the demo fleet of python -m feedbackopt.devices (v_max, engine),
    # network = "1-LV-rural1--0-sw"   with engine, v_min, v_max, max_loading, facets
    # outputs = "units"            the voltages at the units' buses only (what an inverter
    #                              fleet measures); default "all" (every output of the grid)

    [controller]
    algorithm = "projected-gradient"   # or "primal-dual" (dual_step_size), "penalty" (penalty_weight)
    step_size = 0.1

    [source]
    type = "plant"                 # the problem's plant through online.PlantIO
    [sink]
    type = "plant"                 # other types come from feedbackopt.devices (SunSpec, Modbus)

    [run]
    period = 1.0                   # seconds, required
    clock = "wall"                 # or "simulated"
    n_steps = 100                  # or until = <clock time>
    log = "run-log"                # the log directory (needed for resume)
    u0 = [0.9, -0.9]               # default: the plant's initial input, or the centre of U
    read_timeout = 0.5
    missing = "hold"
    hold_periods = 2
    output_bounds = [-10.0, 10.0]
    max_faulty_ticks = 30
    tol = 1e-6                     # end as "converged" below it (default: run on)
    clip_tol = 1e-3                # a gap applied/requested above it counts as clipped

    [dashboard]
    port = 8050                    # serve the live view on 127.0.0.1 while running
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FeedbackOptError, InvalidArgumentError, MissingDependencyError

__all__ = ["OnlineConfig", "build", "load_config"]

_SECTIONS: dict[str, set[str]] = {
    "problem": {"example", "network", "engine", "v_min", "v_max", "max_loading", "facets",
                "outputs"},
    "controller": {"algorithm", "step_size", "dual_step_size", "penalty_weight", "on_infeasible",
                   "solver"},
    "source": {"type"}, "sink": {"type"},
    "run": {"period", "clock", "n_steps", "until", "log", "u0", "read_timeout", "missing",
            "hold_periods", "output_bounds", "tol", "max_faulty_ticks", "write_initial",
            "fsync", "clip_tol"},
    "dashboard": {"port"},
}
_OPEN_SECTIONS = {"source", "sink"}  # device types take their own keys
_EXAMPLES = ("haberle2021", "sunspec-demo")
_OUTPUTS = ("all", "units")
#: the keys problem.example = "sunspec-demo" takes
_DEMO_KEYS = {"v_max", "engine", "outputs"}


@dataclass
class OnlineConfig:
    """A checked configuration: what :func:`build` needs, and where it came from.

    Parameters
    ----------
    data : dict
        The parsed TOML tables.
    path : str
        Where it came from (named in errors).
    """

    data: dict[str, Any]
    path: str


def load_config(path: str | os.PathLike[str]) -> OnlineConfig:
    """Read and check a TOML (or YAML: ``.yaml``/``.yml``, with PyYAML) configuration.

    Parameters
    ----------
    path : path-like
        The TOML or YAML file (the same sections and keys).

    Returns
    -------
    OnlineConfig

    Raises
    ------
    InvalidArgumentError
        For a file that is not TOML (with its line), an unknown section or key, or a value of
        the wrong kind, naming ``section.key``.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise InvalidArgumentError(f"{p}: {exc.strerror or exc}") from None
    if p.suffix.lower() in (".yaml", ".yml"):
        data = _load_yaml(text, p)
    else:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InvalidArgumentError(f"{p}: not valid TOML: {exc}") from None
    check_keys(data, str(p))
    return OnlineConfig(data, str(p))


def _load_yaml(text: str, path: Path) -> dict[str, Any]:
    try:
        import yaml
    except ImportError:
        raise MissingDependencyError(f"{path}: a YAML configuration needs PyYAML: "
                                     "pip install 'feedbackopt[online]' (or use TOML)") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InvalidArgumentError(f"{path}: not valid YAML: {' '.join(str(exc).split())}") from None
    if not isinstance(data, dict):
        raise InvalidArgumentError(f"{path}: a configuration is a mapping of sections, got "
                                   f"{type(data).__name__}")
    return data


def check_keys(data: Mapping[str, Any], where: str) -> None:
    """Unknown sections and keys are errors naming them."""
    for section, table in data.items():
        if section not in _SECTIONS:
            raise InvalidArgumentError(f"{where}: unknown section [{section}] (expected "
                                       f"{', '.join('[' + s + ']' for s in _SECTIONS)})")
        if not isinstance(table, dict):
            raise InvalidArgumentError(f"{where}: {section} must be a table [{section}]")
        if section in _OPEN_SECTIONS:
            continue
        for key in table:
            if key not in _SECTIONS[section]:
                raise InvalidArgumentError(f"{where}: unknown key {section}.{key} (expected one of "
                                           f"{', '.join(sorted(_SECTIONS[section]))})")
    for required in ("problem", "run"):
        if required not in data:
            raise InvalidArgumentError(f"{where}: missing section [{required}]")
    if "period" not in data["run"]:
        raise InvalidArgumentError(f"{where}: missing key run.period (seconds between ticks)")


def _named(where: str, key: str, fn: Callable[[], Any]) -> Any:
    """Run ``fn``; a library error it raises is re-raised naming ``key``."""
    try:
        return fn()
    except FeedbackOptError as exc:
        text = str(exc)
        raise InvalidArgumentError(f"{where}: {key}: {text}") from exc


def _number(table: Mapping[str, Any], section: str, key: str, where: str, *, integer: bool = False,
            positive: bool = True) -> Any:
    if key not in table:
        return None
    v = table[key]
    ok = (isinstance(v, int) if integer else isinstance(v, (int, float))) and not isinstance(v, bool)
    if ok and positive and not v > 0:
        ok = False
    if not ok:
        kind = "an integer" if integer else "a number"
        raise InvalidArgumentError(f"{where}: {section}.{key} must be {kind}{' > 0' if positive else ''}, "
                                   f"got {v!r}")
    return v


def _problem(cfg: OnlineConfig) -> tuple[Any, Any, Any]:
    """(problem, plant, controller) from [problem] and [controller]."""
    where, prob = cfg.path, cfg.data["problem"]
    ctrl = cfg.data.get("controller", {})
    has = [k for k in ("example", "network") if k in prob]
    if len(has) != 1:
        raise InvalidArgumentError(f"{where}: [problem] needs exactly one of problem.example "
                                   f"({', '.join(_EXAMPLES)}) or problem.network")
    algorithm = ctrl.get("algorithm", "projected-gradient")
    if not isinstance(algorithm, str):
        raise InvalidArgumentError(f"{where}: controller.algorithm must be a name, got {algorithm!r}")
    from ..controllers.registry import resolve_controller_name

    algorithm = resolve_controller_name(algorithm)  # "saddle-point" is primal-dual
    step = _number(ctrl, "controller", "step_size", where)
    options = {k: ctrl[k] for k in ("dual_step_size", "penalty_weight", "on_infeasible", "solver")
               if k in ctrl}
    for k in ("dual_step_size", "penalty_weight"):
        _number(ctrl, "controller", k, where)
    outputs = prob.get("outputs", "all")
    if outputs not in _OUTPUTS:
        raise InvalidArgumentError(f"{where}: problem.outputs must be one of {', '.join(_OUTPUTS)}, "
                                   f"got {outputs!r}")
    if "example" in prob:
        return _example(cfg, algorithm, step, options, outputs)
    from ..grid.cli import _prepare

    def say(name: str) -> str:
        section = "controller" if name in _SECTIONS["controller"] else "problem"
        return f"{section}.{name}"

    kwargs = {k: v for k, v in prob.items() if k not in ("network", "outputs")}
    kwargs.update(options, algorithm=algorithm)
    if step is not None:
        kwargs["step_size"] = step
    prep = _named(where, "[problem]", lambda: _prepare(prob["network"], say=say, **kwargs))
    if outputs == "units":
        limits = {k: prob[k] for k in ("v_min", "v_max", "max_loading", "facets") if k in prob}
        return _on_units(where, prep.plant, algorithm, step, options, limits)
    return prep.controller.problem, prep.plant, prep.controller


def _example(cfg: OnlineConfig, algorithm: str, step: Any, options: dict[str, Any],
             outputs: str) -> tuple[Any, Any, Any]:
    """(problem, plant, controller) of problem.example."""
    where, prob = cfg.path, cfg.data["problem"]
    name = prob["example"]
    if name not in _EXAMPLES:
        raise InvalidArgumentError(f"{where}: problem.example must be one of {', '.join(_EXAMPLES)}, "
                                   f"got {name!r}")
    allowed = _DEMO_KEYS if name == "sunspec-demo" else set()
    extra = sorted(set(prob) - {"example"} - allowed)
    if extra:
        raise InvalidArgumentError(f"{where}: problem.{extra[0]} does not apply to problem.example "
                                   f"= {name!r}" + (f" (keys: {', '.join(sorted(allowed))})"
                                                    if allowed else ""))
    from ..controllers import controller_class, controller_names

    if algorithm not in controller_names():
        raise InvalidArgumentError(f"{where}: controller.algorithm must be one of "
                                   f"{', '.join(controller_names())}, got {algorithm!r}")
    if name == "sunspec-demo":
        return _sunspec_demo(where, prob, algorithm, step, options, outputs)
    if outputs != "all":
        raise InvalidArgumentError(f"{where}: problem.outputs = {outputs!r} applies to grid "
                                   "problems (problem.network, problem.example = 'sunspec-demo')")
    from ..examples import haberle2021

    ex = haberle2021.make()
    cls = controller_class(algorithm)
    controller = _named(where, "[controller]",
                        lambda: cls(ex.problem, 0.1 if step is None else step, **options))
    return ex.problem, ex.plant, controller


def _sunspec_demo(where: str, prob: Mapping[str, Any], algorithm: str, step: Any,
                  options: dict[str, Any], outputs: str) -> tuple[Any, Any, Any]:
    """The demo fleet's grid (:func:`feedbackopt.devices.demo.demo_plant`) as the model."""
    v_max = _number(prob, "problem", "v_max", where)
    engine = prob.get("engine", "power-grid-model")
    if not isinstance(engine, str):
        raise InvalidArgumentError(f"{where}: problem.engine must be a name, got {engine!r}")
    from ..devices.demo import demo_plant

    plant = _named(where, "problem.engine", lambda: demo_plant(
        v_max=1.028 if v_max is None else float(v_max), engine=engine))
    if outputs == "units":
        return _on_units(where, plant, algorithm, step, options, {})
    from ..grid.problems import grid_problem

    problem = grid_problem(plant)
    from ..controllers import controller_class

    cls = controller_class(algorithm)
    default: Any = "auto" if algorithm == "projected-gradient" else 0.5
    controller = _named(where, "[controller]", lambda: cls(
        problem, default if step is None else step, **options))
    return problem, plant, controller


def _on_units(where: str, plant: Any, algorithm: str, step: Any, options: dict[str, Any],
              limits: dict[str, Any]) -> tuple[Any, Any, Any]:
    """The problem on the voltages at the units' buses (:func:`~feedbackopt.grid.measured.
    measured_problem`), the reduced plant and a controller with the rows' sensitivity."""
    from ..controllers import controller_class
    from ..grid.measured import measured_problem

    buses = plant.units["bus"].to_numpy(dtype=np.int64)
    rows = np.arange(plant.n_outputs)[plant.voltage_slice][buses]
    view, problem = _named(where, "[problem]", lambda: measured_problem(plant, rows, **limits))
    cls = controller_class(algorithm)
    default: Any = "auto" if algorithm == "projected-gradient" else 0.5
    controller = _named(where, "[controller]", lambda: cls(
        problem, default if step is None else step, sensitivity=view.jacobian, **options))
    return problem, view, controller


def _endpoint(cfg: OnlineConfig, role: str, plant: Any, problem: Any, shared: dict[str, Any]) -> Any:
    where = cfg.path
    table = cfg.data.get(role, {"type": "plant"})
    kind = table.get("type", "plant")
    if kind == "plant":
        extra = sorted(set(table) - {"type"})
        if extra:
            raise InvalidArgumentError(f"{where}: {role}.{extra[0]} is not a key of {role}.type = 'plant'")
        if "plantio" not in shared:
            from .protocols import PlantIO

            shared["plantio"] = PlantIO(plant)
        return shared["plantio"]
    try:
        from .. import devices  # type: ignore[attr-defined]
    except ImportError:
        raise InvalidArgumentError(f"{where}: {role}.type = {kind!r} needs feedbackopt.devices, which "
                                   "is not available (only 'plant' is)") from None
    make = getattr(devices, "from_config", None)
    if not callable(make):
        raise InvalidArgumentError(f"{where}: {role}.type must be 'plant' (feedbackopt.devices has no "
                                   "from_config)")
    return _named(where, f"[{role}]", lambda: make(dict(table), role=role, problem=problem,
                                                  shared=shared))


def _u0(run: Mapping[str, Any], plant: Any, problem: Any, where: str) -> Any:
    if "u0" in run:
        u0 = run["u0"]
        if not isinstance(u0, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                               for v in u0):
            raise InvalidArgumentError(f"{where}: run.u0 must be a list of numbers, got {u0!r}")
        return np.asarray(u0, dtype=np.float64)
    initial = getattr(plant, "initial_input", None)
    if initial is None:  # a plant reduced to its measured outputs: the full plant's
        initial = getattr(getattr(plant, "plant", None), "initial_input", None)
    if callable(initial):
        return np.asarray(initial(), dtype=np.float64)
    return problem.input_set.project(np.zeros(problem.n_inputs))


def build(cfg: OnlineConfig, *, resume_from: str | None = None) -> tuple[Any, dict[str, Any]]:
    """The :class:`~feedbackopt.online.Runner` a configuration describes, and its run arguments.

    Parameters
    ----------
    cfg : OnlineConfig
        From :func:`load_config` (or the configuration a log stores).
    resume_from : str, optional
        A log to resume (:func:`~feedbackopt.online.resume`) instead of starting afresh.

    Returns
    -------
    (Runner, dict)
        The runner and the keywords of :meth:`~feedbackopt.online.Runner.run`
        (``n_steps``, ``until``) plus ``dashboard_port`` (or None).
    """
    from .clocks import SimulatedClock, WallClock
    from .runner import Runner

    where, run = cfg.path, cfg.data["run"]
    clock_name = run.get("clock", "wall")
    if clock_name not in ("wall", "simulated"):
        raise InvalidArgumentError(f"{where}: run.clock must be 'wall' or 'simulated', got {clock_name!r}")
    clock = WallClock() if clock_name == "wall" else SimulatedClock()
    options: dict[str, Any] = {"clock": clock, "meta": {"config": cfg.data, "config_path": cfg.path}}
    for key, integer in (("period", False), ("read_timeout", False), ("hold_periods", True),
                         ("max_faulty_ticks", True)):
        value = _number(run, "run", key, where, integer=integer)
        if value is not None:
            options[key] = value
    for key in ("tol", "clip_tol"):
        value = _number(run, "run", key, where, positive=False)
        if value is not None:
            options[key] = value
    for key in ("missing", "write_initial", "fsync"):
        if key in run:
            options[key] = run[key]
    if "output_bounds" in run:
        ob = run["output_bounds"]
        if not (isinstance(ob, list) and len(ob) == 2):
            raise InvalidArgumentError(f"{where}: run.output_bounds must be [lower, upper], got {ob!r}")
        options["output_bounds"] = tuple(ob)
    log = run.get("log")
    if log is not None and not isinstance(log, str):
        raise InvalidArgumentError(f"{where}: run.log must be a directory name, got {log!r}")
    arguments = {"n_steps": _number(run, "run", "n_steps", where, integer=True, positive=False),
                 "until": _number(run, "run", "until", where, positive=False),
                 "dashboard_port": _number(cfg.data.get("dashboard", {}), "dashboard", "port", where,
                                           integer=True, positive=False)}
    # [run] checked above, before the endpoints connect to any device
    problem, plant, controller = _problem(cfg)
    shared: dict[str, Any] = {"clock": clock.now}  # devices time their rate limit and staleness
    source = _endpoint(cfg, "source", plant, problem, shared)
    sink = _endpoint(cfg, "sink", plant, problem, shared)
    if resume_from is not None:
        from ._resume import resume

        options.pop("period", None)
        runner = _named(where, "[run]", lambda: resume(resume_from, controller, source, sink,
                                                       **options))
    else:
        options["log"] = log
        u0 = _u0(run, plant, problem, where)
        runner = _named(where, "[run]", lambda: Runner(controller, source, sink, u0=u0, **options))
    return runner, arguments
