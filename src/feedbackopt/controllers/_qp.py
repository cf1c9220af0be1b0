"""The one place that talks to QP solvers.

All QPs of the library have the form

.. math::

    \\min_x \\tfrac12 x^T H x + f^T x \\quad \\text{s.t.}\\quad
    x_{lo} \\le x \\le x_{hi},\\qquad r_{lo} \\le R x \\le r_{hi}

with infinite bounds allowed. :class:`StepQP` keeps one persistent solver
workspace (DAQP's ``daqp.Model``, updated in place each step, with box rows as
simple bounds); any other solver name goes through ``qpsolvers``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InvalidArgumentError, MissingDependencyError, SolverError

if TYPE_CHECKING:
    from ..sets import ConstraintSet

FloatArray = NDArray[np.float64]

__all__ = ["QPSolution", "StepQP", "project_onto", "solve_qp_once"]

_DAQP_SETTINGS = {"primal_tol": 1e-10, "dual_tol": 1e-12, "iter_limit": 2000}


@dataclass(frozen=True, slots=True)
class QPSolution:
    """Solution of one QP.

    Attributes
    ----------
    x : ndarray or None
        Primal solution (None when infeasible or failed).
    multipliers : ndarray
        Signed multipliers, simple bounds first, then rows: > 0 where the upper bound
        is active, < 0 where the lower bound is active (DAQP's convention).
    n_var_bounds : int
        How many of them belong to simple bounds.
    status : str
        "optimal", "infeasible" or "failed".
    """

    x: FloatArray | None
    multipliers: FloatArray
    n_var_bounds: int
    status: str

    @property
    def var_multipliers(self) -> FloatArray:
        """Signed multipliers of the simple bounds."""
        return self.multipliers[: self.n_var_bounds]

    @property
    def row_multipliers(self) -> FloatArray:
        """Signed multipliers of the rows."""
        return self.multipliers[self.n_var_bounds:]


def _import_daqp():  # noqa: ANN202
    try:
        import daqp
    except ImportError as exc:  # pragma: no cover
        raise MissingDependencyError("solver 'daqp' needs the package daqp: pip install daqp") from exc
    return daqp


class StepQP:
    """A persistent QP with fixed sparsity: update the data, solve, repeat.

    Parameters
    ----------
    n_vars, n_rows : int
        Number of variables and of general rows.
    has_var_bounds : bool
        Whether the variables carry simple bounds.
    solver : str
        "daqp" (persistent ``daqp.Model``) or any name ``qpsolvers`` knows.
    """

    def __init__(self, n_vars: int, n_rows: int, *, has_var_bounds: bool, solver: str = "daqp"):
        self.n_vars = n_vars
        self.n_rows = n_rows
        self.has_var_bounds = has_var_bounds
        self.solver = solver
        self._model: Any = None
        self._ready = False
        if solver == "daqp":
            self._daqp = _import_daqp()
            self._model = self._daqp.Model()
        else:
            try:
                import qpsolvers
            except ImportError as exc:  # pragma: no cover
                raise MissingDependencyError(
                    f"solver {solver!r} needs qpsolvers: pip install qpsolvers"
                ) from exc
            if solver not in qpsolvers.available_solvers:
                raise InvalidArgumentError(
                    f"solver must be 'daqp' or one of the installed qpsolvers backends "
                    f"{sorted(qpsolvers.available_solvers)}, got {solver!r}"
                )

    def solve(
        self,
        H: FloatArray,  # noqa: N803
        f: FloatArray,
        R: FloatArray | None,  # noqa: N803
        lower: FloatArray,
        upper: FloatArray,
        *,
        update_H: bool = True,  # noqa: N803
        update_R: bool = True,  # noqa: N803
    ) -> QPSolution:
        """Solve the QP with the given data (sizes fixed at construction).

        ``lower`` and ``upper`` hold the variable bounds first (if the QP has them),
        then the row bounds. ``update_H`` / ``update_R`` False tells the persistent
        solver that H / R did not change since the last call.
        """
        if self.solver != "daqp":
            nb = self.n_vars if self.has_var_bounds else 0
            return _solve_qpsolvers(
                self.solver, H, f, R,
                lower[:nb] if nb else None, upper[:nb] if nb else None, lower[nb:], upper[nb:],
            )
        model = self._model
        nb = self.n_vars if self.has_var_bounds else 0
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
            return QPSolution(x.copy(), info["lam"], nb, "optimal")
        return self._failed(flag, nb)

    def _failed(self, flag: int, nb: int) -> QPSolution:
        """Report a failed solve; rebuild the workspace from scratch on the next call."""
        self._ready = False
        self._model = self._daqp.Model()
        status = "infeasible" if flag == -1 else "failed"
        return QPSolution(None, np.zeros(nb + self.n_rows), nb, status)


def _solve_qpsolvers(solver, H, f, R, vlo, vhi, rlo, rhi) -> QPSolution:  # noqa: ANN001, N803
    import qpsolvers

    n = f.size
    g_blocks, h_blocks, sign_blocks, idx_blocks = [], [], [], []
    if R is not None and R.shape[0]:
        up = np.isfinite(rhi)
        lo = np.isfinite(rlo)
        g_blocks += [R[up], -R[lo]]
        h_blocks += [rhi[up], -rlo[lo]]
        idx_blocks += [np.flatnonzero(up), np.flatnonzero(lo)]
        sign_blocks += [np.ones(up.sum()), -np.ones(lo.sum())]
    G = np.vstack(g_blocks) if g_blocks else None  # noqa: N806
    h = np.concatenate(h_blocks) if h_blocks else None
    problem = qpsolvers.Problem(
        H, f, G, h, None, None,
        None if vlo is None else np.where(np.isfinite(vlo), vlo, -1e20),
        None if vhi is None else np.where(np.isfinite(vhi), vhi, 1e20),
    )
    try:
        with warnings.catch_warnings():
            # conversions and "terminated with status ..." notes: the status is reported instead
            warnings.filterwarnings("ignore", module=r"qpsolvers(\..*)?$")
            sol = qpsolvers.solve_problem(problem, solver=solver)
    except Exception as exc:  # noqa: BLE001 - re-raised as the library's own
        raise SolverError(f"QP solver {solver!r} failed: {exc}") from exc
    n_rows = 0 if R is None else R.shape[0]
    if not sol.found or sol.x is None:
        nb = 0 if vlo is None else n
        return QPSolution(None, np.zeros(nb + n_rows), nb, "infeasible")
    row_mult = np.zeros(n_rows)
    if G is not None and sol.z is not None:
        z = np.asarray(sol.z)
        row_mult += np.bincount(np.concatenate(idx_blocks),
                                weights=z * np.concatenate(sign_blocks), minlength=n_rows)
    var_mult = np.zeros(n) if vlo is not None else np.zeros(0)
    if vlo is not None and sol.z_box is not None:
        var_mult = np.asarray(sol.z_box, dtype=np.float64)
    return QPSolution(np.asarray(sol.x, dtype=np.float64), np.concatenate((var_mult, row_mult)),
                      var_mult.size, "optimal")


def solve_qp_once(
    H: FloatArray,  # noqa: N803
    f: FloatArray,
    R: FloatArray | None = None,  # noqa: N803
    var_lower: FloatArray | None = None,
    var_upper: FloatArray | None = None,
    row_lower: FloatArray | None = None,
    row_upper: FloatArray | None = None,
    solver: str = "daqp",
) -> QPSolution:
    """Solve a single QP (no workspace kept). Same conventions as :class:`StepQP`."""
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
        x = np.asarray(np.linalg.solve(H, -f), dtype=np.float64)
        return QPSolution(x, np.zeros(0), 0, "optimal")
    qp = StepQP(n, n_rows, has_var_bounds=has_bounds, solver=solver)
    parts_lo: list[FloatArray] = []
    parts_hi: list[FloatArray] = []
    if var_lower is not None and var_upper is not None:
        parts_lo.append(var_lower)
        parts_hi.append(var_upper)
    if row_lower is not None and row_upper is not None:
        parts_lo.append(row_lower)
        parts_hi.append(row_upper)
    return qp.solve(H, f, R, np.concatenate(parts_lo), np.concatenate(parts_hi))


def project_onto(constraint_set: ConstraintSet, x: FloatArray, solver: str = "daqp") -> FloatArray:
    """Euclidean projection of ``x`` onto a polyhedral set (a QP; a clip for boxes)."""
    if constraint_set.is_box:
        return np.clip(x, constraint_set.lower_rows, constraint_set.upper_rows)
    n = x.size
    sol = solve_qp_once(np.eye(n), -x, constraint_set.matrix, None, None,
                        constraint_set.lower_rows, constraint_set.upper_rows, solver=solver)
    if sol.x is None:
        raise SolverError(f"projection onto the set failed ({sol.status})")
    return sol.x
