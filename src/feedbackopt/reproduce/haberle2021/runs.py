"""The closed-loop runs of the study: what is run, and what is measured on each run.

Setting (section V): ``h(u) = u2^3 + u1 - u2 + 0.5``, ``U = [-1, 1]^2``, ``Y = [0, 1]``,
metric ``G = I``, exact measurements ``y = h(u)``. The controllers are built by name through
the controller registry (:func:`feedbackopt.controllers.make_controller`): the paper's
"new scheme" is ``"projected-gradient"`` (eq. (6)), the augmented saddle-point scheme of
section V is ``"primal-dual"``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ... import analysis
from ...controllers import Controller, make_controller
from ...examples import haberle2021 as example
from ...simulate import Result, simulate
from .reference import ReferenceOptimum

FloatArray = NDArray[np.float64]
Method = Literal["new scheme", "saddle point"]

__all__ = [
    "CONTROLLER_NAMES",
    "GAP_TOL",
    "LEFT_START",
    "LEFT_STEP_SIZES",
    "N_STEPS_NEW",
    "N_STEPS_SADDLE",
    "N_STEPS_SADDLE_QUICK",
    "RIGHT_START",
    "SADDLE_PARAMETERS",
    "SADDLE_STEP_SIZE",
    "RunRecord",
    "RunSpec",
    "cost_reversals",
    "execute",
    "global_convergence",
    "iterations_to_gap",
    "make_study_controller",
    "study_runs",
]

#: Gap ``|Φ̃(u_k) - Φ̃*|`` (and output violation) below which a run counts as converged.
GAP_TOL = 1e-6
#: Start of the left panel of Fig. 2: feasible, on the concave part of the boundary h = 0,
#: so that the flow is defined there and every transient violation is the controller's.
LEFT_START = (-0.8, -0.7)
#: Start of the right panel of Fig. 2 and of Fig. 3: infeasible (h = 1.375 > 1).
RIGHT_START = (0.5, -0.5)
#: Step sizes of the new scheme in the left panel.
LEFT_STEP_SIZES = (0.01, 0.03, 0.1, 0.3, 1.0)
#: (gamma, rho) of the saddle-point scheme in the right panel, at alpha = 0.01.
SADDLE_PARAMETERS = ((0.1, 0.0), (1.0, 10.0), (5.0, 100.0), (5.0, 1.0), (5.0, 1000.0))
SADDLE_STEP_SIZE = 0.01
#: Iteration caps.
N_STEPS_NEW = 5000
N_STEPS_SADDLE = 20000
N_STEPS_SADDLE_QUICK = 3000
#: The study's method names -> names in the controller registry.
CONTROLLER_NAMES: dict[str, str] = {"new scheme": "projected-gradient",
                                    "saddle point": "primal-dual"}


def make_study_controller(method: Method, problem: Any, step_size: float,
                          **options: Any) -> Controller:
    """Build the controller of a study method through the controller registry.

    Parameters
    ----------
    method : {"new scheme", "saddle point"}
        The study's name of the method (:data:`CONTROLLER_NAMES` maps it to the registry).
    problem : Problem
        The problem to control.
    step_size : float
        alpha.
    **options
        Further keyword options of the controller (``dual_step_size``, ``augmentation``,
        ``sensitivity``).

    Returns
    -------
    Controller
    """
    return make_controller(CONTROLLER_NAMES[method], problem, step_size=step_size, **options)


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run of the study.

    Attributes
    ----------
    method : {"new scheme", "saddle point"}
        The paper's controller (eq. (6), :class:`feedbackopt.ProjectedGradient`)
        or the augmented projected saddle-point scheme of section V
        (:class:`feedbackopt.PrimalDual`).
    step_size : float
        alpha.
    u0 : tuple of float
        Initial input.
    n_steps : int
        Iteration cap.
    dual_step_size, augmentation : float, optional
        gamma and rho of the saddle-point scheme.
    panel : str
        Where it is drawn: "left", "right" or "" (summary and Fig. 3 only).
    """

    method: Method
    step_size: float
    u0: tuple[float, float]
    n_steps: int
    dual_step_size: float | None = None
    augmentation: float | None = None
    panel: str = ""

    @property
    def parameters(self) -> str:
        """The tuning parameters in words."""
        if self.method == "new scheme":
            return f"alpha={self.step_size:g}"
        return f"alpha={self.step_size:g}, gamma={self.dual_step_size:g}, rho={self.augmentation:g}"

    @property
    def label(self) -> str:
        """Legend label."""
        if self.method == "new scheme":
            return f"new, α={self.step_size:g}"
        return f"saddle, γ={self.dual_step_size:g}, ρ={self.augmentation:g}"

    @property
    def options(self) -> dict[str, float]:
        """Keyword options of the controller beyond the step size."""
        if self.method == "new scheme":
            return {}
        if self.dual_step_size is None or self.augmentation is None:
            raise ValueError("a saddle-point RunSpec needs dual_step_size and augmentation")
        return {"dual_step_size": self.dual_step_size, "augmentation": self.augmentation}


