"""Plain Modbus TCP source and sink (registers by address), sync and asyncio, against the
simulated inverter fleet read and written as bare registers."""

from __future__ import annotations

import re

import numpy as np
import pytest

pytest.importorskip("pymodbus")
pytest.importorskip("pandapower")
pytest.importorskip("power_grid_model")

import feedbackopt as fo  # noqa: E402
from feedbackopt import online  # noqa: E402
from feedbackopt.cli import main  # noqa: E402
from feedbackopt.devices import modbus as mb  # noqa: E402
from feedbackopt.devices.demo import demo_plant  # noqa: E402
from feedbackopt.devices.server import InverterFleetServer  # noqa: E402
from feedbackopt.errors import InvalidArgumentError  # noqa: E402
from feedbackopt.grid.measured import measured_problem  # noqa: E402

V_MAX = 1.028
IDS = [1, 2, 3, 4]


@pytest.fixture(scope="module")
def world():
    truth, plant = demo_plant(v_max=V_MAX), demo_plant(v_max=V_MAX)
    buses = plant.units["bus"].to_numpy()
    view, problem = measured_problem(plant, buses)
    ref = fo.simulate(view, fo.ProjectedGradient(problem, 0.5, sensitivity=view.jacobian),
                      plant.initial_input(), 300, tol=1e-9)
    assert ref.converged
    return dict(truth=truth, view=view, problem=problem, u0=plant.initial_input(), ref=ref)


@pytest.fixture
def server(world):
    world["truth"].reset()
    with InverterFleetServer(world["truth"], unit_ids=IDS) as srv:
        yield srv


def register_map(server):
    """The fleet as bare registers: VL1 of model 701 (0.01 V) -> pu; WMaxLimPct of 704
    (0.01 % of WMax) and VarSet (var) <- kW and kvar; the enables written once."""
    units = [server.units[u] for u in IDS]
    w_max = np.array([u.get(702, "WMax") * 10.0 for u in units])  # W (W_SF = 1)
    var_max = np.array([u.get(702, "VarMaxInj") * 10.0 for u in units])
    source = dict(unit_id=IDS, addresses=[u.address(701, "VL1") for u in units],
                  data_type="uint16", scale=0.01 / 230.0)
    sink = dict(unit_id=IDS + IDS,
                addresses=[u.address(704, "WMaxLimPct") for u in units]
                + [u.address(704, "VarSet") for u in units],
                data_type=["uint16"] * 4 + ["int32"] * 4,
                scale=list(w_max * 1e-7) + [1e-3] * 4)
    init = [[u.unit_id, u.address(704, name), 1] for u in units
            for name in ("WMaxLimPctEna", "VarSetEna")]
    lower = [0.0] * 4 + list(-var_max / 1e3)
    upper = list(w_max / 1e3) + list(var_max / 1e3)
    return source, sink, init, lower, upper


def test_registers_encode_and_decode_every_type():
    for data_type, value, scale in (("int16", -12.34, 0.01), ("uint16", 655.35, 0.01),
                                    ("int32", -123456.0, 1.0), ("uint32", 4e9, 1.0),
                                    ("float32", 1.5e-3, 1.0)):
        reg = mb.Register(1, 0, data_type, scale, 0.5)
        regs = reg.encode(value)
        assert len(regs) == reg.count and all(0 <= r <= 0xFFFF for r in regs)
        assert reg.decode(regs) == pytest.approx(value, rel=1e-6, abs=scale / 2)
    assert mb.Register(1, 0, "int16").encode(-1) == (0xFFFF,)
    assert mb.Register(1, 0, "int32").encode(-2) == (0xFFFF, 0xFFFE)  # high word first
    with pytest.raises(InvalidArgumentError, match="does not fit uint16"):
        mb.Register(1, 7, "uint16").encode(-1.0)
    with pytest.raises(InvalidArgumentError, match="sink.data_type must be one of"):
        mb.registers(2, unit=1, addresses=[0, 1], data_type="int8", name="sink")
    with pytest.raises(InvalidArgumentError, match="source.scale must have 2 entries"):
        mb.registers(2, unit=1, addresses=[0, 1], scale=[1.0], name="source")


