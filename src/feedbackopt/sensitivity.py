"""Sensitivity models learned from measurements.

The controllers take their model of dh/du as a callable ``u -> (n, p)``. The
estimators here are such callables that also *observe* the loop: a controller
forwards each new (input, measurement) pair to ``observe`` (see
:meth:`feedbackopt.Controller.observe`), so the model improves while the plant
is being steered.

At feeder scale the callable may instead return a :class:`SensitivityOperator`: an
object that gives chosen *rows* of dh/du and products with it, without the dense
matrix (e.g. :class:`feedbackopt.grid.FactorizedLinearization`, one sparse LU of the
power-flow Jacobian). :class:`feedbackopt.ProjectedGradient` then solves its step QP on
a working set of rows (see docs/scale.md).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._validation import as_matrix, check_positive
from .errors import InvalidArgumentError, ShapeError

FloatArray = NDArray[np.float64]

__all__ = ["BroydenSensitivity", "SensitivityOperator", "is_sensitivity_operator"]


@runtime_checkable
class SensitivityOperator(Protocol):
    """dh/du at one point, given by rows and products instead of as a matrix.

    Attributes
    ----------
    shape : tuple of int
        ``(n, p)``: outputs, inputs.
    """

    shape: tuple[int, int]

    def rows(self, index: NDArray[np.int64]) -> FloatArray:
        """Rows ``index`` of dh/du, shape ``(len(index), p)``."""
        ...

    def matvec(self, w: FloatArray) -> FloatArray:
        """``dh/du @ w``, shape ``(n,)``."""
        ...

    def rmatvec(self, v: FloatArray) -> FloatArray:
        """``(dh/du)^T @ v``, shape ``(p,)``."""
        ...


def is_sensitivity_operator(obj: Any) -> bool:
    """Whether ``obj`` is a :class:`SensitivityOperator` (rows and products, no matrix).

    Parameters
    ----------
    obj : object
        What a sensitivity callable returned.

    Returns
    -------
    bool
    """
    return (not isinstance(obj, np.ndarray) and callable(getattr(obj, "rows", None))
            and callable(getattr(obj, "matvec", None))
            and callable(getattr(obj, "rmatvec", None)))


class BroydenSensitivity:
    """A sensitivity estimate refined by Broyden's rank-one updates from measurements.

    After observing consecutive pairs (u_k, y_k) and (u_{k+1}, y_{k+1}) with
    ``du = u_{k+1} - u_k`` and ``dy = y_{k+1} - y_k``, the estimate becomes

    .. math::  J^+ = J + \\frac{(dy - J\\,du)\\,du^T}{du^T du}

    (the correction scaled by ``damping``): the smallest change of J (in the Frobenius
    norm) consistent with the secant ``J du = dy``. Steps shorter than ``min_step`` are skipped: with noisy
    measurements they would teach noise.

    Parameters
    ----------
    initial : array_like (n, p)
        The starting model (e.g. a linearization at one operating point).
    min_step : float
        Smallest ``||du||`` used for an update.
    damping : float
        Fraction in (0, 1] of the Broyden correction applied per update.
    """

    def __init__(self, initial: ArrayLike, *, min_step: float = 1e-6, damping: float = 1.0) -> None:
        self._initial = as_matrix(initial, "initial")
        self.estimate = self._initial.copy()
        self.min_step = check_positive(min_step, "min_step")
        self.damping = check_positive(damping, "damping")
        if self.damping > 1.0:
            raise InvalidArgumentError(f"damping must be in (0, 1], got {damping!r}")
        self._last: tuple[FloatArray, FloatArray] | None = None
        self.n_updates = 0

    def __call__(self, u: FloatArray) -> FloatArray:
        """The current estimate (independent of u: a local linear model)."""
        return self.estimate

    def observe(self, u: FloatArray, y: FloatArray) -> None:
        """Record the pair (u, y) and update the estimate from the previous pair."""
        u = np.array(u, dtype=np.float64)
        y = np.array(y, dtype=np.float64)
        n, p = self._initial.shape
        if u.shape != (p,) or y.shape != (n,):
            raise ShapeError(f"BroydenSensitivity.observe(u, y) needs u of shape ({p},) and y of "
                             f"shape ({n},) (the shape of initial), got {u.shape} and {y.shape}")
        if self._last is not None and np.all(np.isfinite(y)):
            du = u - self._last[0]
            dy = y - self._last[1]
            step2 = float(du @ du)
            if step2 >= self.min_step**2:
                self.estimate = self.estimate + self.damping * np.outer(
                    dy - self.estimate @ du, du) / step2
                self.n_updates += 1
        self._last = (u, y)

    def reset(self) -> None:
        """Forget what was learned."""
        self.estimate = self._initial.copy()
        self._last = None
        self.n_updates = 0
