"""Grid plant over power-grid-model and pandapower: the admittance model, the analytic
sensitivities against finite differences through the engines, non-convergence."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("power_grid_model")

import feedbackopt as fo
from feedbackopt import grid
from feedbackopt.errors import PlantError

PEER = Path("/work/shared/peer-data/grid-feedback-optimizer")
DATA = grid.DATA_DIR


def _peer(name: str) -> grid.GridNetwork:
    path = DATA / name
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # lv_97bus has a duplicate bus index (ignored)
        return grid.load_network(path)


@pytest.fixture(scope="module")
def lv97() -> grid.GridNetwork:
    return _peer("lv_97bus.json")


def _blockwise_error(plant: grid.GridPlant, jac: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    out = {}
    for name, sl in (("voltage", plant.voltage_slice), ("line", plant.line_slice),
                     ("transformer", plant.transformer_slice)):
        if ref[sl].size:
            out[name] = float(np.abs(jac[sl] - ref[sl]).max() / np.abs(ref[sl]).max())
    if plant.losses_index is not None:
        i = plant.losses_index
        out["losses"] = float(abs(jac[i] - ref[i]).max() / np.abs(ref[i]).max())
    if plant.source_power_slice is not None:
        sl = plant.source_power_slice
        out["source_power"] = float(np.abs(jac[sl] - ref[sl]).max() / np.abs(ref[sl]).max())
    return out


def test_admittance_model_satisfies_power_grid_models_solution(lv97: grid.GridNetwork) -> None:
    """Our Ybus (lines, tapped transformer with clock 5, source impedance) reproduces the
    injections of power-grid-model's own solution to round-off."""
    net = lv97.copy()
    net.transformers["tap_pos"] = 1  # an off-nominal ratio must be modelled too
    plant = grid.GridPlant(net, power_unit="W")
    m = plant.n_units
    u = plant.initial_input()
    u[:m] *= 0.5
    u[m:] = 3000.0
    plant.apply(u)
    lin = plant.engine.linearization()
    adm = plant.engine.admittance
    s = lin.v * np.conj(adm.ybus @ lin.v - adm.source_current)
    spec = np.zeros(net.n_buses, dtype=complex)
    np.add.at(spec, net.generators["bus"].to_numpy(), (u[:m] + 1j * u[m:]) / 1e6)
    np.add.at(spec, net.loads["bus"].to_numpy(),
              -(net.loads["p_norm"] + 1j * net.loads["q_norm"]).to_numpy() / 1e6)
    assert np.abs(s - spec).max() < 1e-10
    # and the branch currents are power-grid-model's
    i_f = adm.yf @ lin.v
    i_amp = np.abs(i_f[: net.n_lines]) * adm.i_base[adm.from_bus[: net.n_lines]]
    assert plant.last_result is not None
    loading = i_amp / net.lines["i_n"].to_numpy()
    # line loading is max(i_from, i_to) / i_n, so never below the from-end value
    assert np.all(plant.last_result.line_loading >= loading - 1e-9)


@pytest.mark.parametrize("tap_pos", [0, 2])
def test_analytic_sensitivity_matches_finite_differences_pgm(lv97: grid.GridNetwork,
                                                              tap_pos: int) -> None:
    net = lv97.copy()
    net.transformers["tap_pos"] = tap_pos
    plant = grid.GridPlant(net, losses=True)
    m = plant.n_units
    u = plant.initial_input()
    u[:m] *= 0.6
    u[m:] = np.linspace(-4.0, 4.0, m)  # kvar, both signs
    jac = plant.output_jacobian(u)
    ref = grid.finite_difference_jacobian(plant, u, step=1e-3)
    err = _blockwise_error(plant, jac, ref)
    assert set(err) == {"voltage", "line", "transformer", "losses"}
    assert max(err.values()) < 1e-4, err
    # the derivatives are far from zero: a wrong sign or factor would show
    assert np.abs(ref[plant.voltage_slice]).max() > 1e-4  # pu per kW
    assert np.abs(ref[plant.transformer_slice]).max() > 1e-3


def test_transformer_network_sensitivity_small() -> None:
    plant = grid.GridPlant(_peer("simple_example_with_transformer.json"), losses=True,
                           source_power=True)
    u = np.array([30.0, 5.0])
    err = _blockwise_error(plant, plant.output_jacobian(u),
                           grid.finite_difference_jacobian(plant, u, step=1e-3))
    assert set(err) == {"voltage", "line", "transformer", "losses", "source_power"}
    assert max(err.values()) < 1e-5, err
    # the grid supplies the load minus the PV plus the losses
    y = plant.apply(u)
    p_src, q_src = y[plant.source_power_slice]
    assert p_src == pytest.approx(10.0 - 30.0 + y[plant.losses_index], rel=1e-9)
    names = plant.output_names()
    assert names[plant.source_power_slice] == ["source_p", "source_q"]
    assert names[-1].startswith("line_loading[") and names[-1].endswith(" to]")  # the ends last
    # raising reactive power raises the voltage at the generator bus (bus 2)
    assert plant.output_jacobian(u)[2, 1] > 0


