"""The model-free controller and the RLS sensitivity (issue 20, item 1)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import errors
from feedbackopt.controllers import make_controller
from feedbackopt.controllers.zeroth_order import ZerothOrder, shrunk_input_set
from feedbackopt.examples import haberle2021 as ex
from feedbackopt.sensitivity import RLSSensitivity

PHI_STAR = -1.625  # Phi~ at the optimum (-0.5, 1) of section V (reproduce.haberle2021.reference)


class _CountingPlant:
    """The example's plant without a jacobian, recording every input it is given."""

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []
        self.n_inputs, self.n_outputs = 2, 1

    def apply(self, u: np.ndarray) -> np.ndarray:
        self.seen.append(np.array(u))
        return ex.h(np.asarray(u))


def test_two_point_reaches_the_known_optimum_without_a_model():
    example = ex.make()
    plant = _CountingPlant()  # no jacobian anywhere: a controller that asked for one would fail
    ctrl = make_controller("zeroth-order", example.problem, step_size=0.1, exploration=1e-4,
                           seed=0)
    res = fo.simulate(plant, ctrl, [0.5, -0.5], 400, tol=1e-12)
    gap = abs(ex.reduced_cost(ctrl.nominal) - PHI_STAR)
    # U shrinks by delta = 1e-4 (u2 <= 1 - 1e-4): the gap of that face is about 5e-4
    assert gap < 1e-3
    np.testing.assert_allclose(ctrl.nominal, [-0.5, 1.0], atol=5e-4)
    # every input the plant saw, perturbed points included, is in U = [-1, 1]^2
    seen = np.array(plant.seen)
    assert np.all(np.abs(seen) <= 1.0) and len(seen) == res.n_steps + 1
    # the measured output is feasible at the end up to the probe: delta ||dh/du|| = 2.24e-4
    assert res.violation[-1] <= 2.3e-4
    # a full frame of p = 2 directions, two evaluations each: 4 plant evaluations per move
    assert ctrl.n_iterates == (res.n_steps - 1) // 4


def test_estimated_rows_are_the_true_rows_of_an_affine_plant():
    a = np.array([[1.0, 2.0, -1.0], [0.5, 0.0, 1.0]])
    plant = fo.StaticPlant(lambda u: a @ u + 1.0, n_inputs=3)
    cost = fo.Cost(lambda u, y: float(u @ u), lambda u, y: 2 * u, lambda u, y: np.zeros(2))
    problem = fo.Problem(cost, fo.Box(-np.ones(3), np.ones(3)), fo.Box([-5, -5], [5, 5]))
    ctrl = ZerothOrder(problem, 0.1, exploration=1e-3, seed=3)
    fo.simulate(plant, ctrl, [0.3, 0.2, -0.4], 13, tol=0.0)  # one full frame: 6 evaluations
    np.testing.assert_allclose(ctrl.jacobian_estimate, a, atol=1e-9)


def test_penalty_and_residual_variants_descend():
    example = ex.make()
    start = ex.reduced_cost(np.array([0.5, -0.5])) - PHI_STAR  # 6.5
    for opts in ({"constraints": "penalty", "weight": 1000.0, "step_size": 0.002},
                 {"estimator": "residual", "step_size": 0.002, "exploration": 1e-4}):
        step = opts.pop("step_size")
        ctrl = ZerothOrder(example.problem, step, seed=0, **opts)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # RLS excitation warnings of the rows
            fo.simulate(example.plant, ctrl, [0.5, -0.5], 2000, tol=0.0)
        assert abs(ex.reduced_cost(ctrl.nominal) - PHI_STAR) < 0.05 * start


