"""An outside reference: the closed loop's steady state against ``pandapower.runopp``.

On a SimBench MV net with PV x3 (limits binding), the steady state of
``ProjectedGradient(problem)`` with its defaults equals pandapower's own AC OPF (PYPOWER's
interior point) of the same problem: the same input box, voltage band and current limits at
both line ends, a linear curtailment cost, the ext_grid's power free and its voltage fixed
(see ``tests/opf_reference_case.py``). Checked at the loop's final set-points by an
independent ``pandapower.runpp``.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pandapower")
pytest.importorskip("simbench")

from opf_reference_case import active_rows, compare  # noqa: E402


@pytest.fixture(scope="module")
def case() -> dict:
    return compare()


@pytest.mark.slow
def test_closed_loop_equals_runopp(case: dict) -> None:
    res, opf, check = case["result"], case["opf"], case["check"]
    assert res.status == "converged", res.message
    # the objective runopp minimizes (-sum p, MW), within 1e-4 either way
    assert abs(case["objective_gap"]) < 1e-4, case["objective_gap"]
    # the curtailment (the same up to a constant, several times smaller: the stricter relative
    # figure): the loop curtails no more than runopp, to 1e-4 of it. The AC OPF is not convex;
    # the loop may end at a local optimum that curtails less (feasibility is checked below)
    assert case["curtailment_gap"] < 1e-4, case["curtailment_gap"]
    # the loop's own record of its cost is the independent power flow's
    assert float(res.cost[-1]) == pytest.approx(check.objective, rel=1e-9)
    assert opf.curtailment > 0.05 * (-opf.objective)  # limits cost real curtailment


@pytest.mark.slow
def test_limits_bind_in_both(case: dict) -> None:
    plant, problem = case["plant"], case["problem"]
    y0 = plant.output_at(plant.initial_input())
    assert problem.output_violation(y0) > 0.1  # without control the PV breaks the limits
    both = set(active_rows(case["opf"], 1e-5)) & set(active_rows(case["check"], 1e-5))
    assert any(r.startswith("vm") for r in both), both
    assert any(r.startswith("line") for r in both), both


@pytest.mark.slow
def test_final_setpoints_meet_the_limits_in_an_independent_power_flow(case: dict) -> None:
    net, check, res = case["net"], case["check"], case["result"]
    u = res.u_final
    m = len(net.sgen)
    p_avail = net.sgen["max_p_mw"].to_numpy(float) * 1e3
    q_max = net.sgen["max_q_mvar"].to_numpy(float) * 1e3
    assert np.all(u[:m] >= -1e-6) and np.all(u[:m] <= p_avail + 1e-6)
    assert np.all(np.abs(u[m:]) <= q_max + 1e-6)
    assert check.vm.max() <= 1.05 + 1e-6 and check.vm.min() >= 0.95 - 1e-6
    assert check.line_loading.max() <= 1.0 + 1e-6
    assert check.trafo_loading.max() <= 1.0 + 1e-6
    # the engine's outputs at the final set-points are runpp's (the plant fuses the buses that
    # closed bus-bus switches join, so compare the extremes)
    y = res.y_final
    plant = case["plant"]
    assert y[plant.voltage_slice].max() == pytest.approx(check.vm.max(), abs=1e-8)
    assert y[plant.voltage_slice].min() == pytest.approx(check.vm.min(), abs=1e-8)
    assert y[plant.line_slice].max() == pytest.approx(check.line_loading.max(), abs=1e-8)
