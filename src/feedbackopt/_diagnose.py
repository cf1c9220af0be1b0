"""Which of a controller's models (sensitivity, cost gradients, metric) is bad at (u, y)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .controllers.base import Controller
from .errors import ModelError

FloatArray = NDArray[np.float64]


def _diagnose_models(controller: Controller, u: FloatArray, y: FloatArray) -> ModelError | None:
    """Evaluate the controller's models at (u, y); a ModelError naming the first that is bad."""
    problem = controller.problem
    p, n = problem.n_inputs, problem.n_outputs
    checks: list[tuple[str, Callable[[], Any], tuple[int, ...]]] = [
        ("sensitivity", lambda: controller.sensitivity(u), (n, p)),
        ("cost.grad_u", lambda: problem.cost.grad_u(u, y), (p,)),
        ("cost.grad_y", lambda: problem.cost.grad_y(u, y), (n,)),
    ]
    metric = getattr(controller, "metric", None)
    if callable(metric):
        checks.append(("metric", lambda: metric(u), (p, p)))
    for culprit, evaluate, shape in checks:
        try:
            value = np.asarray(evaluate(), dtype=np.float64)
        except Exception as exc:  # noqa: BLE001 - the diagnosis reports it
            return ModelError(f"{culprit} raised {type(exc).__name__}: {exc}", culprit=culprit)
        if value.shape != shape:
            return ModelError(f"{culprit} returned shape {value.shape}, expected {shape}",
                              culprit=culprit)
        if not np.isfinite(value).all():
            return ModelError(f"{culprit} returned non-finite entries", culprit=culprit)
    return None
