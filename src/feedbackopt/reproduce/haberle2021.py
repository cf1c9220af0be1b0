"""The numerical study of section V of Häberle et al. (2021), rerun and measured.

The paper's Figs. 2 and 3 are missing from its source; this module regenerates them
from their captions and section V and turns each claim of the abstract and of
section V into a measured number.

Setting (section V): ``h(u) = u2^3 + u1 - u2 + 0.5``, ``U = [-1, 1]^2``, ``Y = [0, 1]``,
metric ``G = I``, exact measurements ``y = h(u)``. The reduced cost ``Phi~`` is a convex
quadratic; the problem is non-convex through the S-shaped feasible set
``U~ = {u in U : 0 <= h(u) <= 1}``.

Entry point: :func:`run_study`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import analysis
from ..controllers import PrimalDual, ProjectedGradient
from ..examples import haberle2021 as example
from ..flow import FlowResult, integrate_flow, projected_gradient_field
from ..simulate import Result, simulate

if TYPE_CHECKING:
    import pandas as pd

FloatArray = NDArray[np.float64]
Method = Literal["new scheme", "saddle point"]

logger = logging.getLogger(__name__)

__all__ = [
    "GAP_TOL",
    "LEFT_START",
    "RIGHT_START",
    "Claim",
    "FlowReference",
    "ReferenceOptimum",
    "RunRecord",
    "RunSpec",
    "TuningResult",
    "claims",
    "claims_markdown",
    "execute",
    "feasible_samples",
    "feasible_u1_interval",
    "flow_reference",
    "global_convergence",
    "iterations_to_gap",
    "lemma6_points",
    "lemma6_table",
    "reference_optimum",
    "run_study",
    "study_runs",
    "summary_frame",
    "tracking_error",
    "tuning_sweep",
]

#: Gap |Phi~(u_k) - Phi~*| (and output violation) below which a run counts as converged.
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


# ----------------------------------------------------------------------------------------------
# problem-level facts
# ----------------------------------------------------------------------------------------------


def feasible_u1_interval(u2: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """The exact section of U~ at each u2: ``u1`` in ``[lo(u2), hi(u2)]`` (empty where lo > hi).

    ``h(u) = u1 + h(0, u2)`` is affine in u1 with unit slope, so ``0 <= h(u) <= 1`` is
    ``-h(0, u2) <= u1 <= 1 - h(0, u2)``, intersected with ``-1 <= u1 <= 1``.
    """
    s = np.atleast_1d(np.asarray(u2, dtype=np.float64))
    offset = np.array([example.h(np.array([0.0, v]))[0] for v in s])
    return np.maximum(-offset, -1.0), np.minimum(1.0 - offset, 1.0)


def _in_feasible_set(u: FloatArray, tol: float = 1e-12) -> bool:
    y = example.h(u)[0]
    return bool(np.all(np.abs(u) <= 1.0 + tol) and -tol <= y <= 1.0 + tol)


@dataclass(frozen=True)
class ReferenceOptimum:
    """Phi~*: the best local minimum of the reduced problem found independently.

    Attributes
    ----------
    u : ndarray (2,)
        The minimizer.
    value : float
        Phi~* = Phi~(u).
    minima : list of (ndarray, float, int)
        Every distinct local solution found: point, value and how many starts reached it.
    n_starts, n_success : int
        SLSQP starts, and how many of them reported success.
    method : str
        How it was found, in words.
    """

    u: FloatArray
    value: float
    minima: list[tuple[FloatArray, float, int]]
    n_starts: int
    n_success: int
    method: str


def reference_optimum(n_starts: int = 64, seed: int = 0) -> ReferenceOptimum:
    """Multi-start SLSQP on ``min Phi~(u) s.t. u in U, 0 <= h(u) <= 1`` (no feedback controller).

    Parameters
    ----------
    n_starts : int
        Uniform random starts in U (plus the four corners).
    seed : int
        Seed of the starts.
    """
    from scipy.optimize import minimize

    rng = np.random.default_rng(seed)
    starts = np.vstack([rng.uniform(-1.0, 1.0, size=(n_starts, 2)),
                        [[-1, -1], [-1, 1], [1, -1], [1, 1]]])
    cons = [
        {"type": "ineq", "fun": lambda u: example.h(u), "jac": example.jacobian},
        {"type": "ineq", "fun": lambda u: 1.0 - example.h(u), "jac": lambda u: -example.jacobian(u)},
    ]
    found: list[tuple[FloatArray, float, int]] = []
    n_success = 0
    for u0 in starts:
        res = minimize(example.reduced_cost, u0, jac=example.reduced_gradient, method="SLSQP",
                       bounds=[(-1.0, 1.0)] * 2, constraints=cons,
                       options={"ftol": 1e-14, "maxiter": 500})
        if not res.success or not _in_feasible_set(res.x, 1e-9):
            continue
        n_success += 1
        for i, (x, val, count) in enumerate(found):
            if np.linalg.norm(x - res.x) < 1e-5:
                found[i] = (x, val, count + 1)
                break
        else:
            found.append((np.asarray(res.x, dtype=np.float64), float(res.fun), 1))
    if not found:  # pragma: no cover - SLSQP solves this small problem from every start
        raise RuntimeError("SLSQP found no feasible local solution")
    found.sort(key=lambda item: item[1])
    best_u = found[0][0]
    return ReferenceOptimum(
        u=best_u, value=float(example.reduced_cost(best_u)), minima=found,
        n_starts=int(starts.shape[0]), n_success=n_success,
        method=f"scipy SLSQP from {starts.shape[0]} starts (seed {seed}: uniform in U plus "
               "the corners), ftol 1e-14",
    )


# ----------------------------------------------------------------------------------------------
# runs
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run of the study.

    Attributes
    ----------
    method : {"new scheme", "saddle point"}
        The paper's controller (eq. feedbackupdate, :class:`feedbackopt.ProjectedGradient`)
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


def study_runs(quick: bool = False) -> list[RunSpec]:
    """The runs of the study: Fig. 2 left and right, and the new scheme beside the saddle runs.

    Parameters
    ----------
    quick : bool
        Fewer runs and a shorter cap on the saddle-point runs (for tests).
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
    result : Result
        The closed-loop record of :func:`feedbackopt.simulate`.
    gap : ndarray (k+1,)
        ``|Phi~(u_k) - Phi~*|``.
    iterations_to_tol : int or None
        First k from which the gap and the output violation stay below
        :data:`GAP_TOL` up to the end of the run (None: never).
    initial_violation : float
        Output violation at u0 (a property of the start, not of the controller).
    max_transient_violation : float
        Largest output violation over k >= 1.
    lemma3_holds : bool or None
        Lemma 3's bound ``C_i h(u+) - d_i <= l_i/2 ||u+ - u||^2`` held at every step.
    xi : float
        The multiplier bound of V (eq. definition_V): the largest output multiplier of
        the step QP at this alpha over U (``analysis.step_size_bound``).
    v_never_increased : bool
        ``V(u_{k+1}) <= V(u_k) + 1e-12`` at every step.
    cost_reversals : int
        How often ``Phi~(u_k)`` switched between decreasing and increasing (steps with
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
    lemma3_holds: bool | None
    xi: float
    v_never_increased: bool
    cost_reversals: int
    elapsed_s: float


def iterations_to_gap(gap: ArrayLike, violation: ArrayLike, tol: float = GAP_TOL) -> int | None:
    """First k with ``gap_j <= tol`` and ``violation_j <= tol`` for every j >= k (None: never)."""
    ok = (np.asarray(gap) <= tol) & (np.asarray(violation) <= tol)
    if ok.size == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return int(bad[-1] + 1) if bad.size else 0


def _cost_reversals(cost: FloatArray) -> int:
    d = np.diff(cost)
    d = d[np.abs(d) > 1e-12 * (1.0 + float(np.max(np.abs(cost))))]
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
    """Run one :class:`RunSpec` in closed loop with the exact plant and measure it."""
    ex = example.make()
    if spec.method == "new scheme":
        ctrl: ProjectedGradient | PrimalDual = ProjectedGradient(ex.problem, spec.step_size)
    else:
        assert spec.dual_step_size is not None and spec.augmentation is not None
        ctrl = PrimalDual(ex.problem, spec.step_size, spec.dual_step_size, spec.augmentation)
    t0 = time.perf_counter()
    res = simulate(ex.plant, ctrl, np.array(spec.u0), spec.n_steps,
                   output_lipschitz=example.OUTPUT_LIPSCHITZ)
    elapsed = time.perf_counter() - t0
    gap = np.abs(res.cost - reference.value)
    xi = _xi(spec.step_size, {} if xi_cache is None else xi_cache)
    v = np.asarray(analysis.lyapunov(ex.problem, example.h, res.u, xi))
    return RunRecord(
        spec=spec, result=res, gap=gap,
        iterations_to_tol=iterations_to_gap(gap, res.violation),
        initial_violation=float(res.violation[0]),
        max_transient_violation=float(res.violation[1:].max(initial=0.0)),
        lemma3_holds=res.lemma3_holds, xi=xi,
        v_never_increased=bool(np.all(np.diff(v) <= 1e-12 * (1.0 + np.abs(v[:-1])))),
        cost_reversals=_cost_reversals(res.cost), elapsed_s=elapsed,
    )


def summary_frame(records: Sequence[RunRecord]) -> pd.DataFrame:
    """One row per run (a pandas DataFrame) with the columns of ``summary.csv``."""
    import pandas as pd

    rows = []
    for r in records:
        s, res = r.spec, r.result
        rows.append({
            "method": s.method,
            "alpha": s.step_size,
            "gamma": np.nan if s.dual_step_size is None else s.dual_step_size,
            "rho": np.nan if s.augmentation is None else s.augmentation,
            "u0": f"({s.u0[0]:g}, {s.u0[1]:g})",
            "u_final": f"({res.u_final[0]:.6f}, {res.u_final[1]:.6f})",
            "phi_final": float(res.cost[-1]),
            "gap_final": float(r.gap[-1]),
            "iterations_to_1e-6_gap": r.iterations_to_tol,
            "steps_run": res.n_steps,
            "initial_violation": r.initial_violation,
            "max_transient_violation": r.max_transient_violation,
            "lemma3_held": r.lemma3_holds,
            "xi": r.xi,
            "V_never_increased": r.v_never_increased,
            "cost_reversals": r.cost_reversals,
            "status": res.status,
        })
    frame = pd.DataFrame(rows)
    frame["iterations_to_1e-6_gap"] = frame["iterations_to_1e-6_gap"].astype("Int64")
    return frame


def _summary_markdown(frame: pd.DataFrame, reference: ReferenceOptimum) -> str:
    import pandas as pd

    cols = ["method", "parameters", "u0", "u_final", "phi_final", "gap_final",
            "iterations_to_1e-6_gap", "max_transient_violation", "lemma3_held",
            "V_never_increased", "cost_reversals", "status"]
    head = ["method", "parameters", "u0", "final u", "final Φ~", "gap to Φ~*",
            "iter. to 1e-6 gap", "max transient violation (k≥1)", "Lemma 3 held",
            "V never increased", "Φ~ reversals", "status"]
    lines = [
        "# Häberle et al. (2021), section V: one row per run",
        "",
        f"Φ~* = {reference.value:.10g} at u* = ({reference.u[0]:.6f}, {reference.u[1]:.6f}) "
        f"({reference.method}; {len(reference.minima)} distinct local solution(s) found).",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for _, row in frame.iterrows():
        params = f"α={row['alpha']:g}"
        if row["method"] == "saddle point":
            params += f", γ={row['gamma']:g}, ρ={row['rho']:g}"
        it = row["iterations_to_1e-6_gap"]
        cells = {
            "method": row["method"], "parameters": params, "u0": row["u0"],
            "u_final": row["u_final"], "phi_final": f"{row['phi_final']:.8f}",
            "gap_final": f"{row['gap_final']:.2e}",
            "iterations_to_1e-6_gap": "never" if pd.isna(it) else str(int(it)),
            "max_transient_violation": f"{row['max_transient_violation']:.2e}",
            "lemma3_held": {True: "yes", False: "no"}.get(row["lemma3_held"], "n/a"),
            "V_never_increased": "yes" if row["V_never_increased"] else "no",
            "cost_reversals": str(row["cost_reversals"]),
            "status": row["status"],
        }
        lines.append("| " + " | ".join(cells[c] for c in cols) + " |")
    lines += [
        "",
        "Columns: *iter. to 1e-6 gap* is the first k from which |Φ~(u_k) − Φ~*| ≤ 1e-6 and the "
        "output violation ≤ 1e-6 hold to the end of the run; *max transient violation* is "
        "max_k≥1 max(0, C h(u_k) − d) (the start's own violation is excluded); *Lemma 3 held*: "
        "C_i h(u_{k+1}) − d_i ≤ ℓ_i/2 ‖u_{k+1} − u_k‖² at every step with ℓ_i = 6; "
        "*V never increased*: V of eq. (definition_V) with ξ = the largest output multiplier of "
        "the step QP at that α over 404 points of U (`feedbackopt.analysis.step_size_bound`); "
        "*Φ~ reversals*: how often Φ~(u_k) switched between decreasing and increasing.",
        "",
    ]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# the continuous-time flow (appendix) and Lemma 6
# ----------------------------------------------------------------------------------------------


@dataclass
class FlowReference:
    """The projected gradient flow from the left start, with its measured accuracy.

    Attributes
    ----------
    result : FlowResult
        Solution at ``dt``.
    half_step : FlowResult
        Solution at ``dt / 2``.
    error_estimate : float
        Largest distance between the two at the times of ``result``.
    """

    result: FlowResult
    half_step: FlowResult
    error_estimate: float


def _interpolate(flow: FlowResult, times: FloatArray) -> FloatArray:
    t = np.minimum(times, flow.t[-1])
    return np.column_stack([np.interp(t, flow.t, flow.u[:, i]) for i in range(flow.u.shape[1])])


def flow_reference(u0: ArrayLike = LEFT_START, dt: float = 1e-3, t_final: float = 5.0) -> FlowReference:
    """Integrate eq. (proj_grad) at ``dt`` and ``dt / 2`` and compare them (G = I)."""
    ex = example.make()
    full = integrate_flow(ex.problem, example.h, example.jacobian, u0, t_final=t_final, dt=dt)
    half = integrate_flow(ex.problem, example.h, example.jacobian, u0, t_final=t_final,
                          dt=dt / 2)
    err = float(np.max(np.linalg.norm(_interpolate(half, full.t) - full.u, axis=1)))
    return FlowReference(full, half, err)


def lemma6_points() -> dict[str, FloatArray]:
    """Points of U~ where Lemma 6 is checked: interior, box-active, output-active, the KKT point."""
    return {
        "interior (0, 0)": np.array([0.0, 0.0]),
        "u2 = 1 active (0.2, 1)": np.array([0.2, 1.0]),
        "h(u) = 0 active (-0.125, 0.5)": np.array([-0.125, 0.5]),
        "h(u) = 1e-3, near the boundary (-0.124, 0.5)": np.array([-0.124, 0.5]),
        "KKT point (-0.5, 1)": np.array([-0.5, 1.0]),
    }


def lemma6_table(step_sizes: Sequence[float] = (1.0, 0.1, 1e-2, 1e-3, 1e-4, 1e-5)) -> list[dict[str, Any]]:
    """``||sigma_alpha(u) - Pi(u)||`` (Lemma 6, eq. lim_alpha_zero) at :func:`lemma6_points`.

    ``sigma_alpha(u)`` is the step direction of :class:`feedbackopt.ProjectedGradient` at
    ``y = h(u)``; ``Pi(u)`` is :func:`feedbackopt.flow.projected_gradient_field`.
    """
    ex = example.make()
    rows = []
    for name, u in lemma6_points().items():
        pi = projected_gradient_field(ex.problem, u, example.h, example.jacobian)
        for a in step_sizes:
            ctrl = ProjectedGradient(ex.problem, a, sensitivity=example.jacobian)
            sigma = ctrl.step(u, example.h(u)).direction
            rows.append({"point": name, "u": u, "alpha": a, "pi": pi, "sigma": sigma,
                         "error": float(np.linalg.norm(sigma - pi))})
    return rows


def tracking_error(flow: FlowResult, record: RunRecord) -> float:
    """Largest distance between u_k of a new-scheme run and the flow at time k * alpha."""
    times = np.arange(record.result.u.shape[0], dtype=np.float64) * record.spec.step_size
    return float(np.max(np.linalg.norm(_interpolate(flow, times) - record.result.u, axis=1)))


# ----------------------------------------------------------------------------------------------
# global convergence and tuning
# ----------------------------------------------------------------------------------------------


def global_convergence(step_sizes: Sequence[float] = (0.01, 0.1, 1.0, 10.0), n_grid: int = 11,
                       reference: ReferenceOptimum | None = None) -> dict[float, tuple[int, int]]:
    """New scheme from an ``n_grid x n_grid`` grid of starts over U: (reached Phi~*, runs) per alpha."""
    ref = reference_optimum() if reference is None else reference
    ex = example.make()
    grid = np.linspace(-1.0, 1.0, n_grid)
    out = {}
    for a in step_sizes:
        ok = 0
        for u1 in grid:
            for u2 in grid:
                res = simulate(ex.plant, ProjectedGradient(ex.problem, a), np.array([u1, u2]),
                               N_STEPS_NEW)
                gap = abs(res.cost[-1] - ref.value)
                ok += int(res.converged and gap <= GAP_TOL)
        out[float(a)] = (ok, n_grid * n_grid)
    return out


@dataclass
class TuningResult:
    """The sweeps behind ``tuning.png``.

    Attributes
    ----------
    u0 : tuple of float
        Start of every run.
    step_sizes : ndarray (m,)
        alpha of the new scheme.
    new_iterations : ndarray (m,)
        Iterations to the 1e-6 gap (NaN: not reached within the cap).
    new_violation : ndarray (m,)
        Largest transient output violation (k >= 1).
    alpha_star_feasible : float
        alpha* of Lemma 5 with xi taken over sampled points of U~ only: the fixed point of
        ``alpha = alpha*(alpha)`` on the swept alphas (bisection between them).
    alpha_star_ratio : ndarray (m,)
        ``alpha*(alpha) / alpha`` with xi over all of U, as the lemma states it (< 1:
        the lemma does not certify that alpha).
    gammas, rhos : ndarray
        The saddle-point grid, at alpha = :data:`SADDLE_STEP_SIZE`.
    saddle_iterations, saddle_violation : ndarray (len(gammas), len(rhos))
        As for the new scheme (iterations NaN where the cap was reached).
    n_steps_saddle : int
        Cap of the saddle-point runs.
    """

    u0: tuple[float, float]
    step_sizes: FloatArray
    new_iterations: FloatArray
    new_violation: FloatArray
    alpha_star_feasible: float
    alpha_star_ratio: FloatArray
    gammas: FloatArray
    rhos: FloatArray
    saddle_iterations: FloatArray
    saddle_violation: FloatArray
    n_steps_saddle: int = 10000


def _alpha_star(step_size: float, points: FloatArray | None) -> float:
    ex = example.make()
    return float(analysis.step_size_bound(ex.problem, example.h, example.jacobian,
                                          step_size=step_size, points=points).alpha_star)


def feasible_samples(n: int = 2000, seed: int = 0) -> FloatArray:
    """Uniform samples of U that lie in U~ (rejection from U)."""
    pts = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(n, 2))
    return pts[[_in_feasible_set(p) for p in pts]]


def tuning_sweep(reference: ReferenceOptimum, *, quick: bool = False, progress: bool = False,
                 u0: tuple[float, float] = LEFT_START) -> TuningResult:
    """Sweep alpha for the new scheme and (gamma, rho) for the saddle-point scheme."""
    ex = example.make()
    alphas = np.logspace(-3, 1, 5 if quick else 17)
    gammas = np.array([0.1, 1.0, 5.0] if quick else [0.1, 0.3, 1.0, 3.0, 5.0, 10.0, 30.0])
    rhos = np.array([0.0, 10.0, 1000.0] if quick else [0.0, 1.0, 10.0, 100.0, 1000.0])
    n_saddle = 2000 if quick else 10000
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=alphas.size + gammas.size * rhos.size, desc="tuning sweep", leave=False)

    def measure(res: Result) -> tuple[float, float]:
        gap = np.abs(res.cost - reference.value)
        it = iterations_to_gap(gap, res.violation)
        return (np.nan if it is None else float(it)), float(res.violation[1:].max(initial=0.0))

    new_it = np.empty(alphas.size)
    new_v = np.empty(alphas.size)
    ratio = np.empty(alphas.size)
    for i, a in enumerate(alphas):
        new_it[i], new_v[i] = measure(simulate(ex.plant, ProjectedGradient(ex.problem, a),
                                               np.array(u0), 20000))
        ratio[i] = _alpha_star(a, None) / a
        if bar is not None:
            bar.update(1)
    feas = feasible_samples()
    lo, hi = float(alphas[0]), float(alphas[-1])
    # alpha*(alpha) over U~ varies slowly: bisect alpha - alpha*(alpha) on a log scale
    if _alpha_star(lo, feas) <= lo:
        a_star = lo
    elif _alpha_star(hi, feas) >= hi:
        a_star = hi
    else:
        for _ in range(6 if quick else 12):
            mid = float(np.sqrt(lo * hi))
            if _alpha_star(mid, feas) > mid:
                lo = mid
            else:
                hi = mid
        a_star = float(np.sqrt(lo * hi))
    s_it = np.empty((gammas.size, rhos.size))
    s_v = np.empty((gammas.size, rhos.size))
    for i, g in enumerate(gammas):
        for j, rho in enumerate(rhos):
            s_it[i, j], s_v[i, j] = measure(simulate(
                ex.plant, PrimalDual(ex.problem, SADDLE_STEP_SIZE, g, rho), np.array(u0),
                n_saddle))
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    return TuningResult(u0, alphas, new_it, new_v, a_star, ratio, gammas, rhos, s_it, s_v,
                        n_saddle)


