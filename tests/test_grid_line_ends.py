"""Line loadings at both ends (``GridPlant(line_ends=True)``): two smooth rows per line.

A line's loading ``max(from, to)`` has a kink where the worse end changes. With
``line_ends=True`` the plant also measures each end's loading and ``grid_problem`` limits
the two ends instead of their maximum: the same feasible set, smooth rows. Checked here:
the ends against a fresh pandapower power flow written by hand, their sensitivity against
plain central differences through the engine (where the maximum's rows fail them), the
factorized rows against the dense ones, the output set, and a closed loop with a binding
line limit that ends where the plant without the end rows ends.
"""

from __future__ import annotations

import copy
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import grid
from feedbackopt.grid.opf import reference_optimum

pytest.importorskip("pandapower")
sys.path.insert(0, str(Path(__file__).resolve().parent))

from grid_nets import ENGINE_OPTIONS, build_net  # noqa: E402

#: pandapower's runs take 20-40 s each here (numba off in the independent check, slower steps)
ENGINES = [pytest.param("pandapower", marks=pytest.mark.slow), "power-grid-model"]


def _plant(name: str, engine: str, *, pv: float = 1.0, **options: Any) -> grid.GridPlant:
    net = build_net(name)
    net.sgen["p_mw"] *= net.sgen["scaling"] * pv
    net.sgen["sn_mva"] *= pv
    net.sgen["scaling"] = 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return grid.GridPlant(net, engine=engine, **ENGINE_OPTIONS[engine], **options)


@pytest.mark.parametrize("engine", ENGINES)
def test_end_loadings_are_the_engines_and_an_independent_power_flows(engine: str) -> None:
    import pandapower as pp

    plant = _plant("kerber_dorfnetz+pv", engine, line_ends=True)
    plain = _plant("kerber_dorfnetz+pv", engine, line_ends=False)
    assert _plant("kerber_dorfnetz+pv", engine).with_line_ends  # the default
    u = 0.7 * plant.initial_input()
    u[plant.n_units:] = 0.2 * u[:plant.n_units]  # reactive power too
    y, y0 = plant.apply(u), plain.apply(u)
    n, nl = plain.n_outputs, plant.n_lines
    assert plant.n_outputs == n + 2 * nl and np.array_equal(y[:n], y0)
    ends = plant.line_end_slice
    assert ends == slice(n, n + 2 * nl)
    names = plant.output_names()
    label = plant.line_labels[3]
    assert names[ends.start + 3] == f"line_loading[{label} from]"
    assert names[ends.start + nl + 3] == f"line_loading[{label} to]"
    from feedbackopt.grid.labels import output_labels

    labels = output_labels(plant)  # what messages name them by
    assert len(labels) == plant.n_outputs
    assert labels[ends.start + 3].startswith("loading[line 3") and labels[ends.start + 3].endswith(
        " from]")
    assert labels[ends.start + nl + 3].endswith(" to]")
    f, t = y[ends][:nl], y[ends][nl:]
    np.testing.assert_allclose(np.maximum(f, t), y[plant.line_slice], rtol=1e-12, atol=1e-15)
    # a fresh pandapower power flow at u, each end's current over the line's rated current
    net = copy.deepcopy(build_net("kerber_dorfnetz+pv"))
    m = plant.n_units
    for k, idx in enumerate(plant.units["index"]):
        net.sgen.at[idx, "p_mw"] = u[k] * plant.unit_scale / 1e6
        net.sgen.at[idx, "q_mvar"] = u[m + k] * plant.unit_scale / 1e6
        net.sgen.at[idx, "scaling"] = 1.0
    pp.runpp(net, tolerance_mva=1e-11, numba=False)
    lines = net.line.loc[[int(i) for i in plant.line_labels]]
    rated = lines["max_i_ka"] * lines["df"] * lines["parallel"]
    res = net.res_line.loc[lines.index]
    tol = 1e-9 if engine == "pandapower" else 1e-4
    np.testing.assert_allclose(f, (res["i_from_ka"] / rated).to_numpy(), atol=tol)
    np.testing.assert_allclose(t, (res["i_to_ka"] / rated).to_numpy(), atol=tol)
    assert np.abs(f - t).max() > 1e-6  # the ends differ (charging current): two rows, not one


