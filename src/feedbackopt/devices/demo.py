"""A demo fleet: the PV inverters of SimBench ``1-LV-rural1--0-sw`` at the year's peak injection.

The grid and the profiles are those of the co-simulation scenario
(:mod:`feedbackopt.cosim.scenario`; no mosaik needed): all four PV systems are controlled,
their available power is the peak row's, rounded to 10 W (the resolution at which the
simulated inverters publish their ratings), and the voltage band's upper limit is tightened
to ``v_max`` so that the controller has to curtail.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["demo_plant", "UNITS"]

#: the controlled sgens of the demo fleet
UNITS = (0, 1, 2, 3)


def demo_plant(*, v_max: float = 1.028, engine: str = "power-grid-model") -> Any:
    """The :class:`~feedbackopt.grid.GridPlant` behind the demo fleet (kW, kvar).

    Parameters
    ----------
    v_max : float
        Upper voltage limit of every bus (pu).
    engine : str
        The power-flow engine.

    Returns
    -------
    GridPlant
        Four units (sgens 0-3), input ``[p_1..p_4, q_1..q_4]`` in kW and kvar.
    """
    from ..cosim import scenario as sc

    net = sc.load_net()
    prof = sc.read_profiles()
    row = prof.iloc[sc.peak_row(prof)].copy()
    for i, b in ((2, 7), (3, 12)):  # the PV the scenario leaves to the profiles
        row[f"P_avail_sgen{i}"] = row.pop(f"P_pv_bus{b}")
    for col in row.index:
        if str(col).startswith("P_avail"):
            row[col] = float(np.round(row[col], 5))  # 10 W
    return sc.model_plant(net, row, controlled=UNITS, v_max=v_max, engine=engine,
                          power_unit="kW")