# ----------------------------------------------------------------------------------------------
# claims
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Claim:
    """A claim of the paper and the number measured for it.

    Attributes
    ----------
    claim : str
        The claim, paraphrased.
    source : str
        Where the paper makes it.
    measured : str
        What was measured, with the numbers.
    verdict : str
        "supported", "partly supported", "contradicted", or for the appendix's open
        conjecture "consistent with the conjecture" / "contradicts the conjecture".
    """

    claim: str
    source: str
    measured: str
    verdict: str


def _fmt_list(values: ArrayLike, fmt: str = "{:.3g}") -> str:
    return ", ".join(fmt.format(float(v)) for v in np.ravel(values))


def claims(
    records: Sequence[RunRecord],
    reference: ReferenceOptimum,
    flow: FlowReference,
    lemma6: Sequence[dict[str, Any]],
    convergence: dict[float, tuple[int, int]],
    tuning: TuningResult | None = None,
) -> list[Claim]:
    """Turn the study's measurements into one :class:`Claim` per claim of the paper."""
    new = [r for r in records if r.spec.method == "new scheme"]
    left = sorted([r for r in new if r.spec.panel == "left"], key=lambda r: r.spec.step_size)
    saddle = [r for r in records if r.spec.method == "saddle point"]
    out: list[Claim] = []

    # 1. constraints satisfied asymptotically
    final_new = max(float(r.result.violation[-1]) for r in new)
    conv_new = sum(r.iterations_to_tol is not None for r in new)
    out.append(Claim(
        "The controller enforces the output constraints asymptotically (zero asymptotic "
        "violation, no dual variable).",
        "abstract; section V, 'Ease of tuning'",
        f"Largest final output violation over the {len(new)} new-scheme runs: {final_new:.2e}; "
        f"{conv_new}/{len(new)} reach |Φ~ − Φ~*| ≤ 1e-6 with violation ≤ 1e-6 and stay there.",
        "supported" if final_new <= 1e-9 and conv_new == len(new) else "contradicted",
    ))

    # 2. transient violations shrink with alpha (Lemma 3)
    alphas = [r.spec.step_size for r in left]
    viols = [r.max_transient_violation for r in left]
    lemma3 = all(r.lemma3_holds for r in new)
    monotone_prefix = 1
    while monotone_prefix < len(viols) and viols[monotone_prefix] >= viols[monotone_prefix - 1]:
        monotone_prefix += 1
    text = (f"From the feasible start u0 = {LEFT_START}: largest transient violation "
            f"{_fmt_list(viols)} for α = {_fmt_list(alphas, '{:g}')}; it grows with α up to "
            f"α = {alphas[monotone_prefix - 1]:g}")
    text += "." if monotone_prefix == len(viols) else (
        " and is not monotone beyond (the step is then capped by U and the linearized set).")
    text += f" Lemma 3's bound held at every step of every new-scheme run: {lemma3}."
    if tuning is not None:
        text += (f" Sweep: violation {_fmt_list(tuning.new_violation)} for α = "
                 f"{_fmt_list(tuning.step_sizes)}")
        monotone = bool(np.all(np.diff(tuning.new_violation) >= 0))
        text += "." if monotone else (" (not monotone in α: it depends on where the iterates "
                                      "meet the curved boundary).")
    smallest = viols[0]
    verdict = "supported" if lemma3 and smallest <= min(viols) and smallest < viols[-1] else (
        "contradicted")
    if tuning is not None:
        small = tuning.step_sizes <= 0.0101
        pos = small & (tuning.new_violation > 0)
        if pos.sum() >= 2:
            slope = np.polyfit(np.log(tuning.step_sizes[pos]), np.log(tuning.new_violation[pos]), 1)[0]
            text += f" Log-log slope of the violation against α for α ≤ 0.01: {slope:.2f}."
        if not (tuning.new_violation[0] <= tuning.new_violation.min()
                and tuning.new_violation[0] < 1e-2 * tuning.new_violation.max()):
            verdict = "contradicted"
    out.append(Claim(
        "Temporary constraint violations can be made arbitrarily small by decreasing α "
        "(Lemma 3).",
        "abstract; section V, 'Ease of tuning'; Lemma 3",
        text, verdict,
    ))

    # 3. trade-off with the convergence rate
    its = [r.iterations_to_tol for r in left]
    decreasing = all(a is not None and b is not None and b <= a for a, b in pairwise(its))
    out.append(Claim(
        "There is a trade-off between the size of the transient violations and the "
        "convergence rate in iterations.",
        "section V, 'Ease of tuning'",
        f"Iterations to a 1e-6 gap from u0 = {LEFT_START}: {', '.join(str(i) for i in its)} "
        f"for α = {_fmt_list(alphas, '{:g}')} (transient violation as in the row above).",
        "supported" if decreasing and viols[0] < viols[-1] else "partly supported",
    ))

    # 4. no oscillations
    rev_new = max(r.cost_reversals for r in new)
    rev_saddle = [r.cost_reversals for r in saddle]
    out.append(Claim(
        "The new scheme converges without oscillations, unlike saddle-point schemes.",
        "abstract; introduction; section V, 'Comparison'",
        f"Reversals of Φ~(u_k) (decrease ↔ increase): at most {rev_new} in any new-scheme run; "
        f"saddle-point runs: {', '.join(f'{r.spec.label}: {r.cost_reversals}' for r in saddle)} "
        f"({sum(v > 5 for v in rev_saddle)} of {len(saddle)} saddle-point tunings reverse more "
        "than 5 times; a well-tuned one need not oscillate).",
        "supported" if rev_new <= 1 and max(rev_saddle, default=0) > 1 else "partly supported",
    ))

    # 5. convergence for a non-convex problem
    a_pt, b_pt = np.array([-0.8, -0.7]), np.array([0.2, 0.9])
    mid = 0.5 * (a_pt + b_pt)
    conv_txt = "; ".join(f"α = {a:g}: {ok}/{n}" for a, (ok, n) in convergence.items())
    v_ok = all(r.v_never_increased for r in new)
    all_conv = all(ok == n for ok, n in convergence.values())
    out.append(Claim(
        "Convergence to a first-order optimal point is guaranteed for the non-convex problem, "
        "from any u0 in U (Theorem 1).",
        "abstract; Theorem 1; section V",
        f"U~ is not convex: (−0.8, −0.7) and (0.2, 0.9) are in U~ (h = "
        f"{example.h(a_pt)[0]:.3f}, {example.h(b_pt)[0]:.3f}) but their midpoint has h = "
        f"{example.h(mid)[0]:.3f} < 0. Multi-start SLSQP ({reference.n_success} successful "
        f"starts) found {len(reference.minima)} local solution(s), Φ~* = {reference.value:.6g} "
        f"at ({reference.u[0]:.4f}, {reference.u[1]:.4f}). New scheme from an 11×11 grid of "
        f"starts over U, runs that reach Φ~* within 1e-6: {conv_txt}. V never increased in any "
        f"new-scheme run of the summary: {v_ok}.",
        "supported" if all_conv and v_ok else "partly supported",
    ))

    # 6. one tuning parameter against three
    ok_new = sum(r.iterations_to_tol is not None for r in left)
    ok_saddle = sum(r.iterations_to_tol is not None for r in saddle)
    text = (f"Default runs: new scheme converged for {ok_new}/{len(left)} step sizes in "
            f"[{alphas[0]:g}, {alphas[-1]:g}]; saddle point at α = {SADDLE_STEP_SIZE:g} converged "
            f"for {ok_saddle}/{len(saddle)} (γ, ρ) pairs within its cap.")
    verdict = "supported" if ok_new == len(left) and ok_saddle < len(saddle) else "partly supported"
    if tuning is not None:
        n_ok = int(np.isfinite(tuning.new_iterations).sum())
        s_ok = int(np.isfinite(tuning.saddle_iterations).sum())
        text += (f" Sweep from u0 = {tuning.u0}: new scheme {n_ok}/{tuning.step_sizes.size} "
                 f"values of α in [{tuning.step_sizes[0]:g}, {tuning.step_sizes[-1]:g}]; saddle "
                 f"point {s_ok}/{tuning.saddle_iterations.size} cells of the (γ, ρ) grid within "
                 f"{tuning.n_steps_saddle} steps.")
        if n_ok < tuning.step_sizes.size:
            verdict = "partly supported"
    out.append(Claim(
        "The controller is straightforward to tune: the step size is its only parameter, "
        "against three (α, γ, ρ) for the saddle-point scheme.",
        "abstract; section V, 'Comparison'",
        text, verdict,
    ))

    # 7. Lemma 5's step-size bound
    ex = example.make()
    b = analysis.step_size_bound(ex.problem, example.h, example.jacobian, step_size=0.1)
    bf = analysis.step_size_bound(ex.problem, example.h, example.jacobian, step_size=0.1,
                                  points=feasible_samples())
    text = (f"At α = 0.1: L = {b.cost_lipschitz:.4g}, ℓ = {_fmt_list(b.output_lipschitz)}; "
            f"ξ over {b.n_samples} points of U = {b.multiplier_bound:.3g} gives α* = "
            f"{b.alpha_star:.3g} (< α); ξ over U~ only = {bf.multiplier_bound:.3g} gives α* = "
            f"{bf.alpha_star:.3g}. Over U, ξ grows like 1/α at points outside U~ (the step QP "
            "must correct the violation in one step), so α*(α)/α does not grow as α shrinks: ")
    a_star_feasible = float(bf.alpha_star)
    if tuning is not None:
        a_star_feasible = tuning.alpha_star_feasible
        never = bool(np.all(tuning.alpha_star_ratio < 1.0))
        text += (f"α*(α)/α = {_fmt_list(tuning.alpha_star_ratio)} on the sweep "
                 f"({'below 1 for every α swept' if never else 'not below 1 everywhere'}); with "
                 f"ξ over U~, α* ≈ {tuning.alpha_star_feasible:.3g} (fixed point of α = α*(α)).")
    else:
        never = b.alpha_star < 0.1
        text += (f"α*(α)/α = {b.alpha_star / 0.1:.3g} at α = 0.1 (the tuning sweep evaluates it "
                 "for all α).")
    all_ok = [a for a, (ok, n) in convergence.items() if ok == n]
    largest = max(all_ok, default=float("nan"))
    text += (" The implication is not contradicted: V never increased in any new-scheme run, "
             f"and every start of the grid converged for α up to {largest:g}, "
             f"{largest / a_star_feasible:.0f} times the α* with ξ over U~. ")
    if never:
        text += ("But with ξ over U, as the lemma states it, its premise is met by no α swept."
                 if tuning is not None else
                 "But with ξ over U, as the lemma states it, α = 0.1 does not meet its premise.")
    out.append(Claim(
        "For every α < α* = 2 λ_min(G) / (L + ξ Σ ℓ_i), V is non-increasing and the iteration "
        "converges (Lemma 5).",
        "Lemma 5, eq. (alpha_bound)",
        text,
        "partly supported",
    ))

    # 8. Lemma 6
    by_point: dict[str, list[dict[str, Any]]] = {}
    for row in lemma6:
        by_point.setdefault(row["point"], []).append(row)
    parts = []
    worst_small = 0.0
    for name, rows in by_point.items():
        rows = sorted(rows, key=lambda r: -r["alpha"])
        parts.append(f"{name}: " + ", ".join(f"{r['error']:.1e}" for r in rows))
        worst_small = max(worst_small, rows[-1]["error"])
    alphas6 = sorted({r["alpha"] for r in lemma6}, reverse=True)
    out.append(Claim(
        "σ_α(u) → Π^G[−G⁻¹∇Φ~ᵀ](u) as α → 0 at every u in U~ (Lemma 6).",
        "appendix, Lemma 6, eq. (lim_alpha_zero)",
        f"‖σ_α(u) − Π(u)‖ for α = {_fmt_list(alphas6, '{:g}')}: " + "; ".join(parts)
        + f". Largest at the smallest α: {worst_small:.1e} (the inactive rows drop out once "
        "α is small enough, after which the two are equal up to the QP tolerance).",
        "supported" if worst_small <= 1e-8 else "contradicted",
    ))

    # 9. the discrete trajectories approach the flow (the appendix's open conjecture)
    track = [(r.spec.step_size, tracking_error(flow.result, r)) for r in left
             if r.spec.step_size <= 0.1]
    shrinking = len(track) >= 2 and all(e2 >= e1 for (_, e1), (_, e2) in pairwise(track))
    out.append(Claim(
        "Uniform approximation of the flow's solutions by the iterates as α → 0 is left open "
        "(appendix); measured here, not proven.",
        "appendix, after Lemma 6",
        f"Largest distance between u_k and the flow at t = kα from u0 = {LEFT_START}: "
        + ", ".join(f"α = {a:g}: {e:.3g}" for a, e in track)
        + f" (flow by projected Euler, dt = {flow.result.dt:g}; its own error, measured against "
        f"dt/2: {flow.error_estimate:.1e}).",
        "not testable here" if len(track) < 2 else
        ("consistent with the conjecture" if shrinking else "contradicts the conjecture"),
    ))
    return out


