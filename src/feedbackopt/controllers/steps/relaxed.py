"""The step when the QP of eq. (11) is infeasible (Assumption 2 fails): relax or explain.

:func:`relaxed_step` solves the QP with penalized slacks on the output rows (an exact L1
penalty, so that a feasible QP's solution is unchanged); :func:`infeasible_message` names
the output rows that cannot be met, for ``on_infeasible="raise"``.

:func:`unmovable_rows` tells the step-size safeguard when a smaller damping would only hide a
row that no input brings to its bound.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..._qp import solve_qp_once
from ...errors import InfeasibleStepError, SolverError
from ...problem import Problem
from ..base import _is_sparse
from ._working_set_parts import other_solver

FloatArray = NDArray[np.float64]

__all__ = ["conflicting_rows", "infeasible_message", "relaxation_floor", "relaxed_step",
           "unmovable_rows"]

#: A relaxation below this, relative to the row's bound (at least 1), is numerical: it is
#: simulate's default output tolerance (``tol=1e-8``), below which the loop counts an output as
#: feasible, so a step QP "infeasible" by less than that is not reported as infeasible.
NUMERICAL_RELAXATION = 1e-8

#: Above this many variables (inputs plus one slack per output row) the relaxed QP is built
#: sparse and solved by the ``"auto"`` backend for sparse data; a dense DAQP solve of a
#: three-phase feeder's 9000 slack rows failed ("the input constraints alone are infeasible").
RELAXED_DENSE_MAX = 2000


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
    jd = jac.toarray() if _is_sparse(jac) else jac
    g = metric.toarray() if _is_sparse(metric) else metric
    cj = np.asarray(c_any @ jd)  # C stays sparse (thousands of rows over thousands of outputs)
    cy = np.asarray(c_any @ y).ravel()
    l_rows = cj.shape[0]
    n = p + l_rows
    big = n > RELAXED_DENSE_MAX  # thousands of output rows: a sparse QP (the slacks' I)
    hess: Any
    out_rows: Any
    if big:
        import scipy.sparse as sp

        hess = sp.block_diag((sp.csr_matrix(g), sp.identity(l_rows)), format="csc")
        out_rows = sp.hstack((sp.csr_matrix(cj), -sp.identity(l_rows)), format="csr")
    else:
        hess = np.zeros((n, n))
        hess[:p, :p] = g
        hess[p:, p:] = np.eye(l_rows)
        out_rows = np.hstack((cj, -np.eye(l_rows)))
    lin = np.concatenate((f, np.full(l_rows, weight)))
    out_hi = (d - cy) / alpha
    var_lo = np.concatenate((np.full(p, -np.inf), np.zeros(l_rows)))
    var_hi = np.full(n, np.inf)
    if inp.is_box:
        var_lo[:p] = (inp.lower_rows - u) / alpha
        var_hi[:p] = (inp.upper_rows - u) / alpha
        rows, rlo, rhi = out_rows, np.full(l_rows, -np.inf), out_hi
    else:
        a = inp.matrix.toarray() if inp.is_sparse else inp.matrix
        au = a @ u
        if big:
            rows = sp.vstack((sp.hstack((sp.csr_matrix(a), sp.csr_matrix((a.shape[0], l_rows)))),
                              out_rows), format="csr")
        else:
            rows = np.vstack((np.hstack((a, np.zeros((a.shape[0], l_rows)))), out_rows))
        rlo = np.concatenate(((inp.lower_rows - au) / alpha, np.full(l_rows, -np.inf)))
        rhi = np.concatenate(((inp.upper_rows - au) / alpha, out_hi))
    try:
        sol = solve_qp_once(hess, lin, rows, var_lo, var_hi, rlo, rhi,
                            solver="auto" if big else "daqp")
    except SolverError as exc:
        sol = None
        status = str(exc)
    if sol is not None and sol.x is None:
        status = sol.status
    if (sol is None or sol.x is None) and big:  # feasible whenever U is: another solver
        # (a small dense QP that DAQP fails on has data beyond precision: the caller says so)
        sol = other_solver(hess, lin, rows, np.concatenate((var_lo, rlo)),
                           np.concatenate((var_hi, rhi)), n)
    if sol is None or sol.x is None:
        empty = np.zeros(0)
        return None, empty, empty, empty, status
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


def conflicting_rows(problem: Problem, slack: FloatArray) -> NDArray[np.intp]:
    """The output rows that need a relaxation beyond the numerical floor.

    Parameters
    ----------
    problem : Problem
        The problem (its output inequalities ``C y <= d`` give each row's scale).
    slack : ndarray
        How much each output inequality needs relaxing (from :func:`relaxed_step`).

    Returns
    -------
    ndarray of int
        The rows whose relaxation exceeds ``NUMERICAL_RELAXATION * max(1, |d_i|)`` (a row
        held by what no input moves, such as a slack bus at the edge of its band, violated
        by the power flow's rounding, is not among them).
    """
    _, d = problem.output_inequalities()
    return np.flatnonzero(slack > relaxation_floor(d))


def relaxation_floor(bound: Any) -> FloatArray:
    """``NUMERICAL_RELAXATION * max(1, |bound|)`` per row (an infinite bound counts as 1): a
    relaxation at or below it is numerical.

    Parameters
    ----------
    bound : array_like
        The rows' bounds.

    Returns
    -------
    ndarray
    """
    scale = np.maximum(1.0, np.abs(np.asarray(bound, dtype=np.float64)))
    scale[~np.isfinite(scale)] = 1.0
    return NUMERICAL_RELAXATION * scale


def relaxed_failed(where: str, status: str, hint: str) -> SolverError:
    """The error for a relaxed QP that did not solve (it is feasible whenever U is not empty)."""
    return SolverError(
        f"the relaxed step QP failed too ({where}; it is feasible whenever U "
        f"is not empty, so its solver failed: status {status!r})" + hint)


def infeasible_message(problem: Problem, u: FloatArray, rows: NDArray[np.intp],
                       slack: FloatArray, *, why: str = "") -> str:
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
    why : str, optional
        Why they cannot be met, appended to that sentence.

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
        + " cannot be met together with the input constraints" + (f": {why}" if why else "")
        + ". "
        "Pass on_infeasible='relax' to continue with relaxed output rows." + outside
    )


def brief(u: FloatArray) -> str:
    """``u`` for a message: its entries when there are at most six."""
    return str(u.tolist()) if u.size <= 6 else f"<{u.size} inputs>"


def unmovable_rows(problem: Any, u: FloatArray, exc: InfeasibleStepError,
                   rows_now: FloatArray | None, jac: Any, *, beta: float,
                   shrink: float) -> InfeasibleStepError | None:
    """The error for violated rows that a smaller damping would only hide, or None.

    A damped row asks the step to remove the fraction ``beta`` of its violation ``v_i``, and a
    relaxation up to the numerical floor (:func:`relaxation_floor`, 1e-8 of the bound)
    counts as met. Halving ``beta`` until the QP is feasible therefore ends, for a row that the
    inputs cannot bring to its bound, once ``beta v_i`` sinks under the floor: the row then
    looks met while its violation stays, and the rest of the net crawls at the rate ``beta``
    (ieee_european_lv on pandapower's three-phase power flow: the source bus 1e-6 above its
    band, beta held near 0.005 for thousands of steps). So once the next ask of a conflicting
    row would fall under the floor, each conflicting row is checked alone: the lowest value of
    its linearization over U, ``C_i y - d_i + min {C_i J du : u + du in U}`` (one linear
    program), is a first-order certificate. Rows for which it stays above the floor are
    infeasible now, with that value as their relaxation; if none does, shrinking goes on.

    Parameters
    ----------
    problem : Problem
        The problem (its input set and output inequalities ``C y <= d``).
    u : ndarray
        The step's input.
    exc : InfeasibleStepError
        The step QP's error at the damping ``beta`` (its conflicting rows).
    rows_now : ndarray or None
        ``C y - d`` at the measured output.
    jac : array_like or operator
        The step's sensitivity ``dh/du``.
    beta : float
        The damping the failed QP used.
    shrink : float
        The factor the next try would apply to ``beta``.

    Returns
    -------
    InfeasibleStepError or None
        The error naming the rows that the inputs cannot bring to their bounds, or None.
    """
    rows = np.asarray(exc.conflicting_rows, dtype=np.intp)
    if rows_now is None or rows.size == 0:
        return None
    c, d = problem.output_inequalities()
    floor = relaxation_floor(np.asarray(d)[rows])
    v = np.asarray(rows_now)[rows]
    hiding = (v > floor) & (beta * shrink * v <= floor)
    if not hiding.any():
        return None
    first = np.argsort(~hiding, kind="stable")[:50]  # the rows about to be hidden first
    rows, floor, v = rows[first], floor[first], v[first]
    lowest = v + np.array([_lowest_change(problem.input_set, u, _row_gradient(jac, c, i))
                           for i in rows])
    stuck = lowest > floor
    if not stuck.any():
        return None
    need = np.zeros(np.asarray(d).size)
    need[rows] = np.maximum(lowest, 0.0)
    named = rows[stuck]
    message = infeasible_message(problem, u, named, need, why=(
        "no input in U brings them to their bounds even alone, to first order (each needs the "
        "relaxation named)"))
    return InfeasibleStepError(message, named.tolist(), need[named].tolist())


def _row_gradient(jac: Any, c: Any, i: int) -> FloatArray:
    """``(C_i J)^T``: the gradient of output row ``i`` with respect to the input."""
    ci = np.asarray(c[i].toarray() if hasattr(c, "tocsr") else c[i], dtype=np.float64).ravel()
    rmatvec = getattr(jac, "rmatvec", None)
    if callable(rmatvec) and not isinstance(jac, np.ndarray) and not hasattr(jac, "tocsr"):
        return np.asarray(rmatvec(ci), dtype=np.float64).ravel()
    return np.asarray(jac.T @ ci, dtype=np.float64).ravel()


def _lowest_change(input_set: Any, u: FloatArray, g: FloatArray) -> float:
    """``min {g . du : u + du in U}`` (a clip for a box, else HiGHS); -inf if unbounded or failed."""
    if input_set.is_box:
        moves = np.flatnonzero(g)  # (an unbounded side of an input no row moves is no motion)
        lo, hi, gm, um = input_set.lower[moves], input_set.upper[moves], g[moves], u[moves]
        return float(np.sum(np.where(gm > 0, gm * (lo - um), gm * (hi - um))))
    from scipy.optimize import linprog

    a, b = input_set.as_inequalities()
    res = linprog(g, A_ub=a, b_ub=b - a @ u, bounds=[(None, None)] * u.size, method="highs")
    return float(res.fun) if res.status == 0 else -math.inf
