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


def test_the_example_config_runs_to_converged_against_the_fleet(tmp_path, server, truth, capsys):
    assert main(["online", configured(tmp_path, server.port)]) == 0
    out = capsys.readouterr()
    line = out.out.strip()
    m = re.fullmatch(r"converged: (\d+) ticks, (\d+) steps, faults: (.*); log (.*)", line)
    assert m, line
    assert out.err == ""
    n_ticks = int(m.group(1))
    buses = truth.units["bus"].to_numpy()
    # the limit holds in the server's own power flow at what the inverters hold, and binds
    vm = np.asarray(truth.apply(server.injections()))[truth.voltage_slice]
    assert vm[buses].max() <= V_MAX + 1e-4
    assert vm[buses].max() >= V_MAX - 5e-4
    assert vm.max() <= V_MAX + 1e-4  # no other bus above the band either
    assert np.asarray(truth.apply(truth.initial_input()))[buses].max() > V_MAX + 1e-3  # it was
    # the fixed point of simulate's loop on the same model, up to the registers' resolution
    model = demo_plant(v_max=V_MAX)
    view, problem = measured_problem(model, buses)
    ref = fo.simulate(view, fo.ProjectedGradient(problem, 0.5, sensitivity=view.jacobian),
                      model.initial_input(), 300, tol=1e-9)
    assert ref.converged
    np.testing.assert_allclose(server.injections(), ref.u_final, rtol=0, atol=0.1)
    # the log reads: every tick once, the end row says converged, the last applied input is
    # what the server holds
    df = online.read_log(m.group(4))
    ticks = df[df["event"] != "end"]
    assert list(ticks["tick"]) == list(range(n_ticks))
    assert df.iloc[-1]["event"] == "end" and df.iloc[-1]["status"] == "converged"
    assert df.attrs["truncated"] == []
    steps = ticks[ticks["event"] == "step"]
    applied = steps[[c for c in df.columns if c.startswith("u_applied:")]].to_numpy()
    assert [c.split(":", 1)[1] for c in df.columns if c.startswith("y:")] == [
        "v[1]", "v[2]", "v[3]", "v[4]"]
    np.testing.assert_allclose(applied[-1], server.injections(), rtol=0, atol=1e-3)
    assert int(ticks["fault:rejected"].sum()) == 0


@pytest.mark.parametrize("replace, key", [
    ({'outputs = "units"': 'outputs = "buses"'}, "problem.outputs must be one of all, units"),
    ({'outputs = "units"': 'outputs = "all"'}, "source.unit_ids: 4 inverters give 4 voltages"),
    ({"max_rate = 20.0": 'max_rate = "fast"'}, "sink.max_rate must be a number"),
    ({'example = "sunspec-demo"': 'example = "sunspec-demo"\nfacets = 8'},
     "problem.facets does not apply to problem.example = 'sunspec-demo'"),
    ({"clip_tol = 1e-3": "clip_tol = -1.0"}, "clip_tol"),
])
def test_errors_in_the_config_name_the_key(tmp_path, server, capsys, replace, key):
    assert main(["online", configured(tmp_path, server.port, **replace)]) != 0
    err = capsys.readouterr().err.strip()
    assert key in err and "\n" not in err, err
