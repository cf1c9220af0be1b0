"""The online runner: the same loop as simulate, and every field fault's documented behaviour."""

from __future__ import annotations

import asyncio
import os
import signal
import threading

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import online
from feedbackopt.errors import InvalidArgumentError, InvalidTypeError
from feedbackopt.examples import haberle2021 as ex

pytest.importorskip("pyarrow")

U0 = np.array([0.9, -0.9])
ALPHA = 0.1


@pytest.fixture
def example():
    return ex.make()


def controller(example, cls=fo.ProjectedGradient, **kw):
    return cls(example.problem, ALPHA, **kw)


class Faulty:
    """A PlantIO with faults injected at given ticks (the tick is counted by read calls)."""

    def __init__(self, plant, clock, **faults):
        self.io = online.PlantIO(plant)
        self.jacobian = plant.jacobian
        self.clock = clock
        self.faults = faults
        self.reads = 0
        self.writes: list[np.ndarray] = []

    def read(self):
        k = self.reads
        self.reads += 1
        y = self.io.read()
        f = self.faults
        if k in f.get("late", ()):
            self.clock.advance(f.get("delay", 5.0))
        if k in f.get("nan", ()):
            y = np.full_like(y, np.nan)
        if k in f.get("wild", ()):
            y = np.full_like(y, f.get("wild_value", 50.0))
        if k in f.get("raise", ()):
            raise OSError("connection reset")
        if k in f.get("timeout", ()):
            raise TimeoutError("the device's own timeout")
        if k in f.get("short", ()):
            return y[:0]
        return y

    def write(self, u):
        k = self.reads - 1
        f = self.faults
        if k in f.get("slow", ()):
            self.clock.advance(f.get("slow_by", 2.5))
        if k in f.get("reject", ()):
            raise online.SetpointRejected("device refused the set-point")
        if "clip" in f:
            u = np.clip(u, -f["clip"], f["clip"])
        self.writes.append(np.array(u))
        applied = self.io.write(u)
        if k in f.get("garbage", ()):
            return np.array([np.nan, 1.0])
        return applied if ("clip" in f or f.get("readback", False)) else None


def replay_steps(example, res):
    """Each logged step recomputed by a fresh controller from the (u, y) the runner used."""
    ctrl = controller(example)
    ctrl.bind(example.plant)
    return np.array([ctrl.step(res.u[j], res.y[j]).u_next for j in range(res.n_steps)])


def run(example, dev, n_steps=12, log=None, **kw):
    runner = online.Runner(controller(example), dev, dev, period=1.0, u0=U0, clock=dev.clock,
                           log=log, **kw)
    return runner.run(n_steps)


# -- the same loop as simulate ----------------------------------------------------------------
@pytest.mark.parametrize("cls,kw", [(fo.ProjectedGradient, {}),
                                    (fo.PrimalDual, {"dual_step_size": 0.5})])
def test_plantio_with_simulated_clock_is_simulate(example, cls, kw):
    ref = fo.simulate(example.plant, controller(example, cls, **kw), U0, 40, tol=0)
    io = online.PlantIO(example.plant)
    res = online.Runner(controller(example, cls, **kw), io, io, period=2.0, u0=U0,
                        clock=online.SimulatedClock(start=100.0)).run(40)
    assert res.status == "max_steps" and res.n_steps == 40 and res.n_ticks == 41
    m = ref.n_steps  # simulate may end early (at the plant's accuracy): compare its steps
    assert m >= 25
    for name in ("u", "y", "cost", "violation"):
        np.testing.assert_array_equal(getattr(res, name)[: m + 1], getattr(ref, name), err_msg=name)
    for name in ("residual", "output_multipliers"):
        np.testing.assert_array_equal(getattr(res, name)[:m], getattr(ref, name), err_msg=name)
    np.testing.assert_array_equal(res.time, 100.0 + 2.0 * np.arange(41))
    assert res.n_faults == 0 and res.fault_summary() == "none"
    assert isinstance(res, fo.Result)


