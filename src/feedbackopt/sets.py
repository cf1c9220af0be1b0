"""Constraint sets: boxes and polyhedra.

Both sets share one internal *two-sided* representation ``lower <= M x <= upper``
(infinite entries allowed), which is what the step QP is built from, and one
*paper* representation ``{x : A x <= b}`` (:meth:`as_inequalities`), in which the
multipliers nu and mu of eq. (12) (stationarity_KKT) are reported.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._validation import as_matrix, as_vector, check_int
from .errors import EmptySetError, NonFiniteError, ShapeError

FloatArray = NDArray[np.float64]

logger = logging.getLogger(__name__)

__all__ = ["ConstraintSet", "Box", "Polyhedron"]


def _is_sparse(a: Any) -> bool:
    return not isinstance(a, np.ndarray) and hasattr(a, "tocsr")


def _as_constraint_matrix(value: Any) -> Any:
    """A dense (via as_matrix) or sparse CSR constraint matrix, checked finite."""
    if not _is_sparse(value):
        return as_matrix(value, "A")
    a = value.tocsr().astype(np.float64)
    if a.ndim != 2:  # pragma: no cover - scipy.sparse is always 2-D
        raise ShapeError(f"A must be 2-D, got shape {a.shape}")
    if not np.all(np.isfinite(a.data)):
        raise NonFiniteError("A must be finite; the sparse matrix holds NaN or inf entries")
    a.sum_duplicates()
    return a


def _single_rows_bound_every_variable(a: Any) -> bool:
    """Whether the rows of ``A x <= b`` with one nonzero bound every variable from both sides.

    Sufficient for a non-empty set to be bounded (it lies in that box), and cheap: one pass
    over A, where the rank test of :meth:`ConstraintSet.is_bounded` is an SVD.
    """
    if _is_sparse(a):
        m = a.tocsr()
        nnz = np.diff(m.indptr)
        one = np.flatnonzero(nnz == 1)
        cols = m.indices[m.indptr[one]]
        vals = m.data[m.indptr[one]]
    else:
        nz = a != 0
        one = np.flatnonzero(nz.sum(axis=1) == 1)
        cols = np.argmax(nz[one], axis=1)
        vals = a[one, cols]
    upper = np.zeros(a.shape[1], dtype=bool)
    lower = np.zeros(a.shape[1], dtype=bool)
    upper[cols[vals > 0]] = True
    lower[cols[vals < 0]] = True
    return bool(np.all(upper & lower))


def _full_column_rank(a: Any) -> bool:
    """Whether ``a`` (dense or sparse) has full column rank."""
    if not _is_sparse(a):
        return bool(np.linalg.matrix_rank(a) == a.shape[1])
    if a.shape[1] <= 300:
        return bool(np.linalg.matrix_rank(a.toarray()) == a.shape[1])
    import scipy.sparse.linalg as spla

    gram = (a.T @ a).tocsc()
    try:
        lu = spla.splu(gram)
    except RuntimeError:  # "Factor is exactly singular"
        return False
    diag = np.abs(lu.U.diagonal())
    return bool(diag.min() > 1e-12 * max(diag.max(), 1.0))


class ConstraintSet:
    """A closed convex polyhedral set ``{x : lower <= M x <= upper}``.

    Use :class:`Box` or :class:`Polyhedron` to build one. ``M`` may be a dense array or
    a ``scipy.sparse`` matrix (:attr:`is_sparse`).

    Parameters
    ----------
    matrix : ndarray or scipy.sparse matrix (m, dim)
        M.
    lower_rows, upper_rows : ndarray (m,)
        Row bounds (infinite entries allowed).

    Attributes
    ----------
    lower_rows, upper_rows : ndarray (m,)
        Row bounds.
    """

    def __init__(self, matrix: Any, lower_rows: FloatArray, upper_rows: FloatArray) -> None:
        self._matrix = matrix
        self.lower_rows = lower_rows
        self.upper_rows = upper_rows
        self._dim = int(matrix.shape[1]) if matrix is not None else int(lower_rows.size)
        self._upper_idx = np.flatnonzero(np.isfinite(upper_rows))
        self._lower_idx = np.flatnonzero(np.isfinite(lower_rows))
        # row_multipliers as one gather: rows of as_inequalities() from the signed two-sided ones
        self._row_gather = np.concatenate([self._upper_idx, self._lower_idx])
        self._row_sign = np.concatenate(
            [np.ones(self._upper_idx.size), -np.ones(self._lower_idx.size)])

    @property
    def matrix(self) -> Any:
        """M (dense, or scipy.sparse when the set was built from a sparse matrix)."""
        return self._matrix

    @property
    def is_sparse(self) -> bool:
        """True if :attr:`matrix` is a ``scipy.sparse`` matrix."""
        return _is_sparse(self._matrix)

    @property
    def n_rows(self) -> int:
        """Number of two-sided rows m of ``lower <= M x <= upper``."""
        return int(self.lower_rows.size)

    def times(self, x: FloatArray) -> FloatArray:
        """``M x`` (``x`` itself for a box), without building M for a box."""
        return np.asarray(self._matrix @ x, dtype=np.float64)

    def signed_row_map(self) -> tuple[NDArray[np.intp], FloatArray]:
        """How the rows of :meth:`as_inequalities` come from the two-sided rows.

        Returns
        -------
        rows : ndarray of int (q,)
            Row k of ``A x <= b`` is ``signs[k] * M[rows[k]] x <= ...``.
        signs : ndarray (q,)
            +1 for an upper row, -1 for a lower row.

        Notes
        -----
        A signed two-sided multiplier vector ``s`` (``s_j > 0``: upper bound of row j
        active, ``< 0``: lower) maps to the paper's multipliers (nu or mu of
        eq. (12)) as ``max(s[rows] * signs, 0)``: :meth:`row_multipliers`.
        """
        return self._row_gather, self._row_sign

    @property
    def dim(self) -> int:
        """Dimension of the space the set lives in."""
        return self._dim

    @property
    def n_inequalities(self) -> int:
        """Number of rows of :meth:`as_inequalities` (finite one-sided rows)."""
        return int(self._upper_idx.size + self._lower_idx.size)

    @property
    def is_box(self) -> bool:
        """True if the set is an axis-aligned box (``M`` is the identity)."""
        return False

    def as_inequalities(self) -> tuple[FloatArray, FloatArray]:
        """Return ``(A, b)`` with the set equal to ``{x : A x <= b}``.

        Rows are the finite upper rows ``M_j x <= upper_j`` first, then the finite
        lower rows ``-M_j x <= -lower_j``. Multipliers reported by the controllers
        follow this row order.
        """
        m = self.matrix
        if _is_sparse(m):
            import scipy.sparse as sp

            mc = m.tocsr()
            a = sp.vstack([mc[self._upper_idx], -mc[self._lower_idx]], format="csr")
        else:
            a = np.vstack([m[self._upper_idx], -m[self._lower_idx]])
        b = np.concatenate([self.upper_rows[self._upper_idx], -self.lower_rows[self._lower_idx]])
        return a, b

    def row_multipliers(self, signed: FloatArray) -> FloatArray:
        """Map signed two-sided multipliers to the rows of :meth:`as_inequalities`.

        ``signed[j] > 0`` means the upper bound of row j is active, ``< 0`` the lower one.
        """
        return np.maximum(signed[self._row_gather] * self._row_sign, 0.0)

    def row_values(self, x: FloatArray) -> FloatArray:
        """Return ``A x - b`` for the rows of :meth:`as_inequalities` (``<= 0`` inside)."""
        mx = self.times(x)
        return np.concatenate(
            [mx[self._upper_idx] - self.upper_rows[self._upper_idx],
             self.lower_rows[self._lower_idx] - mx[self._lower_idx]]
        )

    def violation(self, x: ArrayLike) -> float:
        """Largest constraint violation ``max(0, max_i (A x - b)_i)`` of a point.

        Raises
        ------
        ShapeError, NonFiniteError
            If ``x`` is not a vector of the set's dimension, or holds NaN (as
            :meth:`contains` and :meth:`project` do; a NaN violation would compare as
            "inside" nowhere and "outside" nowhere).
        """
        xx = self._point(x)
        vals = self.row_values(xx)
        v = float(np.maximum(vals.max(), 0.0)) if vals.size else 0.0
        if v != v:  # NaN: from the point (the sets are finite); named as contains names it
            as_vector(xx, "x", size=self.dim)  # NaN, or inf times a zero coefficient
        return v

    def _point(self, x: ArrayLike) -> FloatArray:
        """``x`` as a float vector of the set's dimension (a ShapeError naming x if not)."""
        xx = np.asarray(x, dtype=np.float64)
        if xx.shape != (self.dim,):
            xx = as_vector(x, "x", size=self.dim, allow_inf=True)
        return xx

    def contains(self, x: ArrayLike, tol: float = 1e-9) -> bool:
        """Return True if ``x`` lies in the set up to the tolerance ``tol``."""
        x = as_vector(x, "x", size=self.dim)
        return self.violation(x) <= tol

    def project(self, x: ArrayLike) -> FloatArray:
        """Euclidean projection onto the set (a QP; a clip for boxes)."""
        from ._qp import project_onto

        xx = as_vector(x, "x", size=self.dim)
        return project_onto(xx, None if self.is_box else self.matrix, self.lower_rows,
                            self.upper_rows)

    def bounding_box(self) -> tuple[FloatArray, FloatArray]:
        """Smallest axis-aligned box containing the set (by 2 * dim linear programs)."""
        from scipy.optimize import linprog

        a, b = self.as_inequalities()
        lo = np.empty(self.dim)
        hi = np.empty(self.dim)
        for i in range(self.dim):
            c = np.zeros(self.dim)
            c[i] = 1.0
            for sign, out in ((1.0, lo), (-1.0, hi)):
                res = linprog(sign * c, A_ub=a, b_ub=b, bounds=[(None, None)] * self.dim,
                              method="highs")
                out[i] = sign * res.fun if res.status == 0 else -sign * np.inf
        return lo, hi

    def is_bounded(self) -> bool:
        """True if the set is bounded.

        For ``{x : A x <= b}`` (non-empty) this holds iff only ``d = 0`` solves
        ``A d <= 0``, i.e. iff the rows of A span the space and some strictly positive
        ``lambda`` has ``A^T lambda = 0`` (Stiemke's lemma): one rank test and one LP.
        """
        a, _ = self.as_inequalities()
        if a.shape[0] == 0:
            return False
        if _single_rows_bound_every_variable(a):  # a box inside: bounded, no rank test
            return True
        if not _is_sparse(a) and a.size > 100_000 and np.count_nonzero(a) < 0.05 * a.size:
            import scipy.sparse as sp  # mostly zeros (capability polygons): rank by sparse LU

            a = sp.csr_matrix(a)
        if not _full_column_rank(a):
            return False
        from scipy.optimize import linprog

        res = linprog(np.zeros(a.shape[0]), A_eq=a.T, b_eq=np.zeros(self.dim),
                      bounds=[(1.0, None)] * a.shape[0], method="highs")
        return bool(res.status == 0)

    def sample(self, n: int, rng: np.random.Generator | int | None = None) -> FloatArray:
        """Draw ``n`` points uniformly from the set (requires a bounded set).

        Boxes are sampled directly; polyhedra by rejection from their bounding box.

        Raises
        ------
        InvalidArgumentError
            If ``n`` is not an int >= 0 (named).
        EmptySetError
            If the set is unbounded, or has no interior to sample (flat: an equality
            written as two rows, or a sliver rejection sampling cannot hit).
        """
        n = check_int(n, "n", minimum=0)
        rng = np.random.default_rng(rng)
        lo, hi = self.bounding_box()
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise EmptySetError("cannot sample an unbounded set (sample needs a bounded one)")
        hi = np.maximum(hi, lo)  # a flat direction whose LP bounds crossed by round-off
        if self.is_box:
            return rng.uniform(lo, hi, size=(n, self.dim))
        out: list[FloatArray] = []
        count = 0
        a, b = self.as_inequalities()
        for _ in range(200):
            cand = rng.uniform(lo, hi, size=(max(4 * n, 64), self.dim))
            keep = cand[np.all(np.asarray(cand @ a.T) <= b, axis=1)] if a.shape[0] else cand
            out.append(keep)
            count += keep.shape[0]
            if count >= n:
                break
        pts = np.vstack(out)
        if pts.shape[0] < n:
            raise EmptySetError(
                f"sample found {pts.shape[0]} of n = {n} points by rejection from the bounding "
                "box: the set has no interior to sample (it is flat, e.g. an equality written as "
                "two rows) or is too thin a sliver of its box")
        return pts[:n]


