"""The robustness study's files: the CSV of every run, a figure per case and the verdicts."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from .study import SAFE_TRANSIENT, safe_ranges

__all__ = ["write_csv", "write_figures", "write_claims"]

_FAMILY_MARKERS = {"scaled": "o", "rotated": "s", "random": "^", "frozen": "D", "broyden": "v",
                   "rls": "P"}
_SCHEME_COLORS = {"new scheme": "tab:blue", "saddle point": "tab:red"}
_PANELS = (("final_gap", "final gap to the true optimum"),
           ("final_violation", "final output violation"),
           ("max_transient_violation", "largest transient violation (k >= 1)"),
           ("kkt_residual_true", "KKT residual with the true sensitivity"))
_UNITS = {"scaled": "factor", "rotated": "degrees", "random": "relative error",
          "frozen": "t (far point)", "broyden": "t (initial model)", "rls": "t (initial model)"}


def write_csv(rows: list[dict[str, Any]], path: Path) -> Path:
    """Every run, one row each (the columns of :func:`~.study.run_one`).

    Parameters
    ----------
    rows : list of dict
        The rows of :func:`~.study.run_all` (not empty: the first row's keys are the header).
    path : Path
        The CSV file to write (overwritten).

    Returns
    -------
    Path
        ``path``.
    """
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def write_figures(rows: list[dict[str, Any]], folder: Path) -> list[Path]:
    """One figure per case: four measures against the model's relative error at u*.

    Filled markers: converged runs; open markers: not converged (budget or error).

    Parameters
    ----------
    rows : list of dict
        The rows of :func:`~.study.run_all`.
    folder : Path
        The existing folder the figures are written into, as ``robustness_<case>.png``.

    Returns
    -------
    list of Path
        The figures written, one per case in sorted order of case names.
    """
    import matplotlib.pyplot as plt

    out = []
    for case in sorted({r["case"] for r in rows}):
        fig, axes = plt.subplots(2, 2, figsize=(10.0, 7.5))
        mine = [r for r in rows if r["case"] == case]
        for ax, (key, title) in zip(axes.ravel(), _PANELS, strict=True):
            floor = 1e-12
            for r in mine:
                value = r[key]
                if not np.isfinite(value):
                    continue
                ax.scatter(max(r["model_error"], 1e-3), max(value, floor),
                           marker=_FAMILY_MARKERS[r["family"]],
                           facecolors=_SCHEME_COLORS[r["scheme"]] if r["converged"] else "none",
                           edgecolors=_SCHEME_COLORS[r["scheme"]], s=28, alpha=0.8)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_title(title, fontsize=10)
            ax.set_xlabel("relative model error at u*  ||Jh - J||_F / ||J||_F")
        handles = [plt.Line2D([], [], ls="", marker=m, color="grey", label=f)
                   for f, m in _FAMILY_MARKERS.items()]
        handles += [plt.Line2D([], [], ls="", marker="o", color=c, label=s)
                    for s, c in _SCHEME_COLORS.items()]
        fig.legend(handles=handles, loc="lower center", ncol=8, fontsize=8)
        fig.suptitle(f"Robustness to a wrong sensitivity: {case} (open: not converged)")
        fig.tight_layout(rect=(0, 0.05, 1, 0.96))
        path = folder / f"robustness_{case}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        out.append(path)
    return out


def _range_text(r: dict[str, Any]) -> str:
    lo, hi = r["low"], r["high"]
    below = "" if r["first_unsafe_below"] is None else f", unsafe at {r['first_unsafe_below']:g}"
    above = "" if r["first_unsafe_above"] is None else f", unsafe at {r['first_unsafe_above']:g}"
    if not r["exact_safe"]:
        return "not safe even at the smallest error of the grid"
    return f"safe for {lo:g} .. {hi:g}{below}{above}"


def _claim_lines(rows: list[dict[str, Any]]) -> list[str]:
    conv = [r for r in rows if r["converged"]]
    feasible = [r for r in conv if r["final_violation"] <= 1e-6]
    far = [r for r in conv if r["model_error"] >= 0.3]
    not_kkt = [r for r in far if r["kkt_residual_true"] > 1e-6]
    lines = [
        "## Claims",
        "",
        "- **Feedback keeps the fixed points feasible with a wrong model** (the measured output "
        "enters the step). Measured: "
        f"{len(feasible)} of {len(conv)} converged runs end with a violation <= 1e-6. "
        f"Verdict: {'holds' if len(feasible) == len(conv) else 'does not hold everywhere'}.",
        "- **Feedback makes the controller robust to model errors** (the optimality part). "
        f"Measured: of {len(far)} converged runs with a model error >= 0.3, {len(not_kkt)} end "
        "at a point whose KKT residual with the true sensitivity exceeds 1e-6. Verdict: "
        + ("feasibility is robust, optimality is not: a wrong model moves the fixed point off "
           "the KKT point, by an amount that grows with the error (see the final gap)."
           if not_kkt else "holds on this grid."),
    ]
    pred = {(r["case"], r["scheme"], r["family"]): r for r in safe_ranges(rows, "predicted_safe")}
    meas = safe_ranges(rows, "safe")
    agree = sum(1 for r in meas if _key(r) in pred and (r["low"], r["high"])
                == (pred[_key(r)]["low"], pred[_key(r)]["high"]))
    lines += [
        "- **The local prediction (violation contraction rho < 1 for the new scheme; "
        "Re eig > 0 for the saddle point) gives the safe range.** Measured: it gives the "
        f"measured safe range exactly in {agree} of {len(meas)} (case, scheme, family) groups "
        "(see the table). Verdict: a local, necessary-type condition; the runs add the transient "
        "and the budget it ignores.",
        "",
    ]
    return lines


def _key(r: dict[str, Any]) -> tuple[str, str, str]:
    return (r["case"], r["scheme"], r["family"])


def write_claims(rows: list[dict[str, Any]], path: Path, *, command: str) -> Path:
    """``claims.md``: where each scheme stops being safe, the prediction, and the verdicts.

    Parameters
    ----------
    rows : list of dict
        The rows of :func:`~.study.run_all` (with ``safe`` and ``predicted_safe``).
    path : Path
        The Markdown file to write (overwritten).
    command : str
        The command line the file says it was produced by.

    Returns
    -------
    Path
        ``path``.
    """
    pred = {_key(r): r for r in safe_ranges(rows, "predicted_safe")}
    lines = [
        "# Robustness to a wrong sensitivity: measured verdicts",
        "",
        f"Produced by `{command}`. Every run: the true plant, the controller given a wrong "
        "sensitivity, judged by one criterion (the input stops moving to 1e-9 with no violation "
        "above 1e-9, within the budget). A run is *safe* when it converges, ends with a violation "
        f"<= 1e-6 and its largest transient violation is at most {SAFE_TRANSIENT:g} x the larger "
        "of the start's violation and the exact model's transient violation (no amplification).",
        "",
        "## Where each scheme stops being safe",
        "",
        "| case | scheme | family (parameter) | measured | predicted (local analysis at u*) |",
        "|---|---|---|---|---|",
    ]
    for r in safe_ranges(rows, "safe"):
        p = pred.get(_key(r))
        lines.append(f"| {r['case']} | {r['scheme']} | {r['family']} ({_UNITS[r['family']]}) | "
                     f"{_range_text(r)} | {_range_text(p) if p else '-'} |")
    lines += ["", *_claim_lines(rows)]
    lines += ["## Runs", "", "| case | scheme | family | size | model error | status | "
              "final gap | final viol. | max transient | KKT (true J) | rho (new) |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['scheme']} | {r['family']} | {r['size']:g} | "
                     f"{r['model_error']:.3g} | {r['status']} | {r['final_gap']:.2e} | "
                     f"{r['final_violation']:.2e} | {r['max_transient_violation']:.2e} | "
                     f"{r['kkt_residual_true']:.2e} | {r['rho_new']:.3g} |")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
