"""Constraint generation of the working-set step QP: bounded additions, warm rounds.

Each generation round of :class:`feedbackopt.controllers.steps.working_set.WorkingSetQP`
adds at most as many violated output rows as the last round held active (at least
``ADD_MIN``), at most ``ADD_FACETS_PER_UNIT`` violated facets per unit, and starts DAQP
from the last round's active set. None of that may change the step: on a grid closed loop
with the rules pushed to their extremes (one row per round), every direction must be the
one of the QP over all rows (the dense path, screening off), with the structured step QP
and without it.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest


@pytest.mark.parametrize("structured", [False, True])
def test_grid_rounds_one_row_at_a_time_give_the_full_qp_step(structured: bool) -> None:
    pytest.importorskip("power_grid_model")
    import feedbackopt as fo
    from feedbackopt import grid
    from feedbackopt.controllers.steps import working_set

    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = grid.grid_problem(plant, v_max=1.03, max_loading=0.5, facets=16,
                                    voltage_weight=10.0)
    u0 = problem.input_set.project(plant.initial_input())
    rounds: list[int] = []
    solve = working_set.WorkingSetQP.solve

    def counting(self, *args, **kwargs):  # noqa: ANN001, ANN202
        out = solve(self, *args, **kwargs)
        rounds.append(out["rounds"])
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(working_set, "ADD_MIN", 1)
        mp.setattr(working_set, "NEAR_EXTRA", 0)
        mp.setattr(working_set, "STRUCTURED", structured)
        mp.setattr(working_set, "STRUCTURED_MIN_INPUTS", 0)  # (108 inputs here)
        mp.setattr(working_set.WorkingSetQP, "solve", counting)
        fast = fo.ProjectedGradient(problem, 0.5,
                                    sensitivity=grid.PowerFlowSensitivity(plant, factorized=True),
                                    on_infeasible="relax")
        ref = fo.ProjectedGradient(problem, 0.5,
                                   sensitivity=grid.PowerFlowSensitivity(plant, factorized=False),
                                   screening=False, on_infeasible="relax")
        u = u0.copy()
        for _ in range(12):
            y = plant.apply(u)
            a, b = fast.step(u, y), ref.step(u, y)
            scale = max(float(np.abs(b.direction).max()), 1e-12)
            np.testing.assert_allclose(a.direction, b.direction, rtol=0, atol=1e-8 * scale)
            np.testing.assert_allclose(a.output_multipliers, b.output_multipliers,
                                       rtol=1e-6, atol=1e-6 * max(1.0, float(np.abs(
                                           b.output_multipliers).max())))
            u = b.u_next
    assert max(rounds) >= 3  # the one-row rounds were exercised
