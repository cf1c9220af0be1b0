"""Ready-made examples to start from."""

from . import haberle2021

__all__ = ["haberle2021"]
