"""The networks the grid layer is checked on: name -> a function building the pandapower net.

Importable by any test (``from grid_nets import NETS, build_net``); the coverage walk
(``tests/test_grid_coverage.py``), the engine parity test and
``benchmarks/grid_coverage_table.py`` read the same list. The walk's closed loop
(:func:`closed_loop`) and its finite-difference check (:func:`fd_check`) live here too.

* Every SimBench grid code of the LV, MV and MVLV families, scenario 0, with switches
  (``-sw``), the ``all`` LV subnets included, as ``simbench.collect_all_simbench_codes``
  lists them.
* The distribution grids of ``pandapower.networks``. A net without an in-service
  sgen gets PV added by :func:`add_pv` (the name says ``+pv``). :data:`SKIPPED` lists
  the functions left out and why.

:func:`build_net` builds each net once per process (and keeps a pickle under the
temporary directory, keyed by the library versions, so that later processes skip the
slow SimBench CSV extraction); every call returns a fresh copy.
"""

from __future__ import annotations

import copy
import os
import pickle
import tempfile
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["NETS", "INFO", "SKIPPED", "FdReport", "NetInfo", "add_pv", "build_net",
           "build_simbench", "fd_check", "fd_voltage_move", "fd_columns", "line_end_loadings",
           "simbench_codes", "net_names"]


def simbench_codes() -> list[str]:
    """SimBench codes of the LV, MV and MVLV families, scenario 0, with switches (26 codes)."""
    import simbench as sb

    codes = []
    for code in sb.collect_all_simbench_codes():
        parts = code.split("-")
        if parts[1] in ("LV", "MV", "MVLV") and parts[-2] == "0" and parts[-1] == "sw":
            codes.append(code)
    return codes


def add_pv(net: Any, *, ratio: float = 1.5, max_units: int = 60, rating: float = 1.1) -> Any:
    """Add rooftop PV to a net that has none: sgens at (up to ``max_units``) load buses.

    The load buses (sorted by index) are thinned evenly to at most ``max_units``; each
    gets an sgen of ``p_mw`` proportional to its load, all together ``ratio`` times the
    net's total load, with ``sn_mva = rating * p_mw`` (room for reactive power).

    Parameters
    ----------
    net : pandapowerNet
        Changed in place and returned.
    ratio : float
        Total PV power over total load.
    max_units : int
        Largest number of sgens added.
    rating : float
        Inverter rating over PV power.

    Returns
    -------
    pandapowerNet
    """
    import pandapower as pp

    load = net.load[net.load["in_service"]]
    if len(load) == 0 and "asymmetric_load" in net and len(net.asymmetric_load):
        asym = net.asymmetric_load[net.asymmetric_load["in_service"]]
        load = asym.assign(p_mw=asym[["p_a_mw", "p_b_mw", "p_c_mw"]].sum(axis=1))
    if len(load) == 0:
        raise ValueError("the net has no in-service load to put PV next to")
    per_bus = (load["p_mw"] * load["scaling"]).groupby(load["bus"]).sum()
    per_bus = per_bus[per_bus > 0].sort_index()
    buses = per_bus.index.to_numpy()
    if buses.size > max_units:
        buses = buses[np.linspace(0, buses.size - 1, max_units).round().astype(int)]
    share = per_bus.loc[buses].to_numpy()
    p = ratio * float(per_bus.sum()) * share / share.sum()
    for b, pk in zip(buses, p, strict=True):
        pp.create_sgen(net, int(b), p_mw=float(pk), q_mvar=0.0, sn_mva=float(rating * pk),
                       type="PV", name=f"added PV at bus {int(b)}")
    return net


def _simbench(code: str) -> Any:
    import simbench as sb

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        net = sb.get_simbench_net(code)
    net.profiles = {}  # the walk runs scenario 0's base case; profiles are the day's business
    return net


