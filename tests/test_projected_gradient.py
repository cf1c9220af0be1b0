"""The paper's controller on the paper's example and on problems with known solutions."""

from __future__ import annotations

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import analysis, errors
from feedbackopt._qp import solve_qp_once
from feedbackopt.examples import haberle2021

STARTS = [(0.5, -0.5), (0.0, 0.0), (0.9, -0.9), (-0.9, 0.5), (1.0, -1.0), (-1.0, -1.0),
          (1.0, 1.0), (-0.3, 0.8)]
STEP_SIZES = [0.01, 0.05, 0.2, 1.0, 5.0, 100.0]  # every alpha tried up to 1e4 converges here


def test_reference_has_one_local_minimizer(reference_minimizers: np.ndarray) -> None:
    # the independent multi-start finds a single local minimizer: the corner of u2 = 1 and h = 0
    assert reference_minimizers.shape == (1, 2)
    np.testing.assert_allclose(reference_minimizers[0], [-0.5, 1.0], atol=1e-7)


@pytest.mark.parametrize("alpha", STEP_SIZES)
@pytest.mark.parametrize("u0", STARTS)
def test_reaches_local_minimizer(example: haberle2021.Example, reference_minimizers: np.ndarray,
                                 u0: tuple[float, float], alpha: float) -> None:
    res = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, alpha), u0, 5000)
    assert res.status == "converged", res.message
    np.testing.assert_allclose(res.u_final, reference_minimizers[0], atol=1e-8)
    kkt = analysis.kkt_residual(example.problem, res.u_final, res.y_final, haberle2021.jacobian,
                                res.input_multipliers[-1], res.output_multipliers[-1])
    assert kkt.max < 1e-8
    # Lemma 2: inputs stay in U at every step
    assert np.all(res.u >= -1.0) and np.all(res.u <= 1.0)
    # Lemma 3 at every step, with l_i = 6 the exact Lipschitz constant of C_i dh/du on U
    res3 = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, alpha), u0, 5000,
                       output_lipschitz=haberle2021.OUTPUT_LIPSCHITZ)
    assert res3.lemma3_holds is True


def test_fixed_point_multipliers_are_kkt_multipliers(example: haberle2021.Example) -> None:
    res = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.1), (0, 0), 1000)
    # grad Phi~(-0.5, 1) = (0.5, -2.5); rows of U: u1<=1, u2<=1, -u1<=1, -u2<=1; rows of Y: y<=1, -y<=0
    np.testing.assert_allclose(res.input_multipliers[-1], [0.0, 3.5, 0.0, 0.0], atol=1e-10)
    np.testing.assert_allclose(res.output_multipliers[-1], [0.0, 0.5], atol=1e-10)
    # multipliers estimated independently by NNLS agree
    kkt = analysis.kkt_residual(example.problem, res.u_final, res.y_final, haberle2021.jacobian)
    np.testing.assert_allclose(kkt.output_multipliers, [0.0, 0.5], atol=1e-10)


def test_step_matches_independent_qp(example: haberle2021.Example) -> None:
    """sigma_hat from the persistent DAQP workspace equals a fresh QP solved by Clarabel."""
    import qpsolvers

    rng = np.random.default_rng(3)
    ctrl = fo.ProjectedGradient(example.problem, 0.3, sensitivity=haberle2021.jacobian)
    for u in rng.uniform(-1, 1, size=(30, 2)):
        y = haberle2021.h(u)
        alpha = 0.3
        jac = haberle2021.jacobian(u)
        grad = haberle2021.reduced_gradient(u)
        g_rows = np.vstack([jac, -jac])
        h_rows = np.array([(1 - y[0]) / alpha, y[0] / alpha])
        w_ref = qpsolvers.solve_qp(np.eye(2), grad, g_rows, h_rows, lb=(-1 - u) / alpha,
                                   ub=(1 - u) / alpha, solver="clarabel")
        try:
            info = ctrl.step(u, y)
        except errors.InfeasibleStepError:
            assert w_ref is None
            continue
        np.testing.assert_allclose(info.direction, w_ref, atol=1e-6)


