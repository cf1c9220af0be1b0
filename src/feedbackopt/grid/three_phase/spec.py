"""A pandapower net as a power-grid-model *asymmetric* input, with its units per phase.

The net goes through power-grid-model-io's ``PandaPowerConverter`` (with the same
repairs as the balanced path, :mod:`feedbackopt.grid.engines._pgm_input`), then:

* every controllable unit becomes one ``asym_gen`` (a balanced ``sgen`` is switched
  off as ``sym_gen`` and re-added as an ``asym_gen``), so that one update array sets
  the per-phase P and Q of all of them;
* the inputs are *channels*: one (P, Q) pair per phase a unit is controlled on. A
  single-phase unit (an ``asymmetric_sgen`` with power on one phase) is one channel
  on that phase; an ``asymmetric_sgen`` on several phases has one channel per phase;
  a balanced ``sgen`` is one channel split equally over the phases, unless its
  entry in ``units`` names phases (``("sgen", 3, "abc")``: per-phase control);
* the zero-sequence data the model needs is checked first, naming the element and
  the field; a ``Dyn`` transformer's zero-sequence branch is given pandapower's
  T model (``si0_hv_partial``, ``mag0_percent``, ``mag0_rx``) through
  ``i0_zero_sequence`` / ``p0_zero_sequence``, so that both engines solve the same
  net (the converter drops those fields).

A bus may declare the phases it has in an optional ``net.bus["phases"]`` column
(``"abc"``, ``"a"``, ``"bc"``, ...); a unit or a load on a phase the bus lacks is refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from ...errors import InvalidArgumentError, require_module
from ..engines._pgm_input import (
    _convert,
    _fill_vector_groups,
    _neutral_untyped_taps,
    _pp_tables,
    _raise_i0_to_iron_losses,
    _refuse_unsupported,
    _switch_off_dead_buses,
    _take_unconverted,
    _wye_loads,
)

__all__ = ["PHASES", "ThreePhaseSpec", "check_zero_sequence", "three_phase_spec",
           "has_asymmetric_elements"]

PHASES = "abc"

#: the zero-sequence fields each table needs for an unbalanced power flow, per engine
_ZERO_SEQUENCE: dict[str, dict[str, tuple[str, ...]]] = {
    "power-grid-model": {"line": ("r0_ohm_per_km", "x0_ohm_per_km", "c0_nf_per_km"),
                         "trafo": ("vector_group", "vk0_percent", "vkr0_percent")},
    "pandapower": {"line": ("r0_ohm_per_km", "x0_ohm_per_km", "c0_nf_per_km"),
                   "trafo": ("vector_group", "vk0_percent", "vkr0_percent", "mag0_percent",
                             "mag0_rx", "si0_hv_partial"),
                   "ext_grid": ("s_sc_max_mva", "rx_max", "x0x_max", "r0x0_max")},
}


@dataclass
class ThreePhaseSpec:
    """An asymmetric power-grid-model input and what the engine needs to read it back.

    Attributes
    ----------
    data : dict
        The input dataset.
    gen_ids : ndarray of int (n_gens,)
        ``asym_gen`` id of each controllable unit.
    channel_gen : ndarray of int (n_channels,)
        Which unit each input channel drives.
    channel_weight : ndarray (n_channels, 3)
        Share of the channel's P and Q each phase of its unit gets (1 on one phase,
        or 1/3 on each for a balanced unit).
    channel_phase : list of str
        ``"a"``, ``"b"``, ``"c"`` or ``"abc"`` (balanced) per channel.
    units : pandas.DataFrame
        One row per channel: ``bus``, ``phase``, ``element``, ``index`` and the limits
        and costs of :attr:`GridNetwork.generators` (SI units, per channel).
    asym_load_ids, sym_load_ids : ndarray of int
        ``asym_load`` ids of ``net.asymmetric_load`` and ``sym_load`` ids (constant
        power part) of ``net.load``, in table order.
    node_labels, line_labels, transformer_labels : list of str
    v_min, v_max : ndarray (n_nodes,)
    line_max_loading, transformer_max_loading : ndarray
    network : object
    notes : list of str
    """

    data: dict[Any, np.ndarray]
    gen_ids: NDArray[np.int64]
    channel_gen: NDArray[np.int64]
    channel_weight: NDArray[np.float64]
    channel_phase: list[str]
    units: pd.DataFrame
    asym_load_ids: NDArray[np.int64]
    sym_load_ids: NDArray[np.int64]
    node_labels: list[str]
    line_labels: list[str]
    transformer_labels: list[str]
    v_min: NDArray[np.float64]
    v_max: NDArray[np.float64]
    line_max_loading: NDArray[np.float64]
    transformer_max_loading: NDArray[np.float64]
    network: Any
    notes: list[str] = field(default_factory=list)


def has_asymmetric_elements(net: Any) -> bool:
    """Whether a pandapower net has in-service ``asymmetric_load`` or ``asymmetric_sgen``.

    Parameters
    ----------
    net : object
        Any network; only a pandapower net can have them.

    Returns
    -------
    bool
    """
    if type(net).__name__ != "pandapowerNet":
        return False
    for table in ("asymmetric_load", "asymmetric_sgen"):
        if table in net and len(net[table]) and net[table]["in_service"].astype(bool).any():
            return True
    return False


def check_zero_sequence(net: Any, engine: str = "power-grid-model") -> None:
    """Refuse in-service elements without the zero-sequence data an unbalanced flow needs.

    Parameters
    ----------
    net : pandapowerNet
        The net.
    engine : {"power-grid-model", "pandapower"}
        The engine that is to solve it (pandapower's ``runpp_3ph`` needs more fields).

    Raises
    ------
    InvalidArgumentError
        Naming the table, the element and the field.
    """
    tables: dict[str, tuple[str, ...]] = _ZERO_SEQUENCE[engine]
    for table, fields in tables.items():
        df = net[table] if table in net else None
        if df is None or not len(df):
            continue
        on = df[df["in_service"].astype(bool)] if "in_service" in df else df
        for name in fields:
            col = on[name] if name in on else pd.Series(np.nan, index=on.index)
            if name == "vector_group":
                bad = col.isna() | col.astype(str).isin(["", "None", "nan"])
            else:
                bad = pd.to_numeric(col, errors="coerce").isna()
            if bad.any():
                idx = list(on.index[bad.to_numpy()])
                raise InvalidArgumentError(
                    f"net.{table}[{idx[0]}].{name} is missing"
                    + (f" (and on {len(idx) - 1} more {table}s)" if len(idx) > 1 else "")
                    + f": an unbalanced power flow on {engine} needs the zero-sequence data "
                    f"{', '.join(fields)} of every in-service {table}")


def _bus_phases(net: Any, bus: int) -> str:
    if "phases" in net.bus and isinstance(net.bus.at[bus, "phases"], str):
        return str(net.bus.at[bus, "phases"]).lower()
    return PHASES


def _unit_entries(net: Any, units: list[Any] | None) -> list[tuple[str, int, str | None]]:
    """``(element, index, phases or None)`` per unit, checked."""
    if units is None:
        units = [("asymmetric_sgen", int(i)) for i in net.asymmetric_sgen.index
                 [net.asymmetric_sgen["in_service"].astype(bool)]] if "asymmetric_sgen" in net \
            else []
        units += [("sgen", int(i)) for i in net.sgen.index[net.sgen["in_service"].astype(bool)]]
    if not units:
        raise InvalidArgumentError(
            "the pandapower net has no in-service sgen or asymmetric_sgen to control; add "
            "one (pandapower.create_asymmetric_sgen for a single-phase inverter)")
    out: list[tuple[str, int, str | None]] = []
    for k, entry in enumerate(units):
        if not isinstance(entry, tuple) or len(entry) not in (2, 3):
            raise InvalidArgumentError(
                f"units[{k}] = {entry!r}: expected (element, index) or (element, index, phases)")
        element, idx = entry[0], entry[1]
        phases = entry[2] if len(entry) == 3 else None
        if element not in ("sgen", "asymmetric_sgen"):
            raise InvalidArgumentError(
                f"units[{k}] = {entry!r}: only 'sgen' and 'asymmetric_sgen' can be controlled "
                "on the three-phase plant")
        if element not in net or idx not in net[element].index:
            raise InvalidArgumentError(f"units[{k}]: net.{element} has no index {idx}")
        if not bool(net[element].at[idx, "in_service"]):
            raise InvalidArgumentError(f"units[{k}]: net.{element}[{idx}] is out of service")
        if phases is not None:
            wrong = [c for c in str(phases).lower() if c not in PHASES]
            if not isinstance(phases, str) or not phases or wrong:
                raise InvalidArgumentError(
                    f"units[{k}] = {entry!r}: phase {wrong[0] if wrong else phases!r} does not "
                    "exist; phases are 'a', 'b' and 'c' (e.g. 'a' or 'abc')")
            phases = "".join(c for c in PHASES if c in phases.lower())
        if any(e == element and i == int(idx) for e, i, _ in out):
            raise InvalidArgumentError(f"units[{k}]: net.{element}[{idx}] is listed twice")
        out.append((str(element), int(idx), phases))
    return out


def _unit_phases(net: Any, k: int, element: str, idx: int, phases: str | None) -> list[str]:
    """The channels of one unit: phase letters, or ``["abc"]`` for a balanced split."""
    row = net[element].loc[idx]
    bus_has = _bus_phases(net, int(row.bus))
    if element == "sgen":
        chans = ["abc"] if phases is None else list(phases)
    else:
        used = [c for c in PHASES if float(row.get(f"p_{c}_mw", 0.0) or 0.0) != 0.0
                or float(row.get(f"q_{c}_mvar", 0.0) or 0.0) != 0.0]
        chans = list(phases) if phases is not None else (used or list(PHASES))
        if phases is not None and used and not set(used) <= set(phases):
            raise InvalidArgumentError(
                f"units[{k}]: net.asymmetric_sgen[{idx}] has power on phase(s) "
                f"{''.join(used)}, but units names phases {phases!r}")
    for ch in chans:
        for c in ch:
            if c not in bus_has:
                raise InvalidArgumentError(
                    f"units[{k}]: net.{element}[{idx}] is on phase {c} of bus {int(row.bus)}, "
                    f"which has only phase(s) {bus_has!r} (net.bus.phases)")
    return chans


def _channel_table(net: Any, entries: list[tuple[str, int, str | None]]
                   ) -> tuple[list[tuple[int, str]], pd.DataFrame]:
    """The channels ``(unit position, phase)`` and their limits/costs table."""
    rows, chans = [], []
    for k, (element, idx, phases) in enumerate(entries):
        r = net[element].loc[idx]
        name = f"net.{element}[{idx}]"
        scaling = float(r.get("scaling", 1.0)) if np.isfinite(float(r.get("scaling", 1.0))) \
            else np.nan
        sn = float(r.get("sn_mva", np.nan)) if r.get("sn_mva") is not None else np.nan
        if not np.isnan(sn) and sn < 0:
            raise InvalidArgumentError(f"{name}.sn_mva = {sn:g} is negative")
        ph_list = _unit_phases(net, k, element, idx, phases)
        for ch in ph_list:
            if element == "sgen":
                share = 1.0 if ch == "abc" else 1.0 / 3.0
                p_now = float(r.p_mw) * scaling * 1e6 * share
                q_now = float(r.q_mvar) * scaling * 1e6 * share
                s_inv = sn * 1e6 * share if not np.isnan(sn) else np.nan
            else:
                p_now = float(r[f"p_{ch}_mw"]) * scaling * 1e6
                q_now = float(r[f"q_{ch}_mvar"]) * scaling * 1e6
                sn_ph = r.get(f"sn_{ch}_mva", np.nan)
                sn_ph = float(sn_ph) if sn_ph is not None and np.isfinite(float(sn_ph)) else np.nan
                s_inv = (sn_ph * 1e6 if not np.isnan(sn_ph)
                         else (sn * 1e6 / len(ph_list) if not np.isnan(sn) else np.nan))
            for fld, val in (("p_mw", p_now), ("q_mvar", q_now), ("scaling", scaling)):
                if not np.isfinite(val):
                    raise InvalidArgumentError(f"{name}: {fld} is not a finite number")
            p_max = max(p_now, 0.0)
            if np.isnan(s_inv) or s_inv <= 0:
                s_inv = abs(p_max) / 0.9 if p_max > 0 else np.nan
            chans.append((k, ch))
            rows.append({"bus": int(r.bus), "phase": ch, "element": element, "index": idx,
                         "p_max": p_max, "p_min": 0.0, "s_inv": s_inv, "q_min": np.nan,
                         "q_max": np.nan, "pf_min": np.nan, "p_norm": p_max, "q_norm": 0.0,
                         "c1_p": 0.0, "c2_p": 1.0, "c1_q": 0.0, "c2_q": 0.1,
                         "p_now": p_now, "q_now": q_now})
    return chans, pd.DataFrame(rows)


def _dyn_zero_sequence(net: Any, conv: Any, data: dict[Any, np.ndarray], ct: Any,
                       notes: list[str]) -> None:
    """Give ``Dyn`` transformers pandapower's zero-sequence T model (see the module notes)."""
    tr = data.get(ct.transformer)
    if tr is None or not len(tr) or not len(net.trafo):
        return
    ids = conv.idx[("trafo", None)]
    pos = {int(i): j for j, i in enumerate(tr["id"])}
    missing = []
    for idx, t in net.trafo.iterrows():
        if str(t.get("vector_group", "")).lower() != "dyn" or not bool(t.in_service):
            continue
        j = pos[int(ids.loc[idx])]
        need = [float(t.get(f, np.nan)) for f in ("si0_hv_partial", "mag0_percent", "mag0_rx")]
        if any(np.isnan(need)):
            missing.append(idx)
            continue
        si0, mag0, mag0_rx = need
        z_base = t.vn_lv_kv ** 2 / t.sn_mva
        vk0, vkr0 = float(t.vk0_percent), float(t.vkr0_percent)
        z0_k = (vkr0 + 1j * np.sqrt(max(vk0**2 - vkr0**2, 0.0))) / 100 * z_base / t.parallel
        x_m = abs(vk0) / 100 * z_base * mag0 / 100 / np.sqrt(mag0_rx**2 + 1) / t.parallel
        z_m = x_m * mag0_rx + 1j * x_m
        z1, z2 = si0 * z0_k, (1 - si0) * z0_k
        z0 = z2 + z1 * z_m / (z1 + z_m)
        u2, sn, uk, pk = (float(tr[c][j]) for c in ("u2", "sn", "uk", "pk"))
        r = pk * u2**2 / sn**2
        y_series = 1.0 / (r + 1j * np.sqrt(max((uk * u2**2 / sn) ** 2 - r**2, 0.0)))
        y0 = 1.0 / z0 - y_series
        if y0.imag > 0 or y0.real < 0:  # not a magnetizing branch power-grid-model can hold
            notes.append(f"net.trafo[{idx}]: its zero-sequence T model has no equivalent "
                         "shunt on power-grid-model; power-grid-model's own (z0 = zk) is used")
            continue
        tr["i0_zero_sequence"][j] = abs(y0) * u2**2 / sn
        tr["p0_zero_sequence"][j] = y0.real * u2**2
    if missing:
        notes.append(f"Dyn transformers {missing[:5]} lack si0_hv_partial/mag0_percent/mag0_rx: "
                     "power-grid-model's zero-sequence model (z0 = zk) is used")


def _asym_gens(pgm: Any, conv: Any, data: dict[Any, np.ndarray], net: Any,
               entries: list[tuple[str, int, str | None]]) -> NDArray[np.int64]:
    """One ``asym_gen`` per unit (balanced sgens re-added as asym_gen); their ids."""
    ct = pgm.ComponentType
    next_id = 1 + max(int(a["id"].max()) for a in data.values() if len(a))
    gen_ids = np.zeros(len(entries), dtype=np.int64)
    new_rows = []
    node_id = conv.idx[("bus", None)]
    for k, (element, idx, _) in enumerate(entries):
        if element == "asymmetric_sgen":
            gen_ids[k] = int(conv.idx[("asymmetric_sgen", None)].loc[idx])
            continue
        sid = int(conv.idx[("sgen", None)].loc[idx])
        sym = data[ct.sym_gen]
        sym["status"][sym["id"] == sid] = 0
        row = pgm.initialize_array(pgm.DatasetType.input, ct.asym_gen, 1)
        row["id"] = next_id
        row["node"] = int(node_id.loc[int(net.sgen.at[idx, "bus"])])
        row["status"] = 1
        row["type"] = pgm.LoadGenType.const_power
        s = net.sgen.loc[idx]
        row["p_specified"] = float(s.p_mw) * float(s.get("scaling", 1.0)) * 1e6 / 3.0
        row["q_specified"] = float(s.q_mvar) * float(s.get("scaling", 1.0)) * 1e6 / 3.0
        gen_ids[k] = next_id
        next_id += 1
        new_rows.append(row)
    if new_rows:
        extra = np.concatenate(new_rows)
        data[ct.asym_gen] = np.concatenate([data[ct.asym_gen], extra]) if ct.asym_gen in data \
            else extra
    return gen_ids


def _check_load_phases(net: Any) -> None:
    if "phases" not in net.bus or "asymmetric_load" not in net:
        return
    for idx, r in net.asymmetric_load.iterrows():
        has = _bus_phases(net, int(r.bus))
        for c in PHASES:
            if c not in has and (float(r[f"p_{c}_mw"]) != 0 or float(r[f"q_{c}_mvar"]) != 0):
                raise InvalidArgumentError(
                    f"net.asymmetric_load[{idx}].p_{c}_mw: load on phase {c} of bus "
                    f"{int(r.bus)}, which has only phase(s) {has!r} (net.bus.phases)")


def three_phase_spec(net: Any, units: list[Any] | None = None) -> ThreePhaseSpec:
    """The asymmetric power-grid-model input of a pandapower net and its input channels.

    Parameters
    ----------
    net : pandapowerNet
        The net (not changed).
    units : list of tuple, optional
        ``(element, index)`` or ``(element, index, phases)`` with element ``"sgen"`` or
        ``"asymmetric_sgen"``; default: every in-service asymmetric_sgen, then sgen.

    Returns
    -------
    ThreePhaseSpec

    Raises
    ------
    InvalidArgumentError
        Naming the element and the field: missing zero-sequence data, a phase that
        does not exist, a unit or load on a phase its bus lacks, and elements
        power-grid-model cannot model (with the engine that can).
    """
    pgm: Any = require_module("power_grid_model", "grid")
    pgm_io: Any = require_module("power_grid_model_io.converters", "grid")
    from ..pandapower_convert import pandapower_limits

    _refuse_unsupported(net)
    if "trafo3w" in net and len(net.trafo3w) and net.trafo3w["in_service"].astype(bool).any():
        raise InvalidArgumentError(
            "net.trafo3w: three-winding transformers are not in the three-phase model (nor "
            "in pandapower's runpp_3ph); run this net balanced (phases=1)")
    check_zero_sequence(net, "power-grid-model")
    entries = _unit_entries(net, units)
    chans, table = _channel_table(net, entries)
    _check_load_phases(net)
    tables = _pp_tables(net)
    if "trafo" in tables and "si0_hv_partial" in tables["trafo"]:  # used here, not converted
        tables["trafo"] = tables["trafo"].drop(columns=["si0_hv_partial"])
    notes: list[str] = []
    _switch_off_dead_buses(net, tables, notes)
    storage = _take_unconverted(tables)
    if len(storage) and storage["in_service"].astype(bool).any():
        raise InvalidArgumentError("net.storage: storage is not in the three-phase model; "
                                   "run this net balanced (phases=1)")
    _fill_vector_groups(tables)
    _raise_i0_to_iron_losses(tables, notes)
    _neutral_untyped_taps(tables)
    _wye_loads(tables)
    conv, data = _convert(pgm, pgm_io, net, tables)
    ct = pgm.ComponentType
    _dyn_zero_sequence(net, conv, data, ct, notes)
    gen_ids = _asym_gens(pgm, conv, data, net, entries)
    weight = np.zeros((len(chans), 3))
    for c, (_, ph) in enumerate(chans):
        for letter in ph:
            weight[c, PHASES.index(letter)] = 1.0 / len(ph)
    asym_ids = (conv.idx[("asymmetric_load", None)].loc[net.asymmetric_load.index].to_numpy()
                if "asymmetric_load" in net and len(net.asymmetric_load) else np.zeros(0))
    sym_ids = (conv.idx[("load", "const_power")].loc[net.load.index].to_numpy()
               if len(net.load) else np.zeros(0))
    lim = pandapower_limits(net, [])
    table = table.drop(columns=["p_now", "q_now"])
    return ThreePhaseSpec(
        data=data, gen_ids=gen_ids, channel_gen=np.array([k for k, _ in chans], np.int64),
        channel_weight=weight, channel_phase=[ph for _, ph in chans], units=table,
        asym_load_ids=np.asarray(asym_ids, np.int64), sym_load_ids=np.asarray(sym_ids, np.int64),
        node_labels=[str(i) for i in net.bus.index], line_labels=[str(i) for i in net.line.index],
        transformer_labels=[str(i) for i in net.trafo.index],
        v_min=np.asarray(lim["v_min"], float), v_max=np.asarray(lim["v_max"], float),
        line_max_loading=np.asarray(lim["line_max_loading"], float),
        transformer_max_loading=np.asarray(lim["transformer_max_loading"], float),
        network=net, notes=notes)
