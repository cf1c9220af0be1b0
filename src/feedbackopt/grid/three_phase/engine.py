"""Three-phase engines: power-grid-model's asymmetric power flow, and pandapower's runpp_3ph.

:class:`PgmThreePhaseEngine` builds the power-grid-model model once and per power flow
updates the ``asym_gen`` set-points of the units
(``calculate_power_flow(symmetric=False)``); its linearization is built from the same
input arrays it solves (:func:`feedbackopt.grid.three_phase.admittance.pgm_three_phase_admittance`).
:class:`PandapowerThreePhaseEngine` runs pandapower's ``runpp_3ph`` on the net itself,
the second engine and the parity check (it is slow: tens of seconds on the IEEE
European LV feeder); its sensitivities are those of the power-grid-model model of
the same net at pandapower's solution.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..._validation import check_int, check_positive
from ...errors import InvalidArgumentError, PlantError, require_module
from .admittance import pgm_three_phase_admittance
from .linearization import JacobianStructure, OutputMap, ThreePhaseLinearization, vuf
from .spec import ThreePhaseSpec, check_zero_sequence, three_phase_spec

__all__ = ["PandapowerThreePhaseEngine", "PgmThreePhaseEngine", "ThreePhaseResult",
           "THREE_PHASE_ENGINES", "make_three_phase_engine"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ThreePhaseResult:
    """What one unbalanced power flow reports.

    Attributes
    ----------
    vm_pu : ndarray (n_buses, 3)
        Phase-to-neutral voltage magnitudes (pu of ``u_rated / sqrt(3)``).
    va_rad : ndarray (n_buses, 3)
        Phase angles (rad).
    line_loading, transformer_loading : ndarray (k, 3)
        Per-phase loading ``max(|I_from|, |I_to|)`` over the rated current (1.0 = 100 %).
    vuf : ndarray (n_buses,)
        Voltage-unbalance factor ``|V_2| / |V_1|`` (0.02 = 2 %).
    """

    vm_pu: FloatArray
    va_rad: FloatArray
    line_loading: FloatArray
    transformer_loading: FloatArray
    vuf: FloatArray

    def outputs(self) -> FloatArray:
        """The plant's output vector ``[vm (bus-major), lines, transformers, VUF]``."""
        return np.concatenate([self.vm_pu.ravel(), self.line_loading.ravel(),
                               self.transformer_loading.ravel(), self.vuf])


def _index(ids: np.ndarray, wanted: np.ndarray) -> NDArray[np.int64]:
    order = np.argsort(ids)
    return order[np.searchsorted(ids[order], wanted)].astype(np.int64)


