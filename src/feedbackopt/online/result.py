"""The record of an online run: a :class:`feedbackopt.Result` with the clock and the faults."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..result import Result

FloatArray = NDArray[np.float64]

#: every fault the runner classifies, in the order of the counters
FAULTS: tuple[str, ...] = (
    "late", "read_error", "missing_held", "missing_skipped", "out_of_bounds", "rejected",
    "clipped", "bad_readback", "overrun",
)

__all__ = ["FAULTS", "OnlineResult"]


def _attributes_section(doc: str) -> str:
    """The entries of a numpydoc Attributes section (raw, indented as in the class)."""
    head = "Attributes\n    ----------\n"
    if head not in doc:
        return ""
    return doc.split(head, 1)[1].rstrip() + "\n"


@dataclass
class OnlineResult(Result):
    """What :meth:`feedbackopt.online.Runner.run` returns: a :class:`~feedbackopt.Result` plus
    the times, the ticks and the fault counters.

    The inherited arrays hold the ticks on which the controller stepped (a faulty tick that
    held the set-point adds no row): ``u[j]`` is the input in effect when ``y[j]`` was measured,
    ``u[j + 1]`` what the sink applied after step j. The log has every tick.

    Attributes
    ----------
    time : ndarray (k+1,)
        Clock time of each measurement ``y[j]`` (NaN where the run ended before measuring).
    tick : ndarray (k+1,) of int
        Tick (period) index of each measurement (-1 where none).
    u_requested : ndarray (k, p)
        The set-point each controller step sent to the sink (``u[j + 1]`` is what was applied).
    faults : dict of str to int
        How often each fault of :data:`FAULTS` occurred.
    n_ticks : int
        Ticks (periods) run, faulty ones included.
    log_path : str or None
        The log directory, if the run was logged.
    events : list of (int, float, str, str)
        ``(tick, time, fault, reason)`` for each fault, in order.
    """

    time: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)
    tick: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64), repr=False)
    u_requested: FloatArray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)
    faults: dict[str, int] = field(default_factory=lambda: dict.fromkeys(FAULTS, 0))
    n_ticks: int = 0
    log_path: str | None = None
    events: list[tuple[int, float, str, str]] = field(default_factory=list, repr=False)

    @property
    def n_faults(self) -> int:
        """Faults of every kind together."""
        return int(sum(self.faults.values()))

    def fault_summary(self) -> str:
        """The nonzero fault counters in one line (``"none"`` if there were none)."""
        parts = [f"{name} {count}" for name, count in self.faults.items() if count]
        return ", ".join(parts) if parts else "none"

    @classmethod
    def from_result(cls, result: Result, **extra: Any) -> OnlineResult:
        """An OnlineResult with ``result``'s fields and the online ones in ``extra``."""
        from dataclasses import fields

        base = {f.name: getattr(result, f.name) for f in fields(Result)}
        return cls(**base, **extra)


# the inherited fields are documented where they are defined (and stay in step with them)
OnlineResult.__doc__ = ((OnlineResult.__doc__ or "").rstrip() + "\n"
                        + _attributes_section(Result.__doc__ or "") + "    ")
