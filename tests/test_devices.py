"""SunSpec over Modbus TCP: a simulated inverter fleet on 127.0.0.1, our client, pysunspec2's."""

from __future__ import annotations

import time

import numpy as np
import pytest

from child_process import with_sigint

pytest.importorskip("pymodbus")
pytest.importorskip("sunspec2")
pytest.importorskip("pandapower")
pytest.importorskip("power_grid_model")

import feedbackopt as fo  # noqa: E402
from feedbackopt import online  # noqa: E402
from feedbackopt.devices import _map  # noqa: E402
from feedbackopt.devices.demo import demo_plant  # noqa: E402
from feedbackopt.devices.safety import SetpointGuard  # noqa: E402
from feedbackopt.devices.server import InverterFleetServer  # noqa: E402
from feedbackopt.devices.sunspec import (  # noqa: E402
    SINK_POINTS,
    DeviceError,
    SunSpecFleet,
    SunSpecSink,
    SunSpecSource,
    read_ratings,
)
from feedbackopt.errors import InvalidArgumentError  # noqa: E402
from feedbackopt.grid.measured import measured_problem  # noqa: E402

V_MAX = 1.028
IDS = [1, 2, 3, 4]


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def world():
    plant = demo_plant(v_max=V_MAX)      # the truth behind the server
    model = demo_plant(v_max=V_MAX)      # the controller's model of it
    buses = model.units["bus"].to_numpy()
    view, problem = measured_problem(model, buses)   # the inverters measure their own bus
    u0 = model.initial_input()
    jac = view.jacobian(u0)
    ref = fo.simulate(view, fo.ProjectedGradient(problem, 0.5, sensitivity=jac), u0, 400, tol=1e-9)
    assert ref.converged
    return dict(plant=plant, view=view, problem=problem, u0=u0, jac=jac, ref=ref, buses=buses)


@pytest.fixture
def server(world):
    with InverterFleetServer(world["plant"], unit_ids=IDS) as srv:
        yield srv


def _fleet(server, timeout=0.3):
    return SunSpecFleet("127.0.0.1", server.port, IDS, timeout=timeout, retries=0).connect()


def test_map_layouts_match_the_sunspec_lengths():
    # the model lengths L of the SunSpec information models (ID and L not counted)
    assert {m: _map.layout(m).length for m in (1, 701, 702, 704)} == {1: 66, 701: 153, 702: 50,
                                                                     704: 65}
    lay = _map.layout(704)
    assert (lay.point("WMaxLimPct").offset, lay.point("VarSet").offset) == (15, 38)
    assert lay.point("VarSet").size == 2 and lay.point("VarSet").type == "int32"
    p = _map.Point("x", "int32", 0, 2, None, "RW")
    assert _map.decode(p, _map.encode(p, -123456)) == -123456
    assert _map.decode(p, _map.encode(p, None)) is None


def test_pysunspec2_scans_the_server_and_reads_what_our_client_reads(world, server):
    from sunspec2.modbus.client import SunSpecModbusClientDeviceTCP

    fleet = _fleet(server)
    try:
        source = SunSpecSource(fleet)
        sink = SunSpecSink(fleet)
        u = world["u0"].copy()
        u[:4] *= 0.9
        u[4:] = [-1.5, 2.0, -0.5, 0.25]
        applied = sink.write(u)
        np.testing.assert_allclose(applied[:4], u[:4], rtol=0, atol=0.005)  # 0.01 % of WMax
        np.testing.assert_allclose(applied[4:], u[4:], rtol=0, atol=5e-4)  # 1 var
        y = source.read()
        # an independent power flow at the injections the server holds
        y_pf = world["plant"].apply(server.injections())[world["buses"]]
        np.testing.assert_allclose(y, y_pf, rtol=0, atol=0.006 / 230)
        per_phase = SunSpecSource(fleet, phases=True).read()  # a balanced grid: equal phases
        assert per_phase.shape == (12,)
        np.testing.assert_allclose(per_phase, np.repeat(y, 3), rtol=0, atol=1e-12)
        for k, uid in enumerate(IDS):
            d = SunSpecModbusClientDeviceTCP(slave_id=uid, ipaddr="127.0.0.1", ipport=server.port,
                                             timeout=2)
            try:
                d.scan()
                assert [m for m in d.models if isinstance(m, int)] == [1, 701, 702, 704]
                meas = d.models[701][0]
                ours = source.last[uid]
                for name in ("W", "Var", "VL1", "VL2", "VL3"):
                    assert meas.points[name].cvalue == pytest.approx(ours[name], abs=1e-9), name
                assert meas.W.cvalue == pytest.approx(1e3 * applied[k], abs=10.0)
                cap = d.models[702][0]
                rat = read_ratings(fleet, uid)
                for name in ("WMaxRtg", "VAMaxRtg", "VarMaxInjRtg", "VNomRtg", "WMax"):
                    assert cap.points[name].cvalue == pytest.approx(rat[name], abs=1e-9), name
                ctl = d.models[704][0]
                assert ctl.WMaxLimPctEna.value == 1 and ctl.VarSetEna.value == 1
                assert ctl.WMaxLimPct.cvalue / 100 * rat["WMax"] == pytest.approx(1e3 * applied[k])
                assert ctl.VarSet.cvalue == pytest.approx(1e3 * applied[4 + k])
                assert d.models[1][0].SN.value == f"FO-{uid:04d}"
            finally:
                d.close()
    finally:
        fleet.close()


