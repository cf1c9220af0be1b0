"""The metric G(u) of eq. (7) for :class:`~feedbackopt.ProjectedGradient`: given, callable or
the identity; checked; and the scale ``||G^-1 grad Phi~(u_0)||`` of the relative stopping rule."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._validation import as_matrix, check_spd
from ..errors import InvalidArgumentError, ModelError
from .base import warn_extreme_scale

FloatArray = NDArray[np.float64]


def bind_metric(ctrl: Any, metric: Any, p: int) -> None:
    """Set the controller's metric state from its ``metric`` option (None, callable, matrix).

    Parameters
    ----------
    ctrl : ProjectedGradient
        The controller (``_metric``, ``_metric_fun``, ``_metric_given`` are set).
    metric : callable, array_like or None
        The option: G(u), a constant SPD matrix, or None for the identity.
    p : int
        Number of inputs.
    """
    ctrl._metric_fun = None
    ctrl._metric_given = metric is not None
    if metric is None:
        ctrl._metric = None  # the identity, built for the chosen backend
    elif callable(metric):
        ctrl._metric_fun = metric
        ctrl._metric = None
    else:
        ctrl._metric = check_spd(as_matrix(metric, "metric", shape=(p, p)), "metric")
        diag = np.abs(np.asarray(ctrl._metric.diagonal(), dtype=float))
        warn_extreme_scale("the metric's diagonal", float(diag.min()), float(diag.max()))


def metric_at(ctrl: Any, u: FloatArray) -> Any:
    """The metric G(u) of eq. (7), checked (shape (p, p), finite, symmetric, SPD).

    Parameters
    ----------
    ctrl : ProjectedGradient
        The controller.
    u : ndarray (p,)
        The input.

    Returns
    -------
    ndarray or sparse matrix (p, p)

    Raises
    ------
    ModelError
        With ``culprit="metric"`` if a callable metric raises or returns anything else.
    """
    if ctrl._metric_fun is None:
        if ctrl._metric is None:
            return np.eye(ctrl.problem.n_inputs)
        return ctrl._metric
    p = ctrl.problem.n_inputs
    try:
        g = np.asarray(ctrl._metric_fun(u), dtype=np.float64)
    except Exception as exc:  # noqa: BLE001 - every failure of the model is the model's
        raise ModelError(f"metric(u) raised {type(exc).__name__}: {exc} ({ctrl._where(u)})",
                         culprit="metric") from exc
    if g.shape != (p, p):
        raise ModelError(f"metric(u) must return shape ({p}, {p}), got {g.shape} "
                         f"({ctrl._where(u)})", culprit="metric")
    if not np.isfinite(g).all():
        raise ModelError(f"metric(u) returned non-finite entries ({ctrl._where(u)})",
                         culprit="metric")
    try:
        return check_spd(g, "metric(u)")
    except InvalidArgumentError as exc:
        raise ModelError(f"{exc} ({ctrl._where(u)})", culprit="metric") from exc


def first_step_scale(ctrl: Any) -> float:
    """``||G^-1 grad Phi~(u_0)||`` of the first step, NaN before it.

    Parameters
    ----------
    ctrl : ProjectedGradient
        The controller, after its first step (the gradient it kept; no model is called).

    Returns
    -------
    float
        The norm, with the metric when it is a constant one (a callable metric: the plain
        norm), computed so that it does not underflow (a metric of 1e300 I).
    """
    f = getattr(ctrl, "_first_gradient", None)
    if f is None:
        return math.nan
    g = ctrl._metric
    if g is None or ctrl._metric_fun is not None:
        return float(np.linalg.norm(f))
    g = g.toarray() if hasattr(g, "toarray") else np.asarray(g)
    d = np.linalg.solve(g, f)
    top = float(np.max(np.abs(d), initial=0.0))
    return top * float(np.linalg.norm(d / top)) if top > 0 else 0.0
