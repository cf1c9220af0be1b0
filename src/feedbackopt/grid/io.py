"""Loaders: grid-feedback-optimizer's JSON / Excel files and pandapower nets.

Every loader returns a :class:`~feedbackopt.grid.network.GridNetwork`, and every
problem found in a file is an :class:`~feedbackopt.errors.InvalidArgumentError`
that names the element and the field (``renew_gens[3].p_max``), never a silent
mix-up.
"""

from __future__ import annotations

import json
import math
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import InvalidArgumentError, InvalidTypeError
from .network import TABLES, GridNetwork

__all__ = ["DATA_DIR", "example_network", "from_peer_dict", "read_peer_json",
           "read_peer_excel", "load_network", "check_pandapower_net", "is_simbench_code",
           "load_simbench"]

#: the example networks shipped with feedbackopt: grid-feedback-optimizer's (MIT licence,
#: see LICENSE-grid-feedback-optimizer there)
DATA_DIR = Path(__file__).parent / "data"

#: the peer's table names -> ours
PEER_TABLES = {"buses": "buses", "lines": "lines", "transformers": "transformers",
               "sources": "sources", "renew_gens": "generators", "loads": "loads"}
_REQUIRED_TABLES = ("buses", "sources")
#: fields of the peer's schema that we read (plus "index", which is ignored)
_PEER_FIELDS: dict[str, tuple[str, ...]] = {
    "buses": ("u_rated", "u_pu_max", "u_pu_min"),
    "lines": ("from_bus", "to_bus", "r1", "x1", "c1", "tan1", "i_n"),
    "transformers": ("from_bus", "to_bus", "u1", "u2", "sn", "uk", "pk", "i0", "p0",
                     "winding_from", "winding_to", "clock", "tap_side", "tap_min", "tap_max",
                     "tap_size", "tap_pos", "tap_nom"),
    "sources": ("bus", "u_ref_pu", "sk", "rx_ratio"),
    "renew_gens": ("bus", "p_max", "s_inv", "q_min", "q_max", "pf_min", "p_min", "q_norm",
                   "p_norm", "c1_p", "c2_p", "c1_q", "c2_q"),
    "loads": ("bus", "p_norm", "q_norm"),
}
#: fields the peer requires (its pydantic models have no default for them)
_PEER_REQUIRED: dict[str, tuple[str, ...]] = {
    "buses": ("u_rated", "u_pu_max", "u_pu_min"),
    "lines": ("from_bus", "to_bus", "r1", "x1", "c1", "tan1", "i_n"),
    "transformers": ("from_bus", "to_bus", "u1", "u2", "sn", "uk", "pk", "i0", "p0",
                     "winding_from", "winding_to", "clock", "tap_side", "tap_min", "tap_max",
                     "tap_size"),
    "sources": ("bus", "u_ref_pu"),
    "renew_gens": ("bus", "p_max"),
    "loads": ("bus", "p_norm", "q_norm"),
}


