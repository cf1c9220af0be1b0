"""Engines of other packages: the entry-point group ``feedbackopt.engines``.

The registry imports every module of this package once, at its first use
(:func:`feedbackopt.grid.engines.base.engine_names`); importing this one loads the group
(:mod:`feedbackopt._plugins`): an entry point that names an engine class registers it
under the entry point's name (unless its ``@register_engine`` did so already), one that
names a module is imported. A plugin that fails to load is left out with a logged warning.
"""

from __future__ import annotations

import inspect
from typing import Any

from ..._plugins import ENGINE_GROUP, load_entry_points
from ...errors import InvalidTypeError
from . import base

__all__ = ["load_engine_plugins"]


def _register(name: str, obj: Any) -> None:
    if inspect.ismodule(obj):
        return  # importing it ran its @register_engine decorators
    if not inspect.isclass(obj):
        raise InvalidTypeError(f"entry point {name!r} must name an engine class or a module, "
                               f"got {type(obj).__name__}")
    if obj not in base._REGISTRY.values():
        base.register_engine(name)(obj)  # checks its from_network


def load_engine_plugins() -> None:
    """Load the ``feedbackopt.engines`` entry points (once; see :mod:`feedbackopt._plugins`)."""
    load_entry_points(ENGINE_GROUP, _register)


load_engine_plugins()
