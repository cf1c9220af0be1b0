"""A day of operation on the peer's 97-bus network: four strategies, their metrics."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("power_grid_model")

from feedbackopt import grid
from feedbackopt.errors import InvalidArgumentError
from feedbackopt.grid.day import (
    STRATEGIES,
    plot_day,
    simulate_day,
    synthetic_day,
    volt_var_curve,
)


def test_synthetic_profile_shape() -> None:
    prof = synthetic_day(96)
    assert len(prof) == 96 and prof["hour"].iloc[1] == 0.25
    night = prof[(prof["hour"] < 5) | (prof["hour"] > 21)]
    assert (night["pv"] == 0).all()
    noon = prof.loc[(prof["hour"] - 12.5).abs().idxmin()]
    assert noon["pv"] > 0.9
    cloud = prof.loc[(prof["hour"] - 13.5).abs().idxmin()]
    assert cloud["pv"] < 0.6 * noon["pv"]
    assert prof["load"].idxmax() == prof.index[(prof["hour"] - 18.875).abs().argmin()]
    with pytest.raises(ValueError, match="n_intervals"):
        synthetic_day(0)


def test_ieee1547_default_curve() -> None:
    v = np.array([0.90, 0.92, 0.95, 1.0, 1.05, 1.08, 1.10])
    np.testing.assert_allclose(volt_var_curve(v), [0.44, 0.44, 0.22, 0.0, -0.22, -0.44, -0.44])


@pytest.fixture(scope="module")
def day() -> dict:
    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    prof = synthetic_day(48)  # 30-minute intervals keep the test short
    return {s: simulate_day(plant, s, profile=prof, steps_per_interval=4) for s in STRATEGIES}


def test_day_metrics(day: dict) -> None:
    m = {s: r.metrics() for s, r in day.items()}
    none, droop, pd_, pg = (m[s] for s in STRATEGIES)
    # without control the noon PV overloads the transformer and raises voltages above 1.05
    assert none["voltage_violation_h"] >= 4.0 and none["loading_violation_h"] >= 5.0
    assert none["curtailed_kwh"] == 0.0 and none["reactive_kvarh"] == 0.0
    # Volt/VAr droop absorbs reactive power: fewer voltage violations, the overload stays
    assert droop["voltage_violation_h"] < none["voltage_violation_h"]
    assert droop["loading_violation_h"] >= none["loading_violation_h"] - 0.5
    assert droop["reactive_kvarh"] > 3 * pg["reactive_kvarh"]
    # the new scheme keeps every limit at the end of every interval
    assert pg["voltage_violation_h"] == 0.0 and pg["loading_violation_h"] == 0.0
    assert pg["max_violation"] < 1e-3
    # the saddle-point scheme curtails as much but lets the overload through while its
    # multiplier builds up
    assert pd_["loading_violation_h"] > 0.0
    assert pd_["curtailed_kwh"] == pytest.approx(pg["curtailed_kwh"], rel=0.05)
    # about a quarter of the PV energy has to go (400 kVA transformer, 900 kW of PV)
    assert 0.15 < pg["curtailed_kwh"] / pg["pv_kwh"] < 0.35


def test_day_figure(day: dict) -> None:
    fig = plot_day(list(day.values()), v_max=1.05)
    assert len(fig.axes) == 4
    assert len(fig.axes[0].lines) == 5  # four strategies and the limit


# -- a day on SimBench's MV grid with its own element profiles ---------------------------------

MV_CODE = "1-MV-rural--2-sw"  # scenario 2: more PV than today's grid, the voltage band binds


@pytest.fixture(scope="module")
def mv_day():  # type: ignore[no-untyped-def]
    """The net (about 15 s to load), its plant and the noon hour of day 172."""
    pytest.importorskip("simbench")
    from feedbackopt.grid.day import load_simbench, simbench_plant, simbench_profiles

    net = load_simbench(MV_CODE)
    plant = simbench_plant(net)
    return net, plant, simbench_profiles(net, 172)


@pytest.mark.slow
def test_simbench_profiles_are_the_nets_own(mv_day) -> None:  # type: ignore[no-untyped-def]
    import copy

    import pandapower as pp
    import simbench as sb

    net, plant, prof = mv_day
    assert len(prof) == 96 and prof.p_available.shape == (96, plant.n_units)
    assert prof.load_p.shape == (96, len(plant.network.loads))  # 96 loads + 90 storage units
    abs_ = sb.get_absolute_values(net, profiles_instead_of_study_cases=True)
    t = 50  # 12:30
    row = 96 * 172 + t
    np.testing.assert_allclose(prof.p_available[t].sum(), 1e6 * abs_[("sgen", "p_mw")].iloc[row].sum())
    # an independent power flow: pandapower on the original net (switches and all) with the
    # profiles written straight from simbench's tables agrees with our plant at that interval
    ref = copy.deepcopy(net)
    ref.sgen["p_mw"] = abs_[("sgen", "p_mw")].iloc[row].to_numpy()
    ref.sgen["q_mvar"] = 0.0
    ref.load["p_mw"] = abs_[("load", "p_mw")].iloc[row].to_numpy()
    ref.load["q_mvar"] = abs_[("load", "q_mvar")].iloc[row].to_numpy()
    ref.storage["p_mw"] = abs_[("storage", "p_mw")].iloc[row].to_numpy()
    pp.runpp(ref, trafo_model="pi", numba=False)
    one = simulate_day(plant, "no-control", profile=prof.window(t, t + 1))
    assert abs(one.v_max[0] - ref.res_bus["vm_pu"].max()) < 2e-3
    assert abs(one.v_min[0] - ref.res_bus["vm_pu"].min()) < 2e-3
    with pytest.raises(ValueError, match="profile has 102 units and 186 loads; the plant has"):
        simulate_day(grid.GridPlant(grid.example_network("lv_97bus")), "no-control",
                     profile=prof)


@pytest.mark.slow
def test_mv_day_new_scheme_keeps_the_band_where_no_control_violates_it(mv_day) -> None:  # type: ignore[no-untyped-def]
    _, plant, prof = mv_day
    noon = prof.window(48, 52)  # 12:00 - 13:00
    v_max = float(plant.v_max.max())  # SimBench's MV band ends at 1.055 pu ...
    assert v_max == pytest.approx(1.1) and np.unique(plant.v_max).tolist() == [1.055, 1.1]
    band = plant.v_max
    none = simulate_day(plant, "no-control", profile=noon)
    ours = simulate_day(plant, "projected-gradient", profile=noon, steps_per_interval=5)
    vv = simulate_day(plant, "volt-var", profile=noon)
    assert none.v_max.min() > 1.055 + 3e-3  # every interval overvolts the MV feeder
    assert none.voltage_violation.min() > 3e-3
    assert ours.v_max.max() <= 1.055 + 1e-4  # ours holds the band within 1e-4 pu ...
    assert ours.voltage_violation.max() <= 1e-4 and set(ours.statuses) <= {"converged", "max_steps"}
    m_ours, m_vv = ours.metrics(), vv.metrics()
    assert 0.0 < m_ours["curtailed_kwh"] < 0.01 * m_ours["pv_kwh"]  # ... curtailing < 1 %
    assert m_vv["curtailed_kwh"] == 0.0 and m_vv["reactive_kvarh"] > m_ours["reactive_kvarh"]
    assert band.size == plant.n_buses


def test_simbench_codes_are_told_apart_from_other_networks() -> None:
    from feedbackopt.grid.day import is_simbench_code

    for code in ("1-MV-rural--2-sw", "1-MVLV-rural-all-0-sw", "1-LV-semiurb4--1-no_sw"):
        assert is_simbench_code(code), code
    for other in ("lv_97bus", "case33bw", "1-MV-rural--3-sw", "net.json", 3):
        assert not is_simbench_code(other), other


@pytest.mark.slow
def test_cli_day_on_an_unknown_simbench_code_is_one_error_line(
        capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("simbench")
    from feedbackopt.cli import main

    assert main(["grid", "1-MV-nowhere--0-sw", "--day", "--profile", "simbench"]) == 2
    err = capsys.readouterr().err
    assert "'1-MV-nowhere--0-sw' is not a SimBench grid code" in err and err.count("\n") == 1


# -- failures show, any network (issue 21 items 4 and 5) ------------------------------------


def test_projection_failure_names_the_solver_the_set_and_why(monkeypatch):
    """A failed projection onto a flat U says which solver, which set and that U is flat."""
    import feedbackopt as fo
    from feedbackopt.controllers import primal_dual
    from feedbackopt.errors import SolverError

    plant = grid.GridPlant(grid.example_network("simple_example"))
    units = plant.units.copy()
    plant.units["p_max"] = 0.0   # rated at 0: P fixed, the capability polygon flat
    plant.units["p_norm"] = 0.0
    problem = grid.grid_problem(plant, facets=8)
    plant.units = units

    def fail(*args, **kwargs):  # noqa: ANN002, ANN003
        raise SolverError("projection onto the set failed (failed)")

    monkeypatch.setattr(primal_dual, "project_onto", fail)
    ctrl = fo.PrimalDual(problem, 0.5, dual_step_size=2000.0)
    res = fo.simulate(plant, ctrl, problem.input_set.project(plant.initial_input()), 3)
    assert res.status == "solver_error"
    msg = res.message
    assert "projection of the primal step onto U failed" in msg
    assert "solver 'daqp' (solver='auto')" in msg
    assert f"CapabilitySet of {problem.input_set.lower_rows.size} rows in {plant.n_inputs}" in msg
    assert f"U is flat: {plant.n_units} of {plant.n_inputs} inputs can take one value" in msg


def test_a_day_keeps_the_failures_and_the_cli_counts_them(monkeypatch, capsys):
    import dataclasses

    import feedbackopt as fo
    from feedbackopt import cli
    from feedbackopt.grid import day

    calls = {"n": 0}

    original = fo.simulate

    def flaky(plant, ctrl, u0, n_steps, **kw):  # noqa: ANN001, ANN003
        calls["n"] += 1
        if type(ctrl).__name__ == "PrimalDual" and calls["n"] % 2:
            res = original(plant, ctrl, u0, n_steps, **kw)
            return dataclasses.replace(res, status="solver_error", message="the QP said no")
        return original(plant, ctrl, u0, n_steps, **kw)

    monkeypatch.setattr(fo, "simulate", flaky)
    plant = grid.GridPlant(grid.example_network("simple_example"))
    r = day.simulate_day(plant, "primal-dual", profile=day.synthetic_day(6), steps_per_interval=2)
    assert r.statuses.count("solver_error") == 3 and len(r.messages) == 6
    assert r.failures() == {"solver_error: the QP said no": 3}
    assert r.metrics()["failed_intervals"] == 3
    calls["n"] = 0
    code = cli.main(["grid", "simple_example", "--day", "--intervals", "6",
                     "--steps-per-interval", "2"])
    out = capsys.readouterr().out
    assert code == 0
    (row,) = [ln for ln in out.splitlines() if ln.startswith("| primal-dual |")]
    assert row.rstrip().endswith("| 3 |")
    assert "primal-dual: 3 intervals ended solver_error: the QP said no" in out


def test_a_day_on_a_pandapower_net_of_rated_but_unscaled_units():
    """mv_oberrhein's load scenario: every sgen at scaling 0; the day scales their ratings."""
    pn = pytest.importorskip("pandapower.networks")
    from feedbackopt.grid import day

    net = pn.mv_oberrhein(scenario="load")
    assert (net.sgen["scaling"] == 0).all()
    with pytest.warns(UserWarning, match="every unit's active power is fixed at 0 .* scaling is 0"):
        plant = grid.GridPlant(net)
    rated = day.rated_power(plant)
    assert rated.sum() == pytest.approx(net.sgen["p_mw"].sum() * 1e6)
    for engine in ("power-grid-model", "pandapower"):
        with pytest.warns(UserWarning, match="fixed at 0"):
            p = grid.GridPlant(net, engine=engine)
        r = day.simulate_day(p, "projected-gradient", profile=day.synthetic_day(4),
                             steps_per_interval=2)
        noon = int(np.argmax(day.synthetic_day(4)["pv"].to_numpy()))
        expected = rated * day.synthetic_day(4)["pv"].iloc[noon] / p.unit_scale
        np.testing.assert_allclose(r.p_available[noon], expected)
        assert r.p_available[noon].sum() > 0 and not r.failures()
        # the plant is restored: its units' limits and its loads
        assert (p.units["p_max"] == 0).all()
    r = day.simulate_day(net, "no-control", profile=day.synthetic_day(2))  # a net itself
    assert r.v_max.shape == (2,)


def test_simulate_day_names_what_it_takes():
    from feedbackopt.grid import day

    with pytest.raises(InvalidArgumentError, match=r"GridPlant\(grid.load_network\('lv_97bus'\)\)"):
        day.simulate_day("lv_97bus", "no-control")


def test_cli_day_on_a_pandapower_networks_name(capsys):
    pytest.importorskip("pandapower.networks")
    from feedbackopt import cli

    code = cli.main(["grid", "mv_oberrhein", "--day", "--intervals", "4",
                     "--steps-per-interval", "1", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and set(out["strategies"]) == {"no-control", "volt-var", "primal-dual",
                                                    "projected-gradient"}
    assert out["strategies"]["no-control"]["pv_kwh"] > 0
