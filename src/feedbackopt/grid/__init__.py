"""Feedback optimization on power distribution grids, over real power-flow engines.

``import feedbackopt.grid`` does not import power-grid-model or pandapower; they are
imported when a plant or loader needs them (``pip install 'feedbackopt[grid]'``).

* :func:`load_network` / :class:`GridNetwork`: networks from grid-feedback-optimizer's
  JSON and Excel files, pandapower nets and ``pandapower.networks``; the peer's example
  networks ship with the package (:func:`example_network`, :data:`DATA_DIR`);
  :func:`to_peer_json` writes any of them (a SimBench net too) in the peer's format;
* :class:`GridPlant`: set-points of PV inverters, batteries, EV chargers in, bus
  voltages (pu) and branch loadings (fraction) out, on power-grid-model (default)
  or pandapower, with the analytic sensitivity of the power flow;
* :func:`grid_problem` and its parts :func:`capability_set`, :func:`voltage_loading_set`,
  :func:`setpoint_cost`;
* :class:`ThreePhaseGridPlant` and :func:`three_phase_problem`: unbalanced three-phase
  nets (per-phase set-points, phase voltages, per-phase loadings, VUF), see
  :mod:`feedbackopt.grid.three_phase`.
"""

from .io import (
    DATA_DIR,
    example_network,
    from_peer_dict,
    load_network,
    read_peer_excel,
    read_peer_json,
)
from .network import GridNetwork
from .peer import to_peer_json
from .plant import GridPlant, PowerFlowSensitivity, finite_difference_jacobian
from .problems import capability_set, grid_problem, setpoint_cost, voltage_loading_set
from .three_phase.plant import ThreePhaseGridPlant
from .three_phase.problems import three_phase_problem

__all__ = [
    "DATA_DIR",
    "example_network",
    "GridNetwork",
    "load_network",
    "from_peer_dict",
    "read_peer_json",
    "read_peer_excel",
    "to_peer_json",
    "GridPlant",
    "PowerFlowSensitivity",
    "finite_difference_jacobian",
    "capability_set",
    "voltage_loading_set",
    "setpoint_cost",
    "grid_problem",
    "ThreePhaseGridPlant",
    "three_phase_problem",
]
