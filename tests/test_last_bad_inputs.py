"""The last bad inputs of issue 21 item 12: each gets an error naming the argument."""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import errors
from feedbackopt.examples import haberle2021

BOX = fo.Box(np.zeros(2), np.ones(2))
POLY = fo.Polyhedron(np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]), np.array([1.0, 0.0, 0.0]))


@pytest.mark.parametrize("s", [BOX, POLY], ids=["Box", "Polyhedron"])
def test_violation_refuses_what_contains_refuses(s: fo.ConstraintSet) -> None:
    with pytest.raises(errors.NonFiniteError, match="x must not contain NaN; found NaN at index 1"):
        s.violation([0.5, np.nan])
    with pytest.raises(errors.NonFiniteError):
        s.contains([0.5, np.nan])
    with pytest.raises(errors.ShapeError, match=r"x must have shape \(2,\)"):
        s.violation([0.5, 0.5, 0.5])
    assert s.violation([0.25, 0.25]) == 0.0
    assert s.violation([2.0, 0.0]) == pytest.approx(1.0)  # one unit past x1 <= 1 / x1 + x2 <= 1
    assert BOX.violation([np.inf, 0.0]) == np.inf  # an infinite point is infinitely outside
    with pytest.raises(errors.NonFiniteError, match="x"):
        POLY.violation([np.inf, 0.0])  # inf * 0 in A x: no number, an error naming x


def test_sampling_arguments_and_flat_sets_are_named() -> None:
    with pytest.raises(errors.InvalidArgumentError, match="n must be an int >= 0, got -1"):
        BOX.sample(n=-1)
    assert BOX.sample(0).shape == (0, 2)
    flat = fo.Polyhedron(np.array([[1.0, 1.0], [-1.0, -1.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0],
                                   [0.0, -1.0]]), np.array([1.0, -1.0, 1.0, 1.0, 1.0, 1.0]))
    with pytest.raises(errors.EmptySetError, match="sample found 0 of n = 5 points.*no interior"):
        flat.sample(5, rng=0)
    pts = POLY.sample(50, rng=1)
    assert pts.shape == (50, 2) and np.all(pts.sum(axis=1) <= 1.0) and np.all(pts >= 0.0)
    with pytest.raises(errors.ShapeError, match="A must have at least one column"):
        fo.Polyhedron(np.zeros((2, 0)), np.ones(2))


