"""The step QP on working sets of rows, for sensitivities given by rows and products.

ProjectedGradient with a SensitivityOperator (rows, matvec, rmatvec instead of the dense
dy/du) solves eq. (11) by constraint generation. It must give the same step and the same
multipliers as the QP over all rows (the dense path, screening off), on random problems,
along closed loops, on grids (FactorizedLinearization), when the QP is infeasible, and
it must turn a failing operator into a ModelError.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import feedbackopt as fo
from feedbackopt.sensitivity import SensitivityOperator, is_sensitivity_operator
from test_screening import _random_case


class DenseOperator:
    """A SensitivityOperator over a dense matrix (counts the rows it was asked for)."""

    def __init__(self, jac: np.ndarray) -> None:
        self.jac = np.asarray(jac, dtype=float)
        self.shape = self.jac.shape
        self.rows_asked = 0

    def rows(self, index: np.ndarray) -> np.ndarray:
        self.rows_asked += len(index)
        return self.jac[np.asarray(index, dtype=np.intp)]

    def matvec(self, w: np.ndarray) -> np.ndarray:
        return self.jac @ w

    def rmatvec(self, v: np.ndarray) -> np.ndarray:
        return self.jac.T @ v


def _pair(problem: fo.Problem, jac: np.ndarray, alpha: float, **kw):  # noqa: ANN202
    op = DenseOperator(jac)
    a = fo.ProjectedGradient(problem, alpha, sensitivity=lambda u: op, **kw)
    b = fo.ProjectedGradient(problem, alpha, sensitivity=jac, screening=False, **kw)
    return a, b, op


def _same_step(sa: fo.StepInfo, sb: fo.StepInfo) -> None:
    np.testing.assert_allclose(sa.u_next, sb.u_next, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sa.direction, sb.direction, rtol=0, atol=1e-8)
    np.testing.assert_allclose(sa.output_multipliers, sb.output_multipliers, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(sa.input_multipliers, sb.input_multipliers, rtol=1e-7, atol=1e-8)


def test_protocol() -> None:
    op = DenseOperator(np.ones((3, 2)))
    assert is_sensitivity_operator(op) and isinstance(op, SensitivityOperator)
    assert not is_sensitivity_operator(np.ones((3, 2)))


@pytest.mark.parametrize("seed", range(30))
@pytest.mark.parametrize("polyhedral_u", [False, True])
def test_working_set_step_is_the_full_qp_step(seed: int, polyhedral_u: bool) -> None:
    problem, jac, u, y, alpha = _random_case(seed, polyhedral_u=polyhedral_u)
    a, b, _ = _pair(problem, jac, alpha)
    try:
        sb = b.step(u, y)
    except fo.errors.InfeasibleStepError:
        with pytest.raises(fo.errors.InfeasibleStepError):
            a.step(u, y)
        return
    sa = a.step(u, y)
    _same_step(sa, sb)
    assert sa.n_kept_rows <= problem.n_output_constraints


@pytest.mark.parametrize("seed", [0, 3, 4, 7])
def test_closed_loop_equal_and_works_on_few_rows(seed: int) -> None:
    """Along a loop on a linear plant: the same steps, and far fewer rows than all."""
    problem, jac, u0, y0, alpha = _random_case(seed, polyhedral_u=True, p=60)
    y_of = lambda v: y0 + jac @ (v - u0)  # noqa: E731
    a, b, op = _pair(problem, jac, alpha)
    u = u0.copy()
    kept = []
    for _ in range(15):
        try:
            sb = b.step(u, y_of(u))
        except fo.errors.InfeasibleStepError:
            break
        sa = a.step(u, y_of(u))
        _same_step(sa, sb)
        kept.append(sa.n_kept_rows)
        u = sb.u_next
    assert len(kept) >= 3
    if problem.output_set.is_box:  # rows are computed for the working set only
        assert op.rows_asked < 0.5 * len(kept) * problem.output_set.n_rows
    assert np.mean(kept[1:]) < problem.n_output_constraints


def _small_box_problem(p: int, lower: np.ndarray, upper: np.ndarray) -> fo.Problem:
    """min |u|^2 / 2 over |u| <= 0.1, outputs in [lower, upper]."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fo.Problem(fo.Cost(lambda u, y: 0.5 * float(u @ u), lambda u, y: u,
                                  lambda u, y: np.zeros(lower.size)),
                          fo.Box(-0.1 * np.ones(p), 0.1 * np.ones(p)), fo.Box(lower, upper))


