"""pandapower element fields on the pandapower engine: each honoured (with a number a wrong
implementation would miss) or refused by name; and bad input as an error or a status."""

from __future__ import annotations

import copy
import warnings
from typing import Any

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import grid
from feedbackopt.errors import InvalidArgumentError, ModelError

pp = pytest.importorskip("pandapower")


def feeder(n: int = 5, *, pv: float = 0.03) -> Any:
    """ext_grid - 0.4 kV cable feeder of ``n`` buses, 10 kW load on each, PV on the last three."""
    net = pp.create_empty_network()
    buses = [pp.create_bus(net, 0.4, name=f"b{i}") for i in range(n + 1)]
    pp.create_ext_grid(net, buses[0], vm_pu=1.0)
    for i in range(n):
        pp.create_line(net, buses[i], buses[i + 1], 0.2, "NAYY 4x150 SE")
        pp.create_load(net, buses[i + 1], p_mw=0.01, q_mvar=0.002)
    for b in buses[-3:]:
        pp.create_sgen(net, b, p_mw=pv, q_mvar=0.0, sn_mva=1.2 * pv)
    return net


def _as_is(net: Any) -> np.ndarray:
    """The set-points ``[p..., q...]`` (kW, kvar) the net's sgens have now."""
    s = net.sgen[net.sgen["in_service"]]
    return np.concatenate([s["p_mw"] * s["scaling"], s["q_mvar"] * s["scaling"]]) * 1e3


def plant_of(net: Any, **options: Any) -> grid.GridPlant:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return grid.GridPlant(net, engine="pandapower", tolerance_mva=1e-12, **options)


def fd_error(plant: grid.GridPlant, u: np.ndarray, step: float = 0.004) -> float:
    """Largest |analytic - FD| over |FD| on the voltages and loadings."""
    jac = plant.output_jacobian(u).copy()
    fd = grid.finite_difference_jacobian(plant, u, step=step)
    return float(np.abs(jac - fd).max() / np.abs(fd).max())


def independent_vm(net: Any, plant: grid.GridPlant, u: np.ndarray) -> np.ndarray:
    """Bus voltages of a fresh pandapower run with the set-points written by hand."""
    fresh = copy.deepcopy(net)
    m = plant.n_units
    for k, (element, idx) in enumerate(plant.engine.units):
        sign = 1.0 if element == "sgen" else -1.0
        fresh[element].at[idx, "p_mw"] = sign * u[k] * plant.unit_scale / 1e6
        fresh[element].at[idx, "q_mvar"] = sign * u[m + k] * plant.unit_scale / 1e6
        fresh[element].at[idx, "scaling"] = 1.0
    pp.runpp(fresh, tolerance_mva=1e-12)
    return fresh.res_bus["vm_pu"].to_numpy()[[fresh.bus.index.get_loc(int(b))
                                              for b in plant.bus_labels]]


def test_scaling_sets_the_start_and_a_setpoint_is_the_injection() -> None:
    net = feeder()
    net.sgen["scaling"] = 0.5
    plant = plant_of(net)
    u0 = plant.initial_input()
    m = plant.n_units
    # the start is what pandapower injects, p_mw * scaling = 15 kW, the curtailment-only ceiling too
    assert np.allclose(u0[:m], 15.0) and np.allclose(plant.units["p_max"], 15e3)
    y0 = plant.apply(u0)
    before = plant.engine.net.res_sgen["p_mw"].to_numpy().copy()
    u1 = u0.copy()
    u1[:m] += 20.0
    y1 = plant.apply(u1)
    after = plant.engine.net.res_sgen["p_mw"].to_numpy()
    assert np.allclose(after - before, 0.020, atol=1e-12)  # +20 kW is +20 kW, not +10 kW
    # the same set-points on the unscaled net give the same voltages
    same = plant_of(feeder())
    assert np.allclose(same.apply(u1), y1, atol=1e-10)
    predicted = y0 + plant.output_jacobian(u0) @ (u1 - u0)
    assert np.abs(predicted - y1)[plant.voltage_slice].max() < 0.05 * np.abs(y1 - y0).max()
    assert fd_error(plant, u0) < 1e-5


