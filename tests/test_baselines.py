"""The saddle-point and penalty baselines behave as section V and the introduction say."""

from __future__ import annotations

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import errors
from feedbackopt.examples import haberle2021

OPT = np.array([-0.5, 1.0])


@pytest.mark.parametrize("gamma, rho", [(0.1, 0.0), (0.5, 0.0), (0.1, 1.0), (1.0, 1.0)])
def test_primal_dual_converges_for_small_gamma(example: haberle2021.Example, gamma: float,
                                               rho: float) -> None:
    res = fo.simulate(example.plant, fo.PrimalDual(example.problem, 0.01, dual_step_size=gamma, augmentation=rho),
                      (0.5, -0.5), 20000)
    assert res.status == "converged", res.message
    np.testing.assert_allclose(res.u_final, OPT, atol=1e-6)
    # the dual variable converges to the KKT multiplier of -y <= 0
    np.testing.assert_allclose(res.output_multipliers[-1], [0.0, 0.5], atol=1e-4)
    # saddle-point schemes violate the output constraint during the transient
    assert res.violation[1:].max() > 1e-2


def test_primal_dual_oscillates_for_gamma_5_rho_1(example: haberle2021.Example) -> None:
    res = fo.simulate(example.plant, fo.PrimalDual(example.problem, 0.01, dual_step_size=5.0, augmentation=1.0),
                      (0.5, -0.5), 20000)
    assert res.status == "max_steps"
    tail = res.u[-2000:, 0]
    assert np.ptp(tail) > 0.02  # a sustained oscillation of u1 ...
    assert abs(tail.mean() - OPT[0]) < 0.05  # ... around the optimum
    # it does not settle: the amplitude at the end is as large as earlier on
    assert np.ptp(res.u[-2000:, 0]) > 0.5 * np.ptp(res.u[-6000:-4000, 0])


def test_primal_dual_unstable_for_gamma_5_rho_1000(example: haberle2021.Example) -> None:
    res = fo.simulate(example.plant, fo.PrimalDual(example.problem, 0.01, dual_step_size=5.0, augmentation=1000.0),
                      (0.5, -0.5), 5000)
    # a limit cycle is a status, named within a few dozen steps of it starting
    assert res.status == "oscillating", res.message
    assert "repeats every" in res.message
    assert res.n_steps < 500
    tail = res.u[-(res.n_steps // 2):]
    assert np.ptp(tail, axis=0).min() > 1.5  # bounces across the whole box U
    assert res.violation[-500:].max() > 0.1


def test_penalty_violates_by_order_one_over_weight(example: haberle2021.Example) -> None:
    final_violation = []
    for weight in (10.0, 100.0, 1000.0):
        res = fo.simulate(example.plant, fo.Penalty(example.problem, 1e-3, weight=weight), (0.0, 0.0),
                          30000, tol=1e-10)
        assert np.all(np.abs(res.u) <= 1.0)
        final_violation.append(res.violation[-1])
    # on u2 = 1 the penalized cost is 1.5 u1^2 + 2 u1 - 1 + weight/2 (u1 + 0.5)^2 for u1 < -0.5:
    # its minimizer violates y = u1 + 0.5 >= 0 by exactly 0.5 / (weight + 3), i.e. ~ mu*/weight
    v = np.array(final_violation)
    np.testing.assert_allclose(v, 0.5 / (np.array([10.0, 100.0, 1000.0]) + 3.0), rtol=1e-6)


def test_projected_gradient_has_no_oscillation(example: haberle2021.Example) -> None:
    """Benign convergence: from a feasible start the cost decreases monotonically."""
    res = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.01), (0.0, 0.0), 5000)
    reduced = np.array([haberle2021.reduced_cost(u) for u in res.u])
    assert np.all(np.diff(reduced) <= 1e-12)


def test_penalty_fixed_point_outside_y_is_reported(example: haberle2021.Example) -> None:
    res = fo.simulate(example.plant, fo.Penalty(example.problem, 1e-2, weight=10.0), (0.0, 0.0), 3000,
                      tol=1e-8)
    assert res.status == "max_steps"
    assert "the input is stationary" in res.message and "remains" in res.message


def test_old_positional_calls_warn_and_keep_working(example: haberle2021.Example) -> None:
    with pytest.warns(DeprecationWarning, match=r"dual_step_size=\.\.\., augmentation=\.\.\."):
        old = fo.PrimalDual(example.problem, 0.01, 5.0, 1.0)
    new = fo.PrimalDual(example.problem, 0.01, dual_step_size=5.0, augmentation=1.0)
    assert (old.dual_step_size, old.augmentation) == (new.dual_step_size, new.augmentation) == (5.0, 1.0)
    with pytest.warns(DeprecationWarning, match=r"weight=\.\.\."):
        assert fo.Penalty(example.problem, 1e-2, 10.0).weight == 10.0
    with pytest.warns(DeprecationWarning, match=r"sensitivity=\.\.\."):
        pg = fo.ProjectedGradient(example.problem, 0.1, haberle2021.jacobian)
    info = pg.step(np.array([0.2, 0.1]), haberle2021.h(np.array([0.2, 0.1])))
    ref = fo.ProjectedGradient(example.problem, 0.1, sensitivity=haberle2021.jacobian).step(
        np.array([0.2, 0.1]), haberle2021.h(np.array([0.2, 0.1])))
    np.testing.assert_array_equal(info.u_next, ref.u_next)
    with pytest.raises(errors.InvalidTypeError, match="both positionally and as a keyword"):
        fo.Penalty(example.problem, 1e-2, 10.0, weight=3.0)


def test_registry_builds_every_controller(example: haberle2021.Example) -> None:
    from feedbackopt.controllers import controller_class, controller_names, make_controller

    assert controller_names() == ["penalty", "primal-dual", "projected-gradient", "zeroth-order"]
    assert controller_class("primal-dual") is fo.PrimalDual
    ctrl = make_controller("penalty", example.problem, step_size=1e-2, weight=10.0)
    assert isinstance(ctrl, fo.Penalty) and ctrl.weight == 10.0
    with pytest.raises(errors.InvalidArgumentError, match=r"unknown controller 'newton'.*'penalty'"):
        controller_class("newton")


def test_penalty_is_primal_dual_primal_step_with_zero_dual(example: haberle2021.Example) -> None:
    u = np.array([0.6, -0.2])
    y = haberle2021.h(u) + 0.7  # violates y <= 1
    pen = fo.Penalty(example.problem, 0.05, weight=30.0, sensitivity=haberle2021.jacobian)
    pd = fo.PrimalDual(example.problem, 0.05, dual_step_size=1.0, augmentation=30.0,
                       sensitivity=haberle2021.jacobian)
    a, b = pen.step(u, y), pd.step(u, y)
    np.testing.assert_allclose(a.u_next, b.u_next, rtol=0, atol=1e-15)
    g = float(y[0] - 1.0)
    jac = haberle2021.jacobian(u)
    grad = haberle2021._grad_u(u, y) + jac.T @ haberle2021._grad_y(u, y) + 30.0 * g * jac[0]
    np.testing.assert_allclose(a.u_next, np.clip(u - 0.05 * grad, -1, 1), atol=1e-15)