def test_tol_converges_like_simulate(example):
    ref = fo.simulate(example.plant, controller(example), U0, 60)
    io = online.PlantIO(example.plant)
    res = online.Runner(controller(example), io, io, period=1.0, u0=U0,
                        clock=online.SimulatedClock(), tol=1e-8).run(60)
    assert ref.status == res.status == "converged"
    assert res.n_steps == ref.n_steps
    np.testing.assert_allclose(res.u_final, ref.u_final, rtol=0, atol=1e-14)
    # the paper's example: the optimum is the known first-order point of section V
    assert res.violation[-1] <= 1e-8


def test_async_source_and_sink_give_the_same_run(example):
    clock = online.SimulatedClock()
    io = online.PlantIO(example.plant)

    class AsyncIO:
        async def read(self):
            await asyncio.sleep(0)
            return io.read()

        async def write(self, u):
            await asyncio.sleep(0)
            return io.write(u)

    dev = AsyncIO()
    assert online.is_async_source(dev) and online.is_async_sink(dev)
    with pytest.raises(fo.errors.MissingSensitivityError, match="neither the source nor the sink"):
        online.Runner(controller(example), dev, dev, period=1.0, u0=U0, clock=clock).run(15)
    ctrl = controller(example, sensitivity=ex.jacobian)
    res = online.Runner(ctrl, dev, dev, period=1.0, u0=U0, clock=clock).run(15)
    ref = fo.simulate(example.plant, controller(example), U0, 15, tol=0)
    assert ref.n_steps == 15
    np.testing.assert_array_equal(res.u, ref.u)


# -- each fault -----------------------------------------------------------------------------
def test_late_measurement_holds_the_set_point(example):
    clock = online.SimulatedClock()
    dev = Faulty(example.plant, clock, late=(3, 4), delay=0.8)
    res = run(example, dev, n_steps=12, read_timeout=0.5)
    assert res.faults["late"] == 2 and res.n_faults == 2
    assert res.n_ticks == 13 and res.n_steps == 10  # two ticks held, no step, no write
    assert len(dev.writes) == 1 + 10  # u0, then one write per step
    assert 3 not in res.tick and 4 not in res.tick
    np.testing.assert_allclose(res.u_requested, replay_steps(example, res), atol=1e-12)
    assert [e[0] for e in res.events] == [3, 4]
    assert "read_timeout = 0.5" in res.events[0][3]


def test_a_source_timing_out_by_itself_is_late_without_read_timeout(example):
    clock = online.SimulatedClock()
    dev = Faulty(example.plant, clock, timeout=(2,))
    res = run(example, dev, n_steps=6)  # no read_timeout: the source's TimeoutError counts
    assert res.status == "max_steps" and res.faults["late"] == 1 and res.n_faults == 1
    assert res.events[0][0] == 2 and "the device's own timeout" in res.events[0][3]
    assert res.n_steps == 5


def test_async_read_is_cut_off_at_the_timeout_on_a_wall_clock(example):
    io = online.PlantIO(example.plant)
    calls = {"n": 0}

    class Hanging:
        async def read(self):
            calls["n"] += 1
            if calls["n"] == 2:
                await asyncio.sleep(30)  # never answers: cancelled at read_timeout
            return io.read()

    res = online.Runner(controller(example), Hanging(), io, period=0.05, u0=U0,
                        read_timeout=0.02).run(4)
    assert res.faults["late"] == 1 and res.n_steps == 3
    assert res.status == "max_steps"


def test_missing_entries_skip(example):
    clock = online.SimulatedClock()
    dev = Faulty(example.plant, clock, nan=(2,))
    res = run(example, dev, n_steps=8, missing="skip")
    assert res.faults["missing_skipped"] == 1 and res.n_steps == 7
    assert 2 not in res.tick
    assert np.isfinite(res.y).all()


def test_missing_entries_hold_for_at_most_n_periods(example):
    clock = online.SimulatedClock()
    dev = Faulty(example.plant, clock, nan=(3, 4, 5))
    res = run(example, dev, n_steps=10, missing="hold", hold_periods=2)
    assert res.faults["missing_held"] == 2 and res.faults["missing_skipped"] == 1
    j3, j4 = list(res.tick).index(3), list(res.tick).index(4)
    # ticks 3 and 4 stepped on tick 2's value (ages 1 and 2); tick 5 (age 3) was skipped
    np.testing.assert_array_equal(res.y[j3], res.y[j3 - 1])
    np.testing.assert_array_equal(res.y[j4], res.y[j3 - 1])
    assert 5 not in res.tick
    np.testing.assert_allclose(res.u_requested, replay_steps(example, res), atol=1e-12)


