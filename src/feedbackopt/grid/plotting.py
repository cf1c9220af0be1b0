"""Figures of grid runs (matplotlib imported lazily; no pyplot, so headless-safe)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from .._text import plural

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from ..result import Result
    from .plant import GridPlant

__all__ = ["plot_grid_run"]


def plot_grid_run(result: Result, plant: GridPlant, *, v_min: Any = None, v_max: Any = None,
                  title: str | None = None) -> Figure:
    """Cost, voltage range and largest loadings along a closed-loop run.

    The cost is drawn in the plant's power unit squared (the unit of the grid problems' cost,
    :func:`~feedbackopt.grid.grid_problem`), with its final value in the legend.

    Parameters
    ----------
    result : Result
        What :func:`feedbackopt.simulate` returned for ``plant``.
    plant : GridPlant
        The plant of the run (for the layout of the outputs).
    v_min, v_max : float or array_like, optional
        Voltage band to draw (default: the plant's; the tightest band of any bus is drawn).
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    y = result.y
    k = np.arange(y.shape[0])
    fig = Figure(figsize=(7.0, 7.5), layout="constrained")
    ax = fig.subplots(3, 1, sharex=True)
    unit = f"{plant.power_unit}^2"  # as the CLI states it
    ax[0].plot(k, result.cost, color="k", label=f"final cost {result.cost[-1]:.8g} {unit}")
    ax[0].set_ylabel(f"cost ({unit})")
    ax[0].legend(loc="best", fontsize="small")
    vs = y[:, plant.voltage_slice]
    ax[1].plot(k, np.nanmax(vs, axis=1), label="max |V|")
    ax[1].plot(k, np.nanmin(vs, axis=1), label="min |V|")
    # the tightest band of any bus
    lo = float(np.max(plant.v_min) if v_min is None else np.max(v_min))
    hi = float(np.min(plant.v_max) if v_max is None else np.min(v_max))
    for lim, name in ((lo, "v_min"), (hi, "v_max")):
        ax[1].axhline(lim, color="grey", ls="--", lw=0.8, label=f"{name} = {lim:g} pu")
    ax[1].set_ylabel("voltage (pu)")
    ax[1].legend(loc="best", fontsize="small")
    if plant.n_lines:
        ax[2].plot(k, np.nanmax(y[:, plant.line_slice], axis=1), label="max line loading")
    if plant.n_transformers:
        ax[2].plot(k, np.nanmax(y[:, plant.transformer_slice], axis=1),
                   label="max transformer loading")
    ax[2].axhline(1.0, color="grey", ls="--", lw=0.8, label="limit (100 %)")
    ax[2].set_ylabel("loading (1 = 100 %)")
    ax[2].set_xlabel("iteration")
    ax[2].legend(loc="best", fontsize="small")
    fig.suptitle(title or f"{result.controller}: {result.status} after "
                          f"{plural(result.n_steps, 'step')}")
    return fig
