"""The stopping rule's tolerance (:func:`feedbackopt.simulate`'s ``tol``), in the problem's scale."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._validation import check_positive
from .errors import InvalidArgumentError

FloatArray = NDArray[np.float64]

__all__ = ["Tolerance"]


class Tolerance:
    """The stopping rule's tolerance, in the problem's own scale or in the inputs' unit.

    A float ``tol`` is **relative**: the run converges when the step residual
    ``||w|| = ||u+ - u|| / alpha`` falls below ``tol`` times the residual scale (the larger
    of the first step's residual and the controller's gradient norm ``||G^-1 grad Phi~||``
    at ``u0``, see ``Controller.residual_scale``) and the output violation below ``tol``
    times the output rows' scale (the larger of 1 and the median ``|d_i|``). A string
    ``"<number> <unit>"`` is absolute: the largest input change of a step, in the plant's
    input unit (``plant.input_unit`` or ``plant.power_unit``, e.g. ``"1e-3 kW"``), with the
    violation relative as above; ``"<number> relative"`` is the float's rule.

    Parameters
    ----------
    tol : float or str
        The tolerance: a relative number, ``"<number> <unit>"`` or ``"<number> relative"``.
    plant : Plant
        The plant, for its input unit (``input_unit`` or ``power_unit``).

    Raises
    ------
    InvalidArgumentError
        Naming ``tol``: not a number, a negative one, or a unit other than the plant's.
    """

    def __init__(self, tol: Any, plant: Any) -> None:
        self.text = repr(tol)
        self.unit: str | None = None
        if isinstance(tol, str):
            parts = tol.split()
            if len(parts) != 2:
                raise InvalidArgumentError(
                    f"tol must be a number (relative) or a string '<number> <unit>', got {tol!r}")
            try:
                value = float(parts[0])
            except ValueError:
                raise InvalidArgumentError(
                    f"tol must start with a number, got {tol!r}") from None
            unit = parts[1]
            if unit.lower() not in ("relative", "rel"):
                have = getattr(plant, "input_unit", None) or getattr(plant, "power_unit", None)
                if have is None:
                    raise InvalidArgumentError(
                        f"tol = {tol!r} carries the unit {unit!r}, but the plant "
                        f"({type(plant).__name__}) declares no input unit (input_unit): give tol "
                        "as a relative number")
                if unit != str(have):
                    raise InvalidArgumentError(
                        f"tol = {tol!r} is in {unit}, but the plant's inputs are in {have}: give "
                        f"tol in {have} (e.g. '{value:g} {have}') or as a relative number")
                self.unit = unit
            self.value = check_positive(value, "tol", allow_zero=True)
        else:
            self.value = check_positive(tol, "tol", allow_zero=True)
        self.residual = self.value  # absolute thresholds, set by start()
        self.violation = self.value
        self.violation_scale = 1.0
        self.input_scale = math.inf  # set by start()
        self.residual_scale = 1.0
        self.unresolved = False
        self.first_step = math.nan

    def start(self, controller: Any, u: FloatArray, y: FloatArray, first_residual: float
              ) -> None:
        """Fix the absolute thresholds from the problem's scale at the start."""
        scale = first_residual if math.isfinite(first_residual) else 0.0
        rs = getattr(controller, "residual_scale", None)
        if callable(rs):
            try:
                g = float(rs(u, y))
            except Exception:  # noqa: BLE001 - the first residual stays the scale
                g = 0.0
            if math.isfinite(g):
                scale = max(scale, g)
        self.residual_scale = scale if scale > 0 else 1.0
        self.residual = self.value * self.residual_scale
        out = controller.problem.output_set
        vscale = 1.0
        if out is not None:
            try:
                _, d = out.as_inequalities()
                d = np.abs(np.asarray(d, dtype=np.float64))
                d = d[np.isfinite(d)]
                if d.size:
                    vscale = max(1.0, float(np.median(d)))
            except Exception:  # noqa: BLE001
                pass
        self.violation = self.value * vscale
        self.violation_scale = vscale
        self.input_scale = _input_scale(controller, u)
        # the first unconstrained step alpha ||G^-1 grad Phi~(u0)|| against U's size: outside
        # 1e-13..1e13 of it, alpha w is below u's rounding or every step is clipped to U's
        # faces, and a zero residual says nothing about stationarity
        alpha = getattr(controller, "step_size", math.nan)
        first = float(alpha) * scale if isinstance(alpha, (int, float)) else math.nan
        self.first_step = first
        self.unresolved = (math.isfinite(first) and scale > 0
                           and not 1e-13 * self.input_scale <= first <= 1e13 * self.input_scale)

    def unresolved_note(self) -> str:
        """Why no residual counts (alpha or the metric outside floating point), or ''."""
        if not self.unresolved:
            return ""
        return (f"; the first step alpha ||G^-1 grad Phi~|| = {self.first_step:.3g} is outside "
                f"1e-13..1e13 times the input set's size {self.input_scale:.3g}: step_size (or the "
                "metric) is beyond what floating point resolves, so no step can show "
                "stationarity; give step_size near 1 / L, or 'auto'")

    def residual_met(self, residual: float, direction: Any, u: FloatArray,
                     u_next: FloatArray) -> bool:
        """Whether a step meets the relative residual rule, honestly.

        ``||u+ - u|| / alpha`` is the residual ``||w||`` only while ``alpha w`` moves ``u``
        in floating point and ``alpha`` is of the problem's scale. Two steps are not
        stationary although it is small: one that does not move ``u`` at all while its
        direction ``w`` is not small (alpha below ``u``'s rounding, e.g. 1e-300), and one
        that moves ``u`` across a large part of the input set (alpha so large, e.g. 1e200,
        that eq. (6) clips every step to U and the input jumps between its faces).
        """
        if not residual <= self.residual or self.unresolved:
            return False
        moved = float(np.linalg.norm(np.asarray(u_next, dtype=np.float64) - u))
        if moved == 0.0 and direction is not None:
            w = np.asarray(direction, dtype=np.float64)
            # above the QP's own rounding (a direction of 1e-15 of the gradient is none)
            if w.size and float(np.max(np.abs(w))) > max(self.residual,
                                                        1e-10 * self.residual_scale):
                return False
        return moved <= max(100.0 * self.value, 1e-12) * self.input_scale

    def describe(self) -> str:
        if self.unit is not None:
            return f"tol = {self.value:g} {self.unit} per step"
        return f"tol = {self.value:g}, relative to the problem's scale"


def _input_scale(controller: Any, u: FloatArray) -> float:
    """The input set's diameter (its bounding box), else ``max(1, ||u0||)``."""
    try:
        lo, hi = controller.problem.input_set.bounding_box()
        span = np.asarray(hi, dtype=np.float64) - np.asarray(lo, dtype=np.float64)
        if span.size and np.all(np.isfinite(span)):
            d = float(np.linalg.norm(span))
            if d > 0:
                return d
    except Exception:  # noqa: BLE001 - no box: the start's size
        pass
    return max(1.0, float(np.linalg.norm(u)))


def _plant_accuracy(plant: Any) -> float | None:
    """``plant.output_accuracy`` (the engine's accuracy, output units) if it declares one."""
    acc = getattr(plant, "output_accuracy", None)
    try:
        acc = None if acc is None else float(acc)
    except (TypeError, ValueError):
        return None
    return acc if acc is not None and math.isfinite(acc) and acc > 0 else None
