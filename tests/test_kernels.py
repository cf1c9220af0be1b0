"""The compiled hot loop (feedbackopt._kernels) and DAQP's least-distance form in StepQP.

The kernels must give what the numpy code they replace gives (to round-off, bit for bit
where they say so), refuse what it refuses, and the least-distance form must give the QP's
own answer and multipliers; without numba everything must work the same on numpy.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import _daqp_c, _kernels, _qp, errors

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent.parent / "benchmarks"))
import scale_problems  # noqa: E402

pytestmark = pytest.mark.skipif(not _kernels.available(), reason="numba not installed")


class _ShiftedAnswers:
    """A daqp.Model whose answers are moved by 1e-4 (a wrong answer with a success flag)."""

    def __init__(self, model) -> None:  # noqa: ANN001
        self.model = model

    def update(self, **kw):  # noqa: ANN003, ANN202
        return self.model.update(**kw)

    def solve(self):  # noqa: ANN202
        z, fval, flag, info = self.model.solve()
        return np.asarray(z) + 1e-4, fval, flag, info


@pytest.fixture(params=["c", "model"])
def daqp_path(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """DAQP through its C workspace (feedbackopt._daqp_c) or through daqp.Model."""
    if request.param == "c":
        if not _daqp_c.available():
            pytest.skip("DAQP's C workspace is not usable with this daqp")
    else:
        monkeypatch.setitem(_daqp_c._state, "ok", False)
    return str(request.param)


def _make_daqp_lie(qp: _qp.StepQP, monkeypatch: pytest.MonkeyPatch) -> None:
    """Make DAQP report success on answers that are not the QP's: through the C workspace,
    DAQP keeps rows 5% larger than those the answer is checked against; through daqp.Model,
    answers moved by 1e-4."""
    ws = qp._ws
    if ws is not None:
        rows = ws.A
        ws.set_rows(1.05 * rows)
        assert ws.update_bounds(rows_changed=True) >= 0
        ws.A = rows  # what the step and its check use; DAQP's factor stays on 1.05 * rows
        ws.problem.A = rows.ctypes.data
    else:
        monkeypatch.setattr(qp, "_model", _ShiftedAnswers(qp._model))


def _qp_data(seed: int, n: int = 40, m: int = 60, nb: bool = True):  # noqa: ANN202
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, n))
    H = a @ a.T / n + np.eye(n)
    f = rng.normal(size=n) * 3.0
    R = rng.normal(size=(m, n))
    lo_r = np.where(rng.uniform(size=m) < 0.5, -np.inf, -2.0)
    hi_r = np.full(m, 2.0)
    if nb:
        lo = np.concatenate((np.full(n, -1.0), lo_r))
        hi = np.concatenate((np.where(rng.uniform(size=n) < 0.2, np.inf, 1.0), hi_r))
    else:
        lo, hi = lo_r, hi_r
    return H, f, R, lo, hi


def _candidates(seed: int, nb: bool):  # noqa: ANN202
    """A verified answer, and wrong ones of every kind (perturbed, wrong signs, NaN, inf)."""
    H, f, R, lo, hi = _qp_data(seed, nb=nb)
    n = f.size
    k = n if nb else 0
    sol = _qp.solve_qp_once(H, f, R, lo[:k] if k else None, hi[:k] if k else None, lo[k:], hi[k:])
    assert sol.status == "optimal"
    x, lam = sol.x, sol.multipliers
    rng = np.random.default_rng(seed + 50)
    out = [(x, lam), (x + rng.normal(size=n) * 1e-3, lam), (x, rng.normal(size=lam.size)),
           (x, -lam), (x, np.zeros_like(lam))]
    bad_x = x.copy()
    bad_x[3] = np.nan
    bad_l = lam.copy()
    bad_l[-1] = np.inf
    out += [(bad_x, lam), (x, bad_l)]
    return H, f, R, lo, hi, k, out


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("nb", [True, False])
def test_compiled_verification_equals_numpys(seed: int, nb: bool) -> None:
    H, f, R, lo, hi, k, cands = _candidates(seed, nb)
    for x, lam in cands:
        hx = H @ x
        got = _kernels.kkt_dense(hx, f, R, lo, hi, x, lam, k)
        ref = _qp._kkt_residuals(hx, f, R, lo, hi, x, lam, k)
        if np.isfinite(ref).all():
            np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-15)
        else:  # NaN or inf in the answer: both refuse it (NaN fails every "<=")
            assert not all(r <= 1.0 for r in got) and not all(r <= 1.0 for r in ref)
    x, lam = cands[0]
    assert max(_kernels.kkt_dense(H @ x, f, R, lo, hi, x, lam, k)) < 1e-10  # the true answer passes
    bad_lo = lo.copy()
    bad_lo[k + 2] = np.nan  # a NaN bound fails, as in numpy
    assert not _kernels.kkt_dense(H @ x, f, R, bad_lo, hi, x, lam, k)[0] <= 1.0


def test_compiled_verification_without_rows_and_without_anything() -> None:
    x = np.array([0.5, -1.0, 1.0])
    f = -x.copy()
    lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    none = np.zeros((0, 3))
    assert _kernels.kkt_dense(x, f, none, lo, hi, x, np.zeros(3), 3) == (0.0, 0.0, 0.0)
    assert _kernels.kkt_dense(x, f, none, lo[:0], hi[:0], x, np.zeros(0), 0) == (0.0, 0.0, 0.0)
    # x at its upper bound with a wrong-signed multiplier: dual and complementarity fail
    res = _kernels.kkt_dense(x, f, none, lo, hi, x, np.array([0.0, 0.0, -0.5]), 3)
    assert res[1] > 0.1 and res[2] > 0.1


def test_the_elementwise_kernels_are_numpys_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    p, m = 30, 50
    lower = np.concatenate((np.full(p, -1.0), np.where(rng.uniform(size=m) < 0.3, -np.inf, -2.0)))
    upper = np.concatenate((np.full(p, 1.0), np.full(m, 2.0)))
    u, my, scale = rng.normal(size=p), rng.normal(size=m), rng.uniform(0.5, 2.0, size=p + m)
    lo, hi = np.empty(p + m), np.empty(p + m)
    _kernels.offset_bounds(lower, upper, u, my, scale, lo, hi)
    cur = np.concatenate((u, my))
    assert np.array_equal(lo, (lower - cur) * scale) and np.array_equal(hi, (upper - cur) * scale)
    R, s = rng.normal(size=(m, p)), rng.normal(size=p)
    _kernels.shift_bounds(lower, upper, R, s, p, lo, hi)
    es = np.concatenate((s, R @ s))
    np.testing.assert_allclose(lo, lower + es, rtol=1e-14, atol=1e-13)
    np.testing.assert_allclose(hi, upper + es, rtol=1e-14, atol=1e-13)
    w, lam = rng.normal(size=p) * 3.0, rng.normal(size=p + m)
    gather = rng.permutation(p + m)[: p + 20].astype(np.intp)
    mscale = rng.choice([-1.0, 1.0], size=gather.size) * rng.uniform(0.5, 2.0, size=gather.size)
    lo_u, hi_u = np.full(p, -1.0), np.full(p, 1.0)
    u_next, mult, act, res = _kernels.finish_box_step(u, w, 0.3, lo_u, hi_u, lam, gather, mscale)
    ref = np.minimum(np.maximum(u + 0.3 * w, lo_u), hi_u)
    assert np.array_equal(u_next, ref)
    ref_mult = np.maximum(lam[gather] * mscale, 0.0)
    assert np.array_equal(mult, ref_mult) and np.array_equal(act, ref_mult > 0.0)
    assert res == pytest.approx(np.linalg.norm(ref - u) / 0.3, rel=1e-14)
    w[4] = np.nan  # a NaN direction gives a NaN residual (the step refuses it)
    assert np.isnan(_kernels.finish_box_step(u, w, 0.3, lo_u, hi_u, lam, gather, mscale)[3])


@pytest.mark.parametrize("metric", ["identity", "spd"])
def test_least_distance_form_gives_the_qps_answer_and_multipliers(
        metric: str, daqp_path: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """StepQP with constant_hessian=True (DAQP without f, the shift done by us) against the
    QP as written, over a warm-started sequence; then an infeasible QP and a lying DAQP."""
    rng = np.random.default_rng(11)
    n, m = 30, 40
    H = np.eye(n) if metric == "identity" else (lambda a: a @ a.T / n + np.eye(n))(rng.normal(size=(n, n)))
    R = rng.normal(size=(m, n))
    plain = _qp.StepQP(n, m, has_var_bounds=True, solver="daqp")
    ldp = _qp.StepQP(n, m, has_var_bounds=True, solver="daqp", constant_hessian=True)
    assert ldp._ldp and not plain._ldp
    assert ldp._direct == (daqp_path == "c") and not plain._direct
    for k in range(6):
        f = rng.normal(size=n) * 4.0
        lo = np.concatenate((np.full(n, -1.0), np.full(m, -1.5 - 0.1 * k)))
        hi = np.concatenate((np.full(n, 1.0), np.full(m, 1.0 + 0.1 * k)))
        a = plain.solve(H, f, R, lo, hi, update_H=k == 0, update_R=k == 0)
        b = ldp.solve(H, f, R, lo, hi, update_H=k == 0, update_R=k == 0)
        assert a.status == b.status == "optimal"
        np.testing.assert_allclose(b.x, a.x, atol=1e-10)
        np.testing.assert_allclose(b.multipliers, a.multipliers, atol=1e-8)
        assert np.count_nonzero(a.multipliers[n:]) > 0  # rows are active: not a plain clip
    assert ldp._h_ident is (metric == "identity")
    lo_bad = lo.copy()
    lo_bad[n:] = 0.5
    hi_bad = hi.copy()
    hi_bad[n:] = 0.4  # lower > upper on every row: infeasible
    assert ldp.solve(H, f, R, lo_bad, hi_bad, update_H=False, update_R=False).status in ("infeasible",
                                                                                           "failed")
    assert ldp.solve(H, f, R, lo, hi, update_H=False, update_R=False).status == "optimal"  # rebuilt

    assert (ldp._ws is not None) == (daqp_path == "c")
    _make_daqp_lie(ldp, monkeypatch)
    with pytest.raises(errors.SolverError, match="does not verify"):
        ldp.solve(H, f, R, lo, hi, update_H=False, update_R=False)


@pytest.mark.parametrize("kind", ["dense", "feeder"])
def test_controller_steps_are_the_same_with_and_without_the_kernels(
        kind: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A closed loop with the compiled path and with the numpy one (numba 'missing')."""
    pr = scale_problems.make(kind, 60)

    def run() -> list[fo.StepInfo]:
        ctrl = fo.ProjectedGradient(pr.problem, 0.5, sensitivity=pr.jacobian, solver="daqp")
        u, out = pr.u0.copy(), []
        for _ in range(8):
            info = ctrl.step(u, pr.h(u))
            out.append(info)
            u = info.u_next
        return out

    fast = run()
    monkeypatch.setattr(_kernels, "_state", {"ok": False})
    assert not _kernels.available()
    slow = run()
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_allclose(a.u_next, b.u_next, atol=1e-12)
        np.testing.assert_allclose(a.output_multipliers, b.output_multipliers, atol=1e-9)
        np.testing.assert_allclose(a.input_multipliers, b.input_multipliers, atol=1e-9)
        assert np.array_equal(a.active_output, b.active_output)
        assert a.n_kept_rows == b.n_kept_rows
        assert a.residual == pytest.approx(b.residual, rel=1e-9)
    assert any(a.active_output.any() for a in fast)  # output rows bind: a real test of the maps
    u = fast[-1].u_next
    assert np.all(u >= -1.0) and np.all(u <= 1.0)  # U is the box [-1, 1]: Lemma 2


