"""The accelerated solvers of the working-set step QP (:mod:`.working_set`), as a mixin.

Tried in turn before DAQP on the working set as it is: the polygon dual
(:mod:`feedbackopt._qp.polygon_dual`), the structured QP in the reduced space of the
capability polygons (:mod:`feedbackopt._qp.structured`) and the warm active-set LDP
(:mod:`feedbackopt._qp.ldp`). Each applies only with the identity metric and enough inputs,
verifies its answer, and backs off after an attempt with no answer. Their switches and
thresholds are the constants of :mod:`.working_set`.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..._qp import DUAL_TOL, PRIMAL_TOL, verify_solution

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

logger = logging.getLogger(__name__.replace("_accelerated", "working_set"))


class AcceleratedQPs:
    """The accelerated working-set QPs of :class:`.working_set.WorkingSetQP` (its state:
    ``_dual``, ``_structured``, ``_step``, back-off counters, ...)."""

    n_inputs: int
    _step: int
    _gen_index: Any
    _gen: Any
    _gen_scale: FloatArray
    _gen_lo: FloatArray
    _gen_hi: FloatArray
    _dual: Any
    _structured: Any
    _pending_warm: Any
    _last_relaxed: bool
    _metric_checked: Any
    _metric_is_eye: bool
    _struct_next: int
    _struct_backoff: int
    _ldp_next: int
    _ldp_backoff: int
    last_rounds: int

    def _dual_qp(self, u: FloatArray, f: FloatArray, metric: FloatArray, r_out: FloatArray,
                 s_out: FloatArray, lo_out: FloatArray, hi_out: FloatArray, w_out: IntArray,
                 alpha: float, weight: float | None) -> dict[str, Any] | str | None:
        """The working-set QP (relaxed with ``weight``) by :class:`PolygonDualStep` where it
        applies; its answer, ``"infeasible"`` (certified) or None."""
        from . import working_set as ws

        if (ws.POLYGON_DUAL and self._gen_index.size and self.n_inputs >= ws.POLYGON_DUAL_MIN_INPUTS
                and self._identity(metric)):
            return self._dual.solve(self._step, u, f, r_out, s_out, lo_out, hi_out, w_out, alpha,
                                    weight=weight)
        return None

    def _identity(self, metric: FloatArray) -> bool:
        """Whether the metric is the identity (checked once per metric object)."""
        if metric is not self._metric_checked:
            self._metric_checked = metric
            self._metric_is_eye = bool(np.array_equal(metric, np.eye(self.n_inputs)))
        return self._metric_is_eye

    def _ldp_qp(self, f: FloatArray, metric: FloatArray, rows: FloatArray, lower: FloatArray,
                upper: FloatArray, start: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """The working-set QP (identity metric) by the warm active-set LDP
        (:func:`feedbackopt._qp.ldp.ldp_active_set`), verified; ``(x, signed multipliers)``
        or None (then DAQP; an attempt with no answer backs off 1, 2, 4, ... steps)."""
        from . import working_set as ws

        p = self.n_inputs
        if (not ws.LDP or p < ws.LDP_MIN_INPUTS or self._step < self._ldp_next or not np.any(start)
                or not self._identity(metric)):
            return None
        from ..._qp.ldp import ldp_active_set

        sb, sr = start[:p].copy(), start[p:].copy()
        got = ldp_active_set(f, lower[:p], upper[:p], rows, lower[p:], upper[p:], sb, sr,
                             max_iter=ws.LDP_MAX_ITER)
        if got is not None:
            lam = np.concatenate((got[1], got[2]))
            res = verify_solution(metric, f, rows, lower, upper, got[0], lam, p)
            if res[0] <= PRIMAL_TOL and res[1] <= DUAL_TOL and res[2] <= DUAL_TOL:
                self._ldp_backoff = 1
                return got[0], lam
        self._ldp_next = self._step + self._ldp_backoff
        self._ldp_backoff = min(2 * self._ldp_backoff, ws.STRUCTURED_BACKOFF_MAX)
        return None

    def _structured_qp(self, u: FloatArray, gen_u: FloatArray, f: FloatArray, metric: FloatArray,
                       r_out: FloatArray, lo_out: FloatArray, hi_out: FloatArray,
                       w_out: IntArray, w_in: IntArray, alpha: float, vlo: FloatArray,
                       vhi: FloatArray, sign_out: dict[int, float]) -> dict[str, Any] | None:
        """The working-set QP by :class:`feedbackopt._qp.structured.SeparableQP` (all input
        rows, the output rows of the working set), or None where it does not apply (a
        metric other than the identity, input rows that are not 2-D polygons) or gives no
        verified answer: then DAQP solves the QP as it is."""
        from . import working_set as ws

        if (not (ws.STRUCTURED and self._gen_index.size) or self._structured is False
                or self.n_inputs < ws.STRUCTURED_MIN_INPUTS):
            return None
        if not self._identity(metric):
            return None
        if self._step <= 1:  # cold: DAQP (a good guess of the faces is what this one lacks)
            return None
        if self._last_relaxed:  # the last step's QP was infeasible: this one likely too, and
            return None  # the structured solver proves that no faster than DAQP
        if self._step < self._struct_next or self.last_rounds > ws.STRUCTURED_MAX_ROUNDS:
            return None  # backing off after failed attempts (see below); or not settled
        if self._structured is None:
            from ..._qp.structured import SeparableQP

            try:
                self._structured = SeparableQP(
                    self.n_inputs, sp.diags(self._gen_scale) @ self._gen)
            except ValueError:
                self._structured = False
                return None
            if self._pending_warm is not None:  # DAQP's last answer: the first faces
                self._structured.warm_start(*self._pending_warm)
                self._pending_warm = None
        sq = self._structured
        s_g = self._gen_scale
        lo_g = (self._gen_lo - gen_u) * (s_g / alpha)
        hi_g = (self._gen_hi - gen_u) * (s_g / alpha)
        start = np.array([sign_out.get(i, 0.0) for i in w_out.tolist()])
        try:
            sol = sq.solve(f, vlo, vhi, lo_g, hi_g, r_out, lo_out, hi_out, rows_start=start)
        except (ArithmeticError, ValueError, IndexError, np.linalg.LinAlgError) as exc:
            # an accelerator only: DAQP solves this step and the later ones
            logger.warning("the structured step QP failed (%s: %s); DAQP on the working set "
                           "from now on", type(exc).__name__, exc)
            self._structured = False
            return None
        # an attempt that gave no answer costs DAQP's work on top of its own: leave the rest
        # of this step and the next 1, 2, 4, ... (at most STRUCTURED_BACKOFF_MAX) steps to
        # DAQP; an answer resets that
        if sol is None:
            self._struct_next = self._step + self._struct_backoff
            self._struct_backoff = min(2 * self._struct_backoff, ws.STRUCTURED_BACKOFF_MAX)
            return None
        self._struct_backoff = 1
        act = np.union1d(w_in, np.flatnonzero(sol.lam_gen)).astype(np.intp)
        return {"w": sol.x, "bounds": sol.lam_bounds, "in": sol.lam_gen[act] * s_g[act],
                "out": sol.lam_rows, "slack": None, "w_in": act}

    def _warm_structured(self, u: FloatArray, gen_u: FloatArray, alpha: float, vlo: FloatArray,
                         vhi: FloatArray, lam_b: FloatArray, lam_in: FloatArray,
                         w_in: IntArray) -> None:
        """Hand DAQP's active set to the structured solver (its faces for the next step;
        kept for it until it is built)."""
        from . import working_set as ws

        sq = self._structured
        if not ws.STRUCTURED or sq is False or self.n_inputs < ws.STRUCTURED_MIN_INPUTS:
            return
        s_g = self._gen_scale
        lam_g = np.zeros(s_g.size)
        lam_g[w_in] = lam_in
        warm = (vlo, vhi, (self._gen_lo - gen_u) * (s_g / alpha),
                (self._gen_hi - gen_u) * (s_g / alpha), lam_b, lam_g)
        if sq is None:
            self._pending_warm = warm
        else:
            sq.warm_start(*warm)