class PgmThreePhaseEngine:
    """A pandapower net on power-grid-model's asymmetric power flow.

    Parameters
    ----------
    net : pandapowerNet
        The net (see :func:`feedbackopt.grid.three_phase.spec.three_phase_spec` for what is converted and checked).
    units : list of tuple, optional
        The controlled units, ``(element, index)`` or ``(element, index, phases)``.
    tolerance : float
        Newton-Raphson tolerance on the voltage (pu).
    max_iterations : int
        Newton-Raphson iteration limit.
    """

    name = "power-grid-model"

    def __init__(self, net: Any, *, units: list[Any] | None = None, tolerance: float = 1e-8,
                 max_iterations: int = 30) -> None:
        if type(net).__name__ != "pandapowerNet":
            raise InvalidArgumentError(
                f"the three-phase plant needs a pandapower net with zero-sequence data, got "
                f"{type(net).__name__}; the peer's JSON and Excel networks are balanced "
                "(phases=1)")
        pgm: Any = require_module("power_grid_model", "grid")
        self._pgm = pgm
        self._ct = pgm.ComponentType
        self.tolerance = check_positive(tolerance, "tolerance")
        self.max_iterations = check_int(max_iterations, "max_iterations")
        spec = three_phase_spec(net, units)
        self.spec = spec
        self.network = net
        self._setup(spec)

    def _setup(self, spec: ThreePhaseSpec) -> None:
        pgm, ct = self._pgm, self._ct
        data = spec.data
        adm = pgm_three_phase_admittance(data, frequency=float(getattr(spec.network, "f_hz", 50.0)))
        self.admittance = adm
        node = data[ct.node]
        gens = data[ct.asym_gen]
        gen_node = _index(node["id"], gens["node"][_index(gens["id"], spec.gen_ids)])
        bus_of_node = np.full(len(node), -1, dtype=np.int64)
        bus_of_node[adm.bus] = np.arange(adm.bus.size)
        self._unit_bus = bus_of_node[gen_node]
        dead = np.flatnonzero(self._unit_bus < 0)
        if dead.size:
            k = int(dead[0])
            raise InvalidArgumentError(
                f"unit {k} sits on bus {spec.node_labels[gen_node[k]]}, which is not connected "
                "to any source")
        self.n_units = int(spec.channel_gen.size)
        self._update = pgm.initialize_array(pgm.DatasetType.update, ct.asym_gen, spec.gen_ids.size)
        self._update["id"] = spec.gen_ids
        self._model = pgm.PowerGridModel(data)
        line = data.get(ct.line)
        self._out_line = np.flatnonzero(adm.line_rows >= 0)
        self._out_trafo = np.flatnonzero(adm.transformer_rows >= 0)
        ib = adm.i_base
        line_rows = adm.line_rows[self._out_line]
        i_n = line["i_n"][self._out_line].astype(float) if line is not None else np.zeros(0)
        tr = data.get(ct.transformer)
        t_rows = adm.transformer_rows[self._out_trafo]
        if tr is not None and len(tr):
            sel = self._out_trafo
            self._i_rated = np.column_stack([tr["sn"][sel] / (np.sqrt(3.0) * tr["u1"][sel]),
                                             tr["sn"][sel] / (np.sqrt(3.0) * tr["u2"][sel])])
            t_rating = self._i_rated / np.column_stack([ib[adm.from_bus[t_rows]],
                                                        ib[adm.to_bus[t_rows]]])
        else:
            self._i_rated = np.zeros((0, 2))
            t_rating = np.zeros((0, 2))
        self._i_n = i_n
        self.outputs = OutputMap(np.arange(adm.bus.size, dtype=np.int64), line_rows,
                                 i_n / ib[adm.from_bus[line_rows]], t_rows, t_rating)
        self._out_types = {ct.node, ct.line, ct.transformer}
        self._out_types &= {k for k, v in data.items() if len(v)}
        self._v: np.ndarray | None = None
        self.structure = JacobianStructure(adm, self.outputs)
        self._notes = list(spec.notes)
        off = np.flatnonzero(~adm.energized)
        if off.size:
            self._notes.append(f"{off.size} buses not connected to any source are left out")
        self.n_power_flows = 0

    # -- contract -------------------------------------------------------------------------
    @property
    def notes(self) -> list[str]:
        """What the engine converted differently or left out."""
        return list(self._notes)

    @property
    def bus_labels(self) -> list[str]:
        """Labels of the output buses."""
        return [self.spec.node_labels[i] for i in self.admittance.bus]

    @property
    def line_labels(self) -> list[str]:
        """Labels of the output lines."""
        return [self.spec.line_labels[i] for i in self._out_line]

    @property
    def transformer_labels(self) -> list[str]:
        """Labels of the output transformers."""
        return [self.spec.transformer_labels[i] for i in self._out_trafo]

    def limits(self) -> dict[str, FloatArray]:
        """Voltage band per output bus and loading limits per output line / transformer."""
        s = self.spec
        b = self.admittance.bus
        return {"v_min": s.v_min[b], "v_max": s.v_max[b],
                "line_max_loading": s.line_max_loading[self._out_line],
                "transformer_max_loading": s.transformer_max_loading[self._out_trafo]}

    def _phase_setpoints(self, p: FloatArray, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Channel set-points (W, var) -> per-phase ``(n_gens, 3)`` of the units."""
        s = self.spec
        ng = s.gen_ids.size
        pp_ = np.zeros((ng, 3))
        qq = np.zeros((ng, 3))
        np.add.at(pp_, s.channel_gen, p[:, None] * s.channel_weight)
        np.add.at(qq, s.channel_gen, q[:, None] * s.channel_weight)
        return pp_, qq

    def solve(self, p: FloatArray, q: FloatArray) -> ThreePhaseResult:
        """One unbalanced power flow at channel set-points ``p`` (W), ``q`` (var).

        Raises
        ------
        PlantError
            If the power flow does not converge.
        """
        from power_grid_model.errors import PowerGridError

        pp_, qq = self._phase_setpoints(p, q)
        self._update["p_specified"] = pp_
        self._update["q_specified"] = qq
        self._model.update(update_data={self._ct.asym_gen: self._update})
        self.n_power_flows += 1
        try:
            out = self._model.calculate_power_flow(
                symmetric=False, error_tolerance=self.tolerance,
                max_iterations=self.max_iterations, output_component_types=self._out_types)
        except PowerGridError as exc:
            self._v = None
            raise PlantError(f"power-grid-model unbalanced power flow failed: {exc}") from exc
        ct = self._ct
        node = out[ct.node][self.admittance.bus]
        vm, va = node["u_pu"].astype(float), node["u_angle"].astype(float)
        v = vm * np.exp(1j * va)
        self._v = v.ravel()
        lines = np.zeros((0, 3))
        if ct.line in out:
            ln = out[ct.line][self._out_line]
            lines = np.maximum(ln["i_from"], ln["i_to"]) / self._i_n[:, None]
        trafos = np.zeros((0, 3))
        if ct.transformer in out and self._out_trafo.size:
            tr = out[ct.transformer][self._out_trafo]
            trafos = np.maximum(tr["i_from"] / self._i_rated[:, :1], tr["i_to"] / self._i_rated[:, 1:])
        return ThreePhaseResult(vm, va, lines.astype(float), trafos.astype(float), vuf(v))

    def set_loads(self, p: FloatArray, q: FloatArray) -> None:
        """Set the per-phase P (W) and Q (var) of ``net.asymmetric_load`` (``(n, 3)`` each)."""
        s = self.spec
        p = np.asarray(p, dtype=float)
        q = np.asarray(q, dtype=float)
        n = s.asym_load_ids.size
        if p.shape != (n, 3) or q.shape != (n, 3):
            raise InvalidArgumentError(
                f"set_loads: p and q must have shape ({n}, 3) (net.asymmetric_load per phase), "
                f"got {p.shape} and {q.shape}")
        pgm, ct = self._pgm, self._ct
        upd = pgm.initialize_array(pgm.DatasetType.update, ct.asym_load, n)
        upd["id"] = s.asym_load_ids
        upd["p_specified"] = p
        upd["q_specified"] = q
        self._model.update(update_data={ct.asym_load: upd})
        loads = s.data[ct.asym_load]
        k = _index(loads["id"], s.asym_load_ids)
        loads["p_specified"][k] = p
        loads["q_specified"][k] = q

    def _load_dvm(self) -> np.ndarray | None:
        """``d S_spec / d|V|`` of constant-impedance / constant-current loads and gens."""
        assert self._v is not None
        ct, data = self._ct, self.spec.data
        node_id = data[ct.node]["id"]
        bus_of_node = np.full(node_id.size, -1, dtype=np.int64)
        bus_of_node[self.admittance.bus] = np.arange(self.admittance.bus.size)
        out = np.zeros(self._v.size, dtype=complex)
        vm = np.abs(self._v)
        found = False
        for comp, sign, per_phase in ((ct.sym_load, -1.0, False), (ct.sym_gen, 1.0, False),
                                      (ct.asym_load, -1.0, True), (ct.asym_gen, 1.0, True)):
            arr = data.get(comp)
            if arr is None or not len(arr):
                continue
            sel = np.flatnonzero((arr["type"] != 0) & (arr["status"] == 1))
            if not sel.size:
                continue
            a = arr[sel]
            b = bus_of_node[_index(node_id, a["node"])]
            ok = b >= 0
            s_ph = (a["p_specified"] + 1j * a["q_specified"])[ok]
            s_ph = s_ph if per_phase else np.repeat((s_ph / 3.0)[:, None], 3, axis=1)
            s_ph = sign * s_ph / (1e6 / 3.0)
            pn = 3 * b[ok][:, None] + np.arange(3)[None, :]
            k = np.where(a["type"][ok] == 1, 2.0, 1.0)[:, None]  # impedance |V|^2, current |V|
            np.add.at(out, pn, s_ph * k * vm[pn] ** (k - 1.0))
            found = True
        return out if found else None

    def linearization(self, *, input_scale: float = 1.0) -> ThreePhaseLinearization:
        """The sensitivities at the last solved power flow (:class:`ThreePhaseLinearization`).

        Raises
        ------
        PlantError
            If no power flow has been solved (or the last one failed).
        """
        if self._v is None:
            raise PlantError("no solved unbalanced power flow to linearize")
        s = self.spec
        return ThreePhaseLinearization(self.admittance, self._v, self._unit_bus, s.channel_gen,
                                       s.channel_weight, self.outputs, input_scale=input_scale,
                                       load_dvm=self._load_dvm(), structure=self.structure)


class PandapowerThreePhaseEngine:
    """A pandapower net on pandapower's ``runpp_3ph``, the second engine and parity check.

    Parameters
    ----------
    net : pandapowerNet
        The net (a deep copy is solved; the set-points are written to its
        ``asymmetric_sgen`` / ``sgen`` rows).
    units : list of tuple, optional
        As for :class:`PgmThreePhaseEngine` (per-phase control of a balanced ``sgen`` is
        not expressible in pandapower and is refused).
    tolerance : float
        ``tolerance_mva`` of ``runpp_3ph``.
    max_iterations : int
        Iteration limit.
    numba : bool
        Passed to ``runpp_3ph`` (its first call with numba compiles for seconds).

    Notes
    -----
    The sensitivities are those of the power-grid-model model of the same net
    (:class:`PgmThreePhaseEngine`'s admittance) at pandapower's solution.
    """

    name = "pandapower"

    def __init__(self, net: Any, *, units: list[Any] | None = None, tolerance: float = 1e-9,
                 max_iterations: int = 30, numba: bool = True) -> None:
        import copy

        require_module("pandapower", "grid")
        check_zero_sequence(net, "pandapower")
        self._model_engine = PgmThreePhaseEngine(net, units=units)
        self.spec = self._model_engine.spec
        if any(len(p) == 1 for p, e in zip(self.spec.units["phase"], self.spec.units["element"],
                                           strict=True) if e == "sgen"):
            raise InvalidArgumentError(
                "per-phase control of a balanced sgen cannot be written to pandapower (its "
                "sgen is balanced); use an asymmetric_sgen or engine='power-grid-model'")
        self.net = copy.deepcopy(net)
        self._sgen_as_asym = _sgens_as_asymmetric(self.net)
        self.tolerance = check_positive(tolerance, "tolerance")
        self.max_iterations = check_int(max_iterations, "max_iterations")
        self.numba = bool(numba)
        self.n_units = self._model_engine.n_units
        self.outputs = self._model_engine.outputs
        self.n_power_flows = 0
        self._v: np.ndarray | None = None

    notes = property(lambda self: self._model_engine.notes
                     + ["sensitivities from the power-grid-model model of the same net"])
    bus_labels = property(lambda self: self._model_engine.bus_labels)
    line_labels = property(lambda self: self._model_engine.line_labels)
    transformer_labels = property(lambda self: self._model_engine.transformer_labels)

    def limits(self) -> dict[str, FloatArray]:
        """As :meth:`PgmThreePhaseEngine.limits`."""
        return self._model_engine.limits()

    def solve(self, p: FloatArray, q: FloatArray) -> ThreePhaseResult:
        """One ``runpp_3ph`` at channel set-points ``p`` (W), ``q`` (var).

        Raises
        ------
        PlantError
            If the power flow does not converge.
        """
        import pandapower as pp

        net, s = self.net, self.spec
        pp_, qq = self._model_engine._phase_setpoints(p, q)
        first = {int(g): c for c, g in reversed(list(enumerate(s.channel_gen)))}
        for g, c in first.items():
            element, idx = s.units["element"].iloc[c], s.units["index"].iloc[c]
            if element == "sgen":
                idx = self._sgen_as_asym[idx]  # written as the asymmetric_sgen standing for it
            for j, letter in enumerate("abc"):
                net.asymmetric_sgen.loc[idx, [f"p_{letter}_mw", f"q_{letter}_mvar"]] = \
                    [pp_[g, j] / 1e6, qq[g, j] / 1e6]
            net.asymmetric_sgen.loc[idx, "scaling"] = 1.0
        self.n_power_flows += 1
        try:
            pp.runpp_3ph(net, tolerance_mva=self.tolerance, max_iteration=self.max_iterations,
                         numba=self.numba)
        except Exception as exc:  # pandapower raises its own and numpy errors
            self._v = None
            raise PlantError(f"pandapower runpp_3ph failed: {type(exc).__name__}: {exc}") from exc
        return self._result()

    def _result(self) -> ThreePhaseResult:
        net = self.net
        buses = [int(b) for b in self.bus_labels]
        rb = net.res_bus_3ph.loc[buses]
        vm = rb[["vm_a_pu", "vm_b_pu", "vm_c_pu"]].to_numpy(float)
        va = np.radians(rb[["va_a_degree", "va_b_degree", "va_c_degree"]].to_numpy(float))
        v = vm * np.exp(1j * va)
        self._v = v.ravel()
        lines = [int(i) for i in self.line_labels]
        rl = net.res_line_3ph.loc[lines]
        ln = net.line.loc[lines]
        i_max = (ln["max_i_ka"] * ln["df"] * ln["parallel"]).to_numpy(float)[:, None]
        line_loading = np.column_stack([np.maximum(rl[f"i_{c}_from_ka"], rl[f"i_{c}_to_ka"])
                                        for c in "abc"]) / i_max
        trafos = [int(i) for i in self.transformer_labels]
        rt = net.res_trafo_3ph.loc[trafos]
        tr = net.trafo.loc[trafos]
        i_hv = (tr["sn_mva"] / (np.sqrt(3) * tr["vn_hv_kv"])).to_numpy(float)[:, None]
        i_lv = (tr["sn_mva"] / (np.sqrt(3) * tr["vn_lv_kv"])).to_numpy(float)[:, None]
        t_loading = np.column_stack([np.maximum(rt[f"i_{c}_hv_ka"].to_numpy(float) / i_hv[:, 0],
                                                rt[f"i_{c}_lv_ka"].to_numpy(float) / i_lv[:, 0])
                                     for c in "abc"]) if trafos else np.zeros((0, 3))
        return ThreePhaseResult(vm, va, np.asarray(line_loading, float),
                                np.asarray(t_loading, float), vuf(v))

    def set_loads(self, p: FloatArray, q: FloatArray) -> None:
        """Set the per-phase loads of ``net.asymmetric_load`` (W, var; ``(n, 3)``)."""
        self._model_engine.set_loads(p, q)
        for j, c in enumerate("abc"):
            self.net.asymmetric_load[f"p_{c}_mw"] = np.asarray(p)[:, j] / 1e6
            self.net.asymmetric_load[f"q_{c}_mvar"] = np.asarray(q)[:, j] / 1e6

    def linearization(self, *, input_scale: float = 1.0) -> ThreePhaseLinearization:
        """The sensitivities of the power-grid-model model at pandapower's last solution."""
        if self._v is None:
            raise PlantError("no solved unbalanced power flow to linearize")
        e = self._model_engine
        e._v = self._v
        s = self.spec
        return ThreePhaseLinearization(e.admittance, self._v, e._unit_bus, s.channel_gen,
                                       s.channel_weight, e.outputs, input_scale=input_scale,
                                       load_dvm=e._load_dvm(), structure=e.structure)


def _sgens_as_asymmetric(net: Any) -> dict[int, int]:
    """Replace the in-service ``sgen`` of ``net`` by ``asymmetric_sgen`` (a third per phase).

    pandapower's ``runpp_3ph`` (3.5) reports a balanced sgen in ``res_sgen_3ph`` but leaves
    it out of the power flow (the voltages do not change with its ``p_mw``); as an
    asymmetric_sgen with a third of its power on each phase it is in.

    Returns
    -------
    dict
        sgen index -> the index of the asymmetric_sgen standing for it.
    """
    import pandapower as pp

    out = {}
    for idx in net.sgen.index[net.sgen["in_service"].astype(bool)]:
        s = net.sgen.loc[idx]
        scale = float(s.get("scaling", 1.0))
        p, q = float(s.p_mw) * scale / 3.0, float(s.q_mvar) * scale / 3.0
        out[int(idx)] = int(pp.create_asymmetric_sgen(
            net, int(s.bus), p_a_mw=p, p_b_mw=p, p_c_mw=p, q_a_mvar=q, q_b_mvar=q, q_c_mvar=q,
            sn_mva=float(s.get("sn_mva", np.nan)), name=f"sgen {idx} (3ph)"))
        net.sgen.at[idx, "in_service"] = False
    return out


#: the three-phase engines by name
THREE_PHASE_ENGINES = {"power-grid-model": PgmThreePhaseEngine,
                       "pandapower": PandapowerThreePhaseEngine}


def make_three_phase_engine(net: Any, engine: str = "power-grid-model",
                            **options: Any) -> PgmThreePhaseEngine | PandapowerThreePhaseEngine:
    """The three-phase engine ``engine`` on ``net``.

    Parameters
    ----------
    net : pandapowerNet
        The net.
    engine : {"power-grid-model", "pandapower"}
        Which engine.
    **options
        Keyword options of the engine.

    Returns
    -------
    PgmThreePhaseEngine or PandapowerThreePhaseEngine

    Raises
    ------
    InvalidArgumentError
        For an unknown engine, or a net the engine cannot solve unbalanced (naming the
        engine that can, where one can).
    """
    if engine not in THREE_PHASE_ENGINES:
        raise InvalidArgumentError(
            f"engine must be one of {sorted(THREE_PHASE_ENGINES)} for a three-phase plant, "
            f"got {engine!r}")
    if type(net).__name__ != "pandapowerNet":
        raise InvalidArgumentError(
            f"the three-phase plant needs a pandapower net with zero-sequence data, got "
            f"{type(net).__name__}; the peer's JSON and Excel networks are balanced "
            "(use phases=1)")
    if engine == "power-grid-model":
        _refuse_for_pgm(net)
    else:
        _refuse_for_pandapower(net)
    return THREE_PHASE_ENGINES[engine](net, **options)  # type: ignore[no-any-return]


def _refuse_for_pgm(net: Any) -> None:
    """Elements pandapower's runpp_3ph solves unbalanced but power-grid-model here does not."""
    for table, col in (("asymmetric_load", "type"), ("asymmetric_sgen", "type")):
        if table in net and len(net[table]) and col in net[table]:
            delta = net[table][col].astype(str).str.lower() == "delta"
            if (delta & net[table]["in_service"].astype(bool)).any():
                idx = list(net[table].index[delta])[:5]
                raise InvalidArgumentError(
                    f"net.{table}{idx}.type = 'delta': power-grid-model-io does not convert "
                    "delta-connected asymmetric elements; engine='pandapower' (runpp_3ph) "
                    "solves this net unbalanced")


def _refuse_for_pandapower(net: Any) -> None:
    """Elements power-grid-model solves unbalanced but pandapower's runpp_3ph does not."""
    for table in ("shunt", "ward", "motor"):
        if table in net and len(net[table]) and net[table]["in_service"].astype(bool).any():
            raise InvalidArgumentError(
                f"net.{table}: pandapower's runpp_3ph does not model {table} elements "
                "unbalanced; engine='power-grid-model' solves this net unbalanced")
    if len(net.trafo):
        vg = net.trafo["vector_group"].astype(str).str.lower() if "vector_group" in net.trafo \
            else None
        if vg is not None:
            bad = ~vg.isin(["ynyn", "dyn", "yzn"]) & net.trafo["in_service"].astype(bool)
            if bad.any():
                i = int(net.trafo.index[bad.to_numpy()][0])
                raise InvalidArgumentError(
                    f"net.trafo[{i}].vector_group = {net.trafo.at[i, 'vector_group']!r}: "
                    "pandapower's runpp_3ph models only YNyn, Dyn and Yzn; "
                    "engine='power-grid-model' solves this net unbalanced")
