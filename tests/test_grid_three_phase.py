"""Three-phase plant: the model against power-grid-model and runpp_3ph, sensitivities, errors."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("power_grid_model")
pp = pytest.importorskip("pandapower")

from feedbackopt.errors import InvalidArgumentError  # noqa: E402
from feedbackopt.grid.plant import finite_difference_jacobian  # noqa: E402
from feedbackopt.grid.three_phase import (  # noqa: E402
    ThreePhaseGridPlant,
    pgm_three_phase_admittance,
    vuf,
)
from feedbackopt.grid.three_phase.cases import (  # noqa: E402
    european_lv_with_pv,
    small_unbalanced_feeder,
)

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def _plant(net, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ThreePhaseGridPlant(net, **kw)


@pytest.fixture(scope="module")
def european():
    """The IEEE European LV feeder with 24 single-phase PV, plus balanced and per-phase sgens."""
    net = european_lv_with_pv()
    pp.create_sgen(net, 47, p_mw=0.003, sn_mva=0.004)
    pp.create_sgen(net, 300, p_mw=0.0015, sn_mva=0.002)
    units = [("asymmetric_sgen", i) for i in net.asymmetric_sgen.index] + [
        ("sgen", 0), ("sgen", 1, "abc")]
    return _plant(net, units=units, tolerance=1e-10)


@pytest.fixture(scope="module")
def small():
    return _plant(small_unbalanced_feeder(), tolerance=1e-10)


@pytest.fixture(scope="module")
def small_pandapower():
    """runpp_3ph on the small feeder, once per module (its first call compiles for seconds)."""
    return _plant(small_unbalanced_feeder(), engine="pandapower", numba=False)


def _blocks(plant):
    return {"vm": plant.voltage_slice, "lines": plant.line_slice,
            "transformers": plant.transformer_slice, "vuf": plant.vuf_slice}


def test_model_satisfies_power_grid_models_solution(european):
    """At power-grid-model's unbalanced solution our phase-domain Y balances every phase node."""
    plant = european
    u = plant.initial_input()
    plant.apply(u)
    eng = plant.engine
    adm = pgm_three_phase_admittance(eng.spec.data)
    v = eng._v
    s = v * np.conj(adm.ybus @ v - adm.source_current)
    spec = np.zeros(v.size, complex)
    ct = eng._ct
    node_id = eng.spec.data[ct.node]["id"]
    pos = {int(i): k for k, i in enumerate(node_id)}
    for comp, sign in ((ct.asym_load, -1.0), (ct.asym_gen, 1.0)):
        for r in eng.spec.data[comp]:
            if r["status"]:
                b = pos[int(r["node"])]
                spec[3 * b:3 * b + 3] += sign * (r["p_specified"] + 1j * r["q_specified"]) / (1e6 / 3)
    gen = eng._update
    for k, gid in enumerate(gen["id"]):  # the set-points last written
        r = eng.spec.data[ct.asym_gen][eng.spec.data[ct.asym_gen]["id"] == gid][0]
        b = pos[int(r["node"])]
        spec[3 * b:3 * b + 3] += (gen["p_specified"][k] - r["p_specified"]
                                  + 1j * (gen["q_specified"][k] - r["q_specified"])) / (1e6 / 3)
    # at the source's nodes the balance subtracts two terms of size sk (an ideal ext_grid's
    # 1e15 VA, 1e9 per unit): their rounding, a few eps of each, is the floor there
    floor = 1e-8 + 16 * np.finfo(float).eps * np.abs(v * np.conj(adm.source_current))
    assert np.all(np.abs(s - spec) <= floor)
    assert np.abs(s - spec)[floor < 1e-7].max() < 1e-8  # the other nodes: 1e-8
    assert np.abs(spec).max() > 1e-3  # there is load to balance


def test_outputs_layout_and_values(european):
    plant = european
    y = plant.apply(plant.initial_input())
    assert plant.n_outputs == 4 * 907 + 3 * (905 + 1)
    names = plant.output_names()
    assert names[0] == "vm[0.a]" and names[-1] == "vuf[906]"
    assert len(names) == plant.n_outputs == y.size
    vm = plant.phase_voltages(y)
    res = plant.last_result
    v = vm * np.exp(1j * res.va_rad)
    np.testing.assert_allclose(y[plant.vuf_slice], vuf(v))
    # the PV on phase a raises it above 1.05, the others stay below
    assert vm[:, 0].max() > 1.09 and vm[:, 1:].max() < 1.01
    assert 0.02 < y[plant.vuf_slice].max() < 0.03
    assert "three-phase (unbalanced) model" in plant.describe()


