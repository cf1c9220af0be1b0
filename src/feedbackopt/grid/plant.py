"""The grid plant: set-points of controllable units in, power-flow measurements out."""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._text import plural
from .._validation import as_vector
from ..errors import InvalidArgumentError, PlantError
from .engines.base import DEFAULT_ENGINE, PowerFlowResult, make_engine
from .linearization import FactorizedLinearization, output_jacobian

FloatArray = NDArray[np.float64]

__all__ = ["GridPlant", "PowerFlowSensitivity", "finite_difference_jacobian"]


def _three_phase_wanted(network: Any, phases: int | None) -> bool:
    """Whether ``GridPlant(network, phases=phases)`` is the three-phase plant."""
    if phases is None:
        from .three_phase.spec import has_asymmetric_elements

        return has_asymmetric_elements(network)
    if isinstance(phases, bool) or phases not in (1, 3):
        raise InvalidArgumentError(f"phases must be 1 (balanced) or 3 (unbalanced), got {phases!r}")
    return phases == 3


class GridPlant:
    """A distribution grid as a feedback-optimization plant, over a real power-flow engine.

    Parameters
    ----------
    network : GridNetwork or pandapowerNet
        The network (see :func:`feedbackopt.grid.load_network`).
    engine : str
        The power-flow engine, a name of :func:`feedbackopt.grid.engines.engine_names`:
        ``"power-grid-model"`` (the default, :data:`~feedbackopt.grid.engines.DEFAULT_ENGINE`)
        or ``"pandapower"``. Each engine converts a network it does not read natively.
    power_unit : {"kW", "W", "MW"}
        Unit of the set-points (and of the losses output): kW and kvar by default,
        the natural unit of distribution-grid set-points. Any unit works (the step QP
        scales its rows), but tolerances such as ``simulate(tol=...)`` are in it.
    losses : bool
        Append the total branch losses (in ``power_unit``) to the outputs.
    source_power : bool
        Append the active and reactive power drawn from the upstream grid (summed over
        the sources, in ``power_unit``; negative when the grid feeds back) after them.
    line_ends : bool
        Append each line's loading at its from end, then at its to end (outputs
        ``line_loading[3 from]``, ``line_loading[3 to]``), last. The line loading
        ``max(from, to)`` has a kink where the worse end changes; each end's loading is
        smooth, and :func:`~feedbackopt.grid.grid_problem` then limits the two ends instead
        of their maximum (the same feasible set, two smooth rows per line). On by default
        (issue 17: the kink can hold a violation the projected gradient never removes);
        ``False`` gives the layout without them. A saddle-point scheme's duals act on
        both rows of a line where both ends are violated, so ``feedbackopt grid`` turns
        them off for the other algorithms.
    phases : {None, 1, 3}
        The model: 1 balanced (one voltage per bus), 3 unbalanced phase by phase (the
        constructor then returns a :class:`~feedbackopt.grid.three_phase.ThreePhaseGridPlant`,
        see docs/three_phase.md). None (default): 3 for a pandapower net with in-service
        ``asymmetric_load`` or ``asymmetric_sgen``, else 1.
    **engine_options
        Passed to the engine (``tolerance``, ``max_iterations``, for pandapower
        ``units``).

    Attributes
    ----------
    n_units : int
        Number m of controllable units (generators, storage, chargers).
    n_inputs : int
        ``2 m``: the input is ``u = [p_1 .. p_m, q_1 .. q_m]`` in ``power_unit``
        (kW and kvar by default; generation positive).
    n_outputs : int
        ``n_buses + n_lines + n_transformers (+ 1) (+ 2) (+ 2 n_lines)``: the output is
        ``y = [|V| (pu) of every bus, line loading, transformer loading, (losses),
        (P, Q from the upstream grid), (line loading at the from ends, at the to ends)]``,
        loadings as fractions (1.0 = 100 %) the way the engine reports them.
    units : pandas.DataFrame
        Per unit: ``bus`` and the limits and cost coefficients of
        :class:`~feedbackopt.grid.network.GridNetwork.generators`, in SI units (W).
    unit_scale : float
        W per input unit (1e3 for kW).

    Notes
    -----
    :meth:`apply` raises :class:`~feedbackopt.errors.PlantError` when the power flow
    does not converge; :func:`feedbackopt.simulate` records that as
    ``status == "plant_error"``.
    """

    def __new__(cls, network: Any = None, *args: Any, phases: int | None = None,
                **kwargs: Any) -> GridPlant:
        if cls is GridPlant and _three_phase_wanted(network, phases):
            from .three_phase.plant import ThreePhaseGridPlant

            return super().__new__(ThreePhaseGridPlant)
        return super().__new__(cls)

    def __init__(self, network: Any, *, engine: str = DEFAULT_ENGINE,
                 power_unit: Literal["kW", "W", "MW"] = "kW", losses: bool = False,
                 source_power: bool = False, line_ends: bool = True,
                 phases: int | None = None, **engine_options: Any) -> None:
        scales = {"W": 1.0, "kW": 1e3, "MW": 1e6}
        if power_unit not in scales:
            raise InvalidArgumentError(
                f"power_unit must be 'W', 'kW' or 'MW', got {power_unit!r}"
            )
        self.power_unit = power_unit
        self.unit_scale = scales[power_unit]
        if isinstance(network, (str, os.PathLike)):  # a file or a name, not a network yet
            raise InvalidArgumentError(
                f"network must be a GridNetwork or a pandapower net, got the "
                f"{type(network).__name__} {str(network)!r}: load it with "
                f"grid.load_network({str(network)!r})")
        self.engine = make_engine(network, engine, **engine_options)
        self.engine_name = engine
        self.n_units = int(self.engine.n_units)
        self.n_inputs = 2 * self.n_units
        self.with_losses = bool(losses)
        self.with_source_power = bool(source_power)
        self.with_line_ends = bool(line_ends)
        self._describe()
        _warn_if_no_capability(self.units, self.unit_scale, self.power_unit)
        self.n_outputs = (self.n_buses + self.n_lines + self.n_transformers + int(losses)
                          + 2 * int(source_power) + 2 * self.n_lines * int(line_ends))
        self._u: FloatArray | None = None
        self._y: FloatArray | None = None
        self._jac: FloatArray | None = None
        self.last_result: PowerFlowResult | None = None

    # -- description of inputs and outputs --------------------------------------------------
    def _describe(self) -> None:
        d = self.engine.describe()
        self.description = d
        self.network = d.network
        self.n_buses, self.n_lines, self.n_transformers = d.n_buses, d.n_lines, d.n_transformers
        self.units = d.units
        self.v_min, self.v_max = d.v_min, d.v_max
        self.line_max_loading = d.line_max_loading
        self.transformer_max_loading = d.transformer_max_loading
        self.bus_labels = list(d.bus_labels)
        self.line_labels = list(d.line_labels) or [str(i) for i in range(self.n_lines)]
        self.transformer_labels = (list(d.transformer_labels)
                                   or [str(i) for i in range(self.n_transformers)])
        if d.notes:
            warnings.warn(f"{self.engine_name} engine: " + "; ".join(d.notes) + " (see "
                          "GridPlant.describe())", UserWarning, stacklevel=3)

    def describe(self) -> str:
        """What the plant controls and measures, and what the engine left out, in words.

        Returns
        -------
        str
            Engine, units, output sizes, and one line per note of the engine
            (isolated or fused buses, out-of-service elements, uncontrolled units).
        """
        lines = [f"{self.engine_name} engine: {plural(self.n_units, 'unit')} "
                 f"({plural(self.n_inputs, 'input')} in "
                 f"{self.power_unit} and {self.power_unit[:-1]}var), {self.n_outputs} outputs: "
                 f"{self.n_buses} bus voltages, {self.n_lines} line and {self.n_transformers} "
                 "transformer loadings"
                 + (", losses" if self.with_losses else "")
                 + (", source P and Q" if self.with_source_power else "")
                 + (", line loadings at both ends" if self.with_line_ends else "")]
        lines.append("- model: balanced (one positive-sequence voltage per bus); "
                     "GridPlant(net, phases=3) is the unbalanced three-phase one")
        lines += [f"- {note}" for note in self.description.notes]
        return "\n".join(lines)

    @property
    def voltage_slice(self) -> slice:
        """Where the bus voltages are in ``y``."""
        return slice(0, self.n_buses)

    @property
    def line_slice(self) -> slice:
        """Where the line loadings are in ``y``."""
        return slice(self.n_buses, self.n_buses + self.n_lines)

    @property
    def transformer_slice(self) -> slice:
        """Where the transformer loadings are in ``y``."""
        start = self.n_buses + self.n_lines
        return slice(start, start + self.n_transformers)

    @property
    def losses_index(self) -> int | None:
        """Index of the losses in ``y`` (None if not an output)."""
        if not self.with_losses:
            return None
        return self.n_buses + self.n_lines + self.n_transformers

    @property
    def source_power_slice(self) -> slice | None:
        """Where P and Q from the upstream grid are in ``y`` (None if not outputs)."""
        if not self.with_source_power:
            return None
        end = self.n_outputs - 2 * self.n_lines * int(self.with_line_ends)
        return slice(end - 2, end)

    @property
    def line_end_slice(self) -> slice | None:
        """Where the line loadings at the from ends, then at the to ends, are in ``y``
        (None if not outputs)."""
        if not self.with_line_ends:
            return None
        return slice(self.n_outputs - 2 * self.n_lines, self.n_outputs)

    def output_names(self) -> list[str]:
        """A name for every output, e.g. ``"vm[3]"``, ``"line_loading[0]"``,
        ``"line_loading[0 from]"``."""
        names = [f"vm[{b}]" for b in self.bus_labels]
        names += [f"line_loading[{i}]" for i in self.line_labels]
        names += [f"transformer_loading[{i}]" for i in self.transformer_labels]
        if self.with_losses:
            names.append("losses")
        if self.with_source_power:
            names += ["source_p", "source_q"]
        if self.with_line_ends:
            names += [f"line_loading[{i} {end}]" for end in ("from", "to")
                      for i in self.line_labels]
        return names

    def input_names(self) -> list[str]:
        """``p[k]`` and ``q[k]`` for each unit k."""
        return [f"p[{k}]" for k in range(self.n_units)] + [f"q[{k}]" for k in
                                                            range(self.n_units)]

    def initial_input(self) -> FloatArray:
        """The units' starting set-points ``[p_norm..., q_norm...]`` clipped to their P/Q bounds."""
        g = self.units
        p = np.clip(g["p_norm"].to_numpy(), g["p_min"].to_numpy(), g["p_max"].to_numpy())
        q = g["q_norm"].to_numpy().copy()
        q = np.where(np.isnan(g["q_min"]), q, np.maximum(q, g["q_min"]))
        q = np.where(np.isnan(g["q_max"]), q, np.minimum(q, g["q_max"]))
        return np.concatenate([p, q]).astype(float) / self.unit_scale

    # -- the plant protocol -----------------------------------------------------------------
    def apply(self, u: FloatArray) -> FloatArray:
        """Apply the set-points ``u`` and return the measured ``y`` (one power flow).

        Raises
        ------
        ShapeError, NonFiniteError
            If ``u`` is not a finite vector of shape ``(n_inputs,)``.
        PlantError
            If the power flow does not converge.
        """
        u = as_vector(u, "u", size=self.n_inputs)
        m = self.n_units
        us = u * self.unit_scale
        try:
            res = self.engine.solve(us[:m], us[m:])
        except PlantError:
            self._u = self._y = self._jac = None
            raise
        self.last_result = res
        parts = [res.vm_pu, res.line_loading, res.transformer_loading]
        if self.with_losses:
            parts.append(np.array([res.losses / self.unit_scale]))
        if self.with_source_power:
            s = res.source_power / self.unit_scale
            parts.append(np.array([s.real, s.imag]))
        if self.with_line_ends:
            if res.line_loading_from is None or res.line_loading_to is None:
                raise InvalidArgumentError(
                    f"line_ends=True: the {self.engine_name} engine does not report the "
                    "loading at each end of a line; build the plant with line_ends=False")
            parts += [res.line_loading_from, res.line_loading_to]
        y = np.concatenate(parts)
        self._u = u.copy()
        self._y = y
        self._jac = None
        return y.copy()

    def reset(self) -> None:
        """Nothing to reset: a power flow has no memory."""

    def _solved_at(self, u: FloatArray) -> None:
        if self._u is None or not np.array_equal(self._u, u):
            self.apply(u)

    def output_at(self, u: ArrayLike) -> FloatArray:
        """``y = h(u)``, reusing the last power flow when it was solved at ``u``.

        Raises
        ------
        PlantError
            If the power flow does not converge.
        """
        u = np.asarray(u, dtype=np.float64)
        self._solved_at(u)
        assert self._y is not None
        return self._y.copy()

    def output_jacobian(self, u: ArrayLike) -> FloatArray:
        """The analytic ``dy/du`` (n_outputs, n_inputs) at ``u``.

        Reuses the last power flow if it was solved at ``u``, else runs one.
        """
        u = as_vector(u, "u", size=self.n_inputs)
        self._solved_at(u)
        if self._jac is not None:
            return self._jac
        lin = self.engine.linearization()
        self._jac = output_jacobian(lin, losses=self.with_losses,
                                    loss_scale=1.0 / (lin.power_scale * self.unit_scale),
                                    input_scale=self.unit_scale,
                                    source_power=self.with_source_power,
                                    line_ends=self.with_line_ends)
        return self._jac

    def factorized_linearization(self, u: ArrayLike) -> FactorizedLinearization:
        """Rows and products of ``dy/du`` at ``u`` without the dense matrix (feeder scale).

        One sparse LU of the power-flow Jacobian; ``.rows(index)`` gives the rows of the
        outputs a step QP keeps (one adjoint solve each), ``.matvec(w)`` the predicted
        change of every output (one forward solve). Reuses the last power flow if it
        was solved at ``u``.

        Raises
        ------
        InvalidArgumentError
            If the plant has the losses or source-power outputs (not supported here).
        """
        if self.with_losses or self.with_source_power:
            raise InvalidArgumentError(
                "factorized_linearization covers voltages and loadings only: build the plant "
                "with losses=False and source_power=False, or use output_jacobian"
            )
        u = as_vector(u, "u", size=self.n_inputs)
        self._solved_at(u)
        return FactorizedLinearization(self.engine.linearization(), input_scale=self.unit_scale,
                                       line_ends=self.with_line_ends)

    @property
    def jacobian(self) -> Callable[[FloatArray], FloatArray]:
        """``u -> dy/du``, the analytic sensitivity at the current operating point."""
        return self.output_jacobian

    def controller_sensitivity(self) -> PowerFlowSensitivity:
        """The sensitivity a controller built with ``sensitivity=None`` uses on this plant.

        :class:`PowerFlowSensitivity` with its defaults: recomputed every step, factorized
        (rows and products, no dense matrix) at feeder scale. Called by
        :meth:`feedbackopt.Controller.bind`.

        Returns
        -------
        PowerFlowSensitivity
        """
        return PowerFlowSensitivity(self)

    def set_loads(self, p: ArrayLike, q: ArrayLike) -> None:
        """Change the uncontrolled loads (W, var), e.g. along a day profile."""
        self.engine.set_loads(np.asarray(p, dtype=float), np.asarray(q, dtype=float))
        self._u = self._y = self._jac = None

    @property
    def n_power_flows(self) -> int:
        """Power flows run so far."""
        return int(self.engine.n_power_flows)


