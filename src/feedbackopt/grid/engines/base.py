"""The contract of a power-flow engine and the registry of engines.

An engine holds one built model of a network, takes the set-points of the
controllable units, runs one AC power flow and reports what it computes
(:class:`PowerFlowResult`), the :class:`~feedbackopt.grid.linearization.Linearization`
of that solution, and a description of its inputs and outputs
(:class:`EngineDescription`), which is all :class:`~feedbackopt.grid.plant.GridPlant`
reads from it.

A new engine is one new module in this package: a class that satisfies
:class:`Engine`, decorated with ``@register_engine("name")`` and with a classmethod
``from_network(network, **options)``; :func:`make_engine`, the plant and the CLI's
``--engine`` choices read the registry.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, TypeVar, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from ...errors import InvalidArgumentError

if TYPE_CHECKING:
    import pandas as pd

    from ..linearization import Linearization

__all__ = ["DEFAULT_ENGINE", "Engine", "EngineDescription", "PowerFlowResult", "end_loadings",
           "engine_class", "engine_names", "make_engine", "register_engine"]

FloatArray = NDArray[np.float64]

#: the engine a network runs on unless asked otherwise (Python and CLI alike)
DEFAULT_ENGINE = "power-grid-model"


@dataclass(frozen=True)
class PowerFlowResult:
    """What one power flow reports, in the units of :class:`GridPlant`'s outputs.

    Attributes
    ----------
    vm_pu : ndarray (n_buses,)
        Bus voltage magnitudes (pu).
    line_loading, transformer_loading : ndarray
        Loading as the engine reports it (1.0 = 100 %).
    losses : float
        Active-power losses of all branches (W).
    source_power : complex
        Power drawn from the upstream grid, summed over the sources (W + j var).
    line_loading_from, line_loading_to : ndarray, optional
        Each line's loading at its from end and at its to end (``line_loading`` is their
        maximum), from the engine's own branch currents; None if the engine does not say.
    """

    vm_pu: FloatArray
    line_loading: FloatArray
    transformer_loading: FloatArray
    losses: float
    source_power: complex = 0j
    line_loading_from: FloatArray | None = None
    line_loading_to: FloatArray | None = None


def end_loadings(loading: FloatArray, i_from: FloatArray, i_to: FloatArray
                 ) -> tuple[FloatArray, FloatArray]:
    """Each end's loading from the engine's loading and the two end currents.

    Parameters
    ----------
    loading : ndarray
        The engine's loading ``max(i_from, i_to) / rating`` (the same rating at both ends).
    i_from, i_to : ndarray
        The current magnitudes at the two ends (any one unit).

    Returns
    -------
    (ndarray, ndarray)
        ``loading * i_end / max(i_from, i_to)`` for the from and the to end (0 where both
        currents are 0).
    """
    top = np.maximum(i_from, i_to)
    per_current = np.divide(loading, top, out=np.zeros_like(top, dtype=float), where=top > 0)
    return per_current * i_from, per_current * i_to


@dataclass(frozen=True)
class EngineDescription:
    """The inputs and outputs of an engine, as :class:`GridPlant` exposes them.

    Attributes
    ----------
    network : object
        The network the engine was built from (a :class:`GridNetwork` or a
        pandapower net), for readers such as the day of operation.
    n_buses, n_lines, n_transformers : int
        Sizes of the voltage, line-loading and transformer-loading outputs.
    units : pandas.DataFrame
        One row per controllable unit, the columns of
        :attr:`GridNetwork.generators` (SI units; ``bus`` as the network labels it).
    v_min, v_max : ndarray (n_buses,)
        Voltage band of each output bus (pu).
    line_max_loading, transformer_max_loading : ndarray
        Loading limits (1.0 = 100 %).
    bus_labels : list of str
        A label for each output bus (the network's bus index).
    notes : tuple of str
        What the engine leaves out or models differently (isolated buses, gens
        without voltage control, ...), for the user to read.
    line_labels, transformer_labels : list of str
        A label for each output line / transformer (the network's index); empty:
        their positions.
    """

    network: Any
    n_buses: int
    n_lines: int
    n_transformers: int
    units: pd.DataFrame
    v_min: FloatArray
    v_max: FloatArray
    line_max_loading: FloatArray
    transformer_max_loading: FloatArray
    bus_labels: list[str]
    notes: tuple[str, ...] = field(default_factory=tuple)
    line_labels: list[str] = field(default_factory=list)
    transformer_labels: list[str] = field(default_factory=list)


@runtime_checkable
class Engine(Protocol):
    """What :class:`~feedbackopt.grid.plant.GridPlant` needs from a power-flow engine.

    Attributes
    ----------
    name : str
        The registry name (set by :func:`register_engine`).
    n_units : int
        Number m of controllable units; set-points are ``p, q`` of length m.
    n_power_flows : int
        Power flows run so far.
    s_base : float
        Base power (VA) of the per-unit system of :meth:`linearization`.
    """

    name: str
    n_units: int
    n_power_flows: int

    @property
    def s_base(self) -> float:
        """Base power (VA) of the per-unit system."""
        ...

    def solve(self, p: FloatArray, q: FloatArray) -> PowerFlowResult:
        """Run one power flow at unit set-points ``p`` (W), ``q`` (var).

        Raises :class:`~feedbackopt.errors.PlantError` when it does not converge.
        """
        ...

    def linearization(self) -> Linearization:
        """The linearization of the last solved power flow."""
        ...

    def set_loads(self, p: FloatArray, q: FloatArray) -> None:
        """Change the uncontrolled loads (W, var)."""
        ...

    def describe(self) -> EngineDescription:
        """Sizes, limits, labels and modelling notes of the outputs and units."""
        ...


_REGISTRY: dict[str, type] = {}
_DISCOVERED = False
T = TypeVar("T", bound=type)


def register_engine(name: str) -> Callable[[T], T]:
    """Class decorator: register an engine class under ``name``.

    Parameters
    ----------
    name : str
        The name :func:`make_engine`, :class:`GridPlant` and the CLI accept.

    Returns
    -------
    callable
        The decorator; it sets ``cls.name = name`` and returns the class.
    """
    if not isinstance(name, str) or not name:
        raise InvalidArgumentError(f"an engine name must be a non-empty string, got {name!r}")

    def decorate(cls: T) -> T:
        if not callable(getattr(cls, "from_network", None)):
            raise InvalidArgumentError(
                f"engine class {cls.__name__} needs a classmethod from_network(network, **options)"
            )
        other = _REGISTRY.get(name)
        if other is not None and other is not cls and other.__qualname__ != cls.__qualname__:
            raise InvalidArgumentError(f"engine name {name!r} is taken by {other.__name__}")
        cls.name = name  # type: ignore[attr-defined]
        _REGISTRY[name] = cls
        return cls

    return decorate


def _discover() -> None:
    """Import every module of this package once, so that their engines register."""
    global _DISCOVERED
    if _DISCOVERED:
        return
    _DISCOVERED = True
    package = __name__.rsplit(".", 1)[0]
    path = importlib.import_module(package).__path__
    for info in pkgutil.iter_modules(path):
        if not info.name.startswith("_") and info.name != "base":
            importlib.import_module(f"{package}.{info.name}")


def engine_names() -> list[str]:
    """The registered engine names, the default first.

    Returns
    -------
    list of str
    """
    _discover()
    return sorted(_REGISTRY, key=lambda n: (n != DEFAULT_ENGINE, n))


def engine_class(name: str) -> type:
    """The engine class registered under ``name``.

    Parameters
    ----------
    name : str
        A registered name (see :func:`engine_names`).

    Returns
    -------
    type

    Raises
    ------
    InvalidArgumentError
        If no engine has that name (the message lists the names).
    """
    _discover()
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        names = ", ".join(repr(n) for n in engine_names())
        raise InvalidArgumentError(f"engine must be one of {names}, got {name!r}") from None


def make_engine(network: Any, engine: str = DEFAULT_ENGINE, **options: Any) -> Engine:
    """Build the engine named ``engine`` for ``network``.

    Parameters
    ----------
    network : GridNetwork or pandapowerNet
        The network; each engine converts what it does not read natively.
    engine : str
        A registered engine name (:func:`engine_names`), by default
        :data:`DEFAULT_ENGINE`.
    **options
        Passed to the engine's ``from_network``.

    Returns
    -------
    Engine

    Raises
    ------
    InvalidArgumentError
        For an unknown engine, or an option the engine does not take (named, with the
        options it takes), rather than a TypeError from inside the engine.
    """
    cls = engine_class(engine)
    accepted = engine_options(cls)
    unknown = [k for k in options if accepted is not None and k not in accepted]
    if unknown:
        raise InvalidArgumentError(
            f"engine {engine!r} takes no option {unknown[0]!r}; its options are "
            f"{', '.join(sorted(accepted or ())) or 'none'}")
    return cls.from_network(network, **options)  # type: ignore[attr-defined,no-any-return]


def engine_options(cls: type) -> set[str] | None:
    """The keyword options an engine class's ``from_network`` takes (None: any).

    A ``from_network(network, **options)`` that passes them on to the constructor takes
    what ``__init__`` takes after the network.

    Parameters
    ----------
    cls : type
        An engine class.

    Returns
    -------
    set of str or None
    """
    import inspect

    names: set[str] = set()
    # from_network is bound (the network first); the class's signature is __init__'s
    for fun in (cls.from_network, cls):  # type: ignore[attr-defined]
        params = list(inspect.signature(fun).parameters.values())[1:]
        forwards = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params)
        names |= {p.name for p in params if p.kind in (inspect.Parameter.KEYWORD_ONLY,
                                                         inspect.Parameter.POSITIONAL_OR_KEYWORD)}
        if not forwards:
            return names
    return None
