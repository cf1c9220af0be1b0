"""The online log: every tick on disk as it happens, readable after SIGKILL, and resume."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt import online
from feedbackopt.errors import InvalidArgumentError
from feedbackopt.examples import haberle2021 as ex

pytest.importorskip("pyarrow")

U0 = np.array([0.9, -0.9])


def primal_dual(example):
    return fo.PrimalDual(example.problem, 0.1, dual_step_size=0.5)


def test_log_has_every_tick_with_its_columns(tmp_path):
    example = ex.make()
    io = online.PlantIO(example.plant)
    res = online.Runner(primal_dual(example), io, io, period=0.5, u0=U0,
                        clock=online.SimulatedClock(), log=tmp_path / "log").run(20)
    df = online.read_log(tmp_path / "log")
    ticks = df[df["event"] != "end"]
    assert list(ticks["tick"]) == list(range(21))
    assert list(ticks["event"]) == ["step"] * 20 + ["final"]
    np.testing.assert_array_equal(ticks[["u_applied:u[0]", "u_applied:u[1]"]].to_numpy()[:20], res.u[1:])
    np.testing.assert_array_equal(ticks["y:y[0]"].to_numpy(), res.y[:, 0])
    np.testing.assert_array_equal(ticks["residual"].to_numpy()[:20], res.residual)
    np.testing.assert_array_equal(ticks[["mu:0", "mu:1"]].to_numpy()[:20], res.output_multipliers)
    np.testing.assert_array_equal(ticks[["dual:0", "dual:1"]].to_numpy()[:20], res.output_multipliers)
    meta = df.attrs["meta"][0]
    assert meta["controller"] == "primal-dual" and meta["period"] == 0.5
    assert meta["output_lower"] == [0.0] and meta["output_upper"] == [1.0]
    assert df.iloc[-1]["status"] == "max_steps" and df.attrs["truncated"] == []


def test_a_cut_off_log_reads_up_to_its_last_complete_tick(tmp_path):
    example = ex.make()
    io = online.PlantIO(example.plant)
    online.Runner(primal_dual(example), io, io, period=1.0, u0=U0, clock=online.SimulatedClock(),
                  log=tmp_path / "log").run(10)
    seg = tmp_path / "log" / "segment-0000.arrows"
    data = seg.read_bytes()
    whole = online.read_log(seg)
    # cut inside every one of the last few batches: each time the ticks before it stand
    for cut in (len(data) - 9, len(data) - 300, len(data) // 2):
        seg.write_bytes(data[:cut])
        df = online.read_log(tmp_path / "log")
        assert df.attrs["truncated"] == [0]
        n = len(df)
        assert 0 < n < len(whole)
        assert list(df["tick"]) == list(whole["tick"][:n])
        np.testing.assert_array_equal(df["y:y[0]"].to_numpy(), whole["y:y[0]"].to_numpy()[:n])
    seg.write_bytes(data[:20])  # killed before its schema was complete
    assert len(online.read_log(tmp_path / "log")) == 0


def test_to_parquet_round_trip(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    example = ex.make()
    io = online.PlantIO(example.plant)
    online.Runner(primal_dual(example), io, io, period=1.0, u0=U0, clock=online.SimulatedClock(),
                  log=tmp_path / "log").run(5)
    path = online.to_parquet(tmp_path / "log", tmp_path / "run.parquet")
    table = pq.read_table(path)
    df = online.read_log(tmp_path / "log")
    assert table.num_rows == len(df)
    np.testing.assert_array_equal(table.column("y:y[0]").to_numpy(), df["y:y[0]"].to_numpy())


def test_read_log_names_a_missing_log(tmp_path):
    with pytest.raises(InvalidArgumentError, match="does not exist"):
        online.read_log(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InvalidArgumentError, match="no segment"):
        online.read_log(tmp_path / "empty")


CHILD = """
import numpy as np, feedbackopt as fo
from feedbackopt import online
from feedbackopt.examples import haberle2021 as ex
e = ex.make()
ctrl = fo.PrimalDual(e.problem, 0.1, dual_step_size=0.5)
io = online.PlantIO(e.plant)
online.Runner(ctrl, io, io, period=0.01, u0=[0.9, -0.9], log={log!r}).run(100000)
"""


@pytest.mark.slow  # a real browser or a child process: seconds on a busy machine
def test_sigkill_mid_run_then_resume_has_every_tick_once(tmp_path):
    """A runner process killed with SIGKILL mid-run, resumed: the joined log is the whole run,
    every tick exactly once, and the run is the uninterrupted one (input and duals restored)."""
    log = tmp_path / "log"
    script = tmp_path / "child.py"
    script.write_text(textwrap.dedent(CHILD.format(log=str(log))))
    child = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
    seg = log / "segment-0000.arrows"
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline:
            if seg.exists() and len(online.read_log(log)) >= 40:
                break
            assert child.poll() is None, child.stderr.read().decode() if child.stderr else ""
            time.sleep(0.05)
        child.send_signal(signal.SIGKILL)
    finally:
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL
    first = online.read_log(log)
    assert first.attrs["truncated"] == [0] and "end" not in set(first["event"])
    k = int(first["tick"].max()) + 1
    assert k >= 40

    example = ex.make()
    point = online.resume_point(log)
    assert point["next_tick"] == k and point["status"] is None
    assert point["dual"] is not None and point["dual"].shape == (2,) and np.any(point["dual"] > 0)
    io = online.PlantIO(example.plant)
    total = k + 30
    runner = online.resume(log, primal_dual(example), io, io, clock=online.SimulatedClock())
    res = runner.run(total - k)
    assert res.status == "max_steps"
    joined = online.read_log(log)
    ticks = joined[joined["event"] != "end"]
    assert sorted(ticks["tick"]) == list(range(total + 1))  # every tick exactly once
    assert ticks["tick"].is_unique
    assert list(joined["segment"].unique()) == [0, 1]
    # the joined run is the uninterrupted one: simulate with the same controller
    ref = fo.simulate(example.plant, primal_dual(example), U0, total, tol=0)
    assert ref.n_steps == total
    steps = ticks[ticks["event"] == "step"]
    u_applied = steps[["u_applied:u[0]", "u_applied:u[1]"]].to_numpy()
    np.testing.assert_allclose(u_applied, ref.u[1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(steps[["dual:0", "dual:1"]].to_numpy(), ref.output_multipliers,
                               rtol=0, atol=1e-12)


def test_resume_without_duals_would_differ(tmp_path):
    """The dual restore matters: a fresh mu gives another run (so the test above can fail)."""
    example = ex.make()
    io = online.PlantIO(example.plant)
    log = tmp_path / "log"
    online.Runner(primal_dual(example), io, io, period=1.0, u0=U0, clock=online.SimulatedClock(),
                  log=log).run(30)
    point = online.resume_point(log)
    assert point["status"] == "max_steps" and np.any(point["dual"] > 0)
    io2 = online.PlantIO(example.plant)
    resumed = online.resume(log, primal_dual(example), io2, io2, clock=online.SimulatedClock()).run(6)
    io3 = online.PlantIO(example.plant)
    fresh = online.Runner(primal_dual(example), io3, io3, period=1.0, u0=point["u"],
                          clock=online.SimulatedClock()).run(6)
    assert np.abs(resumed.u - fresh.u).max() > 1e-6
    ref = fo.simulate(example.plant, primal_dual(example), U0, 30 + 6, tol=0)
    assert ref.n_steps == 36
    np.testing.assert_allclose(resumed.u, ref.u[30:], rtol=0, atol=1e-12)


def test_resume_refuses_what_comes_from_the_log(tmp_path):
    example = ex.make()
    io = online.PlantIO(example.plant)
    log = tmp_path / "log"
    online.Runner(primal_dual(example), io, io, period=1.0, u0=U0, clock=online.SimulatedClock(),
                  log=log).run(2)
    with pytest.raises(InvalidArgumentError, match="u0"):
        online.resume(log, primal_dual(example), io, io, u0=U0)
    with pytest.raises(InvalidArgumentError, match="dual variable"):
        online.resume(log, fo.ProjectedGradient(example.problem, 0.1), io, io,
                      clock=online.SimulatedClock()).run(1)
    assert os.path.isdir(log)


def test_plot_log_draws_the_logged_run(tmp_path):
    pytest.importorskip("matplotlib")
    example = ex.make()
    io = online.PlantIO(example.plant)

    class Wild:
        reads = 0

        def read(self):
            Wild.reads += 1
            y = io.read()
            return y * 0 + 1e3 if Wild.reads == 4 else y

    online.Runner(fo.ProjectedGradient(example.problem, 0.1, sensitivity=ex.jacobian), Wild(), io,
                  period=1.0, u0=U0, clock=online.SimulatedClock(), log=tmp_path / "log",
                  output_bounds=(-10, 10)).run(8)
    fig = online.plot_log(tmp_path / "log", title="t")
    top, mid, bottom = fig.axes
    df = online.read_log(tmp_path / "log")
    ticks = df[df["event"] != "end"]
    y = top.lines[0].get_ydata().astype(float)
    want = ticks["y:y[0]"].to_numpy().copy()
    want[3] = np.nan  # the rejected reading is not drawn
    np.testing.assert_array_equal(y, want)
    assert [line.get_linestyle() for line in top.lines[1:3]] == ["--", "--"]  # the limits 0 and 1
    assert {t.get_text() for t in top.get_legend().get_texts()} >= {"out_of_bounds (1)"}
    assert len(mid.lines) == 4 and bottom.get_yscale() == "log"


def test_a_new_run_refuses_a_log_that_holds_one(tmp_path):
    example = ex.make()
    io = online.PlantIO(example.plant)
    log = tmp_path / "log"
    online.Runner(primal_dual(example), io, io, period=1.0, u0=U0, clock=online.SimulatedClock(),
                  log=log).run(2)
    with pytest.raises(InvalidArgumentError, match="already holds a run"):
        online.Runner(primal_dual(example), io, io, period=1.0, u0=U0, log=log)
    assert len(online.read_log(log)) == 4  # untouched: 3 ticks and the end row


def _same(tail, path, since=0):
    import pandas as pd

    full = online.read_log(path)
    part = tail.frame(since)
    pd.testing.assert_frame_equal(part, full.iloc[since:].reset_index(drop=True))
    assert part.attrs == full.attrs


def test_the_incremental_reader_reads_only_what_was_appended_and_equals_a_full_read(tmp_path):
    from feedbackopt.online.log import LogTail

    example = ex.make()
    io = online.PlantIO(example.plant)
    path = tmp_path / "log"
    tail = LogTail(path)
    assert tail.poll() == 0 and tail.n_segments == 0  # no log yet
    seen = []

    def check(j, u, y, info):  # mid-run: the segment is open and growing
        seen.append(tail.poll())
        _same(tail, path)
        _same(tail, path, since=max(0, tail.n_rows - 2))
        assert tail.truncated == [0] and tail.status == "running"
        return False

    online.Runner(primal_dual(example), io, io, period=0.5, u0=U0, clock=online.SimulatedClock(),
                  log=path, callback=check).run(6)
    assert seen == [0, 1, 1, 1, 1, 1]  # each poll read exactly the one tick appended since
    assert tail.poll() == 3  # the last step, the final tick and the end row
    _same(tail, path)
    assert tail.truncated == [] and tail.status == "max_steps"
    assert tail.poll() == 0  # nothing new, nothing read
    seg = path / "segment-0000.arrows"
    assert tail._segments[0].offset == seg.stat().st_size - 8  # up to the end-of-stream marker
    # a resume appends a segment: picked up, the frame still equals a full read
    runner = online.resume(path, primal_dual(example), io, io, clock=online.SimulatedClock())
    runner.run(3)
    assert tail.poll() == 5 and tail.n_segments == 2
    _same(tail, path)
    _same(tail, path, since=7)
    faults = online.read_log(path).filter(like="fault:").sum()
    assert tail.faults == {k.split(":", 1)[1]: int(v) for k, v in faults.items()}


def test_the_incremental_reader_waits_for_a_batch_still_being_written(tmp_path):
    from feedbackopt.online.log import LogTail

    example = ex.make()
    io = online.PlantIO(example.plant)
    online.Runner(primal_dual(example), io, io, period=0.5, u0=U0, clock=online.SimulatedClock(),
                  log=tmp_path / "whole").run(4)
    whole = (tmp_path / "whole" / "segment-0000.arrows").read_bytes()
    cut = tmp_path / "cut"
    cut.mkdir()
    seg = cut / "segment-0000.arrows"
    tail = LogTail(cut)
    for size in (0, 300, len(whole) // 2, len(whole) - 9, len(whole)):  # the file as it grows
        seg.write_bytes(whole[:size])
        tail.poll()
        _same(tail, cut)
    assert tail.n_rows == 6 and tail.truncated == []


def test_the_incremental_reader_starts_again_when_the_log_is_replaced(tmp_path):
    import shutil

    from feedbackopt.online.log import LogTail

    example = ex.make()
    path = tmp_path / "log"
    for n_steps in (6, 3):  # a run, then another run in a fresh directory of the same name
        shutil.rmtree(path, ignore_errors=True)
        io = online.PlantIO(example.plant)
        online.Runner(primal_dual(example), io, io, period=0.5, u0=U0,
                      clock=online.SimulatedClock(), log=path).run(n_steps)
        if n_steps == 6:
            tail = LogTail(path)
        tail.poll()
        _same(tail, path)
    assert tail.n_rows == 5
