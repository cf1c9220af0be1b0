"""The verification of every QP answer: the KKT conditions, relative to the data's scale.

A backend's answer becomes a step only if its primal feasibility, stationarity and
complementarity residuals (:func:`verify_solution`) are within :data:`PRIMAL_TOL` and
:data:`DUAL_TOL`; otherwise :class:`~feedbackopt.errors.SolverError`.
"""

from __future__ import annotations

import math

import numpy as np

from .. import _kernels
from ..errors import SolverError
from .solution import DUAL_TOL, PRIMAL_TOL, FloatArray, Matrix, QPSolution

__all__ = ["verify_solution"]

_isfinite = math.isfinite


def verify_solution(
    H: Matrix,  # noqa: N803
    f: FloatArray,
    R: Matrix | None,  # noqa: N803
    lower: FloatArray,
    upper: FloatArray,
    x: FloatArray,
    multipliers: FloatArray,
    n_var_bounds: int,
) -> tuple[float, float, float]:
    """Residuals of the KKT conditions of a QP solution, each relative to the data's scale.

    With ``v = [x (if bounded); R x]``, signed multipliers ``lam`` and ``E = [I; R]``:

    * primal: ``max_i max(lower_i - v_i, v_i - upper_i, 0) / (1 + ||v||)``;
    * dual (stationarity): ``||H x + f + E^T lam|| / (1 + max(||H x||, ||f||, ||E^T lam||))``;
    * complementarity and signs: ``lam_i > 0`` only at an active finite upper bound,
      ``lam_i < 0`` only at an active finite lower bound, measured as
      ``max_i |lam_i| * gap_i / ((1 + ||lam||) (1 + ||v||))``, with the gap to an
      infinite bound counted as ``1e6 (1 + ||v||)``;

    all norms the max norm. Small dense QPs are checked in plain Python (cheaper than
    numpy's per-call cost at that size), larger dense ones in one compiled pass
    (:mod:`feedbackopt._kernels`, when numba is installed), the others with numpy /
    scipy.sparse.

    Parameters
    ----------
    H, f, R, lower, upper
        The QP (see the module docstring); ``lower``/``upper`` hold the simple bounds
        first (``n_var_bounds`` of them), then the rows.
    x, multipliers : ndarray
        The candidate solution.
    n_var_bounds : int
        Number of simple bounds (0 or ``x.size``).

    Returns
    -------
    (primal, dual, complementarity) : tuple of float
    """
    m = 0 if R is None else R.shape[0]
    n = x.size
    dense = isinstance(H, np.ndarray) and (R is None or isinstance(R, np.ndarray))
    if n * (n + m) <= 64 and dense:
        return _verify_small(H, f, R if m else None, lower, upper, x, multipliers, n_var_bounds)
    if dense and _kernels.available():  # one compiled pass (the same residuals)
        rows = np.zeros((0, n)) if R is None else np.ascontiguousarray(R, dtype=np.float64)
        return _kernels.kkt_dense(np.ascontiguousarray(H @ x, dtype=np.float64),
                                  np.ascontiguousarray(f, dtype=np.float64), rows,
                                  np.ascontiguousarray(lower, dtype=np.float64),
                                  np.ascontiguousarray(upper, dtype=np.float64),
                                  np.ascontiguousarray(x, dtype=np.float64),
                                  np.ascontiguousarray(multipliers, dtype=np.float64), n_var_bounds)
    return _kkt_residuals(np.asarray(H @ x, dtype=np.float64), f, R if m else None, lower, upper, x,
                          multipliers, n_var_bounds)


#: above this many entries of a dense R, E^T lam is formed from the rows with a nonzero
#: multiplier only (the others contribute exact zeros)
_GATHER_MIN_ENTRIES = 20000


def _kkt_residuals(
    hx: FloatArray, f: FloatArray, R: Matrix | None, lower: FloatArray, upper: FloatArray,  # noqa: N803
    x: FloatArray, lam: FloatArray, nb: int, bufs: _Buffers | None = None,
) -> tuple[float, float, float]:
    """:func:`verify_solution` given ``hx = H x`` (numpy / scipy.sparse, any size).

    The fewest array passes that still check every entry: one product ``R x`` (every
    row's value, for primal feasibility), ``E^T lam`` over the rows with a nonzero
    multiplier only (a large dense R; the other rows contribute exact zeros, a NaN
    multiplier is nonzero and counted), the four stationarity norms in one reduction,
    the two gaps of every bound in one array, and the complementarity/sign products over
    all bounds and rows. ``bufs``: preallocated work arrays (a persistent workspace).
    """
    n = x.size
    m = 0 if R is None else R.shape[0]
    nv = nb + m
    if bufs is None or bufs.shape != (n, nv):
        bufs = _Buffers(n, nv)
    # w's rows, each reduced by one max (entries past a row's length stay 0):
    # 0-3: |H x|, |f|, |E^T lam|, |H x + f + E^T lam| (n); 4: |v|, 5: v - upper, 6: lower - v,
    # 7: |lam| (nv), with v = [x (if bounded); R x]
    w = bufs.w
    v = bufs.v
    if nb:
        v[:nb] = x
    st = w[:4, :n]
    st[0] = hx
    st[1] = f
    et = st[2]
    if R is not None:
        lr = lam[nb:]
        if isinstance(R, np.ndarray):
            np.matmul(R, x, out=v[nb:])
            act = lr.nonzero()[0] if R.size >= _GATHER_MIN_ENTRIES else None
            if act is not None and 4 * act.size < m:
                np.matmul(lr[act], R[act], out=et)
            else:
                np.matmul(lr, R, out=et)
        else:
            v[nb:] = R @ x
            et[:] = R.T @ lr
        if nb:
            et += lam[:nb]
    elif nb:
        et[:] = lam[:nb]
    else:
        et[:] = 0.0
    np.add(st[0], st[1], out=st[3])
    st[3] += et
    np.abs(st, out=st)
    if nv:
        np.abs(v, out=w[4, :nv])
        np.subtract(v, upper, out=w[5, :nv])
        np.subtract(lower, v, out=w[6, :nv])
        np.abs(lam, out=w[7, :nv])
    # NaN anywhere in x, lam or the products propagates through the max (and fails the check)
    r = _max(w, axis=1).tolist()
    dual = r[3] / (1.0 + max(r[0], r[1], r[2]))
    if nv == 0:
        return 0.0, dual, 0.0
    if not (r[5] == r[5] and r[6] == r[6]):  # NaN in a bound (Python's max would skip it)
        return math.nan, dual, math.nan
    vscale = 1.0 + r[4]
    primal = max(r[5], r[6], 0.0) / vscale
    # complementarity and signs: lam > 0 pairs with the upper gap upper - v = -w[5], lam < 0
    # with the lower one v - lower = -w[6] (lam = 0 contributes 0); gaps capped at 1e6 vscale
    ngap = bufs.gap
    np.copyto(ngap, w[6, :nv])
    np.copyto(ngap, w[5, :nv], where=lam > 0.0)
    np.maximum(ngap, -1e6 * vscale, out=ngap)
    ngap *= w[7, :nv]
    comp = -float(_min(ngap))  # NaN stays NaN and fails the check
    return primal, dual, (comp if comp > 0.0 or comp != comp else 0.0) / ((1.0 + r[7]) * vscale)