def test_infeasible_step_raises_or_relaxes_like_the_dense_path() -> None:
    rng = np.random.default_rng(5)
    p, n = 6, 40
    jac = rng.normal(size=(n, p))
    u = np.zeros(p)
    y = jac @ u
    # rows 0 and 1 demand opposite moves that U (|u| <= 0.1) cannot give both
    upper = np.full(n, 50.0)
    lower = np.full(n, -50.0)
    upper[0] = y[0] - 2.0
    lower[1] = y[1] + 2.0
    jac[1] = jac[0]
    problem = _small_box_problem(p, lower, upper)
    a, b, _ = _pair(problem, jac, 0.5)
    with pytest.raises(fo.errors.InfeasibleStepError):
        a.step(u, y)
    a, b, _ = _pair(problem, jac, 0.5, on_infeasible="relax")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sa, sb = a.step(u, y), b.step(u, y)
    assert sa.relaxed and sb.relaxed
    np.testing.assert_allclose(sa.u_next, sb.u_next, atol=1e-7)
    np.testing.assert_allclose(sa.slack, sb.slack, atol=1e-7)
    assert sa.slack.max() > 1.0  # a real relaxation, reported in output units


def test_raise_stops_at_the_first_working_set_that_conflicts() -> None:
    """on_infeasible="raise": the error names the two rows that conflict, found on the first
    relaxed working-set QP, without growing it to the hundreds of other violated rows (which
    the relaxed step, on_infeasible="relax", takes in)."""
    rng = np.random.default_rng(7)
    p, n = 8, 600
    jac = rng.normal(size=(n, p))
    u, y = np.zeros(p), np.zeros(n)
    upper, lower = np.full(n, 50.0), np.full(n, -50.0)
    upper[0], lower[1] = -2.0, 2.0  # opposite demands on one row: no u meets both
    jac[1] = jac[0]
    upper[2:300] = -1e-3 * np.abs(jac[2:300]).sum(axis=1)  # violated, each met by a small move
    problem = _small_box_problem(p, lower, upper)
    a, _, op = _pair(problem, jac, 0.5)
    with pytest.raises(fo.errors.InfeasibleStepError) as info:
        a.step(u, y)
    assert set(info.value.conflicting_rows) >= {0, n + 1}  # row 0's upper, row 1's lower side
    assert "y[0] <= -2; needs relaxing by" in str(info.value)
    asked_raise = op.rows_asked
    a, _, op = _pair(problem, jac, 0.5, on_infeasible="relax")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert a.step(u, y).relaxed
    assert asked_raise < op.rows_asked


@pytest.mark.parametrize("bad", ["nan_rows", "shape_rows", "raises", "nan_matvec"])
def test_a_failing_operator_is_a_model_error_status(bad: str) -> None:
    problem, jac, u, y, alpha = _random_case(2)

    class Bad(DenseOperator):
        def rows(self, index: np.ndarray) -> np.ndarray:
            r = super().rows(index)
            if bad == "nan_rows":
                r = r.copy()
                r[:, 0] = np.nan
            elif bad == "shape_rows":
                r = r[:, :-1]
            elif bad == "raises":
                raise RuntimeError("LU gone")
            return r

        def matvec(self, w: np.ndarray) -> np.ndarray:
            return np.full(self.shape[0], np.nan) if bad == "nan_matvec" else super().matvec(w)

    op = Bad(jac)
    plant = fo.StaticPlant(lambda v: y + jac @ (v - u), jacobian=lambda v: jac,
                           n_inputs=problem.n_inputs, n_outputs=problem.n_outputs)
    ctrl = fo.ProjectedGradient(problem, alpha, sensitivity=lambda v: op)
    res = fo.simulate(plant, ctrl, u, n_steps=5)
    assert res.status == "model_error"
    assert isinstance(res.error, fo.errors.ModelError) and res.error.culprit == "sensitivity"


def test_output_gradient_goes_through_rmatvec() -> None:
    """A cost on y: f = grad_u + J^T grad_y with one rmatvec, the same step as dense."""
    rng = np.random.default_rng(3)
    problem, jac, u, y, alpha = _random_case(4, p=8)
    a, b, _ = _pair(problem, jac, alpha)
    _same_step(a.step(u, y), b.step(u, y))
    assert np.any(problem.cost.grad_y(u, y) != 0)
    del rng


# -- on grids: FactorizedLinearization -----------------------------------------------------------