def test_other_solver_same_trajectory(example: haberle2021.Example) -> None:
    a = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.05), (0.9, -0.9), 500)
    b = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.05, solver="clarabel"),
                    (0.9, -0.9), 500, tol=1e-6)
    k = min(a.n_steps, b.n_steps)
    np.testing.assert_allclose(a.u[:k], b.u[:k], atol=1e-5)


def test_polyhedron_input_set_gives_same_trajectory(example: haberle2021.Example) -> None:
    poly = fo.Polyhedron(np.vstack([np.eye(2), -np.eye(2)]), np.ones(4))
    out_poly = fo.Polyhedron(np.array([[1.0], [-1.0]]), np.array([1.0, 0.0]))
    pb = fo.Problem(example.problem.cost, poly, out_poly)
    a = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.05), (0.9, -0.9), 500)
    b = fo.simulate(example.plant, fo.ProjectedGradient(pb, 0.05), (0.9, -0.9), 500)
    assert b.status == "converged"
    np.testing.assert_allclose(a.u, b.u, atol=1e-9)
    np.testing.assert_allclose(b.input_multipliers[-1], [0.0, 3.5, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(b.output_multipliers[-1], [0.0, 0.5], atol=1e-9)


def test_hessian_metric(example: haberle2021.Example) -> None:
    for metric in (haberle2021.reduced_hessian(), haberle2021.reduced_hessian):
        res = fo.simulate(example.plant,
                          fo.ProjectedGradient(example.problem, 0.1, metric=metric), (0, 0), 2000)
        assert res.status == "converged"
        np.testing.assert_allclose(res.u_final, [-0.5, 1.0], atol=1e-8)
    # the metric changes the path: the first Newton step from the interior points at the
    # unconstrained minimizer (-1.2, 2.6)
    ctrl = fo.ProjectedGradient(example.problem, 1e-3, sensitivity=haberle2021.jacobian,
                                metric=haberle2021.reduced_hessian())
    u = np.array([0.0, 0.0])
    w = ctrl.step(u, haberle2021.h(u)).direction
    newton = np.array([-1.2, 2.6]) - u
    np.testing.assert_allclose(w / np.linalg.norm(w), newton / np.linalg.norm(newton), atol=1e-9)


def test_lyapunov_nonincreasing_below_alpha_star(example: haberle2021.Example) -> None:
    checked = 0
    for u0 in STARTS:
        for alpha in (0.01, 0.05, 0.1, 0.2):
            res = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, alpha), u0, 3000)
            bound = analysis.step_size_bound(example.problem, haberle2021.h, haberle2021.jacobian,
                                             step_size=alpha, points=res.u)
            np.testing.assert_allclose(bound.output_lipschitz, [6.0, 6.0], rtol=1e-4)
            assert bound.cost_lipschitz == pytest.approx((5 + np.sqrt(5)) / 2, rel=1e-6)
            if alpha < bound.alpha_star:
                checked += 1
                v = analysis.lyapunov(example.problem, haberle2021.h, res.u,
                                      bound.multiplier_bound)
                assert np.all(np.diff(v) <= 1e-12)
    assert checked >= 5  # the certified case is actually exercised


def test_step_size_bound_on_all_of_u(example: haberle2021.Example) -> None:
    bound = analysis.step_size_bound(example.problem, haberle2021.h, haberle2021.jacobian,
                                     step_size=0.1, n_samples=200)
    assert bound.lambda_min_metric == pytest.approx(1.0)
    assert bound.alpha_star == pytest.approx(
        2 * 1.0 / (bound.cost_lipschitz + bound.multiplier_bound * bound.output_lipschitz.sum()))
    assert set(bound.method) == {"cost_lipschitz", "output_lipschitz", "multiplier_bound",
                                 "lambda_min_metric"}


