"""The inexact quadratic penalty method with input projection."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import check_positive
from ..errors import InvalidTypeError
from ..problem import Problem
from .base import Controller, SensitivityLike, StepInfo, take_deprecated_positional
from .primal_dual import penalized_primal_step
from .registry import register_controller

FloatArray = NDArray[np.float64]

__all__ = ["Penalty"]

_DEFAULTS: dict[str, Any] = {"weight": None, "sensitivity": None}


@register_controller("penalty")
class Penalty(Controller):
    """Projected gradient descent on a quadratic penalty of the output constraints.

    Minimizes ``Phi~(u) + weight/2 * ||max{0, C h(u) - d}||^2`` over U by

    .. math::

        u^+ = P_{\\mathcal U}\\big(u - \\alpha\\,[\\nabla\\tilde\\Phi(u)
              + \\text{weight}\\,(C\\nabla h(u))^T \\max\\{0, C y - d\\}]\\big),

    the inexact penalty approach named in the paper's introduction: the primal step of
    :class:`PrimalDual` with mu = 0 and rho = weight (:func:`penalized_primal_step`). Its
    fixed points violate active output constraints by O(1/weight): the constraints are
    soft.

    Parameters
    ----------
    problem : Problem
        The problem, eq. (4).
    step_size : float
        alpha > 0.
    weight : float
        Keyword-only (required). Penalty weight > 0.
    sensitivity : callable, array_like or None
        Keyword-only. As for :class:`ProjectedGradient`.
    solver : str
        Keyword-only. QP backend of the projection onto a polyhedral U ("auto").
    """

    name = "penalty"

    def __init__(
        self,
        problem: Problem,
        step_size: float,
        *args: Any,
        weight: float | None = None,
        sensitivity: SensitivityLike = None,
        solver: str = "auto",
    ) -> None:
        opts = take_deprecated_positional("Penalty", args, ("weight", "sensitivity"),
                                          {"weight": weight, "sensitivity": sensitivity}, _DEFAULTS)
        super().__init__(problem, step_size, sensitivity=opts["sensitivity"], solver=solver)
        if opts["weight"] is None:
            raise InvalidTypeError("Penalty() needs weight=<penalty weight > 0>")
        self.weight = check_positive(opts["weight"], "weight")
        self._c, self._d = problem.output_inequalities()
        q = problem.input_set.n_inequalities
        self._no_input_mult = np.zeros(q)
        self._no_active = np.zeros(q, dtype=bool)
        self._no_slack = np.zeros(self._c.shape[0])

    def _weight(self, g_rows: FloatArray) -> FloatArray:
        return self.weight * np.maximum(g_rows, 0.0)

    def step(self, u: ArrayLike, y: ArrayLike) -> StepInfo:
        """One penalty-gradient step from input ``u`` and measured output ``y``.

        Raises
        ------
        ModelError
            If the sensitivity or a cost gradient fails its check.
        """
        u, y = self._step_inputs(u, y)
        self._step_index += 1
        u_next, g_rows = penalized_primal_step(self, u, y, self._c, self._d, self._weight)
        residual = float(np.linalg.norm(u_next - u)) / self.step_size
        mu = self.weight * np.maximum(g_rows, 0.0)  # the multiplier estimate of the penalty method
        return StepInfo(u_next=u_next, direction=(u_next - u) / self.step_size, residual=residual,
                        input_multipliers=self._no_input_mult, output_multipliers=mu,
                        active_input=self._no_active, active_output=mu > 0.0, relaxed=False,
                        slack=self._no_slack, n_kept_rows=int(self._c.shape[0]))
