"""The pandapower engine: Newton-Raphson ``runpp`` on a pandapower net.

:class:`PandapowerEngine` controls ``sgen`` (and ``storage``) elements of a
pandapower net and reads the linearization from pandapower's internal ppc (the
same bus admittance matrix, bus types and solution that ``runpp`` used).

Topology is pandapower's: buses fused by closed bus-bus switches are one bus,
open switches and out-of-service elements cut branches, and buses with no path to
an ``ext_grid`` (pandapower's bus type NONE) are isolated. Isolated and fused-away
buses are left out of the Jacobian and of the outputs (a fused bus has the voltage
of the bus it is fused to, which is an output, with the tighter of the two bands),
and so are branches out of service or touching an isolated bus;
:meth:`PandapowerEngine.describe` lists them in its ``notes``, and the plant warns.
"""

from __future__ import annotations

import copy
import importlib.util
import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..._validation import check_int, check_positive
from ...errors import InvalidArgumentError, PlantError, require_module
from ..io import check_pandapower_net
from ..linearization import Branch3Loading, BranchLoading, Linearization
from ..network import GridNetwork
from .base import EngineDescription, PowerFlowResult, end_loadings, register_engine

__all__ = ["PandapowerEngine", "numba_available"]

FloatArray = NDArray[np.float64]

#: pandapower's bus type of a bus outside the power flow
_NONE_BUS = 4
#: elements whose branches carry losses in pandapower's result tables
_LOSS_ELEMENTS = ("line", "trafo", "trafo3w", "impedance")


def numba_available() -> bool:
    """Whether numba is installed (pandapower's Newton-Raphson then runs compiled).

    Returns
    -------
    bool
    """
    return importlib.util.find_spec("numba") is not None