def test_in_service_and_controllable_choose_the_units() -> None:
    net = feeder()
    pp.create_sgen(net, 2, p_mw=0.02, sn_mva=0.025, in_service=False)
    plant = plant_of(net)
    assert plant.n_units == 3 and [i for _, i in plant.engine.units] == [0, 1, 2]
    assert any("in_service = False" in n for n in plant.description.notes)
    with pytest.raises(InvalidArgumentError, match="in_service is False"):
        plant_of(net, units=[("sgen", 3)])
    net.sgen["controllable"] = [True, False, True, False]
    plant = plant_of(net)
    assert [i for _, i in plant.engine.units] == [0, 2]
    assert any("not controlled" in n and ": 1" in n for n in plant.description.notes)
    u = plant.initial_input()
    # the uncontrolled sgen 1 keeps injecting its 30 kW: an independent run agrees
    fresh = copy.deepcopy(net)
    pp.runpp(fresh, tolerance_mva=1e-12)
    assert np.allclose(plant.apply(u)[plant.voltage_slice], fresh.res_bus["vm_pu"].to_numpy(),
                       atol=1e-9)
    assert fd_error(plant, u) < 1e-5


def test_sn_mva_and_q_limits_bound_reactive_power() -> None:
    net = feeder()
    net.sgen.loc[0, ["min_q_mvar", "max_q_mvar"]] = [-0.005, 0.01]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "unbounded reactive power" warning
        plant = plant_of(net)
        problem = grid.grid_problem(plant)
    lo, hi = problem.input_set.bounding_box()
    m = plant.n_units
    assert np.allclose(plant.units["s_inv"], 36e3)
    assert np.allclose(lo[m:], [-5.0, -36.0, -36.0]) and np.allclose(hi[m:], [10.0, 36.0, 36.0])
    assert np.allclose(lo[:m], 0.0) and np.allclose(hi[:m], 30.0)


def test_p_limits_bound_active_power_and_bad_limits_are_named() -> None:
    net = feeder()
    net.sgen["max_p_mw"] = [0.025, np.nan, 0.03]
    net.sgen["min_p_mw"] = [0.005, np.nan, np.nan]
    plant = plant_of(net)
    lo, hi = grid.grid_problem(plant).input_set.bounding_box()
    assert np.allclose(lo[:3], [5.0, 0.0, 0.0]) and np.allclose(hi[:3], [25.0, 30.0, 30.0])
    net.sgen.loc[2, "min_p_mw"] = 0.04
    with pytest.raises(InvalidArgumentError, match=r"net.sgen\[2\]: min_p_mw = 0.04 > max_p_mw"):
        plant_of(net)
    net = feeder()
    net.sgen.loc[1, ["min_q_mvar", "max_q_mvar"]] = [0.01, -0.01]
    with pytest.raises(InvalidArgumentError, match=r"net.sgen\[1\]: min_q_mvar"):
        plant_of(net)
    net = feeder()
    net.sgen.loc[0, "sn_mva"] = -1.0
    with pytest.raises(InvalidArgumentError, match=r"net.sgen\[0\].sn_mva = -1 is negative"):
        plant_of(net)
    net = feeder()
    net.sgen["reactive_capability_curve"] = [False, True, False]
    with pytest.raises(InvalidArgumentError, match=r"net.sgen\[1\].reactive_capability_curve"):
        plant_of(net)


def test_storage_is_controlled_when_marked_and_generation_is_minus_p_mw() -> None:
    net = feeder()
    pp.create_storage(net, 3, p_mw=0.01, max_e_mwh=0.1, sn_mva=0.02)
    fixed = plant_of(net)  # not marked controllable: a fixed 10 kW load (charging)
    assert fixed.n_units == 3
    fresh = copy.deepcopy(net)
    pp.runpp(fresh, tolerance_mva=1e-12)
    assert np.allclose(fixed.apply(_as_is(fresh))[fixed.voltage_slice],
                       fresh.res_bus["vm_pu"].to_numpy(), atol=1e-9)
    net.storage["controllable"] = True
    plant = plant_of(net)
    assert plant.engine.units[-1] == ("storage", 0)
    k = 3
    assert plant.units["p_min"].iloc[k] == -20e3 and plant.units["p_max"].iloc[k] == 20e3
    u = plant.initial_input()
    assert u[k] == 0.0  # the peer's cost: no exchange (p_norm = 0 when it can do both)
    u[k] = 5.0
    plant.apply(u)
    assert np.isclose(plant.engine.net.res_storage["p_mw"].iloc[0], -0.005)
    assert fd_error(plant, u) < 1e-5


