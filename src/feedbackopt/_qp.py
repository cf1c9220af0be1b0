"""The one layer that talks to QP solvers: arrays in, a checked solution out.

Every QP of the library has the form

.. math::

    \\min_x \\tfrac12 x^T H x + f^T x \\quad \\text{s.t.}\\quad
    x_{lo} \\le x \\le x_{hi},\\qquad r_{lo} \\le R x \\le r_{hi}

with infinite bounds allowed; ``H`` and ``R`` may be dense arrays or ``scipy.sparse``
matrices. :class:`StepQP` keeps one persistent workspace (DAQP's ``daqp.Model``,
updated in place each step, box rows as simple bounds); the other backends go through
``qpsolvers``. Whatever the backend, every answer is *verified* here (primal
feasibility, multiplier signs and complementarity, stationarity residual) before it is
returned: a wrong answer raises :class:`~feedbackopt.errors.SolverError`, it never
becomes a step. Answers of the iterative backends (OSQP, PIQP, Clarabel, ProxQP, ...) are
first *polished*: the equality-constrained QP on their active set is solved directly
(the set refined a few times), which makes them exact to round-off when the active set is
right; if that does not settle, their own answer is used if it verifies.

This module imports nothing from :mod:`feedbackopt.sets` or the controllers: it is the
bottom floor of the house.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import _daqp_c, _kernels
from .errors import InvalidArgumentError, InvalidTypeError, MissingDependencyError, SolverError

FloatArray = NDArray[np.float64]
Matrix = Any  # ndarray or scipy.sparse matrix

logger = logging.getLogger(__name__)

__all__ = [
    "AUTO_DENSE_MAX_VARS",
    "QPSolution",
    "StepQP",
    "available_solvers",
    "check_solver_name",
    "project_onto",
    "resolve_solver",
    "solve_dense_warm",
    "solve_qp_once",
    "sparse_if_large_and_mostly_zero",
    "verify_solution",
]

_isfinite = math.isfinite
_LEAN_NONFINITE = ("u", "y", "grad_u", "grad_y", "f")  # the codes -101 .. -105 of lean_ldp_kernel
_DAQP_SETTINGS = {"primal_tol": 1e-10, "dual_tol": 1e-12, "iter_limit": 2000}

#: settings passed to the qpsolvers backends: tight, so that polishing finds the active set
_BACKEND_SETTINGS: dict[str, dict[str, Any]] = {
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polish": False, "max_iter": 200000, "verbose": False},
    "highs": {"output_flag": False, "log_to_console": False},
    "piqp": {"eps_abs": 1e-9, "eps_rel": 1e-10},
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "proxqp": {"eps_abs": 1e-9, "eps_rel": 0.0},
    "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9},
}

#: pip command and a word on when to pick each solver (for error messages and docs)
SOLVER_HINTS: dict[str, str] = {
    "daqp": "pip install daqp  (dense active-set, warm-started; best for small and medium QPs)",
    "piqp": "pip install piqp  (sparse interior point; the default for large sparse QPs)",
    "osqp": "pip install osqp  (sparse ADMM; fast but inexact, answers are polished here)",
    "clarabel": "pip install clarabel  (sparse interior point, robust)",
    "highs": "pip install highspy  (sparse active-set / interior point)",
    "proxqp": "pip install proxsuite  (proximal ALM, dense or sparse)",
    "scs": "pip install scs  (conic splitting; low accuracy, polished here)",
}

#: "auto" uses warm-started dense DAQP (on the screened rows) for sparse data up to this many
#: variables, and always for dense data: measured with benchmarks/bench_scale.py (docs/scale.md),
#: DAQP beats every sparse backend on the feeder-like problems at p = 300 (0.6 ms against
#: 7-30 ms), PIQP beats DAQP at p = 1000 (14 ms against 43 ms); on dense data the sparse
#: backends take seconds per step from p = 300 on
AUTO_DENSE_MAX_VARS = 500
#: and the sparse backend chosen above it or for sparse data (bench_scale.py)
AUTO_SPARSE_SOLVER = "piqp"

# verification tolerances, relative to the scale of the data (see verify_solution)
PRIMAL_TOL = 1e-7
DUAL_TOL = 1e-7


@dataclass(slots=True)  # not frozen: a frozen __init__ costs a microsecond per step (hot path)
class QPSolution:
    """Solution of one QP (treat as read-only).

    Attributes
    ----------
    x : ndarray or None
        Primal solution (None when infeasible or failed).
    multipliers : ndarray
        Signed multipliers, simple bounds first, then rows: > 0 where the upper bound
        is active, < 0 where the lower bound is active (DAQP's convention), so that
        ``H x + f + [lam_bounds; R^T lam_rows] = 0``.
    n_var_bounds : int
        How many of them belong to simple bounds.
    status : str
        "optimal", "infeasible" or "failed".
    solver : str
        The backend that produced it.
    """

    x: FloatArray | None
    multipliers: FloatArray
    n_var_bounds: int
    status: str
    solver: str = "daqp"

    @property
    def var_multipliers(self) -> FloatArray:
        """Signed multipliers of the simple bounds."""
        return self.multipliers[: self.n_var_bounds]

    @property
    def row_multipliers(self) -> FloatArray:
        """Signed multipliers of the rows."""
        return self.multipliers[self.n_var_bounds:]


# -- the solver registry ------------------------------------------------------------------------

def _is_sparse(a: Any) -> bool:
    return not isinstance(a, np.ndarray) and hasattr(a, "tocsc")


def available_solvers() -> list[str]:
    """Names of the installed QP backends (``"daqp"`` and every ``qpsolvers`` backend)."""
    names = set()
    try:
        import daqp  # noqa: F401

        names.add("daqp")
    except ImportError:  # pragma: no cover - depends on the environment
        pass
    try:
        import qpsolvers

        names.update(qpsolvers.available_solvers)
    except ImportError:  # pragma: no cover
        pass
    return sorted(names)


def check_solver_name(solver: Any) -> str:
    """Check a solver name where it enters (a controller's ``solver=`` option).

    Parameters
    ----------
    solver : str
        ``"auto"`` or the name of a QP backend.

    Returns
    -------
    str
        The name.

    Raises
    ------
    InvalidTypeError
        If it is not a string.
    MissingDependencyError
        If the backend is a known one that is not installed (the message gives the pip
        command and a word on which solver to pick).
    InvalidArgumentError
        If the name is unknown.
    """
    if not isinstance(solver, str):
        raise InvalidTypeError(f"solver must be a string, got {type(solver).__name__}")
    if solver == "auto":
        return solver
    installed = available_solvers()
    if solver in installed:
        return solver
    if solver in SOLVER_HINTS:
        raise MissingDependencyError(
            f"solver {solver!r} is not installed: {SOLVER_HINTS[solver]}"
            + ("" if solver == "daqp" else "; qpsolvers is needed too: pip install qpsolvers")
            + ". solver='auto' picks DAQP for small dense problems and PIQP for large sparse ones."
        )
    raise InvalidArgumentError(
        f"solver must be 'auto' or one of the installed QP solvers {installed}, got {solver!r}"
    )


def resolve_solver(solver: str, *, n_vars: int, sparse: bool) -> str:
    """The backend that ``solver`` stands for on a QP of the given size.

    ``"auto"`` is warm-started dense DAQP for dense data of any size and for sparse data
    with at most :data:`AUTO_DENSE_MAX_VARS` variables (densified: with output-row
    screening the QP DAQP sees is small), and :data:`AUTO_SPARSE_SOLVER` (PIQP, sparse)
    for larger sparse problems (the thresholds come from ``benchmarks/bench_scale.py``,
    see docs/scale.md). If the preferred backend is not installed the other one is used.

    Parameters
    ----------
    solver : str
        ``"auto"`` or a backend name (returned unchanged).
    n_vars : int
        Number of variables.
    sparse : bool
        Whether the QP data are ``scipy.sparse``.

    Returns
    -------
    str
        A backend name.
    """
    if solver != "auto":
        return solver
    installed = available_solvers()
    want = AUTO_SPARSE_SOLVER if (sparse and n_vars > AUTO_DENSE_MAX_VARS) else "daqp"
    if want in installed:
        return want
    for other in ("daqp", AUTO_SPARSE_SOLVER, "clarabel", "highs", "osqp", "proxqp"):
        if other in installed:
            return other
    raise MissingDependencyError(  # pragma: no cover - daqp is a core dependency
        "no QP solver is installed: pip install daqp (small dense problems) or "
        "pip install qpsolvers piqp (large sparse ones)"
    )


def _import_daqp():  # noqa: ANN202
    try:
        import daqp
    except ImportError as exc:  # pragma: no cover
        raise MissingDependencyError(f"solver 'daqp' is not installed: {SOLVER_HINTS['daqp']}") from exc
    return daqp


# -- verification ---------------------------------------------------------------------------------

def verify_solution(
    H: Matrix,  # noqa: N803
    f: FloatArray,
    R: Matrix | None,  # noqa: N803
    lower: FloatArray,
    upper: FloatArray,
    x: FloatArray,
    multipliers: FloatArray,
    n_var_bounds: int,
) -> tuple[float, float, float]:
    """Residuals of the KKT conditions of a QP solution, each relative to the data's scale.

    With ``v = [x (if bounded); R x]``, signed multipliers ``lam`` and ``E = [I; R]``:

    * primal: ``max_i max(lower_i - v_i, v_i - upper_i, 0) / (1 + ||v||)``;
    * dual (stationarity): ``||H x + f + E^T lam|| / (1 + max(||H x||, ||f||, ||E^T lam||))``;
    * complementarity and signs: ``lam_i > 0`` only at an active finite upper bound,
      ``lam_i < 0`` only at an active finite lower bound, measured as
      ``max_i |lam_i| * gap_i / ((1 + ||lam||) (1 + ||v||))``, with the gap to an
      infinite bound counted as ``1e6 (1 + ||v||)``;

    all norms the max norm. Small dense QPs are checked in plain Python (cheaper than
    numpy's per-call cost at that size), larger dense ones in one compiled pass
    (:mod:`feedbackopt._kernels`, when numba is installed), the others with numpy /
    scipy.sparse.

    Parameters
    ----------
    H, f, R, lower, upper
        The QP (see the module docstring); ``lower``/``upper`` hold the simple bounds
        first (``n_var_bounds`` of them), then the rows.
    x, multipliers : ndarray
        The candidate solution.
    n_var_bounds : int
        Number of simple bounds (0 or ``x.size``).

    Returns
    -------
    (primal, dual, complementarity) : tuple of float
    """
    m = 0 if R is None else R.shape[0]
    n = x.size
    dense = isinstance(H, np.ndarray) and (R is None or isinstance(R, np.ndarray))
    if n * (n + m) <= 64 and dense:
        return _verify_small(H, f, R if m else None, lower, upper, x, multipliers, n_var_bounds)
    if dense and _kernels.available():  # one compiled pass (the same residuals)
        rows = np.zeros((0, n)) if R is None else np.ascontiguousarray(R, dtype=np.float64)
        return _kernels.kkt_dense(np.ascontiguousarray(H @ x, dtype=np.float64),
                                  np.ascontiguousarray(f, dtype=np.float64), rows,
                                  np.ascontiguousarray(lower, dtype=np.float64),
                                  np.ascontiguousarray(upper, dtype=np.float64),
                                  np.ascontiguousarray(x, dtype=np.float64),
                                  np.ascontiguousarray(multipliers, dtype=np.float64), n_var_bounds)
    return _kkt_residuals(np.asarray(H @ x, dtype=np.float64), f, R if m else None, lower, upper, x,
                          multipliers, n_var_bounds)


#: above this many entries of a dense R, E^T lam is formed from the rows with a nonzero
#: multiplier only (the others contribute exact zeros)
_GATHER_MIN_ENTRIES = 20000


def _kkt_residuals(
    hx: FloatArray, f: FloatArray, R: Matrix | None, lower: FloatArray, upper: FloatArray,  # noqa: N803
    x: FloatArray, lam: FloatArray, nb: int, bufs: _Buffers | None = None,
) -> tuple[float, float, float]:
    """:func:`verify_solution` given ``hx = H x`` (numpy / scipy.sparse, any size).

    The fewest array passes that still check every entry: one product ``R x`` (every
    row's value, for primal feasibility), ``E^T lam`` over the rows with a nonzero
    multiplier only (a large dense R; the other rows contribute exact zeros, a NaN
    multiplier is nonzero and counted), the four stationarity norms in one reduction,
    the two gaps of every bound in one array, and the complementarity/sign products over
    all bounds and rows. ``bufs``: preallocated work arrays (a persistent workspace).
    """
    n = x.size
    m = 0 if R is None else R.shape[0]
    nv = nb + m
    if bufs is None or bufs.shape != (n, nv):
        bufs = _Buffers(n, nv)
    # w's rows, each reduced by one max (entries past a row's length stay 0):
    # 0-3: |H x|, |f|, |E^T lam|, |H x + f + E^T lam| (n); 4: |v|, 5: v - upper, 6: lower - v,
    # 7: |lam| (nv), with v = [x (if bounded); R x]
    w = bufs.w
    v = bufs.v
    if nb:
        v[:nb] = x
    st = w[:4, :n]
    st[0] = hx
    st[1] = f
    et = st[2]
    if R is not None:
        lr = lam[nb:]
        if isinstance(R, np.ndarray):
            np.matmul(R, x, out=v[nb:])
            act = lr.nonzero()[0] if R.size >= _GATHER_MIN_ENTRIES else None
            if act is not None and 4 * act.size < m:
                np.matmul(lr[act], R[act], out=et)
            else:
                np.matmul(lr, R, out=et)
        else:
            v[nb:] = R @ x
            et[:] = R.T @ lr
        if nb:
            et += lam[:nb]
    elif nb:
        et[:] = lam[:nb]
    else:
        et[:] = 0.0
    np.add(st[0], st[1], out=st[3])
    st[3] += et
    np.abs(st, out=st)
    if nv:
        np.abs(v, out=w[4, :nv])
        np.subtract(v, upper, out=w[5, :nv])
        np.subtract(lower, v, out=w[6, :nv])
        np.abs(lam, out=w[7, :nv])
    # NaN anywhere in x, lam or the products propagates through the max (and fails the check)
    r = _max(w, axis=1).tolist()
    dual = r[3] / (1.0 + max(r[0], r[1], r[2]))
    if nv == 0:
        return 0.0, dual, 0.0
    if not (r[5] == r[5] and r[6] == r[6]):  # NaN in a bound (Python's max would skip it)
        return math.nan, dual, math.nan
    vscale = 1.0 + r[4]
    primal = max(r[5], r[6], 0.0) / vscale
    # complementarity and signs: lam > 0 pairs with the upper gap upper - v = -w[5], lam < 0
    # with the lower one v - lower = -w[6] (lam = 0 contributes 0); gaps capped at 1e6 vscale
    ngap = bufs.gap
    np.copyto(ngap, w[6, :nv])
    np.copyto(ngap, w[5, :nv], where=lam > 0.0)
    np.maximum(ngap, -1e6 * vscale, out=ngap)
    ngap *= w[7, :nv]
    comp = -float(_min(ngap))  # NaN stays NaN and fails the check
    return primal, dual, (comp if comp > 0.0 or comp != comp else 0.0) / ((1.0 + r[7]) * vscale)


class _Buffers:
    """Work arrays of :func:`_kkt_residuals` for n variables and nv bounds and rows."""

    __slots__ = ("gap", "shape", "v", "w")

    def __init__(self, n: int, nv: int) -> None:
        self.shape = (n, nv)
        self.v = np.empty(nv)
        self.w = np.zeros((8, max(n, nv)))
        self.gap = np.empty(nv)


def _verify_small(H, f, R, lower, upper, x, lam, nb, h_rows=None):  # noqa: ANN001, ANN202, N803, C901
    """:func:`verify_solution` in plain Python, for a few variables and rows (``h_rows``: H as lists)."""
    nan = math.nan
    xs = x.tolist()
    ls = lam.tolist()
    for t in xs:
        if not _isfinite(t):
            return nan, nan, nan
    for t in ls:
        if not _isfinite(t):
            return nan, nan, nan
    n = len(xs)
    et = ls[:nb] if nb else [0.0] * n
    v = xs[:] if nb else []
    if R is not None:
        k = nb
        for row in R.tolist():
            s = 0.0
            for j in range(n):
                s += row[j] * xs[j]
            v.append(s)
            li = ls[k]
            k += 1
            if li != 0.0:
                for j in range(n):
                    et[j] += row[j] * li
    stat = 0.0
    scale = 0.0
    fs = f.tolist()
    for i, row in enumerate(H.tolist() if h_rows is None else h_rows):
        s = 0.0
        for j in range(n):
            s += row[j] * xs[j]
        r = abs(s + fs[i] + et[i])
        stat = r if r > stat else stat
        big = max(abs(s), abs(fs[i]), abs(et[i]))
        scale = big if big > scale else scale
    if not _isfinite(stat):
        return nan, nan, nan
    dual = stat / (1.0 + scale)
    if not v:
        return 0.0, dual, 0.0
    vscale = 1.0 + max(map(abs, v))
    cap = 1e6 * vscale
    primal = 0.0
    comp = 0.0
    lmax = 0.0
    for vi, a, b, li in zip(v, lower.tolist(), upper.tolist(), ls, strict=True):
        primal = max(primal, a - vi, vi - b)
        if li > 0.0:
            comp = max(comp, li * min(b - vi, cap))
            lmax = li if li > lmax else lmax
        elif li < 0.0:
            comp = max(comp, -li * min(vi - a, cap))
            lmax = -li if -li > lmax else lmax
    return primal / vscale, dual, comp / ((1.0 + lmax) * vscale)


_max = np.maximum.reduce  # the ufunc's own reduce: no np.max wrapper per call (hot path)
_min = np.minimum.reduce


def _amax(a: FloatArray) -> float:
    return float(_max(np.abs(a))) if a.size else 0.0


def _check(
    solver: str, H: Matrix, f: FloatArray, R: Matrix | None, lower: FloatArray,  # noqa: N803
    upper: FloatArray, sol: QPSolution,
) -> QPSolution:
    """Raise SolverError unless ``sol`` satisfies the KKT conditions within tolerance."""
    assert sol.x is not None
    res = verify_solution(H, f, R, lower, upper, sol.x, sol.multipliers, sol.n_var_bounds)
    # NaN anywhere makes a residual NaN: "not <=" catches it
    if not (res[0] <= PRIMAL_TOL and res[1] <= DUAL_TOL and res[2] <= DUAL_TOL):
        _raise_unverified(solver, res)
    return sol


def _raise_unverified(solver: str, res: tuple[float, float, float]) -> None:
    primal, dual, comp = res
    raise SolverError(
            f"QP solver {solver!r} reported success, but its answer does not verify: "
            f"primal infeasibility {primal:.2g}, stationarity residual {dual:.2g}, "
            f"complementarity/sign residual {comp:.2g} (tolerances {PRIMAL_TOL:g}, "
            f"{DUAL_TOL:g}); try solver='daqp' or another backend"
        )


# -- backends -------------------------------------------------------------------------------------

class StepQP:
    """A persistent QP with fixed sizes: update the data, solve, repeat; every answer checked.

    Parameters
    ----------
    n_vars, n_rows : int
        Number of variables and of general rows.
    has_var_bounds : bool
        Whether the variables carry simple bounds.
    solver : str
        "daqp" (persistent ``daqp.Model``), "auto" (see :func:`resolve_solver`) or any
        backend name ``qpsolvers`` knows.
    sparse : bool
        Whether H and R will be given as ``scipy.sparse`` (only for choosing "auto").
    """

    def __init__(self, n_vars: int, n_rows: int, *, has_var_bounds: bool, solver: str = "daqp",
                 sparse: bool = False, constant_hessian: bool = False):
        self.n_vars = n_vars
        self.n_rows = n_rows
        self.has_var_bounds = has_var_bounds
        self.solver = resolve_solver(check_solver_name(solver), n_vars=n_vars, sparse=sparse)
        self._model: Any = None
        self._ready = False
        self._small = n_vars * (n_vars + n_rows) <= 64
        self._h_seen: Any = None
        self._h_rows: Any = None
        self._h_ident: bool | None = None
        self._bufs: _Buffers | None = None
        self._last_H: Any = None  # H and R of the last verified solve (for resolve)
        self._last_rows: Any = None
        # least-distance form (see solve): DAQP set up without f, the shift done here
        self._ldp = self.solver == "daqp" and constant_hessian and not self._small
        self._kernels = False
        self._direct = False
        if self.solver == "daqp":
            self._daqp = _import_daqp()
            self._model = self._daqp.Model()
            if not self._small:
                nv = (n_vars if has_var_bounds else 0) + n_rows
                self._bufs = _Buffers(n_vars, nv)
                self._kernels = _kernels.available()
                self._no_rows = np.zeros((0, n_vars))
                if self._ldp:
                    # the QP's bounds and the shifted ones, in one array for the lean step
                    self._bounds4 = np.empty((4, nv))
                    self._lo_s, self._hi_s = self._bounds4[2], self._bounds4[3]
                    self._h_chol: Any = None  # Cholesky factor of a constant H that is not I
                    # DAQP's C workspace, driven without the Python wrapper (see _daqp_c)
                    self._direct = self._kernels and _daqp_c.available()
        self._ws: _daqp_c.Workspace | None = None
        self._lean: tuple[Any, ...] | None = None  # bind_box_step's constants
        self._lean_args: tuple[Any, ...] = ()

    def solve(
        self,
        H: Matrix,  # noqa: N803
        f: FloatArray,
        R: Matrix | None,  # noqa: N803
        lower: FloatArray,
        upper: FloatArray,
        *,
        update_H: bool = True,  # noqa: N803
        update_R: bool = True,  # noqa: N803
    ) -> QPSolution:
        """Solve the QP with the given data (sizes fixed at construction), verified.

        ``lower`` and ``upper`` hold the variable bounds first (if the QP has them),
        then the row bounds. ``update_H`` / ``update_R`` False tells the persistent
        solver that H / R did not change since the last call.

        Returns
        -------
        QPSolution
            Status "optimal" (verified), "infeasible" or "failed".

        Raises
        ------
        SolverError
            If the backend raised, or reported success on an answer that does not
            satisfy the KKT conditions (see :func:`verify_solution`).
        """
        nb = self.n_vars if self.has_var_bounds else 0
        if self.solver != "daqp":
            sol = _solve_qpsolvers(
                self.solver, H, f, R,
                lower[:nb] if nb else None, upper[:nb] if nb else None, lower[nb:], upper[nb:],
            )
            return sol if sol.x is None else _check(self.solver, H, f, R, lower, upper, sol)
        if not isinstance(H, np.ndarray):
            H = H.toarray() if _is_sparse(H) else np.asarray(H)  # noqa: N806
        if R is not None and not isinstance(R, np.ndarray):
            R = R.toarray() if _is_sparse(R) else np.asarray(R)  # noqa: N806
        if self._ldp:
            return self._solve_least_distance(H, f, R, lower, upper, nb, update_H, update_R)
        model = self._model
        if not self._ready:
            rows = R if self.n_rows else np.zeros((0, self.n_vars))
            flag, _ = model.setup(H, f, rows, upper, lower)
            if flag < 0:  # setup already proves infeasibility (e.g. a zero row out of bounds)
                return self._failed(flag, nb)
            model.settings = _DAQP_SETTINGS
            self._ready = True
        else:
            flag = model.update(
                H=H if update_H else None,
                f=f,
                A=R if (update_R and self.n_rows) else None,
                bupper=upper,
                blower=lower,
            )
            if flag is not None and flag < 0:
                return self._failed(flag, nb)
        x, _, flag, info = model.solve()
        if flag >= 1:
            sol = self._verified(H, f, R, lower, upper, x.copy(), info["lam"], nb, update_H)
            self._last_H, self._last_rows = H, (R if self.n_rows else None)  # for resolve
            return sol
        return self._failed(flag, nb)

    def _solve_least_distance(self, H: FloatArray, f: FloatArray, R: FloatArray | None,  # noqa: N803
                              lower: FloatArray, upper: FloatArray, nb: int, update_H: bool,  # noqa: N803
                              update_R: bool) -> QPSolution:  # noqa: N803
        """DAQP on the QP shifted to ``z = x + H^{-1} f``: ``min 1/2 z^T H z`` s.t. the shifted bounds.

        This is the least-distance problem DAQP forms internally from every QP
        (Arnström, Bemporad, Axehill, 2022); forming it here means DAQP's update is a copy
        of the bounds instead of a product with all rows (for a constant H, with one BLAS
        or compiled pass ``R s`` instead). ``x = z - s`` and the multipliers are those of
        the QP as given, which is what :meth:`_verified` checks.
        """
        if update_H or H is not self._h_seen:  # a new H (the caller says when): factor once
            self._h_seen = None if update_H else H
            n = self.n_vars
            ident = bool(H.shape == (n, n) and np.count_nonzero(H) == n and (H.diagonal() == 1.0).all())
            self._h_ident = ident
            if not ident:
                import scipy.linalg as sla

                self._h_chol = sla.cho_factor(H)
        if self._h_ident:
            shift = f
        else:
            import scipy.linalg as sla

            shift = sla.cho_solve(self._h_chol, f)
        rows = R if (R is not None and self.n_rows) else self._no_rows
        if not rows.flags.c_contiguous:
            rows = np.ascontiguousarray(rows)
        lo_s, hi_s = self._lo_s, self._hi_s
        if self._kernels:
            _kernels.shift_bounds(lower, upper, rows, shift, nb, lo_s, hi_s)
        else:
            es = np.concatenate((shift[:nb], rows @ shift))
            np.add(lower, es, out=lo_s)
            np.add(upper, es, out=hi_s)
        if self._direct:
            flag = self._direct_update(H, rows, update_H, update_R)
            if flag < 0:
                return self._failed(flag, nb)
            ws = self._ws
            assert ws is not None
            flag = ws.solve()
            z, lam = ws.x.copy(), ws.lam.copy()
        else:
            model = self._model
            if not self._ready:
                flag, _ = model.setup(H, None, rows, hi_s, lo_s)
                if flag < 0:
                    return self._failed(flag, nb)
                model.settings = _DAQP_SETTINGS
                self._ready = True
            else:
                flag = model.update(H=H if update_H else None,
                                    A=rows if (update_R and self.n_rows) else None,
                                    bupper=hi_s, blower=lo_s)
                if flag is not None and flag < 0:
                    return self._failed(flag, nb)
            z, _, flag, info = model.solve()
            lam = info["lam"]
        if flag >= 1:
            self._last_H, self._last_rows = H, rows  # for resolve
            return self._verified(H, f, R, lower, upper, z - shift, lam, nb, update_H)
        return self._failed(flag, nb)

    def _direct_update(self, H: FloatArray, rows: FloatArray, update_H: bool,  # noqa: N803
                       update_R: bool) -> int:  # noqa: N803
        """Set up DAQP's C workspace on the shifted bounds, or update it: DAQP's flag."""
        nb = self.n_vars if self.has_var_bounds else 0
        if not self._ready:
            fresh = _daqp_c.Workspace(H, None, rows, self._lo_s, self._hi_s, nb, _DAQP_SETTINGS)
            if fresh.setup_flag < 0:
                return fresh.setup_flag
            self._ws, self._ready = fresh, True
            return fresh.setup_flag
        ws = self._ws
        assert ws is not None
        if update_H:
            ws.set_hessian(H)
        new_rows = update_R and self.n_rows > 0
        if new_rows:
            ws.set_rows(rows)
        return ws.update_bounds(rows_changed=new_rows, hessian_changed=update_H)

    def bind_box_step(self, *, lower: FloatArray, upper: FloatArray, unit_scale: FloatArray,
                      step_size: float, box_lower: FloatArray, box_upper: FloatArray,
                      gather: NDArray[np.intp], mult_scale: FloatArray) -> bool:
        """Prepare :meth:`lean_box_step` (a box U, a constant H): False where it cannot be taken.

        ``lower``/``upper``/``unit_scale``: the QP's bounds are ``(lower - [u; C y]) *
        unit_scale / alpha`` (eq. (11)), here first for ``alpha = step_size``;
        ``box_lower``/``box_upper``: U; ``gather``/``mult_scale``: the map of the QP's
        multipliers to the problem's (:func:`feedbackopt._kernels.finish_box_step`).
        """
        self._lean = None
        ws = self._ws
        if not (self._ldp and self._direct and self._ready and self.has_var_bounds
                and ws is not None and self._h_ident is not None):
            return False
        # the compiled step writes the shifted bounds where DAQP reads them
        assert ws.lower.ctypes.data == self._lo_s.ctypes.data
        assert ws.upper.ctypes.data == self._hi_s.ctypes.data
        addresses = [self.n_vars, ws.work_address, ws.problem_address, ws.result_address]
        # the compiled call's arguments after (u, my, grad_u, grad_y, jac), as a tuple: once
        # with the mask for new bounds, once with new rows as well (see lean_ldp_kernel)
        head = (np.ascontiguousarray(np.vstack((lower, upper, unit_scale / step_size)),
                                     dtype=np.float64),
                self._bounds4)
        if self._h_ident:
            hfac = hmat = np.zeros((0, 0))
        else:  # H = L L^T for the compiled substitutions (H is constant: the caller's promise)
            hmat = np.ascontiguousarray(self._last_H, dtype=np.float64)
            hfac = np.ascontiguousarray(np.linalg.cholesky(hmat))
        tail = (hfac, hmat, ws.xl, ws.result_ints,
                np.ascontiguousarray(np.vstack((box_lower, box_upper)), dtype=np.float64),
                np.ascontiguousarray(gather, dtype=np.intp),
                np.ascontiguousarray(mult_scale, dtype=np.float64))
        masks = (np.array(addresses + [_daqp_c.UPDATE_BOUNDS], dtype=np.int64),
                 np.array(addresses + [_daqp_c.UPDATE_BOUNDS | _daqp_c.UPDATE_ROWS], dtype=np.int64))
        self._lean = (_kernels.lean_ldp_kernel(), head, tail, masks, float(step_size),
                      np.array(unit_scale, dtype=np.float64))
        self._lean_args = self._lean_arguments(ws.A if self.n_rows else self._no_rows, 0)
        return True

    def _lean_arguments(self, rows: FloatArray, mask: int) -> tuple[Any, ...]:
        assert self._lean is not None
        _, head, tail, masks, alpha, _ = self._lean
        return (*head, rows, *tail, masks[mask], alpha)

    def _lean_step_size(self, step_size: float) -> None:
        """Scale the bound lean step's bounds for another step size (eq. (11) divides by it)."""
        assert self._lean is not None
        kernel, head, tail, masks, _, unit_scale = self._lean
        np.divide(unit_scale, step_size, out=head[0][2])
        self._lean = (kernel, head, tail, masks, float(step_size), unit_scale)
        ws = self._ws
        assert ws is not None
        self._lean_args = self._lean_arguments(ws.A if self.n_rows else self._no_rows, 0)

    def lean_box_step(self, u: FloatArray, my: FloatArray, grad_u: FloatArray, grad_y: FloatArray,
                      jac: FloatArray, step_size: float, *, rows: FloatArray | None = None
                      ) -> tuple[Any, ...]:
        """The step QP at ``(u, my)`` and eq. (6) with its box U, in one compiled call.

        The same QP, DAQP solve, verification and step end as :meth:`resolve` followed by
        :func:`feedbackopt._kernels.finish_box_step` (after :meth:`bind_box_step`), with
        DAQP's C workspace called from the compiled code (:func:`feedbackopt._kernels.lean_ldp_kernel`);
        its linear term ``f = grad_u + jac^T grad_y`` (eq. (7)) is formed there too.
        ``step_size``: alpha of this step (the bounds are rescaled when it changes);
        ``rows``: new rows (a sensitivity that depends on u), or None.

        Returns
        -------
        tuple
            ``(status, w, u+, multipliers, active, residual)``. ``status`` is "optimal"
            (verified); "infeasible" or "failed" (the rest None; the workspace is rebuilt
            at the next :meth:`solve`); or "nonfinite" followed by the name of the first
            input that is not finite ("u", "y", "grad_u", "grad_y" or "f").

        Raises
        ------
        SolverError
            If DAQP's answer does not verify.
        """
        lean = self._lean
        assert lean is not None
        if step_size != lean[4]:
            self._lean_step_size(step_size)
        if rows is not None and self.n_rows:
            ws = self._ws
            assert ws is not None
            ws.set_rows(rows)
            self._last_rows = ws.A
            out = lean[0](u, my, grad_u, grad_y, jac, *self._lean_arguments(ws.A, 1))
        else:
            out = lean[0](u, my, grad_u, grad_y, jac, *self._lean_args)
        code = out[0]
        if code < 1:
            if code <= -101:
                return "nonfinite", _LEAN_NONFINITE[-101 - code], None, None, None, None
            return self._failed(code, self.n_vars).status, None, None, None, None, None
        if not (out[1] <= PRIMAL_TOL and out[2] <= DUAL_TOL and out[3] <= DUAL_TOL):
            _raise_unverified("daqp", (float(out[1]), float(out[2]), float(out[3])))
        return "optimal", out[4], out[5], out[6], out[7], float(out[8])

    def can_resolve(self) -> bool:
        """Whether :meth:`resolve` may be called: a ready DAQP workspace with a verified solve."""
        return bool(self._ready and self.solver == "daqp" and self._last_H is not None)

    def resolve(self, f: FloatArray, lower: FloatArray, upper: FloatArray, *,
                rows: FloatArray | None = None) -> QPSolution:
        """:meth:`solve` again with new ``f`` and bounds (and rows), H as at the last call.

        ``solve(H, f, R, lower, upper, update_H=False, update_R=rows is not None)`` with
        the H and R of the last verified solve, for the hot loop (:meth:`can_resolve` must
        be true). ``rows``: new rows (the same shape), or None to keep the last ones.
        """
        new = rows is not None and self.n_rows > 0
        return self.solve(self._last_H, f, rows if new else self._last_rows, lower, upper,
                          update_H=False, update_R=new)

    def _verified(self, H: FloatArray, f: FloatArray, R: FloatArray | None, lower: FloatArray,  # noqa: N803
                  upper: FloatArray, x: FloatArray, lam: FloatArray, nb: int,
                  update_H: bool) -> QPSolution:  # noqa: N803
        """DAQP's answer as a verified :class:`QPSolution` (:func:`verify_solution`), or SolverError."""
        rows = R if self.n_rows else None
        if self._small:
            if update_H or H is not self._h_seen:  # H as lists, again whenever H may change
                self._h_seen, self._h_rows = H, H.tolist()
            res = _verify_small(H, f, rows, lower, upper, x, lam, nb, self._h_rows)
        elif self._kernels:
            hx = self._hx(H, x, update_H)
            r = self._no_rows if rows is None else rows
            if not r.flags.c_contiguous:
                r = np.ascontiguousarray(r)
            res = _kernels.kkt_dense(hx, f, r, lower, upper, x, lam, nb)
        else:
            hx = self._hx(H, x, update_H)
            res = _kkt_residuals(hx, f, rows, lower, upper, x, lam, nb, self._bufs)
        if not (res[0] <= PRIMAL_TOL and res[1] <= DUAL_TOL and res[2] <= DUAL_TOL):
            _raise_unverified("daqp", res)
        return QPSolution(x, lam, nb, "optimal", "daqp")

    def _hx(self, H: FloatArray, x: FloatArray, update_H: bool) -> FloatArray:  # noqa: N803
        if self._ldp:  # the identity test was done with the shift
            return x if self._h_ident else np.asarray(H @ x, dtype=np.float64)
        return self._h_times(H, x, update_H)

    def _h_times(self, H: FloatArray, x: FloatArray, update_H: bool) -> FloatArray:  # noqa: N803
        """``H x`` for the verification; ``x`` itself when H is the identity.

        Whether H is the identity is found out once, the second time the same H comes
        with ``update_H=False`` (the caller's promise that it did not change, which the
        solver's workspace relies on too); a changing H (a metric callable) is multiplied.
        """
        if update_H or H is not self._h_seen:
            self._h_seen, self._h_ident = (None if update_H else H), None
            return np.asarray(H @ x, dtype=np.float64)
        if self._h_ident is None:
            n = self.n_vars
            self._h_ident = bool(H.shape == (n, n) and np.count_nonzero(H) == n
                                 and (H.diagonal() == 1.0).all())
        return x if self._h_ident else np.asarray(H @ x, dtype=np.float64)

    def _failed(self, flag: int, nb: int) -> QPSolution:
        """Report a failed solve; rebuild the workspace from scratch on the next call."""
        self._ready = False
        self._model = self._daqp.Model()
        self._ws = None
        self._lean = None
        status = "infeasible" if flag == -1 else "failed"
        return QPSolution(None, np.zeros(nb + self.n_rows), nb, status, "daqp")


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
    polished = _polish(H, f, R, lower, upper, x, raw, nb)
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
    if flag >= 1:
        x = np.array(x, dtype=np.float64)
        lam = np.array(info["lam"], dtype=np.float64)
        res = verify_solution(H, f, rows if rows.shape[0] else None, lower, upper, x, lam,
                              n_var_bounds)
        if not (res[0] <= PRIMAL_TOL and res[1] <= DUAL_TOL and res[2] <= DUAL_TOL):
            _raise_unverified("daqp", res)
        return QPSolution(x, lam, n_var_bounds, "optimal", "daqp")
    status = "infeasible" if flag == -1 else "failed"
    return QPSolution(None, np.zeros(lower.size), n_var_bounds, status, "daqp")

