"""Parameter sweeps: many closed-loop runs, serially, on local processes, or on a Dask cluster.

A sweep calls ``run(**params) -> Result`` for every parameter set and collects one
row per run (the parameters, the status, the final input and cost, the largest
transient violation, ...). A run that raises is recorded with status "error" and
its message: nothing is silently lost.
"""

from __future__ import annotations

import itertools
import logging
import pickle
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from ._threads import check_blas_threads, limit_blas_threads
from ._validation import check_callable, check_int
from .errors import InvalidArgumentError, InvalidTypeError
from .result import Result

if TYPE_CHECKING:
    import pandas as pd

logger = logging.getLogger(__name__)

__all__ = ["SweepResult", "parameter_grid", "summarize", "sweep"]

Backend = Literal["serial", "processes", "dask"]


def parameter_grid(**axes: Sequence[Any]) -> list[dict[str, Any]]:
    """The Cartesian product of the given axes as a list of parameter dicts.

    Parameters
    ----------
    **axes : sequence
        One sequence of values per parameter name.

    Returns
    -------
    list of dict
        One dict per combination, the last axis varying fastest.

    Examples
    --------
    >>> parameter_grid(gamma=[0.1, 5.0], rho=[1.0])
    [{'gamma': 0.1, 'rho': 1.0}, {'gamma': 5.0, 'rho': 1.0}]
    """
    names = list(axes)
    for name, values in axes.items():
        if isinstance(values, (str, bytes)) or not isinstance(values, Sequence | np.ndarray):
            raise InvalidTypeError(f"axis {name!r} must be a sequence of values, got {values!r}")
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*axes.values())]


def summarize(result: Result) -> dict[str, Any]:
    """One row describing a run: status, steps, final input and cost, violations.

    Parameters
    ----------
    result : Result
        A run of :func:`feedbackopt.simulate`.

    Returns
    -------
    dict
        ``status``, ``n_steps``, ``converged``, ``u_final``, ``cost_final``,
        ``violation_final``, ``max_transient_violation``, ``lemma3_holds`` (Lemma 4's bound
        held), ``n_relaxed`` and ``message``.
    """
    return {
        "status": result.status,
        "n_steps": result.n_steps,
        "converged": result.converged,
        "u_final": tuple(float(v) for v in result.u_final),
        "cost_final": float(result.cost[-1]),
        "violation_final": float(result.violation[-1]),
        "max_transient_violation": result.max_transient_violation,
        "lemma3_holds": result.lemma3_holds,
        "n_relaxed": int(result.relaxed.sum()),
        "message": result.message,
    }


def _call(run: Callable[..., Result], params: Mapping[str, Any], keep: bool,
          blas_threads: int | None = 1, transport: bool = False) -> tuple[dict, Any]:
    """One run, its summary row and (when kept) its Result; never raises for the run's faults.

    With ``transport`` the Result travels pickled by this function, so that one that cannot
    be pickled loses only itself (the row is kept and says so), not the sweep.
    """
    try:
        with limit_blas_threads(blas_threads):
            result = run(**params)
    except Exception as exc:  # noqa: BLE001 - recorded as a row, the sweep goes on
        return {"status": "error", "message": f"{type(exc).__name__}: {exc}"}, None
    if not isinstance(result, Result):
        return {"status": "error",
                "message": f"run returned {type(result).__name__}, expected a Result"}, None
    row = summarize(result)
    if not keep:
        return row, None
    if not transport:
        return row, result
    try:
        return row, pickle.dumps(result)
    except Exception as exc:  # noqa: BLE001 - the row survives, the full result cannot travel
        row["message"] += (f" [full Result not kept: it cannot be pickled "
                           f"({type(exc).__name__}: {exc})]")
        return row, None


def _lost(exc: BaseException) -> tuple[dict, Any]:
    """The row of a run whose worker never returned (it died, or its answer did not arrive)."""
    return {"status": "error",
            "message": f"lost: the worker did not return this run ({type(exc).__name__}: {exc})"}, None


