"""The registry of controllers: one place that the CLI, the day of operation, the examples
and the reproduction read, so that a new controller reaches all of them by one decorator.

>>> from feedbackopt.controllers import controller_names
>>> controller_names()
['penalty', 'primal-dual', 'projected-gradient', 'zeroth-order']
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

from ..errors import InvalidArgumentError, InvalidTypeError

if TYPE_CHECKING:
    from ..problem import Problem
    from .base import Controller

__all__ = ["register_controller", "controller_class", "controller_names", "make_controller"]

_REGISTRY: dict[str, type] = {}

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


def controller_names() -> list[str]:
    """The registered controller names, sorted.

    Returns
    -------
    list of str
    """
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
    try:
        return _REGISTRY[name]  # type: ignore[return-value]
    except (KeyError, TypeError):
        raise InvalidArgumentError(
            f"unknown controller {name!r}; the controllers are {controller_names()}"
        ) from None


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
