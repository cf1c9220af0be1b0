"""power-grid-model input datasets for the engine: from a GridNetwork or a pandapower net.

A pandapower net goes through power-grid-model-io's ``PandaPowerConverter``, which
converts buses, lines, two- and three-winding transformers, closed and open
switches (bus-bus switches as links, line and transformer switches as branch
statuses), external grids, loads (constant power, impedance and current parts),
sgens, shunts, wards and motors. What the converter lacks is done here:

* ``storage``: the converter refuses it; a controlled storage becomes a ``sym_gen``
  (generation = ``-p_mw``), an uncontrolled one a constant-power ``sym_load``;
* out-of-service buses: the converter ignores the flag; every element at such a bus
  is switched off and its bus-bus switches are opened (the bus is then de-energized,
  as in pandapower, not joined to its neighbour by a link);
* ``ext_grid``: pandapower's is an ideal voltage source in a power flow; the
  converter's source gets ``s_sc_max_mva`` (a voltage drop pandapower does not
  have), so its ``sk`` is set to :data:`IDEAL_SOURCE_SK`;
* ``gen`` (voltage-controlled buses): power-grid-model 1.12 has no PV bus (no
  ``voltage_regulator`` component; later releases add one, which power-grid-model-io
  does not convert yet) and the converter refuses gens; a net with in-service gens is
  refused with a message naming them, the installed power-grid-model version and
  ``engine="pandapower"``, which runs them as PV buses;
* ``impedance``, ``xward``, ``dcline`` and the DC/FACTS tables, which neither
  converts: refused, naming the table.
"""

from __future__ import annotations

import logging
import numbers
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from ...errors import InvalidArgumentError, require_module
from ..network import GridNetwork

__all__ = ["IDEAL_SOURCE_SK", "PgmSpec", "spec_from_grid_network", "spec_from_pandapower"]

#: short-circuit power given to a pandapower ext_grid (ideal) on power-grid-model (VA). The
#: source's voltage drop is about S / sk per unit for a net drawing S: with 1e12 a SimBench
#: MVLV net's buses sat 3e-5 pu below pandapower's, which moved a binding voltage limit
#: and the optimal cost by up to 4 %; with 1e15 the engines agree to about 1e-7 pu.
IDEAL_SOURCE_SK = 1e15

#: pandapower tables neither power-grid-model-io nor this module converts
_REFUSED = ("impedance", "xward", "dcline", "svc", "tcsc", "ssc", "vsc", "vsc_stacked",
            "vsc_bipolar", "b2b_vsc", "line_dc", "source_dc", "load_dc")


@dataclass
class PgmSpec:
    """A power-grid-model input dataset and what the engine needs to read it back.

    Attributes
    ----------
    data : dict
        The input dataset (``ComponentType`` -> structured array).
    unit_ids : ndarray of int (m,)
        ``sym_gen`` id of each controllable unit.
    load_ids : ndarray of int (n_loads, k)
        ``sym_load`` ids that :meth:`set_loads` writes, per load (k parts).
    load_fraction : ndarray (n_loads, k, 2)
        Share of the load's P and Q each part gets.
    node_labels, line_labels, transformer_labels, three_winding_labels : list of str
        Labels of the input components (in input order).
    v_min, v_max : ndarray (n_nodes,)
        Voltage band per node.
    line_max_loading, transformer_max_loading, three_winding_max_loading : ndarray
        Loading limits per component.
    units : pandas.DataFrame
        The units' table (see :class:`GridNetwork`.generators).
    network : object
        The network the dataset came from.
    notes : list of str
        What was converted differently or left out.
    """

    data: dict[Any, np.ndarray]
    unit_ids: NDArray[np.int64]
    load_ids: NDArray[np.int64]
    load_fraction: NDArray[np.float64]
    node_labels: list[str]
    line_labels: list[str]
    transformer_labels: list[str]
    three_winding_labels: list[str]
    v_min: NDArray[np.float64]
    v_max: NDArray[np.float64]
    line_max_loading: NDArray[np.float64]
    transformer_max_loading: NDArray[np.float64]
    three_winding_max_loading: NDArray[np.float64]
    units: pd.DataFrame
    network: Any
    notes: list[str] = field(default_factory=list)