def test_rejected_set_point_continues_from_the_last_applied(example):
    clock = online.SimulatedClock()
    dev = Faulty(example.plant, clock, reject=(2, 3))
    res = run(example, dev, n_steps=10)
    assert res.faults["rejected"] == 2
    j2 = list(res.tick).index(2)
    # the steps at ticks 2 and 3 were refused: the input stays where it was
    np.testing.assert_array_equal(res.u[j2 + 1], res.u[j2])
    np.testing.assert_array_equal(res.u[j2 + 2], res.u[j2])
    assert not np.allclose(res.u_requested[j2], res.u[j2])
    np.testing.assert_allclose(res.u_requested, replay_steps(example, res), atol=1e-12)
    assert "SetpointRejected" in res.events[0][3]


def test_clipping_sink_continues_from_what_was_applied(example):
    clock = online.SimulatedClock()
    dev = Faulty(example.plant, clock, clip=0.5)
    res = run(example, dev, n_steps=15)
    assert res.faults["clipped"] >= 1
    assert np.abs(res.u[1:]).max() <= 0.5 + 1e-15
    # each step starts from the applied (clipped) input, measured there
    np.testing.assert_allclose(res.u_requested, replay_steps(example, res), atol=1e-12)
    np.testing.assert_allclose(res.y[1:, 0], [ex.h(u)[0] for u in res.u[1:]], atol=1e-12)


def test_bad_readback_takes_the_request(example):
    clock = online.SimulatedClock()
    dev = Faulty(example.plant, clock, garbage=(1,), readback=True)
    res = run(example, dev, n_steps=5)
    assert res.faults["bad_readback"] == 1
    np.testing.assert_array_equal(res.u[2], res.u_requested[1])


def test_measurement_outside_physical_bounds_is_rejected_with_the_reason(example):
    clock = online.SimulatedClock()
    dev = Faulty(example.plant, clock, wild=(4,), wild_value=50.0)
    res = run(example, dev, n_steps=8, output_bounds=(-10.0, 10.0))
    assert res.faults["out_of_bounds"] == 1 and res.n_steps == 7
    assert 4 not in res.tick
    assert "y[0] = 50 outside [-10, 10]" in res.events[0][3]
    dev2 = Faulty(example.plant, online.SimulatedClock(), wild=(2,), wild_value=np.inf)
    res2 = run(example, dev2, n_steps=5)  # an infinite reading is never physical
    assert res2.faults["out_of_bounds"] == 1


def test_failed_and_malformed_reads_hold(example):
    clock = online.SimulatedClock()
    dev = Faulty(example.plant, clock, **{"raise": (1,), "short": (3,)})
    res = run(example, dev, n_steps=6)
    assert res.faults["read_error"] == 2 and res.n_steps == 4
    assert "OSError: connection reset" in res.events[0][3]
    assert "shape (0,)" in res.events[1][3]


def test_overrun_drops_the_missed_periods_and_does_not_double_the_step(example, tmp_path):
    clock = online.SimulatedClock()
    dev = Faulty(example.plant, clock, slow=(3,), slow_by=2.5)
    res = run(example, dev, n_steps=8, log=tmp_path / "log")
    assert res.faults["overrun"] == 1
    # ticks at 0, 1, 2, 3 (took 2.5 s: ends at 5.5), then the next boundary 6, 7, ...
    np.testing.assert_allclose(res.time[:6], [0, 1, 2, 3, 6, 7])
    steps = np.linalg.norm(np.diff(res.u, axis=0), axis=1)
    replay = replay_steps(example, res)
    np.testing.assert_allclose(res.u_requested, replay, atol=1e-12)  # one plain step each
    assert steps[4] <= steps[3] + 1e-12
    df = online.read_log(tmp_path / "log")
    assert df.loc[df["tick"] == 3, "fault:overrun"].item()


def test_too_many_faulty_ticks_end_with_plant_error(example):
    clock = online.SimulatedClock()
    dev = Faulty(example.plant, clock, nan=range(3, 100))
    res = run(example, dev, n_steps=50, max_faulty_ticks=4)
    assert res.status == "plant_error" and "4 faulty ticks in a row" in res.message
    assert res.n_ticks == 7 and res.n_steps == 3