def test_grid_loop_factorized_equals_dense_lv97() -> None:
    pytest.importorskip("power_grid_model")
    from feedbackopt import grid

    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = grid.grid_problem(plant, v_max=1.03, max_loading=0.5, facets=16,
                                    voltage_weight=10.0)
    u0 = problem.input_set.project(plant.initial_input())
    runs = []
    for factorized in (False, True):
        sens = grid.PowerFlowSensitivity(plant, factorized=factorized)
        ctrl = fo.ProjectedGradient(problem, 0.5, sensitivity=sens, on_infeasible="relax")
        runs.append(fo.simulate(plant, ctrl, u0, n_steps=40, tol=1e-9))
    dense, fact = runs
    assert dense.n_steps == fact.n_steps
    np.testing.assert_allclose(fact.u, dense.u, rtol=0, atol=1e-7 * np.abs(dense.u).max())
    np.testing.assert_allclose(fact.cost, dense.cost, rtol=1e-9)
    assert fact.n_kept_rows[-1] < 0.5 * problem.n_output_constraints  # a subset, not all
    assert dense.violation[-1] < dense.violation[0]  # the loop does something


def test_power_flow_sensitivity_factorized_choice() -> None:
    pytest.importorskip("power_grid_model")
    from feedbackopt import grid
    from feedbackopt.errors import InvalidArgumentError

    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    assert grid.PowerFlowSensitivity(plant).factorized  # 193 x 108 >= FACTORIZED_MIN_ENTRIES
    small = grid.GridPlant(grid.example_network("simple_example"))
    assert not grid.PowerFlowSensitivity(small).factorized  # a few entries: the dense dy/du
    fl = grid.PowerFlowSensitivity(plant, factorized=True)(plant.initial_input())
    assert is_sensitivity_operator(fl) and fl.shape == (plant.n_outputs, plant.n_inputs)
    lossy = grid.GridPlant(grid.example_network("lv_97bus"), losses=True)
    with pytest.raises(InvalidArgumentError, match="factorized=True covers voltages"):
        grid.PowerFlowSensitivity(lossy, factorized=True)
    with pytest.raises(InvalidArgumentError, match="factorized must be"):
        grid.PowerFlowSensitivity(plant, factorized="yes")


@pytest.mark.parametrize("name", ["primal-dual", "penalty"])
def test_primal_dual_and_penalty_take_an_operator(name: str) -> None:
    """Their steps need J^T v only: with an operator they equal the dense-matrix steps."""
    problem, jac, u, y, alpha = _random_case(6, p=7)
    op = DenseOperator(jac)
    from feedbackopt.controllers import make_controller

    opts = {"dual_step_size": 0.5} if name == "primal-dual" else {"weight": 10.0}
    a = make_controller(name, problem, step_size=alpha, sensitivity=lambda v: op, **opts)
    b = make_controller(name, problem, step_size=alpha, sensitivity=jac, **opts)
    y_of = lambda v: y + jac @ (v - u)  # noqa: E731
    ua, ub = u.copy(), u.copy()
    for _ in range(5):
        ua, ub = a.step(ua, y_of(ua)).u_next, b.step(ub, y_of(ub)).u_next
    np.testing.assert_allclose(ua, ub, rtol=0, atol=1e-12)
    assert np.abs(ua - u).max() > 1e-6  # they moved