def claims_markdown(items: Sequence[Claim], reference: ReferenceOptimum) -> str:
    """``claims.md``: each claim, where the paper makes it, the number and the verdict."""
    lines = [
        "# Häberle et al. (2021): the paper's claims, measured",
        "",
        f"Example of section V, G = I, exact measurements. Φ~* = {reference.value:.10g}.",
        "Verdict \"supported\" means the number agrees with the claim on this example; it is "
        "not a proof.",
        "",
    ]
    for i, c in enumerate(items, 1):
        lines += [f"## {i}. {c.claim}", "", f"- Where: {c.source}", f"- Measured: {c.measured}",
                  f"- Verdict: **{c.verdict}**", ""]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# the study
# ----------------------------------------------------------------------------------------------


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
    from . import figures

    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    specs = study_runs(quick)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(specs) + 5, desc="haberle2021", unit="task")

    def tick(what: str) -> None:
        if bar is not None:
            bar.set_postfix_str(what)
            bar.update(1)

    reference = reference_optimum(16 if quick else 64)
    tick("reference optimum")
    xi_cache: dict[float, float] = {}
    records = []
    for spec in specs:
        records.append(execute(spec, reference, xi_cache))
        tick(spec.label)
    flow = flow_reference(dt=2e-3 if quick else 5e-4)
    lemma6 = lemma6_table()
    tick("flow and Lemma 6")
    convergence = global_convergence((0.1, 1.0) if quick else (0.01, 0.1, 1.0, 10.0),
                                     n_grid=5 if quick else 11, reference=reference)
    tick("grid of starts")
    sweep = tuning_sweep(reference, quick=quick, progress=progress) if tuning else None
    tick("tuning sweep" if tuning else "no tuning sweep")

    files: dict[str, Path] = {}
    frame = summary_frame(records)
    files["summary.csv"] = out / "summary.csv"
    frame.to_csv(files["summary.csv"], index=False)
    files["summary.md"] = out / "summary.md"
    files["summary.md"].write_text(_summary_markdown(frame, reference), encoding="utf-8")
    items = claims(records, reference, flow, lemma6, convergence, sweep)
    files["claims.md"] = out / "claims.md"
    files["claims.md"].write_text(claims_markdown(items, reference), encoding="utf-8")

    fig2 = figures.figure2(records, flow.result, reference)
    for ext in ("png", "pdf"):
        files[f"fig2.{ext}"] = out / f"fig2.{ext}"
        fig2.savefig(files[f"fig2.{ext}"], dpi=150)
    files["fig3.png"] = out / "fig3.png"
    figures.figure3(records, reference).savefig(files["fig3.png"], dpi=150)
    if sweep is not None:
        files["tuning.png"] = out / "tuning.png"
        figures.tuning_figure(sweep).savefig(files["tuning.png"], dpi=150)
    tick("figures")
    if bar is not None:
        bar.close()
    elapsed = time.perf_counter() - t_start
    logger.info("haberle2021 study written to %s in %.1f s", out, elapsed)
    return {"files": files, "records": records, "summary": frame, "reference": reference,
            "flow": flow, "lemma6": lemma6, "convergence": convergence, "claims": items,
            "tuning": sweep, "elapsed_s": elapsed}
