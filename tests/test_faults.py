"""Regression suite of issue 9 (faults): every bad input an error naming it, every failure a status.

Each test asserts the exact outcome: the error class and the named argument in its message,
or the run's status, the kept history and the culprit in its message.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import errors
from feedbackopt.examples import haberle2021 as ex

ALPHA = 0.05
U0 = np.array([0.0, 0.0])


@pytest.fixture()
def problem() -> fo.Problem:
    return ex.make().problem


class Recorder:
    """The example's static plant, recording every input it is sent; fails on request."""

    n_inputs, n_outputs = 2, 1

    def __init__(self, fail_at: int | None = None, exc: BaseException | None = None,
                 bad_shape_at: int | None = None) -> None:
        self.fail_at, self.exc, self.bad_shape_at = fail_at, exc, bad_shape_at
        self.sent: list[np.ndarray] = []

    jacobian = property(lambda self: ex.jacobian)

    def apply(self, u: np.ndarray) -> np.ndarray:
        self.sent.append(np.array(u, copy=True))
        call = len(self.sent) - 1  # 0: the measurement at u0
        if self.fail_at is not None and call == self.fail_at:
            assert self.exc is not None
            raise self.exc
        if self.bad_shape_at is not None and call == self.bad_shape_at:
            return np.zeros(3)
        return ex.h(u)

    def reset(self) -> None:
        self.sent.clear()


def _assert_history(res: fo.Result, n_steps: int) -> None:
    assert res.n_steps == n_steps
    assert res.u.shape == (n_steps + 1, 2) and res.y.shape == (n_steps + 1, 1)
    assert res.cost.shape == (n_steps + 1,) and res.residual.shape == (n_steps,)
    assert res.n_kept_rows.shape == (n_steps,)
    assert np.all(np.isfinite(res.u))


# -- issue 9 item 3: mid-run failures keep the history ---------------------------------------------
@pytest.mark.parametrize("exc", [ValueError("bad voltage"), ZeroDivisionError("division"),
                                 errors.PlantError("power flow did not converge")])
def test_plant_raising_anything_is_a_plant_error(problem: fo.Problem, exc: Exception) -> None:
    plant = Recorder(fail_at=4, exc=exc)
    res = fo.simulate(plant, fo.ProjectedGradient(problem, ALPHA), U0, 50)
    assert res.status == "plant_error" and res.error is exc
    assert f"the plant (Recorder) failed at step 4: {type(exc).__name__}: {exc}" in res.message
    # the set-point that broke the plant is recorded, its measurement is NaN
    assert res.n_steps == 4 and np.isnan(res.y[-1, 0]) and np.all(np.isfinite(res.y[:-1]))
    np.testing.assert_array_equal(res.u[-1], plant.sent[-1])
    assert np.isnan(res.cost[-1]) and np.all(np.isfinite(res.cost[:-1]))


def test_plant_failing_at_u0_is_a_status(problem: fo.Problem) -> None:
    res = fo.simulate(Recorder(fail_at=0, exc=RuntimeError("offline")),
                      fo.ProjectedGradient(problem, ALPHA), U0, 50)
    assert res.status == "plant_error" and isinstance(res.error, RuntimeError)
    assert "failed at u0 (step 0): RuntimeError: offline" in res.message
    assert res.n_steps == 0 and np.isnan(res.y[0, 0])
    np.testing.assert_array_equal(res.u[0], U0)


def test_misshaped_measurement_is_a_plant_error(problem: fo.Problem) -> None:
    res = fo.simulate(Recorder(bad_shape_at=3), fo.ProjectedGradient(problem, ALPHA), U0, 50)
    assert res.status == "plant_error" and isinstance(res.error, errors.PlantError)
    assert "Recorder.apply(u) must return shape (1,), got shape (3,) at step 3" in res.message
    assert res.n_steps == 3


def test_callback_raising_is_a_callback_error(problem: fo.Problem) -> None:
    def watch(j: int, u: np.ndarray, y: np.ndarray, info: fo.StepInfo) -> None:
        if j == 2:
            raise KeyError("log full")

    res = fo.simulate(Recorder(), fo.ProjectedGradient(problem, 0.01), U0, 50, callback=watch)
    assert res.status == "callback_error" and isinstance(res.error, KeyError)
    assert "the callback watch raised at step 3: KeyError: 'log full'" in res.message
    _assert_history(res, 3)  # the step the callback saw is complete and kept


def test_keyboard_interrupt_returns_the_partial_result(problem: fo.Problem) -> None:
    plant = Recorder(fail_at=6, exc=KeyboardInterrupt())
    res = fo.simulate(plant, fo.ProjectedGradient(problem, 0.01), U0, 50)
    assert res.status == "interrupted" and isinstance(res.error, KeyboardInterrupt)
    assert res.message == "interrupted (KeyboardInterrupt) after 5 steps"
    _assert_history(res, 5)
    assert np.all(np.isfinite(res.y))

    def stop_now(j: int, u: np.ndarray, y: np.ndarray, info: fo.StepInfo) -> None:
        if j == 1:
            raise KeyboardInterrupt

    res = fo.simulate(Recorder(), fo.ProjectedGradient(problem, 0.01), U0, 50, callback=stop_now)
    assert res.status == "interrupted"
    _assert_history(res, 2)


class _Scripted(fo.ProjectedGradient):
    """A ProjectedGradient that raises or proposes a given input at one step."""

    def __init__(self, problem: fo.Problem, at: int, *, exc: Exception | None = None,
                 u_next: np.ndarray | None = None) -> None:
        super().__init__(problem, 0.01, sensitivity=ex.jacobian)
        self.at, self.exc, self.bad, self.calls = at, exc, u_next, 0

    def reset(self) -> None:
        super().reset()
        self.calls = 0

    def step(self, u, y):  # type: ignore[no-untyped-def]  # noqa: ANN001, ANN201
        self.calls += 1
        info = super().step(u, y)
        if self.calls == self.at:
            if self.exc is not None:
                raise self.exc
            return dataclasses.replace(info, u_next=self.bad)
        return info


