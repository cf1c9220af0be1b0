"""Analytic sensitivities of a power-flow solution: ``dy/du`` from the power-flow Jacobian.

At a solved operating point (complex bus voltages ``V``) the power-flow equations
``S(V) = V * conj(Y V - I_src) = S_spec`` are differentiated with respect to the
set-points of the controllable units: the real Jacobian

.. math::

    J = \\begin{bmatrix} \\partial P/\\partial\\theta & \\partial P/\\partial|V| \\\\
                         \\partial Q/\\partial\\theta & \\partial Q/\\partial|V| \\end{bmatrix}

(rows: P at every non-slack bus, Q at every PQ bus; columns: the free angles and
magnitudes) is factorized once per operating point and solved for all inputs at
once, which gives ``d theta/du`` and ``d|V|/du``; branch currents ``I = Y_f V`` and
their magnitudes, branch powers and losses follow by the chain rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

__all__ = ["Linearization", "BranchLoading", "output_jacobian", "voltage_jacobian",
           "branch_losses", "prefer_dense"]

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


@dataclass(frozen=True)
class Linearization:
    """What the sensitivity computation needs from a solved power flow.

    Attributes
    ----------
    ybus : ndarray or sparse (N, N)
        Bus admittance matrix used by the power-flow equations (per unit); a dense
        array selects dense linear algebra (faster for small networks, see
        :func:`prefer_dense`).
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
    """

    ybus: sp.spmatrix | np.ndarray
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


#: networks with at most this many buses use dense linear algebra (faster when small)
DENSE_LIMIT = 600


def prefer_dense(a: sp.spmatrix | np.ndarray, n_buses: int) -> sp.spmatrix | np.ndarray:
    """``a`` as a dense array for networks of at most :data:`DENSE_LIMIT` buses, else CSR."""
    if n_buses <= DENSE_LIMIT:
        return a.toarray() if sp.issparse(a) else np.asarray(a)
    return sp.csr_matrix(a)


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
    v = lin.v
    n = v.size
    vm = np.abs(v)
    dv_dvm = v / vm
    dense = not sp.issparse(lin.ybus)
    if dense:
        y = np.asarray(lin.ybus)
        i_net = y @ v - lin.i_const
        # dS/dtheta = j diag(V) conj(diag(I) - Y diag(V))
        ds_dth = -1j * v[:, None] * np.conj(y) * np.conj(v)[None, :]
        ds_dth[np.diag_indices(n)] += 1j * v * np.conj(i_net)
        # dS/d|V| = diag(V) conj(Y) diag(conj(V/|V|)) + diag(conj(I) V/|V|)
        ds_dvm = v[:, None] * np.conj(y) * np.conj(dv_dvm)[None, :]
        ds_dvm[np.diag_indices(n)] += np.conj(i_net) * dv_dvm
    else:
        y = sp.csr_matrix(lin.ybus)
        i_net = y @ v - lin.i_const
        diag = sp.diags
        ds_dth = sp.csr_matrix(1j * diag(v) @ (diag(np.conj(i_net)) - np.conj(y)
                                                @ diag(np.conj(v))))
        ds_dvm = sp.csr_matrix(diag(v) @ np.conj(y) @ diag(np.conj(dv_dvm))
                               + diag(np.conj(i_net) * dv_dvm))
    p_eq = np.flatnonzero(~lin.slack)
    q_eq = np.flatnonzero(~lin.slack & ~lin.pv)
    m = lin.unit_bus.size
    # right-hand side: input j changes the P (or Q) injection at its bus
    pos_p = np.full(n, -1)
    pos_p[p_eq] = np.arange(p_eq.size)
    pos_q = np.full(n, -1)
    pos_q[q_eq] = p_eq.size + np.arange(q_eq.size)
    rhs = np.zeros((p_eq.size + q_eq.size, 2 * m))
    cols = np.arange(m)
    ok_p = pos_p[lin.unit_bus] >= 0
    ok_q = pos_q[lin.unit_bus] >= 0
    rhs[pos_p[lin.unit_bus[ok_p]], cols[ok_p]] = lin.power_scale
    rhs[pos_q[lin.unit_bus[ok_q]], m + cols[ok_q]] = lin.power_scale
    if dense:
        if p_eq.size == n and q_eq.size == n:  # no fixed buses: no sub-matrices to cut
            jac = np.empty((2 * n, 2 * n))
            jac[:n, :n] = ds_dth.real
            jac[:n, n:] = ds_dvm.real
            jac[n:, :n] = ds_dth.imag
            jac[n:, n:] = ds_dvm.imag
        else:
            jac = np.block([
                [ds_dth[np.ix_(p_eq, p_eq)].real, ds_dvm[np.ix_(p_eq, q_eq)].real],
                [ds_dth[np.ix_(q_eq, p_eq)].imag, ds_dvm[np.ix_(q_eq, q_eq)].imag],
            ])
        sol = sla.lu_solve(sla.lu_factor(jac, overwrite_a=True, check_finite=False), rhs,
                           overwrite_b=True, check_finite=False)
    else:
        jac = sp.bmat([
            [ds_dth[p_eq][:, p_eq].real, ds_dvm[p_eq][:, q_eq].real],
            [ds_dth[q_eq][:, p_eq].imag, ds_dvm[q_eq][:, q_eq].imag],
        ], format="csc")
        sol = spla.splu(jac).solve(rhs)
    dth = np.zeros((n, 2 * m))
    dvm = np.zeros((n, 2 * m))
    dth[p_eq] = sol[: p_eq.size]
    dvm[q_eq] = sol[p_eq.size:]
    return (1j * v)[:, None] * dth + dv_dvm[:, None] * dvm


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
                      i_f: ComplexArray, i_t: ComplexArray, di_f: ComplexArray,
                      di_t: ComplexArray) -> FloatArray:
    rows = spec.rows
    if rows.size == 0:
        return np.zeros((0, dv.shape[1]))
    d_if = _magnitude_derivative(i_f[rows], di_f[rows])
    d_it = _magnitude_derivative(i_t[rows], di_t[rows])
    q_f = np.abs(i_f[rows])
    q_t = np.abs(i_t[rows])
    if spec.kind == "power":
        fb, tb = lin.from_bus[rows], lin.to_bus[rows]
        vf, vt = np.abs(lin.v[fb]), np.abs(lin.v[tb])
        d_vf = _magnitude_derivative(lin.v[fb], dv[fb])
        d_vt = _magnitude_derivative(lin.v[tb], dv[tb])
        d_if = q_f[:, None] * d_vf + vf[:, None] * d_if
        d_it = q_t[:, None] * d_vt + vt[:, None] * d_it
        q_f = q_f * vf
        q_t = q_t * vt
    from_worse = q_f / spec.rating_from >= q_t / spec.rating_to
    return np.where(from_worse[:, None], d_if / spec.rating_from[:, None],
                    d_it / spec.rating_to[:, None])


def output_jacobian(lin: Linearization, *, losses: bool = False,
                    loss_scale: float = 1.0) -> FloatArray:
    """``dy/du`` for ``y = [|V| (pu), line loading, transformer loading, (losses)]``.

    Parameters
    ----------
    lin : Linearization
        The solved operating point.
    losses : bool
        Append the row of the total branch losses.
    loss_scale : float
        Output units of the losses per unit power (e.g. ``s_base`` for W).

    Returns
    -------
    ndarray (n_outputs, 2 m)
    """
    dv = voltage_jacobian(lin)
    i_f, i_t = _branch_currents(lin, lin.v)
    di_f, di_t = _branch_currents(lin, dv)
    ob = lin.output_bus
    blocks = [_magnitude_derivative(lin.v[ob], dv[ob]),
              _loading_jacobian(lin, lin.lines, dv, i_f, i_t, di_f, di_t),
              _loading_jacobian(lin, lin.transformers, dv, i_f, i_t, di_f, di_t)]
    if losses:
        fb, tb = lin.from_bus, lin.to_bus
        # losses = Re sum_b (V_f conj(I_f) + V_t conj(I_t))
        dl = (dv[fb] * np.conj(i_f)[:, None] + lin.v[fb][:, None] * np.conj(di_f)
              + dv[tb] * np.conj(i_t)[:, None] + lin.v[tb][:, None] * np.conj(di_t)).real
        blocks.append(loss_scale * dl.sum(axis=0, keepdims=True))
    return np.vstack(blocks)


def branch_losses(lin: Linearization) -> float:
    """Total branch losses ``Re sum (V_f conj(I_f) + V_t conj(I_t))`` in per unit."""
    i_f, i_t = _branch_currents(lin, lin.v)
    return float((lin.v[lin.from_bus] * np.conj(i_f) + lin.v[lin.to_bus] * np.conj(i_t))
                 .real.sum())
