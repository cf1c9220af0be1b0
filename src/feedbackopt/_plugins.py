"""Plugins: controllers and engines that other packages register through entry points.

A package declares, in its ``pyproject.toml``::

    [project.entry-points."feedbackopt.controllers"]
    my-controller = "my_package.controllers:MyController"

    [project.entry-points."feedbackopt.engines"]
    my-engine = "my_package.engines:MyEngine"

The registries (:func:`feedbackopt.controllers.controller_names`,
:func:`feedbackopt.grid.engines.engine_names`) load each group once, at their first use:
an entry point that names a class registers it under the entry point's name (unless
loading it registered it already, through the decorator); one that names a module is
imported, and its decorators register what it defines. A plugin that fails to load is
left out with a logged warning naming it; it never breaks the library.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any

logger = logging.getLogger(__name__)

__all__ = ["CONTROLLER_GROUP", "ENGINE_GROUP", "load_entry_points", "plugin_failures"]

#: the entry-point group of controllers
CONTROLLER_GROUP = "feedbackopt.controllers"
#: the entry-point group of power-flow engines
ENGINE_GROUP = "feedbackopt.engines"

_loaded: set[str] = set()
_failures: dict[str, dict[str, str]] = {}


def load_entry_points(group: str, register: Callable[[str, Any], None]) -> None:
    """Load the entry points of ``group`` once and hand each loaded object to ``register``.

    Parameters
    ----------
    group : str
        The entry-point group, e.g. :data:`CONTROLLER_GROUP`.
    register : callable
        ``register(name, obj)``: registers a loaded class under the entry point's name
        (a module is passed too; the registry decides).
    """
    if group in _loaded:
        return
    _loaded.add(group)
    failures = _failures.setdefault(group, {})
    for ep in entry_points(group=group):
        try:
            register(ep.name, ep.load())
        except Exception as exc:  # noqa: BLE001 - a broken plugin must not break the library
            failures[ep.name] = f"{type(exc).__name__}: {exc}"
            logger.warning("feedbackopt plugin %r (%s, group %s) was left out: %s: %s",
                           ep.name, ep.value, group, type(exc).__name__, exc)


def plugin_failures(group: str) -> dict[str, str]:
    """The plugins of ``group`` that failed to load, and why (after the group was loaded).

    Parameters
    ----------
    group : str
        The entry-point group.

    Returns
    -------
    dict
        Entry-point name -> the error.
    """
    return dict(_failures.get(group, {}))


def forget(group: str) -> None:
    """Load ``group`` again at its next use (for tests that install a plugin)."""
    _loaded.discard(group)
    _failures.pop(group, None)