def _case33_with_pv():  # noqa: ANN202
    pp = pytest.importorskip("pandapower")
    pn = pytest.importorskip("pandapower.networks")
    net = pn.case33bw()
    for b in (17, 21, 24, 32):
        pp.create_sgen(net, b, p_mw=0.3, q_mvar=0.0, sn_mva=0.4, max_p_mw=0.3, min_p_mw=0.0)
    return net


def test_analytic_sensitivity_matches_finite_differences_pandapower() -> None:
    net = _case33_with_pv()
    plant = grid.GridPlant(net, engine="pandapower", losses=True, source_power=True)
    u = np.array([300.0, 250.0, 200.0, 100.0, 20.0, -30.0, 10.0, 0.0])
    jac = plant.output_jacobian(u)
    ref = grid.finite_difference_jacobian(plant, u, step=1e-2)
    err = _blockwise_error(plant, jac, ref)
    assert max(err.values()) < 1e-4, err
    assert np.abs(ref[plant.voltage_slice]).max() > 1e-5


def test_pandapower_and_power_grid_model_agree_on_the_peer_network(lv97: grid.GridNetwork) -> None:
    pytest.importorskip("pandapower")
    pgm_plant = grid.GridPlant(lv97)
    pp_plant = grid.GridPlant(lv97, engine="pandapower")
    u = pgm_plant.initial_input()
    u[: pgm_plant.n_units] *= 0.5
    y1, y2 = pgm_plant.apply(u), pp_plant.apply(u)
    vs = pgm_plant.voltage_slice
    assert np.abs(y1[vs] - y2[vs]).max() < 5e-5  # only the source impedance differs
    assert np.abs(y1[pgm_plant.line_slice] - y2[pp_plant.line_slice]).max() < 1e-3
    # power-grid-model's transformer loading is the apparent power max(s_hv, s_lv) / sn
    rt = pp_plant.engine.net.res_trafo
    s_hv = np.hypot(rt["p_hv_mw"], rt["q_hv_mvar"]).to_numpy()
    s_lv = np.hypot(rt["p_lv_mw"], rt["q_lv_mvar"]).to_numpy()
    s_loading = np.maximum(s_hv, s_lv) / pp_plant.engine.net.trafo["sn_mva"].to_numpy()
    assert y1[pgm_plant.transformer_slice] == pytest.approx(s_loading, abs=1e-4)
    # pandapower's is current based: i / i_rated at the worse end
    i_loading = max(rt["i_hv_ka"].iloc[0] / (0.4 / (np.sqrt(3) * 20.0)),
                    rt["i_lv_ka"].iloc[0] / (0.4 / (np.sqrt(3) * 0.4)))
    assert y2[pp_plant.transformer_slice][0] == pytest.approx(i_loading, rel=1e-9)


def test_pandapower_round_trip_keeps_the_power_flow(lv97: grid.GridNetwork) -> None:
    pytest.importorskip("pandapower")
    from feedbackopt.grid.pandapower_convert import from_pandapower, to_pandapower

    back = from_pandapower(to_pandapower(lv97))
    a, b = grid.GridPlant(lv97), grid.GridPlant(back)
    u = a.initial_input()
    assert np.abs(a.apply(u) - b.apply(u)).max() < 1e-4


def test_non_converging_power_flow_is_a_plant_error_and_a_status() -> None:
    net = _peer("simple_example.json")
    plant = grid.GridPlant(net)
    with pytest.raises(PlantError, match="power flow"):
        plant.apply(np.array([5e5, 0.0]))  # 500 MW into a 400 V feeder
    # in the loop: a cost that rewards generation and a huge step jump there
    plant.units["c1_p"] = -1.0
    plant.units["c2_p"] = 0.0
    plant.units["p_max"] = 1e6
    problem = fo.Problem(grid.setpoint_cost(plant), fo.Box([0.0, -10.0], [1e6, 10.0]),
                         n_outputs=plant.n_outputs)
    ctrl = fo.ProjectedGradient(problem, step_size=1e12)
    res = fo.simulate(plant, ctrl, [10.0, 0.0], n_steps=5)
    assert res.status == "plant_error"
    assert "power flow" in res.message
    assert res.n_steps == 1