def _pn(func: str, *, pv: bool = False, **kwargs: Any) -> Any:
    import pandapower.networks as pn

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        net = getattr(pn, func)(**kwargs)
    return add_pv(net) if pv else net


@dataclass(frozen=True)
class NetInfo:
    """What the walk knows about a net before building it.

    Attributes
    ----------
    family : str
        "simbench-lv", "simbench-mv", "simbench-mvlv" or "pandapower".
    large : bool
        Thousands of buses: marked slow, fewer steps, FD on a few columns only.
    note : str
        What is special about it (topology, added PV).
    """

    family: str
    large: bool = False
    note: str = ""


NETS: dict[str, Callable[[], Any]] = {}
INFO: dict[str, NetInfo] = {}


def _register(name: str, build: Callable[[], Any], info: NetInfo) -> None:
    NETS[name] = build
    INFO[name] = info


def _register_all() -> None:
    try:
        codes = simbench_codes()
    except ImportError:
        codes = []
    for code in codes:
        family = "simbench-" + code.split("-")[1].lower()
        large = "-all-" in code
        _register(code, partial(_simbench, code), NetInfo(
            family, large, "MV + all its LV grids" if large else ""))
    pandapower_nets: list[tuple[str, Callable[[], Any], NetInfo]] = [
        ("case33bw+pv", partial(_pn, "case33bw", pv=True),
         NetInfo("pandapower", note="5 out-of-service tie lines")),
        ("cigre_lv+pv", partial(_pn, "create_cigre_network_lv", pv=True),
         NetInfo("pandapower", note="3 closed bus-bus switches (fused buses), 3 feeders")),
        ("cigre_mv_pv_wind", partial(_pn, "create_cigre_network_mv", with_der="pv_wind"),
         NetInfo("pandapower", note="open line switches")),
        ("cigre_mv_all", partial(_pn, "create_cigre_network_mv", with_der="all"),
         NetInfo("pandapower", note="storage (fixed: not controllable), open switches")),
        ("mv_oberrhein", partial(_pn, "mv_oberrhein"),
         NetInfo("pandapower", note="2 ext_grids, sgen scaling = 0 (load case): Q only")),
        ("mv_oberrhein_generation", partial(_pn, "mv_oberrhein", scenario="generation"),
         NetInfo("pandapower", note="2 ext_grids, sgen scaling = 0.8")),
        ("lv_schutterwald+pv", partial(_pn, "lv_schutterwald", pv=True),
         NetInfo("pandapower", large=True, note="14 separate LV grids, 14 ext_grids")),
        ("synthetic_voltage_control_lv", partial(_pn, "create_synthetic_voltage_control_lv_network"),
         NetInfo("pandapower")),
        ("example_simple", partial(_pn, "example_simple"),
         NetInfo("pandapower", note="gen (PV bus), shunt, bus-bus switches")),
        ("example_multivoltage", partial(_pn, "example_multivoltage"),
         NetInfo("pandapower", note="trafo3w, gen, shunt, xward, impedance, 30 bus-bus switches")),
        ("simple_four_bus_system", partial(_pn, "simple_four_bus_system"), NetInfo("pandapower")),
        ("simple_mv_open_ring_net+pv", partial(_pn, "simple_mv_open_ring_net", pv=True),
         NetInfo("pandapower", note="open ring")),
        ("four_loads_with_branches_out+pv", partial(_pn, "four_loads_with_branches_out", pv=True),
         NetInfo("pandapower")),
        ("panda_four_load_branch+pv", partial(_pn, "panda_four_load_branch", pv=True),
         NetInfo("pandapower")),
        ("dickert_lv+pv", partial(_pn, "create_dickert_lv_network", pv=True, feeders_range="long",
                                  linetype="C&OHL", customer="multiple", case="average"),
         NetInfo("pandapower", note="dickert long cable & overhead feeders")),
        ("ieee_european_lv+pv", partial(_pn, "ieee_european_lv_asymmetric", pv=True),
         NetInfo("pandapower", note="asymmetric loads (the balanced power flow sums the phases)")),
    ]
    for func in ("create_kerber_dorfnetz", "create_kerber_landnetz_freileitung_1",
                 "create_kerber_landnetz_freileitung_2", "create_kerber_landnetz_kabel_1",
                 "create_kerber_landnetz_kabel_2", "create_kerber_vorstadtnetz_kabel_1",
                 "create_kerber_vorstadtnetz_kabel_2", "kb_extrem_dorfnetz",
                 "kb_extrem_dorfnetz_trafo", "kb_extrem_landnetz_freileitung",
                 "kb_extrem_landnetz_freileitung_trafo", "kb_extrem_landnetz_kabel",
                 "kb_extrem_landnetz_kabel_trafo", "kb_extrem_vorstadtnetz_1",
                 "kb_extrem_vorstadtnetz_2", "kb_extrem_vorstadtnetz_trafo_1",
                 "kb_extrem_vorstadtnetz_trafo_2"):
        short = func.replace("create_", "")
        pandapower_nets.append((f"{short}+pv", partial(_pn, func, pv=True), NetInfo("pandapower")))
    for name, build, info in pandapower_nets:
        _register(name, build, info)


