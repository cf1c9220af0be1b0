"""The three-phase (phase-domain) admittance model of a power-grid-model input dataset.

Built the way power-grid-model's asymmetric calculation models each component, so
that its solution of ``calculate_power_flow(symmetric=False)`` satisfies these
equations to its tolerance (tests check the mismatch at its solution):

* every branch is a two-port in each sequence, ``[y_ff, y_ft, y_tf, y_tt]`` (the
  balanced path's pi model, with the end statuses), turned into 3 x 3 phase blocks
  ``Y_abc = A diag(y_0, y_1, y_2) A^-1`` with ``A = [[1, 1, 1], [1, a^2, a],
  [1, a, a^2]]``, ``a = exp(j 2 pi / 3)``;
* line: positive and negative sequence from ``r1, x1, c1, tan1``, zero sequence
  from ``r0, x0, c0, tan0``;
* transformer: positive sequence with phase shift ``clock * 30`` degrees, negative
  with ``-clock * 30``; the zero sequence by winding type (YNyn through the series
  impedance and grounding; YN or yn opposite a delta: the series impedance plus the
  zero-sequence magnetizing branch to ground; otherwise only a tiny susceptance,
  power-grid-model's ``transformer_low_susceptance_ratio``);
* link: :data:`~feedbackopt.grid.admittance.Y_LINK` in every sequence;
* source: ``u_ref`` (positive sequence) behind ``y_1`` from ``sk`` and ``rx_ratio``
  and ``y_0 = y_1 / z01_ratio``;
* shunt: ``g1 + j b1`` and ``g0 + j b0``.

Per unit: voltages on ``u_rated / sqrt(3)`` per phase, powers on ``1e6 / 3`` VA per
phase (power-grid-model's ``base_power_3p = 1e6``). The phase node of bus ``b`` and
phase ``p`` (0, 1, 2 for a, b, c) is ``3 b + p``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ...errors import InvalidArgumentError
from ..admittance import (
    Y_LINK,
    _arr,
    _live_buses,
    _nan0,
    _node_pos,
    _pgm_transformer,
    _tap_args,
    _tapped,
    _two_port,
)

__all__ = ["BASE_POWER_3P", "ThreePhaseAdmittance", "pgm_three_phase_admittance",
           "sequence_matrix"]

ComplexArray = NDArray[np.complex128]

#: power-grid-model's base power of all three phases (VA)
BASE_POWER_3P = 1e6
#: power-grid-model's transformer_low_susceptance_ratio
_LOW_SUSCEPTANCE_RATIO = 1e-8
_A = np.exp(2j * np.pi / 3)
# winding types of power-grid-model
_WYE, _WYE_N, _DELTA, _ZIGZAG, _ZIGZAG_N = 0, 1, 2, 3, 4


def sequence_matrix() -> tuple[ComplexArray, ComplexArray]:
    """``A`` and ``A^-1`` with ``V_abc = A V_012``.

    Returns
    -------
    tuple of ndarray (3, 3)
    """
    a = np.array([[1, 1, 1], [1, _A**2, _A], [1, _A, _A**2]], dtype=complex)
    return a, np.linalg.inv(a)


@dataclass(frozen=True)
class ThreePhaseAdmittance:
    """Phase-domain admittance matrices of the energized part of a dataset (per unit).

    Attributes
    ----------
    ybus : scipy.sparse.csc_matrix (3 n, 3 n)
        Bus admittance matrix of the phase nodes, source admittances included.
    yf, yt : scipy.sparse.csr_matrix (3 m, 3 n)
        Phase currents at the from / to end of each branch, ``I_f = yf @ V``.
    from_bus, to_bus : ndarray of int (m,)
        Branch ends (bus positions).
    source_current : ndarray complex (3 n,)
        Current the sources inject at zero voltage, ``Y_ref u_ref``.
    source_bus : ndarray of int
        Buses of the in-service sources.
    bus : ndarray of int (n,)
        Input node position of each bus.
    energized : ndarray of bool (n_nodes,)
        Input nodes connected to an in-service source.
    line_rows, link_rows, transformer_rows : ndarray of int
        Branch row of each input line / link / transformer (-1: de-energized).
    i_base : ndarray (n,)
        Base current of each bus (A).
    """

    ybus: sp.csc_matrix
    yf: sp.csr_matrix
    yt: sp.csr_matrix
    from_bus: NDArray[np.int64]
    to_bus: NDArray[np.int64]
    source_current: ComplexArray
    source_bus: NDArray[np.int64]
    bus: NDArray[np.int64]
    energized: NDArray[np.bool_]
    line_rows: NDArray[np.int64]
    link_rows: NDArray[np.int64]
    transformer_rows: NDArray[np.int64]
    i_base: NDArray[np.float64]

    @property
    def n_buses(self) -> int:
        """Number of energized buses."""
        return int(self.bus.size)


def _to_abc(y012: ComplexArray) -> ComplexArray:
    """``(k, 3)`` sequence admittances (0, 1, 2) -> ``(k, 3, 3)`` phase blocks."""
    a, ainv = sequence_matrix()
    return np.einsum("ps,ks,sq->kpq", a, y012, ainv)


def _line_params(line: np.ndarray, u_rated: np.ndarray, pos: Any,
                 frequency: float) -> tuple[ComplexArray, np.ndarray, np.ndarray]:
    """Sequence two-ports ``(k, 4, 3)`` of lines, and their ends."""
    f, t = pos(line["from_node"]), pos(line["to_node"])
    z_base = u_rated[f] ** 2 / BASE_POWER_3P
    on_f, on_t = line["from_status"] == 1, line["to_status"] == 1
    one = np.ones(len(line), dtype=complex)
    seq = []
    for r, x, c, tan in (("r0", "x0", "c0", "tan0"), ("r1", "x1", "c1", "tan1")):
        ys = z_base / (line[r] + 1j * line[x])
        ysh = 2 * np.pi * frequency * _nan0(line[c]) * (_nan0(line[tan]) + 1j) * z_base
        seq.append(_two_port(ys, ysh, one, on_f, on_t))
    return np.stack([seq[0], seq[1], seq[1]], axis=2), f, t


def _link_params(link: np.ndarray, pos: Any) -> tuple[ComplexArray, np.ndarray, np.ndarray]:
    """Sequence two-ports of links (:data:`Y_LINK` in every sequence)."""
    k = len(link)
    y = _two_port(np.full(k, Y_LINK), np.zeros(k, complex), np.ones(k, complex),
                  link["from_status"] == 1, link["to_status"] == 1)
    return np.stack([y, y, y], axis=2), pos(link["from_node"]), pos(link["to_node"])


def _zero_sequence(tr: np.ndarray, ys: ComplexArray, y0_shunt: ComplexArray, k: np.ndarray,
                   zg_from: ComplexArray, zg_to: ComplexArray) -> ComplexArray:
    """The zero-sequence two-port ``(k, 4)`` of transformers, by winding type."""
    n = len(tr)
    wf, wt = tr["winding_from"].astype(int), tr["winding_to"].astype(int)
    on_f, on_t = tr["from_status"] == 1, tr["to_status"] == 1
    clock = tr["clock"].astype(int)
    out = np.zeros((n, 4), dtype=complex)
    for i in range(n):
        if wf[i] == _WYE_N and wt[i] == _WYE_N:
            shift = np.pi if clock[i] in (2, 6, 10) else 0.0
            z0 = 1.0 / ys[i] + 3.0 * (zg_to[i] + zg_from[i] / k[i] ** 2)
            out[i] = _two_port(np.array([1.0 / z0]), np.array([y0_shunt[i]]),
                               np.array([k[i] * np.exp(1j * shift)]), on_f[i:i + 1],
                               on_t[i:i + 1])[0]
        elif wf[i] == _WYE_N and on_f[i]:
            y0 = y0_shunt[i] + (ys[i] if wt[i] == _DELTA else 0.0)
            if y0 != 0:
                out[i, 0] = 1.0 / (1.0 / y0 + 3.0 * zg_from[i] / k[i] ** 2) / k[i] ** 2
        elif wt[i] == _WYE_N and on_t[i]:
            y0 = y0_shunt[i] + (ys[i] if wf[i] == _DELTA else 0.0)
            if y0 != 0:
                out[i, 3] = 1.0 / (1.0 / y0 + 3.0 * zg_to[i])
        if wf[i] == _ZIGZAG_N and on_f[i]:
            out[i, 0] = 1.0 / ((1.0 / ys[i]) * 0.1 + 3.0 * zg_from[i] / k[i] ** 2) / k[i] ** 2
        if wt[i] == _ZIGZAG_N and on_t[i]:
            out[i, 3] = 1.0 / ((1.0 / ys[i]) * 0.1 + 3.0 * zg_to[i])
        low = -_LOW_SUSCEPTANCE_RATIO * tr["sn"][i] / BASE_POWER_3P / tr["uk"][i]

        def available(this: int, other: int) -> bool:
            return (this == _WYE_N and other in (_WYE_N, _DELTA)) or this == _ZIGZAG_N

        if not available(wf[i], wt[i]) and on_f[i]:
            out[i, 0] += 1j * low
        if not available(wt[i], wf[i]) and on_t[i]:
            out[i, 3] += 1j * low
    return out


def _transformer_params(tr: np.ndarray, u_rated: np.ndarray, pos: Any
                        ) -> tuple[ComplexArray, np.ndarray, np.ndarray]:
    """Sequence two-ports of two-winding transformers, and their ends."""
    f, t = pos(tr["from_node"]), pos(tr["to_node"])
    tap_args = _tap_args(tr)
    on_from = tr["tap_side"] == 0
    u1 = _tapped(tr["u1"].astype(float), on_from, *tap_args)
    u2 = _tapped(tr["u2"].astype(float), ~on_from, *tap_args)
    clock = tr["clock"].astype(float)
    ys, ysh, tap = _pgm_transformer(u1, u2, tr["sn"], tr["uk"], tr["pk"], _nan0(tr["i0"]),
                                    _nan0(tr["p0"]), clock, u_rated[f], u_rated[t],
                                    BASE_POWER_3P)
    k = np.abs(tap)
    on_f, on_t = tr["from_status"] == 1, tr["to_status"] == 1
    p1 = _two_port(ys, ysh, tap, on_f, on_t)
    p2 = _two_port(ys, ysh, k * np.exp(-1j * clock * np.pi / 6.0), on_f, on_t)
    i0 = _nan0(tr["i0"])
    p0 = _nan0(tr["p0"])
    i0z = np.where(np.isnan(tr["i0_zero_sequence"]), i0, tr["i0_zero_sequence"])
    p0z = np.where(np.isnan(tr["p0_zero_sequence"]), p0 + tr["pk"] * (i0z**2 - i0**2),
                   tr["p0_zero_sequence"])
    y_abs = i0z * tr["sn"] / u2**2
    g = p0z / u2**2
    b = -np.sqrt(np.maximum(y_abs**2 - g**2, 0.0))
    y0_shunt = (g + 1j * b) * u_rated[t] ** 2 / BASE_POWER_3P
    zg_from = (_nan0(tr["r_grounding_from"]) + 1j * _nan0(tr["x_grounding_from"])) \
        / (u_rated[f] ** 2 / BASE_POWER_3P)
    zg_to = (_nan0(tr["r_grounding_to"]) + 1j * _nan0(tr["x_grounding_to"])) \
        / (u_rated[t] ** 2 / BASE_POWER_3P)
    p0_seq = _zero_sequence(tr, ys, y0_shunt, k, zg_from, zg_to)
    return np.stack([p0_seq, p1, p2], axis=2), f, t


def _refuse(data: Mapping[Any, np.ndarray]) -> np.ndarray:
    for name in ("asym_line", "generic_branch", "three_winding_transformer"):
        arr = _arr(data, name)
        if arr is not None and len(arr):
            raise InvalidArgumentError(
                f"the three-phase model does not cover {name!r} components (the dataset has "
                f"{len(arr)}); run this net balanced (phases=1)")
    node = _arr(data, "node")
    if node is None or len(node) == 0:
        raise InvalidArgumentError("the power-grid-model input has no node")
    return node


def _block_matrix(rows: NDArray[np.int64], cols: NDArray[np.int64], blocks: ComplexArray,
                  shape: tuple[int, int]) -> sp.csr_matrix:
    """A sparse matrix of 3 x 3 blocks ``blocks[k]`` at block position ``(rows[k], cols[k])``."""
    p, q = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
    r = (3 * rows[:, None, None] + p[None]).ravel()
    c = (3 * cols[:, None, None] + q[None]).ravel()
    return sp.csr_matrix((blocks.ravel(), (r, c)), shape=shape)


def _sources(src: np.ndarray, src_on: np.ndarray, sb: np.ndarray, nb: int
             ) -> tuple[ComplexArray, ComplexArray]:
    """The sources' 3 x 3 admittances ``(k, 3, 3)`` and their injected current ``(3 nb,)``."""
    s_on = src[src_on]
    sk = np.where(np.isnan(s_on["sk"]), 1e10, s_on["sk"])
    rx = np.where(np.isnan(s_on["rx_ratio"]), 0.1, s_on["rx_ratio"])
    z01 = np.where(np.isnan(s_on["z01_ratio"]), 1.0, s_on["z01_ratio"])
    x1 = (BASE_POWER_3P / sk) / np.sqrt(rx**2 + 1.0)
    y1 = 1.0 / (rx * x1 + 1j * x1)
    y012 = np.column_stack([y1 / z01, y1, y1])
    blocks = _to_abc(y012)
    angle = _nan0(s_on["u_ref_angle"])
    u_ref = s_on["u_ref"] * np.exp(1j * angle)
    u_abc = u_ref[:, None] * np.array([1.0, _A**2, _A])[None, :]
    i_src = np.zeros(3 * nb, dtype=complex)
    inj = np.einsum("kpq,kq->kp", blocks, u_abc)
    for ph in range(3):
        np.add.at(i_src, 3 * sb + ph, inj[:, ph])
    return blocks, i_src


