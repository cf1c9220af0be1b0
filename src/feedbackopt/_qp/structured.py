"""The step QP of eq. (11) with separable 2-D input sets, in the reduced space (:mod:`feedbackopt._qp`).

At feeder scale the step QP of :class:`feedbackopt.ProjectedGradient` (identity metric) is

    min 1/2 ||w||^2 + f'w   s.t.  lb <= w <= ub,  lo_g <= A w <= hi_g,  lo_r <= R w <= hi_r,

where every row of ``A`` (a facet of an inverter's capability polygon) touches the two
inputs of one unit (P and Q), and ``R`` holds a few hundred dense sensitivity rows. Given
to DAQP as it is, every active facet and bound costs DAQP a dense row of the whole input
dimension: with some 400 active constraints (about 140 of them output rows) one solve
takes 50-1500 ms (benchmarks/bench_qp_structured.py).

:class:`SeparableQP` keeps the separable part out of DAQP. It guesses, per unit, the face
of its polygon on which the answer lies (inside: 2 degrees of freedom; on one facet or
bound: 1, ``w_u = w0 + d t`` with ``t`` in an interval; at a vertex: 0) and hands DAQP the
QP in those reduced variables: the interval and box bounds are simple bounds, the facets
of units inside their polygon general rows (only those near, by constraint generation),
and the dense rows ``R Z``. The metric is the identity and ``Z`` has orthonormal columns,
so the reduced QP keeps the identity Hessian. From DAQP's answer, the multipliers of the
constraints held as equalities follow per unit from the stationarity of eq. (11)'s
Lagrangian (a 2x2 system); any with the wrong sign is released and the reduced QP solved
again (warm-started). The feasible set grows with every release and the objective falls
strictly, so the loop ends; the answer is then the full QP's unique solution, which
:func:`feedbackopt._qp.verify_solution` checks on the full QP before it is returned.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .ldp import solve_ldp
from .solution import DUAL_TOL, PRIMAL_TOL
from .verify import verify_solution

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

#: most release / facet-generation rounds of one solve before it gives up (None: fall back)
MAX_ROUNDS = 60
#: a constraint counts as holding with equality within this (relative) slack
ACTIVE_TOL = 1e-9


@dataclass
class StructuredSolution:
    """The answer of :meth:`SeparableQP.solve`: ``x`` and signed multipliers (DAQP's signs)."""

    x: FloatArray
    lam_bounds: FloatArray
    lam_gen: FloatArray
    lam_rows: FloatArray
    rounds: int
    reduced_vars: int


class SeparableQP:
    """Reduced-space solver of the step QP for separable 2-D input rows (module docstring).

    Parameters
    ----------
    n : int
        Number of variables.
    gen : scipy.sparse matrix (F, n)
        The general input rows; each must touch at most two variables, and the rows
        sharing a variable form units of at most two variables.

    Raises
    ------
    ValueError
        If ``gen`` is not separable into units of at most two variables (see
        :func:`separable`).
    """

    def __init__(self, n: int, gen: Any) -> None:
        g = sp.csr_matrix(gen, dtype=np.float64)
        g.sum_duplicates()
        g.eliminate_zeros()
        units = _units(n, g)
        if units is None:
            raise ValueError("gen: rows must touch at most two variables each, in units of two")
        self.n = n
        self.gen = g
        self.n_gen = g.shape[0]
        # unit of each variable (-1: in no row), and the two variables of each unit
        self.var_unit, self.ua, self.ub_ = units
        n_units = self.ua.size
        self.n_units = n_units
        # each row's unit and its coefficients on the unit's first and second variable
        rows = np.repeat(np.arange(self.n_gen), np.diff(g.indptr))
        cols = g.indices
        self.row_unit = np.full(self.n_gen, -1, np.intp)
        self.row_unit[rows] = self.var_unit[cols]
        self.ca = np.zeros(self.n_gen)
        self.cb = np.zeros(self.n_gen)
        first = cols == self.ua[self.var_unit[cols]]
        np.add.at(self.ca, rows[first], g.data[first])
        np.add.at(self.cb, rows[~first], g.data[~first])
        # the two single-variable units' second variable is absent: ub_ = -1 (none here)
        # faces: up to two constraint handles per unit (-1: none); a handle h < 2n is the
        # bound of variable h // 2 (h % 2: 1 upper, 0 lower); h >= 2n the row (h - 2n) // 2
        self.face = np.full((n_units, 2), -1, np.intp)
        #: how the last solve went: inner LDP solves (``"ldp"``), those DAQP took (``"daqp"``)
        self.last_stats: dict[str, int] = {"ldp": 0, "daqp": 0}
        self._sb_var = np.zeros(n)  # last active side of each variable's bound when free
        self._st_unit = np.zeros(n_units)  # and of each 1-dof unit's interval

    # -- the constraints of a unit as  nrm' w_u <= rhs ----------------------------------------
    def _normals(self, h: IntArray, lb: FloatArray, ub: FloatArray, lo_g: FloatArray,
                 hi_g: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(na, nb, rhs) of handles ``h`` (all >= 0), in the coordinates of their unit."""
        n = self.n
        na, nb, rhs = np.zeros(h.size), np.zeros(h.size), np.zeros(h.size)
        bnd = h < 2 * n
        hb = h[bnd]
        var = hb // 2
        up = (hb % 2) == 1
        sgn = np.where(up, 1.0, -1.0)
        is_a = self.ua[self.var_unit[var]] == var
        na[bnd] = np.where(is_a, sgn, 0.0)
        nb[bnd] = np.where(is_a, 0.0, sgn)
        rhs[bnd] = np.where(up, ub[var], -lb[var])
        hg = h[~bnd] - 2 * n
        r = hg // 2
        upg = (hg % 2) == 1
        sg = np.where(upg, 1.0, -1.0)
        na[~bnd] = sg * self.ca[r]
        nb[~bnd] = sg * self.cb[r]
        rhs[~bnd] = np.where(upg, hi_g[r], -lo_g[r])
        return na, nb, rhs

    def _all_constraints(self, lb: FloatArray, ub: FloatArray, lo_g: FloatArray,
                         hi_g: FloatArray) -> tuple[IntArray, IntArray, FloatArray, FloatArray,
                                                    FloatArray]:
        """Every finite constraint of the 2-variable units: (handle, unit, na, nb, rhs)."""
        n = self.n
        in_unit = np.flatnonzero(self.var_unit >= 0)
        hs = [2 * in_unit[np.isfinite(ub[in_unit])] + 1, 2 * in_unit[np.isfinite(lb[in_unit])]]
        rr = np.arange(self.n_gen)
        hs += [2 * n + 2 * rr[np.isfinite(hi_g)] + 1, 2 * n + 2 * rr[np.isfinite(lo_g)]]
        h = np.concatenate(hs).astype(np.intp)
        unit = np.where(h < 2 * n, self.var_unit[np.minimum(h // 2, n - 1)],
                        self.row_unit[np.maximum((h - 2 * n) // 2, 0)])
        na, nb, rhs = self._normals(h, lb, ub, lo_g, hi_g)
        return h, unit, na, nb, rhs

    # -- the solve -----------------------------------------------------------------------------
    def solve(self, f: FloatArray, lb: FloatArray, ub: FloatArray, lo_g: FloatArray,
              hi_g: FloatArray, rows: FloatArray, lo_r: FloatArray, hi_r: FloatArray,
              *, rows_start: FloatArray | None = None) -> StructuredSolution | None:
        """The QP of the module docstring (identity Hessian); None if it is not solved here.

        ``rows_start``: signed guesses of the dense rows' multipliers (DAQP's warm start).
        None is returned when the reduced QP is infeasible or DAQP fails, or after
        :data:`MAX_ROUNDS` rounds: the caller then solves the full QP its own way.
        """
        n = self.n
        self.last_stats = {"ldp": 0, "daqp": 0}
        cons = self._all_constraints(lb, ub, lo_g, hi_g)
        scale = 1.0 + float(np.max(np.abs(cons[4]), initial=0.0))
        if self.face.max(initial=-1) < 0:
            self._first_faces(f, cons, scale)
        selected = np.zeros(self.n_gen, dtype=bool)  # facets of free units handed to DAQP
        start_rows = rows_start
        for rounds in range(1, MAX_ROUNDS + 1):
            red = self._reduce(lb, ub, lo_g, hi_g, cons, scale)
            free_units = red.free_unit
            sel = np.flatnonzero(selected & free_units[np.maximum(self.row_unit, 0)]
                                 & (self.row_unit >= 0))
            self.last_stats["ldp"] += 1
            sol = _solve_reduced(red, f, self.gen, sel, lo_g, hi_g, rows, lo_r, hi_r,
                                 self._bound_start(red), start_rows, self.last_stats)
            if sol is None:  # infeasible with the faces held (or DAQP failed)
                held = self.face[self.face >= 0]
                if not held.size:
                    return None
                # hold none: the released facets go in as rows, the others by generation
                rows_held = (held[held >= 2 * n] - 2 * n) // 2
                selected[rows_held] = True
                self.face[:] = -1
                continue
            x, lam_zb, lam_sel, lam_rows = sol
            start_rows = lam_rows
            nfv = red.free_vars.size
            self._sb_var[red.free_vars] = np.sign(lam_zb[:nfv])
            self._st_unit[red.one_units] = np.sign(lam_zb[nfv:])
            # facets of free units that the answer violates: into the reduced QP
            gx = np.asarray(self.gen @ x)
            tol_g = ACTIVE_TOL * scale
            bad = ((gx > hi_g + tol_g) | (gx < lo_g - tol_g)) & ~selected
            bad &= self.row_unit >= 0
            bad &= free_units[np.maximum(self.row_unit, 0)]
            grad = x + f + rows.T @ lam_rows
            if sel.size:
                grad += self.gen[sel].T @ lam_sel
            lam_b, lam_g, release = self._multipliers(x, grad, red, lam_zb, sel, lam_sel,
                                                      cons, lb, ub, lo_g, hi_g, scale)
            if not bad.any() and not release.any():
                res = verify_solution(
                    _Identity(n), f, _Stacked(self.gen, rows),
                    np.concatenate((lb, lo_g, lo_r)), np.concatenate((ub, hi_g, hi_r)),
                    x, np.concatenate((lam_b, lam_g, lam_rows)), n)
                if not (res[0] <= PRIMAL_TOL and res[1] <= DUAL_TOL
                        and res[2] <= DUAL_TOL):
                    self.face[:] = -1
                    return None
                self._remember(cons, x, lam_b, lam_g, scale)
                return StructuredSolution(x, lam_b, lam_g, lam_rows, rounds, red.n_z)
            selected |= bad
            # units whose face is released: their near facets go in at once
            self.face[release] = -1
            rel_units = np.flatnonzero(release.any(axis=1))
            if rel_units.size:
                near = np.isin(self.row_unit, rel_units)
                selected |= near
        self.face[:] = -1
        return None

    def _first_faces(self, f: FloatArray, cons: tuple[Any, ...], scale: float) -> None:
        """Faces at the first solve: per unit, the two constraints tight at w = 0 that -f
        pushes into the most (a guess; the release rounds correct it)."""
        h, unit, na, nb, rhs = cons
        push = -(na * f[self.ua[unit]] + nb * f[self._second(unit)])
        tight = (rhs <= ACTIVE_TOL * scale) & (push > 0)
        self._set_faces(h[tight], unit[tight], push[tight])

    def _bound_start(self, red: _Reduced) -> FloatArray:
        """The reduced bounds' active sides at the last answer (DAQP's warm start)."""
        return np.concatenate((self._sb_var[red.free_vars], self._st_unit[red.one_units]))

    def _second(self, unit: IntArray) -> IntArray:
        return np.where(self.ub_[unit] >= 0, self.ub_[unit], self.ua[unit])

    def _set_faces(self, h: IntArray, unit: IntArray, key: FloatArray) -> None:
        """Per unit, up to two handles, the largest ``key`` first."""
        self.face[:] = -1
        if not h.size:
            return
        order = np.lexsort((-key, unit))
        h, unit = h[order], unit[order]
        first = np.ones(unit.size, dtype=bool)
        first[1:] = unit[1:] != unit[:-1]
        idx = np.flatnonzero(first)
        self.face[unit[idx], 0] = h[idx]
        second = idx + 1
        ok = second < unit.size
        second = second[ok]
        ok2 = unit[second] == unit[idx[ok]]
        self.face[unit[second[ok2]], 1] = h[second[ok2]]

    def warm_start(self, lb: FloatArray, ub: FloatArray, lo_g: FloatArray, hi_g: FloatArray,
                   lam_b: FloatArray, lam_g: FloatArray) -> None:
        """Faces and bound sides for the next :meth:`solve` from another solver's answer
        of a QP with these bounds (signed multipliers of the bounds and of every row)."""
        cons = self._all_constraints(lb, ub, lo_g, hi_g)
        self._remember(cons, np.zeros(self.n), lam_b, lam_g, 0.0)
        self._sb_var = np.sign(lam_b)

    def _remember(self, cons: tuple[Any, ...], x: FloatArray, lam_b: FloatArray,
                  lam_g: FloatArray, scale: float) -> None:
        """The next solve's faces: the constraints with a nonzero multiplier, largest first."""
        h, unit, _, _, _ = cons
        n = self.n
        mult = np.where(h < 2 * n, lam_b[np.minimum(h // 2, n - 1)],
                        lam_g[np.maximum((h - 2 * n) // 2, 0)])
        side = np.where(h % 2 == 1, 1.0, -1.0)
        val = mult * side
        act = val > 0
        self._set_faces(h[act], unit[act], val[act])

    def _reduce(self, lb: FloatArray, ub: FloatArray, lo_g: FloatArray, hi_g: FloatArray,
                cons: tuple[Any, ...], scale: float) -> _Reduced:
        """The reduced variables for the current faces (faces that cannot hold are dropped)."""
        n = self.n
        h_all, unit_all, na_all, nb_all, rhs_all = cons
        n_units = self.n_units
        ua, ubv = self.ua, self.ub_
        # vertices first: two faces; a face that cannot hold is dropped and the pass repeated
        while True:
            f0, f1 = self.face[:, 0], self.face[:, 1]
            two = np.flatnonzero((f0 >= 0) & (f1 >= 0))
            one = np.flatnonzero((f0 >= 0) & (f1 < 0))
            wu = np.zeros((n_units, 2))
            dirs = np.zeros((n_units, 2))
            drop1 = np.zeros(n_units, dtype=bool)
            drop0 = np.zeros(n_units, dtype=bool)
            if two.size:
                a1, b1, r1 = self._normals(f0[two], lb, ub, lo_g, hi_g)
                a2, b2, r2 = self._normals(f1[two], lb, ub, lo_g, hi_g)
                det = a1 * b2 - a2 * b1
                nrm = np.hypot(a1, b1) * np.hypot(a2, b2)
                sing = np.abs(det) <= 1e-9 * nrm
                dd = np.where(sing, 1.0, det)
                wu[two, 0] = (r1 * b2 - r2 * b1) / dd
                wu[two, 1] = (a1 * r2 - a2 * r1) / dd
                drop1[two[sing]] = True
            if one.size:
                a1, b1, r1 = self._normals(f0[one], lb, ub, lo_g, hi_g)
                nn = a1 * a1 + b1 * b1
                wu[one, 0] = a1 * r1 / nn
                wu[one, 1] = b1 * r1 / nn
                s = np.sqrt(nn)
                dirs[one, 0] = -b1 / s
                dirs[one, 1] = a1 / s
            # every constraint of the unit at the face point (along the direction for 1-dof)
            slack = rhs_all - (na_all * wu[unit_all, 0] + nb_all * wu[unit_all, 1])
            rate = na_all * dirs[unit_all, 0] + nb_all * dirs[unit_all, 1]
            nf = (self.face[unit_all] >= 0).sum(axis=1)
            on_face = (h_all == self.face[unit_all, 0]) | (h_all == self.face[unit_all, 1])
            tol = ACTIVE_TOL * scale
            # vertex units: the vertex must satisfy every other constraint
            bad_v = (nf == 2) & ~on_face & (slack < -tol)
            drop1[unit_all[bad_v]] = True
            # 1-dof units: the interval of t
            tlo = np.full(n_units, -np.inf)
            thi = np.full(n_units, np.inf)
            m1 = (nf == 1) & ~on_face
            par = m1 & (np.abs(rate) <= 1e-12 * (np.abs(na_all) + np.abs(nb_all)))
            drop0[unit_all[par & (slack < -tol)]] = True
            pos = m1 & ~par & (rate > 0)
            neg = m1 & ~par & (rate < 0)
            np.minimum.at(thi, unit_all[pos], slack[pos] / rate[pos])
            np.maximum.at(tlo, unit_all[neg], slack[neg] / rate[neg])
            one_mask = np.zeros(n_units, dtype=bool)
            one_mask[one] = True
            drop0 |= one_mask & (tlo > thi + tol)
            if not (drop0.any() or drop1.any()):
                break
            self.face[drop1, 1] = -1
            self.face[drop0, :] = -1
        nf_u = (self.face >= 0).sum(axis=1)
        free_unit = nf_u == 0
        # the reduced variables: free variables (outside units, or of free units) and the t
        # of 1-dof units; Z (n, n_z) with one or two entries per column
        free_var = np.ones(n, dtype=bool)
        in_unit = self.var_unit >= 0
        free_var[in_unit] = free_unit[self.var_unit[in_unit]]
        fv = np.flatnonzero(free_var)
        one_u = np.flatnonzero(nf_u == 1)
        n_z = fv.size + one_u.size
        z_rows = np.concatenate((fv, ua[one_u], ubv[one_u]))
        z_cols = np.concatenate((np.arange(fv.size), fv.size + np.arange(one_u.size),
                                 fv.size + np.arange(one_u.size)))
        z_vals = np.concatenate((np.ones(fv.size), dirs[one_u, 0], dirs[one_u, 1]))
        keep = z_vals != 0.0
        zmat = sp.csc_matrix((z_vals[keep], (z_rows[keep], z_cols[keep])), shape=(n, n_z))
        w_fixed = np.zeros(n)
        fixed_u = np.flatnonzero(nf_u > 0)
        w_fixed[ua[fixed_u]] = wu[fixed_u, 0]
        w_fixed[ubv[fixed_u]] = wu[fixed_u, 1]
        zlo = np.concatenate((lb[fv], tlo[one_u]))
        zhi = np.concatenate((ub[fv], thi[one_u]))
        return _Reduced(zmat, w_fixed, zlo, zhi, free_unit, one_u, fv, dirs, n_z, ua[one_u],
                        ubv[one_u])

    def _multipliers(self, x: FloatArray, grad: FloatArray, red: _Reduced, lam_zb: FloatArray,
                     sel: IntArray, lam_sel: FloatArray, cons: tuple[Any, ...],
                     lb: FloatArray, ub: FloatArray, lo_g: FloatArray, hi_g: FloatArray,
                     scale: float) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        """Signed multipliers of the bounds and the general rows, and the faces to release.

        ``grad`` is ``x + f + R' lam_rows + A_sel' lam_sel``: what the separable
        multipliers of each unit held on a face must cancel.
        """
        n = self.n
        lam_b = np.zeros(n)
        lam_g = np.zeros(self.n_gen)
        nfv = red.free_vars.size
        lam_b[red.free_vars] = lam_zb[:nfv]
        if sel.size:
            lam_g[sel] = lam_sel
        release = np.zeros((self.n_units, 2), dtype=bool)
        # 1-dof units: the t bound's multiplier belongs to the constraint at that end
        one_u = red.one_units
        lam_t = lam_zb[nfv:]
        g2 = np.stack((grad[self.ua], grad[self.ub_]), axis=1)  # per unit
        h_all, unit_all, na_all, nb_all, rhs_all = cons
        extra = np.zeros((self.n_units, 2))  # the end constraint's term nu * n_end
        if one_u.size:
            at_end = lam_t != 0.0
            if at_end.any():
                eu = one_u[at_end]
                lt = lam_t[at_end]
                # the constraint defining that end: tight at x, not the face, rate of the sign
                d = red.dirs
                rate = na_all * d[unit_all, 0] + nb_all * d[unit_all, 1]
                slack = rhs_all - (na_all * x[self.ua[unit_all]] + nb_all * x[self.ub_[unit_all]])
                want = np.zeros(self.n_units)
                want[eu] = np.sign(lt)
                cand = ((want[unit_all] != 0) & (np.sign(rate) == want[unit_all])
                        & (np.abs(slack) <= 1e3 * ACTIVE_TOL * scale)
                        & (h_all != self.face[unit_all, 0]))
                ci = np.flatnonzero(cand)
                # one per unit: the steepest
                order = np.lexsort((-np.abs(rate[ci]), unit_all[ci]))
                ci = ci[order]
                firsts = np.ones(ci.size, dtype=bool)
                firsts[1:] = unit_all[ci[1:]] != unit_all[ci[:-1]]
                ci = ci[firsts]
                cu = unit_all[ci]
                pos_in = np.searchsorted(eu, cu)
                nu = lt[pos_in] / rate[ci]
                extra[cu, 0] = nu * na_all[ci]
                extra[cu, 1] = nu * nb_all[ci]
                _add_handle(lam_b, lam_g, n, h_all[ci], nu)
                missing = np.setdiff1d(eu, cu)
                release[missing, 0] = True  # (cannot attribute: release, solve again)
        g2 = g2 + extra
        f0, f1 = self.face[:, 0], self.face[:, 1]
        one = np.flatnonzero((f0 >= 0) & (f1 < 0))
        two = np.flatnonzero((f0 >= 0) & (f1 >= 0))
        tol = 1e-9 * (1.0 + float(np.max(np.abs(grad), initial=0.0)))
        if one.size:
            a1, b1, _ = self._normals(f0[one], lb, ub, lo_g, hi_g)
            nu1 = -(a1 * g2[one, 0] + b1 * g2[one, 1]) / (a1 * a1 + b1 * b1)
            release[one[nu1 < -tol], 0] = True
            _add_handle(lam_b, lam_g, n, f0[one], np.maximum(nu1, 0.0))
        if two.size:
            a1, b1, _ = self._normals(f0[two], lb, ub, lo_g, hi_g)
            a2, b2, _ = self._normals(f1[two], lb, ub, lo_g, hi_g)
            det = a1 * b2 - a2 * b1
            ga, gb = -g2[two, 0], -g2[two, 1]
            nu1 = (ga * b2 - gb * a2) / det
            nu2 = (a1 * gb - b1 * ga) / det
            release[two[nu1 < -tol], 0] = True
            release[two[nu2 < -tol], 1] = True
            _add_handle(lam_b, lam_g, n, f0[two], np.maximum(nu1, 0.0))
            _add_handle(lam_b, lam_g, n, f1[two], np.maximum(nu2, 0.0))
        # a release of the first face of a vertex keeps the second as the only face
        both = release[:, 0] & ~release[:, 1] & (f1 >= 0)
        if both.any():
            self.face[both, 0] = self.face[both, 1]
            self.face[both, 1] = -1
            release[both, 0] = False
        return lam_b, lam_g, release


@dataclass
class _Reduced:
    z: Any  # scipy.sparse csc (n, n_z)
    w_fixed: FloatArray
    zlo: FloatArray
    zhi: FloatArray
    free_unit: NDArray[np.bool_]
    one_units: IntArray
    free_vars: IntArray
    dirs: FloatArray
    n_z: int
    ua_one: IntArray
    ub_one: IntArray


def _add_handle(lam_b: FloatArray, lam_g: FloatArray, n: int, h: IntArray, nu: FloatArray) -> None:
    """Add the multipliers ``nu >= 0`` of the constraints ``h`` (nrm' w <= rhs form) signed."""
    side = np.where(h % 2 == 1, 1.0, -1.0)
    bnd = h < 2 * n
    np.add.at(lam_b, h[bnd] // 2, side[bnd] * nu[bnd])
    np.add.at(lam_g, (h[~bnd] - 2 * n) // 2, side[~bnd] * nu[~bnd])


def _solve_reduced(red: _Reduced, f: FloatArray, gen: Any, sel: IntArray, lo_g: FloatArray,
                   hi_g: FloatArray, rows: FloatArray, lo_r: FloatArray, hi_r: FloatArray,
                   start_bounds: FloatArray | None, start_rows: FloatArray | None,
                   stats: dict[str, int] | None = None
                   ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None:
    """DAQP on the reduced QP; (x, z-bound, selected-facet and dense-row multipliers)."""
    zm = red.z
    n_z = red.n_z
    w0 = red.w_fixed
    fz = np.asarray(zm.T @ (w0 + f))
    nfv = red.free_vars.size
    one_u = red.one_units
    rz = np.empty((rows.shape[0], n_z))
    rz[:, :nfv] = rows[:, red.free_vars]
    if one_u.size:
        rz[:, nfv:] = (rows[:, red.ua_one] * red.dirs[one_u, 0]
                       + rows[:, red.ub_one] * red.dirs[one_u, 1])
    r0 = rows @ w0 if rows.shape[0] else np.zeros(0)
    if sel.size:
        gs = gen[sel]
        gz = np.asarray((gs @ zm).toarray())
        g0 = gs @ w0
        glo, ghi = lo_g[sel] - g0, hi_g[sel] - g0
    else:
        gz = np.zeros((0, n_z))
        glo = ghi = np.zeros(0)
    amat = np.vstack((gz, rz))
    lower = np.concatenate((red.zlo, glo, lo_r - r0))
    upper = np.concatenate((red.zhi, ghi, hi_r - r0))
    z_lam = solve_ldp(fz, amat, lower, upper, n_z, start_bounds, start_rows, sel.size, stats)
    if z_lam is None:
        return None
    z, lam = z_lam
    xw = w0 + zm @ z
    return xw, lam[:n_z], lam[n_z:n_z + sel.size], lam[n_z + sel.size:]


def _units(n: int, g: Any) -> tuple[IntArray, IntArray, IntArray] | None:
    """Units of at most two variables from the rows' sparsity, or None if there are none such."""
    nnz = np.diff(g.indptr)
    if nnz.size and nnz.max() > 2:
        return None
    var_unit = np.full(n, -1, np.intp)
    ua: list[int] = []
    ub: list[int] = []
    rows2 = np.flatnonzero(nnz == 2)
    pairs = g.indices[g.indptr[rows2][:, None] + np.arange(2)] if rows2.size else np.zeros((0, 2),
                                                                                             int)
    pairs = np.unique(np.sort(pairs, axis=1), axis=0)
    for a, b in pairs.tolist():
        ka, kb = var_unit[a], var_unit[b]
        if ka < 0 and kb < 0:
            var_unit[a] = var_unit[b] = len(ua)
            ua.append(a)
            ub.append(b)
        elif ka != kb or ka < 0 or kb < 0:
            return None  # a variable in two units
    for r in np.flatnonzero(nnz == 1).tolist():  # a one-variable row: the variable's own unit
        c = int(g.indices[g.indptr[r]])
        if var_unit[c] < 0:
            return None  # (single-variable rows are bounds; the caller takes them out)
    return var_unit, np.array(ua, np.intp), np.array(ub, np.intp)


class _Identity:
    """The identity as a matrix for :func:`feedbackopt._qp.verify_solution`."""

    def __init__(self, n: int) -> None:
        self.shape = (n, n)

    def __matmul__(self, x: FloatArray) -> FloatArray:
        return np.asarray(x, dtype=np.float64)


class _Stacked:
    """``[A (sparse); R (dense)]`` as one matrix for verify_solution: products only."""

    def __init__(self, a: Any, r: FloatArray) -> None:
        self.a, self.r = a, r
        self.shape = (a.shape[0] + r.shape[0], a.shape[1])

    def __matmul__(self, x: FloatArray) -> FloatArray:
        return np.concatenate((np.asarray(self.a @ x), self.r @ x))

    @property
    def T(self) -> _StackedT:  # noqa: N802
        return _StackedT(self)


class _StackedT:
    def __init__(self, s: _Stacked) -> None:
        self.s = s

    def __matmul__(self, lam: FloatArray) -> FloatArray:
        k = self.s.a.shape[0]
        return np.asarray(self.s.a.T @ lam[:k]) + lam[k:] @ self.s.r