class _Buffers:
    """Work arrays of :func:`_kkt_residuals` for n variables and nv bounds and rows."""

    __slots__ = ("gap", "shape", "v", "w")

    def __init__(self, n: int, nv: int) -> None:
        self.shape = (n, nv)
        self.v = np.empty(nv)
        self.w = np.zeros((8, max(n, nv)))
        self.gap = np.empty(nv)


def _verify_small(H, f, R, lower, upper, x, lam, nb, h_rows=None):  # noqa: ANN001, ANN202, N803, C901
    """:func:`verify_solution` in plain Python, for a few variables and rows (``h_rows``: H as lists)."""
    nan = math.nan
    xs = x.tolist()
    ls = lam.tolist()
    for t in xs:
        if not _isfinite(t):
            return nan, nan, nan
    for t in ls:
        if not _isfinite(t):
            return nan, nan, nan
    n = len(xs)
    et = ls[:nb] if nb else [0.0] * n
    v = xs[:] if nb else []
    if R is not None:
        k = nb
        for row in R.tolist():
            s = 0.0
            for j in range(n):
                s += row[j] * xs[j]
            v.append(s)
            li = ls[k]
            k += 1
            if li != 0.0:
                for j in range(n):
                    et[j] += row[j] * li
    stat = 0.0
    scale = 0.0
    fs = f.tolist()
    for i, row in enumerate(H.tolist() if h_rows is None else h_rows):
        s = 0.0
        for j in range(n):
            s += row[j] * xs[j]
        r = abs(s + fs[i] + et[i])
        stat = r if r > stat else stat
        big = max(abs(s), abs(fs[i]), abs(et[i]))
        scale = big if big > scale else scale
    if not _isfinite(stat):
        return nan, nan, nan
    dual = stat / (1.0 + scale)
    if not v:
        return 0.0, dual, 0.0
    vscale = 1.0 + max(map(abs, v))
    cap = 1e6 * vscale
    primal = 0.0
    comp = 0.0
    lmax = 0.0
    for vi, a, b, li in zip(v, lower.tolist(), upper.tolist(), ls, strict=True):
        primal = max(primal, a - vi, vi - b)
        if li > 0.0:
            comp = max(comp, li * min(b - vi, cap))
            lmax = li if li > lmax else lmax
        elif li < 0.0:
            comp = max(comp, -li * min(vi - a, cap))
            lmax = -li if -li > lmax else lmax
    return primal / vscale, dual, comp / ((1.0 + lmax) * vscale)


_max = np.maximum.reduce  # the ufunc's own reduce: no np.max wrapper per call (hot path)
_min = np.minimum.reduce


def _amax(a: FloatArray) -> float:
    return float(_max(np.abs(a))) if a.size else 0.0


def _check(
    solver: str, H: Matrix, f: FloatArray, R: Matrix | None, lower: FloatArray,  # noqa: N803
    upper: FloatArray, sol: QPSolution,
) -> QPSolution:
    """Raise SolverError unless ``sol`` satisfies the KKT conditions within tolerance."""
    assert sol.x is not None
    res = verify_solution(H, f, R, lower, upper, sol.x, sol.multipliers, sol.n_var_bounds)
    # NaN anywhere makes a residual NaN: "not <=" catches it
    if not (res[0] <= PRIMAL_TOL and res[1] <= DUAL_TOL and res[2] <= DUAL_TOL):
        _raise_unverified(solver, res)
    return sol


def _raise_unverified(solver: str, res: tuple[float, float, float]) -> None:
    primal, dual, comp = res
    raise SolverError(
            f"QP solver {solver!r} reported success, but its answer does not verify: "
            f"primal infeasibility {primal:.2g}, stationarity residual {dual:.2g}, "
            f"complementarity/sign residual {comp:.2g} (tolerances {PRIMAL_TOL:g}, "
            f"{DUAL_TOL:g}); try solver='daqp' or another backend"
        )

