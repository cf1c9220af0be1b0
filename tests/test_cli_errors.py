"""Every command-line error is one line naming the file, flag or element; exit status 2.

The cases of issue 9 (item 6: about 20 tracebacks) and issue 11 (the CLI's words), each
asserting the exit status, exactly one line on stderr, what it names and no traceback.
Outputs (``--plot``, ``--out``) are checked before a run starts: those tests make the run
itself fail, so that a check done after it would show.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from feedbackopt import grid
from feedbackopt.cli import build_parser, main

DATA = grid.DATA_DIR
SRC = Path(__file__).resolve().parents[1] / "src"


def _error(capsys: pytest.CaptureFixture[str], *argv: str, names: str | list[str]) -> str:
    """Run ``feedbackopt ARGV``; assert exit 2, one stderr line naming ``names``; return it."""
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse's own errors
        code = int(exc.code or 0)
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert code == 2, (code, captured.out, captured.err)
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err + captured.out
    for name in [names] if isinstance(names, str) else names:
        assert name in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def simple() -> dict:
    return json.loads((DATA / "simple_example.json").read_text())


def _write(path: Path, data: dict) -> str:
    path.write_text(json.dumps(data))
    return str(path)


# -- networks that are no networks (issue 9, item 6) --------------------------------------

def test_an_isolated_bus(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                         simple: dict) -> None:
    pytest.importorskip("power_grid_model")
    data = copy.deepcopy(simple)
    data["buses"].append({"u_rated": 400.0, "u_pu_max": 1.05, "u_pu_min": 0.95})
    path = _write(tmp_path / "isolated.json", data)
    _error(capsys, "grid", path, names=[path, "buses[2] is connected to no source"])


def test_a_single_bus(capsys: pytest.CaptureFixture[str], tmp_path: Path, simple: dict) -> None:
    data = copy.deepcopy(simple)
    data["buses"], data["lines"] = data["buses"][:1], []
    data["renew_gens"][0]["bus"] = data["loads"][0]["bus"] = 0
    path = _write(tmp_path / "one.json", data)
    _error(capsys, "grid", path, names=[path, "single bus"])


@pytest.mark.parametrize(("table", "field", "value"), [
    ("lines", "r1", -0.25), ("lines", "x1", -0.2), ("lines", "r1", float("inf")),
    ("buses", "u_rated", float("inf")), ("loads", "p_norm", float("inf")),
    ("renew_gens", "p_max", float("inf")),
])
def test_unphysical_fields_name_the_element(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                            simple: dict, table: str, field: str,
                                            value: float) -> None:
    data = copy.deepcopy(simple)
    data[table][0][field] = value
    path = _write(tmp_path / "bad.json", data)
    _error(capsys, "grid", path, names=[path, f"{table}[0].{field} = {value:g} must be"])


def test_pandapower_nets_without_ext_grid_or_with_a_negative_line(
        capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    pp = pytest.importorskip("pandapower")
    import pandapower.networks as pn

    net = pn.example_simple()
    net.ext_grid = net.ext_grid.iloc[0:0]
    path = tmp_path / "noext.json"
    pp.to_json(net, str(path))
    _error(capsys, "grid", str(path), names=[str(path), "ext_grid"])
    net = pn.example_simple()
    net.line.loc[net.line.index[0], "r_ohm_per_km"] = -0.1
    path = tmp_path / "neg.json"
    pp.to_json(net, str(path))
    _error(capsys, "grid", str(path), names=[str(path), "line 0 has r_ohm_per_km = -0.1"])


def test_files_that_are_not_network_files(capsys: pytest.CaptureFixture[str],
                                          tmp_path: Path) -> None:
    pytest.importorskip("pandapower")
    module_only = tmp_path / "pp.json"
    module_only.write_text(json.dumps({"_module": "pandapower.auxiliary"}))
    _error(capsys, "grid", str(module_only), names=[str(module_only), "pandapower"])
    folder = tmp_path / "x.json"
    folder.mkdir()
    _error(capsys, "grid", str(folder), names=[str(folder), "is a folder"])
    binary = tmp_path / "bin.json"
    binary.write_bytes(bytes(range(256)))
    _error(capsys, "grid", str(binary), names=str(binary))
    fake = tmp_path / "fake.xlsx"
    fake.write_text("not a workbook")
    _error(capsys, "grid", str(fake), names=[str(fake), "not an Excel workbook"])
    _error(capsys, "grid", "__class__", names="'__class__' is neither a file")
    _error(capsys, "grid", str(tmp_path / "missing.json"), names="does not exist")


def test_a_utf16_file_runs_like_the_utf8_one(capsys: pytest.CaptureFixture[str],
                                             tmp_path: Path) -> None:
    pytest.importorskip("power_grid_model")
    path = tmp_path / "utf16.json"
    path.write_bytes((DATA / "simple_example.json").read_text().encode("utf-16"))
    assert main(["grid", str(path), "--json"]) == 0
    a = json.loads(capsys.readouterr().out)
    assert main(["grid", "simple_example", "--json"]) == 0
    b = json.loads(capsys.readouterr().out)
    assert a["status"] == "converged" and a["cost"] == pytest.approx(b["cost"], rel=1e-12)


# -- flags: named as the user wrote them (issue 11) ------------------------------------------

@pytest.mark.parametrize(("argv", "names"), [
    (["--v-min", "nan"], "argument --v-min: expected a finite number, got 'nan'"),
    (["--v-max", "-1"], "argument --v-max"),
    (["--step-size", "inf"], "argument --step-size"),
    (["--step-size", "fast"],
     "argument --step-size: expected 'auto' or a finite number > 0, got 'fast'"),
    (["--step-size", "-1"],
     "argument --step-size: expected 'auto' or a finite number > 0, got '-1'"),
    (["--max-iter", "0"], "argument --max-iter"),
    (["--facets", "3"], "argument --facets"),
    (["--sensitivity-update", "bogus"], "argument --sensitivity-update"),
    (["--engine", "nope"], "argument --engine: invalid choice"),
    (["--algorithm", "nope"], "argument --algorithm: invalid choice"),
    (["--on-infeasible", "maybe"], "argument --on-infeasible"),
])
def test_bad_flag_values_name_the_flag(capsys: pytest.CaptureFixture[str], argv: list[str],
                                       names: str) -> None:
    line = _error(capsys, "grid", "simple_example", *argv, names=names)
    assert "v_min[" not in line and "update must be" not in line


def test_argparse_errors_are_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    _error(capsys, "grid", names=["feedbackopt grid: error:", "network",
                                  "(see 'feedbackopt grid --help')"])
    _error(capsys, "nope", names=["feedbackopt: error:", "invalid choice: 'nope'"])
    _error(capsys, "reproduce", "haberle2021", names=["--out", "required"])


def test_limits_against_the_files_name_the_flag(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("power_grid_model")
    line = _error(capsys, "grid", "simple_example", "--v-min", "1.1",
                  names=["--v-min 1.1", "1.05 pu at bus 0", "--v-max"])
    assert "v_min[" not in line
    _error(capsys, "grid", "simple_example", "--v-min", "1.02", "--v-max", "1.01",
           names="--v-min 1.02 must be below --v-max 1.01")


def test_options_that_do_not_apply_are_named(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("power_grid_model")
    _error(capsys, "grid", "simple_example", "--algorithm", "primal-dual", "--on-infeasible",
           "relax", names="--on-infeasible does not apply to --algorithm primal-dual")
    _error(capsys, "grid", "simple_example", "--engine", "pandapower", "--transformer-loading",
           "current", names="--transformer-loading applies to --engine power-grid-model only")
    _error(capsys, "grid", "simple_example", "--day", "--engine", "pandapower",
           names="--engine applies to one run")
    _error(capsys, "grid", "simple_example", "--intervals", "4", names="--intervals applies")


def test_an_unknown_solver_names_the_flag(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("power_grid_model")
    _error(capsys, "grid", "simple_example", "--solver", "no-such-solver",
           names=["--solver", "'no-such-solver'"])


def test_a_missing_solver_backend_says_the_pip_command(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("power_grid_model")
    qp = pytest.importorskip("feedbackopt._qp")  # the core's solver registry
    installed = set(qp.available_solvers())
    missing = [name for name in qp.SOLVER_HINTS if name not in installed]
    if not missing:
        pytest.skip("every known QP backend is installed")
    line = _error(capsys, "grid", "simple_example", "--solver", missing[0],
                  names=["--solver", f"'{missing[0]}' is not installed", "pip install"])
    assert "solver=" not in line


def test_the_infeasible_message_says_the_flag(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("power_grid_model")
    # the source holds bus 0 at 1.0 pu: no set-point brings it below 0.99
    code = main(["grid", "simple_example", "--v-max", "0.99", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and out["status"] == "infeasible"
    assert "Pass --on-infeasible relax" in out["message"]
    assert "on_infeasible=" not in out["message"]
    code = main(["grid", "simple_example", "--v-max", "0.99", "--on-infeasible", "relax",
                 "--max-iter", "50", "--json"])
    relaxed = json.loads(capsys.readouterr().out)
    # relaxed: the run pulls bus 1 down to the relaxed limit 1.0 of bus 0, then stops as soon as
    # its input is stationary with the violation left: infeasible, the row named
    assert relaxed["status"] == "infeasible" and relaxed["iterations"] < 50
    assert "v[bus 0] <= 0.99" in relaxed["message"] and "cannot be met" in relaxed["message"]
    assert relaxed["v_max"] == pytest.approx(1.0, abs=1e-4)


# -- outputs, checked before the run ---------------------------------------------------------

@pytest.fixture
def no_run(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any run fails loudly: an output check made after the run would show."""
    import feedbackopt

    def boom(*args: object, **kwargs: object) -> None:
        raise AssertionError("the run started before the outputs were checked")

    monkeypatch.setattr(feedbackopt, "simulate", boom)
    monkeypatch.setattr("feedbackopt.grid.day.simulate_day", boom)
    monkeypatch.setattr("feedbackopt.reproduce.haberle2021.run_study", boom)


