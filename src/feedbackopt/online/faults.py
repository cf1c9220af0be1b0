"""How the runner classifies what a field deployment throws at it.

Each fault of :data:`~feedbackopt.online.result.FAULTS` has one behaviour, counted in
:attr:`OnlineResult.faults <feedbackopt.online.result.OnlineResult.faults>` and flagged in
the log:

``late``
    The measurement came after ``read_timeout`` (by the runner's clock) or the source raised
    ``TimeoutError``: it is discarded and the last set-point held (no step, no write).
``read_error``
    The source raised, or returned something that is not a vector of n numbers: held.
``missing_held`` / ``missing_skipped``
    NaN entries. With ``missing="hold"`` each is replaced by its last good value if that is at
    most ``hold_periods`` ticks old and the controller steps (``missing_held``); otherwise, and
    always with ``missing="skip"``, the step is skipped and the set-point held
    (``missing_skipped``).
``out_of_bounds``
    An entry outside the physical ``output_bounds`` (or infinite): the whole measurement is
    rejected, the reason (entry, value, bound) logged, the set-point held.
``rejected``
    The sink raised (:class:`~feedbackopt.online.SetpointRejected` or anything else): the
    controller continues from the last applied input.
``clipped``
    The sink applied something else than requested (it said so by returning it): the
    controller continues from what was applied.
``bad_readback``
    The sink returned a non-finite or mis-shaped "applied" input: it is ignored and the
    requested set-point taken as applied.
``overrun``
    A tick took longer than the period: counted, the missed periods are dropped and the next
    tick starts at the next period boundary (no catch-up, no doubled step).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
MissingPolicy = Literal["skip", "hold"]

__all__ = ["MissingPolicy"]


@dataclass
class Screen:
    """Screens measurements: physical bounds, then missing entries (with the hold policy).

    Keeps the last good value of each entry and the tick it was measured on.
    """

    labels: list[str]
    lower: FloatArray
    upper: FloatArray
    missing: MissingPolicy
    hold_periods: int
    last: FloatArray = field(init=False)
    last_tick: NDArray[np.int64] = field(init=False)

    def __post_init__(self) -> None:
        n = len(self.labels)
        self.last = np.full(n, np.nan)
        self.last_tick = np.full(n, np.iinfo(np.int64).min // 2, dtype=np.int64)

    def __call__(self, y: FloatArray, tick: int) -> tuple[FloatArray | None, str | None, str]:
        """(the measurement to use or None, the fault or None, the reason)."""
        nan = np.isnan(y)
        with np.errstate(invalid="ignore"):
            bad = ~nan & ((y < self.lower) | (y > self.upper) | np.isinf(y))
        if bad.any():
            return None, "out_of_bounds", self._bounds_reason(y, bad)
        good = ~nan
        self.last[good] = y[good]
        self.last_tick[good] = tick
        if not nan.any():
            return y, None, ""
        names = _some([self.labels[i] for i in np.flatnonzero(nan)])
        if self.missing == "hold":
            fresh = (tick - self.last_tick[nan]) <= self.hold_periods
            if fresh.all():
                filled = y.copy()
                filled[nan] = self.last[nan]
                return filled, "missing_held", f"missing {names}: held their last good values"
            stale = _some([self.labels[i] for i in np.flatnonzero(nan)[~fresh]])
            return None, "missing_skipped", (f"missing {names}; no good value of {stale} in the "
                                             f"last {self.hold_periods} period(s): step skipped")
        return None, "missing_skipped", f"missing {names}: step skipped"

    def _bounds_reason(self, y: FloatArray, bad: NDArray[np.bool_]) -> str:
        parts = []
        for i in np.flatnonzero(bad)[:3]:
            lo, hi = self.lower[i], self.upper[i]
            parts.append(f"{self.labels[i]} = {y[i]:.6g} outside [{lo:.6g}, {hi:.6g}]")
        more = int(bad.sum()) - len(parts)
        tail = f" and {more} more" if more > 0 else ""
        return "measurement rejected: " + "; ".join(parts) + tail


def _some(names: list[str], limit: int = 3) -> str:
    more = len(names) - limit
    return ", ".join(names[:limit]) + (f" and {more} more" if more > 0 else "")


def check_applied(applied: object, requested: FloatArray, clip_tol: float
                  ) -> tuple[FloatArray, str | None, str]:
    """(the input to continue from, the fault or None, the reason) for a sink's answer."""
    if applied is None:
        return requested, None, ""
    try:
        a = np.asarray(applied, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        return requested, "bad_readback", f"the sink returned {type(applied).__name__}: {exc}"
    if a.shape != requested.shape or not np.isfinite(a).all():
        return requested, "bad_readback", (f"the sink returned shape {a.shape} or non-finite entries "
                                           "as the applied input; taking the request as applied")
    gap = np.abs(a - requested)
    if gap.max(initial=0.0) > clip_tol * (1.0 + np.abs(requested).max(initial=0.0)):
        i = int(np.argmax(gap))
        return a.copy(), "clipped", (f"the sink applied entry {i} = {a[i]:.6g} for {requested[i]:.6g} "
                                     "requested")
    return a.copy(), None, ""