def test_sensitivity_update_schedules(lv97: grid.GridNetwork) -> None:
    plant = grid.GridPlant(lv97)
    problem = grid.grid_problem(plant, facets=16)
    u0 = plant.initial_input()
    results = {}
    for update in ("every-step", "fixed", 3):
        sens = grid.PowerFlowSensitivity(plant, update)
        ctrl = fo.ProjectedGradient(problem, 0.5, sensitivity=sens)
        results[update] = (fo.simulate(plant, ctrl, u0, 40, tol=1e-6), sens)
    assert results["every-step"][1].n_updates == 40
    assert results["fixed"][1].n_updates == 1
    assert results[3][1].n_updates == 14
    # the fixed model (the peer's choice) ends elsewhere than the exact one
    assert abs(results["fixed"][0].cost[-1] - results["every-step"][0].cost[-1]) > 1.0
    with pytest.raises(ValueError, match="update"):
        grid.PowerFlowSensitivity(plant, 0)


def test_storage_unit_on_pandapower_sign_and_sensitivity() -> None:
    pp = pytest.importorskip("pandapower")
    net = _case33_with_pv()
    st = pp.create_storage(net, 12, p_mw=0.0, max_e_mwh=1.0, sn_mva=0.25, max_p_mw=0.2,
                           min_p_mw=-0.2)
    units = [("sgen", int(i)) for i in net.sgen.index] + [("storage", int(st))]
    plant = grid.GridPlant(net, engine="pandapower", units=units)
    # generation positive: a discharging battery (p > 0) is pandapower's p_mw < 0
    assert plant.units["p_min"].iloc[-1] == -0.2e6 and plant.units["p_max"].iloc[-1] == 0.2e6
    u = np.array([300.0, 250.0, 200.0, 100.0, 150.0, 0.0, 0.0, 0.0, 0.0, 40.0])
    plant.apply(u)
    assert plant.engine.net.storage.at[st, "p_mw"] == pytest.approx(-0.15)
    jac = plant.output_jacobian(u)
    ref = grid.finite_difference_jacobian(plant, u, step=1e-2)
    assert max(_blockwise_error(plant, jac, ref).values()) < 1e-4
    # discharging raises the voltage at the battery's bus
    assert jac[12, 4] > 0


def test_conversion_to_power_grid_model_names_what_it_cannot_take() -> None:
    pp = pytest.importorskip("pandapower")
    from feedbackopt.errors import InvalidArgumentError
    from feedbackopt.grid.pandapower_convert import from_pandapower

    net = _case33_with_pv()
    back = from_pandapower(net)
    # the five open tie lines of case33bw (in_service=False) are left out
    assert (back.n_buses, back.n_lines, back.n_generators) == (33, 32, 4)
    u = np.array([300.0, 250.0, 200.0, 100.0, 20.0, -30.0, 10.0, 0.0])
    on_pgm = grid.GridPlant(back).apply(u)
    on_pp = grid.GridPlant(net, engine="pandapower").apply(u)
    # equal up to the 1e12 VA source impedance that stands in for the ideal ext_grid
    assert np.abs(on_pgm[:33] - on_pp[:33]).max() < 5e-6
    pp.create_gen(net, 5, p_mw=0.1, vm_pu=1.0)
    with pytest.raises(InvalidArgumentError, match="in-service 'gen' elements"):
        from_pandapower(net)
    net2 = _case33_with_pv()
    b = pp.create_bus(net2, vn_kv=12.66)
    pp.create_switch(net2, 3, b, et="b", closed=True)
    with pytest.raises(InvalidArgumentError, match="closed bus-bus switch"):
        from_pandapower(net2)


def test_current_based_transformer_loading_on_power_grid_model(lv97: grid.GridNetwork) -> None:
    """With transformer_loading="current", power-grid-model's transformer loading is
    pandapower's definition, and the sensitivity follows it."""
    pytest.importorskip("pandapower")
    cur = grid.GridPlant(lv97, transformer_loading="current")
    pp_plant = grid.GridPlant(lv97, engine="pandapower")
    pw = grid.GridPlant(lv97)
    u = cur.initial_input()
    u[: cur.n_units] *= 0.5
    t = cur.transformer_slice
    y_cur, y_pp, y_pw = cur.apply(u)[t], pp_plant.apply(u)[t], pw.apply(u)[t]
    assert y_cur == pytest.approx(y_pp, abs=2e-4)  # both current based; sources differ
    assert abs(y_pw[0] - y_cur[0]) > 1e-3  # s / sn is another number (|V| != 1)
    jac = cur.output_jacobian(u)
    ref = grid.finite_difference_jacobian(cur, u, step=1e-3)
    assert max(_blockwise_error(cur, jac, ref).values()) < 1e-4
    with pytest.raises(ValueError, match="transformer_loading"):
        grid.GridPlant(lv97, transformer_loading="apparent")
