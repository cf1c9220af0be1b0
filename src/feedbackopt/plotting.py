"""Plots of closed-loop results. matplotlib is imported lazily; every function returns a Figure.

Figures are built with :class:`matplotlib.figure.Figure` directly (no pyplot state),
so they work headless and never open a window.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from ._text import plural
from .errors import InvalidArgumentError, InvalidTypeError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .problem import Problem


@runtime_checkable
class PlottedRun(Protocol):
    """What the plots read of a run: a :class:`feedbackopt.Result` (``simulate``'s) has it.

    Plotting sits above the loop and reads runs; it imports nothing of the loop's (the
    result module calls plotting, never the other way round).
    """

    @property
    def u(self) -> Any: ...
    @property
    def y(self) -> Any: ...
    @property
    def cost(self) -> Any: ...
    @property
    def violation(self) -> Any: ...
    @property
    def status(self) -> str: ...
    @property
    def n_steps(self) -> int: ...
    @property
    def controller(self) -> str: ...
    @property
    def step_size(self) -> float: ...


__all__ = ["output_limits", "plot_result", "plot_results"]


def plot_result(result: PlottedRun, *, problem: Problem | None = None, title: str | None = None,
                **figure_kwargs: Any) -> Figure:
    """Plot inputs, outputs, cost and output violation of one run against the step.

    Parameters
    ----------
    result : Result
        A result of :func:`feedbackopt.simulate`.
    problem : Problem, optional
        The run's problem: the limits of its output set Y (eq. (4)) are drawn on the output
        panel (none are drawn without it).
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
    if not isinstance(result, PlottedRun):
        hint = ("; for several runs use plot_results"
                if isinstance(result, (list, tuple)) else "")
        raise InvalidTypeError(f"result must be a Result of feedbackopt.simulate, got "
                               f"{type(result).__name__}{hint}")
    return plot_results([result], problem=problem, title=title, **figure_kwargs)


