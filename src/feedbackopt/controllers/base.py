"""What every controller shares: the step record, the sensitivity model, the binding to a plant."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import as_matrix, as_vector, check_positive
from ..errors import (
    InvalidArgumentError,
    InvalidTypeError,
    MissingSensitivityError,
    ShapeError,
)
from ..problem import Problem

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
SensitivityLike = Callable[[FloatArray], ArrayLike] | ArrayLike | None

__all__ = ["Controller", "StepInfo"]


@dataclass(frozen=True, slots=True)
class StepInfo:
    """What one controller step did.

    Attributes
    ----------
    u_next : ndarray (p,)
        The next input u+.
    direction : ndarray (p,)
        The step direction: w = sigma_hat_alpha(u, y) for :class:`ProjectedGradient`
        (so that ``u_next = u + step_size * direction``), ``(u_next - u) / step_size``
        for the others.
    residual : float
        ``||u+ - u|| / step_size``; for :class:`PrimalDual` the larger of it and
        ``||mu+ - mu|| / dual_step_size``. Zero exactly at a fixed point.
    input_multipliers : ndarray (q,)
        nu >= 0, one per row of ``problem.input_set.as_inequalities()``.
    output_multipliers : ndarray (l,)
        mu >= 0, one per row of ``problem.output_set.as_inequalities()``; for
        :class:`PrimalDual` the dual variable after the update.
    active_input, active_output : ndarray of bool
        Rows with a nonzero multiplier (the QP's active set).
    relaxed : bool
        True if the step QP was infeasible and was solved with relaxed output rows.
    slack : ndarray (l,)
        Relaxation of each output row, in output units (zero unless ``relaxed``).
    """

    u_next: FloatArray
    direction: FloatArray
    residual: float
    input_multipliers: FloatArray
    output_multipliers: FloatArray
    active_input: BoolArray
    active_output: BoolArray
    relaxed: bool
    slack: FloatArray


class Controller(ABC):
    """Base class: a controller maps (current input, measured output) to the next input.

    Subclasses implement :meth:`step`; they keep their own state (multipliers,
    warm-started QP) and :meth:`reset` clears it.

    Parameters
    ----------
    problem : Problem
        The problem (constrained_opt).
    step_size : float
        alpha > 0.
    sensitivity : callable, array_like or None
        The controller's model of dh/du: ``u -> (n, p)``, a constant matrix, or None
        for the plant's own jacobian (bound by :func:`feedbackopt.simulate`).
    """

    #: name used in results and tables
    name: str = "controller"
    #: whether Lemma 3's transient bound applies to this controller's steps
    lemma3_applies: bool = False

    def __init__(self, problem: Problem, step_size: float, sensitivity: SensitivityLike) -> None:
        if not isinstance(problem, Problem):
            raise InvalidTypeError(
                f"problem must be a feedbackopt.Problem, got {type(problem).__name__}"
            )
        self.problem = problem
        self.step_size = check_positive(step_size, "step_size")
        p, n = problem.n_inputs, problem.n_outputs
        self._constant_jacobian: FloatArray | None = None
        self._jacobian: Callable[[FloatArray], ArrayLike] | None = None
        self._uses_plant_jacobian = sensitivity is None
        if sensitivity is None:
            pass
        elif callable(sensitivity):
            self._jacobian = sensitivity
        else:
            self._constant_jacobian = as_matrix(sensitivity, "sensitivity", shape=(n, p))
        self._checked = False
        observe = getattr(sensitivity, "observe", None)
        self._observe = observe if callable(observe) else None
        # output rows in two-sided form: lower <= M y <= upper
        out = problem.output_set
        if out is not None:
            self._out_matrix = out.matrix
            self._out_lower = out.lower_rows
            self._out_upper = out.upper_rows
        else:
            self._out_matrix = np.zeros((0, n))
            self._out_lower = np.zeros(0)
            self._out_upper = np.zeros(0)

    # -- sensitivity -------------------------------------------------------------------------
    def bind(self, plant: Any) -> None:
        """Use the plant's own jacobian if the controller was built with ``sensitivity=None``.

        Called by :func:`feedbackopt.simulate`.

        Raises
        ------
        MissingSensitivityError
            If the controller has no sensitivity and the plant provides no jacobian.
        """
        if not self._uses_plant_jacobian:
            return
        jac = getattr(plant, "jacobian", None)
        if jac is None:
            raise MissingSensitivityError(
                f"{type(self).__name__} was built with sensitivity=None (use the plant's "
                f"jacobian), but {type(plant).__name__} has no jacobian; pass "
                "sensitivity=<callable u -> (n, p) array or constant array>"
            )
        self._jacobian = jac

    @property
    def has_constant_sensitivity(self) -> bool:
        """True if the sensitivity is a constant matrix."""
        return self._constant_jacobian is not None

    def sensitivity(self, u: FloatArray) -> FloatArray:
        """Return the controller's model of dh/du at ``u`` (shape (n, p))."""
        if self._constant_jacobian is not None:
            return self._constant_jacobian
        if self._jacobian is None:
            raise MissingSensitivityError(
                f"{type(self).__name__} has no sensitivity: pass sensitivity=... or run it "
                "through feedbackopt.simulate with a plant that has a jacobian"
            )
        return np.asarray(self._jacobian(u), dtype=np.float64)

    # -- checks done once ----------------------------------------------------------------------
    def _check_first(self, u: FloatArray, y: FloatArray) -> None:
        p, n = self.problem.n_inputs, self.problem.n_outputs
        as_vector(u, "u", size=p)
        as_vector(y, "y", size=n)
        jac = self.sensitivity(u)
        if jac.shape != (n, p):
            raise ShapeError(f"sensitivity(u) must return shape ({n}, {p}), got {jac.shape}")
        if not np.all(np.isfinite(jac)):
            raise InvalidArgumentError("sensitivity(u) returned non-finite entries")
        self.problem.cost.check(u, y)
        if not self.problem.input_set.contains(u, tol=1e-7):
            raise InvalidArgumentError(
                f"u = {u.tolist()} is not in the input set (violation "
                f"{self.problem.input_set.violation(u):.3g}); start from a point of U"
            )
        self._checked = True

    # -- interface ----------------------------------------------------------------------------
    @abstractmethod
    def step(self, u: ArrayLike, y: ArrayLike) -> StepInfo:
        """Compute the next input from the current input ``u`` and the measurement ``y``."""

    def reset(self) -> None:
        """Clear the controller's internal state (multipliers, warm starts)."""
        self._checked = False
        reset = getattr(self._jacobian, "reset", None)
        if callable(reset):
            reset()

    def observe(self, u: FloatArray, y: FloatArray) -> None:
        """Pass a new (input, measurement) pair to a learning sensitivity model, if any.

        :func:`feedbackopt.simulate` calls it after every measurement; models such as
        :class:`feedbackopt.sensitivity.BroydenSensitivity` update themselves from it.
        """
        if self._observe is not None:
            self._observe(u, y)

    def dual_state(self) -> FloatArray | None:
        """The controller's integrated dual variable, if it has one (PrimalDual)."""
        return None

    def output_row_values(self, y: FloatArray) -> FloatArray:
        """``C y - d`` for the output rows (empty without output constraints)."""
        out = self.problem.output_set
        return np.zeros(0) if out is None else out.row_values(y)


OnInfeasible = Literal["raise", "relax"]
