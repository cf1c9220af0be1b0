"""Parameter sweeps: many closed-loop runs, serially, on local processes, or on a Dask cluster.

A sweep calls ``run(**params) -> Result`` for every parameter set and collects one
row per run (the parameters, the status, the final input and cost, the largest
transient violation, ...). A run that raises is recorded with status "error" and
its message: nothing is silently lost.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from ._validation import check_callable
from .errors import InvalidArgumentError, InvalidTypeError
from .simulate import Result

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
    """One row describing a run: status, steps, final input and cost, violations."""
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


def _call(run: Callable[..., Result], params: Mapping[str, Any], keep: bool) -> tuple[dict, Any]:
    try:
        result = run(**params)
    except Exception as exc:  # noqa: BLE001 - recorded as a row, the sweep goes on
        return {"status": "error", "message": f"{type(exc).__name__}: {exc}"}, None
    if not isinstance(result, Result):
        return {"status": "error",
                "message": f"run returned {type(result).__name__}, expected a Result"}, None
    return summarize(result), (result if keep else None)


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
        """Runs that raised."""
        return sum(r["status"] == "error" for r in self.rows)


def sweep(
    run: Callable[..., Result],
    params: Sequence[Mapping[str, Any]],
    *,
    backend: Backend | Executor = "serial",
    n_workers: int | None = None,
    client: Any = None,
    keep_results: bool = False,
    progress: bool = False,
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

    Returns
    -------
    SweepResult
    """
    check_callable(run, "run")
    plist = [dict(p) for p in params]
    if isinstance(backend, Executor):
        futures = [backend.submit(_call, run, p, keep_results) for p in plist]
        outs = [f.result() for f in _progress(futures, progress, len(plist))]
    elif backend == "serial":
        outs = [_call(run, p, keep_results) for p in _progress(plist, progress, len(plist))]
    elif backend == "processes":
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=n_workers) as pool:
            futures = [pool.submit(_call, run, p, keep_results) for p in plist]
            outs = [f.result() for f in _progress(futures, progress, len(plist))]
    elif backend == "dask":
        from .errors import require_module

        dask = require_module("dask", "cluster")
        if client is not None:
            futures = client.map(_call, [run] * len(plist), plist, [keep_results] * len(plist),
                                 pure=False)
            outs = client.gather(futures)
        else:
            tasks = [dask.delayed(_call)(run, p, keep_results) for p in plist]  # type: ignore[attr-defined]
            outs = list(dask.compute(*tasks, scheduler="processes"))  # type: ignore[attr-defined]
    else:
        raise InvalidArgumentError(
            f"backend must be 'serial', 'processes', 'dask' or an Executor, got {backend!r}"
        )
    rows = [o[0] for o in outs]
    failed = sum(r["status"] == "error" for r in rows)
    if failed:
        logger.warning("sweep: %d of %d runs raised; see the 'message' column", failed, len(rows))
    return SweepResult(plist, rows, [o[1] for o in outs] if keep_results else [])


def _progress(items: Sequence[Any], enabled: bool, total: int) -> Any:
    if not enabled:
        return items
    from tqdm.auto import tqdm

    return tqdm(items, total=total, leave=False)
