"""The online run's record: the steps the controller took, turned into a Result at the end.

Kept apart from :mod:`feedbackopt.simulate`'s internal history so that the runner depends on
the loop's named steps only, not on how ``simulate`` stores its arrays.
"""

from __future__ import annotations

import logging
import math
from dataclasses import fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._text import plural
from ..controllers.base import Controller, StepInfo
from ..result import FAILURE_STATUSES, Result
from ..simulate import _costs

FloatArray = NDArray[np.float64]

logger = logging.getLogger("feedbackopt.online")

_RESULT_FIELDS = frozenset(f.name for f in fields(Result))


class Record:
    """Measurements ``y_j`` at inputs ``u_j`` and the steps between them (time on axis 0)."""

    def __init__(self, p: int, n: int, l_rows: int) -> None:
        self.p, self.n, self.l_rows = p, n, l_rows
        self.u: list[FloatArray] = []
        self.y: list[FloatArray] = []
        self.rows: list[FloatArray] = []
        self.time: list[float] = []
        self.tick: list[int] = []
        self.steps: list[StepInfo] = []
        self.alpha: list[float] = []
        self.u_requested: list[FloatArray] = []

    @property
    def k(self) -> int:
        """Steps recorded."""
        return len(self.steps)

    def measured(self, u: FloatArray, y: FloatArray, rows: FloatArray, t: float, tick: int) -> None:
        """A measurement ``y`` at input ``u`` (the first one, or the one after the last step)."""
        self.u.append(u.copy())
        self.y.append(y.copy())
        self.rows.append(rows.copy())
        self.time.append(t)
        self.tick.append(tick)

    def stepped(self, info: StepInfo, alpha: float, u_requested: FloatArray) -> None:
        """A controller step (its measurement follows with :meth:`measured`)."""
        self.steps.append(info)
        self.alpha.append(alpha)
        self.u_requested.append(u_requested.copy())

    def unmeasured(self, u: FloatArray) -> None:
        """Close a step whose effect was not measured (NaN measurement), or a run with none."""
        self.measured(u, np.full(self.n, np.nan), np.full(self.l_rows, np.nan), math.nan, -1)

    def residual(self, j: int) -> float:
        """Residual of step j."""
        return float(self.steps[j].residual)

    def result(self, controller: Controller, status: str, message: str,
               error: BaseException | None, input_names: list[str], output_names: list[str],
               ) -> tuple[Result, dict[str, Any]]:
        """The :class:`~feedbackopt.Result` and the online extras (time, tick, u_requested)."""
        k, p, n, l_rows = self.k, self.p, self.n, self.l_rows
        q = controller.problem.n_input_constraints
        u = np.array(self.u, dtype=np.float64).reshape(k + 1, p)
        y = np.array(self.y, dtype=np.float64).reshape(k + 1, n)
        rows = np.array(self.rows, dtype=np.float64).reshape(k + 1, l_rows)
        cost, note = _costs(controller.problem, u, y)
        violation = (np.maximum(np.nan_to_num(rows, nan=0.0).max(axis=1), 0.0) if l_rows
                     else np.zeros(k + 1))
        stack = self._stack
        relaxed = np.array([s.relaxed for s in self.steps], dtype=bool)
        message = message + note
        if relaxed.any():
            message += f" ({plural(int(relaxed.sum()), 'step')} used relaxed output rows)"
        if status in FAILURE_STATUSES:
            logger.warning("online run: %s: %s", status, message)
        kwargs: dict[str, Any] = dict(
            u=u, y=y, cost=cost, violation=violation,
            residual=np.array([s.residual for s in self.steps], dtype=np.float64),
            input_multipliers=stack("input_multipliers", q),
            output_multipliers=stack("output_multipliers", l_rows),
            relaxed=relaxed, slack=stack("slack", l_rows), violation_bound=np.full((k + 1, l_rows), np.nan),
            status=status, message=message, step_size=float(controller.step_size),
            controller=controller.name, output_rows=rows, error=error,
            n_kept_rows=np.array([getattr(s, "n_kept_rows", l_rows) for s in self.steps], dtype=np.int64),
            input_names=input_names, output_names=output_names)
        if "step_sizes" in _RESULT_FIELDS:
            kwargs["step_sizes"] = np.array(self.alpha, dtype=np.float64)
        extra = {"time": np.array(self.time, dtype=np.float64),
                 "tick": np.array(self.tick, dtype=np.int64),
                 "u_requested": np.array(self.u_requested, dtype=np.float64).reshape(k, p)}
        return Result(**kwargs), extra

    def _stack(self, name: str, width: int) -> FloatArray:
        return np.array([np.asarray(getattr(s, name), dtype=np.float64) for s in self.steps],
                        dtype=np.float64).reshape(self.k, width)