@pytest.mark.parametrize("use_async", [False, True], ids=["sync", "asyncio"])
def test_the_loop_converges_through_bare_registers_with_injected_faults(world, server, use_async):
    src_map, sink_map, init, lower, upper = register_map(server)
    n, p = world["problem"].n_outputs, world["problem"].n_inputs
    conn_cls = mb.AsyncModbusTcp if use_async else mb.ModbusTcp
    fleet = conn_cls("127.0.0.1", server.port, IDS, timeout=0.3, retries=0)
    if not use_async:
        fleet.connect()
    assert fleet.models == {}  # nothing scanned: registers by address only
    clock = online.SimulatedClock()
    source = (mb.AsyncModbusSource if use_async else mb.ModbusSource)(
        fleet, mb.registers(n, unit=src_map["unit_id"], addresses=src_map["addresses"],
                            data_type=src_map["data_type"], scale=src_map["scale"]),
        clock=clock.now)
    sink = (mb.AsyncModbusSink if use_async else mb.ModbusSink)(
        fleet, mb.registers(p, unit=sink_map["unit_id"], addresses=sink_map["addresses"],
                            data_type=sink_map["data_type"], scale=sink_map["scale"]),
        lower=lower, upper=upper, max_rate=20.0, init=init, source=source, stale_after=30.0,
        clock=clock.now)

    def inject(j, u, y, info):
        if j == 3:
            server.inject(drop=2, delay=1, delay_seconds=0.1, fail_writes=1)
        return False

    ctrl = fo.ProjectedGradient(world["problem"], 0.5, sensitivity=world["view"].jacobian)
    result = online.Runner(ctrl, source, sink, period=1.0, u0=world["u0"], clock=clock,
                           missing="skip", handle_signals=False, callback=inject,
                           clip_tol=1e-3, tol=0.01).run(60)
    fleet.close()
    assert server.faults.injected == {"drop": 2, "delay": 1, "fail_writes": 1}
    assert result.status == "converged", result.message
    assert fleet.n_failed == 3 and source.n_failures + sink.n_write_failures == 3
    np.testing.assert_allclose(result.u[-1], world["ref"].u_final, rtol=0, atol=0.1)
    np.testing.assert_allclose(server.injections(), result.u[-1], rtol=0, atol=1e-3)
    vm = np.asarray(world["truth"].apply(server.injections()))
    assert vm[world["truth"].voltage_slice].max() <= V_MAX + 1e-4
    # only its set-point registers and the init registers were ever written
    allowed = {(u, a) for u, a in zip(sink_map["unit_id"], sink_map["addresses"], strict=True)}
    allowed |= {(u, a) for u, a, _ in init}
    assert {(u, a) for u, a, _ in server.writes} == allowed
    assert np.abs(np.diff(result.u, axis=0)).max() <= 20.0 + 1e-3  # the rate limit


def test_a_modbus_config_runs_from_the_command_line(world, server, tmp_path, capsys):
    import json

    src_map, sink_map, init, lower, upper = register_map(server)

    def table(d):
        return "\n".join(f"{k} = {json.dumps(v)}" for k, v in d.items())

    conn = {"type": "modbus", "host": "127.0.0.1", "port": server.port, "timeout": 0.5,
            "asyncio": True}
    text = f"""
[problem]
example = "sunspec-demo"
outputs = "units"
[controller]
step_size = 0.5
[source]
{table({**conn, **src_map, "labels": ["v1", "v2", "v3", "v4"]})}
[sink]
{table({**conn, **sink_map, "lower": lower, "upper": upper, "init": init, "max_rate": 20.0,
        "stale_after": 30.0})}
[run]
period = 1.0
clock = "simulated"
n_steps = 60
tol = 0.01
clip_tol = 1e-3
log = "{tmp_path / 'log'}"
"""
    cfg = tmp_path / "modbus.toml"
    cfg.write_text(text)
    assert main(["online", str(cfg)]) == 0
    line = capsys.readouterr().out.strip()
    # (the first step comes at the clock time of the initial write: the rate limit holds it)
    assert re.fullmatch(r"converged: \d+ ticks, \d+ steps, faults: (none|clipped 1); log .*",
                        line), line
    df = online.read_log(tmp_path / "log")
    assert [c for c in df.columns if c.startswith("y:")] == ["y:v1", "y:v2", "y:v3", "y:v4"]
    u_end = df[df["event"] == "step"].filter(like="u_applied:").to_numpy()[-1]
    np.testing.assert_allclose(u_end, world["ref"].u_final, rtol=0, atol=0.1)
    # the run is over: the safe set-point (0 clipped to the limits: P and Q at 0)
    np.testing.assert_allclose(server.injections(), np.zeros(8), atol=1e-3)
    bad = re.sub(r"\nlower = .*", "", text)
    cfg.write_text(bad.replace(f"log = \"{tmp_path / 'log'}\"", f"log = \"{tmp_path / 'log2'}\""))
    assert main(["online", str(cfg)]) != 0
    assert "sink.lower is required" in capsys.readouterr().err
