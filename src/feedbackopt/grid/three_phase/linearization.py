"""Analytic sensitivities of the three-phase power flow at a solved operating point.

The unbalanced power flow solved by the engine is, at every phase node ``i`` (bus and
phase), the complex power balance

.. math::  F_i(V, u) = V_i \\overline{(Y V - I_{src})_i} - S_i(u, |V_i|) = 0,

with ``Y`` the phase-domain admittance (:mod:`feedbackopt.grid.three_phase.admittance`), ``I_src`` the sources'
Norton currents and ``S_i`` the specified injection (the channels' set-points on
their phases, minus the loads, constant-impedance and constant-current parts
depending on ``|V_i|``). With ``V = V_r + j V_i`` and ``dF = A dV + B \\bar{dV}``,
``A = diag(\\overline{Y V - I_{src}})``, ``B = diag(V) \\bar{Y}``, the real Jacobian is

.. math::  J = \\begin{bmatrix} \\Re(A + B) & -\\Im(A - B) \\\\
                               \\Im(A + B) & \\Re(A - B) \\end{bmatrix},

one sparse LU of which gives ``dV/du = J^{-1} dS/du`` (one forward solve per input
column). The outputs follow by the chain rule: ``d|V_i| = Re(\\bar V_i dV_i) / |V_i|``;
a branch's phase current ``I = Y_f V`` and ``d|I| = Re(\\bar I dI) / |I|``;
``VUF = |V_2| / |V_1|`` with ``V_1 = (V_a + a V_b + a^2 V_c) / 3`` and
``V_2 = (V_a + a^2 V_b + a V_c) / 3``. The controller's step (the paper's eq. (6)
with this ``dh/du``) reads the rows it keeps through :meth:`rows`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from ... import _kernels as _compiled
from .admittance import BASE_POWER_3P, ThreePhaseAdmittance

__all__ = ["JacobianStructure", "OutputMap", "ThreePhaseLinearization", "vuf"]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
_A = np.exp(2j * np.pi / 3)


def vuf(v: ComplexArray) -> FloatArray:
    """The voltage-unbalance factor ``|V_2| / |V_1|`` of phase voltages ``(n, 3)``.

    Parameters
    ----------
    v : ndarray complex (n, 3)
        Phase-to-neutral voltages a, b, c.

    Returns
    -------
    ndarray (n,)
    """
    v = np.asarray(v)
    v1 = (v[:, 0] + _A * v[:, 1] + _A**2 * v[:, 2]) / 3.0
    v2 = (v[:, 0] + _A**2 * v[:, 1] + _A * v[:, 2]) / 3.0
    return np.abs(v2) / np.abs(v1)


@dataclass(frozen=True)
class OutputMap:
    """Which outputs ``y`` the linearization returns, in order.

    ``[|V| of (bus, phase) for out_bus x 3 phases, line loading per phase,
    transformer loading per phase, VUF of out_bus]``.

    Attributes
    ----------
    out_bus : ndarray of int
        Bus positions (in the admittance model) of the voltage and VUF outputs.
    line_rows, trafo_rows : ndarray of int
        Branch rows of the line and transformer outputs.
    line_rating : ndarray
        Rated current of each line (pu of its bus's base current).
    trafo_rating : ndarray (k, 2)
        Rated current of each transformer at its from / to end (pu).
    """

    out_bus: NDArray[np.int64]
    line_rows: NDArray[np.int64]
    line_rating: FloatArray
    trafo_rows: NDArray[np.int64]
    trafo_rating: FloatArray

    @property
    def n_outputs(self) -> int:
        """Number of outputs."""
        return 4 * self.out_bus.size + 3 * (self.line_rows.size + self.trafo_rows.size)



def _unit_lower_solve(indptr, indices, data, y):  # noqa: ANN001, ANN202
    """``L t = y`` in place (L unit lower triangular, CSC), many right-hand sides (rows)."""
    n, k = y.shape
    for j in range(n):
        for p in range(indptr[j], indptr[j + 1]):
            i = indices[p]
            if i > j:
                v = data[p]
                for c in range(k):
                    y[i, c] -= v * y[j, c]


def _upper_solve(indptr, indices, data, y):  # noqa: ANN001, ANN202
    """``U t = y`` in place (U upper triangular, CSC), many right-hand sides (rows)."""
    n, k = y.shape
    for j in range(n - 1, -1, -1):
        diag = 1.0
        for p in range(indptr[j], indptr[j + 1]):
            if indices[p] == j:
                diag = data[p]
        for c in range(k):
            y[j, c] /= diag
        for p in range(indptr[j], indptr[j + 1]):
            i = indices[p]
            if i < j:
                v = data[p]
                for c in range(k):
                    y[i, c] -= v * y[j, c]


def _refactor(n, ap, ai, ax, lp, li, lx, up, ui, ux, x):  # noqa: ANN001, ANN202
    """Left-looking LU without pivoting on a known pattern (CSC): L unit lower, U upper.

    Column j: scatter A[:, j], subtract L[:, k] x[k] for the rows k < j of U's pattern in
    ascending order, then U[:, j] = x on its pattern and L[:, j] = x / U[j, j] below it.
    """
    for j in range(n):
        for p in range(ap[j], ap[j + 1]):
            x[ai[p]] = ax[p]
        for q in range(up[j], up[j + 1]):
            k = ui[q]
            if k < j:
                xk = x[k]
                if xk != 0.0:
                    for p in range(lp[k], lp[k + 1]):
                        i = li[p]
                        if i > k:
                            x[i] -= lx[p] * xk
        d = x[j]
        for q in range(up[j], up[j + 1]):
            ux[q] = x[ui[q]]
            x[ui[q]] = 0.0
        for p in range(lp[j], lp[j + 1]):
            i = li[p]
            if i > j:
                lx[p] = x[i] / d
            else:
                lx[p] = 1.0
            x[i] = 0.0


_KERNELS: list[object] = []


def _sweeps() -> tuple[object, object, object] | None:
    """The compiled forward sweeps and the refactorization (None without numba)."""
    if not _KERNELS:
        _KERNELS.append((_compiled.compile_kernel(_unit_lower_solve),
                         _compiled.compile_kernel(_upper_solve),
                         _compiled.compile_kernel(_refactor)) if _compiled.available() else None)
    return _KERNELS[0]  # type: ignore[return-value]


class _Factors:
    """``A = L U`` from :func:`_refactor`, with the parts of SuperLU's interface used here."""

    def __init__(self, low: sp.csc_matrix, up: sp.csc_matrix) -> None:
        self.L, self.U = low, up
        self.perm_r = self.perm_c = np.arange(low.shape[0])

    def solve(self, b: FloatArray, trans: str = "N") -> FloatArray:
        """``A x = b`` (or ``A^T x = b`` with ``trans="T"``), b of shape (n,) or (n, k)."""
        from .._adjoint import _kernels as adjoint_kernels

        one = np.ndim(b) == 1
        z = np.array(np.reshape(b, (np.shape(b)[0], -1)), dtype=np.float64, order="C")
        low, up = self.L, self.U
        if trans == "N":
            kernels: Any = _sweeps()
            kernels[0](low.indptr, low.indices, low.data, z)
            kernels[1](up.indptr, up.indices, up.data, z)
        else:
            upper_t, lower_t = adjoint_kernels()
            upper_t(up.indptr, up.indices, up.data, z)
            lower_t(low.indptr, low.indices, low.data, z)
        return z[:, 0] if one else z


class JacobianStructure:
    """What stays fixed between linearizations of one model: patterns, orderings, slices.

    The Jacobian's pattern is that of ``Y`` (with its diagonal) in each of the four
    real blocks; its entries are written into a CSC matrix whose order was found once
    (a symmetric minimum-degree ordering of the first Jacobian, kept), so that each
    linearization assembles by one gather and factorizes without reordering.

    Parameters
    ----------
    adm : ThreePhaseAdmittance
        The model.
    outputs : OutputMap
        The outputs.
    """

    def __init__(self, adm: ThreePhaseAdmittance, outputs: OutputMap) -> None:
        y = sp.csr_matrix(adm.ybus)
        y.sum_duplicates()
        n = y.shape[0]
        pattern = (abs(y) + sp.identity(n, format="csr")).tocoo()
        r, c = pattern.row.astype(np.int64), pattern.col.astype(np.int64)
        self.n = n
        self.r, self.c = r, c
        self.y_vals = np.asarray(y[r, c]).ravel()
        self.is_diag = r == c
        rows = np.concatenate([r, r, r + n, r + n])
        cols = np.concatenate([c, c + n, c, c + n])
        self.rows, self.cols = rows, cols
        self.order: NDArray[np.int64] | None = None  # the kept symmetric ordering
        self.factor_pattern: Any = None  # (L, U) of the first LU; False: SuperLU each time
        self._csc: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]] | None = None
        br_l = (3 * outputs.line_rows[:, None] + np.arange(3)[None, :]).ravel()
        br_t = (3 * outputs.trafo_rows[:, None] + np.arange(3)[None, :]).ravel()
        self.branch = []
        for br, rating in ((br_l, np.column_stack([outputs.line_rating] * 2)),
                           (br_t, outputs.trafo_rating)):
            self.branch.append((sp.csr_matrix(adm.yf[br]), sp.csr_matrix(adm.yt[br]),
                                np.repeat(rating[:, 0], 3), np.repeat(rating[:, 1], 3)))
        self.phase_nodes = (3 * outputs.out_bus[:, None] + np.arange(3)[None, :]).ravel()

    def matrix(self, data: FloatArray) -> sp.csc_matrix:
        """The (reordered) Jacobian with COO entries ``data`` (in ``rows, cols`` order)."""
        if self._csc is None:
            assert self.order is not None  # order[i]: the new position of unknown i
            m = sp.csc_matrix((np.arange(1, data.size + 1, dtype=float),
                               (self.order[self.rows], self.order[self.cols])),
                              shape=(2 * self.n,) * 2)
            m.sort_indices()
            self._csc = ((m.data - 1).astype(np.int64), m.indices.copy(), m.indptr.copy())
        gather, indices, indptr = self._csc
        return sp.csc_matrix((data[gather], indices, indptr), shape=(2 * self.n,) * 2)