def test_sensitivities_match_finite_differences_european(european):
    """Analytic dy/du against central differences through power-grid-model (relative 1e-4)."""
    plant = european
    u = plant.initial_input()
    u[plant.n_units:] = 0.3  # some reactive power on every channel
    jac = plant.output_jacobian(u)
    m = plant.n_units
    cols = [0, 5, m - 2, m - 1, m, m + 7, 2 * m - 2, 2 * m - 1]  # single-phase, balanced, per phase
    fd = np.empty((plant.n_outputs, len(cols)))
    for k, j in enumerate(cols):
        e = np.zeros_like(u)
        e[j] = 3e-3  # kW
        fd[:, k] = (plant.apply(u + e) - plant.apply(u - e)) / 6e-3
    for name, sl in _blocks(plant).items():
        scale = np.abs(fd[sl]).max()
        assert scale > 0, name
        assert np.abs(jac[sl][:, cols] - fd[sl]).max() <= 1e-4 * scale, name


def test_sensitivities_match_finite_differences_small(small):
    u = small.initial_input()
    jac = small.output_jacobian(u)
    fd = finite_difference_jacobian(small, u, step=1e-3)
    for name, sl in _blocks(small).items():
        assert np.abs(jac[sl] - fd[sl]).max() <= 1e-4 * np.abs(fd[sl]).max(), name


def test_operator_rows_and_products_match_the_matrix(european):
    lin = european.factorized_linearization(european.initial_input())
    rng = np.random.default_rng(0)
    idx = rng.integers(0, european.n_outputs, 200)
    w = rng.normal(size=european.n_inputs)
    v = rng.normal(size=european.n_outputs)
    rows, mv, rm = lin.rows(idx), lin.matvec(w), lin.rmatvec(v)
    dense = lin.dense()
    np.testing.assert_allclose(rows, dense[idx], rtol=0, atol=1e-13)
    np.testing.assert_allclose(mv, dense @ w, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rm, dense.T @ v, rtol=1e-12, atol=1e-12)


def test_parity_with_runpp_3ph(small, small_pandapower):
    """Phase voltages of power-grid-model and pandapower's runpp_3ph agree to 1e-4 pu."""
    rng = np.random.default_rng(3)
    for _ in range(2):
        u = small.initial_input() * rng.uniform(0.3, 1.0, small.n_inputs)
        u[small.n_units:] = rng.uniform(-2, 2, small.n_units)
        y, y_pp = small.apply(u), small_pandapower.apply(u)
        assert np.abs(y[small.voltage_slice] - y_pp[small.voltage_slice]).max() < 1e-4
        assert np.abs(y[small.vuf_slice] - y_pp[small.vuf_slice]).max() < 1e-4
        assert np.abs(y[small.line_slice] - y_pp[small.line_slice]).max() < 1e-4
        # and the set-points move the voltages by far more than that
        assert np.ptp(y[small.voltage_slice]) > 1e-2
    # its sensitivities (of the same model at pandapower's solution) agree too
    j, j_pp = small.output_jacobian(u), small_pandapower.output_jacobian(u)
    assert np.abs(j - j_pp).max() < 1e-3 * np.abs(j).max()
    assert "pandapower engine" in small_pandapower.describe()


def test_single_phase_unit_moves_its_phase(small):
    u = small.initial_input()
    jac = small.output_jacobian(u)
    vm = jac[small.voltage_slice, 0].reshape(-1, 3)  # P of the phase-a inverter at LV4
    bus = small.bus_labels.index("5")
    assert vm[bus, 0] > 2 * abs(vm[bus, 1]) and vm[bus, 0] > 2 * abs(vm[bus, 2]) > 0


# -- errors -------------------------------------------------------------------------------
def test_missing_zero_sequence_names_element_and_field():
    net = small_unbalanced_feeder()
    net.line.loc[3, "r0_ohm_per_km"] = np.nan
    with pytest.raises(InvalidArgumentError, match=r"net\.line\[3\]\.r0_ohm_per_km is missing"):
        _plant(net)
    net = small_unbalanced_feeder()
    net.trafo = net.trafo.drop(columns=["vk0_percent"])
    with pytest.raises(InvalidArgumentError, match=r"net\.trafo\[0\]\.vk0_percent"):
        _plant(net)
    net = small_unbalanced_feeder()
    net.ext_grid.loc[0, "x0x_max"] = np.nan
    with pytest.raises(InvalidArgumentError, match=r"net\.ext_grid\[0\]\.x0x_max.*pandapower"):
        _plant(net, engine="pandapower")


def test_phase_that_does_not_exist():
    net = small_unbalanced_feeder()
    with pytest.raises(InvalidArgumentError, match=r"units\[0\].*phase 'd' does not exist"):
        _plant(net, units=[("sgen", 0, "ad")])