def pgm_three_phase_admittance(data: Mapping[Any, np.ndarray], *,
                               frequency: float = 50.0) -> ThreePhaseAdmittance:
    """The phase-domain admittance of what power-grid-model's asymmetric calculation models.

    Parameters
    ----------
    data : mapping
        A power-grid-model input dataset (component name or ``ComponentType`` -> array).
    frequency : float
        System frequency (Hz) for the line capacitances.

    Returns
    -------
    ThreePhaseAdmittance

    Raises
    ------
    InvalidArgumentError
        If the dataset has no node or no in-service source, or components the model
        does not cover (``asym_line``, ``generic_branch``, three-winding transformers).
    """
    node = _refuse(data)
    n = len(node)
    pos = _node_pos(node)
    u_rated = node["u_rated"].astype(float)
    parts: list[tuple[ComplexArray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    counts = {}
    for name in ("line", "link", "transformer"):
        arr = _arr(data, name)
        counts[name] = 0 if arr is None else len(arr)
        if arr is None or not len(arr):
            continue
        if name == "line":
            seq, f, t = _line_params(arr, u_rated, pos, frequency)
        elif name == "link":
            seq, f, t = _link_params(arr, pos)
        else:
            seq, f, t = _transformer_params(arr, u_rated, pos)
        parts.append((seq, f, t, arr["from_status"] == 1, arr["to_status"] == 1))
    seq = np.concatenate([p[0] for p in parts]) if parts else np.zeros((0, 4, 3), complex)
    fb = np.concatenate([p[1] for p in parts]).astype(np.int64) if parts else np.zeros(0, np.int64)
    tb = np.concatenate([p[2] for p in parts]).astype(np.int64) if parts else np.zeros(0, np.int64)
    f_on = np.concatenate([p[3] for p in parts]) if parts else np.zeros(0, bool)
    t_on = np.concatenate([p[4] for p in parts]) if parts else np.zeros(0, bool)
    src = _arr(data, "source")
    live, src_on, src_nodes = _live_buses(src, fb, tb, f_on & t_on, n, pos)
    assert src is not None
    br_live = (f_on & live[fb]) | (t_on & live[tb])
    keep = np.flatnonzero(live)
    new = np.full(n, -1, dtype=np.int64)
    new[keep] = np.arange(keep.size)
    nb = keep.size
    f_new, t_new = new[fb[br_live]], new[tb[br_live]]
    f_new = np.where(f_new < 0, t_new, f_new)
    t_new = np.where(t_new < 0, f_new, t_new)
    rows = np.full(fb.size, -1, dtype=np.int64)
    rows[br_live] = np.arange(int(br_live.sum()))
    m = f_new.size
    abc = [_to_abc(seq[br_live][:, j, :]) for j in range(4)]  # yff, yft, ytf, ytt
    r = np.arange(m)
    shape = (3 * m, 3 * nb)
    yf = _block_matrix(r, f_new, abc[0], shape) + _block_matrix(r, t_new, abc[1], shape)
    yt = _block_matrix(r, f_new, abc[2], shape) + _block_matrix(r, t_new, abc[3], shape)
    sq = (3 * nb, 3 * nb)
    ybus = (_block_matrix(f_new, f_new, abc[0], sq) + _block_matrix(f_new, t_new, abc[1], sq)
            + _block_matrix(t_new, f_new, abc[2], sq) + _block_matrix(t_new, t_new, abc[3], sq))
    shunt = _arr(data, "shunt")
    if shunt is not None and len(shunt):
        b = new[pos(shunt["node"])]
        on = (shunt["status"] == 1) & (b >= 0)
        z_base = u_rated[keep[b[on]]] ** 2 / BASE_POWER_3P
        y012 = np.column_stack([(shunt["g0"][on] + 1j * shunt["b0"][on]) * z_base,
                                (shunt["g1"][on] + 1j * shunt["b1"][on]) * z_base,
                                (shunt["g1"][on] + 1j * shunt["b1"][on]) * z_base])
        ybus = ybus + _block_matrix(b[on], b[on], _to_abc(y012), sq)
    sb = new[src_nodes]
    blocks, i_src = _sources(src, src_on, sb, nb)
    ybus = ybus + _block_matrix(sb, sb, blocks, sq)
    i_base = BASE_POWER_3P / (np.sqrt(3.0) * u_rated[keep])
    a, b2 = counts["line"], counts["line"] + counts["link"]
    return ThreePhaseAdmittance(
        sp.csc_matrix(ybus), yf, yt, f_new.astype(np.int64), t_new.astype(np.int64), i_src,
        sb.astype(np.int64), keep.astype(np.int64), live, rows[:a], rows[a:b2], rows[b2:],
        i_base)
