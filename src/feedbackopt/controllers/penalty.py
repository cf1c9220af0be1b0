"""The inexact quadratic penalty method with input projection."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import check_positive
from ..problem import Problem
from ._qp import project_onto
from .base import Controller, SensitivityLike, StepInfo

FloatArray = NDArray[np.float64]

__all__ = ["Penalty"]


class Penalty(Controller):
    """Projected gradient descent on a quadratic penalty of the output constraints.

    Minimizes ``Phi~(u) + weight/2 * ||max{0, C h(u) - d}||^2`` over U by

    .. math::

        u^+ = P_{\\mathcal U}\\big(u - \\alpha\\,[\\nabla\\tilde\\Phi(u)
              + \\text{weight}\\,(C\\nabla h(u))^T \\max\\{0, C y - d\\}]\\big),

    the inexact penalty approach named in the paper's introduction. Its fixed
    points violate active output constraints by O(1/weight): the constraints are
    soft.

    Parameters
    ----------
    problem : Problem
    step_size : float
        alpha > 0.
    weight : float
        Penalty weight > 0.
    sensitivity : callable, array_like or None
        As for :class:`ProjectedGradient`.
    """

    name = "penalty"

    def __init__(
        self,
        problem: Problem,
        step_size: float,
        weight: float,
        sensitivity: SensitivityLike = None,
    ) -> None:
        super().__init__(problem, step_size, sensitivity)
        self.weight = check_positive(weight, "weight")
        self._c, self._d = problem.output_inequalities()
        q = problem.input_set.n_inequalities
        self._no_input_mult = np.zeros(q)
        self._no_active = np.zeros(q, dtype=bool)
        self._no_slack = np.zeros(self._c.shape[0])

    def step(self, u: ArrayLike, y: ArrayLike) -> StepInfo:
        """One penalty-gradient step from input ``u`` and measured output ``y``."""
        u = np.asarray(u, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if not self._checked:
            self._check_first(u, y)
        jac = self.sensitivity(u)
        grad = self.problem.cost.total_gradient(u, y, jac)
        excess = np.maximum(self._c @ y - self._d, 0.0)
        grad = grad + self.weight * (self._c @ jac).T @ excess
        u_next = project_onto(self.problem.input_set, u - self.step_size * grad)
        residual = float(np.linalg.norm(u_next - u)) / self.step_size
        mu = self.weight * excess  # the multiplier estimate of the penalty method
        return StepInfo(u_next, (u_next - u) / self.step_size, residual, self._no_input_mult,
                        mu, self._no_active, mu > 0.0, False, self._no_slack)
