"""The reduced-space step QP for separable 2-D input rows (feedbackopt._qp.structured).

Against the dense reference (DAQP on the full QP, every facet a dense row): the same
answer and the same multipliers on random QPs whose units are polygons inside a box with
dense rows across them, cold and warm-started along a sequence of QPs; the full QP's KKT
conditions checked with the library's verification on what it returns; an infeasible QP
gives None (the caller's own path then relaxes it); rows that are not separable are
refused. On a grid, ProjectedGradient's working-set step with the structured QP takes the
same steps as with DAQP on the working set.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from feedbackopt import _qp
from feedbackopt._qp.ldp import ldp_active_set
from feedbackopt._qp.structured import SeparableQP


def _random_qp(seed: int, units: int = 25, singles: int = 4, facets: int = 8, rows: int = 12,
               push: float = 3.0) -> dict:
    """Polygons of ``facets`` sides around each unit's (P, Q), a box, dense rows; w = 0 inside."""
    rng = np.random.default_rng(seed)
    n = 2 * units + singles
    perm = rng.permutation(n)  # the units' variables anywhere, not in pairs side by side
    theta = 2 * np.pi * (np.arange(facets) + rng.uniform()) / facets
    r_idx, c_idx, vals, hi_g = [], [], [], []
    for j in range(units):
        a, b = perm[2 * j], perm[2 * j + 1]
        radius = rng.uniform(0.5, 1.5)
        centre = rng.uniform(-0.3, 0.3, 2) * radius  # 0 stays inside
        for t in theta:
            k = len(hi_g)
            r_idx += [k, k]
            c_idx += [a, b]
            vals += [np.cos(t), np.sin(t)]
            hi_g.append(radius - np.cos(t) * centre[0] - np.sin(t) * centre[1])
    gen = sp.csr_matrix((vals, (r_idx, c_idx)), shape=(len(hi_g), n))
    hi_g = np.array(hi_g)
    lo_g = np.full(hi_g.size, -np.inf)
    lb = -rng.uniform(0.3, 2.0, n)
    ub = rng.uniform(0.3, 2.0, n)
    lb[rng.uniform(size=n) < 0.2] = -np.inf
    dense = rng.normal(size=(rows, n)) / np.sqrt(n)
    hi_r = rng.uniform(0.02, 0.3, rows)
    lo_r = np.where(rng.uniform(size=rows) < 0.5, -hi_r, -np.inf)
    f = rng.normal(scale=push, size=n)
    return dict(n=n, gen=gen, lb=lb, ub=ub, lo_g=lo_g, hi_g=hi_g, rows=dense, lo_r=lo_r,
                hi_r=hi_r, f=f)


def _reference(q: dict) -> _qp.QPSolution:
    """DAQP on the full QP: bounds, then every facet and every dense row as a dense row."""
    n = q["n"]
    r = np.vstack((q["gen"].toarray(), q["rows"]))
    lower = np.concatenate((q["lb"], q["lo_g"], q["lo_r"]))
    upper = np.concatenate((q["ub"], q["hi_g"], q["hi_r"]))
    sol = _qp.solve_dense_warm(np.eye(n), q["f"], r, lower, upper, n)
    assert sol.status == "optimal"
    return sol


def _solve(sq: SeparableQP, q: dict, start: np.ndarray | None = None):
    return sq.solve(q["f"], q["lb"], q["ub"], q["lo_g"], q["hi_g"], q["rows"], q["lo_r"],
                    q["hi_r"], rows_start=start)


def _check_against_reference(q: dict, got, ref: _qp.QPSolution) -> None:
    n, n_gen = q["n"], q["gen"].shape[0]
    scale = max(1.0, float(np.abs(ref.x).max()))
    np.testing.assert_allclose(got.x, ref.x, rtol=0, atol=1e-9 * scale)
    lam = ref.multipliers
    lscale = max(1.0, float(np.abs(lam).max()))
    np.testing.assert_allclose(got.lam_bounds, lam[:n], rtol=0, atol=1e-7 * lscale)
    np.testing.assert_allclose(got.lam_gen, lam[n:n + n_gen], rtol=0, atol=1e-7 * lscale)
    np.testing.assert_allclose(got.lam_rows, lam[n + n_gen:], rtol=0, atol=1e-7 * lscale)
    # the full QP's KKT conditions, by the library's verification, on what was returned
    r = np.vstack((q["gen"].toarray(), q["rows"]))
    res = _qp.verify_solution(np.eye(n), q["f"], r,
                              np.concatenate((q["lb"], q["lo_g"], q["lo_r"])),
                              np.concatenate((q["ub"], q["hi_g"], q["hi_r"])), got.x,
                              np.concatenate((got.lam_bounds, got.lam_gen, got.lam_rows)), n)
    assert res[0] <= _qp.PRIMAL_TOL and res[1] <= _qp.DUAL_TOL and res[2] <= _qp.DUAL_TOL


