"""Tracking error and dynamic regret (issue 20, item 3)."""

from __future__ import annotations

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import errors


def test_tracking_error_of_a_known_sequence():
    t = np.arange(6)
    optimum = np.column_stack([np.sin(t), np.cos(t)])
    u = optimum + np.outer(0.5 ** t, [3.0, 4.0])  # ||u_t - u*_t|| = 5 * 0.5^t
    np.testing.assert_allclose(fo.analysis.tracking_error(u, optimum), 5.0 * 0.5 ** t)


def test_dynamic_regret_of_a_one_step_lag():
    # Phi_t(u) = ||u - a_t||^2 with a_t = (t, 0): u*_t = a_t, Phi_t* = 0; the lagged input
    # u_t = a_{t-1} pays ||a_t - a_{t-1}||^2 = 1 per step after the first
    a = np.column_stack([np.arange(10.0), np.zeros(10)])
    u = np.vstack([a[:1], a[:-1]])
    cost = np.sum((u - a) ** 2, axis=1)
    regret = fo.analysis.dynamic_regret(cost, np.zeros(10))
    np.testing.assert_allclose(regret, np.maximum(np.arange(10.0), 0.0))
    summary = fo.analysis.tracking_summary(u, a, cost, np.zeros(10))
    assert summary.regret == 9.0 and summary.regret_per_step == pytest.approx(0.9)
    assert summary.mean_error == pytest.approx(0.9) and summary.max_error == 1.0


def test_tracking_bad_input_names_the_argument():
    with pytest.raises(errors.ShapeError, match="u and optimum"):
        fo.analysis.tracking_error(np.zeros((3, 2)), np.zeros((4, 2)))
    with pytest.raises(errors.ShapeError, match="cost and optimal_cost"):
        fo.analysis.dynamic_regret([1.0, 2.0], [1.0])
    with pytest.raises(errors.InvalidArgumentError, match="optimum must be finite"):
        fo.analysis.tracking_error(np.zeros((2, 2)), [[0, 0], [np.nan, 0]])
    with pytest.raises(errors.ShapeError, match="cost must be a non-empty"):
        fo.analysis.dynamic_regret([], [])