def test_the_screening_kernels_follow_the_rule_written_out() -> None:
    rng = np.random.default_rng(5)
    n, p = 80, 20
    rows = rng.normal(size=(n, p)) * (rng.uniform(size=(n, 1)) < 0.5)  # half the rows are zero
    lo, hi, u = np.full(p, -1.0), np.full(p, 1.0), rng.uniform(-1, 1, size=p)
    my = rng.normal(size=n)
    lower = my - rng.uniform(0.0, 8.0, size=n)
    upper = np.where(rng.uniform(size=n) < 0.2, np.inf, my + rng.uniform(0.0, 8.0, size=n))
    always = np.zeros(n, dtype=bool)
    always[:5] = True
    cand = np.arange(5, n, dtype=np.intp)
    du = np.maximum(hi - u, u - lo)
    reach = np.abs(rows) @ du
    margin = np.minimum(upper - my, my - lower)
    rule = always | (margin <= reach + 1e-9 * (np.abs(my) + reach) + 1e-12)
    keep = _kernels.screen_rows(rows, cand, lo, hi, u, my, lower, upper, always)
    assert np.array_equal(keep, np.flatnonzero(rule)) and 10 < keep.size < n - 10
    hi_inf = hi.copy()
    hi_inf[3] = np.inf  # no finite box: every row is kept (None)
    assert _kernels.screen_rows(rows, cand, lo, hi_inf, u, my, lower, upper, always) is None
    w = rng.normal(size=p)
    pred = my + 0.4 * (rows @ w)
    tol = 1e-9 * (1.0 + np.abs(my))
    viol = (pred > upper + tol) | (pred < lower - tol)
    viol[keep] = False
    assert np.array_equal(_kernels.violated_rows(rows, w, 0.4, my, lower, upper, keep), np.flatnonzero(viol))
    lam = rng.normal(size=p + keep.size)
    sides = rng.integers(1, 3, size=n).astype(np.intp)
    signed, count = _kernels.scatter_kept(lam, p, keep, n, sides)
    ref = np.zeros(p + n)
    ref[:p], ref[p + keep] = lam[:p], lam[p:]
    assert np.array_equal(signed, ref) and count == sides[keep].sum()
    scale = rng.uniform(0.5, 2.0, size=n)
    got_lo, got_hi = _kernels.kept_bounds(lo, hi, u, np.full(p, 2.5), lower, upper, my, scale, keep)
    assert np.array_equal(got_lo, np.concatenate(((lo - u) * 2.5, (lower[keep] - my[keep]) * scale[keep])))
    assert np.array_equal(got_hi, np.concatenate(((hi - u) * 2.5, (upper[keep] - my[keep]) * scale[keep])))


