"""The QP layer (feedbackopt._qp): arrays in, verified answers out, whatever the backend."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import scipy.sparse as sp

import feedbackopt as fo
from feedbackopt import _qp, errors
from feedbackopt.examples import haberle2021

OPT = np.array([-0.5, 1.0])
BACKENDS = [s for s in ("osqp", "piqp", "clarabel", "highs", "proxqp") if s in _qp.available_solvers()]


def _box_qp() -> tuple[np.ndarray, ...]:
    """min 1/2 |x|^2 - [2, 0.5] x  s.t. -1 <= x <= 1, x0 + x1 <= 1.2: x* = [1, 0.2].

    KKT: x0 = 2 - 0.7 - 0.3 (bound x0 <= 1 and the row active), x1 = 0.5 - 0.3.
    """
    H = np.eye(2)
    f = np.array([-2.0, -0.5])
    R = np.array([[1.0, 1.0]])
    return H, f, R, np.array([-1.0, -1.0, -np.inf]), np.array([1.0, 1.0, 1.2])


def test_known_optimum_and_multipliers_verify() -> None:
    H, f, R, lo, hi = _box_qp()
    sol = _qp.solve_qp_once(H, f, R, lo[:2], hi[:2], lo[2:], hi[2:])
    np.testing.assert_allclose(sol.x, [1.0, 0.2], atol=1e-12)
    # stationarity: x - [2, .5] + lam_box + lam_row * [1, 1] = 0 (upper sides: > 0)
    np.testing.assert_allclose(sol.row_multipliers, [0.3], atol=1e-12)
    np.testing.assert_allclose(sol.var_multipliers, [0.7, 0.0], atol=1e-12)
    res = _qp.verify_solution(H, f, R, lo, hi, sol.x, sol.multipliers, 2)
    assert max(res) < 1e-14


@pytest.mark.parametrize("size", ["small", "large"])
def test_verification_catches_each_kind_of_wrong_answer(size: str) -> None:
    H, f, R, lo, hi = _box_qp()
    if size == "large":  # the numpy path: the same QP padded with 30 free variables
        k = 30
        H = np.eye(2 + k)
        f = np.concatenate((f, np.zeros(k)))
        R = np.hstack((R, np.zeros((1, k))))
        lo = np.concatenate((np.full(2 + k, -1.0), [-np.inf]))
        hi = np.concatenate((np.full(2 + k, 1.0), [1.2]))
    n = f.size
    x = np.zeros(n)
    x[:2] = [1.0, 0.2]
    lam = np.zeros(n + 1)
    lam[0], lam[-1] = 0.7, 0.3
    assert max(_qp.verify_solution(H, f, R, lo, hi, x, lam, n)) < 1e-14
    wrong_sign = lam.copy()
    wrong_sign[-1] = -0.3  # a lower-side multiplier on a row without a lower bound
    assert _qp.verify_solution(H, f, R, lo, hi, x, wrong_sign, n)[1] > 0.1
    off = x.copy()
    off[0] += 4.4e-6  # OSQP-like: close, but outside the bound
    assert _qp.verify_solution(H, f, R, lo, hi, off, lam, n)[0] > _qp.PRIMAL_TOL
    inactive = x.copy()
    inactive[:2] = [0.5, 0.2]  # interior point with the row's multiplier still on
    res = _qp.verify_solution(H, f, R, lo, hi, inactive, lam, n)
    assert res[1] > _qp.DUAL_TOL and res[2] > _qp.DUAL_TOL
    nan = x.copy()
    nan[1] = np.nan
    assert not _qp.verify_solution(H, f, R, lo, hi, nan, lam, n)[0] <= 1.0


@pytest.mark.parametrize("solver", BACKENDS)
def test_every_backend_gives_the_daqp_step_on_readmes_example(solver: str) -> None:
    """Issue 9 item 5: OSQP used to 'converge' 4.4e-6 from the optimum (KKT residual 0.5)."""
    ex = haberle2021.make()
    res = fo.simulate(ex.plant, fo.ProjectedGradient(ex.problem, 0.1, sensitivity=haberle2021.jacobian,
                                                     solver=solver), [0.5, -0.5], 1000)
    ref = fo.simulate(ex.plant, fo.ProjectedGradient(ex.problem, 0.1, sensitivity=haberle2021.jacobian,
                                                     solver="daqp"), [0.5, -0.5], 1000)
    assert res.status == "converged" and res.n_steps == ref.n_steps == 9
    np.testing.assert_allclose(res.u_final, OPT, atol=1e-12)
    np.testing.assert_allclose(res.u, ref.u, atol=1e-9)
    kkt = fo.analysis.kkt_residual(ex.problem, res.u_final, res.y_final, haberle2021.jacobian)
    assert kkt.max < 1e-12


def test_a_wrong_backend_answer_is_a_solver_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import qpsolvers

    real = qpsolvers.solve_problem

    def lying(problem, solver, **kw):  # noqa: ANN001, ANN003, ANN202
        sol = real(problem, solver=solver, **kw)
        sol.x = np.asarray(sol.x) * 0.0 + 0.3  # "found", but not the optimum
        sol.z = None if sol.z is None else np.zeros_like(sol.z)
        sol.z_box = None if sol.z_box is None else np.zeros_like(sol.z_box)
        return sol

    monkeypatch.setattr(qpsolvers, "solve_problem", lying)
    ex = haberle2021.make()
    u = np.array([0.9, 0.9])
    ref = fo.ProjectedGradient(ex.problem, 0.1, sensitivity=haberle2021.jacobian, solver="daqp")
    ctrl = fo.ProjectedGradient(ex.problem, 0.1, sensitivity=haberle2021.jacobian, solver="clarabel")
    # polishing (active-set refinement from the backend's point) repairs it into the true step ...
    np.testing.assert_allclose(ctrl.step(u, haberle2021.h(u)).u_next, ref.step(u, haberle2021.h(u)).u_next,
                               atol=1e-12)
    # ... and when it cannot, the unverified answer is refused
    monkeypatch.setattr(_qp, "_polish", lambda *args: None)
    with pytest.raises(errors.SolverError, match="does not verify: primal infeasibility"):
        ctrl.step(u, haberle2021.h(u))


def test_missing_and_unknown_solvers_say_what_to_do() -> None:
    if "scs" not in _qp.available_solvers():
        with pytest.raises(errors.MissingDependencyError, match=r"pip install scs.*solver='auto' picks"):
            _qp.check_solver_name("scs")
    with pytest.raises(errors.InvalidArgumentError, match=r"'auto' or one of the installed.*'nosuch'"):
        fo.ProjectedGradient(haberle2021.make().problem, 0.1, solver="nosuch")
    with pytest.raises(errors.InvalidTypeError, match="solver must be a string"):
        fo.PrimalDual(haberle2021.make().problem, 0.1, dual_step_size=1.0, solver=3)  # type: ignore[arg-type]


def test_auto_resolves_by_size_and_sparsity() -> None:
    assert _qp.resolve_solver("auto", n_vars=2, sparse=False) == "daqp"
    assert _qp.resolve_solver("auto", n_vars=3000, sparse=False) == "daqp"  # dense data: DAQP
    assert _qp.resolve_solver("auto", n_vars=_qp.AUTO_DENSE_MAX_VARS, sparse=True) == "daqp"
    assert _qp.resolve_solver("auto", n_vars=_qp.AUTO_DENSE_MAX_VARS + 1, sparse=True) == _qp.AUTO_SPARSE_SOLVER
    assert _qp.resolve_solver("clarabel", n_vars=10, sparse=True) == "clarabel"


def test_projection_works_on_arrays_dense_and_sparse() -> None:
    a = np.array([[1.0, 1.0], [-1.0, 0.0]])
    b = np.array([1.0, 0.0])
    x = np.array([2.0, 1.0])  # projection onto x0 + x1 <= 1: [1, 0]
    lo = np.full(2, -np.inf)
    np.testing.assert_allclose(_qp.project_onto(x, a, lo, b), [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(_qp.project_onto(x, sp.csr_matrix(a), lo, b), [1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(fo.Polyhedron(sp.csr_matrix(a), b).project(x), [1.0, 0.0], atol=1e-9)
    np.testing.assert_array_equal(_qp.project_onto(x, None, np.zeros(2), np.full(2, 1.5)), [1.5, 1.0])


def test_sets_map_multipliers_through_public_methods() -> None:
    box = fo.Box([0.0, -np.inf], [1.0, 2.0])  # rows of A x <= b: x0 <= 1, x1 <= 2, -x0 <= 0
    rows, signs = box.signed_row_map()
    np.testing.assert_array_equal(rows, [0, 1, 0])
    np.testing.assert_array_equal(signs, [1.0, 1.0, -1.0])
    np.testing.assert_array_equal(box.row_multipliers(np.array([-3.0, 2.0])), [0.0, 2.0, 3.0])


@pytest.mark.parametrize("solver", ["daqp", *BACKENDS[:2]])
def test_lemma2_exact_on_a_polyhedral_input_set(solver: str, caplog: pytest.LogCaptureFixture) -> None:
    """Every applied input lies in U (Lemma 2), and a step that leaves U is projected back."""
    ex = haberle2021.make()
    a = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 1.0]])
    b = np.array([1.0, 1.0, 1.0, 1.0, 0.3])
    pb = fo.Problem(ex.problem.cost, fo.Polyhedron(a, b), ex.problem.output_set)
    ctrl = fo.ProjectedGradient(pb, 0.1, sensitivity=haberle2021.jacobian, solver=solver)
    res = fo.simulate(ex.plant, ctrl, [0.0, 0.0], 300)
    assert res.status == "converged"
    assert max(float(np.max(a @ u - b)) for u in res.u) <= 1e-12
    np.testing.assert_allclose(res.u_final.sum(), 0.3, atol=1e-12)  # the cut is active
    outside = np.array([0.2, 0.1 + 1e-6])
    with caplog.at_level(logging.INFO, logger="feedbackopt.controllers.projected_gradient"):
        back = ctrl._stay_in_input_set(outside.copy())
    assert float(np.max(a @ back - b)) <= 1e-10 and np.linalg.norm(back - outside) < 1e-6
    assert "projected the input onto U (Lemma 2)" in caplog.text


def _reference_residuals(H, f, R, lower, upper, x, lam, nb):  # noqa: ANN001, ANN202, N803
    """The residuals of verify_solution's docstring, written out directly (dense, no shortcuts)."""
    n = x.size
    rd = R.toarray() if sp.issparse(R) else R
    e = np.vstack(([np.eye(n)] if nb else []) + [rd])
    v = e @ x
    et = e.T @ lam
    hx = H @ x
    dual = np.abs(hx + f + et).max() / (1.0 + max(np.abs(hx).max(), np.abs(f).max(), np.abs(et).max()))
    vscale = 1.0 + np.abs(v).max()
    primal = max(0.0, (lower - v).max(), (v - upper).max()) / vscale
    cap = 1e6 * vscale
    comp = 0.0
    for i, li in enumerate(lam):
        if li > 0:
            comp = max(comp, li * min(upper[i] - v[i], cap))
        elif li < 0:
            comp = max(comp, -li * min(v[i] - lower[i], cap))
    return primal, dual, comp / ((1.0 + np.abs(lam).max()) * vscale)


