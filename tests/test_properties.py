"""Property-based tests: the paper's invariants on random feasible problems."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import feedbackopt as fo
from feedbackopt import analysis


@st.composite
def random_problems(draw):  # noqa: ANN001, ANN201
    """h(u) = M u + c + beta sin(u_1): C_i dh/du is |beta_i|-Lipschitz; Y contains h(u_c)."""
    seed = draw(st.integers(0, 2**31 - 1))
    p = draw(st.integers(2, 3))
    n = draw(st.integers(1, 2))
    rng = np.random.default_rng(seed)
    m = rng.normal(size=(n, p))
    c = rng.normal(size=n) * 0.3
    beta = rng.uniform(-1.0, 1.0, size=n)
    chol = rng.normal(size=(p, p))
    q_mat = chol @ chol.T + 0.1 * np.eye(p)
    q_vec = rng.normal(size=p)
    r_vec = rng.normal(size=n)

    def h(u: np.ndarray) -> np.ndarray:
        return m @ u + c + beta * np.sin(u[0])

    def jac(u: np.ndarray) -> np.ndarray:
        j = m.copy()
        j[:, 0] += beta * np.cos(u[0])
        return j

    cost = fo.Cost(lambda u, y: 0.5 * float(u @ q_mat @ u) + float(q_vec @ u) + float(r_vec @ y),
                   lambda u, y: q_mat @ u + q_vec, lambda u, y: r_vec)
    u_c = rng.uniform(-1, 1, size=p)
    y_c = h(u_c)
    lower = y_c - rng.uniform(0.05, 1.0, size=n)
    upper = y_c + rng.uniform(0.05, 1.0, size=n)
    problem = fo.Problem(cost, fo.Box(-np.ones(p), np.ones(p)), fo.Box(lower, upper))
    plant = fo.StaticPlant(h, jac, n_inputs=p)
    u0 = rng.uniform(-1, 1, size=p)
    alpha = draw(st.sampled_from([0.01, 0.05, 0.2, 0.5]))
    return problem, plant, jac, u0, alpha, np.abs(beta)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_problems())
def test_invariants_on_random_problems(case) -> None:  # noqa: ANN001
    problem, plant, jac, u0, alpha, ell = case
    ctrl = fo.ProjectedGradient(problem, alpha, on_infeasible="relax")
    # rows of Y: upper rows then lower rows, each with l_i = |beta_i|
    res = fo.simulate(plant, ctrl, u0, 400, output_lipschitz=np.concatenate([ell, ell]))
    # Lemma 2: inputs stay in U at every step
    assert np.all(res.u >= -1.0) and np.all(res.u <= 1.0)
    # Lemma 3: every non-relaxed step's violation stays below its bound
    assert res.lemma3_holds is not False
    if res.status == "converged" and not res.relaxed.any():
        kkt = analysis.kkt_residual(problem, res.u_final, res.y_final, jac,
                                    res.input_multipliers[-1], res.output_multipliers[-1])
        # the stopping rule is relative: the step residual below tol times the problem's scale
        assert kkt.max < 10 * res.residual_tol
        assert res.violation[-1] <= res.violation_tol


@settings(max_examples=25, deadline=None)
@given(random_problems())
def test_sets_and_projection(case) -> None:  # noqa: ANN001
    problem, plant, _, u0, _, _ = case
    box = problem.input_set
    a, b = box.as_inequalities()
    far = 3.0 * np.sign(u0) + u0
    proj = box.project(far)
    assert box.contains(proj)
    # the same projection through the general polyhedron QP path
    poly = fo.Polyhedron(a, b)
    np.testing.assert_allclose(poly.project(far), proj, atol=1e-8)
    assert poly.contains(u0) and not poly.contains(far)