def test_a_mis_sized_u_or_y_after_the_first_step_is_a_shape_error() -> None:
    """The compiled passes index by the problem's sizes: a wrong size must stop before them."""
    pr = scale_problems.make("dense", 30)
    ctrl = fo.ProjectedGradient(pr.problem, 0.5, sensitivity=pr.jacobian)
    u = pr.u0.copy()
    for _ in range(2):
        u = ctrl.step(u, pr.h(u)).u_next
    with pytest.raises(errors.ShapeError, match="u"):
        ctrl.step(np.append(u, 0.0), pr.h(u))
    with pytest.raises(errors.ShapeError, match="y"):
        ctrl.step(u, pr.h(u)[:-1])
    with pytest.raises(errors.ShapeError, match="u must be a 1-D array"):  # as at the first step
        ctrl.step(u.reshape(1, -1), pr.h(u))
    assert np.all(np.isfinite(ctrl.step(u, pr.h(u)).u_next))  # and the controller goes on


def _nonlinear_case(on_infeasible: str):  # noqa: ANN202
    """p = 12 inputs in a polytope U (20 random facets and a box), a tanh plant, a constant SPD metric and the
    sensitivity as a callable: the least-distance form with a metric that is not I."""
    rng = np.random.default_rng(21)
    p, n = 12, 16
    j0 = rng.normal(size=(n, p)) / np.sqrt(p)

    def h(u: np.ndarray) -> np.ndarray:
        return np.tanh(j0 @ u)

    def jac(u: np.ndarray) -> np.ndarray:
        return (1.0 - np.tanh(j0 @ u) ** 2)[:, None] * j0

    a = np.vstack((rng.normal(size=(20, p)), np.eye(p), -np.eye(p)))  # bounded: |u_j| <= 2 too
    u_ref = rng.normal(size=p) * 2.0
    cost = fo.Cost(lambda u, y: 0.5 * float((u - u_ref) @ (u - u_ref)) + float(y.sum()),
                   lambda u, y: u - u_ref, lambda u, y: np.ones(n))
    y_lo = np.full(n, -0.9 if on_infeasible == "raise" else -0.99)
    y_hi = np.full(n, 0.3 if on_infeasible == "raise" else -0.95)  # the second: out of reach
    b = np.concatenate((np.ones(20), np.full(2 * p, 2.0)))
    problem = fo.Problem(cost, fo.Polyhedron(a, b), fo.Box(y_lo, y_hi))
    g = (lambda b: b @ b.T / p + np.eye(p))(rng.normal(size=(p, p)))
    return problem, h, jac, g, np.zeros(p)


