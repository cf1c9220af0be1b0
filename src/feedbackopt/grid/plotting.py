"""Figures of grid runs (matplotlib imported lazily; no pyplot, so headless-safe)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .._text import plural

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from ..problem import Problem
    from ..result import Result
    from .plant import GridPlant

FloatArray = NDArray[np.float64]

__all__ = ["plot_grid_run"]


def _limits_from(problem: Any, plant: GridPlant) -> dict[str, FloatArray] | None:
    """Per-output lower and upper limits of ``problem``'s output set (None: not a Box)."""
    from ..sets import Box

    y_set = getattr(problem, "output_set", None)
    if not isinstance(y_set, Box) or y_set.dim != plant.n_outputs:
        return None
    return {"lower": np.asarray(y_set.lower, float), "upper": np.asarray(y_set.upper, float)}


def _tightest(values: FloatArray, *, low: bool) -> float | None:
    """The tightest finite limit (largest lower, smallest upper), None if there is none."""
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return None
    return float(finite.max() if low else finite.min())


def plot_grid_run(result: Result, plant: GridPlant, *, problem: Problem | None = None,
                  v_min: Any = None, v_max: Any = None, max_loading: Any = None,
                  title: str | None = None) -> Figure:
    """Cost, voltage range and largest loadings along a closed-loop run.

    The limits drawn are the ones the run used: those of ``problem``'s output set (the
    tightest band of any bus, the tightest loading limit of any line and transformer) when it
    is given, else ``v_min``, ``v_max`` and ``max_loading``, else the network's. The cost is
    drawn in the plant's power unit squared (the unit of the grid problems' cost,
    :func:`~feedbackopt.grid.grid_problem`), with its final value in the legend. The title
    gives the run's status; a run with 0 steps shows its start as markers.

    Parameters
    ----------
    result : Result
        What :func:`feedbackopt.simulate` returned for ``plant``.
    plant : GridPlant
        The plant of the run (for the layout of the outputs).
    problem : Problem, optional
        The problem of the run (e.g. :func:`~feedbackopt.grid.grid_problem`'s); its output
        set's limits are drawn.
    v_min, v_max : float or array_like, optional
        Voltage band to draw when ``problem`` is not given (default: the plant's; the
        tightest band of any bus is drawn).
    max_loading : float or array_like, optional
        Loading limit to draw when ``problem`` is not given (default: the plant's lines' and
        transformers'; the tightest is drawn).
    title : str, optional
        First line of the figure title; the second gives the controller and the status.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    y = result.y
    k = np.arange(y.shape[0])
    style = {"marker": "o"} if y.shape[0] <= 2 else {}  # a run with 0 steps: its start
    fig = Figure(figsize=(7.0, 7.5), layout="constrained")
    ax = fig.subplots(3, 1, sharex=True)
    unit = f"{plant.power_unit}^2"  # as the CLI states it
    ax[0].plot(k, result.cost, color="k", label=f"final cost {result.cost[-1]:.8g} {unit}",
               **style)
    ax[0].set_ylabel(f"cost ({unit})")
    ax[0].legend(loc="best", fontsize="small")
    vs = y[:, plant.voltage_slice]
    ax[1].plot(k, np.nanmax(vs, axis=1), label="max |V|", **style)
    ax[1].plot(k, np.nanmin(vs, axis=1), label="min |V|", **style)
    limits = _limits_from(problem, plant) if problem is not None else None
    branch = slice(plant.line_slice.start, plant.transformer_slice.stop)
    if limits is not None:
        lo = _tightest(limits["lower"][plant.voltage_slice], low=True)
        hi = _tightest(limits["upper"][plant.voltage_slice], low=False)
        upper = limits["upper"][branch]
        if plant.line_end_slice is not None:  # lines limited at their two ends (line_ends)
            upper = np.concatenate([upper, limits["upper"][plant.line_end_slice]])
        load = _tightest(upper, low=False)
    else:
        lo = float(np.max(plant.v_min) if v_min is None else np.max(v_min))
        hi = float(np.min(plant.v_max) if v_max is None else np.min(v_max))
        default = np.concatenate([np.asarray(plant.line_max_loading, float),
                                  np.asarray(plant.transformer_max_loading, float)])
        load = _tightest(default if max_loading is None else np.atleast_1d(
            np.asarray(max_loading, float)), low=False)
    for lim, name in ((lo, "v_min"), (hi, "v_max")):
        if lim is not None:
            ax[1].axhline(lim, color="grey", ls="--", lw=0.8, label=f"{name} = {lim:g} pu")
    ax[1].set_ylabel("voltage (pu)")
    ax[1].legend(loc="best", fontsize="small")
    if plant.n_lines:
        ax[2].plot(k, np.nanmax(y[:, plant.line_slice], axis=1), label="max line loading",
                   **style)
    if plant.n_transformers:
        ax[2].plot(k, np.nanmax(y[:, plant.transformer_slice], axis=1),
                   label="max transformer loading", **style)
    if load is not None and (plant.n_lines or plant.n_transformers):
        ax[2].axhline(load, color="grey", ls="--", lw=0.8,
                      label=f"limit ({100 * load:g} %)")
    ax[2].set_ylabel("loading (1 = 100 %)")
    ax[2].set_xlabel("iteration")
    ax[2].legend(loc="best", fontsize="small")
    status = f"{result.controller}: {result.status} after {plural(result.n_steps, 'step')}"
    fig.suptitle(f"{title}\n{status}" if title else status)
    return fig