_register_all()

#: pandapower.networks functions not covered, and why
SKIPPED: dict[str, str] = {
    **{name: "transmission test case, not a distribution grid" for name in (
        "case4gs", "case5", "case6ww", "case9", "case11_iwamoto", "case14", "case24_ieee_rts",
        "case30", "case_ieee30", "case39", "case57", "case89pegase", "case118", "case145",
        "case_illinois200", "case300", "case1354pegase", "case1888rte", "case2848rte",
        "case2869pegase", "case3120sp", "case6470rte", "case6495rte", "case6515rte",
        "case9241pegase", "GBnetwork", "GBreducednetwork", "iceland",
        "create_cigre_network_hv")},
    "create_dickert_lv_feeders": "a helper that adds feeders to a given net (covered through "
                                 "create_dickert_lv_network)",
}


def build_simbench(code: str) -> Any:
    """A fresh copy of the SimBench net ``code`` (any scenario; built once per process and
    pickled on disk like :func:`build_net`), its profiles dropped.

    Parameters
    ----------
    code : str
        A SimBench grid code, e.g. ``"1-MV-rural--2-sw"``.

    Returns
    -------
    pandapowerNet
    """
    if code in NETS:
        return build_net(code)
    key = "simbench:" + code
    if key not in _MEMORY:
        file = _cache_dir() / (code.replace("/", "_") + ".pkl")
        net = None
        if file.exists():
            try:
                with file.open("rb") as fh:
                    net = pickle.load(fh)
            except Exception:  # a stale or broken cache file: rebuild
                net = None
        if net is None:
            net = _simbench(code)
            tmp = file.with_suffix(f".{os.getpid()}.tmp")
            with tmp.open("wb") as fh:
                pickle.dump(net, fh)
            tmp.replace(file)
        _MEMORY[key] = net
    return copy.deepcopy(_MEMORY[key])


def net_names(*, large: bool | None = None) -> list[str]:
    """Names of the covered nets (all, only the large ones, or only the others)."""
    return [n for n, i in INFO.items() if large is None or i.large == large]


_MEMORY: dict[str, Any] = {}


def _cache_dir() -> Path:
    import pandapower

    try:
        import simbench

        sb_version = simbench.__version__
    except ImportError:
        sb_version = "none"
    tag = f"pp{pandapower.__version__}-sb{sb_version}-v1"
    path = Path(os.environ.get("FEEDBACKOPT_NET_CACHE", tempfile.gettempdir())) / (
        f"feedbackopt-nets-{tag}")
    path.mkdir(parents=True, exist_ok=True)
    return path


