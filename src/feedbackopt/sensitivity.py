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

__all__ = ["BroydenSensitivity", "RLSSensitivity", "SensitivityOperator", "is_sensitivity_operator"]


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


class RLSSensitivity:
    """A sensitivity learned by recursive least squares with a forgetting factor.

    The model is affine, ``y ~ J u + c``, fitted to the observed pairs (u_k, y_k) with
    exponentially fading weights ``lambda^(K - k)`` (Picallo et al., arXiv:2110.00954). With the
    regressor ``phi = [u; 1]`` and ``Theta = [J, c]`` each observation updates

    .. math::

        k = \\frac{P \\phi}{\\lambda + \\phi^T P \\phi}, \\quad
        \\Theta^+ = \\Theta + (y - \\Theta \\phi)\\, k^T, \\quad
        P^+ = (P - k \\phi^T P) / \\lambda .

    Parameters
    ----------
    initial : array_like (n, p)
        The starting model of dh/du (zeros if nothing is known).
    forgetting : float
        lambda in (0, 1]: 1 weighs every observation alike, smaller values track a changing
        plant (memory about ``1 / (1 - lambda)`` observations).
    initial_covariance : float
        ``P_0 = initial_covariance * I``: small trusts ``initial``, large lets the first data
        decide.
    max_covariance : float
        Cap on the trace of P: without excitation a forgetting factor below 1 inflates P
        (wind-up); the cap keeps an update from jumping.
    excitation_tol : float
        The data excite every input when the smallest eigenvalue of the weighted input scatter
        (centered) is at least ``excitation_tol`` times the largest.
    check_every : int, optional
        Observations between excitation checks (default p + 1).

    Warns
    -----
    UserWarning
        Once, when a check finds that the data do not excite every input (the estimate of the
        unexcited directions is then the prior's, not the data's); it names the inputs.

    Raises
    ------
    InvalidArgumentError
        A forgetting factor outside (0, 1] or a non-positive covariance, naming the argument.
    """

    def __init__(self, initial: ArrayLike, *, forgetting: float = 1.0,
                 initial_covariance: float = 1e4, max_covariance: float = 1e8,
                 excitation_tol: float = 1e-6, check_every: int | None = None) -> None:
        self._initial = as_matrix(initial, "initial")
        n, p = self._initial.shape
        lam = float(forgetting) if isinstance(forgetting, (int, float, np.floating)) \
            and not isinstance(forgetting, bool) else float("nan")
        if not (0.0 < lam <= 1.0):
            raise InvalidArgumentError(f"forgetting must be in (0, 1], got {forgetting!r}")
        self.forgetting = lam
        self.initial_covariance = check_positive(initial_covariance, "initial_covariance")
        self.max_covariance = check_positive(max_covariance, "max_covariance")
        self.excitation_tol = check_positive(excitation_tol, "excitation_tol")
        every = p + 1 if check_every is None else check_every
        if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
            raise InvalidArgumentError(f"check_every must be an int >= 1, got {check_every!r}")
        self.check_every = int(every)
        self.reset()

    def reset(self) -> None:
        """Forget every observation."""
        n, p = self._initial.shape
        self._theta = np.hstack([self._initial, np.zeros((n, 1))])
        self._cov = self.initial_covariance * np.eye(p + 1)
        self._scatter = np.zeros((p, p))
        self._mean = np.zeros(p)
        self._weight = 0.0
        self.n_updates = 0
        self.excitation = 0.0
        self._warned = False
        self._first = True

    @property
    def estimate(self) -> FloatArray:
        """The current estimate of dh/du, shape (n, p)."""
        return self._theta[:, :-1]

    @property
    def offset(self) -> FloatArray:
        """The current estimate of c in ``y ~ J u + c``, shape (n,)."""
        return self._theta[:, -1]

    @property
    def excited(self) -> bool:
        """Whether the last check found every input excited."""
        return self.excitation >= self.excitation_tol

    def __call__(self, u: FloatArray) -> FloatArray:
        """The current estimate (a local affine model: independent of u)."""
        return self.estimate

    def predict(self, u: ArrayLike) -> FloatArray:
        """The model's output ``J u + c``."""
        return self.estimate @ np.asarray(u, dtype=np.float64) + self.offset

    def observe(self, u: FloatArray, y: FloatArray) -> None:
        """Update the fit with the pair (u, y) (non-finite measurements are skipped)."""
        u = np.asarray(u, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        n, p = self._initial.shape
        if u.shape != (p,) or y.shape != (n,):
            raise ShapeError(f"RLSSensitivity.observe(u, y) needs u of shape ({p},) and y of "
                             f"shape ({n},) (the shape of initial), got {u.shape} and {y.shape}")
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
            return
        if self._first:  # the intercept of the prior through the first point
            self._theta[:, -1] = y - self._initial @ u
            self._first = False
        lam = self.forgetting
        phi = np.append(u, 1.0)
        p_phi = self._cov @ phi
        gain = p_phi / (lam + phi @ p_phi)
        self._theta += np.outer(y - self._theta @ phi, gain)
        cov = (self._cov - np.outer(gain, p_phi)) / lam
        cov = 0.5 * (cov + cov.T)
        trace = float(np.trace(cov))
        if trace > self.max_covariance:
            cov *= self.max_covariance / trace
        self._cov = cov
        # the weighted input scatter, for the excitation check
        self._weight = lam * self._weight + 1.0
        delta = u - self._mean
        self._mean = self._mean + delta / self._weight
        self._scatter = lam * self._scatter + np.outer(delta, u - self._mean)
        self.n_updates += 1
        if self.n_updates % self.check_every == 0:
            self._check_excitation()

    def _check_excitation(self) -> None:
        import warnings

        vals, vecs = np.linalg.eigh(0.5 * (self._scatter + self._scatter.T))
        top = float(vals[-1])
        self.excitation = float(vals[0] / top) if top > 0 else 0.0
        if self.excited or self._warned:
            return
        weak = vecs[:, vals < self.excitation_tol * max(top, 1e-300)]
        inputs = np.nonzero(np.max(np.abs(weak), axis=1) > 0.5 / np.sqrt(max(weak.shape[1], 1)))[0]
        shown = ", ".join(str(int(i)) for i in inputs[:10]) + (" ..." if inputs.size > 10 else "")
        warnings.warn(
            f"RLSSensitivity: the data do not excite every input ({weak.shape[1]} of "
            f"{vals.size} input directions unexcited after {self.n_updates} observations; "
            f"inputs involved: {shown}); the estimate of those directions is the prior's",
            UserWarning, stacklevel=3)
        self._warned = True
