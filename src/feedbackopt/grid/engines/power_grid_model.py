"""The power-grid-model engine: a model built once, set-points updated per power flow.

:class:`PowerGridModelEngine` runs a :class:`~feedbackopt.grid.network.GridNetwork`
or a pandapower net (converted through power-grid-model-io, see
:mod:`feedbackopt.grid.engines._pgm_input`) on power-grid-model. The model is
built once; each power flow only updates the ``sym_gen`` set-points of the units.
The linearization is built from the same input arrays the engine solves
(:func:`~feedbackopt.grid.admittance.pgm_admittance`): what power-grid-model
models is what is differentiated. Buses and branches not connected to a source
are left out of the outputs and of the Jacobian, and :meth:`describe` says so.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..._validation import check_int, check_positive
from ...errors import InvalidArgumentError, PlantError, require_module
from ..admittance import pgm_admittance
from ..linearization import Branch3Loading, BranchLoading, JacobianPattern, Linearization
from ..network import GridNetwork
from ._pgm_input import PgmSpec, spec_from_grid_network, spec_from_pandapower
from .base import EngineDescription, PowerFlowResult, end_loadings, register_engine

__all__ = ["PowerGridModelEngine"]

FloatArray = NDArray[np.float64]


def _index(ids: np.ndarray, wanted: np.ndarray) -> NDArray[np.int64]:
    """Positions of the ids ``wanted`` in the id array ``ids``."""
    order = np.argsort(ids)
    return order[np.searchsorted(ids[order], wanted)].astype(np.int64)


def _fuse_linked(data: dict[Any, np.ndarray], ct: Any, live: NDArray[np.bool_],
                 v_min: FloatArray, v_max: FloatArray
                 ) -> tuple[NDArray[np.int64], tuple[FloatArray, FloatArray], NDArray[np.int64]]:
    """The output nodes when nodes joined by closed links count as one bus, as in pandapower.

    pandapower fuses the buses of a closed bus-bus switch into one bus of its power flow;
    power-grid-model-io converts such a switch into a ``link`` (a very small impedance:
    the two nodes' voltages differ by 1.6e-9 pu on CIGRE LV, 3.3e-8 pu on SimBench
    1-MV-rural). Of each group of energized
    nodes joined by links closed at both ends, the first in input order is the output
    (pandapower's choice), with the tightest band of the group.

    Returns
    -------
    out_node : ndarray of int
        Output node positions, in input order.
    band : tuple of ndarray
        ``(v_min, v_max)`` of each output node.
    fused : ndarray of int
        The energized nodes left out because they are fused into an output node.
    """
    from scipy.sparse.csgraph import connected_components

    n = live.size
    node = data[ct.node]
    link = data.get(ct.link)
    rep = np.arange(n)
    if link is not None and len(link):
        closed = (link["from_status"] == 1) & (link["to_status"] == 1)
        f = _index(node["id"], link["from_node"][closed])
        t = _index(node["id"], link["to_node"][closed])
        graph = sp.csr_matrix((np.ones(f.size), (f, t)), shape=(n, n))
        _, label = connected_components(graph, directed=False)
        first = np.full(label.max() + 1, n, dtype=np.int64)
        np.minimum.at(first, label, np.arange(n))
        rep = first[label]
    out = np.flatnonzero(live & (rep == np.arange(n)))
    lo = np.asarray(v_min, dtype=float).copy()
    hi = np.asarray(v_max, dtype=float).copy()
    np.maximum.at(lo, rep, lo.copy())
    np.minimum.at(hi, rep, hi.copy())
    fused = np.flatnonzero(live & (rep != np.arange(n)))
    return out.astype(np.int64), (lo[out], hi[out]), fused.astype(np.int64)


@register_engine("power-grid-model")
class PowerGridModelEngine:
    """A network on power-grid-model, built once and updated per power flow.

    Parameters
    ----------
    network : GridNetwork or pandapowerNet
        The network. A :class:`GridNetwork`'s ``generators`` are the units; a
        pandapower net is converted through power-grid-model-io and its units are
        ``units`` (default: :func:`~feedbackopt.grid.pandapower_convert.pandapower_units`).
    units : list of (element, index), optional
        Controllable ``sgen`` / ``storage`` elements of a pandapower net.
    tolerance : float
        Newton-Raphson tolerance on the voltage (pu).
    max_iterations : int
        Newton-Raphson iteration limit.
    transformer_loading : {"engine", "current"}, optional
        "engine": power-grid-model's own transformer loading ``max(s_from, s_to) / sn``;
        "current": ``max(i_from / i_rated,from, i_to / i_rated,to)`` with
        ``i_rated = sn / (sqrt(3) u)`` on each side (pandapower's definition; the same
        per winding for three-winding transformers). Default: "current" for a
        pandapower net (its limits mean pandapower's loading), "engine" otherwise.

    Notes
    -----
    power-grid-model reports a line's loading as ``max(i_from, i_to) / i_n``; the
    sensitivities differentiate exactly what is reported. An ``ext_grid`` of a
    pandapower net is a source of short-circuit power
    :data:`~feedbackopt.grid.engines._pgm_input.IDEAL_SOURCE_SK` (pandapower's is ideal).
    """

    name = "power-grid-model"
    n_units: int
    n_power_flows: int

    def __init__(self, network: Any, *, units: list[tuple[str, int]] | None = None,
                 tolerance: float = 1e-8, max_iterations: int = 30,
                 transformer_loading: str | None = None) -> None:
        is_pp = type(network).__name__ == "pandapowerNet"
        if transformer_loading is None:
            transformer_loading = "current" if is_pp else "engine"
        if transformer_loading not in ("engine", "current"):
            raise InvalidArgumentError(
                f"transformer_loading must be 'engine' or 'current', got {transformer_loading!r}"
            )
        if is_pp:
            spec = spec_from_pandapower(network, units)
        elif isinstance(network, GridNetwork):
            if units is not None:
                raise InvalidArgumentError(
                    "units: only for a pandapower net (a GridNetwork's units are its generators)"
                )
            if network.n_generators == 0:
                raise InvalidArgumentError("the network has no controllable generators")
            spec = spec_from_grid_network(network)
        else:
            raise InvalidArgumentError(
                f"network must be a GridNetwork or a pandapower net, got {type(network).__name__}"
            )
        self.transformer_loading = transformer_loading
        self.tolerance = check_positive(tolerance, "tolerance")
        self.max_iterations = check_int(max_iterations, "max_iterations")
        self.network = spec.network
        # a GridNetwork's generators and units given by hand must all be live
        self._setup(spec, explicit=units is not None or not is_pp)

    @classmethod
    def from_network(cls, network: Any, **options: Any) -> PowerGridModelEngine:
        """Build the engine for a :class:`GridNetwork` or a pandapower net.

        Parameters
        ----------
        network : GridNetwork or pandapowerNet
            The network.
        **options
            Keyword options of the constructor.

        Returns
        -------
        PowerGridModelEngine
        """
        return cls(network, **options)

    # -- construction ------------------------------------------------------------------------
    def _setup(self, spec: PgmSpec, *, explicit: bool = True) -> None:
        pgm: Any = require_module("power_grid_model", "grid")
        self._pgm = pgm
        ct = pgm.ComponentType
        self._ct = ct
        data = spec.data
        self._input = data
        self._spec = spec
        adm = pgm_admittance(data)
        self._adm = adm
        self.admittance = adm.model
        node = data[ct.node]
        live = adm.energized
        gens = data[ct.sym_gen]
        unit_pos = _index(gens["id"], spec.unit_ids)
        bus_new = np.full(len(node), -1, dtype=np.int64)
        real = adm.bus >= 0
        bus_new[adm.bus[real]] = np.flatnonzero(real)
        unit_node = _index(node["id"], gens["node"][unit_pos])
        dead = ~live[unit_node]
        if dead.any() and explicit:
            k = int(np.flatnonzero(dead)[0])
            raise InvalidArgumentError(
                f"unit {k} sits on bus {spec.node_labels[unit_node[k]]}, which is not connected "
                "to any source (isolated by open switches or out-of-service elements)"
            )
        if dead.any():  # default units of a pandapower net: left out, as on pandapower
            for j in np.flatnonzero(dead):
                spec.notes.append(f"{spec.units['element'].iloc[j]} {spec.units['index'].iloc[j]} "
                                  f"is on the isolated bus {spec.node_labels[unit_node[j]]}: "
                                  "not controlled")
            if dead.all():
                raise InvalidArgumentError(
                    "the pandapower net has no controllable unit (" + "; ".join(spec.notes)
                    + "); add an sgen or pass units=[('sgen', i), ...]")
            spec.unit_ids = spec.unit_ids[~dead]
            spec.units = spec.units[~dead].reset_index(drop=True)
            unit_pos, unit_node = unit_pos[~dead], unit_node[~dead]
        self.n_units = int(unit_pos.size)
        self._unit_bus = bus_new[unit_node]
        self._update = pgm.initialize_array(pgm.DatasetType.update, ct.sym_gen, self.n_units)
        self._update["id"] = spec.unit_ids
        self._model = pgm.PowerGridModel(data)
        # outputs: energized nodes (one per group fused by links) and branches only
        self._out_node, self._v_band, fused = _fuse_linked(data, ct, live, spec.v_min, spec.v_max)
        self._out_bus = bus_new[self._out_node]
        self._out_line = np.flatnonzero(adm.line_rows >= 0)
        self._out_trafo = np.flatnonzero(adm.transformer_rows >= 0)
        self._out_t3 = np.flatnonzero((adm.three_winding_rows >= 0).any(axis=1)) \
            if adm.three_winding_rows.size else np.zeros(0, np.int64)
        types = {ct.node, ct.line, ct.source, ct.link, ct.transformer,
                 ct.three_winding_transformer}
        self._output_types = {t for t in types if t in data and len(data[t])}
        self._notes = list(spec.notes)
        self._note_dead(spec, live)
        if fused.size:
            labels = [spec.node_labels[i] for i in fused[:8]]
            more = f", ... ({fused.size} in all)" if fused.size > 8 else ""
            self._notes.append(
                f"{fused.size} buses fused into another by closed bus-bus switches (links, "
                f"whose tiny impedance is all that sets their voltages apart; the tighter "
                f"band), not repeated in the outputs: "
                f"{', '.join(labels)}{more}")
        self._build_loadings(spec)
        n = adm.model.ybus.shape[0]
        self._ybus = sp.csr_matrix(adm.model.ybus)
        self._pattern = JacobianPattern(self._ybus, np.zeros(n, dtype=bool), np.zeros(n, dtype=bool))
        self._vdep = self._voltage_dependent()
        self._v: np.ndarray | None = None
        self.n_power_flows = 0

    def _note_dead(self, spec: PgmSpec, live: NDArray[np.bool_]) -> None:
        dead = np.flatnonzero(~live)
        if dead.size:
            labels = [spec.node_labels[i] for i in dead[:8]]
            more = f", ... ({dead.size} in all)" if dead.size > 8 else ""
            self._notes.append(
                f"{dead.size} buses not connected to any source are left out of the outputs and "
                f"the Jacobian: {', '.join(labels)}{more}")
        adm = self._adm
        t3_rows = adm.three_winding_rows
        for name, rows, labels in (
                ("lines", adm.line_rows, spec.line_labels),
                ("transformers", adm.transformer_rows, spec.transformer_labels),
                ("three-winding transformers",
                 np.where((t3_rows >= 0).any(axis=1), 0, -1) if t3_rows.size else t3_rows[:, 0],
                 spec.three_winding_labels)):
            off = np.flatnonzero(rows < 0)
            if off.size:
                self._notes.append(
                    f"{off.size} {name} out of service or de-energized are left out of the "
                    f"outputs: {', '.join(labels[i] for i in off[:8])}"
                    + (f", ... ({off.size} in all)" if off.size > 8 else ""))

    def _build_loadings(self, spec: PgmSpec) -> None:
        adm = self._adm
        model = adm.model
        ib = model.i_base
        ct = self._ct
        data = self._input
        line = data.get(ct.line)
        if line is not None and len(line):
            rows = adm.line_rows[self._out_line]
            i_n = line["i_n"][self._out_line].astype(float)
            self._lines = BranchLoading(rows, i_n / ib[model.from_bus[rows]],
                                        i_n / ib[model.to_bus[rows]], "current")
        else:
            self._lines = BranchLoading(np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
        tr = data.get(ct.transformer)
        current = self.transformer_loading == "current"
        if tr is not None and len(tr):
            sel = self._out_trafo
            rows = adm.transformer_rows[sel]
            sn = tr["sn"][sel].astype(float)
            if current:
                self._i_rated = (sn / (np.sqrt(3.0) * tr["u1"][sel]), sn / (np.sqrt(3.0) * tr["u2"][sel]))
                self._trafos = BranchLoading(rows, self._i_rated[0] / ib[model.from_bus[rows]],
                                             self._i_rated[1] / ib[model.to_bus[rows]], "current")
            else:
                self._trafos = BranchLoading(rows, sn / model.s_base, sn / model.s_base, "power")
        else:
            self._trafos = BranchLoading(np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
        t3 = data.get(ct.three_winding_transformer)
        self._trafos3: Branch3Loading | None = None
        if t3 is not None and len(t3):
            sel = self._out_t3
            rows = adm.three_winding_rows[sel]
            sn = np.column_stack([t3[f"sn_{k}"][sel] for k in (1, 2, 3)]).astype(float)
            u = np.column_stack([t3[f"u{k}"][sel] for k in (1, 2, 3)]).astype(float)
            if current:
                self._i3_rated = sn / (np.sqrt(3.0) * u)
            # a winding switched off: its branch row is -1, give it an unreachable rating
            safe = np.where(rows >= 0, rows, 0)
            base = ib[model.from_bus[safe]]
            rating = (self._i3_rated / base) if current else sn / model.s_base
            rating = np.where(rows >= 0, rating, np.inf)
            self._trafos3 = Branch3Loading(safe, rating, "current" if current else "power")

    def _voltage_dependent(self) -> list[tuple[Any, NDArray[np.int64], float]]:
        """In-service constant-impedance / constant-current loads and gens: (component, rows, sign)."""
        ct = self._ct
        parts = []
        for comp, sign in ((ct.sym_load, -1.0), (ct.sym_gen, 1.0)):
            arr = self._input.get(comp)
            if arr is None or len(arr) == 0:
                continue
            sel = np.flatnonzero((arr["type"] != 0) & (arr["status"] == 1)
                                 & ((arr["p_specified"] != 0) | (arr["q_specified"] != 0)))
            if sel.size:
                parts.append((comp, sel, sign))
        return parts

    # -- the engine contract ------------------------------------------------------------------
    def describe(self) -> EngineDescription:
        """Outputs, limits, units and notes (see :class:`EngineDescription`).

        Returns
        -------
        EngineDescription
        """
        s = self._spec
        nodes, lines, trafos, t3 = self._out_node, self._out_line, self._out_trafo, self._out_t3
        return EngineDescription(
            network=s.network, n_buses=int(nodes.size), n_lines=int(lines.size),
            n_transformers=int(trafos.size + t3.size), units=s.units.copy(),
            v_min=self._v_band[0], v_max=self._v_band[1],
            line_max_loading=s.line_max_loading[lines],
            transformer_max_loading=np.concatenate([s.transformer_max_loading[trafos],
                                                    s.three_winding_max_loading[t3]]),
            bus_labels=[s.node_labels[i] for i in nodes],
            line_labels=[s.line_labels[i] for i in lines],
            transformer_labels=[s.transformer_labels[i] for i in trafos]
            + [s.three_winding_labels[i] for i in t3],
            notes=tuple(self._notes))

    def set_loads(self, p: FloatArray, q: FloatArray) -> None:
        """Change the uncontrolled loads (W, var), e.g. along a day profile.

        Parameters
        ----------
        p, q : ndarray (n_loads,)
            One value per load of the network (``GridNetwork.loads`` or ``net.load``,
            in order; a pandapower load's ``scaling`` and constant-impedance /
            constant-current shares apply as in pandapower).
        """
        pgm = self._pgm
        ct = self._ct
        spec = self._spec
        p = np.asarray(p, dtype=float)
        q = np.asarray(q, dtype=float)
        ids = spec.load_ids
        if p.shape != (ids.shape[0],) or q.shape != (ids.shape[0],):
            raise InvalidArgumentError(
                f"set_loads: p and q must have shape ({ids.shape[0]},), got {p.shape} and {q.shape}"
            )
        upd = pgm.initialize_array(pgm.DatasetType.update, ct.sym_load, ids.size)
        upd["id"] = ids.ravel()
        upd["p_specified"] = (p[:, None] * spec.load_fraction[:, :, 0]).ravel()
        upd["q_specified"] = (q[:, None] * spec.load_fraction[:, :, 1]).ravel()
        self._model.update(update_data={ct.sym_load: upd})
        loads = self._input[ct.sym_load]
        k = _index(loads["id"], upd["id"])
        loads["p_specified"][k] = upd["p_specified"]
        loads["q_specified"][k] = upd["q_specified"]

    def solve(self, p: FloatArray, q: FloatArray) -> PowerFlowResult:
        """Run one power flow with unit set-points ``p`` (W) and ``q`` (var).

        Parameters
        ----------
        p, q : ndarray (n_units,)
            Active and reactive injection of each unit.

        Returns
        -------
        PowerFlowResult

        Raises
        ------
        PlantError
            If the power flow does not converge.
        """
        from power_grid_model.errors import PowerGridError

        ct = self._ct
        self._update["p_specified"] = p
        self._update["q_specified"] = q
        self._model.update(update_data={ct.sym_gen: self._update})
        self.n_power_flows += 1
        try:
            out = self._model.calculate_power_flow(
                error_tolerance=self.tolerance, max_iterations=self.max_iterations,
                output_component_types=self._output_types)
        except PowerGridError as exc:
            self._v = None
            raise PlantError(f"power-grid-model power flow failed: {exc}") from exc
        node = out[ct.node]
        adm = self._adm
        real = adm.bus >= 0
        v = np.zeros(adm.bus.size, dtype=complex)
        vn = node["u_pu"] * np.exp(1j * node["u_angle"])
        v[real] = vn[adm.bus[real]]
        if not real.all():  # star points of three-winding transformers
            v[~real] = self._star_voltages(v)
        self._v = v
        self._last = out
        return self._result(out)

    def _star_voltages(self, v: np.ndarray) -> np.ndarray:
        """Star-point voltages of the three-winding transformers, from Kirchhoff's law there.

        No current leaves a star point: ``sum_k (y_tf,k V_k + y_tt,k V_star) = 0``.
        """
        model = self._adm.model
        star = np.flatnonzero(self._adm.bus < 0)
        rows = self._adm.three_winding_rows[-1 - self._adm.bus[star]]
        num = np.zeros(star.size, dtype=complex)
        den = np.zeros(star.size, dtype=complex)
        for j in range(3):
            r = rows[:, j]
            ok = r >= 0
            y = model.branch_y[r[ok]]
            num[ok] += y[:, 2] * v[model.from_bus[r[ok]]]
            den[ok] += y[:, 3]
        return -num / np.where(den != 0, den, 1.0)

    def _result(self, out: dict[Any, np.ndarray]) -> PowerFlowResult:
        ct = self._ct
        node = out[ct.node]
        losses = 0.0
        for comp in (ct.line, ct.link, ct.transformer):
            if comp in out:
                losses += float(np.sum(out[comp]["p_from"] + out[comp]["p_to"]))
        line_loading = out[ct.line]["loading"][self._out_line].astype(float) \
            if ct.line in out else np.zeros(0)
        ends = (end_loadings(line_loading, out[ct.line]["i_from"][self._out_line].astype(float),
                             out[ct.line]["i_to"][self._out_line].astype(float))
                if ct.line in out else (np.zeros(0), np.zeros(0)))
        t_loading = [np.zeros(0)]
        if ct.transformer in out:
            tr = out[ct.transformer][self._out_trafo]
            if self.transformer_loading == "engine":
                t_loading.append(tr["loading"].astype(float))
            else:
                t_loading.append(np.maximum(tr["i_from"] / self._i_rated[0],
                                            tr["i_to"] / self._i_rated[1]).astype(float))
        if ct.three_winding_transformer in out:
            t3 = out[ct.three_winding_transformer]
            losses += float(np.sum(t3["p_1"] + t3["p_2"] + t3["p_3"]))
            t3 = t3[self._out_t3]
            if self.transformer_loading == "engine":
                t_loading.append(t3["loading"].astype(float))
            else:
                i = np.column_stack([t3["i_1"], t3["i_2"], t3["i_3"]])
                t_loading.append(np.max(i / self._i3_rated, axis=1).astype(float))
        src = out[ct.source]
        return PowerFlowResult(node["u_pu"][self._out_node].astype(float), line_loading,
                               np.concatenate(t_loading), losses,
                               complex(float(src["p"].sum()), float(src["q"].sum())), *ends)

    def _load_dvm(self, v: np.ndarray) -> np.ndarray | None:
        """``d S_load / d|V|`` of the constant-impedance and constant-current loads and gens."""
        if not self._vdep:
            return None
        node_id = self._input[self._ct.node]["id"]
        adm = self._adm
        bus_new = np.full(node_id.size, -1, dtype=np.int64)
        real = adm.bus >= 0
        bus_new[adm.bus[real]] = np.flatnonzero(real)
        out = np.zeros(v.size, dtype=complex)
        vm = np.abs(v)
        for comp, sel, sign in self._vdep:  # sign: -1 load, +1 generation
            arr = self._input[comp][sel]
            b = bus_new[_index(node_id, arr["node"])]
            ok = b >= 0
            s = sign * (arr["p_specified"] + 1j * arr["q_specified"])[ok] / adm.model.s_base
            bb = b[ok]
            factor = np.where(arr["type"][ok] == 1, 2.0 * vm[bb], 1.0)  # |V|^2 or |V|
            np.add.at(out, bb, -s * factor)  # a load draws S |V|^k: d/d|V| of -S_inj
        return out

    def linearization(self) -> Linearization:
        """The :class:`Linearization` of the last solved power flow.

        Returns
        -------
        Linearization

        Raises
        ------
        PlantError
            If no power flow has been solved (or the last one failed).
        """
        if self._v is None:
            raise PlantError("no solved power flow to linearize")
        adm = self._adm.model
        n = self._v.size
        return Linearization(
            self._ybus, adm.branch_y, adm.from_bus, adm.to_bus, self._v, adm.source_current,
            np.zeros(n, dtype=bool), np.zeros(n, dtype=bool), self._unit_bus, 1.0 / adm.s_base,
            self._out_bus, self._lines, self._trafos, self._pattern, adm.source_bus,
            adm.source_admittance, load_dvm=self._load_dvm(self._v),
            transformers3=self._trafos3)

    @property
    def s_base(self) -> float:
        """Base power of the per-unit system (VA)."""
        return float(self._adm.model.s_base)

