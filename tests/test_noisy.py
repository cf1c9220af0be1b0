"""Noisy measurements on any plant: the loop stays near the noise-free optimum."""

from __future__ import annotations

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import errors
from feedbackopt.examples import haberle2021


def test_noise_wrapper_basics(example: haberle2021.Example) -> None:
    noisy = fo.NoisyPlant(example.plant, 0.1, seed=3)
    u = np.array([0.2, 0.3])
    a = [noisy.apply(u) for _ in range(3)]
    noisy.reset()
    b = [noisy.apply(u) for _ in range(3)]
    np.testing.assert_array_equal(a, b)  # seeded: reproducible after reset
    np.testing.assert_allclose(noisy.jacobian(u), haberle2021.jacobian(u))  # noise-free model
    samples = np.array([noisy.apply(u)[0] for _ in range(4000)]) - haberle2021.h(u)[0]
    assert abs(samples.mean()) < 0.01 and samples.std() == pytest.approx(0.1, rel=0.05)
    with pytest.raises(errors.InvalidArgumentError, match="noise_std must be a finite number >= 0"):
        fo.NoisyPlant(example.plant, -1.0)
    with pytest.raises(errors.InvalidArgumentError, match="noise_std has 2 entries"):
        fo.NoisyPlant(example.plant, [0.1, 0.1]).apply(u)


def test_noisy_grid_measurements_keep_true_limits_within_the_noise() -> None:
    pytest.importorskip("power_grid_model")
    from feedbackopt import grid

    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    problem = grid.grid_problem(plant, v_max=1.05, max_loading=1.0, facets=32)
    ref = fo.simulate(plant, fo.ProjectedGradient(problem, 0.5), plant.initial_input(), 1000, tol=1e-6)
    std = np.full(plant.n_outputs, 2e-3)
    std[plant.voltage_slice] = 1e-3  # 1e-3 pu on voltages, 0.2 % on loadings
    noisy = fo.NoisyPlant(plant, std, seed=1)
    res = fo.simulate(noisy, fo.ProjectedGradient(problem, 0.5), plant.initial_input(), 400, tol=1e-6)
    assert res.status == "max_steps"  # the noise never lets the residual vanish
    tail = res.u[-50:]
    true_violation = max(problem.output_set.violation(plant.apply(u)) for u in tail)
    assert true_violation < 5 * 2e-3  # true limits met up to a few noise deviations
    np.testing.assert_allclose(res.cost[-50:], ref.cost[-1], rtol=0.05)