def _warn_if_no_capability(units: Any, unit_scale: float, power_unit: str) -> None:
    """Warn when every unit's active-power range is zero (nothing to curtail or shift)."""
    if len(units) == 0:
        return
    p_max = units["p_max"].to_numpy(dtype=float)
    p_min = units["p_min"].to_numpy(dtype=float)
    if np.any(p_max != 0.0) or np.any(p_min != 0.0):
        return
    s_inv = units["s_inv"].to_numpy(dtype=float) if "s_inv" in units else np.full(len(units), np.nan)
    q_room = np.any(np.nan_to_num(s_inv) > 0) or any(
        np.any(np.isfinite(units[c].to_numpy(dtype=float)) & (units[c].to_numpy(dtype=float) != 0))
        for c in ("q_min", "q_max") if c in units)
    text = (f"every unit's active power is fixed at 0 (p_min = p_max = 0 for all {len(units)} "
            "units): " + ("only their reactive power can move" if q_room
                          else "no set-point can move"))
    rated = units["p_rated"].to_numpy(dtype=float) if "p_rated" in units else np.zeros(1)
    if np.nansum(rated) > 0:
        text += (f"; their rating is {np.nansum(rated) / unit_scale:.6g} {power_unit} in all, so "
                 "the net's scaling is 0 (e.g. pandapower's sgen.scaling; a day of operation "
                 "scales the ratings by its PV profile)")
    warnings.warn(text, UserWarning, stacklevel=3)


