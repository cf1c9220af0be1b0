"""The continuous-time projected gradient flow of the paper's appendix.

On the feasible set ``U~ = {u : A u <= b, C h(u) <= d}`` (eq. (5)) the flow is

.. math::

    \\dot u = \\Pi^G_{\\tilde{\\mathcal U}}\\big[-G(u)^{-1}\\nabla\\tilde\\Phi(u)^T\\big](u)
    \\qquad \\text{(eq. (22))}

where :math:`\\Pi^G` is the G(u)-norm projection onto the tangent cone
:math:`T_u\\tilde{\\mathcal U}` (eqs. (21) and (23)). Lemma 6 states
that the step direction :math:`\\sigma_\\alpha(u)` of the discrete controller tends to
this vector field as :math:`\\alpha \\to 0^+`.

:func:`tangent_cone_projection` evaluates eq. (23) at a point,
:func:`projected_gradient_field` the right-hand side of eq. (22), and
:func:`integrate_flow` integrates eq. (22) by a projected Euler scheme.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._qp import solve_qp_once
from ._text import plural
from ._validation import as_matrix, as_vector, check_int, check_positive, check_spd, dense_float
from .errors import InvalidArgumentError, SolverError
from .problem import Problem

FloatArray = NDArray[np.float64]
MapLike = Callable[[FloatArray], ArrayLike]
MetricLike = Callable[[FloatArray], ArrayLike] | ArrayLike | None
FlowStatus = Literal["converged", "t_final", "restoration_failed"]

logger = logging.getLogger(__name__)

__all__ = [
    "FlowResult",
    "active_constraints",
    "integrate_flow",
    "projected_gradient_field",
    "tangent_cone_projection",
]


def _metric_at(metric: MetricLike, u: FloatArray) -> FloatArray:
    p = u.size
    if metric is None:
        return np.eye(p)
    g = metric(u) if callable(metric) else metric
    return check_spd(as_matrix(g, "metric", shape=(p, p)), "metric")


def active_constraints(
    problem: Problem,
    u: ArrayLike,
    h: MapLike,
    *,
    active_tol: float = 1e-9,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """The index sets I^U_u and I^Y_h(u) of active constraints (section II-A).

    Parameters
    ----------
    problem : Problem
    u : array_like (p,)
        The point.
    h : callable
        The steady-state map ``u -> y``.
    active_tol : float
        A row counts as active when ``A_j u - b_j >= -active_tol`` (and likewise
        ``C_i h(u) - d_i >= -active_tol``).

    Returns
    -------
    active_input, active_output : ndarray of bool
        One entry per row of ``problem.input_set.as_inequalities()`` and of
        ``problem.output_set.as_inequalities()``.
    """
    uu = as_vector(u, "u", size=problem.n_inputs)
    a, b = problem.input_set.as_inequalities()
    c, d = problem.output_inequalities()
    y = np.asarray(h(uu), dtype=np.float64)
    return a @ uu - b >= -active_tol, c @ y - d >= -active_tol


def tangent_cone_projection(
    problem: Problem,
    u: ArrayLike,
    vector: ArrayLike,
    h: MapLike,
    jacobian: MapLike,
    *,
    metric: MetricLike = None,
    active_tol: float = 1e-9,
) -> FloatArray:
    """G-norm projection of a vector onto the tangent cone of U~ at u, eq. (23).

    .. math::

        \\Pi^G_{\\tilde{\\mathcal U}}[f](u) = \\arg\\min_{w \\in T_u\\tilde{\\mathcal U}}
        \\|w - f\\|^2_{G(u)},\\qquad
        T_u\\tilde{\\mathcal U} = \\{w : A_{I^U_u} w \\le 0,\\;
        C_{I^Y_{h(u)}} \\nabla h(u) w \\le 0\\}

    (eq. (21), which needs LICQ of U~ at u). The QP is solved by
    :func:`feedbackopt._qp.solve_qp_once`.

    Parameters
    ----------
    problem : Problem
    u : array_like (p,)
        A point of U~ (points outside U~ are treated with the rows active within
        ``active_tol``; the tangent cone is only defined on U~).
    vector : array_like (p,)
        The vector f(u) to project.
    h, jacobian : callable
        The steady-state map ``u -> y`` and its jacobian ``u -> dh/du`` (n, p).
    metric : callable, array_like or None
        G(u): None for the identity, a constant SPD matrix or ``u -> (p, p)``.
    active_tol : float
        Tolerance of :func:`active_constraints`.

    Returns
    -------
    ndarray (p,)
        The projected vector.

    Raises
    ------
    SolverError
        If the projection QP fails (it is always feasible: w = 0 is in the cone).
    """
    uu = as_vector(u, "u", size=problem.n_inputs)
    f = as_vector(vector, "vector", size=problem.n_inputs)
    act_in, act_out = active_constraints(problem, uu, h, active_tol=active_tol)
    if not (act_in.any() or act_out.any()):
        return f.copy()
    a, _ = problem.input_set.as_inequalities()
    c, _ = problem.output_inequalities()
    jac = dense_float(jacobian(uu))
    rows = np.vstack([a[act_in], (c @ jac)[act_out]])
    g = _metric_at(metric, uu)
    sol = solve_qp_once(g, -(g @ f), rows, row_lower=np.full(rows.shape[0], -np.inf),
                        row_upper=np.zeros(rows.shape[0]))
    if sol.x is None:
        raise SolverError(f"the tangent-cone projection QP failed at u={uu.tolist()} "
                          f"({sol.status})")
    return np.asarray(sol.x, dtype=np.float64)


def _reduced_gradient(problem: Problem, u: FloatArray, h: MapLike, jacobian: MapLike) -> FloatArray:
    y = np.asarray(h(u), dtype=np.float64)
    return problem.cost.total_gradient(u, y, dense_float(jacobian(u)))


def projected_gradient_field(
    problem: Problem,
    u: ArrayLike,
    h: MapLike,
    jacobian: MapLike,
    *,
    metric: MetricLike = None,
    active_tol: float = 1e-9,
) -> FloatArray:
    """Right-hand side of the projected gradient flow, eq. (22).

    ``Pi^G[-G(u)^{-1} grad Phi~(u)^T](u)`` with ``grad Phi~ = grad_u Phi + dh/du^T grad_y Phi``
    at ``y = h(u)``. By Lemma 6 this is the limit of the discrete step direction
    ``sigma_alpha(u)`` as ``alpha -> 0``.

    Parameters
    ----------
    problem : Problem
    u : array_like (p,)
        A point of U~.
    h, jacobian : callable
        The steady-state map and its jacobian.
    metric : callable, array_like or None
        G(u), as for :class:`feedbackopt.ProjectedGradient`.
    active_tol : float
        Tolerance of :func:`active_constraints`.

    Returns
    -------
    ndarray (p,)
    """
    uu = as_vector(u, "u", size=problem.n_inputs)
    g = _metric_at(metric, uu)
    f = -np.linalg.solve(g, _reduced_gradient(problem, uu, h, jacobian))
    return tangent_cone_projection(problem, uu, f, h, jacobian, metric=g,
                                   active_tol=active_tol)


@dataclass
class FlowResult:
    """A solution of eq. (22) computed by :func:`integrate_flow`.

    Attributes
    ----------
    t : ndarray (k+1,)
        Times.
    u : ndarray (k+1, p)
        The state at those times.
    velocity : ndarray (k+1, p)
        The vector field of eq. (22) at each state.
    cost : ndarray (k+1,)
        Phi~(u) along the solution.
    violation : ndarray (k+1,)
        Largest violation of the constraints of U~ (input and output rows).
    status : str
        "converged" (the field's norm fell below ``tol``), "t_final", or
        "restoration_failed" (an Euler step could not be returned to U~).
    message : str
        What happened, in words.
    dt : float
        The Euler step.
    n_restorations : int
        Steps whose Euler point left U~ and was projected back.
    """

    t: FloatArray
    u: FloatArray
    velocity: FloatArray
    cost: FloatArray
    violation: FloatArray
    status: FlowStatus
    message: str
    dt: float
    n_restorations: int

    @property
    def u_final(self) -> FloatArray:
        """The last state."""
        return self.u[-1]


def _violation(problem: Problem, u: FloatArray, h: MapLike) -> float:
    a, b = problem.input_set.as_inequalities()
    c, d = problem.output_inequalities()
    y = np.asarray(h(u), dtype=np.float64)
    vals = np.concatenate([a @ u - b, c @ y - d])
    return float(max(0.0, vals.max(initial=0.0)))


def _restore(
    problem: Problem,
    point: FloatArray,
    h: MapLike,
    jacobian: MapLike,
    metric: FloatArray,
    tol: float,
    max_iter: int,
) -> FloatArray | None:
    """G-norm projection of ``point`` onto U~ by sequential linearization of h.

    Iterates ``x+ = argmin ||x - point||_G^2 s.t. A x <= b, C (h(x) + dh/du(x) (x+ - x)) <= d - tol/2``
    until the violation is below ``tol``; None if it does not get there. The margin
    ``tol / 2`` must exceed the QP solver's primal tolerance (1e-10 for DAQP).
    """
    a, b = problem.input_set.as_inequalities()
    c, d = problem.output_inequalities()
    x = point.copy()
    margin = 0.5 * tol  # aim inside U~: the QP solver meets its rows only to ~1e-10
    for _ in range(max_iter):
        if _violation(problem, x, h) <= tol:
            return x
        jac = dense_float(jacobian(x))
        y = np.asarray(h(x), dtype=np.float64)
        rows = np.vstack([a, c @ jac])
        upper = np.concatenate([b, d - c @ y + c @ jac @ x - margin])
        sol = solve_qp_once(metric, -(metric @ point), rows,
                            row_lower=np.full(rows.shape[0], -np.inf), row_upper=upper)
        if sol.x is None:
            return None
        x = np.asarray(sol.x, dtype=np.float64)
    return x if _violation(problem, x, h) <= tol else None


def _euler_step(problem: Problem, h: MapLike, jacobian: MapLike, u: FloatArray, v: FloatArray,
                step: float, g: FloatArray, restore_tol: float,
                max_restore_iter: int) -> tuple[FloatArray | None, bool]:
    """``u + step * v``, projected back onto U~ when it left it; (None, True) if that failed."""
    nxt = u + step * v
    if _violation(problem, nxt, h) <= restore_tol:
        return nxt, False
    return _restore(problem, nxt, h, jacobian, g, restore_tol, max_restore_iter), True


def _flow_arguments(problem: Problem, h: MapLike, u0: ArrayLike, *, t_final: float, dt: float,
                    tol: float, active_tol: float, restore_tol: float, max_restore_iter: int
                    ) -> tuple[FloatArray, tuple[float, float, float, float, float], int]:
    """:func:`integrate_flow`'s start and tolerances, checked (InvalidArgumentError naming each)."""
    uu = as_vector(u0, "u0", size=problem.n_inputs)
    t_final = check_positive(t_final, "t_final")
    dt = check_positive(dt, "dt")
    tol = check_positive(tol, "tol", allow_zero=True)
    active_tol = check_positive(active_tol, "active_tol")
    restore_tol = check_positive(restore_tol, "restore_tol")
    max_restore_iter = check_int(max_restore_iter, "max_restore_iter")
    if not restore_tol < active_tol:
        raise InvalidArgumentError(
            f"restore_tol ({restore_tol:g}) must be smaller than active_tol ({active_tol:g})"
        )
    viol0 = _violation(problem, uu, h)
    if viol0 > active_tol:
        raise InvalidArgumentError(
            f"u0 = {uu.tolist()} is not in U~ (violation {viol0:.3g}); the projected "
            "gradient flow is defined on the feasible set only"
        )
    return uu, (t_final, dt, tol, active_tol, restore_tol), max_restore_iter


def integrate_flow(
    problem: Problem,
    h: MapLike,
    jacobian: MapLike,
    u0: ArrayLike,
    *,
    t_final: float,
    dt: float = 1e-3,
    metric: MetricLike = None,
    tol: float = 1e-8,
    active_tol: float = 1e-7,
    restore_tol: float = 1e-9,
    max_restore_iter: int = 20,
) -> FlowResult:
    """Integrate the projected gradient flow, eq. (22), by projected Euler steps.

    Each step is ``u~ = u_k + dt * Pi^G[-G^{-1} grad Phi~^T](u_k)``; when ``u~`` leaves
    U~ (a curved output boundary, or a constraint reached during the step) it is
    mapped back by the G-norm projection onto U~, computed by sequentially
    linearizing h (a few QPs). Every state is in U~ up to ``restore_tol``.

    Accuracy: the scheme is first order. Where the active set is constant the
    global error is O(dt) (explicit Euler on the constraint manifold, with an
    O(dt^2) restoration per step); a change of the active set costs O(dt) once.
    Compare two step sizes (e.g. ``dt`` and ``dt / 2``) to measure the error of a
    given run; :mod:`feedbackopt.reproduce` does so and reports it.

    Parameters
    ----------
    problem : Problem
    h, jacobian : callable
        The steady-state map ``u -> y`` and its jacobian ``u -> dh/du``.
    u0 : array_like (p,)
        Initial state; must lie in U~ (the flow is only defined there).
    t_final : float
        Final time.
    dt : float
        Euler step.
    metric : callable, array_like or None
        G(u), as for :class:`feedbackopt.ProjectedGradient`.
    tol : float
        The run stops with status "converged" once ``||u'|| <= tol``.
    active_tol : float
        Tolerance of :func:`active_constraints`; must exceed ``restore_tol``.
    restore_tol, max_restore_iter : float, int
        Feasibility tolerance and iteration cap of the restoration.

    Returns
    -------
    FlowResult

    Raises
    ------
    InvalidArgumentError
        If ``u0`` is not in U~ or the tolerances are inconsistent.
    """
    uu, (t_final, dt, tol, active_tol, restore_tol), max_restore_iter = _flow_arguments(
        problem, h, u0, t_final=t_final, dt=dt, tol=tol, active_tol=active_tol,
        restore_tol=restore_tol, max_restore_iter=max_restore_iter)
    n_max = int(np.ceil(t_final / dt))
    ts = [0.0]
    us = [uu]
    vs: list[FloatArray] = []
    n_restore = 0
    status: FlowStatus = "t_final"
    message = f"reached t_final = {t_final:g}"
    for k in range(n_max):
        g = _metric_at(metric, us[-1])
        v = projected_gradient_field(problem, us[-1], h, jacobian, metric=g,
                                     active_tol=active_tol)
        vs.append(v)
        if float(np.linalg.norm(v)) <= tol:
            status = "converged"
            message = f"||du/dt|| <= {tol:g} at t = {ts[-1]:.6g} (after {plural(k, 'step')})"
            break
        step = min(dt, t_final - ts[-1])
        nxt, restored = _euler_step(problem, h, jacobian, us[-1], v, step, g, restore_tol,
                                    max_restore_iter)
        if nxt is None:
            status = "restoration_failed"
            message = f"could not return the Euler point {(us[-1] + step * v).tolist()} to U~"
            logger.warning("integrate_flow: %s", message)
            break
        n_restore += restored
        us.append(nxt)
        ts.append(ts[-1] + step)
    if len(vs) < len(us):
        vs.append(projected_gradient_field(problem, us[-1], h, jacobian, metric=metric,
                                           active_tol=active_tol))
    u_arr = np.array(us)
    cost = np.array([problem.reduced_cost(x, h) for x in u_arr])
    viol = np.array([_violation(problem, x, h) for x in u_arr])
    return FlowResult(np.array(ts), u_arr, np.array(vs), cost, viol, status, message, dt,
                      n_restore)
