"""Co-simulation on mosaik: a SimBench LV grid on mosaik-pandapower-2, profiles from mosaik-csv."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("mosaik")
pytest.importorskip("mosaik_api_v3")
pytest.importorskip("mosaik_components.pandapower")
pytest.importorskip("mosaik_csv")
pytest.importorskip("pandapower")

import feedbackopt as fo  # noqa: E402
from feedbackopt.cosim import scenario as sc  # noqa: E402
from feedbackopt.cosim.mosaik import ControllerSimulator, controller_meta  # noqa: E402
from feedbackopt.errors import InvalidArgumentError  # noqa: E402

V_MAX = 1.028  # a tight band: the controlled inverters must curtail and absorb Q
TOL_MVA = 1e-10  # both power flows (ours and the grid simulator's) this tight


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    net = sc.load_net()
    prof = sc.read_profiles()
    injection = (prof.filter(like="P_pv").sum(axis=1) + prof.filter(like="P_avail").sum(axis=1)
                 - prof.filter(like="P_load").sum(axis=1))
    peak = injection.idxmax()
    row = prof.loc[peak]
    # constant profiles: 3 h of the peak row, so that the world has a steady state
    const = pd.DataFrame([row.to_numpy()] * 12, columns=prof.columns,
                         index=pd.date_range(peak, periods=12, freq="15min", name="Date"))
    path = tmp_path_factory.mktemp("cosim") / "const.csv"
    with open(path, "w") as f:
        f.write(sc.PROFILE_MODEL + "\n")
        const.to_csv(f, float_format="%.17g", date_format="%Y-%m-%d %H:%M:%S")
    # the model at the same row: a constant sensitivity at u0, as in the field
    plant, view, problem, u0, jac = sc.scenario_problem(profiles=path, v_max=V_MAX,
                                                        tolerance_mva=TOL_MVA)
    return dict(net=net, path=path, plant=plant, view=view, problem=problem, u0=u0, jac=jac)


def test_world_steady_state_equals_simulate_and_the_grid_keeps_the_limits(setup):
    s = setup
    ref = fo.simulate(s["view"], fo.ProjectedGradient(s["problem"], 0.5, sensitivity=s["jac"]),
                      s["u0"], 200, tol=1e-11)
    assert ref.converged
    run = sc.run_world(controller=fo.ProjectedGradient(s["problem"], 0.5, sensitivity=s["jac"]),
                       u0=s["u0"], view=s["view"], net=s["net"], profiles=s["path"],
                       until=60 * 40, period=60, tolerance_mva=TOL_MVA)
    h = run.history
    assert len(h["time"]) == 40 and not any(h["held"])
    u_world = np.asarray(h["u"][-1])
    y0 = np.zeros(s["view"].n_outputs)
    cost_world = s["problem"].cost.fun(u_world, y0)
    cost_ref = s["problem"].cost.fun(ref.u_final, y0)
    assert cost_ref > 0
    assert abs(cost_world - cost_ref) <= 1e-6 * abs(cost_ref)
    np.testing.assert_allclose(u_world, ref.u_final, rtol=0, atol=1e-8)
    # the grid simulator's own results: before control the band is broken, at the end kept
    vm, loading = run.vm, run.loading
    assert vm.shape == (40, s["plant"].n_buses) and loading.shape[1] == s["plant"].n_lines
    assert vm.iloc[0].max() > V_MAX + 1.5e-3
    assert vm.iloc[-1].max() <= V_MAX + 1e-9
    assert vm.iloc[-1].max() >= V_MAX - 1e-7  # binding: the controller curtails no more than needed
    assert loading.iloc[-1].max() <= 100.0
    # the grid's voltages are those our plant computes at the same set-points
    y_model = s["view"].apply(u_world)
    order = [f"Bus-{b}" for b in s["net"].bus.index]
    np.testing.assert_allclose(vm.iloc[-1][order].to_numpy(), y_model[:s["plant"].n_buses],
                               rtol=0, atol=1e-9)
    # the curtailment is real: P below the available power, Q absorbed
    assert np.all(u_world[:2] < s["u0"][:2] - 1e-5) and np.all(u_world[2:] < -1e-3)


def test_meta_declares_every_label_and_bad_parameters_are_named(setup):
    s = setup
    sim = ControllerSimulator()
    ctrl = fo.ProjectedGradient(s["problem"], 0.5, sensitivity=s["jac"])
    outputs = ["p[0]", "p[1]", "q[0]", "q[1]"]
    meta = sim.init("C-0", 1.0, step_size=60, inputs=s["view"].labels, outputs=outputs,
                    controller=ctrl, u0=s["u0"])
    assert meta == controller_meta(s["view"].labels, outputs)
    assert meta["models"]["Controller"]["attrs"] == s["view"].labels + outputs
    assert meta["type"] == "time-based"
    assert sim.create(1, "Controller") == [{"eid": "Controller-0", "type": "Controller"}]
    with pytest.raises(InvalidArgumentError, match="exactly one"):
        sim.create(1, "Controller")
    # a step without measurements holds u0; get_data sends it by label
    assert sim.step(0, {}, 60) == 60
    assert sim.get_history()["held"] == [True]
    data = sim.get_data({"Controller-0": ["q[1]", "p[0]"]})
    assert data == {"Controller-0": {"q[1]": float(s["u0"][3]), "p[0]": float(s["u0"][0])}}
    # one full measurement: one controller step, the same as the controller's own
    y = s["view"].apply(s["u0"])
    data_in = {lab: {"Grid-0.x": v} for lab, v in zip(s["view"].labels, y, strict=True)}
    sim.step(60, {"Controller-0": data_in}, 120)
    expect = fo.ProjectedGradient(s["problem"], 0.5, sensitivity=s["jac"]).step(s["u0"], y).u_next
    np.testing.assert_allclose(sim.u, expect, rtol=0, atol=1e-12)
    # any controller: the saddle-point scheme keeps its dual state across mosaik steps
    pd_sim = ControllerSimulator()
    pd_sim.init("C-1", 1.0, step_size=60, inputs=s["view"].labels, outputs=outputs,
                controller=fo.PrimalDual(s["problem"], 0.5, dual_step_size=10.0,
                                         sensitivity=s["jac"]), u0=s["u0"])
    pd_sim.create(1, "Controller")
    own = fo.PrimalDual(s["problem"], 0.5, dual_step_size=10.0, sensitivity=s["jac"])
    u_own = s["u0"].copy()
    for t in range(3):
        y_t = s["view"].apply(u_own)
        pd_sim.step(60 * t, {"Controller-0": {lab: {"Grid-0.x": v} for lab, v in
                                              zip(s["view"].labels, y_t, strict=True)}}, 0)
        u_own = own.step(u_own, y_t).u_next
        np.testing.assert_allclose(pd_sim.u, u_own, rtol=0, atol=1e-12)
    # a NaN measurement holds the set-point
    bad = {lab: {"Grid-0.x": np.nan} for lab in s["view"].labels}
    before = sim.u
    sim.step(120, {"Controller-0": bad}, 180)
    assert sim.get_history()["held"][-1] and np.array_equal(sim.u, before)
    for kwargs, match in [(dict(step_size=0), "step_size"),
                          (dict(inputs="vm"), "inputs must be a list"),
                          (dict(inputs=s["view"].labels[:-1]), "inputs has"),
                          (dict(outputs=["p[0]", "p[0]", "q[0]", "q[1]"]), "twice"),
                          (dict(u0=None), "u0 is required"),
                          (dict(controller=None), "either controller"),
                          (dict(input_scale={"nope": 2.0}), "input_scale names 'nope'")]:
        args = dict(step_size=60, inputs=s["view"].labels, outputs=outputs, controller=ctrl,
                    u0=s["u0"])
        args.update(kwargs)
        with pytest.raises(InvalidArgumentError, match=match):
            ControllerSimulator().init("C-0", 1.0, **args)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
def test_the_controller_runs_as_its_own_process_with_the_cmd_and_connect_starters(setup):
    s = setup
    args = dict(profiles=str(s["path"]), v_max=V_MAX, tolerance_mva=TOL_MVA, step_size=0.5)
    common = dict(u0=s["u0"], view=s["view"], net=s["net"], profiles=s["path"], until=60 * 6,
                  period=60, tolerance_mva=TOL_MVA)
    local = sc.run_world(controller=sc.scenario_controller(**args)[0], **common)
    # cmd: mosaik starts the process, which connects back to mosaik's port on 127.0.0.1
    cmd = sc.run_world(starter={"cmd": "%(python)s -m feedbackopt.cosim %(addr)s"},
                       factory="feedbackopt.cosim.scenario:scenario_controller",
                       factory_args=args, start_timeout=120, **common)
    assert cmd.history["u"] == local.history["u"]  # the same numbers over mosaik's JSON
    # connect: the simulator listens on 127.0.0.1 and mosaik connects to it
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "feedbackopt.cosim", f"127.0.0.1:{port}",
                             "--remote"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(0.5)
        conn = None
        for _ in range(240):
            try:
                conn = sc.run_world(starter={"connect": f"127.0.0.1:{port}"},
                                    factory="feedbackopt.cosim.scenario:scenario_controller",
                                    factory_args=args, **common)
                break
            except (Exception, SystemExit):  # noqa: BLE001 - not listening yet
                if proc.poll() is not None:
                    raise
                time.sleep(0.5)
        assert conn is not None and conn.history["u"] == local.history["u"]
        assert proc.wait(timeout=30) == 0  # it ends with the world
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