@pytest.mark.parametrize("on_infeasible", ["raise", "relax"])
def test_polygon_metric_and_callable_sensitivity_with_and_without_the_kernels(
        on_infeasible: str, monkeypatch: pytest.MonkeyPatch) -> None:
    problem, h, jac, g, u0 = _nonlinear_case(on_infeasible)

    def run() -> tuple[list[fo.StepInfo], list[bool]]:
        ctrl = fo.ProjectedGradient(problem, 0.3, sensitivity=jac, metric=g, on_infeasible=on_infeasible)
        u, out = u0.copy(), []
        for _ in range(12):
            info = ctrl.step(u, h(u))
            out.append(info)
            u = info.u_next
        assert ctrl._qp is None or ctrl._qp._ldp  # the least-distance form was used
        return out, [info.relaxed for info in out]

    fast, relaxed = run()
    monkeypatch.setattr(_kernels, "_state", {"ok": False})
    slow, relaxed_slow = run()
    assert relaxed == relaxed_slow and any(relaxed) == (on_infeasible == "relax")
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_allclose(a.u_next, b.u_next, atol=1e-10)
        np.testing.assert_allclose(a.output_multipliers, b.output_multipliers, atol=1e-7)
        np.testing.assert_allclose(a.input_multipliers, b.input_multipliers, atol=1e-7)
    assert max(problem.input_set.violation(info.u_next) for info in fast) <= 1e-9  # Lemma 2
    if on_infeasible == "raise":
        assert any(info.active_output.any() for info in fast)  # output rows bind