@pytest.mark.parametrize("engine", ENGINES)
def test_end_rows_are_smooth_where_the_maximum_has_a_kink(engine: str) -> None:
    """kerber_dorfnetz's cable ends differ only by their charging current: the maximum
    switches end inside a difference step, so plain central differences miss its analytic
    rows (1.8e-4 of the block), while both end rows match them (the dense and the
    factorized sensitivity alike)."""
    plant = _plant("kerber_dorfnetz+pv", engine, line_ends=True)
    u = plant.initial_input()
    jac = plant.output_jacobian(u).copy()
    cols = np.arange(0, plant.n_inputs, 7)
    fd = grid.finite_difference_jacobian(plant, u, step=1e-2)[:, cols]
    ends, top = plant.line_end_slice, plant.line_slice

    def err(rows: slice) -> float:
        return float(np.abs(jac[rows][:, cols] - fd[rows]).max() / np.abs(fd[rows]).max())

    assert err(ends) < 2e-5, err(ends)
    assert err(top) > 5e-5, err(top)  # the kink the end rows remove
    # the same power flow for both (the differences left the engine re-solved at u)
    jac = plant.output_jacobian(u)
    fl = plant.factorized_linearization(u)
    assert fl.shape == jac.shape
    scale = np.abs(jac).max(axis=1, keepdims=True) + 1e-300
    rows = fl.rows(np.arange(ends.start, ends.stop))
    assert np.max(np.abs(rows - jac[ends]) / scale[ends]) < 1e-8
    w = np.random.default_rng(3).normal(size=plant.n_inputs)
    np.testing.assert_allclose(fl.matvec(w), jac @ w, rtol=1e-8, atol=1e-9 * np.abs(jac).max())


def test_the_output_set_limits_each_end_and_frees_the_maximum() -> None:
    plant = _plant("cigre_lv+pv", "power-grid-model", pv=3.0, line_ends=True)
    plain = _plant("cigre_lv+pv", "power-grid-model", pv=3.0)
    limit = 0.7
    box = grid.voltage_loading_set(plant, v_min=0.95, v_max=1.05, max_loading=limit)
    assert np.all(np.isinf(box.upper[plant.line_slice]))
    assert np.all(box.upper[plant.line_end_slice] == limit)
    np.testing.assert_array_equal(box.upper[plant.transformer_slice], limit)
    a = grid.grid_problem(plant, v_min=0.95, v_max=1.05, max_loading=limit)
    b = grid.grid_problem(plain, v_min=0.95, v_max=1.05, max_loading=limit)
    rng = np.random.default_rng(5)
    u0 = plant.initial_input()
    for _ in range(4):  # the same violation wherever the worse end is
        u = u0 * rng.uniform(0.0, 1.0, u0.size)
        va, vb = a.output_violation(plant.apply(u)), b.output_violation(plain.apply(u))
        assert va > 0 and abs(va - vb) < 1e-12


@pytest.mark.parametrize("engine", ENGINES)
def test_closed_loop_with_a_binding_line_ends_where_the_maximums_loop_ends(engine: str) -> None:
    """simple_mv_open_ring_net, PV x 3, lines limited to 60 %: the line limit binds; the loop
    on the end rows reaches the same set-points and cost as the loop on the maxima, and
    both equal the OPF reference."""
    runs = {}
    for ends in (False, True):
        plant = _plant("simple_mv_open_ring_net+pv", engine, pv=3.0, line_ends=ends)
        problem = grid.grid_problem(plant, v_min=0.95, v_max=1.05, max_loading=0.6)
        ctrl = fo.ProjectedGradient(problem, 0.5)
        res = fo.simulate(plant, ctrl, plant.initial_input(), 400, tol=1e-9)
        assert res.status == "converged", res.message
        runs[ends] = (plant, problem, res)
    plant, problem, res = runs[True]
    y = res.y_final
    assert abs(y[plant.line_slice].max() - 0.6) < 1e-6  # binding
    assert abs(y[plant.line_end_slice].max() - 0.6) < 1e-6
    cost_max, cost_ends = float(runs[False][2].cost[-1]), float(res.cost[-1])
    assert abs(cost_ends - cost_max) <= 1e-7 * abs(cost_max)
    np.testing.assert_allclose(res.u_final, runs[False][2].u_final, atol=1e-4)
    ref = reference_optimum(plant, problem, plant.initial_input())
    assert ref.violation < 1e-8
    assert abs(cost_ends - ref.cost) <= 1e-6 * abs(ref.cost)
