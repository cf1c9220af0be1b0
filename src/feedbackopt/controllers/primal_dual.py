"""The projected augmented saddle-point (primal-dual) scheme of section V."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._qp import project_onto, sparse_if_large_and_mostly_zero
from .._validation import as_vector, check_positive
from ..errors import InvalidArgumentError, InvalidTypeError, SolverError
from ..problem import Problem
from ..sensitivity import is_sensitivity_operator
from .base import (
    Controller,
    SensitivityLike,
    StepInfo,
    _checked_product,
    take_deprecated_positional,
)
from .registry import register_controller

FloatArray = NDArray[np.float64]

__all__ = ["PrimalDual", "penalized_primal_step"]

_DEFAULTS: dict[str, Any] = {"dual_step_size": None, "augmentation": 0.0, "sensitivity": None}


def penalized_primal_step(ctrl: Controller, u: FloatArray, y: FloatArray,
                          rows: FloatArray, rhs: FloatArray, weight_of: Any) -> tuple[FloatArray, FloatArray]:
    """The primal step shared by :class:`PrimalDual` and :class:`~feedbackopt.Penalty`.

    .. math::

        u^+ = P_{\\mathcal U}\\big(u - \\alpha\\,[\\nabla\\tilde\\Phi(u)^T
              + (C\\nabla h(u))^T \\omega]\\big), \\qquad \\omega = \\text{weight\\_of}(C y - d)

    with ``y`` the measurement and ``dh/du`` the controller's sensitivity (checked).

    Parameters
    ----------
    ctrl : Controller
        The controller (its sensitivity, cost gradient, step size and solver).
    u, y : ndarray
        Current input and measured output.
    rows, rhs : ndarray
        C and d of ``Y = {y : C y <= d}``.
    weight_of : callable
        ``g -> omega`` from the row values ``g = C y - d``.

    Returns
    -------
    (u_next, g) : tuple of ndarray
        The next input (in U, finite) and the row values ``C y - d``.
    """
    jac = ctrl.sensitivity(u)
    grad = ctrl.cost_gradient(u, y, jac)
    g_rows = rows @ y - rhs
    omega = weight_of(g_rows)
    if omega is not None and rows.shape[0]:
        back = np.asarray(rows.T @ omega, dtype=np.float64)
        if is_sensitivity_operator(jac):  # rows and products (feeder scale): one J^T v
            grad = grad + _checked_product(jac.rmatvec, back, grad.shape, "rmatvec",
                                           ctrl._where, u)
        else:
            grad = grad + jac.T @ back
    inp = ctrl.problem.input_set
    target = u - ctrl.step_size * grad
    if inp.is_box:
        u_next = np.clip(target, inp.lower_rows, inp.upper_rows)
    else:
        matrix = getattr(ctrl, "_input_matrix", None)
        if matrix is None:  # once, not at every projection (see project_onto)
            matrix = sparse_if_large_and_mostly_zero(inp.matrix)
            ctrl._input_matrix = matrix  # type: ignore[attr-defined]
        try:
            u_next = project_onto(target, matrix, inp.lower_rows, inp.upper_rows,
                                  solver=ctrl.solver)
        except SolverError as exc:
            raise SolverError(_projection_failure(ctrl, inp, matrix, exc, u)) from exc
    if not np.isfinite(u_next).all():
        raise SolverError(f"the primal step is not finite ({ctrl._where(u)})")
    return np.asarray(u_next, dtype=np.float64), g_rows


def _projection_failure(ctrl: Any, inp: Any, matrix: Any, exc: Exception, u: FloatArray) -> str:
    """Why the projection onto U failed, in words: the solver, the set and what is odd about it."""
    from .._qp import resolve_solver
    from ..sets import ConstraintSet

    sparse = hasattr(matrix, "tocsc")
    solver = resolve_solver(ctrl.solver, n_vars=inp.dim, sparse=sparse)
    text = (f"{type(ctrl).__name__}: the projection of the primal step onto U failed "
            f"({exc}); solver {solver!r}"
            + (" (solver='auto')" if ctrl.solver == "auto" else "")
            + f", U a {type(inp).__name__} of {inp.lower_rows.size} rows in {inp.dim} "
            f"variables ({'sparse' if sparse else 'dense'})")
    # the general bounding box costs 2 * dim LPs: only for small sets or a set's own cheap one
    cheap = type(inp).bounding_box is not ConstraintSet.bounding_box or inp.dim <= 50
    if cheap:
        lo, hi = inp.bounding_box()
        flat = np.flatnonzero(np.isfinite(lo) & (hi - lo <= 1e-12 * np.maximum(1.0, np.abs(lo))))
        if flat.size:
            names = getattr(ctrl.problem, "input_names", None) or []
            first = names[int(flat[0])] if len(names) > int(flat[0]) else f"u[{int(flat[0])}]"
            text += (f"; U is flat: {flat.size} of {inp.dim} inputs can take one value only "
                     f"(e.g. {first} = {lo[flat[0]]:g}), so U has no interior, which some "
                     "QP solvers fail on (fix the bounds, e.g. a unit rated at 0)")
    return f"{text} ({ctrl._where(u)})"


@register_controller("primal-dual")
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
        The problem, eq. (4).
    step_size : float
        alpha > 0, the primal step size.
    dual_step_size : float
        Keyword-only (required). gamma > 0, the dual step size.
    augmentation : float
        Keyword-only. rho >= 0, the augmentation parameter.
    sensitivity : callable, array_like or None
        Keyword-only. As for :class:`ProjectedGradient`.
    solver : str
        Keyword-only. QP backend of the projection onto a polyhedral U ("auto").
    dual_initial : array_like, optional
        mu_0 >= 0 (default zeros), one entry per output row.
    """

    name = "primal-dual"

    def __init__(
        self,
        problem: Problem,
        step_size: float,
        *args: Any,
        dual_step_size: float | None = None,
        augmentation: float = 0.0,
        sensitivity: SensitivityLike = None,
        solver: str = "auto",
        dual_initial: ArrayLike | None = None,
    ) -> None:
        opts = take_deprecated_positional(
            "PrimalDual", args, ("dual_step_size", "augmentation", "sensitivity"),
            {"dual_step_size": dual_step_size, "augmentation": augmentation,
             "sensitivity": sensitivity}, _DEFAULTS)
        super().__init__(problem, step_size, sensitivity=opts["sensitivity"], solver=solver)
        if opts["dual_step_size"] is None:
            raise InvalidTypeError("PrimalDual() needs dual_step_size=<gamma > 0>")
        self.dual_step_size = check_positive(opts["dual_step_size"], "dual_step_size")
        self.augmentation = check_positive(opts["augmentation"], "augmentation", allow_zero=True)
        self._c, self._d = problem.output_inequalities()
        l_rows = self._c.shape[0]
        if dual_initial is None:
            self._mu0 = np.zeros(l_rows)
        else:
            self._mu0 = as_vector(dual_initial, "dual_initial", size=l_rows)
            if np.any(self._mu0 < 0):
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

    def _weight(self, g_rows: FloatArray) -> FloatArray:
        return self.mu + self.augmentation * np.maximum(g_rows, 0.0)

    def step(self, u: ArrayLike, y: ArrayLike) -> StepInfo:
        """One primal-dual step from input ``u`` and measured output ``y``.

        Raises
        ------
        ModelError
            If the sensitivity or a cost gradient fails its check.
        """
        u, y = self._step_inputs(u, y)
        self._step_index += 1
        u_next, g_rows = penalized_primal_step(self, u, y, self._c, self._d, self._weight)
        mu_next = np.maximum(0.0, self.mu + self.dual_step_size * g_rows)
        residual = max(float(np.linalg.norm(u_next - u)) / self.step_size,
                       float(np.linalg.norm(mu_next - self.mu)) / self.dual_step_size)
        self.mu = mu_next
        return StepInfo(u_next=u_next, direction=(u_next - u) / self.step_size, residual=residual,
                        input_multipliers=self._no_input_mult, output_multipliers=mu_next.copy(),
                        active_input=self._no_active, active_output=mu_next > 0.0, relaxed=False,
                        slack=self._no_slack, n_kept_rows=int(self._c.shape[0]))
