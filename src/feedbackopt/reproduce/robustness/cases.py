"""The two cases of the robustness study and the wrong sensitivities it hands the controllers.

A *case* is a problem, a plant with its true sensitivity, a start, the true optimum and the
controller settings of both schemes. A *perturbation* maps the true sensitivity ``u -> J(u)``
to a wrong one (scaled, rotated, with a random relative error, frozen at a far operating
point, or learned from the loop).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...problem import Problem
from ...sensitivity import BroydenSensitivity, RLSSensitivity

FloatArray = NDArray[np.float64]
Jacobian = Callable[[FloatArray], FloatArray]

__all__ = ["Case", "Perturbation", "paper_case", "lv_97bus_case", "perturbations"]


@dataclass
class Case:
    """One plant and problem of the study.

    Attributes
    ----------
    name : str
    problem : Problem
    plant : object
        ``apply(u) -> y``.
    jacobian : callable
        The true ``u -> dh/du``.
    u0 : ndarray
        The start.
    u_star : ndarray
        The true optimum (the reference the gaps are measured against).
    cost_star : float
        ``Phi~(u_star)``.
    relative_gap : bool
        Gaps relative to ``|cost_star|`` (the grid) or absolute (the paper's example).
    far_point : ndarray
        The end of the segment ``u_star + t (far_point - u_star)`` of the frozen models.
    settings : dict
        Scheme -> (controller name, options, number of steps).
    base_at_star : bool
        The scaled, rotated and random models perturb the constant ``J(u_star)`` instead of
        ``J(u)`` (the grid: a dense ``J(u)`` every step would dominate the study's time).
    """

    name: str
    problem: Problem
    plant: Any
    jacobian: Jacobian
    u0: FloatArray
    u_star: FloatArray
    cost_star: float
    relative_gap: bool
    far_point: FloatArray
    settings: dict[str, tuple[str, dict[str, Any], int]] = field(default_factory=dict)
    base_at_star: bool = False

    def base_model(self) -> Jacobian:
        """The model the scaled, rotated and random perturbations start from."""
        if not self.base_at_star:
            return self.jacobian
        jac = np.array(self.jacobian(self.u_star), dtype=np.float64)
        return lambda u: jac

    def reduced_cost(self, u: FloatArray) -> float:
        """``Phi~(u) = Phi(u, h(u))`` through the plant."""
        return float(self.problem.cost.fun(u, np.asarray(self.plant.apply(u), dtype=np.float64)))

    def gap(self, u: FloatArray) -> float:
        """``|Phi~(u) - Phi~*|`` (divided by ``|Phi~*|`` when ``relative_gap``)."""
        g = abs(self.reduced_cost(u) - self.cost_star)
        return g / abs(self.cost_star) if self.relative_gap else g


def paper_case(*, quick: bool = False) -> Case:
    """The example of section V from ``u0 = (0.5, -0.5)`` (infeasible: h = 1.375 > 1).

    The far point of the frozen models is ``(1, 0)``, where ``dh/du = [1, -1]`` (at the optimum
    ``[1, 2]``): along the segment the model's second entry falls from 2 through 0 to -1.

    The optimum ``(-0.5, 1)`` with ``Phi~* = -1.625`` is the multi-start SLSQP reference of
    :mod:`feedbackopt.reproduce.haberle2021.reference`.

    Parameters
    ----------
    quick : bool
        Shorter step budgets (600 steps for the new scheme and 3000 for the saddle point
        instead of 2000 and 10000).

    Returns
    -------
    Case
        The case ``"paper"`` with absolute gaps and the settings of both schemes.
    """
    from ...examples import haberle2021 as ex

    example = ex.make()
    n_new, n_saddle = (600, 3000) if quick else (2000, 10000)
    return Case(
        name="paper", problem=example.problem, plant=example.plant, jacobian=ex.jacobian,
        u0=np.array([0.5, -0.5]), u_star=np.array([-0.5, 1.0]), cost_star=-1.625,
        relative_gap=False, far_point=np.array([1.0, 0.0]),
        settings={"new scheme": ("projected-gradient", {"step_size": 0.1}, n_new),
                  "saddle point": ("primal-dual", {"step_size": 0.01, "dual_step_size": 1.0,
                                                   "augmentation": 10.0}, n_saddle)})


def lv_97bus_case(*, quick: bool = False) -> Case:
    """``lv_97bus`` with ``grid_problem(v_max=1.05, max_loading=1.0, facets=32)``.

    The reference optimum is the new scheme with the exact sensitivity converged to a step
    residual of 1e-10 (its KKT residual is reported with the study); the far point of the
    frozen models is ``u = 0`` (no PV injection). The scaled, rotated and random models perturb
    the linearization at the optimum, held constant.

    Parameters
    ----------
    quick : bool
        Shorter step budgets (150 steps for the new scheme and 300 for the saddle point
        instead of 300 and 600); the reference optimum is computed the same way either way.

    Returns
    -------
    Case
        The case ``"lv_97bus"`` with gaps relative to ``|cost_star|``, ``base_at_star=True``
        and the settings of both schemes.
    """
    from ... import grid
    from ...controllers import ProjectedGradient
    from .loop import run_loop

    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    problem = grid.grid_problem(plant, v_max=1.05, max_loading=1.0, facets=32)
    u0 = plant.initial_input()
    jac = plant.jacobian
    ref = run_loop(plant, ProjectedGradient(problem, 0.5), u0, 3000, tol=1e-10)
    u_star = ref.u[-1]
    n_new, n_saddle = (150, 300) if quick else (300, 600)
    return Case(
        name="lv_97bus", problem=problem, plant=plant, jacobian=jac, u0=u0, u_star=u_star,
        cost_star=float(problem.cost.fun(u_star, plant.apply(u_star))), relative_gap=True,
        far_point=np.zeros_like(u0), base_at_star=True,
        settings={"new scheme": ("projected-gradient", {"step_size": 0.5}, n_new),
                  "saddle point": ("primal-dual", {"step_size": 0.5, "dual_step_size": 2000.0},
                                   n_saddle)})


@dataclass(frozen=True)
class Perturbation:
    """A wrong sensitivity: ``make(case)`` returns the controller's model.

    Attributes
    ----------
    family : str
        "scaled", "rotated", "random", "frozen", "broyden" or "rls".
    size : float
        The family's parameter: the factor, the angle in degrees, the relative error, the
        position ``t`` of the far point, or (learned) the position ``t`` of the initial model.
    make : callable
        ``case -> sensitivity`` (a callable ``u -> (n, p)``, possibly with ``observe``).
    """

    family: str
    size: float
    make: Callable[[Case], Any]


def _rotation(p: int, degrees: float, seed: int = 0) -> FloatArray:
    """An orthogonal ``(p, p)`` matrix rotating random disjoint input planes by ``degrees``."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(p)
    r = np.eye(p)
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    for i, j in zip(order[0::2], order[1::2], strict=False):
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def _scaled(factor: float) -> Callable[[Case], Any]:
    def make(case: Case) -> Any:
        base = case.base_model()
        return lambda u: factor * np.asarray(base(u))
    return make


def _rotated(degrees: float) -> Callable[[Case], Any]:
    def make(case: Case) -> Any:
        rot = _rotation(case.problem.n_inputs, degrees)
        base = case.base_model()
        return lambda u: np.asarray(base(u)) @ rot
    return make


def _random(error: float) -> Callable[[Case], Any]:
    def make(case: Case) -> Any:
        n, p = case.problem.n_outputs, case.problem.n_inputs
        noise = np.random.default_rng(1).standard_normal((n, p))
        base = case.base_model()

        def model(u: FloatArray) -> FloatArray:
            jac = np.asarray(base(u), dtype=np.float64)
            # entrywise relative error: J_ij (1 + error E_ij), E standard normal (seed 1)
            return jac * (1.0 + error * noise)
        return model
    return make


def _far(case: Case, t: float) -> FloatArray:
    return case.u_star + t * (case.far_point - case.u_star)


def _frozen(t: float) -> Callable[[Case], Any]:
    def make(case: Case) -> Any:
        jac = np.array(case.jacobian(_far(case, t)), dtype=np.float64)
        return lambda u: jac
    return make


def _broyden(t: float) -> Callable[[Case], Any]:
    return lambda case: BroydenSensitivity(np.array(case.jacobian(_far(case, t))))


def _rls(t: float) -> Callable[[Case], Any]:
    return lambda case: RLSSensitivity(np.array(case.jacobian(_far(case, t))), forgetting=0.95,
                                       initial_covariance=1.0, excitation_tol=1e-12)


def perturbations(*, quick: bool = False) -> list[Perturbation]:
    """The study's wrong sensitivities, each family from no error to a large one.

    Parameters
    ----------
    quick : bool
        A coarse grid of sizes per family (the smoke test) instead of the full one.

    Returns
    -------
    list of Perturbation
        The families ``"scaled"``, ``"rotated"``, ``"random"``, ``"frozen"``, ``"broyden"``
        and ``"rls"`` in that order, each over its grid of sizes in increasing order.
    """
    scales = (0.1, 0.3, 0.5, 0.7, 1.0, 2.0, 10.0) if quick else \
        (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 1.0, 2.0, 5.0, 10.0)
    angles = (0.0, 45.0, 80.0, 100.0) if quick else (0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 85.0,
                                                      95.0, 120.0)
    errors = (0.0, 0.3, 1.0) if quick else (0.0, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5, 2.0)
    far = (0.0, 0.5, 1.0) if quick else (0.0, 0.25, 0.5, 0.75, 1.0)
    out = [Perturbation("scaled", s, _scaled(s)) for s in scales]
    out += [Perturbation("rotated", a, _rotated(a)) for a in angles]
    out += [Perturbation("random", e, _random(e)) for e in errors]
    out += [Perturbation("frozen", t, _frozen(t)) for t in far]
    out += [Perturbation("broyden", t, _broyden(t)) for t in far]
    out += [Perturbation("rls", t, _rls(t)) for t in far]
    return out
