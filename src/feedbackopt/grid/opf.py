"""Reference optima: the AC optimal power flow of the same problem.

:func:`reference_optimum` solves

.. math::

    \\min_u \\Phi(u, h(u)) \\quad\\text{s.t.}\\quad A u \\le b,\\; C h(u) \\le d

in the reduced space of the set-points with SciPy's SLSQP, where ``h`` is the
plant's own AC power flow (each evaluation runs the engine) and ``dh/du`` its
analytic sensitivity. Because the power-flow equations are solved exactly at
every iterate, this *is* the AC OPF of the problem the controller solves: same
engine, same loading definitions, same capability polygon; the only difference
to the controller's steady state is how it is found (an offline NLP solver that
evaluates ``h`` freely, against measurements along a closed loop).

Why not pandapower's ``runopp`` here: it has no S circle for ``sgen``, it needs
``calculate_voltage_angles=False``, ``init="pf"`` and ``ext_grid.controllable`` set on
SimBench nets, and on these set-point costs (quadratic in W, coefficients up to
1e6 per MW^2) its interior-point solver stopped at non-optimal points or did not
converge in our trials. (Its branch limits are on the current at both ends by default,
``OPF_FLOW_LIM = 2``, as the engines' loadings.) On a problem both can pose, a P/Q box
and a linear curtailment cost, it is the outside reference of docs/opf_reference.md
(``tests/test_opf_reference.py``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InvalidArgumentError, PlantError
from ..problem import Problem
from .plant import GridPlant

FloatArray = NDArray[np.float64]

__all__ = ["OPFResult", "reference_optimum", "compare_with_reference"]


@dataclass(frozen=True)
class OPFResult:
    """An optimal power flow's solution.

    Attributes
    ----------
    u : ndarray
        Optimal set-points (plant input units).
    y : ndarray
        The plant's outputs there.
    cost : float
        ``Phi(u, y)`` in the problem's units.
    violation : float
        Largest input or output constraint violation at ``u``.
    success : bool
        Whether the solver reports success.
    message : str
        The solver's message.
    n_power_flows : int
        Power flows the solver ran.
    """

    u: FloatArray
    y: FloatArray
    cost: float
    violation: float
    success: bool
    message: str
    n_power_flows: int


def _violation(problem: Problem, u: FloatArray, y: FloatArray) -> float:
    return max(problem.input_set.violation(u), problem.output_violation(y))


def reference_optimum(plant: GridPlant, problem: Problem, u0: Any, *, tol: float = 1e-11,
                      max_iter: int = 500) -> OPFResult:
    """The AC OPF of ``problem`` on ``plant``, by SLSQP in the space of set-points.

    Parameters
    ----------
    plant : GridPlant
        Its power flow is ``h``; its analytic sensitivity is ``dh/du``.
    problem : Problem
        Cost, input set and output set (e.g. from :func:`grid_problem`).
    u0 : array_like
        Starting set-points (e.g. the controller's steady state, or ``plant.initial_input()``).
    tol : float
        SLSQP's ``ftol`` (1e-11: on lv_97bus, whose cost is about 1.3e3, SciPy 1.17's SLSQP
        stops at 1e-12 with "positive directional derivative" at the point it reaches with
        1e-11, the cost's rounding floor).
    max_iter : int
        SLSQP's iteration limit.

    Returns
    -------
    OPFResult
    """
    from scipy.optimize import minimize

    u0 = np.asarray(u0, dtype=np.float64)
    if u0.shape != (plant.n_inputs,):
        raise InvalidArgumentError(f"u0 must have shape ({plant.n_inputs},), got {u0.shape}")
    a_in, b_in = problem.input_set.as_inequalities()
    out = problem.output_set
    c_out, d_out = out.as_inequalities() if out is not None else (
        np.zeros((0, plant.n_outputs)), np.zeros(0))
    cost = problem.cost
    start = plant.n_power_flows

    def y_at(u: FloatArray) -> FloatArray:
        try:
            return plant.output_at(u)
        except PlantError:
            return np.full(plant.n_outputs, np.nan)

    def fun(u: FloatArray) -> float:
        y = y_at(u)
        return float(cost.fun(u, y)) if np.all(np.isfinite(y)) else 1e30

    def jac(u: FloatArray) -> FloatArray:
        y = y_at(u)
        return cost.total_gradient(u, y, plant.output_jacobian(u))

    constraints = [
        {"type": "ineq", "fun": lambda u: b_in - a_in @ u, "jac": lambda u: -a_in},
    ]
    if c_out.shape[0]:
        constraints.append({
            "type": "ineq",
            "fun": lambda u: d_out - c_out @ y_at(u),
            "jac": lambda u: -(c_out @ plant.output_jacobian(u)),
        })
    res = minimize(fun, u0, jac=jac, method="SLSQP", constraints=constraints,
                   options={"ftol": tol, "maxiter": max_iter})
    u = np.asarray(res.x, dtype=np.float64)
    y = plant.apply(u)
    return OPFResult(u, y, float(cost.fun(u, y)), _violation(problem, u, y), bool(res.success),
                     str(res.message), plant.n_power_flows - start)


def compare_with_reference(result: Any, reference: OPFResult) -> dict[str, float]:
    """Cost gap and violations of a controller's steady state against a reference optimum.

    Parameters
    ----------
    result : Result
        A :func:`feedbackopt.simulate` result.
    reference : OPFResult
        The reference optimum.

    Returns
    -------
    dict
        ``cost`` and ``reference_cost``, ``relative_gap = (cost - ref) / |ref|``,
        ``violation`` (the steady state's output violation), ``reference_violation``.
    """
    cost = float(result.cost[-1])
    return {
        "cost": cost,
        "reference_cost": reference.cost,
        "relative_gap": (cost - reference.cost) / max(abs(reference.cost), 1e-300),
        "violation": float(result.violation[-1]),
        "reference_violation": reference.violation,
    }
