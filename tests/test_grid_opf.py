"""The controller's steady state against the AC OPF of the same problem, on two networks."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("power_grid_model")

import feedbackopt as fo
from feedbackopt import grid
from feedbackopt.grid.opf import compare_with_reference, reference_optimum


def _check(plant: grid.GridPlant, problem: fo.Problem, n_steps: int) -> dict[str, float]:
    u0 = plant.initial_input()
    res = fo.simulate(plant, fo.ProjectedGradient(problem, 0.5), u0, n_steps, tol=1e-6)
    assert res.status == "converged"
    ref = reference_optimum(plant, problem, u0)  # from the same start, not from the answer
    assert ref.success, ref.message
    cmp = compare_with_reference(res, ref)
    assert abs(cmp["relative_gap"]) < 1e-6, cmp
    assert cmp["violation"] < 1e-6 and cmp["reference_violation"] < 1e-6, cmp
    np.testing.assert_allclose(res.u_final, ref.u, atol=1e-2)  # kW, kvar
    return cmp


def test_opf_gap_on_the_peers_97_bus_network() -> None:
    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    problem = grid.grid_problem(plant, facets=16)
    _check(plant, problem, 400)
    # the binding constraint of both is the transformer
    assert plant.output_at(plant.initial_input())[plant.transformer_slice][0] > 1.6


def test_opf_gap_on_case33bw_with_pv_on_pandapower() -> None:
    pp = pytest.importorskip("pandapower")
    pn = pytest.importorskip("pandapower.networks")
    net = pn.case33bw()
    for b in (17, 21, 24, 32):
        pp.create_sgen(net, b, p_mw=1.5, q_mvar=0.0, sn_mva=1.7, max_p_mw=1.5, min_p_mw=0.0)
    net.load["scaling"] = 0.3  # a sunny noon at light load: overvoltage at the feeder ends
    plant = grid.GridPlant(net, engine="pandapower")
    assert plant.output_at(plant.initial_input())[plant.voltage_slice].max() > 1.09
    problem = grid.grid_problem(plant, v_min=0.95, v_max=1.05, facets=16)
    cmp = _check(plant, problem, 600)
    assert cmp["cost"] > 1.0  # the voltage limit costs curtailment or reactive power
