"""The step QP over a product of 2-D polygons by its dual (feedbackopt._qp.polygon_dual).

Every answer is compared with DAQP on the same QP written out in full (every facet of every
polygon as a row): the direction, the dense rows' multipliers, the relaxed QP's slacks, and
the verdict on infeasible QPs. The polygons are inverter capabilities as grid_problem builds
them (a P box, the S circle's facets, power-factor lines), with units at full P on the
circle's vertex, as on an under-voltage feeder, and degenerate ones (P fixed: a segment;
P and Q fixed: a point).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from feedbackopt._qp import solve_dense_warm
from feedbackopt._qp.polygon_dual import PolygonDualQP
from feedbackopt.controllers.steps._working_set_parts import relaxed_qp


def _capability(rng: np.random.Generator, m: int, facets: int = 32,
                degenerate: bool = False) -> tuple[np.ndarray, ...]:
    """Simple bounds and facet rows of m units, u = [p; q]."""
    p = 2 * m
    pmax = rng.uniform(0.5, 2.0, m)
    s_inv = pmax * rng.choice([1.0, 1.1], m)
    lb = np.concatenate([np.zeros(m), np.full(m, -np.inf)])
    ub = np.concatenate([pmax, np.full(m, np.inf)])
    if degenerate:  # unit 0: P fixed (a segment); unit 1: P and Q fixed (a point)
        lb[0] = ub[0] = 0.5 * pmax[0]
        lb[1] = ub[1] = 0.5 * pmax[1]
        lb[m + 1], ub[m + 1] = 0.1 * pmax[1], 0.1 * pmax[1]
    rows, hi = [], []
    for k in range(m):
        for th in (2 * np.arange(facets) + 1) * np.pi / facets:
            if np.cos(th) < -1e-12:
                continue
            r = np.zeros(p)
            r[k], r[m + k] = np.cos(th), np.sin(th)
            rows.append(r)
            hi.append(s_inv[k] * np.cos(np.pi / facets))
        if k % 2 and not (degenerate and k < 2):
            t = np.tan(np.arccos(0.9))
            for qs in (1.0, -1.0):
                r = np.zeros(p)
                r[m + k], r[k] = qs, -t
                rows.append(r)
                hi.append(0.0)
    gen = np.array(rows)
    return lb, ub, gen, np.full(len(hi), -np.inf), np.array(hi), pmax


def _instance(seed: int, m: int = 60, n_rows: int = 24, degenerate: bool = False,
              push: float = 0.3) -> dict[str, np.ndarray | float]:
    rng = np.random.default_rng(seed)
    lb, ub, gen, lo_g, hi_g, pmax = _capability(rng, m, degenerate=degenerate)
    p = 2 * m
    u = np.concatenate([np.where(rng.random(m) < 0.5, pmax, 0.8 * pmax), np.zeros(m)])
    u = np.clip(u, lb, ub)
    if degenerate:
        u[m + 1] = lb[m + 1]
    r = rng.normal(size=(n_rows, p)) * (rng.random((n_rows, p)) < 0.5)
    r[1] = r[0] * (1.0 + 1e-9)  # two nearly parallel rows (voltages of neighbouring buses)
    r /= np.abs(r).max(axis=1)[:, None]
    lo_r = rng.uniform(0.05, push, n_rows) * rng.choice([1.0, -1.0], n_rows)
    hi_r = lo_r + rng.uniform(0.0, 1.0, n_rows)
    hi_r[rng.random(n_rows) < 0.3] = np.inf
    f = rng.normal(size=p) * rng.choice([0.0, 1.0], p)
    return dict(lb=lb, ub=ub, gen=gen, lo_g=lo_g, hi_g=hi_g, u=u, alpha=0.5, rows=r,
                lo_r=lo_r, hi_r=hi_r, f=f)


def _full_qp(d: dict) -> tuple[np.ndarray, ...]:
    """The QP in w with every facet as a row (DAQP's form)."""
    u, a = d["u"], d["alpha"]
    gu = d["gen"] @ u
    rows = np.vstack([d["gen"], d["rows"]])
    lower = np.concatenate([(d["lb"] - u) / a, (d["lo_g"] - gu) / a, d["lo_r"]])
    upper = np.concatenate([(d["ub"] - u) / a, (d["hi_g"] - gu) / a, d["hi_r"]])
    return rows, lower, upper


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("degenerate", [False, True])
def test_dual_gives_daqps_answer_on_the_full_qp(seed: int, degenerate: bool) -> None:
    d = _instance(seed, degenerate=degenerate)
    p = d["f"].size
    qp = PolygonDualQP(d["lb"], d["ub"], sp.csr_matrix(d["gen"]), d["lo_g"], d["hi_g"])
    sol = qp.solve(d["f"], d["u"], d["alpha"], d["rows"], d["lo_r"], d["hi_r"])
    rows, lower, upper = _full_qp(d)
    ref = solve_dense_warm(np.eye(p), d["f"], rows, lower, upper, p)
    assert ref.status == "optimal"
    assert sol is not None and sol.status == "optimal"
    scale = 1.0 + np.abs(ref.x).max()
    np.testing.assert_allclose(sol.x, ref.x, rtol=0, atol=1e-9 * scale)
    lam_rows = ref.multipliers[p + d["gen"].shape[0]:]
    np.testing.assert_allclose(sol.lam_rows, lam_rows, rtol=0,
                               atol=1e-6 * (1.0 + np.abs(lam_rows).max()))
    # the input rows' multipliers reproduce stationarity: w + f + A'lam + R'nu = 0
    grad = sol.x + d["f"] + sol.lam_bounds + d["gen"].T @ sol.lam_gen + d["rows"].T @ sol.lam_rows
    assert np.abs(grad).max() <= 1e-9 * scale
    assert sol.lam_rows.any()  # rows bind: not the trivial projection


@pytest.mark.parametrize("seed", range(4))
def test_relaxed_dual_gives_the_relaxed_qps_answer(seed: int) -> None:
    d = _instance(seed, push=40.0)  # rows out of reach: the QP is infeasible
    p = d["f"].size
    qp = PolygonDualQP(d["lb"], d["ub"], sp.csr_matrix(d["gen"]), d["lo_g"], d["hi_g"])
    rows, lower, upper = _full_qp(d)
    ref = solve_dense_warm(np.eye(p), d["f"], rows, lower, upper, p)
    assert ref.status == "infeasible"
    plain = qp.solve(d["f"], d["u"], d["alpha"], d["rows"], d["lo_r"], d["hi_r"])
    assert plain is not None and plain.status == "infeasible"  # certified, not a guess
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.5, 3.0, d["rows"].shape[0])  # the rows' scales (slack columns)
    weight = 5.0
    sol = qp.solve(d["f"], d["u"], d["alpha"], d["rows"], d["lo_r"], d["hi_r"], relax=(c, weight))
    assert sol is not None and sol.status == "optimal" and sol.slack is not None
    n_in = d["gen"].shape[0]
    want = relaxed_qp(np.eye(p), d["f"], weight, d["rows"], c, d["lo_r"], d["hi_r"], d["gen"],
                      np.ones(n_in), lower[p:p + n_in], upper[p:p + n_in], lower[:p], upper[:p])
    assert want is not None
    scale = 1.0 + np.abs(want["w"]).max()
    np.testing.assert_allclose(sol.x, want["w"], rtol=0, atol=1e-8 * scale)
    np.testing.assert_allclose(sol.slack, want["slack"], rtol=0, atol=1e-8 * scale)
    assert sol.slack.max() > 1e-3  # rows were relaxed


