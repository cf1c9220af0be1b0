"""A plant whose jacobian returns a scipy.sparse matrix: accepted wherever sensitivities are."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import feedbackopt as fo

J = sp.csr_matrix(np.array([[1.0, 2.0], [0.0, 1.0]]))
# min u'u - sum(J u)  s.t. -1 <= u <= 1, |J u| <= 1.5: the row u1 + 2 u2 <= 1.5 is active,
# multiplier 0.8, optimum u* = (0.1, 0.7) (2 u1 - 1 + mu = 0, 2 u2 - 3 + 2 mu = 0)
U_STAR = np.array([0.1, 0.7])


def _case() -> tuple[fo.StaticPlant, fo.Problem]:
    plant = fo.StaticPlant(lambda u: J @ u, n_inputs=2, jacobian=lambda u: J)
    cost = fo.Cost(lambda u, y: float(u @ u - y.sum()), lambda u, y: 2.0 * u,
                   lambda u, y: -np.ones(2))
    problem = fo.Problem(cost, fo.Box(-np.ones(2), np.ones(2)), fo.Box(np.full(2, -1.5), np.full(2, 1.5)))
    return plant, problem


def test_static_plant_takes_a_sparse_jacobian_and_keeps_it_sparse() -> None:
    plant, _ = _case()  # the shape check at construction no longer fails on it
    jac = plant.jacobian(np.zeros(2))
    assert sp.issparse(jac) and jac.dtype == np.float64
    np.testing.assert_array_equal(jac.toarray(), J.toarray())
    with pytest.raises(fo.errors.ShapeError, match=r"jacobian\(u\) must return shape \(2, 2\)"):
        fo.StaticPlant(lambda u: J @ u, n_inputs=2, jacobian=lambda u: sp.csr_matrix((3, 2)))


@pytest.mark.parametrize("make", [
    lambda p: fo.ProjectedGradient(p, 0.1),
    lambda p: fo.PrimalDual(p, 0.1, dual_step_size=0.1),
    lambda p: fo.ProjectedGradient(p, 0.1, sensitivity=J),
    lambda p: fo.ProjectedGradient(p, 0.1, sensitivity=lambda u: J, solver="clarabel"),
])
def test_controllers_reach_the_known_optimum_with_a_sparse_jacobian(make) -> None:  # noqa: ANN001
    plant, problem = _case()
    res = fo.simulate(plant, make(problem), u0=[0.0, 0.0], n_steps=2000)
    assert res.status == "converged"
    np.testing.assert_allclose(res.u_final, U_STAR, atol=1e-5)


def test_analysis_flow_and_the_check_take_a_sparse_jacobian() -> None:
    plant, problem = _case()
    res = fo.analysis.kkt_residual(problem, U_STAR, plant.steady_state(U_STAR), plant.jacobian,
                                   output_multipliers=[0.8, 0.0])
    assert res.max < 1e-12
    field = fo.flow.projected_gradient_field(problem, U_STAR, plant.steady_state, plant.jacobian)
    np.testing.assert_allclose(field, 0.0, atol=1e-9)  # a fixed point of eq. (22)
    flow = fo.flow.integrate_flow(problem, plant.steady_state, plant.jacobian, [0.0, 0.0],
                                  t_final=5.0, dt=1e-2)
    np.testing.assert_allclose(flow.u[-1], U_STAR, atol=1e-2)
    assert fo.analysis.check_sensitivity(plant, None, [0.2, 0.3]).ok
    noisy = fo.NoisyPlant(plant, noise_std=0.0, seed=0)
    assert sp.issparse(noisy.jacobian(U_STAR))