@pytest.mark.parametrize(("kind", "p"), [("dense", 60), ("feeder", 60), ("dense", 3)])
def test_the_hot_path_gives_the_general_paths_steps(kind: str, p: int, daqp_path: str,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """_hot_step (after the first step: only bounds and f change) against the general step,
    then an infeasible state inside the hot loop (InfeasibleStepError or a relaxed step, as
    in the general path) and a DAQP answer that does not verify (SolverError). p = 3 is a
    small QP (DAQP with f, checked in plain Python), p = 60 the least-distance form."""
    pr = scale_problems.make(kind, p)

    def run(hot: bool, on_infeasible: str = "raise") -> tuple[fo.ProjectedGradient, list[fo.StepInfo]]:
        ctrl = fo.ProjectedGradient(pr.problem, 0.5, sensitivity=pr.jacobian, screening=False,
                                    on_infeasible=on_infeasible)
        if not hot:
            monkeypatch.setattr(ctrl, "_hot_path_applies", lambda: False)
        u, out = pr.u0.copy(), []
        for _ in range(8):
            info = ctrl.step(u, pr.h(u))
            out.append(info)
            u = info.u_next
        return ctrl, out

    ctrl, fast = run(True)
    assert ctrl._hot and ctrl._qp is not None and ctrl._qp._small == (p == 3)
    assert ctrl._lean == (daqp_path == "c" and p != 3)  # one compiled call with DAQP's C
    ref_ctrl, slow = run(False)
    assert not ref_ctrl._hot
    for a, b in zip(fast, slow, strict=True):
        assert np.array_equal(a.u_next, b.u_next)
        assert np.array_equal(a.output_multipliers, b.output_multipliers)
        assert a.n_kept_rows == b.n_kept_rows == 2 * p
    # a state whose outputs are far outside Y: the linearized output rows cannot be met
    u = fast[-1].u_next
    y_bad = pr.h(u) + 50.0
    with pytest.raises(errors.InfeasibleStepError):
        ctrl.step(u, y_bad)
    assert not ctrl._hot  # the workspace is rebuilt by the general path ...
    ctrl.step(u, pr.h(u))
    ctrl.step(u, pr.h(u))
    assert ctrl._hot  # ... which hands back to the hot path
    relax, _ = run(True, "relax")
    relaxed = relax.step(u, y_bad)
    assert relaxed.relaxed and np.all(np.isfinite(relaxed.u_next))
    assert ctrl._hot and ctrl._lean == (daqp_path == "c" and p != 3)
    _make_daqp_lie(ctrl._qp, monkeypatch)
    with pytest.raises(errors.SolverError, match="does not verify"):
        ctrl.step(u, pr.h(u))


@pytest.mark.parametrize("metric", [None, "spd"])
def test_the_hot_path_with_a_sensitivity_that_depends_on_u(metric: str | None, daqp_path: str,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """The paper's example (p = 2, a small QP) and a tanh plant with p = 12 in a box (the
    least-distance form): new rows every step, the same steps as the general path."""
    from feedbackopt.examples import haberle2021

    rng = np.random.default_rng(8)
    p, n = 12, 16
    j0 = rng.normal(size=(n, p)) / np.sqrt(p)
    u_ref = rng.normal(size=p) * 2.0
    tanh_problem = fo.Problem(
        fo.Cost(lambda u, y: 0.5 * float((u - u_ref) @ (u - u_ref)), lambda u, y: u - u_ref,
                lambda u, y: np.zeros(n)),
        fo.Box(np.full(p, -1.0), np.full(p, 1.0)), fo.Box(np.full(n, -0.4), np.full(n, 0.4)))
    ex = haberle2021.make()
    cases = [(ex.problem, haberle2021.h, haberle2021.jacobian, np.array([0.5, -0.5]), 0.1),
             (tanh_problem, lambda u: np.tanh(j0 @ u),
              lambda u: (1.0 - np.tanh(j0 @ u) ** 2)[:, None] * j0, np.zeros(p), 0.3)]
    for problem, h, jac, u0, alpha in cases:
        g = None if metric is None else np.diag(np.linspace(1.0, 2.0, u0.size))

        def run(hot: bool) -> tuple[fo.ProjectedGradient, list[fo.StepInfo]]:
            ctrl = fo.ProjectedGradient(problem, alpha, sensitivity=jac, metric=g)  # noqa: B023
            if not hot:
                monkeypatch.setattr(ctrl, "_hot_path_applies", lambda: False)
            u, out = u0.copy(), []  # noqa: B023
            for _ in range(15):
                info = ctrl.step(u, h(u))  # noqa: B023
                out.append(info)
                u = info.u_next
            return ctrl, out

        ctrl, fast = run(True)
        assert ctrl._hot and ctrl._lean == (daqp_path == "c" and u0.size > 2)
        _, slow = run(False)
        for a, b in zip(fast, slow, strict=True):
            if metric is None or not ctrl._lean:
                assert np.array_equal(a.u_next, b.u_next)
                assert np.array_equal(a.output_multipliers, b.output_multipliers)
            else:  # the compiled call solves with H's Cholesky factor in its own loops
                np.testing.assert_allclose(a.u_next, b.u_next, rtol=0, atol=1e-13)
                np.testing.assert_allclose(a.output_multipliers, b.output_multipliers,
                                           rtol=1e-9, atol=1e-12)
        assert any(info.active_output.any() for info in fast)  # output rows bind


def test_kernels_compile_in_memory_where_no_cache_can_be_written(monkeypatch: pytest.MonkeyPatch) -> None:
    """A read-only install without a writable HOME: numba's cache=True raises RuntimeError
    ("no locator available"); the kernels are then compiled without a disk cache."""
    import numba

    real = numba.njit
    calls: list[bool] = []

    def njit(*args, cache: bool = False, **kw):  # noqa: ANN002, ANN003, ANN202
        calls.append(cache)
        if cache:
            raise RuntimeError("cannot cache function '_kkt_dense': no locator available for file")
        return real(*args, cache=cache, **kw)

    monkeypatch.setattr(numba, "njit", njit)
    monkeypatch.setattr(_kernels, "_state", {})
    H, f, R, lo, hi, k, cands = _candidates(0, True)
    x, lam = cands[0]
    got = _kernels.kkt_dense(H @ x, f, R, lo, hi, x, lam, k)
    assert calls == [True, False]  # tried the cache, compiled without it
    np.testing.assert_allclose(got, _qp._kkt_residuals(H @ x, f, R, lo, hi, x, lam, k), rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("make", [
    lambda pr: fo.ProjectedGradient(pr.problem, 0.5, sensitivity=pr.jacobian),
    lambda pr: fo.PrimalDual(pr.problem, 0.5, dual_step_size=0.5, sensitivity=pr.jacobian),
    lambda pr: fo.Penalty(pr.problem, 0.05, weight=10.0, sensitivity=pr.jacobian),
], ids=["projected-gradient", "primal-dual", "penalty"])
def test_non_finite_u_or_y_after_the_first_step_names_it(make) -> None:  # noqa: ANN001
    """As at the first step: a NonFiniteError naming u or y, not a solver's or a cost's failure."""
    pr = scale_problems.make("dense", 30)
    ctrl = make(pr)
    u = pr.u0.copy()
    for _ in range(3):
        u = ctrl.step(u, pr.h(u)).u_next
    y = pr.h(u)
    for bad, name, what in ((np.nan, "y", "NaN"), (np.inf, "y", "inf"), (np.nan, "u", "NaN"),
                            (-np.inf, "u", "inf")):
        uu, yy = u.copy(), y.copy()
        (yy if name == "y" else uu)[4] = bad
        with pytest.raises(errors.NonFiniteError, match=rf"^{name} .*{what}.* index 4"):
            ctrl.step(uu, yy)
    assert np.all(np.isfinite(ctrl.step(u, y).u_next))  # and it goes on


def test_an_infeasible_step_from_a_u_outside_u_says_so() -> None:
    pr = scale_problems.make("dense", 30)
    ctrl = fo.ProjectedGradient(pr.problem, 0.5, sensitivity=pr.jacobian)
    u = pr.u0.copy()
    for _ in range(3):
        u = ctrl.step(u, pr.h(u)).u_next
    far = np.full(30, 5.0)  # U is the box [-1, 1]
    with pytest.raises(errors.InfeasibleStepError, match=r"u itself is outside U \(by 4\)"):
        ctrl.step(far, pr.h(far) + 50.0)
    y_bad = pr.h(u) + 50.0
    with pytest.raises(errors.InfeasibleStepError) as caught:
        ctrl.step(u, y_bad)
    assert "outside U" not in str(caught.value)  # u in U: no such note


def test_the_lean_step_reports_what_the_general_step_reports(daqp_path: str) -> None:
    """The lean step (one compiled call with DAQP's C workspace) forms and checks eq. (7)'s
    gradient itself: a non-finite cost gradient, an overflowing J^T grad_y, a NaN y passed
    to a cost that raises on it, and a mis-sized u are the general path's errors."""
    pr = scale_problems.make("dense", 30)
    p = pr.u0.size
    state = {"gu": None, "gy": None, "raise": False}
    u_ref = np.linspace(-2.0, 2.0, p)

    def grad_u(u, y):  # noqa: ANN001, ANN202
        if state["raise"] and not np.isfinite(y).all():
            raise ValueError("NaN in y")
        return u - u_ref if state["gu"] is None else state["gu"]

    def grad_y(u, y):  # noqa: ANN001, ANN202
        return np.zeros(p) if state["gy"] is None else state["gy"]

    problem = fo.Problem(fo.Cost(lambda u, y: 0.0, grad_u, grad_y), pr.problem.input_set,
                         pr.problem.output_set)
    ctrl = fo.ProjectedGradient(problem, 0.5, sensitivity=pr.jacobian)
    ref = fo.ProjectedGradient(problem, 0.5, sensitivity=pr.jacobian)
    ref._bind_lean_step = lambda: False  # the hot step on StepQP.resolve
    u = v = pr.u0.copy()
    for k in range(6):
        state["gy"] = None if k < 3 else np.full(p, 0.01 * k)  # grad_y != 0: J^T grad_y formed
        a, b = ctrl.step(u, pr.h(u)), ref.step(v, pr.h(v))
        np.testing.assert_allclose(a.u_next, b.u_next, rtol=0, atol=1e-13)
        u, v = a.u_next, b.u_next
    assert ctrl._lean == (daqp_path == "c") and ref._hot and not ref._lean
    y = pr.h(u)
    for key, value, culprit, match in (
            ("gu", np.full(p, np.nan), "cost.grad_u", "non-finite"),
            ("gy", np.full(p, np.inf), "cost.grad_y", "non-finite"),
            ("gy", np.full(p, 1e308), "cost.grad_y", "overflowed")):
        state[key] = value
        for c in (ctrl, ref):
            with pytest.raises(errors.ModelError, match=match) as err:
                c.step(u, y)
            assert err.value.culprit == culprit
        state[key] = None
    state["raise"] = True
    y_bad = y.copy()
    y_bad[2] = np.nan
    for c in (ctrl, ref):
        with pytest.raises(errors.NonFiniteError, match=r"^y .*NaN.* index 2"):
            c.step(u, y_bad)
        with pytest.raises(errors.ShapeError, match="u"):
            c.step(u[:-1], y)
    assert ctrl._lean == (daqp_path == "c")  # errors of the input leave the workspace as it was
    np.testing.assert_allclose(ctrl.step(u, y).u_next, ref.step(u, y).u_next, rtol=0, atol=1e-13)


def test_a_daqp_c_workspace_refuses_to_be_copied() -> None:
    """A byte copy would share DAQP's allocations and free them twice: TypeError instead."""
    import copy
    import pickle

    if not _daqp_c.available():
        pytest.skip("DAQP's C workspace is not usable with this daqp")
    pr = scale_problems.make("dense", 30)
    ctrl = fo.ProjectedGradient(pr.problem, 0.5, sensitivity=pr.jacobian)
    u = pr.u0
    for _ in range(3):
        u = ctrl.step(u, pr.h(u)).u_next
    assert ctrl._lean and ctrl._qp is not None and ctrl._qp._ws is not None
    for copier in (copy.deepcopy, copy.copy, pickle.dumps):
        with pytest.raises(TypeError, match="cannot be copied"):
            copier(ctrl._qp._ws)
    assert np.all(np.isfinite(ctrl.step(u, pr.h(u)).u_next))


def test_daqp_c_is_used_only_for_the_declared_daqp_versions(monkeypatch: pytest.MonkeyPatch) -> None:
    """Another daqp version (or FEEDBACKOPT_DAQP_DIRECT=0): daqp.Model, the same steps."""
    pr = scale_problems.make("dense", 40)

    def run() -> tuple[bool, list[np.ndarray]]:
        ctrl = fo.ProjectedGradient(pr.problem, 0.5, sensitivity=pr.jacobian)
        u, out = pr.u0.copy(), []
        for _ in range(6):
            u = ctrl.step(u, pr.h(u)).u_next
            out.append(u)
        assert ctrl._qp is not None
        return ctrl._qp._ws is not None, out

    direct, ref = run()
    for patch in ("version", "env"):
        with monkeypatch.context() as m:
            m.setattr(_daqp_c, "_state", {})
            if patch == "version":
                m.setattr(_daqp_c, "TESTED_VERSIONS", frozenset({"0.0.0"}))
            else:
                m.setenv("FEEDBACKOPT_DAQP_DIRECT", "0")
            assert not _daqp_c.available()
            used, got = run()
            assert not used
            for a, b in zip(ref, got, strict=True):
                assert np.array_equal(a, b)
    assert direct == _daqp_c.available()
    for value, expected in (("false", False), ("OFF", False), ("yes", direct), ("", direct)):
        with monkeypatch.context() as m:
            m.setattr(_daqp_c, "_state", {})
            m.setenv("FEEDBACKOPT_DAQP_DIRECT", value)
            assert _daqp_c.available() == expected
    with monkeypatch.context() as m:
        m.setattr(_daqp_c, "_state", {})
        m.setenv("FEEDBACKOPT_DAQP_DIRECT", "maybe")
        with pytest.raises(errors.InvalidArgumentError, match="FEEDBACKOPT_DAQP_DIRECT must be 0 or 1.*'maybe'"):
            _daqp_c.available()


def test_the_lean_step_takes_strided_and_read_only_arrays() -> None:
    """u as a strided view, y read-only, a gradient returned as a column of a matrix: the
    compiled step takes any layout (numba compiles it once for that layout), the same steps
    as the hot step without it."""
    pr = scale_problems.make("dense", 30)
    p = pr.u0.size
    u_ref = np.linspace(-2.0, 2.0, p)
    store = np.zeros((p, 3))

    def grad_u(u, y):  # noqa: ANN001, ANN202
        store[:, 1] = u - u_ref
        return store[:, 1]  # a strided view

    problem = fo.Problem(fo.Cost(lambda u, y: 0.0, grad_u, lambda u, y: np.zeros(p)),
                         pr.problem.input_set, pr.problem.output_set)
    ctrl = fo.ProjectedGradient(problem, 0.5, sensitivity=pr.jacobian)
    ref = fo.ProjectedGradient(problem, 0.5, sensitivity=pr.jacobian)
    ref._bind_lean_step = lambda: False
    u = pr.u0.copy()
    for k in range(6):
        y = pr.h(u)
        uu = np.repeat(u, 2)[::2] if k % 2 else u  # strided
        yy = y.copy()
        yy.setflags(write=False)
        a, b = ctrl.step(uu, yy), ref.step(u, y)
        # (to round-off: a strided gradient changes the order of the SIMD sums)
        np.testing.assert_allclose(a.u_next, b.u_next, rtol=0, atol=1e-13)
        u = a.u_next
    assert ctrl._lean == _daqp_c.available()


@pytest.mark.parametrize("p", [10, 60])
def test_a_sensitivity_callable_that_turns_sparse_mid_run(p: int) -> None:
    """A callable that returns an ndarray, then a scipy.sparse matrix: the step leaves the
    hot path for that step (the rows densified, as for any sparse sensitivity on dense
    DAQP), with the steps of a callable that stays dense."""
    import scipy.sparse as sp

    pr = scale_problems.make("dense", p)
    calls = {"n": 0}

    def turning(u):  # noqa: ANN001, ANN202
        calls["n"] += 1
        return sp.csr_matrix(pr.jacobian) if calls["n"] > 4 else pr.jacobian

    a = fo.ProjectedGradient(pr.problem, 0.5, sensitivity=turning)
    b = fo.ProjectedGradient(pr.problem, 0.5, sensitivity=lambda u: pr.jacobian)
    u = v = pr.u0.copy()
    for _ in range(10):
        sa, sb = a.step(u, pr.h(u)), b.step(v, pr.h(v))
        np.testing.assert_allclose(sa.u_next, sb.u_next, rtol=0, atol=1e-12)
        u, v = sa.u_next, sb.u_next
    assert calls["n"] > 6


@pytest.mark.parametrize("on_infeasible", ["raise", "relax"])
def test_a_huge_finite_measurement_is_named_when_the_qp_fails(on_infeasible: str) -> None:
    """y[7] = 1e150 (finite, beyond any QP tolerance): the SolverError names y[7], it does
    not blame U (a box, never empty); a large but workable y is an infeasible step."""
    pr = scale_problems.make("dense", 30)
    ctrl = fo.ProjectedGradient(pr.problem, 0.5, sensitivity=pr.jacobian, on_infeasible=on_infeasible)
    u = pr.u0
    for _ in range(5):
        u = ctrl.step(u, pr.h(u)).u_next
    y = pr.h(u)
    y[7] = 1e150
    with pytest.raises(errors.SolverError, match=r"y\[7\] = 1e\+150") as err:
        ctrl.step(u, y)
    assert "input constraints alone" not in str(err.value)
    y[7] = 1e10
    if on_infeasible == "raise":
        with pytest.raises(errors.InfeasibleStepError, match="row 7"):
            ctrl.step(u, y)
    else:
        assert ctrl.step(u, y).relaxed
    assert np.all(np.isfinite(ctrl.step(u, pr.h(u)).u_next))



def test_the_lean_step_with_a_constant_metric(daqp_path: str) -> None:
    """A constant SPD metric G (eq. (11)'s H): the compiled call shifts by G^-1 f through
    G's Cholesky factor; the steps of the hot step without it, on the scale problems."""
    for kind in ("dense", "feeder"):
        pr = scale_problems.make(kind, 40)
        rng = np.random.default_rng(3)
        a = rng.normal(size=(40, 40)) / 8.0
        g = a @ a.T + np.eye(40)

        def run(lean: bool) -> tuple[fo.ProjectedGradient, list[fo.StepInfo]]:
            ctrl = fo.ProjectedGradient(pr.problem, 0.5, sensitivity=pr.jacobian, metric=g)  # noqa: B023
            if not lean:
                ctrl._bind_lean_step = lambda: False
            u, out = pr.u0.copy(), []  # noqa: B023
            for _ in range(10):
                info = ctrl.step(u, pr.h(u))  # noqa: B023
                out.append(info)
                u = info.u_next
            return ctrl, out

        ctrl, fast = run(True)
        ref, slow = run(False)
        assert ctrl._lean == (daqp_path == "c") and ref._hot and not ref._lean
        for x, y in zip(fast, slow, strict=True):
            np.testing.assert_allclose(x.u_next, y.u_next, rtol=0, atol=1e-12)
            np.testing.assert_allclose(x.output_multipliers, y.output_multipliers, rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(x.input_multipliers, y.input_multipliers, rtol=1e-8, atol=1e-10)
        assert any(info.active_input.any() for info in fast)  # U binds: not -G^-1 f
        f0 = pr.problem.cost.grad_u(pr.u0, pr.h(pr.u0))
        assert not np.allclose(fast[0].direction, -np.linalg.solve(g, f0))
        plain = fo.ProjectedGradient(pr.problem, 0.5, sensitivity=pr.jacobian).step(pr.u0, pr.h(pr.u0))
        assert np.abs(plain.direction - fast[0].direction).max() > 1e-3  # and G is used
