"""What the online runner needs from the world outside: a source of measurements and a sink
for set-points.

A :class:`Source` returns the measured output ``y`` (n,) when asked; a :class:`Sink` takes a
set-point ``u`` (p,) and returns what the device really applied (``None`` when it cannot say).
Both exist in a plain and an asyncio form; the runner accepts either and calls the async
form inside its own event loop. Devices (SunSpec over Modbus), co-simulations (mosaik) and
:class:`PlantIO` (any :class:`feedbackopt.Plant`) are adapters to these two protocols,
nothing more: they know their protocol, the runner knows the loop.

Contract
--------
``read() -> y``
    A float vector of shape (n,), in the order of the problem's outputs. NaN marks an entry
    the device did not deliver (the runner's ``missing`` policy decides what happens). A
    ``TimeoutError`` (or a read that takes longer than the runner's ``read_timeout``) is a
    late measurement; any other exception is a failed read (held set-point, counted).
``write(u) -> applied u or None``
    Send the set-point ``u`` (p,). Return the input the device applied (after its own
    clipping or rate limit, read back where the device can report it), or ``None`` if it
    cannot say (the runner then assumes ``u`` was applied). Raise
    :class:`SetpointRejected` when the device refuses the set-point (the runner keeps the
    last applied input); any other exception counts as a rejected write too.
``labels`` (optional)
    ``source.labels`` / ``sink.labels``: a sequence of names of y's / u's entries, used for
    the log's columns and the dashboard. An object that is both source and sink (like
    :class:`PlantIO`) names u's entries ``input_labels``; the sink's ``input_labels`` win
    over its ``labels``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InvalidTypeError, PlantError

FloatArray = NDArray[np.float64]

__all__ = [
    "AsyncSink",
    "AsyncSource",
    "PlantIO",
    "SetpointRejected",
    "Sink",
    "Source",
    "is_async_sink",
    "is_async_source",
]


class SetpointRejected(PlantError):  # noqa: N818 - names what the device did
    """Raised by a sink whose device refused a set-point (the runner counts it and holds u)."""


@runtime_checkable
class Source(Protocol):
    """A synchronous source of measurements: ``read() -> y`` (n,), NaN where missing."""

    def read(self) -> ArrayLike:
        """Return the newest measured output y (n,)."""
        ...


@runtime_checkable
class AsyncSource(Protocol):
    """An asyncio source of measurements: ``await read() -> y`` (n,), NaN where missing."""

    async def read(self) -> ArrayLike:
        """Return the newest measured output y (n,)."""
        ...


@runtime_checkable
class Sink(Protocol):
    """A synchronous sink for set-points: ``write(u) -> applied u (p,) or None``."""

    def write(self, u: FloatArray) -> ArrayLike | None:
        """Send set-point ``u`` (p,); return what was applied, or None if unknown."""
        ...


@runtime_checkable
class AsyncSink(Protocol):
    """An asyncio sink for set-points: ``await write(u) -> applied u (p,) or None``."""

    async def write(self, u: FloatArray) -> ArrayLike | None:
        """Send set-point ``u`` (p,); return what was applied, or None if unknown."""
        ...


def _is_coroutine_method(obj: Any, name: str) -> bool:
    import inspect

    method = getattr(obj, name, None)
    return method is not None and inspect.iscoroutinefunction(method)


def is_async_source(source: Any) -> bool:
    """True if ``source.read`` is a coroutine function (an :class:`AsyncSource`).

    Parameters
    ----------
    source : object
        A source.

    Returns
    -------
    bool
    """
    return _is_coroutine_method(source, "read")


def is_async_sink(sink: Any) -> bool:
    """True if ``sink.write`` is a coroutine function (an :class:`AsyncSink`).

    Parameters
    ----------
    sink : object
        A sink.

    Returns
    -------
    bool
    """
    return _is_coroutine_method(sink, "write")


class PlantIO:
    """A source and a sink made from any :class:`feedbackopt.Plant`.

    ``write(u)`` applies ``u`` to the plant (``plant.apply(u)``) and keeps the measurement;
    ``read()`` returns the measurement of the last applied input. Use the same object as
    both ``source`` and ``sink`` of a :class:`~feedbackopt.online.Runner`; with a
    :class:`~feedbackopt.online.SimulatedClock` the run is :func:`feedbackopt.simulate`'s
    loop, step for step.

    Parameters
    ----------
    plant : Plant
        Anything with ``apply(u) -> y``.
    u0 : array_like (p,), optional
        An input applied at construction so that the first ``read()`` has a measurement;
        without it the first ``read()`` raises until ``write`` was called once.
    reset : bool
        Call ``plant.reset()`` (if it has one) at construction.

    Attributes
    ----------
    plant : Plant
        The wrapped plant.
    labels : list of str or None
        ``plant.output_names`` if the plant has them (the source's labels).
    input_labels : list of str or None
        ``plant.input_names`` if the plant has them.
    """

    def __init__(self, plant: Any, *, u0: ArrayLike | None = None, reset: bool = True) -> None:
        if not callable(getattr(plant, "apply", None)):
            raise InvalidTypeError(f"plant must have an apply(u) method, got {type(plant).__name__}")
        self.plant = plant
        self._y: FloatArray | None = None
        self.labels: list[str] | None = _names(plant, "output_names")
        self.input_labels: list[str] | None = _names(plant, "input_names")
        if reset and callable(getattr(plant, "reset", None)):
            plant.reset()
        if u0 is not None:
            self.write(np.asarray(u0, dtype=np.float64))

    def read(self) -> FloatArray:
        """The measured output y (n,) after the last applied input."""
        if self._y is None:
            raise PlantError("PlantIO.read(): no input applied yet (pass u0 or write(u) first)")
        return self._y.copy()

    def write(self, u: FloatArray) -> FloatArray:
        """Apply ``u`` to the plant; returns ``u`` (a plant applies what it is given)."""
        u = np.array(u, dtype=np.float64)
        self._y = np.asarray(self.plant.apply(u), dtype=np.float64)
        return u


def _names(plant: Any, attr: str) -> list[str] | None:
    """``plant.<attr>`` (a list, or a method returning one) as strings; None if it has none."""
    names = getattr(plant, attr, None)
    try:
        if callable(names):
            names = names()
        return None if names is None else [str(v) for v in names]
    except Exception:  # noqa: BLE001 - names are a convenience: the entries get numbered instead
        return None


def labels_of(obj: Any, size: int, prefix: str, *, attr: str = "labels") -> list[str]:
    """``obj.<attr>`` if it is a sequence of ``size`` strings, else ``prefix[i]`` names."""
    labels = getattr(obj, attr, None)
    if isinstance(labels, Sequence) and not isinstance(labels, str) and len(labels) == size:
        return [str(v) for v in labels]
    return [f"{prefix}[{i}]" for i in range(size)]
