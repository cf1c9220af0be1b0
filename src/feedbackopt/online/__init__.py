"""Online operation: the controller beside a running system.

:class:`Runner` is :func:`feedbackopt.simulate` with the world outside: a :class:`Source` of
measurements and a :class:`Sink` for set-points where ``simulate`` has a plant, a clock where
it has a loop counter, the same controllers, :class:`~feedbackopt.Result` and statuses.
"""

from ._resume import resume, resume_point
from .clocks import Clock, SimulatedClock, WallClock
from .log import read_log, to_parquet
from .plotting import plot_log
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
from .result import FAULTS, OnlineResult
from .runner import Runner

__all__ = [
    "FAULTS",
    "Clock",
    "OnlineResult",
    "Runner",
    "SimulatedClock",
    "WallClock",
    "plot_log",
    "read_log",
    "resume",
    "resume_point",
    "to_parquet",
    "AsyncSink",
    "AsyncSource",
    "PlantIO",
    "SetpointRejected",
    "Sink",
    "Source",
    "is_async_sink",
    "is_async_source",
]