def spec_from_grid_network(net: GridNetwork) -> PgmSpec:
    """The power-grid-model input of a :class:`GridNetwork` (its units are the ``sym_gen``).

    Parameters
    ----------
    net : GridNetwork
        The network.

    Returns
    -------
    PgmSpec
    """
    pgm: Any = require_module("power_grid_model", "grid")
    ct = pgm.ComponentType
    init = pgm.initialize_array
    inp = pgm.DatasetType.input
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
    t = net.transformers
    tr = init(inp, ct.transformer, net.n_transformers)
    tr["id"] = ids(net.n_transformers)
    tr["from_node"] = t["from_bus"].to_numpy()
    tr["to_node"] = t["to_bus"].to_numpy()
    tr["from_status"] = 1
    tr["to_status"] = 1
    for col in ("u1", "u2", "sn", "uk", "pk", "i0", "p0", "winding_from", "winding_to", "clock",
                "tap_side", "tap_pos", "tap_min", "tap_max", "tap_nom", "tap_size"):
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
    lt = pgm.LoadGenType.const_power
    for component, table in ((ct.sym_load, net.loads), (ct.sym_gen, net.generators)):
        arr = init(inp, component, len(table))  # constant-power injections
        arr["id"] = ids(len(table))
        arr["node"] = table["bus"].to_numpy()
        arr["status"] = 1
        arr["type"] = lt
        arr["p_specified"] = table["p_norm"].to_numpy()
        arr["q_specified"] = table["q_norm"].to_numpy()
        data[component] = arr
    nb, nl, nt = net.n_buses, net.n_lines, net.n_transformers
    return PgmSpec(
        data=data, unit_ids=data[ct.sym_gen]["id"].astype(np.int64),
        load_ids=data[ct.sym_load]["id"].astype(np.int64)[:, None],
        load_fraction=np.ones((len(net.loads), 1, 2)),
        node_labels=[str(i) for i in range(nb)], line_labels=[str(i) for i in range(nl)],
        transformer_labels=[str(i) for i in range(nt)], three_winding_labels=[],
        v_min=net.buses["u_pu_min"].to_numpy(dtype=float),
        v_max=net.buses["u_pu_max"].to_numpy(dtype=float),
        line_max_loading=np.ones(nl), transformer_max_loading=np.ones(nt),
        three_winding_max_loading=np.zeros(0), units=net.generators.copy(), network=net)


def _default_units(net: Any) -> list[tuple[str, int]]:
    from .. import pandapower_convert

    select = getattr(pandapower_convert, "pandapower_units", None)
    if select is not None:
        return list(select(net)[0])
    return [("sgen", int(i)) for i in net.sgen.index[net.sgen["in_service"].astype(bool)]]


def _pp_tables(net: Any) -> dict[str, pd.DataFrame]:
    """The element tables of a pandapower net, as the converter reads them.

    Text columns become plain object columns and numbers stored as objects become
    floats: the converter tells missing text from missing numbers by the object dtype.
    """
    tables = {k: v for k, v in net.items() if isinstance(v, pd.DataFrame)
              and not k.startswith("_") and not k.startswith("res_")}
    for name, table in tables.items():
        fixed = {}
        for c in table.columns:
            col = table[c]
            if col.dtype == object and col.notna().any() and col[col.notna()].map(
                    lambda x: isinstance(x, numbers.Real) and not isinstance(x, (bool, np.bool_))
            ).all():
                fixed[c] = pd.to_numeric(col, errors="coerce").astype(float)  # numbers kept as objects
            elif pd.api.types.is_string_dtype(col.dtype) or col.dtype == object:
                # a fresh object column: the converter checks ``dtype is np.dtype("O")``,
                # which an unpickled net's dtype instance fails
                fixed[c] = pd.Series([None if x is None or (isinstance(x, float) and np.isnan(x))
                                      else x for x in col], index=col.index,
                                     dtype=np.dtype("O"))
        if fixed:
            table = table.copy()
            for c, col in fixed.items():
                table[c] = col
            tables[name] = table
    return tables


