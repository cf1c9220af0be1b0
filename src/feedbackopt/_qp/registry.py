"""The solver registry: which QP backends are installed, what a ``solver=`` name means, ``"auto"``."""

from __future__ import annotations

from typing import Any

from ..errors import InvalidArgumentError, InvalidTypeError, MissingDependencyError

__all__ = ["AUTO_DENSE_MAX_VARS", "AUTO_SPARSE_SOLVER", "SOLVER_HINTS", "available_solvers",
           "check_solver_name", "resolve_solver"]

#: DAQP's settings for every solve of the layer (tight: the verification's tolerances are 1e-7)
_DAQP_SETTINGS = {"primal_tol": 1e-10, "dual_tol": 1e-12, "iter_limit": 2000}

#: pip command and a word on when to pick each solver (for error messages and docs)
SOLVER_HINTS: dict[str, str] = {
    "daqp": "pip install daqp  (dense active-set, warm-started; best for small and medium QPs)",
    "piqp": "pip install piqp  (sparse interior point; the default for large sparse QPs)",
    "osqp": "pip install osqp  (sparse ADMM; fast but inexact, answers are polished here)",
    "clarabel": "pip install clarabel  (sparse interior point, robust)",
    "highs": "pip install highspy  (sparse active-set / interior point)",
    "proxqp": "pip install proxsuite  (proximal ALM, dense or sparse)",
    "scs": "pip install scs  (conic splitting; low accuracy, polished here)",
}

#: "auto" uses warm-started dense DAQP (on the screened rows) for sparse data up to this many
#: variables, and always for dense data: measured with benchmarks/bench_scale.py (docs/scale.md),
#: DAQP beats every sparse backend on the feeder-like problems at p = 300 (0.6 ms against
#: 7-30 ms), PIQP beats DAQP at p = 1000 (14 ms against 43 ms); on dense data the sparse
#: backends take seconds per step from p = 300 on
AUTO_DENSE_MAX_VARS = 500
#: and the sparse backend chosen above it or for sparse data (bench_scale.py)
AUTO_SPARSE_SOLVER = "piqp"


def available_solvers() -> list[str]:
    """Names of the installed QP backends (``"daqp"`` and every ``qpsolvers`` backend)."""
    names = set()
    try:
        import daqp  # noqa: F401

        names.add("daqp")
    except ImportError:  # pragma: no cover - depends on the environment
        pass
    try:
        import qpsolvers

        names.update(qpsolvers.available_solvers)
    except ImportError:  # pragma: no cover
        pass
    return sorted(names)


def check_solver_name(solver: Any) -> str:
    """Check a solver name where it enters (a controller's ``solver=`` option).

    Parameters
    ----------
    solver : str
        ``"auto"`` or the name of a QP backend.

    Returns
    -------
    str
        The name.

    Raises
    ------
    InvalidTypeError
        If it is not a string.
    MissingDependencyError
        If the backend is a known one that is not installed (the message gives the pip
        command and a word on which solver to pick).
    InvalidArgumentError
        If the name is unknown.
    """
    if not isinstance(solver, str):
        raise InvalidTypeError(f"solver must be a string, got {type(solver).__name__}")
    if solver == "auto":
        return solver
    installed = available_solvers()
    if solver in installed:
        return solver
    if solver in SOLVER_HINTS:
        raise MissingDependencyError(
            f"solver {solver!r} is not installed: {SOLVER_HINTS[solver]}"
            + ("" if solver == "daqp" else "; qpsolvers is needed too: pip install qpsolvers")
            + ". solver='auto' picks DAQP for small dense problems and PIQP for large sparse ones."
        )
    import difflib

    close = difflib.get_close_matches(solver.lower(), ["auto", *installed, *SOLVER_HINTS], n=1)
    raise InvalidArgumentError(
        f"solver must be 'auto' or one of the installed QP solvers {installed}, got {solver!r}"
        + (f"; did you mean {close[0]!r}?" if close else "")
    )


def resolve_solver(solver: str, *, n_vars: int, sparse: bool) -> str:
    """The backend that ``solver`` stands for on a QP of the given size.

    ``"auto"`` is warm-started dense DAQP for dense data of any size and for sparse data
    with at most :data:`AUTO_DENSE_MAX_VARS` variables (densified: with output-row
    screening the QP DAQP sees is small), and :data:`AUTO_SPARSE_SOLVER` (PIQP, sparse)
    for larger sparse problems (the thresholds come from ``benchmarks/bench_scale.py``,
    see docs/scale.md). If the preferred backend is not installed the other one is used.

    Parameters
    ----------
    solver : str
        ``"auto"`` or a backend name (returned unchanged).
    n_vars : int
        Number of variables.
    sparse : bool
        Whether the QP data are ``scipy.sparse``.

    Returns
    -------
    str
        A backend name.
    """
    if solver != "auto":
        return solver
    installed = available_solvers()
    want = AUTO_SPARSE_SOLVER if (sparse and n_vars > AUTO_DENSE_MAX_VARS) else "daqp"
    if want in installed:
        return want
    for other in ("daqp", AUTO_SPARSE_SOLVER, "clarabel", "highs", "osqp", "proxqp"):
        if other in installed:
            return other
    raise MissingDependencyError(  # pragma: no cover - daqp is a core dependency
        "no QP solver is installed: pip install daqp (small dense problems) or "
        "pip install qpsolvers piqp (large sparse ones)"
    )


def _import_daqp():  # noqa: ANN202
    try:
        import daqp
    except ImportError as exc:  # pragma: no cover
        raise MissingDependencyError(f"solver 'daqp' is not installed: {SOLVER_HINTS['daqp']}") from exc
    return daqp