def _linear_problem(seed: int):  # noqa: ANN202
    """h(u) = M u + c, Phi = 1/2 ||u - r||^2 + s^T y: a convex QP with a unique solution."""
    rng = np.random.default_rng(seed)
    p, n = 3, 2
    m = rng.normal(size=(n, p))
    c = rng.normal(size=n) * 0.1
    r = rng.normal(size=p) * 2
    s = rng.normal(size=n)
    cost = fo.Cost(lambda u, y: 0.5 * float((u - r) @ (u - r)) + float(s @ y),
                   lambda u, y: u - r, lambda u, y: s)
    pb = fo.Problem(cost, fo.Box(-np.ones(p), np.ones(p)), fo.Box([-0.3, -np.inf], [0.3, 0.2]))
    plant = fo.StaticPlant(lambda u: m @ u + c, lambda u: m, n_inputs=p)
    return pb, plant, m, c, r, s


@pytest.mark.parametrize("seed", range(5))
def test_linear_plant_reaches_qp_optimum(seed: int) -> None:
    pb, plant, m, c, r, s = _linear_problem(seed)
    # reference: the QP min 1/2||u-r||^2 + s^T M u s.t. box and output rows, solved directly
    ref = solve_qp_once(np.eye(3), -r + m.T @ s, m, -np.ones(3), np.ones(3),
                        np.array([-0.3, -np.inf]) - c, np.array([0.3, 0.2]) - c)
    assert ref.x is not None
    res = fo.simulate(plant, fo.ProjectedGradient(pb, 0.5), np.zeros(3), 5000)
    assert res.status == "converged"
    np.testing.assert_allclose(res.u_final, ref.x, atol=1e-7)


def test_inexact_sensitivity_keeps_feasible_equilibria(example: haberle2021.Example) -> None:
    """An error in dh/du does not affect feasibility of equilibria (end of sec. IV)."""
    def wrong(u: np.ndarray) -> np.ndarray:
        return 0.7 * haberle2021.jacobian(u) + np.array([[0.0, 0.2]])

    res = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.05, sensitivity=wrong),
                      (0.5, -0.5), 5000)
    assert res.status == "converged"
    assert res.violation[-1] <= 1e-8
    assert np.all(np.abs(res.u_final) <= 1.0)


def test_noisy_measurements_stay_near_optimum() -> None:
    ex = haberle2021.make(measurement_noise=1e-3, seed=7)
    res = fo.simulate(ex.plant, fo.ProjectedGradient(ex.problem, 0.05), (0.0, 0.0), 400)
    assert res.status == "max_steps"  # noise never lets the residual vanish
    assert np.linalg.norm(res.u[-100:] - [-0.5, 1.0], axis=1).max() < 0.02


class _DisturbedPlant:
    """y = u + offset, where the offset jumps at step 5 so that Y can no longer be met."""

    n_inputs = 1
    n_outputs = 1

    def __init__(self) -> None:
        self.calls = 0

    @property
    def jacobian(self):  # noqa: ANN201
        return lambda u: np.ones((1, 1))

    def apply(self, u: np.ndarray) -> np.ndarray:
        self.calls += 1
        return u + (0.0 if self.calls <= 5 else 3.0)

    def reset(self) -> None:
        self.calls = 0


def _disturbed_problem() -> fo.Problem:
    cost = fo.Cost(lambda u, y: float(u[0] ** 2), lambda u, y: 2 * u, lambda u, y: np.zeros(1))
    return fo.Problem(cost, fo.Box([-1.0], [1.0]), fo.Box([-np.inf], [0.5]))


