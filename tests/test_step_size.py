"""The step-size safeguard (step_size="auto"), the new statuses and the relative stopping rule."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import errors
from feedbackopt.controllers.step_size import AdaptiveStepSize
from feedbackopt.examples import haberle2021

OPT_U = np.array([-0.5, 1.0])
OPT_COST = -1.625


def _quadratic(curvature: float) -> fo.Problem:
    """Phi = c/2 |u|^2 on [-1, 1]^2, y = u (no output constraints binding)."""
    cost = fo.Cost(fun=lambda u, y: 0.5 * curvature * float(u @ u),
                   grad_u=lambda u, y: curvature * u, grad_y=lambda u, y: np.zeros(2))
    return fo.Problem(cost, fo.Box([-1, -1], [1, 1]), fo.Box([-5, -5], [5, 5]))


def test_auto_is_the_default_and_reaches_the_papers_optimum() -> None:
    ex = haberle2021.make()
    ctrl = fo.ProjectedGradient(ex.problem, sensitivity=ex.sensitivity)
    assert isinstance(ctrl.safeguard, AdaptiveStepSize)
    res = fo.simulate(ex.plant, ctrl, [0.5, -0.5], 500)
    assert res.status == "converged"
    np.testing.assert_allclose(res.u_final, OPT_U, atol=1e-7)
    assert res.cost[-1] == pytest.approx(OPT_COST, abs=1e-9)
    kkt = fo.analysis.kkt_residual(ex.problem, res.u_final, res.y_final, ex.sensitivity)
    assert kkt.max < 1e-6
    # the first alpha is 1/L^ of the model's curvature along -grad (the output predicted
    # linearly): grad_uu Phi = [[3, 1], [1, 2 - 6 u2]] = [[3, 1], [1, 5]] at u0, so L^ lies
    # between its eigenvalues 4 -+ sqrt(2)
    assert 1 / (4 + 2 ** 0.5) - 1e-9 <= res.step_sizes[0] <= 1 / (4 - 2 ** 0.5) + 1e-9
    assert res.step_sizes.shape == (res.n_steps,)


def test_constant_alpha_above_alpha_star_is_named_oscillating_and_auto_converges() -> None:
    # c = 10, alpha = 0.3: u+ = u - 3u = -2u, clipped to the box: a period-2 cycle at the corners
    problem = _quadratic(10.0)
    plant = fo.StaticPlant(lambda u: u.copy(), n_inputs=2, jacobian=lambda u: np.eye(2))
    res = fo.simulate(plant, fo.ProjectedGradient(problem, 0.3), [0.5, -0.3], 1000)
    assert res.status == "oscillating"
    assert "repeats every 2 steps" in res.message and "step_size='auto'" in res.message
    assert res.n_steps < 40  # within a few dozen steps of the cycle starting
    res = fo.simulate(plant, fo.ProjectedGradient(problem), [0.5, -0.3], 1000)
    assert res.status == "converged"
    np.testing.assert_allclose(res.u_final, 0.0, atol=1e-7)
    # alpha_0 = 1 / L = 0.1 is exact here: one step to the optimum
    assert res.step_sizes[0] == pytest.approx(0.1, rel=1e-6)


def _saturating() -> tuple[fo.Problem, fo.StaticPlant]:
    """Maximize u under y = atan(3u) <= 0.2: a large step's linearization overshoots."""
    cost = fo.Cost(fun=lambda u, y: -float(u[0]), grad_u=lambda u, y: np.array([-1.0]),
                   grad_y=lambda u, y: np.zeros(1))
    problem = fo.Problem(cost, fo.Box([-3], [3]), fo.Box([-10], [0.2]))
    plant = fo.StaticPlant(lambda u: np.array([np.arctan(3 * u[0])]), n_inputs=1,
                           jacobian=lambda u: np.array([[3 / (1 + 9 * u[0] ** 2)]]))
    return problem, plant


def test_auto_shrinks_where_the_constant_alpha_fails() -> None:
    problem, plant = _saturating()
    u_star = np.tan(0.2) / 3
    # alpha = 3: the second step overshoots to u = 1.6, where no input in U meets the row
    res = fo.simulate(plant, fo.ProjectedGradient(problem, 3.0), [0.8], 2000)
    assert res.status == "infeasible"
    # the same alpha as the safeguard's start: it halves on the measured disagreement
    res = fo.simulate(plant, fo.ProjectedGradient(problem, AdaptiveStepSize(initial=3.0)), [0.8], 2000)
    assert res.status == "converged", res.message
    assert res.u_final[0] == pytest.approx(u_star, abs=1e-7)
    assert res.step_sizes[0] == 3.0 and res.step_sizes[2] == 1.5  # halved after the overshoot
    assert res.violation[-1] <= res.violation_tol
    # a linear cost: alpha_0 moves a tenth of U's diameter (6) along the gradient (norm 1)
    res = fo.simulate(plant, fo.ProjectedGradient(problem), [0.8], 2000)
    assert res.converged and res.step_sizes[0] == pytest.approx(0.6)


