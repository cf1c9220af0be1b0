"""Online operation: the controller beside a running system.

:class:`Runner` is :func:`feedbackopt.simulate` with the world outside: a :class:`Source` of
measurements and a :class:`Sink` for set-points where ``simulate`` has a plant, a clock where
it has a loop counter, the same controllers, :class:`~feedbackopt.Result` and statuses.
"""

from .protocols import (
    AsyncSink,
    AsyncSource,
    PlantIO,
    SetpointRejected,
    Sink,
    Source,
    is_async_sink,
    is_async_source,
)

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