def test_infeasible_step_raises_or_becomes_status() -> None:
    ctrl = fo.ProjectedGradient(_disturbed_problem(), 0.5, sensitivity=np.ones((1, 1)))
    with pytest.raises(errors.InfeasibleStepError, match=r"row 0 \(1\*y\[0\] <= 0.5") as info:
        ctrl.step(np.array([0.0]), np.array([3.0]))
    assert info.value.conflicting_rows == (0,)
    assert info.value.slack[0] == pytest.approx(1.5, abs=1e-6)  # y + alpha*w <= 0.5, w >= -2
    res = fo.simulate(_DisturbedPlant(), fo.ProjectedGradient(_disturbed_problem(), 0.05),
                      [0.8], 50)
    assert res.status == "infeasible"
    assert "row 0" in res.message
    assert res.n_steps == 5  # five steps ran; the 6th measurement made the QP infeasible
    assert res.u.shape == (6, 1)
    # first step: projection onto y <= 0.5; then u+ = u - alpha * 2u
    np.testing.assert_allclose(res.u[:, 0], np.r_[0.8, 0.5 * 0.9 ** np.arange(5)])
    assert isinstance(res.error, errors.InfeasibleStepError)


def test_infeasible_step_relaxed() -> None:
    ctrl = fo.ProjectedGradient(_disturbed_problem(), 0.05, on_infeasible="relax")
    res = fo.simulate(_DisturbedPlant(), ctrl, [0.8], 30)
    assert res.relaxed[5:].all() and not res.relaxed[:5].any()
    assert "relaxed output rows" in res.message
    # relaxed steps push u to its lower limit to reduce the violation as much as possible
    np.testing.assert_allclose(res.u_final, [-1.0], atol=1e-9)
    assert res.slack[-1, 0] > 0
    # stationary relaxed steps while the violation remains: infeasible, named, early
    assert res.status == "infeasible"
    assert "cannot be met" in res.message and "y[0] <= 0.5" in res.message
    assert res.n_steps < 30


def test_alpha_star_over_feasible_set_certifies_small_steps(example: haberle2021.Example) -> None:
    """xi taken over U~: alpha* ~ 0.07 certifies alpha = 0.01 and 0.05, and V never increases."""
    for alpha in (0.01, 0.05):
        bound = analysis.step_size_bound(example.problem, haberle2021.h, haberle2021.jacobian,
                                         step_size=alpha, n_samples=300, feasible_only=True)
        assert bound.certifies
        assert 0.05 < bound.alpha_star < 0.1
        for u0 in [(0.0, 0.0), (-0.8, -0.7), (0.3, 0.9), (-0.2, -0.3)]:
            assert example.problem.output_violation(haberle2021.h(np.array(u0))) == 0.0
            res = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, alpha), u0, 3000)
            v = analysis.lyapunov(example.problem, haberle2021.h, res.u, bound.multiplier_bound)
            assert np.all(np.diff(v) <= 1e-12)
    # over all of U (the paper's definition) the bound stays below alpha: never certifies
    whole = analysis.step_size_bound(example.problem, haberle2021.h, haberle2021.jacobian,
                                     step_size=0.01, n_samples=300)
    assert not whole.certifies


def test_first_step_infeasible_through_a_zero_sensitivity_row() -> None:
    """An output the inputs cannot move (a zero row of dh/du) outside Y: DAQP's setup itself fails."""
    cost = fo.Cost(lambda u, y: float(u @ u), lambda u, y: 2 * u, lambda u, y: np.zeros(2))
    pb = fo.Problem(cost, fo.Box([-1.0, -1.0], [1.0, 1.0]), fo.Box([-np.inf, -np.inf], [0.99, 5.0]))
    jac = np.array([[0.0, 0.0], [1.0, 1.0]])
    plant = fo.StaticPlant(lambda u: np.array([1.0, u[0] + u[1]]), lambda u: jac, n_inputs=2)
    for solver in ("daqp", "clarabel"):
        res = fo.simulate(plant, fo.ProjectedGradient(pb, 0.1, solver=solver), [0.5, 0.5], 10)
        assert res.status == "infeasible", (solver, res.message)
        assert "row 0 (1*y[0] <= 0.99; needs relaxing by 0.01)" in res.message
        relaxed = fo.simulate(plant, fo.ProjectedGradient(pb, 0.1, solver=solver,
                                                          on_infeasible="relax"), [0.5, 0.5], 200)
        assert relaxed.relaxed.all()
        np.testing.assert_allclose(relaxed.slack[:, 0], 0.01, atol=1e-8)
        np.testing.assert_allclose(relaxed.u_final, [0.0, 0.0], atol=1e-6)  # the rest is optimized