def test_unit_on_a_bus_without_that_phase():
    net = small_unbalanced_feeder()
    net.bus["phases"] = "abc"
    net.bus.loc[net.asymmetric_sgen.at[1, "bus"], "phases"] = "ab"
    with pytest.raises(InvalidArgumentError,
                       match=r"net\.asymmetric_sgen\[1\] is on phase c of bus 7.*'ab'"):
        _plant(net)
    net.bus["phases"] = "abc"
    net.bus.loc[net.asymmetric_load.at[0, "bus"], "phases"] = "bc"
    with pytest.raises(InvalidArgumentError, match=r"net\.asymmetric_load\[0\]\.p_a_mw"):
        _plant(net)


def test_engine_that_can_solve_it_is_named():
    net = small_unbalanced_feeder()
    net.asymmetric_load.loc[0, "type"] = "delta"
    with pytest.raises(InvalidArgumentError, match="engine='pandapower'"):
        _plant(net)
    net = small_unbalanced_feeder()
    net.trafo.loc[0, "vector_group"] = "YNd"
    with pytest.raises(InvalidArgumentError, match="engine='power-grid-model' solves"):
        _plant(net, engine="pandapower")


def test_peer_networks_stay_balanced():
    from feedbackopt.grid import example_network

    with pytest.raises(InvalidArgumentError, match="balanced"):
        _plant(example_network("simple_example"))


def test_grid_plant_picks_the_model():
    from feedbackopt import grid

    net = small_unbalanced_feeder()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        auto = grid.GridPlant(net)
        balanced = grid.GridPlant(net, phases=1, units=[("sgen", 0)])
    assert isinstance(auto, ThreePhaseGridPlant) and auto.n_outputs == 4 * 8 + 3 * (6 + 1)
    assert not isinstance(balanced, ThreePhaseGridPlant) and balanced.n_outputs == 8 + 6 + 1 + 2 * 6
    assert auto.describe().startswith("three-phase (unbalanced) model")
    assert "- model: balanced" in balanced.describe()
    problem = grid.grid_problem(auto, v_max=1.05)
    assert problem.output_set.upper[auto.vuf_slice].max() == 0.02
    with pytest.raises(InvalidArgumentError, match="phases must be 1"):
        grid.GridPlant(net, phases=2)


def test_phases_3_on_a_net_without_asymmetric_elements():
    from feedbackopt import grid

    net = small_unbalanced_feeder()
    net.asymmetric_load["in_service"] = False
    net.asymmetric_sgen["in_service"] = False
    pp.create_load(net, 3, p_mw=0.012)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert not isinstance(grid.GridPlant(net), ThreePhaseGridPlant)
        plant = grid.GridPlant(net, phases=3)
    assert isinstance(plant, ThreePhaseGridPlant)
    vm = plant.phase_voltages(plant.apply(plant.initial_input()))
    np.testing.assert_allclose(vm[:, 0], vm[:, 1], atol=1e-9)  # balanced net, balanced answer
    assert plant.apply(plant.initial_input())[plant.vuf_slice].max() < 1e-9


def test_refactorization_agrees_with_superlu(european):
    """The compiled LU on the kept pattern gives SuperLU's (pivoted) dV/du."""
    from feedbackopt import _kernels

    u = european.initial_input()
    european.apply(u)
    fast = european.engine.linearization(input_scale=european.unit_scale)
    st = fast.structure
    kept, st.factor_pattern = st.factor_pattern, False
    try:
        ref = european.engine.linearization(input_scale=european.unit_scale)
    finally:
        st.factor_pattern = kept
    if _kernels.available():
        assert type(fast._lu).__name__ == "_Factors"
    assert type(ref._lu).__name__ == "SuperLU"
    a, b = fast.voltage_derivative(), ref.voltage_derivative()
    assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max()
    idx = np.arange(0, european.n_outputs, 97)
    np.testing.assert_allclose(fast.rows(idx), ref.rows(idx), rtol=0,
                               atol=1e-9 * np.abs(ref.rows(idx)).max())


def test_three_phase_engine_and_unit_errors():
    net = small_unbalanced_feeder()
    with pytest.raises(InvalidArgumentError, match="engine must be one of"):
        _plant(net, engine="opendss")
    with pytest.raises(InvalidArgumentError, match="per-phase control of a balanced sgen"):
        _plant(net, engine="pandapower", units=[("sgen", 0, "abc")])
    with pytest.raises(InvalidArgumentError, match=r"units\[1\].*listed twice"):
        _plant(net, units=[("sgen", 0), ("sgen", 0)])
    with pytest.raises(InvalidArgumentError, match=r"units\[0\].*has power on phase\(s\) a"):
        _plant(net, units=[("asymmetric_sgen", 0, "b")])
    with pytest.raises(InvalidArgumentError, match="balanced plant only"):
        _plant(net, losses=True)
