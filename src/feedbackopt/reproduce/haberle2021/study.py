"""The whole study: run everything, then write the figures and tables (:func:`run_study`)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .appendix import flow_reference, lemma6_table
from .claims import Measurements, judge_claims
from .reference import reference_optimum
from .report import claims_markdown, summary_frame, summary_markdown
from .runs import RunSpec, execute, global_convergence, study_runs
from .tuning import tuning_sweep

logger = logging.getLogger(__name__)

__all__ = ["measure", "run_study", "write_outputs"]


def _progress(total: int, enabled: bool) -> tuple[Callable[[str], None], Callable[[], None]]:
    if not enabled:
        return (lambda what: None), (lambda: None)
    from tqdm.auto import tqdm

    bar = tqdm(total=total, desc="haberle2021", unit="task", disable=None)  # on a terminal only

    def tick(what: str) -> None:
        bar.set_postfix_str(what)
        bar.update(1)

    return tick, bar.close


def measure(specs: list[RunSpec], *, quick: bool = False, tuning: bool = False,
            progress: bool = False, tick: Callable[[str], None] | None = None) -> Measurements:
    """Run the study's runs, the flow, Lemma 6, the grid of starts and (optionally) the sweep.

    Parameters
    ----------
    specs : list of RunSpec
        The runs of the summary (:func:`study_runs`).
    quick : bool
        Reduced flow, grid and sweep (for tests).
    tuning : bool
        Also run the tuning sweep.
    progress : bool
        Show the tuning sweep's progress bar.
    tick : callable, optional
        Called with a short description after each task.

    Returns
    -------
    Measurements
    """
    step = tick if tick is not None else (lambda what: None)
    reference = reference_optimum(16 if quick else 64)
    step("reference optimum")
    xi_cache: dict[float, float] = {}
    records = []
    for spec in specs:
        records.append(execute(spec, reference, xi_cache))
        step(spec.label)
    flow = flow_reference(dt=2e-3 if quick else 5e-4)
    lemma6 = lemma6_table()
    step("flow and Lemma 6")
    convergence = global_convergence((0.1, 1.0) if quick else (0.01, 0.1, 1.0, 10.0),
                                     n_grid=5 if quick else 11, reference=reference)
    step("grid of starts")
    sweep = tuning_sweep(reference, quick=quick, progress=progress) if tuning else None
    step("tuning sweep" if tuning else "no tuning sweep")
    return Measurements(records, reference, flow, lemma6, convergence, sweep)


def write_outputs(m: Measurements, out: Path) -> tuple[dict[str, Path], Any, list[Any]]:
    """Write ``summary.csv``, ``summary.md``, ``claims.md`` and the figures into ``out``.

    Parameters
    ----------
    m : Measurements
        What :func:`measure` returned.
    out : Path
        An existing folder.

    Returns
    -------
    files : dict
        Name -> path of every file written.
    frame : pandas.DataFrame
        The summary table.
    items : list of Claim
        The measured claims.
    """
    from . import figures

    files: dict[str, Path] = {}
    frame = summary_frame(m.records)
    files["summary.csv"] = out / "summary.csv"
    frame.to_csv(files["summary.csv"], index=False)
    files["summary.md"] = out / "summary.md"
    files["summary.md"].write_text(summary_markdown(frame, m.reference), encoding="utf-8")
    items = judge_claims(m.records, m.reference, m.flow, m.lemma6, m.convergence, m.tuning)
    files["claims.md"] = out / "claims.md"
    files["claims.md"].write_text(claims_markdown(items, m.reference), encoding="utf-8")
    fig2 = figures.figure2(m.records, m.flow.result, m.reference)
    for ext in ("png", "pdf"):
        files[f"fig2.{ext}"] = out / f"fig2.{ext}"
        fig2.savefig(files[f"fig2.{ext}"], dpi=150)
    files["fig3.png"] = out / "fig3.png"
    figures.figure3(m.records, m.reference).savefig(files["fig3.png"], dpi=150)
    if m.tuning is not None:
        files["tuning.png"] = out / "tuning.png"
        figures.tuning_figure(m.tuning).savefig(files["tuning.png"], dpi=150)
    return files, frame, items


def run_study(
    out_dir: str | Path,
    *,
    quick: bool = False,
    tuning: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the numerical study of section V and write its figures and tables.

    Writes ``fig2.png``, ``fig2.pdf``, ``fig3.png``, ``summary.csv``, ``summary.md``,
    ``claims.md`` and, with ``tuning=True``, ``tuning.png`` into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Output folder (created if missing).
    quick : bool
        A reduced set of runs and shorter sweeps (for tests); the files keep their form.
    tuning : bool
        Also sweep alpha (new scheme) and (gamma, rho) (saddle point) and write
        ``tuning.png``.
    progress : bool
        Show a progress bar (tqdm, on stderr).

    Returns
    -------
    dict
        ``files`` (name -> Path), ``records`` (list of :class:`RunRecord`), ``summary``
        (DataFrame), ``reference`` (:class:`ReferenceOptimum`), ``flow``
        (:class:`FlowReference`), ``lemma6`` (rows), ``convergence``, ``claims``
        (list of :class:`Claim`), ``tuning`` (:class:`TuningResult` or None) and
        ``elapsed_s``.
    """
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    specs = study_runs(quick)
    tick, close = _progress(len(specs) + 5, progress)
    m = measure(specs, quick=quick, tuning=tuning, progress=progress, tick=tick)
    files, frame, items = write_outputs(m, out)
    tick("figures")
    close()
    elapsed = time.perf_counter() - t_start
    logger.info("haberle2021 study written to %s in %.1f s", out, elapsed)
    return {"files": files, "records": list(m.records), "summary": frame,
            "reference": m.reference, "flow": m.flow, "lemma6": list(m.lemma6),
            "convergence": m.convergence, "claims": items, "tuning": m.tuning,
            "elapsed_s": elapsed}
