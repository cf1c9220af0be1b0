"""The core step's time and its ratio to the bare QP solver, for asv's history over commits.

``asv run --python=same --quick`` records the current commit (``asv_bench/results/``, kept in
git); ``asv run HASH1..HASH2`` builds and measures a range of commits in asv's own virtualenvs;
``asv compare A B`` names the benchmarks that got slower. The ``track_*`` benchmarks are ratios
measured side by side in one process (feedbackopt's step over a bare ``daqp.Model`` loop on the
same matrices), so a slower machine moves them less than the times.
"""

from __future__ import annotations

import time

import numpy as np

ALPHA = 0.1
N_STATES = 200


def _paper_states():  # noqa: ANN202
    import feedbackopt as fo
    from feedbackopt.examples import haberle2021 as ex

    rng = np.random.default_rng(0)
    probe = fo.ProjectedGradient(ex.make().problem, ALPHA, sensitivity=ex.jacobian)
    out = []
    while len(out) < N_STATES:
        u = rng.uniform(-1, 1, size=2)
        y = ex.h(u)
        try:
            probe.step(u, y)
        except fo.errors.InfeasibleStepError:
            continue
        out.append((u, y))
    return out


class PaperExampleStep:
    """One ProjectedGradient step on the paper's example (eq. (7) with G = I)."""

    def setup(self) -> None:
        import daqp

        import feedbackopt as fo
        from feedbackopt.examples import haberle2021 as ex

        self.states = _paper_states()
        self.ctrl = fo.ProjectedGradient(ex.make().problem, ALPHA, sensitivity=ex.jacobian)
        for u, y in self.states[:5]:  # numba's kernels compiled or loaded before timing
            self.ctrl.step(u, y)
        # the bare loop of benchmarks/bench_step.py: the same QP from the same callables
        # (w = (u+ - u) / alpha; box rows as DAQP's simple bounds), no checks, no record
        self.ex = ex
        self.model = daqp.Model()
        u, y = self.states[0]
        jac = ex.jacobian(u)
        f = ex._grad_u(u, y) + jac.T @ ex._grad_y(u, y)
        self.model.setup(np.eye(2), f, jac, np.ones(3), -np.ones(3))

    def _feedbackopt(self) -> None:
        step = self.ctrl.step
        for u, y in self.states:
            step(u, y)

    def _bare(self) -> None:
        ex, model = self.ex, self.model
        lo_u, hi_u = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
        for u, y in self.states:
            jac = ex.jacobian(u)
            f = ex._grad_u(u, y) + jac.T @ ex._grad_y(u, y)
            bu = np.concatenate(((hi_u - u) / ALPHA, (1.0 - y) / ALPHA))
            bl = np.concatenate(((lo_u - u) / ALPHA, (0.0 - y) / ALPHA))
            model.update(f=f, A=jac, bupper=bu, blower=bl)
            w = model.solve()[0]
            np.clip(u + ALPHA * np.asarray(w), lo_u, hi_u)

    def time_feedbackopt_step(self) -> None:
        """N_STATES steps of ProjectedGradient.step."""
        self._feedbackopt()

    def time_bare_daqp(self) -> None:
        """N_STATES steps of a bare loop around daqp.Model (as benchmarks/bench_step.py)."""
        self._bare()

    def track_ratio_to_bare_daqp(self) -> float:
        """feedbackopt's step over the bare DAQP loop, least of 5 interleaved runs each."""
        best = [np.inf, np.inf]
        for _ in range(5):
            for i, fn in enumerate((self._feedbackopt, self._bare)):
                t0 = time.perf_counter()
                fn()
                best[i] = min(best[i], time.perf_counter() - t0)
        return float(best[0] / best[1])

    track_ratio_to_bare_daqp.unit = "ratio"  # type: ignore[attr-defined]


class DenseStep:
    """A dense random problem with p inputs and 2p output rows (benchmarks/scale_problems.py)."""

    params = [10, 100]
    param_names = ["p"]

    def setup(self, p: int) -> None:
        import feedbackopt as fo

        rng = np.random.default_rng(1)
        self.jac = rng.normal(size=(2 * p, p)) / np.sqrt(p)
        cost = fo.Cost(fun=lambda u, y: float(u @ u + y.sum()), grad_u=lambda u, y: 2 * u,
                       grad_y=lambda u, y: np.ones(2 * p))
        problem = fo.Problem(cost, fo.Box(-np.ones(p), np.ones(p)),
                             fo.Box(-np.ones(2 * p), np.ones(2 * p)))
        self.ctrl = fo.ProjectedGradient(problem, 0.05, sensitivity=lambda u: self.jac)
        self.u = np.zeros(p)
        for _ in range(5):  # the QP's form bound, the kernels compiled
            self.u = np.asarray(self.ctrl.step(self.u, self.jac @ self.u).u_next)

    def time_step(self, p: int) -> None:
        """One step of ProjectedGradient at p inputs."""
        self.ctrl.step(self.u, self.jac @ self.u)
