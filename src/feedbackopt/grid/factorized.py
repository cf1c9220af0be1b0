"""One sparse LU of the power-flow Jacobian: rows and products of ``dy/du`` at feeder scale.

:class:`FactorizedLinearization` is the sensitivity operator
(:class:`~feedbackopt.sensitivity.SensitivityOperator`) of a solved operating point
(:class:`~feedbackopt.grid.linearization.Linearization`): the step QP reads the rows of
the outputs it keeps and one product for all outputs, never the dense matrix. It is also
reached as ``feedbackopt.grid.linearization.FactorizedLinearization``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .linearization import (
    BranchLoading,
    Linearization,
    _branch_currents,
    _factorize,
    end_specs,
)

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

__all__ = ["FactorizedLinearization"]


class FactorizedLinearization:
    """One sparse LU of the power-flow Jacobian at a solved point: rows and products of ``dy/du``.

    For feeder-scale nets the dense ``dy/du`` (every output row, every input) is what
    costs; a step QP needs only the rows of the outputs it keeps and the predicted
    change of all outputs for one direction. Both come from the one factorization:

    * :meth:`rows`: row ``i`` of ``dy/du`` is ``(J^{-T} c_i)^T B`` (one adjoint solve
      per row; ``c_i`` the derivative of output ``i`` with respect to the angles and
      magnitudes, ``B`` the map from the inputs to the injection equations);
    * :meth:`matvec`: ``dy/du @ w`` for all outputs with one forward solve ``J^{-1} B w``.

    Parameters
    ----------
    lin : Linearization
        The solved operating point.
    input_scale : float
        Size of one input unit in the units of ``lin.power_scale``.
    line_ends : bool
        Append each line's loading at its from end, then at its to end.

    Notes
    -----
    Outputs are ``[|V| of lin.output_bus, line loadings, transformer loadings, (line
    loadings at the from ends, at the to ends)]`` as in :func:`output_jacobian` (no losses,
    no source power rows). Loading rows are differentiated at the branch's worse end, as
    there.
    """

    def __init__(self, lin: Linearization, *, input_scale: float = 1.0,
                 line_ends: bool = False) -> None:
        pat, self._lu = _factorize(lin, "COLAMD")
        self._adjoint_solver: Any = None
        self._row_cache: dict[int, FloatArray] = {}
        self.lin = lin
        self.pattern = pat
        v = lin.v
        m = lin.unit_bus.size
        self.n_inputs = 2 * m
        self._rp = pat.p_pos[lin.unit_bus]
        self._rq = pat.q_pos[lin.unit_bus]
        gain = np.ones(2 * m) if lin.unit_gain is None else np.asarray(lin.unit_gain, float)
        self._scale = lin.power_scale * input_scale * gain  # per input: P inputs, then Q
        # the unknowns an input enters (its bus's P or Q equation), and its column
        okp, okq = self._rp >= 0, self._rq >= 0
        self._gather = np.concatenate((self._rp[okp], self._rq[okq])).astype(np.int64)
        self._gather_cols = np.concatenate((np.flatnonzero(okp), m + np.flatnonzero(okq)))
        self._gather_scale = self._scale[self._gather_cols]
        self._i_f, self._i_t = _branch_currents(lin, v)
        specs = [lin.lines, lin.transformers]
        self.n_voltage = lin.output_bus.size
        t3 = lin.transformers3
        if t3 is not None and t3.rows.shape[0]:  # the worse winding's branch, at its bus
            q3 = np.abs(self._i_f[t3.rows])
            if t3.kind == "power":
                q3 = q3 * np.abs(v[lin.from_bus[t3.rows]])
            k3 = np.argmax(q3 / t3.rating, axis=1)
            pick = np.arange(t3.rows.shape[0])
            rows3 = t3.rows[pick, k3]
            specs.append(BranchLoading(rows3, t3.rating[pick, k3], np.full(rows3.size, np.inf),
                                       t3.kind))
        if line_ends:
            specs += end_specs(lin.lines)
        self._branch_rows = np.concatenate([s.rows for s in specs]).astype(np.int64)
        self.n_outputs = self.n_voltage + self._branch_rows.size
        # per loading row: the worse end, its current, its two-port coefficients, rating, kind
        fb, tb = lin.from_bus[self._branch_rows], lin.to_bus[self._branch_rows]
        ends: list[NDArray[np.bool_]] = []
        ya_l, yb_l, cur_l, rat_l, pow_l = [], [], [], [], []
        for s in specs:
            r = s.rows
            q_f, q_t = np.abs(self._i_f[r]), np.abs(self._i_t[r])
            if s.kind == "power":
                q_f = q_f * np.abs(v[lin.from_bus[r]])
                q_t = q_t * np.abs(v[lin.to_bus[r]])
            worse = q_f / s.rating_from >= q_t / s.rating_to
            y = lin.branch_y[r]
            ya_l.append(np.where(worse, y[:, 0], y[:, 2]))
            yb_l.append(np.where(worse, y[:, 1], y[:, 3]))
            cur_l.append(np.where(worse, self._i_f[r], self._i_t[r]))
            rat_l.append(np.where(worse, s.rating_from, s.rating_to))
            pow_l.append(np.full(r.size, s.kind == "power"))
            ends.append(worse)
        worse_all = np.concatenate(ends) if ends else np.zeros(0, bool)
        self._ya = np.concatenate(ya_l)
        self._yb = np.concatenate(yb_l)
        self._cur = np.concatenate(cur_l)
        self._rating = np.concatenate(rat_l)
        self._power = np.concatenate(pow_l)
        self._fb, self._tb = fb, tb
        self._end = np.where(worse_all, fb, tb)

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_outputs, n_inputs)``: the shape of the ``dy/du`` this stands for."""
        return (self.n_outputs, self.n_inputs)

    def _adjoint_rhs(self, index: NDArray[np.int64], weights: FloatArray | None = None,
                     perm: NDArray[np.int64] | None = None) -> FloatArray:
        """Right-hand sides ``c_i`` (one column per row; or one column ``sum w_i c_i``),
        with entry ``j`` at ``perm[j]`` if ``perm`` is given."""
        k = index.size if weights is None else 1
        c = np.zeros((self.pattern.size, k))
        volt = index < self.n_voltage
        cols = np.arange(index.size) if weights is None else np.zeros(index.size, np.int64)
        wts = np.ones(index.size) if weights is None else weights
        pos_v = self.pattern.q_pos[self.lin.output_bus[index[volt]]]
        ok = pos_v >= 0  # a fixed magnitude (slack, PV bus): the row is zero
        pos_v = pos_v[ok] if perm is None else perm[pos_v[ok]]
        np.add.at(c, (pos_v, cols[volt][ok]), wts[volt][ok])
        load = np.flatnonzero(~volt)
        if load.size:
            pos, which, val = self._loading_coefficients(index[load] - self.n_voltage)
            if perm is not None:
                pos = perm[pos]
            # a power row names its end bus twice: add, do not assign
            np.add.at(c, (pos, cols[load][which]), wts[load][which] * val)
        return c

    def _loading_coefficients(self, ks: NDArray[np.int64]
                              ) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray]:
        """Where the loading rows ``ks`` depend on the unknowns: (position, which row, value).

        Row k's derivative with respect to the angles and magnitudes at its two ends (and,
        for a power-based loading, the magnitude at its worse end), over its rating.
        """
        lin, pat = self.lin, self.pattern
        v = lin.v
        cur = self._cur[ks]
        mag = np.abs(cur)
        unit = np.divide(np.conj(cur), mag, out=np.zeros_like(cur), where=mag > 0)
        power = self._power[ks]
        end = self._end[ks]
        scale = np.where(power, np.abs(v[end]), 1.0) / self._rating[ks]
        rows = np.arange(ks.size)
        pos_l, row_l, val_l = [], [], []
        for bus, y in ((self._fb[ks], self._ya[ks]), (self._tb[ks], self._yb[ks])):
            # d|I| = Re(conj(I)/|I| dI), dI = y (j V dth + V/|V| d|V|)
            d_th = np.real(unit * y * 1j * v[bus])
            d_vm = np.real(unit * y * v[bus] / np.abs(v[bus]))
            for table, d in ((pat.p_pos, d_th), (pat.q_pos, d_vm)):
                at = table[bus]
                ok = at >= 0
                pos_l.append(at[ok])
                row_l.append(rows[ok])
                val_l.append((scale * d)[ok])
        at = pat.q_pos[end]  # |S| = |V_end| |I|: + |I| d|V_end|
        ok = power & (at >= 0)
        pos_l.append(at[ok])
        row_l.append(rows[ok])
        val_l.append(mag[ok] / self._rating[ks][ok])
        return (np.concatenate(pos_l).astype(np.int64), np.concatenate(row_l),
                np.concatenate(val_l))

    def _adjoint_rows(self, index: NDArray[np.int64], weights: FloatArray | None = None
                      ) -> FloatArray:
        """``B^T J^{-T} c`` for the right-hand sides of :meth:`_adjoint_rhs`: (k, n_inputs)."""
        solver = self._adjoint()
        k = index.size if weights is None else 1
        if solver.is_fast(k):  # the permuted right-hand sides, only the unit rows gathered
            lam_g = solver.solve_permuted(self._adjoint_rhs(index, weights, solver.perm_c),
                                          self._gather)
        else:
            lam_g = self._lu.solve(self._adjoint_rhs(index, weights), trans="T")[self._gather]
        out = np.zeros((k, self.n_inputs))
        out[:, self._gather_cols] = (lam_g * self._gather_scale[:, None]).T
        return out

    def _adjoint(self) -> Any:
        if self._adjoint_solver is None:
            from ._adjoint import AdjointSolver

            self._adjoint_solver = AdjointSolver(self._lu)
        return self._adjoint_solver

    def rows(self, index: NDArray[np.int64] | list[int]) -> FloatArray:
        """Rows ``index`` of ``dy/du`` (k, n_inputs): one adjoint solve ``J^{-T} c_i`` each."""
        index = np.asarray(index, dtype=np.int64).ravel()
        if index.size and (index.min() < 0 or index.max() >= self.n_outputs):
            raise IndexError(f"output rows must lie in 0..{self.n_outputs - 1}")
        if index.size == 0:
            return np.zeros((0, self.n_inputs))
        # rows asked for before come from the cache (a sensitivity kept for several steps,
        # update="fixed" or every N, asks for the same working set again)
        cache = self._row_cache
        missing = np.unique(np.fromiter((i for i in index.tolist() if i not in cache),
                                        np.int64))
        if missing.size:
            for i, r in zip(missing.tolist(), self._adjoint_rows(missing), strict=True):
                cache[i] = r
        return np.array([cache[i] for i in index.tolist()]).reshape(index.size, self.n_inputs)

    def rmatvec(self, v: FloatArray) -> FloatArray:
        """``(dy/du)^T v`` (n_inputs,): one adjoint solve for the weighted sum of rows."""
        v = np.asarray(v, dtype=np.float64)
        if v.shape != (self.n_outputs,):
            raise ValueError(f"v must have shape ({self.n_outputs},), got {v.shape}")
        nz = np.flatnonzero(v)
        if nz.size == 0:
            return np.zeros(self.n_inputs)
        return self._adjoint_rows(nz, v[nz])[0]

    def matvec(self, w: FloatArray) -> FloatArray:
        """``dy/du @ w`` for every output (one forward solve)."""
        m = self.n_inputs // 2
        rhs = np.zeros(self.pattern.size)
        okp, okq = self._rp >= 0, self._rq >= 0
        np.add.at(rhs, self._rp[okp], (w[:m] * self._scale[:m])[okp])
        np.add.at(rhs, self._rq[okq], (w[m:] * self._scale[m:])[okq])
        sol = self._lu.solve(rhs)
        pat, lin = self.pattern, self.lin
        n = lin.v.size
        dth = np.zeros(n)
        dvm = np.zeros(n)
        dth[pat.p_eq] = sol[:pat.p_eq.size]
        dvm[pat.q_eq] = sol[pat.p_eq.size:]
        v = lin.v
        dv = 1j * v * dth + v / np.abs(v) * dvm
        d_cur = self._ya * dv[self._fb] + self._yb * dv[self._tb]
        mag = np.abs(self._cur)
        inv = np.divide(1.0, mag, out=np.zeros_like(mag), where=mag > 0)
        d_mag = (self._cur.real * d_cur.real + self._cur.imag * d_cur.imag) * inv
        d_mag = np.where(self._power, mag * dvm[self._end] + np.abs(v[self._end]) * d_mag, d_mag)
        return np.concatenate([dvm[lin.output_bus], d_mag / self._rating])
