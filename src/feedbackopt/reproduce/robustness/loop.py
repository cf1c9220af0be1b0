"""A plain closed loop with a fixed budget, for studies that judge convergence themselves.

:func:`feedbackopt.simulate` ends runs by its own rules (relative tolerances, limit cycles, held
violations); the studies of :mod:`feedbackopt.reproduce.robustness` and the benchmarks of issue
20 need every run judged by one fixed, stated criterion instead: the loop runs until the input
stops moving (``||u+ - u|| <= tol (1 + ||u||)``) with no output violation above ``tol``, or the
budget ends. A controller's error ends the run with the error's class name as its status.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = ["LoopRecord", "run_loop"]


@dataclass
class LoopRecord:
    """What :func:`run_loop` recorded.

    Attributes
    ----------
    u, y : ndarray
        Inputs and measurements, time on axis 0 (``u[0]`` the start).
    violation : ndarray
        The largest output violation of each measurement.
    status : str
        "converged", "max_steps" or the class name of the error that ended the run.
    message : str
        The error's message ("" otherwise).
    """

    u: FloatArray
    y: FloatArray
    violation: FloatArray
    status: str
    message: str

    @property
    def converged(self) -> bool:
        """Whether the input stopped moving with the outputs feasible."""
        return self.status == "converged"

    @property
    def max_transient_violation(self) -> float:
        """The largest violation after the first step (``k >= 1``)."""
        return float(self.violation[1:].max()) if self.violation.size > 1 else 0.0


def run_loop(plant: Any, controller: Any, u0: ArrayLike, n_steps: int, *,
             tol: float = 1e-9, hold: int = 1) -> LoopRecord:
    """Run ``y_k = plant(u_k)``, ``u_{k+1} = controller.step(u_k, y_k)`` for at most ``n_steps``.

    The plant and the controller are reset first; a learned sensitivity observes every pair
    (as in :func:`feedbackopt.simulate`).

    Parameters
    ----------
    plant : Plant
        ``apply(u) -> y`` (``reset()`` is called when it has one).
    controller : Controller
        Any controller; it is bound to the plant.
    u0 : array_like
        The start, in U.
    n_steps : int
        The budget of controller steps.
    tol : float
        Convergence: ``||u+ - u|| <= tol (1 + ||u||)`` and violation ``<= tol``.
    hold : int
        Steps in a row the convergence test must pass (more than one for a dynamic plant,
        whose state may still move while the input rests).

    Returns
    -------
    LoopRecord
    """
    problem = controller.problem
    reset = getattr(plant, "reset", None)
    if callable(reset):
        reset()
    controller.reset()
    controller.bind(plant)
    u = np.array(u0, dtype=np.float64)
    y = np.asarray(plant.apply(u), dtype=np.float64)
    controller.observe(u, y)
    us, ys, viol = [u], [y], [problem.output_violation(y)]
    status, message = "max_steps", ""
    held = 0
    for _ in range(int(n_steps)):
        try:
            u_next = np.asarray(controller.step(u, y).u_next, dtype=np.float64)
            if not np.all(np.isfinite(u_next)):
                raise FloatingPointError("the controller proposed a non-finite input")
            y = np.asarray(plant.apply(u_next), dtype=np.float64)
            controller.observe(u_next, y)
        except Exception as exc:  # noqa: BLE001 - a study records a run's failure as its status
            status, message = type(exc).__name__, str(exc)
            break
        moved = float(np.linalg.norm(u_next - u))
        u = u_next
        us.append(u)
        ys.append(y)
        viol.append(problem.output_violation(y))
        if moved <= tol * (1.0 + float(np.linalg.norm(u))) and viol[-1] <= tol:
            held += 1
            if held >= hold:
                status = "converged"
                break
        else:
            held = 0
    return LoopRecord(np.array(us), np.array(ys), np.array(viol), status, message)