def test_solver_error_is_a_status(problem: fo.Problem) -> None:
    exc = errors.SolverError("step QP solver 'daqp' failed (flag -3)")
    res = fo.simulate(Recorder(), _Scripted(problem, 3, exc=exc), U0, 50)
    assert res.status == "solver_error" and res.error is exc
    assert res.message == "step 3: step QP solver 'daqp' failed (flag -3)"
    _assert_history(res, 2)


def test_model_error_is_a_status(problem: fo.Problem) -> None:
    exc = errors.ModelError("sensitivity(u) returned non-finite entries", culprit="sensitivity")
    res = fo.simulate(Recorder(), _Scripted(problem, 4, exc=exc), U0, 50)
    assert res.status == "model_error" and res.error is exc
    assert res.message == "step 4 (sensitivity): sensitivity(u) returned non-finite entries"
    _assert_history(res, 3)


@pytest.mark.parametrize("bad", [np.array([np.nan, 0.0]), np.array([0.0, np.inf]),
                                 np.array([0.1, 0.2, 0.3])])
def test_nothing_non_finite_or_misshaped_reaches_the_plant(problem: fo.Problem,
                                                           bad: np.ndarray) -> None:
    plant = Recorder()
    res = fo.simulate(plant, _Scripted(problem, 3, u_next=bad), U0, 50)
    # the models are fine, so the QP's answer is blamed
    assert res.status == "solver_error" and isinstance(res.error, errors.SolverError)
    assert res.message.startswith("step 3: the projected-gradient controller's step QP gave u_next with")
    assert "(not sent to the plant)" in res.message
    assert len(plant.sent) == 3 and all(np.all(np.isfinite(s)) and s.shape == (2,)
                                        for s in plant.sent)
    _assert_history(res, 2)


def test_nan_sensitivity_after_the_first_step_never_reaches_the_plant(problem: fo.Problem) -> None:
    calls = {"n": 0}

    def sens(u: np.ndarray) -> np.ndarray:
        calls["n"] += 1
        return ex.jacobian(u) if calls["n"] < 4 else np.array([[np.nan, 1.0]])

    plant = Recorder()
    res = fo.simulate(plant, fo.ProjectedGradient(problem, 0.01, sensitivity=sens), U0, 50)
    assert res.status == "model_error"
    assert "sensitivity" in res.message and isinstance(res.error, Exception)
    assert all(np.all(np.isfinite(s)) for s in plant.sent)
    assert res.n_steps >= 2 and np.all(np.isfinite(res.u))


def test_raising_gradient_mid_run_is_a_model_error(problem: fo.Problem) -> None:
    calls = {"n": 0}

    def grad_u(u: np.ndarray, y: np.ndarray) -> np.ndarray:
        calls["n"] += 1
        if calls["n"] > 5:
            raise ArithmeticError("table lookup out of range")
        return ex._grad_u(u, y)

    cost = fo.Cost(ex._phi, grad_u, ex._grad_y)
    pb = fo.Problem(cost, problem.input_set, problem.output_set)
    res = fo.simulate(Recorder(), fo.ProjectedGradient(pb, 0.01), U0, 50)
    assert res.status == "model_error"
    assert "cost.grad_u" in res.message and "table lookup out of range" in res.message
    assert res.n_steps >= 2 and np.all(np.isfinite(res.u))


def test_cost_raising_while_assembling_keeps_the_history(problem: fo.Problem) -> None:
    def fun(u: np.ndarray, y: np.ndarray) -> float:
        if u[0] < -0.05:
            raise OverflowError("cost table")
        return ex._phi(u, y)

    pb = fo.Problem(fo.Cost(fun, ex._grad_u, ex._grad_y), problem.input_set,
                    problem.output_set)
    ref = fo.simulate(ex.make().plant, fo.ProjectedGradient(problem, 0.05), U0, 200)
    res = fo.simulate(ex.make().plant, fo.ProjectedGradient(pb, 0.05), U0, 200)
    assert res.status == ref.status == "converged" and res.n_steps == ref.n_steps
    np.testing.assert_array_equal(res.u, ref.u)
    bad = ref.u[:, 0] < -0.05
    assert bad.any() and np.all(np.isnan(res.cost[bad]))
    np.testing.assert_array_equal(res.cost[~bad], ref.cost[~bad])
    first = int(np.argmax(bad))
    assert f"cost.fun raised OverflowError at step {first}: cost table (cost is NaN there)" \
        in res.message


def test_history_grows_as_it_goes(problem: fo.Problem) -> None:
    def stop(j: int, u: np.ndarray, y: np.ndarray, info: fo.StepInfo) -> bool:
        return j == 599

    ctrl = fo.ProjectedGradient(problem, 1e-4)
    res = fo.simulate(ex.make().plant, ctrl, U0, 10**9, tol=0.0, callback=stop)
    assert res.status == "stopped" and res.n_steps == 600
    assert res.u.shape == (601, 2) and res.violation_bound.shape == (601, 2)
    # the same run with the exact number of steps gives the same record (growth copies right)
    ref = fo.simulate(ex.make().plant, fo.ProjectedGradient(problem, 1e-4), U0, 600, tol=0.0)
    np.testing.assert_array_equal(res.u, ref.u)
    np.testing.assert_array_equal(res.output_multipliers, ref.output_multipliers)


# -- issue 10: the plant is reset at the start of every run ----------------------------------------
def test_second_run_on_an_lti_plant_starts_from_its_initial_state(problem: fo.Problem) -> None:
    gain = ex.jacobian(np.zeros(2))  # a linear plant y = 0.5 + J0 u with first-order lag
    plant = fo.LTIPlant([[0.6]], 0.4 * gain, [[1.0]], disturbance=[0.5])
    first = fo.simulate(plant, fo.ProjectedGradient(problem, 0.02), U0, 30, tol=0.0)
    assert plant.x[0] != 0.0  # the run moved the state
    second = fo.simulate(plant, fo.ProjectedGradient(problem, 0.02), U0, 30, tol=0.0)
    np.testing.assert_array_equal(second.y, first.y)
    np.testing.assert_array_equal(second.u, first.u)
    assert first.y[0, 0] == 0.5  # y_0 from x0 = 0, not from where the first run left it
    # reset_plant=False continues from the state the second run left
    x_end = plant.x.copy()
    third = fo.simulate(plant, fo.ProjectedGradient(problem, 0.02), U0, 3, tol=0.0,
                        reset_plant=False)
    np.testing.assert_allclose(third.y[0, 0], 0.6 * x_end[0] + 0.5)  # x+ = 0.6 x + B u0, u0 = 0