#: PowerFlowSensitivity(factorized="auto") factorizes from this many entries of dy/du on:
#: measured (CPU time per closed-loop step, the same final cost to 1e-11) the factorized path
#: is 1.4x faster on lv_97bus (2.1e4 entries), 1.9x on SimBench 1-MV-rural and 2.1x on
#: 1-MV-semiurb (PV x 3; 4e4, 6e4) and as fast on 1-LV-semiurb4 (174); at feeder scale
#: (1-MVLV-rural-all, 1.3e7) it is 34 ms against 7 s (docs/grid.md)
FACTORIZED_MIN_ENTRIES = 10_000


class PowerFlowSensitivity:
    """The controller's sensitivity model ``u -> dy/du``, refreshed on a schedule.

    Parameters
    ----------
    plant : GridPlant
        Where the operating point comes from.
    update : "every-step", "fixed" or int
        Recompute the analytic sensitivity at every call (each controller step), only
        once at the first call (like the peer, which never updates it), or every N calls.
    factorized : bool or "auto"
        Keyword-only. True: return the :class:`FactorizedLinearization` (one sparse LU;
        rows and products of ``dy/du``, no dense matrix), with which
        :class:`feedbackopt.ProjectedGradient` solves its step QP on working sets of rows
        (feeder scale, docs/grid.md). False: the dense ``dy/du``. "auto" (default):
        factorized when the dense matrix would have at least
        :data:`FACTORIZED_MIN_ENTRIES` entries and the plant has neither the losses nor
        the source-power outputs.

    Examples
    --------
    >>> sens = PowerFlowSensitivity(plant, update=10)  # doctest: +SKIP
    >>> ctrl = fo.ProjectedGradient(problem, 0.5, sensitivity=sens)  # doctest: +SKIP
    """

    def __init__(self, plant: GridPlant, update: str | int = "every-step", *,
                 factorized: bool | str = "auto") -> None:
        if update == "every-step":
            every = 1
        elif update == "fixed":
            every = 0
        elif isinstance(update, (int, np.integer)) and not isinstance(update, bool) and update > 0:
            every = int(update)
        else:
            raise InvalidArgumentError(
                f"update must be 'every-step', 'fixed' or a positive int, got {update!r}"
            )
        if factorized not in (True, False, "auto"):
            raise InvalidArgumentError(
                f"factorized must be True, False or 'auto', got {factorized!r}")
        plain = not (plant.with_losses or plant.with_source_power)
        if factorized is True and not plain:
            raise InvalidArgumentError(
                "factorized=True covers voltages and loadings only: build the plant with "
                "losses=False and source_power=False, or pass factorized=False")
        if factorized == "auto":
            factorized = plain and plant.n_outputs * plant.n_inputs >= FACTORIZED_MIN_ENTRIES
        self.plant = plant
        self.every = every
        self.factorized = bool(factorized)
        self.n_calls = 0
        self.n_updates = 0
        self._jac: Any = None
        self._u: FloatArray | None = None

    def __call__(self, u: FloatArray) -> Any:
        """The sensitivity to use at ``u`` (a repeated call at the same ``u`` is free).

        Returns
        -------
        ndarray (n_outputs, n_inputs) or FactorizedLinearization
            The dense ``dy/du``, or its factorized form (``factorized``).
        """
        if self._jac is not None and self._u is not None and np.array_equal(u, self._u):
            return self._jac
        due = self._jac is None or (self.every and self.n_calls % self.every == 0)
        self.n_calls += 1
        self._u = np.array(u, dtype=np.float64)
        if due:
            self._jac = (self.plant.factorized_linearization(u) if self.factorized
                         else self.plant.output_jacobian(u))
            self.n_updates += 1
        assert self._jac is not None
        return self._jac

    def reset(self) -> None:
        """Forget the stored sensitivity."""
        self._jac = None
        self._u = None
        self.n_calls = 0


def finite_difference_jacobian(plant: GridPlant, u: ArrayLike, *,
                               step: float | ArrayLike = 1e-3) -> FloatArray:
    """Central finite differences of ``y`` through the engine itself: a check of the analytic one.

    Parameters
    ----------
    plant : GridPlant
        The plant.
    u : array_like (n_inputs,)
        Operating point.
    step : float or array_like
        Perturbation of each input (in the plant's ``power_unit``).

    Returns
    -------
    ndarray (n_outputs, n_inputs)

    Notes
    -----
    The core's mechanism (:func:`feedbackopt.analysis.finite_difference_jacobian`, which
    :func:`feedbackopt.analysis.check_sensitivity` uses) with a step in power units; the
    plant is applied at ``u`` again at the end.
    """
    from ..sensitivity_check import finite_difference_jacobian as differences

    u = as_vector(u, "u", size=plant.n_inputs)
    return differences(plant, u, step=step)
