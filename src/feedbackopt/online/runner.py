"""The online runner: :func:`feedbackopt.simulate` with the world outside.

Every period the runner reads a measurement from a source, lets the controller step, writes
the set-point to a sink, logs the tick and waits for the next period on its clock. The
controllers, :class:`~feedbackopt.Result` and the statuses are :func:`~feedbackopt.simulate`'s;
what the world outside adds are faults (see :mod:`feedbackopt.online.faults`), each counted
and none raised out of the loop.
"""

from __future__ import annotations

import asyncio
import inspect
import math
import signal
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._text import plural, short_vector
from .._validation import as_vector, check_int, check_positive, worst_row
from .._watch import ProgressWatch, advice
from ..controllers.base import Controller, StepInfo
from ..errors import InvalidArgumentError, InvalidTypeError, MissingSensitivityError
from ..simulate import _call_back, _check_input, _controller_step, _observe, _RunEnd
from ._blocking import BlockingCall, StillRunning
from ._record import Record
from .clocks import Clock, WallClock
from .faults import MissingPolicy, Screen, check_applied
from .log import LogWriter, log_segments
from .protocols import PlantIO, is_async_source, labels_of
from .result import FAULTS, OnlineResult

FloatArray = NDArray[np.float64]
Callback = Callable[[int, FloatArray, FloatArray, StepInfo], Any]
StopLike = Callable[[], bool] | threading.Event | asyncio.Event | None

__all__ = ["Runner"]


class _Names:
    """What ``controller.bind`` and the record read from a plant: names, no jacobian."""

    jacobian = None

    def __init__(self, input_names: list[str], output_names: list[str]) -> None:
        self.input_names, self.output_names = input_names, output_names


async def _call(fn: Callable[..., Any], *args: Any, timeout: float | None = None) -> Any:
    """Call a sync or async function; an awaitable result is awaited (cut off at timeout)."""
    out = fn(*args)
    if inspect.isawaitable(out):
        out = await (asyncio.wait_for(out, timeout) if timeout is not None else out)
    return out


def _stop_requested(stop: StopLike) -> bool:
    if stop is None:
        return False
    is_set = getattr(stop, "is_set", None)
    return bool(is_set() if callable(is_set) else stop())  # type: ignore[operator]


