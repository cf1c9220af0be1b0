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
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()][:2] == ["a", "b"]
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


def _colours(ax) -> list:  # noqa: ANN001
    from matplotlib.colors import to_hex

    return [to_hex(ln.get_color()) for ln in ax.get_lines() if not ln.get_label().startswith(
        ("Y:", "_limit"))]


def test_plot_results_keeps_one_colour_per_run_across_panels():
    from feedbackopt import plotting

    runs = [haberle2021.run(step_size=a, n_steps=30) for a in (0.05, 0.1, 0.3)]
    fig = plotting.plot_results(runs, labels=["slow", "mid", "fast"])
    inputs, outputs, cost, violation = fig.axes
    # two inputs per run: run j's two lines share its colour, and so do its other panels
    per_run_u = _colours(inputs)
    assert len(per_run_u) == 6
    run_colours = per_run_u[::2]
    assert per_run_u[1::2] == run_colours and len(set(run_colours)) == 3
    for ax in (outputs, cost):
        assert _colours(ax) == run_colours
    assert _colours(violation)[:3] == run_colours
    texts = [t.get_text() for t in inputs.get_legend().get_texts()]
    assert texts == ["slow", "mid", "fast", "u[0], y[0]", "u[1], y[1]"]
    legend_colours = [h.get_color() for h in inputs.get_legend().legend_handles[:3]]
    from matplotlib.colors import to_hex

    assert [to_hex(c) for c in legend_colours] == run_colours


def test_plot_result_draws_the_output_sets_limits():
    example = haberle2021.make()
    res = haberle2021.run(step_size=0.1, n_steps=20)
    fig = res.plot(problem=example.problem)   # Y = [0, 1]
    ax = fig.axes[1]
    limits = sorted(ln.get_ydata()[0] for ln in ax.get_lines() if ln.get_linestyle() == "--"
                    and ln.get_color() == "grey")
    assert limits == [0.0, 1.0]
    # a polyhedral Y: rows bounding one output are drawn, a row mixing two is not
    from feedbackopt import plotting

    problem = fo.Problem(example.problem.cost, example.problem.input_set,
                         fo.Polyhedron([[2.0], [-4.0]], [1.0, 2.0]))
    assert sorted(plotting.output_limits(problem)) == [(0, "lower", -0.5), (0, "upper", 0.5)]
    fig = res.plot(problem=problem)
    limits = sorted(ln.get_ydata()[0] for ln in fig.axes[1].get_lines()
                    if ln.get_color() == "grey")
    assert limits == [-0.5, 0.5]
    assert res.plot().axes[1].get_legend() is None   # without a problem: no limits


def test_grid_plot_draws_the_problems_limits_and_the_status(grid_run):
    """--v-max 1.045 --max-loading 0.8: the lines drawn are those, not the file's."""
    from feedbackopt.grid.plotting import plot_grid_run

    plant, _ = grid_run
    problem = grid.grid_problem(plant, v_max=1.045, max_loading=0.8, facets=16)
    res = fo.simulate(plant, fo.ProjectedGradient(problem, step_size=0.5), plant.initial_input(),
                      n_steps=300, tol=1e-6)
    fig = plot_grid_run(res, plant, problem=problem, title="net")
    volt, load = fig.axes[1], fig.axes[2]
    v_lines = sorted(ln.get_ydata()[0] for ln in volt.get_lines() if ln.get_linestyle() == "--")
    assert v_lines == pytest.approx([float(np.max(plant.v_min)), 1.045])
    (l_line,) = [ln.get_ydata()[0] for ln in load.get_lines() if ln.get_linestyle() == "--"]
    assert l_line == pytest.approx(0.8)
    assert "limit (80 %)" in [t.get_text() for t in load.get_legend().get_texts()]
    title = fig._suptitle.get_text()
    assert title.startswith("net\n") and f"{res.status} after" in title


def test_grid_plot_of_an_infeasible_start_shows_the_start():
    from feedbackopt.grid.plotting import plot_grid_run

    plant = grid.GridPlant(grid.example_network("simple_example"))
    problem = grid.grid_problem(plant, v_min=0.8, v_max=0.9, facets=16)  # source at 1 pu
    res = fo.simulate(plant, fo.ProjectedGradient(problem, step_size=0.5), plant.initial_input(),
                      n_steps=10)
    assert res.status == "infeasible" and res.n_steps == 0
    fig = plot_grid_run(res, plant, problem=problem)
    assert "infeasible after 0 steps" in fig._suptitle.get_text()
    (vmax,) = [ln for ln in fig.axes[1].get_lines() if ln.get_label() == "max |V|"]
    assert vmax.get_marker() == "o" and np.isfinite(vmax.get_ydata()).all()
    assert np.asarray(vmax.get_ydata())[0] == pytest.approx(np.max(res.y[0, plant.voltage_slice]))
    # simple_example has lines only; their limits sit on the line-end rows (line_ends=True)
    (limit,) = [ln for ln in fig.axes[2].get_lines() if ln.get_linestyle() == "--"]
    assert limit.get_ydata()[0] == pytest.approx(1.0) and limit.get_label() == "limit (100 %)"


def test_grid_cli_plot_draws_the_flags_limits(tmp_path, capsys, monkeypatch):
    from feedbackopt import cli
    from feedbackopt.grid import plotting

    figures = []
    original = plotting.plot_grid_run

    def keep(*args, **kwargs):  # noqa: ANN002, ANN003
        fig = original(*args, **kwargs)
        figures.append(fig)
        return fig

    monkeypatch.setattr(plotting, "plot_grid_run", keep)
    png = tmp_path / "run.png"
    code = cli.main(["grid", "simple_example_with_transformer", "--v-max", "1.045",
                     "--max-loading", "0.8", "--plot", str(png), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code in (0, 1) and png.stat().st_size > 10_000
    (fig,) = figures
    v_lines = [ln.get_ydata()[0] for ln in fig.axes[1].get_lines() if ln.get_linestyle() == "--"]
    assert 1.045 in v_lines
    (l_line,) = [ln.get_ydata()[0] for ln in fig.axes[2].get_lines() if ln.get_linestyle() == "--"]
    assert l_line == pytest.approx(0.8)
    assert out["status"] in fig._suptitle.get_text()
