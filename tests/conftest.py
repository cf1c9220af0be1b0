"""Shared fixtures: the paper's example and its independently computed local minimizer."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from scipy.optimize import minimize

from feedbackopt.examples import haberle2021


@pytest.fixture(scope="session")
def example() -> haberle2021.Example:
    return haberle2021.make()


@pytest.fixture(scope="session")
def reference_minimizers() -> np.ndarray:
    """Local minimizers of Phi~ on U~ found by SLSQP from 100 random starts (not by feedbackopt)."""
    rng = np.random.default_rng(12345)
    cons = [
        {"type": "ineq", "fun": lambda u: haberle2021.h(u)},
        {"type": "ineq", "fun": lambda u: 1.0 - haberle2021.h(u)},
    ]
    found: list[np.ndarray] = []
    for u0 in rng.uniform(-1, 1, size=(100, 2)):
        res = minimize(haberle2021.reduced_cost, u0, jac=haberle2021.reduced_gradient,
                       bounds=[(-1, 1), (-1, 1)], constraints=cons, method="SLSQP",
                       options={"ftol": 1e-14, "maxiter": 500})
        if res.success and not any(np.allclose(res.x, f, atol=1e-6) for f in found):
            found.append(res.x)
    return np.array(found)
