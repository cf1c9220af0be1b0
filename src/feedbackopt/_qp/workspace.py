"""The step QP's persistent workspace (:class:`StepQP`): DAQP's, updated in place each step.

DAQP (``daqp.Model``, or its C workspace driven directly, :mod:`.daqp_c`) keeps the QP of
fixed sizes between steps, box rows as simple bounds; a QP with a constant H is solved in
DAQP's least-distance form, and a whole step with a box U can be one compiled call
(:meth:`StepQP.lean_box_step`). The other backends go through ``qpsolvers``
(:mod:`.qpsolvers_backend`). Every answer is verified (:mod:`.verify`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import _kernels
from . import daqp_c as _daqp_c
from .qpsolvers_backend import _solve_qpsolvers
from .registry import _DAQP_SETTINGS, _import_daqp, check_solver_name, resolve_solver
from .solution import DUAL_TOL, PRIMAL_TOL, FloatArray, Matrix, QPSolution, _is_sparse
from .verify import _Buffers, _check, _kkt_residuals, _raise_unverified, _verify_small

__all__ = ["StepQP"]

_LEAN_NONFINITE = ("u", "y", "grad_u", "grad_y", "f")  # the codes -101 .. -105 of lean_ldp_kernel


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
            sol = self._solve_least_distance(H, f, R, lower, upper, nb, update_H, update_R)
        else:
            sol = self._solve_daqp(H, f, R, lower, upper, nb, update_H, update_R)
        if sol.status == "failed":  # cycling or out of iterations: once more, DAQP's tolerance
            from .once import solve_dense_warm

            again = solve_dense_warm(H, f, R if (R is not None and self.n_rows) else
                                     np.zeros((0, self.n_vars)), lower, upper, nb)
            if again.x is not None:
                return again
        return sol

    def _solve_daqp(self, H: FloatArray, f: FloatArray, R: FloatArray | None,  # noqa: N803
                    lower: FloatArray, upper: FloatArray, nb: int, update_H: bool,  # noqa: N803
                    update_R: bool) -> QPSolution:  # noqa: N803
        """DAQP's persistent model on the QP as given (see :meth:`solve`)."""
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