def test_the_loop_rides_through_dropped_delayed_replies_and_a_failed_write(world, server):
    fleet = _fleet(server)
    clock = online.SimulatedClock()
    source = SunSpecSource(fleet, clock=clock.now)
    sink = SunSpecSink(fleet, source=source, stale_after=30.0, clock=clock.now)

    def inject(j, u, y, info):
        if j == 3:
            server.inject(drop=2, delay=2, delay_seconds=0.1, fail_writes=1)
        return False

    ctrl = fo.ProjectedGradient(world["problem"], 0.5, sensitivity=world["jac"])
    runner = online.Runner(ctrl, source, sink, period=1.0, u0=world["u0"], clock=clock,
                           missing="skip", handle_signals=False, callback=inject,
                           clip_tol=1e-3)  # the registers' quantization is not a clip
    try:
        result = runner.run(60)
    finally:
        fleet.close()
    assert server.faults.injected == {"drop": 2, "delay": 2, "fail_writes": 1}
    assert result.status == "max_steps"
    # each reply that never came and the refused write failed exactly one request, absorbed by
    # the source (a unit's NaN, the tick skipped) or the sink (a unit kept its last set-point);
    # the delayed replies came within the timeout
    assert fleet.n_failed == 3
    assert source.n_unit_failures + sink.n_write_failures == 3
    assert result.n_faults >= 1 and result.faults["rejected"] == 0, result.faults
    ref = world["ref"]
    # converged to the fixed point of simulate's loop, up to the registers' resolution
    # (voltages in 0.01 V = 4.3e-5 pu, P limits in 0.01 % of WMax, Q in 1 var)
    np.testing.assert_allclose(result.u[-1], ref.u_final, rtol=0, atol=0.1)
    # the cost within 3 %: the voltage resolution leaves Q a band of near-fixed points
    cost = world["problem"].cost.fun(result.u[-1], ref.y_final)
    assert abs(cost - ref.cost[-1]) <= 0.03 * abs(ref.cost[-1])
    # the limit holds in the server's own power flow, and binds
    vm = world["plant"].apply(server.injections())[world["buses"]]
    assert vm.max() <= V_MAX + 1e-4 and vm.max() >= V_MAX - 5e-4
    # before control the band was broken
    assert world["plant"].apply(world["u0"])[world["buses"]].max() > V_MAX + 1e-3