def _fill_vector_groups(tables: dict[str, pd.DataFrame]) -> bool:
    """Give transformers without ``vector_group`` one that fits their phase shift.

    The converter cannot parse a missing vector group (SimBench has none); the winding
    types do not enter a balanced power flow, only the clock (from ``shift_degree``)
    does, and it has to be an odd clock for a delta winding.
    """
    filled = False
    for name, shifts, make in (
            ("trafo", ("shift_degree",),
             lambda c: "Dyn" if c[0] % 2 else "YNyn"),
            ("trafo3w", ("shift_mv_degree", "shift_lv_degree"),
             lambda c: "YN" + ("d" if c[0] % 2 else "yn") + ("d" if c[1] % 2 else "yn"))):
        table = tables.get(name)
        if table is None or len(table) == 0:
            continue
        vg = table["vector_group"] if "vector_group" in table else pd.Series(None, index=table.index)
        missing = vg.isna().to_numpy() | (vg.astype(str) == "None").to_numpy()
        if not missing.any():
            continue
        clocks = np.column_stack([
            np.round(table[c].to_numpy(dtype=float) / 30.0).astype(int) % 12 if c in table
            else np.zeros(len(table), dtype=int) for c in shifts])
        table = table.copy()
        table["vector_group"] = [make(clocks[i]) if missing[i] else vg.iloc[i]
                                 for i in range(len(table))]
        tables[name] = table
        filled = True
    return filled


def _neutral_untyped_taps(tables: dict[str, pd.DataFrame]) -> bool:
    """pandapower (3.x) applies a tap only with a ``tap_changer_type``; the converter always does.

    A transformer whose ``tap_changer_type`` is None has no tap changer in pandapower,
    so its ``tap_pos`` is set to ``tap_neutral`` here. A phase-shifting tap
    (``tap_step_degree``, "Symmetrical"/"Ideal" types) is refused.
    """
    changed = False
    for name in ("trafo", "trafo3w"):
        table = tables.get(name)
        if table is None or len(table) == 0 or "tap_changer_type" not in table:
            continue
        kind = table["tap_changer_type"]
        untyped = kind.isna().to_numpy() | kind.astype(str).isin(["None", "nan", ""]).to_numpy()
        deg = table["tap_step_degree"].to_numpy(dtype=float) if "tap_step_degree" in table \
            else np.zeros(len(table))
        shifting = ~untyped & (np.nan_to_num(deg) != 0) & table["in_service"].astype(bool).to_numpy()
        shifting |= ~untyped & kind.astype(str).isin(["Tabular"]).to_numpy() \
            & table["in_service"].astype(bool).to_numpy()
        if shifting.any():
            raise InvalidArgumentError(
                f"net.{name} {list(table.index[shifting])[:5]}: phase-shifting or tabular tap "
                "changers are not modelled on power-grid-model; run this net with "
                "engine='pandapower'"
            )
        off = untyped & table["tap_pos"].notna().to_numpy() & table["tap_neutral"].notna().to_numpy() \
            & (table["tap_pos"].to_numpy(dtype=float) != table["tap_neutral"].to_numpy(dtype=float))
        if off.any():
            table = table.copy()
            table.loc[off, "tap_pos"] = table.loc[off, "tap_neutral"]
            tables[name] = table
            changed = True
    return changed


