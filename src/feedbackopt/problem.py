"""The optimization problem of the paper, eq. (4) (constrained_opt), as validated data.

.. math::

    \\min_{u, y} \\Phi(u, y) \\quad \\text{s.t.} \\quad y = h(u),\\; u \\in \\mathcal U,\\; y \\in \\mathcal Y

The map ``h`` is *not* part of the problem: it is the plant's.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._validation import check_callable
from .errors import InvalidArgumentError, InvalidTypeError, NonFiniteError, ShapeError
from .sets import ConstraintSet

FloatArray = NDArray[np.float64]

__all__ = ["Cost", "Problem"]


@dataclass(frozen=True)
class Cost:
    """A cost ``Phi(u, y)`` with its partial gradients.

    Parameters
    ----------
    fun : callable
        ``fun(u, y) -> float``.
    grad_u : callable
        ``grad_u(u, y) -> ndarray (p,)``, the partial gradient of Phi in u.
    grad_y : callable
        ``grad_y(u, y) -> ndarray (n,)``, the partial gradient of Phi in y.
    """

    fun: Callable[[FloatArray, FloatArray], float]
    grad_u: Callable[[FloatArray, FloatArray], ArrayLike]
    grad_y: Callable[[FloatArray, FloatArray], ArrayLike]

    def __post_init__(self) -> None:
        check_callable(self.fun, "fun")
        check_callable(self.grad_u, "grad_u")
        check_callable(self.grad_y, "grad_y")

    def total_gradient(self, u: FloatArray, y: FloatArray, jacobian: FloatArray) -> FloatArray:
        """Return ``H(u)^T grad Phi(u, y)^T = grad_u + J^T grad_y`` (eq. (7))."""
        return np.asarray(self.grad_u(u, y), dtype=np.float64) + jacobian.T @ np.asarray(
            self.grad_y(u, y), dtype=np.float64
        )

    def check(self, u: FloatArray, y: FloatArray) -> None:
        """Evaluate the cost once at ``(u, y)`` and check the shapes and finiteness of its parts.

        Raises
        ------
        ShapeError, NonFiniteError, InvalidTypeError
            Naming ``fun``, ``grad_u`` or ``grad_y``.
        """
        try:
            value = float(self.fun(u, y))
        except (TypeError, ValueError) as exc:
            raise InvalidTypeError(f"fun(u, y) must return a real number: {exc}") from exc
        if not np.isfinite(value):
            raise NonFiniteError(f"fun(u, y) returned {value} at u={u.tolist()}")
        for name, func, size in (("grad_u", self.grad_u, u.size), ("grad_y", self.grad_y, y.size)):
            g = np.asarray(func(u, y), dtype=np.float64)
            if g.shape != (size,):
                raise ShapeError(f"{name}(u, y) must return shape ({size},), got shape {g.shape}")
            if not np.all(np.isfinite(g)):
                raise NonFiniteError(f"{name}(u, y) returned non-finite entries at u={u.tolist()}")


class Problem:
    """Problem of eq. (4): minimize ``Phi(u, y)`` over ``u in U`` and ``y = h(u) in Y``.

    Parameters
    ----------
    cost : Cost
        The cost Phi and its partial gradients.
    input_set : Box or Polyhedron
        The input set U = {u : A u <= b}. It should be bounded (Assumption 3).
    output_set : Box or Polyhedron, optional
        The output set Y = {y : C y <= d}. None means no output constraints; then
        ``n_outputs`` must be given.
    n_outputs : int, optional
        Number of outputs; taken from ``output_set`` when given (and then must agree).

    Raises
    ------
    InvalidTypeError
        If ``cost`` is not a :class:`Cost` or a set is not a :class:`ConstraintSet`.
    InvalidArgumentError
        If ``n_outputs`` disagrees with the output set or is missing.

    Attributes
    ----------
    output_names : list of str or None
        A name per output for messages (set by builders such as
        :func:`feedbackopt.grid.grid_problem`, e.g. ``v[bus 96 'MV1.101 Bus 2']``); None:
        the messages say ``y[i]``.
    """

    #: a name per output for messages (None: ``y[i]``)
    output_names: list[str] | None = None

    def __init__(
        self,
        cost: Cost,
        input_set: ConstraintSet,
        output_set: ConstraintSet | None = None,
        *,
        n_outputs: int | None = None,
    ) -> None:
        if not isinstance(cost, Cost):
            raise InvalidTypeError(f"cost must be a feedbackopt.Cost, got {type(cost).__name__}")
        if not isinstance(input_set, ConstraintSet):
            raise InvalidTypeError(
                f"input_set must be a feedbackopt.Box or Polyhedron, got {type(input_set).__name__}"
            )
        if output_set is not None and not isinstance(output_set, ConstraintSet):
            raise InvalidTypeError(
                "output_set must be a feedbackopt.Box, Polyhedron or None, "
                f"got {type(output_set).__name__}"
            )
        if n_outputs is not None and (isinstance(n_outputs, bool)
                                      or not isinstance(n_outputs, (int, np.integer))):
            raise InvalidTypeError(f"n_outputs must be an int, got {n_outputs!r}")
        if output_set is not None:
            if n_outputs is not None and int(n_outputs) != output_set.dim:
                raise ShapeError(
                    f"n_outputs = {n_outputs} disagrees with output_set of dimension "
                    f"{output_set.dim}"
                )
            n_outputs = output_set.dim
        if n_outputs is None:
            raise InvalidArgumentError("n_outputs is required when output_set is None")
        if int(n_outputs) < 1:
            raise InvalidArgumentError(f"n_outputs must be >= 1, got {n_outputs}")
        if not input_set.is_bounded():
            warnings.warn(
                "input_set is unbounded: the convergence guarantee of the paper "
                "(Assumption 3, compact U) does not apply",
                UserWarning,
                stacklevel=2,
            )
        self.cost = cost
        self.input_set = input_set
        self.output_set = output_set
        self.n_inputs = input_set.dim
        self.n_outputs = int(n_outputs)

    @property
    def n_output_constraints(self) -> int:
        """Number l of output-constraint rows (rows of C in C y <= d)."""
        return 0 if self.output_set is None else self.output_set.n_inequalities

    @property
    def n_input_constraints(self) -> int:
        """Number q of input-constraint rows (rows of A in A u <= b)."""
        return self.input_set.n_inequalities

    def output_inequalities(self) -> tuple[FloatArray, FloatArray]:
        """``(C, d)`` with ``Y = {y : C y <= d}``; empty ``(0, n)`` and ``(0,)`` without output constraints."""
        if self.output_set is None:
            return np.zeros((0, self.n_outputs)), np.zeros(0)
        return self.output_set.as_inequalities()

    def output_violation(self, y: ArrayLike) -> float:
        """Largest output-constraint violation ``max(0, max_i C_i y - d_i)``."""
        return 0.0 if self.output_set is None else self.output_set.violation(y)

    def reduced_cost(self, u: ArrayLike, h: Callable[[FloatArray], ArrayLike]) -> float:
        """Return ``Phi~(u) = Phi(u, h(u))`` for a given map ``h``."""
        uu = np.asarray(u, dtype=np.float64)
        return float(self.cost.fun(uu, np.asarray(h(uu), dtype=np.float64)))

    def __repr__(self) -> str:
        return (
            f"Problem(n_inputs={self.n_inputs}, n_outputs={self.n_outputs}, "
            f"input_set={self.input_set!r}, output_set={self.output_set!r})"
        )