def _factorize(struct: JacobianStructure, data: FloatArray) -> object:
    """LU of the Jacobian in the kept ordering (found at the first call).

    The first factorization is SuperLU's (a minimum-degree ordering, then without pivoting
    in that order); its pattern is kept, and later ones are :func:`_refactor` on it
    (compiled), unless numba is missing or a pivot is tiny (SuperLU again, with pivoting).
    """
    opts = {"diag_pivot_thresh": 0.01, "options": {"SymmetricMode": True}}
    if struct.order is None:
        full = sp.csc_matrix((data, (struct.rows, struct.cols)), shape=(2 * struct.n,) * 2)
        struct.order = np.asarray(spla.splu(full, permc_spec="MMD_AT_PLUS_A", **opts).perm_c,
                                  dtype=np.int64)
    mat = struct.matrix(data)
    kernels = _sweeps()
    n = mat.shape[0]
    if struct.factor_pattern is None and kernels is not None:
        lu0 = spla.splu(mat, permc_spec="NATURAL", diag_pivot_thresh=0.0,
                        options={"SymmetricMode": True})
        if np.array_equal(lu0.perm_r, np.arange(n)) and np.array_equal(lu0.perm_c, np.arange(n)):
            low, up = sp.csc_matrix(lu0.L), sp.csc_matrix(lu0.U)
            low.sort_indices()
            up.sort_indices()
            struct.factor_pattern = (low, up)
        else:
            struct.factor_pattern = False
    if kernels is None or not struct.factor_pattern:
        return spla.splu(mat, permc_spec="NATURAL", **opts)
    low0, up0 = struct.factor_pattern
    low = sp.csc_matrix((np.empty_like(low0.data), low0.indices, low0.indptr), shape=low0.shape)
    up = sp.csc_matrix((np.empty_like(up0.data), up0.indices, up0.indptr), shape=up0.shape)
    mat.sort_indices()
    refactor = kernels[2]
    refactor(n, mat.indptr, mat.indices, mat.data, low.indptr,  # type: ignore[operator]
             low.indices, low.data, up.indptr, up.indices, up.data, np.zeros(n))
    diag = np.abs(up.diagonal())
    if not np.all(np.isfinite(up.data)) or diag.min() <= 1e-12 * diag.max():
        return spla.splu(mat, permc_spec="NATURAL", **opts)  # a tiny pivot: pivot after all
    return _Factors(low, up)


