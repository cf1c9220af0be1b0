"""The coverage walk: every net of ``grid_nets`` builds a plant, runs the default problem's
closed loop and ends ``converged`` or with a status whose message says why; on every net the
analytic sensitivity agrees with finite differences through the engine, and an independent
pandapower power flow at the final set-points confirms the outputs and the violation the run
reports.

What runs: each net on the pandapower engine and on the default engine (when the default
engine refuses a net, the refusal must name the element and say which engine can). Nets
marked ``large`` (the four MVLV ``all`` nets, lv_schutterwald) are ``slow``: 1-MVLV-rural-all
runs 2 steps of the closed loop, the others build the plant and check the finite differences
and the independent power flow at the initial set-points; finite differences on 4 input
columns there. The other nets run up to 200 steps and check every input column (16 evenly
spread columns above 40 inputs). How the finite differences step around the kinks of a
loading: :func:`grid_nets.fd_check`.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest

from feedbackopt.errors import InvalidArgumentError
from feedbackopt.grid.engines import DEFAULT_ENGINE
from grid_nets import INFO, TOL, WalkRun, closed_loop, fd_check, fd_columns, net_names

pytest.importorskip("pandapower")

ENGINES = list(dict.fromkeys(["pandapower", DEFAULT_ENGINE]))
STATUSES = {"converged", "max_steps", "infeasible", "plant_error", "model_error", "solver_error"}


def _params() -> list[Any]:
    out = []
    for name in net_names():
        for engine in ENGINES:
            marks = [pytest.mark.slow] if INFO[name].large else []
            out.append(pytest.param(name, engine, id=f"{name}@{engine}", marks=marks))
    return out


def independent_outputs(run: WalkRun, u: np.ndarray) -> tuple[np.ndarray, float]:
    """A fresh pandapower run at set-points ``u`` written by hand: the plant's outputs, and
    the largest violation of the net's own limits (min/max_vm_pu, max_loading_percent)."""
    import pandapower as pp

    net = copy.deepcopy(run.net)
    plant = run.plant
    m = plant.n_units
    for k, (element, idx) in enumerate(zip(plant.units["element"], plant.units["index"],
                                           strict=True)):
        sign = 1.0 if element == "sgen" else -1.0
        net[element].at[idx, "p_mw"] = sign * u[k] * plant.unit_scale / 1e6
        net[element].at[idx, "q_mvar"] = sign * u[m + k] * plant.unit_scale / 1e6
        net[element].at[idx, "scaling"] = 1.0
    pp.runpp(net, tolerance_mva=1e-11, numba=False)
    vm = net.res_bus["vm_pu"]
    trafo = []
    for label in plant.transformer_labels:
        if str(label).startswith("3w"):
            trafo.append(net.res_trafo3w["loading_percent"].at[int(str(label)[2:])] / 100.0)
        else:
            trafo.append(net.res_trafo["loading_percent"].at[int(label)] / 100.0)
    y = np.concatenate([vm.loc[[int(b) for b in plant.bus_labels]].to_numpy(),
                        net.res_line["loading_percent"].loc[
                            [int(i) for i in plant.line_labels]].to_numpy() / 100.0,
                        np.asarray(trafo, dtype=float)])
    live = np.isfinite(vm.to_numpy())
    v_lo = np.nan_to_num(net.bus.get("min_vm_pu", 0.95), nan=0.95)
    v_hi = np.nan_to_num(net.bus.get("max_vm_pu", 1.05), nan=1.05)
    v_lo = np.broadcast_to(v_lo, live.shape)[live]
    v_hi = np.broadcast_to(v_hi, live.shape)[live]
    viol = [np.max(np.maximum(v_lo - vm.to_numpy()[live], vm.to_numpy()[live] - v_hi))]
    for element in ("line", "trafo", "trafo3w"):
        tab = net[element]
        if len(tab):
            limit = np.nan_to_num(tab.get("max_loading_percent", 100.0), nan=100.0)
            over = net[f"res_{element}"]["loading_percent"].to_numpy() - np.broadcast_to(
                limit, (len(tab),))
            on = tab["in_service"].to_numpy(bool) & np.isfinite(over)
            if on.any():
                viol.append(float(np.max(over[on])) / 100.0)
    return y, max(0.0, float(max(viol)))


#: the large nets whose closed loop runs (2 steps); the others check build, FD, one power flow
FULL_LARGE = {"1-MVLV-rural-all-0-sw"}


