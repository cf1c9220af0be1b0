"""The closed loop against pandapower's own AC OPF (``pandapower.runopp``) of the same problem.

Shared by ``tests/test_opf_reference.py`` and ``benchmarks/bench_opf_reference.py``.

The problem, posed once on a pandapower net and read by both sides:

* **Net.** A SimBench MV code (default ``1-MV-rural--0-sw``) with every ``sgen``'s ``p_mw``
  and ``sn_mva`` times ``pv`` (``scaling`` folded in first), as in issue 17's runs.
* **Input set.** Every ``sgen`` is controllable in ``0 <= p <= p_avail`` (its ``p_mw``) and
  ``|q| <= tan(arccos 0.95) p_avail``. pandapower's OPF has no apparent-power circle for a
  ``sgen``, so ``sn_mva`` is set to ``1.1 p_avail``: the P/Q box lies inside the circle, and
  :func:`~feedbackopt.grid.capability_set` (whose polygon facets are then all redundant)
  returns that same box.
* **Output set.** ``0.95 <= |V| <= 1.05`` on every bus (``bus.min_vm_pu``/``max_vm_pu``), each
  line at most 100 % at both ends (``GridPlant(line_ends=True)``; runopp limits the current at
  both ends, ``OPF_FLOW_LIM = 2``), each transformer at most 100 %.
* **The ext_grid.** Its P and Q are free (no ``min_/max_p_mw``: runopp takes +-1000 TW) at no
  cost, its voltage fixed at ``vm_pu``: ``ext_grid.controllable = False`` (with ``True`` runopp
  also optimizes the slack voltage, a degree of freedom no set-point of the loop has).
* **Cost.** Linear curtailment: runopp's ``poly_cost`` ``cp1_eur_per_mw = -1`` per ``sgen``, so
  its objective is ``-sum p`` (MW); the loop's cost is the same function
  (:func:`~feedbackopt.grid.setpoint_cost` with ``c1_p = -1`` per W, nothing else), and the
  curtailment is ``sum p_avail`` plus it.
* **Engine.** The loop runs on ``engine="pandapower"``, the model runopp optimizes over
  (power-grid-model's model differs from it by about 1e-5 pu here, which moves the optimum by
  about 1e-4 of the curtailment).
"""

from __future__ import annotations

import copy
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

CODE = "1-MV-rural--0-sw"
PV = 3.0
COS_PHI = 0.95
N_STEPS = 2500


def reference_net(code: str = CODE, pv: float = PV) -> Any:
    """The SimBench net with its PV scaled and the problem's limits written into its tables."""
    from grid_nets import build_simbench

    net = build_simbench(code)
    sgen = net.sgen
    sgen["p_mw"] = sgen["p_mw"] * sgen["scaling"] * pv
    sgen["q_mvar"] = sgen["q_mvar"] * sgen["scaling"]
    sgen["scaling"] = 1.0
    p_avail = sgen["p_mw"].to_numpy(dtype=float)
    q_max = np.tan(np.arccos(COS_PHI)) * p_avail
    sgen["controllable"] = True
    sgen["min_p_mw"], sgen["max_p_mw"] = 0.0, p_avail
    sgen["min_q_mvar"], sgen["max_q_mvar"] = -q_max, q_max
    sgen["sn_mva"] = 1.1 * p_avail  # the S circle outside the P/Q box: runopp has no circle
    net.load["controllable"] = False
    net.bus["min_vm_pu"], net.bus["max_vm_pu"] = 0.95, 1.05
    net.line["max_loading_percent"] = 100.0
    net.trafo["max_loading_percent"] = 100.0
    net.ext_grid["controllable"] = False  # voltage fixed at vm_pu; P and Q free
    return net


@dataclass
class Solution:
    """Set-points and outputs of one side, in the loop's units (kW, kvar, pu, fractions)."""

    u: np.ndarray
    objective: float  # -sum p, MW (runopp's res_cost)
    curtailment: float  # MW
    vm: np.ndarray
    line_loading: np.ndarray  # max over the two ends, fraction
    trafo_loading: np.ndarray


def _sgen_u(net: Any) -> np.ndarray:
    return np.concatenate([net.res_sgen["p_mw"].to_numpy(float),
                           net.res_sgen["q_mvar"].to_numpy(float)]) * 1e3


def _solution(net: Any, u: np.ndarray) -> Solution:
    p_avail = net.sgen["max_p_mw"].to_numpy(float)
    m = p_avail.size
    objective = -float(u[:m].sum()) / 1e3
    return Solution(u=u, objective=objective, curtailment=float(p_avail.sum()) + objective,
                    vm=net.res_bus["vm_pu"].to_numpy(float),
                    line_loading=net.res_line["loading_percent"].to_numpy(float) / 100.0,
                    trafo_loading=net.res_trafo["loading_percent"].to_numpy(float) / 100.0)


