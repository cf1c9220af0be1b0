"""``feedbackopt online CONFIG.toml`` and ``feedbackopt online resume LOG``: one line, keys named."""

from __future__ import annotations

import sys

import numpy as np
import pytest

import feedbackopt as fo
from child_process import with_sigint
from feedbackopt import online
from feedbackopt.cli import main
from feedbackopt.examples import haberle2021 as ex

pytest.importorskip("pyarrow")

CONFIG = """
[problem]
example = "haberle2021"
[controller]
algorithm = "primal-dual"
step_size = 0.1
dual_step_size = 0.5
[source]
type = "plant"
[sink]
type = "plant"
[run]
period = 1.0
clock = "simulated"
n_steps = 30
u0 = [0.9, -0.9]
log = "{log}"
read_timeout = 0.5
missing = "hold"
hold_periods = 2
output_bounds = [-10.0, 10.0]
"""


def write(tmp_path, text, name="run.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_run_then_resume_continues_the_configured_run(tmp_path, capsys):
    log = tmp_path / "log"
    cfg = write(tmp_path, CONFIG.format(log=log))
    assert main(["online", cfg, "--n-steps", "12"]) == 0
    out = capsys.readouterr()
    assert out.out.strip() == f"max_steps: 13 ticks, 12 steps, faults: none; log {log}"
    assert out.err == ""
    assert main(["online", "resume", str(log)]) == 0  # finishes the configured 30 steps
    assert capsys.readouterr().out.startswith("max_steps: 18 ticks, 17 steps")
    df = online.read_log(log)
    ticks = df[df["event"] != "end"]
    assert list(ticks["tick"]) == list(range(31))
    # the whole run is the uninterrupted one (the duals came back from the log)
    ref = fo.simulate(ex.make().plant, fo.PrimalDual(ex.make().problem, 0.1, dual_step_size=0.5),
                      [0.9, -0.9], 29, tol=0)
    steps = ticks[ticks["event"] == "step"]
    np.testing.assert_allclose(steps[["u_applied:u[0]", "u_applied:u[1]"]].to_numpy()[:29], ref.u[1:],
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize("edit,needle", [
    (("period = 1.0", 'period = "fast"'), "run.period must be a number > 0, got 'fast'"),
    (("step_size = 0.1", "step = 0.1"), "unknown key controller.step"),
    (('clock = "simulated"', 'clock = "sundial"'), "run.clock must be 'wall' or 'simulated'"),
    (("dual_step_size = 0.5", "dual_step_size = -1"), "controller.dual_step_size must be a number > 0"),
    (('algorithm = "primal-dual"', 'algorithm = "magic"'), "controller.algorithm must be one of"),
    (('missing = "hold"', 'missing = "zero"'), "missing must be 'skip' or 'hold'"),
    (("u0 = [0.9, -0.9]", "u0 = [3.0, 0.0]"), "u0 = [3. 0.] is not in the input set"),
    (("u0 = [0.9, -0.9]", 'u0 = "middle"'), "run.u0 must be a list of numbers"),
    (("n_steps = 30", "n_steps = 2.5"), "run.n_steps must be an integer"),
    (('example = "haberle2021"', 'example = "nope"'), "problem.example must be one of haberle2021"),
    (('type = "plant"', 'type = "plant"\nport = 502'), "source.port is not a key of source.type = 'plant'"),
    (("[run]", "[runn]"), "unknown section [runn]"),
    (("period = 1.0", "periods = 1.0"), "unknown key run.periods"),
    (("output_bounds = [-10.0, 10.0]", "output_bounds = [1.0]"), "run.output_bounds must be [lower, upper]"),
])
def test_errors_name_the_key_in_one_line(tmp_path, capsys, edit, needle):
    cfg = write(tmp_path, CONFIG.format(log=tmp_path / "log").replace(*edit, 1))
    assert main(["online", cfg]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("feedbackopt online: error: ") and needle in err, err


def test_bad_files_and_logs(tmp_path, capsys):
    bad = write(tmp_path, "[problem\nexample = 1")
    assert main(["online", bad]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert main(["online", str(tmp_path / "none.toml")]) == 2
    assert "No such file" in capsys.readouterr().err
    assert main(["online", "resume", str(tmp_path / "nolog")]) == 2
    assert "does not exist" in capsys.readouterr().err
    # a log written from Python stores no configuration: resume names the way
    e = ex.make()
    io = online.PlantIO(e.plant)
    online.Runner(fo.ProjectedGradient(e.problem, 0.1), io, io, period=1.0, u0=[0.9, -0.9],
                  clock=online.SimulatedClock(), log=tmp_path / "pylog").run(2)
    assert main(["online", "resume", str(tmp_path / "pylog")]) == 2
    assert "online.resume" in capsys.readouterr().err
    assert main(["online", "a.toml", "b.toml"]) == 2
    assert "one configuration file" in capsys.readouterr().err


GRID_CONFIG = """
[problem]
network = "simple_example_with_transformer"
v_max = 1.04
[controller]
step_size = 0.5
[run]
period = 1.0
clock = "simulated"
n_steps = 15
log = "{log}"
"""


def test_a_grid_network_runs_as_simulate_does(tmp_path, capsys):
    pytest.importorskip("power_grid_model")
    from feedbackopt.grid.cli import _prepare

    log = tmp_path / "log"
    assert main(["online", write(tmp_path, GRID_CONFIG.format(log=log))]) == 0
    assert capsys.readouterr().out.startswith("max_steps: 16 ticks, 15 steps, faults: none")
    df = online.read_log(log)
    meta = df.attrs["meta"][0]
    assert meta["output_labels"][:3] == ["vm[0]", "vm[1]", "vm[2]"] and meta["output_upper"][0] == 1.04
    prep = _prepare("simple_example_with_transformer", say=str, v_max=1.04, step_size=0.5)
    ref = fo.simulate(prep.plant, prep.controller, prep.plant.initial_input(), 15, tol=0)
    steps = df[df["event"] == "step"]
    applied = steps[[f"u_applied:{s}" for s in meta["input_labels"]]].to_numpy()
    m = ref.n_steps
    np.testing.assert_allclose(applied[:m], ref.u[1:], rtol=0, atol=1e-9)


WALL_CONFIG = """
[problem]
example = "haberle2021"
[run]
period = 0.02
n_steps = 1000000
u0 = [0.9, -0.9]
log = "{log}"
"""


@pytest.mark.slow  # a real browser or a child process: seconds on a busy machine
def test_sigterm_to_the_command_ends_interrupted_with_the_log_closed(tmp_path):
    import signal
    import subprocess
    import time

    log = tmp_path / "log"
    cfg = write(tmp_path, WALL_CONFIG.format(log=log))
    proc = subprocess.Popen([sys.executable, "-m", "feedbackopt.cli", "online", cfg],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if (log / "segment-0000.arrows").exists() and len(online.read_log(log)) >= 10:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert out.startswith("interrupted: ") and out.count("\n") == 1 and err == ""
    df = online.read_log(log)
    assert df.attrs["truncated"] == []
    assert df.iloc[-1]["event"] == "end" and df.iloc[-1]["status"] == "interrupted"
    assert "SIGTERM" in df.iloc[-1]["reason"]


@pytest.mark.slow  # a real browser or a child process: seconds on a busy machine
def test_dashboard_command_serves_a_log(tmp_path):
    import json
    import signal
    import subprocess
    import urllib.request

    log = tmp_path / "log"
    assert main(["online", write(tmp_path, CONFIG.format(log=log)), "--n-steps", "4"]) == 0
    proc = subprocess.Popen(with_sigint("feedbackopt.cli", "online", "dashboard", str(log),
                                        "--dashboard", "0"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        url = line.split(" at ")[1].split(" ")[0]
        assert url.startswith("http://127.0.0.1:")
        payload = json.loads(urllib.request.urlopen(url + "api/log", timeout=10).read())
        assert payload["n_rows"] == 6 and payload["status"] == "max_steps"
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0


def test_a_yaml_configuration_is_the_same_loop(tmp_path, capsys):
    pytest.importorskip("yaml")
    log = tmp_path / "log"
    text = (f"problem: {{example: haberle2021}}\ncontroller: {{algorithm: primal-dual, step_size: 0.1, "
            f"dual_step_size: 0.5}}\nrun: {{period: 1.0, clock: simulated, n_steps: 5, u0: [0.9, -0.9], "
            f"log: '{log}'}}\n")
    assert main(["online", write(tmp_path, text, "run.yaml")]) == 0
    assert capsys.readouterr().out.startswith("max_steps: 6 ticks, 5 steps")
    assert main(["online", write(tmp_path, text.replace("period: 1.0", "period: fast"), "b.yml")]) == 2
    assert "run.period must be a number > 0, got 'fast'" in capsys.readouterr().err
    assert main(["online", write(tmp_path, "run: [1, 2", "c.yaml")]) == 2
    assert "not valid YAML" in capsys.readouterr().err


def test_run_keys_are_checked_before_any_device_is_reached(tmp_path, capsys):
    """A bad [run] value is named even where the configured device cannot be reached: the
    configuration is checked before the endpoints connect."""
    text = CONFIG.format(log=tmp_path / "log").replace(
        '[source]\ntype = "plant"', '[source]\ntype = "sunspec"\nhost = "127.0.0.1"\nport = 1\n'
        'unit_ids = [1]\ntimeout = 0.2\nretries = 0').replace("period = 1.0", "period = -1")
    assert main(["online", write(tmp_path, text)]) == 2
    err = capsys.readouterr().err
    assert "run.period must be a number > 0, got -1" in err, err
    assert "connect" not in err
