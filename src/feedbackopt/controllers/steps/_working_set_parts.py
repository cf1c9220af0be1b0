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


def spread(add: IntArray, most: int, cache: dict[int, FloatArray],
           rows_of: Callable[[IntArray], FloatArray]) -> IntArray:
    """Of the violated output rows ``add`` (the worst first), at most ``most`` to add to the
    working set: of the ``ADD_SPREAD * most`` worst (:mod:`.working_set`), the worst of each
    group of rows whose largest sensitivity is to the same input (rows of one feeder move
    together: thousands of them violated, a few of each bind), then the next worst to fill
    ``most``. Their rows (``rows_of``) are computed here and cached in ``cache`` (a row left
    out now often comes in later).

    Returns
    -------
    ndarray of int
    """
    from .working_set import ADD_SPREAD

    if ADD_SPREAD <= 1:
        return add[:most]
    cand = add[:ADD_SPREAD * most]
    new = np.array([i for i in cand.tolist() if i not in cache], dtype=np.intp)
    if new.size:
        for i, r in zip(new.tolist(), rows_of(new), strict=True):
            cache[i] = r
    lead = np.array([int(np.argmax(np.abs(cache[i]))) for i in cand.tolist()])
    _, first = np.unique(lead, return_index=True)
    first = np.sort(first)[:most]
    rest = np.setdiff1d(np.arange(cand.size), first)[:most - first.size]
    return cand[np.concatenate((first, rest)).astype(np.intp)]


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


class PolygonDualStep:
    """The working-set QP by :class:`feedbackopt._qp.polygon_dual.PolygonDualQP`: every input
    row of ``U`` held exactly (its polygons by projection), the output rows of the working set
    dualized. Where it applies (the identity metric, ``U`` a product of intervals and bounded
    2-D polygons, :data:`.working_set.POLYGON_DUAL_MIN_INPUTS` inputs or more) it is tried
    before the active-set solvers; an attempt with no verified answer leaves the rest of the
    step and the next 1, 2, 4, ... steps to them.

    Parameters
    ----------
    lb, ub : ndarray
        The simple bounds of ``U``.
    gen : scipy.sparse matrix
        Its general rows (unscaled), with bounds ``lo_g``, ``hi_g``.
    """

    def __init__(self, lb: FloatArray, ub: FloatArray, gen: Any, lo_g: FloatArray,
                 hi_g: FloatArray) -> None:
        self._data = (lb, ub, gen, lo_g, hi_g)
        self._solver: Any = None  # None: not built yet; False: does not apply
        self.mult: dict[int, float] = {}  # output row -> its last multiplier (unscaled)
        self._next = 0
        self._backoff = 1

    def solve(self, step: int, u: FloatArray, f: FloatArray, r_out: FloatArray,
              s_out: FloatArray, lo_out: FloatArray, hi_out: FloatArray, w_out: IntArray,
              alpha: float, *, weight: float | None = None) -> dict[str, Any] | str | None:
        """The working-set QP's answer (as :meth:`.working_set.WorkingSetQP._solve_qp`'s,
        with ``w_in`` the active input rows), its relaxed form's with ``weight`` (the L1
        slack weight, as :func:`relaxed_qp`), ``"infeasible"`` where the QP is certified
        infeasible, or None."""
        from .working_set import STRUCTURED_BACKOFF_MAX

        if self._solver is False or step < self._next:
            return None
        if self._solver is None:
            from ..._qp.polygon_dual import PolygonDualQP

            try:
                self._solver = PolygonDualQP(*self._data)
            except ValueError:
                self._solver = False
                return None
        start = np.array([self.mult.get(i, 0.0) for i in w_out.tolist()]) / s_out
        relax = None if weight is None else (s_out, weight)
        sol = self._solver.solve(f, u, alpha, r_out, lo_out, hi_out, start=start, relax=relax)
        if sol is not None and sol.status == "infeasible":
            return "infeasible"
        if sol is None:
            self._next = step + self._backoff
            self._backoff = min(2 * self._backoff, STRUCTURED_BACKOFF_MAX)
            return None
        self._backoff = 1
        out = sol.lam_rows * s_out
        self.mult = dict(zip(w_out.tolist(), out.tolist(), strict=True))
        act = np.flatnonzero(sol.lam_gen).astype(np.intp)
        got = {"w": sol.x, "bounds": sol.lam_bounds, "in": sol.lam_gen[act], "out": out,
               "slack": sol.slack, "w_in": act}
        if sol.slack is not None:
            got["slack_side"] = np.where(sol.lam_rows < 0, -1.0, 1.0)
        return got