def build_net(name: str) -> Any:
    """A fresh copy of the covered net ``name`` (built once per process, pickled on disk).

    Parameters
    ----------
    name : str
        A key of :data:`NETS`.

    Returns
    -------
    pandapowerNet
    """
    if name not in NETS:
        raise KeyError(f"no covered net {name!r}")
    if name not in _MEMORY:
        file = _cache_dir() / (name.replace("/", "_") + ".pkl")
        net = None
        if file.exists():
            try:
                with file.open("rb") as fh:
                    net = pickle.load(fh)
            except Exception:  # a stale or broken cache file: rebuild
                net = None
        if net is None:
            net = NETS[name]()
            tmp = file.with_suffix(f".{os.getpid()}.tmp")
            with tmp.open("wb") as fh:
                pickle.dump(net, fh)
            tmp.replace(file)
        _MEMORY[name] = net
    return copy.deepcopy(_MEMORY[name])


def fd_voltage_move(plant: Any) -> float:
    """How far (pu) a finite-difference step moves the voltages on ``plant``'s engine.

    5e-6 pu at a power-flow tolerance of 1e-10 (pu on power-grid-model, MVA on
    pandapower, about pu on its 1 MVA base) and in proportion to a looser one: a power
    flow solved to ``tol`` is jagged by about ``tol`` from run to run, and that noise over
    the step is the difference's error (on 1-MV-rural--0-sw at power-grid-model's 1e-9 pu
    a 5e-6 pu step leaves 1.4e-4 of the transformer block's largest entry, 5e-5 pu a tenth
    of that); the curvature's error (quadratic in the step) stays far below it.
    """
    engine = plant.engine
    tol = float(getattr(engine, "tolerance", getattr(engine, "tolerance_mva", 1e-10)))
    return 5e-6 * max(1.0, tol / 1e-10)


#: the closed loop of the walk: the CLI's defaults (projected gradient, step size 0.5,
#: tol 1e-6, sensitivity every step, grid_problem's defaults), at most this many steps
STEPS = {"small": 200, "large": 2}
TOL = 1e-6
STEP_SIZE = 0.5
#: tight power flows, so that finite differences through the engine resolve 1e-4 (at
#: power-grid-model's default 1e-8 pu a transformer loading of 1-MV-rural--0-sw moves by
#: 2e-3 of itself from run to run), with a margin over the floating-point floor on any CPU:
#: power-grid-model's Newton stalls at 1.6e-10 pu on 1-MVLV-urban-all, 1-MV-rural and
#: 1-MV-urban on one 2-core AMD EPYC (1e-10 failed there) and at 2.7e-10 pu on
#: 1-MVLV-urban-6.309-0-sw here, so it runs at 2e-9 pu (7x over the worst seen), with
#: 50 iterations; pandapower at 1e-10 MVA (on mv_oberrhein Newton stalls above 1e-12 MVA).
#: The finite differences scale their step with the tolerance (:func:`fd_voltage_move`).
ENGINE_OPTIONS: dict[str, dict[str, Any]] = {
    "pandapower": {"tolerance_mva": 1e-10, "max_iterations": 50},
    "power-grid-model": {"tolerance": 2e-9, "max_iterations": 50},
}
#: per-net power-grid-model tolerances that differ from ENGINE_OPTIONS (none at present)
PGM_TOLERANCE: dict[str, float] = {}


@dataclass
class WalkRun:
    """One closed-loop run of the walk.

    Attributes
    ----------
    net : pandapowerNet
        A fresh copy of the net (not the engine's).
    plant : GridPlant
    result : Result
    seconds : float
        Wall time of :func:`feedbackopt.simulate`.
    build_seconds : float
        Wall time of building the plant (the engine's first power flow included).
    """

    net: Any
    plant: Any
    result: Any
    seconds: float
    build_seconds: float

    @property
    def ms_per_step(self) -> float:
        """Wall time per controller step (power flow, sensitivity, QP, bookkeeping)."""
        return 1e3 * self.seconds / max(int(self.result.n_steps), 1)


