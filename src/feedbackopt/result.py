"""The record of a closed-loop run, kept apart from the loop that writes it.

:func:`feedbackopt.simulate` fills a :class:`Result`; plotting, tables and sweeps read it.
This module imports nothing from the loop or from plotting (plotting is imported lazily by
:meth:`Result.plot`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from ._text import plural

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

FloatArray = NDArray[np.float64]
Status = Literal[
    "converged",
    "max_steps",
    "infeasible",
    "diverged",
    "stopped",
    "plant_error",
    "model_error",
    "solver_error",
    "callback_error",
    "interrupted",
    "oscillating",
    "stalled",
]

#: every value :attr:`Result.status` can take
STATUSES: tuple[str, ...] = (
    "converged", "max_steps", "infeasible", "diverged", "stopped", "plant_error",
    "model_error", "solver_error", "callback_error", "interrupted", "oscillating", "stalled",
)
#: statuses that mean the run failed (logged as a warning by :func:`feedbackopt.simulate`)
FAILURE_STATUSES: frozenset[str] = frozenset(
    {"infeasible", "diverged", "plant_error", "model_error", "solver_error", "callback_error",
     "interrupted", "oscillating", "stalled"}
)
#: vectors longer than this are summarized (size, min, max) by :meth:`Result.summary`
SUMMARY_THRESHOLD = 8

__all__ = ["FAILURE_STATUSES", "Result", "STATUSES", "Status"]


@dataclass
class Result:
    """The record of a closed-loop run. Time is on axis 0.

    Attributes
    ----------
    u : ndarray (k+1, p)
        Inputs u_0 .. u_k.
    y : ndarray (k+1, n)
        Measured outputs y_0 .. y_k (y_j measured after applying u_j; NaN for a step
        whose measurement failed).
    cost : ndarray (k+1,)
        Phi(u_j, y_j) (NaN where the measurement or the cost itself failed).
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
        Lemma 4's bound ``l_i / 2 ||u_j - u_{j-1}||^2`` on row i's violation at step j
        (NaN at j = 0, when no ``output_lipschitz`` was given to :func:`~feedbackopt.simulate`,
        and for controllers other than ProjectedGradient, to which Lemma 4 does not apply).
    status : str
        One of :data:`STATUSES`: "converged", "max_steps", "stopped" (the callback),
        "infeasible" (the step QP, Assumption 2), "diverged" (a non-finite measurement),
        "plant_error", "model_error" (sensitivity, cost gradient or metric), "solver_error",
        "callback_error", "interrupted" (KeyboardInterrupt), "oscillating" (a limit cycle of
        the input: the message names its period, the rows it violates and what to change) or
        "stalled" (an output violation held, the measured change of its rows against the
        predicted one named).
    message : str
        What happened, in words; for a failure it names the culprit and the step.
    step_size : float
        alpha of the controller (its last value for ``step_size="auto"``).
    controller : str
        Name of the controller.
    output_rows : ndarray (k+1, l)
        ``C y_j - d`` per output row (``<= 0`` where met).
    error : Exception or None
        The exception behind a failure status (None otherwise).
    n_kept_rows : ndarray (k,) of int
        Output rows kept in each step's QP after screening (all rows without screening).
    input_names, output_names : list of str or None
        Names of the entries of u and y when the plant provides them (``plant.input_names``,
        ``plant.output_names``); used by :meth:`to_pandas`.
    step_sizes : ndarray (k,)
        alpha of each step (constant unless the controller adapts it, ``step_size="auto"``).
    residual_tol, violation_tol : float
        The absolute thresholds the stopping rule used (``simulate``'s relative ``tol`` times
        the problem's scale at the start; see :class:`feedbackopt.simulate.Tolerance`).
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
    n_kept_rows: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64),
                                           repr=False)
    input_names: list[str] | None = field(default=None, repr=False)
    output_names: list[str] | None = field(default=None, repr=False)
    step_sizes: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)
    residual_tol: float = field(default=float("nan"), repr=False)
    violation_tol: float = field(default=float("nan"), repr=False)

    @property
    def converged(self) -> bool:
        """True if the run ended at a fixed point with no output violation."""
        return self.status == "converged"

    @property
    def success(self) -> bool:
        """Alias of :attr:`converged` (scipy's name)."""
        return self.converged

    @property
    def failed(self) -> bool:
        """True if the run ended with a failure status (see :data:`FAILURE_STATUSES`)."""
        return self.status in FAILURE_STATUSES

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
        """Older name of :attr:`lemma4_holds` (the transient bound is Lemma 4 of the paper)."""
        return self.lemma4_holds

    @property
    def lemma4_holds(self) -> bool | None:
        """Whether every row's violation stayed below Lemma 4's bound at every step.

        Steps without a measurement (a failed step's NaN row) and relaxed steps are not
        counted. None when no bound was recorded (no ``output_lipschitz`` given, or a
        controller to which Lemma 4 does not apply, such as PrimalDual and Penalty).
        """
        bound = self.violation_bound[1:]
        if bound.size == 0 or np.all(np.isnan(bound)):
            return None
        rows = self.output_rows[1:]
        vals = np.maximum(rows, 0.0)
        measured = np.isfinite(rows) & np.isfinite(bound)
        measured[self.relaxed[: rows.shape[0]]] = False
        ok = vals <= bound + 1e-9  # the QP meets its rows to the solver tolerance
        return bool(np.all(ok[measured]))

    def column_names(self) -> tuple[list[str], list[str]]:
        """Names of the input and output columns of :meth:`to_pandas`.

        Returns
        -------
        input_names, output_names : list of str
            The plant's names when it gave one distinct name per entry that does not
            collide with the other columns, else ``u[i]`` and ``y[i]``.
        """
        p, n = self.u.shape[1], self.y.shape[1]
        u_names = [f"u[{i}]" for i in range(p)]
        y_names = [f"y[{i}]" for i in range(n)]
        reserved = {"step", "cost", "violation", "residual", "relaxed", "n_kept_rows"}
        if self.input_names is not None and len(self.input_names) == p:
            u_names = [str(s) for s in self.input_names]
        if self.output_names is not None and len(self.output_names) == n:
            y_names = [str(s) for s in self.output_names]
        names = u_names + y_names
        if len(set(names)) != len(names) or reserved & set(names) or any(
                s.startswith("mu[") for s in names):
            return [f"u[{i}]" for i in range(p)], [f"y[{i}]" for i in range(n)]
        return u_names, y_names

    def to_pandas(self) -> pd.DataFrame:
        """One row per time step j with u, y, cost, violation and the step's residual.

        The input and output columns carry the plant's names when it has them (e.g.
        ``p[0]``, ``vm[3]`` for a :class:`~feedbackopt.grid.GridPlant`), else ``u[i]``
        and ``y[i]``. Columns of the steps (residual, relaxed, mu, kept rows) are NaN or
        False in the last row, which has no step after it.

        Returns
        -------
        pandas.DataFrame
            Indexed by ``step`` (0 .. k).
        """
        import pandas as pd

        k1, k = self.u.shape[0], self.n_steps
        columns: dict[str, Any] = {"step": np.arange(k1)}
        u_names, y_names = self.column_names()
        columns.update(zip(u_names, self.u.T, strict=True))
        columns.update(zip(y_names, self.y.T, strict=True))
        columns["cost"] = self.cost
        columns["violation"] = self.violation
        columns["residual"] = _pad(self.residual, k1, np.nan)
        columns["relaxed"] = _pad(self.relaxed, k1, False)
        if self.n_kept_rows.shape[0] == k:
            columns["n_kept_rows"] = _pad(self.n_kept_rows.astype(np.float64), k1, np.nan)
        for i in range(self.output_multipliers.shape[1]):
            columns[f"mu[{i}]"] = _pad(self.output_multipliers[:, i], k1, np.nan)
        return pd.DataFrame(columns).set_index("step")

    def plot(self, **kwargs: Any) -> Figure:
        """Inputs, outputs, cost and violation against the step.

        Parameters
        ----------
        **kwargs
            Passed to :func:`feedbackopt.plotting.plot_result`.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from .plotting import plot_result

        return plot_result(self, **kwargs)

    def summary(self) -> str:
        """A short text summary of the run.

        Returns
        -------
        str
            Controller, status, steps, final input, cost and largest transient violation,
            then the message. An input longer than :data:`SUMMARY_THRESHOLD` entries is
            given as its size, minimum and maximum (numpy's printing would list it).
        """
        cost = float(self.cost[-1]) if self.cost.size else float("nan")
        head = f"{self.status} after {plural(self.n_steps, 'step')}"
        message = self.message
        if message.startswith(head):  # said once: "converged after 170 steps: residual ..."
            message = message[len(head):].lstrip(":; ")
        return (
            f"{self.controller} (alpha={self.step_size:g}): {head}; "
            f"u = {_describe(self.u_final)}, cost = {cost:.8g}, max transient violation = "
            f"{self.max_transient_violation:.3g}" + (f". {message}" if message else ".")
        )


def _pad(values: NDArray[Any], size: int, fill: Any) -> NDArray[Any]:
    out = np.full(size, fill, dtype=values.dtype if values.dtype != np.bool_ else bool)
    out[: values.shape[0]] = values
    return out


def _describe(vector: FloatArray) -> str:
    """``[a, b, c]`` for a short vector; ``108 values in [min, max]`` for a long one."""
    if vector.size <= SUMMARY_THRESHOLD:
        return np.array2string(vector, precision=6)
    finite = vector[np.isfinite(vector)]
    if finite.size == 0:
        return f"{vector.size} values, none finite"
    text = f"{vector.size} values in [{finite.min():.6g}, {finite.max():.6g}]"
    if finite.size < vector.size:
        text += f" ({vector.size - finite.size} non-finite)"
    return text
