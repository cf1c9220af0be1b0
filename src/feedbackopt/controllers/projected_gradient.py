"""The paper's controller: eqs. (6)-(7), with the step QP in the form of eq. (11).

This module holds the step once: the options, eq. (7)'s QP handed to a strategy, eq. (6)
and the step's record. How the QP is solved is the strategies' (:mod:`.steps`): the
reference path (:mod:`.steps.dense`), chosen for every step until the QP's form is bound;
then, where it applies, the compiled step (:mod:`.steps.compiled`); the working-set QP for
a sensitivity given by rows and products (:mod:`.steps.working_set`); the relaxed QP when
the step QP is infeasible (:mod:`.steps.relaxed`). The step size is read in one place,
:meth:`ProjectedGradient._step_size_now`, and passed to the strategies at every step.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._qp import PRIMAL_TOL, StepQP, project_onto
from .._validation import check_positive
from ..errors import InfeasibleStepError, InvalidArgumentError, SolverError
from ..problem import Problem
from ..sensitivity import is_sensitivity_operator
from ._layout import StepLayout, bind_layout
from ._metric import bind_metric, first_step_scale, metric_at
from .base import (
    Controller,
    OnInfeasible,
    SensitivityLike,
    StepInfo,
    make_step_info,
    take_deprecated_positional,
)
from .registry import register_controller
from .step_size import AdaptiveStepSize, as_step_size, guarded_step
from .steps.compiled import CompiledStep, box_step_end, compiled_step_applies
from .steps.dense import DenseStep, Solution
from .steps.relaxed import brief, conflicting_rows, infeasible_message, relaxed_failed, relaxed_step
from .steps.working_set import WorkingSetStep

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
class ProjectedGradient(Controller, StepLayout):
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
    step_size : float, "auto" or AdaptiveStepSize
        alpha > 0, the only tuning parameter. The default ``"auto"`` safeguards it from what
        the loop measures (:class:`~feedbackopt.controllers.step_size.AdaptiveStepSize`):
        alpha_0 from the model's curvature, shrunk when the measured change of V (eq. (10)),
        of the violation or of the outputs disagrees with the step's prediction, grown back
        slowly while they agree; a violated row is then corrected by the same fraction. A
        float is the paper's constant alpha (Theorem 3 needs alpha < alpha*, eq. (15)).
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
    damping : float
        kappa in (0, 1]: the fraction of an output violation the step must correct. The output
        rows become ``C(y + alpha grad_h w) <= d + (1 - kappa) max(0, C y - d)`` (a violated row
        keeps ``1 - kappa`` of its violation for the next step; a satisfied row is unchanged).
        1 (default) is eq. (7). Below 1 it suits plants with dynamics sampled fast (see
        docs/beyond.md); the fixed points are those of eq. (7).

    Notes
    -----
    Screening (:mod:`feedbackopt.controllers.steps.dense`). A row ``lower_i <= M_i y <=
    upper_i`` changes by ``alpha M_i J w`` in a step, and ``|alpha M_i J w| <= sum_j
    |(M_i J)_j| * |du_j|`` where ``|du_j|`` is the largest change of input j that keeps u
    in U (from U's box, or its bounding box). A row whose margins both exceed this bound
    is inactive at the solution of the full QP and can be dropped. When no finite bound
    exists (a polyhedral U with many inputs), the rows are found by constraint
    generation: solve with a working set, check all rows with one product ``M J w``, add
    the violated ones, solve again, until none is. Both rules give the step of the full QP.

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
        step_size: float | str | AdaptiveStepSize = "auto",
        *args: Any,
        sensitivity: SensitivityLike = None,
        metric: MetricLike = None,
        solver: str = "auto",
        on_infeasible: OnInfeasible = "raise",
        relaxation_weight: float = 1e6,
        screening: Screening = "auto",
        damping: float = 1.0,
    ) -> None:
        opts = take_deprecated_positional(
            "ProjectedGradient", args, ("sensitivity", "metric", "solver"),
            {"sensitivity": sensitivity, "metric": metric, "solver": solver}, _DEFAULTS)
        rule = as_step_size(step_size)
        #: the step-size safeguard (``step_size="auto"``), None for the paper's constant alpha
        self.safeguard: AdaptiveStepSize | None = rule if isinstance(rule, AdaptiveStepSize) else None
        alpha = 1.0 if isinstance(rule, AdaptiveStepSize) else float(rule)
        super().__init__(problem, alpha, sensitivity=opts["sensitivity"], solver=opts["solver"])
        if self.safeguard is not None:
            self.step_size = math.nan  # set at every step by the safeguard
        metric = opts["metric"]
        p = problem.n_inputs
        if on_infeasible not in ("raise", "relax"):
            raise InvalidArgumentError(
                f"on_infeasible must be 'raise' or 'relax', got {on_infeasible!r}"
            )
        if screening not in (True, False, "auto"):
            raise InvalidArgumentError(f"screening must be True, False or 'auto', got {screening!r}")
        self.on_infeasible = on_infeasible
        self.damping = check_positive(damping, "damping")
        if self.damping > 1.0:
            raise InvalidArgumentError(f"damping must be in (0, 1], got {damping!r}")
        self._damping_user = self.damping
        self.relaxation_weight = check_positive(relaxation_weight, "relaxation_weight")
        bind_metric(self, metric, p)
        bind_layout(self, problem)
        if screening == "auto":
            self._screen = (self._n_out_rows >= SCREEN_MIN_ROWS
                            and self._n_out_rows * p >= SCREEN_MIN_ENTRIES)
        else:
            self._screen = bool(screening)
        self._dense = DenseStep(self)  # the reference path, and the QP's workspace
        self._reset_state()

    # -- state -----------------------------------------------------------------------------------
    def _reset_state(self) -> None:
        self._dense.reset()
        self._compiled: CompiledStep | None = None  # the compiled step, once the QP's form is bound
        self._compiled_checked = False  # whether the form was examined since it was last left
        self._working: WorkingSetStep | None = None  # the working-set QP of operator sensitivities

    def reset(self) -> None:
        """Forget the warm start and the row scaling (and the safeguard's state)."""
        super().reset()
        self._first_gradient: FloatArray | None = None
        if self.safeguard is not None:
            self.safeguard.reset()
            self.step_size = math.nan
            self.damping = self._damping_user
            if getattr(self, "_metric_auto", False):  # estimated again at the next first step
                self._metric, self._metric_auto = None, False
        self._reset_state()

    @property
    def _qp(self) -> StepQP | None:
        """The step QP's workspace (the reference path's, which the compiled step re-solves)."""
        return self._dense.qp

    @property
    def _hot(self) -> bool:
        """Whether the next step takes the compiled step."""
        return self._compiled is not None

    @property
    def _lean(self) -> bool:
        """Whether the compiled step is one compiled call (StepQP.lean_box_step)."""
        return self._compiled is not None and self._compiled.lean

    @property
    def _screen_cand(self) -> NDArray[np.intp] | None:
        """The output rows screening tests at each step (a constant sensitivity; None: all)."""
        return self._dense.screen_cand

    @property
    def _const_abs(self) -> Any:
        """``|M J|`` of those rows, kept for screening (a constant sensitivity)."""
        return self._dense.const_abs

    def metric(self, u: FloatArray) -> Any:
        """The metric G(u) of eq. (7), checked (shape (p, p), finite, symmetric, SPD).

        Raises
        ------
        ModelError
            With ``culprit="metric"`` if a callable metric raises or returns anything else.
        """
        return metric_at(self, u)

    def residual_scale(self, u: FloatArray, y: FloatArray) -> float:
        """``||G^-1 grad Phi~(u_0)||`` of the first step: the scale of ``simulate``'s relative tol
        (NaN before it; see :func:`~feedbackopt.controllers._metric.first_step_scale`)."""
        return first_step_scale(self)

    # -- the step --------------------------------------------------------------------------------
    def _step_size_now(self) -> float:
        """The step size alpha of the step about to be taken (eq. (6)).

        The one place a step reads ``step_size``: the strategies take it as an argument
        at every step (and rescale their QP's bounds when it changes).
        """
        return self.step_size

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
        if self.safeguard is not None:
            return guarded_step(self, u, y)
        alpha = self._step_size_now()
        if self._compiled is not None:
            return self._compiled.step(u, y, alpha)
        # every step: the compiled passes index by the problem's sizes, so a mis-sized u or
        # y must stop here (a ShapeError naming it), not reach them
        u, y = self._step_inputs(u, y)
        self._step_index += 1
        jac = self.sensitivity(u)
        f = self.cost_gradient(u, y, jac)  # eq. (7)'s linear term, H^T grad Phi
        if self._step_index == 1:
            self._first_gradient = f
        return self._project(u, y, jac, f, alpha)

    def _project(self, u: FloatArray, y: FloatArray, jac: Any, f: FloatArray, alpha: float
                 ) -> StepInfo:
        """Eq. (7) then eq. (6), given the checked sensitivity and cost gradient at (u, y)."""
        if is_sensitivity_operator(jac):
            if self._working is None:
                self._working = WorkingSetStep(self)
            return self._working.step(u, y, jac, f, alpha)
        metric, sol, keep = self._dense.solve_step(u, y, jac, f, alpha)
        if sol is not None and keep is None and not self._compiled_checked:
            self._bind_form()
        return self._conclude(u, y, metric, f, jac, sol, keep, alpha)

    def _bind_form(self) -> None:
        """Choose the strategy of the later steps, once the QP over all rows has solved."""
        self._compiled_checked = True
        if self._hot_path_applies():
            self._compiled = CompiledStep(self, self._dense)
            self._compiled.lean = self._bind_lean_step()

    def _hot_path_applies(self) -> bool:
        """Whether every later step can take the compiled step (:func:`compiled_step_applies`)."""
        return compiled_step_applies(self, self._dense)

    def _bind_lean_step(self) -> bool:
        """Whether the compiled step can be one compiled call (:meth:`CompiledStep.bind_lean`)."""
        assert self._compiled is not None
        return self.damping == 1.0 and self._compiled.bind_lean()  # the lean call reads y itself

    def damped_row_values(self, my: FloatArray) -> FloatArray:
        """The row values the step QP sees: ``M y`` moved toward the violated bound by ``1 - kappa``.

        ``M y - (1 - kappa) max(0, M y - upper) + (1 - kappa) max(0, lower - M y)``, so that
        ``lower <= (that) + alpha M J w <= upper`` is the damped row (``my`` itself at kappa = 1).
        """
        if self.damping == 1.0:
            return my
        keep = 1.0 - self.damping
        return my - keep * np.maximum(my - self._out_upper, 0.0) \
            + keep * np.maximum(self._out_lower - my, 0.0)

    def _leave_compiled_step(self) -> None:
        """Go back to the reference path; the form is examined again after its next step."""
        self._compiled = None
        self._compiled_checked = False

    def _conclude(self, u: FloatArray, y: FloatArray, metric: Any, f: FloatArray, jac: Any,
                  sol: Solution | None, keep: NDArray[np.intp] | None, alpha: float) -> StepInfo:
        """Eq. (6) from the QP's answer (or, None, from the relaxed QP) and its record."""
        dense = self._dense
        relaxed = False
        n_kept = self._n_ineq_out if keep is None else int(np.add.reduce(self._out_sides[keep]))
        if sol is not None and dense.kernels and self._input_is_box:
            return box_step_end(self, dense, u, sol[0], sol[1], n_kept, alpha)
        if sol is not None:
            w = sol[0]
            mult = np.maximum(sol[1][self._mult_gather] * dense.mult_scale, 0.0)
            nu, mu = mult[: self._q], mult[self._q:]
            slack = self._zero_slack
        else:
            dense.qp = None  # rebuild the workspace
            w_relaxed, nu, mu, slack, status = relaxed_step(
                self.problem, u, y, metric, f, jac, alpha, weight=self.relaxation_weight)
            if w_relaxed is None:
                raise relaxed_failed(self._where(u), status,
                                     dense.data_hint(dense.output_values(y), f, metric))
            w = w_relaxed
            n_kept = self._n_ineq_out
            conflicting = conflicting_rows(self.problem, slack)
            if conflicting.size == 0:
                # numerical: no row needs more than the floor (1e-8 of its bound) relaxing
                logger.warning("step QP reported infeasible at u=%s, but it is feasible within "
                               "1e-8 of each bound: using the solution of the relaxed QP",
                               brief(u))
                slack = self._zero_slack
            elif self.on_infeasible == "raise":
                raise InfeasibleStepError(infeasible_message(self.problem, u, conflicting, slack),
                                          conflicting.tolist(), slack[conflicting].tolist())
            else:
                relaxed = True
                logger.warning("step QP infeasible at u=%s: relaxed output rows %s by %s",
                               brief(u), conflicting.tolist(), slack[conflicting].tolist())
        if sol is not None:
            dense.remember_active(u, sol)
        u_next = u + alpha * w  # eq. (6)
        if self._input_is_box:  # Lemma 2 exactly: a clip
            lo_u, hi_u = self._input_box_bounds
            np.maximum(u_next, lo_u, out=u_next)
            np.minimum(u_next, hi_u, out=u_next)
        else:
            u_next = self._stay_in_input_set(u_next)
        return self._step_info(u, u_next, w, nu, mu, relaxed, slack, n_kept, alpha)

    def _step_info(self, u: FloatArray, u_next: FloatArray, w: FloatArray, nu: FloatArray,
                   mu: FloatArray, relaxed: bool, slack: FloatArray, n_kept: int, alpha: float
                   ) -> StepInfo:
        """The step's record, with the residual ``|u+ - u| / alpha`` (finite, or SolverError)."""
        delta = u_next - u
        residual = math.sqrt(float(delta @ delta)) / alpha
        if not math.isfinite(residual):
            raise SolverError(f"the step is not finite ({self._where(u)})")
        return make_step_info(u_next=u_next, direction=w, residual=residual, input_multipliers=nu,
                              output_multipliers=mu, active_input=nu > 0.0, active_output=mu > 0.0,
                              relaxed=relaxed, slack=slack, n_kept_rows=n_kept)

    def _stay_in_input_set(self, u_next: FloatArray) -> FloatArray:
        """Lemma 2 exactly: the applied input lies in U whatever the backend's tolerance."""
        inp = self.problem.input_set
        if self._input_is_box:  # a clip: exact
            np.maximum(u_next, inp.lower_rows, out=u_next)
            np.minimum(u_next, inp.upper_rows, out=u_next)
            return u_next
        viol = inp.violation(u_next)
        if viol > PRIMAL_TOL * 1e-2:
            dense = self._dense
            dense.n_projected += 1
            logger.info("step left U by %.3g (QP solver %r tolerance): projected the input "
                        "onto U (Lemma 2)", viol, dense.backend)
            u_next = project_onto(u_next, dense.in_matrix, inp.lower_rows, inp.upper_rows,
                                  solver="daqp" if not dense.sparse else dense.backend or "auto")
        return u_next
