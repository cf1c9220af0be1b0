"""Feeder scale: rows and products of dy/du from one factorization equal the dense dy/du."""

from __future__ import annotations

import numpy as np
import pytest

from feedbackopt import grid
from feedbackopt.errors import InvalidArgumentError

pytest.importorskip("power_grid_model")


def _operating_point(plant: grid.GridPlant) -> np.ndarray:
    u = plant.initial_input()
    rng = np.random.default_rng(7)
    m = plant.n_units
    u[:m] *= rng.uniform(0.3, 1.0, m)
    u[m:] += rng.uniform(-3.0, 3.0, m)
    return u


@pytest.mark.parametrize("engine", [
    "power-grid-model",
    # slack and PV buses fixed; slow only for pandapower's numba compilation (~20 s)
    pytest.param("pandapower", marks=pytest.mark.slow),
])
def test_factorized_rows_and_products_equal_the_dense_jacobian(engine: str) -> None:
    if engine == "pandapower":
        pytest.importorskip("pandapower")
    plant = grid.GridPlant(grid.example_network("lv_97bus"), engine=engine)
    u = _operating_point(plant)
    dense = plant.output_jacobian(u)
    fl = plant.factorized_linearization(u)
    # voltages, lines, the transformer, then each line at its two ends (the default)
    assert (fl.n_outputs, fl.n_inputs) == dense.shape == (97 + 95 + 1 + 2 * 95, 108)
    rows = fl.rows(np.arange(plant.n_outputs))
    scale = np.abs(dense).max(axis=1, keepdims=True) + 1e-300
    # voltages, line loadings (current) and the transformer loading (power on pgm)
    assert np.max(np.abs(rows - dense) / scale) < 1e-9
    some = np.array([plant.n_outputs - 1, 3, plant.n_buses + 10, 3])  # any order, repeats
    np.testing.assert_array_equal(fl.rows(some), rows[some])
    w = np.random.default_rng(1).normal(size=plant.n_inputs)
    pred = fl.matvec(w)
    np.testing.assert_allclose(pred, dense @ w, rtol=1e-9, atol=1e-12 * np.abs(dense @ w).max())
    v = np.random.default_rng(2).normal(size=plant.n_outputs)
    np.testing.assert_allclose(fl.rmatvec(v), dense.T @ v, rtol=1e-9,
                               atol=1e-12 * np.abs(dense.T @ v).max())
    assert fl.shape == dense.shape
    # the compiled adjoint solves (many rows at once) equal SuperLU's own solve
    from feedbackopt.grid import _adjoint

    c = fl._adjoint_rhs(np.arange(plant.n_outputs))
    ref = fl._lu.solve(c, trans="T")
    np.testing.assert_allclose(fl._adjoint().solve_transposed(c), ref, rtol=1e-10,
                               atol=1e-12 * np.abs(ref).max())
    assert fl._adjoint().is_fast(50) == (_adjoint._KERNELS is not None)
    # the prediction is the engine's own first-order change: a small step through the engine
    h = 1e-3
    fd = (plant.apply(u + h * w) - plant.apply(u - h * w)) / (2 * h)
    np.testing.assert_allclose(pred, fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())


def test_factorized_linearization_refuses_what_it_does_not_cover() -> None:
    plant = grid.GridPlant(grid.example_network("simple_example"), losses=True)
    with pytest.raises(InvalidArgumentError, match="voltages and loadings only"):
        plant.factorized_linearization(plant.initial_input())
    plain = grid.GridPlant(grid.example_network("simple_example"))
    fl = plain.factorized_linearization(plain.initial_input())
    with pytest.raises(IndexError, match="output rows must lie in 0.."):
        fl.rows([plain.n_outputs])


def test_factorized_rows_are_cached_and_stay_exact() -> None:
    """Rows asked for twice (a sensitivity kept for several steps) come from the cache."""
    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    u = _operating_point(plant)
    fl = plant.factorized_linearization(u)
    dense = plant.output_jacobian(u)
    calls = []
    real = fl._adjoint_rows
    fl._adjoint_rows = lambda index, weights=None: (calls.append(len(index)),  # type: ignore
                                                     real(index, weights))[1]
    first = fl.rows([5, 3, 150])
    again = fl.rows([3, 150, 7, 5])
    assert calls == [3, 1]  # only row 7 was new
    np.testing.assert_array_equal(again[[0, 1, 3]], first[[1, 2, 0]])
    scale = np.abs(dense).max()
    np.testing.assert_allclose(again, dense[[3, 150, 7, 5]], rtol=1e-9, atol=1e-12 * scale)
