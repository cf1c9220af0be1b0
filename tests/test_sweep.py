"""Sweeps give the same table serially, on processes and on Dask."""

from __future__ import annotations

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt.examples import haberle2021

GRID = fo.parameter_grid(method=["primal-dual"], step_size=[0.01], dual_step_size=[0.1, 5.0],
                         augmentation=[1.0, 1000.0], n_steps=[3000])


def _compare(a: fo.SweepResult, b: fo.SweepResult) -> None:
    for ra, rb in zip(a.rows, b.rows, strict=True):
        assert ra["status"] == rb["status"]
        assert ra["n_steps"] == rb["n_steps"]
        np.testing.assert_allclose(ra["u_final"], rb["u_final"], atol=0)


def test_parameter_grid() -> None:
    assert len(GRID) == 4
    assert GRID[1] == {"method": "primal-dual", "step_size": 0.01, "dual_step_size": 0.1,
                       "augmentation": 1000.0, "n_steps": 3000}
    with pytest.raises(TypeError, match="axis 'rho' must be a sequence"):
        fo.parameter_grid(rho=1.0)


def test_serial_sweep_matches_direct_runs() -> None:
    res = fo.sweep(haberle2021.run, GRID, keep_results=True)
    df = res.to_pandas()
    # the saddle-point runs with rho = 1000 bounce between corners of U: a limit cycle, named early
    assert list(df["status"]) == ["converged", "oscillating", "max_steps", "oscillating"]
    direct = haberle2021.run(**GRID[0])
    np.testing.assert_allclose(res.results[0].u, direct.u)
    assert df.loc[0, "u_final"] == pytest.approx((-0.5, 1.0), abs=1e-6)


def test_errors_become_rows() -> None:
    res = fo.sweep(haberle2021.run, [{"method": "newton"}, {"step_size": 0.1}])
    assert res.n_failed == 1
    assert res.rows[0]["status"] == "error" and "unknown controller 'newton'" in res.rows[0]["message"]
    assert res.rows[1]["status"] == "converged"


def test_process_and_dask_backends_agree() -> None:
    serial = fo.sweep(haberle2021.run, GRID)
    _compare(serial, fo.sweep(haberle2021.run, GRID, backend="processes", n_workers=2))
    pytest.importorskip("dask")
    _compare(serial, fo.sweep(haberle2021.run, GRID, backend="dask"))
    distributed = pytest.importorskip("distributed")
    with distributed.Client(processes=False, n_workers=1, threads_per_worker=2,
                            dashboard_address=None) as client:
        _compare(serial, fo.sweep(haberle2021.run, GRID, backend="dask", client=client))


def crashing_run(step_size: float, crash: int = 0) -> fo.Result:
    """The paper's example, or (crash != 0) a run that kills its worker with that exit code."""
    import os

    if crash:
        os._exit(crash)
    return haberle2021.run(step_size=step_size, n_steps=40)


def test_a_run_that_kills_its_worker_is_found_and_the_others_complete() -> None:
    """os._exit breaks a process pool: the lost runs run again, each alone; the culprit is
    'crashed' with its exit code, the 7 others give the serial sweep's rows."""
    params = [{"step_size": a} for a in (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4)]
    params[2] = {"step_size": 0.15, "crash": 7}
    res = fo.sweep(crashing_run, params, backend="processes", n_workers=2, keep_results=True)
    statuses = [r["status"] for r in res.rows]
    assert statuses[2] == "crashed" and res.rows[2]["exit_code"] == 7
    assert "exit code 7" in res.rows[2]["message"]
    assert res.n_failed == 1 and res.results[2] is None
    others = [p for i, p in enumerate(params) if i != 2]
    serial = fo.sweep(crashing_run, others)
    done = [r for i, r in enumerate(res.rows) if i != 2]
    for a, b in zip(done, serial.rows, strict=True):
        assert a["status"] == b["status"] != "error"
        np.testing.assert_array_equal(a["u_final"], b["u_final"])
    assert all(isinstance(r, fo.Result) for i, r in enumerate(res.results) if i != 2)