class Runner:
    """Run a controller online against a source of measurements and a sink for set-points.

    Each tick ``k`` (at ``t0 + k * period`` on the clock): read ``y_k`` from ``source``,
    screen it (timeout, physical bounds, missing entries), let the controller step
    ``u_{k+1} = controller(u_k, y_k)`` (eq. (6) of Häberle et al. 2021 for
    :class:`~feedbackopt.ProjectedGradient`), write ``u_{k+1}`` to ``sink``, continue from what
    the sink applied, and log the tick. A faulty tick holds the set-point.

    Parameters
    ----------
    controller : Controller
        Any feedbackopt controller; with ``sensitivity=None`` it uses the jacobian of the
        plant behind a :class:`~feedbackopt.online.PlantIO` (or of a source/sink with one).
    source : Source or AsyncSource
        ``read() -> y`` (n,), NaN where missing (see :mod:`feedbackopt.online.protocols`).
    sink : Sink or AsyncSink
        ``write(u) -> applied u or None``.
    period : float
        Seconds between ticks (> 0).
    u0 : array_like (p,)
        The input in effect at the start, in U (written to the sink first, see
        ``write_initial``).
    clock : Clock, optional
        :class:`~feedbackopt.online.WallClock` (default) or
        :class:`~feedbackopt.online.SimulatedClock`.
    log : path-like, optional
        A new log directory: every tick is written as it happens (see
        :mod:`feedbackopt.online.log`). A log that cannot be written ends the run with its
        ``OSError`` raised (nothing runs unlogged); a directory that already holds a run is
        refused (:func:`~feedbackopt.online.resume` appends to it).
    read_timeout : float, optional
        A measurement that arrives later than this after the tick began is ``late``: dropped,
        the set-point held. On a real clock an asyncio read is cancelled at the timeout, and a
        blocking read runs in a daemon thread and is given up at the timeout (no second read
        starts while it hangs; its late answer is dropped).
    missing : {"skip", "hold"}
        What a measurement with NaN entries does: skip the step, or use each entry's last
        good value if it is at most ``hold_periods`` periods old.
    hold_periods : int
        See ``missing`` (>= 1).
    output_bounds : (array_like, array_like), optional
        Physical bounds (lower, upper) of y, scalars or (n,): a measurement outside them
        (a broken sensor, not a constraint violation) is rejected with the reason.
    tol : float, optional
        End with status "converged" when a step's residual and the violation measured after
        it are below ``tol`` (None, the default: run on, as an online loop does).
    watch : bool
        End with status "oscillating" (a limit cycle of the applied input) or "stalled" (a
        held violation) as :func:`feedbackopt.simulate` does (its ``watch``); False (the
        default) runs on, beside a system that still needs set-points.
    callback : callable, optional
        ``callback(j, u_applied, y, step_info)`` after controller step j; True or
        ``StopIteration`` ends the run ("stopped"), another exception is "callback_error".
    max_faulty_ticks : int, optional
        End with status "plant_error" after this many faulty ticks in a row (None: never).
    write_initial : bool
        Write ``u0`` to the sink before the first tick (default True).
    handle_signals : bool
        Catch SIGINT and SIGTERM during :meth:`run` (main thread only): the run ends with
        status "interrupted" at the next tick boundary and the log is closed cleanly.
    clip_tol : float
        Relative gap between requested and applied input above which a write counts as
        ``clipped``.
    fsync : bool
        ``os.fsync`` the log after every tick.
    start_tick : int
        Index of the first tick (set by :func:`~feedbackopt.online.resume`).
    meta : dict, optional
        JSON-serializable data stored with the log's run description under ``"user"`` (the
        command line stores its configuration there, for ``feedbackopt online resume``).
    """

    def __init__(self, controller: Controller, source: Any, sink: Any, *, period: float,
                 u0: ArrayLike, clock: Clock | None = None, log: Any = None,
                 read_timeout: float | None = None, missing: MissingPolicy = "skip",
                 hold_periods: int = 1, output_bounds: tuple[ArrayLike, ArrayLike] | None = None,
                 tol: float | None = None, callback: Callback | None = None,
                 max_faulty_ticks: int | None = None, write_initial: bool = True,
                 handle_signals: bool = True, clip_tol: float = 1e-9, fsync: bool = False,
                 start_tick: int = 0, meta: dict[str, Any] | None = None,
                 watch: bool = False) -> None:
        if not isinstance(controller, Controller):
            raise InvalidTypeError(f"controller must be a feedbackopt controller, got "
                                   f"{type(controller).__name__}")
        if not callable(getattr(source, "read", None)):
            raise InvalidTypeError(f"source must have a read() method, got {type(source).__name__}")
        if not callable(getattr(sink, "write", None)):
            raise InvalidTypeError(f"sink must have a write(u) method, got {type(sink).__name__}")
        problem = controller.problem
        self.controller, self.source, self.sink = controller, source, sink
        self.p, self.n, self.l_rows = problem.n_inputs, problem.n_outputs, problem.n_output_constraints
        self.period = check_positive(period, "period")
        self.clock: Clock = WallClock() if clock is None else clock
        if not (callable(getattr(self.clock, "now", None)) and hasattr(self.clock, "sleep_until")):
            raise InvalidTypeError("clock must have now() and sleep_until(t), e.g. online.WallClock()")
        self.input_labels = labels_of(sink, self.p, "u", attr="input_labels" if hasattr(
            sink, "input_labels") else "labels")
        self.output_labels = labels_of(source, self.n, "y")
        u = as_vector(u0, "u0", size=self.p)
        if not problem.input_set.contains(u, tol=1e-9):
            worst = worst_row(problem.input_set, u, names=self.input_labels)
            raise InvalidArgumentError(f"u0 = {short_vector(u, 'inputs')} is not in the input set: "
                                       f"{worst}; start from a point of U")
        self.u0 = u
        self.log = log
        self.start_tick = check_int(start_tick, "start_tick", minimum=0)
        if log is not None and self.start_tick == 0 and Path(log).is_dir() and log_segments(log):
            raise InvalidArgumentError(f"log {str(log)!r} already holds a run: resume it with "
                                       "online.resume(log, ...) or give a new directory")
        self.read_timeout = (None if read_timeout is None
                             else check_positive(read_timeout, "read_timeout"))
        if missing not in ("skip", "hold"):
            raise InvalidArgumentError(f"missing must be 'skip' or 'hold', got {missing!r}")
        lower, upper = self._bounds(output_bounds)
        self._screen = Screen(self.output_labels, lower, upper, missing,
                              check_int(hold_periods, "hold_periods", minimum=1))
        self.tol = None if tol is None else check_positive(tol, "tol", allow_zero=True)
        if callback is not None and not callable(callback):
            raise InvalidTypeError(f"callback must be callable or None, got {type(callback).__name__}")
        self.callback = callback
        self.max_faulty_ticks = (None if max_faulty_ticks is None
                                 else check_int(max_faulty_ticks, "max_faulty_ticks", minimum=1))
        self.write_initial, self.handle_signals = bool(write_initial), bool(handle_signals)
        self.clip_tol = check_positive(clip_tol, "clip_tol", allow_zero=True)
        self.fsync = bool(fsync)
        self.meta = dict(meta or {})
        self.watch = bool(watch)
        self.dual_restore: FloatArray | None = None  # set by resume()
        self._used = False

    def _bounds(self, bounds: Any) -> tuple[FloatArray, FloatArray]:
        n = self.n
        if bounds is None:
            return np.full(n, -np.inf), np.full(n, np.inf)
        try:
            lo_raw, hi_raw = bounds
        except (TypeError, ValueError):
            raise InvalidArgumentError("output_bounds must be a pair (lower, upper)") from None
        out = []
        for value, name in ((lo_raw, "output_bounds[0]"), (hi_raw, "output_bounds[1]")):
            v = np.asarray(value, dtype=np.float64)
            if v.ndim == 0:
                v = np.full(n, float(v))
            out.append(as_vector(v, name, size=n, allow_inf=True))
        if np.any(np.isnan(out[0]) | np.isnan(out[1])) or np.any(out[0] > out[1]):
            raise InvalidArgumentError("output_bounds must have lower <= upper entry by entry, no NaN")
        return out[0], out[1]

    # -- running -------------------------------------------------------------------------------
    def run(self, n_steps: int | None = None, *, until: float | None = None,
            stop: StopLike = None) -> OnlineResult:
        """Run until ``n_steps`` ticks, the clock time ``until``, ``stop``, a signal or a status.

        Parameters
        ----------
        n_steps : int, optional
            Ticks to step; one more tick then measures the last set-point's effect (as
            :func:`~feedbackopt.simulate` measures after its last step). None: no limit.
        until : float, optional
            Clock time (seconds; epoch seconds for a WallClock) at which the run takes its last
            measurement and ends.
        stop : callable or Event, optional
            ``stop() -> bool`` or an object with ``is_set()`` (``threading.Event``), checked
            at every tick and while waiting: the run ends with status "stopped".

        Returns
        -------
        OnlineResult
            The :class:`~feedbackopt.Result` of the run with times, ticks and fault counters.
            A run that reaches ``n_steps`` or ``until`` ends with status "max_steps".
        """
        try:
            asyncio.get_running_loop()
        except RuntimeError:  # no loop running here: the usual case
            return asyncio.run(self.run_async(n_steps, until=until, stop=stop))
        raise InvalidArgumentError("Runner.run() was called inside a running event loop (Jupyter, an "
                                   "asyncio program): use 'await runner.run_async(...)'")

    async def run_async(self, n_steps: int | None = None, *, until: float | None = None,
                        stop: StopLike = None) -> OnlineResult:
        """:meth:`run` inside a running event loop (the same arguments)."""
        if self._used:
            raise InvalidArgumentError("a Runner runs once; use online.resume(log, ...) to go on")
        self._used = True
        if n_steps is not None:
            n_steps = check_int(n_steps, "n_steps", minimum=0)
        if until is not None:
            until = float(until)
        if stop is not None and not (callable(stop) or callable(getattr(stop, "is_set", None))):
            raise InvalidTypeError("stop must be a callable returning bool or an Event")
        state = _RunState(self)
        previous = self._install_signals(state)
        try:
            await state.loop(n_steps, until, stop)
        finally:
            self._restore_signals(previous)
            state.close()
        return state.result()

    def _install_signals(self, state: _RunState) -> dict[int, Any]:
        if not self.handle_signals or threading.current_thread() is not threading.main_thread():
            return {}
        previous: dict[int, Any] = {}

        def handler(signum: int, frame: Any) -> None:
            state.signal = signum

        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handler)
        return previous

    @staticmethod
    def _restore_signals(previous: dict[int, Any]) -> None:
        for sig, old in previous.items():
            signal.signal(sig, old)