#: the most seconds Polyhedron's emptiness LP may take (a set of 10**5 rows)
EMPTINESS_TIME_LIMIT = 20.0
#: above this many rows the emptiness LP runs without HiGHS's presolve
PRESOLVE_MAX_ROWS = 2000

#: Box.as_inequalities gives a dense A up to this dimension, a sparse one above
DENSE_BOX_MAX = 2000


class Box(ConstraintSet):
    """The box ``{x : lower <= x <= upper}``.

    Parameters
    ----------
    lower, upper : array_like, shape (n,)
        Bounds; ``-inf`` / ``+inf`` entries leave a side unbounded. NaN is rejected,
        and so is ``lower > upper`` (an empty box).
    """

    def __init__(self, lower: ArrayLike, upper: ArrayLike) -> None:
        lo = as_vector(lower, "lower", allow_inf=True)
        hi = as_vector(upper, "upper", allow_inf=True)
        if lo.shape != hi.shape:
            raise ShapeError(
                f"lower and upper must have the same shape, got {lo.shape} and {hi.shape}"
            )
        bad = np.flatnonzero(lo > hi)
        if bad.size:
            i = int(bad[0])
            raise EmptySetError(
                f"Box is empty: lower[{i}] = {lo[i]} > upper[{i}] = {hi[i]}"
            )
        if np.any(lo == np.inf) or np.any(hi == -np.inf):
            raise EmptySetError("Box is empty: a lower bound is +inf or an upper bound is -inf")
        super().__init__(None, lo, hi)
        self._eye: FloatArray | None = None

    @property
    def matrix(self) -> FloatArray:
        """The identity (built on first use; the library itself never needs it for a box)."""
        if self._eye is None:
            self._eye = np.eye(self.dim)
        return self._eye

    def as_inequalities(self) -> tuple[Any, FloatArray]:
        """Return ``(A, b)`` with the box equal to ``{x : A x <= b}`` (rows as the base class).

        ``A`` is a dense array up to :data:`DENSE_BOX_MAX` entries and a ``scipy.sparse``
        CSR matrix above (a box of 10 000 outputs would otherwise be a dense 0.8 GB identity
        in every saddle-point or penalty controller).
        """
        if self.dim <= DENSE_BOX_MAX:
            return super().as_inequalities()
        import scipy.sparse as sp

        up, lo = self._upper_idx, self._lower_idx
        rows = np.arange(up.size + lo.size)
        cols = np.concatenate([up, lo])
        vals = np.concatenate([np.ones(up.size), -np.ones(lo.size)])
        a = sp.csr_matrix((vals, (rows, cols)), shape=(rows.size, self.dim))
        b = np.concatenate([self.upper_rows[up], -self.lower_rows[lo]])
        return a, b

    def times(self, x: FloatArray) -> FloatArray:
        """``x`` itself (M is the identity)."""
        return np.asarray(x, dtype=np.float64)

    @property
    def lower(self) -> FloatArray:
        """Lower bounds."""
        return self.lower_rows

    @property
    def upper(self) -> FloatArray:
        """Upper bounds."""
        return self.upper_rows

    @property
    def is_box(self) -> bool:
        """Always True."""
        return True

    def violation(self, x: ArrayLike) -> float:
        """Largest bound violation of a point (a ShapeError or NonFiniteError naming ``x``
        for a point of the wrong size or with NaN, as :meth:`ConstraintSet.violation`)."""
        xx = self._point(x)
        v = max(float(np.max(xx - self.upper_rows, initial=0.0)),
                float(np.max(self.lower_rows - xx, initial=0.0)))
        if v != v or np.isnan(xx).any():
            as_vector(xx, "x", size=self.dim, allow_inf=True)
        return v

    def project(self, x: ArrayLike) -> FloatArray:
        """Clip ``x`` to the box."""
        return np.clip(as_vector(x, "x", size=self.dim), self.lower_rows, self.upper_rows)

    def bounding_box(self) -> tuple[FloatArray, FloatArray]:
        """The box itself."""
        return self.lower_rows.copy(), self.upper_rows.copy()

    def is_bounded(self) -> bool:
        """True if every bound is finite."""
        return bool(np.all(np.isfinite(self.lower_rows)) and np.all(np.isfinite(self.upper_rows)))

    def __repr__(self) -> str:
        return f"Box(lower={self.lower_rows.tolist()}, upper={self.upper_rows.tolist()})"


