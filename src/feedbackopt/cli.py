"""The ``feedbackopt`` command line: a thin argparse layer over the library.

Each subcommand lives in its own module, which provides
``add_arguments(parser)`` and ``run(args) -> int``; this file wires them and holds
what all subcommands share:

* one error line: every error of a run (bad flags, bad files, bad networks, a
  failure of the library) is printed as a single line
  ``feedbackopt COMMAND: error: ...`` on stderr with exit status 2 and no
  traceback; ``--debug`` shows the traceback instead;
* warnings of the library as one line each (``feedbackopt COMMAND: warning: ...``);
* :func:`check_output_file` and :func:`check_output_dir`, which check an output
  path (``--plot``, ``--out``) *before* a run starts, so that a long run is never
  lost to a typo in a path.

Exit statuses: 0 a run that converged or used its steps, 1 a run that ended with
another status (infeasible, diverged, plant_error, ...: the status is printed), 2
an error (nothing was run, or a run could not be started or finished).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys
import warnings
from collections.abc import Sequence
from contextvars import ContextVar
from pathlib import Path
from typing import Any, NoReturn, TextIO

from .errors import FeedbackOptError, InvalidArgumentError, ModelError, PlantError, SolverError

__all__ = ["SUBCOMMANDS", "build_parser", "main", "format_error", "check_output_file",
           "check_output_dir", "plot_formats", "finite_float", "positive_float",
           "positive_int"]

#: subcommand -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "reproduce": ("feedbackopt.reproduce.cli", "reproduce a paper's numerical study"),
    "grid": ("feedbackopt.grid.cli", "run feedback optimization on a power distribution grid"),
    "online": ("feedbackopt.online.cli", "run a configured loop online (CONFIG.toml), or resume LOG"),
}

#: exit status of an error (argparse's own, too)
EXIT_ERROR = 2
#: the exit status of a run that failed (a power flow that diverged, a model or solver failure)
EXIT_RUN_FAILED = 1
_RUN_FAILURES = (PlantError, ModelError, SolverError)

_DEBUG_HINT = "rerun with --debug for the traceback"


#: whether the command line being parsed asked for --json (set by :func:`main`)
_JSON_REQUESTED: ContextVar[bool] = ContextVar("feedbackopt_json_requested", default=False)
#: the words of the command line being parsed (for the parser's error messages)
_WORDS: ContextVar[tuple[str, ...]] = ContextVar("feedbackopt_words", default=())


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (argparse prints usage, then the error)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        #: subcommand -> its parser (filled by build_parser on the top-level parser)
        self.subcommand_parsers: dict[str, argparse.ArgumentParser] = {}

    def error(self, message: str) -> NoReturn:
        """Print ``PROG: error: MESSAGE (see PROG --help)`` on one line and exit with 2.

        With ``--json`` on the command line of a subcommand that has it (whichever parser
        finds the error), the JSON error object ``{"status": "error", "message": ...}`` is
        printed on stdout first, as for every other error.
        """
        prog = self.prog
        if message.startswith("unrecognized arguments: ") and self.subcommand_parsers:
            # argparse reports a subcommand's unknown flag from the top level: say it as the
            # subcommand's, whose --help lists its flags, with the closest flag it has
            sub = next((self.subcommand_parsers[w] for w in _WORDS.get()
                        if w in self.subcommand_parsers), None)
            if sub is not None:
                prog = sub.prog
                message += _closest_flags(sub, message.removeprefix("unrecognized arguments: "))
        message += _closest_choice(message)
        if _JSON_REQUESTED.get():
            print(json.dumps({"status": "error", "message": _one_line(message)}))
        self.exit(EXIT_ERROR, f"{prog}: error: {_one_line(message)} (see '{prog} --help')\n")


def _closest_flags(parser: argparse.ArgumentParser, unknown: str) -> str:
    """``" (did you mean --v-max?)"`` for unknown flags close to one of ``parser``'s, or ""."""
    import difflib

    flags = [o for action in parser._actions for o in action.option_strings if o.startswith("--")]
    given = [w.split("=", 1)[0] for w in unknown.split() if w.startswith("-")]
    hints = []
    for flag in given:
        close = difflib.get_close_matches(flag, flags, n=1, cutoff=0.7)
        if close:
            hints.append(f"{close[0]} for {flag}" if len(given) > 1 else close[0])
    return f" (did you mean {', '.join(hints)}?)" if hints else ""


