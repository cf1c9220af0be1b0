"""Names of a grid plant's outputs for messages, and the slack bus's band.

A message about an output row says which bus or branch it is, by position and by name
(``v[bus 96 'MV1.101 Bus 2']``), not ``y[96]``. :func:`grid_problem
<feedbackopt.grid.problems.grid_problem>` attaches these labels to the problem it builds
(``problem.output_names``), so the controllers' infeasibility messages use them, and warns when
a voltage band is put on a bus that no set-point can move (a bus held by the upstream grid, the
slack) while its voltage lies outside that band: every step would then be infeasible.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from .plant import GridPlant

__all__ = ["output_labels", "three_phase_output_labels", "slack_buses", "annotate_problem"]


def _names(table: Any, labels: list[str]) -> list[str | None]:
    """The ``name`` column of a pandapower table for the given index labels (None: no name)."""
    if table is None or "name" not in table:
        return [None] * len(labels)
    out: list[str | None] = []
    for label in labels:
        try:
            value = table.at[int(label), "name"]
        except (KeyError, ValueError):
            value = None
        out.append(str(value) if isinstance(value, str) and value.strip() else None)
    return out


def _positional_names(table: Any, labels: list[str]) -> list[str | None]:
    """The ``name`` column of a GridNetwork table for labels that are row positions."""
    names = table["name"].tolist() if table is not None and "name" in table else []
    return [str(names[int(b)]) if b.isdigit() and int(b) < len(names)
            and isinstance(names[int(b)], str) and names[int(b)].strip() else None
            for b in labels]


def _label(kind: str, what: str, position: int, label: str, name: str | None) -> str:
    ident = label if label == str(position) else f"{position} ({label})"
    return f"{kind}[{what} {ident}" + (f" {name!r}]" if name else "]")


def output_labels(plant: GridPlant) -> list[str]:
    """A label for every output of ``plant``, e.g. ``v[bus 96 'MV1.101 Bus 2']``.

    Buses and branches are named by their position among the outputs and, where the network
    has one (a pandapower net's ``name`` column), by their name.

    Parameters
    ----------
    plant : GridPlant
        The plant.

    Returns
    -------
    list of str
        One label per output, in the plant's order (``plant.n_outputs`` of them).
    """
    net = plant.network
    pandapower = type(net).__name__ == "pandapowerNet"
    buses = list(plant.bus_labels)
    lines = list(plant.line_labels)
    trafos = list(plant.transformer_labels)
    if pandapower:
        bus_names = _names(net.bus, buses)
        line_names = _names(net.line, lines)
        trafo_names = _names(net.trafo, trafos)
    else:  # a GridNetwork converted from pandapower keeps the names of its elements
        bus_names = _positional_names(getattr(net, "buses", None), buses)
        line_names = _positional_names(getattr(net, "lines", None), lines)
        trafo_names = _positional_names(getattr(net, "transformers", None), trafos)
    out = [_label("v", "bus", i, b, n) for i, (b, n) in enumerate(zip(buses, bus_names, strict=True))]
    out += [_label("loading", "line", i, b, n)
            for i, (b, n) in enumerate(zip(lines, line_names, strict=True))]
    out += [_label("loading", "transformer", i, b, n)
            for i, (b, n) in enumerate(zip(trafos, trafo_names, strict=True))]
    rest = list(plant.output_names())[len(out):]  # losses, source power, line ends
    if getattr(plant, "line_end_slice", None) is not None:  # loading[line 3 'Line 3' from]
        ends = [_label("loading", "line", i, b, n)[:-1] + f" {end}]" for end in ("from", "to")
                for i, (b, n) in enumerate(zip(lines, line_names, strict=True))]
        rest = rest[:len(rest) - len(ends)] + ends
    return out + rest


def three_phase_output_labels(plant: Any) -> list[str]:
    """A label for every output of a three-phase plant, e.g. ``v[bus 3 'Bus 3' b]``.

    Parameters
    ----------
    plant : ThreePhaseGridPlant
        The plant: phase voltages (bus-major, phases a, b, c), line and transformer phase
        loadings, then one voltage-unbalance factor per bus.

    Returns
    -------
    list of str
        One label per output, in the plant's order (``plant.n_outputs`` of them).
    """
    net = plant.network
    buses = [str(b) for b in plant.bus_labels]
    lines = [str(b) for b in plant.line_labels]
    trafos = [str(b) for b in plant.transformer_labels]
    pandapower = type(net).__name__ == "pandapowerNet"
    none: list[str | None] = [None]
    bus_names = _names(net.bus, buses) if pandapower else none * len(buses)
    line_names = _names(net.line, lines) if pandapower else none * len(lines)
    trafo_names = _names(net.trafo, trafos) if pandapower else none * len(trafos)
    phases = ("a", "b", "c")

    def per_phase(kind: str, what: str, labels: list[str], names: list[str | None]) -> list[str]:
        return [_label(kind, what, i, b, n)[:-1] + f" {ph}]"
                for i, (b, n) in enumerate(zip(labels, names, strict=True)) for ph in phases]

    out = per_phase("v", "bus", buses, bus_names)
    out += per_phase("loading", "line", lines, line_names)
    out += per_phase("loading", "transformer", trafos, trafo_names)
    out += [_label("vuf", "bus", i, b, n) for i, (b, n) in enumerate(zip(buses, bus_names,
                                                                          strict=True))]
    return out


def slack_buses(plant: GridPlant) -> list[tuple[int, float]]:
    """The buses whose voltage the upstream grid holds: (position, voltage in pu).

    Parameters
    ----------
    plant : GridPlant
        The plant.

    Returns
    -------
    list of (int, float)
        Each source bus (a GridNetwork's ``sources``, a pandapower net's in-service
        ``ext_grid``) among the plant's measured buses, with its set voltage.
    """
    net = plant.network
    where = {label: i for i, label in enumerate(plant.bus_labels)}
    out: list[tuple[int, float]] = []
    if type(net).__name__ == "pandapowerNet":
        eg = net.ext_grid
        if "in_service" in eg:
            eg = eg[eg["in_service"].astype(bool)]
        for bus, vm in zip(eg["bus"], eg["vm_pu"], strict=True):
            if str(int(bus)) in where:
                out.append((where[str(int(bus))], float(vm)))
        return out
    sources = getattr(net, "sources", None)
    if sources is None:
        return out
    for bus, vm in zip(sources["bus"], sources["u_ref_pu"], strict=True):
        pos = where.get(str(int(bus)), int(bus) if int(bus) < plant.n_buses else None)
        if pos is not None:
            out.append((int(pos), float(vm)))
    return out


def annotate_problem(problem: Any, plant: GridPlant, *, stacklevel: int = 2) -> None:
    """Attach ``plant``'s output labels to ``problem``; warn about a slack outside its band.

    Parameters
    ----------
    problem : Problem
        A grid problem whose outputs are ``plant``'s.
    plant : GridPlant
        The plant.
    stacklevel : int
        Of the warning (2: the caller of the caller).
    """
    labels = output_labels(plant)
    if len(labels) == problem.n_outputs:
        problem.output_names = labels
    y_set = problem.output_set
    lower = getattr(y_set, "lower_rows", None)
    upper = getattr(y_set, "upper_rows", None)
    if lower is None or upper is None or np.size(lower) != len(labels):
        return
    for pos, vm in slack_buses(plant):
        lo, hi = float(lower[pos]), float(upper[pos])
        if not lo - 1e-9 <= vm <= hi + 1e-9:
            warnings.warn(
                f"{labels[pos]} is the slack: the upstream grid holds it at {vm:g} pu, outside "
                f"its band [{lo:g}, {hi:g}], and no set-point can move it, so every step QP is "
                "infeasible there; widen its band (v_min / v_max per bus) or leave it out "
                "(a band of [-inf, inf] at that bus)", UserWarning, stacklevel=stacklevel + 1)