def solve_runopp(net: Any, start: np.ndarray | None = None) -> Solution:
    """pandapower's AC OPF (PYPOWER's interior point) of the problem on a copy of ``net``.

    ``start``: set-points (kW, kvar) whose power flow starts the interior point (``init="pf"``
    runs the power flow of the net's set-points first); default the net's own (the available
    power at ``q = 0``).
    """
    import pandapower as pp

    ref = copy.deepcopy(net)
    if start is not None:
        m = len(ref.sgen)
        ref.sgen["p_mw"], ref.sgen["q_mvar"] = start[:m] / 1e3, start[m:] / 1e3
    for i in ref.sgen.index:
        pp.create_poly_cost(ref, i, "sgen", cp1_eur_per_mw=-1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pandas FutureWarnings inside pandapower's OPF
        # flat start and voltage angles make PYPOWER's interior point fail on SimBench nets
        pp.runopp(ref, calculate_voltage_angles=False, init="pf")
    sol = _solution(ref, _sgen_u(ref))
    assert abs(sol.objective - float(ref.res_cost)) <= 1e-9 * abs(sol.objective)
    return sol


def loop_problem(net: Any, engine: str = "pandapower") -> tuple[Any, Any]:
    """The plant (both line ends) and ``grid_problem`` with the linear cost."""
    from feedbackopt import grid

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*fused into another")  # the bus-bus switches
        plant = grid.GridPlant(copy.deepcopy(net), engine=engine, line_ends=True)
    units = plant.units
    # setpoint_cost: Phi = sum c1_p p_W / 1e6 = -sum p (MW) with c1_p = -1 per W, nothing else
    units["c1_p"], units["c2_p"], units["c1_q"], units["c2_q"] = -1.0, 0.0, 0.0, 0.0
    return plant, grid.grid_problem(plant)


def run_loop(net: Any, n_steps: int = N_STEPS, *, engine: str = "pandapower",
             step_size: Any = "auto") -> tuple[Any, Any, Any]:
    """``ProjectedGradient(problem)`` (its defaults) from the available power at q = 0."""
    import feedbackopt as fo

    plant, problem = loop_problem(net, engine)
    ctrl = fo.ProjectedGradient(problem, step_size)
    res = fo.simulate(plant, ctrl, plant.initial_input(), n_steps)
    return plant, problem, res


def independent_power_flow(net: Any, u: np.ndarray) -> Solution:
    """``pandapower.runpp`` of a fresh copy of ``net`` at the set-points ``u`` (kW, kvar)."""
    import pandapower as pp

    check = copy.deepcopy(net)
    m = len(check.sgen)
    check.sgen["p_mw"] = u[:m] / 1e3
    check.sgen["q_mvar"] = u[m:] / 1e3
    pp.runpp(check, calculate_voltage_angles=False, tolerance_mva=1e-10)
    return _solution(check, _sgen_u(check))


def active_rows(sol: Solution, tol: float = 1e-6) -> list[str]:
    """Voltage and loading limits met with equality (within ``tol``, relative)."""
    rows = [f"vm[bus {i}] {'max' if v > 1 else 'min'}" for i, v in enumerate(sol.vm)
            if abs(v - 1.05) <= tol * 1.05 or abs(v - 0.95) <= tol * 0.95]
    rows += [f"line {i}" for i, x in enumerate(sol.line_loading) if abs(x - 1.0) <= tol]
    rows += [f"trafo {i}" for i, x in enumerate(sol.trafo_loading) if abs(x - 1.0) <= tol]
    return rows


def limit_violation(sol: Solution) -> float:
    """The largest violation of the voltage band or a loading limit (pu, fractions)."""
    return float(max(0.0, (sol.vm - 1.05).max(), (0.95 - sol.vm).max(),
                     (sol.line_loading - 1.0).max(), (sol.trafo_loading - 1.0).max()))


def compare(code: str = CODE, pv: float = PV, n_steps: int = N_STEPS) -> dict[str, Any]:
    """Both solutions, the loop's result, and the independent power flow at its set-points."""
    net = reference_net(code, pv)
    opf = solve_runopp(net)
    plant, problem, res = run_loop(net, n_steps)
    check = independent_power_flow(net, res.u_final)
    return {"net": net, "opf": opf, "plant": plant, "problem": problem, "result": res,
            "check": check,
            "objective_gap": (check.objective - opf.objective) / abs(opf.objective),
            "curtailment_gap": (check.curtailment - opf.curtailment) / abs(opf.curtailment)}
