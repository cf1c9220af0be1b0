"""Problems on a three-phase plant: per-phase voltage bands, a VUF limit, per-phase loadings.

The cost and the capability sets are those of the balanced plant
(:func:`~feedbackopt.grid.setpoint_cost`, :func:`~feedbackopt.grid.capability_set`),
read per input channel: a single-phase inverter's channel is its (P, Q) on its
phase, with the S circle of its rating ``s_inv`` as a polygon.
"""

from __future__ import annotations

import warnings
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..._validation import as_vector
from ...errors import InvalidArgumentError
from ...problem import Problem
from ...sets import Box
from ..problems import capability_set, setpoint_cost
from .plant import ThreePhaseGridPlant

FloatArray = NDArray[np.float64]

__all__ = ["DEFAULT_VUF_LIMIT", "three_phase_output_set", "three_phase_problem"]

#: EN 50160's limit on the voltage-unbalance factor ``|V2| / |V1|`` (10-minute values)
DEFAULT_VUF_LIMIT = 0.02


def _per_phase(value: float | ArrayLike | None, default: FloatArray, n: int, name: str,
               ) -> FloatArray:
    """A limit per (element, phase), bus-major: a scalar, ``(n,)`` per element, ``(n, 3)``."""
    if value is None:
        return default.astype(float).copy()
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(3 * n, float(arr))
    if arr.shape == (n,):
        return np.repeat(as_vector(arr, name, size=n, allow_inf=True), 3)
    if arr.shape == (n, 3):
        return as_vector(arr.ravel(), name, size=3 * n, allow_inf=True)
    if arr.shape == (3 * n,):
        return as_vector(arr, name, size=3 * n, allow_inf=True)
    raise InvalidArgumentError(
        f"{name} must be a number, or one per element ({n},), or per element and phase "
        f"({n}, 3), got shape {arr.shape}")


def three_phase_output_set(plant: ThreePhaseGridPlant, *, v_min: float | ArrayLike | None = None,
                           v_max: float | ArrayLike | None = None,
                           vuf_max: float | ArrayLike | None = DEFAULT_VUF_LIMIT,
                           max_loading: float | ArrayLike | None = None,
                           max_transformer_loading: float | ArrayLike | None = None) -> Box:
    """The output set: a voltage band per (bus, phase), per-phase loading limits, VUF.

    Parameters
    ----------
    plant : ThreePhaseGridPlant
        The plant (its net's limits are the defaults).
    v_min, v_max : float or array_like, optional
        Voltage band (pu): one number, one per bus ``(n_buses,)`` or one per bus and
        phase ``(n_buses, 3)``.
    vuf_max : float or array_like (n_buses,), optional
        Largest VUF per bus (0.02 = 2 %, EN 50160); None: unbounded.
    max_loading, max_transformer_loading : float or array_like, optional
        Per-phase loading limits (1.0 = 100 %), per element or per element and phase.

    Returns
    -------
    Box
    """
    nb, nl, nt = plant.n_buses, plant.n_lines, plant.n_transformers
    lo_v = _per_phase(v_min, plant.v_min, nb, "v_min")
    hi_v = _per_phase(v_max, plant.v_max, nb, "v_max")
    bad = np.flatnonzero(lo_v > hi_v)
    if bad.size:
        i = int(bad[0])
        raise InvalidArgumentError(
            f"v_min > v_max at bus {plant.bus_labels[i // 3]} phase {'abc'[i % 3]}: "
            f"{lo_v[i]:g} > {hi_v[i]:g}")
    line = _per_phase(max_loading, plant.line_max_loading, nl, "max_loading")
    if max_transformer_loading is None and max_loading is not None and np.ndim(max_loading) == 0:
        max_transformer_loading = max_loading
    trafo = _per_phase(max_transformer_loading, plant.transformer_max_loading, nt,
                       "max_transformer_loading")
    for name, arr in (("max_loading", line), ("max_transformer_loading", trafo)):
        if np.any(arr <= 0):
            raise InvalidArgumentError(f"{name} must be > 0")
    if vuf_max is None:
        vuf_hi = np.full(nb, np.inf)
    elif np.ndim(vuf_max) == 0:
        vuf_hi = np.full(nb, float(vuf_max))  # type: ignore[arg-type]
    else:
        vuf_hi = as_vector(vuf_max, "vuf_max", size=nb, allow_inf=True)
    if np.any(vuf_hi <= 0) or not np.all(np.isfinite(vuf_hi) | (vuf_hi == np.inf)):
        raise InvalidArgumentError(f"vuf_max must be > 0 (a fraction: 0.02 = 2 %), got {vuf_max!r}")
    lower = np.concatenate([lo_v, np.full(3 * (nl + nt) + nb, -np.inf)])
    upper = np.concatenate([hi_v, line, trafo, vuf_hi])
    return Box(lower, upper)


def three_phase_problem(plant: ThreePhaseGridPlant, *, v_min: float | ArrayLike | None = None,
                        v_max: float | ArrayLike | None = None,
                        vuf_max: float | ArrayLike | None = DEFAULT_VUF_LIMIT,
                        max_loading: float | ArrayLike | None = None,
                        max_transformer_loading: float | ArrayLike | None = None,
                        facets: int = 32,
                        polygon: Literal["inscribed", "circumscribed"] = "inscribed",
                        voltage_weight: float = 0.0) -> Problem:
    """A :class:`~feedbackopt.Problem` on a three-phase plant.

    The paper's problem (Häberle et al. 2021, eq. (1)): minimize the set-point cost
    over the inverters' capability sets (single-phase units per phase), subject to a
    voltage band per (bus, phase), per-phase loading limits and ``VUF <= vuf_max``.

    Parameters
    ----------
    plant : ThreePhaseGridPlant
        The plant.
    v_min, v_max, vuf_max, max_loading, max_transformer_loading : optional
        See :func:`three_phase_output_set`.
    facets, polygon : int, str
        The S circle's polygon, see :func:`~feedbackopt.grid.capability_set`.
    voltage_weight : float
        Weight of the squared phase-voltage deviation from 1 pu in the cost.

    Returns
    -------
    Problem
        With ``output_names`` set to
        :func:`~feedbackopt.grid.labels.three_phase_output_labels` (the messages name
        buses, branches and phases).
    """
    if not isinstance(plant, ThreePhaseGridPlant):
        raise InvalidArgumentError(
            f"plant must be a ThreePhaseGridPlant, got {type(plant).__name__}")
    cost = setpoint_cost(plant, voltage_weight=voltage_weight)
    u_set = capability_set(plant, facets=facets, polygon=polygon)
    y_set = three_phase_output_set(plant, v_min=v_min, v_max=v_max, vuf_max=vuf_max,
                                   max_loading=max_loading,
                                   max_transformer_loading=max_transformer_loading)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="input_set is unbounded")
        problem = Problem(cost, u_set, y_set)
    from ..labels import three_phase_output_labels  # the messages name buses and phases

    labels = three_phase_output_labels(plant)
    if len(labels) == problem.n_outputs:
        problem.output_names = labels
    return problem
