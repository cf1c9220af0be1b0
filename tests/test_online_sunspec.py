"""``feedbackopt online examples/online_sunspec.toml`` against the simulated SunSpec fleet."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pymodbus")
pytest.importorskip("pyarrow")
pytest.importorskip("pandapower")
pytest.importorskip("power_grid_model")

import feedbackopt as fo  # noqa: E402
from feedbackopt import online  # noqa: E402
from feedbackopt.cli import main  # noqa: E402
from feedbackopt.devices.demo import demo_plant  # noqa: E402
from feedbackopt.devices.server import InverterFleetServer  # noqa: E402
from feedbackopt.grid.measured import measured_problem  # noqa: E402

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "online_sunspec.toml"
V_MAX = 1.028


@pytest.fixture(scope="module")
def truth():
    return demo_plant(v_max=V_MAX)  # the grid behind the server (not the controller's model)


@pytest.fixture(scope="module")
def model():
    """The controller's model: the measured problem on the units' buses, simulate's optimum."""
    plant = demo_plant(v_max=V_MAX)
    buses = plant.units["bus"].to_numpy()
    view, problem = measured_problem(plant, buses)
    ref = fo.simulate(view, fo.ProjectedGradient(problem, 0.5, sensitivity=view.jacobian),
                      plant.initial_input(), 300, tol=1e-9)
    assert ref.converged
    return dict(view=view, problem=problem, u0=plant.initial_input(), ref=ref, buses=buses)


@pytest.fixture
def server(truth):
    truth.reset()
    with InverterFleetServer(truth) as srv:
        yield srv


def configured(tmp_path, port, **replace):
    """The example with the server's port, a simulated clock and the log in tmp_path."""
    text = EXAMPLE.read_text()
    text = text.replace("port = 1502", f"port = {port}").replace('clock = "wall"',
                                                                  'clock = "simulated"')
    text = text.replace('log = "sunspec-run-log"', f'log = "{tmp_path / "log"}"')
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "run.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("use_async", [False, pytest.param(True, marks=pytest.mark.slow)],
                         ids=["sync", "asyncio"])
def test_the_example_config_runs_to_converged_against_the_fleet(tmp_path, server, truth, model,
                                                                capsys, use_async):
    replace = {}
    if use_async:  # the asyncio client, awaited in the runner's loop (the watchdog a task of
        # it), and the last set-point kept at the end
        replace = {"retries = 0\n\n[sink]": "retries = 0\nasyncio = true\n\n[sink]",
                   "watchdog = 10.0": 'asyncio = true\non_exit = "hold"\nwatchdog = 10.0'}
    assert main(["online", configured(tmp_path, server.port, **replace)]) == 0
    out = capsys.readouterr()
    line = out.out.strip()
    m = re.fullmatch(r"converged: (\d+) ticks, (\d+) steps, faults: (.*); log (.*)", line)
    assert m, line
    assert out.err == ""
    n_ticks = int(m.group(1))
    df = online.read_log(m.group(4))
    ticks = df[df["event"] != "end"]
    # the log reads: every tick once, the end row says converged
    assert list(ticks["tick"]) == list(range(n_ticks))
    assert df.iloc[-1]["event"] == "end" and df.iloc[-1]["status"] == "converged"
    assert df.attrs["truncated"] == []
    assert int(ticks["fault:rejected"].sum()) == 0
    assert [c.split(":", 1)[1] for c in df.columns if c.startswith("y:")] == [
        "v[1]", "v[2]", "v[3]", "v[4]"]
    steps = ticks[ticks["event"] == "step"]
    u_end = steps[[c for c in df.columns if c.startswith("u_applied:")]].to_numpy()[-1]
    # the limit holds in the server's own power flow: its last measurement (model 701) ...
    y_end = ticks.iloc[-1][[c for c in df.columns if c.startswith("y:")]].to_numpy(float)
    assert ticks.iloc[-1]["event"] == "final"
    assert y_end.max() <= V_MAX + 1e-4 and y_end.max() >= V_MAX - 5e-4  # and binds
    # ... and in an independent power flow of the grid behind it, at every bus
    buses = truth.units["bus"].to_numpy()
    vm = np.asarray(truth.apply(u_end))[truth.voltage_slice]
    np.testing.assert_allclose(vm[buses], y_end, rtol=0, atol=1e-4)
    assert vm.max() <= V_MAX + 1e-4
    assert np.asarray(truth.apply(truth.initial_input()))[buses].max() > V_MAX + 1e-3  # it was
    # the fixed point of simulate's loop on the same model, up to the registers' resolution
    np.testing.assert_allclose(u_end, model["ref"].u_final, rtol=0, atol=0.1)
    if use_async:  # on_exit = "hold": the inverters keep the last set-point
        np.testing.assert_allclose(server.injections(), u_end, rtol=0, atol=1e-3)
    else:  # the run is over: the sink left them at the safe set-point (no curtailment, Q 0)
        safe = np.concatenate([server.p_available / 1e3, np.zeros(len(buses))])
        np.testing.assert_allclose(server.injections(), safe, rtol=0, atol=0.005)


