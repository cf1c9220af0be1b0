"""Dynamic plants: the measurement is the output after one sampling interval, not the steady state.

Feedback optimization treats a stable plant through its steady-state map h; with
a small enough step size the loop still converges (timescale separation). These
plants let one check that.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import as_matrix, as_vector, check_callable, check_positive
from ..errors import InvalidArgumentError, PlantError, ShapeError

FloatArray = NDArray[np.float64]

__all__ = ["LTIPlant", "ODEPlant"]


class LTIPlant:
    """A stable discrete-time LTI system ``x+ = A x + B u``, ``y = C x + D u``.

    Each :meth:`apply` holds ``u`` for ``steps_per_sample`` time steps and returns
    the output after them. Its steady-state map is affine,
    ``h(u) = (C (I - A)^{-1} B + D) u``, and :attr:`jacobian` returns that constant
    sensitivity.

    Parameters
    ----------
    A, B, C : array_like
        State-space matrices (n_x, n_x), (n_x, p), (n, n_x). ``A`` must be Schur
        stable (spectral radius < 1).
    D : array_like, optional
        Feedthrough (n, p); zeros by default.
    x0 : array_like, optional
        Initial state; zeros by default.
    steps_per_sample : int
        Time steps of the plant per controller step.
    disturbance : array_like, optional
        Constant output offset added to y (shifts the steady state).
    """

    def __init__(
        self,
        A: ArrayLike,
        B: ArrayLike,
        C: ArrayLike,
        D: ArrayLike | None = None,
        *,
        x0: ArrayLike | None = None,
        steps_per_sample: int = 1,
        disturbance: ArrayLike | None = None,
    ) -> None:
        a = as_matrix(A, "A")
        nx = a.shape[0]
        if a.shape != (nx, nx):
            raise ShapeError(f"A must be square, got shape {a.shape}")
        b = as_matrix(B, "B", shape=(nx, None))
        c = as_matrix(C, "C", shape=(None, nx))
        p, n = b.shape[1], c.shape[0]
        d = np.zeros((n, p)) if D is None else as_matrix(D, "D", shape=(n, p))
        radius = float(np.max(np.abs(np.linalg.eigvals(a)))) if nx else 0.0
        if radius >= 1.0:
            raise InvalidArgumentError(
                f"A must be Schur stable (spectral radius < 1) for a steady state to exist; "
                f"its spectral radius is {radius:.4g}"
            )
        if int(steps_per_sample) < 1:
            raise InvalidArgumentError(f"steps_per_sample must be >= 1, got {steps_per_sample}")
        self.A, self.B, self.C, self.D = a, b, c, d
        self.n_inputs, self.n_outputs, self.n_states = p, n, nx
        self.steps_per_sample = int(steps_per_sample)
        self._x0 = np.zeros(nx) if x0 is None else as_vector(x0, "x0", size=nx)
        self._offset = np.zeros(n) if disturbance is None else as_vector(disturbance, "disturbance",
                                                                          size=n)
        self.x = self._x0.copy()
        self.dc_gain = c @ np.linalg.solve(np.eye(nx) - a, b) + d

    @classmethod
    def from_control(cls, system: Any, **kwargs: Any) -> LTIPlant:
        """Build from a python-control ``StateSpace`` (continuous ones are discretized).

        Parameters
        ----------
        system : control.StateSpace
            A discrete-time system, or a continuous-time one together with
            ``sample_time=...`` in ``kwargs`` (zero-order hold).
        """
        sample_time = kwargs.pop("sample_time", None)
        a, b, c, d = (np.asarray(m, dtype=np.float64) for m in (system.A, system.B, system.C,
                                                                 system.D))
        dt = getattr(system, "dt", None)
        if dt in (0, None):
            if sample_time is None:
                raise InvalidArgumentError(
                    "system is continuous-time: pass sample_time=... to discretize it"
                )
            from scipy.signal import cont2discrete

            a, b, c, d, _ = cont2discrete((a, b, c, d), check_positive(sample_time, "sample_time"))
        return cls(a, b, c, d, **kwargs)

    @property
    def jacobian(self) -> Callable[[FloatArray], FloatArray]:
        """The steady-state sensitivity ``C (I - A)^{-1} B + D`` (constant)."""
        gain = self.dc_gain
        return lambda u: gain

    def steady_state(self, u: FloatArray) -> FloatArray:
        """The steady-state output for a constant input ``u``."""
        return self.dc_gain @ np.asarray(u, dtype=np.float64) + self._offset

    def apply(self, u: FloatArray) -> FloatArray:
        """Hold ``u`` for ``steps_per_sample`` steps; return the output after them."""
        u = np.asarray(u, dtype=np.float64)
        bu = self.B @ u
        for _ in range(self.steps_per_sample):
            self.x = self.A @ self.x + bu
        return self.C @ self.x + self.D @ u + self._offset

    def reset(self) -> None:
        """Return to the initial state."""
        self.x = self._x0.copy()


class ODEPlant:
    """A nonlinear plant ``dx/dt = f(x, u)``, ``y = g(x, u)``, integrated by scipy's ``solve_ivp``.

    Parameters
    ----------
    f : callable
        ``f(x, u) -> dx/dt``.
    g : callable
        ``g(x, u) -> y``.
    x0 : array_like
        Initial state.
    sample_time : float
        Time the input is held per controller step.
    n_inputs : int
        Dimension of u.
    sensitivity : callable, optional
        The steady-state sensitivity ``u -> dh/du`` if known (exposed as :attr:`jacobian`).
    method, rtol, atol : optional
        Passed to ``scipy.integrate.solve_ivp``.
    """

    def __init__(
        self,
        f: Callable[[FloatArray, FloatArray], ArrayLike],
        g: Callable[[FloatArray, FloatArray], ArrayLike],
        x0: ArrayLike,
        sample_time: float,
        *,
        n_inputs: int,
        sensitivity: Callable[[FloatArray], ArrayLike] | None = None,
        method: str = "LSODA",
        rtol: float = 1e-8,
        atol: float = 1e-10,
    ) -> None:
        self._f = check_callable(f, "f")
        self._g = check_callable(g, "g")
        self._x0 = as_vector(x0, "x0")
        self.sample_time = check_positive(sample_time, "sample_time")
        self.n_inputs = int(n_inputs)
        y0 = np.asarray(g(self._x0, np.zeros(self.n_inputs)), dtype=np.float64)
        self.n_outputs = int(y0.size)
        self._sens = None if sensitivity is None else check_callable(sensitivity, "sensitivity")
        self.method, self.rtol, self.atol = method, rtol, atol
        self.x = self._x0.copy()

    @property
    def jacobian(self) -> Callable[[FloatArray], FloatArray] | None:
        """The steady-state sensitivity given at construction, or None."""
        if self._sens is None:
            return None
        sens = self._sens
        return lambda u: np.asarray(sens(u), dtype=np.float64)

    def apply(self, u: FloatArray) -> FloatArray:
        """Integrate over one sample time with ``u`` held; return ``g(x, u)``.

        Raises
        ------
        PlantError
            If the integration fails.
        """
        from scipy.integrate import solve_ivp

        u = np.asarray(u, dtype=np.float64)
        sol = solve_ivp(lambda t, x: self._f(x, u), (0.0, self.sample_time), self.x,
                        method=self.method, rtol=self.rtol, atol=self.atol)
        if not sol.success:
            raise PlantError(f"ODE integration failed: {sol.message}")
        self.x = sol.y[:, -1]
        return np.asarray(self._g(self.x, u), dtype=np.float64)

    def reset(self) -> None:
        """Return to the initial state."""
        self.x = self._x0.copy()