def test_a_wrong_sensitivity_ends_infeasible_and_points_at_it() -> None:
    # the model says y falls with u, the plant says it rises: the corrections run into U's edge
    cost = fo.Cost(fun=lambda u, y: -float(u[0]), grad_u=lambda u, y: np.array([-1.0]),
                   grad_y=lambda u, y: np.zeros(1))
    problem = fo.Problem(cost, fo.Box([-2], [2]), fo.Box([-10], [0.5]))
    plant = fo.StaticPlant(lambda u: np.array([u[0]]), n_inputs=1, jacobian=lambda u: np.eye(1))
    ctrl = fo.ProjectedGradient(problem, sensitivity=lambda u: np.array([[-1.0]]))
    res = fo.simulate(plant, ctrl, [1.0], 3000)
    assert res.status == "infeasible"
    assert "check_sensitivity" in res.message  # a user callable: the suggestion is made
    assert res.n_steps < 20


def test_relative_tol_and_units() -> None:
    ex = haberle2021.make()
    ctrl = fo.ProjectedGradient(ex.problem, 0.1, sensitivity=ex.sensitivity)
    res = fo.simulate(ex.plant, ctrl, [0.5, -0.5], 500, tol=1e-6)
    # the scale: the larger of the first step's residual and ||grad Phi~(u0)|| = ||(2, -4.5)||
    scale = max(res.residual[0], np.hypot(2.0, 4.5))
    assert scale > 4.9
    assert res.residual_tol == pytest.approx(1e-6 * scale, rel=1e-9)
    with pytest.raises(errors.InvalidArgumentError, match="tol = '1e-3 kW'.*declares no input unit"):
        fo.simulate(ex.plant, ctrl, [0.5, -0.5], 10, tol="1e-3 kW")
    with pytest.raises(errors.InvalidArgumentError, match="tol must start with a number"):
        fo.simulate(ex.plant, ctrl, [0.5, -0.5], 10, tol="x kW")
    res = fo.simulate(ex.plant, ctrl, [0.5, -0.5], 500, tol="1e-6 relative")
    assert res.converged


def test_tol_in_the_wrong_unit_is_named() -> None:
    class KWPlant(fo.StaticPlant):
        input_unit = "kW"

    ex = haberle2021.make()
    plant = KWPlant(ex.plant.h if hasattr(ex.plant, "h") else haberle2021.h, n_inputs=2,
                    jacobian=ex.sensitivity)
    ctrl = fo.ProjectedGradient(ex.problem, 0.1, sensitivity=ex.sensitivity)
    with pytest.raises(errors.InvalidArgumentError, match="is in MW, but the plant's inputs are in kW"):
        fo.simulate(plant, ctrl, [0.5, -0.5], 10, tol="1e-3 MW")
    res = fo.simulate(plant, ctrl, [0.5, -0.5], 500, tol="1e-9 kW")
    assert res.converged and "kW" in res.message


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"floor": -1.0}, r"step_size.floor must be in \(0, 1\]"),
    ({"floor": 2.0}, r"step_size.floor must be in \(0, 1\]"),
    ({"initial": 0.0}, r"step_size.initial must be in \(0, inf\)"),
    ({"shrink": 1.0}, r"step_size.shrink must be in \(0, 1\)"),
    ({"grow": 0.5}, r"step_size.grow must be in \(1, 100\]"),
    ({"patience": 0}, r"step_size.patience must be an integer >= 1"),
    ({"metric": "hessian"}, r"step_size.metric must be 'curvature' or 'identity'"),
])
def test_bad_safeguard_arguments_are_named(kwargs: dict, match: str) -> None:
    with pytest.raises(errors.InvalidArgumentError, match=match):
        AdaptiveStepSize(**kwargs)


def test_bad_step_size_strings_are_named() -> None:
    ex = haberle2021.make()
    with pytest.raises(errors.InvalidTypeError, match="step_size must be a real number or 'auto'.*"
                                                     "give the number itself"):
        fo.ProjectedGradient(ex.problem, "0.1")  # type: ignore[arg-type]
    with pytest.raises(errors.InvalidTypeError, match="got the string 'fast'"):
        fo.ProjectedGradient(ex.problem, "fast")  # type: ignore[arg-type]
    ctrl = fo.ProjectedGradient(ex.problem, AdaptiveStepSize(initial=0.05, floor=0.5),
                                sensitivity=ex.sensitivity)
    res = fo.simulate(ex.plant, ctrl, [0.5, -0.5], 500)
    assert res.converged and res.step_sizes[0] == pytest.approx(0.05)
    assert res.step_sizes.min() >= 0.05 * 0.5 - 1e-15  # never below its floor


