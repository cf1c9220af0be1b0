"""Every bad input of the core gets a clear error of the library's own hierarchy."""

from __future__ import annotations

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import errors
from feedbackopt.examples import haberle2021


def _cost() -> fo.Cost:
    return fo.Cost(lambda u, y: float(u @ u), lambda u, y: 2 * u, lambda u, y: np.zeros(1))


def test_box_lower_above_upper() -> None:
    with pytest.raises(errors.EmptySetError, match=r"lower\[1\] = 2.0 > upper\[1\] = 1.0"):
        fo.Box([0, 2], [1, 1])
    with pytest.raises(ValueError):
        fo.Box([0, 2], [1, 1])


def test_box_shapes_and_nan() -> None:
    with pytest.raises(errors.ShapeError, match="same shape"):
        fo.Box([0, 0], [1, 1, 1])
    with pytest.raises(errors.NonFiniteError, match="lower must not contain NaN"):
        fo.Box([np.nan, 0], [1, 1])
    with pytest.raises(errors.ShapeError, match="1-D"):
        fo.Box([[0, 0]], [[1, 1]])
    with pytest.raises(errors.InvalidTypeError, match="upper must be array-like"):
        fo.Box([0], ["a"])


def test_polyhedron_errors() -> None:
    with pytest.raises(errors.ShapeError, match=r"b must have shape \(2,\)"):
        fo.Polyhedron(np.eye(2), [1.0])
    with pytest.raises(errors.NonFiniteError, match="A must be finite"):
        fo.Polyhedron([[1.0, np.inf]], [1.0])
    with pytest.raises(errors.EmptySetError, match="empty"):
        fo.Polyhedron([[1.0], [-1.0]], [0.0, -1.0])  # x <= 0 and x >= 1


def test_cost_and_problem_types() -> None:
    with pytest.raises(errors.InvalidTypeError, match="grad_u must be callable"):
        fo.Cost(lambda u, y: 0.0, 3.0, lambda u, y: 0.0)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="cost must be a feedbackopt.Cost"):
        fo.Problem(lambda u, y: 0.0, fo.Box([0], [1]))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="input_set must be"):
        fo.Problem(_cost(), [0, 1])  # type: ignore[arg-type]
    with pytest.raises(errors.ShapeError, match="n_outputs = 2 disagrees"):
        fo.Problem(_cost(), fo.Box([0, 0], [1, 1]), fo.Box([0], [1]), n_outputs=2)
    with pytest.raises(errors.InvalidArgumentError, match="n_outputs is required"):
        fo.Problem(_cost(), fo.Box([0, 0], [1, 1]))


def test_unbounded_input_set_warns() -> None:
    with pytest.warns(UserWarning, match="unbounded"):
        fo.Problem(_cost(), fo.Box([0, -np.inf], [1, 1]), fo.Box([0], [1]))


def test_controller_arguments(example: haberle2021.Example) -> None:
    pb = example.problem
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(errors.InvalidArgumentError, match="step_size must be a finite number > 0"):
            fo.ProjectedGradient(pb, bad)
    with pytest.raises(errors.InvalidTypeError, match="step_size must be a real number"):
        fo.ProjectedGradient(pb, "big")  # type: ignore[arg-type]
    with pytest.raises(errors.ShapeError, match=r"sensitivity must have shape \(1, 2\)"):
        fo.ProjectedGradient(pb, 0.1, sensitivity=np.ones((2, 2)))
    with pytest.raises(errors.InvalidArgumentError, match="metric must be positive definite"):
        fo.ProjectedGradient(pb, 0.1, metric=np.array([[1.0, 0.0], [0.0, -1.0]]))
    with pytest.raises(errors.InvalidArgumentError, match="metric must be symmetric"):
        fo.ProjectedGradient(pb, 0.1, metric=np.array([[1.0, 0.5], [0.0, 1.0]]))
    with pytest.raises(errors.InvalidArgumentError, match="on_infeasible"):
        fo.ProjectedGradient(pb, 0.1, on_infeasible="ignore")  # type: ignore[arg-type]
    with pytest.raises(errors.InvalidArgumentError, match="solver must be"):
        fo.ProjectedGradient(pb, 0.1, solver="no-such-solver")
    with pytest.raises(errors.InvalidArgumentError, match="dual_step_size"):
        fo.PrimalDual(pb, 0.01, dual_step_size=0.0)
    with pytest.raises(errors.InvalidArgumentError, match="augmentation"):
        fo.PrimalDual(pb, 0.01, dual_step_size=1.0, augmentation=-1.0)
    with pytest.raises(errors.InvalidArgumentError, match="weight"):
        fo.Penalty(pb, 0.01, weight=0.0)