def _closest_choice(message: str) -> str:
    """``"; did you mean 'grid'?"`` for argparse's "invalid choice: 'grdi' (choose from ...)"."""
    import difflib
    import re

    match = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)$", message)
    if match is None:
        return ""
    choices = re.findall(r"'([^']*)'", match.group(2))
    close = difflib.get_close_matches(match.group(1), choices, n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``feedbackopt`` command.

    Returns
    -------
    argparse.ArgumentParser
        With one subparser per entry of :data:`SUBCOMMANDS` whose module imports
        (a subcommand whose optional dependencies are missing is left out).
    """
    from . import __version__

    # no abbreviations: argparse would read ``--steps 10`` as ``--steps-per-interval 10``
    parser = _Parser(
        prog="feedbackopt",
        description="Feedback optimization with input and output constraints.",
        allow_abbrev=False,
    )
    parser.add_argument("--version", action="version", version=f"feedbackopt {__version__}",
                        help="print the version and exit")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback of an error instead of one line")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", help="one of these:")
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ImportError:  # subcommand whose optional dependencies are missing
            continue
        sp = sub.add_parser(name, help=help_text, description=help_text, allow_abbrev=False)
        module.add_arguments(sp)
        # also after the subcommand; SUPPRESS keeps a --debug given before it
        sp.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show the full traceback of an error instead of one line")
        sp.set_defaults(_run=module.run)
        parser.subcommand_parsers[name] = sp
    return parser


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def format_error(exc: BaseException) -> str:
    """The one-line description of an error that the command line prints.

    Parameters
    ----------
    exc : BaseException
        The error.

    Returns
    -------
    str
        For a :class:`~feedbackopt.errors.FeedbackOptError` its message; for an
        ``OSError`` the file and the reason (``x.json: Is a directory``); for anything
        else the exception's type and message and a hint to rerun with ``--debug``.
        Always a single line.
    """
    if isinstance(exc, FeedbackOptError):
        return _one_line(str(exc)) or type(exc).__name__
    if isinstance(exc, OSError) and exc.strerror:
        where = exc.filename if exc.filename is not None else ""
        if exc.filename2 is not None:
            where = f"{where} -> {exc.filename2}"
        return _one_line(f"{where}: {exc.strerror}" if where else exc.strerror)
    if isinstance(exc, MemoryError):
        return "out of memory (" + _DEBUG_HINT + ")"
    text = _one_line(str(exc))
    return f"{type(exc).__name__}{': ' + text if text else ''} ({_DEBUG_HINT})"


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: TextIO | None = None, line: str | None = None, *,
                  prog: str = "feedbackopt") -> None:
    stream = file if file is not None else sys.stderr
    try:
        stream.write(f"{prog}: warning: {_one_line(str(message))}\n")
    except (OSError, ValueError):  # pragma: no cover - stderr closed
        pass


def _wants_json(parser: argparse.ArgumentParser, words: list[str]) -> bool:
    """Whether ``words`` name a subcommand that has ``--json`` and give it."""
    options = words[:words.index("--")] if "--" in words else words
    command = next((w for w in options if not w.startswith("-")), None)
    sub = getattr(parser, "subcommand_parsers", {}).get(command)
    if sub is None or "--json" not in sub._option_string_actions:
        return False
    return "--json" in options


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``feedbackopt`` console script.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status: 0 success, 1 a run that ended with a status other than
        converged or max_steps, or failed (a power flow that diverged, a model or solver
        failure; printed as one line on stderr), 2 any other error (a usage error), 130
        an interrupt.
    """
    parser = build_parser()
    words = list(sys.argv[1:] if argv is None else argv)
    token = _JSON_REQUESTED.set(_wants_json(parser, words))
    words_token = _WORDS.set(tuple(words))
    try:
        args = parser.parse_args(words)
    finally:
        _JSON_REQUESTED.reset(token)
        _WORDS.reset(words_token)
    if getattr(args, "_run", None) is None:
        parser.print_help(sys.stderr)
        return EXIT_ERROR
    prog = f"feedbackopt {args.command}"
    debug = bool(getattr(args, "debug", False))
    with warnings.catch_warnings():
        if not debug:
            def show(message: Warning | str, category: type[Warning], filename: str,
                     lineno: int, file: TextIO | None = None, line: str | None = None) -> None:
                _show_warning(message, category, filename, lineno, file, line, prog=prog)

            warnings.showwarning = show
        try:
            return int(args._run(args) or 0)
        except KeyboardInterrupt:
            if debug:
                raise
            print(f"{prog}: interrupted", file=sys.stderr)
            return 130
        except Exception as exc:  # noqa: BLE001 - the one place that turns errors into a line
            if debug:
                raise
            message = format_error(exc)
            if getattr(args, "json", False):
                print(json.dumps({"status": "error", "message": message}))
            print(f"{prog}: error: {message}", file=sys.stderr)
            # a run that failed (a power flow, a model, a solver) is not a usage error
            return EXIT_RUN_FAILED if isinstance(exc, _RUN_FAILURES) else EXIT_ERROR


# -- output paths, checked before a run -------------------------------------------------------

def plot_formats() -> list[str]:
    """The file extensions matplotlib can save a figure as (``png``, ``pdf``, ``svg`` ...).

    Returns
    -------
    list of str
    """
    from matplotlib.backend_bases import FigureCanvasBase  # a core dependency

    return sorted(FigureCanvasBase.get_supported_filetypes())


def check_output_file(path: str | os.PathLike[str], *, flag: str,
                      formats: Sequence[str] | None = None) -> Path:
    """Check that a file can be written at ``path``, before the work that writes it.

    The folder must exist and be writable and ``path`` must not be a folder; when
    ``formats`` is given, its extension must be one of them. Nothing is left behind
    (a probe file is created and removed; an existing file is opened for appending
    and left unchanged).

    Parameters
    ----------
    path : str or path
        The output file.
    flag : str
        The option it came from, for the message (``"--plot"``).
    formats : sequence of str, optional
        Allowed extensions without the dot (e.g. :func:`plot_formats`).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    InvalidArgumentError
        Naming the flag, the path and what is wrong with it.
    """
    p = Path(path)
    if formats is not None:
        ext = p.suffix[1:].lower()
        if ext not in formats:
            said = f"extension {p.suffix!r}" if ext else "no extension"
            raise InvalidArgumentError(
                f"{flag} {str(p)!r}: {said}; expected one of {', '.join(formats)}"
            )
    if p.is_dir():
        raise InvalidArgumentError(f"{flag} {str(p)!r} is a folder, not a file")
    folder = p.parent
    if not folder.exists():
        raise InvalidArgumentError(f"{flag} {str(p)!r}: folder {str(folder)!r} does not exist")
    if not folder.is_dir():
        raise InvalidArgumentError(f"{flag} {str(p)!r}: {str(folder)!r} is not a folder")
    existed = p.exists()
    try:
        with open(p, "ab"):
            pass
    except OSError as exc:
        raise InvalidArgumentError(
            f"{flag} {str(p)!r} cannot be written: {exc.strerror or exc}"
        ) from exc
    if not existed:
        p.unlink(missing_ok=True)
    return p


def check_output_dir(path: str | os.PathLike[str], *, flag: str) -> Path:
    """Check that ``path`` is a writable folder, creating it if missing, before a run.

    Parameters
    ----------
    path : str or path
        The output folder.
    flag : str
        The option it came from, for the message (``"--out"``).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    InvalidArgumentError
        If it is a file, cannot be created or cannot be written (naming the flag).
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InvalidArgumentError(f"{flag} {str(p)!r} is a file, not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidArgumentError(
            f"{flag} {str(p)!r}: cannot create the folder: {exc.strerror or exc}"
        ) from exc
    probe = p / f".feedbackopt-write-test-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise InvalidArgumentError(
            f"{flag} {str(p)!r}: the folder cannot be written: {exc.strerror or exc}"
        ) from exc
    return p


# -- argparse types: values checked where they enter, named by their flag ----------------------

def finite_float(text: str) -> float:
    """An argparse ``type``: a finite number (``nan`` and ``inf`` are refused).

    Parameters
    ----------
    text : str
        The command-line value.

    Returns
    -------
    float
    """
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """An argparse ``type``: a finite number > 0.

    Parameters
    ----------
    text : str
        The command-line value.

    Returns
    -------
    float
    """
    value = finite_float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An argparse ``type``: an integer >= 1.

    Parameters
    ----------
    text : str
        The command-line value.

    Returns
    -------
    int
    """
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
