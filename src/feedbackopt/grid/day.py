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
from ..errors import InvalidArgumentError, PlantError
from .io import is_simbench_code, load_simbench
from .plant import GridPlant
from .problems import grid_problem, voltage_loading_set
from .simbench_day import DayProfile, simbench_day, simbench_plant, simbench_profiles

if TYPE_CHECKING:
    from matplotlib.figure import Figure

FloatArray = NDArray[np.float64]

__all__ = ["STRATEGIES", "synthetic_day", "simbench_day", "DayProfile", "is_simbench_code",
           "load_simbench",
           "simbench_plant", "simbench_profiles", "volt_var_curve", "DayResult", "simulate_day",
           "rated_power",
           "plot_day"]

STRATEGIES = ("no-control", "volt-var", "primal-dual", "projected-gradient")

#: statuses of an interval's closed loop that are not failures
OK_STATUSES = ("converged", "max_steps")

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
    messages : list of str
        The closed loop's message per interval (controllers only): why an interval failed.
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
    messages: list[str] = field(default_factory=list)

    def failures(self) -> dict[str, int]:
        """The intervals whose closed loop failed, counted per message.

        Returns
        -------
        dict
            message -> number of intervals that ended with it (statuses other than
            ``converged`` and ``max_steps``; empty for the strategies without a controller).
        """
        out: dict[str, int] = {}
        messages = self.messages or [""] * len(self.statuses)
        for status, message in zip(self.statuses, messages, strict=False):
            if status and status not in OK_STATUSES:
                key = f"{status}: {message}" if message else status
                out[key] = out.get(key, 0) + 1
        return out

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
            ``curtailed_kwh``, ``reactive_kvarh`` (sum of ``|q|``), ``pv_kwh`` (available)
            and ``failed_intervals`` (intervals whose closed loop failed, see
            :meth:`failures`).
        """
        dt = self.interval_h
        return {
            "failed_intervals": float(sum(self.failures().values())),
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


def _as_plant(plant: Any) -> GridPlant:
    """``plant`` itself, or a GridPlant of a GridNetwork or a pandapower net."""
    from .network import GridNetwork

    if isinstance(plant, GridPlant):
        return plant
    if isinstance(plant, GridNetwork) or type(plant).__name__ == "pandapowerNet":
        return GridPlant(plant)
    hint = (f": load it first, GridPlant(grid.load_network({str(plant)!r}))"
            if isinstance(plant, str) else "")
    raise InvalidArgumentError(f"plant must be a GridPlant (of a GridNetwork or a pandapower "
                               f"net), a GridNetwork or a pandapower net, got "
                               f"{type(plant).__name__}{hint}")


def _nominal_loads(plant: GridPlant) -> tuple[FloatArray, FloatArray]:
    """The loads' nominal P and Q (W, var) in the order of ``plant.set_loads``."""
    network = plant.network
    if hasattr(network, "loads") and hasattr(network, "generators"):  # a GridNetwork
        return (network.loads["p_norm"].to_numpy(dtype=float),
                network.loads["q_norm"].to_numpy(dtype=float))
    if type(network).__name__ == "pandapowerNet":  # the engines apply each load's scaling
        return (network.load["p_mw"].to_numpy(dtype=float) * 1e6,
                network.load["q_mvar"].to_numpy(dtype=float) * 1e6)
    raise InvalidArgumentError(f"simulate_day: the plant's network is a "
                               f"{type(network).__name__}; expected a GridNetwork or a "
                               "pandapower net")


def _unit_bus_positions(plant: GridPlant) -> NDArray[np.int64]:
    """Each unit's bus as a position among the plant's voltage outputs."""
    bus = plant.units["bus"].to_numpy()
    if type(plant.network).__name__ != "pandapowerNet":  # a GridNetwork: positions already
        return bus.astype(np.int64)
    where = {label: i for i, label in enumerate(plant.bus_labels)}
    missing = [b for b in bus if str(b) not in where]
    if missing:
        raise InvalidArgumentError(f"simulate_day: unit bus {missing[0]} is not among the "
                                   "plant's measured buses")
    return np.array([where[str(b)] for b in bus], dtype=np.int64)


def rated_power(plant: GridPlant) -> FloatArray:
    """Each unit's rated active power (W): what a day's PV profile scales.

    A pandapower unit's rating is its ``max_p_mw``, else its ``p_mw`` *without* its
    ``scaling`` (the column ``p_rated`` of the units' table): a net whose ``scaling`` is 0
    (e.g. ``mv_oberrhein``'s load scenario) still has its PV for a day. Other networks'
    units are rated at their ``p_max``.

    Parameters
    ----------
    plant : GridPlant
        The plant.

    Returns
    -------
    ndarray (n_units,)
    """
    units = plant.units
    p_max = units["p_max"].to_numpy(dtype=float)
    if "p_rated" not in units:
        return p_max
    rated = units["p_rated"].to_numpy(dtype=float)
    return np.where(np.isfinite(rated), np.maximum(rated, p_max), p_max)