def test_plot_into_a_missing_folder_or_an_unknown_format(
        capsys: pytest.CaptureFixture[str], tmp_path: Path, no_run: None) -> None:
    pytest.importorskip("matplotlib")
    missing = str(tmp_path / "nowhere" / "run.png")
    _error(capsys, "grid", "simple_example", "--plot", missing,
           names=["--plot", "nowhere", "does not exist"])
    _error(capsys, "grid", "simple_example", "--plot", str(tmp_path / "run.foo"),
           names=["--plot", "'.foo'", "png"])
    _error(capsys, "grid", "simple_example", "--plot", str(tmp_path / "run"),
           names=["--plot", "no extension"])
    _error(capsys, "grid", "simple_example", "--plot", str(tmp_path),
           names=["--plot", "no extension"])
    (tmp_path / "d.png").mkdir()
    _error(capsys, "grid", "simple_example", "--plot", str(tmp_path / "d.png"),
           names=["--plot", "is a folder"])
    _error(capsys, "grid", "simple_example", "--day", "--plot", missing, names="--plot")
    assert not (tmp_path / "run.foo").exists()


def test_reproduce_out_onto_a_file_or_an_unwritable_path(
        capsys: pytest.CaptureFixture[str], tmp_path: Path, no_run: None) -> None:
    pytest.importorskip("matplotlib")
    afile = tmp_path / "afile"
    afile.write_text("")
    _error(capsys, "reproduce", "haberle2021", "--out", str(afile),
           names=["--out", "is a file, not a folder"])
    _error(capsys, "reproduce", "haberle2021", "--out", str(afile / "sub"),
           names=["--out", "cannot create the folder"])
    if sys.platform.startswith("linux"):
        _error(capsys, "reproduce", "haberle2021", "--out", "/proc/feedbackopt-out",
               names=["--out", "cannot create the folder"])
    if hasattr(os, "geteuid") and os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        try:
            _error(capsys, "reproduce", "haberle2021", "--out", str(locked),
                   names=["--out", "cannot be written"])
        finally:
            locked.chmod(0o700)