# -- issue 9 item 7: lemma3_holds and a failed step -------------------------------------------------
def test_lemma3_holds_ignores_a_failed_steps_nan_row(problem: fo.Problem) -> None:
    ok = fo.simulate(Recorder(), fo.ProjectedGradient(problem, 0.01), U0, 30,
                     output_lipschitz=ex.OUTPUT_LIPSCHITZ)
    failed = fo.simulate(Recorder(fail_at=10, exc=errors.PlantError("lost")),
                         fo.ProjectedGradient(problem, 0.01), U0, 30,
                         output_lipschitz=ex.OUTPUT_LIPSCHITZ)
    assert failed.status == "plant_error" and np.isnan(failed.output_rows[-1]).all()
    assert ok.lemma3_holds is True and failed.lemma3_holds is True


# -- issue 9 item 8: plant dimensions against the problem ---------------------------------------
def test_plant_dimensions_must_match_the_problem(problem: fo.Problem) -> None:
    plant = fo.StaticPlant(lambda u: np.array([u.sum()]), n_inputs=3)
    with pytest.raises(errors.ShapeError,
                       match=r"plant.n_inputs = 3 disagrees with the problem's n_inputs = 2"):
        fo.simulate(plant, fo.ProjectedGradient(problem, 0.1, sensitivity=np.ones((1, 2))),
                    U0, 5)
    two = fo.StaticPlant(lambda u: np.zeros(2), n_inputs=2)
    with pytest.raises(errors.ShapeError, match=r"plant.n_outputs = 2 disagrees"):
        fo.simulate(two, fo.ProjectedGradient(problem, 0.1, sensitivity=np.ones((1, 2))), U0, 5)


def test_simulate_option_checks(problem: fo.Problem) -> None:
    ctrl = fo.ProjectedGradient(problem, 0.1)
    with pytest.raises(errors.InvalidArgumentError, match="output_lipschitz must be >= 0"):
        fo.simulate(ex.make().plant, ctrl, U0, 5, output_lipschitz=-6.0)
    with pytest.raises(errors.InvalidArgumentError, match="blas_threads must be an int >= 1"):
        fo.simulate(ex.make().plant, ctrl, U0, 5, blas_threads=0)
    with pytest.raises(errors.InvalidTypeError, match="callback must be callable"):
        fo.simulate(ex.make().plant, ctrl, U0, 5, callback=3)  # type: ignore[arg-type]


# -- issue 8 item 3: BLAS threads limited during the loop and restored after ------------------------
def test_blas_threads_limited_during_the_loop_and_restored() -> None:
    threadpoolctl = pytest.importorskip("threadpoolctl")

    import qpsolvers  # noqa: F401 - its backends bring an OpenMP runtime, limited alike

    def blas_threads() -> list[int]:
        return [i["num_threads"] for i in threadpoolctl.threadpool_info()
                if i["user_api"] in ("blas", "openmp")]

    before = blas_threads()
    if not before:
        pytest.skip("no BLAS found by threadpoolctl")
    seen: list[list[int]] = []

    def look(j: int, u: np.ndarray, y: np.ndarray, info: fo.StepInfo) -> bool:
        seen.append(blas_threads())
        return True

    example = ex.make()
    with threadpoolctl.threadpool_limits(2):
        outer = blas_threads()
        fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.01), U0, 5,
                    callback=look)
        assert seen[-1] == [1] * len(outer)
        assert blas_threads() == outer  # restored
        fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.01), U0, 5,
                    callback=look, blas_threads=None)
        assert seen[-1] == outer  # left alone
    assert blas_threads() == before


# -- Result: names, summary, kept rows ------------------------------------------------------------
class _Named(Recorder):
    def input_names(self) -> list[str]:
        return ["p[0]", "q[0]"]

    output_names = ("vm[1]",)


def test_result_carries_the_plants_names(problem: fo.Problem) -> None:
    res = fo.simulate(_Named(), fo.ProjectedGradient(problem, 0.05), U0, 4)
    assert res.input_names == ["p[0]", "q[0]"] and res.output_names == ["vm[1]"]
    df = res.to_pandas()
    assert list(df.columns[:3]) == ["p[0]", "q[0]", "vm[1]"]
    np.testing.assert_array_equal(df["q[0]"], res.u[:, 1])
    np.testing.assert_array_equal(df["n_kept_rows"].iloc[:-1], res.n_kept_rows)
    plain = fo.simulate(Recorder(), fo.ProjectedGradient(problem, 0.05), U0, 4)
    assert plain.input_names is None and list(plain.to_pandas().columns[:3]) == \
        ["u[0]", "u[1]", "y[0]"]
    # every step keeps both output rows of Y = [0, 1] (no screening here)
    np.testing.assert_array_equal(plain.n_kept_rows, [2, 2, 2, 2])


def test_summary_summarizes_long_vectors() -> None:
    k = 3
    u = np.tile(np.linspace(-1.0, 2.0, 108), (k + 1, 1))
    res = fo.Result(
        u=u, y=np.zeros((k + 1, 1)), cost=np.arange(k + 1.0), violation=np.zeros(k + 1),
        residual=np.ones(k), input_multipliers=np.zeros((k, 0)),
        output_multipliers=np.zeros((k, 0)), relaxed=np.zeros(k, bool),
        slack=np.zeros((k, 0)), violation_bound=np.full((k + 1, 0), np.nan), status="max_steps",
        message="m", step_size=0.5, controller="ProjectedGradient",
        output_rows=np.zeros((k + 1, 0)),
    )
    text = res.summary()
    assert "u = 108 values in [-1, 2]" in text and text.count(",") < 10
    short = fo.Result(**{**res.__dict__, "u": u[:, :2]})
    assert "u = [-1.       -0.971963]" in short.summary()


