"""Messages name buses and branches, and a band on the slack bus is said (issue 21 item 6)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("power_grid_model")

import feedbackopt as fo  # noqa: E402
from feedbackopt import grid  # noqa: E402
from feedbackopt.grid.labels import output_labels, slack_buses  # noqa: E402


def test_an_infeasible_step_names_the_buses_and_the_slack_band_is_said():
    plant = grid.GridPlant(grid.example_network("simple_example"))
    with pytest.warns(UserWarning, match=r"v\[bus 0\] is the slack: the upstream grid holds it "
                                         r"at 1 pu, outside its band \[0.8, 0.9\]"):
        problem = grid.grid_problem(plant, v_min=0.8, v_max=0.9, facets=16)
    assert problem.output_names == output_labels(plant)
    res = fo.simulate(plant, fo.ProjectedGradient(problem, step_size=0.5), plant.initial_input(), 5)
    assert res.status == "infeasible"
    assert "row 0 v[bus 0] (1*y[0] <= 0.9; needs relaxing by 0.1)" in res.message
    assert "row 1 v[bus 1] (1*y[1] <= 0.9;" in res.message


def test_no_warning_when_the_slack_is_inside_its_band():
    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        problem = grid.grid_problem(plant, v_max=1.05, facets=16)
    (slack,) = slack_buses(plant)
    assert 0.95 <= slack[1] <= 1.05 and problem.output_names[slack[0]].startswith("v[bus ")


def test_labels_of_a_pandapower_net_give_position_index_and_name():
    pn = pytest.importorskip("pandapower.networks")
    net = pn.mv_oberrhein()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plant = grid.GridPlant(net)
    labels = output_labels(plant)
    assert len(labels) == plant.n_outputs
    # the slack buses are the in-service ext_grids' buses, at their positions among the outputs
    slack = slack_buses(plant)
    assert sorted(plant.bus_labels[i] for i, _ in slack) == sorted(str(b) for b in net.ext_grid.bus)
    for pos, vm in slack:
        bus = int(plant.bus_labels[pos])
        assert labels[pos] == f"v[bus {pos} ({bus}) {net.bus.at[bus, 'name']!r}]"
        assert vm == pytest.approx(float(net.ext_grid.loc[net.ext_grid.bus == bus, "vm_pu"].iloc[0]))
    first_line = labels[plant.n_buses]
    assert first_line == f"loading[line 0 {net.line.name.iloc[0]!r}]"
    assert np.all([lab.startswith("loading[transformer") for lab in
                   labels[plant.n_buses + plant.n_lines:plant.n_buses + plant.n_lines
                          + plant.n_transformers]])


def test_a_simbench_net_keeps_its_element_names_through_the_conversion():
    pytest.importorskip("simbench")
    from feedbackopt.grid import day

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        net = day.load_simbench("1-MV-rural--2-sw")
        plant = day.simbench_plant(net)
        problem = grid.grid_problem(plant, facets=8)
    labels = problem.output_names
    named = [lab for lab in labels[:plant.n_buses] if "'" in lab]
    assert len(named) == plant.n_buses  # every bus of the GridNetwork has its SimBench name
    assert all(lab.split("'")[1] in set(net.bus["name"]) for lab in named)
    # and its lines and transformers theirs
    assert plant.n_lines > 50 and plant.n_transformers >= 1
    _check_branch_names(net, plant.network, labels, plant.n_buses)


def _check_branch_names(net, network, labels, n_buses: int) -> None:
    """Every converted line and transformer carries the name of the pandapower row it came from
    (checked by its impedance and rating: a bus-bus switch fused away renumbers the buses)."""
    lines, trafos = net.line.set_index("name"), net.trafo.set_index("name")
    for k, name in enumerate(network.lines["name"]):
        row = lines.loc[name]
        assert network.lines["r1"].iloc[k] == pytest.approx(
            row.r_ohm_per_km * row.length_km / row.parallel, rel=1e-12)
        assert network.lines["i_n"].iloc[k] == pytest.approx(
            row.max_i_ka * 1e3 * row.df * row.parallel, rel=1e-12)
    for k, name in enumerate(network.transformers["name"]):
        row = trafos.loc[name]
        assert (network.transformers["sn"].iloc[k], network.transformers["u2"].iloc[k]) == (
            pytest.approx(row.sn_mva * 1e6), pytest.approx(row.vn_lv_kv * 1e3))
    for kind, ours, offset in (("line", network.lines, n_buses),
                               ("transformer", network.transformers,
                                n_buses + len(network.lines))):
        assert len(ours) and ours["name"].notna().all()
        assert labels[offset:offset + len(ours)] == [
            f"loading[{kind} {k} {name!r}]" for k, name in enumerate(ours["name"])]


def test_a_pandapower_networks_net_keeps_its_branch_names_past_its_open_lines():
    pn = pytest.importorskip("pandapower.networks")
    from feedbackopt.grid.peer import as_grid_network

    net = pn.mv_oberrhein()  # six lines open by a switch: the conversion leaves them out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        network = as_grid_network(net)
        plant = grid.GridPlant(network)
    dropped = [i for i, name in enumerate(net.line.name) if name not in set(network.lines.name)]
    assert dropped[0] == 8 and len(dropped) == len(net.line) - len(network.lines) == 6
    labels = output_labels(plant)
    assert labels[plant.n_buses + 8] == f"loading[line 8 {net.line.name.iloc[9]!r}]"
    _check_branch_names(net, network, labels, plant.n_buses)


def test_the_grid_s_own_sensitivity_gets_no_hint_to_check_it_a_user_callable_does():
    plant = grid.GridPlant(grid.example_network("simple_example"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = grid.grid_problem(plant, v_max=0.99, facets=16)
    ours = fo.ProjectedGradient(problem, step_size=0.5, sensitivity=grid.PowerFlowSensitivity(plant))
    res = fo.simulate(plant, ours, plant.initial_input(), 3)
    assert res.status == "infeasible" and "row 0 v[bus 0]" in res.message
    assert "check_sensitivity" not in res.message  # the library's own power-flow model
    model = grid.PowerFlowSensitivity(plant)
    mine = fo.ProjectedGradient(problem, step_size=0.5, sensitivity=lambda u: model(u))
    res = fo.simulate(plant, mine, plant.initial_input(), 3)
    assert res.status == "infeasible" and "check_sensitivity(plant, sensitivity, u)" in res.message


def test_a_stalled_run_names_its_rows_by_the_problem_s_labels():
    pytest.importorskip("pandapower")
    import grid_nets

    plant = grid.GridPlant(grid_nets.build_net("cigre_lv+pv"))
    with pytest.warns(UserWarning, match=r"v\[bus 0 'Bus 0'\] is the slack"):
        problem = grid.grid_problem(plant, v_max=0.98, facets=16)
    res = fo.simulate(plant, fo.ProjectedGradient(problem, on_infeasible="relax"),
                      plant.initial_input(), 200)
    assert res.status == "stalled" and res.n_steps < 200
    assert "rows: v[bus 0 'Bus 0'] <= 0.98 at +0.02" in res.message  # not the plant's vm[0]


def test_three_phase_messages_name_bus_branch_and_phase():
    pytest.importorskip("pandapower")
    from feedbackopt.grid.labels import three_phase_output_labels
    from feedbackopt.grid.three_phase.cases import small_unbalanced_feeder

    plant = grid.GridPlant(small_unbalanced_feeder())
    assert plant.phases == 3
    labels = three_phase_output_labels(plant)
    assert len(labels) == plant.n_outputs
    assert labels[:4] == ["v[bus 0 'HV' a]", "v[bus 0 'HV' b]", "v[bus 0 'HV' c]",
                          "v[bus 1 'LV0' a]"]
    assert labels[plant.line_slice][3:6] == ["loading[line 1 a]", "loading[line 1 b]",
                                             "loading[line 1 c]"]
    assert labels[plant.vuf_slice][1] == "vuf[bus 1 'LV0']"
    problem = grid.grid_problem(plant, v_max=1.0)  # the HV bus is held at 1.02 pu
    assert problem.output_names == labels
    res = fo.simulate(plant, fo.ProjectedGradient(problem), plant.initial_input(), 5)
    assert res.status == "infeasible"
    assert "row 0 v[bus 0 'HV' a] (1*y[0] <= 1; needs relaxing by 0.02" in res.message
