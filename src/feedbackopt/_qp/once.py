"""One-off QPs: a single solve, a projection onto a polyhedron, a warm-started dense solve.

Each answer is verified (:mod:`.verify`) as the persistent workspace's are.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import SolverError
from .registry import _DAQP_SETTINGS, AUTO_DENSE_MAX_VARS, _import_daqp
from .solution import DUAL_TOL, PRIMAL_TOL, FloatArray, Matrix, QPSolution, _is_sparse
from .verify import _raise_unverified, verify_solution
from .workspace import StepQP

__all__ = ["project_onto", "solve_dense_warm", "solve_qp_once", "sparse_if_large_and_mostly_zero"]

#: DAQP's own primal tolerance and iteration limit, for a second try where ours (1e-10) made it
#: cycle: with bounds of 1e9 (a row whose sensitivity is near zero, scaled to a unit entry) an
#: absolute 1e-10 is below their rounding. The answer is still verified at PRIMAL_TOL.
_DAQP_LOOSE = {"primal_tol": 1e-6, "iter_limit": 10000}


def solve_qp_once(
    H: Matrix,  # noqa: N803
    f: FloatArray,
    R: Matrix | None = None,  # noqa: N803
    var_lower: FloatArray | None = None,
    var_upper: FloatArray | None = None,
    row_lower: FloatArray | None = None,
    row_upper: FloatArray | None = None,
    solver: str = "daqp",
) -> QPSolution:
    """Solve a single QP (no workspace kept), verified. Same conventions as :class:`StepQP`.

    Parameters
    ----------
    H, f : QP cost.
    R : ndarray or scipy.sparse, optional
        General rows.
    var_lower, var_upper : ndarray, optional
        Simple bounds (either given makes the QP have them; the other defaults to inf).
    row_lower, row_upper : ndarray, optional
        Row bounds (default -inf / +inf).
    solver : str
        Backend name or "auto".

    Returns
    -------
    QPSolution
    """
    n_rows = 0 if R is None else R.shape[0]
    has_bounds = var_lower is not None or var_upper is not None
    n = f.size
    if has_bounds:
        var_lower = np.full(n, -np.inf) if var_lower is None else var_lower
        var_upper = np.full(n, np.inf) if var_upper is None else var_upper
    if n_rows:
        row_lower = np.full(n_rows, -np.inf) if row_lower is None else row_lower
        row_upper = np.full(n_rows, np.inf) if row_upper is None else row_upper
    if not has_bounds and n_rows == 0:
        hd = H.toarray() if _is_sparse(H) else H
        x = np.asarray(np.linalg.solve(hd, -f), dtype=np.float64)
        return QPSolution(x, np.zeros(0), 0, "optimal", "numpy")
    sparse = _is_sparse(H) or (R is not None and _is_sparse(R))
    qp = StepQP(n, n_rows, has_var_bounds=has_bounds, solver=solver, sparse=sparse)
    parts_lo: list[FloatArray] = []
    parts_hi: list[FloatArray] = []
    if var_lower is not None and var_upper is not None:
        parts_lo.append(var_lower)
        parts_hi.append(var_upper)
    if row_lower is not None and row_upper is not None:
        parts_lo.append(row_lower)
        parts_hi.append(row_upper)
    return qp.solve(H, f, R, np.concatenate(parts_lo), np.concatenate(parts_hi))


def sparse_if_large_and_mostly_zero(matrix: Matrix) -> Matrix:
    """``matrix`` as CSR if it is dense, has more than :data:`AUTO_DENSE_MAX_VARS` columns and
    under 5 % nonzeros (what :func:`project_onto` then solves the sparse way); else itself.

    Parameters
    ----------
    matrix : ndarray or scipy.sparse matrix

    Returns
    -------
    ndarray or scipy.sparse.csr_matrix
    """
    if (_is_sparse(matrix) or matrix.shape[1] <= AUTO_DENSE_MAX_VARS
            or np.count_nonzero(matrix) >= 0.05 * matrix.size):
        return matrix
    import scipy.sparse as sp

    return sp.csr_matrix(matrix)


def project_onto(
    x: FloatArray,
    matrix: Matrix | None,
    lower: FloatArray,
    upper: FloatArray,
    *,
    solver: str = "auto",
) -> FloatArray:
    """Euclidean projection of ``x`` onto ``{z : lower <= M z <= upper}``.

    Parameters
    ----------
    x : ndarray (n,)
        The point.
    matrix : ndarray, scipy.sparse or None
        M; None means the identity (a box: the projection is a clip).
    lower, upper : ndarray
        Row bounds (infinite entries allowed).
    solver : str
        QP backend for a general M ("auto": DAQP for small dense M, PIQP for sparse M and
        for a dense M of more than :data:`AUTO_DENSE_MAX_VARS` columns that is mostly
        zeros, which is then made sparse).

    Returns
    -------
    ndarray (n,)
        The projection (verified; see :func:`verify_solution`).

    Raises
    ------
    SolverError
        If the projection QP fails.
    """
    if matrix is None:
        return np.clip(x, lower, upper)
    n = x.size
    if solver == "auto":  # a large mostly-zero M (capability polygons): the sparse path
        matrix = sparse_if_large_and_mostly_zero(matrix)
    if _is_sparse(matrix):
        import scipy.sparse as sp

        eye: Matrix = sp.identity(n, format="csc")
    else:
        eye = np.eye(n)
    sol = solve_qp_once(eye, -x, matrix, None, None, lower, upper, solver=solver)
    if sol.x is None:
        raise SolverError(f"projection onto the set failed ({sol.status})")
    return sol.x


def solve_dense_warm(
    H: FloatArray,  # noqa: N803
    f: FloatArray,
    R: FloatArray,  # noqa: N803
    lower: FloatArray,
    upper: FloatArray,
    n_var_bounds: int,
    *,
    dual_start: FloatArray | None = None,
) -> QPSolution:
    """One dense DAQP solve warm-started from a guess of the multipliers, verified.

    For QPs whose rows change from call to call (a working set of rows that grows and
    shrinks), where a persistent workspace of fixed size does not fit. The rows whose
    ``dual_start`` entry is nonzero start in DAQP's active set (positive: the upper
    bound, negative: the lower one); a good guess (last step's active set) makes the
    solve a few iterations.

    Parameters
    ----------
    H, f, R, lower, upper
        The QP (module docstring): ``lower``/``upper`` hold ``n_var_bounds`` simple
        bounds first, then the rows of ``R`` (dense).
    n_var_bounds : int
        0 or ``f.size``.
    dual_start : ndarray, optional
        Signed multipliers guess, one per bound and row.

    Returns
    -------
    QPSolution
        "optimal" (verified), "infeasible" or "failed".

    Raises
    ------
    SolverError
        If DAQP reports success on an answer that fails :func:`verify_solution`.
    """
    daqp = _import_daqp()
    n = f.size
    rows = R if R.shape[0] else np.zeros((0, n))
    sense = np.zeros(lower.size, dtype=np.intc)
    kwargs: dict[str, Any] = dict(_DAQP_SETTINGS)
    if dual_start is not None and np.any(dual_start):
        kwargs["dual_start"] = np.ascontiguousarray(dual_start, dtype=np.float64)
    args = tuple(np.ascontiguousarray(a) for a in (H, f, rows, upper, lower)) + (sense,)
    x, _, flag, info = daqp.solve(*args, **kwargs)
    if flag < 1 and flag != -1 and "dual_start" in kwargs:  # a start DAQP could not use
        del kwargs["dual_start"]
        x, _, flag, info = daqp.solve(*args, **kwargs)
    loose = False
    if flag < 1 and flag != -1:  # cycling or out of iterations at our primal tolerance
        kwargs.update(_DAQP_LOOSE)
        x, _, flag, info = daqp.solve(*args, **kwargs)
        loose = True
    if flag >= 1:
        x = np.array(x, dtype=np.float64)
        lam = np.array(info["lam"], dtype=np.float64)
        res = verify_solution(H, f, rows if rows.shape[0] else None, lower, upper, x, lam,
                              n_var_bounds)
        if not (res[0] <= PRIMAL_TOL and res[1] <= DUAL_TOL and res[2] <= DUAL_TOL):
            if loose:  # the looser tolerance's answer is not good enough: a failure
                return QPSolution(None, np.zeros(lower.size), n_var_bounds, "failed", "daqp")
            _raise_unverified("daqp", res)
        return QPSolution(x, lam, n_var_bounds, "optimal", "daqp")
    status = "infeasible" if flag == -1 else "failed"
    return QPSolution(None, np.zeros(lower.size), n_var_bounds, status, "daqp")
