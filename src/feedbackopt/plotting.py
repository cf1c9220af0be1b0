"""Plots of closed-loop results. matplotlib is imported lazily; every function returns a Figure.

Figures are built with :class:`matplotlib.figure.Figure` directly (no pyplot state),
so they work headless and never open a window.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ._text import plural
from .errors import InvalidArgumentError, InvalidTypeError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .result import Result

__all__ = ["plot_result", "plot_results"]


def plot_result(result: Result, *, title: str | None = None, **figure_kwargs: Any) -> Figure:
    """Plot inputs, outputs, cost and output violation of one run against the step.

    Parameters
    ----------
    result : Result
        A result of :func:`feedbackopt.simulate`.
    title : str, optional
        Figure title (default: the controller, its step size and the status).
    **figure_kwargs
        Passed to :class:`matplotlib.figure.Figure` (e.g. ``figsize``).

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    InvalidTypeError
        If ``result`` is not a :class:`~feedbackopt.Result`.
    """
    from .result import Result

    if not isinstance(result, Result):
        hint = ("; for several runs use plot_results"
                if isinstance(result, (list, tuple)) else "")
        raise InvalidTypeError(f"result must be a Result of feedbackopt.simulate, got "
                               f"{type(result).__name__}{hint}")
    return plot_results([result], title=title, **figure_kwargs)


def _check_results(results: Any, labels: Any) -> tuple[list[Result], list[str] | None]:
    """``results`` as a non-empty list of Result and ``labels`` as one str per result."""
    from .result import Result

    if isinstance(results, Result):
        raise InvalidTypeError("results must be a sequence of Result, got one Result; "
                               "use plot_result for one run or pass [result]")
    if isinstance(results, (str, bytes)) or not isinstance(results, Iterable):
        raise InvalidTypeError(f"results must be a sequence of Result, got "
                               f"{type(results).__name__}")
    runs = list(results)
    if not runs:
        raise InvalidArgumentError("results must hold at least one Result, got an empty "
                                   "sequence")
    for i, r in enumerate(runs):
        if not isinstance(r, Result):
            raise InvalidTypeError(f"results[{i}] must be a Result of feedbackopt.simulate, "
                                   f"got {type(r).__name__}")
    if labels is None:
        return runs, None
    if isinstance(labels, (str, bytes)) or not isinstance(labels, Iterable):
        raise InvalidTypeError(f"labels must be a sequence of str, one per result, got "
                               f"{type(labels).__name__}")
    names = list(labels)
    if len(names) != len(runs):
        raise InvalidArgumentError(f"labels must have one label per result: "
                                   f"{plural(len(runs), 'result')}, got "
                                   f"{plural(len(names), 'label')}")
    return runs, [str(n) for n in names]


def plot_results(
    results: Sequence[Result], *, labels: Sequence[str] | None = None,
    title: str | None = None, **figure_kwargs: Any
) -> Figure:
    """Plot several runs on shared axes (inputs, outputs, cost, output violation).

    The violation panel uses a symmetric-log axis, linear below the smallest positive
    violation, so that steps without violation are drawn at 0 instead of vanishing from a
    log axis.

    Parameters
    ----------
    results : sequence of Result
        Results of :func:`feedbackopt.simulate`.
    labels : sequence of str, optional
        One legend label per result (default: the controller and its step size).
    title : str, optional
        Figure title (default for a single run: the controller, its step size and the status).
    **figure_kwargs
        Passed to :class:`matplotlib.figure.Figure` (e.g. ``figsize``).

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    InvalidTypeError
        If ``results`` is not a sequence of :class:`~feedbackopt.Result` or ``labels``
        not a sequence of str.
    InvalidArgumentError
        If ``results`` is empty or ``labels`` has not one label per result.
    """
    from matplotlib.figure import Figure

    results, labels = _check_results(results, labels)
    figure_kwargs.setdefault("figsize", (10, 6.5))
    fig = Figure(layout="constrained", **figure_kwargs)
    axes = fig.subplots(2, 2, sharex=True)
    if labels is None:
        labels = [f"{r.controller} alpha={r.step_size:g}" for r in results]
    for res, lab in zip(results, labels, strict=True):
        k = np.arange(res.u.shape[0])
        lines = axes[0, 0].plot(k, res.u, drawstyle="steps-post")
        for i, ln in enumerate(lines):
            ln.set_label(f"{lab}: u[{i}]" if res.u.shape[1] <= 4 else None)
        lines = axes[0, 1].plot(k, res.y)
        for i, ln in enumerate(lines):
            ln.set_label(f"{lab}: y[{i}]" if res.y.shape[1] <= 4 else None)
        axes[1, 0].plot(k, res.cost, label=lab)
        axes[1, 1].plot(k, res.violation, marker=".", label=lab)
    axes[0, 0].set_ylabel("input u")
    axes[0, 1].set_ylabel("measured output y")
    axes[1, 0].set_ylabel("cost Phi(u, y)")
    axes[1, 1].set_ylabel("output violation")
    _violation_axis(axes[1, 1], results)
    for ax in axes[1]:
        ax.set_xlabel("step k")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
        handles, _ = ax.get_legend_handles_labels()
        if handles and len(handles) <= 8:
            ax.legend(fontsize="small")
    if title is None and len(results) == 1:
        r = results[0]
        title = (f"{r.controller}, alpha = {r.step_size:g}: {r.status} after "
                 f"{plural(r.n_steps, 'step')}")
    if title:
        fig.suptitle(title)
    return fig


def _violation_axis(ax: Any, results: Sequence[Result]) -> None:
    """Symmetric-log axis for violations: zeros at 0, positive values by decade."""
    positive = np.concatenate([r.violation[r.violation > 0] for r in results] or [np.empty(0)])
    if positive.size == 0:
        ax.set_ylim(-0.05, 1.0)
        ax.text(0.5, 0.5, "no output violation at any step", transform=ax.transAxes,
                ha="center", va="center", fontsize="small", color="grey")
        return
    linthresh = 10.0 ** np.floor(np.log10(float(positive.min())))
    ax.set_yscale("symlog", linthresh=linthresh, linscale=0.5)
    top = 10.0 ** np.ceil(np.log10(float(positive.max())))
    ax.set_ylim(0.0, top if top > linthresh else 10.0 * linthresh)
    ax.axhline(0.0, color="grey", lw=0.6)
