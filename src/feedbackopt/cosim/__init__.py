"""Co-simulation: feedbackopt controllers inside a mosaik world (``pip install 'feedbackopt[cosim]'``).

* :class:`~feedbackopt.cosim.mosaik.ControllerSimulator`: a ``mosaik_api_v3.Simulator``
  around any feedbackopt controller; inputs are the measured outputs by label, outputs
  the set-points by label;
* :mod:`feedbackopt.cosim.scenario`: a world of mosaik-pandapower-2 (a SimBench LV
  grid) and mosaik-csv (load and PV profiles) with such a controller.

``import feedbackopt.cosim`` does not import mosaik; the names below load it on first use.
"""

from __future__ import annotations

from typing import Any

__all__ = ["ControllerSimulator", "controller_meta"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        try:
            from . import mosaik as _mosaik
        except ImportError as exc:  # mosaik-api-v3 missing
            from ..errors import MissingDependencyError

            raise MissingDependencyError(
                f"feedbackopt.cosim.{name} needs mosaik-api-v3: pip install 'feedbackopt[cosim]' "
                f"({exc})") from exc
        return getattr(_mosaik, name)
    raise AttributeError(f"module 'feedbackopt.cosim' has no attribute {name!r}")