def _gen_refusal() -> str:
    """Why in-service pandapower ``gen`` elements cannot run on power-grid-model here.

    A gen holds its bus at ``vm_pu`` (a PV bus). power-grid-model 1.12 has no component
    that does; later releases add ``voltage_regulator``, which power-grid-model-io's
    converter does not produce yet and this module does not either.

    Returns
    -------
    str
        The reason, naming the installed power-grid-model version.
    """
    from importlib.metadata import PackageNotFoundError, version

    try:
        installed = version("power-grid-model")
    except PackageNotFoundError:  # pragma: no cover - the engine needs it installed
        installed = "(not installed)"
    pgm: Any = require_module("power_grid_model", "grid")
    if hasattr(pgm.ComponentType, "voltage_regulator"):
        return (f"a gen holds its bus voltage at vm_pu (a PV bus); power-grid-model "
                f"{installed} has a voltage_regulator component, but neither "
                "power-grid-model-io nor feedbackopt converts gens to it yet")
    return (f"a gen holds its bus voltage at vm_pu (a PV bus), and power-grid-model "
            f"{installed} has no voltage-controlled (PV) buses (no voltage_regulator component)")


def _refuse_unsupported(net: Any) -> None:
    for table in _REFUSED + ("gen",):
        if table in net and len(net[table]) and "in_service" in net[table] \
                and net[table]["in_service"].astype(bool).any():
            idx = list(net[table].index[net[table]["in_service"].astype(bool)])[:5]
            why = _gen_refusal() if table == "gen" else "power-grid-model cannot model it"
            raise InvalidArgumentError(
                f"the pandapower net has in-service {table!r} elements (index {idx}): {why}; "
                "run this net with engine='pandapower'"
            )
    if "switch" in net and len(net.switch):
        sw = net.switch
        z = sw["z_ohm"].to_numpy(dtype=float) if "z_ohm" in sw else np.zeros(len(sw))
        bad = (sw["et"] == "b").to_numpy() & sw["closed"].astype(bool).to_numpy() & (z > 0)
        if bad.any():
            raise InvalidArgumentError(
                f"net.switch {list(sw.index[bad])[:5]}: closed bus-bus switches with z_ohm > 0 "
                "are impedances in pandapower, which the conversion to power-grid-model does "
                "not model; run this net with engine='pandapower'"
            )


def _limit(table: pd.DataFrame, default: float) -> np.ndarray:
    if "max_loading_percent" in table:
        return np.nan_to_num(table["max_loading_percent"].to_numpy(dtype=float),
                             nan=default) / 100.0
    return np.full(len(table), default / 100.0)


def _check_units(net: Any, units: list[tuple[str, int]] | None) -> list[tuple[str, int]]:
    """The controllable units (default: in-service sgens), after checking the net and them."""
    _refuse_unsupported(net)
    units = _default_units(net) if units is None else list(units)
    if not units:
        raise InvalidArgumentError("the pandapower net has no in-service sgen to control")
    for k, (element, idx) in enumerate(units):
        if element not in ("sgen", "storage"):
            raise InvalidArgumentError(
                f"units[{k}] = {(element, idx)!r}: only 'sgen' and 'storage' can be controlled"
            )
        if element not in net or idx not in net[element].index:
            raise InvalidArgumentError(f"units[{k}]: net.{element} has no index {idx}")
    return units


def _switch_off_dead_buses(net: Any, tables: dict[str, pd.DataFrame], notes: list[str]) -> None:
    """Switch off every element and open every bus-bus switch at an out-of-service bus.

    The converter ignores ``bus.in_service``.
    """
    bus_off = set(net.bus.index[~net.bus["in_service"].astype(bool)])
    if not bus_off:
        return
    for name in ("line", "trafo", "trafo3w", "load", "sgen", "shunt", "ext_grid", "ward",
                 "motor", "asymmetric_load", "asymmetric_sgen", "storage"):
        table = tables.get(name)
        if table is None or len(table) == 0:
            continue
        cols = [c for c in ("bus", "from_bus", "to_bus", "hv_bus", "lv_bus", "mv_bus")
                if c in table]
        hit = np.zeros(len(table), dtype=bool)
        for c in cols:
            hit |= table[c].isin(bus_off).to_numpy()
        if hit.any():
            table = table.copy()
            table.loc[hit, "in_service"] = False
            tables[name] = table
    sw = tables.get("switch")
    if sw is not None and len(sw):  # a closed bus-bus switch would energize the bus as a link
        hit = (sw["et"] == "b").to_numpy() & (sw["bus"].isin(bus_off) | sw["element"].isin(bus_off)
                                              ).to_numpy()
        if hit.any():
            sw = sw.copy()
            sw.loc[hit, "closed"] = False
            tables["switch"] = sw
    notes.append(f"{len(bus_off)} out-of-service buses (net.bus.in_service = False) and "
                 "their elements are switched off")


