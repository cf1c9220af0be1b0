"""ProjectedGradient(damping=kappa): the damped output rows (issue 20, item 4)."""

from __future__ import annotations

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import errors
from feedbackopt.examples import haberle2021 as ex


def _pushing_problem() -> tuple[fo.Problem, fo.StaticPlant]:
    """y = u1 + u2 <= 1 with a cost that pulls u to (2, 2): the output row binds at the optimum."""
    jac = np.array([[1.0, 1.0]])
    plant = fo.StaticPlant(lambda u: jac @ u, lambda u: jac, n_inputs=2)
    cost = fo.Cost(lambda u, y: float((u - 2.0) @ (u - 2.0)), lambda u, y: 2.0 * (u - 2.0),
                   lambda u, y: np.zeros(1))
    return fo.Problem(cost, fo.Box([-3, -3], [3, 3]), fo.Box([-10.0], [1.0])), plant


@pytest.mark.parametrize("kappa", [1.0, 0.5, 0.2])
def test_violation_decays_by_one_minus_kappa_per_step_on_an_affine_plant(kappa):
    problem, plant = _pushing_problem()
    ctrl = fo.ProjectedGradient(problem, 0.05, damping=kappa)
    res = fo.simulate(plant, ctrl, [1.5, 1.5], 400, tol=1e-10)  # y0 = 3: violation 2
    v = res.violation[:6]
    np.testing.assert_allclose(v, 2.0 * (1.0 - kappa) ** np.arange(v.size), atol=1e-9)
    assert v.size == 6 or kappa == 1.0
    # the same fixed point as eq. (7): the KKT point (0.5, 0.5)
    assert res.status == "converged"
    np.testing.assert_allclose(res.u[-1], [0.5, 0.5], atol=1e-7)


@pytest.mark.parametrize("kappa", [0.5, 0.1])
def test_damped_step_keeps_the_paper_example_optimum(kappa):
    example = ex.make()
    for u0 in ([0.5, -0.5], [-1.0, -1.0], [1.0, 1.0]):
        res = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.1,
                                                              damping=kappa), u0, 3000, tol=1e-10)
        assert res.status == "converged"
        np.testing.assert_allclose(res.u[-1], [-0.5, 1.0], atol=1e-7)
        assert res.violation[-1] <= 1e-10


def test_damping_out_of_range_names_the_argument():
    example = ex.make()
    for bad in (0.0, -0.5, 1.5):
        with pytest.raises(errors.InvalidArgumentError, match="damping"):
            fo.ProjectedGradient(example.problem, 0.1, damping=bad)
