"""The progress watch's rules on fed sequences (feedbackopt._watch)."""

from __future__ import annotations

import numpy as np

from feedbackopt._watch import ProgressWatch


def _feed(watch: ProgressWatch, violations: list[float], residual: float = 1e-12):
    u = np.zeros(2)
    for k, v in enumerate(violations):
        verdict = watch.update(step=k + 1, u=u + 1e-3 * k, violation=v, residual=residual,
                               residual_tol=1e-9, relaxed=False)
        if verdict is not None:
            return k + 1, verdict
    return None, None


def test_a_violation_held_while_the_input_is_stationary_is_stalled():
    """Below violation_tol (which lets a moving run go on) but above the stopping rule's
    tolerance, with the residual within its tolerance: stalled after 20 steps, named."""
    watch = ProgressWatch(n_rows=3, violation_tol=1e-5, strict_tol=1e-8)
    step, verdict = _feed(watch, [1.36e-6] * 100)
    assert step == 20 and verdict.status == "stalled"
    assert "stationary (residual 1e-12, within its tolerance 1e-09) for 20 steps" in verdict.message
    assert "violation of 1.36e-06 stays (above the tolerance 1e-08)" in verdict.message


def test_no_stall_while_the_violation_falls_or_the_input_moves_or_meets_the_tolerance():
    decaying = list(1e-6 * 0.9 ** np.arange(100))
    assert _feed(ProgressWatch(n_rows=3, violation_tol=1e-5, strict_tol=1e-8), decaying) == (
        None, None)
    moving = ProgressWatch(n_rows=3, violation_tol=1e-5, strict_tol=1e-8)
    assert _feed(moving, [1.36e-6] * 100, residual=1e-3)[0] is None  # the residual falls below
    met = ProgressWatch(n_rows=3, violation_tol=1e-5, strict_tol=1e-8)
    assert _feed(met, [5e-9] * 100) == (None, None)
    # a saddle-point scheme (its rows not enforced each step) is not judged so
    dual = ProgressWatch(n_rows=3, violation_tol=1e-5, strict_tol=1e-8, enforces_rows=False)
    assert _feed(dual, [1.36e-6] * 100) == (None, None)
