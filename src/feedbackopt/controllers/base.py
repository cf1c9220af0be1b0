"""What every controller shares: the step record, the sensitivity model, the binding to a plant."""

from __future__ import annotations

import math
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._qp import check_solver_name
from .._text import entry_names, short_vector
from .._validation import as_matrix, as_vector, check_positive, worst_row
from ..errors import (
    InvalidArgumentError,
    InvalidTypeError,
    MissingSensitivityError,
    ModelError,
    ShapeError,
)
from ..problem import Problem
from ..sensitivity import is_sensitivity_operator

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
SensitivityLike = Callable[[FloatArray], ArrayLike] | ArrayLike | None

__all__ = ["Controller", "StepInfo", "take_deprecated_positional"]


@dataclass(frozen=True, slots=True, kw_only=True)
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
    n_kept_rows : int
        Output-constraint rows (rows of ``C y <= d``) kept in the step QP after
        screening; all ``l`` of them when nothing was screened.

    Construct it with keywords only.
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
    n_kept_rows: int


_new_object = object.__new__
(_set_u_next, _set_direction, _set_residual, _set_input_multipliers, _set_output_multipliers,
 _set_active_input, _set_active_output, _set_relaxed, _set_slack, _set_n_kept_rows) = (
    StepInfo.__dict__[f.name].__set__ for f in fields(StepInfo))


def make_step_info(*, u_next: FloatArray, direction: FloatArray, residual: float,
                   input_multipliers: FloatArray, output_multipliers: FloatArray,
                   active_input: BoolArray, active_output: BoolArray, relaxed: bool,
                   slack: FloatArray, n_kept_rows: int) -> StepInfo:
    """A :class:`StepInfo`, built in about half the time its frozen ``__init__`` takes (hot path).

    The same object (frozen, the same fields, by keywords): the slots are filled directly
    instead of through the frozen dataclass's per-field ``object.__setattr__``.
    """
    info = _new_object(StepInfo)
    _set_u_next(info, u_next)
    _set_direction(info, direction)
    _set_residual(info, residual)
    _set_input_multipliers(info, input_multipliers)
    _set_output_multipliers(info, output_multipliers)
    _set_active_input(info, active_input)
    _set_active_output(info, active_output)
    _set_relaxed(info, relaxed)
    _set_slack(info, slack)
    _set_n_kept_rows(info, n_kept_rows)
    return info


assert [f.name for f in fields(StepInfo)] == list(make_step_info.__annotations__)[:-1], \
    "make_step_info must take StepInfo's fields in their order"


def take_deprecated_positional(
    cls_name: str, args: tuple[Any, ...], names: tuple[str, ...], options: dict[str, Any],
    defaults: dict[str, Any],
) -> dict[str, Any]:
    """Map old positional arguments to the keyword options, with a DeprecationWarning naming them.

    Parameters
    ----------
    cls_name : str
        The controller's class name (for the messages).
    args : tuple
        The extra positional arguments after ``step_size``.
    names : tuple of str
        The names they had, in their old order.
    options : dict
        The keyword options passed (the defaults filled in).
    defaults : dict
        The defaults, to tell an explicitly passed keyword from a default one.

    Returns
    -------
    dict
        ``options`` with the positional values filled in.
    """
    if not args:
        return options
    if len(args) > len(names):
        raise InvalidTypeError(
            f"{cls_name}() takes problem and step_size positionally and the rest as keywords "
            f"({', '.join(names)}); got {2 + len(args)} positional arguments"
        )
    out = dict(options)
    for name, value in zip(names, args, strict=False):
        if options.get(name, defaults.get(name)) is not defaults.get(name):
            raise InvalidTypeError(f"{cls_name}() got {name!r} both positionally and as a keyword")
        out[name] = value
    given = ", ".join(f"{n}=..." for n in names[: len(args)])
    warnings.warn(
        f"passing {', '.join(names[: len(args)])} to {cls_name}() positionally is deprecated; "
        f"pass them as keywords: {cls_name}(problem, step_size, {given})",
        DeprecationWarning,
        stacklevel=3,
    )
    return out


