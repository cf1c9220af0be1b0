"""Parts of the working-set step QP (:mod:`.working_set`): the relaxed QP and small helpers."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..._qp import solve_dense_warm
from ...errors import ModelError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


def relaxed_qp(metric: FloatArray, f: FloatArray, weight: float, r_out: FloatArray,
               s_out: FloatArray, lo_out: FloatArray, hi_out: FloatArray, r_in: FloatArray,
               s_in: FloatArray, lo_in: FloatArray, hi_in: FloatArray, vlo: FloatArray,
               vhi: FloatArray) -> dict[str, Any] | None:
    """The working-set QP with an L1 slack (weight ``weight``) on each output row, by DAQP.

    ``r_out``/``r_in``: the rows scaled by ``s_out``/``s_in``, with their bounds; ``vlo``,
    ``vhi``: the simple bounds. The multipliers come back unscaled, as the QP's answer of
    :meth:`.working_set.WorkingSetQP._solve_qp`; None if DAQP fails.
    """
    p, k = f.size, r_out.shape[0]
    # relaxed: variables [w; s], rows lo - s <= r w, r w - s <= hi (s >= 0, one per row)
    hess = np.zeros((p + k, p + k))
    hess[:p, :p] = metric
    hess[p:, p:] = np.eye(k)
    lin = np.concatenate((f, np.full(k, weight)))
    eye_k = np.diag(s_out)
    up = np.hstack((r_out, -eye_k))
    dn = np.hstack((r_out, eye_k))
    r_in_x = np.hstack((r_in, np.zeros((r_in.shape[0], k))))
    rows = np.vstack((r_in_x, up, dn))
    inf = np.full(k, np.inf)
    lower = np.concatenate((vlo, np.zeros(k), lo_in, -inf, lo_out))
    upper = np.concatenate((vhi, inf, hi_in, hi_out, inf))
    sol = solve_dense_warm(hess, lin, rows, lower, upper, p + k)
    if sol.x is None and sol.status != "infeasible":
        sol = other_solver(hess, lin, rows, lower, upper, p + k)
    if sol is None or sol.x is None:
        return None
    lam = sol.multipliers
    ni = r_in.shape[0]
    mu = lam[p + k + ni:p + k + ni + k] + lam[p + k + ni + k:]
    slack = np.maximum(sol.x[p:], 0.0)
    return {"w": sol.x[:p], "bounds": lam[:p], "in": lam[p + k:p + k + ni] * s_in,
            "out": mu * s_out, "slack": slack,
            "slack_side": np.where(lam[p + k + ni + k:] < 0, -1.0, 1.0)}


def other_solver(hess: FloatArray, lin: FloatArray, rows: FloatArray, lower: FloatArray,
                  upper: FloatArray, n: int) -> Any:
    """A working-set QP by an interior-point solver where DAQP failed on it (a three-phase LV
    feeder's first relaxed QP: 744 slack rows, unbounded reactive inputs; Clarabel and HiGHS
    solve it, verified); None when no other installed solver solves it.

    Parameters
    ----------
    hess, lin : ndarray
        The QP's cost.
    rows : ndarray
        Its general rows.
    lower, upper : ndarray
        The ``n`` simple bounds, then the rows' bounds.
    n : int
        Number of variables.

    Returns
    -------
    QPSolution or None
    """
    from ..._qp.once import solve_qp_once
    from ..._qp.registry import available_solvers

    have = available_solvers()
    for name in ("clarabel", "highs", "piqp", "proxqp", "osqp"):
        if name in have:
            try:
                sol = solve_qp_once(hess, lin, rows, lower[:n], upper[:n], lower[n:],
                                    upper[n:], solver=name)
            except Exception:  # noqa: BLE001 - an unverified answer: the next solver
                continue
            if sol.x is not None:
                return sol
    return None


def conflicts_beyond_floor(sol: dict[str, Any], lower: FloatArray, upper: FloatArray,
                           alpha: float) -> bool:
    """Whether a relaxed working-set QP's answer (:func:`relaxed_qp`) relaxes a row by more than
    :data:`.relaxed.NUMERICAL_RELAXATION` of its bound (at least 1): the rows of the working set
    then cannot be met together, and neither can the full QP's (``on_infeasible="raise"``
    stops there instead of growing the relaxed QP to every violated row).

    Parameters
    ----------
    sol : dict
        The relaxed QP's answer (``slack`` and ``slack_side`` per working-set row).
    lower, upper : ndarray
        The working-set rows' bounds.
    alpha : float
        The step size (the output relaxation is ``alpha * slack``).

    Returns
    -------
    bool
    """
    from .relaxed import relaxation_floor

    bound = np.where(sol["slack_side"] > 0, upper, lower)
    return bool(np.any(alpha * sol["slack"] > relaxation_floor(bound)))


def worst_facets(bad: NDArray[np.bool_], nxt: FloatArray | None, lower: FloatArray,
                 upper: FloatArray, scale: FloatArray, unit_of: IntArray) -> IntArray:
    """Of the violated general input rows ``bad``, the ``ADD_FACETS_PER_UNIT`` (of
    :mod:`.working_set`) most violated (scaled by ``scale``) of each unit (``unit_of``: the
    rows sharing their first variable), at the rows' values ``nxt``.

    Parameters
    ----------
    bad : ndarray of bool
        The violated rows.
    nxt : ndarray or None
        The rows' values at the QP's answer.
    lower, upper, scale, unit_of : ndarray
        The rows' bounds, scales and units.

    Returns
    -------
    ndarray of int
    """
    from .working_set import ADD_FACETS_PER_UNIT

    idx = np.flatnonzero(bad)
    if nxt is None or idx.size <= 1:
        return idx
    excess = np.maximum(nxt[idx] - upper[idx], lower[idx] - nxt[idx]) * scale[idx]
    order = np.lexsort((-excess, unit_of[idx]))
    unit = unit_of[idx[order]]
    rank = np.arange(unit.size) - np.searchsorted(unit, unit)  # place within its unit
    return np.sort(idx[order[rank < ADD_FACETS_PER_UNIT]])


def _signs(index: IntArray, lam: FloatArray) -> dict[int, float]:
    """Row -> active side (+1 upper, -1 lower) of the rows ``index`` with a nonzero multiplier."""
    act = np.flatnonzero(lam)
    return dict(zip(index[act].tolist(), np.sign(lam[act]).tolist(), strict=True))


def _nearest(value: FloatArray, reach: Any, lower: FloatArray, upper: FloatArray,
             most: int) -> IntArray:
    """Up to ``most`` rows that ``reach`` may take past a bound, closest (relative) first."""
    gap = np.minimum(upper - value, value - lower) - reach
    cand = np.flatnonzero(gap < 0.0)
    if cand.size > most:
        cand = cand[np.argsort(gap[cand] / (np.abs(value[cand]) + 1e-12))[:most]]
    return cand


def _call(fun: Any, arg: Any, shape: tuple[int, ...], name: str, where: Callable[[], str]
          ) -> FloatArray:
    """Call a sensitivity operator's method; ModelError(culprit="sensitivity") on failure."""
    try:
        out = np.asarray(fun(arg), dtype=np.float64)
    except Exception as exc:  # noqa: BLE001 - every failure of the model is the model's
        raise ModelError(f"sensitivity(u).{name} raised {type(exc).__name__}: {exc} ({where()})",
                         culprit="sensitivity") from exc
    if out.shape != shape:
        raise ModelError(f"sensitivity(u).{name} must return shape {shape}, got {out.shape} "
                         f"({where()})", culprit="sensitivity")
    if not np.isfinite(out).all():
        raise ModelError(f"sensitivity(u).{name} returned non-finite entries ({where()})",
                         culprit="sensitivity")
    return out
