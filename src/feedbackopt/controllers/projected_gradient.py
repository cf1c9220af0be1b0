"""The paper's controller: eqs. (6)-(7), with the step QP in the form of eq. (11)."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _kernels
from .._qp import PRIMAL_TOL, StepQP, project_onto, resolve_solver, solve_qp_once
from .._validation import as_matrix, check_positive, check_spd
from ..errors import (
    InfeasibleStepError,
    InvalidArgumentError,
    ModelError,
    NonFiniteError,
    SolverError,
)
from ..problem import Problem
from ..sensitivity import is_sensitivity_operator
from ._working_set import WorkingSetQP
from .base import (
    Controller,
    OnInfeasible,
    SensitivityLike,
    StepInfo,
    _call_model,
    _is_sparse,
    make_step_info,
    take_deprecated_positional,
)
from .registry import register_controller

FloatArray = NDArray[np.float64]
MetricLike = Callable[[FloatArray], ArrayLike] | ArrayLike | None
Screening = bool | Literal["auto"]

logger = logging.getLogger(__name__)

__all__ = ["ProjectedGradient", "SCREEN_MIN_ENTRIES", "SCREEN_MIN_ROWS"]

#: screening="auto" screens output rows when there are at least this many ...
SCREEN_MIN_ROWS = 32
#: ... and at least this many entries in the output rows (rows x inputs): below, the QP over
#: all rows costs less than the screening (benchmarks/bench_scale.py, feeder-like problems
#: on DAQP: screened 40 against 36 us at p = 100, 2e4 entries; 61 against 71 us at p = 150)
SCREEN_MIN_ENTRIES = 40_000
_DEFAULTS: dict[str, Any] = {"sensitivity": None, "metric": None, "solver": "auto"}


@register_controller("projected-gradient")
class ProjectedGradient(Controller):
    """Projected gradient feedback controller of Häberle et al., eqs. (6)-(7).

    Each step solves the convex QP of eq. (11) (eq. (7) multiplied out)

    .. math::

        \\hat\\sigma_\\alpha(u, y) = \\arg\\min_w \\tfrac12 w^T G(u) w + w^T H(u)^T\\nabla\\Phi(u, y)^T
        \\quad\\text{s.t.}\\quad A(u + \\alpha w) \\le b,\\quad C(y + \\alpha \\nabla h(u) w) \\le d

    (equivalent to the G-norm projection of eq. (7)) and applies
    ``u+ = u + alpha * w`` (eq. (6)), with ``y`` the *measured* output. Every QP answer
    is verified (:mod:`feedbackopt._qp`); the applied input stays in U exactly (Lemma 2).

    Parameters
    ----------
    problem : Problem
        The problem, eq. (4).
    step_size : float
        alpha > 0, the only tuning parameter.
    sensitivity : callable, array_like, scipy.sparse matrix or None
        Keyword-only. The controller's model of dh/du: a callable ``u -> (n, p)`` (dense
        or sparse), a constant ``(n, p)`` matrix, or None to use the plant's own jacobian.
    metric : callable, array_like or None
        Keyword-only. G(u): None for the identity, a constant SPD ``(p, p)`` matrix, or
        a callable ``u -> (p, p)`` SPD matrix (checked at every step).
    solver : str
        Keyword-only. ``"auto"`` (default: warm-started dense DAQP for small and medium
        problems, PIQP through qpsolvers for large or sparse ones; see docs/scale.md),
        ``"daqp"``, or any solver name known to ``qpsolvers``.
    on_infeasible : {"raise", "relax"}
        What to do when the step QP is infeasible (Assumption 2 fails): raise
        :class:`~feedbackopt.errors.InfeasibleStepError` naming the conflicting output
        rows, or solve it with penalized slacks on the output rows and go on
        (recorded in :attr:`StepInfo.relaxed` and the result).
    relaxation_weight : float
        Weight of the exact (L1) slack penalty in the relaxed QP.
    screening : bool or "auto"
        Leave output rows that cannot become active in this step out of the QP (exact:
        the step is unchanged; :attr:`StepInfo.n_kept_rows` counts the kept rows).
        ``"auto"`` screens when there are at least :data:`SCREEN_MIN_ROWS` output rows and
        :data:`SCREEN_MIN_ENTRIES` entries in them (rows times inputs).

    Notes
    -----
    Screening. A row ``lower_i <= M_i y <= upper_i`` changes by ``alpha M_i J w`` in a
    step, and ``|alpha M_i J w| <= sum_j |(M_i J)_j| * |du_j|`` where ``|du_j|`` is the
    largest change of input j that keeps u in U (from U's box, or its bounding box). A
    row whose margins both exceed this bound is inactive at the solution of the full QP
    and can be dropped. When no finite bound exists (a polyhedral U with many inputs),
    the rows are found by constraint generation: solve with a working set, check all
    rows with one product ``M J w``, add the violated ones, solve again, until none is.
    Both rules give the step of the full QP.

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
        *args: Any,
        sensitivity: SensitivityLike = None,
        metric: MetricLike = None,
        solver: str = "auto",
        on_infeasible: OnInfeasible = "raise",
        relaxation_weight: float = 1e6,
        screening: Screening = "auto",
    ) -> None:
        opts = take_deprecated_positional(
            "ProjectedGradient", args, ("sensitivity", "metric", "solver"),
            {"sensitivity": sensitivity, "metric": metric, "solver": solver}, _DEFAULTS)
        super().__init__(problem, step_size, sensitivity=opts["sensitivity"], solver=opts["solver"])
        metric = opts["metric"]
        p = problem.n_inputs
        if on_infeasible not in ("raise", "relax"):
            raise InvalidArgumentError(
                f"on_infeasible must be 'raise' or 'relax', got {on_infeasible!r}"
            )
        if screening not in (True, False, "auto"):
            raise InvalidArgumentError(f"screening must be True, False or 'auto', got {screening!r}")
        self.on_infeasible = on_infeasible
        self.relaxation_weight = check_positive(relaxation_weight, "relaxation_weight")
        self._metric_fun: Callable[[FloatArray], ArrayLike] | None = None
        self._metric_given = metric is not None
        if metric is None:
            self._metric: Any = None  # the identity, built for the chosen backend
        elif callable(metric):
            self._metric_fun = metric
            self._metric = None
        else:
            self._metric = check_spd(as_matrix(metric, "metric", shape=(p, p)), "metric")
        inp = problem.input_set
        self._input_is_box = inp.is_box
        self._n_in_rows = 0 if self._input_is_box else inp.n_rows
        self._n_out_rows = self._out_lower.size
        # rows of C y <= d (as_inequalities) that each two-sided output row stands for
        self._out_sides = np.isfinite(self._out_lower).astype(np.intp) + np.isfinite(self._out_upper)
        self._n_ineq_out = int(self._out_sides.sum())
        self._n_var_bounds = p if self._input_is_box else 0
        self._in_matrix: Any = None  # U's rows as the backend takes them (see _choose_backend)
        if screening == "auto":
            self._screen = (self._n_out_rows >= SCREEN_MIN_ROWS
                            and self._n_out_rows * p >= SCREEN_MIN_ENTRIES)
        else:
            self._screen = bool(screening)
        # signed QP multipliers (bounds or input rows, then output rows) -> [nu; mu]
        rows_in, signs_in = inp.signed_row_map()
        gathers, signs = [rows_in], [signs_in]
        n_in_signed = p if self._input_is_box else self._n_in_rows
        if problem.output_set is not None:
            rows_out, signs_out = problem.output_set.signed_row_map()
            gathers.append(n_in_signed + rows_out)
            signs.append(signs_out)
        self._mult_gather = np.concatenate(gathers)
        self._mult_sign = np.concatenate(signs)
        self._q = problem.n_input_constraints
        self._zero_slack = np.zeros(problem.n_output_constraints)
        self._zero_slack.flags.writeable = False
        self._input_box: tuple[FloatArray, FloatArray] | None = None
        if self._input_is_box:
            self._input_box = (inp.lower_rows, inp.upper_rows)
            self._input_box_bounds = self._input_box
        self._reset_state()

    # -- state -----------------------------------------------------------------------------------
    def _reset_state(self) -> None:
        self._qp: StepQP | None = None
        self._qp_key: Any = None
        self._backend: str | None = None
        self._row_scale: FloatArray | None = None  # fixed at the first step, see _init_scaling
        self._const_rows: Any = None  # C J (unscaled) when the sensitivity is constant
        self._const_abs: Any = None  # |M J| (of the candidate rows) for a constant sensitivity
        self._screen_cand: NDArray[np.intp] | None = None
        self._rows_cache: Any = None
        self._last_step: tuple[FloatArray, NDArray[np.intp]] | None = None
        self._n_projected = 0
        self._ws: WorkingSetQP | None = None  # the working-set QP of operator sensitivities
        self._eye: FloatArray | None = None
        self._hot = False  # whether step() takes _hot_step
        self._hot_checked = False
        self._lean = False  # whether _hot_step is one compiled call (StepQP.lean_box_step)

    def reset(self) -> None:
        """Forget the warm start and the row scaling."""
        super().reset()
        self._reset_state()

    def _choose_backend(self, jac: Any) -> None:
        """Resolve ``solver`` at the first step (the data's sparsity is known then)."""
        inp = self.problem.input_set
        out = self.problem.output_set
        sparse = _is_sparse(jac) or inp.is_sparse or (out is not None and out.is_sparse)
        self._backend = resolve_solver(self.solver, n_vars=self.problem.n_inputs, sparse=sparse)
        self._sparse = self._backend != "daqp" and (sparse or self.problem.n_inputs > 200)
        self._dense_fast = not self._sparse and not sparse
        p = self.problem.n_inputs
        if self._metric is None and self._metric_fun is None:
            if self._sparse:
                import scipy.sparse as sp

                self._metric = sp.identity(p, format="csc")
            else:
                self._metric = np.eye(p)
        if not self._input_is_box:
            a = inp.matrix
            if self._sparse:
                import scipy.sparse as sp

                self._in_matrix = sp.csr_matrix(a)
            else:
                self._in_matrix = a.toarray() if _is_sparse(a) else np.asarray(a)
        if self._screen and not self._input_is_box and self.problem.n_inputs <= 200:
            lo, hi = inp.bounding_box()
            if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)):
                self._input_box = (lo, hi)

    def _init_scaling(self, out_rows: Any) -> None:
        """Scale every QP row to unit largest entry, once, from the first step's rows.

        DAQP's tolerances are absolute: with outputs in badly scaled units (say W with
        sensitivities of 1e-7) an unscaled row can make a feasible QP look infeasible.
        The scaling is a fixed diagonal change of the rows, so the step is unchanged;
        the multipliers are scaled back before they are reported.
        """
        norms = [_row_norms(self._in_matrix)] if self._n_in_rows else []
        norms.append(_row_norms(out_rows))
        norm = np.concatenate(norms)
        scale = np.where(norm > 0.0, 1.0 / np.where(norm > 0.0, norm, 1.0), 1.0)
        self._row_scale = scale
        self._in_scale = scale[: self._n_in_rows]
        self._out_scale = scale[self._n_in_rows:]
        if self._n_in_rows:
            self._in_rows_scaled = _scale_rows(self._in_matrix, self._in_scale)
        full = np.concatenate((np.ones(self._n_var_bounds), scale))
        self._mult_scale = self._mult_sign * full[self._mult_gather]
        # unscreened QP bounds in one go: (all_lower - current) * bound_scale
        inp = self.problem.input_set
        self._all_lower = np.concatenate((inp.lower_rows, self._out_lower))
        self._all_upper = np.concatenate((inp.upper_rows, self._out_upper))
        self._bound_scale = np.concatenate((np.ones(self._n_var_bounds), scale)) / self.step_size
        self._out_scale_col = self._out_scale[:, None]
        # the compiled hot path (numba, when installed): bounds into buffers, the step's end
        self._kernels = not self._sparse and _kernels.available()
        self._lo_buf, self._hi_buf = np.empty(self._all_lower.size), np.empty(self._all_lower.size)
        self._mult_gather_c = np.ascontiguousarray(self._mult_gather, dtype=np.intp)
        n_in = self._n_var_bounds + self._n_in_rows
        self._in_bound_scale = self._bound_scale[:n_in]
        self._out_bound_scale = self._bound_scale[n_in:]
        self._all_out_rows = np.arange(self._n_out_rows, dtype=np.intp)
        self._no_out_rows = np.zeros(self._n_out_rows, dtype=bool)

    def metric(self, u: FloatArray) -> Any:
        """The metric G(u) of eq. (7), checked (shape (p, p), finite, symmetric, SPD).

        Raises
        ------
        ModelError
            With ``culprit="metric"`` if a callable metric raises or returns anything else.
        """
        if self._metric_fun is None:
            if self._metric is None:
                return np.eye(self.problem.n_inputs)
            return self._metric
        p = self.problem.n_inputs
        try:
            g = np.asarray(self._metric_fun(u), dtype=np.float64)
        except Exception as exc:  # noqa: BLE001 - every failure of the model is the model's
            raise ModelError(f"metric(u) raised {type(exc).__name__}: {exc} ({self._where(u)})",
                             culprit="metric") from exc
        if g.shape != (p, p):
            raise ModelError(f"metric(u) must return shape ({p}, {p}), got {g.shape} "
                             f"({self._where(u)})", culprit="metric")
        if not np.isfinite(g).all():
            raise ModelError(f"metric(u) returned non-finite entries ({self._where(u)})",
                             culprit="metric")
        try:
            return check_spd(g, "metric(u)")
        except InvalidArgumentError as exc:
            raise ModelError(f"{exc} ({self._where(u)})", culprit="metric") from exc

    # -- the step --------------------------------------------------------------------------------
    def _output_rows(self, jac: Any, y: FloatArray) -> tuple[Any, FloatArray]:
        """``M J`` (unscaled) and ``M y`` for the output rows."""
        if self._const_rows is not None:
            rows = self._const_rows
        elif self._out_matrix is None:
            rows = jac
            if self._dense_fast and isinstance(rows, np.ndarray):  # (a callable may turn sparse)
                return rows, y
        else:
            rows = self._out_matrix @ jac
        if self._sparse and not _is_sparse(rows):
            import scipy.sparse as sp

            rows = sp.csr_matrix(rows)
        elif _is_sparse(rows) and not self._sparse:
            rows = rows.toarray()
        elif _is_sparse(rows):
            rows = rows.tocsr()
        my = y if self._out_matrix is None else np.asarray(self._out_matrix @ y, dtype=np.float64)
        if self.has_constant_sensitivity and self._const_rows is None:
            if isinstance(rows, np.ndarray) and not rows.flags.c_contiguous:
                rows = np.ascontiguousarray(rows)  # the compiled passes read rows row by row
            self._const_rows = rows
        return rows, my

    def _screen_rows(self, u: FloatArray, rows: Any, my: FloatArray) -> NDArray[np.intp] | None:
        """Output rows that can become active in this step (None: all of them)."""
        if not self._screen or self._n_out_rows == 0:
            return None
        if self._input_box is None:
            return self._working_set(u, rows, my)
        lo, hi = self._input_box
        if self.has_constant_sensitivity:
            if self._const_abs is None:
                self._init_constant_screen(rows, lo, hi)
            cand = self._screen_cand
            if cand is not None and cand.size == 0:
                return None  # no row can ever be left out (see _init_constant_screen)
        else:
            cand = None
        if self._kernels:  # the same rule in one compiled pass (dense rows)
            n = self._n_out_rows
            some = cand is not None and cand.size < n
            if not rows.flags.c_contiguous:
                rows = np.ascontiguousarray(rows)
            tested = cand if (some and cand is not None) else self._all_out_rows
            keep = _kernels.screen_rows(rows, tested, lo, hi, u, my,
                                        self._out_lower, self._out_upper,
                                        self._screen_always if some else self._no_out_rows)
            return None if keep is None or keep.size == n else keep
        du = np.maximum(hi - u, u - lo)  # the largest |change| of each input within U
        if not np.isfinite(du).all():
            return None
        absrows = abs(rows) if cand is None else self._const_abs
        if cand is not None and cand.size < self._n_out_rows:
            my_c = my[cand]
            up_c, lo_c = self._out_upper[cand], self._out_lower[cand]
        else:
            cand, my_c, up_c, lo_c = None, my, self._out_upper, self._out_lower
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
        return None if keep.size == self._n_out_rows else keep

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
        absrows = abs(rows)
        width = hi - lo
        n = self._n_out_rows
        if not np.isfinite(width).all():
            self._screen_cand, self._const_abs = None, absrows
            return
        reach_min = np.asarray(absrows @ (0.5 * width), dtype=np.float64)
        half_band = 0.5 * (self._out_upper - self._out_lower)  # inf for one-sided rows
        # (1 - 1e-10): round-off in either bound never classifies a droppable row as kept
        cand = np.flatnonzero(~(half_band <= reach_min * (1.0 - 1e-10)))
        self._screen_cand = cand
        if cand.size == n:
            self._const_abs = absrows
            return
        self._screen_always = np.ones(n, dtype=bool)
        self._screen_always[cand] = False
        self._const_abs = absrows[cand] if cand.size else np.zeros((0, rows.shape[1]))

    def _working_set(self, u: FloatArray, rows: Any, my: FloatArray) -> NDArray[np.intp] | None:
        """A first working set for constraint generation when U gives no finite box.

        The rows active at the last step, and those within twice the last step's reach
        (``2 |M_i J| |u - u_last|``); :meth:`_solve` then adds every row the step violates,
        so the answer is the full QP's whatever this guess is. None (all rows) at the
        first step.
        """
        last = self._last_step
        if last is None:
            return None
        u_prev, active = last
        du = 2.0 * np.abs(u - u_prev) + 1e-12
        reach = np.asarray(abs(rows) @ du, dtype=np.float64)
        margin = np.minimum(self._out_upper - my, my - self._out_lower)
        return np.union1d(np.flatnonzero(margin <= reach), active)

    def step(self, u: ArrayLike, y: ArrayLike) -> StepInfo:
        """One step of eq. (6): ``u+ = u + alpha * sigma_hat_alpha(u, y)``.

        Raises
        ------
        InfeasibleStepError
            If the step QP is infeasible and ``on_infeasible="raise"``.
        ModelError
            If the sensitivity, a cost gradient or the metric fails its check.
        SolverError
            If the QP solver fails or its answer does not verify.
        """
        if self._lean:
            return self._lean_step(u, y)
        # every step: the compiled passes index by the problem's sizes, so a mis-sized u or
        # y must stop here (a ShapeError naming it), not reach them
        u, y = self._step_inputs(u, y)
        self._step_index += 1
        if self._hot:
            return self._hot_step(u, y)
        jac = self.sensitivity(u)
        f = self.cost_gradient(u, y, jac)
        return self._general_step(u, y, jac, f)

    def _general_step(self, u: FloatArray, y: FloatArray, jac: Any, f: FloatArray) -> StepInfo:
        """The step given the checked sensitivity and cost gradient at (u, y)."""
        if is_sensitivity_operator(jac):
            return self._working_set_step(u, y, jac, f)
        if self._backend is None:
            self._choose_backend(jac)
        metric = self._metric if self._metric_fun is None else self.metric(u)
        rows, my = self._output_rows(jac, y)
        if self._row_scale is None:
            self._init_scaling(rows)
        keep = self._screen_rows(u, rows, my)
        sol, keep = self._solve(u, f, metric, rows, my, keep)
        if sol is not None and keep is None and not self._hot_checked:
            self._hot_checked = True
            self._hot = self._hot_path_applies()
            self._lean = self._hot and self._bind_lean_step()
        return self._conclude(u, y, metric, f, jac, sol, keep)

    def _hot_path_applies(self) -> bool:
        """Whether every later step can take :meth:`_hot_step` (decided once, after a step).

        It does when the QP keeps its form: a box U, a dense sensitivity (constant, or a
        callable whose rows then change), a constant metric, DAQP's workspace over all rows
        (least-distance or small), the compiled kernels, and no row that screening could
        ever leave out.
        """
        qp = self._qp
        const = self.has_constant_sensitivity
        never_screened = (not self._screen or self._n_out_rows == 0
                          or (const and self._screen_cand is not None and self._screen_cand.size == 0))
        return bool(self._kernels and self._input_is_box and self._metric_fun is None
                    and never_screened and not self._sparse
                    and qp is not None and self._qp_key is None and qp.can_resolve()
                    and (self._out_matrix is None or not _is_sparse(self._out_matrix)))

    def _data_hint(self, my: FloatArray, f: FloatArray) -> str:
        """What makes a failed QP's data extreme, if anything (named, for the error message).

        Beyond about 1e12 the QP's bounds ``(d - C y) / alpha`` or its linear term leave the
        solvers' absolute tolerances (1e-10) no digits: the measurement or the gradient is
        the cause, not the problem's sets.
        """
        parts = []
        name = "y" if self._out_matrix is None else "C y (the output rows at y)"
        for label, v in ((name, my), ("the cost gradient", f)):
            if v.size:
                i = int(np.argmax(np.abs(v)))
                if abs(v[i]) > 1e12:
                    parts.append(f"{label}[{i}] = {v[i]:.3g}")
        if not parts:
            return ""
        return ("; the QP's data are beyond the solver's precision (above 1e12): "
                + ", ".join(parts) + " -- check the measurement and the cost's gradient")

    def _bind_lean_step(self) -> bool:
        """Give the QP what the lean step needs (eq. (11)'s bounds, U, the multiplier maps).

        The lean step (:meth:`_lean_step`) is the hot step (a constant metric) with a box
        Y (no output matrix), in one compiled call with DAQP's C workspace.
        """
        qp = self._qp
        assert qp is not None
        if self._out_matrix is not None:
            return False
        jac: Any = self._constant_jacobian
        if jac is not None and _is_sparse(jac):
            jac = jac.toarray()
        self._lean_jac = None if jac is None else np.ascontiguousarray(jac, dtype=np.float64)
        lo_u, hi_u = self._input_box_bounds
        return qp.bind_box_step(lower=self._all_lower, upper=self._all_upper, scale=self._bound_scale,
                                step_size=self.step_size, box_lower=lo_u, box_upper=hi_u,
                                gather=self._mult_gather_c, mult_scale=self._mult_scale)

    def _lean_step(self, u_in: ArrayLike, y_in: ArrayLike) -> StepInfo:
        """:meth:`_hot_step` in one compiled call (StepQP.lean_box_step): the same QP, DAQP,
        verification and step end, and the same errors for the same bad inputs."""
        u = np.asarray(u_in, dtype=np.float64)
        y = np.asarray(y_in, dtype=np.float64)
        jac = self._lean_jac
        if jac is None or u.shape != self._grad_u_shape or y.shape != self._grad_y_shape:
            u, y = self._step_inputs(u, y)  # a ShapeError; with a sensitivity callable, the
            # finiteness of u and y is checked before it is called
        self._step_index += 1
        new_rows = None
        if jac is None:
            jac, new_rows = self._rows_at(u)
            if new_rows is None:
                return self._general_step(u, y, jac, self.cost_gradient(u, y, jac))
            jac = np.ascontiguousarray(jac, dtype=np.float64)
        cost = self.problem.cost
        try:
            gu = _call_model(cost.grad_u, u, y, "cost.grad_u", self._grad_u_shape, self._where)
            gy = _call_model(cost.grad_y, u, y, "cost.grad_y", self._grad_y_shape, self._where)
        except ModelError:
            self._step_inputs(u, y)  # a u or y that is not finite is named first
            raise
        qp = self._qp
        assert qp is not None
        status, w, u_next, mult, act, residual = qp.lean_box_step(u, y, gu, gy, jac, rows=new_rows)
        if status == "nonfinite":
            self._lean_nonfinite(u, y, w)
        if status != "optimal":
            return self._hot_failed(u, y, self.cost_gradient(u, y, jac), jac, status)
        return self._box_step_info(u, u_next, w, mult, act, residual, self._n_ineq_out)

    def _lean_nonfinite(self, u: FloatArray, y: FloatArray, name: str) -> None:
        """Raise the error of the general path for what the lean step found not finite."""
        if name in ("u", "y"):
            self._step_inputs(u, y)  # NonFiniteError naming u or y
            raise NonFiniteError(f"{name} must be finite")  # pragma: no cover - raised above
        if name != "f":
            raise ModelError(f"cost.{name}(u, y) returned non-finite entries ({self._where(u)})",
                             culprit=f"cost.{name}")
        raise ModelError("the total gradient grad_u + J^T grad_y overflowed "
                         f"({self._where(u)})", culprit="cost.grad_y")

    def _hot_step(self, u: FloatArray, y: FloatArray) -> StepInfo:
        """The step when the QP keeps its form (see _hot_path_applies).

        The same QP, solver, verification and step end as the general path, without
        re-deciding what it decided at the first steps: the row scaling, the workspace and
        the metric are those of the last step; only the bounds, the linear term and (for a
        sensitivity that depends on u) the rows are new.
        """
        jac = self._constant_jacobian
        new_rows = None
        if jac is None:
            jac, new_rows = self._rows_at(u)
            if new_rows is None:
                return self._general_step(u, y, jac, self.cost_gradient(u, y, jac))
        f = self.cost_gradient(u, y, jac)
        my = y if self._out_matrix is None else np.asarray(self._out_matrix @ y, dtype=np.float64)
        qp = self._qp
        assert qp is not None
        lo, hi = self._lo_buf, self._hi_buf
        _kernels.offset_bounds(self._all_lower, self._all_upper, u, my, self._bound_scale, lo, hi)
        sol = qp.resolve(f, lo, hi, rows=new_rows)
        if sol.status != "optimal" or sol.x is None:
            return self._hot_failed(u, y, f, jac, sol.status)
        return self._compiled_box_end(u, sol.x, sol.multipliers, self._n_ineq_out)

    def _rows_at(self, u: FloatArray) -> tuple[Any, FloatArray | None]:
        """A sensitivity that depends on u, at u, and the QP's output rows from it (the same
        scaling). The rows are None when it is no longer a dense array (sparse, an operator):
        the step then leaves the hot path, which is decided again after a general step."""
        jac = self.sensitivity(u)
        if not isinstance(jac, np.ndarray):
            self._hot = self._hot_checked = self._lean = False
            return jac, None
        rows = jac if self._out_matrix is None else self._out_matrix @ jac
        return jac, np.ascontiguousarray(rows * self._out_scale_col)

    def _hot_failed(self, u: FloatArray, y: FloatArray, f: FloatArray, jac: Any, status: str
                    ) -> StepInfo:
        """A hot step's QP did not solve: as :meth:`_solve`, rebuild, then relax or raise."""
        self._qp = None
        self._hot = self._lean = False
        self._hot_checked = False
        if status == "infeasible":
            return self._conclude(u, y, self._metric, f, jac, None, None)
        raise SolverError(f"the step QP solver {self._backend!r} failed ({self._where(u)})"
                          + self._data_hint(y if self._out_matrix is None
                                            else np.asarray(self._out_matrix @ y), f))

    def _compiled_box_end(self, u: FloatArray, w: FloatArray, signed: FloatArray,
                          n_kept: int) -> StepInfo:
        """Eq. (6) with a box U and its record, compiled: the clip (Lemma 2), the residual
        and the multiplier maps from the QP's signed multipliers."""
        lo_u, hi_u = self._input_box_bounds
        u_next, mult, act, residual = _kernels.finish_box_step(
            u, w, self.step_size, lo_u, hi_u, signed, self._mult_gather_c, self._mult_scale)
        return self._box_step_info(u, u_next, w, mult, act, residual, n_kept)

    def _box_step_info(self, u: FloatArray, u_next: FloatArray, w: FloatArray, mult: FloatArray,
                       act: NDArray[np.bool_], residual: float, n_kept: int) -> StepInfo:
        """The record of a compiled box step (finite, or SolverError): the input multipliers
        first, then the output ones."""
        if not math.isfinite(residual):
            raise SolverError(f"the step is not finite ({self._where(u)})")
        q = self._q
        return make_step_info(u_next=u_next, direction=w, residual=residual,
                              input_multipliers=mult[:q], output_multipliers=mult[q:],
                              active_input=act[:q], active_output=act[q:], relaxed=False,
                              slack=self._zero_slack, n_kept_rows=n_kept)

    def _conclude(self, u: FloatArray, y: FloatArray, metric: Any, f: FloatArray, jac: Any,
                  sol: tuple[FloatArray, FloatArray] | None, keep: NDArray[np.intp] | None
                  ) -> StepInfo:
        """The step from the QP's answer (or, None, from the relaxed QP): eq. (6) and its record."""
        relaxed = False
        n_kept = self._n_ineq_out if keep is None else int(np.add.reduce(self._out_sides[keep]))
        if sol is not None and self._kernels and self._input_is_box:
            return self._compiled_box_end(u, sol[0], sol[1], n_kept)
        if sol is not None:
            w = sol[0]
            mult = np.maximum(sol[1][self._mult_gather] * self._mult_scale, 0.0)
            nu, mu = mult[: self._q], mult[self._q:]
            slack = self._zero_slack
        else:
            self._qp = None  # rebuild the workspace
            w, nu, mu, slack = self._relaxed_step(u, y, metric, f, jac)
            n_kept = self._n_ineq_out
            conflicting = np.flatnonzero(slack > 1e-9)
            if conflicting.size == 0:
                # the solver's "infeasible" was numerical: the relaxed QP needs no relaxation
                logger.warning("step QP reported infeasible at u=%s, but it is feasible within "
                               "1e-9: using the solution of the relaxed QP", _brief(u))
                slack = self._zero_slack
            elif self.on_infeasible == "raise":
                raise InfeasibleStepError(self._infeasible_message(u, conflicting, slack),
                                          conflicting.tolist(), slack[conflicting].tolist())
            else:
                relaxed = True
                logger.warning("step QP infeasible at u=%s: relaxed output rows %s by %s",
                               _brief(u), conflicting.tolist(), slack[conflicting].tolist())
        if self._screen and self._input_box is None and sol is not None:
            n_in = self._n_var_bounds + self._n_in_rows
            self._last_step = (u, np.flatnonzero(sol[1][n_in:] != 0.0))
        u_next = u + self.step_size * w
        if self._input_is_box:  # Lemma 2 exactly: a clip
            lo_u, hi_u = self._input_box_bounds
            np.maximum(u_next, lo_u, out=u_next)
            np.minimum(u_next, hi_u, out=u_next)
        else:
            u_next = self._stay_in_input_set(u_next)
        return self._step_info(u, u_next, w, nu, mu, relaxed, slack, n_kept)

    def _step_info(self, u: FloatArray, u_next: FloatArray, w: FloatArray, nu: FloatArray,
                   mu: FloatArray, relaxed: bool, slack: FloatArray, n_kept: int) -> StepInfo:
        """The step's record, with the residual ``|u+ - u| / alpha`` (finite, or SolverError)."""
        delta = u_next - u
        residual = math.sqrt(float(delta @ delta)) / self.step_size
        if not math.isfinite(residual):
            raise SolverError(f"the step is not finite ({self._where(u)})")
        return make_step_info(u_next=u_next, direction=w, residual=residual, input_multipliers=nu,
                              output_multipliers=mu, active_input=nu > 0.0, active_output=mu > 0.0,
                              relaxed=relaxed, slack=slack, n_kept_rows=n_kept)

    def _working_set_step(self, u: FloatArray, y: FloatArray, op: Any, f: FloatArray) -> StepInfo:
        """The step for a sensitivity given by rows and products (feeder scale).

        The QP of eq. (11) solved by constraint generation on working sets of rows
        (:mod:`feedbackopt.controllers._working_set`): exact, the same step as the QP
        over all rows, without the dense ``dy/du``.
        """
        p = self.problem.n_inputs
        if self._metric_fun is not None:
            metric = self.metric(u)
        elif self._metric is not None:
            metric = self._metric.toarray() if _is_sparse(self._metric) else self._metric
        else:
            if self._eye is None:
                self._eye = np.eye(p)
            metric = self._eye
        if self._ws is None:
            self._ws = WorkingSetQP(self.problem, self.step_size,
                                    relaxation_weight=self.relaxation_weight)
        res = self._ws.solve(u, y, op, f, metric, lambda: self._where(u))
        w = res["w"]
        inp, out = self.problem.input_set, self.problem.output_set
        nu = inp.row_multipliers(res["in_signed"])
        mu = out.row_multipliers(res["out_signed"]) if out is not None else np.zeros(0)
        slack = self._zero_slack
        relaxed = False
        if res["slack"] is not None and out is not None:
            slack_rows = out.row_multipliers(res["slack"])
            conflicting = np.flatnonzero(slack_rows > 1e-9)
            if conflicting.size and self.on_infeasible == "raise":
                raise InfeasibleStepError(self._infeasible_message(u, conflicting, slack_rows),
                                          conflicting.tolist(), slack_rows[conflicting].tolist())
            if conflicting.size:
                relaxed, slack = True, slack_rows
                logger.warning("step QP infeasible at u=%s: relaxed %d output rows (largest "
                               "relaxation %.3g)", _brief(u), conflicting.size,
                               float(slack_rows.max()))
        n_kept = int(self._out_sides[res["kept"]].sum())
        u_next = self._ws.clip_to_bounds(u + self.step_size * w)
        if not self._input_is_box and self._ws.input_violation(u_next) > PRIMAL_TOL * 1e-2:
            if self._in_matrix is None:  # the dense path's backend choice never ran
                import scipy.sparse as sp

                self._in_matrix = sp.csr_matrix(inp.matrix)
                self._sparse = True
            u_next = self._stay_in_input_set(u_next)
        return self._step_info(u, u_next, w, nu, mu, relaxed, slack, n_kept)

    def _stay_in_input_set(self, u_next: FloatArray) -> FloatArray:
        """Lemma 2 exactly: the applied input lies in U whatever the backend's tolerance."""
        inp = self.problem.input_set
        if self._input_is_box:  # a clip: exact
            np.maximum(u_next, inp.lower_rows, out=u_next)
            np.minimum(u_next, inp.upper_rows, out=u_next)
            return u_next
        viol = inp.violation(u_next)
        if viol > PRIMAL_TOL * 1e-2:
            self._n_projected += 1
            logger.info("step left U by %.3g (QP solver %r tolerance): projected the input "
                        "onto U (Lemma 2)", viol, self._backend)
            u_next = project_onto(u_next, self._in_matrix, inp.lower_rows, inp.upper_rows,
                                  solver="daqp" if not self._sparse else self._backend or "auto")
        return u_next

    def _qp_bounds(self, u: FloatArray, my: FloatArray, keep: NDArray[np.intp] | None
                   ) -> tuple[FloatArray, FloatArray]:
        if keep is None:
            head = u if self._input_is_box else self._in_matrix @ u
            if self._kernels:  # the same arithmetic, into buffers used until the step's end
                lo, hi = self._lo_buf, self._hi_buf
                _kernels.offset_bounds(self._all_lower, self._all_upper, head, my, self._bound_scale,
                                       lo, hi)
                return lo, hi
            cur = np.concatenate((head, my))
            return (self._all_lower - cur) * self._bound_scale, (self._all_upper - cur) * self._bound_scale
        inp = self.problem.input_set
        if self._kernels:
            return _kernels.kept_bounds(inp.lower_rows, inp.upper_rows,
                                        u if self._input_is_box else self._in_matrix @ u,
                                        self._in_bound_scale, self._out_lower, self._out_upper, my,
                                        self._out_bound_scale, keep)
        alpha = self.step_size
        out_lo, out_hi, s_out = self._out_lower, self._out_upper, self._out_scale
        if keep is not None:
            out_lo, out_hi, s_out, my = out_lo[keep], out_hi[keep], s_out[keep], my[keep]
        lo_out = (out_lo - my) * (s_out / alpha)
        hi_out = (out_hi - my) * (s_out / alpha)
        if self._input_is_box:
            lo_in = (inp.lower_rows - u) / alpha
            hi_in = (inp.upper_rows - u) / alpha
        else:
            au = self._in_matrix @ u
            lo_in = (inp.lower_rows - au) * (self._in_scale / alpha)
            hi_in = (inp.upper_rows - au) * (self._in_scale / alpha)
        return np.concatenate((lo_in, lo_out)), np.concatenate((hi_in, hi_out))

    def _qp_rows(self, rows: Any, keep: NDArray[np.intp] | None) -> Any:
        if self.has_constant_sensitivity:  # the same scaled rows as long as the kept set stays
            key = None if keep is None else keep.tobytes()
            if self._rows_cache is not None and self._rows_cache[0] == key:
                return self._rows_cache[1]
            r = self._qp_rows_now(rows, keep)
            self._rows_cache = (key, r)
            return r
        return self._qp_rows_now(rows, keep)

    def _qp_rows_now(self, rows: Any, keep: NDArray[np.intp] | None) -> Any:
        if keep is None and not self._sparse:
            out_scaled = rows * self._out_scale_col
        else:
            s_out = self._out_scale
            if keep is not None:
                rows, s_out = rows[keep], s_out[keep]
            out_scaled = _scale_rows(rows, s_out)
        if not self._n_in_rows:
            return out_scaled
        if self._sparse:
            import scipy.sparse as sp

            return sp.vstack([self._in_rows_scaled, out_scaled], format="csr")
        return np.vstack((self._in_rows_scaled, out_scaled))

    def _solve(self, u: FloatArray, f: FloatArray, metric: Any, rows: Any, my: FloatArray,
               keep: NDArray[np.intp] | None) -> tuple[tuple[FloatArray, FloatArray] | None, Any]:
        """Solve the step QP on the kept rows, adding rows until none left out is violated.

        Returns ``((w, signed multipliers over all rows), keep)`` or ``(None, keep)``
        when the QP is infeasible.
        """
        if keep is None and self._qp is not None and self._qp_key is None and not self._sparse:
            # the hot path of small dense problems: the workspace as it is, all rows
            lower, upper = self._qp_bounds(u, my, None)
            const = self.has_constant_sensitivity
            r = self._qp_rows(rows, None) if (self._n_in_rows + self._n_out_rows) else None
            sol = self._qp.solve(metric, f, r, lower, upper, update_H=self._metric_fun is not None,
                                 update_R=not const)
            if sol.status == "optimal" and sol.x is not None:
                return (sol.x, sol.multipliers), None
            self._qp = None
            if sol.status == "infeasible":
                return None, None
            raise SolverError(f"the step QP solver {self._backend!r} failed ({self._where(u)})"
                              + self._data_hint(my, f))
        alpha = self.step_size
        for _ in range(self._n_out_rows + 1):
            sol = self._solve_once(f, metric, rows, u, my, keep)
            if sol.status == "infeasible":
                return None, keep
            if sol.status != "optimal" or sol.x is None:
                raise SolverError(f"the step QP solver {self._backend!r} failed "
                                  f"({self._where(u)})" + self._data_hint(my, f))
            w = sol.x
            if keep is None:
                return (w, sol.multipliers), keep
            n_in = self._n_var_bounds + self._n_in_rows
            if self._kernels:  # the same in two compiled passes (dense rows)
                signed = _kernels.scatter_kept(sol.multipliers, n_in, keep, self._n_out_rows,
                                               self._out_sides)[0]
                bad_rows = _kernels.violated_rows(rows, w, alpha, my, self._out_lower,
                                                  self._out_upper, keep)
                if bad_rows.size == 0:
                    return (w, signed), keep
                keep = np.union1d(keep, bad_rows)
                continue
            signed = np.zeros(n_in + self._n_out_rows)
            signed[:n_in] = sol.multipliers[:n_in]
            signed[n_in + keep] = sol.multipliers[n_in:]
            # every left-out row must hold at the predicted output y + alpha M J w
            pred = my + alpha * np.asarray(rows @ w, dtype=np.float64)
            tol = 1e-9 * (1.0 + np.abs(my))
            bad = (pred > self._out_upper + tol) | (pred < self._out_lower - tol)
            bad[keep] = False
            if not bad.any():
                return (w, signed), keep
            keep = np.union1d(keep, np.flatnonzero(bad))
        raise SolverError("constraint generation did not settle")  # pragma: no cover

    def _solve_once(self, f: FloatArray, metric: Any, rows: Any, u: FloatArray, my: FloatArray,
                    keep: NDArray[np.intp] | None) -> Any:
        key = None if keep is None else keep.tobytes()
        n_rows = self._n_in_rows + (self._n_out_rows if keep is None else keep.size)
        fresh = self._qp is None or key != self._qp_key
        if fresh:
            assert self._backend is not None
            self._qp = StepQP(self.problem.n_inputs, n_rows, has_var_bounds=self._input_is_box,
                              solver=self._backend, sparse=self._sparse,
                              constant_hessian=self._metric_fun is None)
            self._qp_key = key
        assert self._qp is not None
        lower, upper = self._qp_bounds(u, my, keep)
        r = self._qp_rows(rows, keep) if n_rows else None
        sol = self._qp.solve(
            metric, f, r, lower, upper,
            update_H=fresh or self._metric_fun is not None,
            update_R=fresh or not self.has_constant_sensitivity,
        )
        if sol.status != "optimal":
            self._qp = None
        return sol

    def _infeasible_message(self, u: FloatArray, rows: NDArray[np.intp], slack: FloatArray) -> str:
        c, d = self.problem.output_inequalities()
        parts = []
        for i in rows[:10]:
            ci = c[i].toarray().ravel() if _is_sparse(c) else c[i]
            coeffs = " + ".join(f"{ci[j]:g}*y[{j}]" for j in np.flatnonzero(ci)[:8])
            parts.append(f"row {int(i)} ({coeffs} <= {d[i]:g}; needs relaxing by {slack[i]:.3g})")
        more = f" and {rows.size - 10} more" if rows.size > 10 else ""
        off = self.problem.input_set.violation(u)
        outside = (f" Note that u itself is outside U (by {off:.3g}): the controller keeps its "
                   "own inputs in U (Lemma 2); this u came from elsewhere." if off > 1e-9 else "")
        return (
            f"step QP is infeasible (Assumption 2 fails) at u = {_brief(u)}: the linearized "
            "output constraints " + ", ".join(parts) + more
            + " cannot be met together with the input constraints. "
            "Pass on_infeasible='relax' to continue with relaxed output rows." + outside
        )

    def _relaxed_step(self, u: FloatArray, y: FloatArray, metric: Any, f: FloatArray,
                      jac: Any):  # noqa: ANN202
        """Solve the step QP with slacks s >= 0 on all output rows (rows C_i, paper form).

        min 1/2 w'Gw + f'w + weight * sum(s) + 1/2 s's  s.t. input rows,
        C J w - s <= (d - C y) / alpha.
        """
        p = self.problem.n_inputs
        alpha = self.step_size
        inp = self.problem.input_set
        c_any: Any
        c_any, d = self.problem.output_inequalities()
        c = c_any.toarray() if _is_sparse(c_any) else c_any
        jd = jac.toarray() if _is_sparse(jac) else jac
        g = metric.toarray() if _is_sparse(metric) else metric
        l_rows = c.shape[0]
        hess = np.zeros((p + l_rows, p + l_rows))
        hess[:p, :p] = g
        hess[p:, p:] = np.eye(l_rows)
        lin = np.concatenate((f, np.full(l_rows, self.relaxation_weight)))
        out_rows = np.hstack((c @ jd, -np.eye(l_rows)))
        out_hi = (d - c @ y) / alpha
        var_lo = np.concatenate((np.full(p, -np.inf), np.zeros(l_rows)))
        var_hi = np.full(p + l_rows, np.inf)
        if self._input_is_box:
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
            hint = self._data_hint(y if self._out_matrix is None else np.asarray(self._out_matrix @ y), f)
            raise SolverError(
                f"the relaxed step QP failed too ({self._where(u)}; it is feasible whenever U "
                f"is not empty, so its solver failed: status {sol.status!r})" + hint)
        w = sol.x[:p]
        s = np.maximum(sol.x[p:], 0.0)
        if self._input_is_box:
            nu = inp.row_multipliers(sol.var_multipliers[:p])
            mu = np.maximum(sol.row_multipliers, 0.0)
        else:
            nq = inp.n_rows
            nu = inp.row_multipliers(sol.row_multipliers[:nq])
            mu = np.maximum(sol.row_multipliers[nq:], 0.0)
        return w, nu, mu, alpha * s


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


def _brief(u: FloatArray) -> str:
    return str(u.tolist()) if u.size <= 6 else f"<{u.size} inputs>"