def closed_loop(name: str, engine: str, *, n_steps: int | None = None) -> WalkRun:
    """Build the plant of ``name`` on ``engine`` and run the default problem's closed loop.

    Parameters
    ----------
    name : str
        A covered net.
    engine : str
        An engine name.
    n_steps : int, optional
        Largest number of steps (default :data:`STEPS` by size).

    Returns
    -------
    WalkRun
    """
    import time

    import feedbackopt as fo
    from feedbackopt import grid

    net = build_net(name)
    steps = n_steps if n_steps is not None else STEPS["large" if INFO[name].large else "small"]
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        options = dict(ENGINE_OPTIONS.get(engine, {}))
        if engine == "power-grid-model" and name in PGM_TOLERANCE:
            options["tolerance"] = PGM_TOLERANCE[name]
        plant = grid.GridPlant(net, engine=engine, phases=1, **options)  # balanced, every net
        problem = grid.grid_problem(plant) if steps else None
    t1 = time.perf_counter()
    if steps == 0:  # the plant only (the walk's light check of the large nets)
        return WalkRun(net, plant, None, 0.0, t1 - t0)
    ctrl = fo.ProjectedGradient(problem, STEP_SIZE, sensitivity=grid.PowerFlowSensitivity(plant))
    res = fo.simulate(plant, ctrl, plant.initial_input(), steps, tol=TOL)
    return WalkRun(net, plant, res, time.perf_counter() - t1, t1 - t0)


def line_end_loadings(plant: Any) -> tuple[np.ndarray, np.ndarray]:
    """The loading of each output line at its from end and at its to end (1.0 = 100 %), as
    the engine's last power flow reports them; the plant's line loading is their maximum.

    Read from the engine's own results (pandapower's ``res_line`` currents, the line
    output of power-grid-model), not from the linearization: each end's loading is a
    smooth function of the set-points where the maximum of the two has a kink.

    Parameters
    ----------
    plant : GridPlant
        On the pandapower or the power-grid-model engine, after a power flow.

    Returns
    -------
    (ndarray, ndarray)
        From-end and to-end loadings, in the order of the plant's line outputs.
    """
    engine = plant.engine
    if plant.engine_name == "pandapower":
        res = engine.net.res_line.loc[[int(i) for i in plant.line_labels]]
        loading = res["loading_percent"].to_numpy(float) / 100.0
        i_from, i_to = res["i_from_ka"].to_numpy(float), res["i_to_ka"].to_numpy(float)
    elif plant.engine_name == "power-grid-model":
        out = engine._last[engine._ct.line][engine._out_line]  # the engine's last output
        loading = out["loading"].astype(float)
        i_from, i_to = out["i_from"].astype(float), out["i_to"].astype(float)
    else:
        raise NotImplementedError(f"line_end_loadings: no reader for engine {plant.engine_name!r}")
    top = np.maximum(i_from, i_to)
    per_current = np.divide(loading, top, out=np.zeros_like(top), where=top > 0)
    return per_current * i_from, per_current * i_to


def fd_columns(n_inputs: int, large: bool) -> np.ndarray:
    """The input columns checked by finite differences."""
    limit = 4 if large else 40
    if n_inputs <= limit:
        return np.arange(n_inputs)
    return np.unique(np.linspace(0, n_inputs - 1, 4 if large else 16).round().astype(int))


#: a loading's difference step moves it by at most this fraction of itself, else it is cut
MOVE = 1e-3
#: the cuts of the step tried in turn (the last is taken whatever the move)
CUTS = (1.0, 10.0, 100.0, 1000.0)
#: a loading below this is a zero current to the power flow's precision (its step is not cut)
ZERO = 1e-9
#: the two ends of a line are tied (either end's derivative is right) within this, relative
TIE = 1e-9


