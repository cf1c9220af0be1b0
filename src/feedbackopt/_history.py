"""The record of a run, grown by doubling as steps are written."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .controllers.base import StepInfo

FloatArray = NDArray[np.float64]

#: history rows allocated up front (the record then doubles as it fills)
_INITIAL_CAPACITY = 256


class _History:
    """The run's arrays, grown by doubling as steps are written (no preallocation of n_steps)."""

    def __init__(self, p: int, n: int, q: int, l_rows: int, n_steps: int) -> None:
        cap = min(n_steps, _INITIAL_CAPACITY)
        self.k = 0  # steps written
        self.u = np.empty((cap + 1, p))
        self.y = np.empty((cap + 1, n))
        self.rows = np.empty((cap + 1, l_rows))
        self.bound = np.full((cap + 1, l_rows), np.nan)
        self.residual = np.empty(cap)
        self.nu = np.empty((cap, q))
        self.mu = np.empty((cap, l_rows))
        self.relaxed = np.zeros(cap, dtype=bool)
        self.slack = np.zeros((cap, l_rows))
        self.kept = np.zeros(cap, dtype=np.int64)
        self.alpha = np.zeros(cap)

    def start(self, u: FloatArray, y: FloatArray, rows: FloatArray) -> None:
        self.u[0], self.y[0], self.rows[0] = u, y, rows

    def write(self, info: StepInfo, u_next: FloatArray, y_next: FloatArray, rows: FloatArray,
              bound: FloatArray | None, n_kept: int, alpha: float = math.nan) -> None:
        """Record one step: the controller's step record and the measurement after it."""
        j = self.k
        if j == self.residual.shape[0]:
            self._grow()
        self.residual[j] = info.residual
        self.nu[j] = info.input_multipliers
        self.mu[j] = info.output_multipliers
        self.relaxed[j] = info.relaxed
        self.slack[j] = info.slack
        self.kept[j] = n_kept
        self.alpha[j] = alpha
        self.u[j + 1], self.y[j + 1], self.rows[j + 1] = u_next, y_next, rows
        if bound is not None:
            self.bound[j + 1] = bound
        self.k = j + 1

    def _grow(self) -> None:
        extra = max(self.residual.shape[0], 1)
        for name in ("u", "y", "rows", "residual", "nu", "mu", "relaxed", "slack", "kept",
                     "alpha"):
            old = getattr(self, name)
            new = np.zeros((old.shape[0] + extra,) + old.shape[1:], dtype=old.dtype)
            new[: old.shape[0]] = old
            setattr(self, name, new)
        fill = np.full((extra,) + self.bound.shape[1:], np.nan)
        self.bound = np.concatenate([self.bound, fill])
