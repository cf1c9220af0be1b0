"""Analytic sensitivities of a power-flow solution: ``dy/du`` from the power-flow Jacobian.

At a solved operating point (complex bus voltages ``V``) the power-flow equations
``S(V) = V * conj(Y V - I_src) = S_spec`` are differentiated with respect to the
set-points of the controllable units: the real Jacobian

.. math::

    J = \\begin{bmatrix} \\partial P/\\partial\\theta & \\partial P/\\partial|V| \\\\
                         \\partial Q/\\partial\\theta & \\partial Q/\\partial|V| \\end{bmatrix}

(rows: P at every non-slack bus, Q at every PQ bus; columns: the free angles and
magnitudes) is assembled in a fixed sparsity pattern, factorized by a sparse LU
once per operating point and solved for all inputs at once, which gives
``d theta/du`` and ``d|V|/du``; branch currents ``I = Y_f V`` and their magnitudes,
branch powers and losses follow by the chain rule.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from ..errors import ModelError

__all__ = ["Linearization", "BranchLoading", "Branch3Loading", "JacobianPattern",
           "FactorizedLinearization", "end_specs", "output_jacobian", "voltage_jacobian"]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


@dataclass(frozen=True)
class BranchLoading:
    """How an engine turns branch quantities into a loading (1.0 = 100 %).

    ``loading = max(q_from / rating_from, q_to / rating_to)`` with ``q`` the current
    magnitude (``kind="current"``) or the apparent power ``|V| |I|``
    (``kind="power"``), all in per unit.

    Attributes
    ----------
    rows : ndarray of int
        Rows of the branch matrices ``yf``, ``yt``.
    rating_from, rating_to : ndarray
        Ratings in per unit (of current or of power).
    kind : str
        "current" or "power".
    """

    rows: NDArray[np.int64]
    rating_from: FloatArray
    rating_to: FloatArray
    kind: str = "current"


def end_specs(spec: BranchLoading) -> tuple[BranchLoading, BranchLoading]:
    """The loading at each end of ``spec``'s branches alone.

    Parameters
    ----------
    spec : BranchLoading
        ``max(q_from / rating_from, q_to / rating_to)`` of some branches.

    Returns
    -------
    (BranchLoading, BranchLoading)
        ``q_from / rating_from`` and ``q_to / rating_to``, each smooth where their maximum
        has a kink (the other end's rating set to infinity, so that it never counts as the
        worse end).
    """
    inf = np.full(spec.rows.size, np.inf)
    return (BranchLoading(spec.rows, spec.rating_from, inf, spec.kind),
            BranchLoading(spec.rows, inf, spec.rating_to, spec.kind))


@dataclass(frozen=True)
class Branch3Loading:
    """The loading of three-winding transformers, each three branches to a star point.

    ``loading = max_k q_k / rating_k`` over the windings k, with ``q_k`` the current
    magnitude (``kind="current"``) or apparent power at the from end (the winding's
    bus) of branch ``rows[:, k]``, in per unit.

    Attributes
    ----------
    rows : ndarray of int (n, 3)
        Branch rows of the three windings.
    rating : ndarray (n, 3)
        Ratings in per unit.
    kind : str
        "current" or "power".
    """

    rows: NDArray[np.int64]
    rating: FloatArray
    kind: str = "power"


@dataclass(frozen=True)
class Linearization:
    """What the sensitivity computation needs from a solved power flow.

    Attributes
    ----------
    ybus : sparse (N, N)
        Bus admittance matrix used by the power-flow equations (per unit).
    branch_y : ndarray complex (M, 4)
        Two-port admittances ``[y_ff, y_ft, y_tf, y_tt]`` of each branch:
        ``I_f = y_ff V_f + y_ft V_t``, ``I_t = y_tf V_f + y_tt V_t``.
    from_bus, to_bus : ndarray of int (M,)
        Branch ends (engine bus indices).
    v : ndarray complex (N,)
        Solved bus voltages (per unit).
    i_const : ndarray complex (N,)
        Constant current injections (sources behind an impedance), so that the net
        injected current is ``ybus V - i_const``.
    slack : ndarray of bool (N,)
        Buses whose angle and magnitude are fixed (ideal slack).
    pv : ndarray of bool (N,)
        Buses whose magnitude is fixed (voltage-controlled generators).
    unit_bus : ndarray of int (m,)
        Engine bus of each controllable unit.
    power_scale : float
        Per-unit injection per input unit (e.g. ``1 / s_base`` for inputs in W).
    output_bus : ndarray of int
        Engine bus of each voltage output.
    lines, transformers : BranchLoading
        Loading definitions.
    pattern : JacobianPattern, optional
        The Jacobian's sparsity pattern, if the engine keeps one (built when None).
    source_bus, source_admittance : ndarray, optional
        Buses and admittances of sources behind an impedance (power-grid-model); when
        None, the sources are the ideal ``slack`` buses (pandapower).
    inactive : ndarray of bool (N,), optional
        Buses outside the power flow (isolated, or fused into another bus by a closed
        bus-bus switch): neither an equation nor an unknown; their voltage does not move.
    load_dvm : ndarray complex (N,), optional
        ``d S_load / d|V|`` of voltage-dependent (constant-current / -impedance) loads,
        per unit, added to the Jacobian's ``|V|`` columns.
    unit_gain : ndarray (2m,), optional
        Injection per unit of each input (P inputs, then Q), 1 when None: a voltage
        dependence the engine applies to a unit's bus (pandapower scales every power
        at a bus with a voltage-dependent load).
    transformers3 : Branch3Loading, optional
        Three-winding transformer loadings, appended after the transformers.
    """

    ybus: sp.spmatrix
    branch_y: ComplexArray
    from_bus: NDArray[np.int64]
    to_bus: NDArray[np.int64]
    v: ComplexArray
    i_const: ComplexArray
    slack: NDArray[np.bool_]
    pv: NDArray[np.bool_]
    unit_bus: NDArray[np.int64]
    power_scale: float
    output_bus: NDArray[np.int64]
    lines: BranchLoading
    transformers: BranchLoading
    pattern: JacobianPattern | None = None
    source_bus: NDArray[np.int64] | None = None
    source_admittance: ComplexArray | None = None
    inactive: NDArray[np.bool_] | None = None
    load_dvm: ComplexArray | None = None
    unit_gain: FloatArray | None = None
    transformers3: Branch3Loading | None = None


class JacobianPattern:
    """The sparsity pattern of the power-flow Jacobian of one network, built once.

    Rows are P at the non-slack buses, then Q at the PQ buses; columns the angles of
    the non-slack buses, then the magnitudes of the PQ buses. Each step only the
    values change, and they are written straight into the CSC arrays.

    Parameters
    ----------
    ybus : sparse (N, N)
        The bus admittance matrix (its pattern; the diagonal is always included).
    slack, pv : ndarray of bool (N,)
        Buses with fixed angle and magnitude / fixed magnitude.
    inactive : ndarray of bool (N,), optional
        Buses with no equation and no unknown (outside the power flow).
    """

    def __init__(self, ybus: sp.spmatrix, slack: NDArray[np.bool_], pv: NDArray[np.bool_],
                 inactive: NDArray[np.bool_] | None = None) -> None:
        n = ybus.shape[0]
        fixed = slack if inactive is None else (slack | inactive)
        pattern = sp.coo_matrix(sp.csr_matrix(abs(sp.csr_matrix(ybus))) + sp.eye(n, format="csr"))
        bi, bj = pattern.row.astype(np.int64), pattern.col.astype(np.int64)
        self.n = n
        self.bus_i, self.bus_j = bi, bj
        self.is_diag = bi == bj
        self.p_eq = np.flatnonzero(~fixed)
        self.q_eq = np.flatnonzero(~fixed & ~pv)
        npq = self.p_eq.size
        self.size = npq + self.q_eq.size
        p_pos = np.full(n, -1)
        p_pos[self.p_eq] = np.arange(npq)
        q_pos = np.full(n, -1)
        q_pos[self.q_eq] = npq + np.arange(self.q_eq.size)
        self.p_pos, self.q_pos = p_pos, q_pos
        # four blocks: (P, theta) re dS/dth, (P, |V|) re dS/dvm, (Q, theta) im, (Q, |V|) im
        rows, cols, take = [], [], []
        for rpos, cpos, code in ((p_pos, p_pos, 0), (p_pos, q_pos, 1), (q_pos, p_pos, 2),
                                 (q_pos, q_pos, 3)):
            ok = (rpos[bi] >= 0) & (cpos[bj] >= 0)
            rows.append(rpos[bi[ok]])
            cols.append(cpos[bj[ok]])
            take.append(code * bi.size + np.flatnonzero(ok))
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        self._take = np.concatenate(take)
        order = sp.csc_matrix((np.arange(1, r.size + 1, dtype=float), (r, c)),
                              shape=(self.size, self.size))
        self.indices, self.indptr = order.indices, order.indptr
        self._perm = order.data.astype(np.int64) - 1  # csc position -> entry
        self.y_values = np.asarray(sp.csr_matrix(ybus)[bi, bj]).ravel()

    def matrix(self, v: ComplexArray, i_net: ComplexArray,
               load_dvm: ComplexArray | None = None) -> sp.csc_matrix:
        """The real Jacobian at bus voltages ``v`` with net injected currents ``i_net``
        (plus ``d S_load / d|V|`` of voltage-dependent loads on the diagonal)."""
        bi, bj = self.bus_i, self.bus_j
        w = v[bi] * np.conj(self.y_values * v[bj])  # V_i conj(Y_ij V_j)
        unit_j = 1.0 / np.abs(v[bj])
        ds_dth = -1j * w
        ds_dvm = w * unit_j
        d = self.is_diag
        ds_dth[d] += 1j * v[bi[d]] * np.conj(i_net[bi[d]])
        ds_dvm[d] += np.conj(i_net[bi[d]]) * v[bi[d]] * unit_j[d]
        if load_dvm is not None:
            ds_dvm[d] += load_dvm[bi[d]]
        values = np.concatenate([ds_dth.real, ds_dvm.real, ds_dth.imag, ds_dvm.imag])
        data = values[self._take][self._perm]
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.size, self.size))


def _factorize(lin: Linearization, permc_spec: str) -> tuple[JacobianPattern, Any]:
    """The Jacobian's pattern and the sparse LU of its values at ``lin.v``.

    Raises
    ------
    ModelError
        If the Jacobian is singular at this operating point.
    """
    pat = lin.pattern if lin.pattern is not None else JacobianPattern(
        lin.ybus, lin.slack, lin.pv, lin.inactive)
    i_net = lin.ybus @ lin.v - lin.i_const
    try:
        return pat, spla.splu(pat.matrix(lin.v, i_net, lin.load_dvm), permc_spec=permc_spec)
    except RuntimeError as exc:  # scipy: "Factor is exactly singular"
        raise ModelError(
            f"the power-flow Jacobian ({pat.size} x {pat.size}) is singular at this operating "
            f"point ({exc}): a bus without a path to a slack that the engine kept in the power "
            "flow, or a voltage collapse", culprit="sensitivity") from exc


def _solve(lin: Linearization, input_scale: float = 1.0) -> tuple[ComplexArray, FloatArray]:
    """``dV/du`` (complex) and ``d|V|/du`` (real), both (N, 2m), per ``input_scale`` W."""
    pat, lu = _factorize(lin, "MMD_AT_PLUS_A")
    v = lin.v
    n = v.size
    m = lin.unit_bus.size
    # right-hand side: input j changes the P (or Q) injection at its bus
    rhs = np.zeros((pat.size, 2 * m))
    cols = np.arange(m)
    rp = pat.p_pos[lin.unit_bus]
    rq = pat.q_pos[lin.unit_bus]
    scale = lin.power_scale * input_scale
    gain = np.ones(2 * m) if lin.unit_gain is None else np.asarray(lin.unit_gain, dtype=float)
    rhs[rp[rp >= 0], cols[rp >= 0]] = scale * gain[:m][rp >= 0]
    rhs[rq[rq >= 0], m + cols[rq >= 0]] = scale * gain[m:][rq >= 0]
    sol = lu.solve(rhs)
    npq = pat.p_eq.size
    if npq == n and pat.q_eq.size == n:  # every bus free (power-grid-model)
        dth, dvm = sol[:n], sol[n:]
    else:
        dth = np.zeros((n, 2 * m))
        dvm = np.zeros((n, 2 * m))
        dth[pat.p_eq] = sol[:npq]
        dvm[pat.q_eq] = sol[npq:]
    dv = (1j * v)[:, None] * dth + (v / np.abs(v))[:, None] * dvm
    return dv, dvm


def voltage_jacobian(lin: Linearization) -> ComplexArray:
    """Complex ``dV/du`` (N, 2m) for the inputs ``u = [p_1..p_m, q_1..q_m]``.

    Parameters
    ----------
    lin : Linearization
        The solved operating point.

    Returns
    -------
    ndarray complex (N, 2 m)
        Derivative of every bus voltage (per unit) with respect to each input.
    """
    return _solve(lin)[0]


def _magnitude_derivative(z: ComplexArray, dz: ComplexArray) -> FloatArray:
    """``d|z| = Re(conj(z) dz) / |z|`` (0 where ``z = 0``)."""
    mag = np.abs(z)
    inv = np.divide(1.0, mag, out=np.zeros_like(mag), where=mag > 0)
    return (z.real * inv)[:, None] * dz.real + (z.imag * inv)[:, None] * dz.imag


def _branch_currents(lin: Linearization, x: ComplexArray) -> tuple[ComplexArray, ComplexArray]:
    """Branch-end currents for bus voltages ``x`` (N,) or voltage changes ``x`` (N, k)."""
    y = lin.branch_y
    xf, xt = x[lin.from_bus], x[lin.to_bus]
    if x.ndim == 2:
        return (y[:, 0, None] * xf + y[:, 1, None] * xt, y[:, 2, None] * xf + y[:, 3, None] * xt)
    return y[:, 0] * xf + y[:, 1] * xt, y[:, 2] * xf + y[:, 3] * xt


def _loading_jacobian(lin: Linearization, spec: BranchLoading, dv: ComplexArray,
                      dvm: FloatArray, i_f: ComplexArray, i_t: ComplexArray) -> FloatArray:
    """Rows of ``d loading / du``, each differentiated at the branch's worse end."""
    rows = spec.rows
    if rows.size == 0:
        return np.zeros((0, dv.shape[1]))
    fb, tb = lin.from_bus[rows], lin.to_bus[rows]
    q_f = np.abs(i_f[rows])
    q_t = np.abs(i_t[rows])
    if spec.kind == "power":
        q_f = q_f * np.abs(lin.v[fb])
        q_t = q_t * np.abs(lin.v[tb])
    worse_from = q_f / spec.rating_from >= q_t / spec.rating_to
    # the current at the worse end: I = y_a V_from + y_b V_to
    y = lin.branch_y[rows]
    ya = np.where(worse_from, y[:, 0], y[:, 2])
    yb = np.where(worse_from, y[:, 1], y[:, 3])
    current = np.where(worse_from, i_f[rows], i_t[rows])
    d_current = ya[:, None] * dv[fb] + yb[:, None] * dv[tb]
    d_mag = _magnitude_derivative(current, d_current)
    rating = np.where(worse_from, spec.rating_from, spec.rating_to)
    if spec.kind == "power":  # |S| = |V| |I| at that end
        end = np.where(worse_from, fb, tb)
        d_mag = np.abs(current)[:, None] * dvm[end] + np.abs(lin.v[end])[:, None] * d_mag
    return d_mag / rating[:, None]


