"""The paper's controller: eqs. (feedbackupdate)-(sigma_hat)."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import as_matrix, check_positive, check_spd
from ..errors import InfeasibleStepError, InvalidArgumentError, InvalidTypeError, SolverError
from ..problem import Problem
from ._qp import StepQP, solve_qp_once
from .base import Controller, OnInfeasible, SensitivityLike, StepInfo

FloatArray = NDArray[np.float64]
MetricLike = Callable[[FloatArray], ArrayLike] | ArrayLike | None

logger = logging.getLogger(__name__)

__all__ = ["ProjectedGradient"]


class ProjectedGradient(Controller):
    """Projected gradient feedback controller of Häberle et al., eqs. (feedbackupdate)-(sigma_hat).

    Each step solves the convex QP

    .. math::

        \\hat\\sigma_\\alpha(u, y) = \\arg\\min_w \\tfrac12 w^T G(u) w + w^T H(u)^T\\nabla\\Phi(u, y)^T
        \\quad\\text{s.t.}\\quad A(u + \\alpha w) \\le b,\\quad C(y + \\alpha \\nabla h(u) w) \\le d

    (equivalent to the G-norm projection of eq. sigma_hat) and applies
    ``u+ = u + alpha * w`` (eq. feedbackupdate), with ``y`` the *measured* output.

    Parameters
    ----------
    problem : Problem
        The problem (constrained_opt).
    step_size : float
        alpha > 0, the only tuning parameter.
    sensitivity : callable, array_like or None
        The controller's model of dh/du: a callable ``u -> (n, p)``, a constant
        ``(n, p)`` array, or None to use the plant's own jacobian.
    metric : callable, array_like or None
        G(u): None for the identity, a constant SPD ``(p, p)`` matrix, or a callable
        ``u -> (p, p)`` SPD matrix (e.g. a Hessian of Phi~, which gives a Newton-like flow).
    solver : str
        "daqp" (default; one persistent ``daqp.Model`` updated in place) or any
        solver name known to ``qpsolvers``.
    on_infeasible : {"raise", "relax"}
        What to do when the step QP is infeasible (Assumption 2 fails): raise
        :class:`~feedbackopt.errors.InfeasibleStepError` naming the conflicting output
        rows, or solve it with penalized slacks on the output rows and go on
        (recorded in :attr:`StepInfo.relaxed` and the result).
    relaxation_weight : float
        Weight of the exact (L1) slack penalty in the relaxed QP.

    Examples
    --------
    >>> import feedbackopt as fo
    >>> from feedbackopt.examples import haberle2021
    >>> ex = haberle2021.make()
    >>> ctrl = fo.ProjectedGradient(ex.problem, step_size=0.1)
    >>> res = fo.simulate(ex.plant, ctrl, u0=[0.5, -0.5], n_steps=2000)
    >>> res.status
    'converged'
    """

    name = "projected-gradient"
    lemma3_applies = True

    def __init__(
        self,
        problem: Problem,
        step_size: float,
        sensitivity: SensitivityLike = None,
        metric: MetricLike = None,
        solver: str = "daqp",
        *,
        on_infeasible: OnInfeasible = "raise",
        relaxation_weight: float = 1e6,
    ) -> None:
        super().__init__(problem, step_size, sensitivity)
        p = problem.n_inputs
        if on_infeasible not in ("raise", "relax"):
            raise InvalidArgumentError(
                f"on_infeasible must be 'raise' or 'relax', got {on_infeasible!r}"
            )
        if not isinstance(solver, str):
            raise InvalidTypeError(f"solver must be a string, got {type(solver).__name__}")
        self.on_infeasible = on_infeasible
        self.relaxation_weight = check_positive(relaxation_weight, "relaxation_weight")
        self._metric_fun: Callable[[FloatArray], ArrayLike] | None = None
        if metric is None:
            self._metric = np.eye(p)
        elif callable(metric):
            self._metric_fun = metric
            self._metric = np.eye(p)
        else:
            self._metric = check_spd(as_matrix(metric, "metric", shape=(p, p)), "metric")
        self.solver = solver
        inp = problem.input_set
        self._input_is_box = inp.is_box
        n_in_rows = 0 if self._input_is_box else inp.matrix.shape[0]
        n_out_rows = self._out_matrix.shape[0]
        self._n_in_rows = n_in_rows
        self._qp = StepQP(p, n_in_rows + n_out_rows, has_var_bounds=self._input_is_box,
                          solver=solver)
        self._first_solve = True
        self._out_is_identity = (
            problem.output_set is not None and problem.output_set.is_box
        )
        if not self._input_is_box:
            self._in_matrix = inp.matrix
        self._all_lower = np.concatenate((inp.lower_rows, self._out_lower))
        self._all_upper = np.concatenate((inp.upper_rows, self._out_upper))
        self._rows = np.zeros((n_in_rows + n_out_rows, p))
        # signed QP multipliers (bounds, then rows) -> [nu; mu] in as_inequalities() row order
        q = problem.n_input_constraints
        n_in_signed = p if self._input_is_box else n_in_rows
        gathers, signs = [inp._row_gather], [inp._row_sign]
        if problem.output_set is not None:
            gathers.append(n_in_signed + problem.output_set._row_gather)
            signs.append(problem.output_set._row_sign)
        self._mult_gather = np.concatenate(gathers)
        self._mult_sign = np.concatenate(signs)
        self._q = q
        self._zero_slack = np.zeros(problem.n_output_constraints)
        self._zero_slack.flags.writeable = False
        self._n_var_bounds = p if self._input_is_box else 0
        self._row_scale: FloatArray | None = None  # fixed at the first step, see _init_scaling

    def _init_scaling(self, out_rows: FloatArray) -> None:
        """Scale every QP row to unit largest entry, once, from the first step's rows.

        DAQP's tolerances are absolute: with outputs in badly scaled units (say W with
        sensitivities of 1e-7) an unscaled row can make a feasible QP look infeasible.
        The scaling is a fixed diagonal change of the rows, so the step is unchanged;
        the multipliers are scaled back before they are reported.
        """
        rows = np.vstack((self._in_matrix, out_rows)) if self._n_in_rows else out_rows
        norm = np.max(np.abs(rows), axis=1, initial=0.0)
        scale = np.where(norm > 0.0, 1.0 / np.where(norm > 0.0, norm, 1.0), 1.0)
        self._row_scale = scale
        self._out_scale = scale[self._n_in_rows:, None]
        if self._n_in_rows:
            self._rows[: self._n_in_rows] = self._in_matrix * scale[: self._n_in_rows, None]
        full = np.concatenate((np.ones(self._n_var_bounds), scale))
        self._bound_scale = full / self.step_size
        self._mult_scale = self._mult_sign * full[self._mult_gather]

    def metric(self, u: FloatArray) -> FloatArray:
        """The metric G(u) of eq. (sigma_hat)."""
        if self._metric_fun is None:
            return self._metric
        g = np.asarray(self._metric_fun(u), dtype=np.float64)
        if not self._checked:
            check_spd(as_matrix(g, "metric(u)", shape=(self.problem.n_inputs,) * 2), "metric(u)")
        return g

    def reset(self) -> None:
        """Forget the warm start."""
        super().reset()
        self._qp = StepQP(self.problem.n_inputs, self._rows.shape[0],
                          has_var_bounds=self._input_is_box, solver=self.solver)
        self._first_solve = True
        self._row_scale = None

    def _qp_data(self, u: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Linear term and bounds of the step QP at (u, y), eq. (rewritten_linearized_QP).

        Updates the (scaled) output rows ``C dh/du`` in place; returns ``f, lower, upper``
        with the input bounds (simple bounds for a box, rows ``A w`` otherwise) before the
        output rows.
        """
        jac = self.sensitivity(u)
        f = self.problem.cost.total_gradient(u, y, jac)  # H(u)^T grad Phi(u, y)^T
        if self._out_is_identity:
            out_rows, my = jac, y
        else:
            out_rows, my = self._out_matrix @ jac, self._out_matrix @ y
        if self._row_scale is None:
            self._init_scaling(out_rows)
        self._rows[self._n_in_rows:] = out_rows * self._out_scale
        # the current values of the constrained quantities: u (or A u), then C y
        current = np.concatenate((u if self._input_is_box else self._in_matrix @ u, my))
        lower = (self._all_lower - current) * self._bound_scale
        upper = (self._all_upper - current) * self._bound_scale
        return f, lower, upper

    def step(self, u: ArrayLike, y: ArrayLike) -> StepInfo:
        """One step of eq. (feedbackupdate): ``u+ = u + alpha * sigma_hat_alpha(u, y)``.

        Raises
        ------
        InfeasibleStepError
            If the step QP is infeasible and ``on_infeasible="raise"``.
        """
        u = np.asarray(u, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if not self._checked:
            self._check_first(u, y)
        f, lower, upper = self._qp_data(u, y)
        metric = self._metric if self._metric_fun is None else self.metric(u)
        first = self._first_solve
        sol = self._qp.solve(
            metric, f, self._rows, lower, upper,
            update_H=first or self._metric_fun is not None,
            update_R=first or not self.has_constant_sensitivity,
        )
        self._first_solve = False
        relaxed = False
        inp = self.problem.input_set
        if sol.status == "optimal":
            w = sol.x
            assert w is not None
            mult = np.maximum(sol.multipliers[self._mult_gather] * self._mult_scale, 0.0)
            nu, mu = mult[: self._q], mult[self._q:]
            slack = self._zero_slack
        else:
            self._first_solve = True  # the workspace was rebuilt
            if sol.status == "failed":
                raise SolverError(f"the step QP solver {self.solver!r} failed at u={u.tolist()}")
            w, nu, mu, slack = self._relaxed_step(u, y, metric, f)
            conflicting = np.flatnonzero(slack > 1e-9)
            if conflicting.size == 0:
                # the solver's "infeasible" was numerical: the relaxed QP needs no relaxation
                logger.warning("step QP reported infeasible at u=%s, but it is feasible within "
                               "1e-9: using the solution of the relaxed QP", u.tolist())
                slack = self._zero_slack
            elif self.on_infeasible == "raise":
                raise InfeasibleStepError(self._infeasible_message(u, conflicting, slack),
                                          conflicting.tolist(), slack[conflicting].tolist())
            else:
                relaxed = True
                logger.warning("step QP infeasible at u=%s: relaxed output rows %s by %s",
                               u.tolist(), conflicting.tolist(), slack[conflicting].tolist())
        u_next = u + self.step_size * w
        if self._input_is_box:  # exact invariance of U (Lemma 2) despite round-off
            np.maximum(u_next, inp.lower_rows, out=u_next)
            np.minimum(u_next, inp.upper_rows, out=u_next)
        delta = u_next - u
        residual = math.sqrt(float(delta @ delta)) / self.step_size
        active = _split(mult > 0.0, self._q) if sol.status == "optimal" else (nu > 0.0, mu > 0.0)
        return StepInfo(u_next, w, residual, nu, mu, active[0], active[1], relaxed, slack)

    def _infeasible_message(self, u: FloatArray, rows: NDArray[np.intp], slack: FloatArray) -> str:
        out = self.problem.output_set
        assert out is not None
        c, d = out.as_inequalities()
        parts = []
        for i in rows:
            coeffs = " + ".join(f"{c[i, j]:g}*y[{j}]" for j in np.flatnonzero(c[i]))
            parts.append(f"row {int(i)} ({coeffs} <= {d[i]:g}; needs relaxing by {slack[i]:.3g})")
        return (
            "step QP is infeasible (Assumption 2 fails) at u = "
            f"{np.array2string(u, precision=6)}: the linearized output constraints "
            + ", ".join(parts)
            + " cannot be met together with the input constraints. "
            "Pass on_infeasible='relax' to continue with relaxed output rows."
        )

    def _relaxed_step(self, u: FloatArray, y: FloatArray, metric: FloatArray, f: FloatArray):  # noqa: ANN202
        """Solve the step QP with slacks s >= 0 on the output rows (rows C_i, paper form).

        min 1/2 w'Gw + f'w + weight * sum(s) + 1/2 s's  s.t. input rows,
        C J w - s <= (d - C y) / alpha.
        """
        p = self.problem.n_inputs
        alpha = self.step_size
        inp = self.problem.input_set
        out = self.problem.output_set
        assert out is not None
        c, d = out.as_inequalities()
        l_rows = c.shape[0]
        jac = self.sensitivity(u)
        hess = np.zeros((p + l_rows, p + l_rows))
        hess[:p, :p] = metric
        hess[p:, p:] = np.eye(l_rows)
        lin = np.concatenate((f, np.full(l_rows, self.relaxation_weight)))
        out_rows = np.hstack((c @ jac, -np.eye(l_rows)))
        out_hi = (d - c @ y) / alpha
        var_lo = np.concatenate((np.full(p, -np.inf), np.zeros(l_rows)))
        var_hi = np.full(p + l_rows, np.inf)
        if self._input_is_box:
            var_lo[:p] = (inp.lower_rows - u) / alpha
            var_hi[:p] = (inp.upper_rows - u) / alpha
            rows, rlo, rhi = out_rows, np.full(l_rows, -np.inf), out_hi
        else:
            a_in = np.hstack((inp.matrix, np.zeros((inp.matrix.shape[0], l_rows))))
            au = inp.matrix @ u
            rows = np.vstack((a_in, out_rows))
            rlo = np.concatenate(((inp.lower_rows - au) / alpha, np.full(l_rows, -np.inf)))
            rhi = np.concatenate(((inp.upper_rows - au) / alpha, out_hi))
        sol = solve_qp_once(hess, lin, rows, var_lo, var_hi, rlo, rhi)
        if sol.x is None:
            raise SolverError(
                "the relaxed step QP failed too: the input constraints alone are infeasible "
                f"at u={u.tolist()}"
            )
        w = sol.x[:p]
        s = np.maximum(sol.x[p:], 0.0)
        if self._input_is_box:
            nu = inp.row_multipliers(sol.var_multipliers[:p])
            mu = np.maximum(sol.row_multipliers, 0.0)
        else:
            nq = inp.matrix.shape[0]
            nu = inp.row_multipliers(sol.row_multipliers[:nq])
            mu = np.maximum(sol.row_multipliers[nq:], 0.0)
        return w, nu, mu, alpha * s


def _split(arr: NDArray[np.bool_], at: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    return arr[:at], arr[at:]
