"""The step-size safeguard of :class:`~feedbackopt.ProjectedGradient`: ``step_size="auto"``.

The paper's guarantees (Lemma 5, Theorem 3) need ``alpha < alpha*`` of eq. (15),
``alpha* = 2 lambda_min(G) / (L + xi sum_i l_i)``, a bound built from Lipschitz constants
nobody knows for a real plant. Above it the loop can cycle or hold a violation for ever.
The safeguard measures instead of assuming. After each step it compares what the step's QP
predicted with what the plant then showed:

* **V decrease (eq. (10)).** ``V(u) = Phi(u, y) + xi sum_i max(0, C_i y - d_i)`` with ``y``
  the measurement and ``xi`` twice the largest output multiplier of the last 10 steps
  (Lemma 5 needs ``xi >= mu_i``; the recent ones, so that the large multipliers of a start
  far from Y do not make the test blind to everything but the violation). The QP
  predicts, to first order, ``dV_pred = grad Phi~ . du - xi beta
  sum_i max(0, C_i y - d_i) <= 0`` (the proof of Lemma 5, eq. (12)-(13)). The step is
  *agreeing* if the measured change satisfies the sufficient-decrease test
  ``dV <= eta dV_pred + noise``.
* **Violation decrease.** When rows are violated, the QP predicts that their sum falls by the
  fraction ``beta`` (see below); a measured sum that falls by less than ``eta beta`` of it,
  or grows, disagrees.
* **Output prediction.** A row the step predicted to meet (``C_i (y + J du) <= d_i``) must not
  come out violated by more than ``kappa`` times the largest predicted row change (plus the
  dead zone): an error of the model that makes a violation disagrees; one that keeps the row
  met does not (nor does a violated row corrected by more than predicted).

A disagreeing step shrinks the scale ``s`` of the step by ``shrink``; ``patience``
agreeing steps in a row grow it by ``grow``, up to 1 (past it for a cost without curvature,
see below). The scale multiplies both parts of the step: ``alpha = s alpha_0`` for the
gradient part, and ``beta = s`` for the correction of a violated row. The latter matters:
the QP's row ``C(y + alpha J w) <= d`` asks a violated row to be corrected *in one step
whatever alpha is*, so a smaller alpha alone cannot damp a violation that the linearization
over-corrects (the cycles of a transformer loading seen on SimBench nets); the damped row
``C(y + alpha J w) <= d + (1 - beta) max(0, C y - d)`` corrects the fraction ``beta`` per
step. With ``beta > 0`` a fixed point (``w = 0``) still needs ``C y <= d``,
so fixed points stay the KKT points of Theorem 3.

A step QP that is infeasible (no input in U meets a violated row's linearization) is solved
again with the fraction ``beta`` halved, down to the floor, before the step is called
infeasible: a fraction of a violation is reachable wherever the rows can move at all. Before
a halving would push a conflicting row's ask under the numerical floor (where it would count
as met), the rows are checked alone (:func:`~feedbackopt.controllers.steps.relaxed.
unmovable_rows`): one that no input in U brings to its bound is infeasible at once.

The scale never falls below ``floor`` silently: a step at the floor that still disagrees is
counted (:attr:`AdaptiveStepSize.at_floor`), and :func:`feedbackopt.simulate` ends the run
with status ``"stalled"`` once that persists, naming the rows and the measured against the
predicted change (a wrong sensitivity is the usual cause).

The first step size ``alpha_0`` comes from the model, before the plant is touched: the
curvature ``L^`` of ``u -> Phi(u, y + J (u - u_0))`` along the first gradient direction
(two gradient evaluations), ``alpha_0 = 1 / L^`` (the classic safe step of an ``L``-smooth
cost, half of Lemma 5's bound without output terms); for a cost with no curvature along that
direction, the step that moves a tenth of the input set's diameter. That step is a guess, not a
bound, so for such a cost the scale may grow past 1 while steps agree (up to ``1e3``): on a
linear cost (a curtailment price) the projected gradient slides along a face of nearly equal
marginal costs at a speed proportional to alpha, and a capped alpha crawls there for thousands
of steps (a SimBench MV net at a linear curtailment cost against pandapower's AC OPF:
``benchmarks/bench_opf_reference.py``, docs/opf_reference.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._validation import check_positive
from ..errors import InfeasibleStepError, InvalidArgumentError, InvalidTypeError
from .steps.relaxed import unmovable_rows

FloatArray = NDArray[np.float64]

__all__ = ["AdaptiveStepSize", "as_step_size"]

#: How far past alpha_0 the scale may grow when alpha_0 is the input set's guess (no curvature)
FLAT_COST_SCALE_LIMIT = 1e3


def _number(value: Any, name: str, *, low: float, high: float, low_open: bool = True,
            high_open: bool = False, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidTypeError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    x = float(value)
    bad_low = x <= low if low_open else x < low
    bad_high = x >= high if high_open else x > high
    if not math.isfinite(x) or bad_low or bad_high:
        lo = "(" if low_open else "["
        hi = ")" if high_open else "]"
        raise InvalidArgumentError(f"{name} must be in {lo}{low:g}, {high:g}{hi}, got {value!r}")
    return x


@dataclass
class AdaptiveStepSize:
    """The safeguarded step size (``ProjectedGradient(problem, step_size="auto")``).

    Parameters
    ----------
    initial : float, optional
        alpha_0 > 0, the largest step size; default from the model's curvature at the first
        step (see the module's notes).
    floor : float
        Smallest scale ``s = alpha / alpha_0`` in (0, 1]; default 1e-3.
    shrink : float
        Factor in (0, 1) applied to ``s`` after a disagreeing step; default 0.5.
    grow : float
        Factor > 1 applied after ``patience`` agreeing steps in a row; default 1.25.
    patience : int
        Agreeing steps in a row before ``s`` grows; default 5.
    eta : float
        Sufficient-decrease fraction in (0, 1) of the V and violation tests; default 0.1.
    kappa : float
        Largest relative error of the predicted output change, > 0; default 0.5.
    dead_zone : float
        Output-row violations up to this size (output units) count as met in V and in the
        violation test; default 1e-5. The steps still correct them (the run converges only
        below ``simulate``'s violation tolerance): the dead zone keeps the safeguard from
        shrinking alpha over the second-order error of a step along a curved limit (a
        transformer's loading circle), which holds a violation of about
        ``|du|^2 / (2 R beta)`` however small alpha gets, while a smaller alpha only slows
        the motion along the limit (SimBench rows stalled at 4e-6 with 1e-6).
    metric : {"curvature", "identity"}
        Without a ``metric`` given to the controller: ``"curvature"`` uses a diagonal
        metric from the model's curvature at the first step (see :func:`_curvature_metric`),
        ``"identity"`` (default) keeps G = I (on SimBench nets the curvature metric enlarges the
        reactive-power steps that drive transformer loadings nonlinearly).

    Notes
    -----
    The rule and its reasoning are in :mod:`feedbackopt.controllers.step_size`. A float
    ``step_size`` keeps the paper's constant alpha.
    """

    initial: float | None = None
    floor: float = 1e-3
    shrink: float = 0.5
    grow: float = 1.25
    patience: int = 5
    eta: float = 0.1
    kappa: float = 0.5
    dead_zone: float = 1e-5
    metric: str = "identity"
    # state
    scale: float = field(default=1.0, init=False)
    beta_scale: float = field(default=1.0, init=False)
    _scale_cap: float = field(default=1.0, init=False, repr=False)
    _scale_limit: float = field(default=1.0, init=False, repr=False)
    _beta_scale_cap: float = field(default=1.0, init=False, repr=False)
    _scale_held: int = field(default=0, init=False, repr=False)
    _beta_scale_held: int = field(default=0, init=False, repr=False)
    alpha0: float | None = field(default=None, init=False)
    at_floor: int = field(default=0, init=False)
    n_shrunk: int = field(default=0, init=False)
    _agree_run: int = field(default=0, init=False, repr=False)
    _xi: float = field(default=0.0, init=False, repr=False)
    _mu_recent: list[float] = field(default_factory=list, init=False, repr=False)
    _pending: tuple[Any, ...] | None = field(default=None, init=False, repr=False)
    last_reason: str = field(default="", init=False)

    def __post_init__(self) -> None:
        self.initial = _number(self.initial, "step_size.initial", low=0.0, high=math.inf,
                               high_open=True, allow_none=True)
        self.floor = float(_number(self.floor, "step_size.floor", low=0.0, high=1.0))  # type: ignore[arg-type]
        self.shrink = float(_number(self.shrink, "step_size.shrink", low=0.0, high=1.0,  # type: ignore[arg-type]
                                    high_open=True))
        self.grow = float(_number(self.grow, "step_size.grow", low=1.0, high=100.0))  # type: ignore[arg-type]
        if isinstance(self.patience, bool) or not isinstance(self.patience, (int, np.integer)) \
                or self.patience < 1:
            raise InvalidArgumentError(f"step_size.patience must be an integer >= 1, got {self.patience!r}")
        self.eta = float(_number(self.eta, "step_size.eta", low=0.0, high=1.0, high_open=True))  # type: ignore[arg-type]
        self.kappa = float(_number(self.kappa, "step_size.kappa", low=0.0, high=math.inf,  # type: ignore[arg-type]
                                   high_open=True))
        self.dead_zone = float(_number(self.dead_zone, "step_size.dead_zone", low=0.0,  # type: ignore[arg-type]
                                       high=math.inf, low_open=False, high_open=True))
        if self.metric not in ("curvature", "identity"):
            raise InvalidArgumentError(
                f"step_size.metric must be 'curvature' or 'identity', got {self.metric!r}")
        self.reset()

    # -- state ------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the run: scale 1, alpha_0 re-estimated at the next first step."""
        self.scale = self.beta_scale = 1.0
        self._scale_cap = self._beta_scale_cap = 1.0
        self._scale_limit = 1.0  # FLAT_COST_SCALE_LIMIT when alpha_0 is the set's guess
        self._scale_held = self._beta_scale_held = 0
        self.alpha0 = self.initial
        self.at_floor = 0
        self.n_shrunk = 0
        self._agree_run = 0
        self._xi = 0.0
        self._mu_recent = []
        self._pending = None
        self.last_reason = ""

    @property
    def alpha(self) -> float:
        """The step size of the next step (``scale * alpha_0``); NaN before the first."""
        return math.nan if self.alpha0 is None else self.scale * self.alpha0

    @property
    def beta(self) -> float:
        """The fraction of a row's violation the next step corrects."""
        return self.beta_scale

    # -- the first step size ----------------------------------------------------------------------
    def start(self, *, f: FloatArray, direction: FloatArray, gradient: Any, diameter: float) -> float:
        """Set alpha_0 from the model's curvature along ``direction`` (``-G^-1 f``).

        Parameters
        ----------
        f : ndarray (p,)
            ``grad Phi~(u)`` at the start (the QP's linear term).
        direction : ndarray (p,)
            ``-G^-1 f``.
        gradient : callable
            ``gradient(t) -> grad Phi~`` at ``u + t direction`` with the output predicted by
            the sensitivity.
        diameter : float
            Diameter of the input set's bounding box (inf if unbounded).
        """
        if self.alpha0 is not None:
            return self.alpha0
        norm = float(np.linalg.norm(direction))
        alpha0 = math.nan
        if norm > 0 and math.isfinite(norm):
            # probe a step of about 1e-3 of the set (or of the gradient) along the direction
            length = 1e-3 * (diameter if math.isfinite(diameter) and diameter > 0 else norm)
            t = length / norm
            try:
                f2 = np.asarray(gradient(t), dtype=np.float64)
                curv = float((f2 - f) @ direction) / (t * norm * norm)
            except Exception:  # noqa: BLE001 - a probe that fails falls back to the set's scale
                curv = math.nan
            if math.isfinite(curv) and curv > 1e-12 * float(np.linalg.norm(f)) / max(norm, 1e-300):
                alpha0 = 1.0 / curv
            elif math.isfinite(diameter) and diameter > 0:
                alpha0 = 0.1 * diameter / norm
                self._scale_limit = FLAT_COST_SCALE_LIMIT  # a guess, not a bound: may grow
        if not (math.isfinite(alpha0) and alpha0 > 0):
            alpha0 = 1.0
        self.alpha0 = alpha0
        return alpha0

    # -- after a step -----------------------------------------------------------------------------
    def predicted(self, *, v_start: float, dv_pred: float, viol_sum: float, beta: float,
                  rows_now: FloatArray | None, rows_pred: FloatArray | None,
                  mu_max: float) -> None:
        """Keep the step's prediction until the next measurement arrives."""
        self._mu_recent.append(mu_max)
        del self._mu_recent[:-10]
        self._xi = 2.0 * max(self._mu_recent)
        self._pending = (v_start, dv_pred, viol_sum, beta, rows_now, rows_pred)

    @property
    def xi(self) -> float:
        """The V function's multiplier bound xi (twice the largest multiplier of the last 10 steps)."""
        return self._xi

    def judge(self, *, v_new: float, viol_sum_new: float, rows_new: FloatArray | None,
              noise: float) -> bool:
        """Compare the measurement after a step with its prediction; adapt the scale.

        Returns whether the step agreed. ``noise`` is an absolute allowance on V (the
        engine's accuracy, scaled).
        """
        if self._pending is None:
            return True
        v0, dv_pred, viol0, beta, rows_now, rows_pred = self._pending
        self._pending = None
        reasons = []
        dv = v_new - v0
        # sufficient decrease: eta of a predicted decrease; a predicted increase (the step pays
        # cost for feasibility inside the dead zone) may come out up to 2 - eta times as large
        if not dv <= dv_pred + (1.0 - self.eta) * abs(dv_pred) + noise:
            reasons.append(f"V changed by {dv:.3g}, predicted {dv_pred:.3g}")
        vnoise = 1e-12 + 1e-6 * viol0
        if viol0 > vnoise and not viol_sum_new <= viol0 * (1.0 - self.eta * beta) + vnoise:
            reasons.append(f"violation {viol0:.3g} -> {viol_sum_new:.3g}, predicted "
                           f"{viol0 * (1 - beta):.3g}")
        if rows_now is not None and rows_pred is not None and rows_new is not None:
            # an output error matters where it makes a violation the model did not predict:
            # the measured excess over the bound beyond the predicted one
            change = rows_pred - rows_now
            big = float(np.max(np.abs(change), initial=0.0))
            excess = np.maximum(rows_new - self.dead_zone, 0.0) - np.maximum(rows_pred, 0.0)
            i = int(np.argmax(excess)) if excess.size else 0
            if excess.size and excess[i] > self.kappa * big + 1e-9:
                reasons.append(f"output row moved {rows_new[i] - rows_now[i]:+.3g}, "
                               f"predicted {change[i]:+.3g}")
        if reasons:
            self.last_reason = "; ".join(reasons)
            self._agree_run = 0
            rows_failed = len(reasons) > 1 or not reasons[0].startswith("V ")
            shrunk = self._shrink("scale")
            if rows_failed:
                shrunk = self._shrink("beta_scale") or shrunk
            if not shrunk:
                self.at_floor += 1
            return False
        self.at_floor = 0
        self._agree_run += 1
        if self._agree_run >= self.patience:
            self._agree_run = 0
            self._grow("scale")
            self._grow("beta_scale")
        return True

    def on_cycle(self) -> bool:
        """A limit cycle that :func:`feedbackopt.simulate`'s watch found: alpha and beta shrink
        as after a disagreeing step (capped below where the loop cycled); False at the floor,
        where the run then ends ``oscillating``.

        Returns
        -------
        bool
            Whether the scale shrank.
        """
        self.last_reason = "the input repeats (a limit cycle)"
        self._agree_run = 0
        shrunk = self._shrink("scale")
        return self._shrink("beta_scale") or shrunk

    def _shrink(self, name: str) -> bool:
        """Shrink a scale (and cap its regrowth below where it failed); False at the floor."""
        now = getattr(self, name)
        cap = f"_{name}_cap"
        setattr(self, cap, min(getattr(self, cap), max(self.floor, 0.7 * now)))
        if now <= self.floor:
            return False
        setattr(self, name, max(self.floor, now * self.shrink))
        self.n_shrunk += 1
        return True

    def _grow(self, name: str) -> None:
        """Grow a scale toward its cap; the cap itself rises after a long agreeing stretch."""
        now = getattr(self, name)
        cap = f"_{name}_cap"
        ceiling = getattr(self, cap)
        if now < ceiling:
            setattr(self, name, min(ceiling, now * self.grow))
        else:
            held = f"_{name}_held"
            setattr(self, held, getattr(self, held) + 1)
            if getattr(self, held) >= 4:
                setattr(self, held, 0)
                limit = self._scale_limit if name == "scale" else 1.0  # beta is a fraction
                setattr(self, cap, min(limit, ceiling * self.grow))


def as_step_size(step_size: Any) -> float | AdaptiveStepSize:
    """``step_size`` as a positive float or an :class:`AdaptiveStepSize` (naming it if bad).

    Parameters
    ----------
    step_size : float, "auto" or AdaptiveStepSize
        A constant alpha > 0, ``"auto"`` (a fresh :class:`AdaptiveStepSize` with its
        defaults) or a configured safeguard.

    Returns
    -------
    float or AdaptiveStepSize

    Raises
    ------
    InvalidTypeError, InvalidArgumentError
        Naming ``step_size``: another string (a number given as text is called so), not a
        number, or not finite and > 0.
    """
    if isinstance(step_size, AdaptiveStepSize):
        return step_size
    if isinstance(step_size, str):
        if step_size == "auto":
            return AdaptiveStepSize()
        raise InvalidTypeError(
            f"step_size must be a real number or 'auto', got the string {step_size!r}"
            + (" (give the number itself, not a string)" if _is_number_text(step_size) else ""))
    return check_positive(step_size, "step_size")


def _is_number_text(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _diameter(input_set: Any) -> float:
    try:
        lo, hi = input_set.bounding_box()
        span = np.asarray(hi, dtype=np.float64) - np.asarray(lo, dtype=np.float64)
        span = span[np.isfinite(span)]
        return float(np.linalg.norm(span)) if span.size else math.inf
    except Exception:  # noqa: BLE001 - no box: the probe falls back to the gradient's size
        return math.inf


def _apply(jac: Any, du: FloatArray) -> FloatArray:
    """``J du`` for a matrix, a sparse matrix or a sensitivity operator."""
    matvec = getattr(jac, "matvec", None)
    if callable(matvec) and not isinstance(jac, np.ndarray) and not hasattr(jac, "tocsr"):
        return np.asarray(matvec(du), dtype=np.float64).ravel()
    return np.asarray(jac @ du, dtype=np.float64).ravel()


def _curvature_metric(ctrl: Any, u: FloatArray, y: FloatArray, jac: Any, f: FloatArray) -> None:
    """A diagonal metric ``G = diag(h)`` from the model's curvature of ``Phi~`` at the start.

    ``h_i`` estimates the diagonal of ``grad^2 Phi~`` by two probes ``f(u + t d) - f(u)`` along
    random sign vectors ``d`` scaled by the input set's box (exact for a separable cost,
    such as a grid's set-point cost), with the output predicted by the sensitivity. Entries
    are clipped to ``[1e-3, 1] * max h`` (non-convex or flat directions get the smallest), so
    that ``G`` is SPD and its condition number at most 1e3. The paper's guarantees hold for
    any SPD metric (Lemma 5 with ``lambda_min(G)``); the metric only equalizes the cost's
    curvature across inputs, so one step size suits them all. Skipped (identity) above
    2000 inputs, where a dense metric would cost the step more than it saves.
    """
    p = u.size
    if p > 2000:
        return
    try:
        lo, hi = ctrl.problem.input_set.bounding_box()
        width = np.asarray(hi, dtype=np.float64) - np.asarray(lo, dtype=np.float64)
    except Exception:  # noqa: BLE001
        width = np.ones(p)
    width = np.where(np.isfinite(width) & (width > 0), width, 1.0)
    rng = np.random.default_rng(12345)
    est = np.zeros(p)
    for _ in range(2):
        d = rng.choice([-1.0, 1.0], size=p) * width * 1e-4
        y2 = y + _apply(jac, d)
        try:
            f2 = np.asarray(ctrl.cost_gradient(u + d, y2, jac), dtype=np.float64)
        except Exception:  # noqa: BLE001 - a probe that fails leaves the identity
            return
        est += (f2 - f) / d / 2.0
    if not np.all(np.isfinite(est)):
        return
    top = float(est.max())
    if not top > 0:
        return
    h = np.clip(est, 1e-3 * top, top)
    ctrl._metric = np.diag(h)
    ctrl._metric_auto = True


def guarded_step(ctrl: Any, u_in: Any, y_in: Any) -> Any:
    """One step of ``ProjectedGradient`` under the safeguard ``ctrl.safeguard``.

    Judges the previous step from the measurement ``(u, y)`` it led to, sets this step's
    alpha and damping beta, takes the step on whichever strategy is bound, and keeps its
    prediction (V, violation, output rows) for the next call.
    """
    guard: AdaptiveStepSize = ctrl.safeguard
    u, y = ctrl._step_inputs(u_in, y_in)
    problem = ctrl.problem
    has_rows = problem.n_output_constraints > 0
    rows_now = ctrl.output_row_values(y) if has_rows else None
    # violations below the dead zone (output units) are met: V and the violation test ignore them
    viol = float(np.maximum(rows_now - guard.dead_zone, 0.0).sum()) if rows_now is not None else 0.0
    phi = float(problem.cost.fun(u, y))
    if guard._pending is not None:
        v_new = phi + guard.xi * viol  # the xi the prediction used
        noise = 1e-9 * (abs(guard._pending[0]) + abs(v_new)) + 1e-12
        guard.judge(v_new=v_new, viol_sum_new=viol, rows_new=rows_now, noise=noise)
    jac = ctrl.sensitivity(u)
    f = ctrl.cost_gradient(u, y, jac)
    if guard.alpha0 is None:
        ctrl._first_gradient = f
        if not ctrl._metric_given and guard.metric == "curvature":
            _curvature_metric(ctrl, u, y, jac, f)
        g = ctrl.metric(u)
        direction = -np.linalg.solve(np.asarray(g.toarray() if hasattr(g, "toarray") else g), f) \
            if ctrl._metric is not None else -f

        def gradient(t: float) -> FloatArray:
            du = t * direction
            y2 = y + _apply(jac, du)
            return np.asarray(ctrl.cost_gradient(u + du, y2, jac), dtype=np.float64)

        guard.start(f=f, direction=direction, gradient=gradient,
                    diameter=_diameter(problem.input_set))
    alpha = guard.alpha
    damping = ctrl._damping_user * guard.beta
    if (damping == 1.0) != (ctrl.damping == 1.0) and ctrl._compiled is not None:
        ctrl._leave_compiled_step()  # the lean call has no damping: bind the form again
    ctrl.damping = damping
    if ctrl._working is not None:
        ctrl._working.qp.damp = ctrl.damped_row_values if damping < 1.0 else None
    ctrl.step_size = alpha
    while True:
        try:
            if ctrl._compiled is not None:
                info = ctrl._compiled.step(u, y, alpha, jac=jac)
            else:
                ctrl._step_index += 1
                info = ctrl._project(u, y, jac, f, alpha)
            break
        except InfeasibleStepError as exc:
            # the damped rows ask for a smaller fraction of the violation: always reachable
            # for a small enough beta unless no input in U moves the rows at all
            hidden = unmovable_rows(problem, u, exc, rows_now, jac, beta=guard.beta,
                                    shrink=guard.shrink)
            if hidden is not None:
                raise hidden from exc
            if not guard._shrink("beta_scale"):
                raise
            guard.last_reason = "the step QP was infeasible: a smaller fraction of the violation"
            if ctrl._compiled is not None:
                ctrl._leave_compiled_step()
            ctrl.damping = ctrl._damping_user * guard.beta
            if ctrl._working is not None:
                ctrl._working.qp.damp = ctrl.damped_row_values
    du = info.u_next - u
    dv_pred = float(f @ du)
    rows_pred = None
    if rows_now is not None:
        dy = _apply(jac, du)
        rows_pred = ctrl.output_row_values(y + dy)
    mu = info.output_multipliers
    mu_max = float(np.max(mu, initial=0.0)) if mu.size else 0.0
    xi = 2.0 * max(guard._mu_recent[-9:] + [mu_max])
    beta = guard.beta
    guard.predicted(v_start=phi + xi * viol, dv_pred=dv_pred - xi * beta * viol, viol_sum=viol,
                    beta=beta, rows_now=rows_now, rows_pred=rows_pred, mu_max=mu_max)
    return info
