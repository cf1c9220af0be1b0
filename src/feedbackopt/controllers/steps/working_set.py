"""The step QP of eq. (11) on working sets of rows, for sensitivities given by rows.

At feeder scale (a thousand inputs, ten thousand output rows) neither the dense
``dy/du`` nor a QP with every row fits in the time of a step. When the sensitivity is a
:class:`~feedbackopt.sensitivity.SensitivityOperator` (rows and products, e.g. one sparse
LU of the power-flow Jacobian), :class:`feedbackopt.ProjectedGradient` solves its step
QP here, by constraint generation:

1. the working sets: the output rows and the general input rows (capability facets)
   active in the last steps, and the output rows violated now; single-variable input
   rows are simple bounds, always in;
2. solve the QP on them, with the rows of ``M dy/du`` computed only for the working set
   (``op.rows``): where ``U`` is a product of 2-D polygons (identity metric), by its dual
   with every input row held (feedbackopt._qp.polygon_dual), else by DAQP, warm-started;
3. predict every output row at ``y + alpha dy/du w`` (one ``op.matvec``) and every input
   row at ``u + alpha w``; add the violated rows (of the output rows at most as many as the
   working set has, the worst first: when thousands of voltage rows along a feeder are
   violated, holding the worst few often holds the rest) and go back to 2.

The QP on a subset of the rows is a relaxation of the full one; its unique solution is
the full QP's as soon as it satisfies the rows left out: the step is exact, whatever the
working set was (tests/test_working_set.py compares them).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..._qp import PRIMAL_TOL, solve_dense_warm
from ...errors import InfeasibleStepError, SolverError
from ...problem import Problem
from ..base import StepInfo, _is_sparse
from ._accelerated import AcceleratedQPs
from ._working_set_parts import (
    PolygonDualStep,
    _call,
    _nearest,
    _signs,
    conflicts_beyond_floor,
    other_solver,
    relaxed_qp,
    spread,
    worst_facets,
)
from .relaxed import brief, conflicting_rows, infeasible_message

if TYPE_CHECKING:
    from ..projected_gradient import ProjectedGradient

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

logger = logging.getLogger(__name__)

__all__ = ["WorkingSetQP", "WorkingSetStep"]

#: a row stays in the working set this many steps after it was last active
KEEP_STEPS = 5
#: the first working set adds at most this many rows beyond those recently active
NEAR_EXTRA = 32
#: a round adds at most max(ADD_MIN, output rows active in the last round's answer) violated
#: output rows, the worst first (adding as many as the working set holds doubled it every
#: round on 1-MVLV-urban-all-0-sw with PV x 8, and DAQP's time grows with its rows)
ADD_MIN = 64
#: ... chosen among this many times as many of the worst, spread over the inputs they move
#: most (see _working_set_parts.spread; 1: the worst alone)
ADD_SPREAD = 4
#: a round adds at most this many violated facets per unit, the most violated first
ADD_FACETS_PER_UNIT = 1
#: most generation rounds in one step (each adds at least one row; never reached in practice)
MAX_ROUNDS = 200
#: first: the QP with every input row held exactly, by projection onto the units' polygons,
#: and the output rows dualized (feedbackopt._qp.polygon_dual), from this many inputs on
#: (identity metric; no facet is ever generated)
POLYGON_DUAL = True
POLYGON_DUAL_MIN_INPUTS = 500
#: then: the QP in the reduced space of separable 2-D input rows (feedbackopt._qp.structured)
STRUCTURED = True
STRUCTURED_MIN_INPUTS = 500
#: ... on a step after one whose constraint generation took at most this many rounds (while
#: the working set still moves its reduced QPs grow to thousands of rows)
STRUCTURED_MAX_ROUNDS = 1
#: after attempts that gave no answer these solvers wait 1, 2, 4, ... steps, at most this
STRUCTURED_BACKOFF_MAX = 32
#: then: the warm active-set LDP on the working set (identity metric, from this many inputs
#: on, at most LDP_MAX_ITER iterations); then DAQP
LDP = True
LDP_MIN_INPUTS = 500
LDP_MAX_ITER = 6


class WorkingSetQP(AcceleratedQPs):
    """Constraint generation for the step QP of eq. (11) (see the module docstring).

    Parameters
    ----------
    problem : Problem
        The problem.
    relaxation_weight : float
        Weight of the L1 slack penalty when the QP is infeasible (as
        :class:`~feedbackopt.ProjectedGradient`'s relaxed step).
    """

    def __init__(self, problem: Problem, *, relaxation_weight: float) -> None:
        self.problem = problem
        self.weight = relaxation_weight
        self.stop_when_infeasible = False  # on_infeasible="raise": no full relaxed QP needed
        self.damp: Any = None  # row values -> the row values the QP sees (damping)
        p = problem.n_inputs
        inp = problem.input_set
        self.n_inputs = p
        # input rows: single-variable rows become simple bounds, the others general rows
        self._in_rows = inp.n_rows
        lb, ub = np.full(p, -np.inf), np.full(p, np.inf)
        lb_row, ub_row = np.full(p, -1), np.full(p, -1)  # the input row giving each bound
        lb_coef, ub_coef = np.ones(p), np.ones(p)
        if inp.is_box:
            lb[:], ub[:] = inp.lower_rows, inp.upper_rows
            lb_row[:] = ub_row[:] = np.arange(p)
            general = np.zeros(0, np.intp)
            a = sp.csr_matrix((0, p))
        else:
            a_all = sp.csr_matrix(inp.matrix, dtype=np.float64)
            a_all.sum_duplicates()
            nnz = np.diff(a_all.indptr)
            lo_r, hi_r = inp.lower_rows, inp.upper_rows
            for r in np.flatnonzero(nnz == 1):
                c = int(a_all.indices[a_all.indptr[r]])
                v = float(a_all.data[a_all.indptr[r]])
                lo, hi = (lo_r[r] / v, hi_r[r] / v) if v > 0 else (hi_r[r] / v, lo_r[r] / v)
                if lo > lb[c]:
                    lb[c], lb_row[c], lb_coef[c] = lo, r, v
                if hi < ub[c]:
                    ub[c], ub_row[c], ub_coef[c] = hi, r, v
            general = np.flatnonzero(nnz > 1)
            a = a_all[general]
        self._lb, self._ub = lb, ub
        self._lb_row, self._ub_row, self._lb_coef, self._ub_coef = lb_row, ub_row, lb_coef, ub_coef
        self._gen_index = general
        self._gen = sp.csr_matrix(a)
        self._gen.sort_indices()
        # each general row's unit: its first variable where it touches at most two (a
        # capability facet: P's); a row of more variables is a unit of its own
        g_nnz = np.diff(self._gen.indptr)
        unit = p + np.arange(g_nnz.size)
        small = (g_nnz >= 1) & (g_nnz <= 2)
        unit[small] = self._gen.indices[self._gen.indptr[:-1][small]]
        self._gen_unit = unit.astype(np.intp)
        self._gen_lo = inp.lower_rows[general] if general.size else np.zeros(0)
        self._gen_hi = inp.upper_rows[general] if general.size else np.zeros(0)
        norms = (np.asarray(abs(self._gen).max(axis=1).toarray()).ravel() if general.size
                 else np.zeros(0))
        self._gen_scale = np.where(norms > 0, 1.0 / np.where(norms > 0, norms, 1.0), 1.0)
        # output rows lower <= M y <= upper (M None: the identity)
        out = problem.output_set
        if out is None:
            self._m = None
            self._olo = self._ohi = np.zeros(0)
        else:
            self._m = None if out.is_box else sp.csr_matrix(out.matrix, dtype=np.float64)
            self._olo, self._ohi = out.lower_rows, out.upper_rows
        self._n_out = self._olo.size
        self._finite_out = np.isfinite(self._olo) | np.isfinite(self._ohi)
        self.reset()

    def reset(self) -> None:
        """Forget the working sets and the warm start."""
        self._step = 0
        self._seen_out: dict[int, int] = {}  # output row -> last step it was active
        self._seen_in: dict[int, int] = {}   # general input row -> last step it was active
        self._sign_out: dict[int, float] = {}
        self._sign_in: dict[int, float] = {}
        self._sign_bounds = np.zeros(self.n_inputs)
        self._last_change: FloatArray | None = None
        self._last_u: FloatArray | None = None
        self.last_rounds = 0
        # the reduced-space solver of separable input rows (None: not built yet, False: does
        # not apply), and whether the metric last seen is the identity
        self._structured: Any = None
        self._pending_warm: tuple[Any, ...] | None = None
        self._last_relaxed = False
        self._metric_checked: Any = None
        self._metric_is_eye = False
        self._struct_next = 0  # the structured QP is tried again from this step on
        self._struct_backoff = 1
        self._ldp_next = 0  # and the active-set LDP on the working set
        self._ldp_backoff = 1
        self._dual = PolygonDualStep(self._lb, self._ub, self._gen, self._gen_lo, self._gen_hi)

    def clip_to_bounds(self, u: FloatArray) -> FloatArray:
        """``u`` clipped to the simple bounds (the single-variable rows of U), in place."""
        np.maximum(u, self._lb, out=u)
        np.minimum(u, self._ub, out=u)
        return u

    def input_violation(self, u: FloatArray) -> float:
        """Largest violation of U's general rows at ``u`` (the bounds: see clip_to_bounds)."""
        if not self._gen_index.size:
            return 0.0
        v = np.asarray(self._gen @ u, dtype=np.float64)
        return float(max(np.max(v - self._gen_hi), np.max(self._gen_lo - v), 0.0))

    # -- the rows of the QP ----------------------------------------------------------------------
    def _output_rows(self, op: Any, index: IntArray, where: Callable[[], str]) -> FloatArray:
        """Rows ``M_i dy/du`` of the output rows ``index`` (unscaled), checked."""
        p = self.n_inputs
        if self._m is None:
            rows = _call(op.rows, index, (index.size, p), "rows", where)
        else:
            sub = self._m[index]
            cols = np.unique(sub.indices)
            jr = _call(op.rows, cols.astype(np.int64), (cols.size, p), "rows", where)
            rows = np.asarray(sub[:, cols] @ jr, dtype=np.float64)
        return rows

    def _predict(self, op: Any, w: FloatArray, where: Callable[[], str]) -> FloatArray:
        """``M dy/du w`` for every output row, checked."""
        n = self.problem.n_outputs
        dy = _call(op.matvec, w, (n,), "matvec", where)
        return dy if self._m is None else np.asarray(self._m @ dy, dtype=np.float64)

    # -- the step --------------------------------------------------------------------------------
    def solve(self, u: FloatArray, y: FloatArray, op: Any, f: FloatArray, metric: FloatArray,
              where: Callable[[], str], alpha: float) -> dict[str, Any]:
        """The step direction ``w`` of eq. (11) for the step size ``alpha`` and its multipliers.

        Returns
        -------
        dict
            ``w``; signed multipliers per input row (``in_signed``, ``inp.n_rows``) and
            per output row (``out_signed``); ``slack`` per output row, signed like the
            multipliers (``None`` unless the QP was infeasible and relaxed); ``kept``, the
            output rows of the final QP; ``rounds``.
        """
        self._step += 1
        my = y if self._m is None else np.asarray(self._m @ y, dtype=np.float64)
        if self.damp is not None:  # ProjectedGradient(damping < 1): the damped rows
            my = self.damp(my)
        recent = self._step - KEEP_STEPS
        # first guess: rows active in the last steps, and rows that the last step's change,
        # repeated twice, would take past a bound (only a guess: step 3 makes it exact)
        seen_out = np.fromiter((i for i, s in self._seen_out.items() if s >= recent), np.intp)
        reach = 2.0 * self._last_change if self._last_change is not None else 0.0
        near = _nearest(my, reach, self._olo, self._ohi, NEAR_EXTRA + seen_out.size)
        w_out = np.union1d(near, seen_out).astype(np.intp)
        gen_u = np.asarray(self._gen @ u, dtype=np.float64) if self._gen_index.size else np.zeros(0)
        w_in = np.fromiter((i for i, s in self._seen_in.items() if s >= recent), np.intp)
        if self._gen_index.size and self._last_u is not None:
            reach_in = 2.0 * np.asarray(abs(self._gen) @ np.abs(u - self._last_u))
            near_in = _nearest(gen_u, reach_in, self._gen_lo, self._gen_hi,
                               NEAR_EXTRA + w_in.size)
            w_in = np.union1d(w_in, near_in)
        w_in = np.unique(w_in).astype(np.intp)
        cache: dict[int, FloatArray] = {}
        relax = False
        rounds = 0
        # the warm start of each round: the last step's active sides, then the last round's
        signs = (self._sign_bounds, self._sign_in, self._sign_out)
        while True:
            rounds += 1
            if rounds > MAX_ROUNDS:  # pragma: no cover - each round adds a row
                raise SolverError(f"constraint generation did not settle in {MAX_ROUNDS} "
                                  f"rounds ({where()})")
            new = np.array([i for i in w_out.tolist() if i not in cache], dtype=np.intp)
            if new.size:
                for i, r in zip(new.tolist(), self._output_rows(op, new, where), strict=True):
                    cache[i] = r
            out_rows = (np.array([cache[i] for i in w_out.tolist()])
                        if w_out.size else np.zeros((0, self.n_inputs)))
            sol = self._solve_qp(u, my, gen_u, f, metric, out_rows, w_out, w_in, relax, alpha,
                                 signs)
            if sol is None:  # the QP on the working set is infeasible: so is the full one
                relax = True
                sol = self._solve_qp(u, my, gen_u, f, metric, out_rows, w_out, w_in, True, alpha, signs)
                if sol is None:
                    raise SolverError("the step QP and its relaxed form failed on the working "
                                      "set: no installed solver solved them, or the input "
                                      f"constraints alone are infeasible ({where()})")
            w = sol["w"]
            w_in = sol.get("w_in", w_in)  # (the structured QP holds every input row)
            if not relax:
                signs = (np.sign(sol["bounds"]), _signs(w_in, sol["in"]), _signs(w_out, sol["out"]))
            pred = my + alpha * self._predict(op, w, where)
            if relax and self.stop_when_infeasible and conflicts_beyond_floor(
                    sol, self._olo[w_out], self._ohi[w_out], alpha):
                break  # these rows cannot be met together: the error names them
            tol = 1e-9 * (1.0 + np.abs(my))
            bad_out = (pred > self._ohi + tol) | (pred < self._olo - tol)
            bad_out[w_out] = False
            if self._gen_index.size:
                nxt = np.asarray(self._gen @ (u + alpha * w), dtype=np.float64)
                tol_in = 1e-9 * (1.0 + np.abs(nxt) * self._gen_scale)
                bad_in = ((nxt - self._gen_hi) * self._gen_scale > tol_in) | (
                    (self._gen_lo - nxt) * self._gen_scale > tol_in)
                bad_in[w_in] = False
            else:
                nxt, bad_in = None, np.zeros(0, bool)
            if not bad_out.any() and not bad_in.any():
                break
            add = np.flatnonzero(bad_out)
            # the worst first: the others often follow them
            most = max(ADD_MIN, len(signs[2]) if not relax else w_out.size)
            if add.size > most:
                excess = np.maximum(pred[add] - self._ohi[add], self._olo[add] - pred[add])
                add = add[np.argsort(-excess / (1.0 + np.abs(my[add])))]
                add = spread(add, most, cache, lambda idx: self._output_rows(op, idx, where))
            add_in = worst_facets(bad_in, nxt, self._gen_lo, self._gen_hi, self._gen_scale,
                                  self._gen_unit)
            logger.debug("round %d: %d output rows (%d left out violated, %d added), %d input "
                         "rows (%d violated, %d added)", rounds, w_out.size, int(bad_out.sum()),
                         add.size, w_in.size, int(bad_in.sum()), add_in.size)
            w_out = np.union1d(w_out, add).astype(np.intp)
            w_in = np.union1d(w_in, add_in).astype(np.intp)
        self.last_rounds = rounds
        self._last_relaxed = relax
        self._last_change = np.abs(pred - my)
        self._last_u = u.copy()
        return self._record(sol, w_out, w_in, rounds, alpha)

    def _solve_qp(self, u: FloatArray, my: FloatArray, gen_u: FloatArray, f: FloatArray,
                  metric: FloatArray, out_rows: FloatArray, w_out: IntArray, w_in: IntArray,
                  relax: bool, alpha: float,
                  signs: tuple[FloatArray, dict[int, float], dict[int, float]]
                  ) -> dict[str, Any] | None:
        """The QP on the working sets (with slacks on its output rows if ``relax``), DAQP
        warm-started from ``signs`` (active sides of the bounds, input and output rows)."""
        p = self.n_inputs
        norms = np.max(np.abs(out_rows), axis=1, initial=0.0)
        s_out = np.where(norms > 0, 1.0 / np.where(norms > 0, norms, 1.0), 1.0)
        r_out = out_rows * s_out[:, None]
        lo_out = (self._olo[w_out] - my[w_out]) * (s_out / alpha)
        hi_out = (self._ohi[w_out] - my[w_out]) * (s_out / alpha)
        vlo, vhi = (self._lb - u) / alpha, (self._ub - u) / alpha

        def input_rows() -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
            """The working set's input rows, dense and scaled (only where DAQP needs them)."""
            s_in = self._gen_scale[w_in]
            r_in = self._gen[w_in].toarray() * s_in[:, None] if w_in.size else np.zeros((0, p))
            return (r_in, s_in, (self._gen_lo[w_in] - gen_u[w_in]) * (s_in / alpha),
                    (self._gen_hi[w_in] - gen_u[w_in]) * (s_in / alpha))

        if not relax:
            dual = self._dual_qp(u, f, metric, r_out, s_out, lo_out, hi_out, w_out, alpha, None)
            if isinstance(dual, dict):
                self._warm_structured(u, gen_u, alpha, vlo, vhi, dual["bounds"], dual["in"],
                                      dual["w_in"])
                return dual
            if dual == "infeasible":
                return None  # certified: the relaxed QP decides
            fast = self._structured_qp(u, gen_u, f, metric, r_out, lo_out, hi_out, w_out, w_in,
                                       alpha, vlo, vhi, signs[2])
            if fast is not None:
                fast["out"] = fast["out"] * s_out
                return fast
            r_in, s_in, lo_in, hi_in = input_rows()
            rows = np.vstack((r_in, r_out))
            lower = np.concatenate((vlo, lo_in, lo_out))
            upper = np.concatenate((vhi, hi_in, hi_out))
            start = np.concatenate((
                signs[0],
                [signs[1].get(i, 0.0) for i in w_in.tolist()],
                [signs[2].get(i, 0.0) for i in w_out.tolist()]))
            got = self._ldp_qp(f, metric, rows, lower, upper, start)
            if got is not None:
                x, lam = got
            else:
                sol = solve_dense_warm(metric, f, rows, lower, upper, p, dual_start=start)
                # (solve_dense_warm has tried DAQP cold and at its own tolerance too)
                if sol.x is None and sol.status != "infeasible":  # the other solvers
                    sol = other_solver(metric, f, rows, lower, upper, p) or sol
                if sol.x is None:  # infeasible, or no solver solves it: the relaxed QP decides
                    return None
                x, lam = sol.x, sol.multipliers
            self._warm_structured(u, gen_u, alpha, vlo, vhi, lam[:p], lam[p:p + w_in.size], w_in)
            return {"w": x, "bounds": lam[:p], "in": lam[p:p + w_in.size] * s_in,
                    "out": lam[p + w_in.size:] * s_out, "slack": None}
        dual = self._dual_qp(u, f, metric, r_out, s_out, lo_out, hi_out, w_out, alpha, self.weight)
        if isinstance(dual, dict):
            return dual
        r_in, s_in, lo_in, hi_in = input_rows()
        return relaxed_qp(metric, f, self.weight, r_out, s_out, lo_out, hi_out, r_in, s_in,
                          lo_in, hi_in, vlo, vhi)

    def _record(self, sol: dict[str, Any], w_out: IntArray, w_in: IntArray,
                rounds: int, alpha: float) -> dict[str, Any]:
        """Map the working-set multipliers to the problem's rows; remember the active sets."""
        lam_b = sol["bounds"]
        in_signed = np.zeros(self._in_rows)
        # a bound x_j <= ub_j from row a x (a = coef): the row's side is the bound's side
        # times sign(a); its multiplier lam / |a|
        for side, rows_of, coef in ((1.0, self._ub_row, self._ub_coef),
                                    (-1.0, self._lb_row, self._lb_coef)):
            act = np.flatnonzero((lam_b * side > 0.0) & (rows_of >= 0))
            if act.size:
                np.add.at(in_signed, rows_of[act], lam_b[act] * np.sign(coef[act])
                          / np.abs(coef[act]))
        if w_in.size:
            in_signed[self._gen_index[w_in]] += sol["in"]
        out_signed = np.zeros(self._n_out)
        out_signed[w_out] = sol["out"]
        slack = None
        if sol["slack"] is not None:
            slack = np.zeros(self._n_out)
            slack[w_out] = alpha * sol["slack"] * sol["slack_side"]
        # the active sets, for the next step's working sets and warm start
        step = self._step
        self._sign_bounds = np.sign(lam_b)
        self._sign_out = {}
        for i, lam in zip(w_out.tolist(), sol["out"].tolist(), strict=True):
            if lam != 0.0:
                self._seen_out[i] = step
                self._sign_out[i] = math.copysign(1.0, lam)
        self._sign_in = {}
        for i, lam in zip(w_in.tolist(), sol["in"].tolist(), strict=True):
            if lam != 0.0:
                self._seen_in[i] = step
                self._sign_in[i] = math.copysign(1.0, lam)
        recent = step - KEEP_STEPS
        self._seen_out = {i: s for i, s in self._seen_out.items() if s >= recent}
        self._seen_in = {i: s for i, s in self._seen_in.items() if s >= recent}
        return {"w": sol["w"], "in_signed": in_signed, "out_signed": out_signed,
                "slack": slack, "kept": w_out, "rounds": rounds}


class WorkingSetStep:
    """The step of a controller whose sensitivity is given by rows and products (feeder scale).

    The QP of eq. (11) solved by constraint generation on working sets of rows
    (:class:`WorkingSetQP`): exact, the same step as the QP over all rows, without the
    dense ``dy/du``.

    Parameters
    ----------
    ctrl : ProjectedGradient
        The controller.
    """

    def __init__(self, ctrl: ProjectedGradient) -> None:
        self.c = ctrl
        self.qp = WorkingSetQP(ctrl.problem, relaxation_weight=ctrl.relaxation_weight)
        self.qp.damp = ctrl.damped_row_values if ctrl.damping < 1.0 else None
        self._eye: FloatArray | None = None

    def step(self, u: FloatArray, y: FloatArray, op: Any, f: FloatArray, alpha: float) -> StepInfo:
        """Eq. (6) with the working-set QP's direction at ``(u, y)`` and its record."""
        c = self.c
        p = c.problem.n_inputs
        if c._metric_fun is not None:
            metric = c.metric(u)
        elif c._metric is not None:
            metric = c._metric.toarray() if _is_sparse(c._metric) else c._metric
        else:
            if self._eye is None:
                self._eye = np.eye(p)
            metric = self._eye
        self.qp.stop_when_infeasible = c.on_infeasible == "raise"
        res = self.qp.solve(u, y, op, f, metric, lambda: c._where(u), alpha)
        w = res["w"]
        inp, out = c.problem.input_set, c.problem.output_set
        nu = inp.row_multipliers(res["in_signed"])
        mu = out.row_multipliers(res["out_signed"]) if out is not None else np.zeros(0)
        slack = c._zero_slack
        relaxed = False
        if res["slack"] is not None and out is not None:
            slack_rows = out.row_multipliers(res["slack"])
            conflicting = conflicting_rows(c.problem, slack_rows)
            if conflicting.size and c.on_infeasible == "raise":
                raise InfeasibleStepError(infeasible_message(c.problem, u, conflicting, slack_rows),
                                          conflicting.tolist(), slack_rows[conflicting].tolist())
            if conflicting.size:
                relaxed, slack = True, slack_rows
                logger.warning("step QP infeasible at u=%s: relaxed %d output rows (largest "
                               "relaxation %.3g)", brief(u), conflicting.size, slack_rows.max())
        n_kept = int(c._out_sides[res["kept"]].sum())
        u_next = self.qp.clip_to_bounds(u + alpha * w)
        if not c._input_is_box and self.qp.input_violation(u_next) > PRIMAL_TOL * 1e-2:
            dense = c._dense
            if dense.in_matrix is None:  # the dense path's backend choice never ran
                import scipy.sparse as sps

                dense.in_matrix = sps.csr_matrix(inp.matrix)
                dense.sparse = True
            u_next = c._stay_in_input_set(u_next)
        return c._step_info(u, u_next, w, nu, mu, relaxed, slack, n_kept, alpha)
