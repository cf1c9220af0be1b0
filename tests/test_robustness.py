"""The robustness study (issue 20, item 2): predictions, runs and files on the paper's example."""

from __future__ import annotations

import csv

import matplotlib
import numpy as np
import pytest

from feedbackopt.reproduce.robustness import (
    Perturbation,
    paper_case,
    perturbations,
    prediction,
    run_loop,
    run_one,
    run_study,
)

matplotlib.use("Agg")


@pytest.fixture(scope="module")
def case():
    return paper_case(quick=True)


def test_prediction_of_a_scaled_model_is_one_minus_one_over_s(case):
    jac = case.jacobian(case.u_star)  # [1, 2]; at u* = (-0.5, 1) only u1 is free
    for s in (0.3, 0.5, 2.0, 10.0):
        pred = prediction(case, s * jac)
        assert pred["n_active_out"] == 1
        assert pred["rho_new"] == pytest.approx(abs(1.0 - 1.0 / s), rel=1e-12)
        assert pred["saddle_min_real"] == pytest.approx(1.0)  # s (C J N)^2 > 0, normalised


def test_exact_model_reaches_the_kkt_point_and_a_small_model_does_not(case):
    exact = run_one(case, "new scheme", Perturbation("scaled", 1.0, lambda c: c.jacobian))
    assert exact["converged"] and exact["final_gap"] < 1e-9 and exact["kkt_residual_true"] < 1e-9
    scaled = {p.size: p for p in perturbations(quick=True) if p.family == "scaled"}
    row = run_one(case, "new scheme", scaled[0.3])
    assert row["model_error"] == pytest.approx(0.7)
    assert row["converged"] and row["final_violation"] <= 1e-9  # feedback: feasible
    assert row["kkt_residual_true"] > 0.1 and row["final_gap"] > 1e-2  # but not optimal
    # at 0.1 the model says U cannot correct the start's violation: the step QP is infeasible
    assert run_one(case, "new scheme", scaled[0.1])["status"] == "InfeasibleStepError"
    # frozen at the far point (1, 0): dh/du = [1, -1] instead of [1, 2]; the optimum is a
    # vertex of U and Y (u2 = 1, h = 0), which a wrong model still finds: KKT to 1e-9
    far = next(p for p in perturbations(quick=True) if p.family == "frozen" and p.size == 1.0)
    row = run_one(case, "new scheme", far)
    assert row["model_error"] == pytest.approx(np.sqrt(9.0 / 5.0))
    assert row["converged"] and row["kkt_residual_true"] < 1e-9


def test_run_loop_records_a_controller_error_as_its_status(case):
    class Failing:
        problem = case.problem

        def reset(self): ...
        def bind(self, plant): ...
        def observe(self, u, y): ...

        def step(self, u, y):
            raise RuntimeError("boom")

    rec = run_loop(case.plant, Failing(), case.u0, 10)
    assert rec.status == "RuntimeError" and rec.message == "boom" and rec.u.shape == (1, 2)


@pytest.mark.slow
def test_quick_study_writes_csv_figure_and_claims(tmp_path):
    out = run_study(tmp_path, quick=True, cases=("paper",))
    assert {"robustness.csv", "robustness_paper.png", "claims.md"} <= set(out["files"])
    with (tmp_path / "robustness.csv").open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * len(perturbations(quick=True))
    text = (tmp_path / "claims.md").read_text(encoding="utf-8")
    assert "Where each scheme stops being safe" in text and "Verdict" in text
    # the scaled family of the new scheme: measured safe at 1, lost below 0.5 (rho = 1 at 0.5)
    line = next(ln for ln in text.splitlines()
                if ln.startswith("| paper | new scheme | scaled"))
    assert "safe for" in line


def test_unknown_case_names_the_argument(tmp_path):
    from feedbackopt.errors import InvalidArgumentError

    with pytest.raises(InvalidArgumentError, match="cases"):
        run_study(tmp_path, cases=("ieee13",))


@pytest.mark.slow
def test_cli_runs_the_study_and_prints_one_line(tmp_path, monkeypatch, capsys):
    """``feedbackopt reproduce robustness --out DIR --quick`` reaches run_study (paper only here)."""
    import feedbackopt.reproduce.robustness as rob
    from feedbackopt.cli import main

    real = rob.run_study
    seen = {}

    def paper_only(out, *, quick=False, command=None):
        seen.update(quick=quick, command=command)
        return real(out, quick=quick, cases=("paper",), command=command)

    monkeypatch.setattr(rob, "run_study", paper_only)
    monkeypatch.setattr(rob, "perturbations", lambda quick=False: [
        p for p in perturbations(quick=True) if p.family == "scaled"])
    assert main(["reproduce", "robustness", "--out", str(tmp_path), "--quick"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 1 and "claims.md" in out[0] and "robustness.csv" in out[0]
    assert seen == {"quick": True, "command": "feedbackopt reproduce robustness --out DIR --quick"}
    assert "--quick" in (tmp_path / "claims.md").read_text(encoding="utf-8")