@register_engine("pandapower")
class PandapowerEngine:
    """A pandapower net, solved with ``pandapower.runpp``.

    Parameters
    ----------
    net : pandapowerNet
        The network. It is copied; the copy is changed in place.
    units : sequence of (element, index), optional
        The controllable units, e.g. ``[("sgen", 0), ("storage", 2)]``. Default: see
        :func:`~feedbackopt.grid.pandapower_convert.pandapower_units` (the in-service
        sgens marked ``controllable``, else all in-service sgens; storage marked
        ``controllable``); units on isolated buses are left out (an error when given).
    tolerance_mva : float
        ``runpp``'s mismatch tolerance.
    max_iterations : int
        ``runpp``'s iteration limit.
    numba : bool, optional
        Run pandapower's Newton-Raphson compiled with numba; default: when numba is
        installed (the first power flow of a process then pays the compilation).
    warm_start : bool
        Start each power flow from the last converged solution (``init="results"``).

    Notes
    -----
    Set-points are in W and var (pandapower's MW and Mvar times 1e6) and are the
    power the unit injects: the engine writes ``p_mw = set-point`` with
    ``scaling = 1`` (the net's ``p_mw * scaling`` is the starting point, see
    :func:`~feedbackopt.grid.pandapower_convert.pandapower_limits`); for a
    ``storage`` unit, ``p`` is its *generation* (pandapower's ``-p_mw``). Loadings
    are pandapower's: lines ``max(i_from, i_to) / (max_i_ka * df * parallel)``,
    transformers current based, ``max(i_hv / i_hv_rated, i_lv / i_lv_rated)``, and
    three-winding transformers (after the two-winding ones, labelled ``3w<index>``)
    ``max_k i_k / (sn_k / (sqrt(3) vn_k))`` over the hv, mv and lv windings. The
    losses are those of lines, transformers, three-winding transformers and
    impedances. A net whose first power flow does not converge still builds (its
    topology comes from pandapower's ppc); :meth:`solve` then raises
    :class:`~feedbackopt.errors.PlantError`.
    """

    name = "pandapower"
    n_units: int
    n_power_flows: int

    def __init__(self, net: Any, *, units: list[tuple[str, int]] | None = None,
                 tolerance_mva: float = 1e-9, max_iterations: int = 30,
                 numba: bool | None = None, warm_start: bool = True) -> None:
        pp: Any = require_module("pandapower", "grid")
        from ..pandapower_convert import pandapower_limits, pandapower_units

        self._pp = pp
        self.net = copy.deepcopy(net)
        net = self.net
        explicit = units is not None
        chosen, notes = pandapower_units(net, units)
        self.notes: list[str] = list(notes)
        self.tolerance_mva = check_positive(tolerance_mva, "tolerance_mva")
        self.max_iterations = check_int(max_iterations, "max_iterations")
        self.numba = numba_available() if numba is None else bool(numba)
        self.warm_start = bool(warm_start)
        _check_supported(net)
        check_pandapower_net(net)  # a reference bus; line r, x >= 0 and finite, length > 0
        # the units' ratings before their scaling is folded into p_mw (a day scales these)
        rated = pandapower_limits(net, chosen)["units"] if chosen else None
        self._p_rated = ({} if rated is None else
                         {(str(e), int(i)): float(v) for e, i, v in
                          zip(rated["element"], rated["index"], rated["p_rated"], strict=True)})
        # a controlled unit injects its set-point: scaling 1, p_mw the present injection
        for element, idx in chosen:
            tab = net[element]
            scaling = float(tab.at[idx, "scaling"]) if "scaling" in tab else 1.0
            tab.at[idx, "p_mw"] = float(tab.at[idx, "p_mw"]) * scaling
            tab.at[idx, "q_mvar"] = float(tab.at[idx, "q_mvar"]) * scaling
            if "scaling" in tab:
                tab.at[idx, "scaling"] = 1.0
        self.n_power_flows = 0
        self._solved = False
        self._lin: Linearization | None = None
        self._topology(chosen, explicit)
        if not self.units:
            detail = ("; ".join(self.notes)) if self.notes else "it has no in-service sgen"
            raise InvalidArgumentError(
                f"the pandapower net has no controllable unit ({detail}); add an sgen or "
                "pass units=[('sgen', i), ...]"
            )

    def _topology(self, chosen: list[tuple[str, int]], explicit: bool) -> None:
        """Run a first power flow and read pandapower's topology from its ppc."""
        from pandapower.pypower.idx_brch import BR_STATUS, F_BUS, T_BUS
        from pandapower.pypower.idx_bus import BUS_TYPE

        net = self.net
        self._solved = self._runpp(init="auto")  # converged or not, the ppc is built
        ppc = net._ppc
        lookup = np.asarray(net._pd2ppc_lookups["bus"])
        btype = ppc["bus"][:, BUS_TYPE].real
        bus_ids = np.asarray(net.bus.index, dtype=np.int64)
        ppc_of = lookup[bus_ids]
        in_service = net.bus["in_service"].to_numpy(dtype=bool)
        live = in_service & (btype[ppc_of] != _NONE_BUS)
        # one output per live ppc bus: its first net bus (fused buses share a voltage)
        first = np.zeros(live.size, dtype=bool)
        seen: dict[int, int] = {}
        v_lo = np.nan_to_num(_column(net.bus, "min_vm_pu", 0.95), nan=0.95)
        v_hi = np.nan_to_num(_column(net.bus, "max_vm_pu", 1.05), nan=1.05)
        self._v_lo, self._v_hi = v_lo.copy(), v_hi.copy()
        fused = []
        for pos in np.flatnonzero(live):
            b = int(ppc_of[pos])
            if b in seen:
                rep = seen[b]
                fused.append(int(bus_ids[pos]))
                self._v_lo[rep] = max(self._v_lo[rep], v_lo[pos])
                self._v_hi[rep] = min(self._v_hi[rep], v_hi[pos])
            else:
                seen[b] = int(pos)
                first[pos] = True
        isolated = [int(b) for b in bus_ids[~live]]
        self._bus_pos = np.flatnonzero(first)
        self._bus_ppc = ppc_of[self._bus_pos]
        if isolated:
            self.notes.append(f"{len(isolated)} buses isolated (no path to an ext_grid: open "
                              f"switches, out-of-service elements), left out of the Jacobian "
                              f"and the outputs: {_short(isolated)}")
        if fused:
            self.notes.append(f"{len(fused)} buses fused into another by closed bus-bus "
                              f"switches (same voltage, the tighter band), not repeated in the "
                              f"outputs: {_short(fused)}")
        branch = ppc["branch"]
        f_live = btype[branch[:, F_BUS].real.astype(np.int64)] != _NONE_BUS
        t_live = btype[branch[:, T_BUS].real.astype(np.int64)] != _NONE_BUS
        ok = (branch[:, BR_STATUS].real > 0) & f_live & t_live
        br = net._pd2ppc_lookups["branch"]
        self._branch_pos: dict[str, NDArray[np.int64]] = {}
        self._branch_rows: dict[str, NDArray[np.int64]] = {}
        for element in ("line", "trafo"):
            n = len(net[element])
            if n == 0 or element not in br:
                self._branch_pos[element] = np.zeros(0, np.int64)
                self._branch_rows[element] = np.zeros(0, np.int64)
                continue
            a, b = br[element]
            rows = np.arange(a, b)
            keep = ok[rows] & net[element]["in_service"].to_numpy(dtype=bool)
            self._branch_pos[element] = np.flatnonzero(keep)
            self._branch_rows[element] = rows[keep]
            dropped = [int(i) for i in net[element].index[~keep]]
            if dropped:
                self.notes.append(f"{len(dropped)} {element}s out of service or isolated, left "
                                  f"out of the outputs: {_short(dropped)}")
        loss_rows = np.concatenate(
            [np.arange(*br[e]) for e in _LOSS_ELEMENTS if e in br] or [np.zeros(0, np.int64)])
        self._loss_rows = loss_rows[ok[loss_rows]].astype(np.int64)
        self._trafo3w(ok, br)
        # units on isolated buses
        keep_units = []
        for k, (element, idx) in enumerate(chosen):
            b = int(net[element].at[idx, "bus"])
            if btype[int(lookup[b])] == _NONE_BUS or not bool(net.bus.at[b, "in_service"]):
                if explicit:
                    raise InvalidArgumentError(
                        f"units[{k}] = {(element, idx)!r} is on bus {b}, which is isolated (no "
                        "path to an ext_grid): its set-points would change nothing"
                    )
                self.notes.append(f"{element} {idx} is on the isolated bus {b}: not controlled")
                continue
            keep_units.append((element, int(idx)))
        self.units = keep_units
        self.n_units = len(keep_units)
        self._sign = np.array([1.0 if e == "sgen" else -1.0 for e, _ in keep_units])
        self._groups: dict[str, tuple[NDArray[np.int64], NDArray[np.int64]]] = {}
        for element in ("sgen", "storage"):
            ks = np.array([k for k, (e, _) in enumerate(keep_units) if e == element], np.int64)
            if ks.size:
                index = net[element].index
                pos = index.get_indexer([i for e, i in keep_units if e == element])
                self._groups[element] = (ks, pos.astype(np.int64))
        self.n_power_flows = 0

    def _trafo3w(self, ok: NDArray[np.bool_], br: dict[str, Any]) -> None:
        """The three-winding transformers that are outputs, and their winding branches.

        pandapower's ppc holds each trafo3w as three branches to an auxiliary star bus:
        the hv branches first (hv bus at the *from* end), then the mv and the lv branches
        (winding bus at the *to* end). A trafo3w is an output when it is in service and
        one of its windings is in the power flow; a winding that is not gets row -1.
        """
        net = self.net
        self._t3_pos = np.zeros(0, np.int64)
        self._t3_rows = np.zeros((0, 3), np.int64)
        if "trafo3w" not in net or len(net.trafo3w) == 0 or "trafo3w" not in br:
            return
        t3 = net.trafo3w
        a, b = br["trafo3w"]
        rows = np.arange(a, b).reshape(3, len(t3)).T  # (n3, 3): hv, mv, lv windings
        live = ok[rows]
        keep = live.any(axis=1) & t3["in_service"].to_numpy(dtype=bool)
        self._t3_pos = np.flatnonzero(keep)
        self._t3_rows = np.where(live[keep], rows[keep], -1)
        dropped = [int(i) for i in t3.index[~keep]]
        if dropped:
            self.notes.append(f"{len(dropped)} trafo3ws out of service or isolated, left out "
                              f"of the outputs: {_short(dropped)}")

    @classmethod
    def from_network(cls, network: Any, **options: Any) -> PandapowerEngine:
        """Build the engine for a pandapower net or a :class:`GridNetwork`.

        Parameters
        ----------
        network : pandapowerNet or GridNetwork
            A :class:`GridNetwork` is converted first
            (:func:`~feedbackopt.grid.pandapower_convert.to_pandapower`).
        **options
            Keyword options of the constructor.

        Returns
        -------
        PandapowerEngine
        """
        if isinstance(network, GridNetwork):
            from ..pandapower_convert import to_pandapower

            network = to_pandapower(network)
        elif type(network).__name__ != "pandapowerNet":
            raise InvalidArgumentError(
                f"network must be a GridNetwork or a pandapower net, got {type(network).__name__}"
            )
        return cls(network, **options)

    def describe(self) -> EngineDescription:
        """Outputs, limits and units of the net (see :class:`EngineDescription`).

        Returns
        -------
        EngineDescription
            Only the buses and branches in the power flow; ``notes`` say what was
            left out and why.
        """
        from ..pandapower_convert import pandapower_limits

        net = self.net
        lim = pandapower_limits(net, self.units)
        table = lim["units"]
        table["p_rated"] = [self._p_rated.get((str(e), int(i)), p) for e, i, p in
                            zip(table["element"], table["index"], table["p_rated"], strict=True)]
        lp, tp, t3 = self._branch_pos["line"], self._branch_pos["trafo"], self._t3_pos
        t3_limit, t3_labels = np.zeros(0), []
        if t3.size:
            tab = net.trafo3w
            t3_limit = _column(tab, "max_loading_percent", 100.0)
            t3_limit = np.nan_to_num(t3_limit, nan=100.0)[t3] / 100.0
            t3_labels = [f"3w{i}" for i in np.asarray(tab.index)[t3]]
        return EngineDescription(
            network=net, n_buses=self._bus_pos.size, n_lines=lp.size,
            n_transformers=tp.size + t3.size, units=lim["units"],
            v_min=self._v_lo[self._bus_pos], v_max=self._v_hi[self._bus_pos],
            line_max_loading=lim["line_max_loading"][lp],
            transformer_max_loading=np.concatenate([lim["transformer_max_loading"][tp],
                                                    t3_limit]),
            bus_labels=[str(i) for i in np.asarray(net.bus.index)[self._bus_pos]],
            notes=tuple(self.notes),
            line_labels=[str(i) for i in np.asarray(net.line.index)[lp]],
            transformer_labels=[str(i) for i in np.asarray(net.trafo.index)[tp]] + t3_labels)

    def set_loads(self, p: FloatArray, q: FloatArray) -> None:
        """Change the loads of ``net.load`` (W, var) in the order of its index."""
        self.net.load["p_mw"] = np.asarray(p) / 1e6
        self.net.load["q_mvar"] = np.asarray(q) / 1e6

    def _runpp(self, init: str) -> bool:
        """One ``runpp``; True when it converged.

        From a converged solution (``init="results"``) pandapower's ``recycle`` reuses
        its internal model and only updates the bus injections (the topology, the
        branches and the gens do not change between power flows of one engine).
        """
        options: dict[str, Any] = {}
        if init == "results":
            options["recycle"] = {"bus_pq": True, "trafo": False, "gen": False}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            try:
                self._pp.runpp(self.net, algorithm="nr", tolerance_mva=self.tolerance_mva,
                               max_iteration=self.max_iterations, init=init,
                               numba=self.numba, **options)
            except self._pp.powerflow.LoadflowNotConverged:
                return False
        return True

    def solve(self, p: FloatArray, q: FloatArray) -> PowerFlowResult:
        """Run ``runpp`` with unit set-points ``p`` (W) and ``q`` (var).

        The last converged solution is the starting point (``init="results"``)
        when ``warm_start`` is on; after a failed power flow the next one starts flat.

        Raises
        ------
        PlantError
            If ``runpp`` does not converge.
        """
        net = self.net
        p = np.asarray(p, dtype=float)
        q = np.asarray(q, dtype=float)
        for element, (ks, pos) in self._groups.items():
            tab = net[element]
            for col, val in (("p_mw", p), ("q_mvar", q)):
                arr = tab[col].to_numpy(dtype=float, copy=True)
                arr[pos] = self._sign[ks] * val[ks] / 1e6
                tab[col] = arr
        self.n_power_flows += 1
        self._lin = None
        init = "results" if (self.warm_start and self._solved) else "auto"
        self._solved = self._runpp(init)
        if not self._solved:
            raise PlantError(
                f"pandapower power flow did not converge in {self.max_iterations} iterations "
                f"(tolerance {self.tolerance_mva:g} MVA)"
            )
        vm = net.res_bus["vm_pu"].to_numpy(dtype=float)[self._bus_pos]
        ll = net.res_line["loading_percent"].to_numpy(dtype=float)[self._branch_pos["line"]]
        tl = (net.res_trafo["loading_percent"].to_numpy(dtype=float)[self._branch_pos["trafo"]]
              if len(net.trafo) else np.zeros(0))
        if self._t3_pos.size:
            t3l = net.res_trafo3w["loading_percent"].to_numpy(dtype=float)[self._t3_pos]
            tl = np.concatenate([tl, t3l])
        losses = 0.0
        for element in _LOSS_ELEMENTS:
            if element in net and len(net[element]):
                losses += float(np.nansum(net[f"res_{element}"]["pl_mw"].to_numpy(dtype=float)))
        eg = net.res_ext_grid
        source = complex(float(eg["p_mw"].sum()), float(eg["q_mvar"].sum())) * 1e6
        lp = self._branch_pos["line"]
        ends = end_loadings(ll / 100.0, net.res_line["i_from_ka"].to_numpy(dtype=float)[lp],
                            net.res_line["i_to_ka"].to_numpy(dtype=float)[lp])
        return PowerFlowResult(vm, ll / 100.0, tl / 100.0, losses * 1e6, source, *ends)

    def linearization(self) -> Linearization:
        """The :class:`Linearization` of the last ``runpp`` solution (from its ppc).

        Buses outside the power flow are ``inactive``; voltage-dependent loads
        (``const_z_*_percent``, ``const_i_*_percent``) enter as ``load_dvm`` and
        ``unit_gain``; the branches are those whose losses pandapower reports (lines,
        transformers, three-winding transformers, impedances).
        """
        if self._lin is not None:
            return self._lin
        net = self.net
        if not self._solved:
            raise PlantError("no solved power flow to linearize")
        from pandapower.pypower.idx_brch import F_BUS, T_BUS
        from pandapower.pypower.idx_bus import (
            BASE_KV,
            BUS_TYPE,
            CID_P,
            CID_Q,
            CZD_P,
            CZD_Q,
            PD,
            PV,
            QD,
            REF,
            VA,
            VM,
        )
        from pandapower.pypower.makeYbus import makeYbus

        ppc = net._ppc
        base = float(ppc["baseMVA"])
        bus = ppc["bus"].real
        branch = ppc["branch"]
        ybus, yf, yt = makeYbus(base, ppc["bus"], branch)
        btype = bus[:, BUS_TYPE]
        inactive = btype == _NONE_BUS
        vm = np.where(inactive, 1.0, bus[:, VM])  # pandapower leaves NaN there
        v = vm * np.exp(1j * np.deg2rad(np.where(inactive, 0.0, bus[:, VA])))
        lookup = np.asarray(net._pd2ppc_lookups["bus"])
        unit_bus = np.array([lookup[int(net[e].at[i, "bus"])] for e, i in self.units],
                            dtype=np.int64)
        nb = bus.shape[0]
        # voltage-dependent loads: S_load = PD (cp + ci |V| + cz |V|^2), likewise Q
        ci_p, cz_p, ci_q, cz_q = bus[:, CID_P], bus[:, CZD_P], bus[:, CID_Q], bus[:, CZD_Q]
        load_dvm = None
        gain = None
        if np.any(ci_p) or np.any(cz_p) or np.any(ci_q) or np.any(cz_q):
            load_dvm = (bus[:, PD] * (ci_p + 2 * cz_p * vm)
                        + 1j * bus[:, QD] * (ci_q + 2 * cz_q * vm)) / base
            vd_p = 1 - ci_p - cz_p + ci_p * vm + cz_p * vm**2
            vd_q = 1 - ci_q - cz_q + ci_q * vm + cz_q * vm**2
            gain = np.concatenate([vd_p[unit_bus], vd_q[unit_bus]])
        rows = self._loss_rows
        fb = branch[rows, F_BUS].real.astype(np.int64)
        tb = branch[rows, T_BUS].real.astype(np.int64)
        where = np.full(branch.shape[0], -1, dtype=np.int64)
        where[rows] = np.arange(rows.size)
        i_base_ka = base / (np.sqrt(3.0) * bus[:, BASE_KV])  # kA per unit current
        lp, lr = self._branch_pos["line"], where[self._branch_rows["line"]]
        ln = net.line
        i_max = (ln["max_i_ka"] * ln["df"] * ln["parallel"]).to_numpy(dtype=float)[lp]
        lines = BranchLoading(lr, i_max / i_base_ka[fb[lr]], i_max / i_base_ka[tb[lr]])
        tp, tr = self._branch_pos["trafo"], where[self._branch_rows["trafo"]]
        t = net.trafo
        if len(t):
            par = (t["parallel"] * (t["df"] if "df" in t else 1.0)).to_numpy(dtype=float)[tp]
            sn = t["sn_mva"].to_numpy(dtype=float)[tp]
            i_hv = sn / (np.sqrt(3.0) * t["vn_hv_kv"].to_numpy(dtype=float)[tp]) * par
            i_lv = sn / (np.sqrt(3.0) * t["vn_lv_kv"].to_numpy(dtype=float)[tp]) * par
            trafos = BranchLoading(tr, i_hv / i_base_ka[fb[tr]], i_lv / i_base_ka[tb[tr]])
        else:
            trafos = BranchLoading(np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
        yf = sp.csr_matrix(yf)[rows]
        yt = sp.csr_matrix(yt)[rows]
        k = np.arange(rows.size)
        branch_y = np.column_stack([
            np.asarray(yf[k, fb]).ravel(), np.asarray(yf[k, tb]).ravel(),
            np.asarray(yt[k, fb]).ravel(), np.asarray(yt[k, tb]).ravel()])
        fb, tb, branch_y, trafos3 = self._trafo3w_loading(where, fb, tb, branch_y, i_base_ka)
        self._lin = Linearization(
            sp.csr_matrix(ybus), branch_y, fb, tb, v,
            np.zeros(nb, dtype=complex), btype == REF, btype == PV, unit_bus,
            1.0 / (base * 1e6), self._bus_ppc, lines, trafos,
            inactive=inactive, load_dvm=load_dvm, unit_gain=gain, transformers3=trafos3)
        return self._lin

    def _trafo3w_loading(self, where: NDArray[np.int64], fb: NDArray[np.int64],
                         tb: NDArray[np.int64], branch_y: NDArray[np.complex128],
                         i_base_ka: FloatArray) -> tuple[NDArray[np.int64], NDArray[np.int64],
                                                         NDArray[np.complex128],
                                                         Branch3Loading | None]:
        """The trafo3w loadings, pandapower's ``max_k i_k / (sn_k / (sqrt(3) vn_k))``.

        The mv and lv winding branches (winding bus at the to end in the ppc) are turned
        round, so that every winding branch starts at its winding bus, where
        :class:`~feedbackopt.grid.linearization.Branch3Loading` reads the current; the
        losses and the other loadings do not depend on a branch's direction.
        """
        t3r = self._t3_rows
        if t3r.size == 0:
            return fb, tb, branch_y, None
        turned = t3r[:, 1:][t3r[:, 1:] >= 0]
        flip = np.zeros(fb.size, dtype=bool)
        flip[where[turned]] = True
        fb, tb = np.where(flip, tb, fb), np.where(flip, fb, tb)
        branch_y = np.where(flip[:, None], branch_y[:, ::-1], branch_y)  # [y_tt, y_tf, y_ft, y_ff]
        on = t3r >= 0
        safe = np.where(on, where[np.maximum(t3r, 0)], 0)
        t3 = self.net.trafo3w
        sn = t3[["sn_hv_mva", "sn_mv_mva", "sn_lv_mva"]].to_numpy(dtype=float)[self._t3_pos]
        vn = t3[["vn_hv_kv", "vn_mv_kv", "vn_lv_kv"]].to_numpy(dtype=float)[self._t3_pos]
        rating = np.where(on, sn / (np.sqrt(3.0) * vn) / i_base_ka[fb[safe]], np.inf)
        return fb, tb, branch_y, Branch3Loading(safe, rating, "current")

    @property
    def s_base(self) -> float:
        """Base power of pandapower's per-unit system (VA)."""
        return float(self.net._ppc["baseMVA"]) * 1e6 if self.net._ppc else 1e6




def _column(df: Any, name: str, default: float) -> FloatArray:
    if name in df:
        return np.asarray(df[name].to_numpy(dtype=float))
    return np.full(len(df), default)


def _short(ids: list[int], n: int = 8) -> str:
    text = ", ".join(str(i) for i in ids[:n])
    return text + (f", ... ({len(ids)} in all)" if len(ids) > n else "")


#: elements that change the power flow and that this engine does not model (beyond
#: what pandapower's own ppc holds), with the reason
_UNSUPPORTED = {
    "dcline": "DC lines (their converter set-points are not in the Jacobian)",
    "svc": "static var compensators", "tcsc": "thyristor-controlled series capacitors",
    "ssc": "static synchronous compensators", "vsc": "voltage source converters",
    "motor": "motors (voltage-dependent injections)",
}


def _check_supported(net: Any) -> None:
    """Refuse in-service elements whose behaviour the linearization does not follow."""
    for element, what in _UNSUPPORTED.items():
        if element in net and len(net[element]) and "in_service" in net[element] and \
                net[element]["in_service"].any():
            raise InvalidArgumentError(
                f"the pandapower net has in-service {element!r} elements ({what}), which the "
                "pandapower engine's sensitivity does not model; take them out of service"
            )
    if "sgen" in net and len(net.sgen) and "current_source" in net.sgen:
        pass  # only short-circuit calculations read current_source
