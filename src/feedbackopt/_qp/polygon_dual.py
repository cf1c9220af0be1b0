"""The step QP of eq. (11) over a product of 2-D polygons, by its dual (:mod:`feedbackopt._qp`).

At feeder scale, with the identity metric, the step QP of
:class:`feedbackopt.ProjectedGradient` is

    min 1/2 ||w||^2 + f'w   s.t.  w in W = (U - u) / alpha,   lo <= R w <= hi,

where ``U`` is a product of intervals and of 2-D polygons (an inverter's capability:
its P and Q, a box cut by the facets of its S circle and its power-factor lines) and
``R`` holds the few hundred dense sensitivity rows of the working set. Where many units
sit on their polygon's boundary (an under-voltage feeder: every inverter at full P
pushing its Q out along the circle), an active-set solver given the facets as rows
carries thousands of them in its active set, and each round of constraint generation
adds the next facet of each unit.

:class:`PolygonDualQP` keeps the polygons out of the QP. For multipliers ``nu`` of the
dense rows, the minimizer over ``W`` is a projection, unit by unit,

    w(nu) = Pi_W(-(f + R' nu)),

exact and cheap (each polygon by its vertices, computed once from ``U``); the dual
function

    g(nu) = 1/2 ||w(nu)||^2 + (f + R' nu)' w(nu) - sum_i sigma_i(nu_i),
    sigma_i(t) = hi_i t (t > 0),  lo_i t (t < 0),

is concave and piecewise quadratic, with gradient ``R w(nu) - b`` (``b_i`` the bound of
the side ``nu_i`` takes). It is maximized by a projected Newton method: the Hessian is
``-R P R'`` with ``P`` the projection's derivative (the identity for a unit inside its
polygon, the edge's tangent for one on an edge, zero at a vertex), damped
(Levenberg-Marquardt) and backtracked (Armijo). A feeder's voltage rows are nearly
parallel and hundreds of units change faces along a step, so the iterate also jumps, every
:data:`POLISH_EVERY` iterations and where it stalls, to the exact answer of the QP on its
faces (:func:`feedbackopt._qp.ldp.solve_ldp`); a warm-started solve tries its start's
faces first (in steady state, the answer). The input rows' multipliers follow per unit
from its normal cone, and the answer is checked by :func:`feedbackopt._qp.verify_solution`
on the full QP (every input row); anything else returns None, and the caller solves the
QP its own way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from numpy.typing import NDArray

from .polygon_geometry import GEOM_TOL, cone_combination, polygon_vertices, tight_cones
from .solution import DUAL_TOL, PRIMAL_TOL
from .structured import _Identity, _Stacked, _units
from .verify import verify_solution

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

__all__ = ["PolygonDualQP", "PolygonDualSolution"]

#: most Newton iterations of one solve (then None: the caller's solver takes the QP)
MAX_ITER = 400
#: every this many Newton iterations, the QP on the faces of the iterate is solved exactly
#: (the iterate jumps there if the dual rises): a feeder's nearly parallel voltage rows and
#: hundreds of units changing faces make the Newton steps short
POLISH_EVERY = 10
#: iterations of the active-set LDP on the faces' QP before it goes to DAQP
POLISH_LDP_ITER = 10
#: a warm-started solve first tries the QP on the faces of its start this many times
WARM_POLISHES = 3
#: the dual's stationarity, relative to the rows' scale, at which the iteration stops
STOP_TOL = 1e-14


@dataclass
class PolygonDualSolution:
    """The answer of :meth:`PolygonDualQP.solve` (signed multipliers, DAQP's convention)."""

    x: FloatArray
    lam_bounds: FloatArray
    lam_gen: FloatArray
    lam_rows: FloatArray
    iterations: int
    status: str  # "optimal" or "infeasible" (x, multipliers then meaningless)
    slack: FloatArray | None  # the relaxed QP's slacks (None: not relaxed)


class PolygonDualQP:
    """The step QP over ``U`` (intervals and 2-D polygons) and dense rows, by its dual.

    Parameters
    ----------
    lb, ub : ndarray (n,)
        Simple bounds of ``U`` (infinite allowed).
    gen : scipy.sparse matrix (F, n)
        The general rows of ``U``, each touching at most two variables, in units of two.
    lo_g, hi_g : ndarray (F,)
        Their bounds.

    Raises
    ------
    ValueError
        If the rows are not separable in units of two variables, or a unit's polygon is
        empty or unbounded (then this solver does not apply).
    """

    def __init__(self, lb: FloatArray, ub: FloatArray, gen: Any, lo_g: FloatArray,
                 hi_g: FloatArray) -> None:
        n = lb.size
        g = sp.csr_matrix(gen, dtype=np.float64)
        g.sum_duplicates()
        units = _units(n, g)
        if units is None:
            raise ValueError("gen: rows must touch at most two variables each, in units of two")
        var_unit, ua, ub_ = units
        self.n, self.gen = n, g
        self.n_gen = g.shape[0]
        self.lb, self.ub = np.asarray(lb, float), np.asarray(ub, float)
        self.lo_g, self.hi_g = np.asarray(lo_g, float), np.asarray(hi_g, float)
        self.ua, self.ub_ = ua, ub_
        self.free = np.flatnonzero(var_unit < 0)  # variables in no unit: intervals
        self._build_constraints(var_unit)
        self._build_vertices()
        self._settled = False  # the last solve ended on its start's faces

    # -- set-up: each unit's constraints (nrm' u <= c) and its polygon's vertices ------------
    def _build_constraints(self, var_unit: IntArray) -> None:
        g, n_units = self.gen, self.ua.size
        rows = np.repeat(np.arange(self.n_gen), np.diff(g.indptr))
        cols = g.indices
        row_unit = np.full(self.n_gen, -1, np.intp)
        row_unit[rows] = var_unit[cols]
        ca, cb = np.zeros(self.n_gen), np.zeros(self.n_gen)
        first = cols == self.ua[var_unit[cols]]
        np.add.at(ca, rows[first], g.data[first])
        np.add.at(cb, rows[~first], g.data[~first])
        unit, na, nb, c, kind, idx, side = [], [], [], [], [], [], []
        for var, is_a in ((self.ua, True), (self.ub_, False)):
            k = np.arange(n_units)
            for s, bound in ((1.0, self.ub[var]), (-1.0, -self.lb[var])):
                ok = np.isfinite(bound)
                unit.append(k[ok])
                na.append(np.full(ok.sum(), s if is_a else 0.0))
                nb.append(np.full(ok.sum(), 0.0 if is_a else s))
                c.append(bound[ok])
                kind.append(np.zeros(ok.sum(), np.intp))
                idx.append(var[ok])
                side.append(np.full(ok.sum(), s))
        r = np.arange(self.n_gen)
        for s, bound in ((1.0, self.hi_g), (-1.0, -self.lo_g)):
            ok = np.isfinite(bound) & (row_unit >= 0)
            unit.append(row_unit[ok])
            na.append(s * ca[ok])
            nb.append(s * cb[ok])
            c.append(bound[ok])
            kind.append(np.ones(ok.sum(), np.intp))
            idx.append(r[ok])
            side.append(np.full(ok.sum(), s))
        h_unit = np.concatenate(unit)
        order = np.argsort(h_unit, kind="stable")
        h_unit = h_unit[order]
        start = np.searchsorted(h_unit, np.arange(n_units))
        pos = np.arange(h_unit.size) - start[h_unit]
        kc = int(pos.max(initial=0)) + 1
        shape = (n_units, kc)
        self.cn = np.zeros(shape + (2,))
        self.cc = np.full(shape, np.inf)  # padding: never tight
        self.ckind = np.zeros(shape, np.intp)
        self.cidx = np.zeros(shape, np.intp)
        self.cside = np.zeros(shape)
        self.cn[h_unit, pos, 0] = np.concatenate(na)[order]
        self.cn[h_unit, pos, 1] = np.concatenate(nb)[order]
        self.cc[h_unit, pos] = np.concatenate(c)[order]
        self.ckind[h_unit, pos] = np.concatenate(kind)[order]
        self.cidx[h_unit, pos] = np.concatenate(idx)[order]
        self.cside[h_unit, pos] = np.concatenate(side)[order]

    def _build_vertices(self) -> None:
        n_units = self.ua.size
        verts: list[FloatArray] = []
        for k in range(n_units):
            ok = np.isfinite(self.cc[k])
            v = polygon_vertices(self.cn[k][ok], self.cc[k][ok])
            if v is None:
                raise ValueError(f"unit {k}: its polygon is empty or unbounded")
            verts.append(v)
        kv = max((v.shape[0] for v in verts), default=1)
        self.nv = np.array([v.shape[0] for v in verts], np.intp)
        self.verts = np.zeros((n_units, kv, 2))
        for k, v in enumerate(verts):  # padded with the last vertex (zero-length edges)
            self.verts[k, :v.shape[0]] = v
            self.verts[k, v.shape[0]:] = v[-1]
        self.scale = 1.0 + np.max(np.abs(self.verts), axis=(1, 2)) if n_units else np.zeros(0)
        self.edges = np.roll(self.verts, -1, axis=1) - self.verts  # (shift-free; / alpha in w)
        self.elen = np.hypot(self.edges[..., 0], self.edges[..., 1])

    # -- one solve -------------------------------------------------------------------------------
    def solve(self, f: FloatArray, u: FloatArray, alpha: float, rows: FloatArray,
              lo_r: FloatArray, hi_r: FloatArray, *, start: FloatArray | None = None,
              relax: tuple[FloatArray, float] | None = None) -> PolygonDualSolution | None:
        """The QP of the module docstring at ``u`` and ``alpha``; None if not solved here.

        ``start``: a guess of the dense rows' signed multipliers (the last answer's).
        ``relax = (c, weight)``: the relaxed QP instead, each row ``i`` given a slack
        ``s_i >= 0`` (``lo_i - c_i s_i <= R_i w <= hi_i + c_i s_i``) costing
        ``weight s_i + s_i^2 / 2``; its dual has the concave term
        ``-max(0, c_i |nu_i| - weight)^2 / 2`` more, and ``s_i = max(0, c_i |nu_i| - weight)``.
        An infeasible QP (its dual unbounded) comes back with ``status="infeasible"`` when
        the iterates' direction certifies it (Farkas: ``min_{w in W} nu'R w > sigma(nu)``).
        """
        geo = self._geometry(u, alpha)
        m = rows.shape[0]
        nu = np.zeros(m) if start is None else np.asarray(start, float).copy()
        nu[(nu > 0) & ~np.isfinite(hi_r)] = 0.0
        nu[(nu < 0) & ~np.isfinite(lo_r)] = 0.0
        prob = _Rows(rows, lo_r, hi_r, relax)
        gval, w, face = self._dual(f, prob, nu, geo)
        self._settled, settled = False, self._settled
        tries = (WARM_POLISHES if settled else 1) if start is not None and np.any(nu) else 0
        for _ in range(tries):
            # warm: the faces of w(nu) are likely the answer's; where a unit leaves its face,
            # the faces of the polished iterate are the next guess
            polished = self._polish(f, prob, nu, geo)
            if polished is None:
                break
            done = self._finish(f, prob, polished, geo, 0)
            if done is not None:
                self._settled = True
                return done
            g_p, w_p, face_p = self._dual(f, prob, polished, geo)
            if g_p < gval:
                break
            nu, gval, w, face = polished, g_p, w_p, face_p
        fin_lo, fin_hi = np.isfinite(lo_r), np.isfinite(hi_r)
        row_scale = 1.0 + max(float(np.max(np.abs(lo_r[fin_lo]), initial=0.0)),
                              float(np.max(np.abs(hi_r[fin_hi]), initial=0.0)))
        reg = 1e-13  # Levenberg-Marquardt damping of the Newton matrix (relative to its diagonal)
        for it in range(1, MAX_ITER + 1):
            rw = rows @ w
            up = (nu > 0) | ((nu == 0) & (rw > hi_r))
            dn = ~up & ((nu < 0) | ((nu == 0) & (rw < lo_r)))
            work = np.flatnonzero(up | dn)
            if not work.size:
                return self._finish(f, prob, nu, geo, it)
            gr = rw[work] - np.where(up[work], hi_r[work], lo_r[work]) - prob.slack_term(nu, work)
            if np.max(np.abs(gr)) <= STOP_TOL * (row_scale + float(np.max(np.abs(rw)))):
                return self._finish(f, prob, nu, geo, it)
            sgn = np.where(up[work], 1.0, -1.0)
            mat = _newton_matrix(rows[work], face, self)
            for _ in range(4):
                d = _newton_direction(mat, gr, prob.curvature(nu, work), reg)
                # a violated row at nu = 0 that the step would take to the wrong side stays
                # out (its neighbours' step meets it: voltage rows of one feeder are nearly
                # parallel, and holding both makes the Newton matrix singular)
                out = (nu[work] == 0) & (sgn * d < 0)
                if not out.any() or out.all():
                    break
                keep = np.flatnonzero(~out)
                work, gr, sgn, mat = work[keep], gr[keep], sgn[keep], mat[np.ix_(keep, keep)]
                d = _newton_direction(mat, gr, prob.curvature(nu, work), reg)
            got = self._line_search(f, prob, nu, work, d, sgn, gr, gval, geo)
            stalled = got is None or got[1] - gval <= 1e-13 * (1.0 + abs(gval))
            if got is not None:
                nu, gval, w, face, t = got
                # a cut step: the model holds only near nu (faces change): damp more, else less
                reg = min(reg * 10.0, 1e6) if t < 0.25 else max(reg * 0.01, 1e-13)
            if relax is None and (stalled or it % 10 == 0) and self._certifies_infeasible(
                    prob, nu, geo):  # the dual climbs without end: no w meets the rows
                return PolygonDualSolution(w, np.zeros(self.n), np.zeros(self.n_gen), nu, it,
                                           "infeasible", None)
            if it % POLISH_EVERY == 0 and not stalled:  # slow: jump to the faces' exact answer
                polished = self._polish(f, prob, nu, geo)
                if polished is not None:
                    g_p, w_p, face_p = self._dual(f, prob, polished, geo)
                    if g_p >= gval:
                        nu, gval, w, face = polished, g_p, w_p, face_p
                        done = self._finish(f, prob, nu, geo, it)
                        if done is not None:
                            return done
            if stalled:  # no progress at this precision: the piece's exact answer, if it is one
                done = self._settle(f, prob, nu, geo, it)
                if done is not None or got is None:
                    return done
        return self._settle(f, prob, nu, geo, MAX_ITER)

    def _settle(self, f: FloatArray, prob: _Rows, nu: FloatArray, geo: _Geometry,
                iterations: int) -> PolygonDualSolution | None:
        """Where the iteration stops short: the answer of the QP on the faces that ``w(nu)``
        lies on (its exact multipliers ``nu``), else ``nu``'s own, if either checks."""
        polished = self._polish(f, prob, nu, geo)
        if polished is not None:
            done = self._finish(f, prob, polished, geo, iterations)
            if done is not None:
                return done
        return self._finish(f, prob, nu, geo, iterations)

    def _polish(self, f: FloatArray, prob: _Rows, nu: FloatArray, geo: _Geometry
                ) -> FloatArray | None:
        """The dense rows' multipliers of the QP on the faces of ``w(nu)`` (interval and
        edge variables bounded, units inside free), by DAQP
        (:func:`feedbackopt._qp.ldp.solve_ldp`); None if it fails."""
        from .ldp import solve_ldp

        rows = prob.rows
        w, face = self.project(-(f + rows.T @ nu), geo)
        g = w + f
        fr = self.free[face.free_inside]
        ins = np.flatnonzero(face.kind == 0) if self.ua.size else np.zeros(0, np.intp)
        edge = np.flatnonzero(face.kind == 1) if self.ua.size else np.zeros(0, np.intp)
        ta, tb = face.tangent[edge, 0], face.tangent[edge, 1]
        ea, eb = self.ua[edge], self.ub_[edge]
        rz = np.hstack((rows[:, fr], rows[:, self.ua[ins]], rows[:, self.ub_[ins]],
                        rows[:, ea] * ta + rows[:, eb] * tb))
        c = np.concatenate((g[fr], g[self.ua[ins]], g[self.ub_[ins]], g[ea] * ta + g[eb] * tb))
        pos = np.searchsorted(self.free, fr)
        inf = np.full(2 * ins.size, np.inf)
        zlo = np.concatenate((geo.lbw[pos] - w[fr], -inf, -face.back[edge]))
        zhi = np.concatenate((geo.ubw[pos] - w[fr], inf, face.ahead[edge]))
        rw = rows @ w
        lo, hi = prob.lo - rw, prob.hi - rw
        n_z = c.size
        if not n_z:  # every unit at a vertex: nothing to polish
            return None
        m = rows.shape[0]
        start = np.sign(nu)
        if prob.c is not None:  # the relaxed QP: slacks s >= 0 join, each row taken twice
            cs = np.diag(prob.c)
            rz = np.vstack((np.hstack((rz, -cs)), np.hstack((rz, cs))))
            c = np.concatenate((c, np.full(m, prob.weight)))
            zlo, zhi = np.concatenate((zlo, np.zeros(m))), np.concatenate((zhi, np.full(m, np.inf)))
            inf = np.full(m, np.inf)
            lo, hi = np.concatenate((-inf, lo)), np.concatenate((hi, inf))
            start = np.concatenate((np.maximum(start, 0.0), np.minimum(start, 0.0)))
        k = c.size
        try:
            got = solve_ldp(c, rz, np.concatenate((zlo, lo)), np.concatenate((zhi, hi)), k,
                            None, start, 0, max_iter=POLISH_LDP_ITER)
        except (ArithmeticError, ValueError, np.linalg.LinAlgError):
            return None
        if got is None:
            return None
        lam = np.asarray(got[1][k:], dtype=np.float64)
        return lam if prob.c is None else lam[:m] + lam[m:]

    def _line_search(self, f: FloatArray, prob: _Rows, nu: FloatArray, work: IntArray,
                     d: FloatArray, sgn: FloatArray, gr: FloatArray, gval: float,
                     geo: _Geometry) -> tuple[FloatArray, float, FloatArray, _Face, float] | None:
        """Backtracking along the projected Newton path (each row keeps its side)."""
        t = 1.0
        for _ in range(60):
            cand = nu.copy()
            step = nu[work] + t * d
            cand[work] = np.where(sgn * step < 0.0, 0.0, step)
            g_new, w_new, face = self._dual(f, prob, cand, geo)
            rise = float(gr @ (cand[work] - nu[work]))
            if g_new >= gval + 1e-4 * rise or abs(g_new - gval) <= 1e-15 * (1.0 + abs(gval)):
                if np.any(cand != nu):
                    return cand, g_new, w_new, face, t
                return None
            t *= 0.5
        return None

    def _certifies_infeasible(self, prob: _Rows, nu: FloatArray, geo: _Geometry) -> bool:
        """Whether ``min_{w in W} nu'R w > sigma(nu)``: then no ``w`` in ``W`` meets the rows."""
        if not np.any(nu):
            return False
        c = prob.rows.T @ nu
        low = 0.0
        fr = self.free
        cf = c[fr]
        with np.errstate(invalid="ignore"):
            low += float(np.sum(np.where(cf > 0, cf * geo.lbw, np.where(cf < 0, cf * geo.ubw, 0.0))))
        if self.ua.size:
            cu = np.stack((c[self.ua], c[self.ub_]), axis=1)
            low += float(np.sum(np.min(np.einsum("ukj,uj->uk", geo.verts, cu), axis=1)))
        sigma = prob.sigma(nu)
        if not np.isfinite(low):
            return False
        return low - sigma > 1e-9 * (1.0 + abs(low) + abs(sigma))

    # -- the dual function and the projection -------------------------------------------------
    def _geometry(self, u: FloatArray, alpha: float) -> _Geometry:
        """The set ``(U - u) / alpha``: intervals, vertices and constraint sides."""
        ua, ubv = self.ua, self.ub_
        shift = np.stack((u[ua], u[ubv]), axis=1)
        verts = (self.verts - shift[:, None, :]) / alpha
        cw = (self.cc - np.einsum("ukj,uj->uk", self.cn, shift)) / alpha
        fr = self.free
        return _Geometry(verts, cw, (self.lb[fr] - u[fr]) / alpha, (self.ub[fr] - u[fr]) / alpha,
                         self.scale / alpha, u, alpha, self.edges / alpha, self.elen / alpha)

    def _dual(self, f: FloatArray, prob: _Rows, nu: FloatArray, geo: _Geometry
              ) -> tuple[float, FloatArray, _Face]:
        """``g(nu)``, ``w(nu)`` and the faces ``w`` lies on."""
        q = f + prob.rows.T @ nu
        w, face = self.project(-q, geo)
        return 0.5 * float(w @ w) + float(q @ w) - prob.sigma(nu) - prob.penalty(nu), w, face

    def project(self, z: FloatArray, geo: _Geometry) -> tuple[FloatArray, _Face]:
        """The projection of ``z`` onto ``(U - u) / alpha``, and where it lands."""
        w = z.copy()
        fr = self.free
        w[fr] = np.clip(z[fr], geo.lbw, geo.ubw)
        free_inside = (z[fr] > geo.lbw) & (z[fr] < geo.ubw)
        if not self.ua.size:
            return w, _Face(free_inside, np.zeros(0, np.intp), np.zeros((0, 2)), np.zeros(0),
                            np.zeros(0))
        ua, ubv = self.ua, self.ub_
        zu = np.stack((z[ua], z[ubv]), axis=1)
        v, e, elen = geo.verts, geo.edges, geo.elen
        rel = zu[:, None, :] - v
        cross = e[..., 0] * rel[..., 1] - e[..., 1] * rel[..., 0]
        inside = np.all(cross >= -1e-13 * elen * geo.scale[:, None], axis=1) & (self.nv >= 3)
        e2 = elen * elen
        t = np.clip(np.einsum("ukj,ukj->uk", rel, e) / np.where(e2 > 0, e2, 1.0), 0.0, 1.0)
        t = np.where(e2 > 0, t, 0.0)
        pts = v + t[..., None] * e
        dist = np.einsum("ukj,ukj->uk", zu[:, None, :] - pts, zu[:, None, :] - pts)
        best = np.argmin(dist, axis=1)
        k = np.arange(ua.size)
        wu = np.where(inside[:, None], zu, pts[k, best])
        tb = t[k, best]
        # 0 inside, 1 on an edge (tangent kept), 2 at a vertex (or a one-point polygon)
        kind = np.where(inside, 0, np.where((tb > 0.0) & (tb < 1.0), 1, 2))
        kind[(kind == 1) & (self.nv <= 1)] = 2
        eb = elen[k, best]
        tang = e[k, best] / np.where(eb > 0, eb, 1.0)[:, None]
        w[ua], w[ubv] = wu[:, 0], wu[:, 1]
        return w, _Face(free_inside, kind, tang, tb * eb, (1.0 - tb) * eb)

    # -- the answer: multipliers of every row, verified -----------------------------------------
    def _finish(self, f: FloatArray, prob: _Rows, nu: FloatArray, geo: _Geometry,
                iterations: int) -> PolygonDualSolution | None:
        """The answer at the dual's ``nu``: ``w``, every row's multiplier, verified."""
        n = self.n
        rows = prob.rows
        z = -(f + rows.T @ nu)
        w, _ = self.project(z, geo)
        lam_b = np.zeros(n)
        lam_g = np.zeros(self.n_gen)
        fr = self.free
        lam_b[fr] = z[fr] - w[fr]  # > 0 at the upper bound, < 0 at the lower
        if self.ua.size and not self._unit_multipliers(z, w, geo, lam_b, lam_g):
            return None
        slack = prob.slack(nu)
        lo_r, hi_r = prob.lo, prob.hi
        if slack is not None and prob.c is not None:  # relaxed: its rows moved by the slacks
            lo_r, hi_r = lo_r - prob.c * slack, hi_r + prob.c * slack
        if not _rows_hold(rows @ w, lo_r, hi_r, nu, prob):
            return None
        gen_u = np.asarray(self.gen @ geo.u)
        lo_g = (self.lo_g - gen_u) / geo.alpha
        hi_g = (self.hi_g - gen_u) / geo.alpha
        res = verify_solution(
            _Identity(n), f, _Stacked(self.gen, rows),
            np.concatenate(((self.lb - geo.u) / geo.alpha, lo_g, lo_r)),
            np.concatenate(((self.ub - geo.u) / geo.alpha, hi_g, hi_r)),
            w, np.concatenate((lam_b, lam_g, nu)), n)
        if not (res[0] <= PRIMAL_TOL and res[1] <= DUAL_TOL and res[2] <= DUAL_TOL):
            return None
        return PolygonDualSolution(w, lam_b, lam_g, nu.copy(), iterations, "optimal", slack)

    def _unit_multipliers(self, z: FloatArray, w: FloatArray, geo: _Geometry,
                          lam_b: FloatArray, lam_g: FloatArray) -> bool:
        """Each unit's ``z - w`` as a nonnegative combination of its tight rows' normals,
        added to ``lam_b`` / ``lam_g`` (signed); False where one has none."""
        ua, ubv = self.ua, self.ub_
        d = np.stack((z[ua] - w[ua], z[ubv] - w[ubv]), axis=1)
        wu = np.stack((w[ua], w[ubv]), axis=1)
        slack = geo.cw - np.einsum("ukj,uj->uk", self.cn, wu)
        tight = slack <= GEOM_TOL * geo.scale[:, None]
        dn = np.hypot(d[:, 0], d[:, 1])
        lam = np.zeros(self.cc.shape)
        todo = dn > 1e-14 * geo.scale
        rest = np.flatnonzero(todo & ~tight_cones(self.cn, tight, d, dn, todo, lam))
        for k in rest.tolist():  # more tight rows (a degenerate vertex): one by one
            got = cone_combination(self.cn[k][tight[k]], d[k])
            if got is None:
                return False
            lam[k] = 0.0
            lam[k, np.flatnonzero(tight[k])] = got
        val = lam * self.cside
        bnd = (self.ckind == 0) & (lam > 0)
        np.add.at(lam_b, self.cidx[bnd], val[bnd])
        row = (self.ckind == 1) & (lam > 0)
        np.add.at(lam_g, self.cidx[row], val[row])
        return True


class _Rows:
    """The dense rows, their bounds and (relaxed QP) the slacks' scales and weight."""

    def __init__(self, rows: FloatArray, lo: FloatArray, hi: FloatArray,
                 relax: tuple[FloatArray, float] | None) -> None:
        self.rows, self.lo, self.hi = rows, lo, hi
        self.c: FloatArray | None = None if relax is None else np.asarray(relax[0], float)
        self.weight = 0.0 if relax is None else float(relax[1])

    def sigma(self, nu: FloatArray) -> float:
        pos, neg = nu > 0, nu < 0
        return float(self.hi[pos] @ nu[pos] + self.lo[neg] @ nu[neg])

    def slack(self, nu: FloatArray) -> FloatArray | None:
        if self.c is None:
            return None
        return np.maximum(self.c * np.abs(nu) - self.weight, 0.0)

    def penalty(self, nu: FloatArray) -> float:
        s = self.slack(nu)
        return 0.0 if s is None else 0.5 * float(s @ s)

    def slack_term(self, nu: FloatArray, work: IntArray) -> FloatArray | Any:
        """The slacks' share of the dual gradient on the rows ``work``."""
        s = self.slack(nu)
        if s is None or self.c is None:
            return 0.0
        return np.sign(nu[work]) * self.c[work] * s[work]

    def curvature(self, nu: FloatArray, work: IntArray) -> FloatArray | None:
        """The slacks' share of the dual's (negated) Hessian: ``c_i^2`` where a slack is on."""
        s = self.slack(nu)
        if s is None or self.c is None:
            return None
        return np.where(s[work] > 0, self.c[work] ** 2, 0.0)


@dataclass
class _Geometry:
    verts: FloatArray  # (units, K, 2) in w
    cw: FloatArray  # (units, Kc) right-hand sides in w
    lbw: FloatArray
    ubw: FloatArray
    scale: FloatArray  # per unit, the polygon's size in w
    u: FloatArray
    alpha: float
    edges: FloatArray  # (units, K, 2) edge vectors in w, and their lengths
    elen: FloatArray


@dataclass
class _Face:
    free_inside: BoolArray  # the interval variables strictly inside
    kind: IntArray  # per unit: 0 inside, 1 on an edge, 2 at a vertex
    tangent: FloatArray  # per unit: the edge's unit tangent (kind 1)
    back: FloatArray | Any = None  # ... and how far the edge runs back and ahead of w
    ahead: FloatArray | Any = None


def _rows_hold(rw: FloatArray, lo: FloatArray, hi: FloatArray, nu: FloatArray,
               prob: _Rows) -> bool:
    """The dense rows met, and held where their multiplier is not zero, to ``1e-9`` of their
    bound (plus the rounding floor of a relaxed row's slack): stricter than
    :func:`feedbackopt._qp.verify_solution`, so that a stopped iteration is not taken for
    the answer."""
    fin_lo, fin_hi = np.isfinite(lo), np.isfinite(hi)
    tol_lo = 1e-9 * (1.0 + np.abs(np.where(fin_lo, lo, 0.0)))
    tol_hi = 1e-9 * (1.0 + np.abs(np.where(fin_hi, hi, 0.0)))
    if prob.c is not None:
        floor = 1e-14 * np.asarray(prob.c) ** 2 * np.abs(nu)
        tol_lo, tol_hi = tol_lo + floor, tol_hi + floor
    if np.any(rw > hi + tol_hi) or np.any(rw < lo - tol_lo):
        return False
    up, dn = nu > 0, nu < 0
    return not (np.any(np.abs(rw[up] - hi[up]) > tol_hi[up])
                or np.any(np.abs(rw[dn] - lo[dn]) > tol_lo[dn]))


def _newton_matrix(rw: FloatArray, face: _Face, qp: PolygonDualQP) -> FloatArray:
    """``R_W P R_W'``: the dual's (negated) Hessian on the working rows ``rw``."""
    cols = [rw[:, qp.free[face.free_inside]]]
    if qp.ua.size:
        inside = face.kind == 0
        cols += [rw[:, qp.ua[inside]], rw[:, qp.ub_[inside]]]
        edge = np.flatnonzero(face.kind == 1)
        if edge.size:
            t = face.tangent[edge]
            cols.append(rw[:, qp.ua[edge]] * t[:, 0] + rw[:, qp.ub_[edge]] * t[:, 1])
    b = np.hstack(cols)
    return np.asarray(b @ b.T)


def _newton_direction(mat: FloatArray, gr: FloatArray, extra: FloatArray | None,
                      reg: float) -> FloatArray:
    """``(M + D + eps I)^-1 gr``: the Newton step of the dual on the working rows (``M`` from
    :func:`_newton_matrix`, ``D = diag(extra)`` the relaxed QP's slack curvature, ``eps``
    ``reg`` times the largest diagonal entry)."""
    mat = mat.copy()
    if extra is not None:
        mat[np.diag_indices_from(mat)] += extra
    eps = reg * (1.0 + float(np.max(np.diag(mat), initial=0.0)))
    mat[np.diag_indices_from(mat)] += eps
    try:
        return np.asarray(sla.cho_solve(sla.cho_factor(mat, check_finite=False), gr,
                                        check_finite=False))
    except (np.linalg.LinAlgError, ValueError):
        return gr / eps
