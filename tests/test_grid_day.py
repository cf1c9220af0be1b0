"""A day of operation on the peer's 97-bus network: four strategies, their metrics."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("power_grid_model")

from feedbackopt import grid
from feedbackopt.grid.day import (
    STRATEGIES,
    plot_day,
    simulate_day,
    synthetic_day,
    volt_var_curve,
)


def test_synthetic_profile_shape() -> None:
    prof = synthetic_day(96)
    assert len(prof) == 96 and prof["hour"].iloc[1] == 0.25
    night = prof[(prof["hour"] < 5) | (prof["hour"] > 21)]
    assert (night["pv"] == 0).all()
    noon = prof.loc[(prof["hour"] - 12.5).abs().idxmin()]
    assert noon["pv"] > 0.9
    cloud = prof.loc[(prof["hour"] - 13.5).abs().idxmin()]
    assert cloud["pv"] < 0.6 * noon["pv"]
    assert prof["load"].idxmax() == prof.index[(prof["hour"] - 18.875).abs().argmin()]
    with pytest.raises(ValueError, match="n_intervals"):
        synthetic_day(0)


def test_ieee1547_default_curve() -> None:
    v = np.array([0.90, 0.92, 0.95, 1.0, 1.05, 1.08, 1.10])
    np.testing.assert_allclose(volt_var_curve(v), [0.44, 0.44, 0.22, 0.0, -0.22, -0.44, -0.44])


@pytest.fixture(scope="module")
def day() -> dict:
    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    prof = synthetic_day(48)  # 30-minute intervals keep the test short
    return {s: simulate_day(plant, s, profile=prof, steps_per_interval=4) for s in STRATEGIES}


def test_day_metrics(day: dict) -> None:
    m = {s: r.metrics() for s, r in day.items()}
    none, droop, pd_, pg = (m[s] for s in STRATEGIES)
    # without control the noon PV overloads the transformer and raises voltages above 1.05
    assert none["voltage_violation_h"] >= 4.0 and none["loading_violation_h"] >= 5.0
    assert none["curtailed_kwh"] == 0.0 and none["reactive_kvarh"] == 0.0
    # Volt/VAr droop absorbs reactive power: fewer voltage violations, the overload stays
    assert droop["voltage_violation_h"] < none["voltage_violation_h"]
    assert droop["loading_violation_h"] >= none["loading_violation_h"] - 0.5
    assert droop["reactive_kvarh"] > 3 * pg["reactive_kvarh"]
    # the new scheme keeps every limit at the end of every interval
    assert pg["voltage_violation_h"] == 0.0 and pg["loading_violation_h"] == 0.0
    assert pg["max_violation"] < 1e-3
    # the saddle-point scheme curtails as much but lets the overload through while its
    # multiplier builds up
    assert pd_["loading_violation_h"] > 0.0
    assert pd_["curtailed_kwh"] == pytest.approx(pg["curtailed_kwh"], rel=0.05)
    # about a quarter of the PV energy has to go (400 kVA transformer, 900 kW of PV)
    assert 0.15 < pg["curtailed_kwh"] / pg["pv_kwh"] < 0.35


def test_day_figure(day: dict) -> None:
    fig = plot_day(list(day.values()), v_max=1.05)
    assert len(fig.axes) == 4
    assert len(fig.axes[0].lines) == 5  # four strategies and the limit
