"""Problem builders (capability polygon, power factor, voltage/loading box, the peer's
cost) and the closed loop on the peer's 97-bus network."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("power_grid_model")

import feedbackopt as fo
from feedbackopt import grid

DATA = grid.DATA_DIR
#: grid-feedback-optimizer 0.1.13's final cost on lv_97bus (gp, alpha 0.5, tol 1e-3,
#: loading_meas_side="to"), measured by benchmarks/bench_grid_peer.py
PEER_FINAL_COST = 1278227108.1


@pytest.fixture(scope="module")
def lv97_plant() -> grid.GridPlant:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return grid.GridPlant(grid.load_network(DATA / "lv_97bus.json"))


@pytest.fixture(scope="module")
def small_plant() -> grid.GridPlant:
    return grid.GridPlant(grid.load_network(DATA / "simple_example.json"))


@pytest.mark.parametrize("polygon", ["inscribed", "circumscribed"])
def test_capability_polygon(small_plant: grid.GridPlant, polygon: str) -> None:
    facets = 16
    u_set = grid.capability_set(small_plant, facets=facets, polygon=polygon)
    assert isinstance(u_set, fo.Polyhedron)
    s = 60.0  # kVA
    half = np.pi / facets
    for ang in np.linspace(-np.pi / 2, np.pi / 2, 41):
        # the largest feasible |S| in direction ang is between the facet and the vertex
        r_facet = s * (np.cos(half) if polygon == "inscribed" else 1.0)
        r_vertex = r_facet / np.cos(half)
        inside = np.array([np.cos(ang), np.sin(ang)]) * r_facet * (1 - 1e-9)
        outside = np.array([np.cos(ang), np.sin(ang)]) * r_vertex * (1 + 1e-6)
        assert u_set.contains(inside)
        assert not u_set.contains(outside)
    # the vertices (s, 0) and (0, s) stay feasible when the polygon is inscribed
    assert u_set.contains([s, 0.0]) is True
    assert u_set.contains([0.0, s]) is True
    assert not u_set.contains([-1.0, 0.0])  # p_min = 0


def test_power_factor_and_plain_box(small_plant: grid.GridPlant) -> None:
    plant = small_plant
    saved = plant.units.copy()
    try:
        plant.units["pf_min"] = 0.9
        u_set = grid.capability_set(plant, facets=8)
        t = np.tan(np.arccos(0.9))
        assert u_set.contains([40.0, 40.0 * t * 0.999])
        assert not u_set.contains([40.0, 40.0 * t * 1.01])
        assert not u_set.contains([40.0, -40.0 * t * 1.01])
        plant.units["pf_min"] = np.nan
        plant.units["s_inv"] = np.nan
        plant.units["q_min"] = -5000.0
        plant.units["q_max"] = 7000.0
        box = grid.capability_set(plant)
        assert isinstance(box, fo.Box)
        np.testing.assert_allclose(box.lower, [0.0, -5.0])
        np.testing.assert_allclose(box.upper, [60.0, 7.0])
        plant.units["p_min"] = -10000.0
        plant.units["pf_min"] = 0.9
        with pytest.warns(UserWarning, match="both generate and consume"):
            grid.capability_set(plant)
    finally:
        plant.units = saved


def test_output_box_takes_the_files_limits_or_overrides(lv97_plant: grid.GridPlant) -> None:
    p = lv97_plant
    y_set = grid.voltage_loading_set(p)
    assert y_set.lower[0] == 0.9 and y_set.upper[0] == 1.1  # the MV bus of the file
    assert y_set.lower[1] == 0.95 and y_set.upper[1] == 1.05
    # the limit of a line is on its two ends (smooth rows); max(from, to) is left free
    assert np.all(y_set.upper[p.line_end_slice] == 1.0) and np.all(
        np.isneginf(y_set.lower[p.line_end_slice]))
    assert np.all(np.isposinf(y_set.upper[p.line_slice]))
    y2 = grid.voltage_loading_set(p, v_min=0.97, v_max=1.03, max_loading=0.8)
    assert np.all(y2.upper[p.voltage_slice] == 1.03)
    assert np.all(y2.upper[p.transformer_slice] == 0.8)
    with pytest.raises(ValueError, match="v_min"):
        grid.voltage_loading_set(p, v_min=1.1, v_max=1.0)


def test_cost_is_the_peers_cost(small_plant: grid.GridPlant) -> None:
    plant = grid.GridPlant(grid.load_network(DATA / "simple_example.json"), losses=True)
    plant.units["c1_p"] = 0.3
    plant.units["c1_q"] = -0.2
    cost = grid.setpoint_cost(plant, voltage_weight=2.0, loss_weight=0.5)
    u = np.array([40.0, 7.0])  # kW, kvar
    y = plant.apply(u)
    p_w, q_w = 40e3, 7e3
    peer = 0.3 * p_w + 1.0 * (p_w - 60e3) ** 2 - 0.2 * q_w + 0.1 * q_w**2
    expected = peer / 1e6 + 2.0 * float(np.sum((y[:2] - 1.0) ** 2)) + 0.5 * y[plant.losses_index]
    assert cost.fun(u, y) == pytest.approx(expected, rel=1e-12)
    # gradients against finite differences
    h = 1e-6
    g = np.array([(cost.fun(u + h * e, y) - cost.fun(u - h * e, y)) / (2 * h) for e in np.eye(2)])
    np.testing.assert_allclose(cost.grad_u(u, y), g, rtol=1e-6)
    gy = np.array([(cost.fun(u, y + h * e) - cost.fun(u, y - h * e)) / (2 * h)
                   for e in np.eye(y.size)])
    np.testing.assert_allclose(cost.grad_y(u, y), gy, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="losses=True"):
        grid.setpoint_cost(small_plant, loss_weight=1.0)


def test_closed_loop_on_the_peers_97_bus_network(lv97_plant: grid.GridPlant) -> None:
    plant = lv97_plant
    problem = grid.grid_problem(plant, facets=16)
    u0 = plant.initial_input()
    y0 = plant.apply(u0)
    assert y0[plant.transformer_slice][0] > 1.6  # the PV overloads the transformer at first
    ctrl = fo.ProjectedGradient(problem, step_size=0.5)
    res = fo.simulate(plant, ctrl, u0, n_steps=400, tol=1e-6)
    assert res.status == "converged"
    assert res.violation[-1] < 1e-6
    y = res.y_final
    assert y[plant.transformer_slice][0] == pytest.approx(1.0, abs=1e-6)  # the binding limit
    assert y[plant.voltage_slice].max() <= 1.05 + 1e-6
    cost_w2 = res.cost[-1] * plant.unit_scale**2
    # the peer's result (its final cost) is reached to 0.1 %, from the same start
    assert cost_w2 == pytest.approx(PEER_FINAL_COST, rel=1e-3)
    assert cost_w2 < PEER_FINAL_COST  # and we are not worse
    assert problem.input_set.contains(res.u_final, tol=1e-9)


def test_unbounded_reactive_power_is_warned(small_plant: grid.GridPlant) -> None:
    saved = small_plant.units.copy()
    try:
        small_plant.units["s_inv"] = np.nan
        with pytest.warns(UserWarning, match="unbounded reactive power"):
            problem = grid.grid_problem(small_plant)
        lo, hi = problem.input_set.bounding_box()
        assert np.isinf(lo[1]) and np.isinf(hi[1]) and hi[0] == 60.0
    finally:
        small_plant.units = saved


def test_capability_set_of_many_units_takes_the_sparse_box(lv97_plant: grid.GridPlant,
                                                            monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    # a box of more than sets.DENSE_BOX_MAX inputs comes sparse from as_inequalities (SimBench
    # 1-MVLV-semiurb-all nets: 1108 units); the capability polygon stacks it with its facets
    from feedbackopt import sets

    dense = grid.capability_set(lv97_plant, facets=8)
    monkeypatch.setattr(sets, "DENSE_BOX_MAX", 4)
    assert hasattr(fo.Box(np.zeros(8), np.ones(8)).as_inequalities()[0], "toarray")
    big = grid.capability_set(lv97_plant, facets=8)
    a1, b1 = dense.as_inequalities()
    a2, b2 = big.as_inequalities()
    np.testing.assert_array_equal(np.asarray(a1.toarray() if hasattr(a1, "toarray") else a1),
                                  np.asarray(a2.toarray() if hasattr(a2, "toarray") else a2))
    np.testing.assert_array_equal(b1, b2)
