"""A (short) day of operation on the unbalanced European LV feeder: three strategies."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("power_grid_model")
pytest.importorskip("pandapower")

from feedbackopt.errors import InvalidArgumentError  # noqa: E402
from feedbackopt.grid.day import synthetic_day  # noqa: E402
from feedbackopt.grid.three_phase import ThreePhaseGridPlant  # noqa: E402
from feedbackopt.grid.three_phase.cases import european_lv_with_pv  # noqa: E402
from feedbackopt.grid.three_phase.day import (  # noqa: E402
    THREE_PHASE_STRATEGIES,
    day_table,
    simulate_three_phase_day,
)

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


@pytest.fixture(scope="module")
def days():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plant = ThreePhaseGridPlant(european_lv_with_pv(scenario="on_peak_566"))
    prof = synthetic_day(24).iloc[10:14].reset_index(drop=True)  # 10:00 to 14:00
    out = {s: simulate_three_phase_day(plant, s, profile=prof, steps_per_interval=8)
           for s in THREE_PHASE_STRATEGIES}
    return plant, prof, out


def test_strategies_over_the_day(days):
    plant, prof, out = days
    table = {r["strategy"]: r for r in day_table(list(out.values()))}
    none, droop, loop = (table[s] for s in THREE_PHASE_STRATEGIES)
    assert none["out_of_band_h_a"] >= 1.0 and none["curtailed_kwh"] == 0.0
    assert none["reactive_kvarh"] == 0.0
    assert droop["reactive_kvarh"] > 1.0 and droop["curtailed_kwh"] == 0.0
    # the loop keeps every phase in band and the VUF under 2 %, by curtailing and var
    assert all(loop[f"out_of_band_h_{p}"] == 0.0 for p in "abc")
    assert loop["vuf_over_h"] == 0.0 and loop["vuf_max"] <= 0.02 + 1e-4
    assert 0.0 < loop["curtailed_kwh"] < none["pv_kwh"]
    assert all(s in ("converged", "max_steps") for s in out["projected-gradient"].statuses)
    # the plant's loads and limits are back to the net's after the day
    y = plant.apply(plant.initial_input())
    assert y[plant.voltage_slice].max() > 1.05
    np.testing.assert_allclose(out["no-control"].p_available.sum(axis=1),
                               plant.units["p_max"].sum() / 1e3 * prof["pv"].to_numpy())


def test_bad_strategy_and_profile(days):
    plant, prof, _ = days
    with pytest.raises(InvalidArgumentError, match="strategy must be one of"):
        simulate_three_phase_day(plant, "droop", profile=prof)
    with pytest.raises(InvalidArgumentError, match="no column 'pv'"):
        simulate_three_phase_day(plant, "no-control", profile=prof.drop(columns=["pv"]))


def test_cli_day_on_the_unbalanced_feeder(capsys):
    import json

    from feedbackopt.cli import main

    code = main(["grid", "european-lv-pv", "--day", "--intervals", "4",
                 "--steps-per-interval", "3", "--json"])
    captured = capsys.readouterr()
    assert code == 0 and captured.err == ""
    out = json.loads(captured.out)
    assert out["model"] == "three-phase" and out["intervals"] == 4
    rows = {r["strategy"]: r for r in out["strategies"]}
    assert set(rows) == set(THREE_PHASE_STRATEGIES)
    assert rows["no-control"]["out_of_band_h_a"] > 0 and rows["volt-var"]["reactive_kvarh"] > 0
