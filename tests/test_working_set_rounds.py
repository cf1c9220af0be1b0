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


@pytest.mark.parametrize(("structured", "ldp", "dual"),
                         [(False, False, False), (True, False, False), (False, True, False),
                          (False, False, True)])
def test_grid_rounds_one_row_at_a_time_give_the_full_qp_step(structured: bool, ldp: bool,
                                                            dual: bool) -> None:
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
    ldp_answers: list[bool] = []
    dual_answers: list[bool] = []
    solve = working_set.WorkingSetQP.solve
    ldp_qp = working_set.WorkingSetQP._ldp_qp
    dual_qp = working_set.WorkingSetQP._dual_qp

    def counting(self, *args, **kwargs):  # noqa: ANN001, ANN202
        out = solve(self, *args, **kwargs)
        rounds.append(out["rounds"])
        return out

    def counting_ldp(self, *args, **kwargs):  # noqa: ANN001, ANN202
        self._ldp_next = 0  # no back-off: every QP tried by the LDP first
        out = ldp_qp(self, *args, **kwargs)
        ldp_answers.append(out is not None)
        return out

    def counting_dual(self, *args, **kwargs):  # noqa: ANN001, ANN202
        out = dual_qp(self, *args, **kwargs)
        dual_answers.append(isinstance(out, dict))
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(working_set, "ADD_MIN", 1)
        mp.setattr(working_set, "NEAR_EXTRA", 0)
        mp.setattr(working_set, "STRUCTURED", structured)
        mp.setattr(working_set, "STRUCTURED_MIN_INPUTS", 0)  # (108 inputs here)
        mp.setattr(working_set.WorkingSetQP, "solve", counting)
        mp.setattr(working_set, "LDP", ldp)
        mp.setattr(working_set, "LDP_MIN_INPUTS", 0)
        mp.setattr(working_set.WorkingSetQP, "_ldp_qp", counting_ldp)
        mp.setattr(working_set, "POLYGON_DUAL", dual)
        mp.setattr(working_set, "POLYGON_DUAL_MIN_INPUTS", 0)
        mp.setattr(working_set.WorkingSetQP, "_dual_qp", counting_dual)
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
    if ldp:  # the LDP answered QPs (the others went to DAQP)
        assert sum(ldp_answers) >= 3
    if dual:  # the dual answered QPs: every input row held, the facets never generated
        assert sum(dual_answers) >= 3


def test_structured_qp_waits_for_a_settled_working_set_and_backs_off() -> None:
    """The gate of the structured QP: not on a step after one of more than
    STRUCTURED_MAX_ROUNDS rounds; after an attempt with no answer, 1, 2, 4, ... steps off."""
    import feedbackopt as fo
    from feedbackopt.controllers.steps import working_set

    p = 4
    cost = fo.Cost(lambda u, y: 0.5 * float(u @ u), lambda u, y: u, lambda u, y: np.zeros(p))
    problem = fo.Problem(cost, fo.Box(-np.ones(p), np.ones(p)), fo.Box(-np.ones(1), np.ones(1)))
    qp = working_set.WorkingSetQP(problem, relaxation_weight=1e6)

    class Refusing:  # a structured solver that never answers
        last_stats = {"ldp": 0, "daqp": 0}
        calls = 0

        def solve(self, *args, **kwargs):  # noqa: ANN002, ANN003, ANN202
            Refusing.calls += 1
            return None

    qp._structured = Refusing()
    qp._gen_index = np.array([0])  # (pretend U has general rows)
    qp._gen_scale = np.ones(1)
    qp._gen_lo, qp._gen_hi = np.zeros(1), np.ones(1)
    eye = np.eye(p)
    z = np.zeros(p)
    tried = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(working_set, "STRUCTURED_MIN_INPUTS", 0)
        for step in range(2, 20):
            qp._step = step
            qp.last_rounds = 5 if step == 2 else 1  # step 2 follows an unsettled step
            before = Refusing.calls
            qp._structured_qp(z, np.zeros(1), z, eye, np.zeros((0, p)), np.zeros(0),
                              np.zeros(0), np.zeros(0, np.intp), np.zeros(0, np.intp), 1.0,
                              -np.ones(p), np.ones(p), {})
            if Refusing.calls > before:
                tried.append(step)
    assert tried == [3, 4, 6, 10, 18]  # after each refusal: 1, 2, 4, 8 steps off
