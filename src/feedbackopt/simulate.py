"""The closed loop: plant -> measurement -> controller -> input -> plant.

:func:`simulate` is a short loop over small named steps (measure, step, check the input,
record, stop?). Every failure during a run ends it with a status (see
:class:`~feedbackopt.result.Result`); the record up to the last completed step is kept and
the exception is attached. Nothing non-finite or mis-shaped is sent to the plant.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._diagnose import _diagnose_models
from ._history import _History
from ._text import entry_names, plural, short_vector
from ._threads import check_blas_threads, limit_blas_threads
from ._tolerance import Tolerance, _plant_accuracy
from ._validation import as_vector, check_int, worst_row
from ._watch import AccuracyPlateau, ProgressWatch, advice, describe_rows, output_row_names
from .controllers.base import Controller, StepInfo
from .errors import (
    InfeasibleStepError,
    InvalidArgumentError,
    InvalidTypeError,
    MissingSensitivityError,
    ModelError,
    PlantError,
    ShapeError,
    SolverError,
)
from .result import FAILURE_STATUSES, Result, Status
from .sensitivity_check import library_sensitivity

FloatArray = NDArray[np.float64]
Callback = Callable[[int, FloatArray, FloatArray, StepInfo], Any]

logger = logging.getLogger(__name__)

__all__ = ["Result", "Tolerance", "simulate"]


class _RunEnd(Exception):  # noqa: N818 - internal control flow, not an error
    """Ends the loop with a status; raised by the named steps, caught by the loop."""

    def __init__(self, status: Status, message: str, error: BaseException | None = None) -> None:
        super().__init__(message)
        self.status, self.message, self.error = status, message, error


# -- the steps ------------------------------------------------------------------------------------
def _plant_name(plant: Any) -> str:
    return type(plant).__name__


def _at(step: int) -> str:
    return "at u0 (step 0)" if step == 0 else f"at step {step}"


def _measure(plant: Any, u: FloatArray, n: int, step: int) -> FloatArray:
    """``plant.apply(u)`` as a float vector of shape (n,); any failure is a plant_error."""
    try:
        y = np.asarray(plant.apply(u), dtype=np.float64)
    except Exception as exc:  # noqa: BLE001 - any plant failure is a status
        raise _RunEnd("plant_error", f"the plant ({_plant_name(plant)}) failed {_at(step)}: "
                      f"{type(exc).__name__}: {exc}", exc) from exc
    if y.shape != (n,):
        err = PlantError(f"{_plant_name(plant)}.apply(u) must return shape ({n},), got shape "
                         f"{y.shape} {_at(step)}")
        raise _RunEnd("plant_error", str(err), err)
    return y


_add = np.add.reduce


def _all_finite(v: FloatArray) -> bool:
    """True if every entry is finite (the sum is enough unless it overflowed past 1.8e308)."""
    return math.isfinite(_add(v)) or bool(np.isfinite(v).all())


def _observe(controller: Controller, u: FloatArray, y: FloatArray, step: int) -> None:
    try:
        controller.observe(u, y)
    except Exception as exc:  # noqa: BLE001 - a learning model that fails is a model error
        err = exc if isinstance(exc, ModelError) else ModelError(
            f"the sensitivity model's observe(u, y) failed at step {step}: "
            f"{type(exc).__name__}: {exc}", culprit="sensitivity.observe")
        raise _RunEnd("model_error", str(err), err) from exc


def _controller_step(controller: Controller, u: FloatArray, y: FloatArray, j: int) -> StepInfo:
    """One controller step; its failures become infeasible / model_error / solver_error."""
    step = j + 1
    try:
        return controller.step(u, y)
    except InfeasibleStepError as exc:
        hint = ""
        if not _sensitivity_is_plant(controller):
            hint = (" If the rows should be reachable, the sensitivity (a user callable or "
                    "matrix) may be wrong: check it with fo.analysis.check_sensitivity(plant, "
                    "sensitivity, u).")
        raise _RunEnd("infeasible", f"step {step}: {exc}{hint}", exc) from exc
    except ModelError as exc:
        culprit = f" ({exc.culprit})" if exc.culprit else ""
        raise _RunEnd("model_error", f"step {step}{culprit}: {exc}", exc) from exc
    except SolverError as exc:
        raise _RunEnd("solver_error", f"step {step}: {exc}", exc) from exc
    except (InvalidArgumentError, InvalidTypeError, MissingSensitivityError) as exc:
        if j == 0:  # the controller's first-step checks of the arguments: raised as such
            raise
        raise _unexpected_step_error(controller, u, y, step, exc) from exc
    except Exception as exc:  # noqa: BLE001 - an untyped failure: find the model behind it
        raise _unexpected_step_error(controller, u, y, step, exc) from exc


def _unexpected_step_error(controller: Controller, u: FloatArray, y: FloatArray, step: int,
                           exc: Exception) -> _RunEnd:
    """A model_error for an exception the controller did not classify, naming the model behind it."""
    found = _diagnose_models(controller, u, y)
    if found is not None and str(exc) and str(exc) in str(found):  # the same failure, said once
        return _RunEnd("model_error", f"step {step} ({found.culprit}): {found}", exc)
    culprit = found.culprit if found is not None else "controller.step"
    detail = f"; {found}" if found is not None else ""
    return _RunEnd("model_error", f"step {step}: the {controller.name} controller raised {type(exc).__name__}: "
                   f"{exc} (culprit: {culprit}{detail})", exc)


def _check_input(controller: Controller, info: StepInfo, u: FloatArray, y: FloatArray,
                 j: int) -> FloatArray:
    """The last line of defence: u_next must be a finite (p,) vector before the plant sees it."""
    u_next = info.u_next
    p = u.shape[0]
    if isinstance(u_next, np.ndarray) and u_next.shape == (p,) and _all_finite(u_next):
        return u_next
    step = j + 1
    shape = getattr(u_next, "shape", None)
    what = (f"shape {shape}, expected ({p},)" if shape != (p,)
            else f"non-finite entries {np.asarray(u_next).tolist()}")
    found = _diagnose_models(controller, u, y)
    if found is not None:
        err: Exception = ModelError(f"step {step}: the {controller.name} controller proposed u_next with {what}; "
                                    f"{found} (not sent to the plant)", culprit=found.culprit)
        raise _RunEnd("model_error", str(err), err)
    err = SolverError(f"step {step}: the {controller.name} controller's step QP gave u_next with {what} while "
                      "its models are finite (not sent to the plant)")
    raise _RunEnd("solver_error", str(err), err)


def _record(hist: _History, info: StepInfo, u_next: FloatArray, y_next: FloatArray,
            rows: FloatArray, bound: FloatArray | None, n_kept: int, name: str, step: int,
            alpha: float = math.nan) -> None:
    """Write the step; a step record that does not fit (a controller's bug) ends the run."""
    try:
        hist.write(info, u_next, y_next, rows, bound, n_kept, alpha)
    except (ValueError, TypeError) as exc:
        err = SolverError(f"step {step}: the {name} controller's step record does not fit the "
                          f"problem (multipliers, slack or residual of the wrong shape or type: "
                          f"{exc}); its input was applied, the step is not recorded")
        raise _RunEnd("solver_error", str(err), err) from exc


def _call_back(callback: Callback, j: int, u: FloatArray, y: FloatArray, info: StepInfo) -> bool:
    name = getattr(callback, "__name__", type(callback).__name__)
    # u and y as read-only views: they are the loop's next input and its record
    u_view, y_view = u.view(), y.view()
    u_view.flags.writeable = y_view.flags.writeable = False
    try:
        answer = callback(j, u_view, y_view, info)
    except StopIteration:
        return True
    except ValueError as exc:
        if "read-only" in str(exc):
            raise _RunEnd("callback_error", f"the callback {name} tried to change u or y in place "
                          f"at step {j + 1}; they are the loop's input and record (read-only): "
                          "copy them first", exc) from exc
        raise _RunEnd("callback_error", f"the callback {name} raised at step {j + 1}: "
                      f"ValueError: {exc}", exc) from exc
    except Exception as exc:  # noqa: BLE001 - a failing callback is a status, the run is kept
        raise _RunEnd("callback_error", f"the callback {name} raised at step {j + 1}: "
                      f"{type(exc).__name__}: {exc}", exc) from exc
    if answer is None or isinstance(answer, bool | np.bool_):
        return bool(answer)
    raise _RunEnd("callback_error", f"the callback {name} returned {type(answer).__name__} at "
                  f"step {j + 1}; it must return True (stop the run), False or None")


# -- arguments ------------------------------------------------------------------------------------
def _check_arguments(plant: Any, controller: Any, n_steps: Any, callback: Any) -> None:
    if not isinstance(controller, Controller):
        raise InvalidTypeError(
            f"controller must be a feedbackopt controller, got {type(controller).__name__}"
        )
    if not callable(getattr(plant, "apply", None)):
        raise InvalidTypeError(f"plant must have an apply(u) method, got {type(plant).__name__}")
    check_int(n_steps, "n_steps", minimum=0)
    if callback is not None and not callable(callback):
        raise InvalidTypeError(f"callback must be callable or None, got {type(callback).__name__}")
    problem = controller.problem
    for attr, want in (("n_inputs", problem.n_inputs), ("n_outputs", problem.n_outputs)):
        have = getattr(plant, attr, None)
        if isinstance(have, (int, np.integer)) and not isinstance(have, bool) and have != want:
            raise ShapeError(
                f"plant.{attr} = {have} disagrees with the problem's {attr} = {want}"
            )


def _start_input(plant: Any, controller: Controller, u0: ArrayLike) -> FloatArray:
    """``u0`` as a vector of U (an error naming u0 and the worst row otherwise)."""
    problem = controller.problem
    u = as_vector(u0, "u0", size=problem.n_inputs)
    if not problem.input_set.contains(u, tol=1e-9):
        worst = worst_row(problem.input_set, u, names=_names(plant, "input_names", u.shape[0]))
        raise InvalidArgumentError(
            f"u0 = {short_vector(u, 'inputs')} is not in the input set: {worst}; start from "
            "a point of U (input_set.project(u0) is the nearest)"
        )
    return u


def _reset_plant(plant: Any) -> None:
    """``plant.reset()`` if the plant has one: every run starts from its initial state."""
    reset = getattr(plant, "reset", None)
    if not callable(reset):
        return
    try:
        reset()
    except Exception as exc:  # noqa: BLE001 - named, before the run starts
        raise PlantError(f"{_plant_name(plant)}.reset() failed before the run: "
                         f"{type(exc).__name__}: {exc}") from exc


def _lipschitz(output_lipschitz: Any, l_rows: int) -> FloatArray | None:
    if output_lipschitz is None:
        return None
    ell = as_vector(output_lipschitz, "output_lipschitz")
    if ell.size == 1:
        ell = np.full(l_rows, ell[0])
    elif ell.size != l_rows:
        raise ShapeError(
            f"output_lipschitz must be a scalar or have shape ({l_rows},), one per "
            f"output row, got shape {ell.shape}"
        )
    if np.any(ell < 0):
        raise InvalidArgumentError(
            f"output_lipschitz must be >= 0 (Lipschitz constants of Lemma 4), got {ell.tolist()}"
        )
    return ell


_names = entry_names


# -- the loop -------------------------------------------------------------------------------------
class _Loop:
    """The state of one run; :meth:`run` is the loop."""

    def __init__(self, plant: Any, controller: Controller, u0: FloatArray, n_steps: int,
                 tol: Tolerance, callback: Callback | None, ell: FloatArray | None) -> None:
        problem = controller.problem
        self.plant, self.controller, self.u0 = plant, controller, u0
        self.n_steps, self.tol, self.callback = n_steps, tol, callback
        applies = getattr(controller, "lemma4_applies", getattr(controller, "lemma3_applies", False))
        self.ell = ell if applies else None
        self.p, self.n = problem.n_inputs, problem.n_outputs
        self.l_rows = problem.n_output_constraints
        self.hist = _History(self.p, self.n, problem.n_input_constraints, self.l_rows, n_steps)
        self.status: Status = "max_steps"
        self.message = f"reached n_steps = {n_steps} without converging to tol = {tol.value:g}"
        self.error: BaseException | None = None
        self.safeguard = getattr(controller, "safeguard", None)
        self.watching = True
        self.watch: ProgressWatch | None = None
        self.plateau = AccuracyPlateau(tol, _plant_accuracy(plant))

    def _rows(self, y: FloatArray) -> FloatArray:
        return self.controller.output_row_values(y) if self.l_rows else np.zeros(0)

    def _violation(self, rows: FloatArray) -> float:
        return max(0.0, float(rows.max())) if self.l_rows else 0.0

    def _begin(self) -> tuple[FloatArray, FloatArray] | None:
        """Measure at u0; None if the first measurement is already non-finite."""
        u = self.u0
        self.hist.start(u, np.full(self.n, np.nan), np.full(self.l_rows, np.nan))
        y = _measure(self.plant, u, self.n, 0)
        if not _all_finite(y):
            self.hist.start(u, y, np.full(self.l_rows, np.nan))
            self.status, self.message = "diverged", f"non-finite measurement at u0: y = {y.tolist()}"
            return None
        self.hist.start(u, y, self._rows(y))
        _observe(self.controller, u, y, 0)
        return u, y

    def _advance(self, j: int, u: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray, bool]:
        """One step of the loop; returns the new (u, y) and whether the run is over."""
        info = _controller_step(self.controller, u, y, j)
        u_next = _check_input(self.controller, info, u, y, j)
        k = j + 1
        n_kept = getattr(info, "n_kept_rows", self.l_rows)
        try:
            y_next = _measure(self.plant, u_next, self.n, k)
        except _RunEnd:  # the set-point was sent: record it, the measurement is lost
            _record(self.hist, info, u_next, np.full(self.n, np.nan),
                    np.full(self.l_rows, np.nan), None, n_kept, self.controller.name, k)
            raise
        if not _all_finite(y_next):
            _record(self.hist, info, u_next, y_next, np.full(self.l_rows, np.nan), None, n_kept,
                    self.controller.name, k)
            self.status = "diverged"
            self.message = (f"non-finite measurement at step {k}: y = {y_next.tolist()} "
                            f"for u = {u_next.tolist()}")
            return u_next, y_next, True
        rows = self._rows(y_next)
        bound = None
        if self.ell is not None:
            d = u_next - u
            bound = 0.5 * self.ell * float(d @ d)
        alpha = float(self.controller.step_size)
        _record(self.hist, info, u_next, y_next, rows, bound, n_kept, self.controller.name, k, alpha)
        _observe(self.controller, u_next, y_next, k)
        if j == 0:
            self.tol.start(self.controller, u, y, info.residual)
            # a violation below 1e-5 of the rows' scale held while u moves is not stalled
            held_tol = max(self.tol.violation, 1e-5 * self.tol.violation_scale)
            self.watch = ProgressWatch(n_rows=self.l_rows, violation_tol=held_tol,
                                       strict_tol=self.tol.violation,
                                       adaptive=self.safeguard is not None,
                                       enforces_rows=bool(getattr(self.controller, "lemma3_applies",
                                                                  False)))
        viol = self._violation(rows)
        if self._converged(info, u, u_next, viol, k):
            return u_next, y_next, True
        if self._watched(info, u_next, viol, k):
            return u_next, y_next, True
        if self.callback is not None and _call_back(self.callback, j, u_next, y_next, info):
            self.status, self.message = "stopped", f"stopped by the callback after {plural(k, 'step')}"
            return u_next, y_next, True
        return u_next, y_next, False

    def _converged(self, info: StepInfo, u: FloatArray, u_next: FloatArray, viol: float,
                   k: int) -> bool:
        """The stopping rule (see :class:`Tolerance`), or stationarity to the plant's accuracy."""
        tol = self.tol
        if viol <= tol.violation:
            if tol.unit is not None:
                moved = float(np.max(np.abs(u_next - u), initial=0.0))
                if moved <= tol.value:
                    self.status = "converged"
                    self.message = (f"converged after {plural(k, 'step')}: inputs moved {moved:.3g} "
                                    f"{tol.unit} <= {tol.value:g} {tol.unit} and output violation "
                                    f"{viol:.3g} <= {tol.violation:.3g} ({tol.describe()})")
                    return True
            elif tol.residual_met(info.residual, info.direction, u, u_next):
                self.status = "converged"
                self.message = (f"converged after {plural(k, 'step')}: residual {info.residual:.3g} "
                                f"<= {tol.residual:.3g} and output violation {viol:.3g} <= "
                                f"{tol.violation:.3g} ({tol.describe()})")
                return True
        verdict = self.plateau.update(info.residual, viol, k, self.hist,
                                      self.controller.problem.cost.fun)
        if verdict is None:
            return False
        self.status = "converged"
        self.message = f"converged to the plant's accuracy after {plural(k, 'step')}: {verdict}"
        return True

    def _watched(self, info: StepInfo, u_next: FloatArray, viol: float, k: int) -> bool:
        """A limit cycle, a held violation or a stationary relaxed run ends the run (named)."""
        if self.watch is None or not self.watching:
            return False
        guard = self.safeguard
        at_floor = int(getattr(guard, "at_floor", 0)) if guard is not None else 0
        shrunk = int(getattr(guard, "n_shrunk", 0)) if guard is not None else 0
        changed, self._shrunk_seen = shrunk != getattr(self, "_shrunk_seen", 0), shrunk
        state = u_next
        if not self.watch.enforces_rows:  # a saddle-point scheme's state includes its duals
            state = np.concatenate((u_next, np.asarray(info.output_multipliers, dtype=np.float64)))
        verdict = self.watch.update(step=k, u=state, violation=viol, residual=info.residual,
                                    residual_tol=self.tol.residual, relaxed=bool(info.relaxed),
                                    at_floor=at_floor, scale_changed=changed)
        if verdict is None:
            return False
        if verdict.status == "oscillating" and guard is not None and guard.on_cycle():
            return False  # the safeguard takes a cycle as a disagreement and goes on smaller
        hist = self.hist
        rows_now, rows_before = hist.rows[k], hist.rows[k - 1]
        predicted = self._predicted_rows(k)
        names = output_row_names(self.plant, self.controller, self.l_rows)
        rows_text, _ = describe_rows(rows_now, rows_before, predicted, names, self.tol.violation)
        user_sens = not _sensitivity_is_plant(self.controller)
        todo = advice(verdict.status, adaptive=guard is not None, user_sensitivity=user_sens)
        self.status = verdict.status  # type: ignore[assignment]
        where = f"; rows: {rows_text}" if rows_text else ""
        self.message = f"{verdict.status} after {plural(k, 'step')}: {verdict.message}{where}; {todo}"
        if verdict.status == "infeasible":
            self.error = InfeasibleStepError(self.message)
        return True

    def _predicted_rows(self, k: int) -> FloatArray | None:
        """``C (y + J du) - d`` of the last step, from the controller's sensitivity at its start."""
        hist = self.hist
        u0, y0, u1 = hist.u[k - 1], hist.y[k - 1], hist.u[k]
        try:
            jac = self.controller.sensitivity(u0)
            dy = np.asarray(jac @ (u1 - u0), dtype=np.float64).ravel()
            return self.controller.output_row_values(y0 + dy)
        except Exception:  # noqa: BLE001 - the prediction is a courtesy of the message
            return None

    def run(self, bar: Any) -> None:
        """The loop: measure at u0, then step, check, measure, record until a stop."""
        try:
            start = self._begin()
            if start is None:
                return
            u, y = start
            for j in range(self.n_steps):
                u, y, done = self._advance(j, u, y)
                if bar is not None:
                    bar.update(1)
                if done:
                    return
        except _RunEnd as end:
            self.status, self.message, self.error = end.status, end.message, end.error
        except KeyboardInterrupt as exc:
            self.status, self.error = "interrupted", exc
            self.message = f"interrupted (KeyboardInterrupt) after {plural(self.hist.k, 'step')}"


def _sensitivity_is_plant(controller: Any) -> bool:
    """Whether no user callable is to suspect (see ``sensitivity_check.library_sensitivity``)."""
    return library_sensitivity(controller)


def _costs(problem: Any, u: FloatArray, y: FloatArray) -> tuple[FloatArray, str]:
    """Phi(u_j, y_j) per recorded step; a cost that raises gives NaN and a note, never a loss."""
    fun = problem.cost.fun
    cost = np.full(u.shape[0], np.nan)
    note = ""
    measured: NDArray[np.bool_] = np.asarray(np.isfinite(y).all(axis=1))
    for i in range(u.shape[0]):
        if not measured[i]:
            continue
        try:
            cost[i] = float(fun(u[i], y[i]))
        except Exception as exc:  # noqa: BLE001 - recorded as NaN with the cause
            if not note:
                note = f"; cost.fun raised {type(exc).__name__} at step {i}: {exc} (cost is NaN there)"
    return cost, note


def _assemble(loop: _Loop, plant: Any) -> Result:
    hist, k, controller = loop.hist, loop.hist.k, loop.controller
    problem = controller.problem
    u_rec, y_rec, rows = hist.u[: k + 1].copy(), hist.y[: k + 1].copy(), hist.rows[: k + 1].copy()
    cost, note = _costs(problem, u_rec, y_rec)
    violation = np.maximum(np.max(rows, axis=1), 0.0) if loop.l_rows else np.zeros(k + 1)
    message = loop.message + note + (loop.tol.unresolved_note() if loop.status == "max_steps" else "")
    res = hist.residual[:k]
    if (loop.status == "max_steps" and k and res[-1] <= loop.tol.residual
            and violation[-1] > loop.tol.violation):
        message += (
            f"; the input is stationary (residual {res[-1]:.3g}) but an output violation "
            f"of {violation[-1]:.3g} remains: a fixed point outside Y (e.g. an inexact penalty's)"
        )
    relaxed = hist.relaxed[:k].copy()
    if np.any(relaxed):
        message += f" ({plural(relaxed.sum(), 'step')} used relaxed output rows)"
    if loop.status in FAILURE_STATUSES:
        logger.warning("simulate: %s: %s", loop.status, message)
    return Result(
        u=u_rec, y=y_rec, cost=cost, violation=violation, residual=res.copy(),
        input_multipliers=hist.nu[:k].copy(), output_multipliers=hist.mu[:k].copy(),
        relaxed=relaxed, slack=hist.slack[:k].copy(), violation_bound=hist.bound[: k + 1].copy(),
        status=loop.status, message=message, step_size=controller.step_size,
        controller=controller.name, output_rows=rows, error=loop.error,
        n_kept_rows=hist.kept[:k].copy(), input_names=_names(plant, "input_names", loop.p),
        output_names=_names(plant, "output_names", loop.n), step_sizes=hist.alpha[:k].copy(),
        residual_tol=float(loop.tol.residual), violation_tol=float(loop.tol.violation),
    )


def simulate(
    plant: Any,
    controller: Controller,
    u0: ArrayLike,
    n_steps: int,
    *,
    tol: float | str = 1e-8,
    callback: Callback | None = None,
    output_lipschitz: ArrayLike | float | None = None,
    progress: bool = False,
    blas_threads: int | None = 1,
    reset_plant: bool = True,
    watch: bool = True,
) -> Result:
    """Run the closed loop ``y_j = plant(u_j)``, ``u_{j+1} = controller(u_j, y_j)``.

    Parameters
    ----------
    plant : Plant
        Anything with ``apply(u) -> y`` (see :class:`feedbackopt.Plant`). Its ``reset()``,
        if it has one, is called first (see ``reset_plant``).
    controller : Controller
        The controller; if it was built with ``sensitivity=None`` it uses the plant's jacobian.
        It is reset first.
    u0 : array_like (p,)
        Initial input, in U.
    n_steps : int
        Largest number of controller steps (the record grows as the run goes, so a huge
        value with a stopping callback is fine).
    tol : float or str
        Convergence tolerance, **relative** to the problem's scale (see :class:`Tolerance`):
        the run ends with status "converged" when the step residual ``||u+ - u|| / alpha``
        (for PrimalDual including the dual part) is below ``tol`` times the residual scale
        at the start and the output violation of the newest measurement below ``tol``
        times the output rows' scale. A string ``"1e-3 kW"`` is an absolute tolerance on
        the largest input change per step, in the plant's input unit (a unit other than the
        plant's is an error naming ``tol``). A run whose residual stops falling and jitters
        at the plant's accuracy (``plant.output_accuracy``, e.g. a power-flow engine's
        tolerance) while the cost stays put to 1e-9 and no row is violated is "converged"
        too, and its message says how accurately.
    callback : callable, optional
        ``callback(j, u_next, y_next, step_info)`` after each step; returning True
        or raising ``StopIteration`` ends the run with status "stopped"; raising anything
        else ends it with status "callback_error".
    output_lipschitz : float or array_like (l,), optional
        Lipschitz constants l_i >= 0 of ``C_i dh/du`` on U; when given, Lemma 4's bound is
        recorded per step in :attr:`Result.violation_bound`
        (see :func:`feedbackopt.analysis.step_size_bound`).
    progress : bool
        Show a tqdm progress bar.
    blas_threads : int or None
        Threads every loaded BLAS (and OpenMP runtime) may use during the loop, restored
        afterwards. The default 1 keeps small BLAS calls from spinning on cores that other
        processes need (a sweep, a busy machine); None leaves the thread pools alone.
    reset_plant : bool
        Call ``plant.reset()`` first (the default), so that every run starts from the
        plant's initial state. False continues from the state the last run left (a
        dynamic plant driven interval by interval).
    watch : bool
        End a run whose input repeats (a limit cycle: "oscillating") or whose output
        violation is held ("stalled"), or whose relaxed steps are stationary while a
        violation remains ("infeasible"), as soon as that is clear (the default). False runs
        on to ``n_steps`` (to draw a whole trajectory, as the paper's study does).

    Returns
    -------
    Result
        Everything recorded. A failure during the run is a status with the history up
        to the last completed step, the culprit and step named in ``message`` and the
        exception in ``error``: "infeasible", "diverged", "plant_error", "model_error",
        "solver_error", "callback_error", "interrupted" (KeyboardInterrupt), "oscillating"
        (a limit cycle) or "stalled" (a violation held). A step
        whose proposed input is non-finite or mis-shaped is not sent to the plant.

    Raises
    ------
    InvalidArgumentError, ShapeError, InvalidTypeError, MissingSensitivityError
        For bad arguments (including a plant whose ``n_inputs``/``n_outputs`` disagree
        with the problem, and models that fail the controller's checks at the first step).
    PlantError
        If ``plant.reset()`` fails before the run starts.
    """
    _check_arguments(plant, controller, n_steps, callback)
    rule = Tolerance(tol, plant)
    threads = check_blas_threads(blas_threads)
    u = _start_input(plant, controller, u0)
    ell = _lipschitz(output_lipschitz, controller.problem.n_output_constraints)
    controller.bind(plant)
    if reset_plant:
        _reset_plant(plant)
    controller.reset()
    loop = _Loop(plant, controller, u, int(n_steps), rule, callback, ell)
    loop.watching = bool(watch)
    _run_loop(loop, threads, progress)
    return _assemble(loop, plant)


def _run_loop(loop: _Loop, threads: int | None, progress: bool) -> None:
    """The loop under the BLAS thread limit, with a progress bar on a terminal if asked."""
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=loop.n_steps, desc=loop.controller.name, leave=False,
                   disable=None)  # a terminal only
    try:
        with limit_blas_threads(threads):
            loop.run(bar)
    finally:
        if bar is not None:
            bar.close()
