"""A day of operation on an unbalanced feeder: per-phase Volt/VAr against the paper's loop.

In every interval the house loads (per phase, the net's peak scenario times the day's load
fraction) and the available PV power (times the day's PV fraction) change; each
strategy then acts for ``steps_per_interval`` measurement steps and the state at the
end of the interval is what the metrics count:

* ``"no-control"``: every inverter at its available power, no reactive power;
* ``"volt-var"``: each inverter follows IEEE 1547-2018's category B Volt/VAr curve
  (:data:`~feedbackopt.grid.day.IEEE1547_B`) on the voltage of *its own phase* (a balanced
  unit on the mean of its three), watt priority, half the remaining change per step;
* ``"projected-gradient"``: the paper's scheme (Häberle et al. 2021, eq. (6)-(7)) on
  :func:`~feedbackopt.grid.three_phase.problems.three_phase_problem`: per-phase band,
  VUF limit, per-phase loadings, the inverters' capability at the interval's available
  power; warm-started from the previous interval.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from ..._validation import check_int
from ...errors import InvalidArgumentError
from ..day import volt_var_curve
from .plant import ThreePhaseGridPlant
from .problems import three_phase_problem

FloatArray = NDArray[np.float64]

__all__ = ["THREE_PHASE_STRATEGIES", "ThreePhaseDay", "peak_loads", "simulate_three_phase_day"]

THREE_PHASE_STRATEGIES = ("no-control", "volt-var", "projected-gradient")


@dataclass
class ThreePhaseDay:
    """One strategy over the day on a three-phase plant.

    Attributes
    ----------
    strategy : str
    hours : ndarray (T,)
        Start of each interval (h).
    interval_h : float
    v_max, v_min : ndarray (T, 3)
        Highest and lowest voltage of each phase at the end of each interval (pu).
    vuf_max : ndarray (T,)
        Largest VUF at the end of each interval.
    p_available, p, q : ndarray (T, m)
        Available power and set-points per channel (kW, kvar).
    statuses : list of str
        The closed loop's status per interval (the controller only).
    """

    strategy: str
    hours: FloatArray
    interval_h: float
    v_max: FloatArray
    v_min: FloatArray
    vuf_max: FloatArray
    p_available: FloatArray
    p: FloatArray
    q: FloatArray
    statuses: list[str]

    def metrics(self, *, v_min: float = 0.95, v_max: float = 1.05, vuf_max: float = 0.02,
                threshold: float = 1e-3) -> dict[str, float]:
        """Curtailment, reactive energy, time out of band per phase, VUF.

        Parameters
        ----------
        v_min, v_max, vuf_max : float
            The band and the VUF limit the times count against.
        threshold : float
            A limit counts as violated when exceeded by more than this (pu; a tenth of it
            for the VUF).

        Returns
        -------
        dict
            ``curtailed_kwh``, ``reactive_kvarh`` (sum of ``|q|``), ``pv_kwh`` (available),
            ``out_of_band_h_a`` / ``_b`` / ``_c``, ``vuf_max``, ``vuf_over_h``.
        """
        dt = self.interval_h
        out = (self.v_max > v_max + threshold) | (self.v_min < v_min - threshold)
        res = {"curtailed_kwh": float(dt * np.sum(self.p_available - self.p)),
               "reactive_kvarh": float(dt * np.sum(np.abs(self.q))),
               "pv_kwh": float(dt * np.sum(self.p_available))}
        for k, ph in enumerate("abc"):
            res[f"out_of_band_h_{ph}"] = float(dt * np.sum(out[:, k]))
        res["vuf_max"] = float(np.max(self.vuf_max))
        res["vuf_over_h"] = float(dt * np.sum(self.vuf_max > vuf_max + 0.1 * threshold))
        return res


def peak_loads(plant: ThreePhaseGridPlant) -> tuple[FloatArray, FloatArray]:
    """The per-phase loads of ``net.asymmetric_load`` that the day's load fraction scales.

    Parameters
    ----------
    plant : ThreePhaseGridPlant
        The plant (its net's loads, times their ``scaling``).

    Returns
    -------
    tuple of ndarray (n, 3)
        P (W) and Q (var) per load and phase.
    """
    load = plant.network.asymmetric_load
    scale = load["scaling"].to_numpy(float)[:, None] if "scaling" in load else 1.0
    p = np.column_stack([load[f"p_{c}_mw"].to_numpy(float) for c in "abc"]) * scale * 1e6
    q = np.column_stack([load[f"q_{c}_mvar"].to_numpy(float) for c in "abc"]) * scale * 1e6
    return p, q


def _unit_voltage(plant: ThreePhaseGridPlant, y: FloatArray) -> FloatArray:
    """The voltage each channel's Volt/VAr reads: its phase, or the mean of a balanced unit's."""
    vm = plant.phase_voltages(y)
    pos = {b: i for i, b in enumerate(plant.bus_labels)}
    out = np.empty(plant.n_units)
    for k, (bus, ph) in enumerate(zip(plant.units["bus"], plant.units["phase"], strict=True)):
        row = vm[pos[str(bus)]]
        out[k] = row["abc".index(ph)] if len(ph) == 1 else row.mean()
    return out


def simulate_three_phase_day(plant: ThreePhaseGridPlant, strategy: str, *,
                             profile: pd.DataFrame, steps_per_interval: int = 5,
                             step_size: float = 0.5, v_min: float = 0.95, v_max: float = 1.05,
                             vuf_max: float = 0.02, peak: tuple[FloatArray, FloatArray] | None
                             = None) -> ThreePhaseDay:
    """Run one strategy over the day.

    Parameters
    ----------
    plant : ThreePhaseGridPlant
        The plant; its loads are changed (set back to the peak loads at the end).
    strategy : {"no-control", "volt-var", "projected-gradient"}
    profile : pandas.DataFrame
        ``hour``, ``pv``, ``load`` fractions per interval (e.g.
        :func:`~feedbackopt.grid.day.synthetic_day`).
    steps_per_interval : int
        Measurement steps per interval.
    step_size : float
        alpha of the controller.
    v_min, v_max, vuf_max : float
        The problem's band and VUF limit.
    peak : tuple of ndarray, optional
        The per-phase loads the load fraction scales (default :func:`peak_loads`).

    Returns
    -------
    ThreePhaseDay
    """
    import feedbackopt as fo

    if strategy not in THREE_PHASE_STRATEGIES:
        raise InvalidArgumentError(
            f"strategy must be one of {THREE_PHASE_STRATEGIES}, got {strategy!r}")
    steps = check_int(steps_per_interval, "steps_per_interval")
    for col in ("hour", "pv", "load"):
        if col not in profile:
            raise InvalidArgumentError(f"profile has no column {col!r} (hour, pv, load)")
    p_load, q_load = peak_loads(plant) if peak is None else peak
    m = plant.n_units
    units = plant.units
    p_rated = units["p_max"].to_numpy(float) / plant.unit_scale
    s_inv = units["s_inv"].to_numpy(float) / plant.unit_scale
    t_n = len(profile)
    hours = profile["hour"].to_numpy(float)
    rec = {k: np.zeros((t_n, 3)) for k in ("v_max", "v_min")}
    vuf_rec = np.zeros(t_n)
    p_av, p_out, q_out = np.zeros((t_n, m)), np.zeros((t_n, m)), np.zeros((t_n, m))
    statuses: list[str] = []
    u = np.concatenate([p_rated * float(profile["pv"].iloc[0]), np.zeros(m)])
    try:
        for t in range(t_n):
            frac_l, frac_pv = float(profile["load"].iloc[t]), float(profile["pv"].iloc[t])
            plant.set_loads(p_load * frac_l, q_load * frac_l)
            avail = p_rated * frac_pv
            if strategy == "projected-gradient":
                plant.units["p_max"] = avail * plant.unit_scale
                plant.units["p_norm"] = avail * plant.unit_scale
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    problem = three_phase_problem(plant, v_min=v_min, v_max=v_max,
                                                  vuf_max=vuf_max, facets=16)
                u0 = problem.input_set.project(np.concatenate([np.minimum(u[:m], avail), u[m:]]))
                res = fo.simulate(plant, fo.ProjectedGradient(problem, step_size), u0, steps,
                                  tol=1e-8)
                u, y = res.u[-1], res.y[-1]
                statuses.append(str(res.status))
            else:
                u = np.concatenate([avail, u[m:] if strategy == "volt-var" else np.zeros(m)])
                y = plant.apply(u)
                for _ in range(steps if strategy == "volt-var" else 0):
                    room = np.sqrt(np.maximum(s_inv**2 - avail**2, 0.0))
                    target = np.clip(volt_var_curve(_unit_voltage(plant, y)) * s_inv, -room, room)
                    u = np.concatenate([avail, u[m:] + 0.5 * (target - u[m:])])
                    y = plant.apply(u)
            vm = plant.phase_voltages(y)
            rec["v_max"][t], rec["v_min"][t] = vm.max(axis=0), vm.min(axis=0)
            vuf_rec[t] = float(np.max(y[plant.vuf_slice]))
            p_av[t], p_out[t], q_out[t] = avail, u[:m], u[m:]
    finally:
        plant.set_loads(p_load, q_load)
        plant.units["p_max"] = p_rated * plant.unit_scale
        plant.units["p_norm"] = p_rated * plant.unit_scale
    dt = 24.0 / t_n
    return ThreePhaseDay(strategy, hours, dt, rec["v_max"], rec["v_min"], vuf_rec, p_av, p_out,
                         q_out, statuses)


def day_table(days: list[ThreePhaseDay], **limits: Any) -> list[dict[str, Any]]:
    """One row of :meth:`ThreePhaseDay.metrics` per strategy.

    Parameters
    ----------
    days : list of ThreePhaseDay
    **limits
        ``v_min``, ``v_max``, ``vuf_max`` for the metrics.

    Returns
    -------
    list of dict
    """
    return [{"strategy": d.strategy, **d.metrics(**limits)} for d in days]
