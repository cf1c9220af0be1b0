"""The positive-sequence admittance model of a :class:`GridNetwork`.

Per unit on ``s_base`` and each bus's ``u_rated``, built the way power-grid-model
models its components (so that its power-flow solution satisfies our equations):

* line: pi model, series ``1 / (r1 + j x1)``, shunt ``omega c1 (tan1 + j)`` split
  half and half over the two ends;
* transformer: series impedance from ``uk`` and ``pk`` and magnetizing admittance
  from ``i0`` and ``p0`` (both referred to the ``u2`` side), off-nominal ratio
  ``k = (u1 / u2) / (u_rated,from / u_rated,to)`` with the tap applied on
  ``tap_side``, and phase shift ``clock * 30`` degrees;
* source: an ideal voltage ``u_ref_pu`` behind the impedance given by ``sk`` and
  ``rx_ratio``, seen by the network as a shunt admittance plus a current injection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .network import GridNetwork

__all__ = ["AdmittanceModel", "build_admittance"]

ComplexArray = NDArray[np.complex128]


@dataclass(frozen=True)
class AdmittanceModel:
    """Bus and branch admittance matrices of a network (per unit).

    Attributes
    ----------
    ybus : scipy.sparse.csc_matrix (n, n)
        Bus admittance matrix, source admittances included on the diagonal.
    yf, yt : scipy.sparse.csr_matrix (m, n)
        Branch current at the from / to end, ``I_f = yf @ V`` (branches: lines, then
        transformers).
    branch_y : ndarray complex (m, 4)
        The same as two-port admittances ``[y_ff, y_ft, y_tf, y_tt]``.
    from_bus, to_bus : ndarray of int (m,)
        Branch ends.
    source_bus : ndarray of int
        Buses of the sources.
    source_current : ndarray complex (n,)
        Current the sources inject into a bus at zero bus voltage (``y_s u_ref``).
    source_admittance : ndarray complex
        The admittance of each source.
    s_base : float
        Base power (VA).
    i_base : ndarray (n,)
        Base current of each bus (A): ``s_base / (sqrt(3) u_rated)``.
    """

    ybus: sp.csc_matrix
    yf: sp.csr_matrix
    yt: sp.csr_matrix
    branch_y: ComplexArray
    from_bus: NDArray[np.int64]
    to_bus: NDArray[np.int64]
    source_bus: NDArray[np.int64]
    source_current: ComplexArray
    source_admittance: ComplexArray
    s_base: float
    i_base: NDArray[np.float64]

    @property
    def n_branches(self) -> int:
        """Number of branches (lines and transformers)."""
        return int(self.from_bus.size)


def _transformer_params(net: GridNetwork, s_base: float):  # noqa: ANN202
    """Series, shunt admittance (pu on the to side) and complex ratio of each transformer."""
    t = net.transformers
    u_rated = net.buses["u_rated"].to_numpy()
    fb = t["from_bus"].to_numpy()
    tb = t["to_bus"].to_numpy()
    u1 = t["u1"].to_numpy().copy()
    u2 = t["u2"].to_numpy().copy()
    dtap = (t["tap_pos"].to_numpy() - t["tap_nom"].to_numpy()) * t["tap_size"].to_numpy()
    on_from = t["tap_side"].to_numpy() == 0
    u1 = np.where(on_from, u1 + dtap, u1)
    u2 = np.where(on_from, u2, u2 + dtap)
    sn = t["sn"].to_numpy()
    ratio = (u1 / u2) / (u_rated[fb] / u_rated[tb])
    shift = t["clock"].to_numpy() * np.pi / 6.0
    tap = ratio * np.exp(1j * shift)
    z_abs = t["uk"].to_numpy() * u2**2 / sn
    r = t["pk"].to_numpy() * u2**2 / sn**2
    x = np.sqrt(np.maximum(z_abs**2 - r**2, 0.0))
    z_base_to = u_rated[tb] ** 2 / s_base
    y_series = 1.0 / ((r + 1j * x) / z_base_to)
    y_abs = t["i0"].to_numpy() * sn / u2**2
    g = t["p0"].to_numpy() / u2**2
    b = -np.sqrt(np.maximum(y_abs**2 - g**2, 0.0))
    y_shunt = (g + 1j * b) * z_base_to
    return y_series, y_shunt, tap


def build_admittance(net: GridNetwork, *, s_base: float = 1e6,
                     frequency: float = 50.0) -> AdmittanceModel:
    """Build the per-unit admittance model of ``net``.

    Parameters
    ----------
    net : GridNetwork
        The network.
    s_base : float
        Base power in VA.
    frequency : float
        System frequency in Hz (for the line capacitances).

    Returns
    -------
    AdmittanceModel
    """
    n = net.n_buses
    u_rated = net.buses["u_rated"].to_numpy()
    ln = net.lines
    lf = ln["from_bus"].to_numpy()
    lt = ln["to_bus"].to_numpy()
    z_base = u_rated[lf] ** 2 / s_base
    y_ser_l = z_base / (ln["r1"].to_numpy() + 1j * ln["x1"].to_numpy())
    b_l = 2.0 * np.pi * frequency * ln["c1"].to_numpy()
    y_sh_l = b_l * (ln["tan1"].to_numpy() + 1j) * z_base
    yff_l = y_ser_l + 0.5 * y_sh_l
    yft_l = -y_ser_l
    ytf_l = -y_ser_l
    ytt_l = yff_l
    if net.n_transformers:
        y_ser_t, y_sh_t, tap = _transformer_params(net, s_base)
        ytt_t = y_ser_t + 0.5 * y_sh_t
        yff_t = ytt_t / np.abs(tap) ** 2
        yft_t = -y_ser_t / np.conj(tap)
        ytf_t = -y_ser_t / tap
        tf = net.transformers["from_bus"].to_numpy()
        tt = net.transformers["to_bus"].to_numpy()
    else:
        yff_t = yft_t = ytf_t = ytt_t = np.zeros(0, dtype=complex)
        tf = tt = np.zeros(0, dtype=np.int64)
    fb = np.concatenate([lf, tf]).astype(np.int64)
    tb = np.concatenate([lt, tt]).astype(np.int64)
    yff = np.concatenate([yff_l, yff_t])
    yft = np.concatenate([yft_l, yft_t])
    ytf = np.concatenate([ytf_l, ytf_t])
    ytt = np.concatenate([ytt_l, ytt_t])
    m = fb.size
    rows = np.arange(m)
    yf = sp.csr_matrix((np.concatenate([yff, yft]), (np.concatenate([rows, rows]),
                                                     np.concatenate([fb, tb]))), shape=(m, n))
    yt = sp.csr_matrix((np.concatenate([ytf, ytt]), (np.concatenate([rows, rows]),
                                                     np.concatenate([fb, tb]))), shape=(m, n))
    src = net.sources
    sb = src["bus"].to_numpy().astype(np.int64)
    # source impedance: |z| = u_rated^2 / sk, i.e. s_base / sk per unit
    z_abs = s_base / src["sk"].to_numpy()
    rx = src["rx_ratio"].to_numpy()
    x = z_abs / np.sqrt(1.0 + rx**2)
    y_s = 1.0 / (rx * x + 1j * x)
    cf = sp.csr_matrix((np.ones(m), (rows, fb)), shape=(m, n))
    ct = sp.csr_matrix((np.ones(m), (rows, tb)), shape=(m, n))
    ybus = cf.T @ yf + ct.T @ yt
    ybus = ybus + sp.csr_matrix((y_s, (sb, sb)), shape=(n, n))
    i_src = np.zeros(n, dtype=complex)
    np.add.at(i_src, sb, y_s * src["u_ref_pu"].to_numpy())
    i_base = s_base / (np.sqrt(3.0) * u_rated)
    branch_y = np.column_stack([yff, yft, ytf, ytt])
    return AdmittanceModel(sp.csc_matrix(ybus), yf, yt, branch_y, fb, tb, sb, i_src, y_s, s_base,
                           i_base)
