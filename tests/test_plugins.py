"""Plugins: controllers of another package through the entry-point group feedbackopt.controllers,
and the options a controller really takes when it forwards **options to its base class."""

from __future__ import annotations

import importlib
import json
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import _plugins, errors
from feedbackopt.controllers import controller_class, controller_names, controller_options, registry
from feedbackopt.examples import haberle2021

PLUGIN = textwrap.dedent('''
    """A package of someone else's: a controller that forwards **options to its base class."""
    import feedbackopt as fo


    class Shrunk(fo.ProjectedGradient):
        """ProjectedGradient with its step size scaled by ``shrink``."""

        def __init__(self, problem, step_size, *, shrink=1.0, **options):
            super().__init__(problem, step_size * shrink, **options)
            self.shrink = shrink
''')


@pytest.fixture()
def installed_plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """A distribution on sys.path declaring two entry points: one good, one broken."""
    (tmp_path / "fo_test_plugin.py").write_text(PLUGIN)
    info = tmp_path / "fo_test_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fo-test-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[feedbackopt.controllers]\n"
        "shrunk-gradient = fo_test_plugin:Shrunk\n"
        "broken = fo_test_plugin_missing:Nothing\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))  # undone after the test
    _plugins.forget(_plugins.CONTROLLER_GROUP)
    yield "shrunk-gradient"
    _plugins.forget(_plugins.CONTROLLER_GROUP)
    sys.modules.pop("fo_test_plugin", None)


def test_an_entry_point_registers_a_controller(installed_plugin: str,
                                               caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level("WARNING", logger="feedbackopt._plugins"):
        names = controller_names()
    assert installed_plugin in names and "projected-gradient" in names
    assert "broken" not in names  # left out, named in a warning, the rest works
    assert "'broken'" in caplog.text and "ModuleNotFoundError" in caplog.text
    assert "broken" in _plugins.plugin_failures(_plugins.CONTROLLER_GROUP)
    cls = controller_class(installed_plugin)
    assert cls.__name__ == "Shrunk" and cls.name == installed_plugin
    # it really runs: the paper's example to its known optimum u* = (-0.5, 1)
    ex = haberle2021.make()
    ctrl = fo.controllers.make_controller(installed_plugin, ex.problem, step_size=0.2, shrink=0.5,
                                          sensitivity=haberle2021.jacobian)
    assert ctrl.step_size == pytest.approx(0.1)
    res = fo.simulate(ex.plant, ctrl, u0=[0.5, -0.5], n_steps=3000)
    assert res.status == "converged"
    np.testing.assert_allclose(res.u_final, [-0.5, 1.0], atol=1e-4)


def test_the_options_of_a_controller_that_forwards_them(installed_plugin: str) -> None:
    options, takes_any = controller_options(controller_class(installed_plugin))
    assert not takes_any  # ProjectedGradient's __init__ ends the chain
    assert list(options)[0] == "shrink"
    assert {"sensitivity", "metric", "solver", "on_infeasible"} <= set(options)
    assert "dual_step_size" not in options and "problem" not in options

    class Anything(fo.controllers.Controller):
        def __init__(self, *args, **kwargs):  # noqa: ANN002, ANN003
            super().__init__(*args, **kwargs)

        def step(self, u, y):  # noqa: ANN001, ANN201
            raise NotImplementedError

    options, takes_any = controller_options(Anything)
    assert set(options) == {"sensitivity", "solver"} and not takes_any


def test_the_cli_finds_the_plugin_and_passes_only_what_it_takes(
        installed_plugin: str, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("power_grid_model")
    from feedbackopt.cli import main

    code = main(["grid", "simple_example", "--algorithm", installed_plugin, "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 0 and json.loads(out[-1])["status"] == "converged"
    # a flag of another controller: one line naming the flag, not a TypeError from a base class
    code = main(["grid", "simple_example", "--algorithm", installed_plugin,
                 "--dual-step-size", "0.5"])
    err = capsys.readouterr().err
    assert code == 2 and "--dual-step-size does not apply to --algorithm shrunk-gradient" in err


def test_a_plugin_that_is_not_a_controller_is_left_out(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "fo_test_notctrl.py").write_text("class NotAController:\n    pass\n")
    info = tmp_path / "fo_test_notctrl-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fo-test-notctrl\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[feedbackopt.controllers]\nodd = fo_test_notctrl:NotAController\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    _plugins.forget(_plugins.CONTROLLER_GROUP)
    try:
        assert "odd" not in controller_names()
        assert "must name a Controller subclass" in _plugins.plugin_failures(_plugins.CONTROLLER_GROUP)["odd"]
        with pytest.raises(errors.InvalidArgumentError, match="unknown controller 'odd'"):
            controller_class("odd")
    finally:
        _plugins.forget(_plugins.CONTROLLER_GROUP)


def test_lemma4_applies_and_its_older_name_agree() -> None:
    assert fo.ProjectedGradient.lemma4_applies and fo.ProjectedGradient.lemma3_applies
    assert not fo.PrimalDual.lemma4_applies and not fo.PrimalDual.lemma3_applies

    class New(fo.controllers.Controller):
        lemma4_applies = True

        def step(self, u, y):  # noqa: ANN001, ANN201
            raise NotImplementedError

    class Old(fo.controllers.Controller):
        lemma3_applies = True

        def step(self, u, y):  # noqa: ANN001, ANN201
            raise NotImplementedError

    assert New.lemma3_applies is True and Old.lemma4_applies is True
    docs = (Path(__file__).resolve().parent.parent / "docs" / "extending.md").read_text()
    assert "`lemma4_applies = True`" in docs and "feedbackopt.controllers" in docs


def test_an_entry_point_registers_an_engine(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """An engine of another package (here power-grid-model's under another name) through
    feedbackopt.engines: the registry, GridPlant and the CLI's --engine find it."""
    pytest.importorskip("power_grid_model")
    from feedbackopt import grid
    from feedbackopt.grid.engines import base, engine_names, plugins

    (tmp_path / "fo_test_engine.py").write_text(
        "from feedbackopt.grid.engines import PowerGridModelEngine\n\n\n"
        "class Twin(PowerGridModelEngine):\n    pass\n")
    info = tmp_path / "fo_test_engine-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fo-test-engine\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[feedbackopt.engines]\ntwin = fo_test_engine:Twin\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    engine_names()  # the package's own engines discovered first
    monkeypatch.setattr(base, "_REGISTRY", dict(base._REGISTRY))
    _plugins.forget(_plugins.ENGINE_GROUP)
    try:
        plugins.load_engine_plugins()
        assert "twin" in engine_names() and engine_names()[0] == base.DEFAULT_ENGINE
        net = grid.example_network("simple_example")
        a = grid.GridPlant(net, engine="twin")
        b = grid.GridPlant(net, engine="power-grid-model")
        u = a.initial_input()
        np.testing.assert_array_equal(a.apply(u), b.apply(u))
    finally:
        _plugins.forget(_plugins.ENGINE_GROUP)
        sys.modules.pop("fo_test_engine", None)