@pytest.mark.parametrize(("seed", "push", "feasible"),
                         [(5, 0.9, False), (7, 3.0, True), (8, 3.0, False), (9, 3.0, True)])
def test_infeasible_is_certified_only_when_it_is(seed: int, push: float, feasible: bool) -> None:
    """Rows that pull far: a feasible QP is solved, an infeasible one certified so."""
    d = _instance(seed, push=push)
    p = d["f"].size
    qp = PolygonDualQP(d["lb"], d["ub"], sp.csr_matrix(d["gen"]), d["lo_g"], d["hi_g"])
    rows, lower, upper = _full_qp(d)
    ref = solve_dense_warm(np.eye(p), d["f"], rows, lower, upper, p)
    assert ref.status == ("optimal" if feasible else "infeasible")
    sol = qp.solve(d["f"], d["u"], d["alpha"], d["rows"], d["lo_r"], d["hi_r"])
    assert sol is not None
    assert sol.status == ref.status
    if feasible:
        np.testing.assert_allclose(sol.x, ref.x, rtol=0, atol=1e-9 * (1 + np.abs(ref.x).max()))


def test_sets_it_does_not_apply_to_are_refused() -> None:
    lb, ub = np.array([0.0, -np.inf]), np.array([1.0, np.inf])
    one_facet = sp.csr_matrix(np.array([[1.0, 1.0]]))  # Q unbounded below: not a polygon
    with pytest.raises(ValueError, match="unbounded"):
        PolygonDualQP(lb, ub, one_facet, np.array([-np.inf]), np.array([1.0]))
    three = sp.csr_matrix(np.array([[1.0, 1.0, 1.0]]))  # a row of three variables
    with pytest.raises(ValueError, match="units of two"):
        PolygonDualQP(np.zeros(3), np.ones(3), three, np.array([-np.inf]), np.array([1.0]))
