"""The projected augmented saddle-point (primal-dual) scheme of section V."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import as_vector, check_positive
from ..problem import Problem
from ._qp import project_onto
from .base import Controller, SensitivityLike, StepInfo

FloatArray = NDArray[np.float64]

__all__ = ["PrimalDual"]


class PrimalDual(Controller):
    """Projected augmented primal-dual scheme, as written in section V of the paper.

    With the augmented Lagrangian
    ``L(u, mu) = Phi~(u) + mu^T (C h(u) - d) + rho/2 ||max{0, C h(u) - d}||^2``,

    .. math::

        u^+ = P_{\\mathcal U}(u - \\alpha \\nabla_u L^T), \\qquad
        \\mu^+ = \\max\\{0, \\mu + \\gamma \\nabla_\\mu L^T\\}

    where ``h(u)`` is replaced by the measured ``y`` and ``dh/du`` by the sensitivity.

    Parameters
    ----------
    problem : Problem
    step_size : float
        alpha > 0, the primal step size.
    dual_step_size : float
        gamma > 0, the dual step size.
    augmentation : float
        rho >= 0, the augmentation parameter.
    sensitivity : callable, array_like or None
        As for :class:`ProjectedGradient`.
    dual_initial : array_like, optional
        mu_0 >= 0 (default zeros), one entry per output row.
    """

    name = "primal-dual"

    def __init__(
        self,
        problem: Problem,
        step_size: float,
        dual_step_size: float,
        augmentation: float = 0.0,
        sensitivity: SensitivityLike = None,
        *,
        dual_initial: ArrayLike | None = None,
    ) -> None:
        super().__init__(problem, step_size, sensitivity)
        self.dual_step_size = check_positive(dual_step_size, "dual_step_size")
        self.augmentation = check_positive(augmentation, "augmentation", allow_zero=True)
        self._c, self._d = problem.output_inequalities()
        l_rows = self._c.shape[0]
        if dual_initial is None:
            self._mu0 = np.zeros(l_rows)
        else:
            self._mu0 = as_vector(dual_initial, "dual_initial", size=l_rows)
            if np.any(self._mu0 < 0):
                from ..errors import InvalidArgumentError

                raise InvalidArgumentError("dual_initial must be >= 0 (a multiplier)")
        self.mu = self._mu0.copy()
        q = problem.input_set.n_inequalities
        self._no_input_mult = np.zeros(q)
        self._no_active = np.zeros(q, dtype=bool)
        self._no_slack = np.zeros(l_rows)

    def reset(self) -> None:
        """Reset the dual variable to its initial value."""
        super().reset()
        self.mu = self._mu0.copy()

    def dual_state(self) -> FloatArray:
        """The current dual variable mu."""
        return self.mu

    def step(self, u: ArrayLike, y: ArrayLike) -> StepInfo:
        """One primal-dual step from input ``u`` and measured output ``y``."""
        u = np.asarray(u, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if not self._checked:
            self._check_first(u, y)
        jac = self.sensitivity(u)
        grad = self.problem.cost.total_gradient(u, y, jac)
        g_rows = self._c @ y - self._d
        weight = self.mu + self.augmentation * np.maximum(g_rows, 0.0)
        grad_l = grad + (self._c @ jac).T @ weight
        u_next = project_onto(self.problem.input_set, u - self.step_size * grad_l)
        mu_next = np.maximum(0.0, self.mu + self.dual_step_size * g_rows)
        residual = max(float(np.linalg.norm(u_next - u)) / self.step_size,
                       float(np.linalg.norm(mu_next - self.mu)) / self.dual_step_size)
        self.mu = mu_next
        return StepInfo(u_next, (u_next - u) / self.step_size, residual, self._no_input_mult,
                        mu_next.copy(), self._no_active, mu_next > 0.0, False, self._no_slack)
