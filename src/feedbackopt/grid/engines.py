"""Power-flow engines behind :class:`~feedbackopt.grid.plant.GridPlant`.

An engine holds one built model of the network, takes the set-points of the
controllable units, runs one AC power flow and reports what the engine itself
reports (bus voltages, branch loadings, losses), plus the
:class:`~feedbackopt.grid.sensitivity.Linearization` of that solution.

* :class:`PowerGridModelEngine`: power-grid-model, built once; each power flow only
  updates the ``sym_gen`` set-points (fast, the default).
* :class:`PandapowerEngine`: pandapower's Newton-Raphson ``runpp`` on a
  pandapower net, with the units being ``sgen`` (and ``storage``) elements.

Both raise :class:`~feedbackopt.errors.PlantError` when the power flow does not converge.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import InvalidArgumentError, PlantError, require_module
from .admittance import build_admittance
from .network import GridNetwork
from .sensitivity import BranchLoading, JacobianPattern, Linearization

__all__ = ["PowerFlowResult", "PowerGridModelEngine", "PandapowerEngine", "make_engine"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PowerFlowResult:
    """What one power flow reports, in the units of :class:`GridPlant`'s outputs.

    Attributes
    ----------
    vm_pu : ndarray (n_buses,)
        Bus voltage magnitudes (pu).
    line_loading, transformer_loading : ndarray
        Loading as the engine reports it (1.0 = 100 %).
    losses : float
        Active-power losses of all branches (W).
    source_power : complex
        Power drawn from the upstream grid, summed over the sources (W + j var).
    """

    vm_pu: FloatArray
    line_loading: FloatArray
    transformer_loading: FloatArray
    losses: float
    source_power: complex = 0j


class PowerGridModelEngine:
    """A :class:`GridNetwork` on power-grid-model, built once and updated per power flow.

    Parameters
    ----------
    network : GridNetwork
        The network; its ``generators`` are the controllable units.
    tolerance : float
        Newton-Raphson tolerance on the voltage (pu).
    max_iterations : int
        Newton-Raphson iteration limit.
    transformer_loading : {"engine", "current"}
        "engine": power-grid-model's own transformer loading ``max(s_from, s_to) / sn``;
        "current": ``max(i_from / i_rated,from, i_to / i_rated,to)`` with
        ``i_rated = sn / (sqrt(3) u)`` on each side (pandapower's definition).

    Notes
    -----
    power-grid-model reports a line's loading as ``max(i_from, i_to) / i_n`` and a
    transformer's as ``max(s_from, s_to) / sn``; the sensitivities differentiate
    exactly what is reported.
    """

    name = "power-grid-model"

    def __init__(self, network: GridNetwork, *, tolerance: float = 1e-10,
                 max_iterations: int = 30, transformer_loading: str = "engine") -> None:
        if transformer_loading not in ("engine", "current"):
            raise InvalidArgumentError(
                f"transformer_loading must be 'engine' or 'current', got {transformer_loading!r}"
            )
        self.transformer_loading = transformer_loading
        pgm = require_module("power_grid_model", "grid")
        self._pgm = pgm
        self.network = network
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        self.n_units = network.n_generators
        if self.n_units == 0:
            raise InvalidArgumentError("the network has no controllable generators")
        self._input = self._build_input(network)
        self._model = pgm.PowerGridModel(self._input)  # type: ignore[attr-defined]
        ct = pgm.ComponentType  # type: ignore[attr-defined]
        self._ct = ct
        self._update = pgm.initialize_array(  # type: ignore[attr-defined]
            pgm.DatasetType.update, ct.sym_gen, self.n_units)  # type: ignore[attr-defined]
        self._update["id"] = self._input[ct.sym_gen]["id"]
        # row-based output of whole components is faster than a columnar attribute filter
        self._output_types = {ct.node, ct.line, ct.source} | (
            {ct.transformer} if network.n_transformers else set())
        self.admittance = build_admittance(network)
        adm = self.admittance
        nb = network.n_buses
        self._ybus = sp.csr_matrix(adm.ybus)
        self._pattern = JacobianPattern(self._ybus, np.zeros(nb, dtype=bool),
                                        np.zeros(nb, dtype=bool))
        nl = network.n_lines
        ib = adm.i_base
        self._lines = BranchLoading(
            np.arange(nl), network.lines["i_n"].to_numpy() / ib[adm.from_bus[:nl]],
            network.lines["i_n"].to_numpy() / ib[adm.to_bus[:nl]], "current")
        t = network.transformers
        sn = t["sn"].to_numpy()
        rows_t = nl + np.arange(network.n_transformers)
        if transformer_loading == "engine":
            self._trafos = BranchLoading(rows_t, sn / adm.s_base, sn / adm.s_base, "power")
        else:
            self._i_rated = (sn / (np.sqrt(3.0) * t["u1"].to_numpy()),
                             sn / (np.sqrt(3.0) * t["u2"].to_numpy()))
            self._trafos = BranchLoading(rows_t, self._i_rated[0] / ib[adm.from_bus[rows_t]],
                                         self._i_rated[1] / ib[adm.to_bus[rows_t]], "current")
        self._v: np.ndarray | None = None
        self.n_power_flows = 0

    def _build_input(self, net: GridNetwork) -> dict[Any, np.ndarray]:
        pgm = self._pgm
        ct = pgm.ComponentType  # type: ignore[attr-defined]
        init = pgm.initialize_array  # type: ignore[attr-defined]
        inp = pgm.DatasetType.input  # type: ignore[attr-defined]
        next_id = 0

        def ids(k: int) -> np.ndarray:
            nonlocal next_id
            out = np.arange(next_id, next_id + k)
            next_id += k
            return out

        data: dict[Any, np.ndarray] = {}
        node = init(inp, ct.node, net.n_buses)
        node["id"] = ids(net.n_buses)
        node["u_rated"] = net.buses["u_rated"].to_numpy()
        data[ct.node] = node
        ln = net.lines
        line = init(inp, ct.line, net.n_lines)
        line["id"] = ids(net.n_lines)
        line["from_node"] = ln["from_bus"].to_numpy()
        line["to_node"] = ln["to_bus"].to_numpy()
        line["from_status"] = 1
        line["to_status"] = 1
        for col in ("r1", "x1", "c1", "tan1", "i_n"):
            line[col] = ln[col].to_numpy()
        data[ct.line] = line
        if net.n_transformers:
            t = net.transformers
            tr = init(inp, ct.transformer, net.n_transformers)
            tr["id"] = ids(net.n_transformers)
            tr["from_node"] = t["from_bus"].to_numpy()
            tr["to_node"] = t["to_bus"].to_numpy()
            tr["from_status"] = 1
            tr["to_status"] = 1
            for col in ("u1", "u2", "sn", "uk", "pk", "i0", "p0", "winding_from", "winding_to",
                        "clock", "tap_side", "tap_pos", "tap_min", "tap_max", "tap_nom",
                        "tap_size"):
                tr[col] = t[col].to_numpy()
            data[ct.transformer] = tr
        s = net.sources
        src = init(inp, ct.source, len(s))
        src["id"] = ids(len(s))
        src["node"] = s["bus"].to_numpy()
        src["status"] = 1
        src["u_ref"] = s["u_ref_pu"].to_numpy()
        src["sk"] = s["sk"].to_numpy()
        src["rx_ratio"] = s["rx_ratio"].to_numpy()
        data[ct.source] = src
        lt = pgm.LoadGenType.const_power  # type: ignore[attr-defined]
        for component, table in ((ct.sym_load, net.loads), (ct.sym_gen, net.generators)):
            arr = init(inp, component, len(table))  # constant-power injections
            arr["id"] = ids(len(table))
            arr["node"] = table["bus"].to_numpy()
            arr["status"] = 1
            arr["type"] = lt
            arr["p_specified"] = table["p_norm"].to_numpy()
            arr["q_specified"] = table["q_norm"].to_numpy()
            data[component] = arr
        return data

    def set_loads(self, p: FloatArray, q: FloatArray) -> None:
        """Change the uncontrolled loads (W, var), e.g. along a day profile."""
        pgm = self._pgm
        ct = self._ct
        upd = pgm.initialize_array(pgm.DatasetType.update, ct.sym_load,  # type: ignore[attr-defined]
                                   len(self.network.loads))
        upd["id"] = self._input[ct.sym_load]["id"]
        upd["p_specified"] = p
        upd["q_specified"] = q
        self._model.update(update_data={ct.sym_load: upd})

    def solve(self, p: FloatArray, q: FloatArray) -> PowerFlowResult:
        """Run one power flow with unit set-points ``p`` (W) and ``q`` (var).

        Raises
        ------
        PlantError
            If the power flow does not converge.
        """
        ct = self._ct
        self._update["p_specified"] = p
        self._update["q_specified"] = q
        self._model.update(update_data={ct.sym_gen: self._update})
        self.n_power_flows += 1
        try:
            out = self._model.calculate_power_flow(
                error_tolerance=self.tolerance, max_iterations=self.max_iterations,
                output_component_types=self._output_types)
        except self._pgm.errors.PowerGridError as exc:  # type: ignore[attr-defined]
            self._v = None
            raise PlantError(f"power-grid-model power flow failed: {exc}") from exc
        node = out[ct.node]
        self._v = node["u_pu"] * np.exp(1j * node["u_angle"])
        line = out[ct.line]
        losses = float(np.sum(line["p_from"] + line["p_to"]))
        if ct.transformer in out:
            tr = out[ct.transformer]
            if self.transformer_loading == "engine":
                t_loading = tr["loading"].astype(float)
            else:
                t_loading = np.maximum(tr["i_from"] / self._i_rated[0],
                                       tr["i_to"] / self._i_rated[1]).astype(float)
            losses += float(np.sum(tr["p_from"] + tr["p_to"]))
        else:
            t_loading = np.zeros(0)
        src = out[ct.source]
        return PowerFlowResult(node["u_pu"].astype(float), line["loading"].astype(float),
                               t_loading, losses,
                               complex(float(src["p"].sum()), float(src["q"].sum())))

    def linearization(self) -> Linearization:
        """The :class:`Linearization` of the last solved power flow."""
        if self._v is None:
            raise PlantError("no solved power flow to linearize")
        adm = self.admittance
        n = self.network.n_buses
        return Linearization(
            self._ybus, adm.branch_y, adm.from_bus, adm.to_bus, self._v, adm.source_current,
            np.zeros(n, dtype=bool), np.zeros(n, dtype=bool),
            self.network.generators["bus"].to_numpy().astype(np.int64), 1.0 / adm.s_base,
            np.arange(n), self._lines, self._trafos, self._pattern,
            adm.source_bus, adm.source_admittance)

    @property
    def s_base(self) -> float:
        """Base power of the per-unit system (VA)."""
        return self.admittance.s_base


class PandapowerEngine:
    """A pandapower net, solved with ``pandapower.runpp``.

    Parameters
    ----------
    net : pandapowerNet
        The network. It is copied; the copy is changed in place.
    units : sequence of (element, index), optional
        The controllable units, e.g. ``[("sgen", 0), ("storage", 2)]``. Default:
        every in-service ``sgen``.
    tolerance_mva : float
        ``runpp``'s mismatch tolerance.
    max_iterations : int
        ``runpp``'s iteration limit.

    Notes
    -----
    Set-points are in W and var (pandapower's MW and Mvar times 1e6); for a
    ``storage`` unit, ``p`` is its *generation* (pandapower's ``-p_mw``). Loadings
    are pandapower's: lines ``max(i_from, i_to) / (max_i_ka * df * parallel)``,
    transformers current based, ``max(i_hv / i_hv_rated, i_lv / i_lv_rated)``.
    """

    name = "pandapower"

    def __init__(self, net: Any, *, units: list[tuple[str, int]] | None = None,
                 tolerance_mva: float = 1e-9, max_iterations: int = 30) -> None:
        pp: Any = require_module("pandapower", "grid")
        self._pp = pp
        self.net = copy.deepcopy(net)
        net = self.net
        if units is None:
            units = [("sgen", int(i)) for i in net.sgen.index[net.sgen.in_service]]
        if not units:
            raise InvalidArgumentError("the pandapower net has no in-service sgen to control")
        for k, (element, idx) in enumerate(units):
            if element not in ("sgen", "storage"):
                raise InvalidArgumentError(
                    f"units[{k}] = {(element, idx)!r}: only 'sgen' and 'storage' can be controlled"
                )
            if idx not in net[element].index:
                raise InvalidArgumentError(f"units[{k}]: net.{element} has no index {idx}")
        self.units = list(units)
        self.n_units = len(units)
        self.tolerance_mva = float(tolerance_mva)
        self.max_iterations = int(max_iterations)
        self._sign = np.array([1.0 if e == "sgen" else -1.0 for e, _ in units])
        self._groups = {e: ([k for k, (ee, _) in enumerate(units) if ee == e],
                            [i for ee, i in units if ee == e]) for e in ("sgen", "storage")}
        self._lin: Linearization | None = None
        self.n_power_flows = 0
        self.bus_order = np.asarray(net.bus.index)

    def set_loads(self, p: FloatArray, q: FloatArray) -> None:
        """Change the loads of ``net.load`` (W, var) in the order of its index."""
        self.net.load["p_mw"] = np.asarray(p) / 1e6
        self.net.load["q_mvar"] = np.asarray(q) / 1e6

    def solve(self, p: FloatArray, q: FloatArray) -> PowerFlowResult:
        """Run ``runpp`` with unit set-points ``p`` (W) and ``q`` (var).

        Raises
        ------
        PlantError
            If ``runpp`` does not converge.
        """
        net = self.net
        for element, (ks, idx) in self._groups.items():
            if ks:
                net[element].loc[idx, "p_mw"] = self._sign[ks] * np.asarray(p)[ks] / 1e6
                net[element].loc[idx, "q_mvar"] = self._sign[ks] * np.asarray(q)[ks] / 1e6
        self.n_power_flows += 1
        try:
            self._pp.runpp(net, algorithm="nr", tolerance_mva=self.tolerance_mva,
                           max_iteration=self.max_iterations, init="results"
                           if self.n_power_flows > 1 else "auto", numba=False)
        except self._pp.powerflow.LoadflowNotConverged as exc:
            self._lin = None
            raise PlantError(f"pandapower power flow did not converge: {exc}") from exc
        self._lin = None
        vm = net.res_bus["vm_pu"].to_numpy(dtype=float)
        ll = net.res_line["loading_percent"].to_numpy(dtype=float) / 100.0
        tl = (net.res_trafo["loading_percent"].to_numpy(dtype=float) / 100.0
              if len(net.trafo) else np.zeros(0))
        losses = float(net.res_line["pl_mw"].sum() + (net.res_trafo["pl_mw"].sum()
                                                      if len(net.trafo) else 0.0)) * 1e6
        eg = net.res_ext_grid
        source = complex(float(eg["p_mw"].sum()), float(eg["q_mvar"].sum())) * 1e6
        return PowerFlowResult(vm, ll, tl, losses, source)

    def linearization(self) -> Linearization:
        """The :class:`Linearization` of the last ``runpp`` solution (from its ppc)."""
        if self._lin is not None:
            return self._lin
        net = self.net
        if not net.converged:
            raise PlantError("no solved power flow to linearize")
        from pandapower.pypower.idx_brch import F_BUS, T_BUS
        from pandapower.pypower.idx_bus import BASE_KV, BUS_TYPE, PV, REF, VA, VM
        from pandapower.pypower.makeYbus import makeYbus

        ppc = net._ppc
        base = float(ppc["baseMVA"])
        bus = ppc["bus"]
        branch = ppc["branch"]
        ybus, yf, yt = makeYbus(base, bus, branch)
        v = bus[:, VM] * np.exp(1j * np.deg2rad(bus[:, VA]))
        lookup = net._pd2ppc_lookups["bus"]
        unit_bus = np.array([lookup[int(net[e].at[i, "bus"])] for e, i in self.units])
        btype = bus[:, BUS_TYPE]
        base_kv = bus[:, BASE_KV]
        nb = bus.shape[0]
        fb = branch[:, F_BUS].real.astype(np.int64)
        tb = branch[:, T_BUS].real.astype(np.int64)
        i_base_ka = base / (np.sqrt(3.0) * base_kv)  # kA per unit current
        br = net._pd2ppc_lookups["branch"]
        if "line" in br and len(net.line):
            a, b = br["line"]
            rows = np.arange(a, b)
            ln = net.line
            i_max = (ln["max_i_ka"] * ln["df"] * ln["parallel"]).to_numpy(dtype=float)
            lines = BranchLoading(rows, i_max / i_base_ka[fb[rows]], i_max / i_base_ka[tb[rows]])
        else:
            lines = BranchLoading(np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
        if "trafo" in br and len(net.trafo):
            a, b = br["trafo"]
            rows = np.arange(a, b)
            t = net.trafo
            par = (t["parallel"] * t.get("df", 1.0)).to_numpy(dtype=float)
            i_hv = t["sn_mva"].to_numpy() / (np.sqrt(3.0) * t["vn_hv_kv"].to_numpy()) * par
            i_lv = t["sn_mva"].to_numpy() / (np.sqrt(3.0) * t["vn_lv_kv"].to_numpy()) * par
            trafos = BranchLoading(rows, i_hv / i_base_ka[fb[rows]], i_lv / i_base_ka[tb[rows]])
        else:
            trafos = BranchLoading(np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
        out_bus = np.array([lookup[int(b)] for b in net.bus.index])
        yf = sp.csr_matrix(yf)
        yt = sp.csr_matrix(yt)
        rows = np.arange(fb.size)
        branch_y = np.column_stack([
            np.asarray(yf[rows, fb]).ravel(), np.asarray(yf[rows, tb]).ravel(),
            np.asarray(yt[rows, fb]).ravel(), np.asarray(yt[rows, tb]).ravel()])
        self._lin = Linearization(
            sp.csr_matrix(ybus), branch_y, fb, tb, v,
            np.zeros(nb, dtype=complex), btype == REF, btype == PV, unit_bus,
            1.0 / (base * 1e6), out_bus, lines, trafos)
        return self._lin

    @property
    def s_base(self) -> float:
        """Base power of pandapower's per-unit system (VA)."""
        return float(self.net._ppc["baseMVA"]) * 1e6 if self.net._ppc else 1e6


def make_engine(network: Any, engine: str = "power-grid-model", **options: Any) -> Any:
    """Build the engine named ``engine`` for ``network``.

    Parameters
    ----------
    network : GridNetwork or pandapowerNet
        The network.
    engine : {"power-grid-model", "pandapower"}
        Which engine.
    **options
        Passed to the engine's constructor.
    """
    if engine not in ("power-grid-model", "pandapower"):
        raise InvalidArgumentError(
            f"engine must be 'power-grid-model' or 'pandapower', got {engine!r}"
        )
    is_pp = type(network).__name__ == "pandapowerNet"
    if engine == "power-grid-model":
        if is_pp:
            from .pandapower_convert import from_pandapower

            network = from_pandapower(network)
        if not isinstance(network, GridNetwork):
            raise InvalidArgumentError(
                f"network must be a GridNetwork or a pandapower net, got {type(network).__name__}"
            )
        return PowerGridModelEngine(network, **options)
    if not is_pp:
        from .pandapower_convert import to_pandapower

        network = to_pandapower(network)
    return PandapowerEngine(network, **options)