class ThreePhaseLinearization:
    """``dy/du`` of the three-phase power flow at a solved point, from one sparse LU.

    It is a :class:`~feedbackopt.sensitivity.SensitivityOperator` (``rows``,
    ``matvec``, ``rmatvec``, ``shape``), and :meth:`dense` gives the matrix.

    Parameters
    ----------
    adm : ThreePhaseAdmittance
        The model the engine solves.
    v : ndarray complex (3 n,)
        The solved phase voltages (pu).
    unit_bus : ndarray of int (n_units,)
        Bus position of each unit.
    channel_unit : ndarray of int (n_channels,)
        Unit of each input channel.
    channel_weight : ndarray (n_channels, 3)
        Share of the channel on each phase of its unit.
    outputs : OutputMap
        The outputs.
    input_scale : float
        W (var) per input unit (1e3 for kW).
    load_dvm : ndarray complex (3 n,), optional
        ``d S_spec / d|V|`` of voltage-dependent loads and gens at each phase node.
    structure : JacobianStructure, optional
        The patterns and orderings of this model, kept by the engine between
        linearizations (built here if not given).
    """

    def __init__(self, adm: ThreePhaseAdmittance, v: ComplexArray, unit_bus: NDArray[np.int64],
                 channel_unit: NDArray[np.int64], channel_weight: FloatArray,
                 outputs: OutputMap, *, input_scale: float = 1.0,
                 load_dvm: ComplexArray | None = None,
                 structure: JacobianStructure | None = None) -> None:
        self.adm = adm
        self.v = np.asarray(v, dtype=complex)
        self.outputs = outputs
        st = JacobianStructure(adm, outputs) if structure is None else structure
        self.structure = st
        n3 = self.v.size
        nc = channel_unit.size
        self.n_inputs = 2 * nc
        self.n_outputs = outputs.n_outputs
        v = self.v
        i_net = adm.ybus @ v - adm.source_current
        # A + B and j (A - B) on Y's pattern (A = diag(conj(I_net)), B = diag(V) conj(Y))
        b_vals = v[st.r] * np.conj(st.y_vals)
        a_vals = np.where(st.is_diag, np.conj(i_net)[st.r], 0.0)
        m1 = a_vals + b_vals
        m2 = 1j * (a_vals - b_vals)
        if load_dvm is not None and np.any(load_dvm != 0):
            # S_spec depends on |V|: d(-S_spec) = -D d|V|, d|V| = (Vr dVr + Vi dVi) / |V|
            d = np.where(st.is_diag, load_dvm[st.r], 0.0)
            vm = np.abs(v[st.r])
            m1 = m1 - d * v[st.r].real / vm
            m2 = m2 - d * v[st.r].imag / vm
        data = np.concatenate([m1.real, m2.real, m1.imag, m2.imag])
        self._lu = _factorize(st, data)
        # dS/du: channel c drives phase nodes 3 b + p with weight w[c, p]
        scale = input_scale / (BASE_POWER_3P / 3.0)
        cb = unit_bus[channel_unit]
        ch, ph = np.nonzero(channel_weight)
        nodes = 3 * cb[ch] + ph
        w = channel_weight[ch, ph] * scale
        self._rhs_rows = np.concatenate([nodes, n3 + nodes])
        self._rhs_cols = np.concatenate([ch, nc + ch])
        self._rhs_vals = np.concatenate([w, w])
        self._dense: FloatArray | None = None
        self._dv: ComplexArray | None = None
        self._row_cache: dict[int, FloatArray] = {}
        self._adjoint: Any = None

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_outputs, n_inputs)``."""
        return (self.n_outputs, self.n_inputs)

    def _solve(self, rows: NDArray[np.int64], cols: NDArray[np.int64], vals: FloatArray,
               k: int) -> FloatArray:
        """``J x = b`` for ``k`` right-hand sides ``b[rows, cols] = vals`` (original order)."""
        order = self.structure.order
        assert order is not None
        lu: Any = self._lu
        sweeps = _sweeps() if k >= 4 else None
        z = np.zeros((order.size, k))
        if sweeps is None:
            np.add.at(z, (order[rows], cols), vals)
            return np.asarray(lu.solve(z), dtype=np.float64)[order]
        # Pr Jp Pc = L U (scipy's convention): L U t = Pr b, x = Pc t
        np.add.at(z, (lu.perm_r[order[rows]], cols), vals)
        low, up = lu.L, lu.U
        lower, upper = sweeps[:2]  # type: ignore[index]
        lower(low.indptr, low.indices, low.data, z)  # type: ignore[operator]
        upper(up.indptr, up.indices, up.data, z)  # type: ignore[operator]
        return z[lu.perm_c[order]]

    def voltage_derivative(self) -> ComplexArray:
        """``dV/du`` (3 n, n_inputs) of every phase voltage (pu per input unit)."""
        if self._dv is None:
            n3 = self.v.size
            x = self._solve(self._rhs_rows, self._rhs_cols, self._rhs_vals, self.n_inputs)
            self._dv = x[:n3] + 1j * x[n3:]
        return self._dv

    def dense(self) -> FloatArray:
        """The matrix ``dy/du`` (n_outputs, n_inputs)."""
        if self._dense is None:
            self._dense = self._outputs(self.voltage_derivative())
        return self._dense

    def _outputs(self, dv: ComplexArray) -> FloatArray:
        out, st = self.outputs, self.structure
        v = self.v
        pn = st.phase_nodes
        vv = v[pn]
        parts = [np.real(np.conj(vv)[:, None] * dv[pn]) / np.abs(vv)[:, None]]
        for yf, yt, r_f, r_t in st.branch:
            if not r_f.size:
                continue
            i_f, i_t = yf @ v, yt @ v
            worse = np.abs(i_f) / r_f >= np.abs(i_t) / r_t
            cur = np.where(worse, i_f, i_t)
            rat = np.where(worse, r_f, r_t)
            d_i = np.where(worse[:, None], yf @ dv, yt @ dv)
            mag = np.abs(cur)
            unit = np.divide(np.conj(cur), mag, out=np.zeros_like(cur), where=mag > 0)
            parts.append(np.real(unit[:, None] * d_i) / rat[:, None])
        va, vb, vc = (v[3 * out.out_bus + p] for p in range(3))
        da, db, dc = (dv[3 * out.out_bus + p] for p in range(3))
        v1 = (va + _A * vb + _A**2 * vc) / 3.0
        v2 = (va + _A**2 * vb + _A * vc) / 3.0
        d1 = (da + _A * db + _A**2 * dc) / 3.0
        d2 = (da + _A**2 * db + _A * dc) / 3.0
        m1, m2 = np.abs(v1), np.abs(v2)
        dm1 = np.real(np.conj(v1)[:, None] * d1) / m1[:, None]
        dm2 = np.real(np.divide(np.conj(v2), m2, out=np.zeros_like(v2), where=m2 > 0)[:, None]
                      * d2)
        parts.append((dm2 * m1[:, None] - m2[:, None] * dm1) / (m1**2)[:, None])
        return np.vstack(parts)

    def _coefficients(self, index: NDArray[np.int64]
                      ) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray]:
        """``c_i = d y_i / d[V_r; V_i]`` of the outputs ``index`` as (position, which, value)."""
        out, st = self.outputs, self.structure
        v = self.v
        n3 = v.size
        n_v = 3 * out.out_bus.size
        pos: list[NDArray[np.int64]] = []
        which: list[NDArray[np.int64]] = []
        coef: list[ComplexArray] = []  # complex g: d y = Re(g dV) = Re(g) dVr - Im(g) dVi
        k_all = np.arange(index.size)
        sel = index < n_v
        if sel.any():
            pn = st.phase_nodes[index[sel]]
            pos.append(pn)
            which.append(k_all[sel])
            coef.append(np.conj(v[pn]) / np.abs(v[pn]))
        start = n_v
        for yf, yt, r_f, r_t in st.branch:
            size = r_f.size
            sel = (index >= start) & (index < start + size)
            if sel.any():
                k = index[sel] - start
                f, t = yf[k], yt[k]
                i_f, i_t = f @ v, t @ v
                worse = np.abs(i_f) / r_f[k] >= np.abs(i_t) / r_t[k]
                cur = np.where(worse, i_f, i_t)
                rat = np.where(worse, r_f[k], r_t[k])
                mag = np.abs(cur)
                unit = np.divide(np.conj(cur), mag, out=np.zeros_like(cur), where=mag > 0)
                for mat, mask in ((f, worse), (t, ~worse)):
                    m = sp.diags(np.where(mask, unit / rat, 0.0)) @ mat
                    m = m.tocoo()
                    pos.append(m.col.astype(np.int64))
                    which.append(k_all[sel][m.row])
                    coef.append(m.data)
            start += size
        sel = index >= start
        if sel.any():
            b = out.out_bus[index[sel] - start]
            vb = [v[3 * b + p] for p in range(3)]
            v1 = (vb[0] + _A * vb[1] + _A**2 * vb[2]) / 3.0
            v2 = (vb[0] + _A**2 * vb[1] + _A * vb[2]) / 3.0
            m1, m2 = np.abs(v1), np.abs(v2)
            u1 = np.conj(v1) / m1
            u2 = np.divide(np.conj(v2), m2, out=np.zeros_like(v2), where=m2 > 0)
            w1 = np.array([1.0, _A, _A**2]) / 3.0
            w2 = np.array([1.0, _A**2, _A]) / 3.0
            for p in range(3):
                pos.append(3 * b + p)
                which.append(k_all[sel])
                coef.append((u2 * w2[p] * m1 - m2 * u1 * w1[p]) / m1**2)
        g = np.concatenate(coef) if coef else np.zeros(0, complex)
        at = np.concatenate(pos) if pos else np.zeros(0, np.int64)
        wh = np.concatenate(which) if which else np.zeros(0, np.int64)
        return (np.concatenate([at, n3 + at]), np.concatenate([wh, wh]),
                np.concatenate([g.real, -g.imag]))

    def _adjoint_rows(self, index: NDArray[np.int64], weights: FloatArray | None = None
                      ) -> FloatArray:
        """``(J^{-T} c_i)^T dS/du`` for the outputs ``index`` (or one weighted sum of them)."""
        pos, which, val = self._coefficients(index)
        k = index.size
        if weights is not None:
            val = val * weights[which]
            which = np.zeros_like(which)
            k = 1
        order = self.structure.order
        assert order is not None
        z = np.zeros((order.size, k))
        np.add.at(z, (order[pos], which), val)
        lu: Any = self._lu
        if k >= 4 and _compiled.available():
            from .._adjoint import AdjointSolver

            if self._adjoint is None:
                self._adjoint = AdjointSolver(lu)
            lam_p = self._adjoint.solve_transposed(z)
        else:
            lam_p = np.asarray(lu.solve(z, trans="T"), dtype=np.float64)
        lam = lam_p[order[self._rhs_rows]]  # (nnz of dS/du, k)
        out = np.zeros((k, self.n_inputs))
        np.add.at(out.T, self._rhs_cols, lam * self._rhs_vals[:, None])
        return out

    def rows(self, index: NDArray[np.int64] | list[int]) -> FloatArray:
        """Rows ``index`` of ``dy/du`` (k, n_inputs): one adjoint solve ``J^{-T} c_i`` each."""
        index = np.asarray(index, dtype=np.int64).ravel()
        if index.size and (index.min() < 0 or index.max() >= self.n_outputs):
            raise IndexError(f"output rows must lie in 0..{self.n_outputs - 1}")
        if self._dense is not None:
            return self._dense[index]
        if index.size == 0:
            return np.zeros((0, self.n_inputs))
        cache = self._row_cache
        missing = np.unique(np.fromiter((i for i in index.tolist() if i not in cache), np.int64))
        if missing.size:
            for i, r in zip(missing.tolist(), self._adjoint_rows(missing), strict=True):
                cache[i] = r
        return np.array([cache[i] for i in index.tolist()]).reshape(index.size, self.n_inputs)

    def matvec(self, w: FloatArray) -> FloatArray:
        """``dy/du @ w`` (n_outputs,): one forward solve."""
        w = np.asarray(w, dtype=float)
        if self._dense is not None:
            return self._dense @ w
        if self._dv is not None:
            return self._outputs((self._dv @ w)[:, None])[:, 0]
        n3 = self.v.size
        x = self._solve(self._rhs_rows, np.zeros_like(self._rhs_cols),
                        self._rhs_vals * w[self._rhs_cols], 1)
        return self._outputs((x[:n3] + 1j * x[n3:])[:, :1])[:, 0]

    def rmatvec(self, v: FloatArray) -> FloatArray:
        """``(dy/du)^T v`` (n_inputs,): one adjoint solve for the weighted sum of rows."""
        v = np.asarray(v, dtype=float)
        if v.shape != (self.n_outputs,):
            raise ValueError(f"v must have shape ({self.n_outputs},), got {v.shape}")
        if self._dense is not None:
            return self._dense.T @ v
        nz = np.flatnonzero(v)
        if nz.size == 0:
            return np.zeros(self.n_inputs)
        return self._adjoint_rows(nz, v[nz])[0]