def _loading3_jacobian(lin: Linearization, spec: Branch3Loading, dv: ComplexArray,
                       dvm: FloatArray, i_f: ComplexArray) -> FloatArray:
    """Rows of ``d loading / du`` of three-winding transformers, at the worse winding."""
    if spec.rows.shape[0] == 0:
        return np.zeros((0, dv.shape[1]))
    rows = spec.rows
    q = np.abs(i_f[rows])
    bus = lin.from_bus[rows]
    if spec.kind == "power":
        q = q * np.abs(lin.v[bus])
    k = np.argmax(q / spec.rating, axis=1)
    pick = np.arange(rows.shape[0])
    r = rows[pick, k]
    fb, tb = lin.from_bus[r], lin.to_bus[r]
    y = lin.branch_y[r]
    current = i_f[r]
    d_mag = _magnitude_derivative(current, y[:, 0, None] * dv[fb] + y[:, 1, None] * dv[tb])
    if spec.kind == "power":
        d_mag = np.abs(current)[:, None] * dvm[fb] + np.abs(lin.v[fb])[:, None] * d_mag
    return d_mag / spec.rating[pick, k][:, None]


def _source_power_jacobian(lin: Linearization, dv: ComplexArray) -> ComplexArray:
    """``d S_source / du`` (2m,): the power drawn from the upstream grid, summed over sources."""
    if lin.source_bus is not None and lin.source_admittance is not None:
        # S = V conj(y_s (u_ref - V)) = V conj(i_const) - |V|^2 conj(y_s)
        b, ys = lin.source_bus, lin.source_admittance
        vb = lin.v[b]
        d_abs2 = 2.0 * (np.conj(vb)[:, None] * dv[b]).real
        ds = dv[b] * np.conj(lin.i_const[b])[:, None] - np.conj(ys)[:, None] * d_abs2
        return ds.sum(axis=0)
    # ideal slack: S = V conj(Y V) at the slack buses, where dV = 0
    ref = np.flatnonzero(lin.slack)
    y_ref = sp.csr_matrix(lin.ybus)[ref]
    return (lin.v[ref][:, None] * np.conj(y_ref @ dv)).sum(axis=0)