def _gather(futures: Sequence[Any], progress: bool) -> list[tuple[dict, Any]]:
    """Each future's answer in order; a future that fails gives a 'lost' row, the others stay."""
    outs = []
    for fut in _progress(futures, progress, len(futures)):
        try:
            outs.append(fut.result())
        except Exception as exc:  # noqa: BLE001 - BrokenProcessPool, a pickling error, ...
            outs.append(_lost(exc))
    return outs


@dataclass
class SweepResult:
    """What a sweep produced.

    Attributes
    ----------
    params : list of dict
        The parameter sets, in order.
    rows : list of dict
        :func:`summarize` of each run (status "error" with the message if it raised).
    results : list of Result or None
        The full results, when ``keep_results=True``.
    """

    params: list[dict[str, Any]]
    rows: list[dict[str, Any]]
    results: list[Result | None] = field(default_factory=list, repr=False)

    def to_pandas(self) -> pd.DataFrame:
        """One row per run: the parameters, then the summary columns."""
        import pandas as pd

        return pd.DataFrame([{**p, **r} for p, r in zip(self.params, self.rows, strict=True)])

    @property
    def n_failed(self) -> int:
        """Runs that raised, were lost (status "error") or killed their worker ("crashed")."""
        return sum(r["status"] in ("error", "crashed") for r in self.rows)


def sweep(
    run: Callable[..., Result],
    params: Sequence[Mapping[str, Any]],
    *,
    backend: Backend | Executor = "serial",
    n_workers: int | None = None,
    client: Any = None,
    keep_results: bool = False,
    progress: bool = False,
    blas_threads: int | None = 1,
) -> SweepResult:
    """Run ``run(**p)`` for every ``p`` in ``params`` and collect the results.

    Parameters
    ----------
    run : callable
        ``run(**params) -> Result``. For the "processes" and "dask" backends it must
        be picklable (a module-level function), e.g.
        :func:`feedbackopt.examples.haberle2021.run`.
    params : sequence of dict
        The parameter sets (see :func:`parameter_grid`).
    backend : {"serial", "processes", "dask"} or concurrent.futures.Executor
        Where the runs execute: in this process, on a local process pool, on Dask
        (a ``distributed.Client`` if ``client`` is given, e.g. one connected to a
        cluster, else Dask's local process scheduler), or on any executor you pass.
    n_workers : int, optional
        Size of the local process pool.
    client : distributed.Client, optional
        The Dask client to submit to (for ``backend="dask"``).
    keep_results : bool
        Also return each full :class:`~feedbackopt.Result` (they travel back from the workers).
    progress : bool
        Show a progress bar (serial and executor backends).
    blas_threads : int or None
        BLAS (and OpenMP) threads each run may use (threadpoolctl, restored afterwards): with the
        default 1, parallel workers do not oversubscribe the cores. None leaves them alone.

    Returns
    -------
    SweepResult
        One row per parameter set, in order. A run that raised has status "error" and its
        message. On the "processes" backend a run that kills its worker (``os._exit``, a
        crash in native code) breaks the pool: the runs it took down with it are run again,
        each in a process of its own, and the culprit is marked status "crashed" with the
        worker's ``exit_code``; every other run completes. On the other backends a run whose
        worker died (or whose answer could not travel back) is marked status "error",
        message "lost: ..."; every completed row is kept. With
        ``keep_results``, a Result that cannot be pickled is None and its row says why.

    Raises
    ------
    InvalidTypeError
        If ``run`` is not callable, not picklable for a process backend, or a parameter set
        is not a mapping.
    InvalidArgumentError
        For an unknown backend or ``n_workers`` < 1.
    """
    check_callable(run, "run")
    plist = _check_params(params)
    threads = check_blas_threads(blas_threads)
    if n_workers is not None:
        check_int(n_workers, "n_workers")
    if not isinstance(backend, Executor) and backend not in ("serial", "processes", "dask"):
        raise InvalidArgumentError(
            f"backend must be 'serial', 'processes', 'dask' or an Executor, got {backend!r}"
        )
    # results travel pickled from other processes (not from threads in this one)
    remote = not isinstance(backend, ThreadPoolExecutor) and backend != "serial"
    if remote:
        _check_picklable(run, backend)
    args = (keep_results, threads, remote)
    if isinstance(backend, Executor):
        outs = _gather([backend.submit(_call, run, p, *args) for p in plist], progress)
    elif backend == "serial":
        outs = [_call(run, p, keep_results, threads)
                for p in _progress(plist, progress, len(plist))]
    elif backend == "processes":
        outs = _process_pool(run, plist, args, n_workers, progress)
    else:
        outs = _dask(run, plist, args, client)
    outs = [_unpack(o, remote) for o in outs]
    rows = [o[0] for o in outs]
    failed = sum(r["status"] in ("error", "crashed") for r in rows)
    if failed:
        logger.warning("sweep: %d of %d runs raised or were lost; see the 'message' column",
                       failed, len(rows))
    return SweepResult(plist, rows, [o[1] for o in outs] if keep_results else [])