def study_runs(quick: bool = False) -> list[RunSpec]:
    """The runs of the study: Fig. 2 left and right, and the new scheme beside the saddle runs.

    Parameters
    ----------
    quick : bool
        Fewer runs and a shorter cap on the saddle-point runs (for tests).

    Returns
    -------
    list of RunSpec
    """
    left = (0.01, 0.1, 1.0) if quick else LEFT_STEP_SIZES
    saddle = ((1.0, 10.0), (5.0, 1.0), (5.0, 1000.0)) if quick else SADDLE_PARAMETERS
    n_saddle = N_STEPS_SADDLE_QUICK if quick else N_STEPS_SADDLE
    runs = [RunSpec("new scheme", a, LEFT_START, N_STEPS_NEW, panel="left") for a in left]
    runs.append(RunSpec("new scheme", SADDLE_STEP_SIZE, RIGHT_START, N_STEPS_NEW, panel="right"))
    runs += [RunSpec("saddle point", SADDLE_STEP_SIZE, RIGHT_START, n_saddle, gamma, rho,
                     panel="right") for gamma, rho in saddle]
    return runs


@dataclass
class RunRecord:
    """A run and what was measured on it.

    Attributes
    ----------
    spec : RunSpec
        What was run.
    result : Result
        The closed-loop record of :func:`feedbackopt.simulate`.
    gap : ndarray (k+1,)
        ``|Φ̃(u_k) - Φ̃*|``.
    iterations_to_tol : int or None
        First k from which the gap and the output violation stay below
        :data:`GAP_TOL` up to the end of the run (None: never).
    initial_violation : float
        Output violation at u0 (a property of the start, not of the controller).
    max_transient_violation : float
        Largest output violation over k >= 1.
    lemma4_holds : bool or None
        Lemma 4's bound ``C_i h(u+) - d_i <= l_i/2 ||u+ - u||^2`` held at every step
        (None: the bound is not about this controller).
    xi : float
        The multiplier bound ξ of V (eq. (10)): the largest output multiplier of
        the step QP at this alpha over U (``analysis.step_size_bound``).
    v_never_increased : bool
        ``V(u_{k+1}) <= V(u_k) + 1e-12`` at every step.
    cost_reversals : int
        How often ``Φ̃(u_k)`` switched between decreasing and increasing (steps with
        ``|change| <= 1e-12`` skipped): 0 for a monotone approach, large for an oscillation.
    elapsed_s : float
        Wall time of the closed-loop run.
    """

    spec: RunSpec
    result: Result
    gap: FloatArray
    iterations_to_tol: int | None
    initial_violation: float
    max_transient_violation: float
    lemma4_holds: bool | None
    xi: float
    v_never_increased: bool
    cost_reversals: int
    elapsed_s: float = field(default=0.0)

    @property
    def lemma3_holds(self) -> bool | None:
        """Deprecated name of :attr:`lemma4_holds` (the bound is Lemma 4 of the paper)."""
        import warnings

        warnings.warn("RunRecord.lemma3_holds is deprecated; use RunRecord.lemma4_holds "
                      "(the transient bound is Lemma 4 of the paper)", DeprecationWarning,
                      stacklevel=2)
        return self.lemma4_holds


