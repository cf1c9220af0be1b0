"""Helpers for tests that start a feedbackopt command as a child process."""

from __future__ import annotations

import sys


def with_sigint(module: str, *args: str) -> list[str]:
    """``python -m module args`` with Python's SIGINT handler installed whatever the parent's
    disposition (a CI shell that starts the suite in the background ignores SIGINT, and a
    Python started so keeps ignoring it)."""
    code = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            f"sys.argv = [{module!r}] + sys.argv[1:]; runpy.run_module({module!r}, run_name='__main__')")
    return [sys.executable, "-c", code, *args]
