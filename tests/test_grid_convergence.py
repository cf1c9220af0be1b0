"""A sample of the convergence table's rows (``benchmarks/grid_convergence.py``, docs/convergence.md).

Each row runs as the table runs it (the net with its PV scaled, the engine's defaults,
``grid_problem(plant, v_min=0.95, v_max=1.05, max_loading=1.0)``, ``ProjectedGradient(problem)``
with its defaults) and must end ``converged`` at the AC OPF of the same problem: the cost gap to
``reference_optimum`` (SLSQP over the set-points through the same engine) within 1e-6 relative.
The PV-scaling helper of the table is checked against the net it scales.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pandapower")
pytest.importorskip("simbench")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import grid_convergence as table  # noqa: E402

#: defaults, as the table runs them
OPTIONS = {"step_size": None, "tol": None, "max_steps": 1500, "timeout": 600.0,
           "reference_max_inputs": 400}

SAMPLE = [
    # (net, SimBench scenario or None, PV factor, engine)
    pytest.param("1-LV-rural1--0-sw", 0, 3, "power-grid-model", id="LV-rural1-s0-x3-pgm"),
    pytest.param("1-LV-semiurb4--2-sw", 2, 3, "power-grid-model", id="LV-semiurb4-s2-x3-pgm"),
    pytest.param("kerber_landnetz_kabel_1+pv", None, 3, "power-grid-model",
                 id="kerber_landnetz_kabel_1-x3-pgm"),
    # the watch found a period-2 cycle of 1e-6 kW here; the safeguard now shrinks on it
    pytest.param("kb_extrem_landnetz_kabel+pv", None, 1, "power-grid-model",
                 id="kb_extrem_landnetz_kabel-x1-pgm"),
    pytest.param("1-LV-rural1--0-sw", 0, 3, "pandapower", id="LV-rural1-s0-x3-pp",
                 marks=pytest.mark.slow),
    pytest.param("1-MV-rural--0-sw", 0, 3, "power-grid-model", id="MV-rural-s0-x3-pgm",
                 marks=pytest.mark.slow),
    # DAQP cycled on its first step QP at primal_tol 1e-10 (a slack bus's near-zero row scaled
    # to bounds of 1e9, once power-grid-model's source was made stiff): solver_error at step 1
    pytest.param("1-MV-urban--1-sw", 1, 3, "power-grid-model", id="MV-urban-s1-x3-pgm",
                 marks=pytest.mark.slow),
]


def test_the_rows_cover_issue_17s_runs_first() -> None:
    specs = table.row_specs()
    quick = table.row_specs(quick=True)
    assert len(quick) == 30 and specs[:30] == quick  # SimBench LV and MV, scenarios 0-2, PV x3
    assert {s.scenario for s in quick} == {0, 1, 2} and {s.pv for s in quick} == {3}
    codes = {s.net for s in specs if s.scenario is not None}
    assert len(codes) == 26 * 3 and len(specs) == len(set(specs))
    assert "1-MVLV-urban-all-2-sw" in codes and "1-MV-comm--1-sw" in codes


def test_pv_scaling_folds_in_the_scaling_column() -> None:
    from grid_nets import build_net

    net = build_net("mv_oberrhein_generation")  # sgen scaling 0.8
    before = net.sgen.copy()
    out = table.scale_pv(net, 3)
    np.testing.assert_allclose(out.sgen["p_mw"], before["p_mw"] * before["scaling"] * 3)
    np.testing.assert_allclose(out.sgen["sn_mva"], before["sn_mva"] * 3)
    assert (out.sgen["scaling"] == 1.0).all()


@pytest.mark.parametrize(("net", "scenario", "pv", "engine"), SAMPLE)
def test_row_converges_to_the_opf_with_the_defaults(net: str, scenario: int | None, pv: int,
                                                    engine: str) -> None:
    row, context = table.run_row(table.RowSpec(net, scenario, pv), engine, OPTIONS, None)
    assert row["status"] == "converged", row["message"]
    assert row["violation"] <= 1e-6
    assert context is not None  # a net this small gets its reference
    ref = table._reference(*context)
    assert ref["ref_ok"] and ref["ref_start"] == "initial", ref  # found from the start
    gap = (row["cost"] - ref["ref_cost"]) / abs(ref["ref_cost"])
    assert abs(gap) <= 1e-6, (gap, ref)