def test_nothing_non_finite_reaches_the_sink(example):
    clock = online.SimulatedClock()
    dev = Faulty(example.plant, clock)
    calls = {"n": 0}

    def turns_nan(u):
        calls["n"] += 1
        return ex.jacobian(u) * (np.nan if calls["n"] > 3 else 1.0)

    bad = fo.ProjectedGradient(example.problem, ALPHA, sensitivity=turns_nan)
    res = online.Runner(bad, dev, dev, period=1.0, u0=U0, clock=clock).run(5)
    assert res.status == "model_error" and "sensitivity" in res.message
    assert len(dev.writes) >= 2 and all(np.isfinite(w).all() for w in dev.writes)


# -- ending -----------------------------------------------------------------------------------
def test_sigterm_ends_interrupted_with_the_log_closed(example, tmp_path):
    io = online.PlantIO(example.plant)

    def kill_at_5(j, u, y, info):
        if j == 5:
            os.kill(os.getpid(), signal.SIGTERM)

    before = signal.getsignal(signal.SIGTERM)
    res = online.Runner(controller(example), io, io, period=1.0, u0=U0, clock=online.SimulatedClock(),
                        log=tmp_path / "log", callback=kill_at_5).run(100)
    assert res.status == "interrupted" and "SIGTERM" in res.message
    assert res.n_steps == 6
    assert signal.getsignal(signal.SIGTERM) is before
    df = online.read_log(tmp_path / "log")
    assert df.attrs["truncated"] == []
    assert df.iloc[-1]["event"] == "end" and df.iloc[-1]["status"] == "interrupted"


def test_stop_event_and_callback_stop(example):
    io = online.PlantIO(example.plant)
    ev = threading.Event()
    count = {"n": 0}

    def cb(j, u, y, info):
        count["n"] += 1
        if j == 3:
            ev.set()

    res = online.Runner(controller(example), io, io, period=1.0, u0=U0, clock=online.SimulatedClock(),
                        callback=cb).run(50, stop=ev)
    assert res.status == "stopped" and res.n_steps == 4
    res2 = online.Runner(controller(example), io, io, period=1.0, u0=U0, clock=online.SimulatedClock(),
                         callback=lambda j, u, y, i: j == 2).run(50)
    assert res2.status == "stopped" and "callback" in res2.message and res2.n_steps == 3


def test_until_on_the_clock(example):
    io = online.PlantIO(example.plant)
    res = online.Runner(controller(example), io, io, period=0.5, u0=U0,
                        clock=online.SimulatedClock(start=10.0)).run(until=13.0)
    assert res.status == "max_steps" and res.n_ticks == 7 and res.time[-1] == 13.0


def test_wall_clock_keeps_the_period(example):
    io = online.PlantIO(example.plant)
    res = online.Runner(controller(example), io, io, period=0.04, u0=U0).run(5)
    since = res.time - res.time[0]
    # on the schedule t0 + k * period: never early, and a late tick does not shift the next
    assert res.n_steps == 5 and np.all(since >= 0.04 * np.arange(6) - 1e-3)
    assert since[-1] < 5 * 0.04 + 0.2


@pytest.mark.parametrize("kw,name", [({"period": 0}, "period"), ({"missing": "zero"}, "missing"),
                                     ({"hold_periods": 0}, "hold_periods"),
                                     ({"read_timeout": -1}, "read_timeout"),
                                     ({"u0": [5.0, 0.0]}, "u0"),
                                     ({"output_bounds": (1.0, 0.0)}, "output_bounds")])
def test_bad_arguments_name_themselves(example, kw, name):
    io = online.PlantIO(example.plant)
    args = {"period": 1.0, "u0": U0, **kw}
    with pytest.raises(InvalidArgumentError, match=name):
        online.Runner(controller(example), io, io, **args)


def test_bad_types(example):
    io = online.PlantIO(example.plant)
    with pytest.raises(InvalidTypeError, match="source"):
        online.Runner(controller(example), object(), io, period=1.0, u0=U0)
    with pytest.raises(InvalidTypeError, match="sink"):
        online.Runner(controller(example), io, object(), period=1.0, u0=U0)
    r = online.Runner(controller(example), io, io, period=1.0, u0=U0, clock=online.SimulatedClock())
    r.run(1)
    with pytest.raises(InvalidArgumentError, match="resume"):
        r.run(1)