def _check_params(params: Any) -> list[dict[str, Any]]:
    if isinstance(params, Mapping | str | bytes) or not isinstance(params, Iterable):
        raise InvalidTypeError(
            f"params must be a sequence of dicts (e.g. parameter_grid(...)), got "
            f"{type(params).__name__}"
        )
    plist = []
    for i, p in enumerate(params):
        if not isinstance(p, Mapping):
            raise InvalidTypeError(
                f"params[{i}] must be a dict of parameter names to values, got "
                f"{type(p).__name__} {p!r}"
            )
        bad = [k for k in p if not isinstance(k, str)]
        if bad:
            raise InvalidTypeError(f"params[{i}] has keys that are not names: {bad!r}")
        plist.append(dict(p))
    return plist


def _check_picklable(run: Callable[..., Result], backend: Any) -> None:
    where = backend if isinstance(backend, str) else type(backend).__name__
    try:
        pickle.dumps(run)
    except Exception as exc:  # noqa: BLE001 - reported as an argument error
        name = getattr(run, "__qualname__", type(run).__name__)
        raise InvalidTypeError(
            f"run must be picklable for backend={where!r} (a module-level function, not a "
            f"lambda or local function); {name} is not: {type(exc).__name__}: {exc}"
        ) from exc


def _unpack(out: tuple[dict, Any], remote: bool) -> tuple[dict, Any]:
    row, payload = out
    if remote and isinstance(payload, bytes):
        try:
            return row, pickle.loads(payload)  # noqa: S301 - our own workers' answer
        except Exception as exc:  # noqa: BLE001 - keep the row
            row = {**row, "message": row.get("message", "") + f" [full Result not kept: "
                   f"{type(exc).__name__}: {exc}]"}
            return row, None
    return row, payload


def _dask(run: Callable[..., Result], plist: list[dict[str, Any]], args: tuple[Any, ...],
          client: Any) -> list[tuple[dict, Any]]:
    from .errors import require_module

    dask = require_module("dask", "cluster")
    if client is not None:
        futures = client.map(_call, [run] * len(plist), plist, *[[a] * len(plist) for a in args],
                             pure=False)
        return _gather(futures, False)
    tasks = [dask.delayed(_call)(run, p, *args) for p in plist]  # type: ignore[attr-defined]
    try:
        return list(dask.compute(*tasks, scheduler="processes"))  # type: ignore[attr-defined]
    except Exception as exc:  # noqa: BLE001 - a worker died: the batch's answers are gone
        logger.warning("sweep: dask's process scheduler failed (%s: %s); running each task on "
                       "its own to keep the rows that complete", type(exc).__name__, exc)
    outs = []
    for task in tasks:
        try:
            outs.append(dask.compute(task, scheduler="processes")[0])  # type: ignore[attr-defined]
        except Exception as exc:  # noqa: BLE001 - this run is lost, the others stay
            outs.append(_lost(exc))
    return outs