def _check_results(results: Any, labels: Any) -> tuple[list[PlottedRun], list[str] | None]:
    """``results`` as a non-empty list of Result and ``labels`` as one str per result."""
    if isinstance(results, PlottedRun):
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
        if not isinstance(r, PlottedRun):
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
    results: Sequence[PlottedRun], *, labels: Sequence[str] | None = None,
    problem: Problem | None = None, title: str | None = None, **figure_kwargs: Any
) -> Figure:
    """Plot several runs on shared axes (inputs, outputs, cost, output violation).

    Each run keeps one colour in every panel; the components of u and y are told apart by
    their line style, and the legend on the input panel names the runs (and the components,
    up to four). The violation panel uses a symmetric-log axis, linear below the smallest
    positive violation, so that steps without violation are drawn at 0 instead of vanishing
    from a log axis.

    Parameters
    ----------
    results : sequence of Result
        Results of :func:`feedbackopt.simulate`.
    labels : sequence of str, optional
        One legend label per result (default: the controller and its step size).
    problem : Problem, optional
        The runs' problem: the limits of its output set Y (the bounds of a Box, the rows of a
        Polyhedron that bound one output) are drawn on the output panel, grey and dashed.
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
    from matplotlib.lines import Line2D

    results, labels = _check_results(results, labels)
    figure_kwargs.setdefault("figsize", (10, 6.5))
    fig = Figure(layout="constrained", **figure_kwargs)
    axes = fig.subplots(2, 2, sharex=True)
    if labels is None:
        labels = [f"{r.controller} alpha={r.step_size:g}" for r in results]
    handles = []
    for j, (res, lab) in enumerate(zip(results, labels, strict=True)):
        colour = f"C{j % 10}"
        k = np.arange(res.u.shape[0])
        marker = "o" if res.u.shape[0] <= 2 else None  # a run with 0 steps: its start
        for i in range(res.u.shape[1]):
            axes[0, 0].plot(k, res.u[:, i], drawstyle="steps-post", color=colour,
                            ls=_STYLES[i % len(_STYLES)], marker=marker)
        for i in range(res.y.shape[1]):
            axes[0, 1].plot(k, res.y[:, i], color=colour, ls=_STYLES[i % len(_STYLES)],
                            marker=marker)
        axes[1, 0].plot(k, res.cost, color=colour, label=lab, marker=marker)
        axes[1, 1].plot(k, res.violation, marker=".", color=colour, label=lab)
        handles.append(Line2D([], [], color=colour, label=lab))
    width = max(max(r.u.shape[1], r.y.shape[1]) for r in results)
    if 1 < width <= 4:  # the components' line styles
        handles += [Line2D([], [], color="grey", ls=_STYLES[i], label=f"u[{i}], y[{i}]")
                    for i in range(width)]
    if problem is not None:
        _draw_output_limits(axes[0, 1], problem)
    axes[0, 0].set_ylabel("input u")
    axes[0, 1].set_ylabel("measured output y")
    axes[1, 0].set_ylabel("cost Phi(u, y)")
    axes[1, 1].set_ylabel("output violation")
    _violation_axis(axes[1, 1], results)
    for ax in axes[1]:
        ax.set_xlabel("step k")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    if len(handles) <= 12:
        axes[0, 0].legend(handles=handles, fontsize="small")
    limit_handles = [ln for ln in axes[0, 1].get_lines() if ln.get_label().startswith("Y:")]
    if limit_handles:
        axes[0, 1].legend(handles=limit_handles[:1], fontsize="small")
    if title is None and len(results) == 1:
        r = results[0]
        title = (f"{r.controller}, alpha = {r.step_size:g}: {r.status} after "
                 f"{plural(r.n_steps, 'step')}")
    if title:
        fig.suptitle(title)
    return fig


_STYLES = ("-", "--", ":", "-.")


def output_limits(problem: Problem) -> list[tuple[int, str, float]]:
    """The finite limits of single outputs in ``problem``'s output set.

    Parameters
    ----------
    problem : Problem
        A problem (eq. (4)); its output set Y is a Box or a Polyhedron.

    Returns
    -------
    list of (int, str, float)
        ``(output index, "lower" or "upper", value)`` for each finite bound of a Box and each
        row of a Polyhedron with one nonzero coefficient.
    """
    from .sets import Box

    y_set = getattr(problem, "output_set", None)
    if y_set is None:
        raise InvalidTypeError(f"problem must be a Problem, got {type(problem).__name__}")
    out: list[tuple[int, str, float]] = []
    if isinstance(y_set, Box):
        for side, values in (("lower", y_set.lower), ("upper", y_set.upper)):
            out += [(int(i), side, float(values[i]))
                    for i in np.flatnonzero(np.isfinite(values))]
        return out
    a, b = y_set.as_inequalities()
    a = a.toarray() if hasattr(a, "toarray") else np.asarray(a, float)
    for row, rhs in zip(a, np.asarray(b, float), strict=True):
        nz = np.flatnonzero(row)
        if nz.size == 1 and np.isfinite(rhs):
            coef = float(row[nz[0]])
            out.append((int(nz[0]), "upper" if coef > 0 else "lower", float(rhs) / coef))
    return out


def _draw_output_limits(ax: Any, problem: Problem) -> None:
    """Grey dashed lines at Y's limits (at most 8 distinct values: else the extremes)."""
    limits = output_limits(problem)
    values = sorted({round(v, 12) for _, _, v in limits})
    if len(values) > 8:
        values = sorted({min(v for _, s, v in limits if s == "upper") if any(
            s == "upper" for _, s, _ in limits) else values[-1],
            max(v for _, s, v in limits if s == "lower") if any(
            s == "lower" for _, s, _ in limits) else values[0]})
    for n, v in enumerate(values):
        ax.axhline(v, color="grey", ls="--", lw=0.8, label="Y: limits" if n == 0 else "_limit")


def _violation_axis(ax: Any, results: Sequence[PlottedRun]) -> None:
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