def test_the_sink_enforces_limits_and_rate_and_writes_only_its_registers(world, server):
    fleet = _fleet(server)
    clock = FakeClock()
    try:
        sink = SunSpecSink(fleet, p_max=[15.0, 30.0, 5.0, 5.0], max_rate=1.0, clock=clock)
        rat = [read_ratings(fleet, u) for u in IDS]
        # an upstream bug asks for far too much: clipped to the limits and the ratings
        clock.t = 1000.0
        applied = sink.write(np.array([1e6, 1e6, -1e6, 1e6, 1e6, -1e6, 1e6, 1e6]))
        assert sink.n_clipped == 1
        np.testing.assert_allclose(applied[:4], [15.0, 30.0, 0.0, 5.0], atol=0.01)
        np.testing.assert_allclose(applied[4:], [rat[0]["VarMaxInjRtg"] / 1e3,
                                                 -rat[1]["VarMaxAbsRtg"] / 1e3,
                                                 rat[2]["VarMaxInjRtg"] / 1e3,
                                                 rat[3]["VarMaxInjRtg"] / 1e3], atol=1e-3)
        # the rate limit: 1 kW (kvar) per second from what was applied
        clock.t += 2.0
        target = applied - np.array([10.0, 10.0, 0.0, 0.0, 10.0, -10.0, 0.0, 0.0])
        applied2 = sink.write(np.clip(target, sink.guard.lower, sink.guard.upper))
        assert sink.n_rate_limited == 1
        np.testing.assert_allclose(applied2 - applied, [-2, -2, 0, 0, -2, 2, 0, 0], atol=0.01)
        # non-finite: rejected, nothing written
        n = len(server.writes)
        with pytest.raises(online.SetpointRejected, match="non-finite"):
            sink.write(np.full(8, np.nan))
        assert len(server.writes) == n and sink.n_rejected == 1
        # only the configured points of model 704 were ever written
        allowed = {(u, *fleet.address(u, 704, name)) for u in IDS for name in SINK_POINTS}
        assert sink.allowed == allowed
        assert {(u, a, c) for u, a, c in server.writes} <= allowed
        with pytest.raises(InvalidArgumentError, match="not configured"):
            sink._write(1, "WSet", 100)
        # the server refuses writes to read-only points (a measurement)
        with pytest.raises(DeviceError):
            fleet.write_registers(1, fleet.address(1, 701, "W")[0], [0])
    finally:
        fleet.close()


def test_the_sink_falls_back_on_stale_measurements_a_stopped_controller_and_close(world, server):
    fleet = _fleet(server)
    clock = FakeClock()
    try:
        source = SunSpecSource(fleet, clock=clock)
        safe = np.concatenate([world["u0"][:4] * 0.5, np.zeros(4)])
        sink = SunSpecSink(fleet, source=source, stale_after=30.0, safe_setpoint=safe, clock=clock)
        u = world["u0"].copy()
        u[4:] = -1.0
        source.read()
        clock.t = 10.0
        np.testing.assert_allclose(sink.write(u), u, atol=0.005)
        clock.t = 45.0  # 45 s since the last complete measurement
        applied = sink.write(u)
        assert sink.n_fallbacks == 1
        np.testing.assert_allclose(applied, safe, atol=0.005)
        np.testing.assert_allclose(server.injections(), safe, atol=0.005)
        source.read()  # fresh again: the controller's set-point goes through
        np.testing.assert_allclose(sink.write(u), u, atol=0.005)
        # the controller stops writing: the watchdog writes the safe set-point
        sink.start_watchdog(0.2)
        deadline = time.monotonic() + 5.0
        while sink.n_fallbacks < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sink.n_fallbacks == 2
        np.testing.assert_allclose(server.injections(), safe, atol=0.005)
        sink.write(u)
        sink.close()  # stops the watchdog and leaves the fleet at the safe set-point
        np.testing.assert_allclose(server.injections(), safe, atol=0.005)
    finally:
        fleet.close()


def test_the_inverters_revert_by_themselves_when_the_controllers_process_is_gone(world, server):
    fleet = _fleet(server)
    safe = np.concatenate([world["u0"][:4] * 0.5, np.zeros(4)])
    sink = SunSpecSink(fleet, safe_setpoint=safe, revert_after=3.0)
    u = world["u0"].copy()
    u[4:] = -1.0
    np.testing.assert_allclose(sink.write(u), u, atol=0.005)
    assert {(a, c) for _, a, c in server.writes} >= {fleet.address(1, 704, "VarSetRvrtTms")}
    fleet.close()  # no watchdog, no close(): only the inverters' own timers remain
    time.sleep(0.3)
    np.testing.assert_allclose(server.injections(), u, atol=0.005)  # not yet
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and not np.allclose(server.injections(), safe, atol=0.005):
        time.sleep(0.05)
    np.testing.assert_allclose(server.injections(), safe, atol=0.005)
    # a controller that comes back takes over again (its writes restart the timers)
    fleet = _fleet(server)
    try:
        sink = SunSpecSink(fleet, safe_setpoint=safe, revert_after=1.0)
        np.testing.assert_allclose(sink.write(u), u, atol=0.005)
        np.testing.assert_allclose(server.injections(), u, atol=0.005)
    finally:
        fleet.close()


