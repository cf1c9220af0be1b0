"""The engine contract and registry: names, errors, a new engine in one class, the alias module."""

from __future__ import annotations

import importlib
import warnings

import numpy as np
import pytest

pytest.importorskip("power_grid_model")

from feedbackopt import grid
from feedbackopt.errors import InvalidArgumentError
from feedbackopt.grid import engines
from feedbackopt.grid.engines import base


@pytest.fixture(scope="module")
def lv97() -> grid.GridNetwork:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return grid.load_network(grid.DATA_DIR / "lv_97bus.json")


def test_registry_names_and_default() -> None:
    names = engines.engine_names()
    assert names[0] == engines.DEFAULT_ENGINE == "power-grid-model"
    assert set(names) >= {"power-grid-model", "pandapower"}
    assert engines.engine_class("pandapower") is engines.PandapowerEngine
    assert engines.engine_class("power-grid-model") is engines.PowerGridModelEngine
    assert engines.PandapowerEngine.name == "pandapower"


def test_unknown_engine_lists_the_names(lv97: grid.GridNetwork) -> None:
    with pytest.raises(InvalidArgumentError, match="'power-grid-model', 'pandapower'.*got 'pgm'"):
        engines.engine_class("pgm")
    with pytest.raises(InvalidArgumentError, match="engine must be one of"):
        grid.GridPlant(lv97, engine="matpower")


def test_make_engine_converts_and_satisfies_the_protocol(lv97: grid.GridNetwork) -> None:
    eng = engines.make_engine(lv97)
    assert isinstance(eng, engines.PowerGridModelEngine)
    assert isinstance(eng, engines.Engine)
    pp_eng = engines.make_engine(lv97, "pandapower")
    assert isinstance(pp_eng, engines.PandapowerEngine) and isinstance(pp_eng, engines.Engine)
    d = eng.describe()
    assert (d.n_buses, d.n_lines, d.n_transformers) == (lv97.n_buses, lv97.n_lines,
                                                          lv97.n_transformers)
    assert len(d.units) == lv97.n_generators == eng.n_units
    with pytest.raises(InvalidArgumentError, match="GridNetwork or a pandapower net, got dict"):
        engines.make_engine({"buses": []})


