"""Runs of the robustness study, their measurements and the theory's prediction.

Every run is judged by :func:`~feedbackopt.reproduce.robustness.loop.run_loop`'s criterion
(the input stops moving, ``||u+ - u|| <= 1e-9 (1 + ||u||)``, with no violation above 1e-9).

The prediction (a local analysis at the true optimum u*, with its active sets). Let ``N`` span
the directions that keep the active input rows, ``C_A`` the active output rows, ``J`` the true
and ``Jh`` the model's sensitivity at u*.

* New scheme: the step QP asks ``C_A Jh N z = -v / alpha`` of a violation ``v``; the plant
  answers with ``C_A J N z``, so the next violation is ``(I - K) v`` with
  ``K = C_A J N (C_A Jh N)^+``. The violation contracts iff ``rho = max |eig(I - K)| < 1``
  (a single row scaled by s: ``rho = |1 - 1/s|``, safe for s > 1/2; rotated by theta in the
  plane of that row: ``rho = |1 - 1/cos theta|``-like, lost before 90 degrees).
* Saddle point: the dual integrates the measured violation through ``C_A J N N^T Jh^T C_A^T``;
  its linearization is stable for small enough steps iff every eigenvalue of that matrix has a
  positive real part (for a scaling: always; for a rotation: below 90 degrees).

Neither condition makes a fixed point a KKT point: with a wrong model a fixed point is feasible
(the measured output is fed back) but stationary for ``grad_u + Jh^T grad_y`` and ``C Jh``,
not for the true ones; :func:`feedbackopt.analysis.kkt_residual` with the true sensitivity
measures how far.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...analysis import kkt_residual
from ...controllers import make_controller
from .cases import Case, Perturbation
from .loop import run_loop

FloatArray = NDArray[np.float64]

__all__ = ["prediction", "run_one", "run_all", "safe_ranges", "ACTIVE_TOL", "SAFE_TRANSIENT"]

#: A row within this of its bound at u* counts as active for the prediction.
ACTIVE_TOL = 1e-6
#: A run is safe when it converges, ends feasible (1e-6) and its largest transient violation
#: (k >= 1) is at most this factor times the larger of the start's violation and the transient
#: violation of the same scheme with the exact sensitivity (plus 1e-6): no amplification.
SAFE_TRANSIENT = 1.0


def _active(case: Case) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``N`` (free input directions), ``C_A`` (active output rows) and y* at u*."""
    from scipy.linalg import null_space

    u = case.u_star
    y = np.asarray(case.plant.apply(u), dtype=np.float64)
    a, b = case.problem.input_set.as_inequalities()
    a = np.asarray(a.toarray() if hasattr(a, "toarray") else a, dtype=np.float64)
    act_in = a @ u - b >= -ACTIVE_TOL * (1.0 + np.abs(b))
    n_free = null_space(a[act_in]) if act_in.any() else np.eye(u.size)
    c, d = case.problem.output_inequalities()
    act_out = c @ y - d >= -ACTIVE_TOL * (1.0 + np.abs(d))
    return n_free, c[act_out], y


def prediction(case: Case, model_at_star: FloatArray) -> dict[str, float]:
    """The local prediction for a model ``Jh`` at u* (see the module docstring).

    Parameters
    ----------
    case : Case
        The case; its true sensitivity, active input and output rows are taken at
        ``case.u_star``.
    model_at_star : ndarray
        The model's sensitivity ``Jh`` at u*, of shape ``(n_outputs, n_inputs)``.

    Returns
    -------
    dict
        ``rho_new`` (violation contraction of the new scheme; < 1 predicts safe; NaN without
        active output rows), ``saddle_min_real`` (smallest real part, > 0 predicts stable;
        NaN without active rows), ``n_active_out``.
    """
    n_free, c_act, _ = _active(case)
    jac = np.asarray(case.jacobian(case.u_star), dtype=np.float64)
    if c_act.shape[0] == 0 or n_free.shape[1] == 0:
        return {"rho_new": float("nan"), "saddle_min_real": float("nan"), "n_active_out": 0}
    true_rows = c_act @ jac @ n_free
    model_rows = c_act @ model_at_star @ n_free
    k = true_rows @ np.linalg.pinv(model_rows)
    rho = float(np.max(np.abs(np.linalg.eigvals(np.eye(k.shape[0]) - k))))
    saddle = np.linalg.eigvals(true_rows @ model_rows.T)
    return {"rho_new": rho, "saddle_min_real": float(np.min(saddle.real) / max(
        np.max(np.abs(saddle)), 1e-300)), "n_active_out": int(c_act.shape[0])}


def _model_error(case: Case, model: Any) -> tuple[float, FloatArray]:
    jac = np.asarray(case.jacobian(case.u_star), dtype=np.float64)
    at = np.asarray(model(case.u_star), dtype=np.float64)
    return float(np.linalg.norm(at - jac) / np.linalg.norm(jac)), at