def iterations_to_gap(gap: ArrayLike, violation: ArrayLike, tol: float = GAP_TOL) -> int | None:
    """First k with ``gap_j <= tol`` and ``violation_j <= tol`` for every j >= k.

    Parameters
    ----------
    gap : array_like (k+1,)
        ``|Φ̃(u_j) - Φ̃*|`` along a run.
    violation : array_like (k+1,)
        Output violation along the run.
    tol : float
        Threshold of both.

    Returns
    -------
    int or None
        The first such k; None when the run does not end below ``tol``.
    """
    ok = (np.asarray(gap) <= tol) & (np.asarray(violation) <= tol)
    if ok.size == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return int(bad[-1] + 1) if bad.size else 0


def cost_reversals(cost: ArrayLike) -> int:
    """How often a cost sequence switches between decreasing and increasing.

    Parameters
    ----------
    cost : array_like (k+1,)
        Φ̃(u_j) along a run; changes below ``1e-12`` (relative) are skipped.

    Returns
    -------
    int
    """
    c = np.asarray(cost, dtype=np.float64)
    d = np.diff(c)
    d = d[np.abs(d) > 1e-12 * (1.0 + float(np.max(np.abs(c))))]
    if d.size < 2:
        return 0
    return int(np.count_nonzero(np.diff(np.sign(d)) != 0))


def _xi(step_size: float, cache: dict[float, float]) -> float:
    if step_size not in cache:
        ex = example.make()
        bound = analysis.step_size_bound(ex.problem, example.h, example.jacobian,
                                         step_size=step_size)
        cache[step_size] = float(bound.multiplier_bound)
    return cache[step_size]


def execute(spec: RunSpec, reference: ReferenceOptimum,
            xi_cache: dict[float, float] | None = None) -> RunRecord:
    """Run one :class:`RunSpec` in closed loop with the exact plant and measure it.

    Parameters
    ----------
    spec : RunSpec
        What to run.
    reference : ReferenceOptimum
        Φ̃*, the reference of the gap.
    xi_cache : dict, optional
        ξ per step size, shared between runs (filled as needed).

    Returns
    -------
    RunRecord
    """
    ex = example.make()
    ctrl = make_study_controller(spec.method, ex.problem, spec.step_size, **spec.options)
    t0 = time.perf_counter()
    res = simulate(ex.plant, ctrl, np.array(spec.u0), spec.n_steps,
                   output_lipschitz=example.OUTPUT_LIPSCHITZ, watch=False)
    elapsed = time.perf_counter() - t0
    gap = np.abs(res.cost - reference.value)
    xi = _xi(spec.step_size, {} if xi_cache is None else xi_cache)
    v = np.asarray(analysis.lyapunov(ex.problem, example.h, res.u, xi))
    return RunRecord(
        spec=spec, result=res, gap=gap,
        iterations_to_tol=iterations_to_gap(gap, res.violation),
        initial_violation=float(res.violation[0]),
        max_transient_violation=float(res.violation[1:].max(initial=0.0)),
        lemma4_holds=res.lemma4_holds, xi=xi,
        v_never_increased=bool(np.all(np.diff(v) <= 1e-12 * (1.0 + np.abs(v[:-1])))),
        cost_reversals=cost_reversals(res.cost), elapsed_s=elapsed,
    )


def global_convergence(step_sizes: Sequence[float] = (0.01, 0.1, 1.0, 10.0), n_grid: int = 11,
                       reference: ReferenceOptimum | None = None) -> dict[float, tuple[int, int]]:
    """The new scheme from an ``n_grid x n_grid`` grid of starts over U.

    Parameters
    ----------
    step_sizes : sequence of float
        The alphas to try.
    n_grid : int
        Starts per axis.
    reference : ReferenceOptimum, optional
        Φ̃* (computed when not given).

    Returns
    -------
    dict
        alpha -> (runs that reached Φ̃* within :data:`GAP_TOL`, runs).
    """
    from .reference import reference_optimum

    ref = reference_optimum() if reference is None else reference
    ex = example.make()
    grid = np.linspace(-1.0, 1.0, n_grid)
    out = {}
    for a in step_sizes:
        ok = 0
        for u1 in grid:
            for u2 in grid:
                res = simulate(ex.plant, make_study_controller("new scheme", ex.problem, a),
                               np.array([u1, u2]), N_STEPS_NEW)
                ok += int(res.converged and abs(res.cost[-1] - ref.value) <= GAP_TOL)
        out[float(a)] = (ok, n_grid * n_grid)
    return out