def test_simulate_arguments(example: haberle2021.Example) -> None:
    ctrl = fo.ProjectedGradient(example.problem, 0.1)
    with pytest.raises(errors.InvalidArgumentError, match="u0 = .* is not in the input set"):
        fo.simulate(example.plant, ctrl, [2.0, 0.0], 10)
    with pytest.raises(errors.ShapeError, match=r"u0 must have shape \(2,\)"):
        fo.simulate(example.plant, ctrl, [0.0, 0.0, 0.0], 10)
    with pytest.raises(errors.InvalidArgumentError, match="n_steps must be an int >= 0"):
        fo.simulate(example.plant, ctrl, [0.0, 0.0], -1)
    with pytest.raises(errors.InvalidTypeError, match="plant must have an apply"):
        fo.simulate(object(), ctrl, [0.0, 0.0], 1)
    with pytest.raises(errors.ShapeError, match="output_lipschitz"):
        fo.simulate(example.plant, ctrl, [0.0, 0.0], 1, output_lipschitz=[1.0, 2.0, 3.0])


def test_missing_sensitivity(example: haberle2021.Example) -> None:
    plant = fo.StaticPlant(haberle2021.h, n_inputs=2)  # no jacobian
    ctrl = fo.ProjectedGradient(example.problem, 0.1)
    with pytest.raises(errors.MissingSensitivityError, match="has no jacobian"):
        fo.simulate(plant, ctrl, [0.0, 0.0], 5)
    with pytest.raises(errors.MissingSensitivityError):
        ctrl.step(np.zeros(2), np.array([0.5]))


def test_cost_shapes_checked_at_first_step(example: haberle2021.Example) -> None:
    bad = fo.Cost(lambda u, y: 0.0, lambda u, y: np.zeros(3), lambda u, y: np.zeros(1))
    pb = fo.Problem(bad, fo.Box([-1, -1], [1, 1]), fo.Box([0], [1]))
    with pytest.raises(errors.ShapeError, match=r"grad_u\(u, y\) must return shape \(2,\)"):
        fo.simulate(example.plant, fo.ProjectedGradient(pb, 0.1), [0.0, 0.0], 3)
    with pytest.raises(errors.ShapeError, match=r"sensitivity\(u\) must return shape"):
        fo.simulate(example.plant,
                    fo.ProjectedGradient(example.problem, 0.1, sensitivity=lambda u: np.ones(2)),
                    [0.0, 0.0], 3)


def test_static_plant_checks() -> None:
    with pytest.raises(errors.InvalidTypeError, match="h must be callable"):
        fo.StaticPlant(1.0, n_inputs=2)  # type: ignore[arg-type]
    with pytest.raises(errors.ShapeError, match=r"jacobian\(u\) must return shape \(1, 2\)"):
        fo.StaticPlant(haberle2021.h, lambda u: np.ones((2, 2)), n_inputs=2)


@pytest.mark.parametrize("sparse", [False, True])
def test_is_bounded_known_sets(sparse: bool) -> None:
    """Boxes as rows, a triangle, a cut closing an open side (bounded); a half-plane, a strip,
    a cone (unbounded): the quick box test and the rank + LP test agree with the geometry."""
    import scipy.sparse as sp

    cases = {
        "box rows": (np.vstack([np.eye(3), -np.eye(3)]), np.ones(6), True),
        "triangle": (np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]]), np.array([0.0, 0, 1]), True),
        "cut closes": (np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]]),
                       np.array([1.0, 1.0, 1.0, 1.0]), True),
        "half-plane": (np.array([[1.0, 1.0]]), np.array([1.0]), False),
        "strip": (np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, 1.0]), False),
        "cone": (np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, -1.0]]), np.zeros(3), False),
        "box but one side": (np.vstack([np.eye(2), -np.eye(2)[:1]]), np.ones(3), False),
    }
    for name, (a, b, bounded) in cases.items():
        poly = fo.Polyhedron(sp.csr_matrix(a) if sparse else a, b)
        assert poly.is_bounded() == bounded, name


def test_is_bounded_shortcut_agrees_with_the_full_test() -> None:
    from feedbackopt import sets

    rng = np.random.default_rng(4)
    for _ in range(30):
        n = int(rng.integers(2, 6))
        rows = [r for r in np.vstack([np.eye(n), -np.eye(n)]) if rng.uniform() < 0.8]
        a = np.vstack(rows + [rng.normal(size=(int(rng.integers(0, 4)), n))])
        if sets._single_rows_bound_every_variable(a):
            assert sets._full_column_rank(a)  # a box inside: the full test must say bounded
            poly = fo.Polyhedron(a, np.ones(a.shape[0]))
            assert poly.is_bounded()