def test_the_emptiness_lp_is_skipped_or_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    """A polygon of known shape needs no LP (a point of it, or the origin); a large LP runs
    without HiGHS's quadratic presolve; the LP still finds an empty set."""
    import scipy.optimize

    seen: list[dict] = []
    real = scipy.optimize.linprog

    def spy(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        seen.append(kwargs.get("options") or {})
        return real(*args, **kwargs)

    monkeypatch.setattr(scipy.optimize, "linprog", spy)
    n = 5000
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    disc = np.column_stack((np.cos(th), np.sin(th)))
    fo.Polyhedron(disc, np.ones(n))  # the origin is inside: no LP
    shifted = np.vstack((disc, [[-1.0, 0.0]]))  # and p >= 0.5: the origin is outside
    b = np.append(np.ones(n), -0.5)
    fo.Polyhedron(shifted, b, point=[0.75, 0.0])  # a known point: no LP
    assert seen == []
    fo.Polyhedron(shifted, b)
    assert seen[-1].get("presolve") is False and seen[-1]["time_limit"] > 0
    with pytest.raises(errors.EmptySetError):
        fo.Polyhedron(shifted, np.append(np.ones(n), -1.5))  # p >= 1.5 outside the disc
    with pytest.raises(errors.ShapeError, match="point"):
        fo.Polyhedron(shifted, b, point=[0.75])


def test_kkt_residual_names_a_wrongly_shaped_jacobian() -> None:
    ex = haberle2021.make()
    with pytest.raises(errors.ShapeError, match=r"jacobian must be .* \(1, 2\) matrix dh/du, got shape \(2, 2\)"):
        fo.analysis.kkt_residual(ex.problem, [0.0, 0.0], [0.0], np.ones((2, 2)))


def test_an_engine_option_it_does_not_take_is_named() -> None:
    pytest.importorskip("power_grid_model")
    from feedbackopt import grid

    net = grid.example_network("simple_example")
    with pytest.raises(errors.InvalidArgumentError,
                       match="engine 'power-grid-model' takes no option 'foo'; its options are .*tolerance"):
        grid.GridPlant(net, foo=1)
    assert grid.GridPlant(net, tolerance=1e-9).n_inputs > 0  # a real option still works


def test_extreme_step_size_and_metric_are_named_in_the_failure() -> None:
    ex = haberle2021.make()
    tiny = fo.ProjectedGradient(ex.problem, 1e-300, sensitivity=haberle2021.jacobian)
    res = fo.simulate(ex.plant, tiny, u0=[0.5, -0.5], n_steps=20)
    assert res.status == "solver_error" and "step_size = 1e-300" in res.message
    heavy = fo.ProjectedGradient(ex.problem, 0.1, sensitivity=haberle2021.jacobian,
                                 metric=1e300 * np.eye(2))
    res = fo.simulate(ex.plant, heavy, u0=[0.5, -0.5], n_steps=20)
    assert res.status == "solver_error" and "check metric" in res.message
    assert "metric G has diagonal entries from 1e+300" in res.message


def test_a_corrupted_pandapower_table_names_the_file_and_the_table(tmp_path: Path) -> None:
    pp = pytest.importorskip("pandapower")
    import pandapower.networks as pn

    from feedbackopt.grid.io import load_network

    good = tmp_path / "good.json"
    pp.to_json(pn.example_simple(), str(good))
    data = json.loads(good.read_text())
    data["_object"]["bus"] = "garbage"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(errors.InvalidArgumentError,
                       match=r"bad\.json.*table 'bus' is a str, not a table"):
        load_network(str(bad))
    assert type(load_network(str(good))).__name__ == "pandapowerNet"


def test_a_day_whose_power_flow_fails_names_the_interval_and_the_network() -> None:
    pytest.importorskip("power_grid_model")
    import pandas as pd

    from feedbackopt import grid
    from feedbackopt.grid.day import simulate_day

    plant = grid.GridPlant(grid.example_network("simple_example"))
    profile = pd.DataFrame({"hour": [10.0, 11.0, 12.0], "pv": [0.5, 0.5, 0.5],
                            "load": [1.0, 1e5, 1.0]})  # hour 11: a load no power flow carries
    with pytest.raises(errors.PlantError, match=r"simple_example: no-control at interval 1 "
                                                r"\(hour 11\) of the day: "):
        simulate_day(plant, "no-control", profile=profile)
    ok = simulate_day(plant, "no-control", profile=profile.iloc[[0, 2]])  # the plant is restored
    assert ok.v_max.shape == (2,)


def test_a_run_failure_exits_1_not_the_usage_code(monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("power_grid_model")
    from feedbackopt import cli
    from feedbackopt.grid import cli as grid_cli

    def fails(args):  # noqa: ANN001, ANN202
        raise errors.PlantError("simple_example: no-control at interval 1 (hour 11) of the day: "
                                "the power flow did not converge")

    monkeypatch.setattr(grid_cli, "run", fails)
    assert cli.main(["grid", "simple_example"]) == cli.EXIT_RUN_FAILED == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "interval 1 (hour 11)" in err
    monkeypatch.setattr(grid_cli, "run", lambda args: (_ for _ in ()).throw(
        errors.InvalidArgumentError("--v-max must be a number")))
    assert cli.main(["grid", "simple_example"]) == cli.EXIT_ERROR == 2


def test_callback_answers_and_mutations_are_named() -> None:
    ex = haberle2021.make()

    def run(callback):  # noqa: ANN001, ANN202
        ctrl = fo.ProjectedGradient(ex.problem, 0.1, sensitivity=haberle2021.jacobian)
        return fo.simulate(ex.plant, ctrl, u0=[0.5, -0.5], n_steps=50, callback=callback)

    def array_answer(j, u, y, info):  # noqa: ANN001, ANN202
        return np.array([j > 3, False])

    res = run(array_answer)
    assert res.status == "callback_error" and "returned ndarray at step 1" in res.message
    assert "raised" not in res.message

    def mutate(j, u, y, info):  # noqa: ANN001, ANN202
        u[0] = 5.0

    res = run(mutate)
    assert res.status == "callback_error" and "tried to change u or y in place" in res.message
    assert np.all(res.u <= 1.0)  # the record is the loop's own: nothing outside U was applied
    seen: list[np.ndarray] = []
    res = run(lambda j, u, y, info: seen.append(u.copy()) or j >= 4)  # copying is fine
    assert res.status == "stopped" and len(seen) == 5
    np.testing.assert_array_equal(seen[-1], res.u_final)


def test_grid_problem_names_its_own_arguments_not_the_box_inside() -> None:
    pytest.importorskip("power_grid_model")
    from feedbackopt import grid

    plant = grid.GridPlant(grid.example_network("simple_example"))
    for kw, name in (({"v_min": np.nan}, "v_min"), ({"max_loading": np.nan}, "max_loading"),
                     ({"v_max": "1.05"}, "v_max")):
        with pytest.raises(errors.InvalidArgumentError, match=rf"^{name} must be a number") as exc:
            grid.grid_problem(plant, **kw)
        assert "lower" not in str(exc.value) and "upper" not in str(exc.value)
    problem = grid.grid_problem(plant, v_max=1.04)
    assert problem.output_set.upper[0] == pytest.approx(1.04)


@pytest.mark.parametrize(("kwargs", "names"), [
    ({"step_size": 1e-300}, "step_size = 1e-300 is outside [1e-12, 1e12]"),
    ({"step_size": 1e200}, "step_size = 1e+200 is outside [1e-12, 1e12]"),
    ({"step_size": 0.1, "metric": 1e300 * np.eye(2)},
     "the metric's diagonal = 1e+300 is outside [1e-12, 1e12]"),
])
def test_an_extreme_step_size_or_metric_is_said_at_construction(kwargs: dict, names: str) -> None:
    # from the feasible start such a step does not move u (or clips it into a corner), and the
    # run reads as converged: the construction says why it cannot be trusted
    ex = haberle2021.make()
    with pytest.warns(UserWarning, match=re.escape(names)):
        fo.ProjectedGradient(ex.problem, sensitivity=haberle2021.jacobian, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fo.ProjectedGradient(ex.problem, 1e-12, sensitivity=haberle2021.jacobian,
                             metric=1e12 * np.eye(2))  # the edges are fine