@dataclass
class FdReport:
    """What :func:`fd_check` compared and found.

    Attributes
    ----------
    errors : dict
        Per block ("voltage", "line", "transformer"): the largest ``|analytic - FD|`` over
        the block's largest FD entry.
    entries : int
        Loading entries (row, column) compared.
    cut : int
        Of them, differenced with a cut step (the standard step moved the loading by more
        than :data:`MOVE` of itself: a current near zero, where ``|I|`` is sharply curved).
    unresolved : int
        Of those, entries where not even the smallest step kept the move below MOVE.
    switched : int
        Line entries whose worse end differs between ``u - h`` and ``u + h``: there the
        central difference of ``max(from end, to end)`` straddles its kink, and the worse
        end's own loading is what is differenced.
    tied : int
        Line entries whose two ends are equally loaded at ``u`` (within :data:`TIE`):
        either end's derivative counts.
    worst_entry : str
        Where the largest error is: output, input column, analytic and FD values.
    """

    errors: dict[str, float]
    entries: int = 0
    cut: int = 0
    unresolved: int = 0
    switched: int = 0
    tied: int = 0
    worst_entry: str = ""

    @property
    def worst(self) -> float:
        """The largest relative error over the blocks (inf when nothing was compared)."""
        return max(self.errors.values()) if self.errors else float("inf")


def fd_check(run: WalkRun, u: np.ndarray, columns: np.ndarray) -> FdReport:
    """The analytic ``dy/du`` against central differences through the engine, per block.

    Each column's step moves the voltages by about :func:`fd_voltage_move` (5e-6 pu at a
    power-flow tolerance of 1e-10, in proportion above it: well above the power flow's own
    error, below the curvature), at least 1e-4 and at most 1 times the unit's rating. On an
    engine that warm-starts (pandapower) both power flows of a difference start from the
    solution at ``u``: Newton stops at the first iterate within ``tolerance_mva``, whose
    error is then about quadratic in the distance from the start; from ``u`` it is the same
    on both sides and cancels, from the other side's solution (the order of the runs) it
    leaves an O(h) error in the difference (5e-5 of the block's largest entry on IEEE
    European LV).

    Two things make a loading non-smooth; the check differences around them instead of
    loosening its tolerance, and counts them in the report:

    * a line's loading is ``max(from end, to end)``; on a line that carries next to no
      reactive power the two ends differ only by the line's charging current, and the
      maximum switches end within a few var of ``u`` (inside the step). A line's row is
      compared with the central difference of the end the engine reports as the worse one
      at ``u``, read by :func:`line_end_loadings` (each end's loading is smooth); where
      the two ends are tied at ``u`` either end counts;
    * ``|I|`` is sharply curved where a current is near zero (curvature ``|I'|^2 / |I|``):
      where the step moves a loading by more than :data:`MOVE` of itself, that entry's
      step is cut by 10, 100, 1000 until it does not (a loading below :data:`ZERO`, a
      current that is zero to the power flow's precision, keeps its step).

    Parameters
    ----------
    run : WalkRun
        The plant (its engine is left at ``u``).
    u : ndarray
        The set-points.
    columns : ndarray of int
        The input columns checked.

    Returns
    -------
    FdReport
    """
    plant = run.plant
    if plant.n_inputs > 400:  # feeder scale: the columns from one LU, not the dense dy/du
        lin = plant.factorized_linearization(u)
        jac = np.column_stack([lin.matvec(np.eye(plant.n_inputs)[j]) for j in columns])
    else:
        jac = plant.output_jacobian(u)[:, columns].copy()
    m = plant.n_units
    size = np.maximum(np.nan_to_num(plant.units["s_inv"].to_numpy(float), nan=1e3), 1e3)
    size = size[columns % m] / plant.unit_scale
    vs = plant.voltage_slice
    sens = np.maximum(np.abs(jac[vs]).max(axis=0), 1e-300)
    h = np.clip(fd_voltage_move(plant) / sens, 1e-4 * size, size)

    return _fd_check(plant, jac, u, columns, h, bool(getattr(plant.engine, "warm_start", False)))


