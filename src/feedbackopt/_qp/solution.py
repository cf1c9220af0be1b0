"""What every QP of the layer returns (:class:`QPSolution`) and the tolerances it is checked to."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Matrix = Any  # ndarray or scipy.sparse matrix

__all__ = ["DUAL_TOL", "PRIMAL_TOL", "QPSolution"]

# verification tolerances, relative to the scale of the data (see verify_solution)
PRIMAL_TOL = 1e-7
DUAL_TOL = 1e-7


@dataclass(slots=True)  # not frozen: a frozen __init__ costs a microsecond per step (hot path)
class QPSolution:
    """Solution of one QP (treat as read-only).

    Attributes
    ----------
    x : ndarray or None
        Primal solution (None when infeasible or failed).
    multipliers : ndarray
        Signed multipliers, simple bounds first, then rows: > 0 where the upper bound
        is active, < 0 where the lower bound is active (DAQP's convention), so that
        ``H x + f + [lam_bounds; R^T lam_rows] = 0``.
    n_var_bounds : int
        How many of them belong to simple bounds.
    status : str
        "optimal", "infeasible" or "failed".
    solver : str
        The backend that produced it.
    """

    x: FloatArray | None
    multipliers: FloatArray
    n_var_bounds: int
    status: str
    solver: str = "daqp"

    @property
    def var_multipliers(self) -> FloatArray:
        """Signed multipliers of the simple bounds."""
        return self.multipliers[: self.n_var_bounds]

    @property
    def row_multipliers(self) -> FloatArray:
        """Signed multipliers of the rows."""
        return self.multipliers[self.n_var_bounds:]



def _is_sparse(a: Any) -> bool:
    return not isinstance(a, np.ndarray) and hasattr(a, "tocsc")
