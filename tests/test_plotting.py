"""What the figures show: zero violations visible, units stated, limits drawn."""

from __future__ import annotations

import json

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt.examples import haberle2021


def test_run_plot_shows_steps_without_violation():
    """The violation panel is symlog: the zero-violation steps are drawn at 0, not dropped."""
    res = haberle2021.run(step_size=0.1, n_steps=50)   # infeasible start, feasible from step 1
    assert res.violation[0] > 0 and np.all(res.violation[1:] == 0)
    ax = res.plot().axes[3]
    assert ax.get_ylabel() == "output violation"
    assert ax.get_yscale() == "symlog"
    (line,) = [ln for ln in ax.get_lines() if len(ln.get_ydata()) == res.violation.size]
    y = np.asarray(line.get_ydata(), dtype=float)
    assert np.all(np.isfinite(y)) and np.count_nonzero(y == 0) == res.violation.size - 1
    lo, hi = ax.get_ylim()
    assert lo == 0.0 and hi >= res.violation.max()


def test_run_plot_without_any_violation_says_so():
    res = haberle2021.run(u0=(-0.5, 1.0), step_size=0.1, n_steps=5)   # starts at the optimum
    ax = res.plot().axes[3]
    assert np.all(res.violation == 0)
    assert any("no output violation" in t.get_text() for t in ax.texts)


def test_plot_arguments_are_checked_and_named():
    from feedbackopt import errors, plotting

    res = haberle2021.run(step_size=0.1, n_steps=3)
    with pytest.raises(errors.InvalidArgumentError) as exc:
        plotting.plot_results([res], labels=["a", "b"])
    assert str(exc.value) == "labels must have one label per result: 1 result, got 2 labels"
    with pytest.raises(errors.InvalidTypeError) as exc:
        plotting.plot_results([res, res], labels="ab")
    assert str(exc.value) == "labels must be a sequence of str, one per result, got str"
    with pytest.raises(errors.InvalidTypeError) as exc:
        plotting.plot_result("x")
    assert str(exc.value) == "result must be a Result of feedbackopt.simulate, got str"
    with pytest.raises(errors.InvalidTypeError) as exc:
        plotting.plot_result([res])
    assert str(exc.value) == ("result must be a Result of feedbackopt.simulate, got list; "
                              "for several runs use plot_results")
    with pytest.raises(errors.InvalidArgumentError) as exc:
        plotting.plot_results([])
    assert str(exc.value) == "results must hold at least one Result, got an empty sequence"
    with pytest.raises(errors.InvalidTypeError) as exc:
        plotting.plot_results([res, "x"])
    assert str(exc.value) == "results[1] must be a Result of feedbackopt.simulate, got str"
    with pytest.raises(errors.InvalidTypeError) as exc:
        plotting.plot_results(res)
    assert str(exc.value) == ("results must be a sequence of Result, got one Result; use "
                              "plot_result for one run or pass [result]")
    # what is right still draws: two runs, two labels (a generator of results too)
    fig = plotting.plot_results((r for r in [res, res]), labels=("a", "b"))
    assert [t.get_text() for t in fig.axes[2].get_legend().get_texts()] == ["a", "b"]
    assert fig.axes[0].figure._suptitle is None  # no default title for several runs
    one = plotting.plot_result(haberle2021.run(step_size=0.1, n_steps=1))
    assert one._suptitle.get_text().endswith(": max_steps after 1 step")


grid = pytest.importorskip("feedbackopt.grid")


@pytest.fixture(scope="module")
def grid_run():
    plant = grid.GridPlant(grid.example_network("simple_example_with_transformer"))
    problem = grid.grid_problem(plant, facets=16)
    res = fo.simulate(plant, fo.ProjectedGradient(problem, step_size=0.5), plant.initial_input(),
                      n_steps=300, tol=1e-6)
    return plant, res


def test_grid_plot_states_the_cost_in_one_unit(grid_run):
    from feedbackopt.grid.plotting import plot_grid_run

    plant, res = grid_run
    fig = plot_grid_run(res, plant)
    cost_ax, volt_ax = fig.axes[0], fig.axes[1]
    assert cost_ax.get_ylabel() == f"cost ({plant.power_unit}^2)"
    (label,) = [t.get_text() for t in cost_ax.get_legend().get_texts()]
    assert label == f"final cost {res.cost[-1]:.8g} {plant.power_unit}^2"
    limits = sorted(ln.get_ydata()[0] for ln in volt_ax.get_lines() if ln.get_linestyle() == "--")
    assert limits == pytest.approx([np.max(plant.v_min), np.min(plant.v_max)])


def test_day_plot_of_the_cli_draws_the_voltage_limit(tmp_path, capsys, monkeypatch):
    """``feedbackopt grid NET --day --plot`` draws the network's v_max without --v-max."""
    from feedbackopt import cli
    from feedbackopt.grid import day

    figures = []
    original = day.plot_day

    def keep(*args, **kwargs):
        fig = original(*args, **kwargs)
        figures.append(fig)
        return fig

    monkeypatch.setattr(day, "plot_day", keep)
    png = tmp_path / "day.png"
    code = cli.main(["grid", "simple_example_with_transformer", "--day", "--intervals", "8",
                     "--steps-per-interval", "2", "--plot", str(png), "--json"])
    assert code == 0 and png.stat().st_size > 10_000
    json.loads(capsys.readouterr().out)
    plant = grid.GridPlant(grid.example_network("simple_example_with_transformer"))
    (fig,) = figures
    limits = [ln.get_ydata()[0] for ln in fig.axes[0].get_lines() if ln.get_linestyle() == "--"]
    assert limits == pytest.approx([float(np.min(plant.v_max))])
