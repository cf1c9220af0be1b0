"""A figure of a logged online run: outputs against their limits, set-points, residual, faults."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import numpy as np

from .result import FAULTS

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["plot_log"]

_MARKERS = dict(zip(FAULTS, "v^s<Do>*x", strict=True))


def plot_log(log: Any, *, title: str | None = None, max_lines: int = 6) -> Figure:
    """Plot a run from its log (a log directory, or the DataFrame of :func:`read_log`).

    Three panels over the tick: the measured outputs with their limits (box output sets; the
    output rows ``C y - d`` against 0 otherwise), the set-points requested (dashed) and applied
    (solid), and the step residual; every faulty tick is marked with its fault on the top panel.

    Parameters
    ----------
    log : path-like or pandas.DataFrame
        The log.
    title : str, optional
        The figure's title.
    max_lines : int
        At most this many outputs and inputs are drawn.

    Returns
    -------
    matplotlib.figure.Figure
        Works headless (no window is opened).
    """
    from matplotlib.figure import Figure

    from .log import read_log

    df = log if hasattr(log, "columns") else read_log(os.fspath(log))
    meta: dict[str, Any] = next((m for m in reversed(df.attrs.get("meta", [])) if m), {})
    ticks = df[df["event"] != "end"]
    x = ticks["tick"].to_numpy()
    fig = Figure(figsize=(8.0, 7.5), layout="constrained")
    ax_y, ax_u, ax_r = fig.subplots(3, 1, sharex=True)
    lower, upper = meta.get("output_lower"), meta.get("output_upper")
    colors = [f"C{i}" for i in range(10)]
    if lower is not None and upper is not None:
        for i, name in enumerate(meta.get("output_labels", [])[:max_lines]):
            c = colors[i % 10]
            accepted = ticks[f"y:{name}"].where(~ticks["fault:out_of_bounds"])  # rejected: not drawn
            ax_y.plot(x, accepted, color=c, marker=".", markersize=3, label=f"y {name} (measured)")
            for bound in (lower[i], upper[i]):
                if bound is not None:
                    ax_y.axhline(bound, color=c, linestyle="--", linewidth=1)
    else:
        for i in range(min(int(meta.get("n_rows", 0)), max_lines)):
            ax_y.plot(x, ticks[f"g:{i}"], marker=".", markersize=3, label=f"row {i}: C y - d")
        ax_y.axhline(0.0, color="k", linestyle="--", linewidth=1)
    y_top = max(ax_y.get_ylim())
    for name in FAULTS:
        hit = ticks[ticks[f"fault:{name}"]]
        if len(hit):
            ax_y.scatter(hit["tick"], np.full(len(hit), y_top), marker=_MARKERS[name], s=40,
                         label=f"{name} ({len(hit)})", zorder=5, clip_on=False)
    ax_y.set_ylabel("output")
    ax_y.legend(loc="center right", fontsize=7, ncol=2)
    for i, name in enumerate(meta.get("input_labels", [])[:max_lines]):
        c = colors[i % 10]
        applied = ticks[f"u_applied:{name}"].where(ticks["event"] == "step", ticks[f"u:{name}"])
        ax_u.step(x, applied, where="post", color=c, label=f"u {name} applied")
        ax_u.plot(x, ticks[f"u_req:{name}"], color=c, linestyle=":", marker=".", markersize=3,
                  label=f"u {name} requested")
    ax_u.set_ylabel("set-point")
    ax_u.legend(loc="upper right", fontsize=7, ncol=2)
    res = ticks["residual"].to_numpy(dtype=float)
    ax_r.semilogy(x, np.where(res > 0, res, np.nan), color="k", label="step residual")
    ax_r.set_ylabel("residual")
    ax_r.set_xlabel("tick (period)")
    ax_r.legend(loc="upper right", fontsize=7)
    if title:
        fig.suptitle(title)
    return fig
