"""The row layout of :class:`~feedbackopt.ProjectedGradient`'s step QP (eq. (11)): the input
set's rows or box, the output rows ``C y <= d``, and the map from the QP's signed
multipliers to the paper's ``[nu; mu]``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray


class StepLayout:
    """The attributes :func:`bind_layout` and :func:`~._metric.bind_metric` set (typed)."""

    _input_is_box: bool
    _n_in_rows: int
    _n_out_rows: int
    _out_sides: NDArray[np.intp]
    _n_ineq_out: int
    _n_var_bounds: int
    _mult_gather: NDArray[np.intp]
    _mult_sign: NDArray[np.float64]
    _q: int
    _zero_slack: NDArray[np.float64]
    _input_box_bounds: tuple[Any, Any]
    _metric: Any
    _metric_fun: Callable[[NDArray[np.float64]], Any] | None
    _metric_given: bool


def bind_layout(ctrl: Any, problem: Any) -> None:
    """Set the controller's row counts and multiplier maps for ``problem``.

    Parameters
    ----------
    ctrl : ProjectedGradient
        The controller (after the base class bound the output bounds ``_out_lower``,
        ``_out_upper``).
    problem : Problem
        Its problem.
    """
    p = problem.n_inputs
    inp = problem.input_set
    ctrl._input_is_box = inp.is_box
    ctrl._n_in_rows = 0 if ctrl._input_is_box else inp.n_rows
    ctrl._n_out_rows = ctrl._out_lower.size
    # rows of C y <= d (as_inequalities) that each two-sided output row stands for
    ctrl._out_sides = np.isfinite(ctrl._out_lower).astype(np.intp) + np.isfinite(ctrl._out_upper)
    ctrl._n_ineq_out = int(ctrl._out_sides.sum())
    ctrl._n_var_bounds = p if ctrl._input_is_box else 0
    # signed QP multipliers (bounds or input rows, then output rows) -> [nu; mu]
    rows_in, signs_in = inp.signed_row_map()
    gathers, signs = [rows_in], [signs_in]
    n_in_signed = p if ctrl._input_is_box else ctrl._n_in_rows
    if problem.output_set is not None:
        rows_out, signs_out = problem.output_set.signed_row_map()
        gathers.append(n_in_signed + rows_out)
        signs.append(signs_out)
    ctrl._mult_gather = np.concatenate(gathers)
    ctrl._mult_sign = np.concatenate(signs)
    ctrl._q = problem.n_input_constraints
    ctrl._zero_slack = np.zeros(problem.n_output_constraints)
    ctrl._zero_slack.flags.writeable = False
    if ctrl._input_is_box:
        ctrl._input_box_bounds = (inp.lower_rows, inp.upper_rows)
