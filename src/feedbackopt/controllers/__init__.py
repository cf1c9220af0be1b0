"""Controllers: map the current input and the measured output to the next input."""

from .base import Controller, StepInfo
from .penalty import Penalty
from .primal_dual import PrimalDual
from .projected_gradient import ProjectedGradient
from .registry import (
    CONTROLLER_ALIASES,
    controller_class,
    controller_names,
    controller_options,
    make_controller,
    register_controller,
    resolve_controller_name,
)
from .zeroth_order import ZerothOrder

__all__ = [
    "Controller",
    "StepInfo",
    "ProjectedGradient",
    "PrimalDual",
    "Penalty",
    "ZerothOrder",
    "register_controller",
    "controller_class",
    "controller_names",
    "controller_options",
    "make_controller",
    "resolve_controller_name",
    "CONTROLLER_ALIASES",
]