@pytest.mark.parametrize("seed", range(6))
def test_cold_solve_equals_the_dense_reference(seed: int) -> None:
    q = _random_qp(seed)
    ref = _reference(q)
    n_gen = q["gen"].shape[0]
    act = ref.multipliers != 0.0
    # the QPs hold every kind of active constraint: bounds, facets (vertices too) and rows
    assert act[:q["n"]].any() and act[q["n"]:q["n"] + n_gen].any() and act[q["n"] + n_gen:].any()
    got = _solve(SeparableQP(q["n"], q["gen"]), q)
    assert got is not None
    _check_against_reference(q, got, ref)


def test_warm_sequence_equals_the_reference_and_reduces() -> None:
    """Along a sequence of nearby QPs (as in a closed loop), each answer is the reference's
    and the solver works on fewer variables than the QP has (units held on their faces)."""
    q = _random_qp(11, units=40, rows=20)
    sq = SeparableQP(q["n"], q["gen"])
    rng = np.random.default_rng(1)
    start = None
    reduced = []
    for _ in range(6):
        ref = _reference(q)
        got = _solve(sq, q, start)
        assert got is not None
        _check_against_reference(q, got, ref)
        start = got.lam_rows
        reduced.append(got.reduced_vars)
        q = dict(q, f=q["f"] + rng.normal(scale=0.05, size=q["n"]))
    assert min(reduced[1:]) < q["n"]


def test_warm_start_from_another_solvers_answer() -> None:
    q = _random_qp(3)
    ref = _reference(q)
    sq = SeparableQP(q["n"], q["gen"])
    n, n_gen = q["n"], q["gen"].shape[0]
    sq.warm_start(q["lb"], q["ub"], q["lo_g"], q["hi_g"], ref.multipliers[:n],
                  ref.multipliers[n:n + n_gen])
    got = _solve(sq, q, ref.multipliers[n + n_gen:])
    assert got is not None and got.rounds == 1  # the right faces: one round
    _check_against_reference(q, got, ref)


def test_infeasible_qp_gives_none() -> None:
    q = _random_qp(4)
    q["lo_r"] = q["hi_r"].copy()
    q["lo_r"][0] = 50.0  # a row that no point of the unit polygons can reach
    q["hi_r"][0] = 60.0
    assert _solve(SeparableQP(q["n"], q["gen"]), q) is None


def test_rows_that_are_not_separable_are_refused() -> None:
    with pytest.raises(ValueError, match="gen"):
        SeparableQP(3, sp.csr_matrix(np.array([[1.0, 1.0, 1.0]])))
    with pytest.raises(ValueError, match="gen"):  # variable 1 in two units
        SeparableQP(3, sp.csr_matrix(np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0]])))


def test_ldp_active_set_from_the_right_guess_is_one_iteration() -> None:
    rng = np.random.default_rng(5)
    n, m = 40, 15
    a = rng.normal(size=(m, n))
    c = rng.normal(scale=2.0, size=n)
    zlo, zhi = -np.ones(n), np.ones(n)
    lo, hi = np.full(m, -np.inf), rng.uniform(0.1, 0.5, m)
    ref = _qp.solve_dense_warm(np.eye(n), c, a, np.concatenate((zlo, lo)),
                               np.concatenate((zhi, hi)), n)
    lam = ref.multipliers
    got = ldp_active_set(c, zlo, zhi, a, lo, hi, np.sign(lam[:n]), np.sign(lam[n:]))
    assert got is not None and got[3] == 1
    np.testing.assert_allclose(got[0], ref.x, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.concatenate((got[1], got[2])), lam, rtol=0, atol=1e-9)


