"""A grid plant reduced to the outputs that are really measured, and its problem.

A device fleet measures the voltage at its own buses; a co-simulated grid reports what its
simulator has models for. :class:`MeasuredOutputs` keeps those rows of a
:class:`~feedbackopt.grid.GridPlant`'s output and :func:`measured_problem` builds the
matching :func:`~feedbackopt.grid.grid_problem`.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InvalidArgumentError
from ..problem import Cost, Problem
from ..sets import Box

FloatArray = NDArray[np.float64]

__all__ = ["MeasuredOutputs", "measured_problem"]


class MeasuredOutputs:
    """A plant reduced to the outputs another simulator reports: ``y = plant.apply(u)[rows]``.

    Parameters
    ----------
    plant : GridPlant
        The full plant (its ``jacobian`` gives the rows' sensitivity).
    rows : array_like of int
        Which outputs are measured.
    """

    def __init__(self, plant: Any, rows: ArrayLike) -> None:
        self.plant = plant
        self.rows = np.asarray(rows, dtype=np.int64)
        if self.rows.ndim != 1 or np.any(self.rows < 0) or np.any(self.rows >= plant.n_outputs):
            raise InvalidArgumentError(f"rows must be output indices in [0, {plant.n_outputs})")
        self.n_inputs = plant.n_inputs
        self.n_outputs = int(self.rows.size)
        names = plant.output_names()
        self.labels = [names[i] for i in self.rows]

    @property
    def jacobian(self) -> Any:
        """``u -> dh/du`` of the kept rows."""
        return lambda u: self.plant.jacobian(u)[self.rows]

    def apply(self, u: FloatArray) -> FloatArray:
        """The kept outputs at ``u``."""
        return np.asarray(self.plant.apply(u), dtype=float)[self.rows]

    def reset(self) -> None:
        """Reset the full plant."""
        self.plant.reset()


def measured_problem(plant: Any, rows: ArrayLike, **options: Any
                     ) -> tuple[MeasuredOutputs, Problem]:
    """:func:`~feedbackopt.grid.grid_problem` of ``plant`` on the outputs ``rows`` only.

    The cost is the set-point cost (eq. (4)'s Phi depends on u only here), the input
    set the capability set and the output set the voltage band and loading limits of
    the kept rows.

    Parameters
    ----------
    plant : GridPlant
        The full plant.
    rows : array_like of int
        The measured outputs.
    **options
        Passed to :func:`~feedbackopt.grid.grid_problem` (``v_min``, ``v_max``,
        ``max_loading``, ``facets``, ...); output terms of the cost
        (``voltage_weight``, ``loss_weight``) are not supported here.

    Returns
    -------
    view : MeasuredOutputs
    problem : Problem
    """
    from .problems import grid_problem

    for key in ("voltage_weight", "loss_weight"):
        if options.get(key):
            raise InvalidArgumentError(f"{key} is not supported by measured_problem: its cost "
                                       "depends on the set-points only")
    view = MeasuredOutputs(plant, rows)
    full = grid_problem(plant, **options)
    assert full.output_set is not None  # grid_problem always has one
    lo, hi = full.output_set.bounding_box()
    cost = Cost(full.cost.fun, full.cost.grad_u, lambda u, y: np.zeros(np.shape(y)))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="input_set is unbounded")
        problem = Problem(cost, full.input_set, Box(lo[view.rows], hi[view.rows]))
    return view, problem
