"""The one layer that talks to QP solvers: arrays in, a checked solution out.

Every QP of the library has the form

.. math::

    \\min_x \\tfrac12 x^T H x + f^T x \\quad \\text{s.t.}\\quad
    x_{lo} \\le x \\le x_{hi},\\qquad r_{lo} \\le R x \\le r_{hi}

with infinite bounds allowed; ``H`` and ``R`` may be dense arrays or ``scipy.sparse``
matrices. :class:`StepQP` keeps one persistent workspace (DAQP's ``daqp.Model``,
updated in place each step, box rows as simple bounds); the other backends go through
``qpsolvers``. Whatever the backend, every answer is *verified* here (primal
feasibility, multiplier signs and complementarity, stationarity residual) before it is
returned: a wrong answer raises :class:`~feedbackopt.errors.SolverError`, it never
becomes a step. Answers of the iterative backends (OSQP, PIQP, Clarabel, ProxQP, ...) are
first *polished*: the equality-constrained QP on their active set is solved directly
(the set refined a few times), which makes them exact to round-off when the active set is
right; if that does not settle, their own answer is used if it verifies.

The layer, by concern:

* :mod:`.registry`: the installed backends, ``solver=`` names and ``"auto"``;
* :mod:`.verify`: the KKT verification of every answer;
* :mod:`.workspace`: :class:`StepQP`, the persistent workspace of the step QP (DAQP);
* :mod:`.daqp_c`: DAQP's C workspace, driven without its Python wrapper;
* :mod:`.qpsolvers_backend`: the ``qpsolvers`` backends and the polishing of their answers;
* :mod:`.once`: one-off solves, projections, warm-started dense solves;
* :mod:`.solution`: :class:`QPSolution` and the tolerances;
* at feeder scale, the step QP over capability polygons: :mod:`.polygon_dual` (its dual, the
  polygons by projection, :mod:`.polygon_geometry`), :mod:`.structured` (its reduced space)
  and :mod:`.ldp` (their least-distance QPs).

This package imports nothing from :mod:`feedbackopt.sets` or the controllers: it is the
bottom floor of the house.
"""

from .once import project_onto, solve_dense_warm, solve_qp_once, sparse_if_large_and_mostly_zero
from .qpsolvers_backend import _BACKEND_SETTINGS, _polish, _solve_qpsolvers
from .registry import (
    _DAQP_SETTINGS,
    AUTO_DENSE_MAX_VARS,
    AUTO_SPARSE_SOLVER,
    SOLVER_HINTS,
    _import_daqp,
    available_solvers,
    check_solver_name,
    resolve_solver,
)
from .solution import DUAL_TOL, PRIMAL_TOL, QPSolution, _is_sparse
from .verify import _Buffers, _check, _kkt_residuals, _raise_unverified, _verify_small, verify_solution
from .workspace import StepQP

__all__ = [
    "AUTO_DENSE_MAX_VARS",
    "AUTO_SPARSE_SOLVER",
    "DUAL_TOL",
    "PRIMAL_TOL",
    "QPSolution",
    "SOLVER_HINTS",
    "StepQP",
    "available_solvers",
    "check_solver_name",
    "project_onto",
    "resolve_solver",
    "solve_dense_warm",
    "solve_qp_once",
    "sparse_if_large_and_mostly_zero",
    "verify_solution",
]
# the layer's internals that tests and benchmarks reach through feedbackopt._qp
_internals = (_BACKEND_SETTINGS, _Buffers, _DAQP_SETTINGS, _check, _import_daqp, _is_sparse,
              _kkt_residuals, _polish, _raise_unverified, _solve_qpsolvers, _verify_small)
