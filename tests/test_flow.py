"""The projected gradient flow of the appendix: eq. (proj_operator), eq. (proj_grad), Lemma 6."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

import feedbackopt as fo
from feedbackopt import flow
from feedbackopt.errors import InvalidArgumentError
from feedbackopt.examples import haberle2021 as ex

HESS = ex.reduced_hessian()


@pytest.fixture(scope="module")
def problem() -> fo.Problem:
    return ex.make().problem


def field(problem: fo.Problem, u, metric=None) -> np.ndarray:
    return flow.projected_gradient_field(problem, np.asarray(u, float), ex.h, ex.jacobian,
                                         metric=metric)


def sigma(problem: fo.Problem, u, alpha: float, metric=None) -> np.ndarray:
    ctrl = fo.ProjectedGradient(problem, alpha, sensitivity=ex.jacobian, metric=metric)
    u = np.asarray(u, float)
    return ctrl.step(u, ex.h(u)).direction


# -- eq. (proj_operator) against closed forms -------------------------------------------------


def test_interior_point_is_not_projected(problem):
    u = np.array([0.0, 0.0])  # h = 0.5, all bounds inactive
    act_in, act_out = flow.active_constraints(problem, u, ex.h)
    assert not act_in.any() and not act_out.any()
    np.testing.assert_allclose(field(problem, u), -ex.reduced_gradient(u), atol=1e-14)


def test_box_face_removes_the_outward_component(problem):
    u = np.array([0.2, 1.0])  # u2 = 1 active; -grad = (-2.6, 1.8) points out of U
    np.testing.assert_allclose(field(problem, u), [-2.6, 0.0], atol=1e-9)


def test_output_face_identity_metric(problem):
    u = np.array([-0.125, 0.5])
    assert ex.h(u)[0] == pytest.approx(0.0, abs=1e-15)
    f = -ex.reduced_gradient(u)  # (-1.125, 3.125): decreases h, so h >= 0 binds
    n = ex.jacobian(u)[0]  # (1, -0.25)
    assert f @ n < 0
    expected = f - (f @ n) / (n @ n) * n  # Euclidean projection onto {w : n w >= 0}
    got = field(problem, u)
    np.testing.assert_allclose(got, expected, atol=1e-9)
    assert got @ n == pytest.approx(0.0, abs=1e-9)  # slides along the boundary


def test_output_face_hessian_metric(problem):
    u = np.array([-0.125, 0.5])
    ginv = np.linalg.inv(HESS)
    f = -ginv @ ex.reduced_gradient(u)
    n = ex.jacobian(u)[0]
    # G-norm projection onto {w : n w >= 0}: w = f - (n f)/(n G^-1 n) G^-1 n when n f < 0
    assert n @ f < 0
    expected = f - (n @ f) / (n @ ginv @ n) * (ginv @ n)
    np.testing.assert_allclose(field(problem, u, metric=HESS), expected, atol=1e-9)
    # and it differs from the Euclidean projection of the same vector
    eucl = f - (f @ n) / (n @ n) * n
    assert np.linalg.norm(expected - eucl) > 0.1


def test_kkt_point_is_an_equilibrium(problem):
    np.testing.assert_allclose(field(problem, [-0.5, 1.0]), [0.0, 0.0], atol=1e-9)


def test_projection_of_an_inward_vector_is_itself(problem):
    u = np.array([-0.125, 0.5])
    v = np.array([1.0, 0.0])  # increases h: inside the tangent cone of h >= 0
    got = flow.tangent_cone_projection(problem, u, v, ex.h, ex.jacobian)
    np.testing.assert_allclose(got, v, atol=1e-9)


# -- Lemma 6: sigma_alpha(u) -> Pi(u) as alpha -> 0 ---------------------------------------------


@pytest.mark.parametrize("u", [(0.0, 0.0), (0.2, 1.0), (-0.125, 0.5), (-0.5, 1.0), (-0.5, -1.0)],
                         ids=["interior", "box-active", "output-active", "kkt", "corner h=0, u2=-1"])
@pytest.mark.parametrize("metric", [None, HESS], ids=["G=I", "G=Hessian"])
def test_lemma6_limit(problem, u, metric):
    u = np.asarray(u, float)
    assert 0.0 <= ex.h(u)[0] <= 1.0
    pi = field(problem, u, metric)
    errors = [np.linalg.norm(sigma(problem, u, a, metric) - pi) for a in (1e-2, 1e-3, 1e-4)]
    assert max(errors) <= 1e-8


def test_lemma6_limit_is_reached_only_as_alpha_shrinks(problem):
    # h(u) = 1e-3: inactive, but a step of size alpha * |w| > 1e-3 meets the boundary
    u = np.array([-0.124, 0.5])
    assert ex.h(u)[0] == pytest.approx(1e-3)
    pi = field(problem, u)
    np.testing.assert_allclose(pi, -ex.reduced_gradient(u))  # no active row: unprojected
    err = {a: np.linalg.norm(sigma(problem, u, a) - pi) for a in (1e-1, 1e-2, 1e-3, 1e-4, 1e-5)}
    assert err[1e-1] > 1.0 and err[1e-2] > 1.0  # the linearized row (inactive_constraints2) binds
    assert err[1e-3] > 0.1
    assert err[1e-4] <= 1e-8 and err[1e-5] <= 1e-8
    assert err[1e-1] >= err[1e-3] >= err[1e-4]


def test_output_active_point_sigma_differs_from_unprojected(problem):
    # the limit is the *projected* vector, not -grad: Lemma 6 is not trivial there
    u = np.array([-0.125, 0.5])
    s = sigma(problem, u, 1e-4)
    assert np.linalg.norm(s + ex.reduced_gradient(u)) > 1.0


# -- the integrator of eq. (proj_grad) ------------------------------------------------------------


def _interior_solution(u0, t):
    ustar = np.linalg.solve(HESS, [-1.0, 4.0])  # unconstrained minimizer of Phi~
    return ustar + expm(-HESS * t) @ (np.asarray(u0) - ustar)


def test_interior_flow_matches_the_linear_ode_first_order(problem):
    u0 = np.array([0.0, 0.0])
    errs = []
    for dt in (2e-3, 1e-3):
        res = flow.integrate_flow(problem, ex.h, ex.jacobian, u0, t_final=0.1, dt=dt)
        assert res.status == "t_final" and res.n_restorations == 0
        assert res.t[-1] == pytest.approx(0.1)
        errs.append(np.linalg.norm(res.u_final - _interior_solution(u0, 0.1)))
    assert errs[0] < 1e-3
    assert errs[0] / errs[1] == pytest.approx(2.0, rel=0.05)  # first order


@pytest.fixture(scope="module")
def boundary_run(problem):
    return flow.integrate_flow(problem, ex.h, ex.jacobian, [-0.8, -0.7], t_final=3.0, dt=1e-3)


def test_flow_stays_feasible_and_reaches_the_kkt_point(boundary_run):
    r = boundary_run
    assert r.status == "converged"
    np.testing.assert_allclose(r.u_final, [-0.5, 1.0], atol=1e-9)
    assert r.violation.max() <= 1e-9
    assert r.t[-1] == pytest.approx(0.84, abs=0.01)  # reaches the vertex in finite time
    assert np.all(np.diff(r.cost) <= 1e-12)  # a gradient flow: Phi~ never increases


def test_flow_slides_along_the_curved_output_boundary(boundary_run):
    r = boundary_run
    hv = np.array([ex.h(u)[0] for u in r.u])
    # on the convex part (u2 > 0) an Euler step along the tangent drifts inside by O(dt^2)
    on = (np.abs(hv) <= 1e-5) & (r.u[:, 1] < 0.9)
    assert on.sum() > 250  # a long stretch on h = 0 ...
    u2_on = r.u[on, 1]
    assert u2_on.min() < -0.1 and u2_on.max() > 0.6  # ... over the bend of U~
    assert np.all(hv >= -1e-9)
    assert r.n_restorations > 100  # the steps that left U~ were brought back


def test_flow_step_halving_error_is_first_order(problem, boundary_run):
    half = flow.integrate_flow(problem, ex.h, ex.jacobian, [-0.8, -0.7], t_final=3.0, dt=5e-4)
    ref = np.column_stack([np.interp(boundary_run.t, half.t, half.u[:, i]) for i in range(2)])
    err = np.max(np.linalg.norm(ref - boundary_run.u, axis=1))
    assert 1e-4 < err < 5e-3


def test_flow_with_hessian_metric_reaches_the_same_point(problem):
    r = flow.integrate_flow(problem, ex.h, ex.jacobian, [-0.8, -0.7], t_final=3.0, dt=2e-3,
                            metric=HESS)
    assert r.status == "converged"
    np.testing.assert_allclose(r.u_final, [-0.5, 1.0], atol=1e-8)


def test_flow_rejects_an_infeasible_start(problem):
    with pytest.raises(InvalidArgumentError, match="not in U~"):
        flow.integrate_flow(problem, ex.h, ex.jacobian, [0.5, -0.5], t_final=1.0)


def test_flow_rejects_inconsistent_tolerances(problem):
    with pytest.raises(InvalidArgumentError, match="restore_tol"):
        flow.integrate_flow(problem, ex.h, ex.jacobian, [0.0, 0.0], t_final=1.0,
                            active_tol=1e-10, restore_tol=1e-9)
