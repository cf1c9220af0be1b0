"""feedbackopt: feedback optimization controllers with input and output constraints.

The loop is the architecture: a :class:`Problem` (cost, input set, output set), a
:class:`Plant` (input -> measured output), a controller (measurement -> next
input) and :func:`simulate`, which runs the loop and returns a :class:`Result`.
"""

import logging as _logging

from . import analysis, errors, flow, plotting, sensitivity  # plotting imports matplotlib lazily
from .controllers import Controller, Penalty, PrimalDual, ProjectedGradient, StepInfo
from .plants import LTIPlant, NoisyPlant, ODEPlant, Plant, StaticPlant
from .problem import Cost, Problem
from .sets import Box, ConstraintSet, Polyhedron
from .simulate import Result, simulate
from .sweeps import SweepResult, parameter_grid, sweep

__version__ = "0.2.0"

# the library logs; it never prints (applications configure handlers)
_logging.getLogger(__name__).addHandler(_logging.NullHandler())

__all__ = [
    "Box",
    "Polyhedron",
    "ConstraintSet",
    "Cost",
    "Problem",
    "Plant",
    "StaticPlant",
    "LTIPlant",
    "ODEPlant",
    "NoisyPlant",
    "Controller",
    "StepInfo",
    "ProjectedGradient",
    "PrimalDual",
    "Penalty",
    "simulate",
    "Result",
    "sweep",
    "parameter_grid",
    "SweepResult",
    "analysis",
    "plotting",
    "sensitivity",
    "flow",
    "errors",
    "__version__",
]
