"""Controllers: map the current input and the measured output to the next input."""

from .base import Controller, StepInfo
from .penalty import Penalty
from .primal_dual import PrimalDual
from .projected_gradient import ProjectedGradient

__all__ = ["Controller", "StepInfo", "ProjectedGradient", "PrimalDual", "Penalty"]