# -- runs that end with a status: printed, never a traceback ------------------------------

@pytest.mark.parametrize(("fault", "status"), [("raise", "plant_error"), ("nan", "diverged")])
def test_text_mode_on_a_failed_run(capsys: pytest.CaptureFixture[str],
                                   monkeypatch: pytest.MonkeyPatch, fault: str,
                                   status: str) -> None:
    pytest.importorskip("power_grid_model")
    from feedbackopt.errors import PlantError
    from feedbackopt.grid.plant import GridPlant

    apply = GridPlant.apply
    calls = {"n": 0}

    def failing(self: GridPlant, u: np.ndarray) -> np.ndarray:
        calls["n"] += 1
        if calls["n"] < 3:
            return apply(self, u)
        if fault == "raise":
            raise PlantError("power flow failed (injected)")
        return np.full(self.n_outputs, np.nan)

    monkeypatch.setattr(GridPlant, "apply", failing)
    code = main(["grid", "simple_example_with_transformer"])
    captured = capsys.readouterr()
    assert code == 1 and captured.err == ""
    assert f": {status} after" in captured.out and "Traceback" not in captured.out
    assert len(captured.out.splitlines()) == 3
    if fault == "nan":
        assert "voltage n/a .. n/a pu" in captured.out


def test_a_power_flow_that_fails_at_the_start(capsys: pytest.CaptureFixture[str],
                                              tmp_path: Path, simple: dict) -> None:
    pytest.importorskip("power_grid_model")
    data = copy.deepcopy(simple)
    data["loads"][0]["p_norm"] = 5e6  # 5 MW on a 50 A line: no power-flow solution
    path = _write(tmp_path / "heavy.json", data)
    code = main(["grid", path, "--plot", str(tmp_path / "run.png")])
    captured = capsys.readouterr()
    assert code == 1 and captured.err == "" and "Traceback" not in captured.out
    lines = captured.out.splitlines()
    assert len(lines) == 3 and "plant_error after 0 iterations" in lines[0]
    assert "power flow failed" in lines[2] and "cost n/a" in lines[1]
    assert (tmp_path / "run.png").stat().st_size > 0


