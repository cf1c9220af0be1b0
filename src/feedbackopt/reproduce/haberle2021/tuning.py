"""The tuning sweep behind ``tuning.png``, and α*, the step-size bound of Lemma 5 (eq. (15)).

α* = 2 λ_min(G) / (L + ξ Σ ℓ_i) depends on α itself through ξ, the bound on the step QP's
output multipliers; :func:`alpha_star_fixed_point` returns the one α* the study reports
(in ``claims.md`` and ``tuning.png`` alike): the fixed point of α = α*(α) with ξ taken over
sampled points of Ũ.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ... import analysis
from ...examples import haberle2021 as example
from ...simulate import Result, simulate
from .reference import ReferenceOptimum, feasible_samples
from .runs import LEFT_START, SADDLE_STEP_SIZE, iterations_to_gap, make_study_controller

FloatArray = NDArray[np.float64]

__all__ = ["TuningResult", "alpha_star", "alpha_star_fixed_point", "tuning_sweep"]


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
        α* of Lemma 5 with ξ taken over sampled points of Ũ only: the fixed point of
        ``alpha = alpha*(alpha)`` (:func:`alpha_star_fixed_point`).
    alpha_star_ratio : ndarray (m,)
        ``alpha*(alpha) / alpha`` with ξ over all of U, as the lemma states it (< 1:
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


def alpha_star(step_size: float, points: FloatArray | None = None) -> float:
    """α*(α) of eq. (15) on the example, with ξ over ``points`` (default: samples of U).

    Parameters
    ----------
    step_size : float
        The α at which ξ (the step QP's output multipliers) is taken.
    points : ndarray (m, 2), optional
        Where ξ is taken (:func:`feedbackopt.analysis.step_size_bound`'s default: U).

    Returns
    -------
    float
    """
    ex = example.make()
    return float(analysis.step_size_bound(ex.problem, example.h, example.jacobian,
                                          step_size=step_size, points=points).alpha_star)


def alpha_star_fixed_point(points: FloatArray | None = None, *, start: float = 0.1,
                           rtol: float = 1e-4, max_iter: int = 30) -> float:
    """The α with α = α*(α) (eq. (15)), by fixed-point iteration from ``start``.

    α*(α) varies slowly with α on Ũ, so the iteration contracts; it stops when two iterates
    agree to ``rtol``.

    Parameters
    ----------
    points : ndarray (m, 2), optional
        Where ξ is taken (default: :func:`feasible_samples`, i.e. ξ over Ũ).
    start : float
        First α.
    rtol : float
        Relative agreement of two iterates that ends the iteration.
    max_iter : int
        Largest number of evaluations of α*(α).

    Returns
    -------
    float
        The fixed point (the last iterate if ``max_iter`` was reached).
    """
    pts = feasible_samples() if points is None else points
    a = float(start)
    for _ in range(max_iter):
        nxt = alpha_star(a, pts)
        if abs(nxt - a) <= rtol * abs(nxt):
            return nxt
        a = nxt
    return a


def _measure(res: Result, reference: ReferenceOptimum) -> tuple[float, float]:
    gap = np.abs(res.cost - reference.value)
    it = iterations_to_gap(gap, res.violation)
    return (np.nan if it is None else float(it)), float(res.violation[1:].max(initial=0.0))


def tuning_sweep(reference: ReferenceOptimum, *, quick: bool = False, progress: bool = False,
                 u0: tuple[float, float] = LEFT_START) -> TuningResult:
    """Sweep alpha for the new scheme and (gamma, rho) for the saddle-point scheme.

    Parameters
    ----------
    reference : ReferenceOptimum
        Φ̃*, the reference of the gap.
    quick : bool
        Fewer values and shorter caps (for tests).
    progress : bool
        Show a progress bar (tqdm, on stderr).
    u0 : tuple of float
        Start of every run.

    Returns
    -------
    TuningResult
    """
    ex = example.make()
    alphas = np.logspace(-3, 1, 5 if quick else 17)
    gammas = np.array([0.1, 1.0, 5.0] if quick else [0.1, 0.3, 1.0, 3.0, 5.0, 10.0, 30.0])
    rhos = np.array([0.0, 10.0, 1000.0] if quick else [0.0, 1.0, 10.0, 100.0, 1000.0])
    n_saddle = 2000 if quick else 10000
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=alphas.size + gammas.size * rhos.size, desc="tuning sweep", leave=False,
                   disable=None)  # None: on a terminal only, no \r updates in a piped log
    new_it, new_v, ratio = np.empty(alphas.size), np.empty(alphas.size), np.empty(alphas.size)
    for i, a in enumerate(alphas):
        res = simulate(ex.plant, make_study_controller("new scheme", ex.problem, a), np.array(u0),
                       20000)
        new_it[i], new_v[i] = _measure(res, reference)
        ratio[i] = alpha_star(a) / a
        if bar is not None:
            bar.update(1)
    s_it, s_v = np.empty((gammas.size, rhos.size)), np.empty((gammas.size, rhos.size))
    for i, g in enumerate(gammas):
        for j, rho in enumerate(rhos):
            ctrl = make_study_controller("saddle point", ex.problem, SADDLE_STEP_SIZE,
                                         dual_step_size=g, augmentation=rho)
            s_it[i, j], s_v[i, j] = _measure(simulate(ex.plant, ctrl, np.array(u0), n_saddle, watch=False),
                                             reference)
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    return TuningResult(u0, alphas, new_it, new_v, alpha_star_fixed_point(), ratio, gammas, rhos,
                        s_it, s_v, n_saddle)