def simulate_day(plant: GridPlant, strategy: str, *,
                 profile: pd.DataFrame | DayProfile | None = None,
                 steps_per_interval: int = 5, step_size: float = 0.5,
                 dual_step_size: float = 2000.0, facets: int = 16,
                 v_min: float | None = None, v_max: float | None = None,
                 max_loading: float | None = None) -> DayResult:
    """Run one strategy through a day of load and PV profiles.

    Parameters
    ----------
    plant : GridPlant, GridNetwork or pandapowerNet
        The plant (of a GridNetwork or a pandapower net, on any engine; its ``set_loads``
        changes the loads), or a network to build a :class:`GridPlant` of. The units'
        rated power (:func:`rated_power`) is scaled by the profile's ``pv`` each
        interval. The plant's unit table and loads are restored at the end.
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
    plant = _as_plant(plant)
    prof = synthetic_day() if profile is None else profile
    m = plant.n_units
    loads, _ = _nominal_loads(plant)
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
    load_p, load_q = _nominal_loads(plant)
    sc = plant.unit_scale
    base_units = plant.units.copy()
    p_rated = rated_power(plant)
    unit_bus = _unit_bus_positions(plant)
    s_rated = base_units["s_inv"].to_numpy() / sc
    y_set = voltage_loading_set(plant, v_min=v_min, v_max=v_max, max_loading=max_loading)
    lo, hi = y_set.lower, y_set.upper
    rec: dict[str, list[Any]] = {k: [] for k in ("vmax", "vmin", "ll", "tl", "viol", "vv", "lv",
                                                 "pa", "p", "q", "status", "message")}
    u = plant.initial_input()
    mu = None
    network = getattr(getattr(plant, "network", None), "name", None) or "the network"
    try:
        for t in range(t_n):
            try:
                if isinstance(prof, DayProfile):
                    plant.set_loads(prof.load_p[t], prof.load_q[t])
                    avail = np.minimum(prof.p_available[t], p_rated)
                else:
                    pv, ld = float(prof["pv"].iloc[t]), float(prof["load"].iloc[t])
                    plant.set_loads(load_p * ld, load_q * ld)
                    avail = p_rated * pv
                plant.units["p_max"] = avail
                plant.units["p_norm"] = avail
                status = message = ""
                if strategy in ("no-control", "volt-var"):
                    u = np.concatenate([avail / sc, np.zeros(m) if strategy == "no-control"
                                        else u[m:]])
                    y = plant.apply(u)
                    if strategy == "volt-var":
                        for _ in range(steps_per_interval):
                            q_cap = np.sqrt(np.maximum(s_rated**2 - u[:m] ** 2, 0.0))
                            target = volt_var_curve(y[plant.voltage_slice][unit_bus]) * s_rated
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
                    message = "" if status in OK_STATUSES else " ".join(str(res.message).split())
                    if res.status == "plant_error":
                        raise PlantError(res.message)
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
                rec["message"].append(message)
            except PlantError as exc:  # which interval of which network, for the day's caller
                raise PlantError(f"{network}: {strategy} at interval {t} (hour {float(hours[t]):g}) "
                                 f"of the day: {exc}") from exc
    finally:
        plant.units = base_units
        plant.set_loads(load_p, load_q)
    return DayResult(strategy, np.asarray(hours, dtype=float), dt, np.array(rec["vmax"]),
                    np.array(rec["vmin"]), np.array(rec["ll"]), np.array(rec["tl"]),
                    np.array(rec["viol"]), np.array(rec["vv"]), np.array(rec["lv"]),
                    np.array(rec["pa"]), np.array(rec["p"]), np.array(rec["q"]), rec["status"],
                    rec["message"])


def plot_day(results: list[DayResult], *, v_max: float | None = None,
             max_loading: float = 1.0, title: str | None = None) -> Figure:
    """Voltage, transformer loading, curtailment and reactive power over the day.

    Parameters
    ----------
    results : list of DayResult
        One per strategy.
    v_max : float, optional
        Upper voltage limit to draw (with its legend entry).
    max_loading : float
        The transformer loading limit to draw, as a fraction (1.0 = 100 %; with its legend
        entry).
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    from .._validation import check_positive

    max_loading = check_positive(max_loading, "max_loading")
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
    ax[1].axhline(max_loading, color="grey", ls="--", lw=0.8,
                  label=f"limit {100 * max_loading:g} %")
    ax[1].legend(loc="best", fontsize="small")
    ax[0].set_ylabel("max |V| (pu)")
    ax[1].set_ylabel("transformer loading")
    ax[2].set_ylabel("curtailed P (kW)")
    ax[3].set_ylabel("total Q (kvar)")
    ax[3].set_xlabel("hour of the day")
    ax[0].legend(loc="best", fontsize="small")
    fig.suptitle(title or "a day of operation")
    return fig
