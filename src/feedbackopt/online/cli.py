"""``feedbackopt online CONFIG.toml``, ``feedbackopt online resume LOG`` and
``feedbackopt online dashboard LOG``.

The first runs the loop a TOML file configures (see :mod:`feedbackopt.online.config`); the
second resumes a logged run with the configuration its log stores; both print one line: the
status, ticks, steps, faults and the log. Errors name the key of the file. The third serves
the dashboard of a log (live while another process writes it) until interrupted.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ..errors import InvalidArgumentError

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Fill the parser of ``feedbackopt online``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The subcommand's parser.
    """
    parser.add_argument("target", nargs="+", metavar="CONFIG.toml | resume LOG | dashboard LOG",
                        help="a TOML file configuring the loop, 'resume' and a log directory, or "
                             "'dashboard' and a log directory to watch")
    parser.add_argument("--n-steps", type=int, default=None, metavar="N",
                        help="ticks to step (overrides run.n_steps; for resume: this many more)")
    parser.add_argument("--dashboard", type=int, default=None, metavar="PORT",
                        help="serve the live dashboard on 127.0.0.1:PORT while running (0: any port)")


def _config_of_log(log: str) -> Any:
    from .config import OnlineConfig, check_keys
    from .log import read_log_meta

    metas = [m for m in read_log_meta(log) if m]
    user = metas[-1].get("user", {}) if metas else {}
    if "config" not in user:
        raise InvalidArgumentError(f"{log}: this log stores no configuration (it was not written by "
                                   "'feedbackopt online'); resume it from Python with online.resume")
    where = f"{user.get('config_path', 'configuration')} (stored in {log})"
    check_keys(user["config"], where)
    return OnlineConfig(dict(user["config"]), where)


def run(args: argparse.Namespace) -> int:
    """Run ``feedbackopt online`` and print its one line.

    Parameters
    ----------
    args : argparse.Namespace
        As parsed by the parser :func:`add_arguments` filled.

    Returns
    -------
    int
        0 (converged, max_steps, stopped), 130 (interrupted) or 1 (another status). Errors
        are raised and printed as one line by :func:`feedbackopt.cli.main`.
    """
    import logging

    from .config import build, load_config

    # pymodbus logs every timeout with a frame dump; the run counts them as faults instead
    logging.getLogger("pymodbus").addHandler(logging.NullHandler())
    words = list(args.target)
    resume_log = None
    if words[0] == "dashboard":
        return _serve(words, args.dashboard)
    if words[0] == "resume":
        if len(words) != 2:
            raise InvalidArgumentError("usage: feedbackopt online resume LOG (one log directory)")
        resume_log = words[1]
        cfg = _config_of_log(resume_log)
    else:
        if len(words) != 1:
            raise InvalidArgumentError("give one configuration file (or 'resume LOG')")
        cfg = load_config(words[0])
    if args.n_steps is not None and args.n_steps < 0:
        raise InvalidArgumentError(f"--n-steps must be >= 0, got {args.n_steps}")
    runner, arguments = build(cfg, resume_from=resume_log)
    n_steps = arguments["n_steps"] if args.n_steps is None else args.n_steps
    if resume_log is not None and args.n_steps is None and n_steps is not None:
        n_steps = max(0, n_steps - runner.start_tick)  # finish the configured run
    port = arguments["dashboard_port"] if args.dashboard is None else args.dashboard
    board = None
    if port is not None:
        if runner.log is None:
            raise InvalidArgumentError("the dashboard reads the run's log: set run.log")
        from .dashboard import Dashboard

        board = Dashboard(runner.log, port=port).start()
        print(f"feedbackopt online: dashboard at {board.url}", file=sys.stderr, flush=True)
    try:
        res = runner.run(n_steps, until=arguments["until"])
    finally:
        if board is not None:
            board.stop()
        closed = _close_endpoints(runner)
    log = f"; log {runner.log}" if runner.log is not None else ""
    print(f"{res.status}: {res.n_ticks} ticks, {res.n_steps} steps, faults: {res.fault_summary()}{log}"
          f"{closed}")
    if res.status in ("converged", "max_steps", "stopped"):
        return 0
    return 130 if res.status == "interrupted" else 1


def _close_endpoints(runner: Any) -> str:
    """Close the sink (a device sink writes its safe set-point unless ``on_exit = "hold"``)
    and the connections; returns "" or what failed, for the one line."""
    import asyncio
    import inspect

    failed = []
    for obj in (runner.sink, runner.source):
        close = getattr(obj, "aclose", None) or getattr(obj, "close", None)
        fleet = getattr(obj, "fleet", None)
        try:
            if callable(close):
                out = close()
                if inspect.isawaitable(out):
                    asyncio.run(out)  # type: ignore[arg-type]
            if fleet is not None and callable(getattr(fleet, "close", None)):
                fleet.close()
        except Exception as exc:  # noqa: BLE001 - the run's line is printed all the same
            name = getattr(close, "__name__", "close")
            failed.append(f"{type(obj).__name__}.{name}: {type(exc).__name__}: {exc}")
    return f"; not closed cleanly: {'; '.join(failed)}" if failed else ""


def _serve(words: list[str], port: int | None) -> int:
    from pathlib import Path

    from .dashboard import Dashboard

    if len(words) != 2:
        raise InvalidArgumentError("usage: feedbackopt online dashboard LOG [--dashboard PORT]")
    if not Path(words[1]).is_dir():
        raise InvalidArgumentError(f"log {words[1]!r} is not a directory")
    board = Dashboard(words[1], port=8050 if port is None else port).start()
    print(f"feedbackopt online: dashboard of {words[1]} at {board.url} (Ctrl-C ends it)", flush=True)
    try:
        board.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        board.stop()
    return 0