def _process_pool(run: Callable[..., Result], plist: list[dict[str, Any]], args: tuple[Any, ...],
                  n_workers: int | None, progress: bool) -> list[tuple[dict, Any]]:
    """The runs on a local process pool; the runs a broken pool lost, each in its own process.

    A run that kills its worker breaks the whole pool (``BrokenProcessPool`` for every run
    not finished). Those runs are run again, up to ``n_workers`` at a time, each alone in a
    fresh process: the others complete, and the one whose process dies is the culprit,
    recorded with the process's exit code.
    """
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    outs: list[tuple[dict, Any] | None] = [None] * len(plist)
    lost: list[int] = []
    with ProcessPoolExecutor(max_workers=n_workers) as pool:
        futures = [pool.submit(_call, run, p, *args) for p in plist]
        for i, fut in enumerate(_progress(futures, progress, len(futures))):
            try:
                outs[i] = fut.result()
            except BrokenProcessPool:
                lost.append(i)
            except Exception as exc:  # noqa: BLE001 - e.g. an answer that cannot travel back
                outs[i] = _lost(exc)
    if lost:
        logger.warning("sweep: a run killed its worker and broke the process pool; running the "
                       "%d runs it lost again, each in a process of its own", len(lost))
        for i, out in _isolated(run, plist, lost, args, n_workers).items():
            outs[i] = out
    return [o if o is not None else _lost(RuntimeError("no answer")) for o in outs]


def _run_and_send(conn: Any, run: Callable[..., Result], params: dict[str, Any],
                  args: tuple[Any, ...]) -> None:
    """A process of its own: one run, its answer sent back through ``conn``."""
    try:
        conn.send(_call(run, params, *args))
    finally:
        conn.close()


def _isolated(run: Callable[..., Result], plist: list[dict[str, Any]], indices: list[int],
              args: tuple[Any, ...], n_workers: int | None) -> dict[int, tuple[dict, Any]]:
    """Each run of ``indices`` alone in a fresh process (``n_workers`` at a time).

    A process that ends without an answer is the run's crash: status "crashed", with its
    exit code (negative: killed by that signal).
    """
    import multiprocessing
    import os
    from multiprocessing.connection import wait

    ctx = multiprocessing.get_context()
    limit = n_workers or os.cpu_count() or 1
    queue = list(indices)
    running: dict[Any, tuple[int, Any]] = {}
    outs: dict[int, tuple[dict, Any]] = {}
    while queue or running:
        while queue and len(running) < limit:
            i = queue.pop(0)
            recv, send = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_run_and_send, args=(send, run, plist[i], args), daemon=True)
            proc.start()
            send.close()  # the child holds the sending end: EOF here when it dies
            running[recv] = (i, proc)
        for ready in wait(list(running)):
            conn: Any = ready
            i, proc = running.pop(conn)
            try:
                outs[i] = conn.recv()
            except EOFError:  # it died without an answer: the culprit
                proc.join()
                outs[i] = _crashed(proc.exitcode)
            conn.close()
            proc.join()
    return outs


def _crashed(code: int | None) -> tuple[dict, Any]:
    """The row of a run that killed its process (run alone, so it is the culprit)."""
    how = (f"killed by signal {-code}" if code is not None and code < 0
           else f"exit code {code}")
    logger.warning("sweep: a run killed its worker process (%s); marked 'crashed'", how)
    return {"status": "crashed", "exit_code": code,
            "message": f"the run killed its worker process ({how}); run alone to find it, "
                       "the other runs completed"}, None


def _progress(items: Sequence[Any], enabled: bool, total: int) -> Any:
    if not enabled:
        return items
    from tqdm.auto import tqdm

    return tqdm(items, total=total, leave=False, disable=None)  # None: on a terminal only
