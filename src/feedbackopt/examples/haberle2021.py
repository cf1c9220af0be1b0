"""The numerical example of section V of Häberle et al. (2021).

For u in R^2 and y in R, ``h(u) = u2^3 + u1 - u2 + 0.5`` and
``Phi(u, y) = 1.5 u1^2 + u2^2 - u2^3 + u1 u2 - 3 u2 + 1.5 + y`` on
``U = [-1, 1]^2`` and ``Y = [0, 1]``.

The reduced cost is the convex quadratic
``Phi~(u) = 1.5 u1^2 + u2^2 + u1 u2 + u1 - 4 u2 + 2``; the problem is non-convex
through its feasible set ``U~ = {u in U : 0 <= h(u) <= 1}``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..plants.base import Plant
from ..plants.noisy import NoisyPlant
from ..plants.static import StaticPlant
from ..problem import Cost, Problem
from ..sets import Box

if TYPE_CHECKING:
    from ..simulate import Result

FloatArray = NDArray[np.float64]

__all__ = ["Example", "make", "h", "jacobian", "reduced_cost", "reduced_gradient",
           "reduced_hessian", "OUTPUT_LIPSCHITZ", "run"]

#: Lipschitz constant of each row C_i dh/du on U: ``|d^2 h / du2^2| = |6 u2| <= 6``.
OUTPUT_LIPSCHITZ = 6.0


def h(u: FloatArray) -> FloatArray:
    """Steady-state map ``h(u) = u2^3 + u1 - u2 + 0.5``.

    Parameters
    ----------
    u : ndarray (2,)
        The input.

    Returns
    -------
    ndarray (1,)
    """
    return np.array([u[1] ** 3 + u[0] - u[1] + 0.5])


def jacobian(u: FloatArray) -> FloatArray:
    """``dh/du = [1, 3 u2^2 - 1]``.

    Parameters
    ----------
    u : ndarray (2,)
        The input.

    Returns
    -------
    ndarray (1, 2)
    """
    return np.array([[1.0, 3.0 * u[1] ** 2 - 1.0]])


def _phi(u: FloatArray, y: FloatArray) -> float:
    u1, u2 = u[0], u[1]
    return float(1.5 * u1**2 + u2**2 - u2**3 + u1 * u2 - 3.0 * u2 + 1.5 + y[0])


def _grad_u(u: FloatArray, y: FloatArray) -> FloatArray:
    u1, u2 = u[0], u[1]
    return np.array([3.0 * u1 + u2, 2.0 * u2 - 3.0 * u2**2 + u1 - 3.0])


_ONE = np.array([1.0])


def _grad_y(u: FloatArray, y: FloatArray) -> FloatArray:
    return _ONE


def reduced_cost(u: FloatArray) -> float:
    """``Phi~(u) = Phi(u, h(u))``.

    Parameters
    ----------
    u : ndarray (2,)
        The input.

    Returns
    -------
    float
    """
    return _phi(u, h(u))


def reduced_gradient(u: FloatArray) -> FloatArray:
    """Gradient of Phi~: ``[3 u1 + u2 + 1, 2 u2 + u1 - 4]``.

    Parameters
    ----------
    u : ndarray (2,)
        The input.

    Returns
    -------
    ndarray (2,)
    """
    return np.array([3.0 * u[0] + u[1] + 1.0, 2.0 * u[1] + u[0] - 4.0])


def reduced_hessian(u: FloatArray | None = None) -> FloatArray:
    """Hessian of Phi~ (constant): ``[[3, 1], [1, 2]]``; a valid metric G (Newton flow).

    Parameters
    ----------
    u : ndarray (2,), optional
        The input (unused: the Hessian is constant; the argument makes it a metric ``u -> G``).

    Returns
    -------
    ndarray (2, 2)
    """
    return np.array([[3.0, 1.0], [1.0, 2.0]])


@dataclass(frozen=True)
class Example:
    """The example's pieces.

    Attributes
    ----------
    problem : Problem
    plant : StaticPlant or NoisyPlant
        ``y = h(u)`` with its exact jacobian (plus noise when asked for).
    sensitivity : callable
        ``u -> dh/du`` (the same as the plant's jacobian).
    """

    problem: Problem
    plant: Plant
    sensitivity: object


def make(measurement_noise: float = 0.0, seed: int | None = None) -> Example:
    """Build the example of section V.

    Parameters
    ----------
    measurement_noise : float
        Standard deviation of Gaussian noise on y (0 in the paper).
    seed : int, optional
        Seed of the noise.

    Returns
    -------
    Example
        The problem, the plant and the sensitivity.
    """
    cost = Cost(_phi, _grad_u, _grad_y)
    problem = Problem(cost, Box([-1.0, -1.0], [1.0, 1.0]), Box([0.0], [1.0]))
    plant: Plant = StaticPlant(h, jacobian, n_inputs=2)
    if measurement_noise:
        plant = NoisyPlant(plant, measurement_noise, seed=seed)
    return Example(problem, plant, jacobian)


def run(
    method: str = "projected-gradient",
    step_size: float = 0.1,
    u0: tuple[float, float] = (0.5, -0.5),
    n_steps: int = 5000,
    *,
    dual_step_size: float = 1.0,
    augmentation: float = 0.0,
    weight: float = 100.0,
    tol: float = 1e-8,
    measurement_noise: float = 0.0,
    seed: int | None = None,
    **options: Any,
) -> Result:
    """One closed-loop run of the example (a picklable entry point for sweeps and the CLI).

    The controller is built by name through the controller registry
    (:func:`feedbackopt.controllers.make_controller`), so every registered controller can be
    run; ``dual_step_size``, ``augmentation`` and ``weight`` are passed to the controllers whose
    constructor takes them.

    Parameters
    ----------
    method : str
        A registered controller name (:func:`feedbackopt.controllers.controller_names`):
        "projected-gradient" (the paper's, eq. (6)), "primal-dual", "penalty", ...
    step_size : float
        alpha.
    u0 : tuple of float
        Initial input in U.
    n_steps : int
        Largest number of steps.
    dual_step_size, augmentation : float
        gamma and rho of the primal-dual scheme.
    weight : float
        Penalty weight of the penalty method.
    tol : float
        Convergence tolerance of :func:`feedbackopt.simulate`.
    measurement_noise : float
        Standard deviation of the noise on y.
    seed : int, optional
        Seed of the noise.
    **options
        Further keyword options of the controller (e.g. ``solver``, ``metric``).

    Returns
    -------
    feedbackopt.Result

    Raises
    ------
    InvalidArgumentError
        If ``method`` is not a registered controller name (the message lists the names).
    """
    from ..controllers import controller_class, controller_options, make_controller
    from ..simulate import simulate

    accepted, _ = controller_options(controller_class(method))
    ex = make(measurement_noise, seed)
    known = {"dual_step_size": dual_step_size, "augmentation": augmentation, "weight": weight}
    opts = {k: v for k, v in known.items() if k in accepted} | options
    ctrl = make_controller(method, ex.problem, step_size=step_size, **opts)
    return simulate(ex.plant, ctrl, u0, n_steps, tol=tol, output_lipschitz=OUTPUT_LIPSCHITZ)
