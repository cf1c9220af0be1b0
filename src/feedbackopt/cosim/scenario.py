"""A mosaik world: a SimBench LV grid on mosaik-pandapower-2, profiles from mosaik-csv, our controller.

Nothing in the grid is ours. mosaik-pandapower-2 runs pandapower's power flow on
SimBench's ``1-LV-rural1--0-sw`` (shipped as pandapower JSON in ``data/``); mosaik-csv
replays a day of SimBench load and PV profiles (``data/lv_rural1_profiles.csv``, the
day of the year's largest net injection, 15-minute rows) into the grid's buses; the
:class:`~feedbackopt.cosim.mosaik.ControllerSimulator` reads the bus voltages and
line loadings the grid simulator reports and sends the P and Q set-points of two PV
inverters (sgens 0 and 1) back to their buses. The controlled inverters' available
power is constant over a run (the P bound of the controller's problem, column
``P_avail_sgen<i>`` of the profiles); the loads and the other PV follow the profiles.

The controller's problem is :func:`feedbackopt.grid.grid_problem` on a
:class:`~feedbackopt.grid.GridPlant` of the same net at one row of the profiles, kept
to the outputs the grid simulator reports (mosaik-pandapower-2 has no transformer
model, so the transformer loading is not among them): see :func:`model_plant` and
:class:`MeasuredOutputs`.
"""

from __future__ import annotations

import copy
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from ..errors import InvalidArgumentError
from ..grid.measured import MeasuredOutputs, measured_problem

FloatArray = NDArray[np.float64]

__all__ = ["CODE", "CONTROLLED", "DATA_DIR", "load_net", "read_profiles", "write_scenario_data",
           "model_plant", "grid_net", "peak_row", "scenario_problem", "scenario_controller", "run_world",
           "WorldRun"]

#: the SimBench code of the grid
CODE = "1-LV-rural1--0-sw"
#: the sgens whose inverters the controller drives
CONTROLLED = (0, 1)
#: where the shipped net and profiles are
DATA_DIR = Path(__file__).parent / "data"
NET_FILE = DATA_DIR / "lv_rural1.json"
PROFILES_FILE = DATA_DIR / "lv_rural1_profiles.csv"
#: the first line of the profiles file: mosaik-csv's model name
PROFILE_MODEL = "Profiles"


