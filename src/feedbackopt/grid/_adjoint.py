"""Many adjoint solves ``A^T X = B`` with one SuperLU factorization, fast.

SuperLU's own solve (:meth:`scipy.sparse.linalg.SuperLU.solve`) treats the right-hand
sides one after the other with supernodal kernels that, on the power-flow Jacobian of a
radial feeder (supernodes of one or two columns), run at about 0.4 ms per right-hand side
on a 5479-bus net. The rows of ``dy/du`` that a step QP needs are ~100 right-hand sides
at once; the two triangular solves here sweep the factors once for all of them (the
right-hand sides stored row-major, so that each factor entry updates one contiguous
row), compiled with numba: 5-10x faster there. Without numba, SuperLU's solve is used.

With scipy's convention ``Pr A Pc = L U`` (``perm_r``, ``perm_c``):
``A^T = Pc U^T L^T Pr``, so ``A^T x = b`` is ``U^T z = Pc^T b``, ``L^T t = z``,
``x = Pr^T t``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import _kernels as _compiled

FloatArray = NDArray[np.float64]


def _upper_t_solve(indptr, indices, data, y):  # noqa: ANN001, ANN202
    """``U^T y = z`` in place (U upper triangular, CSC): row j of U^T is column j of U."""
    n, k = y.shape
    for j in range(n):
        diag = 1.0
        for p in range(indptr[j], indptr[j + 1]):
            i = indices[p]
            if i < j:
                v = data[p]
                for c in range(k):
                    y[j, c] -= v * y[i, c]
            elif i == j:
                diag = data[p]
        for c in range(k):
            y[j, c] /= diag


def _unit_lower_t_solve(indptr, indices, data, y):  # noqa: ANN001, ANN202
    """``L^T t = y`` in place (L unit lower triangular, CSC): row j of L^T is column j of L."""
    n, k = y.shape
    for j in range(n - 1, -1, -1):
        for p in range(indptr[j], indptr[j + 1]):
            i = indices[p]
            if i > j:
                v = data[p]
                for c in range(k):
                    y[j, c] -= v * y[i, c]


_KERNELS: Any = None  # the compiled sweeps, made at the first use (None without numba)


def _kernels() -> Any:
    """The compiled triangular solves (None without numba)."""
    global _KERNELS
    if _KERNELS is None and _compiled.available():
        _KERNELS = (_compiled.compile_kernel(_upper_t_solve),
                    _compiled.compile_kernel(_unit_lower_t_solve))
    return _KERNELS


class AdjointSolver:
    """``A^T X = B`` for many right-hand sides, from a ``scipy.sparse.linalg.splu`` of A.

    Parameters
    ----------
    lu : scipy.sparse.linalg.SuperLU
        The factorization of A.
    """

    #: below this many right-hand sides SuperLU's own solve is as fast
    MIN_RHS = 4

    def __init__(self, lu: Any) -> None:
        self._lu = lu
        self._factors: tuple[Any, ...] | None = None

    def is_fast(self, k: int) -> bool:
        """Whether ``k`` right-hand sides go through the compiled solves."""
        return k >= self.MIN_RHS and _kernels() is not None

    @property
    def perm_c(self) -> NDArray[np.int64]:
        """Where entry ``j`` of a right-hand side goes in :meth:`solve_permuted`'s input."""
        return self._lu.perm_c

    def _prepare(self) -> tuple[Any, ...]:
        if self._factors is None:
            lu = self._lu
            low, up = lu.L, lu.U
            for f in (low, up):
                if not f.has_sorted_indices:
                    f.sort_indices()
            self._factors = (low.indptr, low.indices, low.data, up.indptr, up.indices, up.data)
        return self._factors

    def solve_permuted(self, z: FloatArray, gather: NDArray[np.int64]) -> FloatArray:
        """``X[gather]`` with ``A^T X = B``, given ``z = Pc^T B`` (``z[perm_c] = B``).

        ``z`` (n, k), C-ordered, is overwritten.
        """
        upper_t_solve, unit_lower_t_solve = _kernels()
        lp, li, lx, up, ui, ux = self._prepare()
        upper_t_solve(up, ui, ux, z)
        unit_lower_t_solve(lp, li, lx, z)
        return z[self._lu.perm_r[gather]]

    def solve_transposed(self, b: FloatArray) -> FloatArray:
        """``X`` with ``A^T X = B`` (B of shape (n, k))."""
        if not self.is_fast(b.shape[1]):
            return np.asarray(self._lu.solve(b, trans="T"), dtype=np.float64)
        z = np.empty_like(b, order="C")
        z[self._lu.perm_c] = b
        return self.solve_permuted(z, np.arange(b.shape[0]))