def _held_row_plant(held: float, n_free: int = 1) -> tuple[fo.Problem, fo.StaticPlant]:
    """y[0] = ``held`` whatever u (a slack bus's voltage), bound 0.99; y[1:] = u0 + u1."""
    cost = fo.Cost(lambda u, y: float(u @ u), lambda u, y: 2 * u, lambda u, y: np.zeros(1 + n_free))
    pb = fo.Problem(cost, fo.Box([-1.0, -1.0], [1.0, 1.0]),
                    fo.Box(np.full(1 + n_free, -np.inf), np.r_[0.99, np.full(n_free, 5.0)]))
    jac = np.vstack((np.zeros((1, 2)), np.ones((n_free, 2))))
    plant = fo.StaticPlant(lambda u: np.r_[held, np.full(n_free, u[0] + u[1])], lambda u: jac,
                           n_inputs=2)
    return pb, plant


@pytest.mark.parametrize("solver", ["daqp", "clarabel"])
def test_a_held_row_over_its_bound_by_rounding_is_not_infeasible(solver: str) -> None:
    """A row no input moves, over its bound by less than 1e-8 of it (the power flow's rounding
    at a slack bus on the edge of its band): the run converges; by 1e-7 it is infeasible."""
    pb, plant = _held_row_plant(0.99 + 5e-9)
    res = fo.simulate(plant, fo.ProjectedGradient(pb, 0.1, solver=solver), [0.5, 0.5], 300)
    assert res.status == "converged", res.message
    assert not res.relaxed.any()
    np.testing.assert_allclose(res.u_final, [0.0, 0.0], atol=1e-6)
    pb, plant = _held_row_plant(0.99 + 1e-7)
    res = fo.simulate(plant, fo.ProjectedGradient(pb, 0.1, solver=solver), [0.5, 0.5], 300)
    assert res.status == "infeasible", res.message
    assert "row 0 (1*y[0] <= 0.99; needs relaxing by 1e-07)" in res.message


def test_relaxed_qp_of_thousands_of_rows_is_solved_sparse() -> None:
    """The relaxed QP (one slack per output row) above RELAXED_DENSE_MAX variables: built
    sparse, its relaxation the row's excess, the free rows untouched."""
    from feedbackopt.controllers.steps import relaxed

    pb, plant = _held_row_plant(1.0, n_free=relaxed.RELAXED_DENSE_MAX + 500)
    res = fo.simulate(plant, fo.ProjectedGradient(pb, 0.1, on_infeasible="relax"), [0.5, 0.5], 3)
    assert res.relaxed.all()
    np.testing.assert_allclose(res.slack[:, 0], 0.01, atol=1e-7)
    assert np.all(np.abs(res.slack[:, 1:]) < 1e-7)
    np.testing.assert_allclose(res.u[1], 0.8 * np.r_[0.5, 0.5], atol=1e-6)  # u - 0.1 * 2u


@pytest.mark.parametrize("scale", [1e-9, 1e-7, 1e-4, 1e4, 1e7])
def test_output_units_do_not_change_the_trajectory(example: haberle2021.Example, scale: float) -> None:
    """Outputs in badly scaled units (W with tiny sensitivities, ...): the QP rows are scaled."""
    cost = fo.Cost(lambda u, y: haberle2021._phi(u, y / scale),
                   lambda u, y: haberle2021._grad_u(u, y / scale),
                   lambda u, y: haberle2021._grad_y(u, y) / scale)
    pb = fo.Problem(cost, fo.Box([-1, -1], [1, 1]), fo.Box([0.0], [scale]))
    plant = fo.StaticPlant(lambda u: scale * haberle2021.h(u),
                           lambda u: scale * haberle2021.jacobian(u), n_inputs=2)
    ref = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.05), (0.5, -0.5), 100)
    res = fo.simulate(plant, fo.ProjectedGradient(pb, 0.05), (0.5, -0.5), 100,
                      tol=1e-8 * min(scale, 1.0))
    assert res.status == "converged"
    np.testing.assert_allclose(res.u, ref.u, atol=1e-9)
    # multipliers are reported for the rows as given (in the scaled output units)
    np.testing.assert_allclose(res.output_multipliers[-1] * scale, [0.0, 0.5], atol=1e-8)


