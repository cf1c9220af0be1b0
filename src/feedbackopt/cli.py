"""The ``feedbackopt`` command line: a thin argparse layer over the library.

Each subcommand lives in its own module, which provides
``add_arguments(parser)`` and ``run(args) -> int``; this file only wires them.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

#: subcommand -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "reproduce": ("feedbackopt.reproduce.cli", "reproduce a paper's numerical study"),
    "grid": ("feedbackopt.grid.cli", "run feedback optimization on a power distribution grid"),
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``feedbackopt`` command."""
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="feedbackopt",
        description="Feedback optimization with input and output constraints.",
    )
    parser.add_argument("--version", action="version", version=f"feedbackopt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ImportError:  # subcommand whose optional dependencies are missing
            continue
        sp = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(sp)
        sp.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``feedbackopt`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return 2
    return int(args._run(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