def write_scenario_data(directory: str | Path = DATA_DIR, *, code: str = CODE,
                        controlled: tuple[int, ...] = CONTROLLED) -> tuple[Path, Path]:
    """Write the SimBench net and one day of its profiles in mosaik-csv's format (needs simbench).

    The day is the one holding the 15-minute step with the largest PV generation minus
    load. Columns: ``P_load_bus<b>``, ``Q_load_bus<b>`` (MW, Mvar; the loads of bus b
    summed), ``P_pv_bus<b>`` (the uncontrolled PV of bus b) and ``P_avail_sgen<i>`` (the
    available power of each controlled sgen i).

    Parameters
    ----------
    directory : str or Path
        Where to write ``lv_rural1.json`` and ``lv_rural1_profiles.csv``.
    code : str
        The SimBench code.
    controlled : tuple of int
        The sgens the controller drives (their PV gets ``P_avail`` columns).

    Returns
    -------
    net_path, profiles_path : Path
    """
    import pandapower as pp
    import simbench as sb

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    net = sb.get_simbench_net(code)
    prof = sb.get_absolute_values(net, profiles_instead_of_study_cases=True)
    pv, pl, ql = prof[("sgen", "p_mw")], prof[("load", "p_mw")], prof[("load", "q_mvar")]
    peak = int((pv.sum(axis=1) - pl.sum(axis=1)).to_numpy().argmax())
    rows = slice(peak // 96 * 96, peak // 96 * 96 + 96)
    start = pd.Timestamp("2016-01-01") + pd.Timedelta(minutes=15 * (peak // 96 * 96))
    index = pd.date_range(start, periods=96, freq="15min", name="Date")
    cols: dict[str, FloatArray] = {}
    for b in sorted(set(net.load.bus)):
        sel = net.load.index[net.load.bus == b]
        cols[f"P_load_bus{b}"] = pl.iloc[rows][sel].sum(axis=1).to_numpy()
        cols[f"Q_load_bus{b}"] = ql.iloc[rows][sel].sum(axis=1).to_numpy()
    free = net.sgen.index[~net.sgen.index.isin(controlled)]
    for b in sorted(set(net.sgen.bus[free])):
        sel = free[net.sgen.bus[free] == b]
        cols[f"P_pv_bus{b}"] = pv.iloc[rows][sel].sum(axis=1).to_numpy()
    for i in controlled:
        cols[f"P_avail_sgen{i}"] = pv.iloc[rows][i].to_numpy()
    frame = pd.DataFrame(cols, index=index)
    net_path, csv_path = out / "lv_rural1.json", out / "lv_rural1_profiles.csv"
    net.profiles = {}  # the day's values are in the CSV; the year's would be 7 MB
    pp.to_json(net, str(net_path))
    with open(csv_path, "w") as f:
        f.write(PROFILE_MODEL + "\n")
        frame.to_csv(f, float_format="%.10g", date_format="%Y-%m-%d %H:%M:%S")
    return net_path, csv_path


def load_net(path: str | Path = NET_FILE) -> Any:
    """The scenario's pandapower net (SimBench ``1-LV-rural1--0-sw``).

    Parameters
    ----------
    path : str or Path
        A pandapower JSON file (default: the shipped one).

    Returns
    -------
    pandapowerNet
    """
    import pandapower as pp

    return pp.from_json(str(path))


def read_profiles(path: str | Path = PROFILES_FILE) -> pd.DataFrame:
    """The profiles file as a DataFrame (index: time stamps), as mosaik-csv reads it.

    Parameters
    ----------
    path : str or Path
        A profiles file in mosaik-csv's format (default: the shipped one).

    Returns
    -------
    pandas.DataFrame
    """
    return pd.read_csv(path, index_col=0, parse_dates=True, header=1)


def model_plant(net: Any, row: pd.Series, *, controlled: tuple[int, ...] = CONTROLLED,
                v_max: float | None = None, engine: str = "pandapower",
                power_unit: str = "MW", **engine_options: Any) -> Any:
    """A :class:`~feedbackopt.grid.GridPlant` of ``net`` at one row of the profiles (MW, Mvar).

    The net's loads become one load per bus and its uncontrolled PV one fixed sgen per
    bus, at the row's values (what the mosaik grid gets through its buses); the
    controlled sgens keep their rating ``sn_mva`` and get ``max_p_mw`` = the row's
    ``P_avail_sgen<i>``.

    Parameters
    ----------
    net : pandapowerNet
        The scenario's net (:func:`load_net`).
    row : pandas.Series
        One row of :func:`read_profiles`.
    controlled : tuple of int
        The controlled sgens (each needs a ``P_avail_sgen<i>`` entry in ``row``).
    v_max : float, optional
        Replaces every bus's upper voltage limit (pu).
    engine : str
        The power-flow engine.
    power_unit : str
        The plant's unit (MW, mosaik-pandapower-2's, by default).
    **engine_options
        Passed to the engine (``tolerance_mva=1e-8`` is mosaik-pandapower-2's, pandapower's
        default).

    Returns
    -------
    GridPlant
    """
    import pandapower as pp

    from ..grid import GridPlant

    model = copy.deepcopy(net)
    model.load.drop(model.load.index, inplace=True)
    free = model.sgen.index[~model.sgen.index.isin(controlled)]
    model.sgen.drop(free, inplace=True)
    for col, value in row.items():
        name = str(col)
        if name.startswith("P_load_bus"):
            b = int(name.removeprefix("P_load_bus"))
            pp.create_load(model, b, p_mw=float(value), q_mvar=float(row[f"Q_load_bus{b}"]))
        elif name.startswith("P_pv_bus"):
            pp.create_sgen(model, int(name.removeprefix("P_pv_bus")), p_mw=float(value),
                           controllable=False)
    for i in controlled:
        avail = float(row[f"P_avail_sgen{i}"])
        model.sgen.loc[i, ["p_mw", "max_p_mw", "min_p_mw", "controllable"]] = [avail, avail, 0.0,
                                                                              True]
    if v_max is not None:
        model.bus["max_vm_pu"] = float(v_max)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*not controlled.*")
        return GridPlant(model, engine=engine, power_unit=power_unit,  # type: ignore[arg-type]
                         **engine_options)


def grid_net(net: Any, *, tolerance_mva: float | None = None) -> Any:
    """The net as the mosaik grid gets it: every load and sgen out of service.

    mosaik-pandapower-2 adds a load and an sgen to every bus; the profiles and the
    controller drive those through the bus attributes ``P_load[MW]``,
    ``Q_load[MVar]``, ``P_gen[MW]`` and ``Q_gen[MVar]``.

    Parameters
    ----------
    net : pandapowerNet
        The scenario's net (left unchanged: a copy is returned).
    tolerance_mva : float, optional
        The power flow's mismatch tolerance, through pandapower's ``user_pf_options`` of
        the net (the grid simulator calls ``runpp`` with pandapower's default, 1e-8 MVA).

    Returns
    -------
    pandapowerNet
    """
    import pandapower as pp

    out = copy.deepcopy(net)
    if tolerance_mva is not None:
        pp.set_user_pf_options(out, tolerance_mva=float(tolerance_mva))
    out.load["in_service"] = False
    out.sgen["in_service"] = False
    return out


def peak_row(profiles: pd.DataFrame) -> int:
    """Position of the row with the largest PV generation (controlled and not) minus load.

    Parameters
    ----------
    profiles : pandas.DataFrame
        From :func:`read_profiles`.

    Returns
    -------
    int
    """
    injection = (profiles.filter(like="P_pv").sum(axis=1)
                 + profiles.filter(like="P_avail").sum(axis=1)
                 - profiles.filter(like="P_load").sum(axis=1))
    return int(np.argmax(injection.to_numpy()))


def scenario_problem(*, profiles: str | Path = PROFILES_FILE, row: int | None = None,
                     v_max: float = 1.028,
                     tolerance_mva: float | None = None) -> tuple[Any, MeasuredOutputs, Any,
                                                                  FloatArray, FloatArray]:
    """The controller's side of the scenario at one row of the profiles.

    Parameters
    ----------
    profiles : str or Path
        The profiles file.
    row : int, optional
        Which row (position) of it; default :func:`peak_row`, the largest injection.
    v_max : float
        Upper voltage limit of every bus (pu).
    tolerance_mva : float, optional
        The model's power-flow tolerance (pandapower's default without it).

    Returns
    -------
    plant : GridPlant
        :func:`model_plant` at row ``row`` (MW, Mvar) with the upper voltage limit ``v_max``.
    view : MeasuredOutputs
        Its bus voltages and line loadings: what mosaik-pandapower-2 reports.
    problem : Problem
        :func:`~feedbackopt.grid.measured.measured_problem` on them.
    u0 : ndarray
        The plant's initial input (no curtailment, no reactive power).
    jacobian : ndarray
        The sensitivity of the measured outputs at ``u0`` (a constant model, as in the field).
    """
    net = load_net()
    table = read_profiles(profiles)
    if row is None:
        row = peak_row(table)
    if isinstance(row, bool) or not isinstance(row, int) or not -len(table) <= row < len(table):
        raise InvalidArgumentError(f"row must be an int index of the {len(table)} profile rows, "
                                   f"got {row!r}")
    options: dict[str, Any] = {} if tolerance_mva is None else {"tolerance_mva": float(tolerance_mva)}
    plant = model_plant(net, table.iloc[row], v_max=v_max, **options)
    rows = np.r_[np.arange(plant.n_buses), plant.n_buses + np.arange(plant.n_lines)]
    view, problem = measured_problem(plant, rows)
    u0 = plant.initial_input()
    return plant, view, problem, u0, np.asarray(view.jacobian(u0), dtype=float)


def scenario_controller(*, step_size: float = 0.5, profiles: str | Path = PROFILES_FILE,
                        row: int | None = None, v_max: float = 1.028,
                        tolerance_mva: float | None = None) -> tuple[Any, FloatArray]:
    """``(ProjectedGradient, u0)`` for the scenario: the factory a controller simulator in its
    own process calls (``factory="feedbackopt.cosim.scenario:scenario_controller"``).

    Parameters
    ----------
    step_size : float
        alpha of eq. (6).
    profiles, row, v_max, tolerance_mva
        As for :func:`scenario_problem`.

    Returns
    -------
    controller : ProjectedGradient
        With the constant sensitivity at ``u0``.
    u0 : ndarray
        The initial set-points.
    """
    from ..controllers import ProjectedGradient

    _, _, problem, u0, jac = scenario_problem(profiles=profiles, row=row, v_max=v_max,
                                              tolerance_mva=tolerance_mva)
    return ProjectedGradient(problem, step_size, sensitivity=jac), u0


@dataclass
class WorldRun:
    """What a mosaik run of the scenario left.

    Attributes
    ----------
    history : dict
        The controller's record (:meth:`ControllerSimulator.get_history`).
    vm : pandas.DataFrame
        The grid simulator's bus voltages (pu), one row per grid step, one column per bus.
    loading : pandas.DataFrame
        Its line loadings (percent), likewise.
    """

    history: dict[str, list[Any]]
    vm: pd.DataFrame
    loading: pd.DataFrame


def _table(record: dict[int, Any], attr: str) -> pd.DataFrame:
    rows = {t: {src.rsplit(".", 1)[-1]: v for src, v in data[attr].items()}
            for t, data in record.items()}
    return pd.DataFrame.from_dict(rows, orient="index").sort_index()


def _wire(world: Any, *, grid: Any, csv: Any, ctrl: Any, collector: Any, view: MeasuredOutputs,
          columns: Any, buses: list[int], u0: FloatArray) -> None:
    """Connect profiles -> grid, grid -> controller, controller -> grid (time-shifted, from
    ``u0``) and grid -> recorder."""
    m = len(buses)
    ents = {e.eid: e for e in grid.children}
    for col in columns:
        for prefix, attr in (("P_load_bus", "P_load[MW]"), ("Q_load_bus", "Q_load[MVar]"),
                             ("P_pv_bus", "P_gen[MW]")):
            if col.startswith(prefix):
                world.connect(csv, ents[f"Bus-{col.removeprefix(prefix)}"], (col, attr))
    for lab in view.labels:
        name, idx = lab[:-1].split("[")
        src, attr = ((ents[f"Bus-{idx}"], "Vm[pu]") if name == "vm"
                     else (ents[f"Line-{idx}"], "loading[%]"))
        world.connect(src, ctrl, (attr, lab))
    for k, b in enumerate(buses):
        world.connect(ctrl, ents[f"Bus-{b}"], (f"p[{k}]", "P_gen[MW]"),
                      (f"q[{k}]", "Q_gen[MVar]"), time_shifted=True,
                      initial_data={f"p[{k}]": float(u0[k]), f"q[{k}]": float(u0[m + k])})
    for e in grid.children:
        if e.type == "Bus":
            world.connect(e, collector, "Vm[pu]")
        elif e.type == "Line":
            world.connect(e, collector, "loading[%]")


def run_world(*, controller: Any = None, u0: ArrayLike, view: MeasuredOutputs, net: Any,
              profiles: str | Path = PROFILES_FILE, until: int, period: int = 60,
              sim_start: str | None = None, controlled: tuple[int, ...] = CONTROLLED,
              tolerance_mva: float | None = None, starter: dict[str, str] | None = None,
              factory: str | None = None, factory_args: dict[str, Any] | None = None,
              start_timeout: float = 60.0) -> WorldRun:
    """Run the world for ``until`` seconds and return what it recorded.

    The grid, the profiles and the recorder run in-process; the controller too, unless
    ``starter`` says otherwise.

    Parameters
    ----------
    controller : Controller, optional
        With its sensitivity set; its problem's outputs are ``view``'s labels (in-process).
    u0 : array_like
        The set-points before the first measurement.
    view : MeasuredOutputs
        Which outputs the controller reads (bus voltages ``vm[b]`` and line loadings
        ``line_loading[i]`` of the model plant).
    net : pandapowerNet
        The scenario's net (:func:`load_net`); the grid gets :func:`grid_net` of it.
    profiles : path
        The mosaik-csv file.
    until, period : int
        Simulated seconds, and the controller's and the grid's step (s).
    sim_start : str, optional
        The profiles' time stamp to start at (default: that of :func:`peak_row`, the row the
        controller's model is built at by default).
    controlled : tuple of int
        The controlled sgens, in the order of the plant's units.
    tolerance_mva : float, optional
        The grid's power-flow tolerance (see :func:`grid_net`).
    starter : dict, optional
        mosaik's starter of the controller simulator: ``{"cmd": "%(python)s -m
        feedbackopt.cosim %(addr)s"}`` (mosaik starts it as a process and it connects back to
        127.0.0.1), ``{"connect": "127.0.0.1:PORT"}`` (it runs already, started with
        ``python -m feedbackopt.cosim 127.0.0.1:PORT --remote``), or the default
        ``{"python": "feedbackopt.cosim.mosaik:ControllerSimulator"}`` (in-process).
    factory, factory_args : str, dict, optional
        Instead of ``controller``: the ``"module:function"`` that builds ``(controller, u0)``
        in the simulator's process, and its keywords (JSON values), e.g.
        :func:`scenario_controller`.
    start_timeout : float
        Seconds mosaik waits for a simulator process to connect.

    Returns
    -------
    WorldRun
        The controller's history and the grid simulator's voltages and loadings.
    """
    import mosaik

    u0 = np.asarray(u0, dtype=float)
    if sim_start is None:
        table = read_profiles(profiles)
        sim_start = str(table.index[peak_row(table)])
    sim_config: dict[str, Any] = {
        "Grid": {"python": "mosaik_components.pandapower:Simulator"},
        "CSV": {"python": "mosaik_csv:CSV"},
        "Controller": dict(starter or {"python": "feedbackopt.cosim.mosaik:ControllerSimulator"}),
        "Collector": {"python": "mosaik.basic_simulators:OutputSimulator"},
    }
    m = len(controlled)
    outputs = [f"p[{k}]" for k in range(m)] + [f"q[{k}]" for k in range(m)]
    buses = [int(b) for b in net.sgen.bus[list(controlled)]]
    if len(set(buses)) != len(buses):
        raise InvalidArgumentError("two controlled sgens share a bus; give one per bus")
    if (controller is None) == (factory is None):
        raise InvalidArgumentError("give either controller= (in-process) or factory=")
    made = ({"controller": controller, "u0": u0} if factory is None
            else {"factory": factory, "factory_args": dict(factory_args or {})})
    with mosaik.World(sim_config, skip_greetings=True,  # type: ignore[arg-type]
                      mosaik_config={"start_timeout": float(start_timeout)}) as world:
        grid = world.start("Grid", step_size=period).Grid(net=grid_net(net, tolerance_mva=tolerance_mva))
        csv = world.start("CSV", sim_start=sim_start, datafile=str(profiles)).Profiles.create(1)[0]
        ctrl_sim = world.start("Controller", step_size=period, inputs=view.labels,
                               outputs=outputs, **made,
                               input_scale={lab: 0.01 for lab in view.labels
                                            if lab.startswith("line_loading")})
        ctrl = ctrl_sim.Controller()
        collector_sim = world.start("Collector")
        collector = collector_sim.Dict()
        _wire(world, grid=grid, csv=csv, ctrl=ctrl, collector=collector, view=view,
              columns=read_profiles(profiles).columns, buses=buses, u0=u0)
        world.run(until=until, print_progress=False)
        history = ctrl_sim.get_history()
        record = collector_sim.get_dict(collector.eid)
    return WorldRun(history=history, vm=_table(record, "Vm[pu]"),
                    loading=_table(record, "loading[%]"))
