"""A static plant y = h(u)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import check_callable, matrix_float
from ..errors import InvalidArgumentError, InvalidTypeError, ShapeError

FloatArray = NDArray[np.float64]

__all__ = ["StaticPlant"]


class StaticPlant:
    """A plant whose measurement is its steady-state map: ``y = h(u)``.

    For noisy measurements wrap it: ``NoisyPlant(StaticPlant(h), noise_std)``.

    Parameters
    ----------
    h : callable
        ``h(u) -> (n,)``, the steady-state input-output map.
    jacobian : callable, optional
        ``jacobian(u) -> (n, p)``, the exact sensitivity dh/du, if known.
    n_inputs : int, optional
        Dimension p of the input. When given, ``h`` (and ``jacobian``) are evaluated
        once at ``u = 0`` to check their shapes; otherwise the dimensions are taken
        from the first call of :meth:`apply`.
    n_outputs : int, optional
        Dimension n of the output (skips the evaluation at ``u = 0`` when given
        together with ``n_inputs``).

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
        n_inputs: int | None = None,
        n_outputs: int | None = None,
    ) -> None:
        self._h = check_callable(h, "h")
        if jacobian is not None:
            check_callable(jacobian, "jacobian")
        for name, value in (("n_inputs", n_inputs), ("n_outputs", n_outputs)):
            if value is not None and (not isinstance(value, (int, np.integer)) or value < 1):
                raise InvalidTypeError(f"{name} must be a positive int or None, got {value!r}")
        self.n_inputs: int | None = None if n_inputs is None else int(n_inputs)
        self.n_outputs: int | None = None if n_outputs is None else int(n_outputs)
        if self.n_inputs is not None and self.n_outputs is None:
            probe = np.zeros(self.n_inputs)
            y0 = _probe(h, "h", probe)
            if y0.ndim != 1:
                raise ShapeError(f"h(u) must return a 1-D array, got shape {y0.shape}")
            self.n_outputs = int(y0.size)
            if jacobian is not None:
                j0 = _probe(jacobian, "jacobian", probe)
                if j0.shape != (self.n_outputs, self.n_inputs):
                    raise ShapeError(
                        f"jacobian(u) must return shape ({self.n_outputs}, {self.n_inputs}), "
                        f"got shape {j0.shape}"
                    )
        self._jacobian = jacobian

    @property
    def jacobian(self) -> Callable[[FloatArray], FloatArray] | None:
        """The exact sensitivity ``u -> dh/du``, or None if not given."""
        if self._jacobian is None:
            return None
        jac = self._jacobian
        return lambda u: matrix_float(jac(u))  # a scipy.sparse jacobian stays sparse

    def steady_state(self, u: FloatArray) -> FloatArray:
        """Noise-free output ``h(u)``."""
        return np.asarray(self._h(u), dtype=np.float64)

    def apply(self, u: FloatArray) -> FloatArray:
        """Return the measurement ``h(u)``."""
        y = np.asarray(self._h(u), dtype=np.float64)
        if self.n_outputs is None:  # dimensions learned from the first call
            self.n_inputs, self.n_outputs = int(np.size(u)), int(y.size)
        return y

    def reset(self) -> None:
        """Nothing to reset: a static map has no state."""


def _probe(func: Callable[[FloatArray], ArrayLike], name: str, u: FloatArray) -> FloatArray:
    """``func(u)`` as a float array (a scipy.sparse one stays sparse); a failure names ``name``."""
    try:
        return matrix_float(func(u))
    except Exception as exc:  # noqa: BLE001 - reported naming the function
        raise InvalidArgumentError(
            f"{name}(u) failed at u = 0 (the shape check of n_inputs): {type(exc).__name__}: {exc}"
        ) from exc