def _is_missing(value: Any) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def from_peer_dict(data: dict[str, Any], *, name: str = "network",
                   strict_index: bool = False) -> GridNetwork:
    """Build a network from grid-feedback-optimizer's schema (a parsed JSON file).

    Parameters
    ----------
    data : dict
        ``{"buses": [...], "lines": [...], "transformers": [...], "sources": [...],
        "renew_gens": [...], "loads": [...]}``, each a list of records. Buses are
        referenced by position in ``buses``.
    name : str
        Label of the network.
    strict_index : bool
        The peer ignores the ``index`` fields; so do we, with a warning when they
        are duplicated or differ from the position (a sign that a file author meant
        them as ids). With ``strict_index=True`` that is an error instead.

    Returns
    -------
    GridNetwork

    Raises
    ------
    InvalidArgumentError
        Naming the element and field: unknown tables or fields, missing required
        fields, non-numeric values, references to no bus, ``p_min > p_max`` etc.
    """
    if not isinstance(data, dict):
        raise InvalidTypeError(f"a network file must hold a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - set(PEER_TABLES))
    if unknown:
        raise InvalidArgumentError(
            f"unknown table {unknown[0]!r} in the network (known: {', '.join(PEER_TABLES)})"
        )
    for table in _REQUIRED_TABLES:
        if table not in data:
            raise InvalidArgumentError(f"the network has no {table!r} table")
    tables: dict[str, pd.DataFrame] = {}
    for peer_table, ours in PEER_TABLES.items():
        records = data.get(peer_table, [])
        if records is None:
            records = []
        if not isinstance(records, list):
            raise InvalidArgumentError(
                f"{peer_table} must be a list of records, got {type(records).__name__}"
            )
        fields = _PEER_FIELDS[peer_table]
        rows = []
        indices = []
        for i, rec in enumerate(records):
            if not isinstance(rec, dict):
                raise InvalidArgumentError(
                    f"{peer_table}[{i}] must be a record (object), got {type(rec).__name__}"
                )
            extra = sorted(set(rec) - set(fields) - {"index"})
            if extra:
                raise InvalidArgumentError(
                    f"{peer_table}[{i}]: unknown field {extra[0]!r} "
                    f"(known: index, {', '.join(fields)})"
                )
            for f in _PEER_REQUIRED[peer_table]:
                if f not in rec or _is_missing(rec[f]):
                    raise InvalidArgumentError(f"{peer_table}[{i}]: missing field {f!r}")
            row = {}
            for f in fields:
                v = rec.get(f)
                if _is_missing(v):
                    continue
                if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                    raise InvalidArgumentError(
                        f"{peer_table}[{i}].{f} = {v!r} is not a number"
                    )
                row[f] = float(v)
            rows.append(row)
            indices.append(rec.get("index"))
        _check_indices(peer_table, indices, strict_index)
        df = pd.DataFrame(rows, columns=[f for f in fields if f in TABLES[ours]])
        tables[ours] = df.astype(float)
    try:
        return GridNetwork(**tables, name=name)
    except InvalidArgumentError as exc:  # name the table the way the file does
        msg = str(exc).replace("generators[", "renew_gens[").replace("GridNetwork.", "")
        raise InvalidArgumentError(msg) from exc


def _check_indices(table: str, indices: list[Any], strict: bool) -> None:
    seen: dict[Any, int] = {}
    for pos, idx in enumerate(indices):
        if _is_missing(idx):
            continue
        if idx in seen:
            msg = (f"{table}[{pos}].index = {idx!r} duplicates {table}[{seen[idx]}].index; "
                   "the index field is ignored and elements are referenced by position")
        elif idx != pos:
            msg = (f"{table}[{pos}].index = {idx!r} differs from its position {pos}; the index "
                   "field is ignored and elements are referenced by position")
        else:
            seen[idx] = pos
            continue
        seen.setdefault(idx, pos)
        if strict:
            raise InvalidArgumentError(msg)
        warnings.warn(msg, UserWarning, stacklevel=4)


def read_peer_json(path: str | Path, *, strict_index: bool = False) -> GridNetwork:
    """Read a network file of grid-feedback-optimizer's JSON schema.

    Parameters
    ----------
    path : str or path
        The file.
    strict_index : bool
        Make duplicated or misplaced ``index`` fields an error (see :func:`from_peer_dict`,
        which also lists the schema and the errors).

    Returns
    -------
    GridNetwork
    """
    path = Path(path)
    data = _read_json(path)
    return from_peer_dict(data, name=path.stem, strict_index=strict_index)


def read_peer_excel(path: str | Path, *, strict_index: bool = False) -> GridNetwork:
    """Read a network workbook of grid-feedback-optimizer (one sheet per table).

    Empty cells are missing values. Needs ``openpyxl``.

    Parameters
    ----------
    path : str or path
        The workbook (``.xlsx``).
    strict_index : bool
        See :func:`from_peer_dict`.

    Returns
    -------
    GridNetwork
    """
    from ..errors import require_module

    require_module("openpyxl", "grid")
    path = Path(path)
    _check_readable(path)
    try:
        sheets = pd.read_excel(path, sheet_name=None, engine="openpyxl")
    except Exception as exc:  # noqa: BLE001 - zipfile, openpyxl and pandas raise many kinds
        raise InvalidArgumentError(
            f"network file {str(path)!r} is not an Excel workbook pandas can read: "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    data: dict[str, Any] = {}
    for sheet, df in sheets.items():
        df = df.dropna(how="all")
        records = []
        for rec in df.to_dict(orient="records"):
            clean = {}
            for k, v in rec.items():
                if isinstance(k, str) and k.startswith("Unnamed:") and _is_missing(v):
                    continue
                clean[str(k)] = None if _is_missing(v) else (
                    v.item() if isinstance(v, np.generic) else v)
            records.append(clean)
        data[str(sheet)] = records
    return from_peer_dict(data, name=path.stem, strict_index=strict_index)


def example_network(name: str) -> GridNetwork:
    """One of the example networks shipped with the package.

    Parameters
    ----------
    name : str
        "lv_97bus" (97 buses, 54 PV units, one 400 kVA transformer), "simple_example"
        or "simple_example_with_transformer": grid-feedback-optimizer's examples.

    Returns
    -------
    GridNetwork
    """
    path = DATA_DIR / f"{name}.json"
    if not path.exists():
        known = sorted(p.stem for p in DATA_DIR.glob("*.json"))
        raise InvalidArgumentError(f"no example network {name!r}; known: {', '.join(known)}"
                                   + _did_you_mean(str(name), known))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*index field is ignored")
        return read_peer_json(path)


#: a SimBench grid code, e.g. 1-MV-rural--2-sw, 1-MVLV-rural-all-0-sw, 1-LV-semiurb4--1-no_sw
_SIMBENCH_CODE = re.compile(r"^1-[A-Z]+(-[A-Z]+)?-[A-Za-z0-9]+-[A-Za-z0-9]*-[0-2]-(sw|no_sw)$")


def is_simbench_code(name: Any) -> bool:
    """Whether ``name`` looks like a SimBench grid code (``"1-MV-rural--2-sw"``).

    Parameters
    ----------
    name : object
        Anything (a network argument).

    Returns
    -------
    bool
    """
    return isinstance(name, str) and _SIMBENCH_CODE.match(name) is not None


def load_simbench(grid_code: str) -> Any:
    """A SimBench net by its code (simbench's ``get_simbench_net``, quietly; about 12 s).

    Parameters
    ----------
    grid_code : str
        E.g. ``"1-MV-rural--2-sw"``.

    Returns
    -------
    pandapowerNet
        With its profiles (``net.profiles``).

    Raises
    ------
    InvalidArgumentError
        If simbench does not know the code.
    MissingDependencyError
        If simbench is not installed (``pip install 'feedbackopt[simbench]'``).
    """
    from ..errors import require_module

    sb: Any = require_module("simbench", "simbench")
    if not isinstance(grid_code, str):
        raise InvalidArgumentError(f"grid_code must be a SimBench code (str), got {grid_code!r}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            net = sb.get_simbench_net(grid_code)
        except Exception as exc:  # noqa: BLE001 - simbench raises many kinds for a bad code
            raise InvalidArgumentError(
                f"{grid_code!r} is not a SimBench grid code simbench can build "
                f"({type(exc).__name__}: {exc})"
                + (_did_you_mean(grid_code, _simbench_codes()) or "; e.g. '1-MV-rural--2-sw'")
            ) from exc
    net.name = grid_code
    return net


def load_network(source: Any, *, strict_index: bool = False) -> GridNetwork | Any:
    """Load a network from a file, an object or a name.

    Parameters
    ----------
    source : GridNetwork, pandapower net, str or path
        A :class:`GridNetwork` (returned as is); a pandapower net (returned as is:
        run it with ``engine="pandapower"``); a path to grid-feedback-optimizer's JSON
        or Excel file, or to a pandapower JSON file; the name of an example shipped
        with the package (:func:`example_network`); or the name of a function of
        ``pandapower.networks`` (e.g. ``"case33bw"``); or a SimBench grid code
        (e.g. ``"1-MV-rural--0-sw"``, with the ``simbench`` extra; :func:`load_simbench`).
    strict_index : bool
        See :func:`from_peer_dict`.

    Returns
    -------
    GridNetwork or pandapowerNet
    """
    if isinstance(source, GridNetwork):
        return source
    if type(source).__name__ == "pandapowerNet":
        check_pandapower_net(source)
        return source
    if not isinstance(source, (str, Path)):
        raise InvalidTypeError(
            "network must be a GridNetwork, a pandapower net, a path or a pandapower.networks "
            f"name, got {type(source).__name__}"
        )
    path = Path(source)
    suffix = path.suffix.lower()
    if suffix in (".xlsx", ".xlsm", ".xls"):
        return read_peer_excel(path, strict_index=strict_index)
    if suffix == ".json":
        data = _read_json(path)
        if isinstance(data, dict) and ("_module" in data or "_object" in data):
            return _read_pandapower_json(path)
        return from_peer_dict(data, name=path.stem, strict_index=strict_index)
    if path.exists():
        raise InvalidArgumentError(
            f"cannot tell the format of {str(path)!r}: expected .json or .xlsx"
        )
    if (DATA_DIR / f"{source}.json").exists() and path.suffix == "":
        return example_network(str(source))
    if is_simbench_code(str(source)):
        return load_simbench(str(source))
    return _pandapower_networks(str(source))


def _check_readable(path: Path) -> None:
    if not path.exists():
        raise InvalidArgumentError(f"network file {str(path)!r} does not exist")
    if path.is_dir():
        raise InvalidArgumentError(f"network file {str(path)!r} is a folder, not a file")


def _read_json(path: Path) -> Any:
    """Parse a JSON file (UTF-8, or UTF-16/32 with a byte-order mark), naming it in errors."""
    _check_readable(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InvalidArgumentError(
            f"network file {str(path)!r} cannot be read: {exc.strerror or exc}"
        ) from exc
    try:
        # json.loads on bytes detects UTF-8, UTF-16 and UTF-32 (RFC 8259 / 4627)
        return json.loads(raw)
    except UnicodeDecodeError as exc:
        raise InvalidArgumentError(
            f"network file {str(path)!r} is not a JSON text file: no valid UTF-8, UTF-16 "
            f"or UTF-32 text at byte {exc.start}"
        ) from exc
    except json.JSONDecodeError as exc:
        raise InvalidArgumentError(f"{path} is not valid JSON: {exc}") from exc


def _read_pandapower_json(path: Path) -> Any:
    from ..errors import require_module

    pp: Any = require_module("pandapower", "grid")
    try:
        net = pp.from_json(str(path))
    except Exception as exc:  # noqa: BLE001 - pandapower raises many kinds on a bad file
        raise InvalidArgumentError(
            f"network file {str(path)!r} looks like a pandapower net (it has '_module' or "
            f"'_object') but pandapower cannot read it: {type(exc).__name__}: {exc}"
        ) from exc
    if type(net).__name__ != "pandapowerNet":
        raise InvalidArgumentError(
            f"network file {str(path)!r} holds a pandapower {type(net).__name__}, not a net"
        )
    check_pandapower_net(net, name=str(path))
    return net


def _did_you_mean(name: str, known: list[str]) -> str:
    """``"; did you mean 'x'?"`` for the closest known name (case ignored), or ""."""
    import difflib

    lower = {k.lower(): k for k in known}
    close = difflib.get_close_matches(name.lower(), list(lower), n=1, cutoff=0.75)
    if not close:  # every word of the name in a known one ("cigre_mv": create_cigre_network_mv)
        words = [w for w in re.split(r"[_\W]+", name.lower()) if w]
        close = sorted((k for k in lower if words and all(w in k for w in words)), key=len)[:1]
    return f"; did you mean {lower[close[0]]!r}?" if close else ""


def _simbench_codes() -> list[str]:
    """simbench's grid codes, for a "did you mean"; none without the simbench extra."""
    try:
        import simbench
    except ImportError:
        return []
    return list(simbench.collect_all_simbench_codes())


def _pandapower_networks(name: str) -> Any:
    import inspect

    from ..errors import require_module

    pn = require_module("pandapower.networks", "grid")
    func = None if name.startswith("_") else getattr(pn, name, None)
    if func is None or not inspect.isfunction(func):
        shipped = sorted(p.stem for p in DATA_DIR.glob("*.json"))
        raise InvalidArgumentError(
            f"network {name!r} is neither a file, a shipped example "
            f"({', '.join(shipped)}), a function "
            "of pandapower.networks nor a SimBench grid code (e.g. 1-MV-rural--0-sw)"
            + _did_you_mean(name, shipped + [n for n, f in vars(pn).items()
                                             if not n.startswith("_") and inspect.isfunction(f)]
                            + _simbench_codes())
        )
    try:
        net = func()
    except Exception as exc:  # noqa: BLE001 - whatever the function raises
        raise InvalidArgumentError(
            f"network {name!r}: pandapower.networks.{name}() failed: {type(exc).__name__}: {exc}"
        ) from exc
    if type(net).__name__ != "pandapowerNet":
        raise InvalidArgumentError(
            f"network {name!r}: pandapower.networks.{name}() returned a "
            f"{type(net).__name__}, not a pandapower net"
        )
    check_pandapower_net(net, name=name)
    return net


#: the element tables of a pandapower net the library reads (each must be a DataFrame)
_PANDAPOWER_TABLES = ("bus", "line", "trafo", "trafo3w", "ext_grid", "load", "sgen", "gen",
                      "storage", "shunt", "switch", "ward", "xward", "impedance", "dcline")


def _check_tables(net: Any, name: str) -> None:
    """Every element table the library reads is a DataFrame, with the columns it needs."""
    for table in _PANDAPOWER_TABLES:
        if table not in net:
            continue
        df = net[table]
        if not isinstance(df, pd.DataFrame):
            raise InvalidArgumentError(
                f"{name}: table {table!r} is a {type(df).__name__}, not a table (a DataFrame): "
                "the file is corrupted or was not written by pandapower.to_json")
    if "bus" not in net or not len(net.bus):
        raise InvalidArgumentError(f"{name}: the net has no buses (table 'bus' is missing or empty)")
    for table, cols in (("bus", ("vn_kv",)), ("line", ("from_bus", "to_bus")),
                        ("trafo", ("hv_bus", "lv_bus")), ("ext_grid", ("bus",))):
        if table in net and len(net[table]):
            missing = [c for c in cols if c not in net[table]]
            if missing:
                raise InvalidArgumentError(
                    f"{name}: table {table!r} lacks the column(s) {missing}: the file is "
                    "corrupted or not a pandapower net")


def check_pandapower_net(net: Any, *, name: str = "the pandapower net") -> None:
    """Check the physics of a pandapower net where it enters, naming the element and field.

    Parameters
    ----------
    net : pandapowerNet
        The net.
    name : str
        How the messages call it (a file name, a ``pandapower.networks`` name).

    Raises
    ------
    InvalidArgumentError
        If an element table is not a table or lacks its key columns (a corrupted file),
        or no in-service ``ext_grid`` (nor a ``gen`` with ``slack=True``) gives a
        reference bus, or an in-service line has a negative, NaN or infinite
        ``r_ohm_per_km`` or ``x_ohm_per_km``, or a ``length_km`` that is not > 0.
    """
    def in_service(df: Any) -> Any:
        return df[df["in_service"].astype(bool)] if "in_service" in df else df

    _check_tables(net, name)
    has_ext = "ext_grid" in net and len(in_service(net.ext_grid)) > 0
    gens = in_service(net.gen) if "gen" in net else None
    slack = (gens is not None and "slack" in gens
             and bool(gens["slack"].fillna(False).astype(bool).any()))
    if not has_ext and not slack:
        raise InvalidArgumentError(
            f"{name}: no in-service ext_grid (nor a gen with slack=True): the power flow "
            "has no reference bus"
        )
    if "line" not in net:
        return
    lines = in_service(net.line)
    for col, rule in (("r_ohm_per_km", ">= 0"), ("x_ohm_per_km", ">= 0"),
                      ("length_km", "> 0")):
        if col not in lines:
            continue
        vals = pd.to_numeric(lines[col], errors="coerce").to_numpy(dtype=float)
        ok = np.isfinite(vals) & ((vals >= 0) if rule == ">= 0" else (vals > 0))
        bad = np.flatnonzero(~ok)
        if bad.size:
            i = bad[0]
            raise InvalidArgumentError(
                f"{name}: line {lines.index[i]} has {col} = {vals[i]:g}; expected a finite "
                f"value {rule}"
            )