# -- the controller-side contract: every model value checked at every step (issue 9 items 2, 4)

def _after(k: int, good, bad):  # noqa: ANN001, ANN202
    """A model that returns ``good(...)`` for k calls, then ``bad(...)``."""
    calls = {"n": 0}

    def model(*args):  # noqa: ANN002, ANN202
        calls["n"] += 1
        return good(*args) if calls["n"] <= k else bad(*args)

    return model


def _cost(grad_u=None, grad_y=None) -> fo.Cost:  # noqa: ANN001
    ex = haberle2021.make()
    c = ex.problem.cost
    return fo.Cost(c.fun, grad_u or c.grad_u, grad_y or c.grad_y)


@pytest.mark.parametrize("name", ["ProjectedGradient", "PrimalDual", "Penalty"])
@pytest.mark.parametrize(("culprit", "bad", "expect"), [
    ("sensitivity", lambda u: np.array([[np.nan, 1.0]]), "non-finite"),
    ("sensitivity", lambda u: np.ones((2, 2)), r"shape \(1, 2\), got \(2, 2\)"),
    ("cost.grad_u", lambda u, y: np.array([1.0]), r"shape \(2,\), got shape \(1,\)"),
    ("cost.grad_y", lambda u, y: np.array([np.inf]), "non-finite"),
    ("cost.grad_u", lambda u, y: 1 / 0, "raised ZeroDivisionError"),
])
def test_a_model_failing_mid_run_is_a_model_error(name: str, culprit: str, bad, expect: str) -> None:  # noqa: ANN001
    ex = haberle2021.make()
    sens = haberle2021.jacobian
    cost = ex.problem.cost
    if culprit == "sensitivity":
        sens = _after(3, haberle2021.jacobian, bad)
    else:
        field = culprit.split(".")[1]
        cost = _cost(**{field: _after(3, getattr(cost, field), bad)})
    pb = fo.Problem(cost, ex.problem.input_set, ex.problem.output_set)
    opts = {"PrimalDual": {"dual_step_size": 1.0}, "Penalty": {"weight": 10.0}}.get(name, {})
    ctrl = getattr(fo, name)(pb, 0.01, sensitivity=sens, **opts)
    u = np.array([0.5, -0.5])
    with pytest.raises(errors.ModelError, match=expect) as info:
        for _ in range(5):
            assert np.isfinite(u).all()
            u = ctrl.step(u, haberle2021.h(u)).u_next
    assert info.value.culprit == culprit
    assert "step " in str(info.value)  # names the step
    if "raised" in expect:
        assert isinstance(info.value.__cause__, ZeroDivisionError)


@pytest.mark.parametrize(("bad", "expect"), [
    (lambda u: np.eye(1), r"shape \(2, 2\), got \(1, 1\)"),
    (lambda u: np.eye(3), r"shape \(2, 2\), got \(3, 3\)"),
    (lambda u: np.array([[1.0, 0.5], [0.0, 1.0]]), "symmetric"),
    (lambda u: np.diag([1.0, -1.0]), "positive definite"),
    (lambda u: np.diag([1.0, np.nan]), "non-finite"),
])
def test_a_callable_metric_is_checked_at_every_step(bad, expect: str) -> None:  # noqa: ANN001
    ex = haberle2021.make()
    ctrl = fo.ProjectedGradient(ex.problem, 0.1, sensitivity=haberle2021.jacobian,
                                metric=_after(2, lambda u: np.eye(2), bad))
    u = np.array([0.5, -0.5])
    u = ctrl.step(u, haberle2021.h(u)).u_next
    u = ctrl.step(u, haberle2021.h(u)).u_next  # the first two are fine
    with pytest.raises(errors.ModelError, match=expect) as info:
        ctrl.step(u, haberle2021.h(u))
    assert info.value.culprit == "metric" and "step 3" in str(info.value)


