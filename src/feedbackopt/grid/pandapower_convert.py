"""Conversions between :class:`GridNetwork` and pandapower nets, and the limits of a pandapower net.

``to_pandapower`` lets a network of grid-feedback-optimizer's format run on
pandapower (and its OPF); ``from_pandapower`` lets a pandapower net run on
power-grid-model. Both model a line as a pi section and a two-winding transformer
from its short-circuit and no-load data; differences that remain are the
engines' own (pandapower's ideal ``ext_grid`` against power-grid-model's source
behind ``sk``; run pandapower with ``trafo_model="pi"`` for the same transformer
model).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from ..errors import InvalidArgumentError, require_module
from .engines._pgm_input import IDEAL_SOURCE_SK
from .network import GridNetwork

__all__ = ["to_pandapower", "from_pandapower", "pandapower_limits", "pandapower_units"]



def to_pandapower(network: GridNetwork, *, frequency: float = 50.0) -> Any:
    """A pandapower net with the same buses, lines, transformers, source, loads and units.

    The controllable units become ``sgen`` 0 .. m-1 (in the order of
    ``network.generators``), with ``max_p_mw``, ``min_p_mw``, ``sn_mva`` and
    ``controllable=True`` for pandapower's OPF; the voltage band becomes
    ``min_vm_pu`` / ``max_vm_pu`` and every branch gets ``max_loading_percent = 100``.

    Parameters
    ----------
    network : GridNetwork
        The network.
    frequency : float
        System frequency (Hz), to turn ``tan1`` into a shunt conductance.

    Returns
    -------
    pandapowerNet
    """
    pp = require_module("pandapower", "grid")
    net = pp.create_empty_network(name=network.name, f_hz=frequency)  # type: ignore[attr-defined]
    b = network.buses
    for i in range(network.n_buses):
        pp.create_bus(net, vn_kv=b["u_rated"].iloc[i] / 1e3, index=i,  # type: ignore[attr-defined]
                      min_vm_pu=b["u_pu_min"].iloc[i], max_vm_pu=b["u_pu_max"].iloc[i])
    ln = network.lines
    for i in range(network.n_lines):
        r = ln.iloc[i]
        c = r.c1
        pp.create_line_from_parameters(  # type: ignore[attr-defined]
            net, int(r.from_bus), int(r.to_bus), length_km=1.0, r_ohm_per_km=r.r1,
            x_ohm_per_km=r.x1, c_nf_per_km=c * 1e9, max_i_ka=r.i_n / 1e3,
            g_us_per_km=r.tan1 * 2 * np.pi * frequency * c * 1e6, max_loading_percent=100.0,
            index=i)
    t = network.transformers
    for i in range(network.n_transformers):
        r = t.iloc[i]
        side = "hv" if int(r.tap_side) == 0 else "lv"
        v_side = r.u1 if side == "hv" else r.u2
        pp.create_transformer_from_parameters(  # type: ignore[attr-defined]
            net, int(r.from_bus), int(r.to_bus), sn_mva=r.sn / 1e6, vn_hv_kv=r.u1 / 1e3,
            vn_lv_kv=r.u2 / 1e3, vkr_percent=r.pk / r.sn * 100, vk_percent=r.uk * 100,
            pfe_kw=r.p0 / 1e3, i0_percent=r.i0 * 100, shift_degree=float(r.clock) * 30.0,
            tap_side=side, tap_neutral=float(r.tap_nom), tap_min=float(r.tap_min),
            tap_max=float(r.tap_max), tap_pos=float(r.tap_pos),
            tap_step_percent=r.tap_size / v_side * 100 if r.tap_size else np.nan,
            tap_changer_type="Ratio" if r.tap_size else None,
            max_loading_percent=100.0, index=i)
    s = network.sources
    for i in range(len(s)):
        pp.create_ext_grid(net, int(s["bus"].iloc[i]), vm_pu=s["u_ref_pu"].iloc[i],  # type: ignore[attr-defined]
                           s_sc_max_mva=s["sk"].iloc[i] / 1e6, rx_max=s["rx_ratio"].iloc[i])
    ld = network.loads
    for i in range(len(ld)):
        pp.create_load(net, int(ld["bus"].iloc[i]), p_mw=ld["p_norm"].iloc[i] / 1e6,  # type: ignore[attr-defined]
                       q_mvar=ld["q_norm"].iloc[i] / 1e6)
    g = network.generators
    for i in range(len(g)):
        r = g.iloc[i]
        sn = r.s_inv / 1e6 if not np.isnan(r.s_inv) else np.nan
        pp.create_sgen(net, int(r.bus), p_mw=r.p_norm / 1e6, q_mvar=r.q_norm / 1e6,  # type: ignore[attr-defined]
                       sn_mva=sn, max_p_mw=r.p_max / 1e6, min_p_mw=r.p_min / 1e6,
                       max_q_mvar=(r.q_max if not np.isnan(r.q_max) else
                                   (r.s_inv if not np.isnan(r.s_inv) else np.nan)) / 1e6,
                       min_q_mvar=(r.q_min if not np.isnan(r.q_min) else
                                   (-r.s_inv if not np.isnan(r.s_inv) else np.nan)) / 1e6,
                       controllable=True, index=i)
    return net


def _switch_state(net: Any) -> tuple[set[int], set[int]]:
    """Lines and transformers cut out by open switches; error on closed bus-bus switches."""
    open_lines: set[int] = set()
    open_trafos: set[int] = set()
    if "switch" not in net or len(net.switch) == 0:
        return open_lines, open_trafos
    sw = net.switch
    for idx, row in sw.iterrows():
        if row.et == "b" and bool(row.closed):
            raise InvalidArgumentError(
                f"switch {idx} is a closed bus-bus switch: converting it to power-grid-model is "
                "not supported; run this net with engine='pandapower'"
            )
        if not bool(row.closed):
            if row.et == "l":
                open_lines.add(int(row.element))
            elif row.et == "t":
                open_trafos.add(int(row.element))
    return open_lines, open_trafos


def from_pandapower(net: Any) -> GridNetwork:
    """Convert a pandapower net to a :class:`GridNetwork` (to run it on power-grid-model).

    Supported: ``bus``, ``line``, two-winding ``trafo``, ``ext_grid``, ``load``,
    ``sgen`` (in-service sgens become the controllable units, in the order of
    ``net.sgen``), ``storage`` (as constant loads), open line/transformer switches.
    Anything else that would change the power flow (closed bus-bus switches, ``gen``,
    ``shunt``, ``trafo3w``, ``ward``, ``xward``, ``impedance``, ``dcline``) is an
    error that names it.

    Parameters
    ----------
    net : pandapowerNet
        The net.

    Returns
    -------
    GridNetwork
        Buses in the order of ``net.bus.index`` (positions 0..n-1).
    """
    for table in ("gen", "shunt", "trafo3w", "ward", "xward", "impedance", "dcline"):
        if table in net and len(net[table]) and net[table]["in_service"].any():
            raise InvalidArgumentError(
                f"the pandapower net has in-service {table!r} elements, which the conversion to "
                "power-grid-model does not support; run it with engine='pandapower'"
            )
    open_lines, open_trafos = _switch_state(net)
    pos = {int(b): i for i, b in enumerate(net.bus.index)}
    bus = net.bus
    buses = pd.DataFrame({
        "u_rated": bus["vn_kv"].to_numpy(float) * 1e3,
        "u_pu_min": bus["min_vm_pu"].to_numpy(float) if "min_vm_pu" in bus else 0.95,
        "u_pu_max": bus["max_vm_pu"].to_numpy(float) if "max_vm_pu" in bus else 1.05,
    })
    buses["u_pu_min"] = buses["u_pu_min"].fillna(0.95)
    buses["u_pu_max"] = buses["u_pu_max"].fillna(1.05)
    if "name" in bus:  # kept for messages (grid.labels), not part of the electrical model
        buses["name"] = _text_names(bus["name"])
    f_hz = float(net.f_hz)
    ln = net.line[net.line["in_service"] & ~net.line.index.isin(list(open_lines))]
    length = ln["length_km"].to_numpy(float)
    par = ln["parallel"].to_numpy(float)
    c = ln["c_nf_per_km"].to_numpy(float) * 1e-9 * length * par
    g_s = (ln["g_us_per_km"].to_numpy(float) if "g_us_per_km" in ln else 0.0) * 1e-6 * length * par
    b_s = 2 * np.pi * f_hz * c
    lines = pd.DataFrame({
        "from_bus": [pos[int(x)] for x in ln["from_bus"]],
        "to_bus": [pos[int(x)] for x in ln["to_bus"]],
        "r1": ln["r_ohm_per_km"].to_numpy(float) * length / par,
        "x1": ln["x_ohm_per_km"].to_numpy(float) * length / par,
        "c1": c,
        "tan1": np.divide(g_s, b_s, out=np.zeros_like(b_s), where=b_s > 0),
        "i_n": ln["max_i_ka"].to_numpy(float) * 1e3 * ln["df"].to_numpy(float) * par,
    })
    if "name" in ln:  # kept for messages like the buses' names
        lines["name"] = _text_names(ln["name"])
    tr = net.trafo[net.trafo["in_service"] & ~net.trafo.index.isin(list(open_trafos))]
    if len(tr) and (tr["parallel"] != 1).any():
        raise InvalidArgumentError("trafo with parallel != 1: not supported by the conversion")
    transformers = _transformer_table(tr, pos)
    if "name" in tr and len(tr):
        transformers["name"] = _text_names(tr["name"])
    eg = net.ext_grid[net.ext_grid["in_service"]]
    if (eg["va_degree"].abs() > 1e-12).any():
        raise InvalidArgumentError("ext_grid with va_degree != 0 is not supported by the conversion")
    sources = pd.DataFrame({"bus": [pos[int(x)] for x in eg["bus"]],
                            "u_ref_pu": eg["vm_pu"].to_numpy(float),
                            "sk": IDEAL_SOURCE_SK, "rx_ratio": 0.1})
    load_rows = []
    ld = net.load[net.load["in_service"]]
    for _, r in ld.iterrows():
        load_rows.append({"bus": pos[int(r.bus)], "p_norm": r.p_mw * r.scaling * 1e6,
                          "q_norm": r.q_mvar * r.scaling * 1e6})
    if "storage" in net:
        for _, r in net.storage[net.storage["in_service"]].iterrows():
            load_rows.append({"bus": pos[int(r.bus)], "p_norm": r.p_mw * r.scaling * 1e6,
                              "q_norm": r.q_mvar * r.scaling * 1e6})
    units, _ = pandapower_units(net)
    units = [u for u in units if u[0] == "sgen"]
    chosen = {i for _, i in units}
    for i, r in net.sgen[net.sgen["in_service"]].iterrows():
        if int(i) not in chosen:  # an uncontrolled sgen: a fixed (negative) load
            load_rows.append({"bus": pos[int(r.bus)], "p_norm": -r.p_mw * r.scaling * 1e6,
                              "q_norm": -r.q_mvar * r.scaling * 1e6})
    loads = pd.DataFrame(load_rows, columns=["bus", "p_norm", "q_norm"])
    extra: dict[str, pd.DataFrame] = {}
    if units:  # no sgen: the network's empty generator table (the engine then says so)
        gens = pandapower_limits(net, units)["units"].drop(columns=["p_now", "element", "index"])
        gens["bus"] = [pos[int(x)] for x in gens["bus"]]
        extra["generators"] = gens
    return GridNetwork(buses=buses, lines=lines, transformers=transformers, sources=sources,
                       loads=loads, name=str(net.name or "pandapower"), **extra)


def _text_names(column: pd.Series) -> list[str | None]:
    """A pandapower ``name`` column as text, None where a row has no name."""
    return [n if isinstance(n, str) and n.strip() else None for n in column]


def _transformer_table(tr: pd.DataFrame, pos: dict[int, int]) -> pd.DataFrame:
    """power-grid-model's two-winding transformers from pandapower's in-service ``trafo`` rows."""
    rows = []
    for idx, r in tr.iterrows():
        side = 0 if r.get("tap_side", "hv") in ("hv", None) or pd.isna(r.get("tap_side")) else 1
        v_side = r.vn_hv_kv if side == 0 else r.vn_lv_kv
        step = r.get("tap_step_percent", np.nan)
        has_tap = not pd.isna(step) and not pd.isna(r.get("tap_pos", np.nan))
        if r.get("tap_step_degree", 0) and not pd.isna(r.get("tap_step_degree", np.nan)):
            raise InvalidArgumentError(f"trafo {idx}: phase-shifting taps are not supported")
        shift = float(r.shift_degree)
        if abs(shift / 30.0 - round(shift / 30.0)) > 1e-9:
            raise InvalidArgumentError(
                f"trafo {idx}: shift_degree = {shift:g} is not a multiple of 30 degrees"
            )
        rows.append({
            "from_bus": pos[int(r.hv_bus)], "to_bus": pos[int(r.lv_bus)],
            "u1": r.vn_hv_kv * 1e3, "u2": r.vn_lv_kv * 1e3, "sn": r.sn_mva * 1e6,
            "uk": r.vk_percent / 100, "pk": r.vkr_percent / 100 * r.sn_mva * 1e6,
            "i0": r.i0_percent / 100, "p0": r.pfe_kw * 1e3,
            "winding_from": 2.0, "winding_to": 1.0, "clock": round(shift / 30.0) % 12,
            "tap_side": float(side),
            "tap_pos": float(r.tap_pos) if has_tap else 0.0,
            "tap_nom": float(r.tap_neutral) if has_tap else 0.0,
            "tap_min": float(r.tap_min) if has_tap else 0.0,
            "tap_max": float(r.tap_max) if has_tap else 0.0,
            "tap_size": step / 100 * v_side * 1e3 if has_tap else 0.0,
        })
    return pd.DataFrame(rows, columns=list(rows[0]) if rows else ["from_bus", "to_bus",
                        "u1", "u2", "sn", "uk", "pk"])


def _col(df: pd.DataFrame, name: str, default: float) -> np.ndarray:
    if name in df:
        return df[name].to_numpy(dtype=float)
    return np.full(len(df), default)


#: the elements a controller can drive, and the sign that turns pandapower's p_mw into generation
UNIT_ELEMENTS = {"sgen": 1.0, "storage": -1.0}


def _flag(row: pd.Series, name: str, default: bool) -> bool:
    """A boolean column of a pandapower element (NaN or missing: ``default``)."""
    value = row.get(name, default)
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return default
    return bool(value)


def pandapower_units(net: Any, units: list[tuple[str, int]] | None = None
                     ) -> tuple[list[tuple[str, int]], list[str]]:
    """The controllable units of a pandapower net, checked, and what was left out.

    Default selection: the in-service ``sgen`` whose ``controllable`` is True; if
    none is (pandapower fills the column with False unless told otherwise, and many
    nets have no such column), every in-service ``sgen``. Then every in-service
    ``storage`` whose ``controllable`` is True. An element left out keeps its fixed
    injection ``p_mw * scaling`` in the power flow. Units given explicitly must
    exist, be ``sgen`` or ``storage`` and be in service.

    Parameters
    ----------
    net : pandapowerNet
        The net.
    units : list of (element, index), optional
        Explicit units.

    Returns
    -------
    units : list of (element, index)
    notes : list of str
        One line per group of elements left out, naming the field that left them out.

    Raises
    ------
    InvalidArgumentError
        For an explicit unit that is not an in-service sgen or storage of the net.
    """
    notes: list[str] = []
    if units is None:
        chosen: list[tuple[str, int]] = []
        for element in ("sgen", "storage"):
            if element not in net or len(net[element]) == 0:
                continue
            table = net[element]
            on = table["in_service"].to_numpy(dtype=bool)
            marked = np.array([_flag(r, "controllable", False) for _, r in table.iterrows()])
            off = [int(i) for i in table.index[~on]]
            if element == "sgen" and not (marked & on).any():
                take = on
            else:
                take = on & marked
            fixed = [int(i) for i in table.index[on & ~take]]
            chosen += [(element, int(i)) for i in table.index[take]]
            if off:
                notes.append(f"{len(off)} {element} out of service (in_service = False), left "
                             f"out: {_short(off)}")
            if fixed:
                notes.append(f"{len(fixed)} {element} not controlled (controllable is not True; "
                             f"fixed injection p_mw * scaling): {_short(fixed)}")
        return chosen, notes
    checked: list[tuple[str, int]] = []
    for k, item in enumerate(units):
        try:
            element, idx = item
        except (TypeError, ValueError):
            raise InvalidArgumentError(
                f"units[{k}] = {item!r}: expected an (element, index) pair such as ('sgen', 0)"
            ) from None
        if element not in UNIT_ELEMENTS:
            raise InvalidArgumentError(
                f"units[{k}] = {(element, idx)!r}: only 'sgen' and 'storage' can be controlled"
            )
        if element not in net or idx not in net[element].index:
            raise InvalidArgumentError(f"units[{k}]: net.{element} has no index {idx!r}")
        if not bool(net[element].at[idx, "in_service"]):
            raise InvalidArgumentError(
                f"units[{k}] = {(element, idx)!r}: net.{element}.in_service is False; an "
                "out-of-service element cannot be controlled"
            )
        if (element, int(idx)) in checked:
            raise InvalidArgumentError(f"units[{k}] = {(element, idx)!r} is listed twice")
        checked.append((element, int(idx)))
    return checked, notes


def _short(ids: list[int], n: int = 8) -> str:
    text = ", ".join(str(i) for i in ids[:n])
    return text + (f", ... ({len(ids)} in all)" if len(ids) > n else "")


def _number(row: pd.Series, name: str) -> float:
    value = row.get(name, np.nan)
    try:
        return float(value) if value is not None else np.nan
    except (TypeError, ValueError):
        return np.nan


def pandapower_limits(net: Any, units: list[tuple[str, int]]) -> dict[str, Any]:
    """Limits and cost data of a pandapower net's units, buses and branches (SI units).

    A unit's set-point is the power it injects at its bus (W, var; for a storage,
    generation is ``-p_mw``): what pandapower reports as ``res_sgen.p_mw``, and
    what power-grid-model's ``p_specified`` means, so that a set-point means the
    same on both engines. pandapower injects ``p_mw * scaling``; the net's
    ``scaling`` therefore sets the unit's operating point *before* control,
    ``p_now = p_mw * scaling``, and the engine writes a set-point as
    ``p_mw = set-point, scaling = 1``.

    Per unit: ``p_max = max_p_mw`` (else ``p_now``: the available power, curtailment
    only), ``p_rated`` (the rating a day's PV profile scales: ``max_p_mw``, else ``p_mw``
    without its ``scaling``), ``p_min = min_p_mw`` (else 0), ``s_inv = sn_mva`` (the inverter rating;
    else ``max(|p_max|, |p_min|) / 0.9``, a typical sizing), ``q_min``/``q_max`` from
    ``min_q_mvar``/``max_q_mvar`` (else none: the rating bounds Q). The P and Q limits
    bound the injection, as in pandapower's OPF. For storage, generation is
    ``-p_mw``: bounds ``[-max_p_mw, -min_p_mw]`` (else ``[-sn_mva, sn_mva]``).
    Costs are the peer's defaults (c2_p 1, c2_q 0.1, p_norm = p_max, q_norm = 0).
    Buses: ``min_vm_pu``/``max_vm_pu`` (else 0.95/1.05). Branches:
    ``max_loading_percent / 100`` (else 1.0).

    Parameters
    ----------
    net : pandapowerNet
        The net.
    units : list of (element, index)
        The controllable units (see :func:`pandapower_units`).

    Returns
    -------
    dict
        ``units`` (a table like :attr:`GridNetwork.generators`, ``bus`` being the
        pandapower bus index, plus ``element`` and ``index``), ``v_min``, ``v_max``,
        ``line_max_loading``, ``transformer_max_loading``.

    Raises
    ------
    InvalidArgumentError
        Naming the element and the field: a non-finite ``p_mw``/``q_mvar``/``scaling``,
        a negative ``sn_mva``, ``min_p_mw > max_p_mw``, ``min_q_mvar > max_q_mvar``, a
        reactive capability curve (``reactive_capability_curve = True``, not supported).
    """
    rows = []
    for element, idx in units:
        r = net[element].loc[idx]
        name = f"net.{element}[{idx}]"
        sign = UNIT_ELEMENTS[element]
        for field in ("p_mw", "q_mvar", "scaling"):
            if field in r and not np.isfinite(_number(r, field)):
                raise InvalidArgumentError(f"{name}.{field} = {r.get(field)!r} is not a finite number")
        if _flag(r, "reactive_capability_curve", False):
            raise InvalidArgumentError(
                f"{name}.reactive_capability_curve is True: Q capability curves are not "
                "supported; give min_q_mvar / max_q_mvar (or sn_mva) instead"
            )
        scaling = _number(r, "scaling") if "scaling" in r else 1.0
        p_now = sign * _number(r, "p_mw") * scaling * 1e6
        mx, mn = _number(r, "max_p_mw"), _number(r, "min_p_mw")
        sn = _number(r, "sn_mva")
        if not np.isnan(sn) and sn < 0:
            raise InvalidArgumentError(f"{name}.sn_mva = {sn:g} is negative")
        if not np.isnan(mx) and not np.isnan(mn) and mn > mx:
            raise InvalidArgumentError(f"{name}: min_p_mw = {mn:g} > max_p_mw = {mx:g}")
        if element == "sgen":
            p_max = mx * 1e6 if not np.isnan(mx) else max(p_now, 0.0)
            p_min = mn * 1e6 if not np.isnan(mn) else 0.0
        else:
            s_w = sn * 1e6 if not np.isnan(sn) else 0.0
            p_max = -mn * 1e6 if not np.isnan(mn) else s_w
            p_min = -mx * 1e6 if not np.isnan(mx) else -s_w
        p_min = min(p_min, p_max)
        s_inv = sn * 1e6 if not np.isnan(sn) else max(abs(p_max), abs(p_min)) / 0.9
        q_max, q_min = _number(r, "max_q_mvar"), _number(r, "min_q_mvar")
        if not np.isnan(q_max) and not np.isnan(q_min) and q_min > q_max:
            raise InvalidArgumentError(f"{name}: min_q_mvar = {q_min:g} > max_q_mvar = {q_max:g}")
        rows.append({
            "bus": int(r.bus), "p_max": p_max, "p_min": p_min,
            "s_inv": s_inv if s_inv > 0 else np.nan,
            "q_min": q_min * 1e6, "q_max": q_max * 1e6,
            "pf_min": np.nan, "p_norm": p_max if p_min >= 0 else (p_min if p_max <= 0 else 0.0),
            "q_norm": 0.0, "c1_p": 0.0, "c2_p": 1.0, "c1_q": 0.0, "c2_q": 0.1,
            "p_now": p_now, "element": element, "index": int(idx),
            # the rating a day's profile scales: max_p_mw, else p_mw without its scaling
            "p_rated": (p_max if element != "sgen" or not np.isnan(mx)
                        else max(sign * _number(r, "p_mw") * 1e6, 0.0)),
        })
    table = pd.DataFrame(rows, columns=["bus", "p_max", "p_min", "s_inv", "q_min", "q_max",
                                        "pf_min", "p_norm", "q_norm", "c1_p", "c2_p", "c1_q",
                                        "c2_q", "p_now", "element", "index", "p_rated"])
    trafo = net.trafo
    return {
        "units": table,
        "v_min": np.nan_to_num(_col(net.bus, "min_vm_pu", 0.95), nan=0.95),
        "v_max": np.nan_to_num(_col(net.bus, "max_vm_pu", 1.05), nan=1.05),
        "line_max_loading": np.nan_to_num(_col(net.line, "max_loading_percent", 100.0),
                                          nan=100.0) / 100.0,
        "transformer_max_loading": np.nan_to_num(_col(trafo, "max_loading_percent", 100.0),
                                                 nan=100.0) / 100.0,
    }