def _large_qp(seed: int, n: int = 60, m: int = 400):  # noqa: ANN202
    """A random box- and row-constrained QP (R has >= 20 000 entries), solved by DAQP, verified."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, n))
    H = a @ a.T / n + np.eye(n)
    f = rng.normal(size=n) * 3.0
    R = rng.normal(size=(m, n))
    lo = np.concatenate((np.full(n, -1.0), np.where(rng.uniform(size=m) < 0.5, -np.inf, -2.0)))
    hi = np.concatenate((np.where(rng.uniform(size=n) < 0.2, np.inf, 1.0), np.full(m, 2.0)))
    sol = _qp.solve_qp_once(H, f, R, lo[:n], hi[:n], lo[n:], hi[n:])
    assert sol.status == "optimal"
    return H, f, R, lo, hi, sol


@pytest.mark.parametrize("seed", range(4))
def test_verification_matches_its_definition_on_large_qps(seed: int) -> None:
    """The fast residuals (one R x, E^T lam over the nonzero multipliers) equal the definition."""
    H, f, R, lo, hi, sol = _large_qp(seed)
    n = f.size
    rng = np.random.default_rng(100 + seed)
    act = np.flatnonzero(sol.multipliers)
    assert 0 < act.size < 0.25 * sol.multipliers.size  # the gathered product is the one used
    for lam in (sol.multipliers, rng.normal(size=sol.multipliers.size)):  # few and all nonzero
        for x in (sol.x, sol.x + rng.normal(size=n) * 1e-3):
            for rows in (R, sp.csr_matrix(R)):
                got = _qp.verify_solution(H, f, rows, lo, hi, x, lam, n)
                np.testing.assert_allclose(got, _reference_residuals(H, f, R, lo, hi, x, lam, n),
                                           rtol=1e-9, atol=1e-13)
    assert max(_qp.verify_solution(H, f, R, lo, hi, sol.x, sol.multipliers, n)) < 1e-12


def test_verification_at_scale_catches_each_kind_of_wrong_answer() -> None:
    H, f, R, lo, hi, sol = _large_qp(0)
    n = f.size
    x, lam = sol.x, sol.multipliers
    v = np.concatenate((x, R @ x))
    free = np.flatnonzero((lam == 0.0) & (np.minimum(hi - v, v - lo) > 0.1))
    act_row = n + np.flatnonzero(lam[n:])[0]
    ok = max(_qp.verify_solution(H, f, R, lo, hi, x, lam, n)) < 1e-12
    assert ok
    on_inactive = lam.copy()
    on_inactive[free[-1]] = 1e-3  # a multiplier on a row far from its bounds
    assert _qp.verify_solution(H, f, R, lo, hi, x, on_inactive, n)[2] > _qp.DUAL_TOL
    flipped = lam.copy()
    flipped[act_row] = -flipped[act_row]  # the wrong side of an active row
    res = _qp.verify_solution(H, f, R, lo, hi, x, flipped, n)
    assert res[1] > _qp.DUAL_TOL and res[2] > _qp.DUAL_TOL
    nan = lam.copy()
    nan[free[0]] = np.nan  # NaN on an inactive row: counted, not skipped
    assert not all(r <= 1.0 for r in _qp.verify_solution(H, f, R, lo, hi, x, nan, n))
    out = x.copy()
    out[np.flatnonzero(np.isfinite(hi[:n]))[0]] = 1.0 + 1e-5  # just outside a bound
    assert _qp.verify_solution(H, f, R, lo, hi, out, lam, n)[0] > _qp.PRIMAL_TOL
    bad_bound = lo.copy()
    bad_bound[n + 3] = np.nan
    assert not all(r <= 1.0 for r in _qp.verify_solution(H, f, R, bad_bound, hi, x, lam, n))


class _Lying:
    """A daqp.Model whose answers are moved by ``shift`` (to check that StepQP refuses them)."""

    def __init__(self, model, shift: float) -> None:  # noqa: ANN001
        self.model, self.shift = model, shift

    def update(self, **kw):  # noqa: ANN003, ANN202
        return self.model.update(**kw)

    def solve(self):  # noqa: ANN202
        x, fval, flag, info = self.model.solve()
        return np.asarray(x) + self.shift, fval, flag, info


@pytest.mark.parametrize("diag", [1.0, 2.0])
def test_persistent_workspace_verifies_with_a_constant_metric(diag: float) -> None:
    """H passed again with update_H=False (identity found out once, or not the identity)."""
    rng = np.random.default_rng(3)
    n, m = 100, 50
    H = np.eye(n) * diag
    R = rng.normal(size=(m, n))
    qp = _qp.StepQP(n, m, has_var_bounds=True, solver="daqp")
    rows_lo, rows_hi = np.full(m, -np.inf), np.full(m, np.inf)  # rows without bounds: x* is a clip
    for k in range(4):
        f = rng.normal(size=n) * 2.0
        lo, hi = np.full(n, -1.0 + 0.1 * k), np.full(n, 1.0)
        sol = qp.solve(H, f, R, np.concatenate((lo, rows_lo)), np.concatenate((hi, rows_hi)),
                       update_H=k == 0, update_R=k == 0)
        np.testing.assert_allclose(sol.x, np.clip(-f / diag, lo, hi), atol=1e-12)
    assert qp._h_ident is (diag == 1.0)
    qp._model = _Lying(qp._model, 1e-4)
    with pytest.raises(errors.SolverError, match="does not verify"):
        qp.solve(H, f, R, np.concatenate((lo, rows_lo)), np.concatenate((hi, rows_hi)),
                 update_H=False, update_R=False)


def test_persistent_workspace_multiplies_a_changing_metric() -> None:
    rng = np.random.default_rng(4)
    n = 80
    qp = _qp.StepQP(n, 0, has_var_bounds=True, solver="daqp")
    lo, hi = np.full(n, -1.0), np.full(n, 1.0)
    for d in (1.0, 3.0, 0.5, 1.0):
        f = rng.normal(size=n)
        sol = qp.solve(np.eye(n) * d, f, None, lo, hi, update_H=True)
        np.testing.assert_allclose(sol.x, np.clip(-f / d, lo, hi), atol=1e-12)
    assert qp._h_ident is None  # never taken for the identity: multiplied every time


@pytest.mark.parametrize("start", [None, "right", "wrong", "all"])
def test_warm_started_dense_solve_whatever_the_start(start: str | None) -> None:
    """solve_dense_warm (the working-set QPs): the known optimum from any guess of the
    active set, verified; an infeasible QP is reported as such."""
    H, f, R, lo, hi = _box_qp()
    guess = {None: None, "right": np.array([1.0, 0.0, 1.0]), "wrong": np.array([-1.0, 1.0, 0.0]),
             "all": np.array([1.0, -1.0, 1.0])}[start]
    sol = _qp.solve_dense_warm(H, f, R, lo, hi, 2, dual_start=guess)
    assert sol.status == "optimal"
    np.testing.assert_allclose(sol.x, [1.0, 0.2], atol=1e-12)
    np.testing.assert_allclose(sol.multipliers, [0.7, 0.0, 0.3], atol=1e-12)
    bad_lo = lo.copy()
    bad_lo[2] = 2.5  # x0 + x1 >= 2.5 with x <= 1: infeasible
    assert _qp.solve_dense_warm(H, f, R, bad_lo, hi, 2, dual_start=guess).status == "infeasible"


def test_warm_started_dense_solve_rejects_a_wrong_answer(monkeypatch: pytest.MonkeyPatch) -> None:
    import daqp

    H, f, R, lo, hi = _box_qp()
    real = daqp.solve

    def off(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        x, fval, flag, info = real(*args, **kwargs)
        return x + 1e-3, fval, flag, info

    monkeypatch.setattr(daqp, "solve", off)
    with pytest.raises(errors.SolverError, match="does not verify"):
        _qp.solve_dense_warm(H, f, R, lo, hi, 2)


def test_daqp_failing_at_our_tolerance_is_retried_at_its_own(monkeypatch: pytest.MonkeyPatch) -> None:
    """DAQP that stops short at the layer's settings (it cycled at primal_tol 1e-10 on a SimBench
    MV step QP whose near-constant rows had bounds of 1e9; here: one iteration allowed) is run
    once more at DAQP's own tolerance, and that answer is verified and returned: by the
    persistent workspace and by the one-off warm solve."""
    from feedbackopt._qp import once, registry

    H, f, R, lo, hi = _box_qp()
    monkeypatch.setitem(registry._DAQP_SETTINGS, "iter_limit", 1)
    daqp = registry._import_daqp()
    *_, flag, _ = daqp.solve(H, f, R, hi, lo, np.zeros(3, dtype=np.intc), **registry._DAQP_SETTINGS)
    assert flag < 0 and flag != -1  # the layer's settings alone fail on this QP
    for sol in (_qp.StepQP(2, 1, has_var_bounds=True).solve(H, f, R, lo, hi),
                once.solve_dense_warm(H, f, R, lo, hi, 2)):
        assert sol.status == "optimal"
        np.testing.assert_allclose(sol.x, [1.0, 0.2], atol=1e-9)
    monkeypatch.setitem(once._DAQP_LOOSE, "iter_limit", 1)  # the retry fails too: a failure
    assert once.solve_dense_warm(H, f, R, lo, hi, 2).status == "failed"
