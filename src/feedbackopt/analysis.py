"""Analysis tools for the paper's guarantees: KKT residual, alpha* of Lemma 5 (eq. (15)), V of eq. (10).

These functions read a :class:`~feedbackopt.Problem` (and, where the paper's
statement needs it, the plant's map ``h`` and its jacobian); they never change it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._validation import as_vector, check_int, check_positive, dense_float
from .errors import ShapeError
from .problem import Problem
from .sensitivity_check import (
    SensitivityCheck,
    check_sensitivity,
    finite_difference_jacobian,
    sensitivity_suggestion,
)
from .tracking import TrackingSummary, dynamic_regret, tracking_error, tracking_summary

FloatArray = NDArray[np.float64]
MapLike = Callable[[FloatArray], ArrayLike]

__all__ = [
    "TrackingSummary",
    "tracking_error",
    "dynamic_regret",
    "tracking_summary",
    "KKTResidual",
    "kkt_residual",
    "StepSizeBound",
    "step_size_bound",
    "lyapunov",
    "transient_violation_bound",
    "SensitivityCheck",
    "check_sensitivity",
    "finite_difference_jacobian",
    "sensitivity_suggestion",
]


@dataclass(frozen=True)
class KKTResidual:
    """Residuals of the first-order optimality conditions of problem (4).

    In the input coordinates (y = h(u)): ``grad Phi~(u) + A^T nu + (C dh/du)^T mu = 0``,
    ``A u <= b``, ``C y <= d``, ``nu, mu >= 0`` and complementary slackness.

    Attributes
    ----------
    stationarity : float
        ``||grad Phi~ + A^T nu + (C J)^T mu||_inf``.
    primal_input, primal_output : float
        Largest violation of ``A u <= b`` and of ``C y <= d``.
    dual_feasibility : float
        Largest negative part of the multipliers.
    complementarity : float
        ``max(|nu_j (A_j u - b_j)|, |mu_i (C_i y - d_i)|)``.
    input_multipliers, output_multipliers : ndarray
        The multipliers used (given, or estimated by non-negative least squares on
        the rows active within ``active_tol``).
    """

    stationarity: float
    primal_input: float
    primal_output: float
    dual_feasibility: float
    complementarity: float
    input_multipliers: FloatArray = field(repr=False)
    output_multipliers: FloatArray = field(repr=False)

    @property
    def max(self) -> float:
        """The largest of the residuals."""
        return max(self.stationarity, self.primal_input, self.primal_output,
                   self.dual_feasibility, self.complementarity)


def kkt_residual(
    problem: Problem,
    u: ArrayLike,
    y: ArrayLike,
    jacobian: MapLike | ArrayLike,
    input_multipliers: ArrayLike | None = None,
    output_multipliers: ArrayLike | None = None,
    *,
    active_tol: float = 1e-6,
) -> KKTResidual:
    """KKT residual of problem (4) at ``u`` with output ``y = h(u)``.

    Parameters
    ----------
    problem : Problem
    u : array_like (p,)
        The point.
    y : array_like (n,)
        The output at ``u`` (``h(u)``).
    jacobian : callable or array_like
        ``dh/du`` at ``u`` (a callable is evaluated at ``u``).
    input_multipliers, output_multipliers : array_like, optional
        nu (q,) and mu (l,) in the row order of ``as_inequalities()``, e.g. the last
        step's ``Result.input_multipliers[-1]``. When omitted they are estimated by
        non-negative least squares over the rows active within ``active_tol``.
    active_tol : float
        Rows with ``A_j u - b_j >= -active_tol`` count as active for that estimate.

    Returns
    -------
    KKTResidual
    """
    from scipy.optimize import nnls

    uu = as_vector(u, "u", size=problem.n_inputs)
    yy = as_vector(y, "y", size=problem.n_outputs)
    jac = dense_float(jacobian(uu) if callable(jacobian) else jacobian)
    want = (problem.n_outputs, problem.n_inputs)
    if jac.shape != want:
        raise ShapeError(f"jacobian must be (or return) the (n_outputs, n_inputs) = {want} "
                         f"matrix dh/du, got shape {jac.shape}")
    a, b = problem.input_set.as_inequalities()
    c, d = problem.output_inequalities()
    grad = problem.cost.total_gradient(uu, yy, jac)
    g_in = a @ uu - b
    g_out = c @ yy - d
    cj = c @ jac
    if input_multipliers is None or output_multipliers is None:
        act_in = g_in >= -active_tol
        act_out = g_out >= -active_tol
        m = np.vstack([a[act_in], cj[act_out]]).T
        nu = np.zeros(a.shape[0])
        mu = np.zeros(c.shape[0])
        if m.shape[1]:
            coef, _ = nnls(m, -grad)
            nu[act_in] = coef[: int(act_in.sum())]
            mu[act_out] = coef[int(act_in.sum()):]
    else:
        nu = as_vector(input_multipliers, "input_multipliers", size=a.shape[0])
        mu = as_vector(output_multipliers, "output_multipliers", size=c.shape[0])
    stat = grad + a.T @ nu + cj.T @ mu
    comp = np.concatenate([nu * g_in, mu * g_out])
    return KKTResidual(
        stationarity=float(np.max(np.abs(stat), initial=0.0)),
        primal_input=float(max(0.0, np.max(g_in, initial=0.0))),
        primal_output=float(max(0.0, np.max(g_out, initial=0.0))),
        dual_feasibility=float(max(0.0, -np.min(np.concatenate([nu, mu]), initial=0.0))),
        complementarity=float(np.max(np.abs(comp), initial=0.0)),
        input_multipliers=nu,
        output_multipliers=mu,
    )


@dataclass(frozen=True)
class StepSizeBound:
    """The pieces of Lemma 5's step-size bound, eq. (15).

    ``alpha_star = 2 lambda_min(G) / (L + xi * sum_i l_i)``.

    Attributes
    ----------
    alpha_star : float
        The estimated bound.
    cost_lipschitz : float
        L, Lipschitz constant of grad Phi~ on U.
    output_lipschitz : ndarray (l,)
        l_i, Lipschitz constants of C_i dh/du on U.
    multiplier_bound : float
        xi, the largest output multiplier mu_i*(u) of the step QP found on U.
    lambda_min_metric : float
        The smallest eigenvalue of G(u) found on U.
    step_size : float
        The alpha at which the multipliers were evaluated (they depend on it).
    n_samples : int
        Number of points of U evaluated.
    n_infeasible : int
        Points where the step QP was infeasible (Assumption 2 fails); the multiplier
        bound is taken over the others.
    method : dict
        How each piece was estimated, in words.
    """

    alpha_star: float
    cost_lipschitz: float
    output_lipschitz: FloatArray
    multiplier_bound: float
    lambda_min_metric: float
    step_size: float
    n_samples: int
    n_infeasible: int
    method: dict[str, str]

    @property
    def certifies(self) -> bool:
        """True if ``step_size < alpha_star`` (Lemma 5 then guarantees V non-increasing)."""
        return self.step_size < self.alpha_star


def step_size_bound(
    problem: Problem,
    h: MapLike,
    jacobian: MapLike,
    *,
    step_size: float,
    metric: Callable[[FloatArray], ArrayLike] | ArrayLike | None = None,
    n_samples: int = 400,
    seed: int = 0,
    points: ArrayLike | None = None,
    feasible_only: bool = False,
    fd_step: float = 1e-5,
) -> StepSizeBound:
    """Estimate alpha* of Lemma 5, eq. (15), by sampling U.

    ``alpha* = 2 lambda_min(G) / (L + xi * sum_i l_i)`` with L, l_i, xi and lambda_min(G)
    taken as the largest (smallest) values found at the sampled points.

    Parameters
    ----------
    problem : Problem
    h : callable
        The plant's steady-state map ``u -> y``.
    jacobian : callable
        ``u -> dh/du`` (n, p).
    step_size : float
        The alpha at which the step QP's multipliers are evaluated for xi
        (the multipliers of the step QP, eq. (9), depend on alpha).
    metric : callable, array_like or None
        G(u) as for :class:`~feedbackopt.ProjectedGradient`.
    n_samples : int
        Uniform samples of U (boxes also add their vertices up to 2^10 of them); >= 1.
    seed : int
        Seed of the samples.
    points : array_like (m, p), optional
        Evaluate at these points instead (e.g. a trajectory: a bound along it); m >= 1,
        finite.
    feasible_only : bool
        Take xi over the points of U~ (``h(u) in Y``, eq. (5)) only. The paper's xi is a
        supremum over all of U, but at points outside U~ the step QP's multipliers
        grow like 1/alpha, which makes that alpha* very conservative; starting in
        U~ with small steps, the iterates stay close to U~ (Lemma 4).
    fd_step : float
        Step (> 0) of the central finite differences for the Hessians.

    Returns
    -------
    StepSizeBound
        alpha* and its pieces. These are sampled estimates (lower estimates of the
        true suprema), not certified bounds.

    Raises
    ------
    InvalidArgumentError
        For an empty or non-finite ``points``, ``n_samples`` < 1 or ``fd_step`` <= 0.
    EmptySetError
        When the problem has output rows but no point gave a multiplier for xi (with
        ``feasible_only=True``: none of the points lies in U~; otherwise: the step QP was
        infeasible at every point): an alpha* from xi = 0 would certify nothing.
    """
    alpha = check_positive(step_size, "step_size")
    fd = check_positive(fd_step, "fd_step")
    pts = _bound_points(problem, points, n_samples, seed)
    c, _ = problem.output_inequalities()
    lip_cost, lip_out = _hessian_bounds(problem, h, jacobian, pts, fd)
    xi, lam_min, n_infeasible, n_skipped = _multiplier_bound(
        problem, h, jacobian, metric, alpha, pts, feasible_only)
    n_used = pts.shape[0] - n_infeasible - n_skipped
    if c.shape[0] and n_used == 0:
        from .errors import EmptySetError

        why = (f"none of the {pts.shape[0]} points lies in U~ (h(u) in Y) with feasible_only=True"
               if feasible_only and n_skipped else
               f"the step QP was infeasible at all {pts.shape[0]} points")
        raise EmptySetError(f"step_size_bound: no feasible point: {why}, so no multiplier bound xi "
                            "was found and alpha* would certify nothing; pass points of U~")
    denom = lip_cost + xi * float(lip_out.sum())
    alpha_star = 2.0 * lam_min / denom if denom > 0 else np.inf
    where = "the given points" if points is not None else f"{pts.shape[0]} points of U"
    method = {
        "cost_lipschitz": f"largest |eigenvalue| of the Hessian of Phi~ (central differences "
                          f"of its gradient, step {fd:g}) over {where}",
        "output_lipschitz": f"largest |eigenvalue| of the Hessian of each C_i h (central "
                            f"differences of the jacobian) over {where}",
        "multiplier_bound": f"largest output multiplier of the step QP at alpha={alpha:g}, "
                            f"y = h(u), over {where}"
                            + (f" in U~ ({n_skipped} outside U~ skipped)" if feasible_only else "")
                            + f" ({n_infeasible} with an infeasible QP skipped)",
        "lambda_min_metric": f"smallest eigenvalue of G(u) over {where}",
    }
    return StepSizeBound(alpha_star, lip_cost, lip_out, xi, lam_min, alpha, int(pts.shape[0]),
                         n_infeasible, method)


def _bound_points(problem: Problem, points: ArrayLike | None, n_samples: int,
                  seed: int) -> FloatArray:
    """The points of U at which :func:`step_size_bound` evaluates its pieces."""
    from ._validation import as_matrix
    from .errors import InvalidArgumentError

    p = problem.n_inputs
    if points is not None:
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim == 1 and pts.size == p:
            pts = pts.reshape(1, p)
        pts = as_matrix(pts, "points", shape=(None, p))
        if pts.shape[0] == 0:
            raise InvalidArgumentError("points must hold at least one point of U, got none")
        return pts
    pts = problem.input_set.sample(check_int(n_samples, "n_samples"), seed)
    if problem.input_set.is_box and p <= 10:
        lo, hi = problem.input_set.bounding_box()
        corners = np.array(np.meshgrid(*[[lo[i], hi[i]] for i in range(p)])).reshape(p, -1).T
        pts = np.vstack([pts, corners])
    return pts


def _hessian_bounds(problem: Problem, h: MapLike, jacobian: MapLike, pts: FloatArray,
                    fd: float) -> tuple[float, FloatArray]:
    """L and l_i of eq. (15): the largest |eigenvalue| of the Hessians of Phi~ and of C_i h."""
    p = problem.n_inputs
    c, _ = problem.output_inequalities()

    def jac_at(v: FloatArray) -> FloatArray:
        return dense_float(jacobian(v))

    def red_grad(v: FloatArray) -> FloatArray:
        return problem.cost.total_gradient(v, np.asarray(h(v), dtype=np.float64), jac_at(v))

    lip_cost = 0.0
    lip_out = np.zeros(c.shape[0])
    for v in pts:
        hess = np.empty((p, p))
        d_jac = np.empty((p,) + (problem.n_outputs, p))
        for j in range(p):
            e = np.zeros(p)
            e[j] = fd
            hess[:, j] = (red_grad(v + e) - red_grad(v - e)) / (2 * fd)
            d_jac[j] = (jac_at(v + e) - jac_at(v - e)) / (2 * fd)
        hess = 0.5 * (hess + hess.T)
        lip_cost = max(lip_cost, float(np.max(np.abs(np.linalg.eigvalsh(hess)))))
        for i in range(c.shape[0]):
            # Hessian of C_i h: column j is C_i d(J)/du_j
            hi_ = np.einsum("k,jkm->mj", c[i], d_jac)
            hi_ = 0.5 * (hi_ + hi_.T)
            lip_out[i] = max(lip_out[i], float(np.max(np.abs(np.linalg.eigvalsh(hi_)))))
    return lip_cost, lip_out


def _multiplier_bound(problem: Problem, h: MapLike, jacobian: MapLike, metric: Any, alpha: float,
                      pts: FloatArray, feasible_only: bool) -> tuple[float, float, int, int]:
    """xi and lambda_min(G) of eq. (15); also the points with an infeasible QP and those skipped."""
    from .controllers.projected_gradient import ProjectedGradient
    from .errors import InfeasibleStepError

    ctrl = ProjectedGradient(problem, alpha, sensitivity=jacobian, metric=metric)
    xi = 0.0
    lam_min = np.inf
    n_infeasible = n_skipped = 0
    for v in pts:
        yv = np.asarray(h(v), dtype=np.float64)
        lam_min = min(lam_min, float(np.linalg.eigvalsh(ctrl.metric(v)).min()))
        if feasible_only and problem.output_violation(yv) > 0.0:
            n_skipped += 1
            continue
        try:
            info = ctrl.step(v, yv)
        except InfeasibleStepError:
            n_infeasible += 1
            continue
        if info.output_multipliers.size:
            xi = max(xi, float(info.output_multipliers.max()))
    return xi, lam_min, n_infeasible, n_skipped


def lyapunov(problem: Problem, h: MapLike, u: ArrayLike, xi: float) -> float | FloatArray:
    """The Lyapunov function V of eq. (10).

    ``V(u) = Phi~(u) + xi * sum_i max{0, C_i h(u) - d_i}``.

    Parameters
    ----------
    problem : Problem
    h : callable
        The plant's steady-state map.
    u : array_like (p,) or (k, p)
        One point or a trajectory (one value per row); finite.
    xi : float
        Upper bound (>= 0) of the output multipliers (``StepSizeBound.multiplier_bound``).

    Returns
    -------
    float or ndarray (k,)
        V at the point, or at each row.

    Raises
    ------
    ShapeError, NonFiniteError, InvalidArgumentError
        For ``u`` of the wrong shape or non-finite, or ``xi`` negative or not finite.
    """
    from ._validation import as_float_array, check_finite
    from .errors import ShapeError

    weight = check_positive(xi, "xi", allow_zero=True)
    p = problem.n_inputs
    uu = as_float_array(u, "u")
    if uu.ndim not in (1, 2) or uu.shape[-1] != p:
        raise ShapeError(f"u must have shape ({p},) or (k, {p}), got shape {uu.shape}")
    check_finite(uu, "u")
    single = uu.ndim == 1
    pts = np.atleast_2d(uu)
    c, d = problem.output_inequalities()
    vals = np.empty(pts.shape[0])
    for k, v in enumerate(pts):
        yv = np.asarray(h(v), dtype=np.float64)
        vals[k] = float(problem.cost.fun(v, yv)) + weight * float(np.maximum(c @ yv - d, 0.0).sum())
    return float(vals[0]) if single else vals


def transient_violation_bound(output_lipschitz: ArrayLike, u: ArrayLike,
                              u_next: ArrayLike) -> FloatArray:
    """Lemma 4: ``C_i h(u+) - d_i <= l_i / 2 * ||u+ - u||^2`` for each output row i.

    Parameters
    ----------
    output_lipschitz : float or array_like (l,)
        l_i >= 0, Lipschitz constants of C_i dh/du on U.
    u, u_next : array_like (p,)
        The input before and after the step (finite, of the same shape).

    Returns
    -------
    ndarray (l,)
        The bound on each row's violation after the step.

    Raises
    ------
    ShapeError, NonFiniteError, InvalidArgumentError
        For mis-shaped or non-finite arguments and negative ``output_lipschitz``.
    """
    from .errors import InvalidArgumentError, ShapeError

    ell = as_vector(output_lipschitz, "output_lipschitz")
    if np.any(ell < 0):
        raise InvalidArgumentError(
            f"output_lipschitz must be >= 0 (Lipschitz constants), got {ell.tolist()}"
        )
    before = as_vector(u, "u")
    after = as_vector(u_next, "u_next")
    if before.shape != after.shape:
        raise ShapeError(f"u and u_next must have the same shape, got {before.shape} and "
                         f"{after.shape}")
    step = after - before
    return 0.5 * ell * float(step @ step)