def output_jacobian(lin: Linearization, *, losses: bool = False, loss_scale: float = 1.0,
                    input_scale: float = 1.0, source_power: bool = False,
                    line_ends: bool = False) -> FloatArray:
    """``dy/du`` for ``y = [|V| (pu), line loading, transformer loading (two-, then
    three-winding), (losses), (P, Q from the upstream grid), (line loading at the from
    ends, at the to ends)]``.

    Parameters
    ----------
    lin : Linearization
        The solved operating point.
    losses : bool
        Append the row of the total branch losses.
    loss_scale : float
        Output units of the losses per unit power (e.g. ``s_base`` for W).
    input_scale : float
        Size of one input unit in the units of ``lin.power_scale`` (1e3: inputs in kW
        when ``power_scale`` is per W).
    source_power : bool
        Append the rows of the active and reactive power drawn from the upstream grid
        (scaled like the losses).
    line_ends : bool
        Append each line's loading at its from end, then at its to end: smooth rows where
        the line loading ``max(from, to)`` has a kink.

    Returns
    -------
    ndarray (n_outputs, 2 m)
    """
    dv, dvm = _solve(lin, input_scale)
    i_f, i_t = _branch_currents(lin, lin.v)
    blocks = [dvm[lin.output_bus],
              _loading_jacobian(lin, lin.lines, dv, dvm, i_f, i_t),
              _loading_jacobian(lin, lin.transformers, dv, dvm, i_f, i_t)]
    if lin.transformers3 is not None:
        blocks.append(_loading3_jacobian(lin, lin.transformers3, dv, dvm, i_f))
    if losses:
        di_f, di_t = _branch_currents(lin, dv)
        fb, tb = lin.from_bus, lin.to_bus
        # losses = Re sum_b (V_f conj(I_f) + V_t conj(I_t))
        dl = (dv[fb] * np.conj(i_f)[:, None] + lin.v[fb][:, None] * np.conj(di_f)
              + dv[tb] * np.conj(i_t)[:, None] + lin.v[tb][:, None] * np.conj(di_t)).real
        blocks.append(loss_scale * dl.sum(axis=0, keepdims=True))
    if source_power:
        ds = loss_scale * _source_power_jacobian(lin, dv)
        blocks.append(np.vstack([ds.real, ds.imag]))
    if line_ends:
        blocks += [_loading_jacobian(lin, end, dv, dvm, i_f, i_t) for end in end_specs(lin.lines)]
    return np.vstack(blocks)


# at the end: factorized.py builds on this module's functions (and re-exports nothing back)
from .factorized import FactorizedLinearization  # noqa: E402