# -- the common handler ------------------------------------------------------------------

def test_an_unexpected_error_is_one_line_with_the_debug_hint(
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(args: argparse.Namespace) -> int:
        raise RuntimeError("something\nbroke")

    monkeypatch.setattr("feedbackopt.grid.cli._run_once", broken)
    _error(capsys, "grid", "simple_example",
           names="error: RuntimeError: something broke (rerun with --debug for the traceback)")
    with pytest.raises(RuntimeError, match="something"):
        main(["grid", "simple_example", "--debug"])
    with pytest.raises(RuntimeError, match="something"):
        main(["--debug", "grid", "simple_example"])


def test_json_mode_errors_are_json_on_stdout_and_one_line_on_stderr(
        capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code = main(["grid", str(tmp_path / "missing.json"), "--json"])
    captured = capsys.readouterr()
    assert code == 2 and len(captured.err.splitlines()) == 1
    out = json.loads(captured.out)
    assert out["status"] == "error" and "missing.json" in out["message"]


def test_warnings_are_one_line_each(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                    simple: dict) -> None:
    pytest.importorskip("power_grid_model")
    data = copy.deepcopy(simple)
    data["buses"][1]["index"] = 7  # the peer ignores index fields; we say so
    path = _write(tmp_path / "idx.json", data)
    assert main(["grid", path]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == ["feedbackopt grid: warning: buses[1].index = 7 differs from its position 1; "
                   "the index field is ignored and elements are referenced by position"]


def test_every_option_has_help() -> None:
    parser = build_parser()
    subparsers = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    assert subparsers
    for name, sub in [("feedbackopt", parser), *subparsers[0].choices.items()]:
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help and action.help.strip(), f"{name}: {action.dest} has no help"


def test_in_a_fresh_process(tmp_path: Path) -> None:
    """The installed entry point: one line, exit 2, no traceback (nothing imported before)."""
    pytest.importorskip("matplotlib")
    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.run(
        [sys.executable, "-m", "feedbackopt.cli", "grid", "simple_example", "--plot",
         str(tmp_path / "missing" / "run.png")],
        capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [
        f"feedbackopt grid: error: --plot '{tmp_path / 'missing' / 'run.png'}': folder "
        f"'{tmp_path / 'missing'}' does not exist"]


def test_pandapower_nets_default_to_the_plants_engine(capsys: pytest.CaptureFixture[str],
                                                      tmp_path: Path) -> None:
    pp = pytest.importorskip("pandapower")
    pytest.importorskip("power_grid_model")
    from feedbackopt.grid.engines import make_engine
    from feedbackopt.grid.pandapower_convert import to_pandapower
    from feedbackopt.grid.plant import GridPlant

    path = tmp_path / "net.json"
    pp.to_json(to_pandapower(grid.example_network("simple_example")), str(path))
    assert main(["grid", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    net = grid.load_network(path)
    assert out["engine"] == GridPlant(net).engine_name == "power-grid-model"
    assert type(make_engine(net)).__name__ == "PowerGridModelEngine"
    assert main(["grid", "simple_example", "--json"]) == 0
    same = json.loads(capsys.readouterr().out)
    assert out["cost"] == pytest.approx(same["cost"], rel=1e-6)
    # a net the conversion cannot take says which flag to use; one without units says so
    _error(capsys, "grid", "example_simple", names=["example_simple:", "--engine pandapower"])
    _error(capsys, "grid", "case33bw", names=["case33bw:", "no in-service sgen"])


# -- a new user's trial: flags named, JSON for argument errors, counted words -----------------

def test_a_simbench_profile_code_simbench_does_not_know_names_the_flag(
        capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("simbench")
    pytest.importorskip("power_grid_model")
    line = _error(capsys, "grid", "lv_97bus", "--profile", "simbench:NOTACODE", "--day",
                  names="--profile")
    # load_simbench's message (what simbench said is in the middle), behind the flag
    assert line.startswith("feedbackopt grid: error: --profile: 'NOTACODE' is not a SimBench "
                           "grid code simbench can build (")
    assert line.endswith("); e.g. '1-MV-rural--2-sw'") and "--debug" not in line


@pytest.mark.parametrize("day", ["400", "366", "-1"])
def test_a_simbench_profile_day_out_of_range_names_the_flag(
        capsys: pytest.CaptureFixture[str], day: str) -> None:
    # checked before anything is loaded: neither simbench nor an engine is needed
    line = _error(capsys, "grid", "lv_97bus", "--profile", f"simbench:1-LV-rural1--0-sw:{day}",
                  "--day", names="--profile")
    assert line == f"feedbackopt grid: error: --profile: DAY must be in 0..365, got {int(day)}"


@pytest.mark.parametrize(("argv", "message"), [
    (["grid", "lv_97bus", "--max-iter", "-3", "--json"],
     "argument --max-iter: expected an integer >= 1, got '-3'"),
    (["grid", "--json"], "the following arguments are required: network"),
    (["grid", "lv_97bus", "--json", "--step-size", "nan"],
     "argument --step-size: expected 'auto' or a finite number > 0, got 'nan'"),
    (["grid", "lv_97bus", "--json", "--bogus"], "unrecognized arguments: --bogus"),
])
def test_argument_errors_with_json_print_the_json_error_too(
        capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    captured = capsys.readouterr()
    assert exc.value.code == 2
    assert json.loads(captured.out) == {"status": "error", "message": message}
    assert len(captured.err.splitlines()) == 1 and message in captured.err


def test_argument_errors_without_json_print_nothing_on_stdout(
        capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["grid", "lv_97bus", "--max-iter", "-3"],
                 ["reproduce", "haberle2021", "--json"],  # reproduce has no --json
                 ["grid", "lv_97bus", "--", "--json"]):  # after --: not an option
        with pytest.raises(SystemExit) as exc:
            main(argv)
        captured = capsys.readouterr()
        assert exc.value.code == 2 and captured.out == "", argv
        assert len(captured.err.splitlines()) == 1


def test_one_iteration_is_singular_and_zero_has_no_time_per_iteration(
        capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("power_grid_model")
    assert main(["grid", "simple_example", "--max-iter", "1"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("simple_example on power-grid-model, projected-gradient: "
                            "max_steps after 1 iteration (")
    assert first.endswith(" ms per iteration)")
    # infeasible at the first step: 0 iterations, so no time per iteration
    assert main(["grid", "simple_example", "--v-max", "0.99"]) == 1
    first = capsys.readouterr().out.splitlines()[0]
    assert first == ("simple_example on power-grid-model, projected-gradient: infeasible "
                     "after 0 iterations")
    assert main(["grid", "simple_example", "--v-max", "0.99", "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["iterations"] == 0 and out["ms_per_iteration"] is None


@pytest.mark.parametrize(("argv", "flag"), [
    (["grid", "lv_97bus", "--steps", "10"], "--steps"),  # was read as --steps-per-interval
    (["grid", "lv_97bus", "--js"], "--js"),  # was read as --json
])
def test_an_abbreviated_flag_is_an_error_not_another_flag(
        capsys: pytest.CaptureFixture[str], argv: list[str], flag: str) -> None:
    """argparse's prefix matching would turn ``--steps 10`` into ``--steps-per-interval 10``,
    a run of another length without a word; the flag must be given in full."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert f"unrecognized arguments: {flag}" in err and "did you mean" in err


def test_saddle_point_is_the_primal_dual_controller(capsys: pytest.CaptureFixture[str]) -> None:
    """The paper calls the primal-dual baseline a saddle-point scheme: the alias runs it, in
    the CLI and in make_controller, and an unknown name lists the aliases."""
    import feedbackopt as fo
    from feedbackopt.cli import build_parser
    from feedbackopt.controllers import make_controller
    from feedbackopt.errors import InvalidArgumentError
    from feedbackopt.examples import haberle2021 as ex

    args = build_parser().parse_args(["grid", "lv_97bus", "--algorithm", "saddle-point"])
    assert args.algorithm == "primal-dual"
    problem = ex.make().problem
    ctrl = make_controller("saddle-point", problem, step_size=0.1, dual_step_size=0.5)
    assert isinstance(ctrl, fo.PrimalDual)
    with pytest.raises(InvalidArgumentError, match="saddle-point = primal-dual"):
        make_controller("saddle", problem, step_size=0.1)