def test_grid_working_set_step_structured_equals_daqp() -> None:
    """lv_97bus, 16-facet capability polygons, factorized sensitivity: the closed loop with
    the structured QP takes DAQP's steps (and the structured QP answered most of them)."""
    pytest.importorskip("power_grid_model")
    import feedbackopt as fo
    from feedbackopt import grid
    from feedbackopt._qp import structured
    from feedbackopt.controllers.steps import working_set

    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = grid.grid_problem(plant, v_max=1.03, max_loading=0.5, facets=16)
    u0 = problem.input_set.project(plant.initial_input())
    answered = []
    solve = structured.SeparableQP.solve

    def counting(self, *args, **kwargs):  # noqa: ANN001, ANN202
        out = solve(self, *args, **kwargs)
        answered.append(out is not None)
        return out

    runs = []
    for on in (True, False):
        old = working_set.STRUCTURED
        working_set.STRUCTURED = on
        try:
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(structured.SeparableQP, "solve", counting)
                mp.setattr(working_set, "STRUCTURED_MIN_INPUTS", 0)  # (108 inputs here)
                ctrl = fo.ProjectedGradient(problem, 0.5,
                                            sensitivity=grid.PowerFlowSensitivity(
                                                plant, factorized=True),
                                            on_infeasible="relax")
                runs.append(fo.simulate(plant, ctrl, u0, n_steps=30, tol=1e-9))
        finally:
            working_set.STRUCTURED = old
    fast, ref = runs
    assert fast.n_steps == ref.n_steps
    np.testing.assert_allclose(fast.u, ref.u, rtol=0, atol=1e-7 * np.abs(ref.u).max())
    assert sum(answered) >= 0.8 * (fast.n_steps - 1)  # every step after the first, nearly
    assert ref.violation[-1] < ref.violation[0]


def _dense_box_problem(p: int, seed: int = 0):
    """Random dense plant y = y0 + J u, box U, box Y with a few outputs near their limits
    and u_ref outside U in places (as benchmarks/scale_problems.py's dense problem)."""
    import feedbackopt as fo

    rng = np.random.default_rng(seed)
    jac = rng.normal(size=(p, p)) / np.sqrt(p)
    u0 = rng.uniform(-0.5, 0.5, size=p)
    margin = np.where(rng.uniform(size=p) < 0.05, rng.uniform(0.001, 0.02, size=p), 5.0)
    y0 = rng.normal(scale=0.1, size=p)
    y = y0 + jac @ u0
    lower = y - np.where(rng.uniform(size=p) < 0.5, margin, 5.0)
    upper = y + margin
    u_ref = rng.uniform(-2.0, 2.0, size=p)
    cost = fo.Cost(lambda u, y: 0.5 * float((u - u_ref) @ (u - u_ref)),
                   lambda u, y: u - u_ref, lambda u, y: np.zeros(p))
    problem = fo.Problem(cost, fo.Box(-np.ones(p), np.ones(p)), fo.Box(lower, upper))
    return problem, jac, y0, u0


def test_dense_box_step_by_active_sets_equals_daqp() -> None:
    """A dense p = 520 problem with a box U: the closed loop with the warm active-set LDP
    (controllers/steps/dense.py) takes DAQP's steps, multipliers included, and the LDP
    answered every step."""
    import feedbackopt as fo
    from feedbackopt._qp import ldp
    from feedbackopt.controllers.steps import dense

    problem, jac, y0, u0 = _dense_box_problem(520)
    used = []
    solve = ldp.ldp_active_set

    def counting(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        out = solve(*args, **kwargs)
        used.append(out is not None)
        return out

    runs = []
    for on in (True, False):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(ldp, "ldp_active_set", counting)
            mp.setattr(dense, "LDP_MIN_INPUTS", 500 if on else False)
            ctrl = fo.ProjectedGradient(problem, 0.5, sensitivity=jac)
            u, infos = u0.copy(), []
            for _ in range(12):
                info = ctrl.step(u, y0 + jac @ u)
                infos.append(info)
                u = info.u_next
            runs.append(infos)
    assert len(used) == 12 and all(used)
    for a, b in zip(*runs, strict=True):
        np.testing.assert_allclose(a.direction, b.direction, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.output_multipliers, b.output_multipliers, rtol=0,
                                   atol=1e-7 * max(1.0, np.abs(b.output_multipliers).max()))
        np.testing.assert_allclose(a.input_multipliers, b.input_multipliers, rtol=0,
                                   atol=1e-7 * max(1.0, np.abs(b.input_multipliers).max()))
    assert runs[1][0].active_output.any() and runs[1][0].active_input.any()