@pytest.mark.parametrize(("name", "engine"), _params())
def test_walk(name: str, engine: str) -> None:
    if INFO[name].large and name not in FULL_LARGE:
        try:
            run = closed_loop(name, engine, n_steps=0)
        except InvalidArgumentError as exc:
            assert engine != "pandapower" and "pandapower" in str(exc), str(exc)
            return
        u0 = run.plant.initial_input()
        report = fd_check(run, u0, fd_columns(run.plant.n_inputs, True))
        assert report.worst < 1e-4, report
        y_pp, _ = independent_outputs(run, u0)
        n = y_pp.size
        tol = 1e-8 if engine == "pandapower" else 1e-3
        assert np.abs(run.plant.output_at(u0)[:n] - y_pp).max() < tol
        return
    try:
        run = closed_loop(name, engine)
    except InvalidArgumentError as exc:
        assert engine != "pandapower", f"the pandapower engine refused {name}: {exc}"
        assert "pandapower" in str(exc), f"the refusal does not say which engine can: {exc}"
        return
    res, plant = run.result, run.plant
    assert res.status in STATUSES, res.message
    assert res.message
    if res.status == "converged":  # tol is relative: the thresholds the rule used
        assert res.violation[-1] <= res.violation_tol
        assert res.residual[-1] <= res.residual_tol or "plant's accuracy" in res.message
        assert res.residual_tol <= TOL * max(1.0, float(res.residual[0])) * 10
    elif res.status == "max_steps":
        assert f"n_steps = {res.n_steps}" in res.message
    elif res.status in ("oscillating", "stalled"):  # named, with the rows and what to do
        assert "rows:" in res.message or "repeats" in res.message, res.message
    else:
        assert res.error is not None, res.message
    u = res.u_final if res.status != "plant_error" else res.u[0]
    report = fd_check(run, u, fd_columns(plant.n_inputs, INFO[name].large))
    assert report.worst < 1e-4, report
    y_pp, viol_pp = independent_outputs(run, u)
    n = plant.n_buses + plant.n_lines + plant.n_transformers
    y = plant.output_at(u)[:n]
    same_engine = engine == "pandapower"
    tol_v, tol_l = (1e-8, 1e-8) if same_engine else (1e-4, 1e-3)
    dv = np.abs(y - y_pp)[plant.voltage_slice].max()
    dl = np.abs(y - y_pp)[plant.n_buses:n].max(initial=0.0)
    assert dv < tol_v and dl < tol_l, (dv, dl)
    # the violation the run reports is the net's own, as an independent power flow sees it
    k = -1 if res.status != "plant_error" else 0
    assert abs(res.violation[k] - viol_pp) < (1e-7 if same_engine else 1e-3), (
        res.violation[k], viol_pp)


def test_fd_check_tells_the_ends_of_a_line_apart(monkeypatch: pytest.MonkeyPatch) -> None:
    """The check is not blind where ``max(from end, to end)`` switches: analytic line rows
    taken at each line's other end (a wrong implementation) fail it on kerber_dorfnetz+pv,
    whose cable ends differ only by their charging current, while the right rows pass."""
    from feedbackopt.grid import linearization as lin_module
    from feedbackopt.grid.linearization import BranchLoading

    run = closed_loop("kerber_dorfnetz+pv", "pandapower", n_steps=0)
    u = run.plant.initial_input()
    columns = fd_columns(run.plant.n_inputs, False)
    right = fd_check(run, u, columns)
    assert right.worst < 1e-4 and right.switched > 0, right

    original = lin_module._loading_jacobian

    def other_end(lin: Any, spec: Any, dv: Any, dvm: Any, i_f: Any, i_t: Any) -> Any:
        rows = spec.rows
        q_f, q_t = np.abs(i_f[rows]), np.abs(i_t[rows])
        if spec.kind == "power":
            q_f = q_f * np.abs(lin.v[lin.from_bus[rows]])
            q_t = q_t * np.abs(lin.v[lin.to_bus[rows]])
        from_worse = q_f / spec.rating_from >= q_t / spec.rating_to
        # a rating 1e6 times larger makes the worse end look unloaded: the other end is taken
        flipped = BranchLoading(rows, np.where(from_worse, 1e6, 1.0) * spec.rating_from,
                                np.where(from_worse, 1.0, 1e6) * spec.rating_to, spec.kind)
        return original(lin, flipped, dv, dvm, i_f, i_t)

    monkeypatch.setattr(lin_module, "_loading_jacobian", other_end)
    run = closed_loop("kerber_dorfnetz+pv", "pandapower", n_steps=0)
    wrong = fd_check(run, u, columns)
    assert wrong.errors["line"] > 1e-4, wrong