@pytest.mark.parametrize("replace, key", [
    ({'outputs = "units"': 'outputs = "buses"'}, "problem.outputs must be one of all, units"),
    ({'outputs = "units"': 'outputs = "all"'}, "source.unit_ids: 4 inverters give 4 voltages"),
    ({'example = "sunspec-demo"': 'example = "sunspec-demo"\nfacets = 8'},
     "problem.facets does not apply to problem.example = 'sunspec-demo'"),
    ({"revert_after = 30": 'revert_after = 30\non_exit = "off"'}, "sink.on_exit must be"),
    ({"retries = 0\n\n[sink]": "retries = 0\nasyncio = 1\n\n[sink]"},
     "source.asyncio must be true or false"),
])
def test_errors_in_the_config_name_the_key(tmp_path, server, capsys, replace, key):
    assert main(["online", configured(tmp_path, server.port, **replace)]) != 0
    err = capsys.readouterr().err.strip()
    assert key in err and "\n" not in err, err


def test_asyncio_source_and_sink_ride_through_dropped_delayed_replies_and_a_failed_write(
        server, truth, model):
    from feedbackopt.devices.aio import AsyncSunSpecFleet, AsyncSunSpecSink, AsyncSunSpecSource

    fleet = AsyncSunSpecFleet("127.0.0.1", server.port, [1, 2, 3, 4], timeout=0.3, retries=0)
    clock = online.SimulatedClock()
    source = AsyncSunSpecSource(fleet, clock=clock.now)
    sink = AsyncSunSpecSink(fleet, source=source, stale_after=30.0, max_rate=20.0,
                            clock=clock.now)
    assert online.is_async_source(source) and online.is_async_sink(sink)

    def inject(j, u, y, info):
        if j == 3:
            server.inject(drop=2, delay=2, delay_seconds=0.1, fail_writes=1)
        return False

    ctrl = fo.ProjectedGradient(model["problem"], 0.5, sensitivity=model["view"].jacobian)
    result = online.Runner(ctrl, source, sink, period=1.0, u0=model["u0"], clock=clock,
                           missing="skip", handle_signals=False, callback=inject, clip_tol=1e-3,
                           tol=0.01).run(60)
    fleet.close()
    assert server.faults.injected == {"drop": 2, "delay": 2, "fail_writes": 1}
    assert result.status == "converged", result.message
    # each reply that never came and the refused write failed one request, absorbed by the
    # source (a unit's NaN: the tick skipped) or the sink (a unit kept its last set-point)
    assert fleet.n_failed == 3
    assert source.n_unit_failures + sink.n_write_failures == 3
    assert result.faults["missing_skipped"] >= 1 and result.faults["rejected"] == 0
    np.testing.assert_allclose(result.u[-1], model["ref"].u_final, rtol=0, atol=0.1)
    np.testing.assert_allclose(server.injections(), result.u[-1], rtol=0, atol=1e-3)
    vm = np.asarray(truth.apply(server.injections()))[truth.voltage_slice]
    assert vm.max() <= V_MAX + 1e-4
    # the rate limit held on the runner's clock (20 kW per simulated second, 1 s a tick)
    assert np.abs(np.diff(result.u, axis=0)).max() <= 20.0 + 1e-3
    # only the configured points of model 704 were written, as by the plain sink
    assert {(u, a, c) for u, a, c in server.writes} <= sink.allowed and sink.allowed


