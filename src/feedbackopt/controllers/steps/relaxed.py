"""The step when the QP of eq. (11) is infeasible (Assumption 2 fails): relax or explain.

:func:`relaxed_step` solves the QP with penalized slacks on the output rows (an exact L1
penalty, so that a feasible QP's solution is unchanged); :func:`infeasible_message` names
the output rows that cannot be met, for ``on_infeasible="raise"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..._qp import solve_qp_once
from ...errors import SolverError
from ...problem import Problem
from ..base import _is_sparse

FloatArray = NDArray[np.float64]

__all__ = ["infeasible_message", "relaxed_step"]


def relaxed_step(problem: Problem, u: FloatArray, y: FloatArray, metric: Any, f: FloatArray,
                 jac: Any, alpha: float, *, weight: float
                 ) -> tuple[FloatArray | None, FloatArray, FloatArray, FloatArray, str]:
    """The step QP of eq. (11) with slacks ``s >= 0`` on all output rows (rows C_i, paper form).

    ``min 1/2 w'Gw + f'w + weight * sum(s) + 1/2 s's``  s.t. the input rows and
    ``C J w - s <= (d - C y) / alpha``.

    Parameters
    ----------
    problem : Problem
        The problem (its sets give the rows).
    u, y : ndarray
        The input and the measured output.
    metric : ndarray or scipy.sparse matrix
        G, eq. (7).
    f : ndarray (p,)
        The QP's linear term (eq. (7)).
    jac : ndarray or scipy.sparse matrix
        The sensitivity at u.
    alpha : float
        The step size.
    weight : float
        The slacks' L1 weight (exact for a large enough weight).

    Returns
    -------
    tuple
        ``(w, nu, mu, slack, status)``: the direction (None when the solver failed, with
        its ``status``), the input and output multipliers and ``alpha * s`` per output
        row (how much each must be relaxed).
    """
    p = problem.n_inputs
    inp = problem.input_set
    c_any: Any
    c_any, d = problem.output_inequalities()
    c = c_any.toarray() if _is_sparse(c_any) else c_any
    jd = jac.toarray() if _is_sparse(jac) else jac
    g = metric.toarray() if _is_sparse(metric) else metric
    l_rows = c.shape[0]
    hess = np.zeros((p + l_rows, p + l_rows))
    hess[:p, :p] = g
    hess[p:, p:] = np.eye(l_rows)
    lin = np.concatenate((f, np.full(l_rows, weight)))
    out_rows = np.hstack((c @ jd, -np.eye(l_rows)))
    out_hi = (d - c @ y) / alpha
    var_lo = np.concatenate((np.full(p, -np.inf), np.zeros(l_rows)))
    var_hi = np.full(p + l_rows, np.inf)
    if inp.is_box:
        var_lo[:p] = (inp.lower_rows - u) / alpha
        var_hi[:p] = (inp.upper_rows - u) / alpha
        rows, rlo, rhi = out_rows, np.full(l_rows, -np.inf), out_hi
    else:
        a = inp.matrix.toarray() if inp.is_sparse else inp.matrix
        a_in = np.hstack((a, np.zeros((a.shape[0], l_rows))))
        au = a @ u
        rows = np.vstack((a_in, out_rows))
        rlo = np.concatenate(((inp.lower_rows - au) / alpha, np.full(l_rows, -np.inf)))
        rhi = np.concatenate(((inp.upper_rows - au) / alpha, out_hi))
    sol = solve_qp_once(hess, lin, rows, var_lo, var_hi, rlo, rhi)
    if sol.x is None:
        empty = np.zeros(0)
        return None, empty, empty, empty, sol.status
    w = sol.x[:p]
    s = np.maximum(sol.x[p:], 0.0)
    if inp.is_box:
        nu = inp.row_multipliers(sol.var_multipliers[:p])
        mu = np.maximum(sol.row_multipliers, 0.0)
    else:
        nq = inp.n_rows
        nu = inp.row_multipliers(sol.row_multipliers[:nq])
        mu = np.maximum(sol.row_multipliers[nq:], 0.0)
    return w, nu, mu, alpha * s, sol.status


def relaxed_failed(where: str, status: str, hint: str) -> SolverError:
    """The error for a relaxed QP that did not solve (it is feasible whenever U is not empty)."""
    return SolverError(
        f"the relaxed step QP failed too ({where}; it is feasible whenever U "
        f"is not empty, so its solver failed: status {status!r})" + hint)


def infeasible_message(problem: Problem, u: FloatArray, rows: NDArray[np.intp],
                       slack: FloatArray) -> str:
    """Why the step QP is infeasible: the output rows to relax and by how much (first ten).

    Parameters
    ----------
    problem : Problem
        The problem.
    u : ndarray
        The input of the step.
    rows : ndarray of int
        The conflicting output inequalities (rows of ``problem.output_inequalities()``).
    slack : ndarray
        How much each output inequality needs relaxing.

    Returns
    -------
    str
    """
    c, d = problem.output_inequalities()
    names = getattr(problem, "output_names", None)
    parts = []
    for i in rows[:10]:
        ci = c[i].toarray().ravel() if _is_sparse(c) else c[i]
        nz = np.flatnonzero(ci)
        coeffs = " + ".join(f"{ci[j]:g}*y[{j}]" for j in nz[:8])
        label = (f"{names[nz[0]]} " if names is not None and nz.size == 1
                 and len(names) == problem.n_outputs else "")
        parts.append(f"row {int(i)} {label}({coeffs} <= {d[i]:g}; needs relaxing by "
                     f"{slack[i]:.3g})")
    more = f" and {rows.size - 10} more" if rows.size > 10 else ""
    off = problem.input_set.violation(u)
    outside = (f" Note that u itself is outside U (by {off:.3g}): the controller keeps its "
               "own inputs in U (Lemma 2); this u came from elsewhere." if off > 1e-9 else "")
    return (
        f"step QP is infeasible (Assumption 2 fails) at u = {brief(u)}: the linearized "
        "output constraints " + ", ".join(parts) + more
        + " cannot be met together with the input constraints. "
        "Pass on_infeasible='relax' to continue with relaxed output rows." + outside
    )


def brief(u: FloatArray) -> str:
    """``u`` for a message: its entries when there are at most six."""
    return str(u.tolist()) if u.size <= 6 else f"<{u.size} inputs>"
