"""A day of operation: load and PV profiles, four ways to run the inverters.

Two kinds of profiles: fractions of nominal shared by every element (a
:class:`pandas.DataFrame` with ``hour``, ``pv``, ``load``: the package's synthetic
day, :func:`synthetic_day`, a clear summer day with a passing cloud for PV and a
residential load curve with morning and evening peaks, or SimBench's summed
profiles, :func:`simbench_day`), or one profile per element
(:class:`DayProfile`: a SimBench net's own load, storage and generator profiles,
:func:`simbench_profiles`, on the net built by :func:`simbench_plant`). In every
interval the loads and the available PV power change; the strategies then act
for ``steps_per_interval`` measurement steps (the controller "tracks" the moving
optimum), and the state at the end of the interval is what the metrics count:

* ``"no-control"``: every unit at its available power, no reactive power;
* ``"volt-var"``: local Volt/VAr droop Q(V), IEEE 1547-2018's default curve for
  category B (V1..V4 = 0.92, 0.98, 1.02, 1.08 pu; Q1 = +44 %, Q4 = -44 % of the
  inverter rating), with watt priority (``|q| <= sqrt(s^2 - p^2)``) and a first-order
  response (half the remaining change per step);
* ``"primal-dual"``: the projected saddle-point scheme (:class:`feedbackopt.PrimalDual`),
  its dual variable carried over from interval to interval;
* ``"projected-gradient"``: the paper's scheme (:class:`feedbackopt.ProjectedGradient`).

The two controllers are built by name through the controller registry
(:func:`feedbackopt.controllers.make_controller`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from .._threads import limit_blas_threads
from ..errors import InvalidArgumentError
from .io import is_simbench_code, load_simbench
from .plant import GridPlant
from .problems import grid_problem, voltage_loading_set

if TYPE_CHECKING:
    from matplotlib.figure import Figure

FloatArray = NDArray[np.float64]

__all__ = ["STRATEGIES", "synthetic_day", "simbench_day", "DayProfile", "is_simbench_code",
           "load_simbench",
           "simbench_plant", "simbench_profiles", "volt_var_curve", "DayResult", "simulate_day",
           "plot_day"]

STRATEGIES = ("no-control", "volt-var", "primal-dual", "projected-gradient")

#: IEEE 1547-2018 default Volt/VAr curve, category B: (V in pu, Q as a fraction of rating)
IEEE1547_B = ((0.92, 0.44), (0.98, 0.0), (1.02, 0.0), (1.08, -0.44))


def synthetic_day(n_intervals: int = 96) -> pd.DataFrame:
    """The package's synthetic day: PV availability and load, as fractions of nominal.

    Parameters
    ----------
    n_intervals : int
        Number of equal intervals in the 24 hours (96: 15 minutes).

    Returns
    -------
    pandas.DataFrame
        Columns ``hour`` (start of the interval), ``pv`` (available PV power / rated,
        0 at night, 1 at a clear noon; a cloud halves it around 13:30) and ``load``
        (load / the network's nominal load: 0.35 at night, peaks of 0.65 at 07:30 and
        1.0 at 19:00).
    """
    if isinstance(n_intervals, bool) or not isinstance(n_intervals, (int, np.integer)) \
            or n_intervals < 1:
        raise InvalidArgumentError(f"n_intervals must be a positive int, got {n_intervals!r}")
    hour = np.arange(n_intervals) * 24.0 / n_intervals
    mid = hour + 12.0 / n_intervals
    sun = np.clip(np.sin(np.pi * (mid - 6.0) / 14.0), 0.0, None) ** 1.5
    sun = np.where((mid > 6.0) & (mid < 20.0), sun, 0.0)
    cloud = 1.0 - 0.5 * np.exp(-(((mid - 13.5) / 0.35) ** 2))
    load = (0.35 + 0.30 * np.exp(-(((mid - 7.5) / 1.2) ** 2))
            + 0.65 * np.exp(-(((mid - 19.0) / 2.0) ** 2)))
    return pd.DataFrame({"hour": hour, "pv": sun * cloud, "load": load})


def simbench_day(grid_code: str = "1-LV-rural1--0-sw", day_of_year: int = 172) -> pd.DataFrame:
    """One day of SimBench's measured-based profiles, as fractions of nominal.

    The PV fraction is the summed PV feed-in of the SimBench grid's generators over
    their summed installed power; the load fraction the summed load over its summed
    nominal power, in SimBench's 15-minute resolution (96 intervals).

    Parameters
    ----------
    grid_code : str
        A SimBench grid code (its profiles are those of that grid's elements).
    day_of_year : int
        0-based day of SimBench's year (172: a day in late June).

    Returns
    -------
    pandas.DataFrame
        Columns ``hour``, ``pv``, ``load`` as for :func:`synthetic_day`.

    Raises
    ------
    InvalidArgumentError
        If ``day_of_year`` is not an int in 0..365, or simbench does not know
        ``grid_code`` (as :func:`load_simbench`).
    MissingDependencyError
        If simbench is not installed (``pip install 'feedbackopt[simbench]'``).
    """
    from ..errors import require_module

    sb: Any = require_module("simbench", "simbench")
    if isinstance(day_of_year, bool) or not isinstance(day_of_year, (int, np.integer)) \
            or not 0 <= day_of_year < 366:
        raise InvalidArgumentError(f"day_of_year must be an int in 0..365, got {day_of_year!r}")
    net = load_simbench(grid_code)
    prof = _absolute_day(sb, net, day_of_year)
    pv = prof[("sgen", "p_mw")].sum(axis=1).to_numpy()
    load = prof[("load", "p_mw")].sum(axis=1).to_numpy()
    if pv.size != 96:
        raise InvalidArgumentError(f"SimBench's profiles have no day {day_of_year}")
    installed = float(net.sgen.p_mw.sum())
    nominal = float(net.load.p_mw.sum())
    if installed <= 0 or nominal <= 0:
        raise InvalidArgumentError(f"SimBench grid {grid_code!r} has no PV or no load to scale by")
    return pd.DataFrame({"hour": np.arange(96) * 0.25, "pv": pv / installed, "load": load / nominal})


def _absolute_day(sb: Any, net: Any, day_of_year: int) -> dict[tuple[str, str], pd.DataFrame]:
    """SimBench's absolute profiles (MW, Mvar) of one day: 96 rows per element table.

    What ``simbench.get_absolute_values`` gives, but from the day's 96 rows of the
    relative profiles only: the whole year of every element of an MVLV net is several GB
    (8 GB peak on 1-MVLV-rural-all), one day is a few MB.
    """
    window = slice(96 * day_of_year, 96 * (day_of_year + 1))
    profiles = net.profiles
    rel: dict[str, Any] = {}
    for element in ("load", "storage"):
        if element in profiles and len(profiles[element]):
            rel[element] = profiles[element].iloc[window]
    gens = [profiles[k].iloc[window] for k in ("powerplants", "renewables")
            if k in profiles and len(profiles[k])]
    if gens:
        rel["sgen"] = rel["gen"] = sb.merge_dataframes(gens)
    out: dict[tuple[str, str], pd.DataFrame] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for element, column in (("load", "p_mw"), ("load", "q_mvar"), ("sgen", "p_mw"),
                                ("gen", "p_mw"), ("storage", "p_mw")):
            if element in rel and element in net and len(net[element]):
                out[element, column] = sb.get_absolute_profiles_from_relative_profiles(
                    net, element, column, relative_profiles=rel[element])
    return out


@dataclass(frozen=True)
class DayProfile:
    """One profile per element: what every unit may produce and every load draws.

    Attributes
    ----------
    hours : ndarray (T,)
        Start of each interval (h).
    p_available : ndarray (T, m)
        Available active power of each controllable unit (W), in the plant's unit order.
    load_p, load_q : ndarray (T, n_loads)
        Active (W) and reactive (var) power of each uncontrolled load, in the order of
        the plant's loads (:meth:`GridPlant.set_loads`).
    name : str
        Where the profiles come from.
    """

    hours: FloatArray
    p_available: FloatArray
    load_p: FloatArray
    load_q: FloatArray
    name: str = "profile"

    def __len__(self) -> int:
        return int(self.hours.size)

    def window(self, start: int, stop: int) -> DayProfile:
        """The intervals ``start .. stop - 1`` (e.g. the hours around noon for a short test)."""
        sl = slice(start, stop)
        return DayProfile(self.hours[sl], self.p_available[sl], self.load_p[sl],
                          self.load_q[sl], self.name)


def simbench_plant(net: Any, **plant_options: Any) -> GridPlant:
    """A :class:`GridPlant` of a SimBench net on power-grid-model, for a day of its profiles.

    The net is converted to a :class:`~feedbackopt.grid.network.GridNetwork`
    (:func:`~feedbackopt.grid.peer.as_grid_network`: closed bus-bus switches fused);
    its in-service ``sgen`` are the controllable units, its in-service loads and then
    its in-service storage units (as loads) the loads, in table order, which is the
    order :func:`simbench_profiles` writes.

    Parameters
    ----------
    net : pandapowerNet or str
        A SimBench net, or its code (:func:`load_simbench`).
    **plant_options
        Passed to :class:`GridPlant`.

    Returns
    -------
    GridPlant
    """
    from .peer import as_grid_network

    if isinstance(net, str):
        net = load_simbench(net)
    network = as_grid_network(net)
    return GridPlant(network, **plant_options)


def simbench_profiles(net: Any, day_of_year: int = 172, *,
                      name: str | None = None) -> DayProfile:
    """One day of a SimBench net's own element profiles (96 intervals of 15 minutes).

    Parameters
    ----------
    net : pandapowerNet
        A SimBench net (with ``net.profiles``), e.g. from :func:`load_simbench`.
    day_of_year : int
        0-based day of SimBench's year (172: late June).
    name : str, optional
        Label of the profile (default: the net's name and the day).

    Returns
    -------
    DayProfile
        Units and loads in the order of :func:`simbench_plant`'s plant; storage
        units' profiles are their load (pandapower's ``p_mw``, > 0 charging) at
        ``q = 0``.
    """
    from ..errors import require_module

    sb: Any = require_module("simbench", "simbench")
    if isinstance(day_of_year, bool) or not isinstance(day_of_year, (int, np.integer)) \
            or not 0 <= day_of_year < 366:
        raise InvalidArgumentError(f"day_of_year must be an int in 0..365, got {day_of_year!r}")
    if type(net).__name__ != "pandapowerNet" or not getattr(net, "profiles", None):
        raise InvalidArgumentError("simbench_profiles needs a SimBench net with its profiles")
    prof = _absolute_day(sb, net, day_of_year)

    def table(key: tuple[str, str], index: Any) -> FloatArray:
        if key not in prof:
            return np.zeros((96, len(index)))
        df = prof[key]
        if len(df) != 96:
            raise InvalidArgumentError(f"SimBench's profiles have no day {day_of_year}")
        return df.reindex(columns=index).to_numpy(dtype=float) * 1e6

    sgens = net.sgen.index[net.sgen["in_service"].astype(bool)]
    loads = net.load.index[net.load["in_service"].astype(bool)]
    storage = (net.storage.index[net.storage["in_service"].astype(bool)]
               if "storage" in net else [])
    pv = table(("sgen", "p_mw"), sgens) * net.sgen.loc[sgens, "scaling"].to_numpy(float)
    lp = table(("load", "p_mw"), loads) * net.load.loc[loads, "scaling"].to_numpy(float)
    lq = table(("load", "q_mvar"), loads) * net.load.loc[loads, "scaling"].to_numpy(float)
    if len(storage):
        sp_ = table(("storage", "p_mw"), storage) * net.storage.loc[
            storage, "scaling"].to_numpy(float)
        lp = np.hstack([lp, sp_])
        lq = np.hstack([lq, np.zeros_like(sp_)])
    if not (np.isfinite(pv).all() and np.isfinite(lp).all() and np.isfinite(lq).all()):
        raise InvalidArgumentError("SimBench's profiles of this net have gaps (NaN)")
    label = name or f"{getattr(net, 'name', None) or 'SimBench'}, day {day_of_year}"
    return DayProfile(np.arange(96, dtype=np.float64) * 0.25, np.maximum(pv, 0.0), lp, lq, label)


def volt_var_curve(v: FloatArray, curve: tuple[tuple[float, float], ...] = IEEE1547_B
                   ) -> FloatArray:
    """Reactive power (fraction of the inverter rating; > 0 injects) of a Volt/VAr curve.

    Parameters
    ----------
    v : array_like
        Voltage in pu.
    curve : tuple of (V, Q) points
        Piecewise-linear curve, flat outside its end points; IEEE 1547-2018's
        category B default by default.

    Returns
    -------
    ndarray
    """
    pts = np.asarray(curve, dtype=float)
    return np.interp(np.asarray(v, dtype=float), pts[:, 0], pts[:, 1])


@dataclass
class DayResult:
    """One strategy over the day.

    Attributes
    ----------
    strategy : str
        Which strategy.
    hours : ndarray (T,)
        Start of each interval (h).
    interval_h : float
        Length of an interval (h).
    v_max, v_min : ndarray (T,)
        Highest and lowest bus voltage at the end of each interval (pu).
    max_line_loading, max_transformer_loading : ndarray (T,)
        Largest loadings at the end of each interval.
    violation : ndarray (T,)
        Largest output-constraint violation at the end of each interval.
    voltage_violation, loading_violation : ndarray (T,)
        The same, of the voltage band only and of the loading limits only.
    p_available, p, q : ndarray (T, m)
        Available active power and the set-points at the end of each interval (kW, kvar).
    statuses : list of str
        The closed loop's status per interval (controllers only).
    """

    strategy: str
    hours: FloatArray
    interval_h: float
    v_max: FloatArray
    v_min: FloatArray
    max_line_loading: FloatArray
    max_transformer_loading: FloatArray
    violation: FloatArray
    voltage_violation: FloatArray
    loading_violation: FloatArray
    p_available: FloatArray
    p: FloatArray
    q: FloatArray
    statuses: list[str] = field(default_factory=list)

    def metrics(self, *, threshold: float = 1e-3) -> dict[str, float]:
        """Voltage-violation time, loading-violation time, curtailed and reactive energy.

        Parameters
        ----------
        threshold : float
            A limit counts as violated when exceeded by more than this (pu, fraction).

        Returns
        -------
        dict
            ``voltage_violation_h``, ``loading_violation_h``, ``max_violation``,
            ``curtailed_kwh``, ``reactive_kvarh`` (sum of ``|q|``) and ``pv_kwh`` (available).
        """
        dt = self.interval_h
        return {
            "voltage_violation_h": float(dt * np.sum(self.voltage_violation > threshold)),
            "loading_violation_h": float(dt * np.sum(self.loading_violation > threshold)),
            "max_violation": float(np.max(self.violation)),
            "curtailed_kwh": float(dt * np.sum(self.p_available - self.p)),
            "reactive_kvarh": float(dt * np.sum(np.abs(self.q))),
            "pv_kwh": float(dt * np.sum(self.p_available)),
        }


def _controller(name: str, problem: Any, step_size: float, **options: Any) -> Any:
    """A controller by its registry name (the registry of feedbackopt.controllers)."""
    try:
        from ..controllers import make_controller  # type: ignore[attr-defined]
    except ImportError:  # before the registry landed: the same names, by hand
        import feedbackopt as fo

        classes = {"projected-gradient": fo.ProjectedGradient, "primal-dual": fo.PrimalDual}
        return classes[name](problem, step_size, **options)
    return make_controller(name, problem, step_size=step_size, **options)


def simulate_day(plant: GridPlant, strategy: str, *,
                 profile: pd.DataFrame | DayProfile | None = None,
                 steps_per_interval: int = 5, step_size: float = 0.5,
                 dual_step_size: float = 2000.0, facets: int = 16,
                 v_min: float | None = None, v_max: float | None = None,
                 max_loading: float | None = None) -> DayResult:
    """Run one strategy through a day of load and PV profiles.

    Parameters
    ----------
    plant : GridPlant
        A plant on power-grid-model (its ``set_loads`` changes the loads); the units'
        ``p_max`` is the rated PV power, scaled by the profile's ``pv`` each interval.
        The plant's unit table is restored at the end.
    strategy : {"no-control", "volt-var", "primal-dual", "projected-gradient"}
        See the module's description.
    profile : pandas.DataFrame or DayProfile, optional
        Fractions of nominal, columns ``hour``, ``pv``, ``load`` (default
        :func:`synthetic_day`), or one profile per element (:class:`DayProfile`,
        e.g. :func:`simbench_profiles`), whose available power is capped at each
        unit's ``p_max``.
    steps_per_interval : int
        Measurement steps k per interval.
    step_size, dual_step_size : float
        alpha, and gamma of the primal-dual scheme.
    facets : int
        Facets of the capability polygons.
    v_min, v_max, max_loading : float, optional
        Limits overriding the network's (also used to count violations).

    Returns
    -------
    DayResult
    """
    if strategy not in STRATEGIES:
        raise InvalidArgumentError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    if isinstance(steps_per_interval, bool) or not isinstance(steps_per_interval, int) \
            or steps_per_interval < 1:
        raise InvalidArgumentError(
            f"steps_per_interval must be a positive int, got {steps_per_interval!r}"
        )
    if not hasattr(plant, "network") or not hasattr(plant.network, "loads"):
        raise InvalidArgumentError("simulate_day needs a plant built from a GridNetwork")
    prof = synthetic_day() if profile is None else profile
    m = plant.n_units
    loads = plant.network.loads
    if isinstance(prof, DayProfile):
        if prof.p_available.shape[1:] != (m,) or prof.load_p.shape[1:] != (len(loads),) \
                or prof.load_q.shape != prof.load_p.shape:
            raise InvalidArgumentError(
                f"profile has {prof.p_available.shape[1]} units and {prof.load_p.shape[1]} "
                f"loads; the plant has {m} units and {len(loads)} loads")
        t_n = len(prof)
        hours = prof.hours
        dt = 0.25 if t_n < 2 else float(hours[1] - hours[0])
    else:
        for col in ("hour", "pv", "load"):
            if col not in prof:
                raise InvalidArgumentError(f"profile lacks the column {col!r}")
        t_n = len(prof)
        hours = prof["hour"].to_numpy(dtype=float)
        dt = 24.0 / t_n if t_n else 1.0
    with limit_blas_threads(1):  # many small solves: threads only contend
        return _run_day(plant, strategy, prof, t_n, hours, dt, steps_per_interval, step_size,
                        dual_step_size, facets, v_min, v_max, max_loading)


def _run_day(plant: GridPlant, strategy: str, prof: pd.DataFrame | DayProfile, t_n: int,
             hours: FloatArray, dt: float, steps_per_interval: int, step_size: float,
             dual_step_size: float, facets: int, v_min: float | None, v_max: float | None,
             max_loading: float | None) -> DayResult:
    import feedbackopt as fo

    m = plant.n_units
    loads = plant.network.loads
    sc = plant.unit_scale
    base_units = plant.units.copy()
    p_rated = base_units["p_max"].to_numpy()
    s_rated = base_units["s_inv"].to_numpy() / sc
    y_set = voltage_loading_set(plant, v_min=v_min, v_max=v_max, max_loading=max_loading)
    lo, hi = y_set.lower, y_set.upper
    rec: dict[str, list[Any]] = {k: [] for k in ("vmax", "vmin", "ll", "tl", "viol", "vv", "lv",
                                                 "pa", "p", "q", "status")}
    u = plant.initial_input()
    mu = None
    try:
        for t in range(t_n):
            if isinstance(prof, DayProfile):
                plant.set_loads(prof.load_p[t], prof.load_q[t])
                avail = np.minimum(prof.p_available[t], p_rated)
            else:
                pv, ld = float(prof["pv"].iloc[t]), float(prof["load"].iloc[t])
                plant.set_loads(loads["p_norm"].to_numpy() * ld, loads["q_norm"].to_numpy() * ld)
                avail = p_rated * pv
            plant.units["p_max"] = avail
            plant.units["p_norm"] = avail
            status = ""
            if strategy in ("no-control", "volt-var"):
                u = np.concatenate([avail / sc, np.zeros(m) if strategy == "no-control"
                                    else u[m:]])
                y = plant.apply(u)
                if strategy == "volt-var":
                    for _ in range(steps_per_interval):
                        q_cap = np.sqrt(np.maximum(s_rated**2 - u[:m] ** 2, 0.0))
                        target = volt_var_curve(y[plant.voltage_slice][
                            plant.units["bus"].to_numpy()]) * s_rated
                        q_new = u[m:] + 0.5 * (np.clip(target, -q_cap, q_cap) - u[m:])
                        u = np.concatenate([u[:m], q_new])
                        y = plant.apply(u)
            else:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", UserWarning)
                    problem = grid_problem(plant, v_min=v_min, v_max=v_max,
                                           max_loading=max_loading, facets=facets)
                u = problem.input_set.project(u)
                if strategy == "projected-gradient":
                    ctrl = _controller(strategy, problem, step_size, on_infeasible="relax")
                else:
                    ctrl = _controller(strategy, problem, step_size,
                                       dual_step_size=dual_step_size, dual_initial=mu)
                res = fo.simulate(plant, ctrl, u, steps_per_interval, tol=1e-9)
                status = res.status
                if res.status == "plant_error":
                    raise RuntimeError(res.message)
                u = res.u_final
                y = res.y_final
                mu = ctrl.dual_state()
            vs = y[plant.voltage_slice]
            excess = np.maximum(np.maximum(y - hi, lo - y), 0.0)  # per output, 0 inside
            n_b = plant.n_buses
            rec["vv"].append(float(excess[:n_b].max()))
            rec["lv"].append(float(np.max(excess[n_b:], initial=0.0)))
            rec["viol"].append(float(excess.max()))
            rec["vmax"].append(float(vs.max()))
            rec["vmin"].append(float(vs.min()))
            rec["ll"].append(float(np.max(y[plant.line_slice], initial=0.0)))
            rec["tl"].append(float(np.max(y[plant.transformer_slice], initial=0.0)))
            rec["pa"].append(avail / sc)
            rec["p"].append(u[:m].copy())
            rec["q"].append(u[m:].copy())
            rec["status"].append(status)
    finally:
        plant.units = base_units
        plant.set_loads(loads["p_norm"].to_numpy(), loads["q_norm"].to_numpy())
    return DayResult(strategy, np.asarray(hours, dtype=float), dt, np.array(rec["vmax"]),
                    np.array(rec["vmin"]), np.array(rec["ll"]), np.array(rec["tl"]),
                    np.array(rec["viol"]), np.array(rec["vv"]), np.array(rec["lv"]),
                    np.array(rec["pa"]), np.array(rec["p"]), np.array(rec["q"]), rec["status"])


def plot_day(results: list[DayResult], *, v_max: float | None = None,
             title: str | None = None) -> Figure:
    """Voltage, transformer loading, curtailment and reactive power over the day.

    Parameters
    ----------
    results : list of DayResult
        One per strategy.
    v_max : float, optional
        Upper voltage limit to draw.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 9.0), layout="constrained")
    ax = fig.subplots(4, 1, sharex=True)
    for r in results:
        h = r.hours + r.interval_h / 2
        ax[0].plot(h, r.v_max, label=r.strategy)
        ax[1].plot(h, r.max_transformer_loading, label=r.strategy)
        ax[2].plot(h, np.sum(r.p_available - r.p, axis=1), label=r.strategy)
        ax[3].plot(h, np.sum(r.q, axis=1), label=r.strategy)
    if v_max is not None:
        ax[0].axhline(v_max, color="grey", ls="--", lw=0.8, label=f"limit {v_max:g} pu")
    ax[1].axhline(1.0, color="grey", ls="--", lw=0.8)
    ax[0].set_ylabel("max |V| (pu)")
    ax[1].set_ylabel("transformer loading")
    ax[2].set_ylabel("curtailed P (kW)")
    ax[3].set_ylabel("total Q (kvar)")
    ax[3].set_xlabel("hour of the day")
    ax[0].legend(loc="best", fontsize="small")
    fig.suptitle(title or "a day of operation")
    return fig
