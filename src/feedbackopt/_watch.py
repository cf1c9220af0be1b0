"""Watching a run's progress: a limit cycle or a held violation is a status, not ``max_steps``.

:class:`ProgressWatch` is fed every step of a loop (:func:`feedbackopt.simulate`, the online
runner) and ends it with

* ``"oscillating"``: the input repeats with a period of 2 to 8 steps while it still moves
  (``u_k = u_{k-P}`` to 1e-4 of the step length, for three periods in a row);
* ``"stalled"``: an output violation stays put (no 5 % decrease over 20 steps, after 30
  violated steps), or the step-size safeguard sits at its floor while the plant keeps
  disagreeing with the model, or the input is stationary (the residual within its tolerance)
  for 20 steps while a violation above the stopping rule's tolerance stays put (one below
  ``violation_tol``, which the first rule lets run on, cannot fall once the input stops);
* ``"infeasible"``: relaxed steps (``on_infeasible="relax"``) whose input is stationary while a
  violation remains: the rows cannot be met from here.

It costs nothing while the residual keeps falling: the checks run only once the residual has
not halved for 10 steps.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_PERIODS = range(2, 9)
_WINDOW = 3 * max(_PERIODS) + 2
_HELD_AFTER = 30  # violated steps before a held violation is looked at
_HELD_SPAN = 20  # steps over which a held violation must fall by 5 %


@dataclass
class Verdict:
    """Why a run should end: a status and a message."""

    status: str
    message: str


class ProgressWatch:
    """Detects limit cycles, held violations and stationary relaxed runs (see the module).

    Parameters
    ----------
    n_rows : int
        Output rows ``C y - d``.
    violation_tol : float
        Violations at or below this are met.
    adaptive : bool
        Whether the controller's step size adapts (its shrinking is given time first).
    enforces_rows : bool
        Whether each step enforces the linearized output rows (the paper's controller): only
        then is a held violation a stall (a saddle-point scheme's violations decay through its
        dual variables, slowly, by design).
    strict_tol : float, optional
        The stopping rule's violation tolerance (default ``violation_tol``): a violation above
        it held while the input is stationary is a stall.
    """

    def __init__(self, *, n_rows: int, violation_tol: float, adaptive: bool = False,
                 enforces_rows: bool = True, strict_tol: float | None = None) -> None:
        self.n_rows = n_rows
        self.strict_tol = violation_tol if strict_tol is None else strict_tol
        self._stationary_violated = 0
        self.enforces_rows = enforces_rows
        self.violation_tol = violation_tol
        self.adaptive = adaptive
        self._u: deque[FloatArray] = deque(maxlen=_WINDOW)
        self._viol: deque[float] = deque(maxlen=max(_HELD_AFTER, 2 * _HELD_SPAN))
        self._best = np.inf
        self._since_best = 0
        self._violated_run = 0
        self._stationary_relaxed = 0

    def update(self, *, step: int, u: FloatArray, violation: float, residual: float,
               residual_tol: float, relaxed: bool, at_floor: int = 0,
               scale_changed: bool = False) -> Verdict | None:
        """Feed the step that produced ``u`` (measured violation, residual); a verdict or None.

        ``u`` is the controller's state: the input, with the dual variables appended for a
        scheme that has them (its input may repeat at U's corners while its duals grow).
        """
        self._u.append(u)
        self._viol.append(violation)
        violated = violation > self.violation_tol
        self._violated_run = self._violated_run + 1 if violated else 0
        if relaxed and violated and residual <= residual_tol:
            self._stationary_relaxed += 1
            if self._stationary_relaxed >= 3:
                return Verdict("infeasible", "the relaxed step is stationary (residual "
                               f"{residual:.3g}) while an output violation of {violation:.3g} "
                               "remains: these rows cannot be met from here")
        else:
            self._stationary_relaxed = 0
        still = self.enforces_rows and residual <= residual_tol and violation > self.strict_tol
        self._stationary_violated = self._stationary_violated + 1 if still else 0
        if self._stationary_violated >= _HELD_SPAN and len(self._viol) >= _HELD_SPAN:
            first = self._viol[-_HELD_SPAN]
            if violation >= 0.95 * first:
                return Verdict("stalled", f"the input has been stationary (residual {residual:.3g}"
                               f", within its tolerance {residual_tol:.3g}) for "
                               f"{self._stationary_violated} steps while an output violation "
                               f"of {violation:.3g} stays (above the tolerance "
                               f"{self.strict_tol:.3g})")
        if at_floor >= 10 and violated:
            return Verdict("stalled", f"the step-size safeguard sat at its floor for {at_floor} "
                           f"steps while the plant disagreed with the model and a violation of "
                           f"{violation:.3g} remains")
        if residual < 0.5 * self._best:
            self._best, self._since_best = residual, 0
            return None
        self._since_best += 1
        if self._since_best < 10 or scale_changed:
            return None
        period = self._period()
        if period is not None:
            return Verdict("oscillating", f"the input repeats every {period} steps (a limit "
                           "cycle)")
        held = _HELD_AFTER if not self.adaptive else 2 * _HELD_AFTER
        if (self.enforces_rows and self._violated_run >= held
                and len(self._viol) == self._viol.maxlen):
            v = np.asarray(self._viol)
            recent, before = v[-_HELD_SPAN:], v[-2 * _HELD_SPAN:-_HELD_SPAN]
            # neither the envelope nor the floor of the violation falls (a decaying
            # oscillation, e.g. of a dynamic plant, lowers its envelope)
            # ... nor the recent window's own envelope (a violation decaying again after a
            # spike, e.g. the safeguard's trial of a larger step, is not held)
            if (recent.max() >= 0.95 * before.max() and recent.min() >= 0.95 * before.min()
                    and recent[-2:].max() >= 0.95 * recent.max()):
                return Verdict("stalled", f"an output violation has been held for "
                               f"{self._violated_run} steps (now {violation:.3g}, no 5 % "
                               f"decrease over {_HELD_SPAN} steps)")
        return None

    def _period(self) -> int | None:
        us = list(self._u)
        k = len(us)
        for period in _PERIODS:
            span = 3 * period
            if k < span + 1:
                break
            recent = np.asarray(us[-(span + 1):])
            steps = np.linalg.norm(np.diff(recent, axis=0), axis=1)
            length = float(steps.mean())
            scale = float(np.max(np.abs(recent))) if recent.size else 0.0
            if length <= 1e-9 * max(scale, 1e-300):  # not moving: not a cycle
                return None
            back = np.linalg.norm(recent[period:] - recent[:-period], axis=1)
            if float(back.max()) <= 1e-4 * length:
                return period
        return None


def describe_rows(rows_now: FloatArray, rows_before: FloatArray, predicted: FloatArray | None,
                  names: list[str], tol: float, *, limit: int = 3) -> tuple[str, list[int]]:
    """The rows that stay violated, with the measured (and predicted) change of the last step."""
    bad = np.flatnonzero(rows_now > tol)
    if bad.size == 0:
        bad = np.flatnonzero(np.maximum(rows_now, rows_before) > tol)
    order = bad[np.argsort(-np.maximum(rows_now[bad], rows_before[bad]))]
    parts = []
    for i in order[:limit]:
        label = names[i] if i < len(names) else f"row {i}"
        text = f"{label} at {rows_now[i]:+.3g} (last step moved it {rows_now[i] - rows_before[i]:+.3g}"
        if predicted is not None and np.isfinite(predicted[i]):
            text += f", the model predicted {predicted[i] - rows_before[i]:+.3g}"
        parts.append(text + ")")
    more = f" and {order.size - limit} more" if order.size > limit else ""
    return ", ".join(parts) + more, [int(i) for i in order]


def advice(status: str, *, adaptive: bool, user_sensitivity: bool) -> str:
    """What to change, for a watch's status."""
    if status == "oscillating":
        text = ("the step size is above the paper's alpha* (eq. (15)): use step_size='auto' or a "
                "smaller step_size (fo.analysis.step_size_bound estimates alpha*)")
        if adaptive:
            text = "lower step_size.initial or step_size.floor"
    elif status == "stalled":
        text = ("the plant moves differently from what the sensitivity predicts: check it with "
                "fo.analysis.check_sensitivity(plant, sensitivity, u)")
        if not adaptive:
            text = "use step_size='auto' or a smaller step_size; if that does not help, " + text
    else:
        text = "relax the limits of these rows or give the units more range"
    if user_sensitivity and status != "infeasible":
        text += " (the sensitivity is a user callable: compare it with finite differences)"
    return text


def output_row_names(plant: Any, controller: Any, n_rows: int) -> list[str]:
    """Labels of the rows ``C y <= d`` (``"v[bus 3] <= 1.05"``) from the plant's output names."""
    out = controller.problem.output_set
    names = getattr(controller.problem, "output_names", None)  # grid_problem's labels
    if not names:
        names = getattr(plant, "output_names", None)
    if callable(names):
        try:
            names = names()
        except Exception:  # noqa: BLE001 - labels are a courtesy
            names = None
    try:
        c, d = out.as_inequalities()
    except Exception:  # noqa: BLE001
        return [f"row {i}" for i in range(n_rows)]
    import scipy.sparse as sp

    csr = sp.csr_matrix(c)
    labels = []
    for i in range(n_rows):
        cols = csr.indices[csr.indptr[i]:csr.indptr[i + 1]]
        vals = csr.data[csr.indptr[i]:csr.indptr[i + 1]]
        if cols.size == 1 and vals[0] != 0:
            j = int(cols[0])
            base = names[j] if names is not None and j < len(names) else f"y[{j}]"
            sign = "<=" if vals[0] > 0 else ">="
            labels.append(f"{base} {sign} {d[i] / vals[0]:.4g}")
        else:
            labels.append(f"row {i}")
    return labels


class AccuracyPlateau:
    """Stationary to the plant's own accuracy: a residual that stopped falling and jitters.

    The residual has not halved for 20 steps and rose in at least 5 of them (noise, not a slow
    linear convergence, which falls every step), no row is violated beyond the tolerance (plus
    ten times the plant's declared accuracy), and the cost of the last 20 steps varies by at
    most 1e-9 of its size. Then the run is converged as far as the plant can tell.
    """

    def __init__(self, tol: Any, accuracy: float | None) -> None:
        self.tol, self.accuracy = tol, accuracy
        self._best, self._since_best, self._ups, self._last = np.inf, 0, 0, np.inf

    def update(self, r: float, viol: float, k: int, hist: Any, fun: Any) -> str | None:
        """Feed a step; the message of a plateau, or None."""
        self._ups += 1 if r > self._last else 0
        self._last = r
        if r < 0.5 * self._best:
            self._best, self._since_best, self._ups = r, 0, 0
            return None
        self._since_best += 1
        acc = self.accuracy or 0.0
        if self._since_best < 20 or self._ups < 5 or viol > self.tol.violation + 10 * acc:
            return None
        try:
            costs = np.array([float(fun(hist.u[i], hist.y[i])) for i in range(k - 19, k + 1)])
        except Exception:  # noqa: BLE001 - the cost's failures are reported elsewhere
            return None
        size = max(1.0, float(np.abs(costs).max()))
        spread = float(costs.max() - costs.min())
        if not (np.isfinite(spread) and spread <= 1e-9 * size):
            self._since_best = 0  # look again after another 20 steps
            return None
        what = (f"the engine's accuracy ({acc:g} in output units)" if self.accuracy
                else "the plant's numerical noise")
        return (f"the residual has stopped falling at about {r:.3g} (above {self.tol.residual:.3g}, "
                f"{self.tol.describe()}) "
                f"and jitters with {what}; over the last 20 steps the cost varied by {spread:.3g} "
                f"({spread / size:.1g} relative), output violation {viol:.3g}")
