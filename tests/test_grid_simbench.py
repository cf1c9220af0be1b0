"""SimBench: its nets run on the pandapower engine, its profiles drive a day of operation."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import grid
from feedbackopt.grid.day import simbench_day, simulate_day

sb = pytest.importorskip("simbench")


def test_simbench_net_on_pandapower_engine() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        net = sb.get_simbench_net("1-LV-rural1--0-sw")
    net.sgen[["p_mw", "sn_mva"]] *= 3.0  # enough PV to overvolt the feeder and overload the trafo
    plant = grid.GridPlant(net, engine="pandapower")
    problem = grid.grid_problem(plant, v_max=1.03, max_loading=1.0, facets=16)
    res = fo.simulate(plant, fo.ProjectedGradient(problem, step_size=0.5), plant.initial_input(),
                      n_steps=500, tol=1e-6)
    assert res.violation[0] > 1e-3  # the start overvolts ...
    assert res.status == "converged", res.message
    assert res.violation[-1] <= 1e-6  # ... the controller brings every bus into the band
    assert res.y_final[plant.voltage_slice].max() <= 1.03 + 1e-6


def test_simbench_day_profile_drives_a_day() -> None:
    prof = simbench_day("1-LV-rural1--0-sw", day_of_year=172)
    assert list(prof.columns) == ["hour", "pv", "load"] and len(prof) == 96
    assert prof["pv"].iloc[:16].max() == 0.0  # no sun before 04:00
    assert 0.3 < prof["pv"].max() <= 1.0 and 0.0 < prof["load"].min() < prof["load"].max() <= 1.5
    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    none = simulate_day(plant, "no-control", profile=prof, steps_per_interval=3)
    ours = simulate_day(plant, "projected-gradient", profile=prof, steps_per_interval=3)
    m_none, m_ours = none.metrics(), ours.metrics()
    assert m_ours["voltage_violation_h"] <= m_none["voltage_violation_h"]
    assert m_ours["loading_violation_h"] == 0.0 and m_ours["voltage_violation_h"] == 0.0
    assert np.isfinite(m_ours["curtailed_kwh"])


def test_simbench_day_with_a_code_simbench_does_not_know_says_so() -> None:
    from feedbackopt.errors import InvalidArgumentError
    from feedbackopt.grid.io import load_simbench

    with pytest.raises(InvalidArgumentError) as exc:
        simbench_day("NOTACODE", 172)
    with pytest.raises(InvalidArgumentError) as loaded:
        load_simbench("NOTACODE")
    assert str(exc.value) == str(loaded.value)  # the loader's message, word for word
    assert str(exc.value).startswith("'NOTACODE' is not a SimBench grid code simbench can "
                                     "build (")
    assert str(exc.value).endswith("; e.g. '1-MV-rural--2-sw'")
    with pytest.raises(InvalidArgumentError) as exc:
        simbench_day("NOTACODE", 400)  # the day is checked first
    assert str(exc.value) == "day_of_year must be an int in 0..365, got 400"


def test_cli_day_with_simbench_profile(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from feedbackopt.cli import main

    assert main(["grid", "simple_example_with_transformer", "--day", "--profile",
                 "simbench::172", "--steps-per-interval", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["intervals"] == 96 and out["profile"] == "simbench::172"
    assert set(out["strategies"]) == {"no-control", "volt-var", "primal-dual", "projected-gradient"}
    assert main(["grid", "lv_97bus", "--day", "--profile", "simbench:x:notaday"]) == 2
    assert capsys.readouterr().err.splitlines() == [  # one line on stderr (test_cli_errors.py)
        "feedbackopt grid: error: --profile: DAY must be an integer, got 'notaday'"]


def test_load_network_takes_a_simbench_code() -> None:
    from feedbackopt import grid

    net = grid.load_network("1-MV-rural--0-sw")
    assert type(net).__name__ == "pandapowerNet" and len(net.bus) == 97
    assert len(net.sgen) == 102