def test_asyncio_read_past_read_timeout_is_cancelled_and_the_loop_goes_on(server, model):
    from feedbackopt.devices.aio import AsyncSunSpecFleet, AsyncSunSpecSink, AsyncSunSpecSource

    fleet = AsyncSunSpecFleet("127.0.0.1", server.port, [1, 2, 3, 4], timeout=1.0, retries=0)
    source, sink = AsyncSunSpecSource(fleet), AsyncSunSpecSink(fleet)

    def inject(j, u, y, info):
        if j == 2:  # the next read's first reply comes 0.6 s late, past read_timeout = 0.2 s
            server.inject(delay=1, delay_seconds=0.6)
        return False

    ctrl = fo.ProjectedGradient(model["problem"], 0.5, sensitivity=model["view"].jacobian)
    result = online.Runner(ctrl, source, sink, period=0.3, u0=model["u0"], read_timeout=0.2,
                           handle_signals=False, callback=inject, clip_tol=1e-3).run(6)
    fleet.close()
    assert server.faults.injected["delay"] == 1
    assert result.status == "max_steps"
    assert result.faults["late"] == 1, result.faults
    late = [e for e in result.events if e[2] == "late"]
    assert late[0][0] == 3 and "read_timeout = 0.2 s" in late[0][3]
    # the cancelled request left the connection usable: every later tick stepped
    assert result.n_steps == result.n_ticks - 2
    assert result.faults["read_error"] == 0


@pytest.mark.parametrize("use_async", [False, True], ids=["sync", "asyncio"])
def test_the_watchdog_writes_the_safe_set_point_when_measurements_stay_stale_between_writes(
        server, model, use_async):
    from feedbackopt.devices import aio
    from feedbackopt.devices.sunspec import SunSpecFleet, SunSpecSink, SunSpecSource

    if use_async:
        fleet = aio.AsyncSunSpecFleet("127.0.0.1", server.port, [1, 2, 3, 4], timeout=0.5)
        source: object = aio.AsyncSunSpecSource(fleet)
    else:
        fleet = SunSpecFleet("127.0.0.1", server.port, [1, 2, 3, 4], timeout=0.5).connect()
        source = SunSpecSource(fleet)
    safe = np.concatenate([model["u0"][:4] * 0.5, np.zeros(4)])
    sink = (aio.AsyncSunSpecSink if use_async else SunSpecSink)(
        fleet, source=source, stale_after=0.2, safe_setpoint=safe)
    sink.start_watchdog(30.0)  # only the staleness can fire it here
    seen = {}

    class Gap:  # ticks 4-14: no measurement for 0.55 s (the runner holds and writes nothing)
        calls = 0

        def _gap(self):
            Gap.calls += 1
            if 5 <= Gap.calls <= 15:
                if Gap.calls == 15:
                    seen["during"] = server.injections()
                raise TimeoutError("no reply")
            return False

        if use_async:
            async def read(self):
                return self._gap() or await source.read()
        else:
            def read(self):
                return self._gap() or source.read()

    ctrl = fo.ProjectedGradient(model["problem"], 0.5, sensitivity=model["view"].jacobian)
    result = online.Runner(ctrl, Gap(), sink, period=0.05, u0=model["u0"], handle_signals=False,
                           clip_tol=1e-3).run(22)
    sink.stop_watchdog()
    fleet.close()
    assert result.faults["late"] == 11, result.faults
    assert sink.n_fallbacks == 1  # once for the stale episode, not once per look
    np.testing.assert_allclose(seen["during"], safe, rtol=0, atol=0.005)
    # measurements back: the controller's set-points go through again
    assert not np.allclose(server.injections(), safe, atol=0.005)
    np.testing.assert_allclose(server.injections(), result.u[-1], rtol=0, atol=1e-3)


def test_a_safe_set_point_no_inverter_takes_is_an_error_not_silence(server):
    from feedbackopt.devices.sunspec import DeviceError, SunSpecFleet, SunSpecSink

    fleet = SunSpecFleet("127.0.0.1", server.port, [1, 2, 3, 4], timeout=0.2, retries=0).connect()
    sink = SunSpecSink(fleet)
    server.stop()  # the fleet is gone
    with pytest.raises(DeviceError, match=r"no inverter took the safe set-point \(4 writes"):
        sink.close()
    assert sink.n_write_failures == 4
    fleet.close()
