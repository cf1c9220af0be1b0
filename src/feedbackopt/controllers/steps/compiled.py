"""The compiled step: eq. (11) and eq. (6) for a QP that keeps its form, without re-deciding.

Once a step of the reference path (:mod:`.dense`) has solved the QP over all rows, with a
box U, a dense sensitivity, a constant metric, DAQP's workspace and the compiled kernels
(:mod:`feedbackopt._kernels`, numba), every later step is the same QP with new bounds, a
new linear term and (for a sensitivity that depends on u) new rows. :class:`CompiledStep`
takes it in two ways:

* the hot step: the bounds and the step's end compiled, DAQP's workspace re-solved
  (:meth:`feedbackopt._qp.StepQP.resolve`);
* the lean step, where DAQP's C workspace is usable and Y is a box: the whole step (the
  checks of u, y and the gradients, eq. (7)'s linear term, the bounds, DAQP, the
  verification, eq. (6)) in one compiled call (:meth:`feedbackopt._qp.StepQP.lean_box_step`).

Both give the reference path's steps (``tests/test_kernels.py`` compares them) and its
errors for the same bad inputs; whatever they cannot take (a sparse or operator
sensitivity at some u, an infeasible or failed QP) goes back to the reference path, which
binds the compiled step again when the form is back.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ... import _kernels
from ...errors import ModelError, NonFiniteError, SolverError
from ..base import StepInfo, _call_model, _is_sparse, make_step_info
from .dense import DenseStep

if TYPE_CHECKING:
    from ..projected_gradient import ProjectedGradient

FloatArray = NDArray[np.float64]

__all__ = ["CompiledStep", "box_step_end", "compiled_step_applies"]


def compiled_step_applies(ctrl: ProjectedGradient, dense: DenseStep) -> bool:
    """Whether every later step can take the compiled step (decided once, after a step).

    It does when the QP keeps its form: a box U, a dense sensitivity (constant, or a
    callable whose rows then change), a constant metric, DAQP's workspace over all rows
    (least-distance or small), the compiled kernels, and no row that screening could
    ever leave out.

    Parameters
    ----------
    ctrl : ProjectedGradient
        The controller.
    dense : DenseStep
        Its reference path, after a step that solved the QP over all rows.

    Returns
    -------
    bool
    """
    qp = dense.qp
    const = ctrl.has_constant_sensitivity
    never_screened = (not ctrl._screen or ctrl._n_out_rows == 0
                      or (const and dense.screen_cand is not None and dense.screen_cand.size == 0))
    return bool(dense.kernels and ctrl._input_is_box and ctrl._metric_fun is None
                and never_screened and not dense.sparse
                and qp is not None and dense.qp_key is None and qp.can_resolve()
                and (ctrl._out_matrix is None or not _is_sparse(ctrl._out_matrix)))


def box_step_end(ctrl: ProjectedGradient, dense: DenseStep, u: FloatArray, w: FloatArray,
                 signed: FloatArray, n_kept: int, alpha: float) -> StepInfo:
    """Eq. (6) with a box U and its record, compiled: the clip (Lemma 2), the residual
    and the multiplier maps from the QP's signed multipliers.

    Parameters
    ----------
    ctrl : ProjectedGradient
        The controller.
    dense : DenseStep
        Its reference path (the multiplier maps).
    u, w : ndarray (p,)
        The input and the QP's direction.
    signed : ndarray
        The QP's signed multipliers over all its bounds and rows.
    n_kept : int
        Output inequalities in the QP (for the record).
    alpha : float
        The step size of this step.

    Returns
    -------
    StepInfo
    """
    lo_u, hi_u = ctrl._input_box_bounds
    u_next, mult, act, residual = _kernels.finish_box_step(
        u, w, alpha, lo_u, hi_u, signed, dense.mult_gather_c, dense.mult_scale)
    return box_step_info(ctrl, u, u_next, w, mult, act, residual, n_kept)


def box_step_info(ctrl: ProjectedGradient, u: FloatArray, u_next: FloatArray, w: FloatArray,
                  mult: FloatArray, act: NDArray[np.bool_], residual: float, n_kept: int
                  ) -> StepInfo:
    """The record of a compiled box step (finite, or SolverError): the input multipliers
    first, then the output ones."""
    if not math.isfinite(residual):
        raise SolverError(f"the step is not finite ({ctrl._where(u)})")
    q = ctrl._q
    return make_step_info(u_next=u_next, direction=w, residual=residual,
                          input_multipliers=mult[:q], output_multipliers=mult[q:],
                          active_input=act[:q], active_output=act[q:], relaxed=False,
                          slack=ctrl._zero_slack, n_kept_rows=n_kept)


class CompiledStep:
    """The hot or the lean step of one controller (see the module docstring).

    Parameters
    ----------
    ctrl : ProjectedGradient
        The controller.
    dense : DenseStep
        Its reference path, whose workspace, scaling and fallbacks this step uses.
    """

    def __init__(self, ctrl: ProjectedGradient, dense: DenseStep) -> None:
        self.c = ctrl
        self.dense = dense
        self.lean = False
        self._lean_jac: FloatArray | None = None

    def bind_lean(self) -> bool:
        """Give the QP what the lean step needs (eq. (11)'s bounds, U, the multiplier maps).

        The lean step is the hot step (a constant metric) with a box Y (no output
        matrix), in one compiled call with DAQP's C workspace. False where it cannot be
        taken (the hot step is then used).
        """
        c, dense = self.c, self.dense
        qp = dense.qp
        assert qp is not None and dense.alpha is not None
        if c._out_matrix is not None:
            return False
        jac: Any = c._constant_jacobian
        if jac is not None and _is_sparse(jac):
            jac = jac.toarray()
        self._lean_jac = None if jac is None else np.ascontiguousarray(jac, dtype=np.float64)
        lo_u, hi_u = c._input_box_bounds
        return qp.bind_box_step(lower=dense.all_lower, upper=dense.all_upper,
                                unit_scale=dense.unit_scale, step_size=dense.alpha,
                                box_lower=lo_u, box_upper=hi_u,
                                gather=dense.mult_gather_c, mult_scale=dense.mult_scale)

    def step(self, u: ArrayLike, y: ArrayLike, alpha: float, *, jac: Any = None) -> StepInfo:
        """One step of eq. (6) with step size ``alpha``: lean or hot, or the reference path's.

        ``jac``: the sensitivity at ``u`` when the caller has it already (the safeguard
        evaluates it for its prediction), so that a u-dependent one is not called twice.
        """
        if self.lean:
            return self._lean_step(u, y, alpha, jac)
        u, y = self.c._step_inputs(u, y)
        self.c._step_index += 1
        return self._hot_step(u, y, alpha, jac)

    def _hot_step(self, u: FloatArray, y: FloatArray, alpha: float,
                  given: Any = None) -> StepInfo:
        """The step when the QP keeps its form (see :func:`compiled_step_applies`).

        The same QP, solver, verification and step end as the reference path, without
        re-deciding what it decided at the first steps: the row scaling, the workspace and
        the metric are those of the last step; only the bounds, the linear term and (for a
        sensitivity that depends on u) the rows are new.
        """
        c, dense = self.c, self.dense
        jac = c._constant_jacobian
        new_rows = None
        if jac is None:
            jac, new_rows = self._rows_at(u, given)
            if new_rows is None:
                return c._project(u, y, jac, c.cost_gradient(u, y, jac), alpha)
        f = c.cost_gradient(u, y, jac)
        my = dense.output_values(y)
        qp = dense.qp
        assert qp is not None
        dense.set_step_size(alpha)
        lo, hi = dense.lo_buf, dense.hi_buf
        _kernels.offset_bounds(dense.all_lower, dense.all_upper, u, my, dense.bound_scale, lo, hi)
        sol = qp.resolve(f, lo, hi, rows=new_rows)
        if sol.status != "optimal" or sol.x is None:
            return self._failed(u, y, f, jac, sol.status, alpha)
        return box_step_end(c, dense, u, sol.x, sol.multipliers, c._n_ineq_out, alpha)

    def _lean_step(self, u_in: ArrayLike, y_in: ArrayLike, alpha: float,
                   given: Any = None) -> StepInfo:
        """The hot step in one compiled call (StepQP.lean_box_step): the same QP, DAQP,
        verification and step end, and the same errors for the same bad inputs."""
        c = self.c
        u = np.asarray(u_in, dtype=np.float64)
        y = np.asarray(y_in, dtype=np.float64)
        jac = self._lean_jac
        if jac is None or u.shape != c._grad_u_shape or y.shape != c._grad_y_shape:
            u, y = c._step_inputs(u, y)  # a ShapeError; with a sensitivity callable, the
            # finiteness of u and y is checked before it is called
        c._step_index += 1
        new_rows = None
        if jac is None:
            jac, new_rows = self._rows_at(u, given)
            if new_rows is None:
                return c._project(u, y, jac, c.cost_gradient(u, y, jac), alpha)
            jac = np.ascontiguousarray(jac, dtype=np.float64)
        cost = c.problem.cost
        try:
            gu = _call_model(cost.grad_u, u, y, "cost.grad_u", c._grad_u_shape, c._where)
            gy = _call_model(cost.grad_y, u, y, "cost.grad_y", c._grad_y_shape, c._where)
        except ModelError:
            c._step_inputs(u, y)  # a u or y that is not finite is named first
            raise
        qp = self.dense.qp
        assert qp is not None
        status, w, u_next, mult, act, residual = qp.lean_box_step(u, y, gu, gy, jac, alpha,
                                                                  rows=new_rows)
        if status == "nonfinite":
            self._nonfinite(u, y, w)
        if status != "optimal":
            return self._failed(u, y, c.cost_gradient(u, y, jac), jac, status, alpha)
        return box_step_info(c, u, u_next, w, mult, act, residual, c._n_ineq_out)

    def _nonfinite(self, u: FloatArray, y: FloatArray, name: str) -> None:
        """Raise the error of the reference path for what the lean step found not finite."""
        c = self.c
        if name in ("u", "y"):
            c._step_inputs(u, y)  # NonFiniteError naming u or y
            raise NonFiniteError(f"{name} must be finite")  # pragma: no cover - raised above
        if name != "f":
            raise ModelError(f"cost.{name}(u, y) returned non-finite entries ({c._where(u)})",
                             culprit=f"cost.{name}")
        raise ModelError("the total gradient grad_u + J^T grad_y overflowed "
                         f"({c._where(u)})", culprit="cost.grad_y")

    def _rows_at(self, u: FloatArray, given: Any = None) -> tuple[Any, FloatArray | None]:
        """A sensitivity that depends on u, at u (``given`` if the caller has it), and the QP's
        output rows from it (the same scaling). The rows are None when it is no longer a dense
        array (sparse, an operator): the step then leaves the compiled step, which is decided
        again after a reference step."""
        c = self.c
        jac = c.sensitivity(u) if given is None else given
        if not isinstance(jac, np.ndarray):
            c._leave_compiled_step()
            return jac, None
        rows = jac if c._out_matrix is None else c._out_matrix @ jac
        return jac, np.ascontiguousarray(rows * self.dense.out_scale_col)

    def _failed(self, u: FloatArray, y: FloatArray, f: FloatArray, jac: Any, status: str,
                alpha: float) -> StepInfo:
        """The QP did not solve: as the reference path, rebuild, then relax or raise."""
        c, dense = self.c, self.dense
        dense.qp = None
        c._leave_compiled_step()
        if status == "infeasible":
            return c._conclude(u, y, c._metric, f, jac, None, None, alpha)
        raise SolverError(f"the step QP solver {dense.backend!r} failed ({c._where(u)})"
                          + dense.data_hint(dense.output_values(y), f, c._metric))
