"""Robustness of feedback optimization to a wrong sensitivity (issue 20, item 2).

``feedbackopt reproduce robustness --out DIR`` runs the new scheme
(:class:`feedbackopt.ProjectedGradient`, eq. (6)-(7) of Häberle et al.) and the saddle-point
scheme (:class:`feedbackopt.PrimalDual`) on the example of section V and on ``lv_97bus`` with
the sensitivity scaled by a factor in [0.1, 10], rotated, with a random relative error of
growing size, frozen at a far operating point and learned (Broyden, RLS), and writes

* ``robustness.csv``: every run (converged or not, final gap, final and transient violation,
  KKT residual with the true sensitivity, the local prediction);
* ``robustness_<case>.png``: those measures against the model's relative error;
* ``claims.md``: where each scheme stops being safe, measured and predicted, and verdicts.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Any

from .cases import Case, Perturbation, lv_97bus_case, paper_case, perturbations
from .loop import LoopRecord, run_loop
from .report import write_claims, write_csv, write_figures
from .study import prediction, run_all, run_one, safe_ranges

__all__ = ["run_study", "Case", "Perturbation", "paper_case", "lv_97bus_case", "perturbations",
           "LoopRecord", "run_loop", "prediction", "run_all", "run_one", "safe_ranges"]

CASES = ("paper", "lv_97bus")


def run_study(out: Path | str, *, quick: bool = False,
              cases: tuple[str, ...] = CASES, command: str | None = None) -> dict[str, Any]:
    """Run the study and write its files into ``out``.

    Parameters
    ----------
    out : path
        The folder (created if missing).
    quick : bool
        A coarse grid of errors and shorter budgets (a smoke test). ``lv_97bus`` always runs
        the coarse grid.
    cases : tuple of str
        A subset of ``("paper", "lv_97bus")``.
    command : str, optional
        The command line recorded in ``claims.md``.

    Returns
    -------
    dict
        ``rows`` (every run), ``files`` (names written) and ``elapsed_s``.

    Raises
    ------
    InvalidArgumentError
        For an unknown case name.
    """
    from ...errors import InvalidArgumentError

    bad = [c for c in cases if c not in CASES]
    if bad:
        raise InvalidArgumentError(f"cases must be among {list(CASES)}, got {bad}")
    start = time.perf_counter()
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    built = [paper_case(quick=quick) if c == "paper" else lv_97bus_case(quick=quick)
             for c in cases]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # RLS excitation notes, relaxed steps
        # lv_97bus: the coarse grid always (a grid step costs ~100x the example's)
        rows = run_all(built, {c.name: perturbations(quick=quick or c.name == "lv_97bus")
                               for c in built})
    cmd = command or ("feedbackopt reproduce robustness --out DIR" + (" --quick" if quick else ""))
    files = [write_csv(rows, folder / "robustness.csv"),
             *write_figures(rows, folder),
             write_claims(rows, folder / "claims.md", command=cmd)]
    return {"rows": rows, "files": [f.name for f in files],
            "elapsed_s": time.perf_counter() - start}
