"""SimBench's profiles for a day of operation (:mod:`feedbackopt.grid.day`).

Summed fractions of nominal (:func:`simbench_day`) or one profile per element
(:class:`DayProfile`, :func:`simbench_profiles`) on the plant :func:`simbench_plant`
builds. Needs the ``simbench`` extra.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from ..errors import InvalidArgumentError
from .io import load_simbench
from .plant import GridPlant

FloatArray = NDArray[np.float64]

__all__ = ["DayProfile", "simbench_day", "simbench_plant", "simbench_profiles"]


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