def test_a_run_with_a_failing_model_keeps_nan_away_from_the_plant() -> None:
    ex = haberle2021.make()
    sent = []

    class Recorder:
        n_inputs, n_outputs = 2, 1

        def apply(self, u):  # noqa: ANN001, ANN202
            sent.append(np.array(u))
            return haberle2021.h(u)

        def jacobian(self, u):  # noqa: ANN001, ANN202
            return haberle2021.jacobian(u)

    sens = _after(4, haberle2021.jacobian, lambda u: np.full((1, 2), np.nan))
    res = fo.simulate(Recorder(), fo.ProjectedGradient(ex.problem, 0.05, sensitivity=sens), [0.5, -0.5], 50)
    assert res.status == "model_error"
    assert all(np.isfinite(u).all() for u in sent)


@pytest.mark.parametrize("sparse", [False, True])
def test_cost_gradient_of_a_large_model_with_and_without_an_output_term(sparse: bool) -> None:
    """grad_u + J^T grad_y (eq. (7)); J^T 0 is not formed for a large J, NaN still caught."""
    import scipy.sparse as sp

    rng = np.random.default_rng(5)
    p, n = 40, 30  # J has 1200 >= 256 entries
    jac = rng.normal(size=(n, p)) * (rng.uniform(size=(n, p)) < 0.5)
    gu, gy = rng.normal(size=p), rng.normal(size=n)
    state = {"gy": gy}
    cost = fo.Cost(lambda u, y: 0.0, lambda u, y: gu, lambda u, y: state["gy"])
    pb = fo.Problem(cost, fo.Box(-np.ones(p), np.ones(p)), None, n_outputs=n)
    ctrl = fo.ProjectedGradient(pb, 0.1, sensitivity=sp.csr_matrix(jac) if sparse else jac)
    u, y = np.zeros(p), np.zeros(n)
    j = ctrl.sensitivity(u)
    np.testing.assert_allclose(ctrl.cost_gradient(u, y, j), gu + jac.T @ gy, rtol=1e-13)
    state["gy"] = np.zeros(n)
    np.testing.assert_array_equal(ctrl.cost_gradient(u, y, j), gu)
    state["gy"] = np.where(np.arange(n) == 7, np.nan, 0.0)
    with pytest.raises(errors.ModelError, match="non-finite") as info:
        ctrl.cost_gradient(u, y, j)
    assert info.value.culprit == "cost.grad_y"


def test_the_fast_step_record_is_a_stepinfo_like_any_other() -> None:
    import dataclasses

    from feedbackopt.controllers.base import StepInfo, make_step_info

    a, b = np.array([1.0, 2.0]), np.array([0.0, 3.0])
    kw = dict(u_next=a, direction=b, residual=0.5, input_multipliers=b, output_multipliers=a,
              active_input=b > 0, active_output=a > 0, relaxed=True, slack=b, n_kept_rows=7)
    fast, slow = make_step_info(**kw), StepInfo(**kw)
    assert type(fast) is StepInfo
    for f in dataclasses.fields(StepInfo):
        assert getattr(fast, f.name) is getattr(slow, f.name)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.residual = 1.0  # type: ignore[misc]
    ex = haberle2021.make()
    info = fo.ProjectedGradient(ex.problem, 0.1, sensitivity=haberle2021.jacobian).step(
        np.array([0.5, -0.5]), haberle2021.h(np.array([0.5, -0.5])))
    assert type(info) is StepInfo and dataclasses.replace(info, relaxed=True).relaxed