def test_a_hanging_blocking_read_is_given_up_at_the_timeout(example):
    import time

    io = online.PlantIO(example.plant)
    calls = {"n": 0}

    class Blocking:
        jacobian = staticmethod(ex.jacobian)

        def read(self):
            calls["n"] += 1
            if calls["n"] == 2:
                time.sleep(0.6)  # hangs for several periods
            return io.read()

    t0 = time.monotonic()
    res = online.Runner(controller(example), Blocking(), io, period=0.1, u0=U0,
                        read_timeout=0.05).run(12)
    took = time.monotonic() - t0
    # the hung read is late, and so are the ticks while it still hangs (no read beside it)
    assert res.faults["late"] >= 3
    assert any("has not returned yet" in e[3] for e in res.events)
    assert res.n_ticks == 13 and res.n_steps == 13 - 1 - res.faults["late"]
    assert calls["n"] == 13 - (res.faults["late"] - 1)
    assert took < 13 * 0.1 + 1.0  # the loop kept its schedule: no tick waited for the read


def test_run_inside_an_event_loop_points_to_run_async(example):
    io = online.PlantIO(example.plant)

    async def main():
        r = online.Runner(controller(example), io, io, period=1.0, u0=U0, clock=online.SimulatedClock())
        with pytest.raises(InvalidArgumentError, match="run_async"):
            r.run(3)
        return await r.run_async(3)

    res = asyncio.run(main())
    assert res.n_steps == 3 and res.status == "max_steps"


def test_labels_of_a_combined_source_and_sink():
    class Square:
        n_inputs = n_outputs = 2
        output_names = ["a", "b"]
        jacobian = staticmethod(lambda u: np.eye(2))

        def apply(self, u):
            return np.array(u)

    cost = fo.Cost(lambda u, y: float(y @ y), lambda u, y: np.zeros(2), lambda u, y: 2 * y)
    prob = fo.Problem(cost, fo.Box([-1, -1], [1, 1]), None, n_outputs=2)
    io = online.PlantIO(Square())
    r = online.Runner(fo.ProjectedGradient(prob, 0.1), io, io, period=1, u0=[0.5, 0.5],
                      clock=online.SimulatedClock())
    # n == p: the inputs must not take the outputs' names
    assert r.input_labels == ["u[0]", "u[1]"] and r.output_labels == ["a", "b"]
    res = r.run(200)
    np.testing.assert_allclose(res.u_final, [0.0, 0.0], atol=1e-9)  # min |y|^2 with y = u


def test_watch_names_a_limit_cycle_as_simulate_does() -> None:
    """Runner(watch=True): the period-2 cycle of a constant alpha above alpha* is 'oscillating'."""
    cost = fo.Cost(fun=lambda u, y: 5.0 * float(u @ u), grad_u=lambda u, y: 10.0 * u,
                   grad_y=lambda u, y: np.zeros(2))
    problem = fo.Problem(cost, fo.Box([-1, -1], [1, 1]), fo.Box([-5, -5], [5, 5]))
    plant = fo.StaticPlant(lambda u: u.copy(), n_inputs=2, jacobian=lambda u: np.eye(2))
    ctrl = fo.ProjectedGradient(problem, 0.3, sensitivity=np.eye(2))
    io = online.PlantIO(plant)
    sim = fo.simulate(plant, fo.ProjectedGradient(problem, 0.3, sensitivity=np.eye(2)), [0.5, -0.3], 500)
    res = online.Runner(ctrl, io, io, period=1.0, u0=[0.5, -0.3], clock=online.SimulatedClock(),
                        handle_signals=False, watch=True).run(500)
    assert sim.status == res.status == "oscillating"
    assert "repeats every 2 steps" in res.message
    assert res.n_steps < 60
    res = online.Runner(fo.ProjectedGradient(problem, 0.3, sensitivity=np.eye(2)), io, io, period=1.0,
                        u0=[0.5, -0.3], clock=online.SimulatedClock(), handle_signals=False).run(100)
    assert res.status == "max_steps"  # without watch an online loop runs on
