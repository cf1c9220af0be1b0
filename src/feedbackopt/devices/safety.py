"""Safety at the device boundary, independent of the controller.

A :class:`SetpointGuard` stands between any controller and a device: whatever comes from
upstream (a bug, a diverging loop, a NaN), what reaches the device is inside the configured
limits, moves no faster than the rate limit, and is the configured safe set-point when the
measurements have been stale too long.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InvalidArgumentError

FloatArray = NDArray[np.float64]

__all__ = ["SetpointGuard", "GuardDecision"]


@dataclass(frozen=True)
class GuardDecision:
    """What the guard made of a requested set-point.

    Attributes
    ----------
    u : ndarray (p,)
        What may be sent to the device.
    clipped : bool
        Some entry was outside the limits.
    rate_limited : bool
        Some entry moved faster than the rate limit.
    fallback : bool
        The measurements were stale: ``u`` is the safe set-point.
    """

    u: FloatArray
    clipped: bool
    rate_limited: bool
    fallback: bool


def _vector(value: ArrayLike | None, p: int, name: str, default: float) -> FloatArray:
    if value is None:
        return np.full(p, default)
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(p, float(arr))
    if arr.shape != (p,) or np.any(np.isnan(arr)):
        raise InvalidArgumentError(f"{name} must be a number or {p} numbers (not NaN), got "
                                   f"{np.asarray(value).tolist()!r}")
    return arr.copy()


class SetpointGuard:
    """Limits, a rate limit and a fallback for the set-points sent to a device.

    Parameters
    ----------
    lower, upper : array_like (p,)
        The set-point limits (finite): every entry sent lies in ``[lower, upper]``.
    safe_setpoint : array_like (p,)
        What the device gets when the controller stops or the measurements are stale; it
        must lie within the limits.
    max_rate : float or array_like (p,), optional
        Largest change per second of each entry (None: no rate limit), from the last
        :meth:`commit` (the first set-point is not rate-limited unless the device's
        current one was committed first); a fallback to the safe set-point is never
        rate-limited (safety first).
    stale_after : float, optional
        Seconds after which a measurement counts as stale (None: never).
    """

    def __init__(self, lower: ArrayLike, upper: ArrayLike, *, safe_setpoint: ArrayLike,
                 max_rate: float | ArrayLike | None = None,
                 stale_after: float | None = None) -> None:
        lo = np.asarray(lower, dtype=float).reshape(-1)
        p = lo.size
        hi = _vector(upper, p, "upper", math.nan)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise InvalidArgumentError("lower and upper must be finite: a device needs hard limits")
        bad = np.flatnonzero(lo > hi)
        if bad.size:
            i = int(bad[0])
            raise InvalidArgumentError(f"lower[{i}] = {lo[i]:g} > upper[{i}] = {hi[i]:g}")
        self.lower, self.upper, self.p = lo, hi, p
        safe = _vector(safe_setpoint, p, "safe_setpoint", math.nan)
        if np.any(safe < lo - 1e-12) or np.any(safe > hi + 1e-12):
            raise InvalidArgumentError("safe_setpoint must lie within [lower, upper]")
        self.safe_setpoint = safe
        self.max_rate: FloatArray | None = None
        if max_rate is not None:
            rate = _vector(max_rate, p, "max_rate", math.nan)
            if np.any(rate <= 0):
                raise InvalidArgumentError("max_rate must be > 0 per second")
            self.max_rate = rate
        if stale_after is not None and not (math.isfinite(stale_after) and stale_after > 0):
            raise InvalidArgumentError(f"stale_after must be > 0 seconds, got {stale_after!r}")
        self.stale_after = stale_after
        self.last: FloatArray | None = None
        self.last_time = 0.0

    def decide(self, u: ArrayLike, *, now: float, measurement_age: float = 0.0) -> GuardDecision:
        """What to send for the requested ``u`` at time ``now`` (s).

        Raises
        ------
        InvalidArgumentError
            If ``u`` has the wrong shape or non-finite entries (nothing is to be sent).
        """
        req = np.asarray(u, dtype=float).reshape(-1)
        if req.shape != (self.p,):
            raise InvalidArgumentError(f"u must have {self.p} entries, got {req.size}")
        if not np.all(np.isfinite(req)):
            raise InvalidArgumentError("u has non-finite entries; nothing is sent to the device")
        if self.stale_after is not None and measurement_age > self.stale_after:
            return GuardDecision(self.safe_setpoint.copy(), False, False, True)
        out = np.clip(req, self.lower, self.upper)
        clipped = bool(np.any(out != req))
        limited = False
        if self.max_rate is not None and self.last is not None:
            dt = max(now - self.last_time, 0.0)
            step = self.max_rate * dt
            moved = np.clip(out, self.last - step, self.last + step)
            limited = bool(np.any(moved != out))
            out = moved
        return GuardDecision(out, clipped, limited, False)

    def commit(self, applied: ArrayLike, now: float) -> None:
        """Record what the device applied at ``now`` (the origin of the next rate limit)."""
        self.last = np.asarray(applied, dtype=float).reshape(-1).copy()
        self.last_time = float(now)
