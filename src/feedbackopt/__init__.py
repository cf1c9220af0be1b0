"""feedbackopt: feedback optimization controllers with input and output constraints.

The loop is the architecture: a :class:`Problem` (cost, input set, output set), a
:class:`Plant` (input -> measured output), a controller (measurement -> next
input) and :func:`simulate`, which runs the loop and returns a :class:`Result`.
"""

from . import analysis, errors
from .controllers import Controller, Penalty, PrimalDual, ProjectedGradient, StepInfo
from .plants import Plant, StaticPlant
from .problem import Cost, Problem
from .sets import Box, ConstraintSet, Polyhedron
from .simulate import Result, simulate

__version__ = "0.1.0"

__all__ = [
    "Box",
    "Polyhedron",
    "ConstraintSet",
    "Cost",
    "Problem",
    "Plant",
    "StaticPlant",
    "Controller",
    "StepInfo",
    "ProjectedGradient",
    "PrimalDual",
    "Penalty",
    "simulate",
    "Result",
    "analysis",
    "errors",
    "__version__",
]
