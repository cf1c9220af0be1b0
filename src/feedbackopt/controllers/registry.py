"""The registry of controllers: one place that the CLI, the day of operation, the examples
and the reproduction read, so that a new controller reaches all of them by one decorator.

Controllers of other packages register through the entry-point group
``feedbackopt.controllers`` (:mod:`feedbackopt._plugins`), loaded at the registry's first
use. :func:`controller_options` reads what a controller's constructor really takes,
following ``**options`` that it forwards to a base class through its MRO.

>>> from feedbackopt.controllers import controller_names
>>> controller_names()
['penalty', 'primal-dual', 'projected-gradient', 'zeroth-order']
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

from .._plugins import CONTROLLER_GROUP, load_entry_points
from ..errors import InvalidArgumentError, InvalidTypeError

if TYPE_CHECKING:
    from ..problem import Problem
    from .base import Controller

__all__ = ["CONTROLLER_ALIASES", "register_controller", "controller_class", "controller_names",
           "controller_options", "make_controller", "resolve_controller_name"]

_REGISTRY: dict[str, type] = {}

#: other names users know a controller by (the paper calls the primal-dual method a
#: saddle-point scheme): each resolves to the registered name
CONTROLLER_ALIASES: dict[str, str] = {"saddle-point": "primal-dual"}

C = TypeVar("C", bound=type)


def register_controller(name: str) -> Callable[[C], C]:
    """Class decorator: register a :class:`~feedbackopt.controllers.Controller` under ``name``.

    Parameters
    ----------
    name : str
        The name users pass to :func:`make_controller` and to the CLI, e.g. ``"projected-gradient"``.

    Returns
    -------
    callable
        The decorator; it returns the class unchanged (and sets ``cls.name`` to ``name``).

    Raises
    ------
    InvalidArgumentError
        If ``name`` is already taken by another class.
    """
    if not isinstance(name, str) or not name:
        raise InvalidTypeError(f"a controller name must be a non-empty string, got {name!r}")

    def decorate(cls: C) -> C:
        old = _REGISTRY.get(name)
        if old is not None and old is not cls and old.__qualname__ != cls.__qualname__:
            raise InvalidArgumentError(
                f"controller name {name!r} is already registered by {old.__module__}.{old.__qualname__}"
            )
        cls.name = name  # type: ignore[attr-defined]
        _REGISTRY[name] = cls
        return cls

    return decorate


def _register_plugin(name: str, obj: Any) -> None:
    """An entry point of ``feedbackopt.controllers``: a controller class, or a module of them."""
    if inspect.ismodule(obj):
        return  # importing it ran its @register_controller decorators
    from .base import Controller

    if not (inspect.isclass(obj) and issubclass(obj, Controller)):
        raise InvalidTypeError(f"entry point {name!r} must name a Controller subclass or a "
                               f"module, got {type(obj).__name__}")
    if obj not in _REGISTRY.values():
        register_controller(name)(obj)


def _load_plugins() -> None:
    load_entry_points(CONTROLLER_GROUP, _register_plugin)


def controller_names() -> list[str]:
    """The registered controller names (plugins included), sorted.

    Returns
    -------
    list of str
    """
    _load_plugins()
    return sorted(_REGISTRY)


def controller_class(name: str) -> type[Controller]:
    """The controller class registered under ``name``.

    Parameters
    ----------
    name : str
        A name from :func:`controller_names`.

    Returns
    -------
    type
        The class.

    Raises
    ------
    InvalidArgumentError
        If no controller has that name (the message lists the names).
    """
    _load_plugins()
    try:
        return _REGISTRY[resolve_controller_name(name)]  # type: ignore[return-value]
    except (KeyError, TypeError):
        raise InvalidArgumentError(
            f"unknown controller {name!r}; the controllers are {controller_names()} (aliases: "
            f"{', '.join(f'{a} = {b}' for a, b in CONTROLLER_ALIASES.items())})"
        ) from None


def resolve_controller_name(name: str) -> str:
    """The registered name of ``name``: itself, or what :data:`CONTROLLER_ALIASES` maps it to.

    Parameters
    ----------
    name : str
        A controller name or alias, e.g. ``"saddle-point"``.

    Returns
    -------
    str
        The name under which the controller is registered (``"primal-dual"``); an unknown
        name comes back unchanged (:func:`controller_class` then names the choices).
    """
    return CONTROLLER_ALIASES.get(name, name) if isinstance(name, str) else name


def controller_options(controller: type) -> tuple[dict[str, inspect.Parameter], bool]:
    """The options a controller class takes after ``problem`` and ``step_size``.

    A constructor that takes ``**options`` and forwards them to its base class takes what
    the base takes: the parameters are read along the class's MRO, from each ``__init__``
    that takes ``**options``, to the first one that does not.

    Parameters
    ----------
    controller : type
        A controller class.

    Returns
    -------
    (dict, bool)
        The option parameters by name (in the order found), and whether the class takes
        any keyword at all (every ``__init__`` up to ``object`` takes ``**options``).
    """
    found: dict[str, inspect.Parameter] = {}
    positional: list[str] = []
    for klass in controller.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        if klass is object:
            return _options_after(found, positional), True
        forwards = False
        for param in list(inspect.signature(init).parameters.values())[1:]:  # after self
            if param.kind is inspect.Parameter.VAR_KEYWORD:
                forwards = True
            elif param.kind is not inspect.Parameter.VAR_POSITIONAL and param.name not in found:
                found[param.name] = param
                if param.kind is not inspect.Parameter.KEYWORD_ONLY:
                    positional.append(param.name)
        if not forwards:
            return _options_after(found, positional), False
    return _options_after(found, positional), True  # pragma: no cover - object ends every MRO


def _options_after(found: dict[str, inspect.Parameter], positional: list[str]
                   ) -> dict[str, inspect.Parameter]:
    """``found`` without the two leading positional parameters (problem, step_size)."""
    first = set(positional[:2])
    return {n: p for n, p in found.items() if n not in first}


def make_controller(name: str, problem: Problem, *, step_size: float, **options: Any) -> Controller:
    """Build the controller registered under ``name``.

    Parameters
    ----------
    name : str
        A name from :func:`controller_names`.
    problem : Problem
        The problem.
    step_size : float
        alpha > 0.
    **options
        The controller's keyword options (``sensitivity``, ``solver``, ``dual_step_size``, ...).

    Returns
    -------
    Controller
    """
    return controller_class(name)(problem, step_size, **options)
