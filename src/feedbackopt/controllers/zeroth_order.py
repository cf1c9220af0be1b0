"""Model-free (zeroth-order) feedback optimization: gradients from the plant's own responses.

The controller needs no sensitivity. It perturbs the input, ``x_k = u_k + delta_k v_k`` with a
unit direction ``v_k``, measures ``y = h(x_k)`` and estimates the gradient of the reduced cost
``F(u) = Phi(u, h(u))`` (plus, with ``constraints="penalty"``, a quadratic penalty of the output
rows) from the differences of the measured costs (He, Bolognani, Dörfler and Muehlebach,
"Model-free nonconvex optimization with application to feedback control"):

* ``estimator="two-point"``: the plant is evaluated at ``u_k + delta v_k`` and ``u_k - delta v_k``
  (two plant evaluations per iterate) and

  .. math::  g_k = \\frac{p}{2\\delta_k}\\,\\big(F(u_k + \\delta_k v_k) - F(u_k - \\delta_k v_k)\\big)\\,v_k ;

* ``estimator="residual"``: one plant evaluation per iterate, the one-point estimate with
  residual feedback (the previous iterate's measured cost takes the place of the second point)

  .. math::  g_k = \\frac{p}{\\delta_k}\\,\\big(F(x_k) - F(x_{k-1})\\big)\\,v_k .

The directions are drawn as random orthonormal frames with random signs (``p`` directions per
frame, a fresh random rotation per frame), so ``E[p v v^T] = I`` and ``E[v_k | past] = 0``; over one
frame the two-point estimates add up to a central finite-difference gradient.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import as_vector, check_positive
from ..errors import InvalidArgumentError, InvalidTypeError
from ..problem import Cost, Problem
from ..sensitivity import RLSSensitivity
from ..sets import Box, ConstraintSet, Polyhedron
from .base import Controller, StepInfo
from .registry import register_controller

FloatArray = NDArray[np.float64]

__all__ = ["ZerothOrder", "shrunk_input_set"]

Estimator = Literal["two-point", "residual"]
Constraints = Literal["rows", "penalty"]


def shrunk_input_set(input_set: ConstraintSet, exploration: float) -> ConstraintSet:
    """The set ``U_delta`` of nominal inputs whose every perturbation of size ``delta`` stays in U.

    For a box the bounds move inwards by ``delta`` (a unit direction has ``|v_i| <= 1``); for a
    polyhedron ``A u <= b`` the right-hand side becomes ``b_i - delta ||A_i||_2``.

    Parameters
    ----------
    input_set : Box or Polyhedron
        U.
    exploration : float
        delta > 0, the largest perturbation size.

    Returns
    -------
    Box or Polyhedron

    Raises
    ------
    InvalidArgumentError
        Naming ``exploration`` when ``U_delta`` is empty (the perturbation budget leaves U).
    """
    delta = check_positive(exploration, "exploration")
    if isinstance(input_set, Box):
        lower, upper = input_set.lower + delta, input_set.upper - delta
        if np.any(lower > upper):
            worst = int(np.argmax(lower - upper))
            raise InvalidArgumentError(
                f"exploration = {delta:g} leaves U: input {worst} spans "
                f"[{input_set.lower[worst]:g}, {input_set.upper[worst]:g}], narrower than "
                f"2 * exploration; choose exploration <= "
                f"{0.5 * float(np.min(input_set.upper - input_set.lower)):g}")
        return Box(lower, upper)
    a, b = input_set.as_inequalities()
    a = np.asarray(a.toarray() if hasattr(a, "toarray") else a, dtype=np.float64)
    norms = np.linalg.norm(a, axis=1)
    try:
        return Polyhedron(a, b - delta * norms)
    except ValueError as exc:
        raise InvalidArgumentError(
            f"exploration = {delta:g} leaves U: no nominal input keeps every perturbation of "
            f"that size inside U ({exc})") from None


@register_controller("zeroth-order")
class ZerothOrder(Controller):
    """Model-free feedback optimization: projected gradient steps on a zeroth-order estimate.

    Every plant evaluation is a perturbed input ``x = u_k +/- delta_k v_k`` of a nominal iterate
    ``u_k`` kept in ``U_delta`` (:func:`shrunk_input_set`), so the inputs the plant receives are
    in U at every step, perturbed points included. The nominal iterate moves by

    .. math::  u_{k+1} = u_k + \\alpha\\, w_k,

    with ``w_k`` the paper's step, eq. (6)-(7), on the estimated gradient ``g_k`` (see the
    module docstring): ``constraints="rows"`` solves the step QP

    .. math::  w_k = \\arg\\min_w \\|w + g_k\\|^2 \\;\\text{s.t.}\\; u_k + \\alpha w \\in U_\\delta,\\;
               C(\\hat y_k + \\alpha \\hat J_k w) \\le d

    with the rows ``C J_k`` estimated from the same perturbations (``J_k`` is the sum over the
    last completed frame of ``(dy / 2 delta) v^T``, exact for an affine plant with two-point
    estimates) and ``y_k`` the measured output at the nominal point (the mean of the two
    perturbed measurements; with residual feedback the measurement minus ``delta J v``);
    ``constraints="penalty"`` instead adds ``weight/2 ||max(0, C y - d)||^2`` to the estimated
    cost and projects onto ``U_delta``. The rows keep what makes the paper's step safe: a fixed
    point meets the output constraints with the *measured* output, whatever the row estimate's
    error; the penalty's fixed points violate active rows by O(1/weight).

    Parameters
    ----------
    problem : Problem
        The problem, eq. (4). The cost Phi(u, y) is known; the plant map h is not.
    step_size : float
        alpha > 0.
    exploration : float
        Keyword-only. delta_0 > 0, the perturbation size (the norm of ``x - u``), in input units.
        ``U`` shrinks by it once (``U_delta``), so it must leave a non-empty ``U_delta``.
    exploration_decay : float
        Keyword-only. Schedule ``delta_k = delta_0 (1 + k / p)^(-exploration_decay)``, ``k`` the
        number of directions explored so far and ``p`` the number of inputs (0, the default:
        constant delta). The nominal set stays ``U_{delta_0}`` (the largest perturbation).
    estimator : {"two-point", "residual"}
        Keyword-only. Two plant evaluations per iterate, or one with residual feedback.
    constraints : {"rows", "penalty"}
        Keyword-only. The paper's output rows with estimated ``C J`` (default) or the penalty.
    weight : float
        Keyword-only. Penalty weight > 0 (default 100), used with ``constraints="penalty"``
        only.
    directions_per_step : int, optional
        Keyword-only. m in [1, p]: the nominal iterate moves after m directions with
        ``g = (p / m) sum_j g_j``. ``m = p`` (the default) uses a whole orthonormal frame: with
        two-point estimates this is a central finite-difference gradient along a random basis
        (no variance, 2p plant evaluations per move); ``m = 1`` is the classic one-direction
        estimate (variance ~ p ||grad F||^2, which does not vanish at a constrained optimum,
        so it needs a smaller alpha and ends in a noise ball of size O(alpha)).
    gradient_averaging : float
        Keyword-only. beta in (0, 1]: the step uses ``(1 - beta) g_{k-1} + beta g_k``
        (1: the raw estimate).
    seed : int or numpy.random.Generator, optional
        Keyword-only. The directions' random stream.
    solver : str
        Keyword-only. QP backend of the step (as for :class:`ProjectedGradient`).

    Raises
    ------
    InvalidArgumentError
        ``exploration <= 0`` or leaving U, an unknown ``estimator`` or ``constraints``,
        ``gradient_averaging`` outside (0, 1], ``exploration_decay < 0``.
    """

    name = "zeroth-order"

    def __init__(self, problem: Problem, step_size: float, *, exploration: float = 1e-3,
                 exploration_decay: float = 0.0, estimator: Estimator = "two-point",
                 constraints: Constraints = "rows", weight: float | None = None,
                 gradient_averaging: float = 1.0, directions_per_step: int | None = None,
                 seed: int | np.random.Generator | None = None,
                 solver: str = "auto") -> None:
        super().__init__(problem, step_size, sensitivity=np.zeros(
            (problem.n_outputs, problem.n_inputs)), solver=solver)
        self._uses_plant_jacobian = False
        self.exploration = check_positive(exploration, "exploration")
        if isinstance(exploration_decay, bool) or not np.isfinite(exploration_decay) \
                or exploration_decay < 0:
            raise InvalidArgumentError(
                f"exploration_decay must be a finite number >= 0, got {exploration_decay!r}")
        self.exploration_decay = float(exploration_decay)
        if estimator not in ("two-point", "residual"):
            raise InvalidArgumentError(
                f"estimator must be 'two-point' or 'residual', got {estimator!r}")
        if constraints not in ("rows", "penalty"):
            raise InvalidArgumentError(
                f"constraints must be 'rows' or 'penalty', got {constraints!r}")
        self.estimator = estimator
        self.constraints = constraints
        self.weight = check_positive(100.0 if weight is None else weight, "weight")
        beta = check_positive(gradient_averaging, "gradient_averaging")
        if beta > 1.0:
            raise InvalidArgumentError(
                f"gradient_averaging must be in (0, 1], got {gradient_averaging!r}")
        self.gradient_averaging = beta
        p = problem.n_inputs
        m = p if directions_per_step is None else directions_per_step
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or not 1 <= m <= p:
            raise InvalidArgumentError(
                f"directions_per_step must be an int in [1, {p}] (the number of inputs), "
                f"got {directions_per_step!r}")
        self.directions_per_step = int(m)
        if seed is not None and not isinstance(seed, (int, np.integer, np.random.Generator)):
            raise InvalidTypeError(f"seed must be an int, a numpy Generator or None, got {seed!r}")
        self._seed = seed
        self.nominal_set = shrunk_input_set(problem.input_set, self.exploration)
        self._c, self._d = problem.output_inequalities()
        self._inner: Controller | None = None
        if constraints == "rows" and problem.output_set is not None:
            from .projected_gradient import ProjectedGradient

            inner_problem = Problem(
                Cost(problem.cost.fun, self._inner_grad_u, self._inner_grad_y),
                self.nominal_set, problem.output_set)
            self._inner = ProjectedGradient(inner_problem, self.step_size,
                                            sensitivity=self._row_model, solver=solver,
                                            on_infeasible="relax")
        self._zero_y = np.zeros(problem.n_outputs)
        self.reset()

    # -- models handed to the inner step ------------------------------------------------------
    def _inner_grad_u(self, u: FloatArray, y: FloatArray) -> FloatArray:
        return self._g

    def _inner_grad_y(self, u: FloatArray, y: FloatArray) -> FloatArray:
        return self._zero_y

    def _row_model(self, u: FloatArray) -> FloatArray:
        return self.jacobian_estimate

    # -- state ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the iterate, the estimates and restart the direction stream."""
        super().reset()
        p, n = self.problem.n_inputs, self.problem.n_outputs
        self._rng = np.random.default_rng(self._seed)
        self._u: FloatArray | None = None  # nominal iterate
        self._frame = np.zeros((0, p))
        self._v = np.zeros(p)
        self._phase = 0  # two-point: 0 = waiting for +, 1 = waiting for -
        self._plus: tuple[float, FloatArray] | None = None
        self._ref: tuple[float, FloatArray] | None = None
        self._rls = RLSSensitivity(np.zeros((n, p)), forgetting=1.0 - 1.0 / (4.0 * (p + 1)))
        self._g = np.zeros(p)
        self._g_sum = np.zeros(p)
        self._y_sum = np.zeros(n)
        self._n_dirs = 0
        self._g_avg: FloatArray | None = None
        self._frame_sum = np.zeros((n, p))
        self._frame_count = 0
        self.jacobian_estimate = np.zeros((n, p))
        self._have_frame = False
        self.n_iterates = 0
        self.n_directions = 0
        self._x_last: FloatArray | None = None
        if self._inner is not None:
            self._inner.reset()

    @property
    def nominal(self) -> FloatArray | None:
        """The current nominal iterate u_k (None before the first step)."""
        return None if self._u is None else self._u.copy()

    def bind(self, plant: Any) -> None:
        """Take the plant's input names only: the controller never uses a plant model."""
        self._input_names = None

    def observe(self, u: FloatArray, y: FloatArray) -> None:
        """Nothing to learn outside the step (the estimates live in :meth:`step`)."""

    # -- pieces ----------------------------------------------------------------------------------
    def _delta(self) -> float:
        if self.exploration_decay == 0.0:
            return self.exploration
        k = self.n_directions / self.problem.n_inputs
        return self.exploration * (1.0 + k) ** (-self.exploration_decay)

    def _next_direction(self) -> FloatArray:
        p = self.problem.n_inputs
        if self._frame.shape[0] == 0:
            q, r = np.linalg.qr(self._rng.standard_normal((p, p)))
            q = q * np.sign(np.diag(r))  # a uniformly random rotation
            signs = self._rng.choice((-1.0, 1.0), size=p)
            self._frame = (q * signs).T
        v, self._frame = self._frame[0], self._frame[1:]
        return np.asarray(v, dtype=np.float64)

    def _merit(self, x: FloatArray, y: FloatArray) -> float:
        f = float(self.problem.cost.fun(x, y))
        if self.constraints == "penalty" and self._c.shape[0]:
            g = np.maximum(self._c @ y - self._d, 0.0)
            g[~np.isfinite(g)] = 0.0
            f += 0.5 * self.weight * float(g @ g)
        return f

    def _learn_rows(self, dy: FloatArray, v: FloatArray, scale: float) -> None:
        """Add ``(dy / scale) v^T`` to the frame; a completed frame becomes the row estimate."""
        p = self.problem.n_inputs
        self._frame_sum += np.outer(dy / scale, v)
        self._frame_count += 1
        if self._frame_count == p:
            self.jacobian_estimate = self._frame_sum.copy()
            self._have_frame = True
            self._frame_sum[:] = 0.0
            self._frame_count = 0
        elif not self._have_frame:
            self.jacobian_estimate = self._frame_sum * (p / self._frame_count)

    def _accumulate(self, g_one: FloatArray, y_nominal: FloatArray) -> Any:
        """Add one direction's estimate; after ``directions_per_step`` of them, move."""
        self._g_sum += g_one
        self._n_dirs += 1
        self.n_directions += 1
        self._y_sum += y_nominal
        if self._n_dirs < self.directions_per_step:
            return None
        m = self._n_dirs
        g = (self.problem.n_inputs / m) * self._g_sum
        assert self._u is not None
        self._u, info = self._move(g, self._u, self._y_sum / m if m > 1 else y_nominal)
        self._ref = None  # the residual restarts at the new nominal point
        self._g_sum = np.zeros_like(self._g_sum)
        self._y_sum = np.zeros_like(self._y_sum)
        self._n_dirs = 0
        self.n_iterates += 1
        return info

    def _move(self, g: FloatArray, u: FloatArray, y_nominal: FloatArray) -> tuple[FloatArray, Any]:
        """The nominal step from ``u`` with estimated gradient ``g`` (rows or penalty)."""
        beta = self.gradient_averaging
        self._g_avg = g if self._g_avg is None or beta == 1.0 else \
            (1.0 - beta) * self._g_avg + beta * g
        self._g = self._g_avg
        if self._inner is not None:
            info = self._inner.step(u, y_nominal)
            return np.asarray(info.u_next, dtype=np.float64), info
        target = u - self.step_size * self._g
        return self.nominal_set.project(target), None

    # -- the step --------------------------------------------------------------------------------
    def step(self, u: ArrayLike, y: ArrayLike) -> StepInfo:
        """Take the measurement of the last applied input and return the next input to apply.

        Parameters
        ----------
        u : array_like (p,)
            The input the plant was given (the last perturbed point; at the first step u0).
        y : array_like (n,)
            Its measured output.

        Returns
        -------
        StepInfo
            ``u_next`` is the next perturbed point; ``residual`` is the applied move divided by
            alpha.
        """
        p = self.problem.n_inputs
        x = as_vector(u, "u", size=p)
        yy = as_vector(y, "y", size=self.problem.n_outputs)
        if not self._checked:
            self.problem.cost.check(x, yy)
            self._check_start(x)
            self._checked = True
        self._step_index += 1
        f = self._merit(x, yy)
        info: Any = None
        if self._u is None:  # the first measurement: u0 becomes the first nominal point
            self._u = self.nominal_set.project(x)
            if self.estimator == "residual":
                self._rls.observe(x, yy)
        elif self.estimator == "two-point":
            if self._phase == 0:
                self._plus = (f, yy)
            else:
                assert self._plus is not None
                f_plus, y_plus = self._plus
                delta = self._delta()
                self._learn_rows(y_plus - yy, self._v, 2.0 * delta)
                info = self._accumulate(((f_plus - f) / (2.0 * delta)) * self._v,
                                        0.5 * (y_plus + yy))
        else:
            self._rls.observe(x, yy)
            self.jacobian_estimate = self._rls.estimate
            if self._ref is not None:
                f_ref, _ = self._ref
                y_nom = yy + self.jacobian_estimate @ (self._u - x)
                self._ref = (f, yy)
                info = self._accumulate(((f - f_ref) / self._delta()) * self._v, y_nom)
            else:  # the first measurement at a new nominal point: the residual's reference
                self._ref = (f, yy)
        x_next = self._probe()
        return self._info(x, x_next, info)

    def _probe(self) -> FloatArray:
        """The next input to apply: ``u_k + delta v`` (a new v) or, two-point, ``u_k - delta v``."""
        assert self._u is not None
        delta = self._delta()
        if self.estimator == "two-point" and self._phase == 0 and self._plus is not None:
            self._phase = 1
            x_next = self._u - delta * self._v
        else:
            self._phase = 0
            self._plus = None
            self._v = self._next_direction()
            x_next = self._u + delta * self._v
        if not self.problem.input_set.contains(x_next, tol=0.0):  # rounding at U's boundary
            x_next = self.problem.input_set.project(x_next)
        return np.asarray(x_next, dtype=np.float64)

    def _info(self, x: FloatArray, x_next: FloatArray, inner: Any) -> StepInfo:
        q = self.problem.n_input_constraints
        ell = self._c.shape[0]
        mu = np.zeros(ell) if inner is None else np.asarray(inner.output_multipliers)
        slack = np.zeros(ell) if inner is None else np.asarray(inner.slack)
        direction = (x_next - x) / self.step_size
        return StepInfo(u_next=x_next, direction=direction,
                        residual=float(np.linalg.norm(direction)),
                        input_multipliers=np.zeros(q), output_multipliers=mu,
                        active_input=np.zeros(q, dtype=bool), active_output=mu > 0.0,
                        relaxed=bool(False if inner is None else inner.relaxed), slack=slack,
                        n_kept_rows=ell)