def test_result_is_importable_from_simulate_and_result() -> None:
    import importlib

    simulate_module = importlib.import_module("feedbackopt.simulate")
    result_module = importlib.import_module("feedbackopt.result")
    assert simulate_module.Result is result_module.Result is fo.Result


# -- issue 9 item 9: sweeps ------------------------------------------------------------------------
def _run_or_fail(die: bool = False, unpicklable: bool = False, **params: object) -> fo.Result:
    """A sweep entry point (module level: picklable) that can kill its worker or its Result."""
    import os
    import threading

    if die:
        os._exit(3)
    res = ex.run(**params)  # type: ignore[arg-type]
    if unpicklable:
        res.error = RuntimeError(threading.Lock())  # a lock cannot be pickled
    return res


def test_sweep_worker_death_keeps_completed_rows_and_marks_the_lost() -> None:
    """The run that kills its worker is 'crashed' with its exit code; the run the broken
    pool took down with it is run again and completes (issue 21 item 10)."""
    params = [{"step_size": 0.1}, {"die": True}, {"step_size": 0.2}]
    res = fo.sweep(_run_or_fail, params, backend="processes", n_workers=1)
    assert [r["status"] for r in res.rows] == ["converged", "crashed", "converged"]
    assert res.rows[0]["n_steps"] == ex.run(step_size=0.1).n_steps
    assert res.rows[2]["n_steps"] == ex.run(step_size=0.2).n_steps
    assert res.rows[1]["exit_code"] == 3 and "exit code 3" in res.rows[1]["message"]
    assert res.n_failed == 1


def test_sweep_unpicklable_result_keeps_its_row() -> None:
    params = [{"step_size": 0.1}, {"step_size": 0.1, "unpicklable": True}]
    res = fo.sweep(_run_or_fail, params, backend="processes", n_workers=2, keep_results=True)
    assert [r["status"] for r in res.rows] == ["converged", "converged"]
    assert isinstance(res.results[0], fo.Result) and res.results[1] is None
    assert "[full Result not kept: it cannot be pickled (TypeError" in res.rows[1]["message"]
    np.testing.assert_array_equal(res.results[0].u, ex.run(step_size=0.1).u)


def test_sweep_argument_errors() -> None:
    with pytest.raises(errors.InvalidArgumentError, match="n_workers must be an int >= 1, got 0"):
        fo.sweep(ex.run, [{}], backend="processes", n_workers=0)
    with pytest.raises(errors.InvalidTypeError,
                       match="run must be picklable for backend='processes'.*<lambda>"):
        fo.sweep(lambda **kw: ex.run(**kw), [{}], backend="processes")
    with pytest.raises(errors.InvalidTypeError,
                       match=r"params\[1\] must be a dict of parameter names to values, got int 3"):
        fo.sweep(ex.run, [{}, 3])
    with pytest.raises(errors.InvalidTypeError, match="params must be a sequence of dicts"):
        fo.sweep(ex.run, {"step_size": 0.1})
    with pytest.raises(errors.InvalidArgumentError, match="blas_threads must be an int >= 1"):
        fo.sweep(ex.run, [{}], blas_threads=-1)
    with pytest.raises(errors.InvalidArgumentError, match="backend must be 'serial'"):
        fo.sweep(ex.run, [{}], backend="threads")  # type: ignore[arg-type]


# -- issue 9 item 7: vacuous analysis --------------------------------------------------------------
def test_step_size_bound_rejects_what_would_certify_anything(problem: fo.Problem) -> None:
    from feedbackopt import analysis

    with pytest.raises(errors.InvalidArgumentError, match="points must hold at least one point"):
        analysis.step_size_bound(problem, ex.h, ex.jacobian, step_size=0.1, points=np.zeros((0, 2)))
    with pytest.raises(errors.ShapeError, match=r"points must have shape \(any, 2\)"):
        analysis.step_size_bound(problem, ex.h, ex.jacobian, step_size=0.1, points=np.zeros((3, 3)))
    with pytest.raises(errors.NonFiniteError, match="points must not contain NaN"):
        analysis.step_size_bound(problem, ex.h, ex.jacobian, step_size=0.1,
                                 points=[[0.0, np.nan]])
    with pytest.raises(errors.InvalidArgumentError, match="fd_step must be a finite number > 0, got 0"):
        analysis.step_size_bound(problem, ex.h, ex.jacobian, step_size=0.1, fd_step=0)
    with pytest.raises(errors.InvalidArgumentError, match="n_samples must be an int >= 1, got 0"):
        analysis.step_size_bound(problem, ex.h, ex.jacobian, step_size=0.1, n_samples=0)
    # U~ empty: Y = [10, 11] is out of reach of h on U (|h| <= 2.5)
    unreachable = fo.Problem(problem.cost, problem.input_set, fo.Box([10.0], [11.0]))
    with pytest.raises(errors.EmptySetError,
                       match="no feasible point: none of the 3 points lies in U~"):
        analysis.step_size_bound(unreachable, ex.h, ex.jacobian, step_size=0.1,
                                 points=[[0.0, 0.0], [0.5, 0.5], [-0.5, 0.2]], feasible_only=True)
    # the single point given as a vector is one point
    one = analysis.step_size_bound(problem, ex.h, ex.jacobian, step_size=0.1, points=[0.0, 0.0])
    assert one.n_samples == 1 and one.lambda_min_metric == 1.0


