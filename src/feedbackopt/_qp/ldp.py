"""The least-distance QP of the reduced step (part of the QP layer, :mod:`feedbackopt._qp`).

``min 1/2 |z|^2 + c'z  s.t.  zlo <= z <= zhi,  lo <= A z <= hi``: the form the step QP of
eq. (11) takes in :mod:`.structured`'s reduced variables (identity Hessian). From a good
guess of the active set (the last step's), :func:`ldp_active_set` solves it in one or two
primal-dual active-set iterations, each one Cholesky factorization of the active rows'
Gram matrix; when the guess is poor it gives up after :data:`LDP_MAX_ITER` iterations and
:func:`solve_ldp` hands the QP to DAQP, warm-started from where it stopped.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .registry import _DAQP_SETTINGS, _import_daqp

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

__all__ = ["LDP_MAX_ITER", "ldp_active_set", "solve_ldp"]


def solve_ldp(c: FloatArray, amat: FloatArray, lower: FloatArray, upper: FloatArray,
                  n_z: int, start_bounds: FloatArray | None, start_rows: FloatArray | None,
                  n_sel: int, stats: dict[str, int] | None = None, *, max_iter: int | None = None
                  ) -> tuple[FloatArray, FloatArray] | None:
    """The LDP ``min 1/2 |z|^2 + c'z`` on bounds and rows: :func:`ldp_active_set` (at most
    ``max_iter`` iterations, default :data:`LDP_MAX_ITER`), else DAQP.

    ``stats``, if given, counts the solves that went to DAQP (key ``"daqp"``)."""
    m = amat.shape[0]
    sb = np.zeros(n_z) if start_bounds is None else np.sign(start_bounds)
    sr = np.zeros(m)
    if start_rows is not None:
        sr[n_sel:] = np.sign(start_rows)
    got = ldp_active_set(c, lower[:n_z], upper[:n_z], amat, lower[n_z:], upper[n_z:], sb, sr,
                         max_iter=max_iter)
    if got is not None:
        return got[0], np.concatenate((got[1], got[2]))
    if stats is not None:
        stats["daqp"] = stats.get("daqp", 0) + 1
    daqp = _import_daqp()
    sense = np.zeros(lower.size, dtype=np.intc)
    kwargs: dict[str, Any] = dict(_DAQP_SETTINGS)
    ds = np.concatenate((sb, sr))
    if np.any(ds):
        kwargs["dual_start"] = ds
    args = (np.eye(n_z), c, np.ascontiguousarray(amat), upper, lower, sense)
    x, _, flag, info = daqp.solve(*args, **kwargs)
    if flag < 1 and "dual_start" in kwargs:
        del kwargs["dual_start"]
        x, _, flag, info = daqp.solve(*args, **kwargs)
    if flag < 1:
        return None
    return np.asarray(x, dtype=np.float64), np.asarray(info["lam"], dtype=np.float64)


#: most iterations of :func:`ldp_active_set` (then the caller falls back to DAQP)
LDP_MAX_ITER = 4


def ldp_active_set(c: FloatArray, zlo: FloatArray, zhi: FloatArray, a: FloatArray,
                   lo: FloatArray, hi: FloatArray, sb: FloatArray, sr: FloatArray,
                   max_iter: int | None = None
                   ) -> tuple[FloatArray, FloatArray, FloatArray, int] | None:
    """``min 1/2 |z|^2 + c'z  s.t.  zlo <= z <= zhi,  lo <= a z <= hi`` by a primal-dual
    active-set iteration (semismooth Newton on the KKT conditions), warm-started.

    ``sb``, ``sr``: the guessed active sides (+1 upper, -1 lower, 0 inactive) of the bounds
    and the rows (changed in place). Each iteration solves the equality QP of the guess
    (the rows' Gram matrix on the free variables, Cholesky), then frees the constraints
    whose multiplier has the wrong sign and adds the violated ones (of the rows at most as
    many as are active, the most violated first). Returns ``(z, lam_bounds, lam_rows,
    iterations)`` with DAQP's signs once the KKT conditions hold, or None when the guess
    repeats, the Gram matrix is singular or ``max_iter`` (default :data:`LDP_MAX_ITER`)
    iterations are reached.
    """
    import scipy.linalg as sla

    n, m = c.size, a.shape[0]
    sb[(sb > 0) & ~np.isfinite(zhi)] = 0.0
    sb[(sb < 0) & ~np.isfinite(zlo)] = 0.0
    sr[(sr > 0) & ~np.isfinite(hi)] = 0.0
    sr[(sr < 0) & ~np.isfinite(lo)] = 0.0
    scale = 1.0 + float(np.max(np.abs(c), initial=0.0))
    seen: set[bytes] = set()
    for it in range(1, (LDP_MAX_ITER if max_iter is None else max_iter) + 1):
        key = sb.tobytes() + sr.tobytes()
        if key in seen:
            return None
        seen.add(key)
        bnd = sb != 0.0
        free = ~bnd
        s_idx = np.flatnonzero(sr)
        z = np.where(sb > 0, zhi, np.where(sb < 0, zlo, 0.0))
        mu = np.zeros(s_idx.size)
        if s_idx.size:
            a_s = a[s_idx]
            a_sf = a_s[:, free]
            r_s = np.where(sr[s_idx] > 0, hi[s_idx], lo[s_idx]) - a_s[:, bnd] @ z[bnd]
            gram = a_sf @ a_sf.T
            fac = _cholesky(gram)
            if fac is None:  # dependent active rows: keep a largest independent subset
                keep = _independent(gram)
                sr[s_idx[np.setdiff1d(np.arange(s_idx.size), keep)]] = 0.0
                s_idx, a_s, a_sf, r_s = s_idx[keep], a_s[keep], a_sf[keep], r_s[keep]
                gram = gram[np.ix_(keep, keep)]
                fac = _cholesky(gram)
                if fac is None:
                    return None
            mu = sla.cho_solve(fac, -(a_sf @ c[free]) - r_s, check_finite=False)
            z[free] = -c[free] - a_sf.T @ mu
            lam_b = np.zeros(n)
            lam_b[bnd] = -(z[bnd] + c[bnd] + a_s[:, bnd].T @ mu)
        else:
            z[free] = -c[free]
            lam_b = np.zeros(n)
            lam_b[bnd] = -(z[bnd] + c[bnd])
        lam_r = np.zeros(m)
        lam_r[s_idx] = mu
        az = a @ z
        tol = 1e-10 * (1.0 + float(np.max(np.abs(az), initial=0.0)) + float(np.max(np.abs(z))))
        tol_d = 1e-12 * (scale + float(np.max(np.abs(lam_r), initial=0.0)))
        z_hi = free & (z > zhi + tol)
        z_lo = free & (z < zlo - tol)
        inactive = sr == 0.0
        r_hi = inactive & (az > hi + tol)
        r_lo = inactive & (az < lo - tol)
        wrong_b = bnd & (lam_b * sb < -tol_d)
        wrong_r = ~inactive & (lam_r * sr < -tol_d)
        if not (z_hi.any() or z_lo.any() or r_hi.any() or r_lo.any() or wrong_b.any()
                or wrong_r.any()):
            lam_b[~bnd] = 0.0
            return z, lam_b, lam_r, it
        sb[z_hi], sb[z_lo], sb[wrong_b] = 1.0, -1.0, 0.0
        sr[wrong_r] = 0.0
        add = np.flatnonzero(r_hi | r_lo)
        most = max(8, s_idx.size)
        if add.size > most:
            excess = np.maximum(az[add] - hi[add], lo[add] - az[add])
            add = add[np.argsort(-excess)[:most]]
        sr[add] = np.where(az[add] > hi[add], 1.0, -1.0)
    return None


def _cholesky(gram: FloatArray) -> Any:
    """scipy's Cholesky factor of ``gram``, or None if it is (nearly) singular."""
    import scipy.linalg as sla

    try:
        fac = sla.cho_factor(gram, check_finite=False)
    except sla.LinAlgError:
        return None
    diag = np.diag(fac[0])
    if diag.size and diag.min() <= 1e-7 * max(float(diag.max()), 1e-300):
        return None
    return fac


def _independent(gram: FloatArray) -> IntArray:
    """Indices of a largest well-conditioned subset of the rows (pivoted Cholesky)."""
    from scipy.linalg import lapack

    c, piv, rank, _ = lapack.dpstrf(gram, lower=0, tol=1e-12 * max(float(np.max(np.diag(gram),
                                                                              initial=0.0)), 1e-300))
    return np.sort(piv[:rank] - 1)
