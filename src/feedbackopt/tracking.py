"""Tracking a moving optimum: tracking error and dynamic regret against a per-step optimum.

Re-exported by :mod:`feedbackopt.analysis`. For a time-varying problem with optimum ``u*_t`` and
reduced cost ``Phi~_t`` (Colombino, Dall'Anese and Bernstein, "Online optimization as a
feedback controller"):

.. math::

    e_t = \\|u_t - u^*_t\\|, \\qquad
    R_T = \\sum_{t=1}^{T} \\big(\\tilde\\Phi_t(u_t) - \\tilde\\Phi_t(u^*_t)\\big).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InvalidArgumentError, ShapeError

FloatArray = NDArray[np.float64]

__all__ = ["TrackingSummary", "tracking_error", "dynamic_regret", "tracking_summary"]


def _as_series(value: ArrayLike, name: str, ndim: int) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if ndim == 2 and arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != ndim or arr.shape[0] == 0:
        raise ShapeError(f"{name} must be a non-empty {'(T, p) array' if ndim == 2 else '(T,) array'}"
                         f" with time on axis 0, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidArgumentError(f"{name} must be finite; it holds NaN or inf entries")
    return arr


def tracking_error(u: ArrayLike, optimum: ArrayLike, *, relative: bool = False) -> FloatArray:
    """Per-step tracking error ``e_t = ||u_t - u*_t||_2``.

    Parameters
    ----------
    u : array_like (T, p)
        The inputs, time on axis 0 (e.g. the input held in each interval).
    optimum : array_like (T, p)
        The optimum of each step's problem.
    relative : bool
        Divide by ``max(||u*_t||, 1e-12)``.

    Returns
    -------
    ndarray (T,)

    Raises
    ------
    ShapeError
        If the shapes differ (naming both).
    InvalidArgumentError
        If an entry is not finite.
    """
    uu = _as_series(u, "u", 2)
    opt = _as_series(optimum, "optimum", 2)
    if uu.shape != opt.shape:
        raise ShapeError(f"u and optimum must have the same shape (T, p), got {uu.shape} and "
                         f"{opt.shape}")
    err = np.linalg.norm(uu - opt, axis=1)
    if relative:
        err = err / np.maximum(np.linalg.norm(opt, axis=1), 1e-12)
    return err


def dynamic_regret(cost: ArrayLike, optimal_cost: ArrayLike) -> FloatArray:
    """Cumulative dynamic regret ``R_t = sum_{s <= t} (Phi~_s(u_s) - Phi~_s(u*_s))``.

    Parameters
    ----------
    cost : array_like (T,)
        The reduced cost of each step's problem at the applied input.
    optimal_cost : array_like (T,)
        The optimal value of each step's problem.

    Returns
    -------
    ndarray (T,)
        The running sum; its last entry is the regret over the horizon. Terms may be negative
        where the applied input is infeasible (a violated constraint can buy cost).

    Raises
    ------
    ShapeError
        If the lengths differ.
    """
    c = _as_series(cost, "cost", 1)
    c_star = _as_series(optimal_cost, "optimal_cost", 1)
    if c.shape != c_star.shape:
        raise ShapeError(f"cost and optimal_cost must have the same length, got {c.size} and "
                         f"{c_star.size}")
    return np.cumsum(c - c_star)


@dataclass(frozen=True)
class TrackingSummary:
    """Tracking over a horizon of T steps.

    Attributes
    ----------
    mean_error, max_error : float
        Of ``e_t``.
    regret : float
        ``R_T``.
    regret_per_step : float
        ``R_T / T``.
    """

    mean_error: float
    max_error: float
    regret: float
    regret_per_step: float


def tracking_summary(u: ArrayLike, optimum: ArrayLike, cost: ArrayLike,
                     optimal_cost: ArrayLike) -> TrackingSummary:
    """:func:`tracking_error` and :func:`dynamic_regret` in one record.

    Parameters
    ----------
    u, optimum : array_like (T, p)
    cost, optimal_cost : array_like (T,)

    Returns
    -------
    TrackingSummary
    """
    err = tracking_error(u, optimum)
    reg = dynamic_regret(cost, optimal_cost)
    if reg.size != err.size:
        raise ShapeError(f"cost has {reg.size} steps, u has {err.size}")
    return TrackingSummary(float(err.mean()), float(err.max()), float(reg[-1]),
                           float(reg[-1] / reg.size))
