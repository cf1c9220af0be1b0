"""The closed loop on the IEEE European LV feeder with single-phase PV: band, VUF, OPF."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("power_grid_model")
pp = pytest.importorskip("pandapower")

import feedbackopt as fo  # noqa: E402
from feedbackopt.errors import InvalidArgumentError  # noqa: E402
from feedbackopt.grid.opf import compare_with_reference, reference_optimum  # noqa: E402
from feedbackopt.grid.three_phase import ThreePhaseGridPlant  # noqa: E402
from feedbackopt.grid.three_phase.cases import european_lv_with_pv  # noqa: E402
from feedbackopt.grid.three_phase.problems import three_phase_problem  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


@pytest.fixture(scope="module")
def case():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plant = ThreePhaseGridPlant(european_lv_with_pv(), tolerance=1e-10)
    problem = three_phase_problem(plant, v_min=0.95, v_max=1.05, vuf_max=0.02)
    u0 = plant.initial_input()
    y0 = plant.apply(u0)
    result = fo.simulate(plant, fo.ProjectedGradient(problem, 0.5), u0, 400, tol=1e-8)
    return plant, problem, u0, y0, result


def test_start_violates_band_and_vuf(case):
    plant, _, _, y0, _ = case
    assert y0[plant.voltage_slice].max() > 1.09
    assert y0[plant.vuf_slice].max() > 0.0205


def test_loop_converges_in_band_and_under_vuf(case):
    plant, problem, u0, _, res = case
    assert res.status == "converged"
    y = res.y[-1]
    vm = y[plant.voltage_slice]
    assert 0.95 - 1e-6 <= vm.min() and vm.max() <= 1.05 + 1e-6
    assert y[plant.vuf_slice].max() <= 0.02 + 1e-6
    assert problem.input_set.violation(res.u[-1]) <= 1e-9
    # both limits bind at the steady state: curtailment and reactive power were needed
    assert vm.max() > 1.05 - 1e-5 and y[plant.vuf_slice].max() > 0.02 - 1e-5
    m = plant.n_units
    assert (u0[:m] - res.u[-1][:m]).sum() > 1.0  # kW curtailed
    assert np.abs(res.u[-1][m:]).max() > 0.1  # kvar used


def test_steady_state_equals_the_three_phase_opf(case):
    """SLSQP over the same engine, from the same start: the cost agrees to 1e-6 relative."""
    plant, problem, u0, _, res = case
    ref = reference_optimum(plant, problem, u0)
    assert ref.success and ref.violation <= 1e-8
    cmp = compare_with_reference(res, ref)
    assert abs(cmp["relative_gap"]) <= 1e-6
    assert np.abs(res.u[-1] - ref.u).max() < 1e-2  # kW / kvar


@pytest.mark.slow
def test_runpp_3ph_confirms_the_final_setpoints(case):
    """An independent pandapower runpp_3ph at the final set-points: in band and under VUF 2 %."""
    plant, _, _, _, res = case
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check = ThreePhaseGridPlant(plant.network, engine="pandapower")
    y = check.apply(res.u[-1])
    vm = y[check.voltage_slice]
    assert vm.max() <= 1.05 + 1e-4 and vm.min() >= 0.95 - 1e-4
    assert y[check.vuf_slice].max() <= 0.02 + 1e-4
    assert np.abs(vm - res.y[-1][plant.voltage_slice]).max() < 1e-4


def test_problem_input_errors(case):
    plant = case[0]
    with pytest.raises(InvalidArgumentError, match="vuf_max must be > 0"):
        three_phase_problem(plant, vuf_max=-0.01)
    with pytest.raises(InvalidArgumentError, match=r"v_min must be .*\(907, 3\)"):
        three_phase_problem(plant, v_min=np.ones(5))
    with pytest.raises(InvalidArgumentError, match="v_min > v_max at bus"):
        three_phase_problem(plant, v_min=1.06, v_max=1.05)
    # per (bus, phase) bands are taken as given
    band = np.full((plant.n_buses, 3), 1.05)
    band[:, 2] = 1.04
    box = three_phase_problem(plant, v_max=band).output_set
    assert box.upper[2] == 1.04 and box.upper[0] == 1.05
