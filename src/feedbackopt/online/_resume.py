"""Resume a run from its log: the last applied input, the tick count and the dual variables."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from ..controllers.base import Controller
from ..errors import InvalidArgumentError
from .clocks import Clock
from .log import read_log
from .runner import Runner

__all__ = ["resume", "resume_point"]


def resume_point(log: str | os.PathLike[str]) -> dict[str, Any]:
    """Where a logged run stands: what :func:`resume` starts from.

    Parameters
    ----------
    log : path-like
        A log directory written by :class:`~feedbackopt.online.Runner`.

    Returns
    -------
    dict
        ``u`` (the input in effect after the last logged tick), ``next_tick``, ``time`` (of
        the last tick), ``dual`` (the controller's dual variable after its last logged step,
        or None), ``period``, ``meta`` (the last segment's run description) and ``status``
        (of the last segment's end row, or None for a run that was killed).

    Raises
    ------
    InvalidArgumentError
        If the log has no tick to resume from.
    """
    df = read_log(log)
    metas = df.attrs["meta"]
    ticks = df[df["event"] != "end"] if len(df) else df
    if not len(ticks):
        raise InvalidArgumentError(f"log {str(log)!r} has no tick to resume from")
    meta = metas[-1] or metas[0]
    inputs = [f"u:{s}" for s in meta["input_labels"]]
    applied = [f"u_applied:{s}" for s in meta["input_labels"]]
    last = ticks.iloc[-1]
    u = last[applied].to_numpy(dtype=np.float64)
    if last["event"] != "step" or not np.isfinite(u).all():
        u = last[inputs].to_numpy(dtype=np.float64)
    dual = None
    if meta.get("n_dual"):
        steps = ticks[ticks["event"] == "step"]
        if len(steps):
            cols = [f"dual:{i}" for i in range(int(meta["n_dual"]))]
            dual = steps.iloc[-1][cols].to_numpy(dtype=np.float64)
    last_segment = df[df["segment"] == df["segment"].max()]
    ends = last_segment[last_segment["event"] == "end"]
    return {"u": u, "next_tick": int(ticks["tick"].max()) + 1, "time": float(last["time"]),
            "dual": dual, "period": float(meta["period"]), "meta": meta,
            "status": str(ends.iloc[-1]["status"]) if len(ends) else None}


def resume(log: str | os.PathLike[str], controller: Controller, source: Any, sink: Any, *,
           period: float | None = None, clock: Clock | None = None, **options: Any) -> Runner:
    """A :class:`~feedbackopt.online.Runner` that goes on where a logged run stopped.

    It starts from the last applied input, numbers its ticks after the log's last tick,
    restores the saddle-point scheme's dual variable (:class:`~feedbackopt.PrimalDual`'s mu)
    and appends a new segment to the same log, so that :func:`~feedbackopt.online.read_log`
    returns the whole run, every tick once. A run killed mid-tick (SIGKILL) resumes after its
    last completed tick. Learned sensitivity models and the last good values of the
    ``missing="hold"`` policy start afresh.

    Parameters
    ----------
    log : path-like
        The log directory of the run to resume.
    controller : Controller
        A controller for the same problem (it is reset, then its dual variable restored).
    source, sink
        As for :class:`~feedbackopt.online.Runner`.
    period : float, optional
        Seconds between ticks (default: the logged run's).
    clock : Clock, optional
        The clock; a :class:`~feedbackopt.online.SimulatedClock` behind the log's last time
        is moved to one period after it.
    **options
        Any other keyword of :class:`~feedbackopt.online.Runner` (not ``u0``, ``log`` or
        ``start_tick``, which come from the log).

    Returns
    -------
    Runner
        Call :meth:`~feedbackopt.online.Runner.run` on it.
    """
    for key in ("u0", "log", "start_tick"):
        if key in options:
            raise InvalidArgumentError(f"resume() takes {key} from the log; do not pass {key}=")
    point = resume_point(log)
    period = point["period"] if period is None else period
    if clock is not None and not getattr(clock, "real", True) and clock.now() < point["time"]:
        advance = getattr(clock, "advance", None)
        if callable(advance):
            advance(point["time"] + float(period) - clock.now())
    runner = Runner(controller, source, sink, period=period, u0=point["u"], clock=clock, log=log,
                    start_tick=point["next_tick"], **options)
    runner.dual_restore = point["dual"]
    return runner