def test_bad_exploration_names_the_argument():
    example = ex.make()
    with pytest.raises(errors.InvalidArgumentError, match="exploration"):
        ZerothOrder(example.problem, 0.1, exploration=0.0)
    with pytest.raises(errors.InvalidArgumentError, match="exploration = 1.5 leaves U"):
        ZerothOrder(example.problem, 0.1, exploration=1.5)  # U = [-1, 1]^2 is 2 wide
    with pytest.raises(errors.InvalidArgumentError, match="exploration .* leaves U"):
        shrunk_input_set(fo.Polyhedron([[1.0, 0.0], [-1.0, 0.0], [0, 1], [0, -1]],
                                       [0.1, 0.1, 1, 1]), 0.2)
    for bad in ({"estimator": "three-point"}, {"constraints": "barrier"},
                {"gradient_averaging": 1.5}, {"directions_per_step": 3},
                {"exploration_decay": -1.0}):
        name = next(iter(bad))
        with pytest.raises(errors.InvalidArgumentError, match=name):
            ZerothOrder(example.problem, 0.1, **bad)


def test_polyhedron_shrinks_by_row_norms():
    poly = fo.Polyhedron([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]], [1.0, 0.0, 0.0])
    small = shrunk_input_set(poly, 0.1)
    _, b = small.as_inequalities()
    np.testing.assert_allclose(b, [1.0 - 0.1 * np.sqrt(2.0), -0.1, -0.1])


def test_rls_recovers_a_known_affine_map():
    rng = np.random.default_rng(0)
    jac, c = rng.standard_normal((3, 4)), rng.standard_normal(3)
    model = RLSSensitivity(np.zeros((3, 4)), forgetting=0.9, initial_covariance=1e8)
    for _ in range(40):
        u = rng.standard_normal(4)
        model.observe(u, jac @ u + c)
    np.testing.assert_allclose(model.estimate, jac, atol=1e-5)
    np.testing.assert_allclose(model.offset, c, atol=1e-5)
    assert model.excited and model(np.zeros(4)) is not None


def test_rls_forgets_an_old_plant():
    rng = np.random.default_rng(1)
    old, new = rng.standard_normal((2, 3)), rng.standard_normal((2, 3))
    model = RLSSensitivity(np.zeros((2, 3)), forgetting=0.8)
    for k in range(200):
        u = rng.standard_normal(3)
        model.observe(u, (old if k < 100 else new) @ u)
    np.testing.assert_allclose(model.estimate, new, atol=1e-6)
    lasting = RLSSensitivity(np.zeros((2, 3)), forgetting=1.0)
    for k in range(200):
        u = rng.standard_normal(3)
        lasting.observe(u, (old if k < 100 else new) @ u)
    assert np.abs(lasting.estimate - new).max() > 0.1  # without forgetting: the average


def test_rls_warns_when_an_input_is_not_excited():
    rng = np.random.default_rng(2)
    model = RLSSensitivity(np.zeros((2, 3)), forgetting=0.95)
    with pytest.warns(UserWarning, match=r"do not excite every input.*inputs involved: 1"):
        for _ in range(20):
            u = np.array([rng.standard_normal(), 0.7, rng.standard_normal()])
            model.observe(u, np.array([u.sum(), u[0]]))
    assert not model.excited


def test_rls_bad_input_names_the_argument():
    for bad in (0.0, 1.5, -0.1, float("nan"), True):
        with pytest.raises(errors.InvalidArgumentError, match="forgetting"):
            RLSSensitivity(np.zeros((2, 2)), forgetting=bad)
    with pytest.raises(errors.InvalidArgumentError, match="initial_covariance"):
        RLSSensitivity(np.zeros((2, 2)), initial_covariance=0.0)
    with pytest.raises(errors.ShapeError, match=r"u of shape \(2,\)"):
        RLSSensitivity(np.zeros((1, 2))).observe(np.zeros(3), np.zeros(1))


def test_rls_in_the_loop_reaches_the_optimum():
    """ProjectedGradient with an RLS model learned from the loop, started from zeros."""
    example = ex.make()
    model = RLSSensitivity(np.array([[1.0, 0.0]]), forgetting=0.9)
    ctrl = fo.ProjectedGradient(example.problem, 0.1, sensitivity=model, on_infeasible="relax")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        res = fo.simulate(example.plant, ctrl, [0.5, -0.5], 300, tol=1e-10)
    assert model.n_updates == res.n_steps + 1
    assert abs(ex.reduced_cost(res.u[-1]) - PHI_STAR) < 1e-3