def _fd_check(plant: Any, jac: np.ndarray, u: np.ndarray, columns: np.ndarray,
              h: np.ndarray, recentre: bool) -> FdReport:
    """:func:`fd_check` with the analytic columns ``jac`` and the standard steps ``h``;
    ``recentre``: solve at ``u`` again before each side (a warm-starting engine)."""
    vs, ls, ts = plant.voltage_slice, plant.line_slice, plant.transformer_slice
    y0 = plant.apply(u)
    f0, t0 = line_end_loadings(plant)
    # the reader reads the plant's lines: their maximum is the plant's line loading
    assert np.allclose(np.maximum(f0, t0), y0[ls], rtol=1e-12, atol=1e-15)
    worse_from = f0 >= t0
    tied = np.abs(f0 - t0) <= TIE * np.maximum(f0, t0)
    nl = plant.n_lines

    def loadings(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The differenced loadings (each line's worse end, the transformers) and each
        line's other end, at the power flow just solved (outputs ``y``)."""
        f, t = line_end_loadings(plant)
        return (np.concatenate([np.where(worse_from, f, t), y[ts]]),
                np.where(worse_from, t, f))

    def worse_end_is_from() -> np.ndarray:
        f, t = line_end_loadings(plant)
        return f >= t

    base = loadings(y0)[0]
    n_load = base.size
    fd_v = np.empty((vs.stop - vs.start, columns.size))
    fd_l = np.empty((n_load, columns.size))
    fd_other = np.empty((nl, columns.size))
    report = FdReport({}, entries=n_load * columns.size)
    for c, j in enumerate(columns):
        todo = np.ones(n_load, dtype=bool)
        for cut in CUTS:
            e = np.zeros_like(u)
            e[j] = h[c] / cut
            if recentre:
                plant.apply(u)
            y_up = plant.apply(u + e)
            l_up, o_up = loadings(y_up)
            side_up = worse_end_is_from()
            if recentre:
                plant.apply(u)
            y_dn = plant.apply(u - e)
            l_dn, o_dn = loadings(y_dn)
            if cut == CUTS[0]:
                fd_v[:, c] = (y_up - y_dn)[vs] / (2.0 * e[j])
                report.switched += int(np.count_nonzero((side_up != worse_end_is_from()) & ~tied))
            moved = (np.abs(l_up - l_dn) > 2.0 * MOVE * base) & (base > ZERO)
            take = todo & (~moved | (cut == CUTS[-1]))
            fd_l[take, c] = (l_up - l_dn)[take] / (2.0 * e[j])
            fd_other[take[:nl], c] = (o_up - o_dn)[take[:nl]] / (2.0 * e[j])
            if cut != CUTS[0]:
                report.cut += int(np.count_nonzero(take))
            if cut == CUTS[-1]:
                report.unresolved += int(np.count_nonzero(take & moved))
            todo &= ~take
            if not todo.any():
                break
    plant.apply(u)
    report.tied = int(np.count_nonzero(tied)) * columns.size
    for block, rows, fd in (("voltage", vs, fd_v), ("line", ls, fd_l[:nl]),
                            ("transformer", ts, fd_l[nl:])):
        scale = np.abs(fd).max(initial=0.0)
        if scale == 0:
            continue
        err = np.abs(jac[rows] - fd)
        if block == "line":
            err[tied] = np.minimum(err[tied], np.abs(jac[rows][tied] - fd_other[tied]))
        report.errors[block] = float(err.max() / scale)
        if report.errors[block] == report.worst:
            r, c = np.unravel_index(int(err.argmax()), err.shape)
            report.worst_entry = (
                f"{plant.output_names()[rows.start + r]} / {plant.input_names()[columns[c]]}: "
                f"analytic {jac[rows][r, c]:.6e}, FD {fd[r, c]:.6e} (at u: y = "
                f"{y0[rows.start + r]:.6e}), scale {scale:.3e}")
    return report
