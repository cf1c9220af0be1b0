"""2-D polygon geometry for :mod:`.polygon_dual` (part of the QP layer, :mod:`feedbackopt._qp`).

A unit's capability polygon ``{x in R^2: nrm x <= c}`` by its vertices (computed once per
problem), and the normal-cone decomposition that gives the multipliers of its rows at a
projection.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

__all__ = ["GEOM_TOL", "cone_combination", "polygon_vertices", "tight_cones"]

#: a vertex or a tight row within this (relative to the polygon's size)
GEOM_TOL = 1e-9


def polygon_vertices(nrm: FloatArray, c: FloatArray) -> FloatArray | None:
    """The vertices of ``{x in R^2: nrm x <= c}`` counter-clockwise, or None if it is empty
    or unbounded."""
    k = c.size
    if k < 2:
        return None
    lens = np.hypot(nrm[:, 0], nrm[:, 1])
    # unbounded if a direction d has nrm d <= 0 for every row: try each row's edge directions
    cand = np.concatenate((np.stack((-nrm[:, 1], nrm[:, 0]), 1), np.stack((nrm[:, 1], -nrm[:, 0]), 1)))
    lens2 = np.concatenate((lens, lens))
    cand = cand / np.where(lens2 > 0, lens2, 1.0)[:, None]
    if np.any(np.all(nrm @ cand.T <= 1e-12 * lens[:, None], axis=0)):
        return None
    i, j = np.triu_indices(k, 1)
    det = nrm[i, 0] * nrm[j, 1] - nrm[i, 1] * nrm[j, 0]
    ok = np.abs(det) > 1e-12 * lens[i] * lens[j]
    i, j, det = i[ok], j[ok], det[ok]
    x = (c[i] * nrm[j, 1] - c[j] * nrm[i, 1]) / det
    y = (nrm[i, 0] * c[j] - nrm[j, 0] * c[i]) / det
    pts = np.stack((x, y), axis=1)
    size = 1.0 + float(np.max(np.abs(pts), initial=0.0))
    feas = np.all(nrm @ pts.T <= c[:, None] + GEOM_TOL * size * lens[:, None], axis=0)
    pts = pts[feas]
    if not pts.shape[0]:
        return None
    keep: list[FloatArray] = []
    for p in pts:  # one of each cluster of coincident vertices
        if not any(np.max(np.abs(p - q)) <= GEOM_TOL * size for q in keep):
            keep.append(p)
    v = np.array(keep)
    centre = v.mean(axis=0)
    return v[np.argsort(np.arctan2(v[:, 1] - centre[1], v[:, 0] - centre[0]))]


def cone_combination(nrm: FloatArray, d: FloatArray) -> FloatArray | None:
    """``lam >= 0`` with ``nrm' lam = d`` using one or two of the rows ``nrm``; None if none."""
    dn = float(np.hypot(*d))
    best: FloatArray | None = None
    for a in range(nrm.shape[0]):
        na = nrm[a]
        l_a = float(na @ d) / float(na @ na)
        if l_a >= 0 and np.hypot(*(d - l_a * na)) <= 1e-8 * dn:
            best = np.zeros(nrm.shape[0])
            best[a] = l_a
            return best
    for a in range(nrm.shape[0]):
        for b in range(a + 1, nrm.shape[0]):
            mat = np.array([[nrm[a, 0], nrm[b, 0]], [nrm[a, 1], nrm[b, 1]]])
            det = mat[0, 0] * mat[1, 1] - mat[0, 1] * mat[1, 0]
            if abs(det) <= 1e-12 * np.hypot(*nrm[a]) * np.hypot(*nrm[b]):
                continue
            lab = np.linalg.solve(mat, d)
            if np.all(lab >= -1e-10 * dn / max(np.hypot(*nrm[a]), np.hypot(*nrm[b]))):
                best = np.zeros(nrm.shape[0])
                best[[a, b]] = np.maximum(lab, 0.0)
                return best
    return None


def tight_cones(cn: FloatArray, tight: BoolArray, d: FloatArray, dn: FloatArray,
                todo: BoolArray, lam: FloatArray) -> BoolArray:
    """Per unit (``todo``), ``d`` as a nonnegative combination of its tight rows' normals
    ``cn``, for the usual cases at once: one tight row (``d`` a multiple of its normal) or two
    of independent normals (the 2x2 system). The multipliers go into ``lam``; returns the
    mask of the units so handled (the others: :func:`cone_combination`, one by one)."""
    n_tight = tight.sum(axis=1)
    ok = np.zeros(todo.size, dtype=bool)
    sel = np.flatnonzero(todo & (n_tight == 1))
    if sel.size:
        j = np.argmax(tight[sel], axis=1)
        nrm = cn[sel, j]
        lj = np.einsum("uj,uj->u", nrm, d[sel]) / np.einsum("uj,uj->u", nrm, nrm)
        res = np.hypot(*(d[sel] - lj[:, None] * nrm).T)
        good = (lj >= 0) & (res <= 1e-8 * dn[sel])
        lam[sel[good], j[good]] = lj[good]
        ok[sel[good]] = True
    sel = np.flatnonzero(todo & (n_tight == 2))
    if sel.size:
        order = np.argsort(~tight[sel], axis=1, kind="stable")[:, :2]
        a, b = cn[sel, order[:, 0]], cn[sel, order[:, 1]]
        det = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
        sing = np.abs(det) <= 1e-12 * np.hypot(*a.T) * np.hypot(*b.T)
        dd = np.where(sing, 1.0, det)
        la = (d[sel, 0] * b[:, 1] - d[sel, 1] * b[:, 0]) / dd
        lb = (a[:, 0] * d[sel, 1] - a[:, 1] * d[sel, 0]) / dd
        floor = -1e-10 * dn[sel] / np.maximum(np.hypot(*a.T), np.hypot(*b.T))
        good = ~sing & (la >= floor) & (lb >= floor)
        lam[sel[good], order[good, 0]] = np.maximum(la[good], 0.0)
        lam[sel[good], order[good, 1]] = np.maximum(lb[good], 0.0)
        ok[sel[good]] = True
    return ok
