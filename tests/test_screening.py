"""Exact output-row screening: the screened step is the unscreened one (issue 8 item 2)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import feedbackopt as fo


def _quadratic(p: int, n: int, rng: np.random.Generator) -> fo.Cost:
    u_ref = rng.uniform(-2, 2, size=p)
    y_ref = rng.normal(size=n)
    return fo.Cost(lambda u, y: 0.5 * float((u - u_ref) @ (u - u_ref) + (y - y_ref) @ (y - y_ref)),
                   lambda u, y: u - u_ref, lambda u, y: y - y_ref)


def _random_case(seed: int, *, polyhedral_u: bool = False, p: int | None = None):  # noqa: ANN202
    """A random problem and state (u in U, y in Y) where some output rows are near their limits."""
    rng = np.random.default_rng(seed)
    p = p or int(rng.integers(2, 12))
    n = int(rng.integers(p, 4 * p + 20))
    jac = rng.normal(size=(n, p)) * (rng.uniform(size=(n, p)) < 0.4)
    u = rng.uniform(-0.8, 0.8, size=p)
    y = rng.normal(size=n)
    near = rng.uniform(size=n) < 0.15
    upper = y + np.where(near, rng.uniform(0.0, 0.3, size=n), rng.uniform(1.0, 30.0, size=n))
    lower = y - np.where(rng.uniform(size=n) < 0.1, rng.uniform(0.0, 0.3, size=n), 30.0)
    if rng.uniform() < 0.5:
        out: fo.sets.ConstraintSet = fo.Box(lower, upper)
    else:  # general rows C y <= d, a few of them near their limit
        c = rng.normal(size=(2 * n, n)) * (rng.uniform(size=(2 * n, n)) < 0.2)
        cy = c @ y
        d = cy + np.where(rng.uniform(size=2 * n) < 0.15, rng.uniform(0, 0.3, size=2 * n), 20.0)
        out = fo.Polyhedron(c, d)
    if polyhedral_u:
        cuts = rng.normal(size=(3, p))
        a = np.vstack([np.eye(p), -np.eye(p), cuts])
        b = np.concatenate([np.ones(p), np.ones(p), cuts @ u + rng.uniform(0.01, 0.5, size=3)])
        inp: fo.sets.ConstraintSet = fo.Polyhedron(a, b)
    else:
        inp = fo.Box(-np.ones(p), np.ones(p))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = fo.Problem(_quadratic(p, n, rng), inp, out)
    return problem, jac, u, y, float(rng.choice([0.05, 0.3, 1.0]))


def _compare(problem: fo.Problem, jac: np.ndarray, u: np.ndarray, y: np.ndarray, alpha: float,
             solver: str = "daqp") -> int:
    a = fo.ProjectedGradient(problem, alpha, sensitivity=jac, screening=True, solver=solver)
    b = fo.ProjectedGradient(problem, alpha, sensitivity=jac, screening=False, solver=solver)
    try:
        sa = a.step(u, y)
    except fo.errors.InfeasibleStepError:
        with pytest.raises(fo.errors.InfeasibleStepError):
            b.step(u, y)
        return -1
    sb = b.step(u, y)
    np.testing.assert_allclose(sa.u_next, sb.u_next, rtol=0, atol=1e-9)
    tol = 1e-9 if solver == "daqp" else 1e-6  # interior points: multipliers to their accuracy
    np.testing.assert_allclose(sa.output_multipliers, sb.output_multipliers, rtol=1e-7, atol=tol)
    np.testing.assert_allclose(sa.input_multipliers, sb.input_multipliers, rtol=1e-7, atol=tol)
    if solver == "daqp":
        np.testing.assert_array_equal(sa.active_output, sb.active_output)
    assert sb.n_kept_rows == problem.n_output_constraints
    assert sa.n_kept_rows <= problem.n_output_constraints
    return sa.n_kept_rows


@pytest.mark.parametrize("seed", range(40))
def test_screened_step_is_the_unscreened_step_box_u(seed: int) -> None:
    _compare(*_random_case(seed))


@pytest.mark.parametrize("seed", range(15))
def test_screened_step_is_the_unscreened_step_polyhedral_u(seed: int) -> None:
    _compare(*_random_case(seed, polyhedral_u=True))


def test_screening_drops_rows_and_reports_how_many() -> None:
    kept = [_compare(*_random_case(seed)) for seed in range(40)]
    total = [_random_case(seed)[0].n_output_constraints for seed in range(40)]
    dropped = [t - k for k, t in zip(kept, total, strict=True) if k >= 0]
    assert sum(dropped) > 0.5 * sum(total)  # most rows are far from their limits here


def test_constraint_generation_on_a_large_polyhedral_input_set() -> None:
    """p > 200 with a polyhedral U: no bounding box, rows found by constraint generation.

    Along a closed loop on a linear plant, from the second step on the working set is a
    guess (the last active rows and those within twice the last step's reach); the rows
    the step violates are added until none is: the steps equal the unscreened ones.
    """
    problem, jac, u, y0, alpha = _random_case(7, polyhedral_u=True, p=210)
    jac = jac * (np.random.default_rng(1).uniform(size=jac.shape) < 0.03)  # a sparse-ish model
    y_of = lambda v: y0 + jac @ (v - u)  # noqa: E731
    a = fo.ProjectedGradient(problem, alpha, sensitivity=jac, screening=True)
    b = fo.ProjectedGradient(problem, alpha, sensitivity=jac, screening=False)
    v = u.copy()
    kept = []
    for _ in range(6):
        sa, sb = a.step(v, y_of(v)), b.step(v, y_of(v))
        np.testing.assert_allclose(sa.u_next, sb.u_next, rtol=0, atol=1e-9)
        np.testing.assert_allclose(sa.output_multipliers, sb.output_multipliers, rtol=1e-7, atol=1e-9)
        kept.append(sa.n_kept_rows)
        v = sb.u_next
    assert kept[0] == problem.n_output_constraints  # the first step has no guess: all rows
    assert min(kept[1:]) < problem.n_output_constraints  # later ones work on a subset


@pytest.mark.parametrize("solver", ["piqp", "clarabel"])
def test_screening_exact_with_a_sparse_backend(solver: str) -> None:
    pytest.importorskip(solver)
    for seed in range(5):
        _compare(*_random_case(seed), solver=solver)


def test_screened_steps_equal_unscreened_on_the_97_bus_grid() -> None:
    pytest.importorskip("power_grid_model")
    from feedbackopt import grid

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plant = grid.GridPlant(grid.example_network("lv_97bus"))
        problem = grid.grid_problem(plant, facets=16)
    a = fo.ProjectedGradient(problem, 0.5, screening=True)
    b = fo.ProjectedGradient(problem, 0.5, screening=False)
    a.bind(plant)
    b.bind(plant)
    u = plant.initial_input()
    kept = []
    for _ in range(25):
        y = plant.apply(u)
        sa, sb = a.step(u, y), b.step(u, y)
        np.testing.assert_allclose(sa.u_next, sb.u_next, rtol=0, atol=1e-9)
        np.testing.assert_allclose(sa.output_multipliers, sb.output_multipliers, rtol=1e-6, atol=1e-9)
        kept.append(sa.n_kept_rows)
        u = sb.u_next
    assert max(kept) < problem.n_output_constraints  # rows were left out
    assert min(kept) >= 1  # the binding transformer row stays in


def _rule_kept(problem: fo.Problem, jac: np.ndarray, u: np.ndarray, y: np.ndarray) -> int:
    """The screening rule on every row, written out: rows of C y <= d kept at (u, y)."""
    out = problem.output_set
    lo_u, hi_u = problem.input_set.bounding_box()
    m = np.eye(y.size) if out.is_box else out.matrix
    du = np.maximum(hi_u - u, u - lo_u)
    reach = np.abs(m @ jac) @ du
    my = m @ y
    margin = np.minimum(out.upper_rows - my, my - out.lower_rows)
    keep = margin <= reach + 1e-9 * (np.abs(my) + reach) + 1e-12
    sides = np.isfinite(out.lower_rows).astype(int) + np.isfinite(out.upper_rows)
    return int(sides[keep].sum())


def _narrow_and_wide(seed: int, p: int = 30):  # noqa: ANN202
    """Box U and Y: rows of narrow bands (never droppable), borderline and wide bands.

    With U = [-1, 1]^p each input can move by at least 1, so a row's reach is at least
    ``sum_j |J_ij|``: a half band of 0.9 times that is kept at every step; 1.1 times that,
    centred on y with u near the centre of U, is left out (reach about 1.05 times); a wide
    band is left out unless y is near its limit.
    """
    rng = np.random.default_rng(seed)
    n = 3 * p
    jac = rng.normal(size=(n, p)) / np.sqrt(p)
    u = rng.uniform(-0.04, 0.04, size=p)
    y = jac @ u
    reach_min = np.abs(jac).sum(axis=1)
    kind = rng.choice(3, size=n)  # 0 narrow, 1 borderline, 2 wide
    half = np.choose(kind, [0.9, 1.1, 50.0]) * reach_min
    centre = y + np.where((kind == 2) & (rng.uniform(size=n) < 0.3), 49.5, 0.0) * reach_min
    problem = fo.Problem(_quadratic(p, n, rng), fo.Box(-np.ones(p), np.ones(p)),
                         fo.Box(centre - half, centre + half))
    return problem, jac, u, y, kind == 0


@pytest.mark.parametrize("seed", range(6))
def test_constant_sensitivity_screening_keeps_exactly_the_rules_rows(seed: int) -> None:
    """Rows that can never be dropped are not tested again; the kept set is still the rule's."""
    problem, jac, u, y0, narrow = _narrow_and_wide(seed)
    a = fo.ProjectedGradient(problem, 0.3, sensitivity=jac, screening=True)
    b = fo.ProjectedGradient(problem, 0.3, sensitivity=jac, screening=False)
    v = u.copy()
    kept = []
    for _ in range(8):  # the rule re-evaluated every step, y moving along the loop
        y = y0 + jac @ (v - u)
        sa, sb = a.step(v, y), b.step(v, y)
        np.testing.assert_allclose(sa.u_next, sb.u_next, rtol=0, atol=1e-12)
        np.testing.assert_allclose(sa.output_multipliers, sb.output_multipliers, rtol=1e-9, atol=1e-12)
        assert sa.n_kept_rows == _rule_kept(problem, jac, v, y)
        kept.append(sa.n_kept_rows)
        v = sb.u_next
    np.testing.assert_array_equal(a._screen_cand, np.flatnonzero(~narrow))  # only these are tested
    assert 2 * narrow.sum() <= min(kept) and kept[0] < problem.n_output_constraints


def test_no_candidate_rows_means_no_screening_work() -> None:
    """Narrow bands only (as on dense problems): no row can ever be left out, none is tested."""
    problem, jac, u, _, narrow = _narrow_and_wide(0)
    out = problem.output_set
    sub = jac[narrow]
    pb = fo.Problem(_quadratic(sub.shape[1], sub.shape[0], np.random.default_rng(0)),
                    problem.input_set, fo.Box(out.lower_rows[narrow], out.upper_rows[narrow]))
    a = fo.ProjectedGradient(pb, 0.3, sensitivity=sub, screening=True)
    b = fo.ProjectedGradient(pb, 0.3, sensitivity=sub, screening=False)
    sa, sb = a.step(u, sub @ u), b.step(u, sub @ u)
    assert a._screen_cand.size == 0 and a._const_abs.size == 0  # nothing kept for screening
    assert sa.n_kept_rows == pb.n_output_constraints == _rule_kept(pb, sub, u, sub @ u)
    np.testing.assert_array_equal(sa.u_next, sb.u_next)