def _take_unconverted(tables: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Empty the storage, gen and refused tables for the converter; the storage table."""
    storage = tables.get("storage", pd.DataFrame())
    tables["storage"] = storage.iloc[0:0]
    tables["gen"] = tables["gen"].iloc[0:0] if "gen" in tables else pd.DataFrame()
    for name in _REFUSED:
        if name in tables:
            tables[name] = tables[name].iloc[0:0]
    return storage


def _raise_i0_to_iron_losses(tables: dict[str, pd.DataFrame], notes: list[str]) -> None:
    """Raise transformer ``i0_percent`` to ``pfe_kw / sn``, as power-grid-model requires."""
    for name, sn in (("trafo", "sn_mva"), ("trafo3w", "sn_hv_mva")):
        table = tables.get(name)
        if table is None or len(table) == 0:
            continue
        floor = table["pfe_kw"].to_numpy(dtype=float) / (table[sn].to_numpy(dtype=float) * 10.0)
        low = table["i0_percent"].to_numpy(dtype=float) < floor
        if low.any():  # power-grid-model needs i0 >= p0 / sn (the converter would clip and log)
            table = table.copy()
            table.loc[low, "i0_percent"] = floor[low]
            tables[name] = table
            notes.append(f"{int(low.sum())} {name}: i0_percent below the iron losses "
                         "(pfe_kw / sn) raised to them, as power-grid-model requires; the "
                         "magnetizing reactance is then zero")


def _wye_loads(tables: dict[str, pd.DataFrame]) -> None:
    """Refuse delta-connected loads and write the others' ``type`` as plain ``'wye'``."""
    for name in ("load", "asymmetric_load"):
        table = tables.get(name)
        if table is not None and "type" in table:
            kinds = table["type"].astype(str).str.lower()
            if (kinds == "delta").any():
                raise InvalidArgumentError(
                    f"net.{name} has delta-connected loads (type = 'delta'), which "
                    "power-grid-model-io does not convert; run this net with engine='pandapower'"
                )
            table = table.copy()  # wye (or unset); as plain objects, the converter reads no others
            table["type"] = pd.Series(["wye"] * len(table), index=table.index, dtype=object)
            tables[name] = table


def _convert(pgm: Any, pgm_io: Any, net: Any, tables: dict[str, pd.DataFrame]
             ) -> tuple[Any, dict[Any, np.ndarray]]:
    """Run the converter on the tables; ideal sources (``sk`` :data:`IDEAL_SOURCE_SK`)."""
    conv = pgm_io.PandaPowerConverter(system_frequency=float(net.f_hz), log_level=logging.CRITICAL)
    try:
        data, _ = conv.load_input_data(tables, make_extra_info=False)
    except (NotImplementedError, RuntimeError, KeyError, TypeError, ValueError) as exc:
        raise InvalidArgumentError(
            f"power-grid-model-io cannot convert this pandapower net ({type(exc).__name__}: "
            f"{exc}); run it with engine='pandapower'"
        ) from exc
    data = dict(data)
    ct = pgm.ComponentType
    if ct.source in data and len(data[ct.source]):
        data[ct.source]["sk"] = IDEAL_SOURCE_SK
    return conv, data


def _add_storage(pgm: Any, conv: Any, data: dict[Any, np.ndarray], storage: pd.DataFrame,
                 units: list[tuple[str, int]], notes: list[str]) -> dict[tuple[str, int], int]:
    """Add in-service storage: controlled as ``sym_gen``, others as loads; the gen ids."""
    ct = pgm.ComponentType
    next_id = 1 + max(int(a["id"].max()) for a in data.values() if len(a))
    controlled_storage = [i for e, i in units if e == "storage"]
    st_on = storage[storage["in_service"].astype(bool)] if len(storage) else storage
    scaling = st_on["scaling"].to_numpy(dtype=float) if "scaling" in st_on else np.ones(len(st_on))
    node_id = conv.idx[("bus", None)]
    unit_gen_id: dict[tuple[str, int], int] = {}
    if not len(st_on):
        return unit_gen_id
    is_unit = st_on.index.isin(controlled_storage)
    rows = pgm.initialize_array(pgm.DatasetType.input, ct.sym_gen, int(is_unit.sum()))
    rows["id"] = np.arange(next_id, next_id + rows.size)
    next_id += rows.size
    rows["node"] = node_id.loc[st_on["bus"][is_unit]].to_numpy()
    rows["status"] = 1
    rows["type"] = pgm.LoadGenType.const_power
    rows["p_specified"] = -st_on["p_mw"][is_unit].to_numpy(float) * scaling[is_unit] * 1e6
    rows["q_specified"] = -st_on["q_mvar"][is_unit].to_numpy(float) * scaling[is_unit] * 1e6
    for idx, gid in zip(st_on.index[is_unit], rows["id"], strict=True):
        unit_gen_id[("storage", int(idx))] = int(gid)
    data[ct.sym_gen] = np.concatenate([data[ct.sym_gen], rows]) if ct.sym_gen in data else rows
    fixed = pgm.initialize_array(pgm.DatasetType.input, ct.sym_load, int((~is_unit).sum()))
    fixed["id"] = np.arange(next_id, next_id + fixed.size)
    next_id += fixed.size
    fixed["node"] = node_id.loc[st_on["bus"][~is_unit]].to_numpy()
    fixed["status"] = 1
    fixed["type"] = pgm.LoadGenType.const_power
    fixed["p_specified"] = st_on["p_mw"][~is_unit].to_numpy(float) * scaling[~is_unit] * 1e6
    fixed["q_specified"] = st_on["q_mvar"][~is_unit].to_numpy(float) * scaling[~is_unit] * 1e6
    data[ct.sym_load] = np.concatenate([data[ct.sym_load], fixed]) if ct.sym_load in data \
        else fixed
    if fixed.size:
        notes.append(f"{fixed.size} uncontrolled storage units are constant-power loads")
    return unit_gen_id


def _unit_ids(conv: Any, units: list[tuple[str, int]],
              unit_gen_id: dict[tuple[str, int], int]) -> list[int]:
    """The power-grid-model id of each unit (sgen or storage generator)."""
    sgen_id = conv.idx[("sgen", None)] if ("sgen", None) in conv.idx else pd.Series(dtype=int)
    unit_ids = []
    for element, idx in units:
        if element == "sgen":
            unit_ids.append(int(sgen_id.loc[idx]))
        else:
            if ("storage", int(idx)) not in unit_gen_id:
                raise InvalidArgumentError(f"net.storage[{idx}] is out of service: it cannot be a unit")
            unit_ids.append(unit_gen_id[("storage", int(idx))])
    return unit_ids


def _load_parts(net: Any, conv: Any, loads: Any) -> tuple[np.ndarray, np.ndarray]:
    """The ids of the three parts of each load and their shares of its p and q."""
    # set_loads writes the three parts (constant power, impedance, current) of each load
    if not len(net.load):
        return np.zeros((0, 3), np.int64), np.zeros((0, 3, 2))
    parts = [conv.idx[("load", name)].loc[net.load.index].to_numpy()
             for name in ("const_power", "const_impedance", "const_current")]
    load_ids = np.column_stack(parts).astype(np.int64)
    pos = {int(i): k for k, i in enumerate(loads["id"])}
    p0 = net.load["p_mw"].to_numpy(float) * 1e6
    q0 = net.load["q_mvar"].to_numpy(float) * 1e6
    frac = np.zeros((len(net.load), 3, 2))
    for j in range(3):
        kk = np.array([pos[int(i)] for i in load_ids[:, j]])
        frac[:, j, 0] = np.divide(loads["p_specified"][kk], p0, out=np.zeros_like(p0),
                                  where=p0 != 0)
        frac[:, j, 1] = np.divide(loads["q_specified"][kk], q0, out=np.zeros_like(q0),
                                  where=q0 != 0)
    scaling_l = (net.load["scaling"].to_numpy(float) if "scaling" in net.load
                 else np.ones(len(net.load)))
    zero = (p0 == 0) | (q0 == 0)
    if zero.any():  # a load at 0 has no share to read: constant power, times its scaling
        frac[zero & (p0 == 0), :, 0] = np.array([1.0, 0.0, 0.0]) * scaling_l[zero & (p0 == 0), None]
        frac[zero & (q0 == 0), :, 1] = np.array([1.0, 0.0, 0.0]) * scaling_l[zero & (q0 == 0), None]
    return load_ids, frac


def spec_from_pandapower(net: Any, units: list[tuple[str, int]] | None = None) -> PgmSpec:
    """The power-grid-model input of a pandapower net, through power-grid-model-io.

    Parameters
    ----------
    net : pandapowerNet
        The net (not changed).
    units : list of (element, index), optional
        The controllable ``sgen`` / ``storage`` elements; default: those of
        :func:`~feedbackopt.grid.pandapower_convert.pandapower_units` (in-service
        sgens).

    Returns
    -------
    PgmSpec

    Raises
    ------
    InvalidArgumentError
        For elements power-grid-model cannot model (named, with the engine that can).
    """
    pgm: Any = require_module("power_grid_model", "grid")
    pgm_io: Any = require_module("power_grid_model_io.converters", "grid")
    from ..pandapower_convert import pandapower_limits

    units = _check_units(net, units)
    tables = _pp_tables(net)
    notes: list[str] = []
    _switch_off_dead_buses(net, tables, notes)
    storage = _take_unconverted(tables)
    _fill_vector_groups(tables)
    _raise_i0_to_iron_losses(tables, notes)
    if _neutral_untyped_taps(tables):
        notes.append("transformers with tap_changer_type = None have no tap changer in "
                     "pandapower: their tap is set to neutral")
    _wye_loads(tables)
    conv, data = _convert(pgm, pgm_io, net, tables)
    # storage: controlled ones are generators, the others constant-power loads
    unit_gen_id = _add_storage(pgm, conv, data, storage, units, notes)
    unit_ids = _unit_ids(conv, units, unit_gen_id)
    load_ids, frac = _load_parts(net, conv, data[pgm.ComponentType.sym_load]
                                 if len(net.load) else None)
    lim = pandapower_limits(net, units)
    table = lim["units"]
    t3 = net.trafo3w if "trafo3w" in net else pd.DataFrame()
    return PgmSpec(
        data=data, unit_ids=np.asarray(unit_ids, dtype=np.int64), load_ids=load_ids,
        load_fraction=frac, node_labels=[str(i) for i in net.bus.index],
        line_labels=[str(i) for i in net.line.index],
        transformer_labels=[str(i) for i in net.trafo.index],
        three_winding_labels=[f"3w{i}" for i in t3.index],
        v_min=np.asarray(lim["v_min"], dtype=float), v_max=np.asarray(lim["v_max"], dtype=float),
        line_max_loading=np.asarray(lim["line_max_loading"], dtype=float),
        transformer_max_loading=np.asarray(lim["transformer_max_loading"], dtype=float),
        three_winding_max_loading=_limit(t3, 100.0), units=table, network=net, notes=notes)