def test_voltage_dependent_loads_are_in_the_sensitivity() -> None:
    net = feeder()
    net.load["const_z_p_percent"] = 60.0
    net.load["const_i_q_percent"] = 40.0
    pp.create_load(net, 5, p_mw=0.01, const_z_p_percent=100.0)  # at a PV bus
    plant = plant_of(net)
    u = plant.initial_input()
    assert fd_error(plant, u) < 1e-5
    # without the load terms the analytic model is measurably off
    lin = plant.engine.linearization()
    from dataclasses import replace

    from feedbackopt.grid.linearization import output_jacobian

    wrong = output_jacobian(replace(lin, load_dvm=None, unit_gain=None), input_scale=1e3,
                            line_ends=plant.with_line_ends)
    assert np.abs(wrong - plant.output_jacobian(u)).max() > 1e-3 * np.abs(wrong).max()


def test_an_isolated_part_is_left_out_and_a_unit_there_is_refused() -> None:
    net = feeder()
    # a spur cut off by an open switch, with its own load and PV
    spur = pp.create_bus(net, 0.4, name="spur")
    line = pp.create_line(net, 3, spur, 0.1, "NAYY 4x150 SE")
    pp.create_switch(net, 3, line, et="l", closed=False)
    pp.create_load(net, spur, p_mw=0.01)
    pp.create_sgen(net, spur, p_mw=0.02, sn_mva=0.025)
    # and a bus-bus switch fusing a bus into b2
    fused = pp.create_bus(net, 0.4, name="fused", max_vm_pu=1.04)
    pp.create_switch(net, 2, fused, et="b", closed=True)
    with pytest.warns(UserWarning, match="isolated"):
        plant = grid.GridPlant(net, engine="pandapower", tolerance_mva=1e-12)
    assert plant.n_units == 3  # the spur's sgen is not a unit
    assert str(spur) not in plant.bus_labels and str(fused) not in plant.bus_labels
    assert plant.n_buses == 6
    assert plant.v_max[plant.bus_labels.index("2")] == 1.04  # the tighter band of the two
    text = plant.describe()
    assert f"on the isolated bus {spur}" in text and "fused" in text
    u = plant.initial_input()
    assert fd_error(plant, u) < 1e-5
    assert np.allclose(plant.apply(u)[plant.voltage_slice], independent_vm(net, plant, u),
                       atol=1e-9)
    with pytest.raises(InvalidArgumentError, match=f"is on bus {spur}, which is isolated"):
        grid.GridPlant(net, engine="pandapower", units=[("sgen", 0), ("sgen", 3)])


def test_no_controllable_unit_is_an_error_that_says_why() -> None:
    net = feeder()
    net.sgen["in_service"] = False
    with pytest.raises(InvalidArgumentError, match="no controllable unit.*in_service = False"):
        grid.GridPlant(net, engine="pandapower")


def test_an_element_the_engine_cannot_model_is_named() -> None:
    net = feeder()
    b = pp.create_bus(net, 0.4)
    pp.create_ext_grid(net, b)
    pp.create_dcline(net, 5, b, p_mw=0.01, loss_percent=1.0, loss_mw=0.0, vm_from_pu=1.0,
                     vm_to_pu=1.0)
    with pytest.raises(InvalidArgumentError, match="'dcline'"):
        grid.GridPlant(net, engine="pandapower")


def test_a_net_whose_power_flow_cannot_converge_ends_with_a_status() -> None:
    net = feeder()
    net.load["p_mw"] *= 400.0  # 4 MW on a 0.4 kV feeder: no solution
    plant = plant_of(net)
    problem = grid.grid_problem(plant)
    res = fo.simulate(plant, fo.ProjectedGradient(problem, step_size=0.5), plant.initial_input(),
                      5)
    assert res.status == "plant_error"
    assert "did not converge" in res.message


def test_a_singular_jacobian_is_a_model_error() -> None:
    plant = plant_of(feeder())
    plant.apply(plant.initial_input())
    lin = plant.engine.linearization()
    from dataclasses import replace

    from feedbackopt.grid.linearization import output_jacobian

    broken = replace(lin, ybus=lin.ybus * 0.0, pattern=None)
    with pytest.raises(ModelError, match="singular"):
        output_jacobian(broken)
