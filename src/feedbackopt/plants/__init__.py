"""Plants: the physical system that maps an input u to a measured output y."""

from .base import Plant
from .dynamic import LTIPlant, ODEPlant
from .noisy import NoisyPlant
from .static import StaticPlant

__all__ = ["Plant", "StaticPlant", "LTIPlant", "ODEPlant", "NoisyPlant"]