def test_lyapunov_and_transient_bound_check_their_arguments(problem: fo.Problem) -> None:
    from feedbackopt import analysis

    with pytest.raises(errors.ShapeError, match=r"u must have shape \(2,\) or \(k, 2\), got shape \(3,\)"):
        analysis.lyapunov(problem, ex.h, [0.0, 0.0, 0.0], 1.0)
    with pytest.raises(errors.InvalidArgumentError, match="xi must be a finite number >= 0, got -1"):
        analysis.lyapunov(problem, ex.h, [0.0, 0.0], -1)
    # the value itself: Phi~(0) = 2 and h(0.5, -0.5) = 1.375 exceeds 1 by 0.375
    assert analysis.lyapunov(problem, ex.h, [0.0, 0.0], 3.0) == pytest.approx(2.0)
    u = np.array([0.5, -0.5])
    assert analysis.lyapunov(problem, ex.h, u, 2.0) == pytest.approx(ex.reduced_cost(u) + 0.75)
    with pytest.raises(errors.InvalidArgumentError, match="output_lipschitz must be >= 0"):
        analysis.transient_violation_bound(-6.0, [0.0, 0.0], [0.1, 0.0])
    with pytest.raises(errors.ShapeError, match="u and u_next must have the same shape"):
        analysis.transient_violation_bound([6.0, 6.0], [0.0, 0.0], [0.1, 0.0, 0.0])
    np.testing.assert_allclose(analysis.transient_violation_bound([6.0, 2.0], [0, 0], [0.3, 0.4]),
                               [0.75, 0.25])


def test_violation_of_a_nan_point_is_not_zero() -> None:
    """A NaN point is refused, naming x, as contains and project refuse it (issue 21 item 12;
    it was NaN before, never a silent 0)."""
    poly = fo.Polyhedron([[1.0, 0.0], [0.0, 1.0]], [1.0, 1.0])
    with pytest.raises(errors.NonFiniteError, match="x must not contain NaN"):
        poly.violation([np.nan, 0.0])
    with pytest.raises(errors.NonFiniteError, match="x must not contain NaN"):
        fo.Box([0.0, 0.0], [1.0, 1.0]).violation([np.nan, 0.0])
    assert poly.violation([2.0, 0.0]) == 1.0


# -- issue 9 item 8: silent coercion -------------------------------------------------------------
def test_integer_arguments_are_not_truncated(problem: fo.Problem) -> None:
    with pytest.raises(errors.InvalidTypeError, match="n_outputs must be an int, got 1.5"):
        fo.Problem(problem.cost, problem.input_set, n_outputs=1.5)  # type: ignore[arg-type]
    with pytest.raises(errors.InvalidArgumentError,
                       match="steps_per_sample must be an int >= 1, got 2.7"):
        fo.LTIPlant([[0.5]], [[1.0]], [[1.0]], steps_per_sample=2.7)  # type: ignore[arg-type]
    assert fo.LTIPlant([[0.5]], [[1.0]], [[1.0]], steps_per_sample=np.int64(3)).steps_per_sample == 3


