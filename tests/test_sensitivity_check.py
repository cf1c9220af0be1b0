"""fo.analysis.check_sensitivity: a sensitivity against central differences of the plant."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import feedbackopt as fo
from feedbackopt import errors
from feedbackopt.examples import haberle2021


def test_the_papers_jacobian_agrees_and_a_wrong_row_is_named() -> None:
    ex = haberle2021.make()
    u = np.array([0.3, -0.4])
    good = fo.analysis.check_sensitivity(ex.plant, haberle2021.jacobian, u)
    assert good.ok and good.max_relative_error < 1e-7
    np.testing.assert_allclose(good.finite_difference, haberle2021.jacobian(u), rtol=1e-7, atol=1e-9)

    def wrong(x: np.ndarray) -> np.ndarray:
        j = np.array(haberle2021.jacobian(x), dtype=float)
        j[0] = -j[0]  # the sign of one output's row flipped
        return j

    bad = fo.analysis.check_sensitivity(ex.plant, wrong, u)
    assert not bad.ok
    assert {r for r, *_ in bad.worst} == {0}
    row, col, given, fd, rel = bad.worst[0]
    assert given == pytest.approx(-fd, rel=1e-6) and rel == pytest.approx(2.0, rel=1e-6)
    assert "rows [0]" in bad.summary() and "dy[0]/du[" in str(bad)


def test_names_sparse_and_operator_sensitivities_and_a_dynamic_plant() -> None:
    a = np.array([[1.0, 2.0, 0.0], [0.0, 0.0, 3.0]])

    class Named:
        output_names = ["v[bus 7 'MV1.101 Bus 2']", "p_loss"]
        input_names = ["sgen 0", "sgen 1", "sgen 2"]

        def apply(self, u: np.ndarray) -> np.ndarray:
            return a @ u + 0.5 * u[0] ** 2 * np.array([0.0, 1.0])

    u = np.array([1.0, 0.0, 0.0])
    exact = a + np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert fo.analysis.check_sensitivity(Named(), sp.csr_matrix(exact), u).ok
    res = fo.analysis.check_sensitivity(Named(), lambda x: sp.csr_matrix(a), u)  # misses u[0]**2
    assert res.worst[0][:2] == (1, 0)
    assert "dy[1 'p_loss']/du[0 'sgen 0']" in res.summary()

    class Operator:
        shape = exact.shape

        def rows(self, index: np.ndarray) -> np.ndarray:
            return exact[index]

        def matvec(self, w: np.ndarray) -> np.ndarray:
            return exact @ w

        def rmatvec(self, v: np.ndarray) -> np.ndarray:
            return exact.T @ v

    assert fo.analysis.check_sensitivity(Named(), lambda x: Operator(), u).ok
    # a dynamic plant: its steady state is differenced, not one sample of its response
    plant = fo.LTIPlant(np.array([[0.5]]), np.array([[1.0, 2.0]]), np.array([[1.0]]),
                        np.zeros((1, 2)))
    gain = np.array([[2.0, 4.0]])  # C (I - A)^-1 B
    out = fo.analysis.check_sensitivity(plant, gain, np.array([0.2, 0.1]))
    assert out.ok and out.max_relative_error < 1e-8


def test_the_core_and_the_grid_layer_share_one_mechanism() -> None:
    """grid.finite_difference_jacobian is the core's differences with the grid's default step."""
    from feedbackopt import grid

    plant = grid.GridPlant(grid.example_network("simple_example"))
    u = plant.initial_input()
    core = fo.analysis.finite_difference_jacobian(plant, u, step=1e-3)
    np.testing.assert_array_equal(grid.finite_difference_jacobian(plant, u, step=1e-3), core)
    # and the engine's analytic jacobian passes the check
    res = fo.analysis.check_sensitivity(plant, plant.output_jacobian, u, step=1e-3, rtol=1e-3)
    assert res.ok, res.summary()
    assert res.output_names == plant.output_names()


def test_bad_arguments_are_named() -> None:
    ex = haberle2021.make()
    u = np.array([0.3, -0.4])
    with pytest.raises(errors.InvalidArgumentError, match="step must be positive"):
        fo.analysis.check_sensitivity(ex.plant, haberle2021.jacobian, u, step=-1.0)
    with pytest.raises(errors.ShapeError, match=r"sensitivity must have shape \(1, 2\)"):
        fo.analysis.check_sensitivity(ex.plant, np.ones((3, 2)), u)
    with pytest.raises(errors.InvalidArgumentError, match="rtol"):
        fo.analysis.check_sensitivity(ex.plant, haberle2021.jacobian, u, rtol=float("nan"))
    with pytest.raises(errors.ModelError, match="sensitivity\\(u\\) raised ZeroDivisionError"):
        fo.analysis.check_sensitivity(ex.plant, lambda x: 1 / 0, u)
    with pytest.raises(errors.InvalidTypeError, match="plant must be a plant"):
        fo.analysis.finite_difference_jacobian(42, u)


def test_the_suggestion_only_for_a_users_own_callable() -> None:
    ex = haberle2021.make()
    own = fo.ProjectedGradient(ex.problem, 0.1, sensitivity=haberle2021.jacobian)
    assert "check_sensitivity(plant, sensitivity, u)" in fo.analysis.sensitivity_suggestion(own)
    constant = fo.ProjectedGradient(ex.problem, 0.1, sensitivity=np.ones((1, 2)))
    assert fo.analysis.sensitivity_suggestion(constant) == ""
    plants = fo.ProjectedGradient(ex.problem, 0.1)  # the plant's own jacobian, once bound
    plants.bind(ex.plant)
    assert fo.analysis.sensitivity_suggestion(plants) == ""
