"""The backends behind ``qpsolvers`` (OSQP, PIQP, Clarabel, HiGHS, ProxQP, SCS), polished.

Answers of the iterative backends are first *polished*: the equality-constrained QP on
their active set is solved directly (the set refined a few times), which makes them exact
to round-off when the active set is right; if that does not settle, their own answer is
used if it verifies (the caller verifies it, :mod:`.verify`).
"""

from __future__ import annotations

import sys
import warnings
from typing import Any

import numpy as np

from ..errors import MissingDependencyError, SolverError
from .solution import DUAL_TOL, PRIMAL_TOL, FloatArray, QPSolution, _is_sparse
from .verify import _amax, verify_solution

__all__: list[str] = []

#: settings passed to the qpsolvers backends: tight, so that polishing finds the active set
_BACKEND_SETTINGS: dict[str, dict[str, Any]] = {
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polish": False, "max_iter": 200000, "verbose": False},
    "highs": {"output_flag": False, "log_to_console": False},
    "piqp": {"eps_abs": 1e-9, "eps_rel": 1e-10},
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "proxqp": {"eps_abs": 1e-9, "eps_rel": 0.0},
    "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9},
}


def _solve_qpsolvers(solver, H, f, R, vlo, vhi, rlo, rhi) -> QPSolution:  # noqa: ANN001, N803
    try:
        import qpsolvers
    except ImportError as exc:  # pragma: no cover
        raise MissingDependencyError(f"solver {solver!r} needs qpsolvers: pip install qpsolvers") from exc
    import scipy.sparse as sp

    n = f.size
    sparse = _is_sparse(H) or (R is not None and _is_sparse(R))
    n_rows = 0 if R is None else R.shape[0]
    G: Any = None  # noqa: N806
    h: Any = None
    idx: Any = None
    sign: Any = None
    if n_rows:
        up = np.flatnonzero(np.isfinite(rhi))
        lo = np.flatnonzero(np.isfinite(rlo))
        if sparse:
            Rc = sp.csr_matrix(R)  # noqa: N806
            G = sp.vstack([Rc[up], -Rc[lo]], format="csc")  # noqa: N806
        else:
            G = np.vstack([R[up], -R[lo]])  # noqa: N806
        h = np.concatenate([rhi[up], -rlo[lo]])
        idx = np.concatenate([up, lo])
        sign = np.concatenate([np.ones(up.size), -np.ones(lo.size)])
        if G.shape[0] == 0:
            G = h = None  # noqa: N806
    P = sp.csc_matrix(H) if sparse else H  # noqa: N806
    problem = qpsolvers.Problem(
        P, f, G, h, None, None,
        None if vlo is None else np.where(np.isfinite(vlo), vlo, -1e20),
        None if vhi is None else np.where(np.isfinite(vhi), vhi, 1e20),
    )
    try:
        with warnings.catch_warnings():
            # conversions and "terminated with status ..." notes: the status is reported instead
            warnings.filterwarnings("ignore", module=r"qpsolvers(\..*)?$")
            sol = qpsolvers.solve_problem(problem, solver=solver, **_BACKEND_SETTINGS.get(solver, {}))
    except Exception as exc:  # noqa: BLE001 - re-raised as the library's own
        raise SolverError(f"QP solver {solver!r} failed: {exc}") from exc
    nb = 0 if vlo is None else n
    if not sol.found or sol.x is None:
        return QPSolution(None, np.zeros(nb + n_rows), nb, "infeasible", solver)
    row_mult = np.zeros(n_rows)
    if G is not None and sol.z is not None:
        z = np.asarray(sol.z, dtype=np.float64)
        row_mult = row_mult + np.bincount(idx, weights=z * sign, minlength=n_rows)
    var_mult = np.zeros(nb)
    if nb and sol.z_box is not None:
        var_mult = np.asarray(sol.z_box, dtype=np.float64).copy()
    x = np.asarray(sol.x, dtype=np.float64)
    lower = rlo if vlo is None else np.concatenate((vlo, rlo))
    upper = rhi if vhi is None else np.concatenate((vhi, rhi))
    raw = np.concatenate((var_mult, row_mult))
    # _polish looked up on the package at each call: replacing feedbackopt._qp._polish (as a
    # test of the verification behind it does) reaches this call
    polished = getattr(sys.modules[__package__], "_polish", _polish)(H, f, R, lower, upper, x, raw, nb)
    if polished is not None:
        res = verify_solution(H, f, R, lower, upper, polished[0], polished[1], nb)
        if res[0] <= PRIMAL_TOL and res[1] <= DUAL_TOL and res[2] <= DUAL_TOL:
            return QPSolution(polished[0], polished[1], nb, "optimal", solver)
    # polishing did not settle: the backend's own answer, if it verifies (checked by the caller),
    # with an interior point's tiny multipliers of inactive constraints made zeros
    raw[np.abs(raw) <= 1e-9 * (1.0 + _amax(raw))] = 0.0
    return QPSolution(x, raw, nb, "optimal", solver)  # verified (and refused) by the caller