class _RunState:
    """One run of a :class:`Runner`: the loop, its record and its log."""

    def __init__(self, runner: Runner) -> None:
        self.r = runner
        ctrl = runner.controller
        self.rec = Record(runner.p, runner.n, runner.l_rows)
        self.faults = dict.fromkeys(FAULTS, 0)
        self.events: list[tuple[int, float, str, str]] = []
        self.status: str = "max_steps"
        self.message = ""
        self.error: BaseException | None = None
        self.signal: int | None = None
        self.u = runner.u0.copy()
        self.pending = False  # a step whose effect is not measured yet
        self.started = False
        self.j = 0  # controller steps
        self.n_ticks = 0
        self.faulty_in_a_row = 0
        self.writer: LogWriter | None = None
        self.blocking_read: BlockingCall | None = None
        self.watcher = (ProgressWatch(n_rows=runner.l_rows, violation_tol=runner.tol or 1e-8,
                                      adaptive=getattr(ctrl, "safeguard", None) is not None,
                                      enforces_rows=bool(getattr(ctrl, "lemma3_applies", False)))
                        if runner.watch else None)
        self.names = _Names(runner.input_labels, runner.output_labels)
        dual = ctrl.dual_state()
        self.n_dual = 0 if dual is None else int(np.asarray(dual).size)

    # -- setup and teardown ---------------------------------------------------------------------
    def _bind(self) -> None:
        r, ctrl = self.r, self.r.controller
        target: Any = self.names
        for obj in (r.source, r.sink):
            if isinstance(obj, PlantIO):
                target = obj.plant
                break
            if getattr(obj, "jacobian", None) is not None or callable(
                    getattr(obj, "controller_sensitivity", None)):
                target = obj
                break
        try:
            ctrl.bind(target)
        except MissingSensitivityError:
            raise MissingSensitivityError(
                f"{type(ctrl).__name__} was built with sensitivity=None (use the plant's jacobian), "
                "but neither the source nor the sink has one: pass sensitivity=<callable or "
                "array> or wrap a plant in online.PlantIO") from None
        ctrl.reset()
        if r.dual_restore is not None:
            mu = np.asarray(r.dual_restore, dtype=np.float64)
            if not hasattr(ctrl, "mu") or np.shape(ctrl.mu) != mu.shape:
                raise InvalidArgumentError(f"the log has a dual variable of size {mu.size}, which the "
                                           f"{ctrl.name} controller does not take")
            ctrl.mu = mu.copy()

    def _open_log(self, t0: float) -> None:
        r, ctrl = self.r, self.r.controller
        if r.log is None:
            return
        out = ctrl.problem.output_set
        lower = upper = None
        if out is not None and getattr(out, "is_box", False):
            lower = [None if not math.isfinite(v) else float(v) for v in out.lower_rows]
            upper = [None if not math.isfinite(v) else float(v) for v in out.upper_rows]
        meta = {"controller": ctrl.name, "step_size": float(ctrl.step_size), "period": r.period,
                "n_inputs": r.p, "n_outputs": r.n, "n_rows": r.l_rows, "n_dual": self.n_dual,
                "input_labels": r.input_labels, "output_labels": r.output_labels,
                "output_lower": lower, "output_upper": upper, "t0": t0, "start_tick": r.start_tick,
                "clock": type(r.clock).__name__, "user": r.meta}
        self.writer = LogWriter(r.log, meta=meta, input_labels=r.input_labels,
                                output_labels=r.output_labels, n_rows=r.l_rows, n_dual=self.n_dual,
                                fsync=r.fsync)

    def close(self) -> None:
        if self.writer is not None:
            try:
                self.writer.append({"tick": -1, "time": self.r.clock.now(),
                                    "event": "end", "status": self.status, "reason": self.message})
            except OSError:  # the log failed (disk full?): the error that ended the run stands
                pass
            finally:
                self.writer.close()

    # -- the loop -------------------------------------------------------------------------------
    async def loop(self, n_steps: int | None, until: float | None, stop: StopLike) -> None:
        r = self.r
        self._bind()
        first_faults: list[tuple[str, str]] = []
        if r.write_initial:
            self.u, fault, reason = await self._write(r.u0, r.u0)
            if fault:
                first_faults.append((fault, f"initial write: {reason}"))
        t0 = r.clock.now()
        self._open_log(t0)
        slot = 0
        try:
            while True:
                if self._check_stop(stop):
                    return
                t_tick = r.clock.now()
                final = ((n_steps is not None and self.n_ticks >= n_steps)
                         or (until is not None and t_tick >= until))
                row, done = await self._tick(t_tick, final, first_faults)
                first_faults = []
                if final and not done:
                    self.status = "max_steps"
                    self.message = (f"ran {plural(self.n_ticks, 'tick')} ({plural(self.j, 'step')}): "
                                    + (f"reached n_steps = {n_steps}" if n_steps is not None
                                       and self.n_ticks >= n_steps else f"reached until = {until:g}"))
                    done = True
                slot += 1
                if not done and r.clock.now() > t0 + slot * r.period:
                    late_by = r.clock.now() - (t0 + slot * r.period)
                    self._fault(row, "overrun", f"the tick took {late_by + r.period:.3g} s, longer "
                                f"than the period {r.period:g} s; the missed period(s) are dropped")
                    slot = int(math.floor((r.clock.now() - t0) / r.period)) + 1
                self._log(row)
                self.n_ticks += 1
                if done:
                    return
                await self._wait(t0 + slot * r.period, stop)
        except _RunEnd as end:
            self.status, self.message, self.error = end.status, end.message, end.error
        except KeyboardInterrupt as exc:
            self.status, self.error = "interrupted", exc
            self.message = f"interrupted (KeyboardInterrupt) after {plural(self.n_ticks, 'tick')}"

    def _check_stop(self, stop: StopLike) -> bool:
        if self.signal is not None:
            name = signal.Signals(self.signal).name
            self.status = "interrupted"
            self.message = f"interrupted by {name} after {plural(self.n_ticks, 'tick')}; log closed"
            return True
        if _stop_requested(stop):
            self.status, self.message = "stopped", f"stopped after {plural(self.n_ticks, 'tick')}"
            return True
        return False

    async def _wait(self, t: float, stop: StopLike) -> None:
        clock = self.r.clock
        if not getattr(clock, "real", False):
            await clock.sleep_until(t)
            return
        while clock.now() < t and self.signal is None and not _stop_requested(stop):
            await clock.sleep_until(min(t, clock.now() + 0.05))

    def _fault(self, row: dict[str, Any], name: str, reason: str) -> None:
        self.faults[name] += 1
        row["faults"].add(name)
        row["reason"] = f"{row['reason']}; {name}: {reason}" if row["reason"] else f"{name}: {reason}"
        self.events.append((int(row["tick"]), float(row["time"]), name, reason))

    def _log(self, row: dict[str, Any]) -> None:
        if self.writer is not None:
            self.writer.append(row)

    async def _tick(self, t_tick: float, final: bool, carried: list[tuple[str, str]]
                    ) -> tuple[dict[str, Any], bool]:
        """One tick; returns its log row and whether the run is over."""
        r = self.r
        tick = r.start_tick + self.n_ticks
        row: dict[str, Any] = {"tick": tick, "time": t_tick, "event": "held", "reason": "",
                               "faults": set(), "u": self.u.copy(), "step_size": r.controller.step_size}
        for name, reason in carried:
            self._fault(row, name, reason)
        y_raw, fault, reason = await self._read(t_tick)
        row["y"] = y_raw
        y = None
        if fault is None and y_raw is not None:
            y, fault, reason = r._screen(y_raw, tick)
        if fault is not None:
            self._fault(row, fault, reason)
        if y is None:
            self.faulty_in_a_row += 1
            if r.max_faulty_ticks is not None and self.faulty_in_a_row >= r.max_faulty_ticks:
                self._log(row)
                self.n_ticks += 1
                raise _RunEnd("plant_error", f"{plural(self.faulty_in_a_row, 'faulty tick')} in a row "
                              f"(max_faulty_ticks = {r.max_faulty_ticks}); last: {row['reason']}")
            return row, False
        self.faulty_in_a_row = 0
        rows = self._measured(y, t_tick, tick)
        row["g"], row["violation"] = rows, self._violation(rows)
        if self._converged(rows) or self._watched(rows):
            row["event"] = "final"
            return row, True
        if final:
            row["event"] = "final"
            return row, False
        return row, await self._step(row, y)

    async def _read(self, t_tick: float) -> tuple[FloatArray | None, str | None, str]:
        r = self.r
        timeout = r.read_timeout if getattr(r.clock, "real", False) else None
        try:
            if timeout is not None and not is_async_source(r.source):
                if self.blocking_read is None:
                    self.blocking_read = BlockingCall(r.source.read)
                raw = await self.blocking_read(timeout)
            else:
                raw = await _call(r.source.read, timeout=timeout)
        except StillRunning:
            return None, "late", "the previous read has not returned yet (no new read started)"
        except TimeoutError as exc:
            if r.read_timeout is None:  # the source's own timeout (no read_timeout given)
                return None, "late", f"source.read() timed out: {exc or 'TimeoutError'}"
            return None, "late", f"no measurement within read_timeout = {r.read_timeout:g} s"
        except Exception as exc:  # noqa: BLE001 - a failed read is a fault, the loop goes on
            return None, "read_error", f"source.read() raised {type(exc).__name__}: {exc}"
        elapsed = r.clock.now() - t_tick
        if r.read_timeout is not None and elapsed > r.read_timeout:
            return None, "late", (f"measurement came {elapsed:.3g} s after the tick, past "
                                  f"read_timeout = {r.read_timeout:g} s; dropped")
        try:
            y = np.array(raw, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            return None, "read_error", f"source.read() returned {type(raw).__name__}: {exc}"
        if y.shape != (r.n,):
            return None, "read_error", f"source.read() returned shape {y.shape}, expected ({r.n},)"
        return y, None, ""

    async def _write(self, u_req: FloatArray, u_held: FloatArray) -> tuple[FloatArray, str | None, str]:
        try:
            applied = await _call(self.r.sink.write, u_req.copy())
        except Exception as exc:  # noqa: BLE001 - a refused set-point is a fault
            return u_held.copy(), "rejected", (f"sink.write(u) raised {type(exc).__name__}: {exc}; "
                                              "continuing from the last applied input")
        return check_applied(applied, u_req, self.r.clip_tol)

    def _violation(self, rows: FloatArray) -> float:
        return max(0.0, float(rows.max())) if rows.size else 0.0

    def _measured(self, y: FloatArray, t: float, tick: int) -> FloatArray:
        """Record a good measurement at the input in effect; returns its output rows."""
        ctrl = self.r.controller
        rows = ctrl.output_row_values(y) if self.r.l_rows else np.zeros(0)
        self.rec.measured(self.u, y, rows, t, tick)
        self.started, self.pending = True, False
        _observe(ctrl, self.u, y, self.j)
        return rows

    def _converged(self, rows: FloatArray) -> bool:
        tol = self.r.tol
        if tol is None or self.rec.k == 0:
            return False
        residual = self.rec.residual(self.rec.k - 1)
        if residual <= tol and (viol := self._violation(rows)) <= tol:
            self.status = "converged"
            self.message = (f"converged after {plural(self.j, 'step')}: residual {residual:.3g} and "
                            f"output violation {viol:.3g} below tol = {tol:g}")
            return True
        return False

    def _watched(self, rows: FloatArray) -> bool:
        """A limit cycle or a held violation ends the run (Runner(watch=True)), as in simulate."""
        if self.watcher is None or self.rec.k == 0:
            return False
        verdict = self.watcher.update(step=self.j, u=self.u.copy(), violation=self._violation(rows),
                                      residual=self.rec.residual(self.rec.k - 1),
                                      residual_tol=self.r.tol or 0.0, relaxed=False)
        if verdict is None:
            return False
        self.status = verdict.status
        self.message = (f"{verdict.status} after {plural(self.j, 'step')}: {verdict.message}; "
                        + advice(verdict.status, adaptive=self.watcher.adaptive,
                                 user_sensitivity=False))
        return True

    async def _step(self, row: dict[str, Any], y: FloatArray) -> bool:
        """Step the controller and write the set-point; True if the callback ended the run."""
        r, ctrl, j = self.r, self.r.controller, self.j
        u = self.u
        info = _controller_step(ctrl, u, y, j)
        u_req = _check_input(ctrl, info, u, y, j)
        applied, fault, reason = await self._write(u_req, u)
        if fault is not None:
            self._fault(row, fault, reason)
        self.j += 1
        self.rec.stepped(info, float(ctrl.step_size), u_req)
        self.pending = True
        self.u = applied
        dual = ctrl.dual_state()
        row.update(event="step", u_req=u_req, u_applied=applied, residual=info.residual,
                   mu=info.output_multipliers, dual=None if dual is None else np.asarray(dual))
        if r.callback is not None and _call_back(r.callback, j, applied, y, info):
            self.status, self.message = "stopped", f"stopped by the callback after {plural(self.j, 'step')}"
            return True
        return False

    # -- the record ------------------------------------------------------------------------------
    def result(self) -> OnlineResult:
        r = self.r
        if not self.started or self.pending:  # no measurement, or the last step's effect unmeasured
            self.rec.unmeasured(self.u)
            self.started, self.pending = True, False
        if self.n_faults():
            self.message += f" (faults: {self._fault_line()})"
        base, extra = self.rec.result(r.controller, self.status, self.message, self.error,
                                      r.input_labels, r.output_labels)
        return OnlineResult.from_result(
            base, **extra, faults=dict(self.faults), n_ticks=self.n_ticks,
            log_path=None if r.log is None else str(r.log), events=list(self.events))

    def n_faults(self) -> int:
        return int(sum(self.faults.values()))

    def _fault_line(self) -> str:
        return ", ".join(f"{name} {count}" for name, count in self.faults.items() if count)
