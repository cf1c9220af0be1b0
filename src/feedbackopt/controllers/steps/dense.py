"""The reference step QP of eq. (11): assembled, scaled, screened and solved on any backend.

:class:`DenseStep` is the path every step of :class:`~feedbackopt.ProjectedGradient` can
take (dense or ``scipy.sparse`` data, a box or polyhedral U, any metric, any QP backend of
:mod:`feedbackopt._qp`); the fast paths (:mod:`.compiled`, :mod:`.working_set`) are tested
against it. It returns the QP's solution ``w`` and its signed multipliers; eq. (6) and the
step's record are the controller's.

Screening. A row ``lower_i <= M_i y <= upper_i`` changes by ``alpha M_i J w`` in a step,
and ``|alpha M_i J w| <= sum_j |(M_i J)_j| * |du_j|`` where ``|du_j|`` is the largest change
of input j that keeps u in U (from U's box, or its bounding box). A row whose margins both
exceed this bound is inactive at the solution of the full QP and can be dropped. When no
finite bound exists (a polyhedral U with many inputs), the rows are found by constraint
generation: solve with a working set, check all rows with one product ``M J w``, add the
violated ones, solve again, until none is. Both rules give the step of the full QP.

Active sets. With a box U, the identity metric, a dense sensitivity and at least
:data:`LDP_MIN_INPUTS` inputs, the QP over all rows is first tried by
:func:`feedbackopt._qp.ldp.ldp_active_set`, warm-started from the last step's active set
(at the first step from the box's clip of ``-f``): a few Cholesky factorizations of the
active rows' Gram matrix instead of DAQP's one-constraint-at-a-time iterations over
hundreds of active bounds, the answer verified on the full QP. Where it gives no verified
answer, DAQP solves the step as before.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ... import _kernels
from ..._qp import DUAL_TOL, PRIMAL_TOL, StepQP, resolve_solver, verify_solution
from ...errors import SolverError
from ..base import _is_sparse

if TYPE_CHECKING:
    from ..projected_gradient import ProjectedGradient

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
#: the QP's answer: the direction w and the signed multipliers over all its bounds and rows
Solution = tuple[FloatArray, FloatArray]

__all__ = ["DenseStep"]

#: the active-set LDP (module docstring) from this many inputs on (False: never)
LDP_MIN_INPUTS: int | bool = 500
#: ... and at most this many of its iterations per step (each one Gram factorization)
LDP_MAX_ITER = 30


class DenseStep:
    """The step QP of eq. (11) for one :class:`~feedbackopt.ProjectedGradient` (the reference).

    The backend is resolved and the rows are scaled at the first step (the data's
    sparsity and scale are known then); the QP's workspace (:class:`feedbackopt._qp.StepQP`)
    is kept while its form (the kept rows) stays.

    Parameters
    ----------
    ctrl : ProjectedGradient
        The controller whose problem, options and models it uses.
    """

    def __init__(self, ctrl: ProjectedGradient) -> None:
        self.c = ctrl
        inp = ctrl.problem.input_set
        self.in_matrix: Any = None  # U's rows as the backend takes them (see choose_backend)
        self.sparse = False
        self.dense_fast = False
        self.input_box: tuple[FloatArray, FloatArray] | None = None
        if inp.is_box:
            self.input_box = (inp.lower_rows, inp.upper_rows)
        self.reset()

    def reset(self) -> None:
        """Forget the workspace, the warm start, the row scaling and the screening state."""
        self.qp: StepQP | None = None
        self.qp_key: Any = None
        self.backend: str | None = None
        self.row_scale: FloatArray | None = None  # fixed at the first step, see init_scaling
        self.alpha: float | None = None  # the step size the QP's bounds are scaled for
        self.kernels = False
        self._const_rows: Any = None  # C J (unscaled) when the sensitivity is constant
        self.const_abs: Any = None  # |M J| (of the candidate rows) for a constant sensitivity
        self.screen_cand: IntArray | None = None
        self._rows_cache: Any = None
        self.last_step: tuple[FloatArray, IntArray] | None = None
        self.n_projected = 0  # steps whose input was projected back onto U (Lemma 2)
        self.ldp_sides: tuple[FloatArray, FloatArray] | None = None  # last active sides
        self.jac_sparse = False  # the last sensitivity was scipy.sparse

    # -- set up at the first step ----------------------------------------------------------------
    def choose_backend(self, jac: Any) -> None:
        """Resolve ``solver`` at the first step (the data's sparsity is known then)."""
        c = self.c
        inp = c.problem.input_set
        out = c.problem.output_set
        sparse = _is_sparse(jac) or inp.is_sparse or (out is not None and out.is_sparse)
        p = c.problem.n_inputs
        self.backend = resolve_solver(c.solver, n_vars=p, sparse=sparse)
        self.sparse = self.backend != "daqp" and (sparse or p > 200)
        self.dense_fast = not self.sparse and not sparse
        if c._metric is None and c._metric_fun is None:
            if self.sparse:
                import scipy.sparse as sp

                c._metric = sp.identity(p, format="csc")
            else:
                c._metric = np.eye(p)
        if not c._input_is_box:
            a = inp.matrix
            if self.sparse:
                import scipy.sparse as sp

                self.in_matrix = sp.csr_matrix(a)
            else:
                self.in_matrix = a.toarray() if _is_sparse(a) else np.asarray(a)
        if c._screen and not c._input_is_box and p <= 200:
            lo, hi = inp.bounding_box()
            if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)):
                self.input_box = (lo, hi)

    def init_scaling(self, out_rows: Any, alpha: float) -> None:
        """Scale every QP row to unit largest entry, once, from the first step's rows.

        DAQP's tolerances are absolute: with outputs in badly scaled units (say W with
        sensitivities of 1e-7) an unscaled row can make a feasible QP look infeasible.
        The scaling is a fixed diagonal change of the rows, so the step is unchanged;
        the multipliers are scaled back before they are reported.
        """
        c = self.c
        n_in_rows = c._n_in_rows
        norms = [_row_norms(self.in_matrix)] if n_in_rows else []
        norms.append(_row_norms(out_rows))
        norm = np.concatenate(norms)
        scale = np.where(norm > 0.0, 1.0 / np.where(norm > 0.0, norm, 1.0), 1.0)
        self.row_scale = scale
        self.in_scale = scale[:n_in_rows]
        self.out_scale = scale[n_in_rows:]
        if n_in_rows:
            self._in_rows_scaled = _scale_rows(self.in_matrix, self.in_scale)
        full = np.concatenate((np.ones(c._n_var_bounds), scale))
        self.mult_scale = c._mult_sign * full[c._mult_gather]
        inp = c.problem.input_set
        self.all_lower = np.concatenate((inp.lower_rows, c._out_lower))
        self.all_upper = np.concatenate((inp.upper_rows, c._out_upper))
        # the scale of every bound and row without the step size (eq. (11) divides by alpha)
        self.unit_scale = np.concatenate((np.ones(c._n_var_bounds), scale))
        self.out_scale_col = self.out_scale[:, None]
        # the compiled hot path (numba, when installed): bounds into buffers, the step's end
        self.kernels = not self.sparse and _kernels.available()
        self.lo_buf, self.hi_buf = np.empty(self.all_lower.size), np.empty(self.all_lower.size)
        self.mult_gather_c = np.ascontiguousarray(c._mult_gather, dtype=np.intp)
        self.all_out_rows = np.arange(c._n_out_rows, dtype=np.intp)
        self._no_out_rows = np.zeros(c._n_out_rows, dtype=bool)
        self.set_step_size(alpha)

    def set_step_size(self, alpha: float) -> None:
        """Scale the QP's bounds for the step size ``alpha`` (eq. (11): ``(d - C y) / alpha``).

        Cheap (one division per bound), and done only when ``alpha`` differs from the
        last step's: the step size may change from step to step.
        """
        if alpha == self.alpha:
            return
        self.alpha = alpha
        self.bound_scale = self.unit_scale / alpha
        n_in = self.c._n_var_bounds + self.c._n_in_rows
        self.in_bound_scale = self.bound_scale[:n_in]
        self.out_bound_scale = self.bound_scale[n_in:]

    # -- the rows --------------------------------------------------------------------------------
    def output_values(self, y: FloatArray) -> FloatArray:
        """``M y``, the output rows at the measured output."""
        m = self.c._out_matrix
        return self.c.damped_row_values(y if m is None else np.asarray(m @ y, dtype=np.float64))

    def output_rows(self, jac: Any, y: FloatArray) -> tuple[Any, FloatArray]:
        """``M J`` (unscaled) and ``M y`` for the output rows."""
        c = self.c
        if self._const_rows is not None:
            rows = self._const_rows
        elif c._out_matrix is None:
            rows = jac
            if self.dense_fast and isinstance(rows, np.ndarray):  # (a callable may turn sparse)
                return rows, c.damped_row_values(y)
        else:
            rows = c._out_matrix @ jac
        if self.sparse and not _is_sparse(rows):
            import scipy.sparse as sp

            rows = sp.csr_matrix(rows)
        elif _is_sparse(rows) and not self.sparse:
            rows = rows.toarray()
        elif _is_sparse(rows):
            rows = rows.tocsr()
        my = self.output_values(y)
        if c.has_constant_sensitivity and self._const_rows is None:
            if isinstance(rows, np.ndarray) and not rows.flags.c_contiguous:
                rows = np.ascontiguousarray(rows)  # the compiled passes read rows row by row
            self._const_rows = rows
        return rows, my

    def screen_rows(self, u: FloatArray, rows: Any, my: FloatArray) -> IntArray | None:
        """Output rows that can become active in this step (None: all of them)."""
        c = self.c
        n = c._n_out_rows
        if not c._screen or n == 0:
            return None
        if self.input_box is None:
            return self._working_set(u, rows, my)
        lo, hi = self.input_box
        if c.has_constant_sensitivity:
            if self.const_abs is None:
                self._init_constant_screen(rows, lo, hi)
            cand = self.screen_cand
            if cand is not None and cand.size == 0:
                return None  # no row can ever be left out (see _init_constant_screen)
        else:
            cand = None
        if self.kernels:  # the same rule in one compiled pass (dense rows)
            some = cand is not None and cand.size < n
            if not rows.flags.c_contiguous:
                rows = np.ascontiguousarray(rows)
            tested = cand if (some and cand is not None) else self.all_out_rows
            keep = _kernels.screen_rows(rows, tested, lo, hi, u, my, c._out_lower, c._out_upper,
                                        self._screen_always if some else self._no_out_rows)
            return None if keep is None or keep.size == n else keep
        du = np.maximum(hi - u, u - lo)  # the largest |change| of each input within U
        if not np.isfinite(du).all():
            return None
        absrows = abs(rows) if cand is None else self.const_abs
        if cand is not None and cand.size < n:
            my_c = my[cand]
            up_c, lo_c = c._out_upper[cand], c._out_lower[cand]
        else:
            cand, my_c, up_c, lo_c = None, my, c._out_upper, c._out_lower
        reach = np.asarray(absrows @ du, dtype=np.float64)  # >= alpha |M_i J w| for every w
        margin = np.minimum(up_c - my_c, my_c - lo_c)
        # exact, with room for round-off: a row is dropped only if it cannot reach its bound
        slack = 1e-9 * (np.abs(my_c) + reach) + 1e-12
        ok = margin <= reach + slack
        if cand is None:
            keep = np.flatnonzero(ok)
        else:  # the rows that can never be left out, and the candidates that reach their bound
            mask = self._screen_always.copy()
            mask[cand[ok]] = True
            keep = np.flatnonzero(mask)
        # every row kept: the full QP as it is (the same QP; no gather, no generation check)
        return None if keep.size == n else keep

    def _init_constant_screen(self, rows: Any, lo: FloatArray, hi: FloatArray) -> None:
        """Which rows screening could ever leave out, for a constant sensitivity (once).

        Whatever u in U, each input can change by ``|du_j| >= (hi_j - lo_j) / 2``, so the
        reach of row i is at least ``r_i = sum_j |(M J)_ij| (hi_j - lo_j) / 2``, while its
        margin ``min(upper_i - M_i y, M_i y - lower_i)`` is at most half its band
        ``(upper_i - lower_i) / 2``, whatever y. A row whose half band is at most ``r_i``
        is therefore kept by the rule at every step: only the other rows (the candidates)
        are tested, with ``|M J|`` kept for those rows only. On dense problems with narrow
        bands no row is a candidate and screening costs nothing.
        """
        c = self.c
        absrows = abs(rows)
        width = hi - lo
        n = c._n_out_rows
        if not np.isfinite(width).all():
            self.screen_cand, self.const_abs = None, absrows
            return
        reach_min = np.asarray(absrows @ (0.5 * width), dtype=np.float64)
        half_band = 0.5 * (c._out_upper - c._out_lower)  # inf for one-sided rows
        # (1 - 1e-10): round-off in either bound never classifies a droppable row as kept
        cand = np.flatnonzero(~(half_band <= reach_min * (1.0 - 1e-10)))
        self.screen_cand = cand
        if cand.size == n:
            self.const_abs = absrows
            return
        self._screen_always = np.ones(n, dtype=bool)
        self._screen_always[cand] = False
        self.const_abs = absrows[cand] if cand.size else np.zeros((0, rows.shape[1]))

    def _working_set(self, u: FloatArray, rows: Any, my: FloatArray) -> IntArray | None:
        """A first working set for constraint generation when U gives no finite box.

        The rows active at the last step, and those within twice the last step's reach
        (``2 |M_i J| |u - u_last|``); :meth:`solve` then adds every row the step violates,
        so the answer is the full QP's whatever this guess is. None (all rows) at the
        first step.
        """
        last = self.last_step
        if last is None:
            return None
        u_prev, active = last
        du = 2.0 * np.abs(u - u_prev) + 1e-12
        reach = np.asarray(abs(rows) @ du, dtype=np.float64)
        margin = np.minimum(self.c._out_upper - my, my - self.c._out_lower)
        return np.union1d(np.flatnonzero(margin <= reach), active)

    def remember_active(self, u: FloatArray, sol: Solution) -> None:
        """Keep the step's active output rows for the next working set (polyhedral U)."""
        c = self.c
        if c._screen and self.input_box is None:
            n_in = c._n_var_bounds + c._n_in_rows
            self.last_step = (u, np.flatnonzero(sol[1][n_in:] != 0.0))

    # -- the QP ----------------------------------------------------------------------------------
    def qp_bounds(self, u: FloatArray, my: FloatArray, keep: IntArray | None
                  ) -> tuple[FloatArray, FloatArray]:
        """The QP's bounds ``(lower - [u or A u; M y]) / alpha``, scaled (eq. (11))."""
        c = self.c
        if keep is None:
            head = u if c._input_is_box else self.in_matrix @ u
            if self.kernels:  # the same arithmetic, into buffers used until the step's end
                lo, hi = self.lo_buf, self.hi_buf
                _kernels.offset_bounds(self.all_lower, self.all_upper, head, my, self.bound_scale,
                                       lo, hi)
                return lo, hi
            cur = np.concatenate((head, my))
            return (self.all_lower - cur) * self.bound_scale, (self.all_upper - cur) * self.bound_scale
        inp = c.problem.input_set
        if self.kernels:
            return _kernels.kept_bounds(inp.lower_rows, inp.upper_rows,
                                        u if c._input_is_box else self.in_matrix @ u,
                                        self.in_bound_scale, c._out_lower, c._out_upper, my,
                                        self.out_bound_scale, keep)
        alpha = self.alpha
        assert alpha is not None
        out_lo, out_hi, s_out = c._out_lower[keep], c._out_upper[keep], self.out_scale[keep]
        my = my[keep]
        lo_out = (out_lo - my) * (s_out / alpha)
        hi_out = (out_hi - my) * (s_out / alpha)
        if c._input_is_box:
            lo_in = (inp.lower_rows - u) / alpha
            hi_in = (inp.upper_rows - u) / alpha
        else:
            au = self.in_matrix @ u
            lo_in = (inp.lower_rows - au) * (self.in_scale / alpha)
            hi_in = (inp.upper_rows - au) * (self.in_scale / alpha)
        return np.concatenate((lo_in, lo_out)), np.concatenate((hi_in, hi_out))

    def qp_rows(self, rows: Any, keep: IntArray | None) -> Any:
        """The QP's rows: U's rows and the kept output rows, scaled."""
        if self.c.has_constant_sensitivity:  # the same scaled rows as long as the kept set stays
            key = None if keep is None else keep.tobytes()
            if self._rows_cache is not None and self._rows_cache[0] == key:
                return self._rows_cache[1]
            r = self._qp_rows_now(rows, keep)
            self._rows_cache = (key, r)
            return r
        return self._qp_rows_now(rows, keep)

    def _qp_rows_now(self, rows: Any, keep: IntArray | None) -> Any:
        if keep is None and not self.sparse:
            out_scaled = rows * self.out_scale_col
        else:
            s_out = self.out_scale
            if keep is not None:
                rows, s_out = rows[keep], s_out[keep]
            out_scaled = _scale_rows(rows, s_out)
        if not self.c._n_in_rows:
            return out_scaled
        if self.sparse:
            import scipy.sparse as sp

            return sp.vstack([self._in_rows_scaled, out_scaled], format="csr")
        return np.vstack((self._in_rows_scaled, out_scaled))

    def solve_step(self, u: FloatArray, y: FloatArray, jac: Any, f: FloatArray, alpha: float
                   ) -> tuple[Any, Solution | None, IntArray | None]:
        """The step QP of eq. (11) at ``(u, y)``: ``(metric, solution or None, kept rows)``.

        The solution is None when the QP is infeasible; the kept rows are None when all
        output rows are in the QP.
        """
        c = self.c
        if self.backend is None:
            self.choose_backend(jac)
        metric = c._metric if c._metric_fun is None else c.metric(u)
        rows, my = self.output_rows(jac, y)
        if self.row_scale is None:
            self.init_scaling(rows, alpha)
        else:
            self.set_step_size(alpha)
        keep = self.screen_rows(u, rows, my)
        self.jac_sparse = _is_sparse(jac)
        sol, keep = self.solve(u, f, metric, rows, my, keep)
        return metric, sol, keep

    def solve(self, u: FloatArray, f: FloatArray, metric: Any, rows: Any, my: FloatArray,
              keep: IntArray | None) -> tuple[Solution | None, IntArray | None]:
        """Solve the step QP on the kept rows, adding rows until none left out is violated.

        Returns ``((w, signed multipliers over all rows), keep)`` or ``(None, keep)``
        when the QP is infeasible.
        """
        c = self.c
        fast = self._ldp_solve(u, f, rows, my)
        if fast is not None:  # (all rows kept: the compiled step, DAQP's, is not bound)
            return fast, np.arange(c._n_out_rows)
        if keep is None and self.qp is not None and self.qp_key is None and not self.sparse:
            # the hot path of small dense problems: the workspace as it is, all rows
            lower, upper = self.qp_bounds(u, my, None)
            const = c.has_constant_sensitivity
            r = self.qp_rows(rows, None) if (c._n_in_rows + c._n_out_rows) else None
            sol = self.qp.solve(metric, f, r, lower, upper, update_H=c._metric_fun is not None,
                                update_R=not const)
            if sol.status == "optimal" and sol.x is not None:
                return (sol.x, sol.multipliers), None
            self.qp = None
            if sol.status == "infeasible":
                return None, None
            raise SolverError(f"the step QP solver {self.backend!r} failed ({c._where(u)})"
                              + self.data_hint(my, f, metric))
        alpha = self.alpha
        assert alpha is not None  # set by solve_step
        n_out = c._n_out_rows
        for _ in range(n_out + 1):
            sol = self._solve_once(f, metric, rows, u, my, keep)
            if sol.status == "infeasible":
                return None, keep
            if sol.status != "optimal" or sol.x is None:
                raise SolverError(f"the step QP solver {self.backend!r} failed "
                                  f"({c._where(u)})" + self.data_hint(my, f, metric))
            w = sol.x
            if keep is None:
                return (w, sol.multipliers), keep
            n_in = c._n_var_bounds + c._n_in_rows
            if self.kernels:  # the same in two compiled passes (dense rows)
                signed = _kernels.scatter_kept(sol.multipliers, n_in, keep, n_out, c._out_sides)[0]
                bad_rows = _kernels.violated_rows(rows, w, alpha, my, c._out_lower,
                                                  c._out_upper, keep)
                if bad_rows.size == 0:
                    return (w, signed), keep
                keep = np.union1d(keep, bad_rows)
                continue
            signed = np.zeros(n_in + n_out)
            signed[:n_in] = sol.multipliers[:n_in]
            signed[n_in + keep] = sol.multipliers[n_in:]
            # every left-out row must hold at the predicted output y + alpha M J w
            pred = my + alpha * np.asarray(rows @ w, dtype=np.float64)
            tol = 1e-9 * (1.0 + np.abs(my))
            bad = (pred > c._out_upper + tol) | (pred < c._out_lower - tol)
            bad[keep] = False
            if not bad.any():
                return (w, signed), keep
            keep = np.union1d(keep, np.flatnonzero(bad))
        raise SolverError("constraint generation did not settle")  # pragma: no cover

    def _ldp_solve(self, u: FloatArray, f: FloatArray, rows: Any, my: FloatArray
                   ) -> Solution | None:
        """The QP over all rows by the warm active-set LDP (module docstring), or None."""
        c = self.c
        p = c.problem.n_inputs
        if (LDP_MIN_INPUTS is False or p < LDP_MIN_INPUTS or not c._input_is_box
                or c._metric_given or c._metric_fun is not None or self.sparse
                or self.jac_sparse or not isinstance(rows, np.ndarray) or c._n_in_rows):
            return None
        from ..._qp.ldp import ldp_active_set

        lower, upper = self.qp_bounds(u, my, None)
        lower, upper = lower.copy(), upper.copy()  # (the compiled passes reuse the buffers)
        r = self.qp_rows(rows, None)
        if self.ldp_sides is None:  # the box's clip of the unconstrained step
            sb = np.where(-f > upper[:p], 1.0, np.where(-f < lower[:p], -1.0, 0.0))
            sr = np.zeros(r.shape[0])
        else:
            sb, sr = (a.copy() for a in self.ldp_sides)
        got = ldp_active_set(f, lower[:p], upper[:p], r, lower[p:], upper[p:], sb, sr,
                             max_iter=LDP_MAX_ITER)
        if got is None:
            self.ldp_sides = None
            return None
        lam = np.concatenate((got[1], got[2]))
        res = verify_solution(c._metric if c._metric is not None else np.eye(p), f, r, lower,
                              upper, got[0], lam, p)
        if not (res[0] <= PRIMAL_TOL and res[1] <= DUAL_TOL and res[2] <= DUAL_TOL):
            self.ldp_sides = None
            return None
        self.ldp_sides = (np.sign(got[1]), np.sign(got[2]))
        return got[0], lam

    def _solve_once(self, f: FloatArray, metric: Any, rows: Any, u: FloatArray, my: FloatArray,
                    keep: IntArray | None) -> Any:
        c = self.c
        key = None if keep is None else keep.tobytes()
        n_rows = c._n_in_rows + (c._n_out_rows if keep is None else keep.size)
        fresh = self.qp is None or key != self.qp_key
        if fresh:
            assert self.backend is not None
            self.qp = StepQP(c.problem.n_inputs, n_rows, has_var_bounds=c._input_is_box,
                             solver=self.backend, sparse=self.sparse,
                             constant_hessian=c._metric_fun is None)
            self.qp_key = key
        assert self.qp is not None
        lower, upper = self.qp_bounds(u, my, keep)
        r = self.qp_rows(rows, keep) if n_rows else None
        sol = self.qp.solve(
            metric, f, r, lower, upper,
            update_H=fresh or c._metric_fun is not None,
            update_R=fresh or not c.has_constant_sensitivity,
        )
        if sol.status != "optimal":
            self.qp = None
        return sol

    def data_hint(self, my: FloatArray, f: FloatArray, metric: Any = None) -> str:
        """What makes a failed QP's data extreme, if anything (named, for the error message).

        Beyond about 1e12 the QP's bounds ``(d - C y) / alpha`` or its linear term leave the
        solvers' absolute tolerances (1e-10) no digits: the measurement, the gradient, the
        step size (a tiny alpha blows the bounds up) or the metric G (a scale far from 1
        against the gradient) is the cause, not the problem's sets.
        """
        parts, check = [], []
        name = "y" if self.c._out_matrix is None else "C y (the output rows at y)"
        for label, v in ((name, my), ("the cost gradient", f)):
            if v.size:
                i = int(np.argmax(np.abs(v)))
                if abs(v[i]) > 1e12:
                    parts.append(f"{label}[{i}] = {v[i]:.3g}")
                    check.append("the measurement and the cost's gradient")
        alpha = self.alpha
        if alpha is not None and not 1e-12 <= alpha <= 1e12:
            parts.append(f"step_size = {alpha:.3g} (the QP's bounds are (d - C y) / step_size)")
            check.append("step_size")
        if metric is not None:
            diag = np.abs(metric.diagonal() if hasattr(metric, "diagonal") else np.diag(metric))
            big = float(np.max(diag)) if diag.size else 1.0
            small = float(np.min(diag)) if diag.size else 1.0
            if not (1e-12 <= small and big <= 1e12):
                parts.append(f"the metric G has diagonal entries from {small:.3g} to {big:.3g}")
                check.append("metric")
        if not parts:
            return ""
        return ("; the QP's data are beyond the solver's precision (above 1e12): "
                + ", ".join(parts) + " -- check " + " and ".join(dict.fromkeys(check)))


def _row_norms(m: Any) -> FloatArray:
    """Largest |entry| of each row (dense or sparse)."""
    if _is_sparse(m):
        return np.asarray(abs(m).max(axis=1).toarray(), dtype=np.float64).ravel()
    return np.max(np.abs(m), axis=1, initial=0.0)


def _scale_rows(m: Any, scale: FloatArray) -> Any:
    if _is_sparse(m):
        import scipy.sparse as sp

        return sp.csr_matrix(sp.diags(scale) @ m)
    return m * scale[:, None]