class Polyhedron(ConstraintSet):
    """The polyhedron ``{x : A x <= b}``.

    Parameters
    ----------
    A : array_like or scipy.sparse matrix, shape (m, n)
        Constraint matrix (finite). A sparse matrix is kept sparse (CSR).
    b : array_like, shape (m,)
        Right-hand side (finite, or ``+inf`` for a row that never binds).
    point : array_like, shape (n,), optional
        Keyword-only. A point the caller knows to lie in the set (a unit's operating
        point in its capability polygon): when it does (one product ``A point <= b``),
        the set is not empty and the emptiness LP is skipped. So is it when ``b >= 0``
        (the origin is in the set). Otherwise the LP runs, for at most
        :data:`EMPTINESS_TIME_LIMIT` seconds.

    Raises
    ------
    EmptySetError
        If no point satisfies ``A x <= b`` (checked by a linear program).
    """

    def __init__(self, A: ArrayLike, b: ArrayLike, *,  # noqa: N803 - paper notation
                 point: ArrayLike | None = None) -> None:
        a = _as_constraint_matrix(A)
        if a.shape[1] == 0:
            raise ShapeError(f"A must have at least one column (one per variable), got shape {a.shape}")
        bb = as_vector(b, "b", size=a.shape[0], allow_inf=True)
        if np.any(bb == -np.inf):
            raise EmptySetError(f"Polyhedron is empty: b[{int(np.argmax(bb == -np.inf))}] is -inf")
        super().__init__(a, np.full(a.shape[0], -np.inf), bb)
        if point is not None:
            x0 = as_vector(point, "point", size=a.shape[1])
            if np.all(np.asarray(a @ x0, dtype=np.float64) <= bb + 1e-12 * (1.0 + np.abs(bb))):
                return  # a point of the set: not empty, no LP
        if self._is_empty():
            raise EmptySetError("Polyhedron is empty: no x satisfies A x <= b")

    def _is_empty(self) -> bool:
        from scipy.optimize import linprog

        a, b = self.as_inequalities()
        if a.shape[0] == 0:
            return False
        # scale each row to unit largest entry: the LP's tolerances are absolute, and rows
        # with coefficients of 1e300 (or 1e-300) would otherwise look infeasible
        if _is_sparse(a):
            norm = np.asarray(abs(a).max(axis=1).toarray(), dtype=np.float64).ravel()
        else:
            norm = np.max(np.abs(a), axis=1)
        zero = norm == 0.0
        if np.any(zero & (b < 0.0)):
            return True  # a row 0 <= b with b < 0
        keep = ~zero & np.isfinite(b)
        if not np.any(keep):
            return False
        if np.all(b[keep] >= 0.0):
            return False  # x = 0 satisfies every row: no LP (capability polygons, boxes, ...)
        inv = 1.0 / norm[keep]
        if _is_sparse(a):
            import scipy.sparse as sps

            a_s: Any = sps.diags(inv) @ a[np.flatnonzero(keep)]
        else:
            a_s = a[keep] * inv[:, None]
        b_s = b[keep] * inv
        # HiGHS's presolve compares rows pairwise (quadratic: 128 s of a 10**5-facet polygon);
        # the simplex itself decides feasibility without it
        opts: dict[str, Any] = {"time_limit": EMPTINESS_TIME_LIMIT}
        if a_s.shape[0] > PRESOLVE_MAX_ROWS:
            opts["presolve"] = False
        res = linprog(np.zeros(self.dim), A_ub=a_s, b_ub=b_s, bounds=[(None, None)] * self.dim,
                      method="highs", options=opts)
        if res.status == 1:  # the time limit: not proven empty (a step QP would say so later)
            logger.warning("Polyhedron: the emptiness check of %d rows x %d variables stopped at "
                           "its time limit (%g s); the set is taken as non-empty",
                           a_s.shape[0], self.dim, EMPTINESS_TIME_LIMIT)
        return bool(res.status == 2)

    @property
    def A(self) -> FloatArray:  # noqa: N802 - paper notation
        """Constraint matrix."""
        return self.matrix

    @property
    def b(self) -> FloatArray:
        """Right-hand side."""
        return self.upper_rows

    def __repr__(self) -> str:
        kind = ", sparse" if self.is_sparse else ""
        return f"Polyhedron(A.shape={self.matrix.shape}{kind})"
