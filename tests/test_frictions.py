"""Small frictions a new user met (issue 21 item 9), each with a test."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import errors
from feedbackopt.examples import haberle2021

ROOT = Path(__file__).resolve().parent.parent


def test_import_feedbackopt_gives_plotting_without_importing_matplotlib() -> None:
    code = ("import sys, feedbackopt as fo; f = fo.plotting.plot_result; "
            "print('matplotlib' in sys.modules, 'plotting' in fo.__all__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"]


@pytest.mark.parametrize("cls", [fo.ProjectedGradient, fo.PrimalDual, fo.Penalty])
def test_a_step_size_given_as_text_is_refused_naming_it(cls: type) -> None:
    ex = haberle2021.make()
    with pytest.raises(errors.InvalidTypeError, match=r"step_size must be a real number.*'0\.1'"):
        cls(ex.problem, "0.1")
    with pytest.raises(errors.InvalidTypeError, match="dual_step_size"):
        fo.PrimalDual(ex.problem, 0.1, dual_step_size="1")


def test_a_mistyped_grid_flag_gets_the_closest_one(capsys: pytest.CaptureFixture[str]) -> None:
    from feedbackopt.cli import main

    def exit_code(*argv: str) -> int:
        with pytest.raises(SystemExit) as stop:
            main(list(argv))
        return int(stop.value.code)  # type: ignore[arg-type]

    assert exit_code("grid", "simple_example", "--vmax", "1.02") == 2
    err = capsys.readouterr().err.strip()
    assert err == ("feedbackopt grid: error: unrecognized arguments: --vmax 1.02 (did you mean "
                   "--v-max?) (see 'feedbackopt grid --help')")
    assert exit_code("grid", "simple_example", "--vmax", "1.02", "--maxloading", "0.8") == 2
    assert "--v-max for --vmax, --max-loading for --maxloading" in capsys.readouterr().err
    assert exit_code("--nonsense") == 2  # no subcommand: the top level's help
    assert "(see 'feedbackopt --help')" in capsys.readouterr().err


def test_a_mistyped_pandapower_network_gets_the_closest_name() -> None:
    pytest.importorskip("pandapower")
    from feedbackopt.grid.io import load_network

    with pytest.raises(errors.InvalidArgumentError, match="did you mean 'mv_oberrhein'"):
        load_network("mv_oberhein")
    with pytest.raises(errors.InvalidArgumentError, match="did you mean 'create_cigre_network_mv'"):
        load_network("cigre_mv")
    with pytest.raises(errors.InvalidArgumentError, match="did you mean 'lv_97bus'"):
        load_network("lv97bus")
    with pytest.raises(errors.InvalidArgumentError) as exc:
        load_network("xyzzy")
    assert "did you mean" not in str(exc.value)


def test_progress_bars_only_on_a_terminal(capfd: pytest.CaptureFixture[str]) -> None:
    """stderr is a pipe here: a sweep with progress=True writes no bar (no \\r updates in a log)."""
    res = fo.sweep(haberle2021.run, [{"step_size": 0.1, "n_steps": 50}, {"step_size": 0.2, "n_steps": 50}],
                   progress=True)
    assert len(res.rows) == 2
    assert capfd.readouterr().err == ""


def test_primal_dual_guidance_of_the_guide() -> None:
    """The guide's gamma/rho guidance, on the paper's example from its infeasible start."""
    guide = (ROOT / "docs" / "guide.md").read_text(encoding="utf-8")
    assert "### PrimalDual: choosing gamma and rho" in guide
    assert "`gamma = 5, rho = 1000` diverges" in guide
    ex = haberle2021.make()

    def run(gamma: float, rho: float) -> fo.Result:
        ctrl = fo.PrimalDual(ex.problem, 0.01, dual_step_size=gamma, augmentation=rho,
                             sensitivity=haberle2021.jacobian)
        return fo.simulate(ex.plant, ctrl, u0=[0.5, -0.5], n_steps=20000)

    good = run(1.0, 10.0)
    assert good.status == "converged"
    np.testing.assert_allclose(good.u_final, [-0.5, 1.0], atol=1e-4)
    assert good.violation.max() > 0.1  # Y is met only asymptotically
    bad = run(5.0, 1000.0)
    assert bad.status != "converged" and not np.allclose(bad.u_final, [-0.5, 1.0], atol=1e-2)


def test_plot_day_has_a_legend_entry_for_each_limit_line() -> None:
    pytest.importorskip("matplotlib")
    from feedbackopt.grid.day import plot_day

    hours = np.arange(4.0)
    day = SimpleNamespace(hours=hours, interval_h=1.0, strategy="projected-gradient",
                          v_max=np.full(4, 1.04), max_transformer_loading=np.full(4, 0.7),
                          p_available=np.ones((4, 2)), p=np.full((4, 2), 0.5), q=np.zeros((4, 2)))
    fig = plot_day([day], v_max=1.05, max_loading=0.8)  # type: ignore[list-item]
    volt, loading = fig.axes[0], fig.axes[1]
    assert "limit 1.05 pu" in [t.get_text() for t in volt.get_legend().get_texts()]
    assert [t.get_text() for t in loading.get_legend().get_texts()][-1] == "limit 80 %"
    assert loading.get_lines()[-1].get_ydata()[0] == pytest.approx(0.8)
    with pytest.raises(errors.InvalidArgumentError, match="max_loading"):
        plot_day([day], max_loading=-1.0)  # type: ignore[list-item]


def test_simulate_progress_only_on_a_terminal(capfd: pytest.CaptureFixture[str]) -> None:
    ex = haberle2021.make()
    ctrl = fo.ProjectedGradient(ex.problem, 0.1, sensitivity=haberle2021.jacobian)
    res = fo.simulate(ex.plant, ctrl, u0=[0.5, -0.5], n_steps=100, progress=True)
    assert res.n_steps > 0 and capfd.readouterr().err == ""
