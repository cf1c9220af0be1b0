"""ProjectedGradient's strategies (controllers/steps/*) against the reference path, with a
step size that changes from step to step (each strategy takes alpha per step)."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import scipy.sparse as sp

import feedbackopt as fo
from feedbackopt import _daqp_c, _kernels
from feedbackopt.controllers.steps import WorkingSetQP
from feedbackopt.examples import haberle2021

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent.parent / "benchmarks"))
import scale_problems  # noqa: E402

ALPHAS = (0.5, 0.5, 0.5, 0.25, 0.25, 0.7, 0.5, 0.1)


def _run(ctrl: fo.ProjectedGradient, h, u0: np.ndarray, alphas=ALPHAS) -> list[fo.StepInfo]:  # noqa: ANN001
    u, out = u0.copy(), []
    for a in alphas:
        ctrl.step_size = a
        info = ctrl.step(u, h(u))
        out.append(info)
        u = info.u_next
    return out


def _reference(problem: fo.Problem, jac, **kw) -> fo.ProjectedGradient:  # noqa: ANN001, ANN003
    ctrl = fo.ProjectedGradient(problem, ALPHAS[0], sensitivity=jac, **kw)
    ctrl._hot_path_applies = lambda: False  # type: ignore[method-assign]  # the reference path only
    return ctrl


@pytest.mark.skipif(not _kernels.available(), reason="numba not installed")
@pytest.mark.parametrize("lean", [True, False])
def test_the_compiled_step_takes_a_changing_step_size_as_the_reference_does(lean: bool) -> None:
    """Hot and lean steps rescale eq. (11)'s bounds when alpha changes: the reference's steps,
    bit for bit, and the same steps as a fresh controller built with each alpha."""
    pr = scale_problems.make("dense", 40)
    ctrl = fo.ProjectedGradient(pr.problem, ALPHAS[0], sensitivity=pr.jacobian, screening=False)
    if not lean:
        ctrl._bind_lean_step = lambda: False  # type: ignore[method-assign]
    fast = _run(ctrl, pr.h, pr.u0)
    assert ctrl._hot and ctrl._lean == (lean and _daqp_c.available())
    slow = _run(_reference(pr.problem, pr.jacobian, screening=False), pr.h, pr.u0)
    for a, b in zip(fast, slow, strict=True):
        assert np.array_equal(a.u_next, b.u_next)
        assert np.array_equal(a.output_multipliers, b.output_multipliers)
        assert a.residual == pytest.approx(b.residual, rel=1e-12)
    # the step after the change is the step of a controller built with the new alpha
    u = fast[2].u_next
    fresh = fo.ProjectedGradient(pr.problem, ALPHAS[3], sensitivity=pr.jacobian, screening=False)
    np.testing.assert_allclose(fresh.step(u, pr.h(u)).u_next, fast[3].u_next, rtol=0, atol=1e-12)


def test_the_reference_path_with_screening_and_a_polyhedral_set_follows_alpha() -> None:
    """Screened rows and constraint generation (polyhedral U) with alpha changing: each step
    equals the unscreened QP's step at that alpha."""
    ex = haberle2021.make()
    a = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 1.0]])
    b = np.array([1.0, 1.0, 1.0, 1.0, 0.3])
    pb = fo.Problem(ex.problem.cost, fo.Polyhedron(a, b), ex.problem.output_set)
    screened = _run(fo.ProjectedGradient(pb, 0.1, sensitivity=haberle2021.jacobian, screening=True),
                    haberle2021.h, np.zeros(2))
    plain = _run(fo.ProjectedGradient(pb, 0.1, sensitivity=haberle2021.jacobian, screening=False),
                 haberle2021.h, np.zeros(2))
    for x, y in zip(screened, plain, strict=True):
        np.testing.assert_allclose(x.u_next, y.u_next, rtol=0, atol=1e-12)
    # the known answer of the last step: a fresh controller at that alpha from the same point
    u = screened[-2].u_next
    fresh = fo.ProjectedGradient(pb, ALPHAS[-1], sensitivity=haberle2021.jacobian)
    np.testing.assert_allclose(fresh.step(u, haberle2021.h(u)).u_next, screened[-1].u_next, atol=1e-12)


def test_the_working_set_strategy_follows_alpha_as_the_dense_qp() -> None:
    """An operator sensitivity (rows and products): the working-set QP's steps with alpha
    changing equal the dense QP's over all rows."""
    pr = scale_problems.make("feeder", 60)
    jac = sp.csr_matrix(pr.jacobian)

    class Operator:
        shape = jac.shape

        def rows(self, index: np.ndarray) -> np.ndarray:
            return jac[index].toarray()

        def matvec(self, w: np.ndarray) -> np.ndarray:
            return jac @ w

        def rmatvec(self, v: np.ndarray) -> np.ndarray:
            return jac.T @ v

    op = Operator()
    ws = _run(fo.ProjectedGradient(pr.problem, ALPHAS[0], sensitivity=lambda u: op), pr.h, pr.u0)
    dense = _run(fo.ProjectedGradient(pr.problem, ALPHAS[0], sensitivity=jac.toarray(),
                                      screening=False), pr.h, pr.u0)
    for x, y in zip(ws, dense, strict=True):
        np.testing.assert_allclose(x.u_next, y.u_next, rtol=0, atol=1e-9)
        assert x.residual == pytest.approx(y.residual, rel=1e-7, abs=1e-9)
    qp = WorkingSetQP(pr.problem, relaxation_weight=1e6)  # alpha is the solve's argument
    u = pr.u0
    w = qp.solve(u, pr.h(u), op, u - pr.u0 + 1.0, np.eye(60), lambda: "here", 0.5)["w"]
    assert np.all(np.isfinite(w))