def run_one(case: Case, scheme: str, pert: Perturbation) -> dict[str, Any]:
    """One run of ``scheme`` on ``case`` with the perturbed sensitivity, measured.

    Parameters
    ----------
    case : Case
        The plant, problem, start and reference optimum.
    scheme : str
        A key of ``case.settings`` (``"new scheme"`` or ``"saddle point"``): the controller,
        its options and its number of steps.
    pert : Perturbation
        Builds the controller's (wrong) sensitivity from ``case``.

    Returns
    -------
    dict
        One row of the study's table: ``case``, ``scheme``, ``family``, ``size``,
        ``model_error`` (relative Frobenius error of the model at u*), ``status``,
        ``converged``, ``steps``, ``final_gap``, ``final_violation``,
        ``max_transient_violation``, ``kkt_residual_true`` (NaN for ``final_gap`` and
        ``kkt_residual_true`` when the run ends non-finite) and the keys of
        :func:`prediction`.
    """
    name, opts, n_steps = case.settings[scheme]
    model = pert.make(case)
    error, at_star = _model_error(case, model)
    options = dict(opts)
    step_size = options.pop("step_size")
    ctrl = make_controller(name, case.problem, step_size=step_size, sensitivity=model, **options)
    rec = run_loop(case.plant, ctrl, case.u0, n_steps)
    u = rec.u[-1]
    y = rec.y[-1]
    finite = bool(np.all(np.isfinite(u)) and np.all(np.isfinite(y)))
    kkt = kkt_residual(case.problem, u, y, case.jacobian(u)).max if finite else float("nan")
    pred = prediction(case, at_star)
    return {"case": case.name, "scheme": scheme, "family": pert.family, "size": pert.size,
            "model_error": error, "status": rec.status, "converged": rec.converged,
            "steps": int(rec.u.shape[0] - 1),
            "final_gap": case.gap(u) if finite else float("nan"),
            "final_violation": float(rec.violation[-1]),
            "max_transient_violation": rec.max_transient_violation,
            "kkt_residual_true": float(kkt), **pred}


def run_all(cases: list[Case], perts: list[Perturbation] | dict[str, list[Perturbation]],
            progress: Any = None) -> list[dict[str, Any]]:
    """Every case, scheme and perturbation; rows with a ``safe`` flag (see :data:`SAFE_TRANSIENT`).

    ``perts`` is one list for every case or a dict case name -> list. The new scheme runs with
    its default ``on_infeasible="raise"``: a model that makes the step QP infeasible ends the
    run with ``InfeasibleStepError`` as its status (not safe).

    Parameters
    ----------
    cases : list of Case
        The cases to run, in order.
    perts : list of Perturbation or dict of str to list of Perturbation
        The perturbations of every case, or per case name.
    progress : callable, optional
        Called as ``progress(case_name, scheme)`` after each scheme's runs on a case; None
        for no report.

    Returns
    -------
    list of dict
        The rows of :func:`run_one`, by case, scheme and perturbation, each with ``safe``
        (measured) and ``predicted_safe`` (``rho_new < 1`` for the new scheme,
        ``saddle_min_real > 0`` for the saddle point) added.
    """
    rows: list[dict[str, Any]] = []
    for case in cases:
        case_perts = perts[case.name] if isinstance(perts, dict) else perts
        for scheme in case.settings:
            mine = [run_one(case, scheme, p) for p in case_perts]
            if progress is not None:
                progress(case.name, scheme)
            exact = [r for r in mine if r["family"] == "scaled" and r["size"] == 1.0]
            ref = max(exact[0]["max_transient_violation"] if exact else float("inf"),
                      case.problem.output_violation(case.plant.apply(case.u0)))
            for r in mine:
                r["safe"] = bool(r["converged"] and r["final_violation"] <= 1e-6
                                 and r["max_transient_violation"] <= SAFE_TRANSIENT * ref + 1e-6)
                r["predicted_safe"] = (bool(r["rho_new"] < 1.0) if scheme == "new scheme"
                                       else bool(r["saddle_min_real"] > 0.0))
            rows += mine
    return rows


#: Where each family has no error.
_EXACT = {"scaled": 1.0, "rotated": 0.0, "random": 0.0, "frozen": 0.0, "broyden": 0.0, "rls": 0.0}


def safe_ranges(rows: list[dict[str, Any]], key: str = "safe") -> list[dict[str, Any]]:
    """Per case, scheme and family: the range of sizes around "no error" in which every run is safe.

    Parameters
    ----------
    rows : list of dict
        From :func:`run_all`.
    key : str
        ``"safe"`` (measured) or ``"predicted_safe"`` (the theory).

    Returns
    -------
    list of dict
        ``low`` and ``high``: the smallest and largest size reached from the exact model
        through safe runs only; ``first_unsafe_below`` / ``first_unsafe_above``: the sizes
        where that stops (None when the grid's end is safe).
    """
    out = []
    groups = sorted({(r["case"], r["scheme"], r["family"]) for r in rows})
    for case, scheme, family in groups:
        mine = sorted((r for r in rows if (r["case"], r["scheme"], r["family"])
                       == (case, scheme, family)), key=lambda r: r["size"])
        sizes = [r["size"] for r in mine]
        start = int(np.argmin([abs(s - _EXACT[family]) for s in sizes]))
        ok = [bool(r[key]) for r in mine]
        lo = hi = start
        while lo > 0 and ok[lo - 1]:
            lo -= 1
        while hi < len(ok) - 1 and ok[hi + 1]:
            hi += 1
        out.append({"case": case, "scheme": scheme, "family": family, "measure": key,
                    "exact_safe": ok[start], "low": sizes[lo], "high": sizes[hi],
                    "first_unsafe_below": sizes[lo - 1] if lo > 0 else None,
                    "first_unsafe_above": sizes[hi + 1] if hi < len(ok) - 1 else None})
    return out