def test_a_registered_engine_runs_a_plant(lv97: grid.GridNetwork,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """A new engine is one class with the contract and a name: the plant finds it by name."""
    monkeypatch.setattr(base, "_REGISTRY", dict(base._REGISTRY))

    @engines.register_engine("pgm-halved-tolerance")
    class Tight(engines.PowerGridModelEngine):
        @classmethod
        def from_network(cls, network, **options):  # type: ignore[no-untyped-def]
            return cls(network, tolerance=1e-10, **options)  # a margin over the floor

    assert "pgm-halved-tolerance" in engines.engine_names()
    plant = grid.GridPlant(lv97, engine="pgm-halved-tolerance")
    ref = grid.GridPlant(lv97)
    u = ref.initial_input()
    assert plant.engine.tolerance == 1e-10 and plant.engine_name == "pgm-halved-tolerance"
    np.testing.assert_allclose(plant.apply(u), ref.apply(u), atol=1e-9)
    with pytest.raises(InvalidArgumentError, match="is taken by"):
        engines.register_engine("pandapower")(Tight)


def test_register_engine_needs_from_network() -> None:
    class NoFactory:
        pass

    with pytest.raises(InvalidArgumentError, match="from_network"):
        engines.register_engine("broken")(NoFactory)


def test_sensitivity_module_is_a_deprecated_alias() -> None:
    from feedbackopt.grid import linearization

    with pytest.warns(DeprecationWarning, match="feedbackopt.grid.linearization"):
        import feedbackopt.grid.sensitivity as old

        importlib.reload(old)
    assert old.output_jacobian is linearization.output_jacobian
    assert old.Linearization is linearization.Linearization


# -- pandapower nets on power-grid-model: what the conversion and the linearization cover ----

pp = pytest.importorskip("pandapower")


def _small_net(*, trafo3w: bool = False, storage: bool = False) -> object:
    """MV feeder behind a two- (or three-) winding transformer, two PV sgens, an open line."""
    net = pp.create_empty_network()
    hv = pp.create_bus(net, 110.0)
    mv = pp.create_bus(net, 20.0)
    b = [pp.create_bus(net, 20.0) for _ in range(4)]
    pp.create_ext_grid(net, hv, vm_pu=1.02)
    if trafo3w:
        lv = pp.create_bus(net, 10.0)
        pp.create_transformer3w(net, hv, mv, lv, std_type="63/25/38 MVA 110/20/10 kV")
        pp.create_load(net, lv, p_mw=2.0, q_mvar=0.5)
    else:
        pp.create_transformer(net, hv, mv, std_type="25 MVA 110/20 kV")
    pp.create_line(net, mv, b[0], 3.0, "NA2XS2Y 1x240 RM/25 12/20 kV")
    pp.create_line(net, b[0], b[1], 2.0, "NA2XS2Y 1x240 RM/25 12/20 kV")
    pp.create_line(net, b[1], b[2], 2.0, "NA2XS2Y 1x240 RM/25 12/20 kV")
    ring = pp.create_line(net, b[2], mv, 4.0, "NA2XS2Y 1x240 RM/25 12/20 kV")
    pp.create_switch(net, b[2], ring, et="l", closed=False)  # an open ring
    pp.create_switch(net, b[2], b[3], et="b", closed=True)  # a fused bus
    for k, bus in enumerate((b[1], b[3])):
        pp.create_load(net, bus, p_mw=1.0 + k, q_mvar=0.3)
        pp.create_sgen(net, bus, p_mw=1.5, q_mvar=0.0, sn_mva=2.0)
    if storage:
        pp.create_storage(net, b[1], p_mw=-0.5, max_e_mwh=4.0, sn_mva=1.0, controllable=True)
    return net


def _fd_error(plant: grid.GridPlant, u: np.ndarray, h: float = 1.0) -> float:
    jac = plant.output_jacobian(u)
    ref = grid.finite_difference_jacobian(plant, u, step=h)
    sl = slice(0, plant.n_buses + plant.n_lines + plant.n_transformers)
    return float(np.abs(jac[sl] - ref[sl]).max() / np.abs(ref[sl]).max())


def test_pandapower_net_on_power_grid_model_matches_pandapower() -> None:
    net = _small_net()
    a = grid.GridPlant(net)
    b = grid.GridPlant(net, engine="pandapower")
    assert a.engine_name == "power-grid-model" and a.n_units == b.n_units == 2
    u = np.array([1200.0, 800.0, 300.0, -200.0])  # kW, kvar
    ya, yb = a.apply(u), b.apply(u)
    va = dict(zip(a.description.bus_labels, ya[a.voltage_slice], strict=True))
    vb = dict(zip(b.description.bus_labels, yb[b.voltage_slice], strict=True))
    assert max(abs(va[k] - vb[k]) for k in vb) < 1e-4
    la = dict(zip(a.description.line_labels, ya[a.line_slice], strict=True))
    lb = dict(zip(b.description.line_labels, yb[b.line_slice], strict=True))
    assert max(abs(la[k] - lb[k]) for k in lb) < 1e-3
    # the open ring line is energized from one end only: its charging current is a loading
    assert 0.0 < la["3"] < 0.05
    assert _fd_error(a, u) < 1e-4


def test_three_winding_transformer_and_its_loading_on_power_grid_model() -> None:
    net = _small_net(trafo3w=True)
    a = grid.GridPlant(net)
    b = grid.GridPlant(net, engine="pandapower")
    u = np.array([1200.0, 800.0, 300.0, -200.0])
    ya, yb = a.apply(u), b.apply(u)
    va = dict(zip(a.description.bus_labels, ya[a.voltage_slice], strict=True))
    vb = dict(zip(b.description.bus_labels, yb[b.voltage_slice], strict=True))
    assert max(abs(va[k] - vb[k]) for k in vb) < 1e-4
    assert a.description.transformer_labels == ["3w0"]
    # pandapower's current-based trafo3w loading, computed by pandapower itself
    ref = float(b.network.res_trafo3w["loading_percent"].iloc[0]) / 100.0
    assert ya[a.transformer_slice][0] == pytest.approx(ref, abs=1e-3)
    assert _fd_error(a, u) < 1e-4


def test_storage_unit_and_voltage_dependent_loads_in_the_jacobian() -> None:
    net = _small_net(storage=True)
    net.load["const_z_p_percent"] = 40.0  # constant-impedance and -current shares
    net.load["const_i_p_percent"] = 30.0
    net.load["const_z_q_percent"] = 40.0
    net.load["const_i_q_percent"] = 30.0
    a = grid.GridPlant(net, units=[("sgen", 0), ("sgen", 1), ("storage", 0)])
    b = grid.GridPlant(net, engine="pandapower", units=[("sgen", 0), ("sgen", 1), ("storage", 0)])
    u = np.array([1200.0, 800.0, -400.0, 300.0, -200.0, 100.0])  # the storage charges 400 kW
    ya, yb = a.apply(u), b.apply(u)
    va = dict(zip(a.description.bus_labels, ya[a.voltage_slice], strict=True))
    vb = dict(zip(b.description.bus_labels, yb[b.voltage_slice], strict=True))
    assert max(abs(va[k] - vb[k]) for k in vb) < 1e-4
    assert _fd_error(a, u) < 1e-4
    assert a.engine.linearization().load_dvm is not None


def test_isolated_buses_are_left_out_and_said() -> None:
    net = _small_net()
    far = pp.create_bus(net, 20.0)
    pp.create_line(net, far, 5, 1.0, "NA2XS2Y 1x240 RM/25 12/20 kV", in_service=False)
    pp.create_load(net, far, p_mw=0.1)
    plant = grid.GridPlant(net)
    assert str(far) not in plant.description.bus_labels
    assert plant.n_buses == len(net.bus) - 2  # the isolated bus and bus 5, fused into bus 4
    assert "5" not in plant.description.bus_labels
    assert any("not connected to any source" in n for n in plant.description.notes)
    y = plant.apply(plant.initial_input())
    assert np.all(np.isfinite(y)) and np.all(y[plant.voltage_slice] > 0.9)
    # power-grid-model agrees on what is energized (the outputs and the fused bus 5)
    out = plant.engine._last[plant.engine._ct.node]
    assert set(np.flatnonzero(out["energized"] == 1)) == set(plant.engine._out_node) | {5}
    # a unit there: by default left out and said, as on pandapower; given by hand, an error
    pp.create_sgen(net, far, p_mw=0.1, sn_mva=0.2)
    for engine in ("power-grid-model", "pandapower"):
        with pytest.warns(UserWarning, match=f"sgen 2 is on the isolated bus {far}: not controlled"):
            plant = grid.GridPlant(net, engine=engine)
        assert plant.n_units == 2 and list(plant.units["index"]) == [0, 1]
    with pytest.raises(InvalidArgumentError, match="unit 2 sits on bus 6, which is not connected"):
        grid.GridPlant(net, units=[("sgen", 0), ("sgen", 1), ("sgen", 2)])
    with pytest.raises(InvalidArgumentError, match=r"units\[2\] = \('sgen', 2\) is on bus 6"):
        grid.GridPlant(net, engine="pandapower", units=[("sgen", 0), ("sgen", 1), ("sgen", 2)])


def test_gens_are_refused_by_name_with_the_engine_that_can() -> None:
    from importlib.metadata import version

    net = _small_net()
    pp.create_gen(net, 4, p_mw=1.0, vm_pu=1.01)
    installed = version("power-grid-model").replace(".", r"\.")
    with pytest.raises(InvalidArgumentError, match=(
            rf"in-service 'gen' elements \(index \[0\]\): a gen holds its bus voltage at vm_pu "
            rf"\(a PV bus\).*power-grid-model {installed} .*voltage_regulator.*"
            r"run this net with engine='pandapower'")):
        grid.GridPlant(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        b = grid.GridPlant(net, engine="pandapower")
    # the engine the message names runs the gen as a PV bus: its voltage is held at vm_pu
    # whatever the units inject, and its row of dy/du is zero
    u = b.initial_input()
    k = b.bus_labels.index("4")
    assert b.apply(u)[k] == pytest.approx(1.01, abs=1e-9)
    assert b.apply(0.5 * u)[k] == pytest.approx(1.01, abs=1e-9)
    assert np.all(b.output_jacobian(u)[k] == 0.0)
    # out of service, the gen is no reason to refuse: the net runs on power-grid-model
    net.gen["in_service"] = False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        assert grid.GridPlant(net).n_units == 2


def test_example_simple_gen_refused_and_without_it_the_engines_agree() -> None:
    """pandapower.networks.example_simple: a gen, a shunt on a fused bus, two bus-bus switches."""
    import pandapower.networks as pn

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        net = pn.example_simple()
    with pytest.raises(InvalidArgumentError, match=r"'gen' elements \(index \[0\]\).*PV bus"):
        grid.GridPlant(net)
    net.gen["in_service"] = False
    a, b = _quiet_plant(net, "power-grid-model"), _quiet_plant(net, "pandapower")
    assert a.bus_labels == b.bus_labels == ["0", "1", "3", "5", "6"]  # 2 -> 1, 4 -> 3 fused
    u = a.initial_input()
    u[a.n_units:] = 0.5 * u[:a.n_units]
    ya, yb = a.apply(u), b.apply(u)
    assert np.abs(ya - yb).max() < 1e-4
    ja, jb = a.output_jacobian(u), b.output_jacobian(u)
    assert np.abs(ja - jb).max() < 1e-4 * np.abs(jb).max()
    # the shunt (-0.96 Mvar at the fused bus 2) is in both models, alike: switched off, the
    # voltages drop by about 1.2e-4 pu, by the same amount on both engines
    net.shunt["in_service"] = False
    vs = a.voltage_slice
    da = _quiet_plant(net, "power-grid-model").apply(u)[vs] - ya[vs]
    db = _quiet_plant(net, "pandapower").apply(u)[vs] - yb[vs]
    assert da.min() < -1e-4 and np.abs(da - db).max() < 2e-6


# -- nets of pandapower.networks with fused buses and a three-winding transformer -------------

def _quiet_plant(net: object, engine: str, **options: object) -> grid.GridPlant:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return grid.GridPlant(net, engine=engine, **options)


def _multivoltage(worst: str | None = None) -> object:
    """pandapower.networks.example_multivoltage without what power-grid-model cannot model.

    Its gen, xward and impedance are taken out of service; ``worst``: that winding's
    ``sn_*_mva`` is cut to a quarter, so that it carries the trafo3w's loading.
    """
    import pandapower.networks as pn

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        net = pn.example_multivoltage()
    for table in ("gen", "xward", "impedance"):
        net[table]["in_service"] = False
    if worst is not None:
        net.trafo3w[f"sn_{worst}_mva"] *= 0.25
    return net


def _independent_trafo3w(net: object, plant: grid.GridPlant, u: np.ndarray) -> object:
    """``res_trafo3w`` of a fresh pandapower power flow at set-points ``u`` (by hand)."""
    import copy

    net = copy.deepcopy(net)
    m = plant.n_units
    for k, idx in enumerate(plant.units["index"]):
        net.sgen.at[idx, "p_mw"] = u[k] * plant.unit_scale / 1e6
        net.sgen.at[idx, "q_mvar"] = u[m + k] * plant.unit_scale / 1e6
        net.sgen.at[idx, "scaling"] = 1.0
    pp.runpp(net, tolerance_mva=1e-11, numba=False)
    return net.res_trafo3w


@pytest.mark.parametrize("worst", ["hv", "mv", "lv"])
def test_trafo3w_loading_is_an_output_on_both_engines(worst: str) -> None:
    net = _multivoltage(worst)
    plants = {e: _quiet_plant(net, e, **o) for e, o in (
        ("pandapower", {"tolerance_mva": 1e-11}), ("power-grid-model", {}))}
    a, b = plants["power-grid-model"], plants["pandapower"]
    assert a.transformer_labels == b.transformer_labels == ["0", "1", "3w0"]
    assert not any("trafo3w" in n and "not an output" in n for n in b.description.notes)
    u = 0.9 * b.initial_input()
    u[b.n_units:] = 0.3 * b.initial_input()[:b.n_units]  # reactive power too
    res = _independent_trafo3w(net, b, u)
    # the winding the set-up makes the worst is the one pandapower says carries the loading
    t3 = net.trafo3w.iloc[0]
    per = {w: float(res[f"i_{w}_ka"].iloc[0]) * np.sqrt(3) * t3[f"vn_{w}_kv"] / t3[f"sn_{w}_mva"]
           for w in ("hv", "mv", "lv")}
    assert max(per, key=per.get) == worst
    ref = float(res["loading_percent"].iloc[0]) / 100.0
    assert ref == pytest.approx(per[worst], rel=1e-9)
    k = b.transformer_slice.start + 2
    assert b.apply(u)[k] == pytest.approx(ref, rel=1e-8)
    assert a.apply(u)[k] == pytest.approx(ref, abs=1e-3)
    for plant in (a, b):
        jac = plant.output_jacobian(u)[k]
        h = 0.3  # kW, kvar: the LV units have 5 kW; the error of the quotient goes as h^2
        fd = np.array([(plant.apply(u + h * e)[k] - plant.apply(u - h * e)[k]) / (2 * h)
                       for e in np.eye(u.size)])
        assert np.abs(fd).max() > 1e-6  # the units move it
        assert np.abs(jac - fd).max() < 1e-4 * np.abs(fd).max(), plant.engine_name
        # the factorized path (feeder scale) gives the same row and product
        fl = plant.factorized_linearization(u)
        np.testing.assert_allclose(fl.rows([k])[0], jac, rtol=1e-9, atol=1e-12 * np.abs(jac).max())
        w = np.linspace(-1.0, 1.0, u.size)
        assert fl.matvec(w)[k] == pytest.approx(jac @ w, rel=1e-9)
        e_k = np.zeros(fl.n_outputs)
        e_k[k] = 2.0
        np.testing.assert_allclose(fl.rmatvec(e_k), 2.0 * jac, rtol=1e-9,
                                   atol=1e-12 * np.abs(jac).max())


def test_trafo3w_limit_and_out_of_service_on_both_engines() -> None:
    net = _multivoltage()
    net.trafo3w["max_loading_percent"] = 80.0
    for engine in ("pandapower", "power-grid-model"):
        plant = _quiet_plant(net, engine)
        assert plant.transformer_max_loading[plant.transformer_labels.index("3w0")] == 0.8
    net.trafo3w["in_service"] = False  # its mv and lv sides (and trafo 1) are then fed by nothing
    a, b = _quiet_plant(net, "power-grid-model"), _quiet_plant(net, "pandapower")
    assert a.transformer_labels == b.transformer_labels == ["0"]
    assert a.bus_labels == b.bus_labels and "36" not in b.bus_labels
    # the ten sgens behind it are left out on both engines, and said so
    assert a.n_units == b.n_units == 1
    for plant, t3 in ((a, "1 three-winding transformers out of service"), (b, "1 trafo3ws out")):
        assert sum("not controlled" in n for n in plant.description.notes) == 10
        assert any(n.startswith(t3) and n.endswith(": 3w0" if plant is a else ": 0")
                   for n in plant.description.notes)


def test_fused_buses_are_one_output_with_the_tighter_band_on_both_engines() -> None:
    """CIGRE LV: buses 1, 20, 23 hang on bus 0 by closed bus-bus switches."""
    import pandapower.networks as pn

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        net = pn.create_cigre_network_lv()
    for b in (5, 10, 15, 20 + 18, 30, 40):
        pp.create_sgen(net, b, p_mw=0.03, q_mvar=0.0, sn_mva=0.036)
    net.bus["max_vm_pu"] = 1.05
    net.bus.loc[20, "max_vm_pu"] = 1.03  # a fused-away bus with its own, tighter band
    net.bus.loc[23, "min_vm_pu"] = 0.97
    a, b = _quiet_plant(net, "power-grid-model"), _quiet_plant(net, "pandapower")
    assert a.bus_labels == b.bus_labels
    assert len(a.bus_labels) == len(net.bus) - 3
    assert not {"1", "20", "23"} & set(a.bus_labels)
    for plant in (a, b):
        assert any("3 buses fused" in n for n in plant.description.notes)
        k = plant.bus_labels.index("0")
        assert plant.v_max[k] == 1.03 and plant.v_min[k] == 0.97
    np.testing.assert_array_equal(a.v_max, b.v_max)
    np.testing.assert_array_equal(a.v_min, b.v_min)
    u = a.initial_input()
    ya, yb = a.apply(u), b.apply(u)
    assert np.abs(ya[a.voltage_slice] - yb[b.voltage_slice]).max() < 1e-6
    # the same sensitivity, row by row (power-grid-model's source is 1e12 VA, not ideal)
    ja, jb = a.output_jacobian(u), b.output_jacobian(u)
    vs = a.voltage_slice
    assert np.abs(ja[vs] - jb[vs]).max() < 1e-5 * np.abs(jb[vs]).max()
    # an out-of-service bus behind a closed bus-bus switch is not fused: it is isolated
    # (with the feeder behind it), on both engines
    net.bus.loc[20, "in_service"] = False
    a, b = _quiet_plant(net, "power-grid-model"), _quiet_plant(net, "pandapower")
    assert a.bus_labels == b.bus_labels and not {"20", "21", "22"} & set(a.bus_labels)
    for plant, isolated in ((a, "3 buses not connected"), (b, "3 buses isolated")):
        notes = plant.description.notes
        assert any(isolated in n for n in notes) and any("2 buses fused" in n for n in notes)