def test_bad_arguments_are_named(world):
    with pytest.raises(InvalidArgumentError, match="loopback"):
        InverterFleetServer(world["plant"], host="0.0.0.0")
    with pytest.raises(InvalidArgumentError, match="unit_ids"):
        InverterFleetServer(world["plant"], unit_ids=[1, 1, 2, 3])
    with pytest.raises(InvalidArgumentError, match="port"):
        SunSpecFleet("127.0.0.1", 0, [1])
    with pytest.raises(InvalidArgumentError, match="timeout"):
        SunSpecFleet("127.0.0.1", 502, [1], timeout=0)
    with pytest.raises(InvalidArgumentError, match="lower"):
        SetpointGuard([1.0], [0.0], safe_setpoint=[0.5])
    with pytest.raises(InvalidArgumentError, match="safe_setpoint"):
        SetpointGuard([0.0], [1.0], safe_setpoint=[2.0])
    with pytest.raises(InvalidArgumentError, match="finite"):
        SetpointGuard([0.0], [np.inf], safe_setpoint=[0.0])


def test_source_and_sink_from_the_online_commands_tables(world, server):
    from feedbackopt.devices import from_config

    shared: dict = {}
    conn = {"type": "sunspec", "host": "127.0.0.1", "port": server.port, "unit_ids": IDS,
            "timeout": 0.5}
    problem = world["problem"]
    source = from_config(conn, role="source", problem=problem, shared=shared)
    sink = from_config({**conn, "stale_after": 30.0, "p_max": 50.0}, role="sink",
                       problem=problem, shared=shared)
    try:
        assert sink.fleet is source.fleet and sink.source is source  # one connection
        assert sink.guard.stale_after == 30.0
        rated = from_config({**conn, "max_rate": 100.0}, role="sink", problem=problem,
                            shared=shared)
        assert rated.guard.max_rate.tolist() == [100.0] * 8  # (a wall-clock rate limit)
        ctrl = fo.ProjectedGradient(problem, 0.5, sensitivity=world["jac"])
        result = online.Runner(ctrl, source, sink, period=1.0, u0=world["u0"],
                               clock=online.SimulatedClock(), handle_signals=False,
                               clip_tol=1e-3).run(40)  # the registers quantize by < 1e-3
        np.testing.assert_allclose(result.u[-1], world["ref"].u_final, rtol=0, atol=0.1)
        assert result.n_faults == 0
    finally:
        source.fleet.close()
    for table, role, match in [
        ({**conn, "colour": 1}, "source", "source.colour is not a key"),
        ({**conn, "port": "x"}, "source", "source.port must be an int"),
        ({**conn, "unit_ids": [1, 1]}, "sink", "sink.unit_ids must be a list of distinct"),
        ({**conn, "unit_ids": [1, 2]}, "source", "source.unit_ids: 2 inverters give 2 voltages"),
        ({**conn, "max_rate": "fast"}, "sink", "sink.max_rate must be a number"),
        ({**conn, "stale_after": 5.0}, "sink", "sink.stale_after needs a .source."),
        ({**conn, "type": "modbus"}, "sink", "sink.unit_ids is not a key of sink.type = .modbus."),
        ({**conn, "type": "dnp3"}, "sink", "sink.type must be .plant., .sunspec. or .modbus."),
    ]:
        with pytest.raises(InvalidArgumentError, match=match):
            from_config(table, role=role, problem=problem, shared={})


@pytest.mark.slow
def test_the_demo_fleet_serves_from_the_command_line():
    import re
    import signal
    import subprocess

    proc = subprocess.Popen(with_sigint("feedbackopt.devices"), stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        line = proc.stdout.readline()
        m = re.fullmatch(r"serving 4 SunSpec inverters \(unit ids 1-4\) on 127\.0\.0\.1:(\d+)\n",
                         line)
        assert m, line
        with SunSpecFleet("127.0.0.1", int(m.group(1)), IDS, timeout=2.0) as fleet:
            assert all(set(fleet.models[u]) == {1, 701, 702, 704} for u in IDS)
            y = SunSpecSource(fleet).read()
            assert y.max() > V_MAX + 1e-3  # the peak, uncurtailed
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
