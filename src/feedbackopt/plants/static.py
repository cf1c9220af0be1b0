"""A static plant y = h(u), optionally with measurement noise."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import as_vector, check_callable, check_positive
from ..errors import InvalidTypeError, NonFiniteError, ShapeError

FloatArray = NDArray[np.float64]

__all__ = ["StaticPlant"]


class StaticPlant:
    """A plant whose measurement is its steady-state map: ``y = h(u) (+ noise)``.

    Parameters
    ----------
    h : callable
        ``h(u) -> (n,)``, the steady-state input-output map.
    jacobian : callable, optional
        ``jacobian(u) -> (n, p)``, the exact sensitivity dh/du, if known.
    n_inputs : int
        Dimension p of the input (used to check ``h`` once).
    measurement_noise : float or array_like, optional
        Standard deviation of additive Gaussian noise on each measurement (0: exact).
    seed : int or numpy.random.Generator, optional
        Seed of the noise.

    Examples
    --------
    >>> import numpy as np, feedbackopt as fo
    >>> plant = fo.StaticPlant(lambda u: np.array([u.sum()]), lambda u: np.ones((1, 2)),
    ...                        n_inputs=2)
    >>> plant.apply(np.array([1.0, 2.0]))
    array([3.])
    """

    def __init__(
        self,
        h: Callable[[FloatArray], ArrayLike],
        jacobian: Callable[[FloatArray], ArrayLike] | None = None,
        *,
        n_inputs: int,
        measurement_noise: float | ArrayLike = 0.0,
        seed: int | np.random.Generator | None = None,
    ) -> None:
        self._h = check_callable(h, "h")
        if jacobian is not None:
            check_callable(jacobian, "jacobian")
        if not isinstance(n_inputs, (int, np.integer)) or n_inputs < 1:
            raise InvalidTypeError(f"n_inputs must be a positive int, got {n_inputs!r}")
        self.n_inputs = int(n_inputs)
        probe = np.zeros(self.n_inputs)
        y0 = np.asarray(h(probe), dtype=np.float64)
        if y0.ndim != 1:
            raise ShapeError(f"h(u) must return a 1-D array, got shape {y0.shape}")
        self.n_outputs = int(y0.size)
        if jacobian is not None:
            j0 = np.asarray(jacobian(probe), dtype=np.float64)
            if j0.shape != (self.n_outputs, self.n_inputs):
                raise ShapeError(
                    f"jacobian(u) must return shape ({self.n_outputs}, {self.n_inputs}), "
                    f"got shape {j0.shape}"
                )
        self._jacobian = jacobian
        if np.ndim(measurement_noise) == 0:
            check_positive(measurement_noise, "measurement_noise", allow_zero=True)
            self._noise = np.full(self.n_outputs, float(measurement_noise))  # type: ignore[arg-type]
        else:
            self._noise = as_vector(measurement_noise, "measurement_noise", size=self.n_outputs)
            if np.any(self._noise < 0):
                raise NonFiniteError("measurement_noise must be >= 0")
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self._noisy = bool(np.any(self._noise > 0))

    @property
    def jacobian(self) -> Callable[[FloatArray], FloatArray] | None:
        """The exact sensitivity ``u -> dh/du``, or None if not given."""
        if self._jacobian is None:
            return None
        jac = self._jacobian
        return lambda u: np.asarray(jac(u), dtype=np.float64)

    def steady_state(self, u: FloatArray) -> FloatArray:
        """Noise-free output ``h(u)``."""
        return np.asarray(self._h(u), dtype=np.float64)

    def apply(self, u: FloatArray) -> FloatArray:
        """Return the measurement ``h(u)`` plus noise, if any."""
        y = np.asarray(self._h(u), dtype=np.float64)
        if self._noisy:
            y = y + self._noise * self._rng.standard_normal(self.n_outputs)
        return y

    def reset(self) -> None:
        """Restart the noise sequence from its seed."""
        self._rng = np.random.default_rng(self._seed)