def test_a_u_dependent_sensitivity_is_called_once_per_step_on_every_path() -> None:
    # the safeguard evaluates the sensitivity for its prediction; the compiled (hot and lean)
    # steps take that one instead of calling it again
    ex = haberle2021.make()
    calls = []

    def sens(u: np.ndarray) -> np.ndarray:
        calls.append(np.array(u, copy=True))
        return np.asarray(ex.sensitivity(u))

    ctrl = fo.ProjectedGradient(ex.problem, sensitivity=sens)
    res = fo.simulate(ex.plant, ctrl, [0.5, -0.5], 500)
    assert res.status == "converged"
    np.testing.assert_allclose(res.u_final, OPT_U, atol=1e-7)
    at = [tuple(c) for c in calls]
    # at most one call at the same u per step (the first step's curvature probe reuses it)
    assert len(at) - len(set(at)) <= 1, (len(at), len(set(at)))
    assert len(calls) <= res.n_steps + 2


@pytest.mark.parametrize("options", [{"step_size": 1e-300}, {"step_size": 1e200},
                                     {"step_size": 0.1, "metric": 1e300 * np.eye(2)}])
def test_a_step_beyond_floating_point_never_reads_as_converged(options: dict) -> None:
    # from a feasible start the QP's step rounds to zero (alpha or G^-1 tiny) or is clipped to
    # nothing (alpha huge): a zero residual there is no stationarity, and the message says why
    ex = haberle2021.make()
    with pytest.warns(UserWarning):
        ctrl = fo.ProjectedGradient(ex.problem, sensitivity=ex.sensitivity, **options)
    res = fo.simulate(ex.plant, ctrl, [-0.8, -0.7], 60)
    assert res.status == "max_steps"
    assert "beyond what floating point resolves" in res.message and "step_size" in res.message
    assert np.abs(res.u_final - OPT_U).max() > 0.1  # indeed far from the optimum



def _held_and_free_rows(held_slope: float, operator: bool) -> tuple[fo.Problem, fo.StaticPlant, Any]:
    """y[0] = 0.99 + 1e-6 + held_slope * (u0 - 0.5), bound 0.99 (a slack bus 1e-6 over its band
    that the inputs move by ``held_slope`` at most); y[1] = u0 + u1 <= 0.5, violated at the
    start; the sensitivity a matrix or (the working-set step) an operator."""
    from test_working_set import DenseOperator

    cost = fo.Cost(lambda u, y: float(u @ u), lambda u, y: 2 * u, lambda u, y: np.zeros(2))
    pb = fo.Problem(cost, fo.Box([-1.0, -1.0], [1.0, 1.0]), fo.Box([-np.inf, -np.inf], [0.99, 0.5]))
    jac = np.array([[held_slope, 0.0], [1.0, 1.0]])
    plant = fo.StaticPlant(lambda u: np.array([0.99 + 1e-6 + held_slope * (u[0] - 0.5), u[0] + u[1]]),
                           lambda u: jac, n_inputs=2)
    return pb, plant, (lambda u: DenseOperator(jac)) if operator else jac


@pytest.mark.parametrize("operator", [False, True], ids=["matrix", "operator"])
@pytest.mark.parametrize(("slope", "relaxation"), [(0.0, "1e-06"), (1e-7, "8.5e-07")])
def test_a_row_the_inputs_cannot_bring_to_its_bound_is_infeasible_not_hidden(
        operator: bool, slope: float, relaxation: str) -> None:
    """A violated row of 1e-6 that no input in U brings to its bound, beside a row the step
    corrects: halving the damping would hide it under the numerical floor (1e-8 of the bound)
    while the rest crawls (ieee_european_lv on pandapower; the working-set step, without the
    check, ended such a run ``stalled`` and blamed the sensitivity). The safeguard names it,
    with its first-order relaxation (with slope 1e-7, u0 in [-1, 1] lowers it by 1.5e-7)."""
    pb, plant, sens = _held_and_free_rows(slope, operator)
    res = fo.simulate(plant, fo.ProjectedGradient(pb, sensitivity=sens), [0.5, 0.5], 300)
    assert res.status == "infeasible", res.message
    assert res.n_steps < 20
    assert f"row 0 (1*y[0] <= 0.99; needs relaxing by {relaxation})" in res.message
    assert "even alone" in res.message


@pytest.mark.parametrize("operator", [False, True], ids=["matrix", "operator"])
def test_a_small_violation_the_inputs_can_remove_converges(operator: bool) -> None:
    """The same row, but the inputs move it by 1e-5 per unit of u0: u0 = 0.4 meets it."""
    pb, plant, sens = _held_and_free_rows(1e-5, operator)
    res = fo.simulate(plant, fo.ProjectedGradient(pb, sensitivity=sens), [0.5, 0.5], 3000)
    assert res.status == "converged", res.message
    assert res.y_final[0] <= 0.99 + 1e-8
    assert res.y_final[1] <= 0.5 + 1e-8