def test_grid_plant_gives_controllers_its_power_flow_sensitivity() -> None:
    """sensitivity=None on a GridPlant: PowerFlowSensitivity (factorized at feeder scale)."""
    pytest.importorskip("power_grid_model")
    from feedbackopt import grid

    plant = grid.GridPlant(grid.example_network("lv_97bus"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = grid.grid_problem(plant, v_max=1.03, facets=16)
    ctrl = fo.ProjectedGradient(problem, 0.5)
    ctrl.bind(plant)
    assert isinstance(ctrl._jacobian, grid.PowerFlowSensitivity)
    assert ctrl._jacobian.factorized  # 193 x 108 entries: factorized
    u = problem.input_set.project(plant.initial_input())
    op = ctrl.sensitivity(u)
    dense = plant.output_jacobian(u)
    rows = np.arange(plant.n_outputs)
    np.testing.assert_allclose(op.rows(rows), dense, rtol=1e-9, atol=1e-12 * np.abs(dense).max())


def test_large_box_output_set_is_sparse_in_the_saddle_point_controllers() -> None:
    """A Box of 5000 outputs: its (C, d) is sparse (not a dense 5000 x 5000 identity), and
    PrimalDual's steps equal those with a Polyhedron holding the same rows densely."""
    import scipy.sparse as sp

    from feedbackopt.sets import DENSE_BOX_MAX

    rng = np.random.default_rng(0)
    n, p = DENSE_BOX_MAX + 500, 4
    jac = rng.normal(size=(n, p)) * 0.01
    lo, hi = -np.ones(n), np.ones(n)
    hi[3] = 0.05
    box = fo.Box(lo, hi)
    c, d = box.as_inequalities()
    assert sp.issparse(c) and c.shape == (2 * n, n) and c.nnz == 2 * n
    np.testing.assert_array_equal(c @ np.arange(n, dtype=float),
                                  np.concatenate([np.arange(n), -np.arange(n)]))
    np.testing.assert_array_equal(d, np.concatenate([hi, -lo]))
    cost = fo.Cost(lambda u, y: float(u @ u), lambda u, y: 2 * u, lambda u, y: np.zeros(n))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        p_box = fo.Problem(cost, fo.Box(-np.ones(p), np.ones(p)), box)
    ctrl = fo.PrimalDual(p_box, 0.1, dual_step_size=1.0, sensitivity=jac)
    u = np.full(p, 0.5)
    y = jac @ u + np.where(np.arange(n) == 3, 0.2, 0.0)  # row 3 violated
    step = ctrl.step(u, y)
    # by hand: mu+ = max(0, mu + gamma (C y - d)), u+ = clip(u - alpha (2u + J^T C^T mu))
    g = c @ y - d
    np.testing.assert_allclose(step.u_next, np.clip(u - 0.1 * 2 * u, -1, 1), atol=1e-12)
    ctrl.step(step.u_next, y)
    assert ctrl.dual_state()[3] == pytest.approx(2 * g[3], rel=1e-9)


def test_primal_dual_projects_large_sparse_polygons_exactly() -> None:
    """p = 600 inputs in 300 separable polygons (a capability set held as a dense A): the
    primal step's projection goes the sparse way and equals the dense DAQP projection."""
    from feedbackopt import _qp

    rng = np.random.default_rng(8)
    m = 300
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    a = np.zeros((8 * m, 2 * m))
    for k in range(m):
        a[8 * k:8 * k + 8, k] = np.cos(ang)
        a[8 * k:8 * k + 8, m + k] = np.sin(ang)
    b = np.ones(8 * m)
    n = 5
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = fo.Problem(fo.Cost(lambda u, y: float(u @ u), lambda u, y: 2 * u,
                                     lambda u, y: np.zeros(n)),
                             fo.Polyhedron(a, b), fo.Box(-np.ones(n), np.ones(n)))
    jac = rng.normal(size=(n, 2 * m)) * 1e-3
    ctrl = fo.PrimalDual(problem, 2.0, dual_step_size=1.0, sensitivity=jac)
    u = np.zeros(2 * m)
    target = u - 2.0 * 2 * u + rng.normal(size=2 * m)  # grad = 2u = 0 at u = 0 ...
    ctrl.cost_gradient = lambda u, y, jac: -(target - u) / 2.0  # type: ignore[method-assign]
    step = ctrl.step(u, np.zeros(n))
    ref = _qp.solve_qp_once(np.eye(2 * m), -target, a, None, None, np.full(8 * m, -np.inf), b,
                            solver="daqp").x
    np.testing.assert_allclose(step.u_next, ref, atol=1e-6)
    assert problem.input_set.violation(step.u_next) < 1e-7
    assert np.abs(step.u_next - target).max() > 0.1  # the projection did something
    import scipy.sparse as sp

    assert sp.issparse(ctrl._input_matrix)


def test_multipliers_of_bounds_written_as_scaled_rows() -> None:
    """Single-variable rows with coefficients 2 and -3 become simple bounds in the working-set
    QP; their multipliers map back to the rows exactly as the dense path reports them."""
    rng = np.random.default_rng(12)
    p, n = 4, 30
    a = np.vstack([2.0 * np.eye(p), -3.0 * np.eye(p), [[1.0, 1.0, 0.0, 0.0]]])
    b = np.concatenate([2.0 * np.full(p, 0.2), -3.0 * np.full(p, -0.3), [0.25]])
    jac = rng.normal(size=(n, p))
    u = np.zeros(p)
    y = jac @ u
    cost = fo.Cost(lambda u, y: float((u - 5) @ (u - 5)), lambda u, y: 2 * (u - 5),
                   lambda u, y: np.zeros(n))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = fo.Problem(cost, fo.Polyhedron(a, b), fo.Box(y - 0.5, y + 0.5))
    a_ctrl, b_ctrl, _ = _pair(problem, jac, 0.5)
    sa, sb = a_ctrl.step(u, y), b_ctrl.step(u, y)
    _same_step(sa, sb)
    assert sa.input_multipliers.max() > 0.1  # bounds and the cut are active: a real check