def _polish(H, f, R, lower, upper, x, lam, nb):  # noqa: ANN001, ANN202, N803, C901
    """Solve the equality QP on the active set guessed from ``(x, lam)``, refining the guess.

    Rounds (at most 8): solve the KKT system on the working set; add the constraints the
    new point violates, drop those whose multiplier has the wrong sign; stop when
    neither happens. Returns ``(x, lam)`` or None (singular system, no settling); the
    caller's verification decides.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    n = x.size
    sparse = _is_sparse(H) or (R is not None and _is_sparse(R))
    has_rows = R is not None and R.shape[0] > 0
    if sparse:
        blocks = ([sp.identity(n, format="csr")] if nb else []) + ([sp.csr_matrix(R)] if has_rows else [])
        e_all: Any = sp.vstack(blocks, format="csr") if blocks else sp.csr_matrix((0, n))
        h_mat = sp.csc_matrix(H)
    else:
        parts = ([np.eye(n)] if nb else []) + ([np.asarray(R)] if has_rows else [])
        e_all = np.vstack(parts) if parts else np.zeros((0, n))
        h_mat = np.asarray(H)
    scale_up = 1.0 + np.abs(np.where(np.isfinite(upper), upper, 0.0))
    scale_lo = 1.0 + np.abs(np.where(np.isfinite(lower), lower, 0.0))
    tol = 1e-6

    def values(z: FloatArray) -> FloatArray:
        return np.asarray(e_all @ z, dtype=np.float64)

    v = values(x)
    at_up = (upper - v) <= tol * scale_up
    at_lo = (v - lower) <= tol * scale_lo
    at_up &= ~(at_lo & (lam < 0))
    at_lo &= ~at_up
    lam_new = np.zeros_like(lam)
    for _ in range(8):
        act = np.flatnonzero(at_up | at_lo)
        rhs = np.concatenate((-f, np.where(at_up, upper, lower)[act]))
        k = act.size
        try:
            if sparse:
                e = e_all[act]
                kkt = sp.bmat([[h_mat, e.T], [e, sp.csr_matrix((k, k))]], format="csc")
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    z = spla.spsolve(kkt, rhs)
            else:
                e = e_all[act]
                z = np.linalg.solve(np.block([[h_mat, e.T], [e, np.zeros((k, k))]]), rhs)
        except Exception:  # noqa: BLE001 - a singular KKT system: keep the backend's answer
            return None
        if not np.all(np.isfinite(z)):
            return None
        x_new = np.asarray(z[:n], dtype=np.float64)
        lam_new[:] = 0.0
        lam_new[act] = z[n:]
        v = values(x_new)
        viol_up = ~at_up & (v - upper > 1e-12 * scale_up)
        viol_lo = ~at_lo & (lower - v > 1e-12 * scale_lo)
        wrong = (at_up & (lam_new < 0)) | (at_lo & (lam_new > 0))
        wrong &= ~(at_up & at_lo)  # an equality row takes either sign
        if not (viol_up.any() or viol_lo.any() or wrong.any()):
            return x_new, lam_new
        at_up = (at_up & ~wrong) | viol_up
        at_lo = (at_lo & ~wrong) | viol_lo
    return None
