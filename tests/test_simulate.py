"""The closed loop: recording, stopping, failures as statuses."""

from __future__ import annotations

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import errors
from feedbackopt.examples import haberle2021


def test_result_shapes_and_table(example: haberle2021.Example) -> None:
    res = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.05), (0.5, -0.5), 7)
    assert res.status == "max_steps" and not res.converged and res.n_steps == 7
    assert res.u.shape == (8, 2) and res.y.shape == (8, 1)
    assert res.cost.shape == (8,) and res.violation.shape == (8,)
    assert res.output_multipliers.shape == (7, 2) and res.input_multipliers.shape == (7, 4)
    np.testing.assert_allclose(res.y[:, 0], [haberle2021.h(u)[0] for u in res.u])
    np.testing.assert_allclose(res.violation[0], 0.375)  # h(0.5, -0.5) = 1.375 > 1
    df = res.to_pandas()
    assert list(df.columns[:3]) == ["u[0]", "u[1]", "y[0]"]
    assert len(df) == 8 and np.isnan(df["residual"].iloc[-1])
    np.testing.assert_allclose(df["cost"], res.cost)


def test_plot_returns_figure(example: haberle2021.Example) -> None:
    from matplotlib.figure import Figure

    res = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.05), (0.5, -0.5), 50)
    fig = res.plot()
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 4
    assert fig.axes[0].get_ylabel() == "input u"


def test_callback_stops(example: haberle2021.Example) -> None:
    seen: list[int] = []

    def cb(k: int, u: np.ndarray, y: np.ndarray, info: fo.StepInfo) -> bool:
        seen.append(k)
        return k == 2

    res = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.01), (0, 0), 100,
                      callback=cb)
    assert res.status == "stopped" and res.n_steps == 3 and seen == [0, 1, 2]

    def cb_raise(k: int, u: np.ndarray, y: np.ndarray, info: fo.StepInfo) -> None:
        if k == 4:
            raise StopIteration

    res = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.01), (0, 0), 100,
                      callback=cb_raise)
    assert res.status == "stopped" and res.n_steps == 5


class _NaNPlant:
    n_inputs, n_outputs = 2, 1

    def __init__(self, at: int) -> None:
        self.at, self.calls = at, 0

    jacobian = property(lambda self: haberle2021.jacobian)

    def apply(self, u: np.ndarray) -> np.ndarray:
        self.calls += 1
        return np.array([np.nan]) if self.calls > self.at else haberle2021.h(u)

    def reset(self) -> None:
        self.calls = 0


def test_nan_measurement_diverges_keeping_records(example: haberle2021.Example) -> None:
    res = fo.simulate(_NaNPlant(at=4), fo.ProjectedGradient(example.problem, 0.01), (0, 0), 100)
    assert res.status == "diverged"
    assert "non-finite measurement at step 4" in res.message
    assert res.u.shape == (5, 2) and np.isnan(res.y[-1, 0]) and np.all(np.isfinite(res.y[:-1]))
    assert np.isnan(res.cost[-1]) and np.all(np.isfinite(res.cost[:-1]))


class _FailingPlant(_NaNPlant):
    def apply(self, u: np.ndarray) -> np.ndarray:
        self.calls += 1
        if self.calls > self.at:
            raise errors.PlantError("power flow did not converge")
        return haberle2021.h(u)


def test_plant_error_is_a_status(example: haberle2021.Example) -> None:
    res = fo.simulate(_FailingPlant(at=3), fo.ProjectedGradient(example.problem, 0.01), (0, 0), 50)
    assert res.status == "plant_error"
    assert "power flow did not converge" in res.message
    assert res.n_steps == 3


def test_primal_dual_converged_includes_dual(example: haberle2021.Example) -> None:
    res = fo.simulate(example.plant, fo.PrimalDual(example.problem, 0.01, dual_step_size=0.5), (0, 0), 20000,
                      tol=1e-6)
    assert res.converged
    # the last step changed the dual by less than the (relative) tolerance times gamma
    assert res.residual[-1] <= res.residual_tol
    assert res.residual_tol <= 1e-6 * 10  # the scale of this problem is O(1)
    d_mu = np.abs(np.diff(res.output_multipliers, axis=0))[-1].max() / 0.5
    assert d_mu <= res.residual_tol


def test_zero_steps(example: haberle2021.Example) -> None:
    res = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.1), (0, 0), 0)
    assert res.n_steps == 0 and res.u.shape == (1, 2) and res.status == "max_steps"


def test_progress_bar_runs(example: haberle2021.Example, capsys: pytest.CaptureFixture) -> None:
    res = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.1), (0, 0), 100,
                      progress=True)
    assert res.converged
    assert capsys.readouterr().out == ""  # the library never prints to stdout


def test_simulate_takes_its_options_by_keyword() -> None:
    """``tol`` and ``callback`` are keyword-only, as every option: a positional fifth argument
    is a TypeError, not a silent tolerance."""
    import feedbackopt as fo
    from feedbackopt.examples import haberle2021 as ex

    e = ex.make()
    ctrl = fo.ProjectedGradient(e.problem, 0.1)
    u0 = np.array([0.9, -0.9])
    with pytest.raises(TypeError):
        fo.simulate(e.plant, ctrl, u0, 5, 1e-6)  # type: ignore[misc]
    res = fo.simulate(e.plant, ctrl, u0, 5, tol=1e-6)
    assert res.n_steps == 5 and res.status == "max_steps"
