"""The closed loop: plant -> measurement -> controller -> input -> plant."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._validation import as_vector, check_positive
from .controllers.base import Controller, StepInfo
from .errors import InfeasibleStepError, InvalidArgumentError, InvalidTypeError, PlantError

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

FloatArray = NDArray[np.float64]
Status = Literal["converged", "max_steps", "infeasible", "diverged", "stopped", "plant_error"]

logger = logging.getLogger(__name__)

__all__ = ["Result", "simulate"]


@dataclass
class Result:
    """The record of a closed-loop run. Time is on axis 0.

    Attributes
    ----------
    u : ndarray (k+1, p)
        Inputs u_0 .. u_k.
    y : ndarray (k+1, n)
        Measured outputs y_0 .. y_k (y_j measured after applying u_j).
    cost : ndarray (k+1,)
        Phi(u_j, y_j).
    violation : ndarray (k+1,)
        Largest output-constraint violation ``max(0, max_i C_i y_j - d_i)``.
    residual : ndarray (k,)
        The step residual ``||u_{j+1} - u_j|| / alpha`` (with the dual part for PrimalDual).
    input_multipliers, output_multipliers : ndarray (k, q), (k, l)
        nu and mu of each step (for PrimalDual, mu is the dual variable after the step).
    relaxed : ndarray (k,) of bool
        Steps whose QP was infeasible and solved with relaxed output rows.
    slack : ndarray (k, l)
        Output-row relaxations of those steps (output units).
    violation_bound : ndarray (k+1, l)
        Lemma 3's bound ``l_i / 2 ||u_j - u_{j-1}||^2`` on row i's violation at step j
        (NaN at j = 0, when no ``output_lipschitz`` was given to :func:`simulate`, and for
        controllers other than ProjectedGradient, to which Lemma 3 does not apply).
    status : str
        "converged", "max_steps", "infeasible", "diverged", "stopped" or "plant_error".
    message : str
        What happened, in words.
    step_size : float
        alpha of the controller.
    controller : str
        Name of the controller.
    output_rows : ndarray (k+1, l)
        ``C y_j - d`` per output row (``<= 0`` where met).
    error : Exception or None
        The exception behind an "infeasible" or "plant_error" status.
    """

    u: FloatArray
    y: FloatArray
    cost: FloatArray
    violation: FloatArray
    residual: FloatArray
    input_multipliers: FloatArray
    output_multipliers: FloatArray
    relaxed: NDArray[np.bool_]
    slack: FloatArray
    violation_bound: FloatArray
    status: Status
    message: str
    step_size: float
    controller: str
    output_rows: FloatArray = field(repr=False)
    error: BaseException | None = field(default=None, repr=False)

    @property
    def converged(self) -> bool:
        """True if the run ended at a fixed point with no output violation."""
        return self.status == "converged"

    @property
    def success(self) -> bool:
        """Alias of :attr:`converged` (scipy's name)."""
        return self.converged

    @property
    def n_steps(self) -> int:
        """Number of controller steps taken."""
        return int(self.residual.shape[0])

    @property
    def u_final(self) -> FloatArray:
        """The last input."""
        return self.u[-1]

    @property
    def y_final(self) -> FloatArray:
        """The last measured output."""
        return self.y[-1]

    @property
    def max_transient_violation(self) -> float:
        """Largest output violation after the first step (k >= 1; ``violation[0]`` is the start's)."""
        return float(np.nanmax(self.violation[1:], initial=0.0))

    @property
    def lemma3_holds(self) -> bool | None:
        """Whether every row's violation stayed below Lemma 3's bound at every step.

        None when no bound was recorded (no ``output_lipschitz`` given, or a controller
        to which Lemma 3 does not apply, such as PrimalDual and Penalty).
        """
        bound = self.violation_bound[1:]
        if bound.size == 0 or np.all(np.isnan(bound)):
            return None
        vals = np.maximum(self.output_rows[1:], 0.0)
        ok = vals <= bound + 1e-9  # the QP meets its rows to the solver tolerance
        return bool(np.all(ok[~self.relaxed]))

    def to_pandas(self) -> pd.DataFrame:
        """One row per time step j with u, y, cost, violation and the step's residual."""
        import pandas as pd

        k1 = self.u.shape[0]
        data: dict[str, Any] = {"step": np.arange(k1)}
        for i in range(self.u.shape[1]):
            data[f"u[{i}]"] = self.u[:, i]
        for i in range(self.y.shape[1]):
            data[f"y[{i}]"] = self.y[:, i]
        data["cost"] = self.cost
        data["violation"] = self.violation
        pad = np.full(k1, np.nan)
        pad[: self.n_steps] = self.residual
        data["residual"] = pad
        relaxed = np.zeros(k1, dtype=bool)
        relaxed[: self.n_steps] = self.relaxed
        data["relaxed"] = relaxed
        for i in range(self.output_multipliers.shape[1]):
            col = np.full(k1, np.nan)
            col[: self.n_steps] = self.output_multipliers[:, i]
            data[f"mu[{i}]"] = col
        return pd.DataFrame(data).set_index("step")

    def plot(self, **kwargs: Any) -> Figure:
        """Inputs, outputs, cost and violation against the step (see :func:`feedbackopt.plotting.plot_result`)."""
        from .plotting import plot_result

        return plot_result(self, **kwargs)

    def summary(self) -> str:
        """A short text summary."""
        return (
            f"{self.controller} (alpha={self.step_size:g}): {self.status} after "
            f"{self.n_steps} steps; u = {np.array2string(self.u_final, precision=6)}, "
            f"cost = {self.cost[-1]:.8g}, max transient violation = "
            f"{self.max_transient_violation:.3g}. {self.message}"
        )


Callback = Callable[[int, FloatArray, FloatArray, StepInfo], Any]


def simulate(
    plant: Any,
    controller: Controller,
    u0: ArrayLike,
    n_steps: int,
    tol: float = 1e-8,
    callback: Callback | None = None,
    *,
    output_lipschitz: ArrayLike | float | None = None,
    progress: bool = False,
) -> Result:
    """Run the closed loop ``y_j = plant(u_j)``, ``u_{j+1} = controller(u_j, y_j)``.

    Parameters
    ----------
    plant : Plant
        Anything with ``apply(u) -> y`` (see :class:`feedbackopt.Plant`).
    controller : Controller
        The controller; if it was built with ``sensitivity=None`` it uses the plant's jacobian.
    u0 : array_like (p,)
        Initial input, in U.
    n_steps : int
        Largest number of controller steps.
    tol : float
        Convergence tolerance: the run ends with status "converged" when the step
        residual ``||u+ - u|| / alpha`` (for PrimalDual including the dual part) and
        the output violation of the newest measurement are both below ``tol``.
    callback : callable, optional
        ``callback(j, u_next, y_next, step_info)`` after each step; returning True
        or raising ``StopIteration`` ends the run with status "stopped".
    output_lipschitz : float or array_like (l,), optional
        Lipschitz constants l_i of ``C_i dh/du`` on U; when given, Lemma 3's bound is
        recorded per step in :attr:`Result.violation_bound`
        (see :func:`feedbackopt.analysis.step_size_bound`).
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    Result
        Everything recorded; failures (infeasible step, non-finite measurement,
        plant error) are a status and a message, never lost.
    """
    if not isinstance(controller, Controller):
        raise InvalidTypeError(
            f"controller must be a feedbackopt controller, got {type(controller).__name__}"
        )
    if not callable(getattr(plant, "apply", None)):
        raise InvalidTypeError(f"plant must have an apply(u) method, got {type(plant).__name__}")
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 0:
        raise InvalidArgumentError(f"n_steps must be an int >= 0, got {n_steps!r}")
    tol = check_positive(tol, "tol", allow_zero=True)
    problem = controller.problem
    p, n = problem.n_inputs, problem.n_outputs
    u = as_vector(u0, "u0", size=p)
    if not problem.input_set.contains(u, tol=1e-9):
        raise InvalidArgumentError(
            f"u0 = {u.tolist()} is not in the input set (violation "
            f"{problem.input_set.violation(u):.3g})"
        )
    out = problem.output_set
    l_rows = problem.n_output_constraints
    q_rows = problem.n_input_constraints
    if output_lipschitz is None:
        ell = None
    else:
        ell = as_vector(output_lipschitz, "output_lipschitz")
        if ell.size == 1:
            ell = np.full(l_rows, ell[0])
        elif ell.size != l_rows:
            from .errors import ShapeError

            raise ShapeError(
                f"output_lipschitz must be a scalar or have shape ({l_rows},), one per "
                f"output row, got shape {ell.shape}"
            )
    controller.bind(plant)
    controller.reset()

    us = np.empty((n_steps + 1, p))
    ys = np.empty((n_steps + 1, n))
    rows = np.empty((n_steps + 1, l_rows))
    residual = np.empty(n_steps)
    nus = np.empty((n_steps, q_rows))
    mus = np.empty((n_steps, l_rows))
    relaxed = np.zeros(n_steps, dtype=bool)
    slack = np.zeros((n_steps, l_rows))
    bound = np.full((n_steps + 1, l_rows), np.nan)

    status: Status = "max_steps"
    message = f"reached n_steps = {n_steps} without converging to tol = {tol:g}"
    error: BaseException | None = None
    alpha = controller.step_size

    def measure(v: FloatArray) -> FloatArray:
        y_meas = np.asarray(plant.apply(v), dtype=np.float64)
        if y_meas.shape != (n,):
            raise InvalidArgumentError(
                f"plant.apply(u) must return shape ({n},), got shape {y_meas.shape}"
            )
        return y_meas

    k = 0  # number of steps completed
    try:
        y = measure(u)
    except PlantError as exc:
        raise PlantError(f"the plant failed at u0: {exc}") from exc
    us[0], ys[0] = u, y
    controller.observe(u, y)
    rows[0] = controller.output_row_values(y) if out is not None else np.zeros(0)
    if not np.all(np.isfinite(y)):
        status, message = "diverged", f"non-finite measurement at u0: y = {y.tolist()}"
        n_steps = 0

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_steps, desc=controller.name, leave=False)
    try:
        for j in range(n_steps):
            try:
                info = controller.step(u, y)
            except InfeasibleStepError as exc:
                status, message, error = "infeasible", str(exc), exc
                break
            u_next = info.u_next
            try:
                y_next = measure(u_next)
            except PlantError as exc:
                status, message, error = "plant_error", f"plant failed at step {j + 1}: {exc}", exc
                # record the step that was attempted; the input stays at u
                residual[j] = info.residual
                nus[j], mus[j] = info.input_multipliers, info.output_multipliers
                relaxed[j], slack[j] = info.relaxed, info.slack
                k = j + 1
                us[k], ys[k] = u_next, np.full(n, np.nan)
                rows[k] = np.nan
                break
            k = j + 1
            us[k], ys[k] = u_next, y_next
            residual[j] = info.residual
            nus[j], mus[j] = info.input_multipliers, info.output_multipliers
            relaxed[j], slack[j] = info.relaxed, info.slack
            if bar is not None:
                bar.update(1)
            if not np.all(np.isfinite(y_next)):
                rows[k] = np.nan
                status = "diverged"
                message = (f"non-finite measurement at step {k}: y = {y_next.tolist()} "
                           f"for u = {u_next.tolist()}")
                break
            rows[k] = controller.output_row_values(y_next) if out is not None else np.zeros(0)
            controller.observe(u_next, y_next)
            if ell is not None and controller.lemma3_applies:
                bound[k] = 0.5 * ell * float(np.dot(u_next - u, u_next - u))
            u, y = u_next, y_next
            viol = float(max(0.0, rows[k].max())) if l_rows else 0.0
            if info.residual <= tol and viol <= tol:
                status = "converged"
                message = (f"converged after {k} steps: residual {info.residual:.3g} and "
                           f"output violation {viol:.3g} below tol = {tol:g}")
                break
            if callback is not None:
                try:
                    stop = callback(j, u_next, y_next, info)
                except StopIteration:
                    stop = True
                if stop:
                    status, message = "stopped", f"stopped by the callback after {k} steps"
                    break
    finally:
        if bar is not None:
            bar.close()

    u_rec, y_rec = us[: k + 1], ys[: k + 1]
    row_rec = rows[: k + 1]
    cost = np.array([
        float(problem.cost.fun(u_rec[i], y_rec[i])) if np.all(np.isfinite(y_rec[i])) else np.nan
        for i in range(k + 1)
    ])
    if l_rows:
        violation = np.maximum(np.max(row_rec, axis=1), 0.0)
    else:
        violation = np.zeros(k + 1)
    if status in ("infeasible", "diverged", "plant_error"):
        logger.warning("simulate: %s", message)
    result = Result(
        u=u_rec, y=y_rec, cost=cost, violation=violation, residual=residual[:k],
        input_multipliers=nus[:k], output_multipliers=mus[:k], relaxed=relaxed[:k],
        slack=slack[:k], violation_bound=bound[: k + 1], status=status, message=message,
        step_size=alpha, controller=controller.name, output_rows=row_rec, error=error,
    )
    if status == "max_steps" and k and residual[k - 1] <= tol and violation[-1] > tol:
        result.message += (
            f"; the input is stationary (residual {residual[k - 1]:.3g}) but an output violation "
            f"of {violation[-1]:.3g} remains: a fixed point outside Y (e.g. an inexact penalty's)"
        )
    if np.any(result.relaxed):
        result.message += f" ({int(result.relaxed.sum())} steps used relaxed output rows)"
    return result