def warn_extreme_scale(name: str, small: float, big: float) -> None:
    """Warn when a step size (or a metric's diagonal, ``small`` to ``big``) lies outside
    [1e-12, 1e12]: the step ``alpha G^-1 ...`` may then vanish in u's floating point, so
    that a run reads as converged where u only did not move, or leave the QP no digits."""
    if 1e-12 <= small and big <= 1e12:
        return
    warnings.warn(
        f"{name} = {small:.3g}{'' if small == big else f' .. {big:.3g}'} is outside "
        "[1e-12, 1e12]: the step may vanish in u's floating-point resolution (a run then "
        "reads as converged where u only did not move) or leave the step QP no digits; "
        f"rescale {name} or the problem", UserWarning, stacklevel=3)


class Controller(ABC):
    """Base class: a controller maps (current input, measured output) to the next input.

    Subclasses implement :meth:`step`; they keep their own state (multipliers,
    warm-started QP) and :meth:`reset` clears it.

    Parameters
    ----------
    problem : Problem
        The problem, eq. (4).
    step_size : float
        alpha > 0.
    sensitivity : callable, array_like, scipy.sparse matrix or None
        The controller's model of dh/du: ``u -> (n, p)`` (dense or ``scipy.sparse``), a
        constant matrix, or None for the plant's own jacobian (bound by
        :func:`feedbackopt.simulate`). Keyword-only.
    solver : str
        QP backend of the step: ``"auto"`` (default), ``"daqp"`` or a ``qpsolvers``
        backend name. Keyword-only.

    Notes
    -----
    Every step checks what the models return before it is used: the sensitivity
    (shape (n, p), finite), the cost gradients (shape exactly (p,) and (n,), finite) and
    a callable metric (shape (p, p), symmetric positive definite, finite). A failure,
    or an exception raised inside them, is a :class:`~feedbackopt.errors.ModelError`
    whose ``culprit`` names the model.
    """

    #: name used in results and tables
    name: str = "controller"
    #: whether Lemma 4's transient bound (eq. (17)) applies to this controller's steps
    lemma4_applies: bool = False
    #: older name of :attr:`lemma4_applies` (a subclass may set either; both then agree)
    lemma3_applies: bool = False

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """Keep ``lemma4_applies`` and its older name ``lemma3_applies`` equal in subclasses."""
        super().__init_subclass__(**kwargs)
        own = cls.__dict__
        if "lemma4_applies" in own:
            cls.lemma3_applies = bool(own["lemma4_applies"])
        elif "lemma3_applies" in own:
            cls.lemma4_applies = bool(own["lemma3_applies"])

    def __init__(self, problem: Problem, step_size: float, *, sensitivity: SensitivityLike = None,
                 solver: str = "auto") -> None:
        if not isinstance(problem, Problem):
            raise InvalidTypeError(
                f"problem must be a feedbackopt.Problem, got {type(problem).__name__}"
            )
        self.problem = problem
        self.step_size = check_positive(step_size, "step_size")
        warn_extreme_scale("step_size", self.step_size, self.step_size)
        p, n = problem.n_inputs, problem.n_outputs
        self._constant_jacobian: FloatArray | None = None
        self._jacobian: Callable[[FloatArray], ArrayLike] | None = None
        self._uses_plant_jacobian = sensitivity is None
        if sensitivity is None:
            pass
        elif callable(sensitivity):
            self._jacobian = sensitivity
        elif _is_sparse(sensitivity):
            jac = sensitivity.tocsr().astype(np.float64)  # type: ignore[union-attr]
            if jac.shape != (n, p):
                raise ShapeError(f"sensitivity must have shape ({n}, {p}), got shape {jac.shape}")
            if not np.all(np.isfinite(jac.data)):
                raise InvalidArgumentError("sensitivity must be finite; it holds NaN or inf entries")
            self._constant_jacobian = jac
        else:
            self._constant_jacobian = as_matrix(sensitivity, "sensitivity", shape=(n, p))
        self.solver = check_solver_name(solver)
        self._checked = False
        self._step_index = 0
        self._input_names: list[str] | None = None  # the bound plant's, for messages
        self._jac_shape = (n, p)
        self._grad_u_shape = (p,)
        self._grad_y_shape = (n,)
        observe = getattr(sensitivity, "observe", None)
        self._observe = observe if callable(observe) else None
        # output rows in two-sided form: lower <= M y <= upper
        out = problem.output_set
        if out is not None:
            self._out_matrix = None if out.is_box else out.matrix
            self._out_lower = out.lower_rows
            self._out_upper = out.upper_rows
        else:
            self._out_matrix = np.zeros((0, n))
            self._out_lower = np.zeros(0)
            self._out_upper = np.zeros(0)

    # -- sensitivity -------------------------------------------------------------------------
    def bind(self, plant: Any) -> None:
        """Use the plant's own jacobian if the controller was built with ``sensitivity=None``.

        Called by :func:`feedbackopt.simulate`. A plant with a ``controller_sensitivity()``
        method (e.g. :class:`feedbackopt.grid.GridPlant`: the factorized linearization at
        feeder scale) gives the sensitivity that way; otherwise its ``jacobian`` is used.

        Raises
        ------
        MissingSensitivityError
            If the controller has no sensitivity and the plant provides no jacobian.
        """
        self._input_names = entry_names(plant, "input_names", self.problem.n_inputs)
        if not self._uses_plant_jacobian:
            return
        make = getattr(plant, "controller_sensitivity", None)  # e.g. GridPlant's factorized one
        jac = make() if callable(make) else getattr(plant, "jacobian", None)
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

    def sensitivity(self, u: FloatArray) -> Any:
        """Return the controller's model of dh/du at ``u``, checked.

        Returns
        -------
        ndarray or scipy.sparse matrix (n, p)
            Finite.

        Raises
        ------
        MissingSensitivityError
            If there is none.
        ModelError
            With ``culprit="sensitivity"`` if it raises, has the wrong shape or is not finite.
        """
        if self._constant_jacobian is not None:
            return self._constant_jacobian
        if self._jacobian is None:
            raise MissingSensitivityError(
                f"{type(self).__name__} has no sensitivity: pass sensitivity=... or run it "
                "through feedbackopt.simulate with a plant that has a jacobian"
            )
        try:
            raw: Any = self._jacobian(u)
            if is_sensitivity_operator(raw):  # rows and products; checked where they are used
                if tuple(raw.shape) != self._jac_shape:
                    raise ModelError(f"sensitivity(u) must stand for shape {self._jac_shape}, "
                                     f"got {tuple(raw.shape)} ({self._where(u)})",
                                     culprit="sensitivity")
                return raw
            jac: Any = raw if _is_sparse(raw) else np.asarray(raw, dtype=np.float64)
        except ModelError:
            raise
        except Exception as exc:  # noqa: BLE001 - every failure of the model is the model's
            raise ModelError(f"sensitivity(u) raised {type(exc).__name__}: {exc} "
                             f"({self._where(u)})", culprit="sensitivity") from exc
        if jac.shape != self._jac_shape:
            raise ModelError(f"sensitivity(u) must return shape {self._jac_shape}, got "
                             f"{jac.shape} ({self._where(u)})", culprit="sensitivity")
        data = jac.data if _is_sparse(jac) else jac
        if not _all_finite(data):
            raise ModelError(f"sensitivity(u) returned non-finite entries ({self._where(u)})",
                             culprit="sensitivity")
        return jac

    def cost_gradient(self, u: FloatArray, y: FloatArray, jac: Any) -> FloatArray:
        """``H(u)^T grad Phi(u, y)^T = grad_u + J^T grad_y`` of eq. (7), checked.

        Raises
        ------
        ModelError
            With ``culprit="cost.grad_u"`` or ``"cost.grad_y"`` if a gradient raises,
            does not have shape exactly (p,) / (n,) or is not finite.
        """
        cost = self.problem.cost
        gu = _call_model(cost.grad_u, u, y, "cost.grad_u", self._grad_u_shape, self._where)
        gy = _call_model(cost.grad_y, u, y, "cost.grad_y", self._grad_y_shape, self._where)
        # a cost without an output term (grad_y = 0, common): J^T 0 = 0 exactly, so an
        # operator or a large J is not multiplied (a small one is: the test costs more)
        if is_sensitivity_operator(jac):
            f = gu if not gy.any() else gu + _checked_product(jac.rmatvec, gy, self._grad_u_shape,
                                                               "rmatvec", self._where, u)
        elif _is_sparse(jac) or jac.size >= 256:
            f = gu + jac.T @ gy if _any(gy) else gu
        else:
            f = gu + jac.T @ gy
        if not _all_finite(f):
            for name, g in (("cost.grad_u", gu), ("cost.grad_y", gy)):
                if not np.isfinite(g).all():
                    raise ModelError(f"{name}(u, y) returned non-finite entries "
                                     f"({self._where(u)})", culprit=name)
            raise ModelError("the total gradient grad_u + J^T grad_y overflowed "
                             f"({self._where(u)})", culprit="cost.grad_y")
        return np.asarray(f, dtype=np.float64)

    def _where(self, u: FloatArray) -> str:
        """Where a model failed: the step (counted from 1 since the last reset) and the input.

        During the first step's checks the step is not counted yet: it is the next one.
        """
        step = self._step_index + (0 if self._checked else 1)
        return f"step {step} of {type(self).__name__}, u = {_short(u)}"

    def _step_inputs(self, u: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``u`` and ``y`` as float arrays, checked at every step (shape, finite).

        The first step checks everything (:meth:`_check_first`); later steps test the shapes
        and finiteness cheaply and, when a test fails, raise the same error naming ``u`` or
        ``y`` (:class:`~feedbackopt.errors.ShapeError`, :class:`~feedbackopt.errors.NonFiniteError`)
        instead of letting a NaN surface later as a solver's or a model's failure.
        """
        u = np.asarray(u, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if not self._checked:
            self._check_first(u, y)
        elif (u.shape != self._grad_u_shape or y.shape != self._grad_y_shape
              or not (_all_finite(u) and _all_finite(y))):
            u = as_vector(u, "u", size=self.problem.n_inputs)
            y = as_vector(y, "y", size=self.problem.n_outputs)
        return u, y

    # -- checks done once ----------------------------------------------------------------------
    def _check_first(self, u: FloatArray, y: FloatArray) -> None:
        p, n = self.problem.n_inputs, self.problem.n_outputs
        as_vector(u, "u", size=p)
        as_vector(y, "y", size=n)
        if self._constant_jacobian is None:  # the first evaluation: an argument error, as ever
            if self._jacobian is None:
                self.sensitivity(u)  # raises MissingSensitivityError
            try:
                raw: Any = self._jacobian(u)  # type: ignore[misc]
            except (ModelError, InvalidArgumentError, InvalidTypeError,
                    MissingSensitivityError):
                raise  # classified already (argument errors stay argument errors)
            except Exception as exc:  # noqa: BLE001 - a model that raises is the model's failure
                raise ModelError(f"sensitivity(u) raised {type(exc).__name__}: {exc} "
                                 f"({self._where(u)})", culprit="sensitivity") from exc
            if is_sensitivity_operator(raw):
                if tuple(raw.shape) != (n, p):
                    raise ShapeError(f"sensitivity(u) must stand for shape ({n}, {p}), got "
                                     f"{tuple(raw.shape)}")
                self.problem.cost.check(u, y)
                self._check_start(u)
                self._checked = True
                return
            jac: Any = raw if _is_sparse(raw) else np.asarray(raw, dtype=np.float64)
            if jac.shape != (n, p):
                raise ShapeError(f"sensitivity(u) must return shape ({n}, {p}), got {jac.shape}")
            if not np.all(np.isfinite(jac.data if _is_sparse(jac) else jac)):
                raise InvalidArgumentError("sensitivity(u) returned non-finite entries")
        self.problem.cost.check(u, y)
        self._check_start(u)
        self._checked = True

    def _check_start(self, u: FloatArray) -> None:
        if not self.problem.input_set.contains(u, tol=1e-7):
            worst = worst_row(self.problem.input_set, u,
                              names=getattr(self, "_input_names", None))
            raise InvalidArgumentError(
                f"u = {short_vector(u, 'inputs')} is not in the input set: {worst}; start "
                "from a point of U"
            )

    # -- interface ----------------------------------------------------------------------------
    @abstractmethod
    def step(self, u: ArrayLike, y: ArrayLike) -> StepInfo:
        """Compute the next input from the current input ``u`` and the measurement ``y``."""

    def reset(self) -> None:
        """Clear the controller's internal state (multipliers, warm starts)."""
        self._checked = False
        self._step_index = 0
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


def _is_sparse(a: Any) -> bool:
    return not isinstance(a, np.ndarray) and hasattr(a, "tocsr")


_any = np.logical_or.reduce  # ndarray.any without its Python wrapper (NaN counts as nonzero)


def _all_finite(a: Any) -> bool:
    """Whether every entry is finite: one sum (NaN and inf propagate), exact check if it is not."""
    if isinstance(a, np.ndarray) and a.size <= 64:  # small: a Python sum is cheaper than numpy's
        if math.isfinite(sum(a.ravel().tolist())):
            return True
    elif a.ndim == 1 and a.dtype == np.float64:
        if math.isfinite(a.dot(a)):  # NaN and inf propagate; an overflow goes to the exact check
            return True
    elif math.isfinite(float(np.add.reduce(a, axis=None))):
        return True
    return bool(np.isfinite(a).all())


def _short(u: FloatArray) -> str:
    u = np.asarray(u)
    if u.size <= 6:
        return np.array2string(u, precision=6)
    return f"array of {u.size} inputs, first {np.array2string(u[:3], precision=4)}"


def _call_model(fun: Callable[..., Any], u: FloatArray, y: FloatArray, name: str,
                shape: tuple[int, ...], where: Callable[[FloatArray], str]) -> FloatArray:
    """Evaluate a cost gradient; ModelError(culprit=name) if it raises or is mis-shaped."""
    try:
        g = np.asarray(fun(u, y), dtype=np.float64)
    except Exception as exc:  # noqa: BLE001
        raise ModelError(f"{name}(u, y) raised {type(exc).__name__}: {exc} ({where(u)})",
                         culprit=name) from exc
    if g.shape != shape:
        raise ModelError(f"{name}(u, y) must return shape {shape}, got shape {g.shape} "
                         f"({where(u)})", culprit=name)
    return g


def _checked_product(fun: Callable[[FloatArray], Any], v: FloatArray, shape: tuple[int, ...],
                     name: str, where: Callable[[FloatArray], str], u: FloatArray) -> FloatArray:
    """A product of a :class:`~feedbackopt.sensitivity.SensitivityOperator`, checked."""
    try:
        out = np.asarray(fun(v), dtype=np.float64)
    except Exception as exc:  # noqa: BLE001 - every failure of the model is the model's
        raise ModelError(f"sensitivity(u).{name} raised {type(exc).__name__}: {exc} "
                         f"({where(u)})", culprit="sensitivity") from exc
    if out.shape != shape:
        raise ModelError(f"sensitivity(u).{name} must return shape {shape}, got {out.shape} "
                         f"({where(u)})", culprit="sensitivity")
    if not _all_finite(out):
        raise ModelError(f"sensitivity(u).{name} returned non-finite entries ({where(u)})",
                         culprit="sensitivity")
    return out
