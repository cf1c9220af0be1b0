"""Check a sensitivity ``dh/du`` against central finite differences of the plant itself.

The controllers of Häberle et al. step along the linearization ``y + alpha dh/du w`` of
eq. (7); a wrong row of the sensitivity gives a wrong linearization, and a run that is
infeasible or oscillates for that reason looks like a problem of the sets. This module is
the one mechanism of the library for the check (the grid layer's
:func:`feedbackopt.grid.finite_difference_jacobian` is built on
:func:`finite_difference_jacobian`): :func:`check_sensitivity` compares a sensitivity with
central differences of the plant's steady-state map and names the worst entries;
:func:`sensitivity_suggestion` is the sentence a run's message adds when the sensitivity
is the user's own callable. Both are reached as ``feedbackopt.analysis.*``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._text import entry_names
from ._validation import as_vector, check_int, check_positive
from .errors import FeedbackOptError, InvalidArgumentError, InvalidTypeError, ModelError, ShapeError

FloatArray = NDArray[np.float64]

__all__ = ["SensitivityCheck", "check_sensitivity", "finite_difference_jacobian",
           "sensitivity_suggestion"]


def _steady_map(plant: Any) -> tuple[Callable[[FloatArray], Any], bool]:
    """The plant's map ``u -> y`` and whether evaluating it moves the plant's state.

    A plant's ``steady_state(u)`` (dynamic plants: the equilibrium, not one sample) is
    used where it has one, else ``apply(u)``; a bare callable is the map itself.
    """
    steady = getattr(plant, "steady_state", None)
    if callable(steady):
        return steady, False
    apply = getattr(plant, "apply", None)
    if callable(apply):
        return apply, True
    if callable(plant):
        return plant, False
    raise InvalidTypeError("plant must be a plant (with apply(u) or steady_state(u)) or a "
                           f"callable u -> y, got {type(plant).__name__}")


def finite_difference_jacobian(plant: Any, u: ArrayLike, *, step: float | ArrayLike = 1e-6
                               ) -> FloatArray:
    """Central finite differences of the plant's output: ``(h(u + s e_j) - h(u - s e_j)) / 2s``.

    Parameters
    ----------
    plant : Plant or callable
        A plant (its ``steady_state`` where it has one, else ``apply``; a plant whose
        ``apply`` is used is applied at ``u`` again at the end, so that its state is that
        of ``u``) or a map ``u -> y``.
    u : array_like (p,)
        The point.
    step : float or array_like (p,)
        The perturbation of each input, in the inputs' units (positive, finite).

    Returns
    -------
    ndarray (n, p)

    Raises
    ------
    InvalidArgumentError
        If ``step`` is not positive and finite (named), or ``u`` is not a finite vector.
    ModelError
        If the plant raises (anything but the library's own errors, a
        :class:`~feedbackopt.errors.PlantError` say, which pass as they are) or returns a
        non-finite output at a perturbed point.
    """
    u = as_vector(u, "u")
    try:
        s = np.broadcast_to(np.asarray(step, dtype=np.float64), u.shape)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(f"step must be a positive float or one per input ({u.size}), "
                                   f"got {step!r}") from exc
    if not (np.all(np.isfinite(s)) and np.all(s > 0)):
        raise InvalidArgumentError(f"step must be positive and finite, got {step!r}")
    fun, moves = _steady_map(plant)

    def at(x: FloatArray, j: int) -> FloatArray:
        try:
            y = np.asarray(fun(x), dtype=np.float64).ravel()
        except FeedbackOptError:
            raise  # the plant's own error (a PlantError of a power flow that diverged)
        except Exception as exc:  # noqa: BLE001 - a plant's failure is the plant's
            raise ModelError(f"the plant raised {type(exc).__name__} at u + step on input {j}: "
                             f"{exc}", culprit="plant") from exc
        if not np.all(np.isfinite(y)):
            raise ModelError(f"the plant's output is not finite at u + step on input {j}",
                             culprit="plant")
        return y

    cols = []
    for j in range(u.size):
        e = np.zeros_like(u)
        e[j] = s[j]
        cols.append((at(u + e, j) - at(u - e, j)) / (2.0 * s[j]))
    if moves:
        fun(u)
    return np.column_stack(cols) if cols else np.zeros((0, 0))


@dataclass(frozen=True)
class SensitivityCheck:
    """A sensitivity compared with finite differences of the plant (:func:`check_sensitivity`).

    Attributes
    ----------
    given : ndarray (n, p)
        The sensitivity at ``u`` (dense).
    finite_difference : ndarray (n, p)
        Central differences of the plant at ``u``.
    relative_error : ndarray (n, p)
        ``|given - finite_difference|`` over the row's scale (its largest entry in either,
        at least ``atol``).
    worst : list of tuple
        ``(row, column, given, finite difference, relative error)`` of the worst entries,
        worst first (only those above ``rtol``).
    rtol : float
        The tolerance of :attr:`ok`.
    output_names, input_names : list of str or None
        The plant's names, where it has them (for :meth:`summary`).
    """

    given: FloatArray
    finite_difference: FloatArray
    relative_error: FloatArray
    worst: list[tuple[int, int, float, float, float]]
    rtol: float
    output_names: list[str] | None = None
    input_names: list[str] | None = None

    @property
    def ok(self) -> bool:
        """Whether every entry agrees within :attr:`rtol`."""
        return not self.worst

    @property
    def max_relative_error(self) -> float:
        """The largest relative error of an entry."""
        return float(self.relative_error.max()) if self.relative_error.size else 0.0

    def summary(self) -> str:
        """One line: agreement, or the worst entries named by output and input.

        Returns
        -------
        str
        """
        if self.ok:
            return (f"the sensitivity agrees with finite differences of the plant (largest "
                    f"relative error {self.max_relative_error:.2g} <= {self.rtol:g})")

        def name(names: list[str] | None, i: int, sym: str) -> str:
            return f"{sym}[{i}]" if not names or i >= len(names) else f"{sym}[{i} {names[i]!r}]"

        rows = sorted({r for r, *_ in self.worst})
        parts = [f"d{name(self.output_names, r, 'y')}/d{name(self.input_names, c, 'u')}: given "
                 f"{g:.4g}, finite differences {fd:.4g}" for r, c, g, fd, _ in self.worst]
        return (f"the sensitivity disagrees with finite differences of the plant in "
                f"{len(self.worst)} entries (rows {rows}; relative error up to "
                f"{self.max_relative_error:.2g} > {self.rtol:g}): " + "; ".join(parts))

    def __str__(self) -> str:
        return self.summary()


def check_sensitivity(plant: Any, sensitivity: Any, u: ArrayLike, *,
                      step: float | ArrayLike | None = None, rtol: float = 1e-3,
                      atol: float = 1e-9, n_worst: int = 5) -> SensitivityCheck:
    """Compare a sensitivity ``dh/du`` with central finite differences of the plant at ``u``.

    The sensitivity is what a controller's ``sensitivity=`` takes (the model behind the
    linearized output constraint of eq. (7)): a callable ``u -> (n, p)`` matrix, dense or
    ``scipy.sparse`` (or a :class:`~feedbackopt.sensitivity.SensitivityOperator`, read by
    its rows), a constant matrix, or None for the plant's own ``jacobian``.

    Parameters
    ----------
    plant : Plant or callable
        The plant (see :func:`finite_difference_jacobian`) or its map ``u -> y``.
    sensitivity : callable, array_like, scipy.sparse matrix or None
        The sensitivity to check.
    u : array_like (p,)
        The point.
    step : float, array_like or None
        The differences' step per input; None: ``1e-6 * max(1, |u_j|)``.
    rtol : float
        An entry disagrees when ``|given - fd|`` exceeds ``rtol`` times its row's scale.
    atol : float
        The least row scale (rows that are zero in both are not compared relatively).
    n_worst : int
        How many of the worst entries to keep.

    Returns
    -------
    SensitivityCheck

    Raises
    ------
    InvalidArgumentError, InvalidTypeError, ShapeError
        Naming the argument that is wrong (the sensitivity's shape is checked against the
        plant's output).
    ModelError
        If the sensitivity or the plant raises.

    Examples
    --------
    >>> import numpy as np
    >>> import feedbackopt as fo
    >>> plant = fo.StaticPlant(lambda u: np.array([u[0] ** 2, u[0] * u[1]]), n_inputs=2)
    >>> wrong = lambda u: np.array([[2 * u[0], 0.0], [u[1], 2 * u[0]]])  # row 1 is wrong
    >>> fo.analysis.check_sensitivity(plant, wrong, [1.0, 2.0]).worst[0][:2]
    (1, 1)
    """
    u = as_vector(u, "u")
    rtol = check_positive(rtol, "rtol")
    atol = check_positive(atol, "atol")
    n_worst = check_int(n_worst, "n_worst", minimum=1)
    given = _sensitivity_at(plant, sensitivity, u)
    fd = finite_difference_jacobian(plant, u, step=1e-6 * np.maximum(1.0, np.abs(u))
                                    if step is None else step)
    if given.shape != fd.shape:
        raise ShapeError(f"sensitivity must have shape {fd.shape} (outputs, inputs of the "
                         f"plant), got {given.shape}")
    diff = np.abs(given - fd)
    scale = np.maximum(np.maximum(np.abs(given).max(axis=1, initial=0.0),
                                  np.abs(fd).max(axis=1, initial=0.0)), atol)
    rel = diff / scale[:, None]
    order = np.argsort(-rel, axis=None)[:n_worst]
    worst = [(int(i), int(j), float(given[i, j]), float(fd[i, j]), float(rel[i, j]))
             for i, j in zip(*np.unravel_index(order, rel.shape), strict=True) if rel[i, j] > rtol]
    n, p = fd.shape
    return SensitivityCheck(given, fd, rel, worst, rtol, entry_names(plant, "output_names", n),
                            entry_names(plant, "input_names", p))


def _sensitivity_at(plant: Any, sensitivity: Any, u: FloatArray) -> FloatArray:
    """The sensitivity at ``u`` as a dense float matrix (checked)."""
    from .sensitivity import is_sensitivity_operator

    if sensitivity is None:
        sensitivity = getattr(plant, "jacobian", None)
        if sensitivity is None:
            raise InvalidArgumentError("sensitivity is None and the plant has no jacobian: "
                                       "pass the sensitivity to check")
    value = sensitivity
    if callable(sensitivity):
        try:
            value = sensitivity(u)
        except Exception as exc:  # noqa: BLE001 - a model's failure is the model's
            raise ModelError(f"sensitivity(u) raised {type(exc).__name__}: {exc}",
                             culprit="sensitivity") from exc
    if is_sensitivity_operator(value):
        value = np.asarray(value.rows(np.arange(value.shape[0])), dtype=np.float64)
    elif hasattr(value, "toarray") and not isinstance(value, np.ndarray):
        value = value.toarray()
    try:
        mat = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"sensitivity must give a matrix, got {type(value).__name__}") from exc
    if mat.ndim != 2:
        raise ShapeError(f"sensitivity must give a 2-D matrix, got shape {mat.shape}")
    if not np.all(np.isfinite(mat)):
        raise InvalidArgumentError("sensitivity must be finite at u; it holds NaN or inf entries")
    return mat


def library_sensitivity(controller: Any) -> bool:
    """Whether the controller's sensitivity is not the user's own: the plant's jacobian, or an
    instance of a sensitivity model class of feedbackopt (``grid.PowerFlowSensitivity``).

    Parameters
    ----------
    controller : Controller
        The run's controller.

    Returns
    -------
    bool
        False for a function or an object of the user's, and for a constant matrix.
    """
    if getattr(controller, "_uses_plant_jacobian", False):
        return True
    jacobian = getattr(controller, "_jacobian", None)
    return jacobian is not None and type(jacobian).__module__.startswith("feedbackopt.")


def sensitivity_suggestion(controller: Any) -> str:
    """The hint a run's message gives when its sensitivity is the user's own callable.

    A run that ends infeasible or keeps oscillating may have a wrong sensitivity: the
    linearization of eq. (7) then predicts outputs the plant does not give. When the
    controller's sensitivity is a callable the user passed (not the plant's own jacobian,
    not a constant matrix), this returns the sentence to add to the message; otherwise "".

    Parameters
    ----------
    controller : Controller
        The run's controller.

    Returns
    -------
    str
        ``" If the sensitivity may be wrong, check it: ..."`` or ``""``.
    """
    user_callable = (getattr(controller, "_jacobian", None) is not None
                     and not library_sensitivity(controller))
    if not user_callable:
        return ""
    return (" The sensitivity is a callable of your own: if it may be wrong, compare it with "
            "finite differences of the plant, feedbackopt.analysis.check_sensitivity(plant, "
            "sensitivity, u), which names the worst entries.")