def _lag(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    return u[:1] - x


def test_ode_plant_construction_errors() -> None:
    def out(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return x

    with pytest.raises(errors.InvalidArgumentError, match="method must be one of 'RK45'.*got 'foo'"):
        fo.ODEPlant(_lag, out, [0.0], 0.1, n_inputs=1, method="foo")
    with pytest.raises(errors.InvalidArgumentError, match="n_inputs must be an int >= 1, got -1"):
        fo.ODEPlant(_lag, out, [0.0], 0.1, n_inputs=-1)
    with pytest.raises(errors.ShapeError, match=r"f\(x, u\) must return shape \(1,\).*got shape \(2,\)"):
        fo.ODEPlant(lambda x, u: np.zeros(2), out, [0.0], 0.1, n_inputs=1)
    with pytest.raises(errors.ShapeError, match=r"g\(x, u\) must return a non-empty 1-D array"):
        fo.ODEPlant(_lag, lambda x, u: np.zeros((2, 2)), [0.0], 0.1, n_inputs=1)
    with pytest.raises(errors.InvalidArgumentError, match=r"f\(x, u\) failed at x = x0, u = 0: IndexError"):
        fo.ODEPlant(lambda x, u: u[5] - x, out, [0.0], 0.1, n_inputs=1)
    with pytest.raises(errors.InvalidArgumentError, match="rtol must be a finite number > 0"):
        fo.ODEPlant(_lag, out, [0.0], 0.1, n_inputs=1, rtol=0.0)


def test_ode_blow_up_is_a_plant_error_in_bounded_time() -> None:
    import time

    # x' = x^2 from x = 1 blows up at t = 1, inside the first sample of length 2
    plant = fo.ODEPlant(lambda x, u: x**2, lambda x, u: x, [1.0], 2.0, n_inputs=1)
    t0 = time.perf_counter()
    with pytest.raises(errors.PlantError, match=r"the state left \|x\| <= max_state = 1e\+12"):
        plant.apply(np.zeros(1))
    assert time.perf_counter() - t0 < 5.0
    np.testing.assert_array_equal(plant.x, [1.0])  # the state is left where it was
    slow = fo.ODEPlant(lambda x, u: -1e4 * x, lambda x, u: x, [1.0], 100.0, n_inputs=1,
                       method="RK45", max_evaluations=500)
    with pytest.raises(errors.PlantError, match="more than max_evaluations = 500 evaluations"):
        slow.apply(np.zeros(1))
    # and in the loop: a status with the history
    cost = fo.Cost(lambda u, y: float(u @ u), lambda u, y: 2 * u, lambda u, y: np.zeros(1))
    pb = fo.Problem(cost, fo.Box([-1.0], [1.0]), n_outputs=1)
    res = fo.simulate(plant, fo.ProjectedGradient(pb, 0.1, sensitivity=np.ones((1, 1))), [0.5], 5)
    assert res.status == "plant_error" and "finite-time blow-up" in res.message
    assert res.n_steps == 0 and "at u0 (step 0)" in res.message


def test_broyden_sensitivity_checks() -> None:
    from feedbackopt.sensitivity import BroydenSensitivity

    with pytest.raises(errors.InvalidArgumentError, match=r"damping must be in \(0, 1\], got 1.5"):
        BroydenSensitivity(np.ones((1, 2)), damping=1.5)
    model = BroydenSensitivity(np.ones((1, 2)))
    with pytest.raises(errors.ShapeError, match=r"needs u of shape \(2,\) and y of shape \(1,\)"):
        model.observe(np.zeros(3), np.zeros(1))


def test_sensitivity_changing_shape_mid_run_is_a_model_error(problem: fo.Problem) -> None:
    calls = {"n": 0}

    def sens(u: np.ndarray) -> np.ndarray:
        calls["n"] += 1
        return ex.jacobian(u) if calls["n"] < 5 else np.ones((2, 2))

    plant = Recorder()
    res = fo.simulate(plant, fo.ProjectedGradient(problem, 0.01, sensitivity=sens), U0, 50)
    assert res.status == "model_error" and "sensitivity" in res.message
    assert "(2, 2)" in res.message and res.n_steps >= 3
    assert all(np.all(np.isfinite(s)) and s.shape == (2,) for s in plant.sent)


def test_integrate_flow_checks_its_options(problem: fo.Problem) -> None:
    from feedbackopt import flow

    with pytest.raises(errors.InvalidArgumentError, match="max_restore_iter must be an int >= 1, got 0"):
        flow.integrate_flow(problem, ex.h, ex.jacobian, [0.0, 0.0], t_final=1.0, max_restore_iter=0)
    with pytest.raises(errors.InvalidArgumentError, match="restore_tol must be a finite number > 0"):
        flow.integrate_flow(problem, ex.h, ex.jacobian, [0.0, 0.0], t_final=1.0, restore_tol=-1.0)


def test_misshaped_step_record_is_a_solver_error(problem: fo.Problem) -> None:
    class BadRecord(_Scripted):
        def step(self, u, y):  # type: ignore[no-untyped-def]  # noqa: ANN001, ANN201
            info = fo.ProjectedGradient.step(self, u, y)
            self.calls += 1
            if self.calls == 2:
                return dataclasses.replace(info, output_multipliers=np.zeros(7))
            return info

    res = fo.simulate(Recorder(), BadRecord(problem, 0), U0, 20)
    assert res.status == "solver_error" and isinstance(res.error, errors.SolverError)
    assert res.message.startswith("step 2: the projected-gradient controller's step record does "
                                  "not fit the problem")
    _assert_history(res, 1)


def test_noisy_plant_noise_size_checked_at_construction() -> None:
    with pytest.raises(errors.InvalidArgumentError, match="noise_std has 2 entries but the plant has 1"):
        fo.NoisyPlant(ex.make().plant, [0.1, 0.1])


def test_threaded_sweep_restores_blas_threads() -> None:
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from concurrent.futures import ThreadPoolExecutor

    def blas_threads() -> list[int]:
        return [i["num_threads"] for i in threadpoolctl.threadpool_info()
                if i["user_api"] == "blas"]

    with threadpoolctl.threadpool_limits(2, user_api="blas"):
        before = blas_threads()
        with ThreadPoolExecutor(4) as pool:
            res = fo.sweep(ex.run, [{"step_size": s} for s in (0.05, 0.1, 0.2, 0.3)] * 2,
                           backend=pool)
        assert [r["status"] for r in res.rows] == ["converged"] * 8
        assert blas_threads() == before  # overlapping limits in threads restored once, at the end


@pytest.mark.slow  # a process pool per task after the batch failed: ~10-30 s
def test_dask_sweep_worker_death_keeps_completed_rows() -> None:
    pytest.importorskip("dask")
    params = [{"step_size": 0.1}, {"die": True}, {"step_size": 0.2}]
    res = fo.sweep(_run_or_fail, params, backend="dask")
    assert [r["status"] for r in res.rows] == ["converged", "error", "converged"]
    assert res.rows[1]["message"].startswith("lost: the worker did not return this run")


def test_static_plant_probe_failure_names_the_function() -> None:
    with pytest.raises(errors.InvalidArgumentError, match=r"h\(u\) failed at u = 0 .*ZeroDivisionError"):
        fo.StaticPlant(lambda u: np.array([1 / 0]), n_inputs=2)


def test_finiteness_check_is_exact_for_huge_finite_values() -> None:
    import importlib

    sim = importlib.import_module("feedbackopt.simulate")
    with np.errstate(over="ignore"):  # the sum overflows, v is finite
        assert sim._all_finite(np.array([1.7e308, 1.7e308, 1e300]))
    assert not sim._all_finite(np.array([1e200, np.nan]))
    assert not sim._all_finite(np.array([0.0, -np.inf]))


# -- issue 9 item 2: NaN models mid-run never reach the plant (gradient, metric, grid) --------------
def test_nan_gradient_mid_run_is_a_model_error_naming_it(problem: fo.Problem) -> None:
    calls = {"n": 0}

    def grad_u(u: np.ndarray, y: np.ndarray) -> np.ndarray:
        calls["n"] += 1
        return ex._grad_u(u, y) if calls["n"] < 5 else np.array([np.nan, 0.0])

    pb = fo.Problem(fo.Cost(ex._phi, grad_u, ex._grad_y), problem.input_set, problem.output_set)
    plant = Recorder()
    res = fo.simulate(plant, fo.ProjectedGradient(pb, 0.01), U0, 50)
    assert res.status == "model_error" and "cost.grad_u" in res.message
    assert isinstance(res.error, errors.ModelError) and res.error.culprit == "cost.grad_u"
    assert all(np.all(np.isfinite(s)) for s in plant.sent) and np.all(np.isfinite(res.u))


def test_nan_metric_mid_run_is_a_model_error_naming_it(problem: fo.Problem) -> None:
    calls = {"n": 0}

    def metric(u: np.ndarray) -> np.ndarray:
        calls["n"] += 1
        return np.eye(2) if calls["n"] < 4 else np.full((2, 2), np.nan)

    plant = Recorder()
    res = fo.simulate(plant, fo.ProjectedGradient(problem, 0.01, metric=metric), U0, 50)
    assert res.status == "model_error" and "metric" in res.message
    assert all(np.all(np.isfinite(s)) for s in plant.sent) and np.all(np.isfinite(res.u))


def test_nan_sensitivity_on_a_grid_is_a_status_not_a_silent_max_steps() -> None:
    pytest.importorskip("power_grid_model")
    from feedbackopt import grid

    plant = grid.GridPlant(grid.example_network("simple_example"))
    problem = grid.grid_problem(plant, v_max=1.05, max_loading=1.0)
    calls = {"n": 0}

    def sens(u: np.ndarray) -> np.ndarray:
        calls["n"] += 1
        jac = plant.jacobian(u)
        return jac if calls["n"] < 3 else np.full_like(jac, np.nan)

    res = fo.simulate(plant, fo.ProjectedGradient(problem, 0.5, sensitivity=sens),
                      plant.initial_input(), 20)
    assert res.status == "model_error" and "sensitivity" in res.message
    assert np.all(np.isfinite(res.u)) and np.all(np.isfinite(res.u_final))
    # the Result carries the grid plant's names
    assert res.input_names == ["p[0]", "q[0]"] and res.output_names == plant.output_names()
    assert list(res.to_pandas().columns[:3]) == ["p[0]", "q[0]", "vm[0]"]


def test_plant_reset_failure_is_named(problem: fo.Problem) -> None:
    class Stuck(Recorder):
        def reset(self) -> None:
            raise OSError("device busy")

    with pytest.raises(errors.PlantError, match=r"Stuck.reset\(\) failed before the run: OSError: device busy"):
        fo.simulate(Stuck(), fo.ProjectedGradient(problem, 0.1), U0, 5)


def test_sensitivity_raising_mid_run_is_a_model_error(problem: fo.Problem) -> None:
    calls = {"n": 0}

    def sens(u: np.ndarray) -> np.ndarray:
        calls["n"] += 1
        if calls["n"] >= 4:
            raise LookupError("no linearization at this operating point")
        return ex.jacobian(u)

    res = fo.simulate(Recorder(), fo.ProjectedGradient(problem, 0.01, sensitivity=sens), U0, 50)
    assert res.status == "model_error"
    assert "LookupError: no linearization at this operating point" in res.message
    assert "sensitivity" in res.message and res.n_steps >= 2


def test_gradient_changing_shape_mid_run_is_not_broadcast(problem: fo.Problem) -> None:
    calls = {"n": 0}

    def grad_u(u: np.ndarray, y: np.ndarray) -> np.ndarray:
        calls["n"] += 1
        return ex._grad_u(u, y) if calls["n"] < 5 else np.array([1.0])  # (1,) for p = 2

    pb = fo.Problem(fo.Cost(ex._phi, grad_u, ex._grad_y), problem.input_set, problem.output_set)
    res = fo.simulate(Recorder(), fo.ProjectedGradient(pb, 0.01), U0, 50)
    assert res.status == "model_error" and isinstance(res.error, errors.ModelError)
    assert res.error.culprit == "cost.grad_u"
    assert "must return shape (2,), got shape (1,)" in res.message


def test_polyhedron_with_huge_or_tiny_coefficients_is_not_reported_empty() -> None:
    # the emptiness LP works on rows scaled to unit largest entry
    big = fo.Polyhedron([[1e300, 0.0], [0.0, 1e300]], [1e300, 1e300])
    assert big.contains([0.5, -3.0]) and not big.contains([1.5, 0.0])
    tiny = fo.Polyhedron([[1e-300, 0.0], [-1e-300, 0.0]], [1e-300, 1e-300])
    assert tiny.contains([0.0, 7.0])
    with pytest.raises(fo.errors.EmptySetError, match="no x satisfies"):
        fo.Polyhedron([[1e300, 0.0], [-1e300, 0.0]], [-1e300, -1e300])  # x <= -1 and x >= 1
    with pytest.raises(fo.errors.EmptySetError):
        fo.Polyhedron([[0.0, 0.0]], [-1.0])  # 0 <= -1


# -- a new user's trial: messages that say what is wrong, once, in plain words -------------------
def test_u0_outside_u_names_the_worst_entry_not_every_input() -> None:
    pytest.importorskip("power_grid_model")
    from feedbackopt import grid

    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    problem = grid.grid_problem(plant)
    u0 = plant.initial_input()
    p_max = float(plant.units["p_max"].iloc[0]) / plant.unit_scale  # 15.9104 kW
    u0[0] = p_max + 1000.0
    first = ", ".join(f"{v:.6g}" for v in u0[:3])
    worst = f"input 0 (p[0]) = {u0[0]:.6g} is above its bound {p_max:.6g} by 1000"
    with pytest.raises(errors.InvalidArgumentError) as exc:
        fo.simulate(plant, fo.ProjectedGradient(problem, step_size=0.5), u0, 5)
    assert str(exc.value) == (f"u0 = <108 inputs: {first}, ...> is not in the input set: "
                              f"{worst}; start from a point of U (input_set.project(u0) is "
                              "the nearest)")
    # the controller's own check (a step without simulate) says the same, names once bound
    controller = fo.ProjectedGradient(problem, step_size=0.5)
    controller.bind(plant)
    with pytest.raises(errors.InvalidArgumentError) as exc:
        controller.step(u0, plant.apply(plant.initial_input()))
    assert str(exc.value) == (f"u = <108 inputs: {first}, ...> is not in the input set: "
                              f"{worst}; start from a point of U")


def test_worst_row_of_boxes_and_polyhedra() -> None:
    from feedbackopt._validation import worst_row

    box = fo.Box([-1.0, -1.0], [1.0, 1.0])
    assert worst_row(box, np.array([0.5, -3.0])) == "input 1 = -3 is below its bound -1 by 2"
    assert worst_row(box, np.array([0.5, 0.5])) == ""  # inside: nothing violated
    # -2 x0 <= 1 is x0 >= -0.5; x0 + x1 <= 1 couples both entries
    poly = fo.Polyhedron([[-2.0, 0.0], [1.0, 1.0]], [1.0, 1.0])
    assert worst_row(poly, np.array([-1.0, 0.0]), names=["a", "b"]) == \
        "input 0 (a) = -1 is below its bound -0.5 by 0.5"
    assert worst_row(poly, np.array([0.9, 0.9])) == \
        "row 1 of the set (on input 0 and input 1) is 1.8, above its upper bound 1 by 0.8"


def test_u0_outside_a_small_box_is_listed_in_full(problem: fo.Problem) -> None:
    with pytest.raises(errors.InvalidArgumentError) as exc:
        fo.simulate(_Named(), fo.ProjectedGradient(problem, ALPHA), np.array([0.0, 1.5]), 5)
    assert str(exc.value) == ("u0 = [0.  1.5] is not in the input set: input 1 (q[0]) = 1.5 "
                              "is above its bound 1 by 0.5; start from a point of U "
                              "(input_set.project(u0) is the nearest)")


def test_non_finite_entries_are_named_by_a_plain_index(problem: fo.Problem) -> None:
    with pytest.raises(errors.NonFiniteError) as exc:
        fo.simulate(Recorder(), fo.ProjectedGradient(problem, ALPHA), np.array([np.nan, 0.0]), 5)
    assert str(exc.value) == "u0 must not contain NaN; found NaN at index 0"
    from feedbackopt._validation import as_matrix

    with pytest.raises(errors.NonFiniteError) as exc:
        as_matrix([[1.0, 2.0], [np.inf, 0.0]], "sensitivity")
    assert str(exc.value) == "sensitivity must be finite; found inf at index (1, 0)"


@pytest.mark.parametrize("fail_at", [1, 3])
def test_a_raising_sensitivity_is_said_once_with_its_step(problem: fo.Problem,
                                                          fail_at: int) -> None:
    calls = {"n": 0}

    def sens(u: np.ndarray) -> np.ndarray:
        calls["n"] += 1
        if calls["n"] >= fail_at:
            raise LookupError("no linearization here")
        return ex.jacobian(u)

    res = fo.simulate(Recorder(), fo.ProjectedGradient(problem, 0.01, sensitivity=sens), U0, 50)
    assert res.status == "model_error" and isinstance(res.error, errors.ModelError)
    step = fail_at if fail_at == 1 else 2  # calls 1 and 2 are step 1's check and its step
    u = np.array2string(res.u[-1], precision=6)
    assert res.message == (f"step {step} (sensitivity): sensitivity(u) raised LookupError: "
                           f"no linearization here (step {step} of ProjectedGradient, u = {u})")
    assert res.message.count("no linearization here") == 1 and res.n_steps == step - 1


def test_an_unclassified_error_the_diagnosis_repeats_is_said_once(problem: fo.Problem) -> None:
    state = {"steps": 0}

    class RawGradient(fo.ProjectedGradient):
        """Calls the cost gradient itself, so that its raw exception escapes step()."""

        def step(self, u, y):  # type: ignore[no-untyped-def]  # noqa: ANN001, ANN201
            state["steps"] += 1
            self.problem.cost.grad_u(u, y)
            return super().step(u, y)

    def grad_u(u: np.ndarray, y: np.ndarray) -> np.ndarray:
        if state["steps"] >= 3:  # from step 3 on, for the step and for the diagnosis
            raise ArithmeticError("table lookup out of range")
        return ex._grad_u(u, y)

    pb = fo.Problem(fo.Cost(ex._phi, grad_u, ex._grad_y), problem.input_set, problem.output_set)
    res = fo.simulate(Recorder(), RawGradient(pb, 0.01), U0, 50)
    assert res.status == "model_error" and isinstance(res.error, ArithmeticError)
    assert res.message == ("step 3 (cost.grad_u): cost.grad_u raised ArithmeticError: table "
                           "lookup out of range")


def test_counts_of_one_are_singular_and_the_summary_says_the_count_once(
        problem: fo.Problem) -> None:
    one = fo.simulate(Recorder(), fo.ProjectedGradient(problem, ALPHA), U0, 1)
    assert one.status == "max_steps"
    assert one.summary().startswith("projected-gradient (alpha=0.05): max_steps after 1 step; ")
    res = fo.simulate(Recorder(), fo.ProjectedGradient(problem, ALPHA), U0, 500)
    assert res.status == "converged" and res.message.startswith(
        f"converged after {res.n_steps} steps: residual")
    text = res.summary()
    assert text.count(f"after {res.n_steps} steps") == 1
    assert text.startswith(f"projected-gradient (alpha=0.05): converged after {res.n_steps} "
                           "steps; u = [-0.5  1. ], ")
    assert text.endswith(f". {res.message[len(f'converged after {res.n_steps} steps: '):]}")

    def stop(j: int, u: np.ndarray, y: np.ndarray, info: object) -> bool:
        return True

    stopped = fo.simulate(Recorder(), fo.ProjectedGradient(problem, ALPHA), U0, 50,
                          callback=stop)
    assert stopped.message == "stopped by the callback after 1 step"
    # from the optimum (-0.5, 1): one step, and it converged
    at_optimum = fo.simulate(Recorder(), fo.ProjectedGradient(problem, ALPHA),
                             np.array([-0.5, 1.0]), 50)
    assert at_optimum.status == "converged" and at_optimum.n_steps == 1
    assert at_optimum.message.startswith("converged after 1 step: residual ")
    assert "1 steps" not in at_optimum.summary()


def test_grid_plant_apply_checks_the_shape_and_a_path_gets_a_hint() -> None:
    pytest.importorskip("power_grid_model")
    from feedbackopt import grid

    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    with pytest.raises(errors.ShapeError) as exc:
        plant.apply(np.zeros(3))
    assert str(exc.value) == "u must have shape (108,), got shape (3,)"
    with pytest.raises(errors.NonFiniteError, match="u must not contain NaN; found NaN at index 5"):
        plant.apply(np.where(np.arange(108) == 5, np.nan, plant.initial_input()))
    assert plant.n_power_flows == 0  # neither reached the engine
    with pytest.raises(errors.InvalidArgumentError) as exc:
        grid.GridPlant("file.json")
    assert str(exc.value) == ("network must be a GridNetwork or a pandapower net, got the str "
                              "'file.json': load it with grid.load_network('file.json')")
    one = grid.GridPlant(grid.example_network("simple_example"))
    assert one.describe().splitlines()[0] == (
        "power-grid-model engine: 1 unit (2 inputs in kW and kvar), 5 outputs: 2 bus "
        "voltages, 1 line and 0 transformer loadings, line loadings at both ends")
